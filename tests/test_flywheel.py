"""The passive controller with a fictitious flywheel (synthesis.flywheel).

Reference: paper 000 (Li & Krishnaswamy) Eq 25, 27, 29–31, 34–37, 41 as corrected
in SEED_MATH.md; plus a non-seed two-port (DC-motor master, velocity-source slave).
"""

import functools
import json
import random

import pytest
import sympy as sp

from synthesis.errors import SynthesisError
from synthesis.flywheel import ControllerPort, FlywheelController, flywheel_controller
from synthesis.skew import is_skew_symmetric

AL, KSP, AP, KB, A, GC, KQ, RHO, MF, F0, MQ = sp.symbols(
    "alpha K_sp A_p Kbar_q A gamma_c K_q rho M_f f_0 M_q", positive=True)
LAM = sp.Symbol("lambda", positive=True)
E, QD, XV, FD, PL, FENV, VB, FQ, FX, TQ = sp.symbols(
    "E qdot x_v fdot P_L F_env vbar F_q F_x T_q", real=True)
PBAR, ALOW, E0 = sp.symbols("Pbar a E_0", positive=True)

EQ25 = A * PL + (KSP * AP / KB) * (LAM * E + AL * QD)
EQ31 = GC * KB**2 / (KSP * AP**2)


def zero(expr):
    """Exact symbolic zero."""
    return sp.simplify(expr) == 0


@functools.cache
def seed() -> FlywheelController:
    """The first seed's controller (cached: the derivation is shared by the tests)."""
    return flywheel_controller(
        error=E, error_rate=AL * QD - KB * XV / AP,
        ports=[ControllerPort("F_q", FQ, QD, RHO * A / KQ, None),
               ControllerPort("F_x", FX, XV, 1, EQ25)],
        master="F_q", slave="F_x", storage_gain=GC, flywheel_inertia=MF, flywheel_speed=FD,
        saturated_speed=VB, threshold=F0, free_gains=[LAM])


def eq35():
    """Eq 35 with the corrections (lambda of Eq 31 in (3, 1), vbar in (2, 4) and (4, 2))."""
    return sp.Matrix([
        [0, GC * AL, -GC * KB / AP, 0],
        [-GC * AL, 0, -AL * KSP * AP / KB, -AL * AP * A * PL / (VB * KB)],
        [EQ31 * KSP * AP / KB, AL * KSP * AP / KB, 0, A * PL / VB],
        [0, AL * AP * A * PL / (VB * KB), -A * PL / VB, 0]])


# non-seed: a DC motor (torque tau, speed w, power scaling r) as master, a velocity-source
# slave (command u at velocity v) with error rate k*w - g*v and a load term c*W in its law
W_, V_, TAU, U, ERR, SPIN, SAT = sp.symbols("w v tau u e s sbar", real=True)
LOAD = sp.Symbol("W", real=True)
K_, G_, C_, R_, H_, J_, D_, KP, KE = sp.symbols("k g c r h J d k_p k_e", positive=True)
GAM, INER, THR = sp.symbols("Gamma I_f s_0", positive=True)


def motor_case(law, *, error_rate=K_ * W_ - G_ * V_, gains=(KE,), allow_dissipation=False):
    """The non-seed two-port with the given slave law."""
    return flywheel_controller(
        error=ERR, error_rate=error_rate,
        ports=[ControllerPort("motor", TAU, W_, R_), ControllerPort("source", U, V_, H_, law)],
        master="motor", slave="source", storage_gain=GAM, flywheel_inertia=INER,
        flywheel_speed=SPIN, saturated_speed=SAT, threshold=THR, free_gains=gains,
        allow_dissipation=allow_dissipation)


MOTOR_LAW = C_ * LOAD + KE * ERR + KP * W_


# -- the seed ---------------------------------------------------------------------------------


def test_omega_is_eq35_entry_by_entry():
    """Omega equals the corrected Eq 35 (row E, then Omega_2 of Eq 29) in every entry."""
    omega, expected = seed().omega, eq35()
    for i in range(4):
        for j in range(4):
            assert zero(omega[i, j] - expected[i, j]), (i, j, omega[i, j])


def test_lambda_solved_is_eq31():
    """The unique skew condition gives lambda = gamma_c Kbar_q**2/(K_sp A_p**2)."""
    fc = seed()
    assert set(fc.gains) == {LAM} and zero(fc.gains[LAM] - EQ31)
    assert [(r, c) for r, c, _ in fc.conditions] == [("E", "x_v")]


def test_psi_omega_psi_vanishes():
    """psi^T Omega psi simplifies to 0 with the gains, for any vbar."""
    fc = seed()
    psi = sp.Matrix(fc.psi)
    assert zero((psi.T * fc.omega * psi)[0, 0])
    assert fc.lossless and fc.identity == 0 and is_skew_symmetric(fc.omega)


def test_master_command_at_zero_error_is_eq27():
    """F_q at E = 0, vbar = fdot is Eq 27 (K_q/(rho A))[-(K_sp A_p al x_v + al A_p A P_L)/Kb]."""
    eq27 = KQ / (RHO * A) * (-(KSP * AP / KB) * AL * XV - (AL * AP / KB) * A * PL)
    assert zero(seed().coordinated_master_command - eq27)


def test_slave_command_with_vbar_fdot_is_eq25():
    """With vbar = fdot the slave row is the coordination law Eq 25 (lambda of Eq 31)."""
    assert zero(seed().static_slave_command - EQ25.subs(LAM, EQ31))


def test_flywheel_dynamics_is_row_four():
    """M_f fddot = (alpha A_p A P_L/(vbar Kbar_q)) qdot - (A P_L/vbar) x_v (Eq 29, row 3)."""
    expected = AL * AP * A * PL / (VB * KB) * QD - A * PL / VB * XV
    assert zero(seed().flywheel_dynamics - expected)
    assert zero(seed().flywheel_acceleration - expected / MF)


def test_flywheel_power_is_corrected_eq36():
    """kappa_f = A A_p P_L/Kbar_q, and fdot*M_f*fddot = kappa_f*dE/dt at vbar = fdot."""
    fc = seed()
    assert zero(fc.flywheel_power_coefficient - A * AP * PL / KB)
    power = FD * fc.flywheel_dynamics.subs(VB, FD)
    assert zero(power - A * AP * PL / KB * (AL * QD - KB * XV / AP))


def test_initial_speed_bound_is_corrected_eq37():
    """The minimal fdot(0) satisfies M_f(fdot0**2 - f_0**2)/2 = A A_p Pbar |E(0)|/a."""
    fc = seed()
    f_min = fc.minimal_initial_speed(error0=E0, upper={PL: PBAR}, lower={KB: ALOW})
    assert zero(MF * (f_min**2 - F0**2) / 2 - A * AP * PBAR * E0 / ALOW)
    assert zero(fc.kappa_bound(upper={PL: PBAR}, lower={KB: ALOW}) - A * AP * PBAR / ALOW)


def test_initial_speed_bound_needs_the_right_bound():
    """A divisor bounded only from above (not below) is a SynthesisError naming it."""
    with pytest.raises(SynthesisError, match="lower bound of \\|Kbar_q\\|"):
        seed().kappa_bound(upper={PL: PBAR, KB: ALOW})


def test_haptic_dynamics_is_corrected_eq41():
    """M_q qddot = -(al**2 K_q K_sp A_p**2/(rho A Kb**2)) qdot - (al K_q/(rho Kb)) F_env + T_q."""
    h = seed().haptic_dynamics(load={PL: FENV / AP}, inertia=MQ, operator_force=TQ)
    b41 = AL**2 * KQ * KSP * AP**2 / (RHO * A * KB**2)
    assert zero(h.damping - b41)
    assert zero(h.force + AL * KQ / (RHO * KB) * FENV)
    assert zero(h.rhs - (-b41 * QD - AL * KQ / (RHO * KB) * FENV + TQ))
    assert h.equation.lhs == MQ * h.acceleration


@pytest.mark.parametrize("speed, expected", [
    (0, F0), (F0 / 2, F0), (-F0 / 2, -F0), (2 * F0, 2 * F0), (-2 * F0, -2 * F0)])
def test_saturation_piecewise(speed, expected):
    """vbar = fdot if |fdot| > f_0 else sgn(fdot) f_0, with sgn(0) = +1 (Eq 30)."""
    assert seed().saturation.subs(FD, speed) == expected


def test_numeric_power_balance_at_random_points():
    """At seeded random points psi^T Omega psi = 0 and dW_c/dt + sum c_i F_i v_i = 0 (laws)."""
    fc = seed()
    rng = random.Random(20261213)
    positive = [AL, KSP, AP, KB, A, GC, KQ, RHO, MF]
    real = [E, QD, XV, FD, PL, VB]
    psi = sp.Matrix(fc.psi)
    for _ in range(5):
        point = {s: sp.Float(rng.uniform(0.1, 3.0)) for s in positive}
        point.update({s: sp.Float(rng.uniform(-2.0, 2.0)) for s in real})
        quad = (psi.T * fc.omega * psi)[0, 0].xreplace(point)
        edot = (AL * QD - KB * XV / AP).xreplace(point)
        fq, fx = fc.master_command.xreplace(point), fc.slave_command.xreplace(point)
        fddot = fc.flywheel_acceleration.xreplace(point)
        wdot = GC.xreplace(point) * point[E] * edot + MF.xreplace(point) * point[FD] * fddot
        supply = (RHO * A / KQ).xreplace(point) * fq * point[QD] + fx * point[XV]
        scale = abs(float(wdot)) + abs(float(supply)) + 1.0
        assert abs(float(quad)) < 1e-9 * scale
        assert abs(float(wdot + supply)) < 1e-9 * scale


def test_to_dict_is_json_and_describe_names_the_ports():
    """to_dict() serialises to JSON; describe() shows both commands and the identity."""
    fc = seed()
    data = json.loads(json.dumps(fc.to_dict()))
    assert data["lossless"] is True and data["psi"] == ["E", "qdot", "x_v", "fdot"]
    text = fc.describe()
    assert "F_q =" in text and "F_x =" in text and "lossless" in text


# -- a non-seed two-port ------------------------------------------------------------------------


def test_non_seed_two_port_is_skew():
    """DC-motor master, velocity-source slave: Omega is skew with k_e = Gamma g/h."""
    fc = motor_case(MOTOR_LAW)
    assert fc.lossless and is_skew_symmetric(fc.omega)
    assert zero(fc.gains[KE] - GAM * G_ / H_)
    assert zero(fc.omega[3, 1] + H_ * C_ * LOAD * K_ / (-G_ * SAT))
    assert zero(fc.flywheel_power_coefficient - H_ * C_ * LOAD / G_)
    psi = sp.Matrix(fc.psi)
    assert zero((psi.T * fc.omega * psi)[0, 0])


def test_non_seed_static_laws():
    """Non-seed: at vbar = fdot the slave command is its law; at E = 0 the master's is derived."""
    fc = motor_case(MOTOR_LAW)
    assert zero(fc.static_slave_command - MOTOR_LAW.subs(KE, GAM * G_ / H_))
    expected = (-H_ * KP * V_ - H_ * C_ * LOAD * K_ / G_) / R_
    assert zero(fc.coordinated_master_command - expected)


def test_slave_damping_is_accepted_when_allowed():
    """A slave term -d v gives Omega(v, v) = -h d <= 0 and psi^T Omega psi = -h d v**2."""
    fc = motor_case(MOTOR_LAW - D_ * V_, allow_dissipation=True)
    assert not fc.lossless and zero(fc.identity + H_ * D_ * V_**2)
    assert fc.dissipation_reason


def test_slave_damping_is_refused_by_default():
    """Without allow_dissipation a slave velocity term is an unsolved skew condition."""
    with pytest.raises(SynthesisError, match=r"\(v, v\).*allow_dissipation"):
        motor_case(MOTOR_LAW - D_ * V_)


def test_slave_antidamping_is_refused():
    """A slave term +d v (Omega(v, v) > 0) is not passive even with allow_dissipation."""
    with pytest.raises(SynthesisError, match="not shown to be <= 0"):
        motor_case(MOTOR_LAW + D_ * V_, allow_dissipation=True)


# -- errors ------------------------------------------------------------------------------------


def test_nonlinear_error_rate_is_refused():
    """An error rate quadratic in a velocity is a SynthesisError naming error_rate."""
    with pytest.raises(SynthesisError, match="error_rate .* not linear.*coefficient of w"):
        motor_case(MOTOR_LAW, error_rate=K_ * W_**2 - G_ * V_)


def test_error_rate_with_other_terms_is_refused():
    """An error rate with a term free of the port velocities is refused."""
    with pytest.raises(SynthesisError, match="term free of the velocities: W"):
        motor_case(MOTOR_LAW, error_rate=K_ * W_ - G_ * V_ + LOAD)


def test_gain_that_cannot_make_omega_skew():
    """A free gain absent from the failing entry gives a SynthesisError naming the entry."""
    with pytest.raises(SynthesisError, match=r"no solution .*k_p.*\(e, v\)"):
        motor_case(C_ * LOAD + 3 * ERR + KP * W_, gains=(KP,))


def test_law_with_error_squared_is_refused():
    """A slave law with an E**2 term is not linear: SynthesisError naming E."""
    with pytest.raises(SynthesisError, match="slave law .* coefficient of e, .* depends on e"):
        motor_case(MOTOR_LAW + ERR**2)


def test_several_solutions_are_refused():
    """A gain entering squared (real, no sign) has two roots: SynthesisError."""
    kr = sp.Symbol("k_r", real=True)
    with pytest.raises(SynthesisError, match="several solutions"):
        motor_case(C_ * LOAD + kr**2 * ERR + KP * W_, gains=(kr,))


def test_undetermined_gain_is_refused():
    """A free gain no skew condition contains is reported as undetermined."""
    with pytest.raises(SynthesisError, match=r"\[k_p\] are not determined"):
        motor_case(MOTOR_LAW, gains=(KE, KP))


def test_master_with_law_is_refused():
    """The master's command is constructed: a given master law is an error naming the port."""
    with pytest.raises(SynthesisError, match="master port 'motor' has a law"):
        flywheel_controller(
            error=ERR, error_rate=K_ * W_ - G_ * V_,
            ports=[ControllerPort("motor", TAU, W_, R_, KP * W_),
                   ControllerPort("source", U, V_, H_, MOTOR_LAW)],
            master="motor", slave="source", storage_gain=GAM, flywheel_inertia=INER,
            flywheel_speed=SPIN, saturated_speed=SAT, threshold=THR, free_gains=(KE,))


def test_error_rate_without_slave_velocity_is_refused():
    """a_s = 0 leaves nowhere to charge the affine power: SynthesisError naming a_s."""
    with pytest.raises(SynthesisError, match="a_s = 0"):
        motor_case(MOTOR_LAW, error_rate=K_ * W_)
