"""The locked-system design (Eq 20–29 and Eq 33 of the backhoe paper), for any k."""

import functools
import json
import random

import pytest
import sympy

from synthesis import passive_decomposition
from synthesis.errors import SynthesisError
from synthesis.locked import locked_system_design

T = sympy.Symbol("t", real=True)


def real(names, **kw):
    return sympy.symbols(names, real=True, **kw)


# -- an independent time derivative: sympy functions of t, not the module's chain rule ----
def along(expr, states, rhs, exogenous):
    """d/dt expr along ``states' = rhs``; exogenous w are functions of t (w_dk = w^(k))."""
    fun = {x: sympy.Function(x.name, real=True)(T) for x in states}
    sig = {w: sympy.Function(w.name, real=True)(T) for w in exogenous}
    to_t = {**fun, **sig}
    for w in exogenous:
        for n in range(1, 5):
            to_t[sympy.Symbol(f"{w.name}_d{n}", real=True)] = sympy.diff(sig[w], T, n)
    d = sympy.diff(expr.xreplace(to_t), T)
    d = d.xreplace({sympy.Derivative(fun[x], T): f.xreplace(to_t)
                    for x, f in zip(states, rhs)})
    d = d.xreplace({sympy.diff(sig[w], T, n): sympy.Symbol(f"{w.name}_d{n}", real=True)
                    for w in exogenous for n in range(1, 6)})
    return d.xreplace({f: s for s, f in {**fun, **sig}.items()})


def closed_rhs(design):
    return [f.xreplace(dict(zip(design.valve_command, design.valve_law))) for f in design.rhs]


def zero(expr):
    """Exactly 0: its normal form in the field of rational functions of its symbols is 0."""
    gens = sorted(expr.free_symbols, key=str)
    if not gens:
        return sympy.simplify(expr) == 0
    return sympy.QQ.frac_field(*gens).from_sympy(expr) == 0


def vec_along(vec, design, rhs=None):
    rhs = closed_rhs(design) if rhs is None else rhs
    return sympy.Matrix([along(e, design.states, rhs, design.exogenous) for e in vec])


# -- the seed, one axis: plant from the passive decomposition and the coordination law -----
E, Ed, vL, FL, xv = real("E Edot v_L F_L x_v")
Fx, Fe, Tq, qd, xd = real("F_x F_e T_q qdot xdot")
rho, al, Mq, Mx, BE, KE, CF, KT, KQ, G, Om = real(
    "rho alpha M_q M_x B_E K_E C_F K_T K_Q Gamma Omega", positive=True)


@functools.cache
def seed_parts():
    dec = passive_decomposition([("master", Mq, [qd]), ("slave", Mx, [xd])],
                                coordination=[("master", "slave")], scaling={"master": al},
                                power_scaling={"master": rho})
    psi = dec.shape_block("master")[0, 0]
    a_psi = sympy.cancel(al * psi)
    psi_t = sympy.cancel(1 / a_psi)
    m_l, m_e = dec.M_L[0, 0], dec.M_E[0, 0]
    # Eq 18 (1-DOF): F_q = −T_E + (1/(ρΨ))[−(αΨ − 1)F_L − K_E E − B_E Ė]
    t_e = Tq - (a_psi - 1) * Fe / (rho * psi)
    f_q = -t_e + (-(a_psi - 1) * FL - KE * E - BE * Ed) / (rho * psi)
    forced = passive_decomposition([("master", Mq, [qd]), ("slave", Mx, [xd])],
                                   coordination=[("master", "slave")], scaling={"master": al},
                                   power_scaling={"master": rho},
                                   forces={"master": f_q + Tq, "slave": FL - Fe})
    rhs = [Ed, forced.shape_force[0] / m_e, forced.locked_force[0] / m_l,
           (-vL + (1 - a_psi) * Ed - KT * FL + KQ * xv) / CF, Fx - G * FL - Om * xv]
    return dict(psi=psi, a_psi=a_psi, psi_t=psi_t, m_l=m_l, m_e=m_e, rhs=rhs,
                shape_force=forced.shape_force[0])


def seed_kwargs():
    p = seed_parts()
    return dict(states=[E, Ed, vL, FL, xv], rhs=p["rhs"], locked_velocity=[vL], load_force=[FL],
                valve_state=[xv], shape_error_rate=[Ed], valve_command=[Fx], M_L=p["m_l"],
                Psi_tilde=p["psi_t"], alpha_Psi=p["a_psi"], C_F=CF, K_T=KT, K_Q=KQ, Gamma=G,
                Omega_bar=KQ * Om / G, u_ext=[rho / al * Tq - Fe], exogenous=[Tq, Fe])


@functools.cache
def seed4():
    return locked_system_design(**seed_kwargs())


K0, K1 = real("k_0 k_1", positive=True)


@functools.cache
def seed2():
    return locked_system_design(**seed_kwargs(), order=2, gains=(K0, K1))


# -- two axes, constant matrices, a non-symmetric alpha*Psi ----------------------------------
@functools.cache
def two_axes():
    E1, E2, Ed1, Ed2, v1, v2, F1, F2, x1, x2 = real(
        "E1 E2 Edot1 Edot2 v_L1 v_L2 F_L1 F_L2 x_v1 x_v2")
    Fx1, Fx2, u1, u2, w1, w2 = real("F_x1 F_x2 u1 u2 w1 w2")
    m1, m2, c1, c2, t1, t2, q1, q2, g1, g2, o1, o2, b = real(
        "m1 m2 c1 c2 kt1 kt2 kq1 kq2 g1 g2 o1 o2 b", positive=True)
    m_l, c_f = sympy.diag(m1, m2), sympy.diag(c1, c2)
    a_psi = sympy.Matrix([[sympy.Rational(1, 2), sympy.Rational(1, 4)], [0, sympy.Rational(1, 3)]])
    k_t, k_q, gam, om = sympy.diag(t1, t2), sympy.diag(q1, q2), sympy.diag(g1, g2), \
        sympy.diag(o1, o2)
    v, f, x = sympy.Matrix([v1, v2]), sympy.Matrix([F1, F2]), sympy.Matrix([x1, x2])
    ed, fx, u = sympy.Matrix([Ed1, Ed2]), sympy.Matrix([Fx1, Fx2]), sympy.Matrix([u1, u2])
    d = sympy.Matrix([-b * Ed1 + w1, w2 - E2])
    kqg = k_q * gam.inv()
    rhs = ([Ed1, Ed2, -E1 - Ed1, -2 * E2 - Ed2] + list(m_l.inv() * (a_psi.inv() * f + u + d))
           + list(c_f.inv() * (-v + (sympy.eye(2) - a_psi) * ed - k_t * f + k_q * x))
           + list(kqg.inv() * (kqg * fx - k_q * f - om * x)))
    return dict(states=[E1, E2, Ed1, Ed2, v1, v2, F1, F2, x1, x2], rhs=rhs, locked_velocity=v,
                load_force=f, valve_state=x, shape_error_rate=ed, valve_command=fx, M_L=m_l,
                Psi_tilde=a_psi.inv(), alpha_Psi=a_psi, C_F=c_f, K_T=k_t, K_Q=k_q, Gamma=gam,
                Omega_bar=om, u_ext=u, exogenous=[u1, u2, w1, w2])


@functools.cache
def two4():
    return locked_system_design(**two_axes())


def desired_rows(design):
    """M·d/dt(coordinates) − forcing, independently differentiated along the closed loop."""
    ds = design.desired
    coords = ds.coordinates
    rates = vec_along(coords, design)
    sub = dict(zip(ds.states, coords))
    return ds.mass_matrix * rates - ds.forcing.xreplace(sub)


# -- the seed (k = 1) ----------------------------------------------------------------------
def test_seed_psi_matches_closed_form():
    """The decomposition's Ψ and M_L are the closed forms α(ρM_x⁻¹M_q + α²)⁻¹ and ρM_q/α² + M_x."""
    p = seed_parts()
    assert zero(p["psi"] - al / (rho * Mq / Mx + al**2))
    assert zero(p["m_l"] - (rho * Mq / al**2 + Mx))


def test_seed_shape_loop_is_eq19():
    """The plant built for the seed has the shape loop M_E Ë = −B_E Ė − K_E E."""
    assert zero(seed_parts()["shape_force"] + BE * Ed + KE * E)


def test_seed_D_is_derived_from_the_locked_row():
    """D = Ψ̃(F_L − F_e − B_EĖ − K_EE) − Ψ̃F_L − u_ext, the signal-bond effort."""
    p = seed_parts()
    expected = p["psi_t"] * (-Fe - BE * Ed - KE * E) - (rho / al * Tq - Fe)
    assert zero(seed4().D[0] - expected)


def test_seed_desired_system_holds():
    """Differentiating v_L, z, z_2 along the closed loop gives Eq 21 exactly."""
    rows = desired_rows(seed4())
    assert rows.shape == (3, 1) and all(zero(r) for r in rows)


def test_seed_z2_contains_the_shape_rate_term():
    """Without (I − αΨ)Ė in z_2 the C_F row leaves exactly the residual (I − αΨ)Ė."""
    d = seed4()
    a_psi = seed_parts()["a_psi"]
    z_2 = d.z_2 - sympy.Matrix([(1 - a_psi) * Ed / KQ])
    res = d.residuals(z_2=z_2)
    assert not zero(res[1])
    assert zero(res[1] - (1 - a_psi) * Ed)


def test_seed_valve_law_is_eq27():
    """K_QΓ⁻¹F_x = −K_Q z_F − Ω̄(z_2 − x_v) − K_QΓ⁻¹ d/dt(z_2 − x_v)."""
    d = seed4()
    w = d.z_2[0] - xv
    w_dot = along(w, d.states, d.rhs, d.exogenous)
    rhs27 = -KQ * d.z_F[0] - (KQ * Om / G) * w - (KQ / G) * w_dot
    assert zero((KQ / G) * d.valve_law[0] - rhs27)


def test_seed_law_needs_second_derivatives_of_both_signals():
    """F_x needs T_q', T_q'', F_e', F_e'' and no higher derivative."""
    assert seed4().signal_derivatives == real("T_q_d1 T_q_d2 F_e_d1 F_e_d2")


def test_seed_storage_balance_along_the_plant():
    """dH_L/dt along the closed-loop plant is v_L u_ext − K_T z² − Ω̄ z_2² (Eq 28/29)."""
    d = seed4()
    sub = dict(zip(d.desired.states, d.desired.coordinates))
    h = d.desired.storage.xreplace(sub)
    h_dot = along(h, d.states, closed_rhs(d), d.exogenous)
    rate = (vL * (rho / al * Tq - Fe) - KT * d.z[0]**2 - (KQ * Om / G) * d.z_2[0]**2)
    assert zero(h_dot - rate)


def test_seed_locked_force_is_psi_tilde_z():
    """The reported locked force is Ψ̃z = Ψ̃F_L + D."""
    d = seed4()
    assert zero(d.locked_force[0] - (d.Psi_tilde[0, 0] * FL + d.D[0]))


def test_seed_numeric_residuals_vanish():
    """At seeded random points the desired-system residuals evaluate to 0."""
    d = seed4()
    res = d.residuals()
    rng = random.Random(7)
    free = sorted(set().union(*(r.free_symbols for r in res)), key=str)
    for _ in range(5):
        point = {s: sympy.Float(rng.uniform(0.5, 2.0)) for s in free}
        values = [abs(complex(r.xreplace(point).evalf())) for r in res]
        assert max(values) < 1e-9


# -- order 2 ---------------------------------------------------------------------------------
def test_order2_closed_loop_drives_z_exponentially():
    """Under the order-2 law, z̈ + k_1ż + k_0z = 0 along the closed-loop plant."""
    d = seed2()
    z_dot = along(d.z[0], d.states, closed_rhs(d), d.exogenous)
    z_acc = along(z_dot, d.states, closed_rhs(d), d.exogenous)
    assert zero(z_acc + K1 * z_dot + K0 * d.z[0])


def test_order2_locked_row_is_u_ext_plus_locked_force():
    """M_L v̇_L = u_ext + Ψ̃z, with the same z as the order-4 design."""
    d, d4 = seed2(), seed4()
    rows = desired_rows(d)
    assert all(zero(r) for r in rows)
    assert zero(d.z[0] - d4.z[0]) and zero(d.locked_force[0] - d4.locked_force[0])


def test_order2_gains_must_be_positive():
    """A gain not known to be positive is refused, naming it."""
    k = sympy.Symbol("k", real=True)
    with pytest.raises(SynthesisError, match="k_1 = k"):
        locked_system_design(**seed_kwargs(), order=2, gains=(1, k))


# -- two axes ----------------------------------------------------------------------------------
def test_two_axes_desired_system_holds():
    """k = 2 with a non-symmetric αΨ: Eq 21 holds exactly (6 rows)."""
    rows = desired_rows(two4())
    assert rows.shape == (6, 1) and all(zero(r) for r in rows)


def test_two_axes_storage_balance():
    """k = 2: dH_L/dt along the closed loop equals v_Lᵀu_ext − zᵀK_Tz − z_2ᵀΩ̄z_2."""
    d = two4()
    sub = dict(zip(d.desired.states, d.desired.coordinates))
    h_dot = along(d.desired.storage.xreplace(sub), d.states, closed_rhs(d), d.exogenous)
    z, z_2 = sympy.Matrix(d.z), sympy.Matrix(d.z_2)
    rate = (sympy.Matrix(d.locked_velocity).T * d.u_ext - z.T * d.K_T * z
            - z_2.T * d.Omega_bar * z_2)[0]
    assert zero(h_dot - rate)


def test_two_axes_order2_closed_loop():
    """k = 2, order 2: each axis obeys z̈ + 3ż + 2z = 0."""
    d = locked_system_design(**two_axes(), order=2, gains=(2, 3))
    z_dot = vec_along(d.z, d)
    z_acc = vec_along(z_dot, d)
    assert all(zero(r) for r in z_acc + 3 * z_dot + 2 * sympy.Matrix(d.z))


def test_two_axes_numeric_residuals_vanish():
    """k = 2: the residuals evaluate to 0 at seeded random points."""
    res = two4().residuals()
    rng = random.Random(3)
    free = sorted(set().union(*(r.free_symbols for r in res)), key=str)
    for _ in range(3):
        point = {s: sympy.Float(rng.uniform(-2.0, 2.0)) for s in free}
        assert max(abs(float(r.xreplace(point))) for r in res) < 1e-9


# -- a non-seed variant ------------------------------------------------------------------------
def test_variant_without_leakage_and_unit_gamma():
    """K_T = 0, Γ = I and other names: z_2 has no K_T term and the law uses only s', s''."""
    p, w, y, r, pd, ud, s = real("p w y r p_dot u s")
    mass, cap, gain, damp = real("mass cap gain damp", positive=True)
    rhs = [pd, -p - pd, (y + s - 3 * pd) / mass, (-w + pd + gain * r) / cap,
           ud - y - damp * r]
    d = locked_system_design(states=[p, pd, w, y, r], rhs=rhs, locked_velocity=[w],
                             load_force=[y], valve_state=[r], shape_error_rate=[pd],
                             valve_command=[ud], M_L=mass, Psi_tilde=1, alpha_Psi=0, C_F=cap,
                             K_T=0, K_Q=gain, Gamma=1, Omega_bar=gain * damp, u_ext=[0],
                             exogenous=[s])
    assert d.signal_derivatives == real("s_d1 s_d2")
    assert zero(d.z[0] - (y + s - 3 * pd))
    assert all(zero(row) for row in desired_rows(d))


# -- errors ------------------------------------------------------------------------------------
def test_load_force_row_of_another_form_is_refused():
    """An F_L row without the (I − αΨ)Ė term names the row and the difference."""
    kw = seed_kwargs()
    kw["rhs"] = list(kw["rhs"])
    kw["rhs"][3] = (-vL - KT * FL + KQ * xv) / CF
    with pytest.raises(SynthesisError, match="load-force row of F_L"):
        locked_system_design(**kw)


def test_valve_row_of_another_form_is_refused():
    """A valve row with a different F_L coefficient is refused, naming x_v."""
    kw = seed_kwargs()
    kw["rhs"] = list(kw["rhs"])
    kw["rhs"][4] = Fx - 2 * G * FL - Om * xv
    with pytest.raises(SynthesisError, match="valve row of x_v"):
        locked_system_design(**kw)


def test_non_square_matrix_is_refused():
    """A 1×2 C_F for one axis is refused with its shape."""
    kw = seed_kwargs()
    kw["C_F"] = sympy.Matrix([[CF, 1]])
    with pytest.raises(SynthesisError, match="C_F is 1x2; it must be 1x1"):
        locked_system_design(**kw)


def test_singular_K_Q_is_refused():
    """A singular K_Q (k = 2) is refused by name."""
    kw = dict(two_axes())
    kw["K_Q"] = sympy.Matrix([[1, 1], [1, 1]])
    with pytest.raises(SynthesisError, match="K_Q = .* is singular"):
        locked_system_design(**kw)


def test_psi_tilde_must_be_the_load_force_coefficient():
    """A Ψ̃ that is not the F_L coefficient of the v_L row leaves F_L in D and is refused."""
    kw = dict(two_axes())
    kw["Psi_tilde"] = kw["Psi_tilde"].T
    with pytest.raises(SynthesisError, match="depends on \\[F_L1, F_L2\\]"):
        locked_system_design(**kw)


def test_wrong_D_is_refused():
    """A given D that does not match the locked row is refused."""
    with pytest.raises(SynthesisError, match="not the given D"):
        locked_system_design(**seed_kwargs(), D=[0])


def test_implicit_law_is_refused():
    """A K_T that depends on x_v makes Eq 27 implicit: refused."""
    kw = seed_kwargs()
    kw["rhs"] = list(kw["rhs"])
    kw["rhs"][3] = (-vL + (1 - kw["alpha_Psi"]) * Ed - xv * FL + KQ * xv) / CF
    kw["K_T"] = xv
    with pytest.raises(SynthesisError, match="implicit"):
        locked_system_design(**kw)


def test_state_dependent_capacitance_is_refused():
    """C_F depending on a state is refused (the design assumes it constant)."""
    kw = seed_kwargs()
    kw["rhs"] = list(kw["rhs"])
    kw["rhs"][3] = (-vL + (1 - kw["alpha_Psi"]) * Ed - KT * FL + KQ * xv) / (CF + E**2)
    kw["C_F"] = CF + E**2
    with pytest.raises(SynthesisError, match="C_F depends on \\[E\\]"):
        locked_system_design(**kw)


# -- result objects ------------------------------------------------------------------------------
def test_result_serialises_and_describes():
    """to_dict() is JSON-serialisable and describe() shows the law and the verification."""
    d = seed4()
    data = json.loads(json.dumps(d.to_dict()))
    assert data["order"] == 4 and data["signal_derivatives"] == ["T_q_d1", "T_q_d2", "F_e_d1",
                                                                  "F_e_d2"]
    text = d.describe()
    assert "valve law [F_x]" in text and d.verified in text
    assert d.verified.startswith("symbolic")


def test_failed_verification_is_an_internal_error(monkeypatch):
    """A desired-system residual that does not vanish raises an internal SynthesisError."""
    import synthesis.locked as locked

    real_residuals = locked._residuals
    monkeypatch.setattr(locked, "_residuals",
                        lambda *a: real_residuals(*a) + sympy.ones(6, 1) * sympy.Symbol("b"))
    with pytest.raises(SynthesisError, match="internal error: row 1 of the desired"):
        locked_system_design(**two_axes())


def test_gains_for_order_4_are_refused():
    """Order 4 has no gains; passing some is refused."""
    with pytest.raises(SynthesisError, match="gains were given for order 4"):
        locked_system_design(**two_axes(), gains=(1, 2))


def test_clashing_coordinate_name_is_refused():
    """A plant symbol named like a desired coordinate (z) is refused, naming it."""
    kw = seed_kwargs()
    z = sympy.Symbol("z", positive=True)
    kw["C_F"] = z
    kw["rhs"] = list(kw["rhs"])
    kw["rhs"][3] = (-vL + (1 - kw["alpha_Psi"]) * Ed - KT * FL + KQ * xv) / z
    with pytest.raises(SynthesisError, match="\\['z'\\] already name plant symbols"):
        locked_system_design(**kw)


# -- the seed with two axes and non-commuting constant inertias -------------------------------
@functools.cache
def seed_two_axes():
    mq, mx = sympy.Matrix([[3, 1], [1, 2]]), sympy.Matrix([[5, 2], [2, 1]])
    r, a = sympy.Rational(2), sympy.Rational(3)
    qd2, xd2 = real("qdot1 qdot2"), real("xdot1 xdot2")
    E1, E2, Ed1, Ed2, v1, v2, F1, F2, x1, x2 = real(
        "E1 E2 Edot1 Edot2 v_L1 v_L2 F_L1 F_L2 x_v1 x_v2")
    Fx1, Fx2, Tq1, Tq2, Fe1, Fe2 = real("F_x1 F_x2 T_q1 T_q2 F_e1 F_e2")
    e, ed, f, v = (sympy.Matrix(p) for p in ([E1, E2], [Ed1, Ed2], [F1, F2], [v1, v2]))
    x, tq, fe = sympy.Matrix([x1, x2]), sympy.Matrix([Tq1, Tq2]), sympy.Matrix([Fe1, Fe2])
    k_e, b_e = sympy.diag(7, 11), sympy.diag(13, 17)
    bodies = [("master", mq, list(qd2)), ("slave", mx, list(xd2))]
    opts = dict(coordination=[("master", "slave")], scaling={"master": a},
                power_scaling={"master": r})
    psi = passive_decomposition(bodies, **opts).shape_block("master")
    eye = sympy.eye(2)
    psi_mt = psi.T.inv()
    t_e = tq - psi_mt * (a * psi.T - eye) * fe / r
    f_q = -t_e + psi_mt / r * (-(a * psi.T - eye) * f - k_e * e - b_e * ed)
    dec = passive_decomposition(bodies, **opts, forces={"master": f_q + tq, "slave": f - fe})
    c_f, k_t, k_q, gam, om = (sympy.diag(*real(f"{n}1 {n}2", positive=True))
                              for n in ("c", "kt", "kq", "g", "o"))
    kqg = k_q * gam.inv()
    rhs = (list(ed) + list(dec.M_E.inv() * dec.shape_force)
           + list(dec.M_L.inv() * dec.locked_force)
           + list(c_f.inv() * (-v + (eye - a * psi) * ed - k_t * f + k_q * x))
           + list(kqg.inv() * (kqg * sympy.Matrix([Fx1, Fx2]) - k_q * f - om * x)))
    kw = dict(states=[E1, E2, Ed1, Ed2, v1, v2, F1, F2, x1, x2], rhs=rhs, locked_velocity=v,
              load_force=f, valve_state=x, shape_error_rate=ed, valve_command=[Fx1, Fx2],
              M_L=dec.M_L, Psi_tilde=(a * psi.T).inv(), alpha_Psi=a * psi, C_F=c_f, K_T=k_t,
              K_Q=k_q, Gamma=gam, Omega_bar=om, u_ext=r / a * tq - fe,
              exogenous=[Tq1, Tq2, Fe1, Fe2])
    return kw, dec


def test_seed_two_axes_shape_loop_is_eq19():
    """The 2-DOF seed plant (non-commuting M_q, M_x) has M_E Ë = −B_E Ė − K_E E."""
    kw, dec = seed_two_axes()
    ed, e = sympy.Matrix(kw["states"][2:4]), sympy.Matrix(kw["states"][0:2])
    assert all(zero(r) for r in dec.shape_force + sympy.diag(13, 17) * ed
               + sympy.diag(7, 11) * e)


def test_seed_two_axes_design_holds_with_psi_tilde_transposed():
    """With Ψ̃ = (αΨᵀ)⁻¹ (the F_L coefficient of the 2-DOF locked row) Eq 21 holds exactly."""
    kw, _ = seed_two_axes()
    d = locked_system_design(**kw)
    assert all(zero(r) for r in desired_rows(d))
    assert len(d.signal_derivatives) == 8


def test_seed_two_axes_refuses_untransposed_psi_tilde():
    """With (αΨ)⁻¹, which differs for non-commuting inertias, F_L stays in D: refused."""
    kw, _ = seed_two_axes()
    kw = dict(kw, Psi_tilde=sympy.Matrix(kw["alpha_Psi"]).inv())
    with pytest.raises(SynthesisError, match="D = .* depends on \\[F_L1, F_L2\\]"):
        locked_system_design(**kw)
