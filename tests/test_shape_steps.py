"""The pneumatic seed (paper 002) through `synthesize`: decomposition, backstepping, tank.

Expected expressions are transcribed from SEED_MATH.md ("Paper 002", corrected)
and compared with simplify/cancel of the difference.
"""

import math
import re
from functools import cache

import pytest
import sympy

from bondgraph import load_model, loads_model
from bondgraph.modelfile import resolve_model
from synthesis.errors import SynthesisError
from synthesis.pipeline import synthesize
from synthesis.shape_steps import ShapeBackstepping, ShapeDecomposition, ShapeEnergyTank

ISO, ADB = "pneumatic_teleop_1dof", "pneumatic_teleop_1dof_adiabatic"
BOTH = [ISO, ADB]


def S(name, **kw):
    return sympy.Symbol(name, real=True, **kw)


def P(name):
    return sympy.Symbol(name, positive=True)


@cache
def _law(model):
    return synthesize(load_model(model))


def _step(model, kind):
    return next(s.result for s in _law(model).steps if isinstance(s.result, kind))


def _defs(model):
    return {d.symbol.name: d.expr for d in _law(model).definitions}


def _zero(expr):
    return sympy.simplify(expr) == 0


@cache
def _text(model):
    return resolve_model(model)[0]


def _variant(model, old, new):
    text = _text(model)
    assert old in text
    return loads_model(text.replace(old, new), source=f"{model}-variant.toml")


# -- the pipeline runs ----------------------------------------------------------------------------
@pytest.mark.parametrize("model", BOTH)
def test_every_command_port_is_set(model):
    """Both valve commands are set, each depending on the shape input."""
    law = _law(model)
    assert [c.name for c in law.commands] == ["u_m", "u_s"]
    for c in law.commands:
        assert c.expr.has(S(f"u_1_{c.name}_applied"))


@pytest.mark.parametrize("model", BOTH)
def test_law_reads_only_measured_signals(model):
    """No plant state or unmeasured input appears anywhere in the law."""
    law = _law(model)
    plant = {"F_h", "F_em", "F_es", "p_mass_m", "p_mass_s"} | {
        f"q_chamber_{c}{i}_{p}" for c in "ms" for i in "12" for p in "xm"}
    exprs = ([d.expr for d in law.definitions] + [s.derivative for s in law.states]
             + [c.expr for c in law.commands] + [e.of for e in law.estimates])
    used = {s.name for e in exprs for s in e.free_symbols}
    assert not used & plant
    measured = {s.symbol.name for s in law.measured}
    assert {"P_m1", "P_m2", "x_m", "v_m", "F_human", "F_am"} <= measured & used


@pytest.mark.parametrize("model", BOTH)
def test_states_and_estimates(model):
    """Virtual inertia, two force estimates and the flywheel; F_h' by backward difference."""
    law = _law(model)
    kinds = {s.symbol.name: s.kind for s in law.states}
    assert kinds == {"x_v": "integrator", "xdot_v": "integrator",
                     "Fhat_ex1_u_m": "integrator", "Fhat_ex1_u_s": "integrator",
                     "xdot_f": "flywheel"}
    assert [(e.symbol.name, str(e.of)) for e in law.estimates] == [("F_human_dot", "F_human")]
    assert any("F_human" in f and "backward difference" in f for f in law.facts)


# -- decomposition (Eq 17, 20-24, 31) -------------------------------------------------------------
Mm, Ms, Mv = P("M_m"), P("M_s"), P("M_v")
ML = Mm + Mv + Ms
Fh, Fem, Fes, Fam, Fas = S("F_h"), S("F_em"), S("F_es"), S("F_am"), S("F_as")
eta, eta1 = P("eta"), S("eta_1")


def test_transformation_is_eq22():
    """S = [[M_m/M_L, M_v/M_L, M_s/M_L], [1, -1, 0], [0, -1, 1]], M_L = M_m + M_v + M_s."""
    d = _step(ISO, ShapeDecomposition).decomposition
    expected = sympy.Matrix([[Mm / ML, Mv / ML, Ms / ML], [1, -1, 0], [0, -1, 1]])
    assert all(_zero(x) for x in sympy.Matrix(d.S) - expected)
    assert _zero(d.M_L[0, 0] - ML)


def test_shape_inertia_is_eq23():
    """M_E = (1/M_L)[[M_m(M_s+M_v), -M_mM_s], [-M_mM_s, (M_m+M_v)M_s]]."""
    d = _step(ISO, ShapeDecomposition).decomposition
    expected = sympy.Matrix([[Mm * (Ms + Mv), -Mm * Ms], [-Mm * Ms, (Mm + Mv) * Ms]]) / ML
    assert all(_zero(x) for x in sympy.Matrix(d.M_E) - expected)


def test_locked_dynamics_is_eq20():
    """M_L V_L' = (eta + 1) F_h + F_em + F_es."""
    d = _step(ISO, ShapeDecomposition).decomposition
    assert _zero(d.locked_force[0] - ((eta + 1) * Fh + Fem + Fes))


def test_shape_dynamics_is_eq24():
    """M_E V_E' = [(M_s+M_v)/M_L (F_h+F_em) - M_m/M_L (F_es+F_des); ...] + F_a."""
    d = _step(ISO, ShapeDecomposition).decomposition
    Fdes = eta * Fh
    expected = sympy.Matrix([(Ms + Mv) / ML * (Fh + Fem) - Mm / ML * (Fes + Fdes),
                             (Mm + Mv) / ML * Fes - Ms / ML * (Fh + Fem + Fdes)]) \
        + sympy.Matrix([Fam, Fas])
    assert all(_zero(x) for x in sympy.Matrix(d.shape_force) - expected)


def test_external_force_is_eq31():
    """F_ex1 = [(M_s+M_v)/M_L (F_h+F_em+F_bar_d) - M_m/M_L (F_es+F_tilde_d); ...]."""
    dec = _step(ISO, ShapeDecomposition)
    Fb, Ft = eta1 * Fh, (eta - eta1) * Fh
    expected = sympy.Matrix([(Ms + Mv) / ML * (Fh + Fem + Fb) - Mm / ML * (Fes + Ft),
                             (Mm + Mv) / ML * (Fes + Ft) - Ms / ML * (Fh + Fem + Fb)])
    assert all(_zero(x) for x in sympy.Matrix(dec.F_ex1) - expected)


def test_supply_rate_is_eq17():
    """s_p = ((eta_1+1)F_h + F_em) v_m + ((eta-eta_1)F_h + F_es) v_s."""
    dec = _step(ISO, ShapeDecomposition)
    vm, vs = S("v_m"), S("v_s")
    expected = ((eta1 + 1) * Fh + Fem) * vm + ((eta - eta1) * Fh + Fes) * vs
    assert _zero(dec.supply_rate - expected)


def test_virtual_inertia_is_eq15_and_switched():
    """M_v xdot_v' = F_des - F_am - F_as, with F_des switched off in emergency mode."""
    law = _law(ISO)
    rate = next(s.derivative for s in law.states if s.symbol.name == "xdot_v")
    assert _zero(rate - (S("F_des_applied") - Fam - Fas) / Mv)
    fa = _defs(ISO)["F_des_applied"]
    assert fa.args[0][0] == S("F_des") and fa.args[1][0] == 0


# -- actuators (Eq 12, 13) ------------------------------------------------------------------------
def _plant(model):
    from bondgraph import assign_causality, derive_state_equations
    g = load_model(model)
    return derive_state_equations(g, assign_causality(g))


def _pressures(model, side="m"):
    eqs = _plant(model)
    out = dict(zip((y.name for y in eqs.outputs), eqs.output_map))
    return out[f"P_{side}1"], out[f"P_{side}2"]


@pytest.mark.parametrize("model,factor", [(ISO, 1), (ADB, P("gamma"))])
def test_tangent_stiffness_eq13(model, factor):
    """K_t = c*(P_1A_1/(L_1o+x) + P_2A_2/(L_2o-x)): c = 1 isothermal, gamma adiabatic."""
    a = _step(model, ShapeBackstepping).actuators[0]
    P1, P2 = _pressures(model)
    A1, A2, L1, L2 = P("A_1"), P("A_2"), P("L_1o"), P("L_2o")
    x = S("q_chamber_m1_x")
    expected = factor * (P1 * A1 / (L1 + x) + P2 * A2 / (L2 - x))
    expected = expected.xreplace({S("q_chamber_m2_x"): x})
    assert _zero(a.K_t - expected)


@pytest.mark.parametrize("model", BOTH)
@pytest.mark.parametrize("branch,sign", [(0, 1), (1, -1)])
def test_force_rate_splits_as_eq13(model, branch, sign):
    """Along the plant, F_a' = -K_t v + K_t gamma_3 u on each command-sign branch."""
    eqs = _plant(model)
    a = _step(model, ShapeBackstepping).actuators[0]
    d = sympy.Symbol("d", positive=True)
    rate = sum(sympy.diff(a.force_expr, x) * r for x, r in zip(eqs.states, eqs.rhs))
    rate = rate.xreplace({S("u_m"): sign * d, S("q_chamber_m2_x"): S("q_chamber_m1_x")})
    expected = -a.K_t * a.velocity + a.K_t * a.gamma_3[branch] * sign * d
    assert sympy.expand(rate - expected) == 0 or _zero(rate - expected)


def test_gamma_1_is_eq12_isothermal():
    """gamma_1 = (1/F_a) sum R T ln(V_i(xbar)/V_i(x)) Psi_i, with F_a(xbar) = 0."""
    a = _step(ISO, ShapeBackstepping).actuators[0]
    Rg, T = P("R_g"), P("T")
    L1, L2 = P("L_1o"), P("L_2o")
    x, xb = S("q_chamber_m1_x"), a.equilibrium
    F = a.force_expr.xreplace({S("q_chamber_m2_x"): x})
    assert _zero(F.xreplace({x: xb}))
    for branch in (0, 1):
        psi1, psi2 = a.psi[branch]
        expected = (Rg * T * sympy.log((L1 + xb) / (L1 + x)) * psi1
                    + Rg * T * sympy.log((L2 - xb) / (L2 - x)) * psi2) / F
        diff = sympy.expand(sympy.expand_log(a.gamma_1[branch] - expected, force=True))
        assert diff == 0


def _nominal(model):
    """The model and its parameter values (as sympy Floats)."""
    from bondgraph.parameters import parameter_values
    g = load_model(model)
    vals = parameter_values(g)
    return g, {p.symbol: sympy.Float(vals[p.name]) for p in g.parameters if p.name in vals}


def _at(expr, model, P1, P2, x=0.1524):
    """expr at x, chamber pressures P1, P2 (gas masses from the measured inversion)."""
    a = _step(model, ShapeBackstepping).actuators[0]
    _, vals = _nominal(model)
    sub = {S("x_m"): sympy.Float(x), S("P_m1"): sympy.Float(P1), S("P_m2"): sympy.Float(P2)}
    point = {k: v.xreplace(sub).xreplace(vals) for k, v in a.to_measured.items()}
    return complex(sympy.N(expr.xreplace(point).xreplace(vals)))


SAMPLES = [(4.0e5, 4.0e5), (3.0e5, 5.0e5), (5.5e5, 2.5e5)]


@pytest.mark.parametrize("P1,P2", SAMPLES)
def test_gammas_positive_isothermal_numeric(P1, P2):
    """The stated facts gamma_3 > 0 and gamma_1/gamma_3 > 0 hold at sample states."""
    a = _step(ISO, ShapeBackstepping).actuators[0]
    for branch in (0, 1):
        g3 = _at(a.gamma_3[branch], ISO, P1, P2)
        g1 = _at(a.gamma_1[branch], ISO, P1, P2)
        assert abs(g3.imag) < 1e-9 and g3.real > 0
        assert abs(g1.imag) < 1e-9 and g1.real / g3.real > 0


@pytest.mark.parametrize("P1,P2", SAMPLES)
def test_gamma_3_positive_adiabatic_numeric(P1, P2):
    """The stated fact gamma_3 > 0 (both branches) holds for the adiabatic model too."""
    a = _step(ADB, ShapeBackstepping).actuators[0]
    for branch in (0, 1):
        g3 = _at(a.gamma_3[branch], ADB, P1, P2)
        assert abs(g3.imag) < 1e-9 and g3.real > 0


def _initial_state(g, vals):
    """The plant's initial state from the file (state symbol -> Float)."""
    out = {}
    for el in g.elements:
        for port, e in dict(el.initial).items():
            out[S(el.state_name(port if el.kind.is_field else ""))] = e.value.xreplace(vals)
    return out


def test_gamma_1_tends_to_gamma_3_at_equilibrium():
    """Near x = xbar (balanced start, x = x_0 + 1e-5), gamma_1/gamma_3 = 1 to 1e-3."""
    a = _step(ISO, ShapeBackstepping).actuators[0]
    g, vals = _nominal(ISO)
    point = _initial_state(g, vals)
    point[a.position_state] += sympy.Float(1e-5)
    for branch in (0, 1):
        g1 = a.gamma_1[branch].xreplace(point).xreplace(vals)
        g3 = a.gamma_3[branch].xreplace(point).xreplace(vals)
        assert abs(float(sympy.N(g1 / g3)) - 1) < 1e-3


@pytest.mark.parametrize("model", BOTH)
def test_gamma_1_uses_its_limit_where_the_force_vanishes(model):
    """gamma_1 := gamma_3 where F_a = 0 (the removable 0/0 of Eq 12)."""
    guard = _defs(model)["gamma_1p_u_m"]
    assert guard.args[0] == (S("gamma_3p_u_m"), sympy.Eq(Fam, 0))


def test_equilibrium_isothermal_is_in_stroke():
    """The chosen closed-form xbar lies inside the chambers and is x_0 at the balanced start."""
    a = _step(ISO, ShapeBackstepping).actuators[0]
    g, vals = _nominal(ISO)
    x0 = float(vals[P("L_o")]) / 2
    P10 = float(vals[P("P_10")])
    P20 = float(vals[P("P_20")])
    assert math.isclose(_at(a.equilibrium, ISO, P10, P20).real, x0, rel_tol=1e-9)
    xb = _at(a.equilibrium, ISO, 3.0e5, 5.0e5).real
    assert -float(vals[P("L_1o")]) < xb < float(vals[P("L_2o")])


def test_adiabatic_newton_equilibrium_residual():
    """The adiabatic xbar (4 Newton steps, no closed form) cancels F_a to 1e-6 relative."""
    a = _step(ADB, ShapeBackstepping).actuators[0]
    assert a.equilibrium is None and len(a.equilibrium_steps) == 4
    assert "xbar_u_m_4" in _defs(ADB)
    _, vals = _nominal(ADB)
    x, P1, P2 = 0.1, 3.0e5, 5.0e5
    sub = {S("x_m"): sympy.Float(x), S("P_m1"): sympy.Float(P1), S("P_m2"): sympy.Float(P2)}
    for sym, expr in a.equilibrium_steps:
        sub[sym] = sympy.Float(sympy.N(expr.xreplace(sub).xreplace(vals)))
    gas = {k: v.xreplace(sub).xreplace(vals) for k, v in a.to_measured.items()
           if k in a.gas_states}
    F = a.force_expr.xreplace({S("q_chamber_m2_x"): S("q_chamber_m1_x")}).xreplace(gas)

    def at(y):
        return float(sympy.N(F.xreplace({S("q_chamber_m1_x"): y}).xreplace(vals)))
    y = sub[a.equilibrium_steps[-1][0]]
    assert abs(at(y)) < 1e-6 * abs(at(x))
    assert abs(y - x) > 1e-3


# -- backstepping (Eq 27, 32, 34-42 corrected) ----------------------------------------------------
def _shape_data(model):
    bs = _step(model, ShapeBackstepping)
    law = bs.law
    d = {k: sympy.Matrix(getattr(law, k)) for k in
         ("M_E", "K_a", "K_p", "K_d", "L_z", "K_z", "Lambda", "q_E", "V_E", "F_zeta",
          "F_d_dot", "F_ex_hat")}
    d["epsilon"] = law.epsilon
    return bs, law, d


@pytest.mark.parametrize("model", BOTH)
def test_shape_law_is_corrected_eq40(model):
    """K_s u~ = F_d' - Fhat' - L_z eps q - (L_z + K_p - K_s)V - K_d M^-1(F_zeta + Fhat) - K_z Z."""
    _, law, d = _shape_data(model)
    M, Ka, Kp, Kd, Lz, Kz = (d[k] for k in ("M_E", "K_a", "K_p", "K_d", "L_z", "K_z"))
    eps, q, v, fz, fdd, fh = (d[k] for k in ("epsilon", "q_E", "V_E", "F_zeta", "F_d_dot",
                                            "F_ex_hat"))
    Z = fz + Kp * q + Kd * v + fh
    fh_dot = -d["Lambda"].inv() * (-M.inv().T * Kd.T * Lz.inv().T * Z - (v + eps * q))
    eq40 = (fdd - fh_dot - Lz * eps * q - (Lz + Kp - Ka) * v - Kd * M.inv() * fz - Kz * Z
            - Kd * M.inv() * fh)
    assert all(_zero(x) for x in sympy.Matrix(law.K_a_u_tilde) - eq40)
    assert all(_zero(x) for x in sympy.Matrix(law.estimate_rate) - fh_dot)


@pytest.mark.parametrize("model", BOTH)
def test_desired_force_rate_uses_F_d(model):
    """Eq 37 uses F_d' = [eta_1 F_h'; (eta - eta_1) F_h'], not F_des'."""
    _, law, d = _shape_data(model)
    fhd = S("F_human_dot")
    assert _zero(d["F_d_dot"][0] - eta1 * fhd) and _zero(d["F_d_dot"][1] - (eta - eta1) * fhd)


@pytest.mark.parametrize("model", BOTH)
def test_lyapunov_identity_verified(model):
    """V_2' = -[V;q;Z]^T diag(K_d - eps M_E, eps K_p, L_z^-1 K_z)[V;q;Z] was shown exactly."""
    _, law, _ = _shape_data(model)
    assert law.verified
    assert all(c.holds is not False for c in law.conditions)


@pytest.mark.parametrize("model", BOTH)
def test_valve_commands_are_eq27_and_eq32(model):
    """u = Gamma_3^-1 u_1 + Gamma_1^-1 V_v with u~ = u_1 + (Gamma_3 Gamma_1^-1 - 1) V_v."""
    defs = _defs(model)
    bs = _step(model, ShapeBackstepping)
    xv = S("xdot_v")
    for k, c in enumerate(("u_m", "u_s")):
        g1, g3, ut, u1 = bs.gamma_1[k], bs.gamma_3[k], bs.u_tilde[k], bs.u_1[k]
        assert _zero(ut - (defs[u1.name] + (g3 / g1 - 1) * xv))
        regular = dict(bs.commands)[c]
        assert _zero(regular - (u1 / g3 + xv / g1))


@pytest.mark.parametrize("model", BOTH)
def test_branch_follows_the_command_sign(model):
    """gamma_3 switches at u~ + xdot_v = 0, the sign of u = (u~ + xdot_v)/gamma_3."""
    defs = _defs(model)
    g3 = defs["gamma_3_u_m"]
    assert isinstance(g3, sympy.Piecewise)
    assert g3.args[0] == (S("gamma_3p_u_m"), S("u_tilde_u_m") + S("xdot_v") >= 0)


# -- energy tank (Eq 43-48) -----------------------------------------------------------------------
def test_tank_torque_is_eq47_eq48():
    """T_f = -P_c/xdot_f (regular), sum (gamma_1/gamma_3) F_a^2 / f_o (emergency)."""
    t = _step(ISO, ShapeEnergyTank).tank
    xf, fo = S("xdot_f"), P("fw_o")
    wm, ws = S("w_u_m"), S("w_u_s")
    Pc = (wm * Fam * S("u_1_u_m") + ws * Fas * S("u_1_u_s")
          - S("F_bar_d") * S("V_E1") - S("F_tilde_d") * S("V_E2"))
    assert _zero(t.regular_torque + Pc / xf)
    assert _zero(t.emergency_torque - (wm * Fam**2 + ws * Fas**2) / fo)
    assert _zero(t.emergency_integrand - (xf / fo - 1) * (wm * Fam**2 + ws * Fas**2))
    assert all(p.holds for p in t.proofs)


def test_tank_applies_emergency_commands():
    """In emergency mode u_1 := -F_a (Eq 48); the flywheel starts at xf_0, d0^2 = M_f xf_0^2/2."""
    defs = _defs(ISO)
    u1a = defs["u_1_u_m_applied"]
    assert u1a.args[0][0] == S("u_1_u_m") and u1a.args[1][0] == -Fam
    law = _law(ISO)
    fw = next(s for s in law.states if s.symbol.name == "xdot_f")
    assert fw.initial == P("xf_0") and fw.inertia == P("M_f")
    assert _zero(dict(law.results)["d0_squared"] - P("M_f") * P("xf_0")**2 / 2)


def test_weights_are_gamma_ratio():
    """The tank's power weights are gamma_1/gamma_3 of each valve (Eq 28)."""
    defs = _defs(ISO)
    assert defs["w_u_m"] == S("gamma_1_u_m") / S("gamma_3_u_m")


# -- errors ---------------------------------------------------------------------------------------
def test_adiabatic_without_newton_steps_is_refused():
    """No closed-form xbar for the adiabatic energy and no newton_steps: a SynthesisError."""
    g = _variant(ADB, "newton_steps = 4\n", "")
    with pytest.raises(SynthesisError, match="no closed form"):
        synthesize(g)


def test_positions_need_two_outputs():
    """positions with one output is refused with the key named."""
    g = _variant(ISO, 'positions = ["x_m", "x_s"]', 'positions = ["x_m"]')
    with pytest.raises(SynthesisError, match="positions must list two"):
        synthesize(g)


def test_wrong_position_output_is_refused():
    """A position output whose rate is not the body's velocity is refused."""
    g = _variant(ISO, 'positions = ["x_m", "x_s"]', 'positions = ["x_s", "x_m"]')
    with pytest.raises(SynthesisError, match="is not the velocity"):
        synthesize(g)


def test_wrong_actuator_output_is_refused():
    """An actuator output that is not the rest of the body's force is refused."""
    g = _variant(ISO, 'actuators = ["F_am", "F_as"]', 'actuators = ["F_as", "F_am"]')
    with pytest.raises(SynthesisError, match="name the output of the actuator"):
        synthesize(g)


def test_body_must_be_an_inertia():
    """A master that is not an I element is refused."""
    g = _variant(ISO, 'master = "mass_m"', 'master = "chamber_m1"')
    with pytest.raises(SynthesisError, match="not an inertia"):
        synthesize(g)


def test_unmeasured_operator_force_is_refused():
    """Without the force sensor among the measured outputs the step says what to add."""
    g = _variant(ISO, ', "F_human"]', "]")
    with pytest.raises(SynthesisError, match="operator force F_h is not measured"):
        synthesize(g)


def test_command_must_be_a_command_port():
    """A command that is not a command port is refused."""
    g = _variant(ISO, 'commands = ["u_m", "u_s"]', 'commands = ["u_m", "F_human"]')
    with pytest.raises(SynthesisError, match="not a command port"):
        synthesize(g)


def test_newton_steps_must_be_whole():
    """newton_steps = 2.5 is refused."""
    g = _variant(ADB, "newton_steps = 4", "newton_steps = 2.5")
    with pytest.raises(SynthesisError, match="whole number"):
        synthesize(g)


def test_tank_needs_backstepping():
    """An energy_tank step without the earlier steps is refused."""
    g = _variant(ISO, 'steps = ["decomposition", "backstepping", "tank"]',
                 'steps = ["tank", "decomposition", "backstepping"]')
    with pytest.raises(SynthesisError, match="needs earlier"):
        synthesize(g)


def test_unknown_option_is_refused():
    """A misspelt option of a step is refused by the objective reader."""
    g = _variant(ISO, 'split = "eta_1"', 'split = "eta_1"\nsplitt = "eta_1"')
    with pytest.raises(SynthesisError, match="unknown key"):
        synthesize(g)


def test_records_serialise():
    """Each step's record is JSON-serialisable text."""
    import json
    for s in _law(ISO).steps:
        json.dumps(s.data)
        assert re.search(r"\w", s.text)
