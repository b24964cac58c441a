"""Energy tank / flywheel switching and the power amplification split (Eq 16, 17, 43–48)."""

import json
import random
from functools import cache

import pytest
import sympy

from synthesis.energy_tank import amplification_split, energy_tank
from synthesis.errors import SynthesisError

G1M, G3M, G1S, G3S = sympy.symbols("gamma_1m gamma_3m gamma_1s gamma_3s", positive=True)
FAM, FAS, U1M, U1S = sympy.symbols("F_am F_as u_1m u_1s", real=True)
FBAR, FTIL, VE1, VE2 = sympy.symbols("Fbar_d Ftilde_d V_E1 V_E2", real=True)
XF = sympy.Symbol("xdot_f", real=True)
FO, MF = sympy.symbols("f_o M_f", positive=True)


@cache
def _tank():
    return energy_tank(command_terms=[(G1M / G3M, FAM, U1M), (G1S / G3S, FAS, U1S)],
                       power_terms=[(FBAR, -VE1), (FTIL, -VE2)],
                       flywheel_speed=XF, threshold=FO, inertia=MF)


def _points(n, emergency, seed):
    """Seeded random rational points; the flywheel speed in [0, f_o) or [f_o, 3 f_o]."""
    rng = random.Random(seed)

    def rat(lo, hi):
        return sympy.Rational(rng.randint(int(lo * 100), int(hi * 100)), 100)

    pts = []
    for _ in range(n):
        fo = rat(0.1, 5)
        p = {G1M: rat(0.1, 3), G3M: rat(0.1, 3), G1S: rat(0.1, 3), G3S: rat(0.1, 3),
             FAM: rat(-50, 50), FAS: rat(-50, 50), U1M: rat(-5, 5), U1S: rat(-5, 5),
             FBAR: rat(-50, 50), FTIL: rat(-50, 50), VE1: rat(-2, 2), VE2: rat(-2, 2),
             FO: fo, MF: rat(0.1, 10)}
        p[XF] = fo * rat(0, 0.99) if emergency else fo * rat(1, 3)
        pts.append(p)
    return pts


def test_port_power_is_pc():
    """P_c = sum (gamma_1/gamma_3) F_a u_1 - Fbar_d V_E1 - Ftilde_d V_E2."""
    pc = G1M / G3M * FAM * U1M + G1S / G3S * FAS * U1S - FBAR * VE1 - FTIL * VE2
    assert sympy.simplify(_tank().port_power - pc) == 0


def test_regular_torque_cancels_power():
    """Regular mode: T_f = -P_c/xdot_f, so P_c + T_f xdot_f = 0 identically."""
    t = _tank()
    assert sympy.simplify(t.regular_torque + t.port_power / XF) == 0
    assert sympy.simplify(t.port_power + t.regular_torque * XF) == 0


def test_emergency_torque_and_integrand():
    """Emergency: T_f = sum w F_a^2 / f_o and integrand (xdot_f/f_o - 1) sum w F_a^2."""
    t = _tank()
    s = G1M / G3M * FAM**2 + G1S / G3S * FAS**2
    assert sympy.simplify(t.emergency_torque - s / FO) == 0
    assert sympy.simplify(t.emergency_integrand - (XF / FO - 1) * s) == 0


def test_proof_objects_hold():
    """Every sign proof holds; the emergency proof uses the mode's condition."""
    t = _tank()
    assert all(p.holds for p in t.proofs)
    emergency = next(p for p in t.proofs if "P_c + T_f*xdot_f <= 0" in p.statement)
    assert "emergency mode" in emergency.reason


def test_applied_commands_switch():
    """Emergency commands are -F_a and zero efforts; regular ones pass through."""
    t = _tank()
    slow, fast = {XF: FO / 2}, {XF: 2 * FO}
    assert [c.subs(slow) for c in t.applied_commands] == [-FAM, -FAS]
    assert [c.subs(fast) for c in t.applied_commands] == [U1M, U1S]
    assert [e.subs(slow) for e in t.applied_efforts] == [0, 0]
    assert [e.subs(fast) for e in t.applied_efforts] == [FBAR, FTIL]


def test_regular_integrand_numeric_zero():
    """At seeded points with xdot_f >= f_o: applied P_c + T_f xdot_f is exactly 0."""
    t = _tank()
    for p in _points(25, emergency=False, seed=1):
        value = (t.applied_port_power + t.torque * XF).xreplace(p)
        assert value == 0
        assert t.integrand.xreplace(p) == 0


def test_emergency_integrand_numeric_nonpositive():
    """At seeded points with 0 <= xdot_f < f_o: T_f >= 0 and the integrand <= 0."""
    t = _tank()
    for p in _points(25, emergency=True, seed=2):
        integrand = (t.applied_port_power + t.torque * XF).xreplace(p)
        assert t.torque.xreplace(p) >= 0
        assert integrand <= 0
        assert integrand == t.integrand.xreplace(p)


def test_bound_and_d0():
    """The bound is -W_t(0) - M_f xdot_f(0)^2/2 and d0^2 = M_f xdot_f(0)^2/2."""
    x0, w0 = sympy.symbols("x0 W0", real=True)
    t = energy_tank(command_terms=[(G1M / G3M, FAM, U1M)], flywheel_speed=XF, threshold=FO,
                    inertia=MF, initial_speed=x0, initial_energy=w0)
    assert t.d0_squared == MF * x0**2 / 2
    assert sympy.simplify(t.bound - (-w0 - MF * x0**2 / 2)) == 0
    assert t.storage == MF * XF**2 / 2


def test_weight_by_declared_fact():
    """A weight that is an undefined function is accepted with a declared fact."""
    ratio = sympy.Function("rho")(sympy.Symbol("x", real=True))
    t = energy_tank(command_terms=[(ratio, FAM, U1M)], flywheel_speed=XF, threshold=FO,
                    inertia=MF, facts=[sympy.Gt(ratio, 0)])
    assert all(p.holds for p in t.proofs)


def test_electrical_analogue():
    """Non-seed case: a converter's current command charging a supercapacitor tank."""
    g, i_c, i_cmd, v_bus, i_bus = sympy.symbols("g_conv i_c i_cmd v_bus i_bus", real=True)
    vc = sympy.Symbol("v_cap", real=True)
    v0, cap = sympy.symbols("v_min C_tank", positive=True)
    t = energy_tank(command_terms=[(g**2 + 1, i_c, i_cmd)], power_terms=[(v_bus, i_bus)],
                    flywheel_speed=vc, threshold=v0, inertia=cap)
    assert sympy.simplify(t.emergency_torque - (g**2 + 1) * i_c**2 / v0) == 0
    assert t.integrand.subs(vc, 2 * v0) == 0
    assert all(p.holds for p in t.proofs)


def test_to_dict_is_json():
    """to_dict is JSON-serialisable; describe shows the bound."""
    t = _tank()
    assert json.loads(json.dumps(t.to_dict()))["d0_squared"] == str(t.d0_squared)
    assert "integral of s_p >=" in t.describe()


def test_weight_not_shown_positive_rejected():
    """A weight with no sign information is named in the error."""
    w = sympy.Symbol("w_unknown", real=True)
    with pytest.raises(SynthesisError, match="weight w_unknown .* not shown positive"):
        energy_tank(command_terms=[(w, FAM, U1M)], flywheel_speed=XF, threshold=FO,
                    inertia=MF)


def test_threshold_not_positive_rejected():
    """f_o must be shown > 0."""
    with pytest.raises(SynthesisError, match="threshold f_o = f .* not shown > 0"):
        energy_tank(command_terms=[(G1M, FAM, U1M)], flywheel_speed=XF,
                    threshold=sympy.Symbol("f", real=True), inertia=MF)


def test_malformed_term_rejected():
    """A command term that is not a (weight, force, command) triple is rejected."""
    with pytest.raises(SynthesisError, match=r"command_terms\[0\]"):
        energy_tank(command_terms=[(G1M, FAM)], flywheel_speed=XF, threshold=FO, inertia=MF)


def test_amplification_split():
    """F_des = eta F_h = Fbar_d + Ftilde_d, Fbar_d = eta_1 F_h (Eq 16)."""
    fh, fem, fes, eta, eta1, xm, xs, xv = sympy.symbols(
        "F_h F_em F_es eta eta_1 xdot_m xdot_s xdot_v", real=True)
    a = amplification_split(F_h=fh, eta=eta, eta_1=eta1, F_em=fem, F_es=fes, x_m_dot=xm,
                            x_s_dot=xs, x_v_dot=xv)
    assert a.F_bar_d == eta1 * fh
    assert sympy.simplify(a.F_bar_d + a.F_tilde_d - eta * fh) == 0


def test_supply_rate_is_eq17():
    """s_p = ((eta_1+1)F_h + F_em) xdot_m + ((eta-eta_1)F_h + F_es) xdot_s (Eq 17)."""
    fh, fem, fes, eta, eta1, xm, xs, xv = sympy.symbols(
        "F_h F_em F_es eta eta_1 xdot_m xdot_s xdot_v", real=True)
    a = amplification_split(F_h=fh, eta=eta, eta_1=eta1, F_em=fem, F_es=fes, x_m_dot=xm,
                            x_s_dot=xs, x_v_dot=xv)
    eq17 = ((eta1 + 1) * fh + fem) * xm + ((eta - eta1) * fh + fes) * xs
    assert sympy.simplify(a.supply_rate - eq17) == 0


def test_split_feeds_tank():
    """The split's power terms give P_c's -Fbar_d V_E1 - Ftilde_d V_E2 in the tank."""
    fh, fem, fes, eta, eta1, xm, xs, xv = sympy.symbols(
        "F_h F_em F_es eta eta_1 xdot_m xdot_s xdot_v", real=True)
    a = amplification_split(F_h=fh, eta=eta, eta_1=eta1, F_em=fem, F_es=fes, x_m_dot=xm,
                            x_s_dot=xs, x_v_dot=xv)
    t = energy_tank(command_terms=[(G1M / G3M, FAM, U1M)], power_terms=a.power_terms,
                    flywheel_speed=XF, threshold=FO, inertia=MF)
    expected = (G1M / G3M * FAM * U1M - eta1 * fh * (xm - xv)
                - (eta - eta1) * fh * (xs - xv))
    assert sympy.simplify(t.port_power - expected) == 0
    # Eq 26 -> 28: the plant's non-actuator power is s_p - Fbar_d V_E1 - Ftilde_d V_E2.
    assert sympy.simplify(a.port_power - (a.supply_rate + t.port_power
                                          - G1M / G3M * FAM * U1M)) == 0
