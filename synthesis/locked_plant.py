"""Locked-system design on the plant itself: spool commands for the 4th- or 2nd-order locked system.

After :func:`synthesis.locked_steps.pair_decomposition` and
:func:`synthesis.locked_steps.shape_coordination` (the master's inputs make
the shape system ``M_E Ë + C_E Ė = −B_E Ė − K_E E``), the **actual locked
system** of a teleoperator whose slave is driven by k actuator forces F_L
(read from declared outputs) is, exactly and for configuration-dependent
inertias (Lee & Li's decomposition, ``v = L v_L + K Ė``, L = [A⁻¹; I],
K = [Ψ; AΨ − I]):

    M_L v̇_L + C_L v_L = u_ext + Ψ̃ z,                                  (Eq 20)
    z = F_L + f_ext,s + S − (AΨ)ᵀ(C_LE Ė + u_ext),                       (Eq 22)

with C_L = LᵀCL, C_LE = Lᵀ(MK̇ + CK) (C the Christoffel matrix of each
body, M = blockdiag(ρM_m, M_s)), Ψ̃ = (AΨ)⁻ᵀ, S = C_EL v_L − B_E Ė − K_E E
the shape target, u_ext = LᵀP f_ext the locked external effort and f_ext the
bodies' exogenous forces (operator, environment) plus their conservative
forces −∂V/∂c (gravity lumped into the environment force, as the paper
does); the identity LᵀPf = Ψ̃(S + f_s) under the shape law is checked, not
assumed. z is the locked force error: Ψ̃z is what separates the actual
locked row from the passive ``M_L v̇_L + C_L v_L = u_ext``.

:func:`locked_plant_design` makes z follow a **desired locked system** through
the spool commands u, with the relative degree r of z to u found on the
plant (3 for a spool mass: z → x_v → ẋ_v → u):

* ``order = 4`` (Eq 21–29 generalised): z_2 := K_Q⁻¹(C_F ż + Ψ̃ᵀv_L + K_T z)
  (Eq 23, the (I − αΨ)Ė term is inside ż) and s := ż_2 + Γz + Ωz_2 with
  (d/dt + λ)^(r−2) s = 0 (the spool layer; r − 2 = 0 is the paper's
  first-order valve), so that

      M_L v̇_L + C_L v_L = u_ext + Ψ̃z,  C_F ż = −Ψ̃ᵀv_L − K_T z + K_Q z_2,
      K_QΓ⁻¹ ż_2 = −K_Q z − Ω̄ z_2 + K_QΓ⁻¹ s,   Ω̄ = K_QΓ⁻¹Ω,

  passive for s = 0 with H_L = ½v_LᵀM_Lv_L + ½zᵀC_Fz + ½z_2ᵀK_QΓ⁻¹z_2 and
  Ḣ_L = v_Lᵀu_ext − zᵀK_Tz − z_2ᵀΩ̄z_2 + z_2ᵀK_QΓ⁻¹s (C_F the option
  ``compliance``, else the plant's C_F⁻¹ = −∂Ḟ_L/∂v_s, checked constant; K_Q,
  K_T, Γ, Ω, λ design constants, diagonal);
* ``order = 2`` (Eq 33): z^(r) + k_(r−1) z^(r−1) + … + k_0 z = 0 with the
  polynomial ∏(s + λ_i), so the locked system tends to M_L v̇_L + C_L v_L = u_ext.

Time derivatives are taken by the chain rule over ordered definitions
(forward mode): every intermediate quantity is a definition of the law, its
derivative another definition, so nothing is expanded. The rates of the
measured signals come from the plant's state equations closed by the earlier
steps' commands; the derivatives of the exogenous signals the law needs are
listed (``<signal>_d<k>``) and implemented as chained backward-difference
:class:`~synthesis.control_law.DerivativeEstimate` (``<signal>_d<k>_raw``), each
used from the k-th sample on (a controller clock state gates it; before, the
difference of the first call's zero would be used).

Exactness (checked; a failure is an internal :class:`SynthesisError`): at
seeded rational points of the plant's state and signal space the closed loop
— the plant's own state equations with both steps' commands — is expanded as
a truncated Taylor series in t (exact rational arithmetic; each cos/sin/sqrt
value an independent rational, consistent with the differentiation rules, so
a pass proves the identity with probability 1 − ε and a failure is exact),
and the desired system's rows are evaluated on the series: each row's
residual must be 0. The law is exact where the plant is smooth: off x_v = 0
and off zero pressure drop across an open metering edge (there the flow
gain's derivative is singular).

Structural preconditions (:class:`SynthesisError` names each): an earlier
pair_decomposition and shape_coordination; the shape inputs act on the master
only; one load-force output and one command per axis; every measured signal's
rate along the plant is in measured signals (declare the spool velocity); the
slave's generalized force is F_L + exogenous + conservative forces, the
master's is its inputs + exogenous + conservative forces; z − F_L is free of
the actuator states; the relative degree of z is the same on every axis and
the decoupling matrix is invertible.

Examples
--------
>>> from synthesis.procedures import PROCEDURES
>>> PROCEDURES["locked_plant"]["order"]
('number', True)

References
----------
K. Krishnaswamy and P. Y. Li, "Bond graph based approach to passive
teleoperation of a hydraulic backhoe" (Eq 20–29, 33; reconstruction in
``SEED_MATH.md``, "Paper 001"). D. J. Lee and P. Y. Li, "Passive decomposition
of mechanical systems with coordination requirement", IEEE TAC 58(1), 2013.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy

from bondgraph.elements import PortRole

from ._convert import as_expr
from .control_law import DerivativeEstimate, InternalState
from .errors import SynthesisError
from .locked_steps import (PairDecomposition, ShapeCoordinationLaw, _adj, _christoffel, _det,
                           _velocity_map)
from .measurement import in_measured
from .locked_plant_check import check_closed_loop
from .locked_certificate import certify_locked_design

__all__ = ["LockedPlantDesign", "locked_plant_step"]

IM = sympy.ImmutableMatrix


# -- forward-mode time derivatives over ordered definitions -------------------------------
class _Jet:
    """Definitions ``symbol := expr`` with time derivatives by the chain rule over them."""

    def __init__(self, prefix: str, rates: dict, constants: set):
        self.prefix = prefix
        self.rates = rates                  # base symbol -> its rate (expression)
        self.constants = constants
        self.defs: list = []                # (symbol, expr, description)
        self.expr_of: dict = {}
        self.dt_of: dict = {}
        self.exo: dict = {}                 # derivative symbol -> (signal, order)
        self.partial_memo: dict = {}

    def define(self, name: str, expr, description: str = ""):
        expr = as_expr(expr)
        if expr.is_Atom:
            return expr
        sym = sympy.Symbol(f"{self.prefix}_{name}", real=True)
        if sym in self.expr_of:
            raise SynthesisError(f"internal error: definition {sym} made twice")
        self.defs.append((sym, expr, description))
        self.expr_of[sym] = expr
        return sym

    def exogenous(self, signal, order: int):
        sym = sympy.Symbol(f"{signal}_d{order}", real=True)
        self.exo[sym] = (signal, order)
        return sym

    def rate(self, s):
        if s in self.constants:
            return sympy.Integer(0)
        if s in self.expr_of:
            if s not in self.dt_of:
                self.dt_of[s] = self.define(f"{s.name[len(self.prefix) + 1:]}_dt",
                                            self.dt(self.expr_of[s]), f"d/dt {s}")
            return self.dt_of[s]
        if s in self.exo:
            signal, order = self.exo[s]
            return self.exogenous(signal, order + 1)
        if s in self.rates:
            return self.rates[s]
        raise SynthesisError(f"internal error: no rate for {s}")

    def dt(self, expr):
        """d/dt expr in one pass over the tree (sign' := 0, conditions held: exact off the
        switching surfaces)."""
        memo: dict = {}

        def d(node):
            if node in memo:
                return memo[node]
            if node.is_Symbol:
                out = self.rate(node)
            elif node.is_Number or not (node.free_symbols - self.constants):
                out = sympy.Integer(0)
            elif node.is_Add:
                out = sympy.Add(*[d(a) for a in node.args])
            elif node.is_Mul:
                args = node.args
                terms = []
                for i, a in enumerate(args):
                    da = d(a)
                    if da != 0:
                        terms.append(sympy.Mul(*args[:i], da, *args[i + 1:]))
                out = sympy.Add(*terms)
            elif node.is_Pow and not (node.exp.free_symbols - self.constants):
                db = d(node.base)
                out = node.exp * node.base ** (node.exp - 1) * db if db != 0 else db
            elif node.func is sympy.cos:
                out = -sympy.sin(node.args[0]) * d(node.args[0])
            elif node.func is sympy.sin:
                out = sympy.cos(node.args[0]) * d(node.args[0])
            elif node.func is sympy.Abs:
                out = sympy.sign(node.args[0]) * d(node.args[0])
            elif node.func is sympy.sign:
                out = sympy.Integer(0)
            elif isinstance(node, sympy.Piecewise):
                out = sympy.Piecewise(*[(d(e), c) for e, c in node.args])
            else:
                out = sympy.Add(*[_smooth_diff(node, s) * self.rate(s)
                                  for s in sorted(node.free_symbols - self.constants, key=str)])
            memo[node] = out
            return out

        return d(as_expr(expr))

    def partial(self, expr, base):
        """∂expr/∂base through the definitions (total in the base symbol)."""
        out = _smooth_diff(expr, base)
        for s in sorted(expr.free_symbols & set(self.expr_of), key=str):
            key = (s, base)
            if key not in self.partial_memo:
                self.partial_memo[key] = self.partial(self.expr_of[s], base)
            inner = self.partial_memo[key]
            if inner != 0:
                out += _smooth_diff(expr, s) * inner
        return out

    def expand(self, expr):
        """expr with every definition substituted (for checks)."""
        for s, e, _ in reversed(self.defs):
            if s in expr.free_symbols:
                expr = expr.xreplace({s: e})
        return expr


def _smooth_diff(expr, s):
    d = sympy.diff(expr, s)
    deltas = d.atoms(sympy.DiracDelta)
    return d.xreplace({a: 0 for a in deltas}) if deltas else d


# -- result --------------------------------------------------------------------------------
@dataclass(frozen=True)
class LockedPlantDesign:
    """The locked-system spool law on the plant (see the module docstring).

    Attributes
    ----------
    order : int
        4 (passive desired system, Eq 21–29) or 2 (Eq 33).
    relative_degree : int
        r of z to the spool commands (found on the plant).
    commands : tuple of str
        The spool-force inputs the law sets, one per axis.
    load_forces : tuple of str
        The load-force outputs F_L.
    z, z_F : sympy.ImmutableMatrix
        The locked force error (definition symbols) and z − F_L in measured signals.
    z_derivatives : tuple of sympy.ImmutableMatrix
        ż, …, z^(r−1) (definition symbols).
    z_2 : sympy.ImmutableMatrix or None
        Order 4: z_2 (Eq 23). None for order 2.
    locked_force : sympy.ImmutableMatrix
        Ψ̃z: M_L v̇_L + C_L v_L = u_ext + Ψ̃z.
    C_F : sympy.ImmutableMatrix
        The load compliance from the plant (C_F⁻¹ = −∂Ḟ_L/∂v_s).
    gains : dict
        The design constants by name.
    law : sympy.ImmutableMatrix
        The spool forces in measured signals, definitions and estimates.
    signal_derivatives : tuple of sympy.Symbol
        The exogenous derivative symbols the law needs.
    desired : tuple of str
        The desired system's rows as text.
    verified : str
        What was checked exactly.
    """

    order: int
    relative_degree: int
    commands: tuple
    load_forces: tuple
    z: sympy.ImmutableMatrix
    z_F: sympy.ImmutableMatrix
    z_derivatives: tuple
    z_2: sympy.ImmutableMatrix | None
    locked_force: sympy.ImmutableMatrix
    C_F: sympy.ImmutableMatrix
    gains: dict
    law: sympy.ImmutableMatrix
    signal_derivatives: tuple
    desired: tuple
    verified: str

    def describe(self) -> str:
        """The design as text."""
        name = "4th-order (Eq 21-29)" if self.order == 4 else "2nd-order (Eq 33)"
        lines = [f"locked-system design on the plant, {name}, relative degree "
                 f"{self.relative_degree} of z to {list(self.commands)}",
                 f"  z - F_L = {list(self.z_F)}", "  desired locked system:"]
        lines += [f"    {row}" for row in self.desired]
        lines += [f"  {u} = {e}" for u, e in zip(self.commands, self.law)]
        lines += [f"  needs signal derivatives {[str(s) for s in self.signal_derivatives]} "
                  f"(backward differences)", f"  verified: {self.verified}"]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-serialisable data (expressions as text)."""
        return {"order": self.order, "relative_degree": self.relative_degree,
                "commands": list(self.commands), "load_forces": list(self.load_forces),
                "z": [str(e) for e in self.z], "z_F": [str(e) for e in self.z_F],
                "z_derivatives": [[str(e) for e in m] for m in self.z_derivatives],
                "z_2": None if self.z_2 is None else [str(e) for e in self.z_2],
                "locked_force": [str(e) for e in self.locked_force],
                "C_F": [[str(e) for e in row] for row in self.C_F.tolist()],
                "gains": {k: str(v) for k, v in self.gains.items()},
                "law": [str(e) for e in self.law],
                "signal_derivatives": [str(s) for s in self.signal_derivatives],
                "desired": list(self.desired), "verified": self.verified}


# -- the plant in measured signals --------------------------------------------------------------
def _fail(b, spec, text):
    raise SynthesisError(f"{b.src}: [control.{spec.name}] {text}")


def _latest(b, kind):
    found = [r for r in b.laws.values() if isinstance(r, kind)]
    return found[-1] if found else None


def _potential_force(graph, body: str, config) -> sympy.Matrix:
    """−∂V/∂c of a field's potential (zero for an element without one)."""
    el = graph.element(body)
    pot = getattr(el, "potential", None)
    if pot is None:
        return sympy.zeros(len(config), 1)
    return sympy.Matrix([-sympy.diff(pot.value, c) for c in config])


class _Plant:
    """The measured signals, their rates along the plant and the bodies in measured signals."""

    def __init__(self, b, spec, d: PairDecomposition, commands):
        self.b, self.spec, self.d = b, spec, d
        eqs = b.eqs
        self.params = set(eqs.parameters)
        self.out = {y: h for y, h in zip(eqs.outputs, eqs.output_map)}
        self.meas = dict(b.measured)                          # name -> symbol
        self.meas_syms = set(self.meas.values())
        self.vel = _velocity_map(b, d)                        # bond-flow velocity -> measured
        missing = [str(v) for v in d.master_velocities + d.slave_velocities if v not in self.vel]
        if missing:
            _fail(b, spec, f"the body velocities {', '.join(missing)} are not measured; "
                  f"declare outputs equal to them and list them in [control].measured")
        self.to_meas = {**b.mapping, **self.vel}
        roles = {p.element: p.role for p in b.graph.ports}
        self.exogenous = [u for u in eqs.inputs
                          if roles.get(u.name) in (PortRole.OPERATOR, PortRole.ENVIRONMENT)]
        self.earlier = {n: c.expr for n, c in b.commands.items()}
        self.commands = commands
        self.c_m = self.m(sympy.Matrix(d.master_configuration))
        self.c_s = self.m(sympy.Matrix(d.slave_configuration))
        self.v_m = sympy.Matrix([self.vel[v] for v in d.master_velocities])
        self.v_s = sympy.Matrix([self.vel[v] for v in d.slave_velocities])
        self.M_m = self.m(sympy.Matrix(d.M_master))
        self.M_s = self.m(sympy.Matrix(d.M_slave))
        self.momenta = {**dict(zip(d.master_momenta, sympy.Matrix(d.M_master)
                                   * sympy.Matrix(d.master_velocities))),
                        **dict(zip(d.slave_momenta, sympy.Matrix(d.M_slave)
                                   * sympy.Matrix(d.slave_velocities)))}

    def m(self, expr):
        """A plant expression (states, inputs, bond velocities) in measured signals."""
        return expr.xreplace(self.to_meas)

    def check(self, expr, allowed, what):
        return in_measured(expr, {}, self.meas_syms | self.params | set(allowed),
                           what=f"[control.{self.spec.name}] {what}", source=self.b.src)

    def signal_rates(self, jet: _Jet, body_rates: dict) -> dict:
        """Rate of each measured signal along the plant (body velocities: ``body_rates``)."""
        eqs = self.b.eqs
        rate = dict(zip(eqs.states, eqs.rhs))
        body = set(self.d.master_momenta + self.d.slave_momenta)
        exo_meas = {}
        for u in self.exogenous:
            if u in self.to_meas and self.to_meas[u].is_Symbol:
                exo_meas[u] = self.to_meas[u]
        out = {}
        for name, y in self.meas.items():
            if y in body_rates:
                out[y] = body_rates[y]
                continue
            h = self.out[y]
            if h.free_symbols & body:
                continue                  # a velocity that is not a body velocity: unused
            total = sympy.Integer(0)
            for x in sorted(h.free_symbols & set(eqs.states), key=str):
                f = rate[x]
                lin = f.free_symbols & body
                if lin:                   # velocities M⁻¹p: rewrite p = M v before measuring
                    jac = sympy.Matrix([[sympy.diff(f, p) for p in sorted(lin, key=str)]])
                    rest = sympy.expand(f - (jac * sympy.Matrix(sorted(lin, key=str)))[0])
                    if rest.free_symbols & body:
                        _fail(self.b, self.spec, f"the rate of state {x} is not linear in the "
                              f"body momenta; expected velocities M^-1 p")
                    moms = sympy.Matrix([self.momenta[p] for p in sorted(lin, key=str)])
                    f = rest + sympy.cancel((jac * moms)[0])
                total += sympy.diff(h, x) * f
            for w in sorted(h.free_symbols & set(eqs.inputs), key=str):
                if w not in exo_meas:
                    _fail(self.b, self.spec, f"output '{name}' reads the input {w}, which is "
                          f"not a measured exogenous signal")
                total += sympy.diff(h, w) * jet.exogenous(exo_meas[w], 1)
            total = self.m(total.xreplace(self.earlier))
            out[y] = total
        return out


# -- the design ------------------------------------------------------------------------------
def _diag(values, k, what, b, spec):
    values = tuple(values)
    if len(values) == 1:
        values = values * k
    if len(values) != k:
        _fail(b, spec, f"{what} has {len(values)} entries; give one, or one per axis (k = {k})")
    return sympy.diag(*values)


def _design(b, spec):
    o = spec.options
    order = o["order"]
    if order not in (2.0, 4.0):
        _fail(b, spec, f"order = {order:g}; expected 4 (the passive locked system, Eq 21-29) "
              f"or 2 (Eq 33)")
    order = int(order)
    d = _latest(b, PairDecomposition)
    sc = _latest(b, ShapeCoordinationLaw)
    if d is None or sc is None:
        _fail(b, spec, "needs earlier pair_decomposition and shape_coordination steps (the "
              "locked system is what they leave)")
    k = d.k
    eqs = b.eqs
    inputs = {u.name: u for u in eqs.inputs}
    cmds = tuple(o["commands"])
    bad = [n for n in cmds if n not in inputs or n in b.commands]
    if len(cmds) != k or bad:
        _fail(b, spec, f"commands = {list(cmds)}: expected {k} plant inputs no earlier step "
              f"sets ({', '.join(bad) or 'wrong count'})")
    u = sympy.Matrix([inputs[n] for n in cmds])
    plant = _Plant(b, spec, d, cmds)
    outs = {y.name: h for y, h in zip(eqs.outputs, eqs.output_map)}
    loads = tuple(o["load_forces"])
    if len(loads) != k or any(n not in outs for n in loads):
        _fail(b, spec, f"load_forces = {list(loads)}: expected {k} declared outputs (the "
              f"actuator forces on the slave's axes)")
    rho, a = d.power_scaling, sympy.Matrix(d.scaling)
    a_inv = a.inv()
    eye = sympy.eye(k)
    jet = _Jet(spec.name, {}, set(eqs.parameters) | set(sympy.Add(*(
        list(o.get("rates", ())) + [e for key in ("flow_gain", "leakage", "pressure_gain",
                                                  "valve_rate", "spool_rate", "compliance")
                                     for e in o.get(key, ())])).free_symbols)
        | sympy.Add(*sc.K_E, *sc.B_E).free_symbols)
    # -- the bodies in measured signals ------------------------------------------------------
    c_m, c_s, v_m, v_s = plant.c_m, plant.c_s, plant.v_m, plant.v_s
    M_m, M_s = plant.M_m, plant.M_s
    f = sympy.Matrix(sc.forces)
    f_m, f_s = plant.m(f[:k, :]), plant.m(f[k:, :])
    F_L = sympy.Matrix([plant.m(outs[n]) for n in loads])
    exo = [plant.to_meas.get(w, w) for w in plant.exogenous]
    cons_m = plant.m(_potential_force(b.graph, d.master, d.master_configuration))
    cons_s = plant.m(_potential_force(b.graph, d.slave, d.slave_configuration))
    ext_m = sympy.Matrix([sum((sympy.diff(e, w) * w for w in exo), sympy.Integer(0))
                          for e in f_m]) + cons_m
    ext_s = sympy.Matrix([sum((sympy.diff(e, w) * w for w in exo), sympy.Integer(0))
                          for e in f_s]) + cons_s
    rest_s = (f_s - F_L - ext_s).applyfunc(sympy.expand)
    if any(e != 0 for e in rest_s):
        _fail(b, spec, f"the slave's generalized force is not F_L + exogenous + conservative "
              f"forces (left over: {list(rest_s)}); check load_forces = {list(loads)}")
    shape_inputs = set(sc.inputs)
    if any(e.free_symbols & shape_inputs for e in f_s):
        _fail(b, spec, "the shape coordination inputs act on the slave; they must act on the "
              "master only")
    # -- decomposition quantities as definitions (small pieces: derivatives chain) ---------
    df = jet.define

    def dmat(name, m, what, symmetric=False):
        out = sympy.zeros(m.rows, m.cols)
        for i in range(m.rows):
            for j in range(m.cols):
                out[i, j] = out[j, i] if symmetric and j < i else df(
                    f"{name}_{i + 1}{j + 1}", m[i, j], f"{what}[{i + 1},{j + 1}]")
        return out

    m_mq = a_inv.T * rho * M_m * a_inv
    m_l = (m_mq + M_s).applyfunc(sympy.expand)
    # the inertias' entries are definitions, so that the time derivatives of det,
    # adjugate, inverse and Psi chain through them (Leibniz over products of entries)
    # instead of differentiating expanded polynomials in the configuration
    sym_l, sym_s, sym_m = (dmat(n, m, w, symmetric=m.is_symmetric(simplify=False)) for n, m, w in (
        ("M_L", m_l, "M_L"), ("M_s", M_s, "M_s"), ("M_m", M_m, "M_m")))
    det_l = df("det_M_L", _det(sym_l), "det M_L")
    det_s = df("det_M_s", _det(sym_s), "det M_s")
    det_m = df("det_M_m", _det(sym_m), "det M_m")
    inv_l = dmat("M_L_inv", _adj(sym_l) / det_l, "M_L^-1", sym_l.is_symmetric(simplify=False))
    inv_s = dmat("M_s_inv", _adj(sym_s) / det_s, "M_s^-1", sym_s.is_symmetric(simplify=False))
    inv_m = dmat("M_m_inv", _adj(sym_m) / det_m, "M_m^-1", sym_m.is_symmetric(simplify=False))
    Psi = dmat("Psi", a_inv * inv_l * sym_s, "Psi (Eq 14)")
    aPsi = a * Psi
    M = sympy.diag(rho * M_m, M_s)
    c_all = list(c_m) + list(c_s)
    v_all = sympy.Matrix.vstack(v_m, v_s)
    jet.rates.update(dict(zip(c_all, v_all)))
    E = a * c_m - c_s
    Ed = sympy.Matrix([df(f"E_dot_{i + 1}", e, f"shape velocity {i + 1}")
                       for i, e in enumerate(a * v_m - v_s)])
    v_L = sympy.Matrix([df(f"v_L_{i + 1}", e, f"locked velocity {i + 1}")
                        for i, e in enumerate(v_s - (aPsi - eye) * Ed)])
    C_m = dmat("C_m", _christoffel(M_m, list(c_m), list(v_m)), "Christoffel C of the master")
    C_s = dmat("C_s", _christoffel(M_s, list(c_s), list(v_s)), "Christoffel C of the slave")
    C = sympy.diag(rho * C_m, C_s)
    Kb = sympy.Matrix.vstack(Psi, aPsi - eye)
    Lb = sympy.Matrix.vstack(a_inv, eye)
    Kd = Kb.applyfunc(jet.dt)
    C_LE = dmat("C_LE", Lb.T * (M * Kd + C * Kb), "C_LE = L^T(M K' + C K)")
    C_EL = dmat("C_EL", Kb.T * C * Lb, "C_EL = K^T C L")
    K_E, B_E = sympy.Matrix(sc.K_E), sympy.Matrix(sc.B_E)
    S = C_EL * v_L - B_E * Ed - K_E * E
    u_ext = a_inv.T * rho * ext_m + ext_s
    u_ext = sympy.Matrix([df(f"u_ext_{i + 1}", e, f"locked external effort {i + 1}")
                          for i, e in enumerate(u_ext)])
    z_F = ext_s + S - aPsi.T * (C_LE * Ed + u_ext)
    zF = sympy.Matrix([df(f"z_F_{i + 1}", e, f"z - F_L, axis {i + 1} (Eq 22)")
                       for i, e in enumerate(z_F)])
    z = sympy.Matrix([df(f"z_{i + 1}", F_L[i] + zF[i], f"locked force error z, axis {i + 1}")
                      for i in range(k)])
    # -- accelerations: slave from its row, master from the shape law (M_E E'' = ...) -----------
    a_s = sympy.Matrix([df(f"acc_s_{i + 1}", e, f"slave acceleration {i + 1}")
                        for i, e in enumerate(inv_s * (f_s - C_s * v_s))])
    M_E_inv = dmat("M_E_inv", a * inv_m * a.T * sym_l * inv_s / rho, "M_E^-1")
    C_E = dmat("C_E", Kb.T * (M * Kd + C * Kb), "C_E = K^T(M K' + C K)")
    E_dd = -M_E_inv * ((C_E + B_E) * Ed + K_E * E)
    E_dd = sympy.Matrix([df(f"E_ddot_{i + 1}", e, f"shape acceleration {i + 1} (Eq 19)")
                         for i, e in enumerate(E_dd)])
    a_m = a_inv * (E_dd + a_s)
    body_rates = {**{v: a_m[i] for i, v in enumerate(v_m)},
                  **{v: a_s[i] for i, v in enumerate(v_s)}}
    rates = plant.signal_rates(jet, body_rates)
    spool = {}                                    # measured signal -> d rate / du
    for y, r in list(rates.items()):
        if r.free_symbols & set(u):
            spool[y] = sympy.Matrix([[sympy.diff(r, ui) for ui in u]])
            rates[y] = r.xreplace({ui: 0 for ui in u})
    jet.rates.update(rates)
    # -- the chain z -> z' -> ... until the commands appear ------------------------------------
    chain = [z]
    r = None
    for level in range(1, 6):
        nxt = sympy.Matrix([jet.define(f"z_{i + 1}_d{level}", jet.dt(chain[-1][i]),
                                       f"d^{level}/dt^{level} z_{i + 1}") for i in range(k)])
        gain = sympy.zeros(k, k)
        for y, row in spool.items():
            col = sympy.Matrix([jet.partial(chain[-1][i], y) for i in range(k)])
            gain += col * row
        if any(e != 0 for e in gain):
            r = level
            drift = nxt
            break
        chain.append(nxt)
    if r is None:
        _fail(b, spec, f"the commands {list(cmds)} do not reach z within 5 derivatives")
    C_F_inv = -sympy.Matrix(k, k, lambda i, j: sympy.diff(
        sympy.expand(jet.expand(sympy.Matrix([jet.dt(F_L[i])]))[0]), v_s[j]))
    if C_F_inv.free_symbols - set(eqs.parameters):
        _fail(b, spec, f"the load compliance C_F^-1 = -dF_L'/dv_s = {C_F_inv.tolist()} is not "
              "constant")
    return dict(order=order, k=k, jet=jet, plant=plant, u=u, cmds=cmds, loads=loads, z=z,
                zF=zF, chain=chain, r=r, drift=drift, gain=gain, C_F_inv=C_F_inv,
                Psi=Psi, aPsi=aPsi, v_L=v_L, u_ext=u_ext, M_L=m_l, C=C, Lb=Lb, F_L=F_L,
                E=E, Ed=Ed, d=d, sc=sc, spool=spool, inv_s=inv_s)


def _laws(x, o, b, spec):
    """The spool law of the chosen desired system (linear in u; solved through G)."""
    k, r, jet, u = x["k"], x["r"], x["jet"], x["u"]
    chain = x["chain"]
    G = sympy.Matrix(k, k, lambda i, j: jet.define(f"G_{i + 1}{j + 1}", x["gain"][i, j],
                                                   f"d z^({r})/du [{i + 1},{j + 1}]"))

    def Z(n, with_u=True):
        if n < r:
            return chain[n]
        return x["drift"] + (G * u if with_u else sympy.zeros(k, 1))

    gains: dict = {}
    if x["order"] == 2:
        lam = list(o.get("rates", ()))
        if len(lam) == 1:
            lam = lam * r
        if len(lam) != r:
            _fail(b, spec, f"rates has {len(lam)} entries; the relative degree of z is {r}: "
                  f"give 1 or {r} rates (the polynomial prod(s + rate))")
        s = sympy.Symbol("s")
        coeffs = sympy.Poly(sympy.Mul(*[s + v for v in lam]), s).all_coeffs()[::-1]
        gains.update({f"k_{j}": c for j, c in enumerate(coeffs[:-1])})
        eq = sum((coeffs[j] * Z(j) for j in range(r + 1)), sympy.zeros(k, 1))
        top = sympy.eye(k)
        desired = ("M_L v_L' + C_L v_L = u_ext + Psi_tilde z",
                   f"z^({r}) + " + " + ".join(f"({coeffs[j]}) z^({j})" for j in range(r))
                   + " = 0")
        extra = {}
    else:
        need = ("flow_gain", "pressure_gain", "valve_rate") + (("spool_rate",) if r > 2 else ())
        miss = [n for n in need if n not in o]
        if miss:
            _fail(b, spec, f"order = 4 needs {', '.join(miss)}")
        if r == 2 and "spool_rate" in o:
            _fail(b, spec, "spool_rate is given, but z has relative degree 2 to the commands "
                           "here, so there is no spool layer to place; remove spool_rate")
        K_Q = _diag(o["flow_gain"], k, "flow_gain", b, spec)
        K_T = _diag(o.get("leakage", (0,)), k, "leakage", b, spec)
        Gam = _diag(o["pressure_gain"], k, "pressure_gain", b, spec)
        Om = _diag(o["valve_rate"], k, "valve_rate", b, spec)
        lam = (o["spool_rate"][0] if r > 2 else 0)
        gains.update({"K_Q": K_Q, "K_T": K_T, "Gamma": Gam, "Omega": Om, "lambda": lam})
        C_F = (_diag(o["compliance"], k, "compliance", b, spec) if "compliance" in o
               else x["C_F_inv"].inv())
        kq_inv = K_Q.inv()
        Pt = x["M_L"] * x["inv_s"]                                  # Ψ̃ = (AΨ)⁻ᵀ = M_L M_s⁻¹
        w0 = sympy.Matrix([jet.define(f"w_{i + 1}", e, f"(Psi_tilde^T v_L)_{i + 1}")
                           for i, e in enumerate(Pt.T * x["v_L"])])
        W = [w0]
        for n in range(1, r):
            W.append(sympy.Matrix([jet.define(f"w_{i + 1}_d{n}", jet.dt(W[-1][i]),
                                              f"d^{n}/dt^{n} w_{i + 1}") for i in range(k)]))

        def z2(n, with_u=True):                     # z_2^(n) (constant matrices)
            return kq_inv * (C_F * Z(n + 1, with_u) + W[n] + K_T * Z(n))

        def s0(n, with_u=True):                     # s^(n), s = z_2' + Γz + Ωz_2
            return z2(n + 1, with_u) + Gam * Z(n) + Om * z2(n)

        m = r - 2
        eq = sum((sympy.binomial(m, j) * lam ** (m - j) * s0(j) for j in range(m + 1)),
                 sympy.zeros(k, 1))
        top = kq_inv * C_F
        z_2 = sympy.Matrix([jet.define(f"z2_{i + 1}", e, f"z_2, axis {i + 1} (Eq 23)")
                            for i, e in enumerate(z2(0))])
        desired = ("M_L v_L' + C_L v_L = u_ext + Psi_tilde z",
                   "C_F z' = -Psi_tilde^T v_L - K_T z + K_Q z_2",
                   "K_Q Gamma^-1 z_2' = -K_Q z - K_Q Gamma^-1 Omega z_2 + K_Q Gamma^-1 s",
                   f"(d/dt + {lam})^{m} s = 0")
        extra = {"z_2": z_2, "C_F": C_F, "K_Q": K_Q, "K_T": K_T, "Gamma": Gam, "Omega": Om,
                 "lam": lam, "W": W}
    # eq = top·G·u + b0 (linear in u): u = −(top G)⁻¹ b0
    b0 = eq.xreplace({ui: 0 for ui in u})
    b0 = sympy.Matrix([jet.define(f"b0_{i + 1}", e, f"locked law residual at u = 0, {i + 1}")
                       for i, e in enumerate(b0)])
    tg = top * G
    law = -(_adj(tg) / _det(tg)) * b0
    return dict(law=law, G=G, gains=gains, desired=desired, extra=extra)


# -- the pipeline step ---------------------------------------------------------------------------
def locked_plant_step(b, spec):
    """The ``locked_plant`` procedure: sets the spool commands (Eq 20-29 or Eq 33).

    Raises
    ------
    SynthesisError
        A structural precondition fails (the message names the step and the option).
    """
    o = spec.options
    x = _design(b, spec)
    laws = _laws(x, o, b, spec)
    verified = check_closed_loop(b, x, laws, points=1)
    jet, plant = x["jet"], x["plant"]
    signals = sorted(jet.exo, key=lambda s: (str(jet.exo[s][0]), jet.exo[s][1]))
    used = set()
    for _, e, _ in jet.defs:
        used |= e.free_symbols
    for e in laws["law"]:
        used |= e.free_symbols
    signals = [s for s in signals if s in used or any(
        t in used for t, (w, kk) in jet.exo.items()
        if w == jet.exo[s][0] and kk > jet.exo[s][1])]
    # chained backward differences: <w>_d<k>_raw ≈ d/dt <w>_d<k-1>_raw, used once valid
    # (the k-th difference is defined from the k-th step on: before, it is 0 by the first
    # step's convention or a difference of that 0; the controller's clock tau gates it)
    tau = sympy.Symbol(f"{spec.name}_tau", real=True)
    period = sympy.Float(b.objective.sample_period) if signals else None
    if signals:
        b.states.append(InternalState(tau, sympy.Integer(1), sympy.Integer(0), "integrator",
                                      description="controller clock (gates the chained "
                                      "backward differences)"))
    for s in signals:
        w, order = jet.exo[s]
        raw = sympy.Symbol(f"{s}_raw", real=True)
        of = w if order == 1 else sympy.Symbol(f"{w}_d{order - 1}_raw", real=True)
        b.estimates.append(DerivativeEstimate(raw, of, f"backward difference {order} of {w} "
                                              f"for the locked-system law"))
        b.define(s, sympy.Piecewise((raw, tau > (order - sympy.Rational(1, 2)) * period),
                                    (0, True)),
                 f"the {order}. derivative of {w} once its chained difference is valid")
    allowed = set(jet.expr_of) | set(signals) | jet.constants | set(x["u"]) | {tau}
    for sym, e, what in jet.defs:
        b.define(sym, plant.check(e, allowed, f"the definition {sym} ({what})"), what)
    for name, e in zip(x["cmds"], laws["law"]):
        b.command(name, plant.check(e, allowed, f"the spool law for '{name}'"),
                  f"locked-system design, order {x['order']} (relative degree {x['r']})")
    design = LockedPlantDesign(
        order=x["order"], relative_degree=x["r"], commands=x["cmds"],
        load_forces=x["loads"], z=IM(x["z"]), z_F=IM(x["zF"].applyfunc(jet.expr_of.get)),
        z_derivatives=tuple(IM(c) for c in x["chain"][1:]),
        z_2=IM(laws["extra"]["z_2"]) if "z_2" in laws["extra"] else None,
        locked_force=IM(x["M_L"] * x["inv_s"] * x["z"]), C_F=IM(x["C_F_inv"].inv()),
        gains=laws["gains"], law=IM(laws["law"]), signal_derivatives=tuple(signals),
        desired=laws["desired"], verified=verified)
    b.certificate = certify_locked_design(b, x, laws, verified, name=spec.name)
    for i, zi in enumerate(x["z"]):
        b.results[f"{spec.name}.z_{i + 1}"] = zi
    b.results[f"{spec.name}.signal_derivatives"] = sympy.Tuple(*signals)
    b.facts.append(f"[{spec.name}] locked-system design of order {x['order']}: z has relative "
                   f"degree {x['r']} to {list(x['cmds'])}; the law needs the exogenous "
                   f"derivatives {', '.join(map(str, signals))} (chained backward "
                   f"differences); {verified}")
    return design
