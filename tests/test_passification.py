"""The passification transform of a valve (Theorem 1 of the first seed, Eq 3-10, 17-22, 43/44).

On the first seed's model file, on non-seed valves written here (different
names, a laminar law, an MR valve) and on models that break a precondition.
Each derivation is cached: results are frozen, and one derivation costs seconds.
"""

import functools

import pytest
import sympy as sp

from bondgraph import load_model, loads_model
from bondgraph.parameters import parameter_values
from synthesis import SynthesisError
from synthesis.passification import PassifiedValve, passify_valve
from synthesis.signs import is_zero

B, A, GV = sp.symbols("B A gamma_v", positive=True)
G2 = sp.Symbol("g_2", real=True, nonnegative=True)


def equal(a, b):
    """Exact symbolic equality (the project's convention)."""
    return sp.simplify(sp.sympify(a) - sp.sympify(b)) == 0


@functools.cache
def seed(gamma_v="gamma_v", g2="g_2", b="B"):
    """The first seed's valve passified (cached; the result is frozen)."""
    return passify_valve(load_model("hydraulic_teleop_1dof"), valve="valve", B=b, A="A",
                         gamma_v=gamma_v, g2=g2)


def seed_params():
    g = load_model("hydraulic_teleop_1dof")
    return {p.name: p.symbol for p in g.parameters}


SERVO = '''
[model]
name = "laminar_servo"
description = "a laminar servo valve on a massless ram (not a seed)"
format = 1

[parameters]
K_v = { value = 0.2, unit = "m^2/s", assume = ["positive"] }
G_l = { value = 1.0e-11, unit = "m^3/(s*Pa)", assume = ["positive"] }
m_s = { value = 0.02, unit = "kg", assume = ["positive"] }
A_c = { value = 5.0e-4, unit = "m^2", assume = ["positive"] }

[elements.push]
kind = "Se"

[elements.slide]
kind = "1"

[elements.mass]
kind = "I"
flow = "p_mass/m_s"

[elements.pos]
kind = "Df"
at = "slide"
integrate = true
SPRING
[elements.servo]
kind = "MSf"
flow = "LAW"

[elements.node]
kind = "0"

[elements.P_load]
kind = "De"
at = "node"

[elements.ram]
kind = "TF"
ratio = "A_c"

[elements.ram_rate]
kind = "1"

[elements.load]
kind = "Se"

[[bonds]]
from = "push"
to = "slide"

[[bonds]]
from = "slide"
to = "mass"
SPRINGBOND
[[bonds]]
from = "servo"
to = "node"

[[bonds]]
from = "node"
to = "ram.1"

[[bonds]]
from = "ram.2"
to = "ram_rate"

[[bonds]]
from = "ram_rate"
to = "load"

[[signals]]
from = "pos"
to = "servo"

[[signals]]
from = "P_load"
to = "servo"
'''

SPRING = '''
[elements.centring]
kind = "C"
effort = "k_c*q_centring"
'''
SPRINGBOND = '''
[[bonds]]
from = "slide"
to = "centring"
'''


def servo_model(law="K_v*pos - G_l*P_load", *, spring=False, integrate=True):
    text = SERVO.replace("LAW", law)
    text = text.replace("SPRING\n", SPRING if spring else "")
    text = text.replace("SPRINGBOND\n", SPRINGBOND if spring else "")
    if spring:
        text = text.replace('[parameters]\n', '[parameters]\nk_c = { value = 10.0, '
                                              'assume = ["positive"] }\n')
    if not integrate:
        text = text.replace("integrate = true", "integrate = false")
    return loads_model(text)


@functools.cache
def servo(law="K_v*pos - G_l*P_load"):
    """The non-seed servo passified with numeric gains and a symbolic g2 (cached)."""
    return passify_valve(servo_model(law), valve="servo", B=sp.Rational(1, 2),
                         A=sp.Rational(1, 10**9), gamma_v="critical", g2="g_2")


# -- flow gains (Eq 4-7) ----------------------------------------------------------------------


def test_kq_of_the_seed_is_the_no_load_flow_gain():
    """K_q = dQ_L/dx_v at P_L = 0 is C_d w sqrt(P_s/rho_h) (Eq 5)."""
    pv, p = seed(), seed_params()
    assert equal(pv.expand(pv.K_q), p["C_d"] * p["w"] * sp.sqrt(p["P_s"] / p["rho_h"]))


def test_kt_of_the_seed_is_certified_nonnegative():
    """K_t >= 0 is proven from the law's monotonicity in P_L: K_t P_L**2 = (K_q x_v - Q_L) P_L."""
    pv = seed()
    assert pv.kt_fact is not None and pv.kt_reason == ""
    assert sp.expand(pv.kt_fact.expr - pv.P_L * (pv.K_q * pv.x_v - pv.flow)) == 0
    assert "nonincreasing" in pv.kt_fact.reason


def test_eq4_and_eq8_split_the_flow():
    """Q_L = K_q x_v - K_t P_L (Eq 4) and Q_L = Kbar_q x_v (Eq 8), branch by branch."""
    pv = seed()
    for (kt, c), (q, _), (kb, _) in zip(pv.K_t.args, pv.flow.args, pv.K_qbar.args):
        assert equal(pv.K_q * pv.x_v - kt * pv.P_L, q)
        assert equal(kb * pv.x_v, q)


def test_kqbar_at_no_load_is_kq():
    """Kbar_q(sgn x_v, 0) = K_q, and Kbar_q does not depend on |x_v| (Eq 7)."""
    pv = seed()
    assert equal(pv.K_qbar.xreplace({pv.P_L: 0}), pv.K_q)
    sg = sp.Symbol("sg", real=True)
    assert pv.x_v not in pv.K_qbar.xreplace({sp.sign(pv.x_v): sg}).free_symbols


# -- the control law, storage, supply (Eq 17, 19) ----------------------------------------------


def test_law_is_eq17():
    """u = -B xv_dot - A P_L - gamma_v B x_v + (eps/B)(w_hat_dot - g2 sgn z) + F_x (Eq 17)."""
    pv, eps = seed(), seed_params()["epsilon"]
    xv, vel, pl, fx, w = pv.x_v, pv.xv_dot, pv.P_L, pv.F_x, pv.w_hat_dot
    z = vel - (fx - A * pl) / B
    eq17 = -B * vel - A * pl - GV * B * xv + (eps / B) * (w - G2 * sp.sign(z)) + fx
    assert sp.simplify(pv.law - eq17) == 0
    assert pv.source_value == pv.law        # Se:u is bonded towards the spool


def test_storage_supply_and_power_scaling():
    """W_v = (K_q/A)[B x_v**2/2 + eps z**2/(2 gamma_v)], s = (K_q/A) F_x x_v - P_L Q_L."""
    pv, eps = seed(), seed_params()["epsilon"]
    kq = pv.K_q
    assert pv.power_scaling == kq / A
    assert sp.simplify(pv.storage.expr - (kq / A) * (B * pv.x_v**2 / 2
                                                     + eps * pv.z_expr**2 / (2 * GV))) == 0
    assert sp.expand(pv.supply.expr - ((kq / A) * pv.F_x * pv.x_v - pv.P_L * pv.flow)) == 0


def test_exact_rate_identity_along_the_closed_loop():
    """dW_v/dt = s - (K_qB/(A g_v))z**2 - K_t P_L**2 + (K_q eps/(A B g_v))|z|(sgn(z)Delta - g2)."""
    pv, eps = seed(), seed_params()["epsilon"]
    sysr = pv.robust_system
    w = pv.storage.expr.xreplace({pv.xv_dot: pv.velocity})
    wdot = sum(sp.diff(w, x) * f for x, f in zip(sysr.states, sysr.rhs))
    z = pv.z
    wdot_z = wdot.xreplace({pv.p_spool: eps * (z + (pv.F_x - A * pv.P_L) / B)})
    kq = pv.K_q
    expected = (pv.supply.expr - kq * B / (A * GV) * z**2 - pv.P_L * (kq * pv.x_v - pv.flow)
                + kq * eps / (A * B * GV) * sp.Abs(z) * (sp.sign(z) * pv.Delta - G2))
    assert is_zero(wdot_z - expected)
    assert is_zero(pv.rate - expected)


def test_closed_loop_z_dynamics():
    """eps zdot = -B z - gamma_v B x_v + (eps/B)(Delta - g2 sgn z) along the closed loop."""
    pv, eps = seed(), seed_params()["epsilon"]
    sysr = pv.robust_system
    zs = pv.z_expr.xreplace({pv.xv_dot: pv.velocity})
    zdot = sum(sp.diff(zs, x) * f for x, f in zip(sysr.states, sysr.rhs))
    back = {pv.p_spool: eps * (pv.z + (pv.F_x - A * pv.P_L) / B)}
    expected = -B * pv.z - GV * B * pv.x_v + (eps / B) * (pv.Delta - G2 * sp.sign(pv.z))
    assert is_zero(eps * zdot.xreplace(back) - expected)


# -- certificates ------------------------------------------------------------------------------


def test_certificate_holds_with_an_ideal_estimate():
    """The verifier certifies dW_v/dt <= s with R = K_q B/(A gamma_v) on psi = z and K_t P_L**2."""
    pv = seed()
    res = pv.certificate
    assert res.holds and res.certificate.recheck()
    assert res.certificate.R == sp.Matrix([[pv.K_q * B / (A * GV)]])
    assert any("nonincreasing" in t.reason for t in res.certificate.terms)


def test_certificate_holds_with_the_robustness_term():
    """With Delta free, the |z|(g2 - sgn(z) Delta) term is bounded by the fact Eq 18."""
    pv, eps = seed(), seed_params()["epsilon"]
    res = pv.robust_certificate
    assert res.holds and pv.holds
    robust = pv.K_q * eps / (A * B * GV) * sp.Abs(pv.z) * (G2 - sp.sign(pv.z) * pv.Delta)
    assert any(is_zero(t.expr - robust) for t in res.certificate.terms)
    assert any("Eq 18" in f.reason for f in res.certificate.facts)


def test_no_robust_certificate_without_g2():
    """With g2 = 0 there is no robustness term: only the ideal certificate is made."""
    pv = seed(gamma_v="critical", g2=0)
    assert pv.robust_certificate is None and pv.certificate.holds and pv.holds
    assert not pv.law.has(sp.sign)


# -- frequency domain (Eq 21, 22, 43/44) -------------------------------------------------------


def test_transfer_function_is_eq21():
    """x_v/(F_x - A P_L) = (s + B/eps)/(B[s(s + B/eps) + gamma_v B/eps]) (Eq 21)."""
    pv, eps = seed(), seed_params()["epsilon"]
    s = pv.s
    eq21 = (s + B / eps) / (B * (s * (s + B / eps) + GV * B / eps))
    assert sp.cancel(pv.transfer_function - eq21) == 0


def test_low_frequency_relation_is_eq22():
    """The DC gain is 1/(gamma_v B): F_x - A P_L = K_sp x_v with K_sp = gamma_v B (Eq 22)."""
    pv = seed()
    assert pv.K_sp == GV * B
    assert sp.cancel(pv.transfer_function.xreplace({pv.s: 0}) - 1 / (GV * B)) == 0
    assert pv.steady_z == -GV * pv.x_v          # Remark 4, corrected


def test_critical_damping():
    """gamma_v = B/(4 eps) zeroes the discriminant: double pole -B/(2 eps), B_w = B/(2 eps)."""
    eps = seed_params()["epsilon"]
    pv = seed()
    assert equal(pv.critical_gamma_v, B / (4 * eps))
    assert equal(pv.double_pole, -B / (2 * eps)) and equal(pv.bandwidth, B / (2 * eps))
    crit = seed(gamma_v="critical", g2=0)
    s = crit.s
    assert crit.gamma_v == B / (4 * eps)
    assert sp.cancel(crit.transfer_function - (s + B / eps) / (B * (s + B / (2 * eps))**2)) == 0
    assert equal(crit.K_sp, eps * crit.bandwidth**2) and equal(crit.critical_K_sp, crit.K_sp)


def test_seed_values_give_15_rad_per_s_and_11_25_n_per_m():
    """B = 1.5, eps = 0.05 (the model's value): B_w = 15 rad/s and K_sp = 11.25 N/m."""
    pv = seed(gamma_v="critical", g2=0, b=sp.Rational(3, 2))
    g = load_model("hydraulic_teleop_1dof")
    values = {g.parameter(k).symbol: v for k, v in parameter_values(g).items()}
    assert float(pv.bandwidth.xreplace(values)) == pytest.approx(15.0, rel=1e-12)
    assert float(pv.K_sp.xreplace(values)) == pytest.approx(11.25, rel=1e-12)
    assert float(pv.gamma_v.xreplace(values)) == pytest.approx(7.5, rel=1e-12)


def test_describe_shows_the_derivation():
    """describe() lists the law, the storage, the rate and both verdicts."""
    text = seed().describe()
    for key in ("u = ", "W_v = ", "dW_v/dt = ", "K_t >= 0", "ideal estimate: passive",
                "with g2 >= sgn(z)*Delta: passive"):
        assert key in text
    assert isinstance(seed(), PassifiedValve) and str(seed()) == text


# -- a model that is not a seed ----------------------------------------------------------------


def test_non_seed_laminar_servo_gets_its_own_gains_and_certificate():
    """Other names, Q = K_v pos - G_l P_load: K_q = K_v, K_t = G_l, certified."""
    pv = servo()
    g = servo_model()
    kv, gl, ms = (g.parameter(n).symbol for n in ("K_v", "G_l", "m_s"))
    assert (pv.spool, pv.spool_force, pv.spool_junction, pv.load_junction) == (
        "mass", "push", "slide", "node")
    assert pv.K_q == kv and sp.cancel(pv.K_t - gl) == 0 and pv.epsilon == ms
    assert pv.kt_fact is not None and pv.holds
    assert pv.certificate.certificate.recheck() and pv.robust_certificate.certificate.recheck()
    assert sp.cancel(pv.critical_gamma_v - sp.Rational(1, 2) / (4 * ms)) == 0


def test_non_seed_mr_valve():
    """An MR whose flow law is in its bond effort e: Q_L = -f into the junction, P_L = e."""
    text = SERVO.replace("SPRING\n", "").replace("SPRINGBOND\n", "")
    text = text.replace('kind = "MSf"\nflow = "LAW"', 'kind = "MR"\nflow = "G_l*e - K_v*pos"')
    text = text.replace('from = "servo"\nto = "node"', 'from = "node"\nto = "servo"')
    text = text.replace('[[signals]]\nfrom = "P_load"\nto = "servo"\n', "")
    g = loads_model(text)
    pv = passify_valve(g, valve="servo", B=1, A=1, gamma_v=1)
    kv, gl = g.parameter("K_v").symbol, g.parameter("G_l").symbol
    assert pv.K_q == kv and sp.cancel(pv.K_t - gl) == 0 and pv.certificate.holds


def test_gains_given_as_names_and_expressions():
    """A new name becomes a positive symbol; a string expression is parsed with the model's names."""
    g = servo_model()
    pv = passify_valve(g, valve="servo", B="B", A="A", gamma_v="B/(4*m_s)")
    assert pv.B == B and pv.A == A
    assert pv.gamma_v == B / (4 * g.parameter("m_s").symbol)
    assert equal(pv.gamma_v, pv.critical_gamma_v)


def test_a_signal_name_that_clashes_with_the_model_is_refused():
    """The command symbol may not reuse a model name."""
    with pytest.raises(SynthesisError, match="'K_v'.*already a name"):
        passify_valve(servo_model(), valve="servo", B=1, A=1, gamma_v=1, command="K_v")


# -- preconditions and negative cases ----------------------------------------------------------


def test_spool_that_is_not_an_integrated_detector_is_refused():
    """A non-integrated Df as spool position: SynthesisError naming the valve."""
    with pytest.raises(SynthesisError, match="MSf:servo.*spool-position"):
        passify_valve(servo_model(integrate=False), valve="servo", B=1, A=1, gamma_v=1)


def test_spool_junction_with_a_spring_is_refused():
    """A centring spring on the spool junction: the spool is not a bare mass + force."""
    with pytest.raises(SynthesisError, match="1:slide.*C:centring"):
        passify_valve(servo_model(spring=True), valve="servo", B=1, A=1, gamma_v=1)


def test_element_that_is_not_a_valve_is_refused():
    """Passifying an I element names it and says what a valve must be."""
    with pytest.raises(SynthesisError, match="I:mass is not a modulated flow source"):
        passify_valve(servo_model(), valve="mass", B=1, A=1, gamma_v=1)


def test_gain_that_is_not_positive_is_refused():
    """B must be shown positive."""
    with pytest.raises(SynthesisError, match="gain B"):
        passify_valve(servo_model(), valve="servo", B=sp.Symbol("b", real=True), A=1,
                      gamma_v=1)


def test_law_not_linear_at_no_load_is_refused():
    """A per-chamber edge law (supply edge for x_v >= 0, tank edge otherwise) is not K_q x_v at P = 0."""
    g = servo_model("where(pos >= 0, K_v*pos*sqrt(abs(G_l*1e11 - P_load)), "
                    "K_v*pos*sqrt(abs(P_load)))")
    with pytest.raises(SynthesisError, match="MSf:servo.*not linear"):
        passify_valve(g, valve="servo", B=1, A=1, gamma_v=1)


def test_valve_without_an_integrated_spool_position_is_refused():
    """The backhoe's first-order spools have no mass: its valves are refused, naming the missing signal."""
    g = load_model("backhoe_2dof")
    with pytest.raises(SynthesisError, match="MSf:valve_cap1: no spool-position signal"):
        passify_valve(g, valve="valve_cap1", B=1, A=1, gamma_v=1)


def test_flow_increasing_in_the_load_pressure_gets_a_counterexample():
    """Q = K_v pos + G_l P_load (K_t < 0): K_t >= 0 not shown; a counterexample, no certificate."""
    pv = servo("K_v*pos + G_l*P_load")
    assert pv.kt_fact is None and "not shown nonincreasing" in pv.kt_reason
    assert pv.certificate.holds is False and pv.certificate.certificate is None
    assert pv.certificate.counterexample.value > 0 and pv.certificate.counterexample.recheck()
    assert not pv.holds
    assert "NOT passive" in pv.describe()
