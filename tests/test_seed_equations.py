"""The three seed plants' equations, compared with /work/shared/SEED_MATH.md.

* Paper 000 (hydraulic_teleop_1dof[_contact].toml): Eq 3, 7, 10, 11, 13, 14, 15.
* Paper 001 (backhoe_2dof.toml): Eq 2, Eq 12 in J − R form, Eq 8/9 (Lagrange).
* Paper 002 (pneumatic_teleop_1dof[_adiabatic].toml): Eq 1, 3/4, 5 and the valve law Ψ.

Symbolic results are compared exactly; numeric ones against an independent
numpy implementation of the paper's formula with the file's parameter values.
"""

import functools
import math
import random

import numpy as np
import pytest
import sympy

from bondgraph import (assign_causality, derive_port_hamiltonian, derive_state_equations,
                       load_model, parameter_values)


def real(name):
    return sympy.Symbol(name, real=True)


@functools.lru_cache(maxsize=None)
def plant(name):
    g = load_model(name)
    return g, derive_state_equations(g, assign_causality(g))


@functools.lru_cache(maxsize=None)
def backhoe_ph():
    g, eqs = plant("backhoe_2dof")
    return derive_port_hamiltonian(g, modulated_sources_as_inputs=True)


def P(g, name):
    """The parameter's own symbol (with its assumptions)."""
    return g.parameter(name).symbol


def definition(g, name):
    """The value expression of a derived parameter, in parameter symbols."""
    return g.parameter(name).value.value


def numeric(g):
    """{parameter symbol: float value} for every valued parameter."""
    values = parameter_values(g)
    return {P(g, n): v for n, v in values.items()}


def rate(expr, eqs):
    """d/dt of an expression in the states, along the state equations."""
    return sympy.Add(*[sympy.diff(expr, x) * f for x, f in zip(eqs.states, eqs.rhs)])


def out(eqs, name):
    return eqs.output_map[eqs.outputs.index(real(name))]


def rhs_of(eqs, state):
    return eqs.rhs[eqs.states.index(real(state))]


def evaluate(expr, point):
    return float(sympy.N(expr.xreplace(point), 30))


def vanishes(expr):
    """Exact zero test: trig atoms as symbols, then cancel; simplify as the fallback."""
    atoms = sorted(expr.atoms(sympy.sin, sympy.cos), key=sympy.default_sort_key)
    gens = {a: sympy.Symbol(f"_trig{k}", real=True) for k, a in enumerate(atoms)}
    if sympy.cancel(sympy.expand(expr.xreplace(gens))) == 0:
        return True
    return sympy.simplify(expr) == 0


def rel_err(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


# =====================================================================================
# Paper 000: the 1-DOF hydraulic teleoperator
# =====================================================================================

def eq3_paper(x_v, P_L, C_d, w, rho_h, P_s):
    """Eq 3 as printed in SEED_MATH (numpy, independent of the model file)."""
    s = np.sign(x_v)
    if s * P_L < P_s:
        return C_d * w / np.sqrt(rho_h) * x_v * np.sqrt(P_s - s * P_L)
    return -C_d * w / np.sqrt(rho_h) * x_v * np.sqrt(s * P_L - P_s)


def _hydraulic_points(seed, n=12):
    """(x_v, F_env, branch) at seeded random points: both branches, both spool signs."""
    rng = random.Random(seed)
    A_p, P_s = 6.5e-4, 10.3e6
    pts = []
    for branch in ("normal", "reversed"):
        for s in (1.0, -1.0):
            for _ in range(n):
                x_v = s * rng.uniform(1e-6, 1e-3)
                if branch == "normal":
                    sPL = rng.uniform(-2.0 * P_s, 0.999 * P_s)
                else:
                    sPL = rng.uniform(1.001 * P_s, 3.0 * P_s)
                pts.append((x_v, s * sPL * A_p, branch))
    return pts


def test_hydraulic_piston_rate_is_eq3_numerically():
    """ẋ_p = Q_L/A_p with Q_L of Eq 3, both branches and spool signs, rel. error < 1e-12."""
    g, eqs = plant("hydraulic_teleop_1dof")
    num = numeric(g)
    assert num[P(g, "A_p")] == 6.5e-4 and num[P(g, "P_s")] == 10.3e6
    xp_dot = rhs_of(eqs, "x_p").xreplace(num)
    for x_v, F_env, branch in _hydraulic_points(3):
        P_L = F_env / num[P(g, "A_p")]
        want = eq3_paper(x_v, P_L, num[P(g, "C_d")], num[P(g, "w")], num[P(g, "rho_h")],
                         num[P(g, "P_s")]) / num[P(g, "A_p")]
        got = evaluate(xp_dot, {real("x_v"): x_v, real("F_env"): F_env})
        assert rel_err(got, want) < 1e-12, (branch, x_v, F_env, got, want)


@pytest.mark.parametrize("s", [1, -1])
@pytest.mark.parametrize("branch", ["normal", "reversed"])
def test_hydraulic_piston_rate_is_eq3_symbolically(branch, s):
    """Per branch and spool sign: A_p ẋ_p equals (C_d w/√ρ_h) x_v √(±(P_s − sgn(x_v)P_L)) exactly."""
    g, eqs = plant("hydraulic_teleop_1dof")
    A_p, P_s, C_d, w, rho_h = (P(g, n) for n in ("A_p", "P_s", "C_d", "w", "rho_h"))
    xi, delta = sympy.symbols("xi delta", positive=True)
    # x_v = s*xi; P_L = s*(P_s - delta) (normal) or s*(P_s + delta) (reversed), delta > 0
    sPL = P_s - delta if branch == "normal" else P_s + delta
    sub = {real("x_v"): s * xi, real("F_env"): s * A_p * sPL, P(g, "K_q"): definition(g, "K_q")}
    got = (A_p * rhs_of(eqs, "x_p")).xreplace(sub)
    x_v, P_L = s * xi, s * sPL
    if branch == "normal":
        want = C_d * w / sympy.sqrt(rho_h) * x_v * sympy.sqrt(P_s - s * P_L)
    else:
        want = -C_d * w / sympy.sqrt(rho_h) * x_v * sympy.sqrt(s * P_L - P_s)
    assert not got.has(sympy.Piecewise)
    assert sympy.simplify(got - want) == 0


def test_hydraulic_load_pressure_is_eq11():
    """P_L = F_env/A_p (Eq 11) at the valve's and the piston's bonds, and the P_L output."""
    g, eqs = plant("hydraulic_teleop_1dof")
    bv, A_p = eqs.bond_variables, P(g, "A_p")
    for key in ("e_valve_load_pressure", "e_load_pressure_piston_1"):
        assert sympy.simplify(bv[key] - real("F_env") / A_p) == 0
    assert sympy.simplify(out(eqs, "P_L") - real("F_env") / A_p) == 0
    assert sympy.simplify(bv["e_piston_2_piston_rate"] - real("F_env")) == 0


def test_hydraulic_piston_flow_continuity_is_eq11():
    """A_p ẋ_p = Q_L (Eq 11): the piston velocity times A_p is the valve's flow and the Q_L output."""
    g, eqs = plant("hydraulic_teleop_1dof")
    bv, A_p = eqs.bond_variables, P(g, "A_p")
    assert sympy.simplify(A_p * rhs_of(eqs, "x_p") - bv["f_valve_load_pressure"]) == 0
    assert sympy.simplify(A_p * bv["f_piston_rate_F_env"] - out(eqs, "Q_L")) == 0


def test_hydraulic_spool_is_eq10():
    """ε ẍ_v = u (Eq 10) along the state equations."""
    g, eqs = plant("hydraulic_teleop_1dof")
    xv_dot = rhs_of(eqs, "x_v")
    assert sympy.simplify(P(g, "epsilon") * rate(xv_dot, eqs) - real("u")) == 0
    assert sympy.simplify(xv_dot - out(eqs, "xv_dot")) == 0


def test_hydraulic_joystick_is_eq14():
    """M_q q̈ = F_q + T_q and d/dt(½M_q q̇²) = (F_q + T_q)q̇ (Eq 14)."""
    g, eqs = plant("hydraulic_teleop_1dof")
    M_q, tau = P(g, "M_q"), real("F_q") + real("T_q")
    qdot = rhs_of(eqs, "q")
    assert sympy.simplify(M_q * rate(qdot, eqs) - tau) == 0
    assert sympy.simplify(rate(M_q * qdot ** 2 / 2, eqs) - tau * qdot) == 0


def test_hydraulic_piston_supply_rate_vanishes_eq13():
    """s_piston = −F_env ẋ_p + P_L Q_L ≡ 0 (Eq 13), from the bond variables."""
    g, eqs = plant("hydraulic_teleop_1dof")
    bv = eqs.bond_variables
    s_piston = (-bv["e_piston_rate_F_env"] * bv["f_piston_rate_F_env"]
                + bv["e_valve_load_pressure"] * bv["f_valve_load_pressure"])
    assert sympy.simplify(s_piston) == 0


def test_hydraulic_coordination_error_is_eq15():
    """The output E equals αq − x_p (Eq 15)."""
    g, eqs = plant("hydraulic_teleop_1dof")
    assert sympy.expand(out(eqs, "E") - (P(g, "alpha") * real("q") - real("x_p"))) == 0


def test_hydraulic_flow_gain_output_is_eq7_eq8():
    """Q_L = K̄_q x_v (Eq 8), K̄_q of Eq 7 numerically in both branches, K̄_q(·,0) = K_q, K̄_q > K_q when assisting."""
    g, eqs = plant("hydraulic_teleop_1dof")
    num = numeric(g)
    Kqbar, QL = out(eqs, "K_qbar"), out(eqs, "Q_L")
    assert sympy.simplify(QL - Kqbar * real("x_v")) == 0
    C_d, w, rho_h, P_s = (num[P(g, n)] for n in ("C_d", "w", "rho_h", "P_s"))
    K_q = num[P(g, "K_q")]
    assert rel_err(K_q, C_d * w * math.sqrt(P_s / rho_h)) < 1e-14        # Eq 5
    kq_num = Kqbar.xreplace(num)
    for x_v, F_env, branch in _hydraulic_points(7):
        P_L = F_env / num[P(g, "A_p")]
        s = np.sign(x_v)
        if s * P_L < P_s:
            want = C_d * w / math.sqrt(rho_h) * math.sqrt(P_s - s * P_L)
        else:
            want = -C_d * w / math.sqrt(rho_h) * math.sqrt(s * P_L - P_s)
        got = evaluate(kq_num, {real("x_v"): x_v, real("F_env"): F_env})
        assert rel_err(got, want) < 1e-12, (branch, x_v, P_L)
        if s * P_L < 0:
            assert got > K_q                                   # assisting load
    for x_v in (1e-4, -1e-4):
        assert rel_err(evaluate(kq_num, {real("x_v"): x_v, real("F_env"): 0.0}), K_q) < 1e-14


def test_hydraulic_contact_ball_force_law():
    """Contact file: F_ball = k_env(x_p − x_c) for x_p > x_c else 0, A_p P_L = F_env + F_ball, ball follows x_p."""
    g, eqs = plant("hydraulic_teleop_1dof_contact")
    bv = eqs.bond_variables
    k, x_c, A_p = P(g, "k_env"), P(g, "x_c"), P(g, "A_p")
    qb = real("q_ball")
    F_ball = bv["e_piston_rate_ball"]
    d = sympy.Symbol("d", positive=True)
    assert sympy.simplify(F_ball.xreplace({qb: x_c + d}) - k * d) == 0          # in contact
    assert sympy.simplify(F_ball.xreplace({qb: x_c - d})) == 0                   # free
    assert F_ball.xreplace({qb: x_c}) == 0                                       # continuous
    assert sympy.simplify(out(eqs, "F_ball") - F_ball) == 0
    assert sympy.simplify(A_p * bv["e_valve_load_pressure"] - (real("F_env") + F_ball)) == 0
    assert sympy.simplify(rhs_of(eqs, "q_ball") - rhs_of(eqs, "x_p")) == 0
    # the stored energy's gradient is the ball force (lossless unilateral spring)
    assert sympy.simplify(sympy.diff(eqs.energy, qb) - F_ball) == 0
    # and the stored energy is k_env/2 max(q_ball − x_c, 0)² (header), for x_c ≥ 0 = q_ball(0)
    H_ball = eqs.energy - eqs.energy.xreplace({qb: 0})
    assert sympy.simplify(H_ball.xreplace({qb: x_c + d}).doit() - k * d ** 2 / 2) == 0
    assert sympy.simplify(H_ball.xreplace({qb: x_c - d}).doit()) == 0
    num = numeric(g)
    assert num[k] == 3.0e4 and num[x_c] == 0.03


# =====================================================================================
# Paper 001: the 2-DOF backhoe
# =====================================================================================

AXES = (1, 2)


def _backhoe_velocities(g):
    """ẋ = M_x(x)⁻¹ p_arm, written by hand from the file's mass matrix."""
    M = _arm_mass_matrix(g, real("q_arm_x2"))
    p = sympy.Matrix([real("p_arm_v1"), real("p_arm_v2")])
    return M.inv() * p


def _arm_mass_matrix(g, x2):
    a, b, c = P(g, "a_x"), P(g, "b_x"), P(g, "c_x")
    r1, r2 = P(g, "r_1"), P(g, "r_2")
    th2 = P(g, "th2_0") + x2 / r2
    M_th = sympy.Matrix([[a + 2 * b * sympy.cos(th2), c + b * sympy.cos(th2)],
                         [c + b * sympy.cos(th2), c]])
    Rinv = sympy.diag(1 / r1, 1 / r2)
    return Rinv * M_th * Rinv


@pytest.mark.parametrize("i", AXES)
def test_backhoe_chambers_are_eq2(i):
    """(V_c/β)Ṗ_c = Q_c − A_c ẋ and (V_r/β)Ṗ_r = −Q_r + A_r ẋ (Eq 2), Q_r the flow out of the rod chamber."""
    g, eqs = plant("backhoe_2dof")
    bv = eqs.bond_variables
    beta, V_c, V_r = P(g, "beta"), P(g, f"V_c{i}"), P(g, f"V_r{i}")
    A_c, A_r = P(g, f"A_c{i}"), P(g, f"A_r{i}")
    xdot = _backhoe_velocities(g)[i - 1]
    P_c = beta * real(f"q_oil_cap{i}") / V_c
    P_r = beta * real(f"q_oil_rod{i}") / V_r
    assert vanishes(bv[f"e_cap{i}_oil_cap{i}"] - P_c)
    assert vanishes(bv[f"e_rod{i}_oil_rod{i}"] - P_r)
    Q_c = bv[f"f_valve_cap{i}_cap{i}"]          # into the cap chamber
    Q_r = -bv[f"f_valve_rod{i}_rod{i}"]         # out of the rod chamber (paper's Q_2)
    assert vanishes(V_c / beta * rate(P_c, eqs) - (Q_c - A_c * xdot))
    assert vanishes(V_r / beta * rate(P_r, eqs) - (-Q_r + A_r * xdot))


@pytest.mark.parametrize("i", AXES)
def test_backhoe_valve_is_the_flow_ratio_law_of_its_orifices(i):
    """Each valve's chamber flows (Eq 3, K_Q of Eq 5) equal the steady solution of its two metering orifices."""
    g, eqs = plant("backhoe_2dof")
    num = numeric(g)
    bv = eqs.bond_variables
    K_v = num[P(g, "C_d")] * num[P(g, f"w_{i}")] * math.sqrt(2 / num[P(g, "rho_h")])
    P_s = num[P(g, "P_s")]
    A_c, A_r = num[P(g, f"A_c{i}")], num[P(g, f"A_r{i}")]
    beta, V_c, V_r = num[P(g, "beta")], num[P(g, f"V_c{i}")], num[P(g, f"V_r{i}")]
    cap = bv[f"f_valve_cap{i}_cap{i}"].xreplace(num)
    rod = bv[f"f_valve_rod{i}_rod{i}"].xreplace(num)
    rng = random.Random(11 + i)
    for _ in range(20):
        x_v = rng.choice((1, -1)) * rng.uniform(1e-6, 1e-3)
        F_L = rng.uniform(-0.9, 0.9) * A_r * P_s
        # the two orifices of the open edges, in steady incompressible flow: the cap flow
        # Q_c and the rod flow Q_r = (A_r/A_c) Q_c with A_c P_1 - A_r P_2 = F_L; solve for P_1
        def gap(P_1):
            P_2 = (A_c * P_1 - F_L) / A_r
            if x_v >= 0:       # supply -> cap, rod -> tank
                return A_r * math.sqrt(max(P_s - P_1, 0.0)) - A_c * math.sqrt(max(P_2, 0.0))
            return A_r * math.sqrt(max(P_1, 0.0)) - A_c * math.sqrt(max(P_s - P_2, 0.0))
        # brackets: x_v >= 0 needs P_2 >= 0 (rod edge to tank), P_1 <= P_s; x_v < 0 needs
        # P_1 >= 0 (cap edge to tank), P_2 <= P_s
        lo, hi = (F_L / A_c, P_s) if x_v >= 0 else (0.0, (A_r * P_s + F_L) / A_c)
        for _ in range(200):                     # bisection: gap is monotone in P_1
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if (gap(mid) > 0) == (x_v >= 0) else (lo, mid)
        P_1 = (lo + hi) / 2
        Q_c = K_v * x_v * math.sqrt(P_s - P_1 if x_v >= 0 else P_1)
        # any chamber state with this load force: the law reads F_L only
        Pc = rng.uniform(0.0, P_s)
        Pr = (A_c * Pc - F_L) / A_r
        pt = {real(f"q_spool_spring{i}"): x_v, real(f"q_oil_cap{i}"): Pc * V_c / beta,
              real(f"q_oil_rod{i}"): Pr * V_r / beta}
        assert rel_err(evaluate(cap, pt), Q_c) < 1e-9
        assert rel_err(evaluate(rod, pt), -A_r / A_c * Q_c) < 1e-9


def test_backhoe_eq12_J_couples_arm_and_chambers_by_areas():
    """Eq 12 in J − R form: J(p_arm_i, q_cap_i) = A_c, J(p_arm_i, q_rod_i) = −A_r (and −transpose), J skew."""
    g, eqs = plant("backhoe_2dof")
    ph = backhoe_ph()
    idx = {s.name: k for k, s in enumerate(ph.states)}
    J = ph.J
    assert (J + J.T).applyfunc(sympy.simplify) == sympy.zeros(*J.shape)
    for i in AXES:
        v, c, r = idx[f"p_arm_v{i}"], idx[f"q_oil_cap{i}"], idx[f"q_oil_rod{i}"]
        assert vanishes(J[v, c] - P(g, f"A_c{i}"))
        assert vanishes(J[v, r] + P(g, f"A_r{i}"))
        assert vanishes(J[c, v] + P(g, f"A_c{i}"))
        assert vanishes(J[r, v] - P(g, f"A_r{i}"))
        # a chamber couples only to its own cylinder's momentum
        for k in range(J.shape[0]):
            if k != v:
                assert J[c, k] == 0 and J[r, k] == 0
    # the co-energies of the chamber states are the pressures, of the arm momenta ẋ
    xdot = _backhoe_velocities(g)
    for i in AXES:
        assert sympy.simplify(ph.grad_H[idx[f"q_oil_cap{i}"]]
                              - P(g, "beta") * real(f"q_oil_cap{i}") / P(g, f"V_c{i}")) == 0
        assert vanishes(ph.grad_H[idx[f"p_arm_v{i}"]] - xdot[i - 1])


def test_backhoe_eq12_R_is_positive_semidefinite():
    """R is symmetric and ⪰ 0: the valve laws are sources (no K_T shunt), so only the spool drags dissipate."""
    g, _ = plant("backhoe_2dof")
    ph = backhoe_ph()
    R = ph.R
    assert (R - R.T).applyfunc(sympy.simplify) == sympy.zeros(*R.shape)
    # the file's documented form: the flow-ratio valve law (Eq 3) is an MSf pair (a port),
    # so the paper's aK_Taᵀ block has no counterpart; the spool's first-order dynamics
    # b_sp ẋ_v = u − k_sp x_v put 1/b_sp on the spool spring's diagonal (conductance
    # causality), the Ω̄ of Eq 1
    idx = {s.name: k for k, s in enumerate(ph.states)}
    R = sympy.Matrix(R)
    for i in AXES:
        k = idx[f"q_spool_spring{i}"]
        assert vanishes(R[k, k] - 1 / P(g, f"b_sp{i}"))
        R[k, k] = 0
    assert R == sympy.zeros(*R.shape)


def test_backhoe_eq12_valve_flows_are_free_ports():
    """The four valve flows are feedback inputs entering their chamber rows with gain 1; their laws are kept."""
    g, eqs = plant("backhoe_2dof")
    ph = backhoe_ph()
    names = {u.name for u in ph.feedback_inputs}
    assert names == {"valve_cap1", "valve_rod1", "valve_cap2", "valve_rod2"}
    sidx = {s.name: k for k, s in enumerate(ph.states)}
    uidx = {u.name: k for k, u in enumerate(ph.inputs)}
    for i in AXES:
        for side, chamber in (("cap", f"q_oil_cap{i}"), ("rod", f"q_oil_rod{i}")):
            col = ph.g[:, uidx[f"valve_{side}{i}"]]
            assert col[sidx[chamber]] == 1 and sum(abs(e) for e in col) == 1
            law = ph.input_values[real(f"valve_{side}{i}")]
            assert vanishes(law - eqs.bond_variables[f"f_valve_{side}{i}_{side}{i}"])
    # the structure reproduces the state equations once the laws are substituted
    x_dot = (ph.J - ph.R) * ph.grad_H + ph.g * sympy.Matrix(ph.inputs)
    x_dot = x_dot.xreplace(dict(ph.input_values))
    for k in range(len(ph.states)):
        assert vanishes(x_dot[k] - eqs.rhs[k]), ph.states[k]


@pytest.mark.slow
def test_backhoe_energy_balance_with_valve_port_powers():
    """Eq 12 energy balance: dH/dt = q̇ᵀ(F_q+T_q) + ẋ_vᵀu − b_sp ẋ_v² − ẋᵀF_e + Σ P·Q_valve."""
    g, eqs = plant("backhoe_2dof")
    bv = eqs.bond_variables
    Q = {}
    for i in AXES:
        for side in ("cap", "rod"):
            Q[(side, i)] = sympy.Symbol(f"Q_{side}{i}", real=True)
    flows = {bv[f"f_valve_{s}{i}_{s}{i}"]: Q[(s, i)] for (s, i) in Q}
    rhs = eqs.rhs.xreplace(flows)
    assert not any(e.has(sympy.Piecewise) for e in rhs)
    dH = sympy.Add(*[sympy.diff(eqs.energy, x) * f for x, f in zip(eqs.states, rhs)])
    xdot = _backhoe_velocities(g)
    # joystick velocities, written by hand from the file's M_q
    a, b, c = P(g, "a_q"), P(g, "b_q"), P(g, "c_q")
    cq = sympy.cos(real("q_joystick_q2"))
    M_q = sympy.Matrix([[a + 2 * b * cq, c + b * cq], [c + b * cq, c]])
    qdot = M_q.inv() * sympy.Matrix([real("p_joystick_w1"), real("p_joystick_w2")])
    supply = sympy.Integer(0)
    for i in AXES:
        P_c = P(g, "beta") * real(f"q_oil_cap{i}") / P(g, f"V_c{i}")
        P_r = P(g, "beta") * real(f"q_oil_rod{i}") / P(g, f"V_r{i}")
        supply += (real(f"F_q{i}") + real(f"T_q{i}")) * qdot[i - 1]
        x_v, b_sp, k_sp = real(f"q_spool_spring{i}"), P(g, f"b_sp{i}"), P(g, f"k_sp{i}")
        v_sp = (real(f"u_{i}") - k_sp * x_v) / b_sp       # the spool's velocity
        supply += real(f"u_{i}") * v_sp - b_sp * v_sp ** 2  # command power minus drag
        supply += -real(f"F_e{i}") * xdot[i - 1]
        supply += P_c * Q[("cap", i)] + P_r * Q[("rod", i)]
    assert vanishes(dH - supply)


def _lagrange_pdot(mass_of, pot_of, names, forces):
    """ṗ = ∂L/∂q + Q from sympy.physics.mechanics, in symbols (w = q̇)."""
    from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols
    qs = dynamicsymbols(" ".join(n for n, _ in names))
    qd = sympy.Matrix([q.diff() for q in qs])
    mass = mass_of(qs)
    lm = LagrangesMethod((qd.T * mass * qd)[0] / 2 - pot_of(qs), list(qs))
    lm.form_lagranges_equations()
    pdot = mass.diff(dynamicsymbols._t) * qd + lm.forcing + forces
    ws = [sympy.Symbol(f"w{k}", real=True) for k in range(len(qs))]
    sub = {qd[k]: ws[k] for k in range(len(qs))}
    back = {qs[k]: real(n) for k, (n, _) in enumerate(names)}
    pdot = pdot.subs(sub).subs(back)
    mass_s = mass.subs(back)
    return pdot, mass_s, ws


def test_backhoe_arm_matches_lagrange():
    """Arm in cylinder coordinates: ṗ = d/dt(M_x(x)ẋ) from Lagrange with the file's M_x, potential and F_L − F_e."""
    g, eqs = plant("backhoe_2dof")
    m1, m2, l1, lc1, lc2 = (P(g, n) for n in ("m_1", "m_2", "l_1", "l_c1", "l_c2"))
    r1, r2, t1, t2, grav = (P(g, n) for n in ("r_1", "r_2", "th1_0", "th2_0", "g"))

    def pot(qs):
        th1, th2 = t1 + qs[0] / r1, t2 + qs[1] / r2
        return grav * ((m1 * lc1 + m2 * l1) * sympy.sin(th1) + m2 * lc2 * sympy.sin(th1 + th2))

    F = []
    for i in AXES:
        P_c = P(g, "beta") * real(f"q_oil_cap{i}") / P(g, f"V_c{i}")
        P_r = P(g, "beta") * real(f"q_oil_rod{i}") / P(g, f"V_r{i}")
        F.append(P(g, f"A_c{i}") * P_c - P(g, f"A_r{i}") * P_r - real(f"F_e{i}"))
    pdot, mass, ws = _lagrange_pdot(lambda qs: _arm_mass_matrix(g, qs[1]), pot,
                                    [("q_arm_x1", 0), ("q_arm_x2", 0)], sympy.Matrix(F))
    p = mass * sympy.Matrix(ws)
    sub = {real("p_arm_v1"): p[0], real("p_arm_v2"): p[1]}
    for k, i in enumerate(AXES):
        got = rhs_of(eqs, f"p_arm_v{i}").xreplace(sub)
        assert vanishes(sympy.cancel(got - pdot[k]))
        assert vanishes(sympy.cancel(rhs_of(eqs, f"q_arm_x{i}").xreplace(sub) - ws[k]))


def test_backhoe_joystick_matches_lagrange():
    """Joystick (Eq 9, no potential): ṗ = d/dt(M_q(q)q̇) from Lagrange equals F_q + T_q + ½q̇ᵀ∂M/∂q q̇."""
    g, eqs = plant("backhoe_2dof")
    a, b, c = P(g, "a_q"), P(g, "b_q"), P(g, "c_q")

    def mass_of(qs):
        cq = sympy.cos(qs[1])
        return sympy.Matrix([[a + 2 * b * cq, c + b * cq], [c + b * cq, c]])

    F = sympy.Matrix([real("F_q1") + real("T_q1"), real("F_q2") + real("T_q2")])
    pdot, mass, ws = _lagrange_pdot(mass_of, lambda qs: 0,
                                    [("q_joystick_q1", 0), ("q_joystick_q2", 0)], F)
    p = mass * sympy.Matrix(ws)
    sub = {real("p_joystick_w1"): p[0], real("p_joystick_w2"): p[1]}
    for k, i in enumerate(AXES):
        got = rhs_of(eqs, f"p_joystick_w{i}").xreplace(sub)
        assert vanishes(sympy.cancel(got - pdot[k]))
        assert sympy.simplify(sympy.cancel(rhs_of(eqs, f"q_joystick_q{i}").xreplace(sub)
                                           - ws[k])) == 0


def test_backhoe_joystick_Mdot_minus_2C_is_skew():
    """The joystick's Christoffel C(q, q̇) from the file's M_q gives Ṁ − 2C skew (Eq 8/9 passivity property)."""
    g, eqs = plant("backhoe_2dof")
    a, b, c = P(g, "a_q"), P(g, "b_q"), P(g, "c_q")
    q = [real("q_joystick_q1"), real("q_joystick_q2")]
    w = [real("w1"), real("w2")]
    cq = sympy.cos(q[1])
    M = sympy.Matrix([[a + 2 * b * cq, c + b * cq], [c + b * cq, c]])
    C = sympy.zeros(2, 2)
    for i in range(2):
        for j in range(2):
            C[i, j] = sum((sympy.diff(M[i, j], q[k]) + sympy.diff(M[i, k], q[j])
                           - sympy.diff(M[j, k], q[i])) * w[k] / 2 for k in range(2))
    Mdot = M.applyfunc(lambda e: sum(sympy.diff(e, q[k]) * w[k] for k in range(2)))
    S = Mdot - 2 * C
    assert (S + S.T).applyfunc(sympy.simplify) == sympy.zeros(2, 2)
    # and the engine's q̈ satisfies M q̈ + C q̇ = F_q + T_q
    p = M * sympy.Matrix(w)
    sub = {real("p_joystick_w1"): p[0], real("p_joystick_w2"): p[1]}
    pdot = sympy.Matrix([rhs_of(eqs, f"p_joystick_w{i}") for i in AXES]).xreplace(sub)
    # ṗ = Ṁ q̇ + M q̈  ⇒  M q̈ + C q̇ = ṗ − (Ṁ − C) q̇
    lhs = pdot - (Mdot - C) * sympy.Matrix(w)
    tau = sympy.Matrix([real("F_q1") + real("T_q1"), real("F_q2") + real("T_q2")])
    assert (lhs - tau).applyfunc(lambda e: sympy.simplify(sympy.cancel(e))) == sympy.zeros(2, 1)


# =====================================================================================
# Paper 002: the pneumatic teleoperator
# =====================================================================================

CHAMBERS = [("m", 1), ("m", 2), ("s", 1), ("s", 2)]


def _chamber(g, eqs, side, i):
    """P_i from the x-port effort (file: effort −P_1A_1 or +P_2A_2), V_i, V̇_i, ṁ (as a symbol)."""
    A = P(g, f"A_{i}")
    e_x = eqs.bond_variables[f"e_xport_{side}{i}"]
    pressure = -e_x / A if i == 1 else e_x / A
    x = real(f"q_chamber_{side}{i}_x")
    V = A * (P(g, "L_1o") + x) if i == 1 else A * (P(g, "L_2o") - x)
    M = P(g, f"M_{side}")
    v = real(f"p_mass_{side}") / M            # piston velocity
    V_dot = A * v if i == 1 else -A * v
    return pressure, V, V_dot


def _with_flow_symbol(eqs, side, i):
    mdot = sympy.Symbol("mdot", real=True)
    flow = eqs.bond_variables[f"f_mport_{side}{i}"]
    assert flow == rhs_of(eqs, f"q_chamber_{side}{i}_m")
    return mdot, flow


@pytest.mark.parametrize("side,i", CHAMBERS)
def test_pneumatic_isothermal_pressure_law_eq3_4(side, i):
    """Isothermal file: Ṗ_i = ṁ_i R T/V_i − P_i V̇_i/V_i (Eq 3/4), P_i from the x-port effort, ideal gas P V = m R T."""
    g, eqs = plant("pneumatic_teleop_1dof")
    R, T = P(g, "R_g"), P(g, "T")
    pressure, V, V_dot = _chamber(g, eqs, side, i)
    m = real(f"q_chamber_{side}{i}_m")
    assert sympy.simplify(pressure - m * R * T / V) == 0
    mdot, flow = _with_flow_symbol(eqs, side, i)
    p_dot = rate(pressure, eqs).xreplace({flow: mdot})
    assert not p_dot.has(sympy.Piecewise)
    want = mdot * R * T / V - pressure * V_dot / V
    assert sympy.simplify(p_dot - want) == 0


def _adiabatic_definitions(g):
    gam, R = P(g, "gamma"), P(g, "R_g")
    return {P(g, "c_v"): R / (gam - 1), P(g, "c_p"): gam * R / (gam - 1)}


@pytest.mark.parametrize("side,i", CHAMBERS)
def test_pneumatic_adiabatic_pressure_law_eq1(side, i):
    """Adiabatic file: Ṗ_i = γR T_i ṁ_i/V_i − γP_iV̇_i/V_i with T_i = μ_i/c_p (Eq 1 as printed: exact on discharge only, as documented)."""
    g, eqs = plant("pneumatic_teleop_1dof_adiabatic")
    gam, R = P(g, "gamma"), P(g, "R_g")
    defs = _adiabatic_definitions(g)
    pressure, V, V_dot = _chamber(g, eqs, side, i)
    T_i = (eqs.bond_variables[f"e_mport_{side}{i}"] / P(g, "c_p"))
    m = real(f"q_chamber_{side}{i}_m")
    # ideal gas with the m-port's temperature
    assert sympy.simplify((pressure - m * R * T_i / V).xreplace(defs)) == 0
    mdot, flow = _with_flow_symbol(eqs, side, i)
    p_dot = rate(pressure, eqs).xreplace({flow: mdot})
    assert not p_dot.has(sympy.Piecewise)
    want = gam * R * T_i * mdot / V - gam * pressure * V_dot / V
    assert sympy.simplify((p_dot - want).xreplace(defs)) == 0


def test_pneumatic_adiabatic_temperature_on_the_isentrope():
    """Adiabatic file: T_i = T_ref(ρ_i/ρ_ref)^(γ−1) with ρ_i = m_i/V_i (homentropic chambers, as documented)."""
    g, eqs = plant("pneumatic_teleop_1dof_adiabatic")
    defs = _adiabatic_definitions(g)
    for side, i in CHAMBERS:
        _, V, _ = _chamber(g, eqs, side, i)
        m = real(f"q_chamber_{side}{i}_m")
        T_i = eqs.bond_variables[f"e_mport_{side}{i}"] / P(g, "c_p")
        want = P(g, "T_ref") * (m / (P(g, "rho_ref") * V)) ** (P(g, "gamma") - 1)
        assert sympy.simplify((T_i - want).xreplace(defs)) == 0


@pytest.mark.parametrize("model", ["pneumatic_teleop_1dof", "pneumatic_teleop_1dof_adiabatic"])
def test_pneumatic_piston_force_eq5_absolute_masses(model):
    """F_a = R(m_1T_1/(L_1o+x) − m_2T_2/(L_2o−x)) − P_atm(A_1−A_2) (Eq 5, absolute masses) drives M ẍ = F_h + F_em + F_a."""
    g, eqs = plant(model)
    R, P_atm, A_1, A_2 = P(g, "R_g"), P(g, "P_atm"), P(g, "A_1"), P(g, "A_2")
    L_1o, L_2o = P(g, "L_1o"), P(g, "L_2o")
    defs = _adiabatic_definitions(g) if "adiabatic" in model else {}
    for side, ext in (("m", real("F_h") + real("F_em")), ("s", real("F_es"))):
        x1, x2 = real(f"q_chamber_{side}1_x"), real(f"q_chamber_{side}2_x")
        m1, m2 = real(f"q_chamber_{side}1_m"), real(f"q_chamber_{side}2_m")
        if defs:
            T1 = eqs.bond_variables[f"e_mport_{side}1"] / P(g, "c_p")
            T2 = eqs.bond_variables[f"e_mport_{side}2"] / P(g, "c_p")
        else:
            T1 = T2 = P(g, "T")
        F_a = R * (m1 * T1 / (L_1o + x1) - m2 * T2 / (L_2o - x2)) - P_atm * (A_1 - A_2)
        assert sympy.simplify((out(eqs, f"F_a{side}") - F_a).xreplace(defs)) == 0
        assert sympy.simplify((rhs_of(eqs, f"p_mass_{side}") - (ext + F_a)).xreplace(defs)) == 0
        # the gauge form of Eq 5, m_ig = (P_i − P_atm)V_i/(R T_i), gives the same force
        P1, V1, _ = _chamber(g, eqs, side, 1)
        P2, V2, _ = _chamber(g, eqs, side, 2)
        m1g, m2g = (P1 - P_atm) * V1 / (R * T1), (P2 - P_atm) * V2 / (R * T2)
        gauge = R * (m1g * T1 / (L_1o + x1) - m2g * T2 / (L_2o - x2))
        assert sympy.simplify((gauge - F_a).xreplace(defs)) == 0


def psi_paper(P_u, P_d, T_u, gamma, R):
    """Mass flux per unit C_f A_v (paper 002, Sec. 2), numpy, constants computed here."""
    C_1 = np.sqrt(gamma / R * (2 / (gamma + 1)) ** ((gamma + 1) / (gamma - 1)))
    C_2 = np.sqrt(2 * gamma / (R * (gamma - 1)))
    P_cr = (2 / (gamma + 1)) ** (gamma / (gamma - 1))
    r = P_d / P_u
    if r <= P_cr:
        return C_1 * P_u / np.sqrt(T_u)
    if r < 1:
        return C_2 * P_u / np.sqrt(T_u) * r ** (1 / gamma) * np.sqrt(1 - r ** ((gamma - 1) / gamma))
    return 0.0


def _valve_cases(P_s, P_atm, P_cr, seed):
    """(u sign, chamber pressure, regime) covering choked/unchoked charging and venting."""
    rng = random.Random(seed)
    cases = []
    for _ in range(4):
        cases.append((+1, rng.uniform(1.01 * P_atm, 0.98 * P_cr * P_s), "charge choked"))
        cases.append((+1, rng.uniform(1.02 * P_cr * P_s, 0.99 * P_s), "charge unchoked"))
        cases.append((-1, rng.uniform(1.02 * P_atm / P_cr, 0.99 * P_s), "vent choked"))
        cases.append((-1, rng.uniform(1.01 * P_atm, 0.98 * P_atm / P_cr), "vent unchoked"))
    cases.append((+1, 1.05 * P_s, "no reverse flow"))
    return cases


@pytest.mark.parametrize("model", ["pneumatic_teleop_1dof", "pneumatic_teleop_1dof_adiabatic"])
def test_pneumatic_valve_mass_flow_psi(model):
    """ṁ = u Ψ(P_u, P_d; T_u) choked/unchoked, charging from P_s and venting to P_atm, vs. numpy at seeded points."""
    g, eqs = plant(model)
    num = numeric(g)
    val = {n: num[P(g, n)] for n in ("gamma", "R_g", "P_s", "P_atm", "A_1", "A_2", "L_1o", "L_2o")}
    gam, R, P_s, P_atm = val["gamma"], val["R_g"], val["P_s"], val["P_atm"]
    P_cr = (2 / (gam + 1)) ** (gam / (gam - 1))
    adiabatic = "adiabatic" in model
    T_sup = num[P(g, "T_in")] if adiabatic else num[P(g, "T")]
    rng = random.Random(5)
    checked = set()
    for side, i in CHAMBERS:
        flow = rhs_of(eqs, f"q_chamber_{side}{i}_m").xreplace(num)
        u_name = f"u_{side}"
        for sgn, p, regime in _valve_cases(P_s, P_atm, P_cr, 100 * i + ord(side)):
            if regime == "no reverse flow":
                sgn = 1 if i == 1 else -1          # the charging direction of this chamber
            x = rng.uniform(0.05, 0.25)
            V = val["A_1"] * (val["L_1o"] + x) if i == 1 else val["A_2"] * (val["L_2o"] - x)
            if adiabatic:
                T_ref, P_ref = num[P(g, "T_ref")], num[P(g, "P_ref")]
                rho = P_ref / (R * T_ref) * (p / P_ref) ** (1 / gam)
                m = rho * V
                T_ch = p * V / (m * R)
            else:
                T_ch = num[P(g, "T")]
                m = p * V / (R * T_ch)
            # chamber 1 charges for u > 0; chamber 2 charges for u < 0
            charging = (sgn > 0) if i == 1 else (sgn < 0)
            u = sgn * rng.uniform(1e-7, 5e-6)
            if charging:
                want = abs(u) * psi_paper(P_s, p, T_sup, gam, R)
            else:
                want = -abs(u) * psi_paper(p, P_atm, T_ch, gam, R)
            if regime == "no reverse flow":
                # supply side below the chamber: the law covers forward flow only -> 0
                assert want == 0.0
            pt = {real(u_name): u, real(f"q_chamber_{side}{i}_x"): x,
                  real(f"q_chamber_{side}{i}_m"): m}
            got = evaluate(flow, pt)
            if want == 0.0:
                assert got == 0.0, (side, i, regime)
            else:
                assert rel_err(got, want) < 1e-10, (side, i, regime, got, want)
            checked.add((i, regime, charging))
    assert len(checked) >= 8
