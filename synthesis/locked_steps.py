"""Master–slave decomposition, k-axis shape coordination and the transformed locked system.

Three procedures for a teleoperator whose master and slave are k-DOF inertias
(I elements or I/IC-fields, possibly configuration-dependent) coordinated by k
outputs ``E = A c_m − c_s`` (A constant and invertible, c the configurations):

:func:`pair_decomposition` (Eq 13–16)
    The passive decomposition with the power-scaled master ``ρM_m`` and the
    slave as reference, from the two k×k inertia blocks alone (only the k×k
    locked inertia is inverted, once): ``M_L = A⁻ᵀρM_mA⁻¹ + M_s``,
    ``Ψ = A⁻¹M_L⁻¹M_s`` (the corrected Eq 14, ``α(ρM_s⁻¹M_m + α²I)⁻¹`` for
    A = αI), ``M_E = M_sM_L⁻¹A⁻ᵀρM_mA⁻¹``, the matrix ``Ψ̃ = (AΨ)⁻ᵀ = M_LM_s⁻¹``
    that multiplies the slave force in the locked row, and the velocities
    ``v_L = M_L⁻¹(A⁻ᵀρM_m v_m + M_s v_s)``, ``Ė = A v_m − v_s``.
:func:`shape_coordination` (Eq 17–19)
    The law through k plant inputs that makes the shape system
    ``M_E Ë + C_E Ė = −B_E Ė − K_E E``, with the decomposed Coriolis blocks
    ``C_E = Kᵀ(MK̇ + CK)``, ``C_EL = KᵀCL`` (C the Christoffel matrix of each
    body, K = [Ψ; AΨ − I], L = [A⁻¹; I]). The generalized forces are read from
    the plant (``f = ṗ + ∂T/∂c``), so gravity and every other force are
    included. Checked: ``Ṁ_E − 2C_E`` skew, and the error dynamics along the
    plant's own state equations closed by the law.
Structural preconditions (a :class:`SynthesisError` names each): the bodies
are inertias of equal dimension k; each output is linear in the master's and
slave's configurations with slave block −I; A and ``∂(KᵀPf)/∂u`` are
invertible. (The locked-system design of Eq 20–29, 33 —
:func:`synthesis.locked.locked_system_design` — needs the paper's transformed
plant: constant inertias, a slave force ``F_L − F_e`` with gravity lumped into
F_e, the passive valve Eq 1 and the flow-ratio valve Eq 3–7 with constant
coefficients; it is not yet a pipeline step.)

Exact checks with configuration atoms (``cos``, ``sin``) run at seeded
rational points after the atoms are replaced by independent rationals (the
identities are algebraic in them), so a pass proves the identity with
probability 1 − ε (Schwartz–Zippel), a failure is exact.

Examples
--------
Two masses coordinated by E = a·x_1 − x_2 (one axis):

>>> from bondgraph import loads_model
>>> g = loads_model('''
... [model]
... name = "two_masses"
... [parameters]
... m_1 = { value = 1.0, assume = ["positive"] }
... m_2 = { value = 4.0, assume = ["positive"] }
... a = { value = 2.0, assume = ["positive"] }
... [elements.F_1]
... kind = "Se"
... [elements.F_2]
... kind = "Se"
... [elements.v_1]
... kind = "1"
... [elements.v_2]
... kind = "1"
... [elements.M_1]
... kind = "I"
... flow = "p_M_1/m_1"
... [elements.M_2]
... kind = "I"
... flow = "p_M_2/m_2"
... [elements.x_1]
... kind = "Df"
... at = "v_1"
... integrate = true
... [elements.x_2]
... kind = "Df"
... at = "v_2"
... integrate = true
... [[bonds]]
... from = "F_1"
... to = "v_1"
... [[bonds]]
... from = "v_1"
... to = "M_1"
... [[bonds]]
... from = "F_2"
... to = "v_2"
... [[bonds]]
... from = "v_2"
... to = "M_2"
... [outputs]
... E = { expr = "a*x_1 - x_2" }
... ''')
>>> d = pair_decomposition(g, master="M_1", slave="M_2", outputs=["E"])
>>> sympy.factor(d.M_L[0, 0])
(a**2*m_2 + m_1)/a**2

References
----------
K. Krishnaswamy and P. Y. Li, "Bond graph based approach to passive
teleoperation of a hydraulic backhoe" (Eq 13–29, 33; Ψ corrected in
``SEED_MATH.md``). D. J. Lee and P. Y. Li, "Passive decomposition of
mechanical systems with coordination requirement", IEEE TAC 58(1), 2013.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, fields

import sympy

from bondgraph.causality import assign_causality
from bondgraph.elements import BondGraph, ElementKind, StoragePort
from bondgraph.equations import StateEquations, derive_state_equations

from ._convert import as_expr
from .decomposition import model_inertia
from .errors import SynthesisError
from .measurement import in_measured

__all__ = ["PairDecomposition", "ShapeCoordinationLaw", "pair_decomposition",
           "shape_coordination", "pair_decomposition_step", "shape_coordination_step"]

IM = sympy.ImmutableMatrix


# -- exact zero tests ---------------------------------------------------------------
def _atoms_to_symbols(expr):
    """Replace non-rational atoms (cos, sin, sqrt, sign …) by independent dummy symbols."""
    atoms = sorted(expr.atoms(sympy.Function)
                   | {a for a in expr.atoms(sympy.Pow) if not a.exp.is_Integer}, key=str)
    return expr.xreplace({a: sympy.Dummy(f"a{i}") for i, a in enumerate(atoms)})


def _zero_at_points(exprs, points: int = 3) -> bool:
    """Every entry is 0 at seeded random rational points (atoms as independent rationals)."""
    items = [_atoms_to_symbols(as_expr(e)) for e in exprs]
    free = sorted({s for e in items for s in e.free_symbols}, key=str)
    rng = random.Random(0)
    for _ in range(points):
        at = {s: sympy.Rational(rng.randint(1, 997), rng.randint(1, 89)) for s in free}
        for e in items:
            if e.xreplace(at) != 0:
                return False
    return True


def _det(m: sympy.Matrix) -> sympy.Expr:
    """Determinant by cofactor expansion, no simplification (sympy's may call simplify)."""
    m = sympy.Matrix(m)
    if m.rows == 1:
        return m[0, 0]
    return sympy.Add(*[(-1) ** j * m[0, j] * _det(m.minor_submatrix(0, j))
                       for j in range(m.cols) if m[0, j] != 0])


def _adj(m: sympy.Matrix) -> sympy.Matrix:
    """Adjugate by cofactors, no simplification."""
    m = sympy.Matrix(m)
    if m.rows == 1:
        return sympy.Matrix([[1]])
    return sympy.Matrix(m.rows, m.cols, lambda i, j: (-1) ** (i + j)
                        * _det(m.minor_submatrix(j, i)))


def _inv(m: sympy.Matrix) -> sympy.Matrix:
    m = sympy.Matrix(m)
    det = _det(m)
    if sympy.expand(det) == 0:
        raise SynthesisError(f"matrix {m.tolist()} is singular")
    return _adj(m) / det


def _over(num: sympy.Matrix, den) -> sympy.Matrix:
    """``num/den`` entrywise, numerators expanded (no gcd: cheap and canonical enough)."""
    if sympy.expand(den) == 0:
        raise SynthesisError(f"a matrix to invert is singular (determinant {den} = 0)")
    return num.applyfunc(lambda e: sympy.expand(e) / den)


def _src(graph: BondGraph) -> str:
    return graph.source or graph.name


def _diag_or_matrix(value, k: int, what: str) -> sympy.Matrix:
    """A k×k matrix from a matrix, a k-sequence (diagonal) or a scalar (multiple of I)."""
    if isinstance(value, sympy.MatrixBase):
        m = sympy.Matrix(value)
    elif isinstance(value, (list, tuple)):
        if len(value) != k:
            raise SynthesisError(f"{what} has {len(value)} entries; give one per axis (k = {k})")
        m = sympy.diag(*[as_expr(v) for v in value])
    else:
        m = as_expr(value) * sympy.eye(k)
    if m.shape != (k, k):
        raise SynthesisError(f"{what} is {m.rows}x{m.cols}; it must be {k}x{k}")
    return m


# -- the decomposition ------------------------------------------------------------------
@dataclass(frozen=True)
class PairDecomposition:
    """The master–slave passive decomposition (Eq 13–16), from the two inertia blocks.

    Attributes
    ----------
    master, slave : str
        The inertia elements.
    outputs : tuple of str
        The coordination outputs E (one per axis).
    power_scaling : sympy.Expr
        ρ (the master's inertia and forces are multiplied by it).
    scaling : sympy.ImmutableMatrix
        A of ``E = A c_m − c_s`` (αI in the paper).
    master_velocities, slave_velocities : tuple of sympy.Symbol
        The bond flows at the inertia ports (v_m = q̇, v_s = ẋ).
    master_configuration, slave_configuration : tuple of sympy.Symbol
        The states whose rates are those velocities (c_m = q, c_s = x).
    master_momenta, slave_momenta : tuple of sympy.Symbol
        The momentum states (p = M v).
    M_master, M_slave : sympy.ImmutableMatrix
        M_m(c) and M_s(c) as the model declares them (before scaling).
    M_L, M_E, Psi, alpha_Psi, Psi_tilde : sympy.ImmutableMatrix
        Locked and shape inertias, Ψ (Eq 14), AΨ and Ψ̃ = (AΨ)⁻ᵀ.
    locked_velocity, shape_velocity : sympy.ImmutableMatrix
        v_L and Ė in the velocities.
    verified : str
        What was checked exactly.
    """

    master: str
    slave: str
    outputs: tuple
    power_scaling: sympy.Expr
    scaling: sympy.ImmutableMatrix
    master_velocities: tuple
    slave_velocities: tuple
    master_configuration: tuple
    slave_configuration: tuple
    master_momenta: tuple
    slave_momenta: tuple
    M_master: sympy.ImmutableMatrix
    M_slave: sympy.ImmutableMatrix
    M_L: sympy.ImmutableMatrix
    M_E: sympy.ImmutableMatrix
    Psi: sympy.ImmutableMatrix
    alpha_Psi: sympy.ImmutableMatrix
    Psi_tilde: sympy.ImmutableMatrix
    locked_velocity: sympy.ImmutableMatrix
    shape_velocity: sympy.ImmutableMatrix
    verified: str

    @property
    def k(self) -> int:
        """The number of axes."""
        return len(self.outputs)

    def velocity_of_momenta(self) -> dict:
        """Velocity symbol → its expression in the momentum states (v = M⁻¹p)."""
        out = {}
        for vel, mom, m in ((self.master_velocities, self.master_momenta, self.M_master),
                            (self.slave_velocities, self.slave_momenta, self.M_slave)):
            v = _inv(sympy.Matrix(m)) * sympy.Matrix(mom)
            out.update(dict(zip(vel, v)))
        return out

    def describe(self) -> str:
        """The decomposition as text."""
        return "\n".join([
            f"passive decomposition of master '{self.master}' (scaled by {self.power_scaling}) "
            f"and slave '{self.slave}', E = A c_m - c_s for {list(self.outputs)}",
            f"  A = {self.scaling.tolist()}", f"  M_L = {self.M_L.tolist()}",
            f"  Psi = {self.Psi.tolist()}", f"  M_E = {self.M_E.tolist()}",
            f"  Psi_tilde = (A Psi)^-T = {self.Psi_tilde.tolist()}",
            f"  v_L = {list(self.locked_velocity)}", f"  E_dot = {list(self.shape_velocity)}",
            f"  verified: {self.verified}"])

    def to_dict(self) -> dict:
        """JSON-serialisable data (expressions as text)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, sympy.MatrixBase):
                out[f.name] = [[str(e) for e in row] for row in value.tolist()]
            elif isinstance(value, tuple):
                out[f.name] = [str(e) for e in value]
            else:
                out[f.name] = str(value)
        return out


def _momenta(graph: BondGraph, name: str) -> tuple:
    el = graph.element(name)
    if el.kind is ElementKind.I:
        return (sympy.Symbol(el.state_name(""), real=True),)
    return tuple(sympy.Symbol(el.state_name(p.name), real=True) for p in el.ports
                 if p.storage is StoragePort.I)


def _configuration(eqs: StateEquations, momenta, velocity_exprs, body: str, src: str) -> tuple:
    """The states whose rates are the body's velocities, in velocity order."""
    rate = dict(zip(eqs.states, eqs.rhs))
    out = []
    for i, v in enumerate(velocity_exprs):
        match = [s for s, f in rate.items() if s not in momenta
                 and f.free_symbols <= v.free_symbols and _zero_at_points([f - v])]
        if len(match) != 1:
            raise SynthesisError(f"{src}: body '{body}': no single state has its velocity "
                                 f"{i + 1} ({v}) as rate (found {match}); the configuration "
                                 f"of an inertia must be a state (an IC-field's C-port, an "
                                 f"integrated Df)")
        out.append(match[0])
    return tuple(out)


def _by_name(symbols, names) -> tuple:
    table = {s.name: s for s in symbols}
    return tuple(table.get(n.name, n) for n in names)


def pair_decomposition(graph: BondGraph, *, master: str, slave: str, outputs,
                       power_scaling=1, equations: StateEquations | None = None
                       ) -> PairDecomposition:
    """Decompose a power-scaled master and a slave coordinated by ``E = A c_m − c_s``.

    Parameters
    ----------
    graph : BondGraph
    master, slave : str, keyword-only
        I elements or I/IC-fields with k velocities each.
    outputs : sequence of str, keyword-only
        The k coordination outputs, each linear in the two configurations.
    power_scaling : sympy.Expr, keyword-only
        ρ of the master (1 for none).
    equations : StateEquations, keyword-only, optional
        The plant's state equations (derived when not given).

    Returns
    -------
    PairDecomposition

    Raises
    ------
    SynthesisError
        A body that is not an inertia, bodies of different size, an output not
        of the form ``A c_m − c_s`` with A constant and invertible.
    """
    src = _src(graph)
    eqs = equations or derive_state_equations(graph, assign_causality(graph))
    bm, bs = model_inertia(graph, master), model_inertia(graph, slave)
    k = len(bm.velocities)
    outputs = tuple(outputs)
    if len(bs.velocities) != k or len(outputs) != k:
        raise SynthesisError(f"{src}: master '{master}' has {k} velocities, slave '{slave}' "
                             f"{len(bs.velocities)}, and {len(outputs)} coordination outputs "
                             f"were given; all three must be equal")
    mom_m = _by_name(eqs.states, _momenta(graph, master))
    mom_s = _by_name(eqs.states, _momenta(graph, slave))
    m_m, m_s = sympy.Matrix(bm.inertia), sympy.Matrix(bs.inertia)
    c_m = _configuration(eqs, mom_m, _inv(m_m) * sympy.Matrix(mom_m), master, src)
    c_s = _configuration(eqs, mom_s, _inv(m_s) * sympy.Matrix(mom_s), slave, src)
    out_map = {y.name: h for y, h in zip(eqs.outputs, eqs.output_map)}
    rows_m, rows_s = [], []
    for name in outputs:
        if name not in out_map:
            raise SynthesisError(f"{src}: coordination output '{name}' is not a declared "
                                 f"output ({', '.join(sorted(out_map))})")
        h = out_map[name]
        rm = [sympy.diff(h, c) for c in c_m]
        rs = [sympy.diff(h, c) for c in c_s]
        rest = sympy.expand(h - sum(a * c for a, c in zip(rm + rs, c_m + c_s)))
        bad = (set(eqs.states) | set(eqs.inputs)) & {s for e in rm + rs + [rest]
                                                     for s in e.free_symbols}
        if bad:
            raise SynthesisError(f"{src}: coordination output '{name}' = {h} is not linear in "
                                 f"the configurations {list(c_m + c_s)} alone (it involves "
                                 f"{sorted(map(str, bad))}); write E = A*c_master - c_slave")
        rows_m.append(rm)
        rows_s.append(rs)
    a = sympy.Matrix(rows_m)
    if sympy.Matrix(rows_s) != -sympy.eye(k):
        raise SynthesisError(f"{src}: the slave block of the coordination outputs "
                             f"{list(outputs)} is {sympy.Matrix(rows_s).tolist()}, expected "
                             f"-I (E = A*c_master - c_slave, the slave as reference)")
    if sympy.cancel(_det(a)) == 0:
        raise SynthesisError(f"{src}: the master block A = {a.tolist()} of the coordination "
                             f"outputs is singular; it must be invertible")
    rho = as_expr(power_scaling)
    a_inv = a.inv()
    m_mq = (a_inv.T * rho * m_m * a_inv).applyfunc(sympy.expand)     # A⁻ᵀ ρM_m A⁻¹
    m_l = (m_mq + m_s).applyfunc(sympy.expand)
    det_l = sympy.expand(_det(m_l))
    adj_l = _adj(m_l)
    m_l_inv = adj_l / det_l
    n = _over(adj_l * m_s, det_l)                                    # A Ψ = M_L⁻¹ M_s
    psi = _over(a_inv * adj_l * m_s, det_l)
    m_e = _over(m_s * adj_l * m_mq, det_l)
    psi_tilde = _over(m_l * _adj(m_s), sympy.expand(_det(m_s)))
    # exact checks: K = [Ψ; AΨ − I] with L = [A⁻¹; I]: Lᵀ M K = 0 and M_E = Kᵀ M K
    eye = sympy.eye(k)
    cross = a_inv.T * rho * m_m * psi + m_s * (n - eye)
    kmk = psi.T * rho * m_m * psi + (n - eye).T * m_s * (n - eye)
    if not _zero_at_points(list(cross) + list(kmk - m_e) + list(n.T * psi_tilde - eye)):
        raise SynthesisError(f"internal error: the decomposition of '{master}' and '{slave}' "
                             f"fails L^T M K = 0 or M_E = K^T M K; please report the model")
    v_m, v_s = sympy.Matrix(bm.velocities), sympy.Matrix(bs.velocities)
    v_l = m_l_inv * (a_inv.T * rho * m_m * v_m + m_s * v_s)
    return PairDecomposition(
        master=master, slave=slave, outputs=outputs, power_scaling=rho, scaling=IM(a),
        master_velocities=tuple(bm.velocities), slave_velocities=tuple(bs.velocities),
        master_configuration=c_m, slave_configuration=c_s, master_momenta=mom_m,
        slave_momenta=mom_s, M_master=IM(m_m), M_slave=IM(m_s), M_L=IM(m_l), M_E=IM(m_e),
        Psi=IM(psi), alpha_Psi=IM(n), Psi_tilde=IM(psi_tilde), locked_velocity=IM(v_l),
        shape_velocity=IM(a * v_m - v_s),
        verified="exact at 3 rational points: L^T M K = 0, M_E = K^T M K")


# -- the shape coordination law -------------------------------------------------------------
@dataclass(frozen=True)
class ShapeCoordinationLaw:
    """The k-input law that imposes ``M_E Ë + C_E Ė = −B_E Ė − K_E E`` (Eq 18/19).

    Attributes
    ----------
    decomposition : PairDecomposition
    inputs : tuple of sympy.Symbol
        The plant inputs the law sets (the joystick motors).
    K_E, B_E : sympy.ImmutableMatrix
        Stiffness and damping of the error dynamics.
    C_E, C_EL : sympy.ImmutableMatrix
        The decomposed Coriolis blocks ``Kᵀ(MK̇ + CK)`` and ``KᵀCL`` (in the
        velocities and configurations).
    forces : sympy.ImmutableMatrix
        The generalized forces on the stacked bodies, ``ṗ + ∂T/∂c`` in the
        velocities (physical, before power scaling).
    shape_force : sympy.ImmutableMatrix
        ``KᵀPf``: what drives ``M_E Ë + C_E Ė + C_EL v_L``.
    law : sympy.ImmutableMatrix
        The inputs in the velocities, configurations, other states and signals.
    output_expressions : sympy.ImmutableMatrix
        E in the configurations.
    closed_loop_verified : str
        What was checked along the plant's own state equations.
    """

    decomposition: PairDecomposition
    inputs: tuple
    K_E: sympy.ImmutableMatrix
    B_E: sympy.ImmutableMatrix
    C_E: sympy.ImmutableMatrix
    C_EL: sympy.ImmutableMatrix
    forces: sympy.ImmutableMatrix
    shape_force: sympy.ImmutableMatrix
    law: sympy.ImmutableMatrix
    output_expressions: sympy.ImmutableMatrix
    closed_loop_verified: str

    def describe(self) -> str:
        """The law as text."""
        lines = [f"shape coordination through {[str(u) for u in self.inputs]}: "
                 f"M_E E'' + C_E E' = -B_E E' - K_E E (Eq 18/19), K_E = {self.K_E.tolist()}, "
                 f"B_E = {self.B_E.tolist()}"]
        lines += [f"  {u} = {e}" for u, e in zip(self.inputs, self.law)]
        lines.append(f"  verified: {self.closed_loop_verified}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-serialisable data (expressions as text)."""
        def mat(m):
            return [[str(e) for e in row] for row in m.tolist()]
        return {"inputs": [str(u) for u in self.inputs], "K_E": mat(self.K_E),
                "B_E": mat(self.B_E), "C_E": mat(self.C_E), "C_EL": mat(self.C_EL),
                "law": [str(e) for e in self.law],
                "output_expressions": [str(e) for e in self.output_expressions],
                "closed_loop_verified": self.closed_loop_verified,
                "decomposition": self.decomposition.to_dict()}


def _christoffel(m: sympy.Matrix, c, v) -> sympy.Matrix:
    """C(c, v) with C v = Ṁ v − ½ ∂(vᵀMv)/∂c (Ṁ − 2C skew)."""
    k = m.rows
    out = sympy.zeros(k, k)
    for i in range(k):
        for j in range(k):
            out[i, j] = sum((sympy.diff(m[i, j], c[q]) + sympy.diff(m[i, q], c[j])
                             - sympy.diff(m[j, q], c[i])) * v[q] / 2 for q in range(k))
    return out


def _body_forces(eqs: StateEquations, momenta, config, m: sympy.Matrix, vel) -> sympy.Matrix:
    """Generalized forces on a body: ṗ + ∂T/∂c at fixed p, T = ½pᵀM⁻¹p, with p = M v."""
    rate = dict(zip(eqs.states, eqs.rhs))
    p = sympy.Matrix(momenta)
    t = (p.T * _inv(m) * p)[0] / 2
    to_v = dict(zip(momenta, m * sympy.Matrix(vel)))
    return sympy.Matrix([sympy.cancel((rate[pi] + sympy.diff(t, ci)).xreplace(to_v))
                         for pi, ci in zip(momenta, config)])


def _d_dt(expr, eqs: StateEquations, rhs) -> sympy.Expr:
    return sum((sympy.diff(expr, x) * f for x, f in zip(eqs.states, rhs)
                if x in expr.free_symbols), sympy.Integer(0))


def shape_coordination(graph: BondGraph, decomposition: PairDecomposition, *, inputs,
                       stiffness, damping, equations: StateEquations | None = None
                       ) -> ShapeCoordinationLaw:
    """The law through k inputs giving ``M_E Ë + C_E Ė = −B_E Ė − K_E E``.

    Parameters
    ----------
    graph : BondGraph
    decomposition : PairDecomposition
        From :func:`pair_decomposition`.
    inputs : sequence of str, keyword-only
        k plant inputs (effort sources on the bodies' junctions).
    stiffness, damping : matrix, sequence or scalar, keyword-only
        K_E and B_E (a sequence means a diagonal matrix).
    equations : StateEquations, keyword-only, optional

    Returns
    -------
    ShapeCoordinationLaw

    Raises
    ------
    SynthesisError
        An unknown input, or inputs that do not act invertibly on the shape system.
    """
    src = _src(graph)
    d = decomposition
    eqs = equations or derive_state_equations(graph, assign_causality(graph))
    k = d.k
    known = {u.name: u for u in eqs.inputs}
    bad = [n for n in inputs if n not in known]
    if bad or len(inputs) != k:
        raise SynthesisError(f"{src}: shape coordination needs {k} plant inputs, got "
                             f"{list(inputs)} ({', '.join(bad) or 'none'} unknown; plant "
                             f"inputs: {', '.join(known)})")
    u = sympy.Matrix([known[n] for n in inputs])
    k_e = _diag_or_matrix(stiffness, k, "stiffness K_E")
    b_e = _diag_or_matrix(damping, k, "damping B_E")
    rho, a = d.power_scaling, sympy.Matrix(d.scaling)
    m_m, m_s = sympy.Matrix(d.M_master), sympy.Matrix(d.M_slave)
    c = list(d.master_configuration + d.slave_configuration)
    v = sympy.Matrix(d.master_velocities + d.slave_velocities)
    m = sympy.diag(rho * m_m, m_s)
    cor = sympy.diag(rho * _christoffel(m_m, d.master_configuration, d.master_velocities),
                     _christoffel(m_s, d.slave_configuration, d.slave_velocities))
    eye = sympy.eye(k)
    kb = sympy.Matrix.vstack(sympy.Matrix(d.Psi), sympy.Matrix(d.alpha_Psi) - eye)
    lb = sympy.Matrix.vstack(a.inv(), eye)
    k_dot = sum((sympy.diff(kb, cj) * vj for cj, vj in zip(c, v)), sympy.zeros(*kb.shape))
    c_e = kb.T * (m * k_dot + cor * kb)
    c_el = kb.T * cor * lb
    f = sympy.Matrix.vstack(
        _body_forces(eqs, d.master_momenta, d.master_configuration, m_m, d.master_velocities),
        _body_forces(eqs, d.slave_momenta, d.slave_configuration, m_s, d.slave_velocities))
    p = sympy.diag(rho * eye, eye)
    shape_force = kb.T * p * f
    g = shape_force.jacobian(u)
    if {s for e in g for s in e.free_symbols} & set(u) \
            or _zero_at_points([_det(g)]):
        raise SynthesisError(f"{src}: the inputs {list(inputs)} do not act invertibly on the "
                             f"shape system (d(K^T P f)/du = {g.tolist()}); choose inputs "
                             f"on the bodies' junctions")
    out_map = {y.name: h for y, h in zip(eqs.outputs, eqs.output_map)}
    e = sympy.Matrix([out_map[n] for n in d.outputs])
    e_dot = sympy.Matrix(d.shape_velocity)
    drift = shape_force.xreplace({ui: 0 for ui in u})
    law = _inv(g) * (-b_e * e_dot - k_e * e + c_el * sympy.Matrix(d.locked_velocity) - drift)
    verified = _check_shape_loop(eqs, d, u, law, e, e_dot, c_e, k_e, b_e, src)
    return ShapeCoordinationLaw(
        decomposition=d, inputs=tuple(u), K_E=IM(k_e), B_E=IM(b_e), C_E=IM(c_e),
        C_EL=IM(c_el), forces=IM(f), shape_force=IM(shape_force), law=IM(law),
        output_expressions=IM(e), closed_loop_verified=verified)


def _check_shape_loop(eqs, d, u, law, e, e_dot, c_e, k_e, b_e, src) -> str:
    """Ṁ_E − 2C_E skew, and the error dynamics along the plant closed by the law."""
    c = d.master_configuration + d.slave_configuration
    v = d.master_velocities + d.slave_velocities
    m_e = sympy.Matrix(d.M_E)
    m_e_dot = sum((sympy.diff(m_e, cj) * vj for cj, vj in zip(c, v)), sympy.zeros(*m_e.shape))
    x = m_e_dot - 2 * c_e
    if not _zero_at_points(list(x + x.T)):
        raise SynthesisError(f"internal error: {src}: dM_E/dt - 2 C_E is not skew-symmetric")
    to_p = d.velocity_of_momenta()
    law_p = law.xreplace(to_p)
    closed = [f.xreplace(dict(zip(u, law_p))) for f in eqs.rhs]
    e_dot_p = e_dot.xreplace(to_p)
    e_acc = sympy.Matrix([_d_dt(x_, eqs, closed) for x_ in e_dot_p])
    first = sympy.Matrix([_d_dt(x_, eqs, eqs.rhs) for x_ in e]) - e_dot_p
    residual = (m_e * e_acc + (c_e.xreplace(to_p) + b_e) * e_dot_p + k_e * e)
    if not _zero_at_points(list(first) + list(residual)):
        raise SynthesisError(f"internal error: {src}: the shape law does not give "
                             f"M_E E'' + C_E E' + B_E E' + K_E E = 0 along the plant")
    return ("exact at 3 rational points: dM_E/dt - 2 C_E skew; M_E E'' + (C_E + B_E) E' + "
            "K_E E = 0 along the plant's state equations closed by the law")


# -- the transformed locked system -------------------------------------------------------------
def pair_decomposition_step(b, spec):
    """The ``pair_decomposition`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    d = pair_decomposition(b.graph, master=o["master"], slave=o["slave"], outputs=o["outputs"],
                           power_scaling=o.get("power_scaling", 1), equations=b.eqs)
    for name in ("Psi", "M_L", "M_E", "Psi_tilde"):
        b.results[f"{spec.name}.{name}"] = getattr(d, name)
    outs = [sympy.Symbol(str(n), real=True) for n in o["outputs"]]
    b.results["coordination_output"] = outs[0] if len(outs) == 1 else sympy.Tuple(*outs)
    b.facts.append(f"[{spec.name}] passive decomposition of '{d.master}' and '{d.slave}': "
                   f"{d.verified}")
    return d


def _velocity_map(b, d: PairDecomposition) -> dict:
    """Each body velocity → the measured output equal to it (outputs y = (M⁻¹p)_i)."""
    out = {}
    to_p = d.velocity_of_momenta()
    for y, sym in b.measured.items():
        h = next(hh for yy, hh in zip(b.eqs.outputs, b.eqs.output_map) if yy.name == y)
        for v, e in to_p.items():
            if v not in out and h.free_symbols <= e.free_symbols | set(b.eqs.parameters) \
                    and _zero_at_points([h - e]):
                out[v] = sym
    return out


def shape_coordination_step(b, spec):
    """The ``shape_coordination`` procedure: sets the k inputs (Eq 18)."""
    o = spec.options
    decs = [r for r in b.laws.values() if isinstance(r, PairDecomposition)]
    if not decs:
        raise SynthesisError(f"{b.src}: [control.{spec.name}] needs an earlier "
                             f"pair_decomposition step (the shape system comes from it)")
    d = decs[-1]
    law = shape_coordination(b.graph, d, inputs=o["inputs"], stiffness=list(o["stiffness"]),
                             damping=list(o["damping"]), equations=b.eqs)
    mapping = {**b.mapping, **_velocity_map(b, d)}
    allowed = set(b.measured.values()) | set(b.eqs.parameters) | set(
        sympy.Add(*o["stiffness"], *o["damping"]).free_symbols)
    for u, e in zip(law.inputs, law.law):
        expr = in_measured(e, mapping, allowed, what=f"the shape coordination law for '{u}'",
                           source=b.src)
        b.command(u.name, expr, f"shape coordination (Eq 18): M_E E'' + C_E E' = "
                  f"-B_E E' - K_E E for {list(d.outputs)}")
    b.results[f"{spec.name}.C_E"] = law.C_E
    b.facts.append(f"[{spec.name}] shape coordination: {law.closed_loop_verified}; C_E = "
                   f"K^T(M dK/dt + C K) with the Christoffel C of each body (Lee & Li)")
    return law
