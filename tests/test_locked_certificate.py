"""The closed-loop certificate of the locked-system design (synthesis.locked_certificate)."""

import functools
import json

import pytest
import sympy

from bondgraph import assign_causality, derive_state_equations, load_model, loads_model
from backhoe_laws import backhoe_law
from synthesis.certificate import PassivityResult
from synthesis.compose import CompositeCertificate
from synthesis.errors import SynthesisError
from synthesis.locked_certificate import (LockedLoopCertificate, desired_locked_certificate,
                                          locked_loop_certificate, shape_system_certificate)
from synthesis.locked_steps import pair_decomposition, shape_coordination

C_F, K_Q, G, W, K_T = sympy.symbols("C_F K_Q Gamma Omega K_T", positive=True)
V, Z, Z2, U, S = sympy.symbols("v_L_1 z_1 z2_1 u_ext_1 s_1", real=True)
PT = sympy.Symbol("Psi_t_11", real=True)

TWO_MASSES = '''
[model]
name = "two_masses"
[parameters]
m_1 = { value = 1.0, assume = ["positive"] }
m_2 = { value = 4.0, assume = ["positive"] }
a = { value = 2.0, assume = ["positive"] }
[elements.F_1]
kind = "Se"
[elements.F_2]
kind = "Se"
[elements.v_1]
kind = "1"
[elements.v_2]
kind = "1"
[elements.M_1]
kind = "I"
flow = "p_M_1/m_1"
[elements.M_2]
kind = "I"
flow = "p_M_2/m_2"
[elements.x_1]
kind = "Df"
at = "v_1"
integrate = true
[elements.x_2]
kind = "Df"
at = "v_2"
integrate = true
[[bonds]]
from = "F_1"
to = "v_1"
[[bonds]]
from = "v_1"
to = "M_1"
[[bonds]]
from = "F_2"
to = "v_2"
[[bonds]]
from = "v_2"
to = "M_2"
[outputs]
E = { expr = "a*x_1 - x_2" }
'''


def _zero(expr) -> bool:
    return sympy.simplify(expr) == 0


def _order4(**extra):
    return desired_locked_certificate(1, order=4, compliance=[C_F], flow_gain=[K_Q],
                                      pressure_gain=[G], valve_rate=[W], **extra)


@functools.cache
def _two_masses():
    """Decomposition and shape law of two masses (F_1 coordinates, F_2 is the environment)."""
    g = loads_model(TWO_MASSES, source="two_masses.toml")
    eqs = derive_state_equations(g, assign_causality(g))
    p = {x.name: x.symbol for x in g.parameters}
    d = pair_decomposition(g, master="M_1", slave="M_2", outputs=["E"], equations=eqs)
    k_e, b_e = sympy.symbols("K_E B_E", positive=True)
    sc = shape_coordination(g, d, inputs=["F_1"], stiffness=[k_e], damping=[b_e], equations=eqs)
    F_2 = next(u for u in eqs.inputs if u.name == "F_2")
    p_2 = next(x for x in eqs.states if x.name == "p_M_2")
    return d, sc, F_2, F_2 * p_2 / p["m_2"]


def _two_masses_certificate(supply_factor=1, order=4):
    d, sc, F_2, supply = _two_masses()
    consts = dict(compliance=[C_F], flow_gain=[K_Q], pressure_gain=[G],
                  valve_rate=[W]) if order == 4 else {}
    return locked_loop_certificate(d, sc, order=order, supply=supply_factor * supply,
                                   exogenous=[F_2], closed_loop="(cited check)", **consts)


def _backhoe(order: int):
    """The backhoe's law from the pipeline, with [control.locked] order = ``order`` (shared)."""
    return backhoe_law(order)


# -- the desired locked system, on its structure ------------------------------------------------
def test_order_4_desired_system_dissipates_leakage_and_valve_terms():
    """Order 4: dH_L/dt = v_L u_ext - K_T z^2 - K_Q Omega/Gamma z_2^2, proved."""
    res = _order4(leakage=[K_T])
    assert res.holds is True
    assert _zero(res.certificate.dissipation() - (K_T * Z**2 + K_Q * W / G * Z2**2))
    assert _zero(res.certificate.supply.expr - V * U)


def test_order_4_storage_is_eq28():
    """H_L = 1/2 M_L v_L^2 + 1/2 C_F z^2 + 1/2 K_Q/Gamma z_2^2 (M_L a free state)."""
    res = _order4()
    m = sympy.Symbol("M_L_11", real=True)
    assert _zero(res.certificate.storage.expr
                 - (m * V**2 + C_F * Z**2 + K_Q / G * Z2**2) / 2)


def test_order_4_fails_with_a_negative_valve_rate():
    """A negative Omega makes the desired system non-passive: the verifier does not prove it."""
    res = desired_locked_certificate(1, order=4, compliance=[C_F], flow_gain=[K_Q],
                                     pressure_gain=[G], valve_rate=[-W])
    assert res.holds is not True


def test_spool_layer_adds_its_signal_to_the_supply():
    """With a spool layer the supply gains z_2 K_Q Gamma^-1 s (s an input)."""
    res = _order4(spool_layer=True)
    assert res.holds is True
    assert _zero(res.certificate.supply.expr - (V * U + Z2 * K_Q / G * S))


def test_order_2_desired_system_is_lossless_with_the_z_power():
    """Order 2: dH_L/dt = v_L (u_ext + Psi_tilde z) exactly."""
    res = desired_locked_certificate(1, order=2)
    assert res.holds is True
    assert res.certificate.dissipation() == 0
    assert _zero(res.certificate.supply.expr - V * (U + PT * Z))


def test_unknown_order_is_refused():
    """order = 3 is neither design."""
    with pytest.raises(SynthesisError, match="order = 3"):
        desired_locked_certificate(1, order=3)


def test_order_4_without_constants_names_them():
    """Order 4 needs C_F, K_Q, Gamma, Omega; the message names the missing ones."""
    with pytest.raises(SynthesisError, match="flow_gain, pressure_gain"):
        desired_locked_certificate(1, order=4, compliance=[C_F], valve_rate=[W])


# -- the shape system ---------------------------------------------------------------------------
def test_shape_system_dissipates_b_e():
    """dW_E/dt = -E'^T B_E E' for a 2-axis shape system with free M_E(t), C_E - Mdot_E/2 skew."""
    b1, b2, k1, k2 = sympy.symbols("b1 b2 k1 k2", positive=True)
    E = sympy.symbols("E1 E2", real=True)
    Ed = sympy.symbols("Ed1 Ed2", real=True)
    res = shape_system_certificate(sympy.diag(k1, k2), sympy.diag(b1, b2), E=E, E_dot=Ed)
    assert res.holds is True
    assert _zero(res.certificate.dissipation() - (b1 * Ed[0]**2 + b2 * Ed[1]**2))


def test_shape_system_with_negative_damping_is_not_proved():
    """B_E < 0 pumps energy into the shape system: no certificate."""
    b, k = sympy.symbols("b k", positive=True)
    res = shape_system_certificate(sympy.Matrix([[k]]), sympy.Matrix([[-b]]),
                                   E=[sympy.Symbol("E", real=True)],
                                   E_dot=[sympy.Symbol("Ed", real=True)])
    assert res.holds is not True


# -- the composition on a small model ----------------------------------------------------------
def test_two_masses_certificate_holds_and_is_composite():
    """Two coordinated masses: the closed loop's certificate is a composite that holds."""
    c = _two_masses_certificate()
    assert isinstance(c, LockedLoopCertificate) and isinstance(c.composite, CompositeCertificate)
    assert c.holds is True and c.recheck() is True


def test_two_masses_storage_is_h_l_plus_w_e():
    """W = H_L + W_E: the two parts' storages."""
    c = _two_masses_certificate()
    parts = {p.name: p.certificate.storage.expr for p in c.composite.parts}
    assert set(parts) == {"desired locked system", "shape system"}
    assert _zero(c.composite.storage.expr - sum(parts.values()))


def test_two_masses_u_ext_is_the_environment_force():
    """u_ext = L^T P f_ext: the environment force F_2 on the slave (rho = 1, no master force)."""
    c = _two_masses_certificate()
    _, _, F_2, _ = _two_masses()
    assert _zero(dict(c.instance)["u_ext"][0] - F_2)


def test_a_supply_that_does_not_split_is_not_shown():
    """A supply twice the environment's power does not split: a PassivityResult, not shown."""
    c = _two_masses_certificate(supply_factor=2)
    assert isinstance(c, PassivityResult)
    assert c.holds is None and "does not split" in c.reason


def test_two_masses_order_2_lists_the_z_transient():
    """Order 2: the certificate holds and says the z-transient is not covered."""
    c = _two_masses_certificate(order=2)
    assert c.holds is True
    assert any("transient" in s for s in c.scope)


def test_scope_names_the_shape_channel():
    """The certificate says it does not cover the shape channel (passive w.r.t. s only at E = 0)."""
    text = _two_masses_certificate().describe()
    assert "NOT covered: the shape channel's power" in text and "only where E = 0" in text


# -- the backhoe through the pipeline ---------------------------------------------------------
@pytest.mark.slow
def test_backhoe_order_4_law_carries_a_certificate_that_holds():
    """`synthesize(backhoe_2dof)` now has a locked-loop certificate that holds."""
    law = _backhoe(4)
    assert isinstance(law.certificate, LockedLoopCertificate)
    assert law.certificate_holds is True
    assert "passivity certificate: holds" in law.describe()


@pytest.mark.slow
def test_backhoe_order_4_dissipation_by_part():
    """The locked part dissipates sum K_Qi Omega/Gamma_i z_2i^2, the shape part sum B_Ei E'_i^2."""
    law = _backhoe(4)
    c = law.certificate.composite
    dis = c.dissipation_by_part()
    n = {s.name: s for e in [c.storage.expr, *dis.values()] for s in e.free_symbols}
    locked = sum(n[f"K_Q{i}"] * n["Omega_v"] / n[f"Gamma_{i}"] * n[f"locked_z2_{i}"]**2
                 for i in (1, 2))
    shape = sum(n[f"B_E{i}"] * n[f"locked_E_dot_{i}"]**2 for i in (1, 2))
    assert _zero(dis["desired locked system"] - locked)
    assert _zero(dis["shape system"] - shape)


@pytest.mark.slow
def test_backhoe_order_4_cites_the_locked_steps_check():
    """The certificate's text cites the locked step's exact closed-loop check."""
    law = _backhoe(4)
    design = next(r.result for r in law.steps if r.name == "locked")
    assert design.verified in law.certificate.describe()


@pytest.mark.slow
def test_backhoe_u_ext_is_the_scaled_hand_torque_minus_environment_and_gravity():
    """u_ext_i = (rho/alpha_i) T_qi - F_ei - (dV/dx)_i (gravity lumped into the environment)."""
    law = _backhoe(4)
    c = law.certificate
    u = dict(c.instance)["u_ext"]
    g = load_model("backhoe_2dof")
    p = {x.name: x.symbol for x in g.parameters}
    eqs = derive_state_equations(g, assign_causality(g))
    w = {x.name: x for x in list(eqs.inputs) + list(eqs.states)}
    V_pot = g.element("arm").potential.value
    for i in (1, 2):
        want = (p["rho"] / p[f"alpha_{i}"] * w[f"T_q{i}"] - w[f"F_e{i}"]
                - sympy.diff(V_pot, w[f"q_arm_x{i}"]))
        assert _zero(u[i - 1] - want)


@pytest.mark.slow
def test_backhoe_shape_effort_is_rho_psi_t_te():
    """rho Psi^T T_E with T_E = T_q - rho^-1 Psi^-T (alpha Psi^T - I) F_e at g = 0 (SEED_MATH)."""
    law = _backhoe(4)
    inst = dict(law.certificate.instance)
    g = load_model("backhoe_2dof")
    p = {x.name: x.symbol for x in g.parameters}
    eqs = derive_state_equations(g, assign_causality(g))
    w = {x.name: x for x in eqs.inputs}
    d = next(r.result for r in law.steps if r.name == "decompose")
    Psi, A = sympy.Matrix(d.Psi), sympy.Matrix(d.scaling)
    T_q = sympy.Matrix([w["T_q1"], w["T_q2"]])
    F_e = sympy.Matrix([w["F_e1"], w["F_e2"]])
    want = p["rho"] * Psi.T * T_q - (Psi.T * A.T - sympy.eye(2)) * F_e
    got = sympy.Matrix(inst["rho Psi^T T_E"]).xreplace({p["g"]: 0})
    assert all(sympy.expand(e) == 0 for e in got - want)


@pytest.mark.slow
def test_backhoe_certificate_is_not_audited_against_the_declared_supply():
    """A run's audit integrates s_tele, which the certificate does not bound: no storage offered."""
    from codegen.closed_loop import audit_storage
    law = _backhoe(4)
    assert law.certificate_holds is True
    assert audit_storage(law, load_model("backhoe_2dof")) is None


@pytest.mark.slow
def test_backhoe_certificate_is_json_serialisable():
    """law.to_dict() carries the certificate (kind locked_loop, holds True) as JSON."""
    data = json.loads(json.dumps(_backhoe(4).to_dict()))
    assert data["certificate"]["holds"] is True
    assert data["certificate"]["kind"] == "locked_loop" and data["certificate"]["scope"]


@pytest.mark.slow
def test_backhoe_order_2_certificate_holds_with_the_z_transient_out_of_scope():
    """Order 2: H_L = 1/2 v_L^T M_L v_L is lossless with the z power, listed as not covered."""
    c = _backhoe(2).certificate
    assert isinstance(c, LockedLoopCertificate) and c.holds is True and c.order == 2
    locked = next(p.certificate for p in c.composite.parts if p.name == "desired locked system")
    assert locked.dissipation() == 0
    assert any("v_L^T Psi_tilde z" in s for s in c.scope)
