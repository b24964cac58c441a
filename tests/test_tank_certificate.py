"""The pneumatic closed loop's energy-balance certificate (issue 5: the tank's composite certificate).

The certificate (synthesis/tank_certificate.py) is checked against independent
computations: W_sp against a numerical integral of F_a from x to x-bar, the
emergency supply against the regular one with the amplification switched off,
and the balance against a hand-assembled total in the law's own symbols.
"""

import dataclasses
import functools

import numpy as np
import pytest
import sympy

from bondgraph import load_model
from bondgraph.parameters import parameter_values
from synthesis import synthesize
from synthesis.signs import is_zero
from synthesis.tank_certificate import TankCertificate


@functools.cache
def law(name="pneumatic_teleop_1dof"):
    return synthesize(load_model(name))


def _sym(expr, name):
    return next(s for s in expr.free_symbols if s.name == name)


def test_isothermal_certificate_holds_and_rechecks():
    """The isothermal seed's law carries an energy-tank certificate that holds and re-checks."""
    c = law().certificate
    assert isinstance(c, TankCertificate)
    assert c.holds is True and c.recheck() is True and law().certificate_holds is True
    assert [m.name for m in c.modes] == ["regular", "emergency"]
    assert [m.sign for m in c.modes] == ["= 0", "<= 0"]


def test_storage_holds_every_energy_of_the_loop():
    """W = body kinetic energies + 1/2 M_v xdot_v^2 + 1/2 M_f xdot_f^2 + W_sp terms."""
    W = law().certificate.storage.expr
    names = {s.name for s in W.free_symbols}
    assert {"p_mass_m", "p_mass_s", "xdot_v", "xdot_f", "M_v", "M_f"} <= names
    xf, mf = _sym(W, "xdot_f"), _sym(W, "M_f")
    assert is_zero(sympy.diff(W, xf, 2) - mf)


def test_spring_storage_equals_the_integral_of_the_actuator_force():
    """W_sp(x) = integral of F_a from x to x-bar (Eq 11), by the trapezoidal rule, master side."""
    from bondgraph import assign_causality, derive_state_equations

    g = load_model("pneumatic_teleop_1dof")
    vals = parameter_values(g)
    W = law().certificate.storage.expr
    by_name = {s.name: s for s in W.free_symbols}
    x, m1, m2 = (by_name[n] for n in ("q_chamber_m1_x", "q_chamber_m1_m", "q_chamber_m2_m"))
    W_sp = sum(t for t in sympy.Add.make_args(W) if t.free_symbols & {x, m1, m2})
    eqs = derive_state_equations(g, assign_causality(g))
    F = eqs.output_map[[y.name for y in eqs.outputs].index("F_am")]
    F = F.xreplace({s: x for s in F.free_symbols if s.name == "q_chamber_m2_x"})
    point = {m1: vals["m_10"], m2: vals["m_20"]}
    params = {s: vals[s.name] for s in (W_sp.free_symbols | F.free_symbols) if s.name in vals}
    w = sympy.lambdify([x], W_sp.xreplace(point).xreplace(params), "math")
    f = sympy.lambdify([x], F.xreplace(point).xreplace(params), "math")
    x0, xs = vals["x_0"], vals["x_0"] + 0.02
    assert abs(w(x0)) < 1e-9 and abs(f(x0)) < 1e-6      # balanced: x-bar = x_0
    grid = np.linspace(xs, x0, 20001)
    fv = np.array([f(v) for v in grid])
    integral = float(np.sum((fv[1:] + fv[:-1]) / 2 * np.diff(grid)))
    assert w(xs) > 0 and abs(w(xs) - integral) < 1e-6 * abs(integral)


def test_emergency_supply_is_the_regular_one_without_amplification():
    """s_emergency = s_p with eta = eta_1 = 0 (F_bar_d = F_tilde_d = 0, Eq 48)."""
    reg, em = law().certificate.modes
    eta, eta_1 = _sym(reg.supply, "eta"), _sym(reg.supply, "eta_1")
    assert is_zero(reg.supply.xreplace({eta: 0, eta_1: 0}) - em.supply)
    assert not is_zero(reg.supply - em.supply)


def test_each_mode_balance_is_exactly_zero():
    """dW/dt - s_mode - (P_c + T_f xdot_f), assembled from the parts, is identically 0 per mode."""
    for m in law().certificate.modes:
        assert is_zero(m.balance)


def test_a_corrupted_balance_fails_the_recheck():
    """recheck() recomputes: a mode whose balance leaves a term is refused."""
    c = law().certificate
    bad_mode = dataclasses.replace(c.modes[0], balance=c.modes[0].balance
                                   + _sym(c.storage.expr, "xdot_v"))
    bad = dataclasses.replace(c, modes=(bad_mode,) + c.modes[1:])
    assert bad.recheck() is False


def test_certificate_text_and_dict_name_what_is_stated():
    """describe/to_dict list the checks, the stated assumptions and both modes."""
    c = law().certificate
    text = c.describe()
    assert "holds" in text and "gamma_1/gamma_3 > 0" in text and "emergency mode" in text
    d = c.to_dict()
    assert d["kind"] == "energy_tank_balance" and len(d["modes"]) == 2 and d["defects"] == []
    assert "\\begin{aligned}" in c.to_latex()


def test_coordination_output_is_found_for_the_simulation():
    """The decomposition step names the declared output x_m - x_s as the coordination error."""
    assert str(dict(law().results)["coordination_output"]) == "E"


def test_isothermal_path_is_unchanged_closed_form_xbar():
    """The isothermal law substitutes its closed-form x-bar: no implicit equilibria, 4 checks."""
    c = law().certificate
    assert c.equilibria == () and len(c.actuator_identities) == 4
    assert all("(closed form)" in t for t in c.checks[:2])
    assert not any("Newton" in s for s in c.stated)


@pytest.mark.slow
def test_adiabatic_certificate_holds_with_an_implicit_xbar():
    """Newton x-bar (no closed form) is the exact root of F_a = 0: the certificate holds."""
    lw = law("pneumatic_teleop_1dof_adiabatic")
    c = lw.certificate
    assert c.defects == () and c.holds is True and lw.certificate_holds is True
    assert c.recheck() is True
    assert len(c.equilibria) == 2 and all(ie.holds for ie in c.equilibria)
    assert all(is_zero(e) for e in c.actuator_identities)


@pytest.mark.slow
def test_adiabatic_text_says_xbar_is_implicit_and_reports_the_newton_residual():
    """The checks name the implicit x-bar and its Newton steps; stated names the residual."""
    c = law("pneumatic_teleop_1dof_adiabatic").certificate
    text = c.describe()
    assert "holds" in text and "NOT SHOWN" not in text
    assert text.count("implicit (the exact root of F_a(x-bar, m) = 0, evaluated by 4 Newton "
                      "steps in the controller)") == 2
    assert sum("Newton residual" in s for s in c.stated) == 2
    assert sum("gamma - 1 > 0" in s and "pressure force" in s for s in c.stated) == 2
    assert [e["holds"] for e in c.to_dict()["equilibria"]] == [True, True]


@pytest.mark.slow
def test_adiabatic_corrupted_constraint_fails_the_recheck():
    """A wrong kappa (gamma + 1 for gamma) in the substituted solve makes the recheck fail."""
    c = law("pneumatic_teleop_1dof_adiabatic").certificate
    ie = c.equilibria[0]
    (_, shifted), = [(p, v) for p, v in ie.substitution if p.is_Symbol and p.name == "gamma"]
    d = next(iter(shifted.free_symbols))
    bad_ie = dataclasses.replace(ie, solution=ie.solution.xreplace({d: d + 1}))
    assert bad_ie.recheck() is False
    bad = dataclasses.replace(c, equilibria=(bad_ie,) + c.equilibria[1:])
    assert bad.recheck() is False


@pytest.mark.slow
def test_adiabatic_chain_factor_is_the_storage_gradient_at_xbar():
    """The factor shown to vanish is dH_a/dx at x-bar, i.e. -F_a(x-bar, m), from the storage."""
    c = law("pneumatic_teleop_1dof_adiabatic").certificate
    for ie in c.equilibria:
        assert is_zero(ie.chain_factor + ie.constraint)
        assert ie.xbar.name.startswith("xbar_") and ie.constraint.has(ie.xbar)


def test_an_unprovable_implicit_xbar_keeps_not_shown_with_the_reason():
    """Gas contents coupled in one force term: no per-chamber solve, so a defect names why."""
    from synthesis.actuator_model import ActuatorModel
    from synthesis.tank_certificate import _actuator_checks

    x, xb = sympy.symbols("x xbar_1", real=True)
    m1, m2, c, L = sympy.symbols("m1 m2 c L", positive=True)
    H = c * m1 * m2 / (L + x)
    act = ActuatorModel("F_a", "u", sympy.Symbol("F_a"), -sympy.diff(H, x), x, (x,), (m1, m2),
                        sympy.Symbol("v"), H, sympy.diff(H, x, 2), ((1, -1), (1, -1)),
                        (sympy.Integer(1), sympy.Integer(1)), (sympy.Integer(1),) * 2, None,
                        ((xb, x),), {}, "")
    checks, defects, stated, eqs = [], [], [], []
    assert _actuator_checks(act, checks, defects, stated, eqs) == []
    assert len(defects) == 1 and "not shown" in defects[0] and "other gas contents" in defects[0]
    assert checks == [] and len(eqs) == 1 and eqs[0].holds is False
