"""The closed loop of a locked-system design as a certificate: locked port, shape system, split.

After :func:`synthesis.locked_steps.pair_decomposition`,
:func:`synthesis.locked_steps.shape_coordination` and
:func:`synthesis.locked_plant.locked_plant_step`, the teleoperator's state is
(c, v_L, z, z_2, E, Ė) — configurations, locked velocity, locked force error
(and, for the 4th-order design, the valve-like state z_2), shape error — and
the closed loop obeys two systems, coupled only through the configuration
rates ``ċ = L v_L + K Ė`` (L = [A⁻¹; I], K = [Ψ; AΨ − I]):

* the **desired locked system** (order 4, Eq 21 generalised; Γ, Ω, K_Q, K_T,
  C_F the design's diagonal constants, Ω̄ = K_QΓ⁻¹Ω)::

      M_L v̇_L + C_L v_L = u_ext + Ψ̃ z
      C_F ż = −Ψ̃ᵀ v_L − K_T z + K_Q z_2
      K_QΓ⁻¹ ż_2 = −K_Q z − Ω̄ z_2 (+ K_QΓ⁻¹ s with a spool layer)

  with H_L = ½v_LᵀM_Lv_L + ½zᵀC_Fz + ½z_2ᵀK_QΓ⁻¹z_2 and
  Ḣ_L = v_Lᵀu_ext − zᵀK_Tz − z_2ᵀΩ̄z_2 (Eq 28/29); order 2 (Eq 33):
  ``M_L v̇_L + C_L v_L = u_ext + Ψ̃ z`` with z decaying by its own polynomial,
  H_L = ½v_LᵀM_Lv_L, Ḣ_L = v_Lᵀ(u_ext + Ψ̃z);
* the **shape system** ``M_E Ë + (C_E + B_E) Ė + K_E E = 0`` (Eq 19) with
  W_E = ½ĖᵀM_EĖ + ½EᵀK_EE and Ẇ_E = −ĖᵀB_EĖ.

:func:`locked_loop_certificate` proves each with
:func:`synthesis.passivity.verify_passivity` on the system's **declared
structure**: M_L (M_E) a symmetric matrix whose entries are states with free
rates Ṁ, C = ½Ṁ + S with S skew and free, Ψ̃ a free matrix, the design's
constants as given — a proof for every configuration-dependent inertia of this
structure. It then checks exactly that the model's matrices have it (M_L
symmetric, ``Ṁ_L = C_L + C_Lᵀ`` along ċ = v for every body velocity v, by
expansion; for M_E, C_E the coordination step's own check is cited), composes
the two certificates (:func:`synthesis.compose.compose`: storage H_L + W_E,
supply v_Lᵀu_ext) and verifies the **supply split** symbolically, after
substituting v = L v_L + K Ė (Ψ as the model has it, constant or
configuration-dependent):

    s + vᵀP f_c = v_Lᵀ u_ext + Ėᵀ ρΨᵀT_E,   u_ext = LᵀP f_ext,
    ρΨᵀT_E = KᵀP f_ext,   T_E = f_m,x + ρ⁻¹Ψ⁻ᵀ(AΨ − I)ᵀ f_s,x

(s the declared supply, f_ext = f_x + f_c the bodies' exogenous forces plus
their conservative forces −∂V/∂c, P = blockdiag(ρI, I); for the backhoe
T_E = T_q − ρ⁻¹Ψ⁻ᵀ(αΨᵀ − I)F_e, SEED_MATH "T_E"). That the closed loop *is*
the desired locked system is the locked step's exact check
(:func:`synthesis.locked_plant_check.check_closed_loop`), cited in the text.

What the certificate does **not** cover (listed in
:attr:`LockedLoopCertificate.scope`): the shape channel's power Ėᵀ ρΨᵀT_E
(the human and the environment act on the shape system too, whose law cancels
them: the closed loop is passive w.r.t. the declared supply only where E ≡ 0 —
"not an intrinsically passive controller", the paper says); for order 2 and
for a spool layer, the decaying transients z and s.

Structural preconditions: the results of the three steps; diagonal design
constants (the locked step's options); K_E, B_E symmetric.

Examples
--------
The desired 4th-order locked system of one axis, by its structure:

>>> import sympy
>>> C_F, K_Q, G, W = sympy.symbols("C_F K_Q Gamma Omega", positive=True)
>>> res = desired_locked_certificate(1, order=4, compliance=[C_F], flow_gain=[K_Q],
...                                  pressure_gain=[G], valve_rate=[W])
>>> res.holds, res.certificate.dissipation()
(True, K_Q*Omega*z2_1**2/Gamma)

References
----------
K. Krishnaswamy and P. Y. Li, "Bond graph based approach to passive
teleoperation of a hydraulic backhoe" (Eq 13–21, 28, 29, 33; reconstruction in
``SEED_MATH.md``, "Paper 001"). D. J. Lee and P. Y. Li, "Passive
decomposition of mechanical systems with coordination requirement", IEEE TAC
58(1), 2013.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import sympy

from ._convert import as_expr
from .certificate import PassivityResult
from .compose import CompositeCertificate, Part, compose
from .errors import SynthesisError
from .locked_steps import _adj, _christoffel, _det
from .passivity import System, verify_passivity
from .signs import is_zero, prove_nonnegative

__all__ = ["LockedLoopCertificate", "desired_locked_certificate", "shape_system_certificate",
           "locked_loop_certificate", "certify_locked_design"]


# -- the declared structure: symmetric M with free rates, C = Mdot/2 + S ---------------------
def _vec(name: str, k: int) -> sympy.Matrix:
    return sympy.Matrix([sympy.Symbol(f"{name}_{i + 1}", real=True) for i in range(k)])


def _structure(tag: str, k: int):
    """(M, Mdot, S, states, rates, skew inputs): M symmetric, S skew, all fresh symbols."""
    def entry(prefix, i, j):
        return sympy.Symbol(f"{prefix}_{tag}_{min(i, j) + 1}{max(i, j) + 1}", real=True)
    M = sympy.Matrix(k, k, lambda i, j: entry("M", i, j))
    Md = sympy.Matrix(k, k, lambda i, j: entry("Mdot", i, j))
    S = sympy.Matrix(k, k, lambda i, j: 0 if i == j else
                     (1 if i < j else -1) * entry("S", i, j))
    upper = [(i, j) for i in range(k) for j in range(i, k)]
    return (M, Md, S, [M[i, j] for i, j in upper], [Md[i, j] for i, j in upper],
            [S[i, j] for i in range(k) for j in range(i + 1, k)])


def _diag(values, k: int, what: str) -> sympy.Matrix:
    if isinstance(values, sympy.MatrixBase):
        if values.shape != (k, k):
            raise SynthesisError(f"{what} is {values.shape[0]}x{values.shape[1]}; expected "
                                 f"{k}x{k} (or one entry per axis)")
        return sympy.Matrix(values)
    values = [as_expr(v) for v in values]
    if len(values) == 1:
        values = values * k
    if len(values) != k:
        raise SynthesisError(f"{what} has {len(values)} entries; give one, or one per axis "
                             f"(k = {k})")
    return sympy.diag(*values)


def desired_locked_certificate(k: int, *, order: int, compliance=None, flow_gain=None,
                               leakage=None, pressure_gain=None, valve_rate=None,
                               spool_layer: bool = False, names=None) -> PassivityResult:
    """The desired locked system's passivity, proved on its declared structure.

    Parameters
    ----------
    k : int
        The number of axes.
    order : {4, 2}, keyword-only
        The locked step's design (Eq 21 or Eq 33).
    compliance, flow_gain, leakage, pressure_gain, valve_rate : sequence, keyword-only
        Order 4: C_F, K_Q, K_T (default 0), Γ, Ω (one entry, or one per axis: diagonal).
    spool_layer : bool, keyword-only
        Order 4 with relative degree > 2: ż_2 carries the layer's signal s (an input).
    names : mapping, keyword-only
        Symbols (k-vectors) for ``"v_L"``, ``"z"``, ``"z_2"``, ``"u_ext"``, ``"s"``;
        default ``v_L_i``, ``z_i``, ``z2_i``, ``u_ext_i``, ``s_i``.

    Returns
    -------
    PassivityResult
        W = H_L, supply v_Lᵀu_ext (order 4), v_Lᵀ(u_ext + Ψ̃z) (order 2), plus
        z_2ᵀK_QΓ⁻¹s with a spool layer; M_L's entries, Ṁ_L, S_L and Ψ̃ are free.

    Raises
    ------
    SynthesisError
        An order other than 4 or 2, or order 4 without its constants.
    """
    if order not in (2, 4):
        raise SynthesisError(f"order = {order}; expected 4 (Eq 21) or 2 (Eq 33)")
    names = dict(names or {})
    vL = sympy.Matrix(names.get("v_L", _vec("v_L", k)))
    z = sympy.Matrix(names.get("z", _vec("z", k)))
    u = sympy.Matrix(names.get("u_ext", _vec("u_ext", k)))
    M, Md, S, m_states, m_rates, skew = _structure("L", k)
    Pt = sympy.Matrix(k, k, lambda i, j: sympy.Symbol(f"Psi_t_{i + 1}{j + 1}", real=True))
    C_L = Md / 2 + S
    v_rate = _adj(M) / _det(M) * (u + Pt * z - C_L * vL)
    storage = (vL.T * M * vL)[0] / 2
    supply = (vL.T * u)[0]
    states, inputs = m_states + list(vL), m_rates + skew + list(u) + list(Pt)
    rhs = m_rates + list(v_rate)
    psi = list(vL) + list(u)
    if order == 2:
        supply += (vL.T * Pt * z)[0]
        inputs += list(z)
        psi += list(z)
    else:
        missing = [n for n, v in (("compliance", compliance), ("flow_gain", flow_gain),
                                  ("pressure_gain", pressure_gain), ("valve_rate", valve_rate))
                   if v is None]
        if missing:
            raise SynthesisError(f"order = 4 needs {', '.join(missing)} (the desired locked "
                                 "system's constants, Eq 21)")
        z2 = sympy.Matrix(names.get("z_2", _vec("z2", k)))
        C_F, K_Q = _diag(compliance, k, "compliance"), _diag(flow_gain, k, "flow_gain")
        K_T = _diag(leakage if leakage is not None else [0], k, "leakage")
        G, W = _diag(pressure_gain, k, "pressure_gain"), _diag(valve_rate, k, "valve_rate")
        z2_rate = -G * z - W * z2
        storage += (z.T * C_F * z)[0] / 2 + (z2.T * K_Q * G.inv() * z2)[0] / 2
        if spool_layer:
            s = sympy.Matrix(names.get("s", _vec("s", k)))
            z2_rate += s
            supply += (z2.T * K_Q * G.inv() * s)[0]
            inputs += list(s)
            psi += list(s)
        states += list(z) + list(z2)
        rhs += list(C_F.inv() * (-Pt.T * vL - K_T * z + K_Q * z2)) + list(z2_rate)
        psi += list(z) + list(z2)
    return verify_passivity(System(tuple(states), tuple(inputs), sympy.Matrix(rhs)),
                            storage, supply, psi=psi)


def shape_system_certificate(K_E, B_E, *, E, E_dot) -> PassivityResult:
    """The shape system ``M_E Ë + (C_E + B_E)Ė + K_E E = 0`` with W_E, on its structure.

    Parameters
    ----------
    K_E, B_E : matrix
        Stiffness and damping (symmetric; the coordination step's).
    E, E_dot : sequence of sympy.Symbol, keyword-only
        The shape error and its rate (states).

    Returns
    -------
    PassivityResult
        W_E = ½ĖᵀM_EĖ + ½EᵀK_EE, supply 0 (Ẇ_E = −ĖᵀB_EĖ); M_E's entries, Ṁ_E
        and S_E = C_E − ½Ṁ_E (skew) are free.
    """
    E, Ed = sympy.Matrix(E), sympy.Matrix(E_dot)
    k = E.rows
    K_E, B_E = sympy.Matrix(K_E), sympy.Matrix(B_E)
    M, Md, S, m_states, m_rates, skew = _structure("E", k)
    acc = _adj(M) / _det(M) * (-(Md / 2 + S + B_E) * Ed - K_E * E)
    storage = (Ed.T * M * Ed)[0] / 2 + (E.T * K_E * E)[0] / 2
    system = System(tuple(m_states) + tuple(E) + tuple(Ed), tuple(m_rates + skew),
                    sympy.Matrix(m_rates + list(Ed) + list(acc)))
    return verify_passivity(system, storage, 0, psi=list(E) + list(Ed))


# -- the composed certificate ------------------------------------------------------------------
@dataclass(frozen=True)
class LockedLoopCertificate:
    """H_L + W_E along the closed loop: Ẇ = v_Lᵀu_ext − D_L − D_E, with its scope.

    Wraps the :class:`~synthesis.compose.CompositeCertificate` of the desired
    locked system and the shape system (``composite``: storage H_L + W_E, the
    locked port's supply) with what ties it to the model and what it leaves
    out. It has deliberately no top-level ``storage``: a passivity audit of a
    run (``codegen.closed_loop.audit_storage``) integrates the *declared*
    supply, which this certificate does not bound (only v_Lᵀu_ext); the storage
    is ``composite.storage``.

    Attributes
    ----------
    composite : CompositeCertificate
        Parts ``"desired locked system"`` and ``"shape system"``; its
        connections set the parts' free M_L, M_E, Ψ̃ to the model's.
    order : int
        The locked design (4 or 2).
    instance : tuple of (str, sympy.Basic)
        The model's quantities along the closed loop, in the plant's variables:
        C_L, v = L v_L + K Ė, u_ext, ρΨᵀT_E.
    split : sympy.Expr
        s + vᵀPf_c − v_Lᵀu_ext − ĖᵀKᵀPf_ext with v = L v_L + K Ė, the declared
        supply's coefficients cancelled exactly; expands to 0.
    checks : tuple of str
        What was verified, one line each.
    stated : tuple of str
        What the certificate uses without proving it here.
    scope : tuple of str
        What it does not cover.
    """

    composite: CompositeCertificate
    order: int
    instance: tuple
    split: sympy.Expr
    checks: tuple
    stated: tuple
    scope: tuple

    def __post_init__(self):
        if sympy.expand(self.split) != 0:
            raise SynthesisError("internal error: a locked-loop certificate whose supply split "
                                 "does not expand to 0; please report this")

    @property
    def holds(self) -> bool:
        """True when the parts, the composition and the supply split recheck."""
        return self.recheck()

    def recheck(self) -> bool:
        """Re-verify every part, the composition and the supply split exactly."""
        return self.composite.recheck() and sympy.expand(self.split) == 0

    def describe(self) -> str:
        """Text: what holds, along which equations, what was checked and what is not covered."""
        name = "4th-order (Eq 21, 28/29)" if self.order == 4 else "2nd-order (Eq 33)"
        lines = [f"closed-loop passivity certificate of the locked-system design, {name}: "
                 f"{'holds' if self.holds else 'NOT SHOWN'}",
                 f"  dW/dt = {self.composite.supply.expr} - D_L - D_E along the closed loop"]
        lines += ["  " + line for line in self.composite.describe().splitlines()
                  if not line.startswith("  connection ")]
        lines.append("  connections: the parts' M_L_ij, M_E_ij, Psi_t_ij := the model's M_L(c), "
                     "M_E(c), Psi_tilde(c) (to_dict()['connections']); along the closed loop "
                     "Mdot_L_ij/2 + S_L_ij is its C_L and v = L v_L + K E' "
                     "(to_dict()['instance'])")
        lines.append(f"  instance: u_ext = {list(dict(self.instance)['u_ext'])}")
        lines += [f"  checked: {c}" for c in self.checks]
        lines += [f"  stated, not proved here: {s}" for s in self.stated]
        lines += [f"  NOT covered: {s}" for s in self.scope]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (expressions as text)."""
        return {"kind": "locked_loop", "order": self.order, **self.composite.to_dict(),
                "instance": {n: str(e) for n, e in self.instance}, "split": str(self.split),
                "checks": list(self.checks), "stated": list(self.stated),
                "scope": list(self.scope)}


def _grouped_cancel(expr, syms) -> sympy.Expr:
    """expr expanded, each coefficient of a monomial in ``syms`` cancelled on its own."""
    syms = set(syms)
    groups: dict = {}
    for t in sympy.Add.make_args(sympy.expand(expr)):
        key = sympy.Mul(*[f for f in sympy.Mul.make_args(t) if f.free_symbols & syms])
        groups[key] = groups.get(key, 0) + t / key
    return sympy.Add(*[sympy.cancel(c) * key for key, c in groups.items()])


def _not_shown(what: str, result: PassivityResult) -> PassivityResult:
    return PassivityResult(result.holds, result.certificate, result.counterexample,
                           f"{what}: {result.reason}", result.residual)


def locked_loop_certificate(decomposition, coordination, *, order: int, supply,
                            exogenous: Sequence, conservative=None, closed_loop: str,
                            compliance=None, flow_gain=None, leakage=None,
                            pressure_gain=None, valve_rate=None, spool_layer: bool = False,
                            names=None):
    """The closed loop's certificate after a locked-system design (see the module docstring).

    Parameters
    ----------
    decomposition : PairDecomposition
    coordination : ShapeCoordinationLaw
    order : {4, 2}, keyword-only
    supply : sympy.Expr, keyword-only
        The declared supply in the plant's variables (states, inputs).
    exogenous : sequence of sympy.Symbol, keyword-only
        The plant inputs of the operator and the environment.
    conservative : sympy.Matrix, keyword-only
        −∂V/∂c of master then slave (2k rows); default 0.
    closed_loop : str, keyword-only
        What the locked step checked: the closed loop is the desired locked system.
    compliance, flow_gain, leakage, pressure_gain, valve_rate, spool_layer
        The desired system's constants (:func:`desired_locked_certificate`).
    names : mapping, keyword-only
        Symbols for ``"v_L"``, ``"z"``, ``"z_2"``, ``"u_ext"``, ``"s"``, ``"E"``,
        ``"E_dot"`` (k-vectors); default fresh ones.

    Returns
    -------
    LockedLoopCertificate or PassivityResult
        The certificate; or, when a part is not proved or the supply does not
        split, a PassivityResult (``holds`` None or False) saying which and why.

    Raises
    ------
    SynthesisError
        When the model's matrices lack the structure the parts assume (M_L not
        symmetric, Ṁ_L ≠ C_L + C_Lᵀ, K_E or B_E not symmetric): an internal error.
    """
    d, sc = decomposition, coordination
    k = d.k
    names = dict(names or {})
    E = sympy.Matrix(names.get("E", [sympy.Symbol(str(n), real=True) for n in d.outputs]))
    Ed = sympy.Matrix(names.get("E_dot", _vec("E_dot", k)))
    vL = sympy.Matrix(names.get("v_L", _vec("v_L", k)))
    u_sym = sympy.Matrix(names.get("u_ext", _vec("u_ext", k)))
    names.update({"v_L": vL, "u_ext": u_sym})
    locked = desired_locked_certificate(k, order=order, compliance=compliance,
                                        flow_gain=flow_gain, leakage=leakage,
                                        pressure_gain=pressure_gain, valve_rate=valve_rate,
                                        spool_layer=spool_layer, names=names)
    if not locked.holds:
        return _not_shown("the desired locked system", locked)
    K_E, B_E = sympy.Matrix(sc.K_E), sympy.Matrix(sc.B_E)
    if K_E != K_E.T or B_E != B_E.T:
        raise SynthesisError("internal error: K_E or B_E is not symmetric; the shape storage "
                             "needs symmetric gains")
    shape = shape_system_certificate(K_E, B_E, E=E, E_dot=Ed)
    if not shape.holds:
        return _not_shown("the shape system", shape)
    # -- the model's matrices have the parts' structure --------------------------------------
    rho, A, eye = d.power_scaling, sympy.Matrix(d.scaling), sympy.eye(k)
    c = list(d.master_configuration) + list(d.slave_configuration)
    v = sympy.Matrix(list(d.master_velocities) + list(d.slave_velocities))
    M_L = sympy.Matrix(d.M_L)
    C = sympy.diag(rho * _christoffel(sympy.Matrix(d.M_master), d.master_configuration,
                                      d.master_velocities),
                   _christoffel(sympy.Matrix(d.M_slave), d.slave_configuration,
                                d.slave_velocities))
    Lb = sympy.Matrix.vstack(A.inv(), eye)
    Kb = sympy.Matrix.vstack(sympy.Matrix(d.Psi), sympy.Matrix(d.alpha_Psi) - eye)
    C_L = Lb.T * C * Lb
    M_L_dot = sum((sympy.diff(M_L, cj) * vj for cj, vj in zip(c, v)), sympy.zeros(k, k))
    if any(sympy.expand(e) != 0 for e in list(M_L - M_L.T) + list(M_L_dot - C_L - C_L.T)):
        raise SynthesisError("internal error: the locked inertia M_L is not symmetric or "
                             "dM_L/dt != C_L + C_L^T; please report the model")
    checks = [f"desired locked system (verify_passivity on its structure: M_L symmetric with "
              f"free entries and rates, C_L = dM_L/dt/2 + S_L, S_L skew, Psi_tilde free): "
              f"dH_L/dt = {locked.certificate.supply.expr} - "
              f"({locked.certificate.dissipation()})",
              f"shape system (the same structure for M_E, C_E): dW_E/dt = "
              f"-({shape.certificate.dissipation()})",
              "the model's M_L = A^-T rho M_m A^-1 + M_s is symmetric and dM_L/dt = C_L + C_L^T "
              "with C_L = L^T diag(rho C_m, C_s) L (the Christoffel matrices the locked law "
              "uses), along c' = v for every body velocity v (exact expansion)",
              f"the model's M_E (symmetric, = K^T M K): {d.verified} (the decomposition step); "
              f"its C_E: {sc.closed_loop_verified} (the coordination step)",
              f"the closed loop is the desired locked system: {closed_loop} (the locked step)"]
    # -- the supply split ---------------------------------------------------------------------
    P = sympy.diag(rho * eye, eye)
    f = sympy.Matrix(sc.forces)
    exo = list(exogenous)
    f_x = f.applyfunc(lambda e: sum((sympy.diff(e, w) * w for w in exo), sympy.Integer(0)))
    f_c = sympy.Matrix(conservative) if conservative is not None else sympy.zeros(2 * k, 1)
    f_ext = f_x + f_c
    u_ext = Lb.T * P * f_ext
    e_E = Kb.T * P * f_ext
    to_v = dict(zip(d.master_momenta, sympy.Matrix(d.M_master) * sympy.Matrix(
        d.master_velocities)))
    to_v.update(zip(d.slave_momenta, sympy.Matrix(d.M_slave) * sympy.Matrix(
        d.slave_velocities)))
    s_v = _grouped_cancel(as_expr(supply).xreplace(to_v), list(v) + exo)
    lhs = s_v + (v.T * P * f_c)[0]
    split = lhs.xreplace(dict(zip(v, Lb * vL + Kb * Ed))) - (vL.T * u_ext)[0] \
        - (Ed.T * e_E)[0]
    instance = (("C_L", sympy.ImmutableMatrix(C_L)),
                ("v", sympy.ImmutableMatrix(Lb * vL + Kb * Ed)),
                ("u_ext", sympy.ImmutableMatrix(u_ext)),
                ("rho Psi^T T_E", sympy.ImmutableMatrix(e_E)))
    if sympy.expand(split) != 0:
        return PassivityResult(None, reason=(
            f"the declared supply does not split into the locked port v_L^T u_ext and the "
            f"shape channel: s + v^T P f_c - v_L^T u_ext - E'^T K^T P f_ext = "
            f"{sympy.expand(split)} (the supply must be the power-scaled power of the "
            f"operator's and the environment's forces, v^T P f_x)"), residual=split)
    checks.append("supply split (exact, v = L v_L + K E' with Psi as the model has it): "
                  "s + v^T P f_c = v_L^T u_ext + E'^T rho Psi^T T_E, u_ext = L^T P f_ext, "
                  "rho Psi^T T_E = K^T P f_ext, T_E = f_m,x + rho^-1 Psi^-T (A Psi - I)^T f_s,x")
    connections = {}                  # the parts' free structure := the model's matrices
    for tag, m in (("L", M_L), ("E", sympy.Matrix(d.M_E))):
        connections.update({sympy.Symbol(f"M_{tag}_{i + 1}{j + 1}", real=True): m[i, j]
                            for i in range(k) for j in range(i, k)})
    connections.update({sympy.Symbol(f"Psi_t_{i + 1}{j + 1}", real=True): d.Psi_tilde[i, j]
                        for i in range(k) for j in range(k)})
    composite = compose([Part("desired locked system", locked.certificate),
                         Part("shape system", shape.certificate)], connections)
    checks.append("composition (compose): W = H_L + W_E, the parts' supplies add up to the "
                  "locked port's v_L^T u_ext; both parts are instantiated along the same "
                  "configuration, c' = v = L v_L + K E'")
    stated = [f"W >= 0: M_L and M_E are positive definite (congruent to the bodies' inertias "
              f"rho M_m, M_s) and C_F, K_Q Gamma^-1, K_E are >= 0 "
              f"({_signs(compliance, flow_gain, pressure_gain, K_E, order)})",
              "the locked step's check is exact with probability 1 - eps (Schwartz-Zippel) "
              "and holds where the plant is smooth (off x_v = 0 and off a zero pressure drop "
              "across an open metering edge)"]
    if f_c != sympy.zeros(2 * k, 1):
        stated.append("u_ext includes the conservative forces -dV/dc (gravity), lumped into "
                      "the environment's effort as the paper lumps gravity into F_e; the split's "
                      "left side is s plus their power")
    scope = ["the shape channel's power E'^T rho Psi^T T_E: the human and the environment "
             "also act on the shape system, whose law cancels them (not an intrinsically "
             "passive controller); the closed loop is passive w.r.t. the declared supply s "
             "only where E = 0 identically (then E' = 0 and s + v^T P f_c = v_L^T u_ext)"]
    if order == 2:
        scope.append("the transient v_L^T Psi_tilde z: z obeys the design's Hurwitz "
                     "polynomial and decays; passive w.r.t. v_L^T u_ext once z = 0")
    if spool_layer:
        scope.append("the spool layer's transient z_2^T K_Q Gamma^-1 s: (d/dt + lambda)^(r-2) "
                     "s = 0; passive w.r.t. v_L^T u_ext once s = 0")
    return LockedLoopCertificate(composite, order, instance, split, tuple(checks),
                                 tuple(stated), tuple(scope))


def _signs(compliance, flow_gain, pressure_gain, K_E, order) -> str:
    """Which of the constants' diagonal entries are shown >= 0 from the assumptions."""
    k = sympy.Matrix(K_E).rows
    entries = list(sympy.Matrix(K_E).diagonal())
    if order == 4:
        entries += list(_diag(compliance, k, "compliance").diagonal()) + list(
            (_diag(flow_gain, k, "flow_gain") * _diag(pressure_gain, k, "pressure_gain").inv()
             ).diagonal())
    shown = [e for e in entries if prove_nonnegative(e) is not None]
    return (f"{len(shown)} of {len(entries)} diagonal entries shown >= 0 from the "
            "assumptions")


def certify_locked_design(b, x, laws, closed_loop: str, *, name: str):
    """:func:`locked_loop_certificate` for the pipeline's locked step ``name``.

    ``x`` and ``laws`` are the step's quantities (:mod:`synthesis.locked_plant`);
    the certificate's v_L, z, z_2, Ė, u_ext are the law's definitions of them.

    Returns
    -------
    LockedLoopCertificate or PassivityResult
    """
    d, sc, k = x["d"], x["sc"], x["k"]
    extra = laws["extra"]
    eqs = b.eqs
    supply = b.objective.supply
    if supply is None:
        supply = next(h for y, h in zip(eqs.outputs, eqs.output_map)
                      if y.name == b.objective.supply_name)
    cons = []
    for body, config in ((d.master, d.master_configuration), (d.slave, d.slave_configuration)):
        pot = getattr(b.graph.element(body), "potential", None)
        cons += [-sympy.diff(pot.value, q) if pot is not None else sympy.Integer(0)
                 for q in config]
    names = {"v_L": x["v_L"], "z": x["z"], "u_ext": x["u_ext"], "E_dot": x["Ed"],
             "s": _vec(f"{name}_s", k)}
    if x["order"] == 4:
        names["z_2"] = extra["z_2"]
        consts = dict(compliance=extra["C_F"], flow_gain=extra["K_Q"], leakage=extra["K_T"],
                      pressure_gain=extra["Gamma"], valve_rate=extra["Omega"],
                      spool_layer=x["r"] > 2)
    else:
        consts = {}
    out = locked_loop_certificate(d, sc, order=x["order"], supply=supply,
                                  exogenous=x["plant"].exogenous,
                                  conservative=sympy.Matrix(cons), closed_loop=closed_loop,
                                  names=names, **consts)
    if isinstance(out, LockedLoopCertificate):
        mine = dict(out.instance)["u_ext"]
        law = x["jet"].expand(sympy.Matrix(x["u_ext"]))
        if not all(is_zero(e) for e in x["plant"].m(sympy.Matrix(mine)) - law):
            raise SynthesisError("internal error: the certificate's u_ext is not the locked "
                                 "law's; please report the model")
    return out
