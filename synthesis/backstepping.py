"""Backstepping control of a shape system with an adaptive estimate of a constant force.

The procedure takes the shape (coordination-error) system of a passively
decomposed teleoperator, for any dimension n >= 1,

    q̇_E = V_E,    M_E V̇_E = F_ex + F_ζ,    Ḟ_ζ = −K_a V_E + K_a ũ − Ḟ_d,

with F_ζ = F_a − F_d the actuator force less the desired force, ũ the input,
and F_ex an unknown constant force estimated by F̂_ex, and *derives*:

1. V_1 = ½[V_E; q_E]ᵀ[[M_E, εM_E], [εM_E, K_p + εK_d]][V_E; q_E] and its rate
   along the first stage with the virtual control
   F_ζd = −K_p q_E − K_d V_E − F̂_ex, which is checked to be
   −V_Eᵀ(K_d − εM_E)V_E − εq_EᵀK_pq_E + (V_E + εq_E)ᵀ(Z + F̃_ex)
   (Z = F_ζ − F_ζd, F̃_ex = F_ex − F̂_ex);
2. ũ, by solving Ż = −L_z ∂V̇_1/∂Z − K_z Z for ũ, where Ż is computed by
   differentiating F_ζ − F_ζd along the dynamics and its unknown (F̃_ex) part is
   left to the estimator (certainty equivalence);
3. the estimate update, by solving "coefficient of F̃_ex in V̇_2 = 0" for
   F̂̇_ex, with V_2 = V_1 + ½ZᵀL_z⁻¹Z + ½F̃_exᵀΛF̃_ex;
4. a check, independent of 2–3: V_2 is differentiated along the closed loop
   (chain rule over the states q_E, V_E, F_ζ, F̂_ex with F_ex constant) and the
   difference to −[V; q; Z]ᵀ diag(K_d − εM_E, εK_p, L_z⁻¹K_z)[V; q; Z] is shown
   identically zero (:func:`synthesis.signs.is_zero`); a failure raises
   :class:`~synthesis.errors.CertificateError`.

The definiteness conditions are reported, each proved with
:func:`synthesis.definite.prove_psd` where the entries allow it and otherwise
returned as a stated condition: M_E > 0 and K_p + εK_d − ε²M_E > 0 (V_1 > 0,
Schur complement; the block factorisation is checked exactly), L_z > 0 and
Λ > 0 (V_2 > 0), K_d − εM_E > 0, εK_p > 0 and L_z⁻¹K_z + (L_z⁻¹K_z)ᵀ > 0
(V̇_2 ≤ 0, zero only at V_E = q_E = Z = 0).

:func:`valve_commands` maps ũ to the valve commands of actuators with
Ḟ_a = −K_a(V_E + V_v) + K_aΓ_3u and power port F_aᵀ(Γ_1u − V_v):
u_1 = ũ − (Γ_3Γ_1⁻¹ − I)V_v and u = Γ_3⁻¹u_1 + Γ_1⁻¹V_v, checked against the
actuator model, with the power weights diag(Γ_1Γ_3⁻¹) of the energy tank.

Structural preconditions (checked, :class:`~synthesis.errors.SynthesisError`):
every matrix square n×n with n the length of q_E; M_E, K_p, K_d, L_z and Λ
symmetric (V_1 and V_2 are quadratic forms in them); M_E, K_a, L_z, Λ not
singular; q_E, V_E, F_ζ, F̂_ex vectors of distinct symbols; M_E, K_p, K_d, L_z,
Λ and ε free of the states (they are differentiated as constants; K_a and K_z
may depend on anything, they are never differentiated).

Examples
--------
>>> import sympy
>>> m, ka, kp, kd, lz, kz, lam, eps = sympy.symbols(
...     "m k_a k_p k_d l_z k_z lambda epsilon", positive=True)
>>> q, v, fz, fh, fdd = sympy.symbols("q v F_zeta Fhat Fdot_d", real=True)
>>> law = backstepping_shape_control(M_E=m, K_a=ka, K_p=kp, K_d=kd, L_z=lz, K_z=kz,
...     Lambda=lam, epsilon=eps, q_E=[q], V_E=[v], F_zeta=[fz], F_d_dot=[fdd],
...     F_ex_hat=[fh])
>>> law.verified
True
>>> sympy.expand(law.K_a_u_tilde[0] - law.K_a_u_tilde[0].subs(fdd, 0))
Fdot_d
>>> [c.holds for c in law.conditions][:2]
[True, None]

References
----------
V. Durbha and P. Y. Li, "Passive bilateral tele-operation and human power
amplification with pneumatic actuators", ASME DSCC 2009: Eq 27, 32 (with the
corrected sign of (Γ_3Γ_1⁻¹ − I)V_v), 34–42 (Eq 37 with Ḟ_d, Eq 40 with
+K_p); H. K. Khalil, *Nonlinear Systems*, backstepping and adaptive control.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Iterable, Sequence

import sympy

from ._convert import as_expr
from .definite import PSDProof, prove_psd
from .errors import CertificateError, SynthesisError
from .signs import is_zero, prove_nonnegative

__all__ = ["DefinitenessCondition", "BacksteppingLaw", "ValveCommands",
           "backstepping_shape_control", "valve_commands", "definiteness_condition"]


# -- result objects ---------------------------------------------------------------------
@dataclass(frozen=True)
class DefinitenessCondition:
    """A definiteness requirement on a symbolic matrix, proved, refuted or stated.

    Attributes
    ----------
    name, purpose : str
        The requirement as text (``"K_p + epsilon*K_d - epsilon**2*M_E > 0"``) and
        what it is needed for (``"V_1 > 0"``).
    matrix : sympy.ImmutableMatrix
        The symmetric matrix; ``strict``: definite (True) or semidefinite required.
    holds : bool or None
        True: proved; False: refuted; None: not shown (a stated condition).
    reason : str
        The proof, the refutation or why it was not shown; ``proof`` the LDLᵀ
        proof of semidefiniteness when one was found.
    """

    name: str
    purpose: str
    matrix: sympy.ImmutableMatrix
    strict: bool
    holds: bool | None
    reason: str
    proof: PSDProof | None = None

    def describe(self) -> str:
        """One line: the requirement, its status and the reason."""
        status = {True: "proved", False: "VIOLATED", None: "stated (not shown)"}[self.holds]
        return f"{self.name}  [{self.purpose}]: {status} — {self.reason}"

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text; the proof as its description)."""
        out = _fields_dict(self)
        out["proof"] = None if self.proof is None else self.proof.describe()
        return out


@dataclass(frozen=True)
class ValveCommands:
    """The valve commands that realise an input ũ of the shape system (Eq 27, 32).

    Attributes
    ----------
    u_tilde, V_v, Gamma_1, Gamma_3 : sympy.ImmutableMatrix
        The shape input, the virtual-mass velocities and the diagonal actuator
        gains (port F_aᵀ(Γ_1u − V_v), force rate K_a(Γ_3u − V_v − V_E)).
    u_1, u : sympy.ImmutableMatrix
        ũ − (Γ_3Γ_1⁻¹ − I)V_v and the valve commands Γ_3⁻¹u_1 + Γ_1⁻¹V_v.
    weights : tuple of sympy.Expr
        The diagonal of Γ_1Γ_3⁻¹: the port power is Σ weight_i F_ai u_1i.
    verification : str
        What was checked exactly.
    """

    u_tilde: sympy.ImmutableMatrix
    V_v: sympy.ImmutableMatrix
    Gamma_1: sympy.ImmutableMatrix
    Gamma_3: sympy.ImmutableMatrix
    u_1: sympy.ImmutableMatrix
    u: sympy.ImmutableMatrix
    weights: tuple
    verification: str

    def describe(self) -> str:
        """The command map as text."""
        return "\n".join(["valve commands:"]
                         + [f"  u_1[{i}] = {self.u_1[i]}\n  u[{i}] = {self.u[i]}"
                            for i in range(self.u.rows)]
                         + [f"  verified: {self.verification}"])

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        return _fields_dict(self)


@dataclass(frozen=True)
class BacksteppingLaw:
    """The backstepping law of a shape system, its Lyapunov functions and their check.

    Attributes
    ----------
    n : int
        The dimension.
    q_E, V_E, F_zeta, F_ex_hat, F_ex : sympy.ImmutableMatrix
        The states, and the (unknown, constant) true force used in V_2.
    M_E, K_a, K_p, K_d, L_z, K_z, Lambda, epsilon, F_d_dot
        The data (matrices, the scalar ε, the rate of the desired force).
    F_zeta_desired, Z : sympy.ImmutableMatrix
        F_ζd = −K_p q_E − K_d V_E − F̂_ex (Eq 35) and Z = F_ζ − F_ζd.
    u_tilde, K_a_u_tilde : sympy.ImmutableMatrix
        The input ũ and K_a ũ (the form of Eq 40, corrected).
    estimate_rate, estimation_error_rate : sympy.ImmutableMatrix
        F̂̇_ex (the update law) and F̃̇_ex = −F̂̇_ex (Eq 41).
    V_1, V_2, V_1_rate, V_2_rate : sympy.Expr
        The Lyapunov functions (Eq 34, 38 with ½), V̇_1 in Z and F̃_ex (Eq 36),
        and −wᵀDw (Eq 42), w = [V_E; q_E; Z], D = ``rate_matrix``
        = blockdiag(K_d − εM_E, εK_p, L_z⁻¹K_z).
    conditions : tuple of DefinitenessCondition
        The V_1 > 0, V_2 > 0 and V̇_2 ≤ 0 requirements.
    verified, verification : bool, str
        The closed-loop identity V̇_2 = −wᵀDw was shown exactly (else the
        procedure raises), and how.
    commands : ValveCommands or None
        The valve commands when Γ_1, Γ_3 and V_v were given.
    """

    n: int
    q_E: sympy.ImmutableMatrix
    V_E: sympy.ImmutableMatrix
    F_zeta: sympy.ImmutableMatrix
    F_ex_hat: sympy.ImmutableMatrix
    F_ex: sympy.ImmutableMatrix
    M_E: sympy.ImmutableMatrix
    K_a: sympy.ImmutableMatrix
    K_p: sympy.ImmutableMatrix
    K_d: sympy.ImmutableMatrix
    L_z: sympy.ImmutableMatrix
    K_z: sympy.ImmutableMatrix
    Lambda: sympy.ImmutableMatrix
    epsilon: sympy.Expr
    F_d_dot: sympy.ImmutableMatrix
    F_zeta_desired: sympy.ImmutableMatrix
    Z: sympy.ImmutableMatrix
    u_tilde: sympy.ImmutableMatrix
    K_a_u_tilde: sympy.ImmutableMatrix
    estimate_rate: sympy.ImmutableMatrix
    estimation_error_rate: sympy.ImmutableMatrix
    V_1: sympy.Expr
    V_2: sympy.Expr
    V_1_rate: sympy.Expr
    V_2_rate: sympy.Expr
    rate_matrix: sympy.ImmutableMatrix
    conditions: tuple
    verified: bool
    verification: str
    commands: ValveCommands | None = None

    def lyapunov_rate(self, u_tilde=None, estimate_rate=None) -> sympy.Expr:
        """V̇_2 along the shape system closed with the given input and update law.

        Defaults are this law's; pass others (e.g. a transcribed variant) to see
        what they leave: ``lyapunov_rate(u) - V_2_rate``.
        """
        u = self.u_tilde if u_tilde is None else _vector("u_tilde", u_tilde, self.n)
        r = self.estimate_rate if estimate_rate is None else _vector(
            "estimate_rate", estimate_rate, self.n)
        return _closed_loop_rate(self, sympy.Matrix(u), sympy.Matrix(r))

    def describe(self) -> str:
        """The law, the update, the identity and the conditions as text."""
        lines = [f"backstepping law of a shape system of dimension {self.n}"]
        for i in range(self.n):
            lines.append(f"  (K_a u~)[{i}] = {self.K_a_u_tilde[i]}")
        for i in range(self.n):
            lines.append(f"  d/dt F_ex_hat[{i}] = {self.estimate_rate[i]}")
        lines.append(f"  V_2 = {self.V_2}")
        lines.append(f"  dV_2/dt = -[V;q;Z]^T blockdiag(K_d - eps M_E, eps K_p, L_z^-1 K_z)"
                     f"[V;q;Z]: {'verified' if self.verified else 'NOT verified'} "
                     f"({self.verification})")
        lines += ["  " + c.describe() for c in self.conditions]
        if self.commands is not None:
            lines.append(self.commands.describe())
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        out = _fields_dict(self)
        out["conditions"] = [c.to_dict() for c in self.conditions]
        out["commands"] = None if self.commands is None else self.commands.to_dict()
        return out


# -- helpers ------------------------------------------------------------------------------
def _mat_str(m) -> list:
    m = sympy.Matrix(m)
    if m.cols == 1:
        return [str(x) for x in m]
    return [[str(m[i, j]) for j in range(m.cols)] for i in range(m.rows)]


def _fields_dict(obj) -> dict:
    """A result's fields with matrices and expressions as text (tuples as lists)."""
    def conv(val):
        if isinstance(val, sympy.MatrixBase):
            return _mat_str(val)
        if isinstance(val, sympy.Basic):
            return str(val)
        if isinstance(val, tuple):
            return [conv(x) for x in val]
        return val
    return {f.name: conv(getattr(obj, f.name)) for f in fields(obj)}


def _matrix(name: str, value) -> sympy.Matrix:
    """An API argument as a sympy Matrix (a scalar becomes 1×1); no text is parsed."""
    if isinstance(value, sympy.MatrixBase):
        return sympy.Matrix(value)
    rows = value if isinstance(value, (list, tuple)) else [value]
    try:
        return sympy.Matrix([[as_expr(x) for x in r] if isinstance(r, (list, tuple))
                             else [as_expr(r)] for r in rows])
    except TypeError as exc:
        raise SynthesisError(f"{name}: {exc}; pass a sympy Matrix, expressions or "
                             "numbers") from exc


def _vector(name: str, value, n: int | None = None) -> sympy.Matrix:
    m = _matrix(name, value)
    if m.cols != 1 and m.rows == 1:
        m = m.T
    if m.cols != 1 or (n is not None and m.rows != n):
        want = f"a column of length {n}" if n is not None else "a column vector"
        raise SynthesisError(f"{name} is {m.rows}x{m.cols}; expected {want}")
    return m


def _symmetric(m: sympy.Matrix) -> bool:
    return all(is_zero(m[i, j] - m[j, i], use_simplify=False)
               for i in range(m.rows) for j in range(i + 1, m.cols))


def _quad(x: sympy.Matrix, m: sympy.Matrix, y: sympy.Matrix | None = None) -> sympy.Expr:
    return (x.T * m * (x if y is None else y))[0, 0]


def _strict_facts(facts) -> list:
    """The expressions declared > 0 by strict inequalities among the facts."""
    out = []
    for f in facts:
        if isinstance(f, sympy.StrictGreaterThan):
            out.append(sympy.expand(f.lhs - f.rhs))
        elif isinstance(f, sympy.StrictLessThan):
            out.append(sympy.expand(f.rhs - f.lhs))
    return out


def _pd_pivots(proof: PSDProof, n: int, facts) -> bool:
    """Whether the LDLᵀ proof has n pivots, each shown > 0 (so the matrix is definite).

    A pivot is > 0 by the assumptions, or as a positive multiple of an
    expression declared > 0 by a strict inequality among the facts.
    """
    if proof.blocks or len(proof.terms) != n:
        return False
    strict = _strict_facts(facts)
    for t in proof.terms:
        d = sympy.factor(t.d)
        if d.is_positive or any(sympy.cancel(t.d / s).is_positive for s in strict if s != 0):
            continue
        if prove_nonnegative(d, facts) is None:
            return False
        for f in sympy.Mul.make_args(d):
            base = f.base if isinstance(f, sympy.Pow) else f
            if not (base.is_positive or base.is_negative or base.is_nonzero):
                return False
    return True


def definiteness_condition(name: str, purpose: str, matrix, *, strict: bool = True,
                           facts: Iterable = (), matrix_facts: Iterable = ()
                           ) -> DefinitenessCondition:
    """Prove, refute or state that a symmetric matrix is positive (semi)definite.

    A numeric matrix is decided exactly (sympy's definiteness test); a symbolic
    one goes through :func:`synthesis.definite.prove_psd`, and "definite" is
    claimed only when every LDLᵀ pivot is shown > 0.

    Examples
    --------
    >>> import sympy
    >>> k = sympy.Symbol("k", positive=True)
    >>> definiteness_condition("k > 0", "test", sympy.Matrix([[k]])).holds
    True
    >>> definiteness_condition("-1 > 0", "test", sympy.Matrix([[-1]])).holds
    False
    """
    facts = list(facts)
    m = sympy.Matrix(matrix).applyfunc(sympy.cancel)
    n = m.rows
    need = "positive definite" if strict else "positive semidefinite"
    if not m.free_symbols:
        ok = m.is_positive_definite if strict else m.is_positive_semidefinite
        if ok is not None:
            return DefinitenessCondition(name, purpose, sympy.ImmutableMatrix(m), strict,
                                         bool(ok), f"numeric matrix, {'' if ok else 'not '}"
                                         f"{need} (exact test)")
    res = prove_psd(m, facts, matrix_facts=matrix_facts)
    if res.holds is False:
        return DefinitenessCondition(name, purpose, sympy.ImmutableMatrix(m), strict, False,
                                     res.reason)
    if res.holds is None:
        return DefinitenessCondition(name, purpose, sympy.ImmutableMatrix(m), strict, None,
                                     f"not shown from the assumptions: {res.reason}")
    if not strict or _pd_pivots(res.proof, n, facts):
        return DefinitenessCondition(name, purpose, sympy.ImmutableMatrix(m), strict, True,
                                     f"LDL^T, every pivot {'> 0' if strict else '>= 0'}:\n"
                                     + res.proof.describe(), res.proof)
    return DefinitenessCondition(name, purpose, sympy.ImmutableMatrix(m), strict, None,
                                 "positive semidefinite shown (LDL^T), but not every pivot "
                                 "is shown > 0:\n" + res.proof.describe(), res.proof)


# -- validation -------------------------------------------------------------------------------
_MATRICES = ("M_E", "K_a", "K_p", "K_d", "L_z", "K_z", "Lambda")
_SYMMETRIC = ("M_E", "K_p", "K_d", "L_z", "Lambda")
_INVERTIBLE = ("M_E", "K_a", "L_z", "Lambda")
_CONSTANT = ("M_E", "K_p", "K_d", "L_z", "Lambda")


def _validate(mats: dict, vecs: dict, eps) -> None:
    """Collect every structural problem and raise once."""
    n = vecs["q_E"].rows
    problems = []
    problems += [f"{k} is {m.rows}x{m.cols}, expected {n}x{n} (the length of q_E)"
                 for k, m in mats.items() if m.shape != (n, n)]
    problems += [f"{k} has length {v.rows}, expected {n} (the length of q_E)"
                 for k, v in vecs.items() if v.rows != n]
    if problems:
        raise SynthesisError("backstepping_shape_control: " + "; ".join(problems)
                             + " — pass every matrix n x n and every vector of length n")
    for name in _SYMMETRIC:
        if not _symmetric(mats[name]):
            problems.append(f"{name} = {mats[name].tolist()} is not symmetric (its quadratic "
                            f"form enters V_1/V_2); pass its symmetric part")
    for name in _INVERTIBLE:
        if is_zero(mats[name].det(), use_simplify=False):
            problems.append(f"{name} is singular (det = 0); expected an invertible matrix")
    states, seen = set(), {}
    for name in ("q_E", "V_E", "F_zeta", "F_ex_hat", "F_ex"):
        for x in vecs.get(name, ()):
            if not isinstance(x, sympy.Symbol):
                problems.append(f"{name} entry {x} is not a symbol; the states must be "
                                "distinct symbols (name the coordinates)")
            elif x in seen:
                problems.append(f"the symbol {x} is used in {seen[x]} and {name}; the "
                                "states must be distinct")
            else:
                seen[x] = name
                states.add(x)
    for name in _CONSTANT:
        bad = mats[name].free_symbols & states
        if bad:
            problems.append(f"{name} depends on the states {sorted(map(str, bad))}; it is "
                            "differentiated as a constant")
    if as_expr(eps).free_symbols & states:
        problems.append(f"epsilon = {eps} depends on the states; expected a constant")
    if problems:
        raise SynthesisError("backstepping_shape_control: " + "; ".join(problems))


# -- the procedure ------------------------------------------------------------------------------
def _grad(expr: sympy.Expr, syms: sympy.Matrix) -> sympy.Matrix:
    return sympy.Matrix([sympy.diff(expr, s) for s in syms])


def _rate_along(fun: sympy.Expr, states: Sequence[sympy.Matrix],
                rates: Sequence[sympy.Matrix]) -> sympy.Expr:
    """d/dt fun by the chain rule over the state vectors with the given rates."""
    return sum((_grad(fun, x).T * xd)[0, 0] for x, xd in zip(states, rates))


def _closed_loop_rate(law: BacksteppingLaw, u: sympy.Matrix, r: sympy.Matrix) -> sympy.Expr:
    """V̇_2 along q̇ = V, MV̇ = F_ex + F_ζ, Ḟ_ζ = −K_aV + K_au − Ḟ_d, F̂̇ = r."""
    M, Ka = sympy.Matrix(law.M_E), sympy.Matrix(law.K_a)
    q, v, fz, fh, fex = (sympy.Matrix(x) for x in (law.q_E, law.V_E, law.F_zeta,
                                                   law.F_ex_hat, law.F_ex))
    vdot = M.inv() * (fex + fz)
    fzdot = -Ka * v + (Ka * u).applyfunc(sympy.cancel) - sympy.Matrix(law.F_d_dot)
    return _rate_along(law.V_2, (q, v, fz, fh), (v, vdot, fzdot, r))


def backstepping_shape_control(*, M_E, K_a, K_p, K_d, L_z, K_z, Lambda, epsilon,
                               q_E, V_E, F_zeta, F_d_dot, F_ex_hat, F_ex=None,
                               facts: Iterable = (), matrix_facts: Iterable = (),
                               Gamma_1=None, Gamma_3=None, V_v=None) -> BacksteppingLaw:
    """Derive the backstepping law and estimate update of a shape system; verify V̇_2.

    Parameters
    ----------
    M_E, K_a, K_p, K_d, L_z, K_z, Lambda : sympy.Matrix or scalar
        n×n: inertia, actuator stiffness, the gains of the two stages, the
        estimator gain (a scalar stands for a 1×1 matrix).
    epsilon : sympy.Expr
        The cross-term weight ε of V_1.
    q_E, V_E, F_zeta, F_ex_hat : sequence of sympy.Symbol
        The states: shape position and velocity, F_ζ = F_a − F_d, the estimate.
    F_d_dot : sequence of sympy.Expr
        Ḟ_d, the rate of the desired force (a known signal).
    F_ex : sequence of sympy.Symbol, optional
        Names for the true constant force in V_2 (default: ``<F_ex_hat[i]>_true``).
    facts, matrix_facts : iterable, optional
        Scalar facts and declared PSD matrices for the definiteness proofs.
    Gamma_1, Gamma_3, V_v : optional
        Diagonal actuator gains and the virtual-mass velocity vector; when
        given, ``commands`` holds :func:`valve_commands` of ũ.

    Returns
    -------
    BacksteppingLaw

    Raises
    ------
    SynthesisError
        Mismatched sizes, a non-symmetric M_E (K_p, K_d, L_z, Λ), a singular
        M_E (K_a, L_z, Λ), states that are not distinct symbols, or data that
        depend on the states.
    CertificateError
        The closed-loop identity failed its own check (an internal error).

    Examples
    --------
    >>> import sympy
    >>> q, v, fz, fh = sympy.symbols("q v F_zeta Fhat", real=True)
    >>> law = backstepping_shape_control(M_E=1, K_a=2, K_p=3, K_d=4, L_z=1, K_z=1,
    ...     Lambda=1, epsilon=sympy.Rational(1, 2), q_E=[q], V_E=[v], F_zeta=[fz],
    ...     F_d_dot=[0], F_ex_hat=[fh])
    >>> law.estimate_rate[0]
    4*F_zeta + 4*Fhat + 25*q/2 + 17*v
    >>> all(c.holds for c in law.conditions)
    True
    """
    mats = {"M_E": _matrix("M_E", M_E), "K_a": _matrix("K_a", K_a),
            "K_p": _matrix("K_p", K_p), "K_d": _matrix("K_d", K_d),
            "L_z": _matrix("L_z", L_z), "K_z": _matrix("K_z", K_z),
            "Lambda": _matrix("Lambda", Lambda)}
    vecs = {"q_E": _vector("q_E", q_E), "V_E": _vector("V_E", V_E),
            "F_zeta": _vector("F_zeta", F_zeta), "F_d_dot": _vector("F_d_dot", F_d_dot),
            "F_ex_hat": _vector("F_ex_hat", F_ex_hat)}
    try:
        eps = as_expr(epsilon)
    except TypeError as exc:
        raise SynthesisError(f"epsilon: {exc}") from exc
    if F_ex is not None:
        vecs["F_ex"] = _vector("F_ex", F_ex)
    _validate(mats, vecs, eps)
    n = vecs["q_E"].rows
    q, v, fz, fh, fdd = (vecs[k] for k in ("q_E", "V_E", "F_zeta", "F_ex_hat", "F_d_dot"))
    fex = vecs["F_ex"] if "F_ex" in vecs else sympy.Matrix(
        [sympy.Symbol(f"{x}_true", real=True) for x in fh])
    M, Ka, Kp, Kd, Lz, Kz, Lam = (mats[k] for k in _MATRICES)
    Minv, Lzinv = M.inv(), Lz.inv()

    # Stage 1: V_1 (Eq 34) and the virtual control F_ζd (Eq 35).
    P1 = sympy.BlockMatrix([[M, eps * M], [eps * M, Kp + eps * Kd]]).as_explicit()
    x1 = sympy.Matrix.vstack(v, q)
    V1 = _quad(x1, P1) / 2
    fzd = -Kp * q - Kd * v - fh
    Z = fz - fzd
    vdot = Minv * (fex + fz)
    V1dot = _rate_along(V1, (q, v), (v, vdot))
    # Eq 36 in Z and F̃ (checked exactly).
    ft = fex - fh
    V1dot_36 = (-_quad(v, Kd - eps * M) - eps * _quad(q, Kp)
                + ((v + eps * q).T * (Z + ft))[0, 0])
    if not is_zero(V1dot - V1dot_36, use_simplify=False):
        raise CertificateError("V_1 rate along the first stage differs from Eq 36 "
                               "(internal error)")

    # Stage 2: Ż along the dynamics, with the input and the update as unknowns.
    u = sympy.Matrix([sympy.Dummy(f"u_{i}") for i in range(n)])
    r = sympy.Matrix([sympy.Dummy(f"r_{i}") for i in range(n)])
    fti = sympy.Matrix([sympy.Dummy(f"Ft_{i}") for i in range(n)])
    fzdot = -Ka * v + Ka * u - fdd
    fzd_dot = fzd.jacobian(q) * v + fzd.jacobian(v) * vdot + fzd.jacobian(fh) * r
    Zdot = (fzdot - fzd_dot).xreplace(dict(zip(fex, fh + fti)))
    B = Zdot.jacobian(u)                                # = K_a
    G = Zdot.jacobian(fti)                              # unknown part, for the estimator
    Zdot_known = Zdot.xreplace({**{x: 0 for x in u}, **{x: 0 for x in fti}})
    coupling = _grad(V1dot, fz)                         # ∂V̇_1/∂Z (∂Z/∂F_ζ = I)
    Ka_u = -Lz * coupling - Kz * Z - Zdot_known         # makes Ż = −L_z c − K_z Z + G F̃
    # Update: the coefficient of F̃ in V̇_1 + ZᵀL_z⁻¹GF̃ + F̃ᵀΛF̃̇ (F̃̇ = −r) vanishes.
    V1dot_ft = V1dot.xreplace(dict(zip(fex, fh + fti)))
    g = _grad(V1dot_ft + _quad(Z, Lzinv, G * fti), fti)
    if any(x.has(*fti) for x in g):
        raise CertificateError("the unknown force does not enter V_2's rate linearly "
                               "(internal error)")
    r_law = Lam.inv() * g
    Ka_u = Ka_u.xreplace(dict(zip(r, r_law)))
    u_law = (B.inv() * Ka_u)
    if any(x.has(*u) for x in B):
        raise CertificateError("the input does not enter Ż affinely (internal error)")

    V2 = V1 + _quad(Z, Lzinv) / 2 + _quad(ft, Lam) / 2
    D = sympy.diag(Kd - eps * M, eps * Kp, Lzinv * Kz)
    w = sympy.Matrix.vstack(v, q, Z)
    V2_rate = -_quad(w, D)

    conditions = _conditions(M, Kp, Kd, Lz, Kz, Lam, eps, n, list(facts), list(matrix_facts))
    commands = None
    if Gamma_1 is not None or Gamma_3 is not None or V_v is not None:
        if Gamma_1 is None or Gamma_3 is None or V_v is None:
            raise SynthesisError("backstepping_shape_control: Gamma_1, Gamma_3 and V_v go "
                                 "together; pass all three or none")
        commands = valve_commands(u_law, Gamma_1=Gamma_1, Gamma_3=Gamma_3, V_v=V_v)

    im = sympy.ImmutableMatrix
    law = BacksteppingLaw(
        n=n, q_E=im(q), V_E=im(v), F_zeta=im(fz), F_ex_hat=im(fh), F_ex=im(fex),
        M_E=im(M), K_a=im(Ka), K_p=im(Kp), K_d=im(Kd), L_z=im(Lz), K_z=im(Kz),
        Lambda=im(Lam), epsilon=eps, F_d_dot=im(fdd), F_zeta_desired=im(fzd), Z=im(Z),
        u_tilde=im(u_law), K_a_u_tilde=im(Ka_u), estimate_rate=im(r_law),
        estimation_error_rate=im(-r_law), V_1=V1, V_2=V2, V_1_rate=V1dot_36,
        V_2_rate=V2_rate, rate_matrix=im(D), conditions=conditions, verified=False,
        verification="", commands=commands)
    residual = _closed_loop_rate(law, u_law, r_law) - V2_rate
    if not is_zero(residual, use_simplify=False):
        raise CertificateError("the derived law does not give V_2' = -w^T D w along the "
                               "closed loop (internal error)")
    how = ("V_2 differentiated by the chain rule along q_E' = V_E, M_E V_E' = F_ex + F_zeta, "
           "F_zeta' = -K_a V_E + K_a u~ - F_d', F_ex_hat' = update (F_ex constant); "
           "V_2' + [V;q;Z]^T D [V;q;Z] expanded and cancelled to 0 exactly; "
           "Eq 36 (V_1') checked the same way")
    return replace(law, verified=True, verification=how)


def _conditions(M, Kp, Kd, Lz, Kz, Lam, eps, n, facts, matrix_facts) -> tuple:
    """The definiteness requirements of V_1 > 0, V_2 > 0 and V̇_2 ≤ 0."""
    eye, zero = sympy.eye(n), sympy.zeros(n, n)
    S = Kp + eps * Kd - eps**2 * M
    # The block factorisation behind the Schur complement, checked exactly.
    Lb = sympy.BlockMatrix([[eye, zero], [eps * eye, eye]]).as_explicit()
    P1 = sympy.BlockMatrix([[M, eps * M], [eps * M, Kp + eps * Kd]]).as_explicit()
    if not all(is_zero(x, use_simplify=False) for x in P1 - Lb * sympy.diag(M, S) * Lb.T):
        raise CertificateError("Schur factorisation of V_1's matrix failed (internal error)")
    LK = Lz.inv() * Kz
    kw = {"facts": facts, "matrix_facts": matrix_facts}
    return (
        definiteness_condition("M_E > 0", "V_1 > 0 (with the Schur complement)", M, **kw),
        definiteness_condition("K_p + epsilon*K_d - epsilon**2*M_E > 0",
                               "V_1 > 0 (Schur complement of M_E: [[M, eM], [eM, K_p + eK_d]]"
                               " = L blockdiag(M, K_p + eK_d - e^2 M) L^T, checked)", S, **kw),
        definiteness_condition("L_z > 0", "V_2 > 0", Lz, **kw),
        definiteness_condition("Lambda > 0", "V_2 > 0", Lam, **kw),
        definiteness_condition("K_d - epsilon*M_E > 0", "V_2' <= 0 (Eq 42)",
                               Kd - eps * M, **kw),
        definiteness_condition("epsilon*K_p > 0", "V_2' <= 0 (Eq 42)", eps * Kp, **kw),
        definiteness_condition("L_z^-1 K_z + (L_z^-1 K_z)^T > 0", "V_2' <= 0 (Eq 42)",
                               (LK + LK.T) / 2, **kw),
    )


def valve_commands(u_tilde, *, Gamma_1, Gamma_3, V_v) -> ValveCommands:
    """Valve commands u that realise the shape input ũ (Eq 27, 32 with the corrected sign).

    The actuators are Ḟ_a = −K_a(V_E + V_v) + K_aΓ_3u with power port
    F_aᵀ(Γ_1u − V_v). With u = Γ_3⁻¹u_1 + Γ_1⁻¹V_v (Eq 27, which makes the port
    power F_aᵀΓ_1Γ_3⁻¹u_1), u_1 is solved from Γ_3u − V_v = ũ (so that
    Ḟ_a = −K_aV_E + K_aũ, Eq 32), giving u_1 = ũ − (Γ_3Γ_1⁻¹ − I)V_v; both
    identities are re-checked exactly.

    Parameters
    ----------
    u_tilde : sequence or sympy.Matrix
        ũ, length n.
    Gamma_1, Gamma_3 : sympy.Matrix or sequence
        Diagonal n×n (or their diagonals), nonsingular.
    V_v : sequence or sympy.Matrix
        The virtual-mass velocity vector, length n (``[ẋ_v, ẋ_v]`` for a master
        and a slave).

    Returns
    -------
    ValveCommands

    Raises
    ------
    SynthesisError
        Sizes that differ, Γ not diagonal, or a zero diagonal entry.

    Examples
    --------
    >>> import sympy
    >>> ut, xv = sympy.symbols("u_t xdot_v", real=True)
    >>> g1, g3 = sympy.symbols("gamma_1 gamma_3", positive=True)
    >>> c = valve_commands([ut], Gamma_1=[g1], Gamma_3=[g3], V_v=[xv])
    >>> sympy.expand(c.u_1[0] - ut)
    xdot_v - gamma_3*xdot_v/gamma_1
    >>> c.weights
    (gamma_1/gamma_3,)
    """
    ut = _vector("u_tilde", u_tilde)
    n = ut.rows
    vv = _vector("V_v", V_v, n)
    gammas = {}
    for name, g in (("Gamma_1", Gamma_1), ("Gamma_3", Gamma_3)):
        m = _matrix(name, g)
        if m.cols == 1 and m.rows == n and n > 1:
            m = sympy.diag(*m)
        if m.shape != (n, n):
            raise SynthesisError(f"{name} is {m.rows}x{m.cols}; expected {n}x{n} (the length "
                                 "of u_tilde) or its diagonal")
        off = [(i, j) for i in range(n) for j in range(n) if i != j and m[i, j] != 0]
        if off:
            raise SynthesisError(f"{name} is not diagonal (entry {off[0]} = "
                                 f"{m[off[0]]}); expected one gain per actuator")
        zero = [i for i in range(n) if is_zero(m[i, i], use_simplify=False)]
        if zero:
            raise SynthesisError(f"{name} has a zero diagonal entry {zero[0]}; expected "
                                 "nonzero actuator gains")
        gammas[name] = m
    G1, G3 = gammas["Gamma_1"], gammas["Gamma_3"]
    u1s = sympy.Matrix([sympy.Dummy(f"u1_{i}") for i in range(n)])
    u_of = G3.inv() * u1s + G1.inv() * vv                      # Eq 27
    sol = sympy.solve(list(G3 * u_of - vv - ut), list(u1s), dict=True)
    if len(sol) != 1:
        raise CertificateError("the valve map is not uniquely solvable (internal error)")
    u1 = sympy.Matrix([sympy.expand(sol[0][x]) for x in u1s])
    u = (G3.inv() * u1 + G1.inv() * vv).applyfunc(sympy.expand)
    weights = tuple(sympy.cancel(G1[i, i] / G3[i, i]) for i in range(n))
    checks = [
        all(is_zero(x) for x in u1 - (ut - (G3 * G1.inv() - sympy.eye(n)) * vv)),
        all(is_zero(x) for x in G3 * u - vv - ut),
        all(is_zero(x) for x in G1 * u - vv - sympy.diag(*weights) * u1),
    ]
    if not all(checks):
        raise CertificateError("the valve map failed its exact re-check (internal error)")
    how = ("Gamma_3 u - V_v = u~ (so F_a' = -K_a V_E + K_a u~) and Gamma_1 u - V_v = "
           "Gamma_1 Gamma_3^-1 u_1 (port power sum of weight*F_a*u_1), exactly")
    im = sympy.ImmutableMatrix
    return ValveCommands(im(ut), im(vv), im(G1), im(G3), im(u1), im(u), weights, how)

