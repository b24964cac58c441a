"""Locked-system design of a valve-driven teleoperator: the 4th-order (and 2nd-order) law.

After the passive decomposition and the coordination law, the locked system of
a valve-driven hydraulic teleoperator with k axes reads (constant inertia)::

    M_L v̇_L      = Ψ̃ F_L + u_ext + D(t)                       (actual, Eq 20)
    C_F Ḟ_L      = −v_L + (I − αΨ) Ė − K_T F_L + K_Q x_v
    K_QΓ⁻¹ ẋ_v   = K_QΓ⁻¹ F_x − K_Q F_L − Ω̄ x_v

with D the signal-bond effort (everything in the v_L row besides Ψ̃F_L and the
external supply u_ext) and Ė the shape-error rate, whose own dynamics are part
of the plant. :func:`locked_system_design` derives, for any k ≥ 1:

* **order 4** (Eq 21–29): the coordinates z = F_L + z_F, z_F = Ψ̃⁻¹D,
  z_2 = x_v + K_Q⁻¹[(Ψ̃ᵀ − I)v_L + (I − αΨ)Ė + K_T z_F + C_F ż_F] and the valve
  law K_QΓ⁻¹F_x = −K_Q z_F − Ω̄(z_2 − x_v) − K_QΓ⁻¹ d/dt(z_2 − x_v), which give
  the desired system

      M_L v̇_L = Ψ̃z + u_ext,  C_F ż = −Ψ̃ᵀv_L − K_T z + K_Q z_2,
      K_QΓ⁻¹ ż_2 = −K_Q z − Ω̄ z_2,

  passive with H_L = ½v_LᵀM_Lv_L + ½zᵀC_Fz + ½z_2ᵀK_QΓ⁻¹z_2 and
  Ḣ_L = v_Lᵀu_ext − zᵀK_Tz − z_2ᵀΩ̄z_2;
* **order 2** (Eq 33, the paper omits the derivation): the locked force Ψ̃z is
  driven to zero — z has relative degree 2 to F_x (z → x_v → F_x) and F_x
  imposes z̈ + k_1ż + k_0z = 0 — so that M_L v̇_L = u_ext + Ψ̃z with z → 0.

Time derivatives are taken by the chain rule along the plant's ``rhs``; an
exogenous signal w gets the derivative symbols w_d1, w_d2, … (the convention of
:mod:`synthesis.coordination`). Both designs are verified by the procedure,
exactly: (1) the coordinates, differentiated along the plant closed by the law,
obey the desired system (every row's residual is 0); (2) the storage balance
dH/dt − (stated rate) is 0, dH/dt by the chain rule along the desired system
(which, by (1), is the closed-loop plant). A failure is an internal
:class:`SynthesisError`. Zero tests run in the field of rational functions of
the symbols (``cancel`` / the sign-aware :func:`synthesis.signs.is_zero` for
non-rational atoms).

Structural preconditions (checked; a :class:`SynthesisError` names each violation):

* the given sub-vectors are distinct states, all of length k; the valve
  command and the exogenous signals are not states;
* every matrix is k×k (a scalar means a multiple of I), K_Q, Γ and Ψ̃ are
  invertible, M_L and C_F are symmetric and constant (and, for order 4, K_Q
  and K_QΓ⁻¹ are symmetric and K_QΓ⁻¹ constant);
* the plant's F_L and x_v rows have exactly the form above, and the v_L row is
  M_L⁻¹(Ψ̃F_L + u_ext + D) (D is derived from it when not given);
* D does not depend on F_L, x_v or F_x, and the law is explicit (d/dt(z_2 − x_v),
  respectively ż, is free of F_x).

Ψ̃ is the matrix that multiplies F_L in the v_L row. In the backhoe's Eq 16
closed by the coordination law (Eq 18) that matrix is (αΨᵀ)⁻¹; it equals
(αΨ)⁻¹ when M_q and M_x commute (one axis, or diagonal inertias).

Examples
--------
>>> import sympy
>>> E, Ed, v, F, x = sympy.symbols("E Edot v_L F_L x_v", real=True)
>>> Fx, Fe = sympy.symbols("F_x F_e", real=True)
>>> m, c, kq, g, w, a = sympy.symbols("m c k_Q gamma omega a", positive=True)
>>> rhs = [Ed, -E - Ed, (F - Fe - Ed) / m, (-v + (1 - a) * Ed + kq * x) / c,
...        Fx - g * F - w * x]
>>> d = locked_system_design(
...     states=[E, Ed, v, F, x], rhs=rhs, locked_velocity=[v], load_force=[F],
...     valve_state=[x], shape_error_rate=[Ed], valve_command=[Fx], M_L=m,
...     Psi_tilde=1, alpha_Psi=a, C_F=c, K_T=0, K_Q=kq, Gamma=g, Omega_bar=kq * w / g,
...     u_ext=[0], exogenous=[Fe])
>>> d.z[0], d.signal_derivatives
(-Edot + F_L - F_e, (F_e_d1, F_e_d2))
>>> d.verified
'symbolic: desired system (3 rows) along the closed-loop plant and storage balance'

References
----------
K. Krishnaswamy and P. Y. Li, "Bond graph based approach to passive
teleoperation of a hydraulic backhoe" (Eq 20–29 and Eq 33; reconstruction and
corrections in ``SEED_MATH.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import sympy

from ._convert import as_expr
from .coordination import _derivative_symbol
from .errors import SynthesisError
from .signs import is_zero

__all__ = ["DesiredLockedSystem", "LockedSystemDesign", "locked_system_design"]

IM = sympy.ImmutableMatrix


# -- result objects -------------------------------------------------------------
@dataclass(frozen=True)
class DesiredLockedSystem:
    """The desired locked system in its own coordinates, ``mass_matrix · d/dt states = forcing``.

    Attributes
    ----------
    states : tuple of sympy.Symbol
        Order 4: v_L, z, z_2; order 2: v_L, z, ż (symbols ``z_dot``).
    coordinates : sympy.ImmutableMatrix
        Each state as an expression in the plant's states and signals.
    mass_matrix, forcing : sympy.ImmutableMatrix
        Order 4: blockdiag(M_L, C_F, K_QΓ⁻¹) and [Ψ̃z + u_ext; −Ψ̃ᵀv_L − K_Tz + K_Qz_2;
        −K_Qz − Ω̄z_2]. Order 2: blockdiag(M_L, I, I) and [Ψ̃z + u_ext; ż; −k_0z − k_1ż].
    storage, storage_rate : sympy.Expr
        Order 4: H_L and v_Lᵀu_ext − zᵀK_Tz − z_2ᵀΩ̄z_2. Order 2:
        ½v_LᵀM_Lv_L + ½k_0zᵀz + ½żᵀż and v_Lᵀ(u_ext + Ψ̃z) − k_1żᵀż (passive only
        up to the decaying locked force Ψ̃z).
    """

    states: tuple
    coordinates: sympy.ImmutableMatrix
    mass_matrix: sympy.ImmutableMatrix
    forcing: sympy.ImmutableMatrix
    storage: sympy.Expr
    storage_rate: sympy.Expr

    def describe(self) -> str:
        """The desired system as text, one row per state."""
        lines = [f"  {list(self.mass_matrix.row(i))} * d/dt {list(self.states)} = {f}"
                 for i, f in enumerate(self.forcing)]
        lines += [f"  storage {self.storage}", f"  d/dt storage = {self.storage_rate}"]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-serialisable data (expressions as text)."""
        return {"states": [str(s) for s in self.states],
                "coordinates": [str(e) for e in self.coordinates],
                "mass_matrix": [[str(e) for e in row] for row in self.mass_matrix.tolist()],
                "forcing": [str(e) for e in self.forcing],
                "storage": str(self.storage), "storage_rate": str(self.storage_rate)}


@dataclass(frozen=True)
class LockedSystemDesign:
    """The locked-system valve law, its coordinates and the verified desired system.

    Attributes
    ----------
    order : int
        4 (Eq 21–29) or 2 (Eq 33).
    states, rhs : tuple, sympy.ImmutableMatrix
        The plant (the law is closed on these).
    locked_velocity, load_force, valve_state, shape_error_rate, valve_command : tuple
        v_L, F_L, x_v, Ė and F_x (symbols).
    exogenous : tuple of sympy.Symbol
        The exogenous signals (their derivatives are ``<name>_d1``, …).
    M_L, Psi_tilde, alpha_Psi, C_F, K_T, K_Q, Gamma, Omega_bar : sympy.ImmutableMatrix
        The k×k matrices of the plant.
    u_ext, D : sympy.ImmutableMatrix
        External locked effort and signal-bond effort (k × 1).
    gains : tuple
        (k_0, k_1) of order 2; empty for order 4.
    z_F, z : sympy.ImmutableMatrix
        z_F = Ψ̃⁻¹D and z = F_L + z_F.
    z_2 : sympy.ImmutableMatrix or None
        Order 4: z_2 (Eq 23). None for order 2.
    z_rate : sympy.ImmutableMatrix or None
        Order 2: ż in the plant's states (what the law feeds back). None for order 4.
    valve_law : sympy.ImmutableMatrix
        F_x in the states, the exogenous signals and their derivatives.
    signal_derivatives : tuple of sympy.Symbol
        The exogenous derivative symbols the law needs, by signal then order.
    locked_force : sympy.ImmutableMatrix
        Ψ̃z in the plant's states: M_L v̇_L = locked_force + u_ext for both
        designs (order 4: a passive coupling; order 2: driven to zero).
    desired : DesiredLockedSystem
    verified : str
        What the procedure checked exactly.
    """

    order: int
    states: tuple
    rhs: sympy.ImmutableMatrix
    locked_velocity: tuple
    load_force: tuple
    valve_state: tuple
    shape_error_rate: tuple
    valve_command: tuple
    exogenous: tuple
    M_L: sympy.ImmutableMatrix
    Psi_tilde: sympy.ImmutableMatrix
    alpha_Psi: sympy.ImmutableMatrix
    C_F: sympy.ImmutableMatrix
    K_T: sympy.ImmutableMatrix
    K_Q: sympy.ImmutableMatrix
    Gamma: sympy.ImmutableMatrix
    Omega_bar: sympy.ImmutableMatrix
    u_ext: sympy.ImmutableMatrix
    D: sympy.ImmutableMatrix
    gains: tuple
    z_F: sympy.ImmutableMatrix
    z: sympy.ImmutableMatrix
    z_2: sympy.ImmutableMatrix | None
    z_rate: sympy.ImmutableMatrix | None
    valve_law: sympy.ImmutableMatrix
    signal_derivatives: tuple
    locked_force: sympy.ImmutableMatrix
    desired: DesiredLockedSystem
    verified: str

    def residuals(self, *, z=None, z_2=None, valve_law=None) -> sympy.ImmutableMatrix:
        """Residuals of the desired system along the plant closed by a valve law.

        Order 4: the 3k rows M_L v̇_L − (Ψ̃z + u_ext), C_F ż − (−Ψ̃ᵀv_L − K_Tz + K_Qz_2)
        and K_QΓ⁻¹ż_2 − (−K_Qz − Ω̄z_2); order 2: the 2k rows M_L v̇_L − (Ψ̃z + u_ext)
        and z̈ + k_1ż + k_0z, derivatives along the plant with F_x = ``valve_law``.
        Each argument defaults to the design's own (all rows then vanish);
        replacing one shows what it leaves over. The entries are unsimplified.

        Raises
        ------
        SynthesisError
            ``z_2`` given for an order-2 design, or a replacement of the wrong size.
        """
        k = len(self.load_force)
        problems: list = []
        zz = self.z if z is None else _column(z, "z", k, problems)
        law = self.valve_law if valve_law is None else _column(valve_law, "valve_law", k,
                                                                problems)
        if self.order == 2 and z_2 is not None:
            problems.append("z_2 was given, but the order-2 design has no z_2 coordinate")
        zz2 = self.z_2 if z_2 is None else _column(z_2, "z_2", k, problems)
        if problems:
            raise SynthesisError("residuals: " + "; ".join(problems))
        plant = _Plant(self.states, self.rhs, self.exogenous)
        closed = [f.xreplace(dict(zip(self.valve_command, law))) for f in self.rhs]
        mats = {n: sympy.Matrix(getattr(self, n)) for n in _MATRICES}
        mats["K_QGamma_inv"] = mats["K_Q"] * _inverse(mats["Gamma"])
        return IM(_residuals(self.order, plant, closed, mats, sympy.Matrix(self.u_ext),
                             sympy.Matrix(self.locked_velocity), sympy.Matrix(zz),
                             None if zz2 is None else sympy.Matrix(zz2), self.gains))

    def describe(self) -> str:
        """The design as text."""
        name = "4th-order (Eq 21-29)" if self.order == 4 else "2nd-order (Eq 33)"
        lines = [f"locked-system design, {name}, k = {len(self.load_force)}",
                 f"  z_F = {list(self.z_F)}", f"  z = {list(self.z)}"]
        if self.z_2 is not None:
            lines.append(f"  z_2 = {list(self.z_2)}")
        if self.z_rate is not None:
            lines.append(f"  z_dot = {list(self.z_rate)}")
            lines.append(f"  imposed: z'' + ({self.gains[1]}) z' + ({self.gains[0]}) z = 0")
        lines += [f"  valve law {list(self.valve_command)} = {list(self.valve_law)}",
                  f"  needs signal derivatives {[str(s) for s in self.signal_derivatives]}",
                  f"  locked row: M_L v_L' = Psi_tilde z + u_ext, Psi_tilde z = "
                  f"{list(self.locked_force)}, u_ext = {list(self.u_ext)}",
                  "  desired system:", self.desired.describe(), f"  verified: {self.verified}"]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-serialisable data (expressions as text; matrices as nested lists)."""
        def text(name, value):
            if value is None or isinstance(value, (int, str)):
                return value
            if isinstance(value, DesiredLockedSystem):
                return value.to_dict()
            if name in _MATRICES:
                return [[str(e) for e in row] for row in value.tolist()]
            return [str(e) for e in value]

        return {f.name: text(f.name, getattr(self, f.name)) for f in fields(self)}


_MATRICES = ("M_L", "Psi_tilde", "alpha_Psi", "C_F", "K_T", "K_Q", "Gamma", "Omega_bar")


# -- conversion and calculus ------------------------------------------------------
def _symbols_of(value, what: str) -> tuple:
    items = list(value) if isinstance(value, (list, tuple, sympy.MatrixBase)) else [value]
    for s in items:
        if not isinstance(s, sympy.Symbol):
            raise SynthesisError(f"{what} must be sympy Symbols; got {s!r} "
                                 f"({type(s).__name__}) — pass the state symbols themselves")
    return tuple(items)


def _square(value, what: str, k: int, problems: list) -> sympy.Matrix:
    """A k×k matrix; a scalar means value·I."""
    if isinstance(value, (sympy.MatrixBase, list, tuple)):
        m = sympy.Matrix(value)
        if m.shape != (k, k):
            problems.append(f"{what} is {m.rows}x{m.cols}; it must be {k}x{k} (k = {k}, the "
                            f"length of load_force) — give a square matrix or a scalar")
            return sympy.eye(k)
        return m.applyfunc(as_expr)
    return as_expr(value) * sympy.eye(k)


def _column(value, what: str, k: int, problems: list) -> sympy.Matrix:
    if isinstance(value, (sympy.MatrixBase, list, tuple)):
        m = sympy.Matrix(value)
        if m.rows * m.cols != k:
            problems.append(f"{what} has {m.rows * m.cols} entries; it must have k = {k}")
            return sympy.zeros(k, 1)
        return m.reshape(k, 1).applyfunc(as_expr)
    if k != 1:
        problems.append(f"{what} is a scalar; it must be a vector of k = {k} entries")
        return sympy.zeros(k, 1)
    return sympy.Matrix([as_expr(value)])


def _inverse(m: sympy.Matrix) -> sympy.Matrix | None:
    det = sympy.cancel(m.det())
    if det == 0:
        return None
    if m.rows <= 2:
        return (m.adjugate() / det).applyfunc(sympy.cancel)
    return m.LUsolve(sympy.eye(m.rows)).applyfunc(sympy.cancel)


class _Plant:
    """States, their rates and the exogenous signals: d/dt by the chain rule (private)."""

    def __init__(self, states, rhs, exogenous):
        self.states = tuple(states)
        self.rhs = tuple(rhs)
        self.bases = {s.name for s in exogenous}

    def is_signal(self, s: sympy.Symbol) -> bool:
        if s.name in self.bases:
            return True
        base, _, k = s.name.rpartition("_d")
        return bool(base) and k.isdigit() and base in self.bases

    def d_dt(self, expr, rhs=None) -> sympy.Expr:
        rhs = self.rhs if rhs is None else tuple(rhs)
        expr = as_expr(expr)
        out = sympy.Integer(0)
        free = expr.free_symbols
        for x, f in zip(self.states, rhs):
            if x in free:
                out += sympy.diff(expr, x) * f
        for s in sorted(free, key=lambda s: s.name):
            if self.is_signal(s):
                out += sympy.diff(expr, s) * _derivative_symbol(s)
        # sign/abs derivatives give DiracDelta terms that vanish off the kink (x·δ(x) = 0)
        return out.replace(sympy.DiracDelta, lambda *args: sympy.Integer(0))

    def d_dt_vec(self, vec, rhs=None) -> sympy.Matrix:
        return sympy.Matrix([self.d_dt(e, rhs) for e in vec])


def _field_of(expr):
    """The field of rational functions of ``expr``'s symbols, or None (non-rational atoms)."""
    if (expr.atoms(sympy.Function, sympy.Float)
            or any(not a.exp.is_Integer for a in expr.atoms(sympy.Pow))):
        return None
    gens = sorted(expr.free_symbols, key=str)
    return sympy.QQ.frac_field(*gens) if gens else None


def _normal(expr) -> sympy.Expr:
    """``expr`` as one cancelled fraction.

    Each operation of the expression tree is carried out in the field of
    rational functions of its symbols (canonical at every step), which is far
    cheaper than one ``cancel`` of a large tree; with non-rational atoms
    (``sqrt``, ``cos``, ``sign``) it falls back to ``cancel``.
    """
    expr = as_expr(expr)
    field = _field_of(expr)
    if field is None:
        return sympy.cancel(expr)
    return field.to_sympy(field.from_sympy(expr))


def _tidy(vec) -> sympy.ImmutableMatrix:
    return IM(sympy.Matrix(vec).applyfunc(_normal))


def _vanishes(expr) -> bool:
    """Exactly zero: its normal form is 0, or (non-rational atoms) the sign-aware test."""
    expr = as_expr(expr)
    if expr == 0 or _normal(expr) == 0:
        return True
    return _field_of(expr) is None and is_zero(expr)


def _names(prefix: str, k: int, taken: set) -> tuple:
    """Symbols of a desired coordinate (``z`` or ``z1``, ``z2``, …), not already in use."""
    names = [prefix] if k == 1 else [f"{prefix}{i + 1}" for i in range(k)]
    clash = sorted(set(names) & taken)
    if clash:
        raise SynthesisError(f"locked_system_design: the desired coordinates are named "
                             f"{names}, but {clash} already name plant symbols; rename those")
    return tuple(sympy.Symbol(n, real=True) for n in names)


# -- residuals and checks ------------------------------------------------------------
def _residuals(order, plant, closed, m, u, v_l, z, z_2, gains) -> sympy.Matrix:
    """The desired-system residuals (see :meth:`LockedSystemDesign.residuals`), explicit data."""
    pos = {s: i for i, s in enumerate(plant.states)}
    v_rate = sympy.Matrix([closed[pos[s]] for s in v_l])
    pt = m["Psi_tilde"]
    r_v = m["M_L"] * v_rate - (pt * z + u)
    z_dot = plant.d_dt_vec(z, closed)
    if order == 4:
        kq = m["K_Q"]
        r_z = m["C_F"] * z_dot - (-pt.T * v_l - m["K_T"] * z + kq * z_2)
        r_2 = m["K_QGamma_inv"] * plant.d_dt_vec(z_2, closed) - (-kq * z - m["Omega_bar"] * z_2)
        return sympy.Matrix.vstack(r_v, r_z, r_2)
    k0, k1 = gains
    r_z = plant.d_dt_vec(z_dot, closed) + k1 * z_dot + k0 * z
    return sympy.Matrix.vstack(r_v, r_z)


# -- the procedure -----------------------------------------------------------------
def _validate(states, rhs, parts, valve_command, exogenous, order, gains):
    """Shapes and membership of the symbol vectors; returns (k, problems)."""
    problems: list = []
    if len(set(states)) != len(states):
        problems.append(f"states {list(states)} repeat a symbol; give each state once")
    if len(rhs) != len(states):
        problems.append(f"rhs has {len(rhs)} entries for {len(states)} states; give one rate "
                        f"per state")
    k = len(parts["load_force"])
    if k == 0:
        problems.append("load_force is empty; the locked system needs k >= 1 axes")
    seen: dict = {}
    for what, syms in list(parts.items()) + [("valve_command", valve_command)]:
        if len(syms) != k:
            problems.append(f"{what} has {len(syms)} entries; it must have k = {k} (the length "
                            f"of load_force)")
        for s in syms:
            if what != "valve_command" and s not in states:
                problems.append(f"{what} entry {s} is not one of the states {list(states)}")
            if what == "valve_command" and s in states:
                problems.append(f"valve command {s} is a state; it must be an input of the "
                                f"plant")
            if s in seen:
                problems.append(f"{s} is in both {seen[s]} and {what}")
            seen[s] = what
    for s in exogenous:
        if s in states or s in valve_command:
            problems.append(f"exogenous signal {s} is a state or the valve command; exogenous "
                            f"signals are free functions of time")
    if order not in (2, 4):
        problems.append(f"order={order!r}; choose 4 (Eq 21-29) or 2 (Eq 33)")
    elif order == 4 and gains is not None:
        problems.append("gains were given for order 4, which has none; give gains only for "
                        "order=2")
    elif order == 2:
        if gains is None or len(gains) != 2:
            problems.append(f"order 2 needs gains=(k_0, k_1) of z'' + k_1 z' + k_0 z = 0; got "
                            f"{gains!r}")
        else:
            for name, g in zip(("k_0", "k_1"), gains):
                g = as_expr(g)
                if g.is_positive is not True:
                    problems.append(f"gain {name} = {g} is not known to be positive; give a "
                                    f"positive number or a Symbol declared positive=True")
    return k, problems


def locked_system_design(*, states, rhs, locked_velocity, load_force, valve_state,
                         shape_error_rate, valve_command, M_L, Psi_tilde, alpha_Psi, C_F, K_T,
                         K_Q, Gamma, Omega_bar, u_ext, D=None, exogenous=(), order: int = 4,
                         gains=None) -> LockedSystemDesign:
    """Design the valve law that turns the actual locked system into the desired one.

    Parameters
    ----------
    states : sequence of sympy.Symbol, keyword-only
        The plant's full state vector (after the coordination law).
    rhs : sequence of sympy.Expr, keyword-only
        Their time derivatives, in the states, ``valve_command``, the exogenous
        signals (and their ``_d<k>`` derivatives) and constant parameters.
    locked_velocity, load_force, valve_state, shape_error_rate : sequence of Symbol, keyword-only
        v_L, F_L, x_v and Ė: sub-vectors of ``states``, each of length k.
    valve_command : sequence of Symbol, keyword-only
        F_x, the plant's valve inputs (length k).
    M_L, Psi_tilde, alpha_Psi, C_F, K_T, K_Q, Gamma, Omega_bar : matrix or scalar, keyword-only
        The k×k matrices of the plant (a scalar means a multiple of I); Ψ̃ is the
        matrix multiplying F_L in the v_L row, αΨ the one in (I − αΨ)Ė.
    u_ext : sequence, keyword-only
        The external locked effort, e.g. (ρ/α)T_q − F_e.
    D : sequence, keyword-only, optional
        The signal-bond effort; derived as M_L v̇_L − Ψ̃F_L − u_ext when not given
        (checked against the v_L row when given).
    exogenous : sequence of Symbol, keyword-only
        Signals of time; every other non-state symbol is a constant.
    order : {4, 2}, keyword-only
        4: Eq 21–29; 2: the second-order design of Eq 33.
    gains : (k_0, k_1), keyword-only
        Order 2 only: positive gains of z̈ + k_1ż + k_0z = 0.

    Returns
    -------
    LockedSystemDesign

    Raises
    ------
    SynthesisError
        A structural precondition fails (every violation is listed), or the
        exact verification fails (an internal error).
    """
    states = _symbols_of(states, "states")
    rhs = [as_expr(f) for f in (rhs if isinstance(rhs, (list, tuple, sympy.MatrixBase))
                                else [rhs])]
    parts = {"locked_velocity": _symbols_of(locked_velocity, "locked_velocity"),
             "load_force": _symbols_of(load_force, "load_force"),
             "valve_state": _symbols_of(valve_state, "valve_state"),
             "shape_error_rate": _symbols_of(shape_error_rate, "shape_error_rate")}
    f_x = _symbols_of(valve_command, "valve_command")
    exo = _symbols_of(exogenous, "exogenous")
    k, problems = _validate(states, rhs, parts, f_x, exo, order, gains)
    if problems:
        raise SynthesisError("locked_system_design: " + "; ".join(problems))
    mats = {"M_L": M_L, "Psi_tilde": Psi_tilde, "alpha_Psi": alpha_Psi, "C_F": C_F,
            "K_T": K_T, "K_Q": K_Q, "Gamma": Gamma, "Omega_bar": Omega_bar}
    m = {n: _square(v, n, k, problems) for n, v in mats.items()}
    u = _column(u_ext, "u_ext", k, problems)
    d_given = None if D is None else _column(D, "D", k, problems)
    if problems:
        raise SynthesisError("locked_system_design: " + "; ".join(problems))
    inv = {}
    for n in ("K_Q", "Gamma", "Psi_tilde"):
        inv[n] = _inverse(m[n])
        if inv[n] is None:
            problems.append(f"{n} = {m[n].tolist()} is singular; the design needs it invertible")
    if problems:
        raise SynthesisError("locked_system_design: " + "; ".join(problems))
    kqg = (m["K_Q"] * inv["Gamma"]).applyfunc(sympy.cancel)
    varying = set(states) | set(f_x)
    plant0 = _Plant(states, rhs, exo)
    checks = [("M_L", m["M_L"]), ("C_F", m["C_F"])]
    if order == 4:
        checks += [("K_Q", m["K_Q"]), ("K_Q*Gamma^-1", kqg)]
    for n, a in checks:
        if any(not _vanishes(e) for e in a - a.T):
            problems.append(f"{n} = {a.tolist()} is not symmetric; the storage "
                            f"{'H_L' if order == 4 else '1/2 v_L^T M_L v_L'} needs it symmetric")
    for n, a in checks[:2] + checks[3:]:
        bad = sorted((s for s in a.free_symbols if s in varying or plant0.is_signal(s)), key=str)
        if bad:
            problems.append(f"{n} depends on {bad}; the design assumes it constant")

    pos = {s: i for i, s in enumerate(states)}
    col = {n: sympy.Matrix(v) for n, v in parts.items()}
    v_l, f_l, x_v, e_d = (col[n] for n in ("locked_velocity", "load_force", "valve_state",
                                         "shape_error_rate"))
    rate = {n: sympy.Matrix([rhs[pos[s]] for s in v]) for n, v in parts.items()}
    eye = sympy.eye(k)
    fx = sympy.Matrix(f_x)
    row_f = m["C_F"] * rate["load_force"] - (-v_l + (eye - m["alpha_Psi"]) * e_d
                                             - m["K_T"] * f_l + m["K_Q"] * x_v)
    row_x = kqg * rate["valve_state"] - (kqg * fx - m["K_Q"] * f_l - m["Omega_bar"] * x_v)
    for i in range(k):
        if not _vanishes(row_f[i]):
            problems.append(f"load-force row of {f_l[i]} (row {i + 1} of C_F dF_L/dt) is not "
                            f"-v_L + (I - alpha_Psi) Edot - K_T F_L + K_Q x_v: it differs by "
                            f"{_normal(row_f[i])}")
        if not _vanishes(row_x[i]):
            problems.append(f"valve row of {x_v[i]} (row {i + 1} of K_Q Gamma^-1 dx_v/dt) is "
                            f"not K_Q Gamma^-1 F_x - K_Q F_L - Omega_bar x_v: it differs by "
                            f"{_normal(row_x[i])}")
    d_rows = m["M_L"] * rate["locked_velocity"] - m["Psi_tilde"] * f_l - u
    if d_given is not None:
        for i in range(k):
            if not _vanishes(d_rows[i] - d_given[i]):
                problems.append(f"locked row of {v_l[i]}: M_L dv_L/dt - Psi_tilde F_L - u_ext "
                                f"is {_normal(d_rows[i])}, not the given D = "
                                f"{d_given[i]}; correct D or leave it out to derive it")
        d = d_given
    else:
        d = _tidy(d_rows)
    bad = sorted({s for e in d for s in e.free_symbols}
                 & (set(f_l) | set(x_v) | set(f_x)), key=str)
    if bad:
        problems.append(f"D = {list(d)} depends on {bad}; the locked row must be Psi_tilde F_L "
                        f"+ u_ext + D(t) with D free of F_L, x_v and F_x — Psi_tilde must be "
                        f"exactly the matrix that multiplies F_L in the v_L row")
    if problems:
        raise SynthesisError("locked_system_design: " + "; ".join(problems))

    m["K_QGamma_inv"] = kqg
    taken = {str(x) for e in [*rhs, *states, u, *m.values()] for x in e.free_symbols}
    names = (_names("z", k, taken), _names("z_2" if order == 4 else "z_dot", k, taken))
    common = dict(plant=plant0, m=m, inv=inv, u=u, d=d, v_l=v_l, f_l=f_l, x_v=x_v, e_d=e_d,
                  fx=fx, k=k, names=names)
    if order == 4:
        res = _design4(**common)
    else:
        res = _design2(**common, gains=tuple(as_expr(g) for g in gains))
    im, law = IM, res["law"]
    needed = {s for e in law for s in e.free_symbols if plant0.is_signal(s)} - set(exo)
    order_of = {s.name: i for i, s in enumerate(exo)}

    def sort_key(s):
        base, _, n = s.name.rpartition("_d")
        return order_of.get(base, len(exo)), base, int(n)

    return LockedSystemDesign(
        order=order, states=tuple(states), rhs=im(rhs), **{n: tuple(v) for n, v in parts.items()},
        valve_command=f_x, exogenous=exo, **{n: im(m[n]) for n in _MATRICES},
        u_ext=im(u), D=im(d), gains=res["gains"], z_F=_tidy(res["z_F"]), z=_tidy(res["z"]),
        z_2=None if res["z_2"] is None else _tidy(res["z_2"]),
        z_rate=None if res["z_rate"] is None else _tidy(res["z_rate"]),
        valve_law=_tidy(law), signal_derivatives=tuple(sorted(needed, key=sort_key)),
        locked_force=_tidy(m["Psi_tilde"] * res["z"]), desired=res["desired"],
        verified=res["verified"])


def _desired(*, blocks, coordinates, storage, storage_rate, what) -> DesiredLockedSystem:
    """The desired system of ``blocks`` (states, mass block, forcing), its storage balance checked.

    d/dt storage is formed by the chain rule along the desired system
    (Σ ∂H/∂x_b · M_b⁻¹ f_b); since the plant's coordinates were shown to obey
    that system exactly, this is the balance along the closed-loop plant.
    """
    rate = sympy.Integer(0)
    for x, mass, force in blocks:
        grad = sympy.Matrix([sympy.diff(storage, s) for s in x])
        rate += (grad.T * _inverse(sympy.Matrix(mass)) * force)[0]
    balance = rate - storage_rate
    if not _vanishes(balance):
        raise _internal(what, balance)
    return DesiredLockedSystem(
        states=tuple(s for x, _, _ in blocks for s in x),
        coordinates=IM(sympy.Matrix.vstack(*[_tidy(c) for c in coordinates])),
        mass_matrix=IM(sympy.diag(*[mass for _, mass, _ in blocks])),
        forcing=IM(sympy.Matrix.vstack(*[_tidy(f) for _, _, f in blocks])),
        storage=sympy.expand(storage), storage_rate=sympy.expand(storage_rate))


def _internal(what: str, residual) -> SynthesisError:
    return SynthesisError(f"internal error: {what} does not hold exactly (residual "
                          f"{residual}); please report this with the plant")


def _check_rows(residuals, what: str) -> None:
    for i, r in enumerate(residuals):
        if not _vanishes(r):
            raise _internal(f"row {i + 1} of {what}", r)


def _design4(*, plant, m, inv, u, d, v_l, f_l, x_v, e_d, fx, k, names) -> dict:
    """Eq 22–29: coordinates, valve law, verification."""
    eye = sympy.eye(k)
    pt, kq, kt, cf, om, kqg = (m[n] for n in ("Psi_tilde", "K_Q", "K_T", "C_F", "Omega_bar",
                                              "K_QGamma_inv"))
    z_f = _tidy(inv["Psi_tilde"] * d)
    z = f_l + z_f
    z_f_dot = _tidy(plant.d_dt_vec(z_f))
    w = _tidy(inv["K_Q"] * ((pt.T - eye) * v_l + (eye - m["alpha_Psi"]) * e_d
                            + kt * z_f + cf * z_f_dot))
    z_2 = x_v + w
    w_dot = _tidy(plant.d_dt_vec(w))
    bad = sorted({s for e in w_dot for s in e.free_symbols} & set(fx), key=str)
    if bad:
        raise SynthesisError(
            f"locked_system_design: d/dt(z_2 - x_v) depends on the valve command {bad}, so the "
            f"valve law of Eq 27 would be implicit; K_T, C_F, K_Q, Psi_tilde and the dynamics "
            f"of the signals in D must not depend on x_v (z_2 - x_v = {list(w)})")
    # K_QΓ⁻¹F_x = −K_Q z_F − Ω̄(z_2 − x_v) − K_QΓ⁻¹ d/dt(z_2 − x_v), with (K_QΓ⁻¹)⁻¹ = ΓK_Q⁻¹
    law = _tidy(m["Gamma"] * inv["K_Q"] * (-kq * z_f - om * w) - w_dot)
    closed = [f.xreplace(dict(zip(fx, law))) for f in plant.rhs]

    _check_rows(_residuals(4, plant, closed, m, u, v_l, z, z_2, ()),
                "the desired locked system (Eq 21)")
    zs, z2s = names
    zc, z2c = sympy.Matrix(zs), sympy.Matrix(z2s)
    desired = _desired(
        blocks=[(v_l, m["M_L"], pt * zc + u), (zc, cf, -pt.T * v_l - kt * zc + kq * z2c),
                (z2c, kqg, -kq * zc - om * z2c)],
        coordinates=[v_l, z, z_2],
        storage=(v_l.T * m["M_L"] * v_l + zc.T * cf * zc + z2c.T * kqg * z2c)[0] / 2,
        storage_rate=(v_l.T * u - zc.T * kt * zc - z2c.T * om * z2c)[0],
        what="the storage balance dH_L/dt = v_L^T u_ext - z^T K_T z - z_2^T Omega_bar z_2 "
             "(Eq 28/29)")
    return {"gains": (), "z_F": z_f, "z": z, "z_2": z_2, "z_rate": None, "law": law,
            "desired": desired,
            "verified": f"symbolic: desired system ({3 * k} rows) along the closed-loop "
                        f"plant and storage balance"}


def _design2(*, plant, m, inv, u, d, v_l, f_l, x_v, e_d, fx, k, names, gains) -> dict:
    """Eq 33 [G]: impose z̈ + k_1ż + k_0z = 0 through F_x (relative degree 2)."""
    k0, k1 = gains
    pt = m["Psi_tilde"]
    z_f = _tidy(inv["Psi_tilde"] * d)
    z = f_l + z_f
    z_dot = _tidy(plant.d_dt_vec(z))
    if {s for e in z_dot for s in e.free_symbols} & set(fx):
        raise SynthesisError(f"locked_system_design: dz/dt = {list(z_dot)} depends on the "
                             f"valve command; z has relative degree 1, not 2, to F_x")
    z_acc = _tidy(plant.d_dt_vec(z_dot))
    gain = z_acc.jacobian(fx).applyfunc(sympy.cancel)
    if {s for e in gain for s in e.free_symbols} & set(fx):
        raise SynthesisError(f"locked_system_design: d2z/dt2 is not affine in the valve command "
                             f"(d/dF_x = {gain.tolist()}); the order-2 law needs it affine")
    gain_inv = _inverse(gain)
    if gain_inv is None:
        raise SynthesisError(f"locked_system_design: d2z/dt2 does not depend invertibly on the "
                             f"valve command (d/dF_x = {gain.tolist()}); z does not have "
                             f"relative degree 2 on every axis")
    drift = _tidy(z_acc - gain * fx)
    law = _tidy(gain_inv * (-k0 * z - k1 * z_dot - drift))
    closed = [f.xreplace(dict(zip(fx, law))) for f in plant.rhs]

    _check_rows(_residuals(2, plant, closed, m, u, v_l, z, None, gains),
                "the order-2 closed loop (M_L dv_L/dt = Psi_tilde z + u_ext, "
                "z'' + k_1 z' + k_0 z = 0)")
    zs, zds = names
    zc, zdc = sympy.Matrix(zs), sympy.Matrix(zds)
    eye = sympy.eye(k)
    desired = _desired(
        blocks=[(v_l, m["M_L"], pt * zc + u), (zc, eye, zdc), (zdc, eye, -k0 * zc - k1 * zdc)],
        coordinates=[v_l, z, z_dot],
        storage=(v_l.T * m["M_L"] * v_l + k0 * zc.T * zc + zdc.T * zdc)[0] / 2,
        storage_rate=(v_l.T * (u + pt * zc) - k1 * zdc.T * zdc)[0],
        what="the order-2 storage balance")
    return {"gains": gains, "z_F": z_f, "z": z, "z_2": None, "z_rate": z_dot, "law": law,
            "desired": desired,
            "verified": f"symbolic: closed loop ({2 * k} rows: locked row and "
                        f"z'' + k_1 z' + k_0 z = 0) and storage balance"}
