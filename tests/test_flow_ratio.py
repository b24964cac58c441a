"""The single-rod valve's flow-ratio load-flow law (Remark 5 of the first seed, Eq 3-7 of the backhoe).

The derivation (synthesis/flow_ratio.py) is compared exactly with SEED_MATH's
corrected Eq 5/6, numerically with an independent solution of the two orifice
equations, and with the law the non-seed model lever_single_rod_lift declares.
"""

import functools
import math
import random

import pytest
import sympy

from bondgraph import load_model
from bondgraph.parameters import parameter_values
from synthesis import SynthesisError
from synthesis.flow_ratio import flow_ratio_valve

A1, A2, KV, PS = sympy.symbols("A_1 A_2 K_v P_s", positive=True)


@functools.cache
def valve():
    return flow_ratio_valve(A1, A2, KV, PS)


def test_K_Q_is_corrected_eq_5_on_both_branches():
    """K_Q = K_v sqrt(A_s P_s/(A_1^3 + A_2^3)), A_s = A_1 (x_v >= 0) or A_2 (x_v < 0)."""
    v = valve()
    for k, As in enumerate((A1, A2)):
        assert v.A_s[k] == As
        assert sympy.simplify(v.K_Q[k] - KV * sympy.sqrt(As * PS / (A1**3 + A2**3))) == 0


def test_K_T_is_eq_6():
    """K_T = (K_Q x_v/F_L)(1 - sqrt(1 - sgn(x_v) F_L/(A_s P_s))) on each branch."""
    v = valve()
    x, F = v.x_v, v.F_L
    for k, sgn in enumerate((1, -1)):
        expected = v.K_Q[k] * x / F * (1 - sympy.sqrt(1 - sgn * F / (v.A_s[k] * PS)))
        assert sympy.simplify(v.K_T[k] - expected) == 0


def _orifice_flow(a1, a2, kv, ps, xv, p1):
    """Independent: from a cap pressure p1, the rod pressure by the flow ratio, F_L and Q_1."""
    if xv >= 0:
        p2 = (a2 / a1) ** 2 * (ps - p1)          # sqrt(p2)/sqrt(ps - p1) = a2/a1
        q1 = kv * xv * math.sqrt(ps - p1)
        q2 = kv * xv * math.sqrt(p2)
    else:
        p2 = ps - (a2 / a1) ** 2 * p1            # sqrt(p1)/sqrt(ps - p2) = a1/a2
        q1 = kv * xv * math.sqrt(p1)
        q2 = kv * xv * math.sqrt(ps - p2)
    assert abs(q2 / q1 - a2 / a1) < 1e-12
    return a1 * p1 - a2 * p2, q1


def test_flow_matches_an_independent_solution_of_the_orifices():
    """At 200 seeded points on both branches, Q_1(x_v, F_L) equals the orifices' own flow."""
    v = valve()
    rng = random.Random(7)
    a1, a2, kv, ps = 1.963e-3, 1.347e-3, 2.0e-4, 1.6e7
    vals = {A1: a1, A2: a2, KV: kv, PS: ps}
    laws = [sympy.lambdify([v.x_v, v.F_L], f.xreplace(vals), "math") for f in v.flow]
    for _ in range(200):
        xv = rng.uniform(-1e-3, 1e-3)
        p1 = rng.uniform(0.01, 0.99) * ps
        F, q1 = _orifice_flow(a1, a2, kv, ps, xv, p1)
        q = laws[0 if xv >= 0 else 1](xv, F)
        assert abs(q - q1) <= 1e-12 * abs(q1)


def test_K_T_is_nonnegative_in_the_normal_range():
    """K_T >= 0 wherever the root is real (a conductance, Eq 7), on a grid of both branches."""
    v = valve()
    vals = {A1: 1.963e-3, A2: 1.347e-3, KV: 2.0e-4, PS: 1.6e7}
    for k, sgn in enumerate((1, -1)):
        kt = sympy.lambdify([v.x_v, v.F_L], v.K_T[k].xreplace(vals), "math")
        As = float(v.A_s[k].xreplace(vals))
        for i in range(1, 40):
            F = sgn * (i / 20.0 - 1.0) * As * 1.6e7 * 0.999
            if F == 0:
                continue
            assert kt(sgn * 5e-4, F) >= 0


def test_the_single_rod_model_declares_the_derived_law():
    """lever_single_rod_lift's valve flow equals the derivation's Q_1(x_v, P_L) in the normal range."""
    g = load_model("lever_single_rod_lift")
    values = parameter_values(g)
    law = g.element("valve").flow.value
    syms = {s.name: s for s in law.free_symbols}
    v = valve()
    derived = v.load_flow.xreplace({A1: values["A_1"], A2: values["A_2"], KV: values["K_v"],
                                    PS: values["P_s"]})
    params = {s: values[n] for n, s in syms.items() if n in values}
    rng = random.Random(3)
    for _ in range(100):
        xv = rng.uniform(-5e-4, 5e-4)
        pl = rng.uniform(-0.9, 0.9) * values["P_s"] * (1.0 if xv >= 0 else values["A_2"]
                                                      / values["A_1"])
        here = float(law.xreplace(params).xreplace({syms["x_v"]: xv, syms["P_L"]: pl}))
        there = float(derived.xreplace({v.x_v: xv, v.P_L: pl}))
        assert abs(here - there) <= 1e-12 * abs(there)


def test_nonpositive_area_is_refused():
    """A coefficient that is not shown positive gets a SynthesisError naming it."""
    with pytest.raises(SynthesisError, match="A_2"):
        flow_ratio_valve(A1, sympy.Symbol("a", real=True), KV, PS)


def test_single_rod_passification_uses_both_branch_gains():
    """passify_valve accepts the single-rod valve with its two no-load gains (K_Q1, K_Q2)."""
    from synthesis.passification import passify_valve

    pv = passify_valve(load_model("lever_single_rod_lift"), valve="valve", B=1, A=1, gamma_v=1)
    assert pv.holds
    assert [str(g) for g in pv.branch_gains] == ["K_Q1", "K_Q2"]
