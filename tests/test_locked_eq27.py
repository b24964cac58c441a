"""The backhoe's locked-system law (``locked_plant``) against the paper's Eq 18, 22-27 (1-DOF).

The plant is an inline 1-DOF model on which the paper's Eq 20-29 are exact: constant
inertias (joystick m_q driven by the hand T_q and the motor F_q, slave mass m_x against
the environment F_e, Eq 8/9), a single-rod cylinder with compressible chambers of
constant volume (Eq 2) and the paper's linearised passive valve (Eq 1 with Eq 3, K_Q and
K_T constant): xdot_v = -Omega x_v + F_x - Gamma F_L, Q_1 = A_1 (K_Q x_v - K_T F_L),
Q_2 = A_2 (K_Q x_v - K_T F_L), F_L = A_1 P_1 - A_2 P_2. The [control.locked] design
constants are the plant's own (K_Q, K_T, Gamma, Omega and the compliance C_F of Eq 15),
so the desired system is the paper's Eq 21.

The references are built here from SEED_MATH.md ("Paper 001": Eq 13, 14, 16, T_E, 18,
22-24, 26, 27), with time derivatives taken along the plant's equations (Eq 1, 2, 8, 9,
written out below) closed by the reference joystick law, and compared exactly with the
synthesized law (its definitions substituted, the exogenous derivatives kept as the law's
symbols ``T_h_d1`` ... ``F_env_d2``). Finally the law, put into those plant equations,
must give both hydraulic rows of Eq 21.
"""

import functools

import sympy

from bondgraph import assign_causality, derive_state_equations, loads_model
from synthesis import synthesize

#: 1-DOF teleoperator with the paper's Eq 1 valve. The spool is a 1-junction with the
#: command F_x (Se), a centring C of rate Omega, a unit drag R and an MSe absorbing
#: Gamma*F_L, so that xdot_v = F_x - Omega x_v - Gamma F_L exactly (Eq 1).
MODEL = '''
[model]
name = "locked_eq27_1dof"
description = "1-DOF hydraulic teleoperator with the paper's linear passive valve (Eq 1-3)"
format = 1

[parameters]
m_q = { value = 2.0e-3, assume = ["positive"], description = "joystick inertia" }
m_x = { value = 10.0, assume = ["positive"], description = "slave mass" }
A_1 = { value = 1.1e-3, assume = ["positive"], description = "cap-side area" }
A_2 = { value = 8.5e-4, assume = ["positive"], description = "rod-side area" }
V_1 = { value = 2.5e-4, assume = ["positive"], description = "cap-side volume (constant)" }
V_2 = { value = 2.0e-4, assume = ["positive"], description = "rod-side volume (constant)" }
beta = { value = 1.0e9, assume = ["positive"], description = "bulk modulus" }
K_Q = { value = 20.0, assume = ["positive"], description = "flow gain (Eq 3, constant)" }
K_T = { value = 1.0e-9, assume = ["positive"], description = "pressure gain (Eq 3)" }
Gamma = { value = 1.0e-4, assume = ["positive"], description = "valve force feedback (Eq 1)" }
Omega = { value = 200.0, assume = ["positive"], description = "valve centring rate (Eq 1)" }
alpha = { value = 0.127, assume = ["positive"], description = "kinematic scaling (Eq 11)" }
rho = { value = 800.0, assume = ["positive"], description = "power scaling (Eq 10)" }
K_E = { value = 2.0e4, assume = ["positive"], description = "coordination stiffness (Eq 19)" }
B_E = { value = 2.0e3, assume = ["positive"], description = "coordination damping (Eq 19)" }

[elements.T_q]
kind = "Se"
description = "hand torque (operator)"
[elements.F_q]
kind = "Se"
description = "joystick motor torque (command)"
[elements.joystick_rate]
kind = "1"
[elements.joystick]
kind = "I"
flow = "p_joystick/m_q"
[elements.q]
kind = "Df"
at = "joystick_rate"
integrate = true
[elements.qdot]
kind = "Df"
at = "joystick_rate"

[elements.F_x]
kind = "Se"
description = "valve command (Eq 1)"
[elements.spool_rate]
kind = "1"
[elements.spool]
kind = "C"
effort = "Omega*q_spool"
description = "x_v = q_spool; effort Omega x_v"
[elements.F_sp]
kind = "De"
at = "spool_rate_spool"
[elements.spool_drag]
kind = "R"
flow = "e"
[elements.load_feedback]
kind = "MSe"
effort = "Gamma*(A_1*P_1 - A_2*P_2)"
description = "the valve's load-force feedback Gamma F_L (Eq 1)"

[elements.valve_cap]
kind = "MSf"
flow = "A_1*(K_Q*F_sp/Omega - K_T*(A_1*P_1 - A_2*P_2))"
description = "Q_1 (Eq 3)"
[elements.valve_rod]
kind = "MSf"
flow = "-A_2*(K_Q*F_sp/Omega - K_T*(A_1*P_1 - A_2*P_2))"
description = "-Q_2 into the rod chamber (Eq 3)"
[elements.cap]
kind = "0"
[elements.P_1]
kind = "De"
at = "cap"
[elements.oil_cap]
kind = "C"
effort = "beta*q_oil_cap/V_1"
[elements.cap_area]
kind = "TF"
ratio = "A_1"
[elements.cylinder_rate]
kind = "1"
[elements.rod_area]
kind = "TF"
ratio = "1/A_2"
[elements.rod]
kind = "0"
[elements.P_2]
kind = "De"
at = "rod"
[elements.oil_rod]
kind = "C"
effort = "beta*q_oil_rod/V_2"
[elements.piston]
kind = "I"
flow = "p_piston/m_x"
[elements.x]
kind = "Df"
at = "cylinder_rate"
integrate = true
[elements.xdot]
kind = "Df"
at = "cylinder_rate"
[elements.F_e]
kind = "Se"
description = "environment force against +x (supplies -F_e xdot)"

[[bonds]]
from = "T_q"
to = "joystick_rate"
[[bonds]]
from = "F_q"
to = "joystick_rate"
[[bonds]]
from = "joystick_rate"
to = "joystick"
[[bonds]]
from = "F_x"
to = "spool_rate"
[[bonds]]
from = "spool_rate"
to = "spool"
[[bonds]]
from = "spool_rate"
to = "spool_drag"
[[bonds]]
from = "spool_rate"
to = "load_feedback"
[[bonds]]
from = "valve_cap"
to = "cap"
[[bonds]]
from = "cap"
to = "oil_cap"
[[bonds]]
from = "cap"
to = "cap_area.1"
[[bonds]]
from = "cap_area.2"
to = "cylinder_rate"
[[bonds]]
from = "cylinder_rate"
to = "rod_area.1"
[[bonds]]
from = "rod_area.2"
to = "rod"
[[bonds]]
from = "rod"
to = "oil_rod"
[[bonds]]
from = "valve_rod"
to = "rod"
[[bonds]]
from = "cylinder_rate"
to = "piston"
[[bonds]]
from = "cylinder_rate"
to = "F_e"

[[signals]]
from = "F_sp"
to = "valve_cap"
[[signals]]
from = "P_1"
to = "valve_cap"
[[signals]]
from = "P_2"
to = "valve_cap"
[[signals]]
from = "F_sp"
to = "valve_rod"
[[signals]]
from = "P_1"
to = "valve_rod"
[[signals]]
from = "P_2"
to = "valve_rod"
[[signals]]
from = "P_1"
to = "load_feedback"
[[signals]]
from = "P_2"
to = "load_feedback"

[ports.operator]
element = "T_q"
role = "operator"
[ports.environment]
element = "F_e"
role = "environment"
[ports.joystick_motor]
element = "F_q"
role = "command"
[ports.valve_command]
element = "F_x"
role = "command"

[outputs]
qm = "q"
xs = "x"
qd = "qdot"
xd = "xdot"
x_v = "q_spool"
P_c = "P_1"
P_r = "P_2"
F_L = "A_1*P_1 - A_2*P_2"
E = "alpha*q - x"
T_h = "T_q"
F_env = "F_e"
s_tele = "rho*T_q*qdot - F_e*xdot"

[control]
sample_rate = 1000.0
measured = ["qm", "xs", "qd", "xd", "x_v", "P_c", "P_r", "T_h", "F_env"]
supply = "s_tele"
steps = ["decompose", "coordinate", "locked"]

[control.decompose]
procedure = "pair_decomposition"
master = "joystick"
slave = "piston"
outputs = ["E"]
power_scaling = "rho"

[control.coordinate]
procedure = "shape_coordination"
inputs = ["F_q"]
stiffness = ["K_E"]
damping = ["B_E"]

[control.locked]
procedure = "locked_plant"
order = 4
commands = ["F_x"]
load_forces = ["F_L"]
flow_gain = ["K_Q"]
leakage = ["K_T"]
pressure_gain = ["Gamma"]
valve_rate = ["Omega"]
compliance = ["1/(A_1**2*beta/V_1 + A_2**2*beta/V_2)"]
'''

#: The exogenous derivatives the law reads, by the names locked_plant gives them.
SIGNAL_DERIVATIVES = ("F_env_d1", "F_env_d2", "T_h_d1", "T_h_d2")


@functools.cache
def _graph():
    """The inline model, loaded."""
    return loads_model(MODEL, source="tests/test_locked_eq27.py:MODEL")


@functools.cache
def _law():
    """The synthesized control law of the inline model (decompose, coordinate, locked)."""
    return synthesize(_graph())


def _locked_design():
    """The locked_plant step's LockedPlantDesign."""
    return next(s.result for s in _law().steps if s.procedure == "locked_plant")


def _expanded(expr):
    """``expr`` with the law's definitions substituted, the exogenous derivatives kept."""
    keep = {sympy.Symbol(n, real=True) for n in SIGNAL_DERIVATIVES}
    for d in reversed(_law().definitions):
        if d.symbol not in keep:
            expr = expr.xreplace({d.symbol: d.expr})
    return expr


def _command(name):
    """The law's command ``name`` in measured signals, parameters and exogenous derivatives."""
    return _expanded(next(c.expr for c in _law().commands if c.name == name))


def _zero(expr) -> bool:
    """Exactly zero as a rational function."""
    return sympy.cancel(sympy.together(expr)) == 0


@functools.cache
def _paper():
    """SEED_MATH's Paper 001 expressions in the law's measured symbols (1-DOF, constant M)."""
    p = {prm.name: prm.symbol for prm in _graph().parameters}
    s = {sig.symbol.name: sig.symbol for sig in _law().measured}
    m_q, m_x, A_1, A_2, V_1, V_2, beta = (p[n] for n in ("m_q", "m_x", "A_1", "A_2", "V_1",
                                                          "V_2", "beta"))
    K_Q, K_T, Gam, Om, alpha, rho, K_E, B_E = (p[n] for n in ("K_Q", "K_T", "Gamma", "Omega",
                                                               "alpha", "rho", "K_E", "B_E"))
    q, x, qd, xd, x_v, P_1, P_2, T_q, F_e = (s[n] for n in ("qm", "xs", "qd", "xd", "x_v",
                                                             "P_c", "P_r", "T_h", "F_env"))
    d1, d2, d3 = ({w: sympy.Symbol(f"{w}_d{k}", real=True) for w in ("T_h", "F_env")}
                  for k in (1, 2, 3))
    F_x = sympy.Symbol("F_x_plant", real=True)           # the plant's valve input
    F_L = A_1 * P_1 - A_2 * P_2                           # Eq 2
    E, E_dot = alpha * q - x, alpha * qd - xd             # Eq 11
    Psi = alpha * m_x / (rho * m_q + alpha ** 2 * m_x)    # Eq 14 (1-DOF)
    Psi_t = 1 / (alpha * Psi)                             # Eq 21: (alpha Psi)^-1
    T_E = T_q - (alpha * Psi - 1) * F_e / (rho * Psi)     # T_q - rho^-1 Psi^-T (aPsi^T - I) F_e
    F_q = -T_E + (-(alpha * Psi - 1) * F_L - K_E * E - B_E * E_dot) / (rho * Psi)  # Eq 18
    C_F = 1 / (A_1 ** 2 * beta / V_1 + A_2 ** 2 * beta / V_2)                     # Eq 15
    flow = K_Q * x_v - K_T * F_L                          # Q_i / A_i (Eq 3)
    rates = {q: qd, x: xd,
             qd: (F_q + T_q) / m_q,                       # Eq 9, closed by Eq 18
             xd: (F_L - F_e) / m_x,                       # Eq 8
             P_1: beta / V_1 * (A_1 * flow - A_1 * xd),   # Eq 2
             P_2: beta / V_2 * (-A_2 * flow + A_2 * xd),
             x_v: -Om * x_v + F_x - Gam * F_L,            # Eq 1
             T_q: d1["T_h"], F_e: d1["F_env"],
             d1["T_h"]: d2["T_h"], d1["F_env"]: d2["F_env"],
             d2["T_h"]: d3["T_h"], d2["F_env"]: d3["F_env"]}

    def ddt(e):
        return sum((sympy.diff(e, v) * r for v, r in rates.items()), sympy.Integer(0))

    v_L = alpha * (1 - alpha * Psi) * qd + alpha * Psi * xd          # Eq 13
    u_ext = rho / alpha * T_q - F_e                                  # Eq 21
    locked_rhs = rho / alpha * (F_q + T_q) + F_L - F_e               # Eq 16, v_L row
    D = locked_rhs - Psi_t * F_L - u_ext                             # Eq 22
    z_F = D / Psi_t
    z2_rel = (((Psi_t - 1) * v_L + (1 - alpha * Psi) * E_dot + K_T * z_F + C_F * ddt(z_F))
              / K_Q)                                                 # Eq 23: z_2 - x_v
    Om_bar = K_Q * Om / Gam                                          # Eq 1
    F_x27 = Gam / K_Q * (-K_Q * z_F - Om_bar * z2_rel - K_Q / Gam * ddt(z2_rel))   # Eq 27
    D_prime = K_Q * z_F + K_Q / Gam * (Om * z2_rel + ddt(z2_rel))                  # Eq 26
    return dict(F_q=F_q, z_F=z_F, z=F_L + z_F, z_2=x_v + z2_rel, F_x27=F_x27,
                F_x26=-Gam / K_Q * D_prime, C_F=C_F, plant_input=F_x, rates=rates,
                d3=set(d3.values()), Om=Om, Gam=Gam, Psi_t=Psi_t, v_L=v_L)


def test_inline_spool_state_equation_is_eq_1():
    """The inline plant's spool obeys Eq 1: xdot_v = -Omega x_v + F_x - Gamma F_L."""
    g = _graph()
    eqs = derive_state_equations(g, assign_causality(g))
    p = {prm.name: prm.symbol for prm in g.parameters}
    u = {w.name: w for w in eqs.inputs}
    rhs = dict(zip(eqs.states, eqs.rhs))
    x_v = next(s for s in eqs.states if s.name == "q_spool")
    P_1, P_2 = (p["beta"] * next(s for s in eqs.states if s.name == n) / p[v]
                for n, v in (("q_oil_cap", "V_1"), ("q_oil_rod", "V_2")))
    F_L = p["A_1"] * P_1 - p["A_2"] * P_2
    assert _zero(rhs[x_v] - (-p["Omega"] * x_v + u["F_x"] - p["Gamma"] * F_L))


def test_design_compliance_is_eq_15():
    """locked_plant's plant compliance C_F equals Eq 15's (A_1^2 beta/V_1 + A_2^2 beta/V_2)^-1."""
    assert _zero(_locked_design().C_F[0, 0] - _paper()["C_F"])


def test_joystick_law_is_eq_18():
    """The joystick motor law (shape_coordination) equals Eq 18 in 1-DOF: F_q = -T_E + ...."""
    assert _zero(_command("F_q") - _paper()["F_q"])


def test_law_needs_the_first_two_derivatives_of_hand_torque_and_environment_force():
    """The locked law reads exactly T_h_d1, T_h_d2, F_env_d1, F_env_d2 (D(t) and derivatives)."""
    assert sorted(map(str, _locked_design().signal_derivatives)) == list(SIGNAL_DERIVATIVES)


def test_locked_force_error_offset_is_eq_22():
    """z_F = z - F_L of the design equals Eq 22's Psi_tilde^-1 D(t)."""
    assert _zero(_expanded(_locked_design().z_F[0]) - _paper()["z_F"])


def test_z_2_is_eq_23_with_the_shape_velocity_term():
    """The design's z_2 equals Eq 23, (I - alpha Psi) E_dot term included."""
    assert _zero(_expanded(_locked_design().z_2[0]) - _paper()["z_2"])


def test_reference_valve_command_is_explicit():
    """Eq 27's right-hand side is independent of the valve input and of third derivatives."""
    ref = _paper()
    assert all(_zero(sympy.diff(ref["F_x27"], w)) for w in {ref["plant_input"]} | ref["d3"])


def test_valve_command_is_eq_27():
    """The valve command equals Eq 27: K_Q Gamma^-1 F_x = -K_Q z_F - Omega_bar (z_2 - x_v) - ..."""
    assert _zero(_command("F_x") - _paper()["F_x27"])


def test_valve_command_is_eq_26():
    """The locked_plant valve command equals Eq 26's form F_x = -Gamma K_Q^-1 D'(t)."""
    assert _zero(_command("F_x") - _paper()["F_x26"])


def test_perturbed_pressure_gain_breaks_eq_27():
    """The comparison can fail: Eq 27 with Gamma doubled differs from the law."""
    ref = _paper()
    assert not _zero(_command("F_x") - ref["F_x27"].xreplace({ref["Gam"]: 2 * ref["Gam"]}))


def test_law_closes_the_desired_locked_system_eq_21():
    """Along Eq 1, 2, 8, 9 closed by Eq 18 and the law, both hydraulic rows of Eq 21 hold."""
    ref = _paper()
    p = {prm.name: prm.symbol for prm in _graph().parameters}
    K_Q, K_T = p["K_Q"], p["K_T"]
    rates = {v: r.xreplace({ref["plant_input"]: _command("F_x")}) for v, r in ref["rates"].items()}

    def ddt(e):
        return sum((sympy.diff(e, v) * r for v, r in rates.items()), sympy.Integer(0))

    z, z_2, Psi_t, v_L = ref["z"], ref["z_2"], ref["Psi_t"], ref["v_L"]
    row_z = ref["C_F"] * ddt(z) - (-Psi_t * v_L - K_T * z + K_Q * z_2)
    row_z2 = K_Q / ref["Gam"] * ddt(z_2) - (-K_Q * z - K_Q * ref["Om"] / ref["Gam"] * z_2)
    assert _zero(row_z) and _zero(row_z2)
