"""Backstepping of the shape system (Durbha & Li, Eq 27, 32, 34–42, corrected signs)."""

import json
from functools import cache

import pytest
import sympy

from synthesis.backstepping import (
    backstepping_shape_control,
    definiteness_condition,
    valve_commands,
)
from synthesis.errors import SynthesisError

T = sympy.Symbol("t", real=True)


def _vec(names):
    return sympy.Matrix(sympy.symbols(names, real=True))


def _diag(name, n):
    return sympy.diag(*sympy.symbols(f"{name}_1:{n + 1}", positive=True))


@cache
def _system(n):
    """Symbolic data: symmetric M_E (full 2x2 for n = 2), diagonal gains."""
    if n == 1:
        M = sympy.Matrix([[sympy.Symbol("m", positive=True)]])
    else:
        m11, m22 = sympy.symbols("m_11 m_22", positive=True)
        m12 = sympy.Symbol("m_12", real=True)
        M = sympy.Matrix([[m11, m12], [m12, m22]])
    data = dict(M_E=M, K_a=_diag("k", n), K_p=_diag("kp", n), K_d=_diag("kd", n),
                L_z=_diag("lz", n), K_z=_diag("kz", n), Lambda=_diag("lam", n),
                epsilon=sympy.Symbol("epsilon", positive=True),
                q_E=_vec(f"q_1:{n + 1}"), V_E=_vec(f"V_1:{n + 1}"),
                F_zeta=_vec(f"Fz_1:{n + 1}"), F_d_dot=_vec(f"Fdd_1:{n + 1}"),
                F_ex_hat=_vec(f"Fh_1:{n + 1}"))
    return data


@cache
def _law(n):
    return backstepping_shape_control(**_system(n))


def _eq40(d, sign_of_kp=+1):
    """Eq 40 transcribed: K_a u~ = F_d' - Fhat' - L_z eps q - (L_z ± K_p - K_a)V - ..."""
    M, Ka, Kp, Kd, Lz, Kz = (d[k] for k in ("M_E", "K_a", "K_p", "K_d", "L_z", "K_z"))
    eps, q, v, fz, fdd, fh = (d[k] for k in ("epsilon", "q_E", "V_E", "F_zeta", "F_d_dot",
                                            "F_ex_hat"))
    Z = fz + Kp * q + Kd * v + fh
    fh_dot = d["Lambda"].inv() * (M.inv().T * Kd.T * Lz.inv().T * Z + v + eps * q)
    return (fdd - fh_dot - Lz * eps * q - (Lz + sign_of_kp * Kp - Ka) * v
            - Kd * M.inv() * fz - Kz * Z - Kd * M.inv() * fh)


def _independent_rate(law, u, r):
    """V_2' computed independently: states as functions of t, d/dt, then the dynamics."""
    n = law.n
    states = list(law.q_E) + list(law.V_E) + list(law.F_zeta) + list(law.F_ex_hat)
    funcs = [sympy.Function(f"x{i}", real=True)(T) for i in range(len(states))]
    sub = dict(zip(states, funcs))
    dV = sympy.diff(law.V_2.xreplace(sub), T)
    M = sympy.Matrix(law.M_E)
    q, v, fz, fh = (sympy.Matrix(x) for x in (law.q_E, law.V_E, law.F_zeta, law.F_ex_hat))
    rates = (list(v) + list(M.inv() * (sympy.Matrix(law.F_ex) + fz))
             + list(-sympy.Matrix(law.K_a) * v + sympy.Matrix(law.K_a) * u
                    - sympy.Matrix(law.F_d_dot))
             + list(r))
    dmap = {sympy.Derivative(f, T): rt.xreplace(sub) for f, rt in zip(funcs, rates)}
    back = {f: s for s, f in sub.items()}
    assert len(dmap) == 4 * n
    return dV.xreplace(dmap).xreplace(back)


def _zero(expr):
    return sympy.cancel(sympy.expand(expr)) == 0


def test_n1_closed_loop_identity_independent():
    """n = 1: V_2' along the closed loop (independent d/dt) equals -w^T D w exactly."""
    law = _law(1)
    assert law.verified
    rate = _independent_rate(law, sympy.Matrix(law.u_tilde), sympy.Matrix(law.estimate_rate))
    assert _zero(rate - law.V_2_rate)


def test_n2_closed_loop_identity_independent():
    """n = 2 with symbolic symmetric M_E: the identity of Eq 42 holds exactly."""
    law = _law(2)
    rate = _independent_rate(law, sympy.Matrix(law.u_tilde), sympy.Matrix(law.estimate_rate))
    assert _zero(rate - law.V_2_rate)


def test_rate_matrix_is_eq42():
    """The rate matrix is blockdiag(K_d - eps M_E, eps K_p, L_z^-1 K_z)."""
    d, law = _system(2), _law(2)
    D = sympy.diag(d["K_d"] - d["epsilon"] * d["M_E"], d["epsilon"] * d["K_p"],
                   d["L_z"].inv() * d["K_z"])
    assert sympy.Matrix(law.rate_matrix) == D


@pytest.mark.parametrize("n", [1, 2])
def test_law_is_corrected_eq40(n):
    """K_a u~ equals Eq 40 with +K_p (and the update of Eq 41 substituted)."""
    law, d = _law(n), _system(n)
    diff = sympy.Matrix(law.K_a_u_tilde) - _eq40(d)
    assert all(sympy.simplify(x) == 0 for x in diff)


@pytest.mark.parametrize("n", [1, 2])
def test_ocr_sign_leaves_residual(n):
    """With the OCR's (L_z - K_p - K_s) the rate keeps 2 Z^T L_z^-1 K_p V_E."""
    law, d = _law(n), _system(n)
    u_ocr = d["K_a"].inv() * _eq40(d, sign_of_kp=-1)
    residual = law.lyapunov_rate(u_tilde=u_ocr) - law.V_2_rate
    Z, v = sympy.Matrix(law.Z), d["V_E"]
    expected = 2 * (Z.T * d["L_z"].inv() * d["K_p"] * v)[0, 0]
    assert _zero(residual - expected)
    assert not _zero(residual)


@pytest.mark.parametrize("n", [1, 2])
def test_estimation_error_rate_is_eq41(n):
    """F~' = Lambda^-1 (-M_E^-T K_d^T L_z^-T Z - (V_E + eps q_E)) (Eq 41)."""
    law, d = _law(n), _system(n)
    Z = sympy.Matrix(law.Z)
    eq41 = d["Lambda"].inv() * (-d["M_E"].inv().T * d["K_d"].T * d["L_z"].inv().T * Z
                                - (d["V_E"] + d["epsilon"] * d["q_E"]))
    assert all(_zero(x) for x in sympy.Matrix(law.estimation_error_rate) - eq41)


def test_virtual_control_is_eq35():
    """F_zeta_d = -K_p q_E - K_d V_E - Fhat_ex and Z = F_zeta - F_zeta_d."""
    law, d = _law(2), _system(2)
    fzd = -d["K_p"] * d["q_E"] - d["K_d"] * d["V_E"] - d["F_ex_hat"]
    assert sympy.Matrix(law.F_zeta_desired) == fzd
    assert sympy.Matrix(law.Z) == d["F_zeta"] - fzd


def test_v1_rate_is_eq36():
    """V_1' in Z and F~: -V^T(K_d - eps M)V - eps q^T K_p q + (V + eps q)^T(Z + F~)."""
    law, d = _law(1), _system(1)
    m, kp, kd, eps = d["M_E"][0], d["K_p"][0], d["K_d"][0], d["epsilon"]
    q, v = d["q_E"][0], d["V_E"][0]
    z, ft = law.Z[0], law.F_ex[0] - law.F_ex_hat[0]
    assert _zero(law.V_1_rate - (-(kd - eps * m) * v**2 - eps * kp * q**2
                                 + (v + eps * q) * (z + ft)))


def test_schur_condition_matrix():
    """The V_1 > 0 condition is on K_p + eps K_d - eps^2 M_E (Schur complement)."""
    law, d = _law(2), _system(2)
    cond = next(c for c in law.conditions if c.name.startswith("K_p + epsilon"))
    S = d["K_p"] + d["epsilon"] * d["K_d"] - d["epsilon"]**2 * d["M_E"]
    assert all(_zero(x) for x in sympy.Matrix(cond.matrix) - S)
    assert cond.holds is None


@pytest.mark.parametrize("kp,expected", [(4, True), (1, False)])
def test_schur_condition_numeric_agrees_with_v1(kp, expected):
    """Numeric data: the Schur condition's verdict equals the definiteness of V_1's matrix."""
    q, v, fz, fh = sympy.symbols("q v F_z F_h", real=True)
    law = backstepping_shape_control(M_E=1, K_a=1, K_p=kp, K_d=1, L_z=1, K_z=1, Lambda=1,
                                     epsilon=2, q_E=[q], V_E=[v], F_zeta=[fz],
                                     F_d_dot=[0], F_ex_hat=[fh])
    cond = next(c for c in law.conditions if c.name.startswith("K_p + epsilon"))
    hessian = sympy.hessian(law.V_1, [v, q])
    assert cond.holds is expected
    assert hessian.is_positive_definite is expected


def test_strict_fact_proves_condition():
    """A declared strict inequality (Gt) proves K_d - eps M_E > 0 for n = 1."""
    d = _system(1)
    m, kd, eps = d["M_E"][0], d["K_d"][0], d["epsilon"]
    c = definiteness_condition("K_d - eps M > 0", "test", sympy.Matrix([[kd - eps * m]]),
                               facts=[sympy.Gt(kd, eps * m)])
    assert c.holds is True and c.proof.recheck()


def test_positive_gains_proved():
    """Diagonal positive L_z, Lambda, eps K_p and L_z^-1 K_z are proved definite."""
    law = _law(2)
    by_name = {c.name: c.holds for c in law.conditions}
    assert by_name["L_z > 0"] and by_name["Lambda > 0"] and by_name["epsilon*K_p > 0"]
    assert by_name["L_z^-1 K_z + (L_z^-1 K_z)^T > 0"]


def test_valve_map_corrected_sign():
    """u_1 = u~ - (G3 G1^-1 - I)V_v; the actuator model then gives F_a' = -K_a V_E + K_a u~."""
    n = 2
    ut, ve = _vec("ut_1:3"), _vec("ve_1:3")
    xv = sympy.Symbol("xdot_v", real=True)
    vv = sympy.Matrix([xv, xv])
    G1, G3, Ka = _diag("g1", n), _diag("g3", n), _diag("k", n)
    c = valve_commands(ut, Gamma_1=G1, Gamma_3=G3, V_v=vv)
    u1 = ut - (G3 * G1.inv() - sympy.eye(n)) * vv
    assert all(_zero(x) for x in sympy.Matrix(c.u_1) - u1)
    assert all(_zero(x) for x in sympy.Matrix(c.u) - (G3.inv() * u1 + G1.inv() * vv))
    fa_dot = -Ka * (ve + vv) + Ka * G3 * sympy.Matrix(c.u)
    assert all(_zero(x) for x in fa_dot - (-Ka * ve + Ka * ut))


def test_valve_map_ocr_sign_fails_actuator_model():
    """With the OCR sign u_1 = u~ + (G3 G1^-1 - I)V_v the actuator model is not matched."""
    n = 2
    ut, ve = _vec("ut_1:3"), _vec("ve_1:3")
    xv = sympy.Symbol("xdot_v", real=True)
    vv = sympy.Matrix([xv, xv])
    G1, G3, Ka = _diag("g1", n), _diag("g3", n), _diag("k", n)
    u1_ocr = ut + (G3 * G1.inv() - sympy.eye(n)) * vv
    u_ocr = G3.inv() * u1_ocr + G1.inv() * vv
    fa_dot = -Ka * (ve + vv) + Ka * G3 * u_ocr
    assert not all(_zero(x) for x in fa_dot - (-Ka * ve + Ka * ut))


def test_valve_weights_are_gamma_ratios():
    """The port-power weights are gamma_1/gamma_3 per actuator."""
    g1, g3 = _diag("g1", 2), _diag("g3", 2)
    c = valve_commands(_vec("ut_1:3"), Gamma_1=g1, Gamma_3=g3, V_v=_vec("w_1:3"))
    assert c.weights == (g1[0, 0] / g3[0, 0], g1[1, 1] / g3[1, 1])


def test_commands_attached_to_law():
    """Given Gamma_1, Gamma_3 and V_v, the law carries the valve commands of its u~."""
    d = dict(_system(1))
    g1, g3 = sympy.symbols("gamma_1 gamma_3", positive=True)
    xv = sympy.Symbol("xdot_v", real=True)
    law = backstepping_shape_control(**d, Gamma_1=g1, Gamma_3=g3, V_v=[xv])
    assert _zero(law.commands.u[0] - (law.u_tilde[0] + xv) / g3)


def test_electrical_analogue():
    """Non-seed case: an inductor's current loop (L, charge, current), n = 1."""
    L, C_inv, kp, kd, lz, kz, lam = sympy.symbols("L C_inv k_P k_D l_Z k_Z lambda_E",
                                                  positive=True)
    eps = sympy.Rational(1, 10)
    chg, cur, volt, vhat, vdd = sympy.symbols("Q_c i_L v_zeta vhat_ex vdot_d", real=True)
    law = backstepping_shape_control(M_E=L, K_a=C_inv, K_p=kp, K_d=kd, L_z=lz, K_z=kz,
                                     Lambda=lam, epsilon=eps, q_E=[chg], V_E=[cur],
                                     F_zeta=[volt], F_d_dot=[vdd], F_ex_hat=[vhat])
    rate = _independent_rate(law, sympy.Matrix(law.u_tilde), sympy.Matrix(law.estimate_rate))
    assert _zero(rate - law.V_2_rate)
    z = volt + kp * chg + kd * cur + vhat
    vhat_dot = (kd * z / (L * lz) + cur + eps * chg) / lam
    eq40 = (vdd - vhat_dot - lz * eps * chg - (lz + kp - C_inv) * cur - kd * volt / L
            - kz * z - kd * vhat / L)
    assert _zero(law.K_a_u_tilde[0] - eq40)


def test_to_dict_is_json():
    """to_dict is JSON-serialisable and describe names the verification."""
    law = _law(1)
    assert json.loads(json.dumps(law.to_dict()))["verified"] is True
    assert "verified" in law.describe()


def test_mismatched_sizes_rejected():
    """A 1x1 K_p with a 2-dimensional shape system is named in the error."""
    d = dict(_system(2), K_p=sympy.Symbol("kp", positive=True))
    with pytest.raises(SynthesisError, match="K_p is 1x1, expected 2x2"):
        backstepping_shape_control(**d)


def test_short_vector_rejected():
    """A state vector of the wrong length is named."""
    d = dict(_system(2), V_E=_vec("V_1:2"))
    with pytest.raises(SynthesisError, match="V_E has length 1, expected 2"):
        backstepping_shape_control(**d)


def test_non_symmetric_inertia_rejected():
    """A non-symmetric M_E is rejected with its name."""
    a, b = sympy.symbols("a b", positive=True)
    d = dict(_system(2), M_E=sympy.Matrix([[a, 1], [2, b]]))
    with pytest.raises(SynthesisError, match="M_E .* is not symmetric"):
        backstepping_shape_control(**d)


def test_singular_stiffness_rejected():
    """A singular K_a cannot be solved for u~."""
    d = dict(_system(2), K_a=sympy.zeros(2, 2))
    with pytest.raises(SynthesisError, match="K_a is singular"):
        backstepping_shape_control(**d)


def test_state_dependent_inertia_rejected():
    """M_E depending on a state is rejected (it is differentiated as a constant)."""
    d = dict(_system(1))
    d["M_E"] = sympy.Matrix([[1 + d["q_E"][0]**2]])
    with pytest.raises(SynthesisError, match="M_E depends on the states"):
        backstepping_shape_control(**d)


def test_expression_state_rejected():
    """States must be symbols."""
    d = dict(_system(1))
    d["q_E"] = sympy.Matrix([sympy.Symbol("x_m") - sympy.Symbol("x_v")])
    with pytest.raises(SynthesisError, match="q_E entry .* is not a symbol"):
        backstepping_shape_control(**d)


def test_non_diagonal_gamma_rejected():
    """Gamma_1 must be diagonal."""
    with pytest.raises(SynthesisError, match="Gamma_1 is not diagonal"):
        valve_commands(_vec("u_1:3"), Gamma_1=sympy.Matrix([[1, 1], [0, 1]]),
                       Gamma_3=sympy.eye(2), V_v=_vec("w_1:3"))


def test_partial_gamma_arguments_rejected():
    """Gamma_1 without Gamma_3 and V_v is an error, not silently ignored."""
    with pytest.raises(SynthesisError, match="Gamma_1, Gamma_3 and V_v go together"):
        backstepping_shape_control(**_system(1), Gamma_1=1)


@cache
def _full_law():
    """Full (non-diagonal) symmetric gains, a non-symmetric K_z, a state-dependent K_a."""
    R = sympy.Rational
    x = sympy.Symbol("x", real=True)
    d = dict(_system(2), K_a=sympy.Matrix([[2 + x**2, 1], [0, 3]]),
             K_p=sympy.Matrix([[3, 1], [1, 2]]), K_d=sympy.Matrix([[5, R(1, 2)], [R(1, 2), 4]]),
             L_z=sympy.Matrix([[2, 1], [1, 2]]), K_z=sympy.Matrix([[1, 2], [0, 1]]),
             Lambda=sympy.Matrix([[1, R(1, 3)], [R(1, 3), 1]]), epsilon=R(1, 5),
             F_d_dot=[sympy.sin(x), 0])
    return backstepping_shape_control(**d)


def test_full_gain_matrices_identity():
    """Non-diagonal gains: V_2' = -w^T D w still holds (checked independently)."""
    law = _full_law()
    rate = _independent_rate(law, sympy.Matrix(law.u_tilde), sympy.Matrix(law.estimate_rate))
    assert _zero(rate - law.V_2_rate)


def test_indefinite_condition_reported_false():
    """sym(L_z^-1 K_z) with a negative determinant is reported violated, not proved."""
    cond = next(c for c in _full_law().conditions if c.name.startswith("L_z^-1"))
    assert cond.holds is False
    assert sympy.Matrix(cond.matrix).det() < 0
