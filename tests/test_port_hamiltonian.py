"""The port-Hamiltonian structure ẋ = (J − R)∇H + g u, y = gᵀ∇H, against hand derivations."""

import functools
import json

import pytest
import sympy

from bondgraph import ModelError, load_model, loads_model
from bondgraph.causality import assign_causality
from bondgraph.equations import derive_state_equations
from bondgraph.errors import DerivativeCausality
from bondgraph.port_hamiltonian import (NoPortHamiltonianStructure, Obstruction, PortHamiltonian,
                                        derive_port_hamiltonian, port_hamiltonian_to_dict)


def real(name):
    return sympy.Symbol(name, real=True)


def params(graph) -> dict:
    return {p.name: p.symbol for p in graph.parameters}


def same(a, b) -> bool:
    return sympy.simplify(sympy.Matrix(a) - sympy.Matrix(b)).is_zero_matrix


@functools.cache
def ph_of(name: str, as_inputs: bool = False) -> PortHamiltonian:
    """The (immutable) structure of a shipped model, derived once per test session."""
    return derive_port_hamiltonian(load_model(name), modulated_sources_as_inputs=as_inputs)


def model(body: str, name: str = "case"):
    head = f'[model]\nname = "{name}"\ndescription = "test case"\nformat = 1\n'
    return loads_model(head + body, source=f"{name}.toml")


DRAG = '''
[parameters]
m = { value = 1.0, assume = ["positive"] }
c_d = { value = 0.5, assume = ["positive"] }

[elements.F]
kind = "Se"

[elements.v]
kind = "1"

[elements.M]
kind = "I"
energy = "p_M**2/(2*m)"

[elements.drag]
kind = "R"
effort = "LAW"

[[bonds]]
from = "F"
to = "v"

[[bonds]]
from = "v"
to = "M"

[[bonds]]
from = "v"
to = "drag"
'''

LEVER = '''
[parameters]
m1 = { value = 1.0, assume = ["positive"] }
m2 = { value = 2.0, assume = ["positive"] }
k = { value = 10.0, assume = ["positive"] }
r = { value = 0.5, assume = ["positive"] }

[inputs]
w = { unit = "1" }

[elements.F]
kind = "MSe"
effort = "r*w"

[elements.J1]
kind = "1"

[elements.M1]
kind = "I"
energy = "p_M1**2/(2*m1)"

[elements.lever]
kind = "MTF"
ratio = "r*(2 + cos(th))"

[elements.Z]
kind = "0"

[elements.K]
kind = "C"
effort = "k*q_K"

[elements.J2]
kind = "1"

[elements.M2]
kind = "I"
energy = "p_M2**2/(2*m2)"

[elements.th]
kind = "Df"
at = "J1"
integrate = true

[[bonds]]
from = "F"
to = "J1"

[[bonds]]
from = "J1"
to = "M1"

[[bonds]]
from = "J1"
to = "lever.1"

[[bonds]]
from = "lever.2"
to = "Z"

[[bonds]]
from = "Z"
to = "K"

[[bonds]]
from = "Z"
to = "J2"

[[bonds]]
from = "J2"
to = "M2"

[[signals]]
from = "th"
to = "lever"

[[signals]]
from = "w"
to = "F"
'''


# -- textbook models -----------------------------------------------------------------------

def test_mass_spring_damper_structure():
    """Mass–spring–damper: J couples p_M with q_K and x, R = diag(b, 0, 0), g = e_1."""
    ph = ph_of("mass_spring_damper")
    b = params(load_model("mass_spring_damper"))["b"]
    assert [s.name for s in ph.states] == ["p_M", "q_K", "x"]
    assert ph.J == sympy.Matrix([[0, -1, -1], [1, 0, 0], [1, 0, 0]])
    assert ph.R == sympy.diag(b, 0, 0)
    assert ph.g == sympy.Matrix([1, 0, 0])


def test_mass_spring_damper_gradient_and_output():
    """∇H is (p/m, k q, 0) (the position stores no energy) and y_F is the mass velocity."""
    ph = ph_of("mass_spring_damper")
    p = params(load_model("mass_spring_damper"))
    m, k = p["m"], p["k"]
    assert same(ph.grad_H, [real("p_M") / m, k * real("q_K"), 0])
    assert ph.outputs == (real("y_F"),)
    assert same(ph.output_map, [real("p_M") / m])


def test_rlc_circuit_structure():
    """Series RLC: canonical J between flux and charge, R = diag(resistance, 0), g = e_1."""
    ph = ph_of("rlc_circuit")
    p = params(load_model("rlc_circuit"))
    assert ph.J == sympy.Matrix([[0, -1], [1, 0]])
    assert ph.R == sympy.diag(p["resistance"], 0)
    assert ph.g == sympy.Matrix([1, 0])
    assert same(ph.output_map, [real("p_L") / p["inductance"]])


def test_dc_motor_gyrator_gives_skew_entry():
    """DC motor: the GY couples winding and rotor skew-symmetrically, scaled by the rotor's
    share J_m/J_eff of the combined inertia J_eff = J_m + J_L/N² (the load is dependent)."""
    ph = ph_of("dc_motor_gear_load")
    p = params(load_model("dc_motor_gear_load"))
    share = p["J_m"] / (p["J_m"] + p["J_L"] / p["N"] ** 2)
    assert same([ph.J[0, 1]], [-p["k_m"] * share])
    assert same([ph.J[1, 0]], [p["k_m"] * share])
    assert ph.J[0, 0] == ph.J[1, 1] == 0


def test_dc_motor_dissipation_and_inputs():
    """DC motor: R = diag(R_arm, b_m·share², 0) and the load torque enters through −share/N."""
    ph = ph_of("dc_motor_gear_load")
    p = params(load_model("dc_motor_gear_load"))
    share = p["J_m"] / (p["J_m"] + p["J_L"] / p["N"] ** 2)
    assert same(ph.R, sympy.diag(p["R_arm"], p["b_m"] * share ** 2, 0))
    assert same(ph.g, [[1, 0], [0, -share / p["N"]], [0, 0]])


def test_dc_motor_load_port_output_is_minus_load_speed():
    """The load torque's bond points into it, so its conjugate output is −ω_L = −ω_m/N."""
    ph = ph_of("dc_motor_gear_load")
    p = params(load_model("dc_motor_gear_load"))
    assert ph.inputs == (real("V_a"), real("T_L"))
    assert same([ph.output_map[1]], [-real("p_rotor") / (p["J_m"] * p["N"])])


def test_coupled_inertias_combined_storage():
    """Two rigidly coupled masses: H = (m1 + m2)p²/(2m1²) in the state p_M1, y_F = p_M1/m1."""
    ph = ph_of("coupled_inertias")
    p = params(load_model("coupled_inertias"))
    m1, m2, b = p["m1"], p["m2"], p["b"]
    pm = real("p_M1")
    assert same([ph.H], [(m1 + m2) * pm ** 2 / (2 * m1 ** 2)])
    assert same(ph.R, sympy.diag(b * m1 ** 2 / (m1 + m2) ** 2, 0))
    assert same(ph.g, [m1 / (m1 + m2), 0])
    assert same(ph.output_map, [pm / m1])


def test_two_link_arm_hamiltonian():
    """Two-link arm: H = ½pᵀM(q)⁻¹p + V with the file's mass matrix and potential."""
    g = load_model("two_link_arm")
    el = g.element("arm")
    pv = sympy.Matrix([real("p_arm_w1"), real("p_arm_w2")])
    expected = (pv.T * sympy.Matrix(el.mass_matrix.value).inv() * pv)[0, 0] / 2 \
        + el.potential.value
    assert sympy.simplify(ph_of("two_link_arm").H - expected) == 0


def test_two_link_arm_canonical_structure():
    """Two-link arm: J is the canonical symplectic coupling, R = diag(b1, b2, 0, 0), g = [I; 0]."""
    ph = ph_of("two_link_arm")
    p = params(load_model("two_link_arm"))
    assert [s.name for s in ph.states] == ["p_arm_w1", "p_arm_w2", "q_arm_th1", "q_arm_th2"]
    z, i2 = sympy.zeros(2), sympy.eye(2)
    assert ph.J == sympy.Matrix(sympy.BlockMatrix([[z, -i2], [i2, z]]))
    assert ph.R == sympy.diag(p["b1"], p["b2"], 0, 0)
    assert ph.g == sympy.Matrix(sympy.BlockMatrix([[i2], [z]]))


def test_two_link_arm_gradient_has_coriolis_terms():
    """∂H/∂q_th2 is the gradient of H and depends on the momenta (the Coriolis-like terms)."""
    ph = ph_of("two_link_arm")
    th2 = real("q_arm_th2")
    assert sympy.simplify(sympy.diff(ph.H, th2) - ph.grad_H[3]) == 0
    assert {real("p_arm_w1"), real("p_arm_w2")} <= ph.grad_H[3].free_symbols


def test_rr_algebraic_loop_structure_and_feedthrough():
    """R–R loop: R = 1/(R1 + R2), g = R1/(R1 + R2), and the shunt gives S = R1 R2/(R1 + R2)."""
    ph = ph_of("rr_algebraic_loop")
    p = params(load_model("rr_algebraic_loop"))
    r1, r2, c = p["R_shunt"], p["R_series"], p["capacitance"]
    assert same(ph.R, [1 / (r1 + r2)])
    assert same(ph.g, [r1 / (r1 + r2)])
    assert same(ph.S, [r1 * r2 / (r1 + r2)]) and ph.P == sympy.zeros(1, 1)
    u_a = r1 * (real("I_s") - (r1 * real("I_s") - real("q_C1") / c) / (r1 + r2))
    assert same(ph.port_output_map, [u_a])
    assert ph.checks.dissipation_psd is True


def test_modulated_transformer_gives_state_dependent_j():
    """An MTF whose ratio follows a detector state gives J(x), still skew, power balance exact."""
    ph = derive_port_hamiltonian(model(LEVER))
    th, r = real("th"), params(model(LEVER))["r"]
    assert same([ph.J[0, 1]], [-1 / (r * (2 + sympy.cos(th)))])
    assert ph.checks.j_skew and ph.power_balance_residual() == 0


def test_source_modulated_by_a_command_is_an_input_with_a_value():
    """An MSe driven by a declared command is a power port; its law is in input_values."""
    ph = derive_port_hamiltonian(model(LEVER))
    r = params(model(LEVER))["r"]
    assert ph.inputs == (real("F"),)
    assert ph.input_values == {real("F"): r * real("w")}
    assert ph.signals == (real("w"),)


# -- nonlinear resistors -------------------------------------------------------------------

def test_quadratic_drag_is_written_by_its_secant():
    """Drag e = c_d·f·|f| gives the state-dependent R(x) = c_d·|p_M|/m ⪰ 0."""
    g = model(DRAG.replace("LAW", "c_d*f*abs(f)"))
    ph = derive_port_hamiltonian(g)
    p = params(g)
    assert same(ph.R, [p["c_d"] * sympy.Abs(real("p_M")) / p["m"]])
    assert ph.checks.r_psd is True


def test_coulomb_friction_is_refused():
    """A Coulomb law b·sign(f) has no bounded secant at f = 0: no structure, naming the element."""
    g = model(DRAG.replace("LAW", "c_d*sign(f)"))
    with pytest.raises(NoPortHamiltonianStructure, match="'drag'.*not defined at f = 0") as info:
        derive_port_hamiltonian(g)
    assert info.value.obstruction is Obstruction.NONLINEAR_RESISTOR


def test_hydraulic_chamber_orifice_is_refused():
    """The orifice's secant sqrt|e|·sign(e)/e is unbounded at zero drop: refused, naming it."""
    with pytest.raises(NoPortHamiltonianStructure, match="'orifice'.*unbounded at e = 0") as info:
        derive_port_hamiltonian(load_model("hydraulic_chamber_orifice"))
    assert info.value.element == "orifice"


def test_negative_resistance_fails_the_psd_check():
    """A damper declared negative gives a structure whose R ⪰ 0 check is False, with a reason."""
    text = DRAG.replace("LAW", "c_d*f").replace('c_d = { value = 0.5, assume = ["positive"] }',
                                                 'c_d = { value = -0.5, assume = ["negative"] }')
    ph = derive_port_hamiltonian(model(text))
    assert ph.checks.r_psd is False and "negative" in ph.checks.r_reason


def test_unsigned_resistance_leaves_the_psd_check_undecided():
    """A damper without a sign assumption leaves R ⪰ 0 undecided (None)."""
    text = DRAG.replace("LAW", "c_d*f").replace('c_d = { value = 0.5, assume = ["positive"] }',
                                                 'c_d = { value = 0.5 }')
    ph = derive_port_hamiltonian(model(text))
    assert ph.checks.r_psd is None and "undecided" in ph.checks.r_reason


# -- state-modulated sources: the seeds ----------------------------------------------------

def test_hydraulic_seed_refused_naming_the_valve():
    """The seed's valve MSf follows the spool state x_v: refused with a message naming it."""
    with pytest.raises(NoPortHamiltonianStructure,
                       match=r"element 'valve' \(MSf\) is modulated by the state x_v") as info:
        derive_port_hamiltonian(load_model("hydraulic_teleop_1dof"))
    assert info.value.obstruction is Obstruction.STATE_MODULATED_SOURCE


def test_backhoe_refused_for_its_state_modulated_valves():
    """The backhoe's valves follow the spool positions and chamber pressures: refused."""
    with pytest.raises(NoPortHamiltonianStructure,
                       match=r"'valve_cap1' \(MSf\) is modulated by the states q_spool_spring1, "
                             r"q_oil_cap1, q_oil_rod1"):
        derive_port_hamiltonian(load_model("backhoe_2dof"))


def test_backhoe_structure_with_valve_flows_as_inputs():
    """With the valve flows as free ports, the backhoe's J couples arm and chambers by the
    piston areas (Eq 12's A_1, −A_2 entries), R is the spool drags' 1/b_sp (the Ω̄ of Eq 1),
    and the valves are feedback inputs."""
    ph = ph_of("backhoe_2dof", True)
    p = params(load_model("backhoe_2dof"))
    names = [s.name for s in ph.states]
    v1, cap1, rod1 = (names.index(n) for n in ("p_arm_v1", "q_oil_cap1", "q_oil_rod1"))
    assert ph.J[v1, cap1] == p["A_c1"] and ph.J[v1, rod1] == -p["A_r1"]
    assert ph.J[cap1, v1] == -p["A_c1"] and ph.J[rod1, v1] == p["A_r1"]
    R = sympy.Matrix(ph.R)
    for i in (1, 2):
        k = names.index(f"q_spool_spring{i}")
        assert R[k, k] == 1 / p[f"b_sp{i}"]
        R[k, k] = 0
    assert R.is_zero_matrix
    assert [u.name for u in ph.feedback_inputs] == ["valve_cap1", "valve_rod1", "valve_cap2",
                                                    "valve_rod2"]


# -- the invariant over every shipped model ------------------------------------------------

def test_every_model_has_a_verified_structure_or_a_clear_refusal(model_path):
    """Each file in models/: the structure reproduces the equations and the power balance holds
    symbolically, with J skew and R ⪰ 0 — or a refusal that names the element."""
    try:
        ph = ph_of(model_path.stem)
    except NoPortHamiltonianStructure as exc:
        assert exc.element and f"'{exc.element}'" in str(exc)
        return
    c = ph.checks
    assert c.reproduces_state_equations and c.power_balance and c.j_skew
    assert c.r_psd is True and c.dissipation_psd is True
    assert ph.power_balance_residual() == 0
    assert (ph.J + ph.J.T).is_zero_matrix and (ph.R - ph.R.T).is_zero_matrix


def test_structure_reproduces_the_state_equations():
    """(J − R)∇H + g u equals the derived right-hand side exactly (two-link arm)."""
    g = load_model("two_link_arm")
    eqs = derive_state_equations(g, assign_causality(g))
    assert same(ph_of("two_link_arm").rhs, eqs.rhs)


def test_given_equations_are_used():
    """Passing the causality and the equations gives the same structure."""
    g = load_model("rlc_circuit")
    c = assign_causality(g)
    ph = derive_port_hamiltonian(g, c, equations=derive_state_equations(g, c))
    assert ph == ph_of("rlc_circuit")


# -- options of derive_state_equations -----------------------------------------------------

def test_coenergy_option_gives_rhs_in_coenergies():
    """With co-energy symbols, the mass–spring–damper's rhs is F − z_K − b z_M, z_M, z_M."""
    g = load_model("mass_spring_damper")
    zm, zk = sympy.Symbol("z_M"), sympy.Symbol("z_K")
    eqs = derive_state_equations(g, assign_causality(g), coenergy={"p_M": zm, "q_K": zk})
    b = params(g)["b"]
    assert same(eqs.rhs, [real("F") - zk - b * zm, zm, zm])


def test_coenergy_option_refuses_dependent_storage():
    """The co-energy form is refused with storage in derivative causality."""
    g = load_model("coupled_inertias")
    with pytest.raises(DerivativeCausality, match="M2"):
        derive_state_equations(g, assign_causality(g), coenergy={"p_M1": sympy.Symbol("z")})


def test_source_symbols_option_makes_constant_sources_inputs():
    """With source_symbols, the constant supply of the orifice model is the input 'supply'."""
    g = load_model("hydraulic_chamber_orifice")
    eqs = derive_state_equations(g, assign_causality(g), source_symbols=True)
    assert real("supply") in eqs.inputs
    assert real("supply") in eqs.rhs[0].free_symbols


# -- output forms --------------------------------------------------------------------------

def test_to_dict_is_json_and_sympifies_back():
    """The --json form round-trips through JSON and its expressions sympify to the matrices."""
    ph = ph_of("dc_motor_gear_load")
    d = json.loads(json.dumps(port_hamiltonian_to_dict(ph)))
    assert d["states"] == ["p_winding_L", "p_rotor", "theta_L"]
    names = {s.name: s for s in ph.J.free_symbols}      # N is also sympy's N(): pass locals
    j = sympy.Matrix([[sympy.sympify(e, locals=names) for e in row] for row in d["J"]])
    assert j == ph.J
    assert d["checks"]["power_balance"] is True


def test_describe_names_the_model_variables():
    """describe() lists the states, the matrices, y_<source> and the checks."""
    text = ph_of("mass_spring_damper").describe()
    assert "states: p_M, q_K, x" in text and "y_F = p_M/m" in text
    assert "R positive semidefinite: yes" in text


def test_refusal_is_a_model_error():
    """NoPortHamiltonianStructure is a ModelError and a ValueError."""
    assert issubclass(NoPortHamiltonianStructure, ModelError)
    assert issubclass(NoPortHamiltonianStructure, ValueError)
