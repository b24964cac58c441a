"""The backhoe seed (paper 001) through the pair decomposition, shape coordination and locked steps."""

import functools
import re
from pathlib import Path

import pytest
import sympy

from bondgraph import assign_causality, derive_state_equations, load_model
from bondgraph.modelfile import loads_model
from synthesis import synthesize
from synthesis.errors import SynthesisError
from synthesis.locked_steps import _inv, _zero_at_points, pair_decomposition, shape_coordination

K_E = sympy.symbols("K_E1 K_E2", positive=True)
B_E = sympy.symbols("B_E1 B_E2", positive=True)


def _zero(m) -> bool:
    """Exactly zero at 4 seeded rational points (rational-function identity test)."""
    return _zero_at_points(list(sympy.Matrix(m)), points=4)


@functools.cache
def _constant_inertia_text() -> str:
    """The backhoe file with b_q = b_x = 0 and no gravity: constant, non-diagonal inertias."""
    from pathlib import Path
    text = Path(load_model("backhoe_2dof").source).read_text()
    text = text.replace("b_q*cos(q_joystick_q2)", "0").replace("b_x*cos(th2_0 + q_arm_x2/r_2)", "0")
    text = re.sub(r'potential = """.*?"""', "", text, flags=re.S)
    text = re.sub(r"(?m)^(b_q|b_x|th1_0|th2_0|g) = .*$", "", text)
    return text


@functools.cache
def _plant(constant: bool):
    g = loads_model(_constant_inertia_text(), source="const.toml") if constant \
        else load_model("backhoe_2dof")
    eqs = derive_state_equations(g, assign_causality(g))
    params = {p.name: p.symbol for p in g.parameters}
    return g, eqs, params


@functools.cache
def _decomposition(constant: bool):
    g, eqs, params = _plant(constant)
    return pair_decomposition(g, master="joystick", slave="arm", outputs=["E1", "E2"],
                              power_scaling=params["rho"], equations=eqs)


@functools.cache
def _law(constant: bool):
    g, eqs, _ = _plant(constant)
    return shape_coordination(g, _decomposition(constant), inputs=["F_q1", "F_q2"],
                              stiffness=list(K_E), damping=list(B_E), equations=eqs)


def _scalar_alpha(m, params):
    """The paper's scalar α: α_2 := α_1."""
    return sympy.Matrix(m).xreplace({params["alpha_2"]: params["alpha_1"]})


def test_psi_is_corrected_eq14():
    """Ψ = α(ρM_x⁻¹M_q + α²I)⁻¹ (SEED_MATH Eq 14, corrected order) for the file's M_q(q), M_x(x)."""
    _, _, p = _plant(False)
    d = _decomposition(False)
    a, rho = p["alpha_1"], p["rho"]
    mq, mx = sympy.Matrix(d.M_master), sympy.Matrix(d.M_slave)
    paper = a * _inv(rho * _inv(mx) * mq + a**2 * sympy.eye(2))
    assert _zero(_scalar_alpha(d.Psi, p) - paper)


def test_locked_inertia_is_rho_mq_over_alpha2_plus_mx():
    """M_L = ρM_q/α² + M_x."""
    _, _, p = _plant(False)
    d = _decomposition(False)
    a, rho = p["alpha_1"], p["rho"]
    assert _zero(_scalar_alpha(d.M_L, p) - (rho * sympy.Matrix(d.M_master) / a**2
                                            + sympy.Matrix(d.M_slave)))


def test_shape_inertia_is_mx_ml_inv_rho_mq_over_alpha2():
    """M_E = M_x M_L⁻¹ ρM_q/α² = Ψᵀ(ρM_q)Ψ + (αΨᵀ − I)M_x(αΨ − I)."""
    _, _, p = _plant(False)
    d = _decomposition(False)
    a, rho = p["alpha_1"], p["rho"]
    mq, mx = sympy.Matrix(d.M_master), sympy.Matrix(d.M_slave)
    ml = rho * mq / a**2 + mx
    psi = _scalar_alpha(d.Psi, p)
    m_e = _scalar_alpha(d.M_E, p)
    assert _zero(m_e - mx * _inv(ml) * rho * mq / a**2)
    eye = sympy.eye(2)
    assert _zero(m_e - (psi.T * rho * mq * psi + (a * psi.T - eye) * mx * (a * psi - eye)))


def test_psi_tilde_is_inverse_of_alpha_psi_transpose():
    """Ψ̃ = (αΨᵀ)⁻¹, the matrix multiplying F_L in the locked row (not (αΨ)⁻¹)."""
    d = _decomposition(False)
    assert _zero(sympy.Matrix(d.Psi_tilde) * sympy.Matrix(d.alpha_Psi).T - sympy.eye(2))


def test_law_is_eq18_at_constant_inertia():
    """With constant inertias and no gravity the law is Eq 18: F_q = −T_E + Ψ⁻ᵀ/ρ[−(αΨᵀ−I)F_L − K_EE − B_EĖ]."""
    g, eqs, p = _plant(True)
    d, law = _decomposition(True), _law(True)
    rho = p["rho"]
    a = sympy.diag(p["alpha_1"], p["alpha_2"])
    psi = sympy.Matrix(d.Psi)
    out = {y.name: h for y, h in zip(eqs.outputs, eqs.output_map)}
    f_l = sympy.Matrix([out["F_L1"], out["F_L2"]])
    e = sympy.Matrix([out["E1"], out["E2"]])
    e_dot = a * sympy.Matrix(d.master_velocities) - sympy.Matrix(d.slave_velocities)
    t_q = sympy.Matrix(sympy.symbols("T_q1 T_q2", real=True))
    f_e = sympy.Matrix(sympy.symbols("F_e1 F_e2", real=True))
    eye = sympy.eye(2)
    psi_inv_t = _inv(psi.T)
    t_e = t_q - psi_inv_t * (psi.T * a - eye) * f_e / rho
    paper = -t_e + psi_inv_t / rho * (-(psi.T * a - eye) * f_l - sympy.diag(*K_E) * e
                                       - sympy.diag(*B_E) * e_dot)
    assert _zero(sympy.Matrix(law.law) - paper)


def test_constant_inertia_has_no_coriolis_blocks():
    """Constant inertias: C_E = C_EL = 0."""
    law = _law(True)
    assert _zero(law.C_E) and _zero(law.C_EL)


def test_full_file_law_cancels_the_hand_torque():
    """On the configuration-dependent file the joystick motors cancel T_q (Eq 18's −T_E)."""
    law = _law(False)
    t_q = sympy.Matrix(sympy.symbols("T_q1 T_q2", real=True))
    assert _zero(sympy.Matrix(law.law).jacobian(t_q) + sympy.eye(2))


def test_full_file_error_dynamics_verified_along_the_plant():
    """Eq 19 with the Lee–Li C_E was checked along the plant's own equations (not assumed)."""
    assert _law(False).closed_loop_verified.startswith("exact at 3 rational points")
    assert not _zero(_law(False).C_E)


def test_wrong_output_count_is_refused():
    """Two-axis bodies with one coordination output: SynthesisError naming the counts."""
    g, eqs, p = _plant(False)
    with pytest.raises(SynthesisError, match="1 coordination outputs"):
        pair_decomposition(g, master="joystick", slave="arm", outputs=["E1"], equations=eqs)


def test_non_linear_output_is_refused():
    """An output that is not A c_m − c_s (here a pressure) is refused."""
    g, eqs, p = _plant(False)
    with pytest.raises(SynthesisError, match="F_L1"):
        pair_decomposition(g, master="joystick", slave="arm", outputs=["E1", "F_L1"],
                           equations=eqs)


def test_unknown_input_is_refused():
    """A coordination input that is not a plant input is refused by name."""
    g, eqs, _ = _plant(True)
    with pytest.raises(SynthesisError, match="F_x1"):
        shape_coordination(g, _decomposition(True), inputs=["F_q1", "F_x1"], stiffness=K_E,
                           damping=B_E, equations=eqs)


def test_synthesize_backhoe_without_its_locked_step_names_the_unset_spool_commands():
    """Without [control.locked], `synthesize` runs Eq 13-19 and names the spool forces no step sets."""
    text = Path(load_model("backhoe_2dof").source).read_text()
    steps = 'steps = ["decompose", "coordinate", "locked"]'
    assert text.count(steps) == 1
    text = text.replace(steps, 'steps = ["decompose", "coordinate"]')
    start = text.index("[control.locked]")
    end = text.index("# ====", start)
    # the design constants only that table uses go with it (unused parameters are refused)
    names = set(re.findall(r'"([A-Za-z_][A-Za-z0-9_]*)"', text[start:end]))
    text = text[:start] + text[end:]
    text = "\n".join(line for line in text.splitlines()
                      if not any(line.startswith(f"{n} = {{") for n in names))
    with pytest.raises(SynthesisError, match="u_1, u_2 are set by no step"):
        synthesize(loads_model(text, source="backhoe_without_locked.toml"))
