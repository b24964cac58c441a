"""Inverse dynamics by bicausal bond graphs: the inputs that produce given outputs.

:func:`derive_inverse` follows Gawthrop (1995) and Ngwompo & Gawthrop (1999).
The output's detector is replaced by a source-sensor that imposes the output,
the chosen input's source becomes a sensor whose variable is the unknown, and
bicausality is propagated along the causal path between them:

1. **Structure.** On the causal digraph of the (integral-causality) assignment
   — every bond variable from the element that determines it, energy
   variables reached through one integration each, signal bonds, inputs and
   outputs — the shortest causal paths from the inputs to the outputs are
   found (vertex-disjoint, least total number of integrations, see
   :mod:`bondgraph._bicausal`). The number of integrations on the shortest
   path to an output is its structural relative degree. No path, or fewer
   disjoint paths than outputs, raises :class:`~bondgraph.errors.NotInvertible`
   naming the elements.
2. **Bicausal assignment.** Every bond variable on a path is reversed: the
   input's bond receives both effort and flow (a half-stroke pair in the
   drawing), each storage element crossed goes into derivative causality,
   each signal crossed is reversed (a modulated source such as a valve then
   *receives* its flow and determines its modulating signal). The path's
   *length* is the number of storage elements (and integrated detectors) put
   into derivative causality; a storage element or integrated detector whose
   energy variable the output reads keeps integrating and adds one to the
   relative degree without adding to the length (for the coordination error
   E = αq − x of the seeds, the path from Ė to the joystick motor has length
   1 and E has relative degree 2). The momentum of an inertia is read as its
   flow: the source-sensor imposes that velocity on the inertia's junction and
   the inertia goes into derivative causality (a current output p_L/L puts
   L on the path).
3. **Symbols.** The output is differentiated along the state equations
   ẋ = f(x, u) (Lie derivatives; exogenous inputs w are differentiated too,
   their derivatives are the symbols ``<w>_d1``, ``<w>_d2``, …) until an
   inverted input appears, which must happen exactly at the structural order,
   with a coefficient (a decoupling matrix, for several outputs) that does not
   vanish identically. Solving ``<y>_d<r> = y⁽ʳ⁾(x, u, w, …)`` for u gives the
   feedback law. The *path states* — the energy variables met along the path,
   one per integration, nearest to the output first — are then solved from
   ``<y>_d<k> = y⁽ᵏ⁾(x, w, …)``, k < r, level by level; the other states are the
   zero-dynamics states η, and substituting gives the inverse law
   u(y, ẏ, …, y⁽ʳ⁾, η, w, ẇ, …) and the zero dynamics η̇ = φ(η, y, …, w, …).
   Setting every output derivative to zero gives the zero dynamics in the
   strict sense (Isidori). A path state that cannot be solved in closed form
   (a valve law with branches, say) stays a symbol: the result is then
   ``form="implicit"``, with the equations that define it in ``constraints``.
   An input that selects the branch of a law by its sign (a valve command in
   ``where(u >= 0, …)``) is solved on each side; the law then joins the two
   sides by the sign of a selector, ``(1 + sign z)/2 · u₊ + (1 − sign z)/2 · u₋``.

Non-smooth laws (``sign``, ``abs``, ``where``) are differentiated piecewise;
the Dirac impulses of ``d sign(x)/dx`` are dropped (the law holds between
switching instants).

Examples
--------
>>> from bondgraph import load_model
>>> inv = derive_inverse(load_model("mass_spring_damper"), outputs="x", inputs="F")
>>> inv.path, inv.relative_degree
(('x', 'v_mass', 'M', 'v_mass', 'F'), (2,))
>>> inv.law["F"]
b*x_d1 + k*q_K + m*x_d2
>>> inv.zero_dynamics_states, inv.zero_dynamics.T
((q_K,), Matrix([[x_d1]]))
>>> inv.strokes()["F_v_mass"]
('F', 'F')

References
----------
P. J. Gawthrop, "Bicausal bond graphs", Proc. ICBGM 1995, pp. 83–88.
R. F. Ngwompo and P. J. Gawthrop, "Bond graph-based simulation of non-linear
inverse systems using physical performance specifications", J. Franklin
Inst. 336 (1999). C. Sueur and G. Dauphin-Tanguy, "Bond-graph approach for
structural analysis of MIMO linear systems", J. Franklin Inst. 328 (1991)
(causal paths and the orders of infinite zeros). A. Isidori, *Nonlinear
Control Systems*, ch. 4–5 (relative degree, normal form, zero dynamics).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import sympy

from . import _bicausal, _laws
from . import _normal_form as _nf
from .causality import Causality, assign_causality, causal_rules, ports_of
from .elements import BondGraph, Endpoint, Signal, StoragePort
from .equations import StateEquations, derive_state_equations
from .errors import ModelError, NotInvertible
from .parameters import parameter_values

__all__ = ["InversePath", "InverseModel", "derive_inverse", "inverse_to_dict"]


@dataclass(frozen=True)
class InversePath:
    """One inverted causal path, read from the output's source-sensor to the input.

    Attributes
    ----------
    output, input : str
        What the path joins.
    elements : tuple of str
        The elements passed, output end first (a junction appears each time it
        is passed; a detector is followed by the junction it reads); the last
        is the input's source, or the declared input itself.
    bonds : tuple of str
        The bonds passed, output end first.
    variables : tuple of str
        The variables passed, output end first: the output, energy variables
        and detector signals, bond variables ``e_<bond>``/``f_<bond>``, the input.
    length : int
        Storage elements (and integrated detectors) put into derivative
        causality along the path (a differentiation back into integral
        causality counts −1): Gawthrop's length of the bicausal path.
    relative_degree : int
        Integrations along the path: ``length`` plus one when the output reads
        an energy variable (or an integrated detector) that keeps integrating.
    storage : tuple of str
        The storage ports (``element`` or ``field.port``) and integrated
        detectors put into derivative causality, output end first.
    output_storage : str or None
        The storage port or integrated detector whose energy variable the
        output reads and which keeps integrating (it imposes the output),
        ``None`` for an output that reads a bond variable (a detector, or an
        inertia's momentum, read as its flow).
    output_junction : str or None
        The junction on which the output's source-sensor imposes the measured
        variable (it then has no other source of it), ``None`` when a storage
        element imposes the output itself.
    """

    output: str
    input: str
    elements: tuple[str, ...]
    bonds: tuple[str, ...]
    variables: tuple[str, ...]
    length: int
    relative_degree: int
    storage: tuple[str, ...] = ()
    output_storage: str | None = None
    output_junction: str | None = None


@dataclass(frozen=True)
class InverseModel:
    """The inverse of a bond graph for chosen outputs and inputs (see :func:`derive_inverse`).

    Attributes
    ----------
    model : str
        The graph's name.
    source : str or None
        The file it came from.
    outputs, inputs : tuple of str
        The outputs imposed and the inputs solved for, in the order given.
    paths : tuple of InversePath
        One inverted causal path per output (disjoint), in output order.
    relative_degree : tuple of int
        Per output, how often it is differentiated before an input appears.
    states : tuple of sympy.Symbol
        The states of the forward model.
    path_states : tuple of sympy.Symbol
        The states fixed by the outputs and their derivatives (state order).
    zero_dynamics_states : tuple of sympy.Symbol
        The remaining states η (state order).
    output_derivatives : tuple of sympy.Symbol
        Per output, its value and derivatives up to the relative degree:
        ``<y>`` (``<y>_d0`` when that name is taken by another variable),
        ``<y>_d1``, …, ``<y>_d<r>``.
    exogenous_inputs : tuple of sympy.Symbol
        The inputs that are not inverted.
    input_derivatives : tuple of sympy.Symbol
        The derivatives ``<w>_d<k>`` of exogenous inputs the results use.
    parameters : tuple of sympy.Symbol
        Every parameter, with its assumptions.
    law : mapping of str to sympy.Expr
        Input name → the input in the output derivatives, η, the exogenous
        inputs and their derivatives, and the parameters (and the unsolved
        path states when ``form`` is ``"implicit"``).
    feedback_law : mapping of str to sympy.Expr
        The same input as state feedback: in all states, the highest output
        derivatives ``<y>_d<r>``, the exogenous inputs and their derivatives
        (the input–output linearizing law with ``<y>_d<r>`` as new input).
    state_map : mapping of sympy.Symbol to sympy.Expr
        Each solved path state in the output derivatives, η and exogenous inputs.
    zero_dynamics : sympy.ImmutableMatrix
        ``d/dt zero_dynamics_states`` with the inverse law substituted.
    form : str
        ``"explicit"``, or ``"implicit"`` when some path states could not be
        solved in closed form (they remain in ``law`` and ``zero_dynamics``).
    constraints : sympy.ImmutableMatrix
        ``0 = constraints``: the equations ``<y>_d<k> − y⁽ᵏ⁾`` that define the
        unsolved path states (empty when explicit).
    unsolved_states : tuple of sympy.Symbol
        The path states left implicit.
    effort_receivers, flow_receivers : mapping of str to Endpoint
        The bicausal assignment: per bond, the end receiving its effort and the
        end receiving its flow (the same end for a bicausal bond).
    derivative_storage : tuple of Endpoint
        Storage ports in derivative causality in the inverse, declaration order.
    reversed_signals : tuple of Signal
        Signal bonds whose direction the inversion reverses.
    """

    model: str
    source: str | None
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    paths: tuple[InversePath, ...]
    relative_degree: tuple[int, ...]
    states: tuple[sympy.Symbol, ...]
    path_states: tuple[sympy.Symbol, ...]
    zero_dynamics_states: tuple[sympy.Symbol, ...]
    output_derivatives: tuple[sympy.Symbol, ...]
    exogenous_inputs: tuple[sympy.Symbol, ...]
    input_derivatives: tuple[sympy.Symbol, ...]
    parameters: tuple[sympy.Symbol, ...]
    law: Mapping[str, sympy.Expr]
    feedback_law: Mapping[str, sympy.Expr]
    state_map: Mapping[sympy.Symbol, sympy.Expr]
    zero_dynamics: sympy.ImmutableMatrix
    form: str
    constraints: sympy.ImmutableMatrix
    unsolved_states: tuple[sympy.Symbol, ...]
    effort_receivers: Mapping[str, Endpoint]
    flow_receivers: Mapping[str, Endpoint]
    derivative_storage: tuple[Endpoint, ...]
    reversed_signals: tuple[Signal, ...]

    @property
    def path(self) -> tuple[str, ...]:
        """The elements of the paths, output end first (one path: that path)."""
        return tuple(e for p in self.paths for e in p.elements)

    @property
    def path_bonds(self) -> tuple[str, ...]:
        """The bonds of the paths, output end first."""
        return tuple(b for p in self.paths for b in p.bonds)

    @property
    def bicausal_bonds(self) -> tuple[str, ...]:
        """Bonds whose effort and flow are received at the same end, in bond order."""
        return tuple(b for b, end in self.effort_receivers.items()
                     if self.flow_receivers[b] == end)

    def strokes(self) -> dict[str, tuple[str, str]]:
        """Bond name → ``(effort_receiver_element, flow_receiver_element)``, for drawing.

        The format of :meth:`bondgraph.causality.Causality.strokes`; a bicausal
        bond names the same element twice (drawn as two half-strokes).
        """
        return {b: (end.element, self.flow_receivers[b].element)
                for b, end in self.effort_receivers.items()}

    def describe(self) -> str:
        """The inverse as text: paths, bicausal bonds, law, path states, zero dynamics."""
        outs, ins = ", ".join(self.outputs), ", ".join(self.inputs)
        lines = [f"inverse of {self.model}: output{'s' if len(self.outputs) > 1 else ''} "
                 f"{outs} by input{'s' if len(self.inputs) > 1 else ''} {ins} ({self.form})"]
        for p in self.paths:
            lines.append(f"  path {p.output} -> {p.input}: {' - '.join(p.elements)}")
            lines.append(f"    bonds {', '.join(p.bonds) or 'none'}; length {p.length}, "
                         f"relative degree {p.relative_degree}")
            if p.storage:
                lines.append(f"    into derivative causality: {', '.join(p.storage)}")
            if p.output_storage:
                lines.append(f"    imposes the output: {p.output_storage}")
            if p.output_junction:
                lines.append(f"    source-sensor on: {p.output_junction}")
        if self.bicausal_bonds:
            shown = ", ".join(f"{b} (both at {self.effort_receivers[b].element})"
                              for b in self.bicausal_bonds)
            lines.append(f"  bicausal bonds: {shown}")
        if self.reversed_signals:
            lines.append("  reversed signals: " + ", ".join(
                f"{s.target} -> {s.source}" for s in self.reversed_signals))
        lines.append("  law")
        lines += _law_lines(self.law)
        if self.state_map or self.unsolved_states:
            lines.append("  path states")
            for x, expr in self.state_map.items():
                lines.append(f"    {x} = {expr}")
            for row in self.constraints:
                lines.append(f"    0 = {row}")
        if self.zero_dynamics_states:
            lines.append("  zero dynamics")
            for x, expr in zip(self.zero_dynamics_states, self.zero_dynamics):
                lines.append(f"    d/dt {x} = {expr}")
        else:
            lines.append("  zero dynamics: none (every state is fixed by the outputs)")
        return "\n".join(lines)

    def to_latex(self) -> str:
        r"""The law, path states, constraints and zero dynamics as a LaTeX ``aligned`` block.

        Examples
        --------
        >>> from bondgraph import load_model
        >>> inv = derive_inverse(load_model("mass_spring_damper"), outputs="x", inputs="F")
        >>> print(inv.to_latex())
        \begin{aligned}
        F &= b x_{d1} + k q_{K} + m x_{d2} \\
        p_{M} &= m x_{d1} \\
        x &= x \\
        \dot{q_{K}} &= x_{d1}
        \end{aligned}
        """
        rows = [rf"{sympy.latex(sympy.Symbol(u))} &= {sympy.latex(e)}"
                for u, e in self.law.items()]
        rows += [rf"{sympy.latex(x)} &= {sympy.latex(e)}" for x, e in self.state_map.items()]
        rows += [rf"0 &= {sympy.latex(c)}" for c in self.constraints]
        rows += [rf"\dot{{{sympy.latex(x)}}} &= {sympy.latex(e)}"
                 for x, e in zip(self.zero_dynamics_states, self.zero_dynamics)]
        return "\\begin{aligned}\n" + " \\\\\n".join(rows) + "\n\\end{aligned}"

    def _repr_latex_(self) -> str:
        """Jupyter's rendering: :meth:`to_latex` as display math."""
        return f"$${self.to_latex()}$$"

    def __str__(self) -> str:
        return self.describe()


# ---------------------------------------------------------------------------

def derive_inverse(graph: BondGraph, *, outputs: str | Sequence[str],
                   inputs: str | Sequence[str], causality: Causality | None = None,
                   equations: StateEquations | None = None) -> InverseModel:
    """Invert ``graph``: the inputs that make the outputs follow given trajectories.

    Parameters
    ----------
    graph : BondGraph
        The model.
    outputs : str or sequence of str, keyword-only
        Declared outputs (``graph.outputs``) or detectors, as many as ``inputs``.
    inputs : str or sequence of str, keyword-only
        Sources without a value (named after the element) or declared inputs.
    causality : Causality, keyword-only, optional
        The forward assignment (default :func:`~bondgraph.causality.assign_causality`).
    equations : StateEquations, keyword-only, optional
        The forward state equations (default
        :func:`~bondgraph.equations.derive_state_equations`); they must be explicit.

    Returns
    -------
    InverseModel
        Paths, relative degrees, bicausal assignment, inverse law and zero dynamics.

    Raises
    ------
    NotInvertible
        No causal path joins an input to an output (the message names what the
        input reaches and which inputs do act on the output); fewer disjoint
        paths than outputs (two inputs act through the same path); the
        coefficient of the inputs at the structural order (or the decoupling
        matrix) vanishes identically; the inputs appear non-affinely without a
        unique solution; the numbers of outputs and inputs differ; the forward
        equations are implicit.
    ModelError
        An output or input name is unknown (the message lists the valid ones).

    Examples
    --------
    >>> from bondgraph import load_model
    >>> g = load_model("mass_spring_damper")
    >>> inv = derive_inverse(g, outputs="x", inputs="F")
    >>> inv.paths[0].elements, inv.paths[0].length, inv.relative_degree
    (('x', 'v_mass', 'M', 'v_mass', 'F'), 1, (2,))
    >>> [str(s) for s in inv.zero_dynamics_states]
    ['q_K']
    >>> inv.state_map[sympy.Symbol("p_M", real=True)]
    m*x_d1
    """
    where = graph.source or graph.name
    outs, ins = _request(where, outputs, inputs)
    causality = assign_causality(graph) if causality is None else causality
    eqs = derive_state_equations(graph, causality) if equations is None else equations
    if eqs.form != "explicit":
        loops = ", ".join(str(v) for v in eqs.loop_variables)
        raise NotInvertible(f"{where}: the state equations are implicit (unsolved {loops}); "
                            "inversion needs the explicit form ẋ = f(x, u) — remove the "
                            "algebraic loop or the dependent storage that keeps them implicit")
    sym = _laws.SymbolTable(graph).symbol
    states = tuple(eqs.states)
    u_syms, exo, derivs, to_d1 = _inputs(graph, eqs, ins)
    h, raw = _outputs(graph, causality, eqs, outs)
    h = [e.xreplace(to_d1) for e in h]
    f = {x: e.xreplace(to_d1) for x, e in zip(states, eqs.rhs)}

    # structure: disjoint causal paths, their bicausal assignment, the structural orders
    cd = _bicausal.build_digraph(graph, causality, [s.name for s in states],
                                 eqs.bond_variables, raw)
    infos = [_bicausal.path_info(cd, p) for p in _bicausal.disjoint_paths(cd, ins, outs)]
    orders = [_bicausal.integrations_to(cd, ins, y) for y in outs]

    # symbols: differentiate to the structural order, where the inputs must appear
    taken = ({s.name for s in states} | {s.name for s in eqs.inputs}
             | {p.name for p in graph.parameters})
    phis = [_differentiate(where, y, h[i], orders[i], infos[i], u_syms, ins, f, derivs)
            for i, y in enumerate(outs)]
    xi = [_output_symbols(graph, y, h[i], orders[i], taken) for i, y in enumerate(outs)]
    branches = _nf.solve_inputs(where, outs, ins, orders, u_syms, [p[-1] for p in phis],
                                _nominal(graph), [row[-1] for row in xi])
    feedback = [_nf.combine([b.solution[j] for b in branches], branches)
                for j in range(len(u_syms))]

    # the path states from the lower derivatives, level by level
    designated = [[sym(n) for n in p.states[:r]] for p, r in zip(infos, orders)]
    subst = _nf.Substitution()
    unsolved: list[sympy.Symbol] = []
    pending: list[sympy.Expr] = []
    for k in range(max(orders)):
        rows = [(subst(phis[i][k]), xi[i][k], designated[i][k] if k < len(designated[i])
                 else None) for i in range(len(outs)) if orders[i] > k]
        solved, left = _nf.solve_states(rows)
        subst.add(solved)
        unsolved += [s for _, _, s in rows if s is not None and s not in solved]
        pending += left
    path_states = tuple(s for s in states if any(s in d for d in designated))
    eta = tuple(s for s in states if s not in path_states)
    state_map = {s: _nf.tidy(subst(s)) for s in path_states if s in subst.map}
    constraints = [_nf.tidy(subst(c)) for c in pending]

    # each side of a sign-split law is substituted on its own (no conditions in conditions)
    resolved = [_nf.Branch(tuple(subst(v) for v in b.solution), subst(b.condition), b.choices,
                           None if b.selector is None else subst(b.selector))
                for b in branches]
    law = {u: _nf.tidy(_nf.combine([b.solution[j] for b in resolved], resolved))
           for j, u in enumerate(ins)}
    zero = []
    for x in eta:
        sides = [subst(f[x].xreplace(dict(b.choices)).xreplace(dict(zip(u_syms, b.solution))))
                 for b in branches]
        zero.append(_nf.tidy(_nf.combine(sides, resolved)))

    used: set = set()
    for e in [*law.values(), *feedback, *zero, *constraints, *state_map.values()]:
        used |= e.free_symbols
    effort, flow = _bicausal.bicausal_receivers(cd, infos)
    return InverseModel(
        model=graph.name,
        source=graph.source,
        outputs=tuple(outs),
        inputs=tuple(ins),
        paths=tuple(InversePath(output=p.output, input=p.input, elements=p.elements,
                                bonds=p.bonds, variables=p.variables, length=p.length,
                                relative_degree=p.integrations, storage=p.storage,
                                output_storage=p.output_storage,
                                output_junction=p.output_junction) for p in infos),
        relative_degree=tuple(orders),
        states=states,
        path_states=path_states,
        zero_dynamics_states=eta,
        output_derivatives=tuple(s for row in xi for s in row),
        exogenous_inputs=tuple(exo),
        input_derivatives=derivs.used(used),
        parameters=tuple(p.symbol for p in graph.parameters),
        law=MappingProxyType(law),
        feedback_law=MappingProxyType({u: _nf.tidy(e) for u, e in zip(ins, feedback)}),
        state_map=MappingProxyType(state_map),
        zero_dynamics=sympy.ImmutableMatrix(len(zero), 1, zero),
        form="implicit" if unsolved else "explicit",
        constraints=sympy.ImmutableMatrix(len(constraints), 1, constraints),
        unsolved_states=tuple(unsolved),
        effort_receivers=MappingProxyType(effort),
        flow_receivers=MappingProxyType(flow),
        derivative_storage=_derivative_storage(graph, effort, flow),
        reversed_signals=tuple(s for p in infos for s in p.signals),
    )


# ---------------------------------------------------------------------------
# the steps of derive_inverse

def _request(where: str, outputs, inputs) -> tuple[list[str], list[str]]:
    """The output and input names, checked for number and repetition."""
    outs, ins = _names(outputs, "outputs"), _names(inputs, "inputs")
    if not outs or len(outs) != len(ins):
        raise NotInvertible(f"{where}: {len(outs)} output(s) ({', '.join(outs) or 'none'}) and "
                            f"{len(ins)} input(s) ({', '.join(ins) or 'none'}): inversion needs "
                            "as many inputs as outputs (at least one) — give one input per "
                            "output")
    for label, names in (("output", outs), ("input", ins)):
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise NotInvertible(f"{where}: {label} {', '.join(map(repr, dupes))} is given twice; "
                                f"give each {label} once")
    return outs, ins


def _inputs(graph: BondGraph, eqs: StateEquations, ins: Sequence[str]):
    """The inverted inputs' symbols, the exogenous inputs, their derivatives, and the map of
    the equations' ``<w>_dot`` to ``<w>_d1``."""
    where = graph.source or graph.name
    dots = {s: b for s in eqs.inputs for b in eqs.inputs if s.name == f"{b.name}_dot"}
    plain = [s for s in eqs.inputs if s not in dots]
    names = [s.name for s in plain]
    unknown = [u for u in ins if u not in names]
    if unknown:
        unused = [i.name for i in graph.inputs if i.name not in names]
        extra = f"; declared input(s) {', '.join(unused)} drive nothing" if unused else ""
        raise ModelError(f"{where}: unknown input {', '.join(map(repr, unknown))}; the inputs "
                         f"of '{graph.name}' are {', '.join(names) or 'none'}{extra}",
                         source=graph.source, where=f"input '{unknown[0]}'")
    u_syms = [plain[names.index(u)] for u in ins]
    driven = sorted(b.name for b in dots.values() if b in u_syms)
    if driven:
        raise NotInvertible(f"{where}: the state equations contain the time derivative of input "
                            f"{', '.join(driven)} (storage in derivative causality driven by "
                            "it); inverting for such an input is not supported — choose another "
                            "input")
    exo = [s for s in plain if s not in u_syms]
    derivs = _nf.Derivatives(exo)
    return u_syms, exo, derivs, {d: derivs.next(b) for d, b in dots.items()}


def _outputs(graph: BondGraph, causality: Causality, eqs: StateEquations,
             outs: Sequence[str]) -> tuple[list[sympy.Expr], dict[str, sympy.Expr]]:
    """Each output in the states and inputs, and in the graph's own names (for the digraph)."""
    table = _laws.SymbolTable(graph)
    _, reads = causal_rules(graph, causality.effort_receivers)
    declared = {o.name: k for k, o in enumerate(graph.outputs)}
    detectors = {e.name: e for e in graph.elements if e.kind.is_detector}
    h, raw = [], {}
    for y in outs:
        if y in declared:
            h.append(eqs.output_map[declared[y]])
            raw[y] = table.canon(graph.outputs[declared[y]].expr.value)
        elif y in detectors:
            d = detectors[y]
            h.append(table.symbol(y) if d.integrate else eqs.bond_variables[reads[y]])
            raw[y] = table.symbol(y)
        else:
            valid = list(declared) + [n for n in detectors if n not in declared]
            where = graph.source or graph.name
            raise ModelError(f"{where}: unknown output '{y}'; the outputs of '{graph.name}' are "
                             f"{', '.join(valid) or 'none'} (declared outputs and detectors)",
                             source=graph.source, where=f"output '{y}'")
    return h, raw


def _differentiate(where, y, h, order, info, u_syms, ins, f, derivs) -> list[sympy.Expr]:
    """``h, dh/dt, …`` up to the structural ``order``, where the inputs must appear."""
    chain = [h]
    for k in range(order):
        phi = chain[-1]
        present = [u for u in u_syms if u in phi.free_symbols]
        if present and not all(_nf.vanishes(sympy.diff(phi, u)) for u in present):
            raise NotInvertible(f"{where}: input(s) {', '.join(map(str, present))} appear in "
                                f"derivative {k} of '{y}', below its structural relative degree "
                                f"{order}; this is a bug in bondsynth's causal digraph — please "
                                "report the model")
        chain.append(_nf.time_derivative(phi.xreplace({u: 0 for u in present}), f, derivs))
    if all(_nf.vanishes(sympy.diff(chain[-1], u)) for u in u_syms):
        raise NotInvertible(
            f"{where}: output '{y}' is structurally of relative degree {order} (causal path "
            f"{' - '.join(info.elements)}), but the coefficient of input(s) {', '.join(ins)} in "
            f"its derivative of order {order} vanishes identically (the contributions cancel); "
            "the relative degree is undefined at the structural order, so no bicausal inverse "
            "exists — choose another output or input")
    return chain


def _output_symbols(graph: BondGraph, y: str, h: sympy.Expr, order: int,
                    taken: set[str]) -> list[sympy.Symbol]:
    """``<y>`` (``<y>_d0`` when another variable has that name), ``<y>_d1``, …, ``<y>_d<r>``."""
    sym = _laws.real_symbol
    first = sym(y) if (y not in taken or h == sym(y)) else sym(f"{y}_d0")
    rest = [sym(f"{y}_d{k}") for k in range(1, order + 1)]
    clash = [s.name for s in rest if s.name in taken]
    if clash:
        raise ModelError(f"{graph.source or graph.name}: the derivative '{clash[0]}' of output "
                         f"'{y}' has the name of a variable of the model — rename that variable",
                         source=graph.source, where=f"output '{y}'")
    return [first] + rest


# ---------------------------------------------------------------------------
# helpers

def _names(value: str | Sequence[str], what: str) -> list[str]:
    if isinstance(value, str):
        return [value]
    names = list(value)
    if not all(isinstance(n, str) for n in names):
        raise TypeError(f"{what} must be a name or a sequence of names, got {value!r}")
    return names


def _is_dot(s: sympy.Symbol, inputs: Sequence[sympy.Symbol]) -> bool:
    return s.name.endswith("_dot") and any(b.name == s.name[:-4] for b in inputs)


def _nominal(graph: BondGraph) -> dict[sympy.Symbol, float]:
    """Parameter values and initial energy variables of ``graph`` (what has a value)."""
    table = _laws.SymbolTable(graph)
    try:
        values = parameter_values(graph)
    except ModelError:
        values = {}
    point = {table.symbol(k): v for k, v in values.items()}
    numbers = {table.symbol(k): sympy.Float(v) for k, v in values.items()}
    for el in graph.elements:
        for port, expr in el.initial.items():
            v = table.canon(expr.value).xreplace(numbers)
            if v.is_number and v.is_real:
                point[table.symbol(el.state_name(port))] = float(v)
    return point


def _derivative_storage(graph: BondGraph, effort: Mapping[str, Endpoint],
                        flow: Mapping[str, Endpoint]) -> tuple[Endpoint, ...]:
    out = []
    port_bond = {}
    for b in graph.bonds:
        port_bond[b.tail] = b.name
        port_bond[b.head] = b.name
    for el in graph.elements:
        if not el.kind.is_storage:
            continue
        for p in ports_of(el):
            end = Endpoint(el.name, p.name)
            b = port_bond.get(end)
            if b is None:
                continue
            inertial = el.kind.value == "I" or p.storage is StoragePort.I
            gets_e, gets_f = effort[b] == end, flow[b] == end
            if (inertial and gets_f and not gets_e) or (not inertial and gets_e and not gets_f):
                out.append(end)
    return tuple(out)


#: Laws larger than this (``count_ops`` in all) are printed with common subexpressions.
CSE_PRINT_OPS = 400


def _law_lines(law: Mapping[str, sympy.Expr]) -> list[str]:
    """The law as text lines; a large law with its common subexpressions named ``w1, w2, …``.

    The temporaries' letter is chosen so that it clashes with no symbol of the law.
    """
    exprs = list(law.values())
    if sum(sympy.count_ops(e) for e in exprs) <= CSE_PRINT_OPS:
        return [f"    {u} = {e}" for u, e in law.items()]
    taken = {s.name for e in exprs for s in e.free_symbols}
    letter = next(c for c in "wvzabc" if not any(n.startswith(c) and n[1:].isdigit()
                                                  for n in taken))
    subs, reduced = sympy.cse(exprs, symbols=sympy.numbered_symbols(letter, start=1))
    lines = [f"    {u} = {e}" for u, e in zip(law, reduced)]
    lines.append(f"    where ({len(subs)} common subexpressions)")
    lines += [f"      {w} = {e}" for w, e in subs]
    return lines


def inverse_to_dict(inv: InverseModel) -> dict[str, Any]:
    """A JSON-serialisable dict of ``inv`` (expressions as ``str``, which sympify reads).

    Examples
    --------
    >>> import json
    >>> from bondgraph import load_model
    >>> d = inverse_to_dict(derive_inverse(load_model("rlc_circuit"), outputs="charge",
    ...                                    inputs="V_s"))
    >>> d["relative_degree"], d["paths"][0]["length"], d["zero_dynamics_states"]
    ({'charge': 2}, 1, [])
    >>> d["law"]["V_s"]
    'charge_d1*resistance + charge_d2*inductance + charge/capacitance'
    >>> json.loads(json.dumps(d)) == d
    True
    """
    return {
        "model": inv.model,
        "outputs": list(inv.outputs),
        "inputs": list(inv.inputs),
        "form": inv.form,
        "relative_degree": dict(zip(inv.outputs, inv.relative_degree)),
        "paths": [{"output": p.output, "input": p.input, "elements": list(p.elements),
                   "bonds": list(p.bonds), "variables": list(p.variables), "length": p.length,
                   "relative_degree": p.relative_degree, "storage": list(p.storage),
                   "output_storage": p.output_storage,
                   "output_junction": p.output_junction} for p in inv.paths],
        "states": [s.name for s in inv.states],
        "path_states": [s.name for s in inv.path_states],
        "zero_dynamics_states": [s.name for s in inv.zero_dynamics_states],
        "output_derivatives": [s.name for s in inv.output_derivatives],
        "exogenous_inputs": [s.name for s in inv.exogenous_inputs],
        "input_derivatives": [s.name for s in inv.input_derivatives],
        "law": {u: str(e) for u, e in inv.law.items()},
        "feedback_law": {u: str(e) for u, e in inv.feedback_law.items()},
        "state_map": {s.name: str(e) for s, e in inv.state_map.items()},
        "zero_dynamics": {s.name: str(e) for s, e in zip(inv.zero_dynamics_states,
                                                         inv.zero_dynamics)},
        "constraints": [str(c) for c in inv.constraints],
        "unsolved_states": [s.name for s in inv.unsolved_states],
        "strokes": {b: list(ends) for b, ends in inv.strokes().items()},
        "bicausal_bonds": list(inv.bicausal_bonds),
        "derivative_storage": [str(e) for e in inv.derivative_storage],
        "reversed_signals": [[s.source, s.target] for s in inv.reversed_signals],
    }
