"""Passification of a valve whose no-load gain depends on the spool's sign (single-rod, Remark 5).

On models/lever_single_rod_lift.toml (K_Q1 for x_v >= 0, K_Q2 for x_v < 0), on
variants of it written here, and on the constant-gain servo_valve_ram. Each
derivation is cached: results are frozen, and one derivation costs seconds.
"""

import functools
import json
from pathlib import Path

import pytest
import sympy as sp

from bondgraph import load_model, loads_model
from synthesis import SynthesisError, synthesize
from synthesis.passification import passify_valve
from synthesis.passification_signed import SignedPassifiedValve, passify_signed_valve
from synthesis.signs import is_zero

LEVER = (Path(__file__).resolve().parent.parent / "models" / "lever_single_rod_lift.toml")
LAW = '''flow = """where(x_v >= 0,
    K_Q1*x_v*where(P_L < P_s, sqrt(abs(1 - P_L/P_s)), -sqrt(abs(P_L/P_s - 1))),
    K_Q2*x_v*where(-r_A*P_L < P_s, sqrt(abs(1 + r_A*P_L/P_s)), -sqrt(abs(-r_A*P_L/P_s - 1))))"""'''
B, A = sp.symbols("B A", positive=True)
G2 = sp.Symbol("g_2", real=True, nonnegative=True)


def lever_text(law=None, *, rename_z=False, drop=()):
    """The lever model's text, with another valve law, the element z renamed, parameters dropped."""
    text = LEVER.read_text()
    assert LAW in text
    if law is not None:
        text = text.replace(LAW, f'flow = "{law}"')
    lines = text.split("\n")
    text = "\n".join(ln for ln in lines if not any(ln.startswith(f"{d} = ") for d in drop))
    if rename_z:
        text = text.replace("[elements.z]", "[elements.x_cyl]").replace(
            'expr = "z"', 'expr = "x_cyl"').replace('"k_y*y - z"', '"k_y*y - x_cyl"')
    return text


def lever_model(law=None, *, rename_z=False, drop=()):
    return loads_model(lever_text(law, rename_z=rename_z, drop=drop),
                       source="lever_variant.toml")


@functools.cache
def lever(k_bar=None):
    """The lever's valve with symbolic B, A, gamma_v = B/(4 eps), g2 = 0 (cached, frozen)."""
    return passify_valve(load_model("lever_single_rod_lift"), valve="valve", B="B", A="A",
                         gamma_v="critical", K_bar=k_bar)


@functools.cache
def lever_robust():
    """The lever's valve with symbolic B, A, gamma_v and g2 (cached)."""
    return passify_valve(load_model("lever_single_rod_lift"), valve="valve", B="B", A="A",
                         gamma_v="gamma_v", g2="g_2")


def params():
    return {p.name: p.symbol for p in load_model("lever_single_rod_lift").parameters}


def branch_symbols(pv):
    return sp.Symbol(pv.x_v.name, positive=True), sp.Symbol(pv.x_v.name, negative=True)


# -- the gains ---------------------------------------------------------------------------------


def test_lever_is_accepted_with_its_two_branch_gains():
    """passify_valve now accepts the lever: kappa = K_Q1 on x_v >= 0, K_Q2 on x_v < 0."""
    pv, p = lever(), params()
    assert isinstance(pv, SignedPassifiedValve) and pv.holds
    assert pv.branch_gains == (p["K_Q1"], p["K_Q2"])
    xp, xn = branch_symbols(pv)
    assert pv.K_q.xreplace({pv.x_v: xp}) == p["K_Q1"]
    assert pv.K_q.xreplace({pv.x_v: xn}) == p["K_Q2"]
    assert pv.K_q.xreplace({pv.x_v: 0}) == p["K_Q1"]


def test_default_reference_gain_is_the_larger_branch_gain():
    """K_bar defaults to K_Q1, larger than K_Q2 at the model's values (A_2 < A_1)."""
    pv = lever()
    assert pv.K_bar == params()["K_Q1"]
    assert "parameter values" in pv.K_bar_reason


def test_constant_gain_valve_keeps_its_fields():
    """A constant-gain valve's result records branch_gains (K_q, K_q) and K_bar = K_q."""
    pv = passify_valve(load_model("servo_valve_ram"), valve="servo", B="B", A="A",
                       gamma_v="gamma_v")
    assert not isinstance(pv, SignedPassifiedValve)
    assert pv.branch_gains == (pv.K_q, pv.K_q) and pv.K_bar == pv.K_q


# -- reduction to Theorem 1 --------------------------------------------------------------------


def test_equal_gains_reduce_to_theorem1():
    """With K_Q1 = K_Q2 the signed u, W_v and rate identity are today's Theorem 1 exactly."""
    p = params()
    law = LAW.split('"""')[1].replace("K_Q2*x_v", "K_Q1*x_v").replace("\n", " ")
    model = lever_model(law, rename_z=True, drop=("K_Q2",))
    today = passify_valve(model, valve="valve", B="B", A="A", gamma_v="critical")
    assert not isinstance(today, SignedPassifiedValve)
    signed, same = lever(), {p["K_Q2"]: p["K_Q1"], lever().z: today.z}
    for a, b in ((signed.law, today.law), (signed.storage.expr, today.storage.expr),
                 (signed.rate, today.rate), (signed.K_sp, today.K_sp)):
        assert sp.simplify(a.xreplace(same) - b) == 0


def test_constant_gain_through_the_signed_entry_is_theorem1():
    """passify_signed_valve on a constant-gain valve gives Theorem 1's law, storage, Eq 21, 22."""
    g = load_model("servo_valve_ram")
    kw = dict(valve="servo", B="B", A="A", gamma_v="gamma_v")
    signed, today = passify_signed_valve(g, **kw), passify_valve(g, **kw)
    assert signed.K_bar == today.K_q and signed.K_q == today.K_q
    for a, b in ((signed.law, today.law), (signed.storage.expr, today.storage.expr),
                 (signed.rate, today.rate), (signed.K_sp, today.K_sp),
                 (signed.transfer_function, today.transfer_function),
                 (signed.critical_gamma_v, today.critical_gamma_v)):
        assert sp.simplify(a - b) == 0
    assert signed.holds and signed.branch_damping == ("undetermined", "undetermined")


# -- the law, the storage, the rate ------------------------------------------------------------


@pytest.mark.slow
def test_law_is_generalised_eq17():
    """u = -B xv_dot - A P_L - gamma_v B (kappa/K_bar) x_v + (eps/B)(w_hat_dot - g2 sgn z) + F_x."""
    pv, p = lever_robust(), params()
    eps, kappa = p["m_sp"], sp.Piecewise((p["K_Q1"], pv.x_v >= 0), (p["K_Q2"], True))
    z = pv.xv_dot - (pv.F_x - A * pv.P_L) / B
    u = (-B * pv.xv_dot - A * pv.P_L - pv.gamma_v * B * kappa / p["K_Q1"] * pv.x_v
         + (eps / B) * (pv.w_hat_dot - G2 * sp.sign(z)) + pv.F_x)
    assert sp.simplify(pv.law - u) == 0 and pv.source_value == pv.law


def test_rate_identity_is_exact_on_both_branches():
    """On x_v > 0 and x_v < 0, dW_v/dt along the closed loop is the brief's identity exactly."""
    pv, p = lever(), params()
    eps, kbar, gv = p["m_sp"], pv.K_bar, pv.gamma_v
    for xb, kb in zip(branch_symbols(pv), pv.branch_gains):
        on = {pv.system.states[0]: xb, pv.x_v: xb}
        rhs = pv.robust_system.rhs.xreplace(on)
        w = pv.storage.expr.xreplace({pv.xv_dot: pv.velocity}).xreplace(on)
        states = (xb,) + pv.robust_system.states[1:]
        wdot = sum(sp.diff(w, x) * f for x, f in zip(states, rhs))
        wdot = wdot.xreplace({pv.p_spool: eps * (pv.z + (pv.F_x - A * pv.P_L) / B)})
        q = pv.flow.xreplace(on)
        s = kb / A * pv.F_x * xb - pv.P_L * q
        expected = (s - kbar * B / (A * gv) * pv.z**2 - (kb * xb - q) * pv.P_L
                    + kbar * eps / (A * B * gv) * sp.Abs(pv.z) * sp.sign(pv.z) * pv.Delta)
        assert is_zero(wdot - expected)
        assert is_zero(pv.rate.xreplace(on) - expected)


def test_storage_is_continuous_and_c1_at_zero_spool_position():
    """For z != 0, W_v and dW_v/dx_v have equal limits from x_v > 0 and x_v < 0."""
    pv = lever()
    z = sp.Symbol("zeta", positive=True)
    w = pv.storage.expr.xreplace({pv.xv_dot: z + (pv.F_x - A * pv.P_L) / B})
    for f in (w, sp.diff(w, pv.x_v)):
        right, left = sp.limit(f, pv.x_v, 0, "+"), sp.limit(f, pv.x_v, 0, "-")
        assert sp.simplify(right - left) == 0
    assert sp.simplify(sp.limit(w, pv.x_v, 0, "+") - pv.K_bar * params()["m_sp"] * z**2
                       / (2 * A * pv.gamma_v)) == 0


def test_kt_nonnegative_is_proven_on_each_branch():
    """K_t P_L**2 = (kappa_b x_v - Q_L) P_L >= 0 is shown by nonincreasing_fact per branch."""
    pv = lever()
    for br, xb, kb in zip(pv.branches, branch_symbols(pv), pv.branch_gains):
        assert br.kt_fact is not None and "nonincreasing" in br.kt_fact.reason
        q = pv.flow.xreplace({pv.x_v: xb})
        assert is_zero(br.kt_fact.expr - pv.P_L * (kb * xb - q))
    assert pv.kt_fact is not None and "x_v < 0" in pv.kt_fact.reason


def test_certificates_hold_per_branch_and_on_the_glued_loop():
    """Both branches and the glued closed loop are certified with an ideal estimate."""
    pv = lever()
    for res in [pv.certificate] + [br.certificate for br in pv.branches]:
        assert res.holds and res.certificate.recheck()
    assert pv.robust_certificate is None
    assert sp.simplify(pv.certificate.certificate.R[0, 0] - pv.K_bar * B / (A * pv.gamma_v)) == 0


@pytest.mark.slow
def test_robust_certificates_hold_per_branch_and_on_the_glued_loop():
    """With Delta free and g2 >= sgn(z) Delta (Eq 18), every certificate holds."""
    pv = lever_robust()
    for res in [pv.certificate, pv.robust_certificate] + [
            r for br in pv.branches for r in (br.certificate, br.robust_certificate)]:
        assert res.holds and res.certificate.recheck()
    assert pv.certificate.certificate.R == sp.Matrix([[pv.K_bar * B / (A * pv.gamma_v)]])


# -- frequency domain --------------------------------------------------------------------------


def test_low_frequency_relation_per_branch():
    """K_sp = gamma_v B kappa/K_bar, the DC gain of each branch's Eq 21, and z = -K_sp x_v/B."""
    pv = lever()
    for br, xb, kb in zip(pv.branches, branch_symbols(pv), pv.branch_gains):
        k_sp = pv.gamma_v * B * kb / pv.K_bar
        assert sp.simplify(pv.K_sp.xreplace({pv.x_v: xb}) - k_sp) == 0
        assert sp.cancel(br.transfer_function.xreplace({br.s: 0}) - 1 / k_sp) == 0
    assert sp.simplify(pv.steady_z + pv.K_sp * pv.x_v / B) == 0


def test_critical_damping_holds_on_the_reference_branch_only():
    """gamma_v = B/(4 eps) is critical where kappa = K_bar = K_Q1, overdamped where kappa = K_Q2."""
    pv, eps = lever(), params()["m_sp"]
    assert pv.branch_damping == ("critical", "overdamped")
    s = pv.s
    assert sp.cancel(pv.branches[0].transfer_function
                     - (s + B / eps) / (B * (s + B / (2 * eps))**2)) == 0
    assert sp.simplify(pv.critical_gamma_v - B / (4 * eps)) == 0
    assert "overdamped" in pv.describe()


@pytest.mark.slow
def test_a_smaller_reference_gain_underdamps_the_other_branch():
    """K_bar = K_Q2 < K_Q1: the x_v > 0 branch is underdamped, the x_v < 0 branch critical."""
    pv = lever("K_Q2")
    assert pv.K_bar == params()["K_Q2"] and pv.K_bar_reason == "given"
    assert pv.branch_damping == ("underdamped", "critical") and pv.holds


# -- refusals ----------------------------------------------------------------------------------


def test_gain_that_depends_on_the_spool_magnitude_is_refused():
    """Q_L = K_Q1 x_v (1 + x_v) at P_L = 0 on x_v > 0 is not piecewise constant in sgn(x_v)."""
    g = lever_model("where(x_v >= 0, K_Q1*x_v*(1 + x_v)*(1 - P_L/P_s), K_Q2*x_v*(1 + r_A*P_L/P_s))")
    with pytest.raises(SynthesisError, match="MSf:valve.*x_v > 0.*not K\\*x_v"):
        passify_valve(g, valve="valve", B=1, A=1, gamma_v=1)


def test_gain_negative_on_one_branch_is_refused():
    """A no-load gain -K_Q2 on x_v < 0 is refused, naming the valve and the branch."""
    g = lever_model("where(x_v >= 0, K_Q1*x_v*(1 - P_L/P_s), -K_Q2*x_v*(1 + r_A*P_L/P_s))")
    with pytest.raises(SynthesisError, match="MSf:valve.*x_v < 0.*not shown positive"):
        passify_valve(g, valve="valve", B=1, A=1, gamma_v=1)


def test_law_that_jumps_at_zero_spool_position_is_refused():
    """Branches that do not meet at x_v = 0 (a leakage on one side only) are refused."""
    g = lever_model("where(x_v >= 0, K_Q1*x_v*(1 - P_L/P_s), K_Q2*x_v - K_Q2*r_A*P_L/P_s)")
    with pytest.raises(SynthesisError, match="MSf:valve.*jumps at x_v = 0"):
        passify_valve(g, valve="valve", B=1, A=1, gamma_v=1)


def test_reference_gain_that_is_not_positive_is_refused():
    """K_bar must be shown positive."""
    with pytest.raises(SynthesisError, match="reference gain K_bar"):
        passify_valve(load_model("lever_single_rod_lift"), valve="valve", B=1, A=1,
                      gamma_v=1, K_bar=sp.Symbol("k", real=True))


# -- result object and the pipeline -----------------------------------------------------------


def test_describe_and_to_dict():
    """describe() shows both branches' verdicts; to_dict() is JSON-serialisable."""
    pv = lever()
    text = pv.describe()
    for key in ("branch x_v > 0", "branch x_v < 0", "K_bar = K_Q1", "continuity at x_v = 0",
                "glued closed loop, ideal estimate: passive"):
        assert key in text
    d = json.loads(json.dumps(pv.to_dict()))
    assert d["branch_gains"] == ["K_Q1", "K_Q2"] and d["holds"] is True
    assert [b["certificate"]["holds"] for b in d["branches"]] == [True, True]


OBJECTIVE_PARAMETERS = '''b_s = { value = 0.9, unit = "N*s/m", assume = ["positive"] }
g_s = { value = "b_s/(4*m_sp)", unit = "1/s", assume = ["positive"] }
a_p = { value = 2.0e-10, unit = "m^2", assume = ["positive"] }
c_E = { value = 5.0e-4, unit = "N*s/m", assume = ["positive"] }
J_f = { value = 1.0e-6, unit = "kg*m^2", assume = ["positive"] }
w_0 = { value = 1.0, unit = "rad/s", assume = ["positive"] }
P_max = { value = 1.0e7, unit = "Pa", assume = ["positive"] }
'''
OBJECTIVE = '''
[control]
sample_rate = 1000.0
measured = ["y", "v_y", "x_v", "v_v", "z", "P_L"]
supply = "s_lift"
steps = ["passify", "track", "passive"]

[control.passify]
procedure = "passify_valve"
valve = "valve"
B = "b_s"
A = "a_p"
gamma_v = "g_s"
command = "F_v"

[control.track]
procedure = "coordination_law"
output = "E_lift"
inputs = ["F_v"]
gains = ["l_e"]

[control.passive]
procedure = "flywheel"
master_command = "F_motor"
storage_gain = "c_E"
inertia = "J_f"
threshold = "w_0"
free = ["l_e"]
bounds = { P_L = "P_max" }
margin = 1.5
initial_error = "1.0e-3"
'''


@pytest.mark.slow
def test_pipeline_passes_the_passify_step_and_stops_at_the_valve_coordination():
    """The first seed's steps on the lever: passify_valve succeeds, coordination_law refuses."""
    text = lever_text().replace("[parameters]\n", "[parameters]\n" + OBJECTIVE_PARAMETERS, 1)
    g = loads_model(text + OBJECTIVE, source="lever_control.toml")
    with pytest.raises(SynthesisError, match=r"\[control.track\].*does not split as a \+ c\*x_v"):
        synthesize(g)


def test_signed_spool_law_translates_to_casadi_on_both_branches():
    """codegen.translate gives the signed law's value on x_v > 0 and x_v < 0 (kappa switches)."""
    from codegen.translate import to_casadi

    law = lever().law
    symbols = sorted(law.free_symbols, key=str)
    f = to_casadi([law], [symbols], name="spool_law")
    base = {s: sp.Rational(k + 2, 7) for k, s in enumerate(symbols)}
    for xv in (sp.Rational(3, 1000), sp.Rational(-3, 1000)):
        point = {**base, lever().x_v: xv}
        want = float(law.xreplace(point))
        got = float(f([float(point[s]) for s in symbols]))
        assert got == pytest.approx(want, rel=1e-12)
