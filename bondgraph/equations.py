"""State equations ẋ = f(x, u) and outputs y = h(x, u) of a causal bond graph.

:func:`derive_state_equations` follows the causal paths of a
:class:`~bondgraph.causality.Causality` in causal order — every bond variable
is written once, by the element that determines it (storage from its law or
∂H/∂state, junction sums with the signs of the power orientation, TF/GY
relations, R laws, sources) — so the cost is linear in the size of the graph;
the junction structure never goes to ``sympy.solve``. What cannot be computed
forward is resolved afterwards, on a few equations only:

* **algebraic loops**: the loop variables (``CausalLoop.tears``) are solved
  from the loop equations — directly when they are linear, with
  ``sympy.solve`` (on those few variables) when a unique explicit solution
  exists; otherwise the result is implicit with the loop variables named;
* **derivative causality**: the dependent energy variable is expressed through
  the independent states (its law inverted), its effort (or flow) is its time
  derivative, and the small linear system this gives is solved, which yields
  combined inertias or compliances (two rigidly coupled masses give
  ``(m1 + m2)·v̇ = F``). Where no closed form exists the result is implicit;
* **fields with a mass matrix** ``M(q)``: flows ``M⁻¹p`` and the C-port
  efforts ``∂H/∂q_i = −½ vᵀ (∂M/∂q_i) v + ∂V/∂q_i`` (the Coriolis and
  centripetal terms), with ``M`` inverted symbolically up to 2×2; larger
  matrices stay a linear solve (implicit form, the I-port flows being loop
  variables with the rows ``0 = p − M(q)·v``).

The implicit form is ``mass_matrix · d/dt(states, loop_variables) = forcing``:
the first rows are ``d/dt x = rhs`` (identity mass), the others have zero mass
rows (``0 = forcing_k``, the residuals) or, for dependent storage, the
derivative relation. The explicit form has ``mass_matrix = I`` and
``forcing = rhs``.

Examples
--------
>>> from bondgraph import load_model
>>> from bondgraph.causality import assign_causality
>>> g = load_model("mass_spring_damper")
>>> eqs = derive_state_equations(g, assign_causality(g))
>>> eqs.states
(p_M, q_K, x)
>>> eqs.rhs.T
Matrix([[F - b*p_M/m - k*q_K, p_M/m, p_M/m]])
>>> print(eqs)
explicit, 3 states, 1 input, 1 output
  d/dt p_M = F - b*p_M/m - k*q_K
  d/dt q_K = p_M/m
  d/dt x = p_M/m
  x = x

References
----------
Karnopp, Margolis & Rosenberg, *System Dynamics*, ch. 5 (state equations from
causal bond graphs). Borutzky, *Bond Graph Methodology*, ch. 3 (derivative
causality and algebraic loops).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import sympy

from . import _laws, _sweep
from .causality import Causality
from .elements import BondGraph
from .errors import AlgebraicLoop, DerivativeCausality

__all__ = ["StateEquations", "derive_state_equations", "equations_to_dict"]

#: Largest number of dependent storage ports eliminated by an explicit solve.
MAX_DEPENDENT_SOLVE = 6
#: Largest linear loop system solved symbolically.
MAX_LOOP_SOLVE = 6
#: Largest nonlinear (polynomial) loop system handed to ``sympy.solve``; loops through
#: other nonlinear laws stay implicit.
MAX_NONLINEAR_LOOP = 2


@dataclass(frozen=True)
class StateEquations:
    """The state equations of a bond graph (the result of :func:`derive_state_equations`).

    Attributes
    ----------
    states : tuple of sympy.Symbol
        Energy variables of storage in integral causality (``p_<I>``,
        ``q_<C>``, ``p_<field>_<port>``, ``q_<field>_<port>``) and integrated
        detector states, in declaration order.
    inputs : tuple of sympy.Symbol
        Sources without a value (named after the element), the declared
        inputs that are used, and — only when dependent storage needs them —
        input derivatives ``<input>_dot``.
    outputs : tuple of sympy.Symbol
        The declared outputs, in order.
    parameters : tuple of sympy.Symbol
        Every parameter, with its declared assumptions.
    rhs : sympy.ImmutableMatrix
        ``d/dt states``: in the states and inputs (explicit form), and also in
        the loop variables (implicit form).
    output_map : sympy.ImmutableMatrix
        ``outputs`` in the states and inputs (and loop variables, implicit form).
    form : str
        ``"explicit"`` or ``"implicit"``.
    mass_matrix, forcing : sympy.ImmutableMatrix
        ``mass_matrix · d/dt(states + loop_variables) = forcing``; identity and
        ``rhs`` for the explicit form.
    bond_variables : mapping of str to sympy.Expr
        Every ``e_<bond>`` and ``f_<bond>``, in bond order.
    energy : sympy.Expr
        The total stored energy H.
    loop_variables : tuple of sympy.Symbol
        The unknowns of the implicit form besides the states (unsolved loop
        variables, I-port flows of large mass-matrix fields, dependent energy
        variables and their efforts or flows); empty for the explicit form.
    """

    states: tuple[sympy.Symbol, ...]
    inputs: tuple[sympy.Symbol, ...]
    outputs: tuple[sympy.Symbol, ...]
    parameters: tuple[sympy.Symbol, ...]
    rhs: sympy.ImmutableMatrix
    output_map: sympy.ImmutableMatrix
    form: str
    mass_matrix: sympy.ImmutableMatrix
    forcing: sympy.ImmutableMatrix
    bond_variables: Mapping[str, sympy.Expr]
    energy: sympy.Expr
    loop_variables: tuple[sympy.Symbol, ...] = ()

    @property
    def unknowns(self) -> tuple[sympy.Symbol, ...]:
        """The vector the mass matrix multiplies: ``states + loop_variables``."""
        return self.states + self.loop_variables

    def describe(self) -> str:
        """The equations as text, with the model's names."""
        counts = (f"{_plural(len(self.states), 'state')}, {_plural(len(self.inputs), 'input')}, "
                  f"{_plural(len(self.outputs), 'output')}")
        lines = [f"{self.form}, {counts}"]
        for x, f in zip(self.states, self.rhs):
            lines.append(f"  d/dt {x} = {f}")
        if self.form == "implicit":
            lines.append(f"  loop variables: {', '.join(map(str, self.loop_variables))}")
            unknowns = self.unknowns
            for k in range(len(self.states), self.mass_matrix.rows):
                row = self.mass_matrix.row(k)
                lhs = " + ".join(f"({c})*d/dt {u}" if c != 1 else f"d/dt {u}"
                                 for c, u in zip(row, unknowns) if c != 0) or "0"
                lines.append(f"  {lhs} = {self.forcing[k]}")
        for y, h in zip(self.outputs, self.output_map):
            lines.append(f"  {y} = {h}")
        return "\n".join(lines)

    def to_latex(self) -> str:
        r"""The equations as a LaTeX ``aligned`` block (``\dot{x} &= f``, then ``y &= h``).

        The implicit form adds the row ``M \dot{z} = F`` with the mass matrix and forcing.

        Examples
        --------
        >>> from bondgraph import load_model
        >>> from bondgraph.causality import assign_causality
        >>> g = load_model("mass_spring_damper")
        >>> print(derive_state_equations(g, assign_causality(g)).to_latex())
        \begin{aligned}
        \dot{p_{M}} &= F - \frac{b p_{M}}{m} - k q_{K} \\
        \dot{q_{K}} &= \frac{p_{M}}{m} \\
        \dot{x} &= \frac{p_{M}}{m} \\
        x &= x
        \end{aligned}
        """
        rows = [rf"\dot{{{sympy.latex(x)}}} &= {sympy.latex(f)}"
                for x, f in zip(self.states, self.rhs)]
        if self.form == "implicit":
            rows.append(r"M(x)\,\dot{z} &= F(x, u),\quad z = "
                        + sympy.latex(sympy.Matrix(self.unknowns).T)
                        + r",\quad M = " + sympy.latex(self.mass_matrix)
                        + r",\quad F = " + sympy.latex(self.forcing))
        rows += [rf"{sympy.latex(y)} &= {sympy.latex(h)}"
                 for y, h in zip(self.outputs, self.output_map)]
        return "\\begin{aligned}\n" + " \\\\\n".join(rows) + "\n\\end{aligned}"

    def _repr_latex_(self) -> str:
        """Jupyter's rendering: :meth:`to_latex` as display math."""
        return f"$${self.to_latex()}$$"

    def __str__(self) -> str:
        return self.describe()


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


class _Subst:
    """A fully resolved substitution (no value mentions a key), grown one solution at a time."""

    def __init__(self):
        self.map: dict[sympy.Symbol, sympy.Expr] = {}

    def add(self, new: Mapping[sympy.Symbol, sympy.Expr]) -> None:
        new = {k: self(v) for k, v in new.items()}
        if self.map:
            for k in list(self.map):
                self.map[k] = self.map[k].xreplace(new)
        self.map.update(new)

    def __call__(self, expr):
        return expr.xreplace(self.map) if self.map else expr


def _solve_linear(residuals, unknowns, limit):
    """Solve ``residuals = 0`` for ``unknowns`` when linear; None if not linear or too large."""
    if len(unknowns) > limit:
        return None
    m = sympy.Matrix(residuals)
    a = m.jacobian(unknowns)
    if any(u in a.free_symbols for u in unknowns):
        return None
    b = -m.xreplace({u: sympy.Integer(0) for u in unknowns})
    det = sympy.cancel(a.det())
    if det == 0:
        return "singular"
    if len(unknowns) == 1:
        sol = [b[0] / a[0, 0]]
    else:
        sol = list((a.adjugate() * b) / det)
    return {u: _laws.tidy(s) for u, s in zip(unknowns, sol)}


def _solve_loop_group(where: str, unknowns: list) -> dict | None:
    ws = [u.symbol for u in unknowns]
    residuals = [u.residual for u in unknowns]
    sol = _solve_linear(residuals, ws, MAX_LOOP_SOLVE)
    if sol == "singular":
        raise AlgebraicLoop(f"{where}: the algebraic loop through {', '.join(map(str, ws))} is "
                            "singular (its linear equations have no unique solution) — check "
                            "the resistors on the loop")
    if sol is not None:
        return sol
    if len(ws) > MAX_NONLINEAR_LOOP or not all(r.is_polynomial(*ws) for r in residuals):
        return None
    try:
        solutions = sympy.solve(residuals, ws, dict=True)
    except (NotImplementedError, ValueError):
        return None
    if len(solutions) != 1 or set(solutions[0]) != set(ws):
        return None
    sol = solutions[0]
    if any(w in e.free_symbols for e in sol.values() for w in ws):
        return None
    return {w: sol[w] for w in ws}


def derive_state_equations(graph: BondGraph, causality: Causality, *,
                           simplify: bool = False,
                           coenergy: Mapping[str, sympy.Expr] | None = None,
                           source_symbols: bool = False) -> StateEquations:
    """Derive ẋ = f(x, u) and y = h(x, u) by a sweep along the causal paths.

    Parameters
    ----------
    graph : BondGraph
        The model.
    causality : Causality
        Its causal assignment (:func:`bondgraph.causality.assign_causality`).
    simplify : bool, keyword-only
        Apply ``sympy.simplify`` to the right-hand sides and outputs (slow;
        by default only the cheap ``cancel`` is applied).
    coenergy : mapping of str to sympy.Expr, keyword-only
        State name → the expression (typically a fresh co-energy symbol) that
        replaces the output of that storage port everywhere — the I-port flow
        ∂H/∂p, the C-port effort ∂H/∂q — so that ``rhs``, ``output_map`` and
        ``bond_variables`` come out in the co-energy variables (used by
        :mod:`bondgraph.port_hamiltonian`). Only for models without dependent
        storage; ``energy`` stays in the states.
    source_symbols : bool, keyword-only
        Let every source (``Se``, ``Sf``, ``MSe``, ``MSf``, ``SS``), also one with a
        law, contribute the input symbol named after it, listed in ``inputs``.

    Returns
    -------
    StateEquations
        Explicit when every loop and every dependent storage element could be
        eliminated symbolically; otherwise implicit (``form="implicit"``),
        with the remaining unknowns in ``loop_variables``.

    Raises
    ------
    AlgebraicLoop
        A linear algebraic loop is singular.
    DerivativeCausality
        Dependent storage whose elimination is singular, or a port of a
        mass-matrix field in derivative causality, or ``coenergy`` given for a
        model with dependent storage.

    Examples
    --------
    >>> from bondgraph import load_model
    >>> from bondgraph.causality import assign_causality
    >>> g = load_model("coupled_inertias")
    >>> eqs = derive_state_equations(g, assign_causality(g))
    >>> eqs.form, eqs.states
    ('explicit', (p_M1, x))
    >>> eqs.rhs[0]
    (F*m1 - b*p_M1)/(m1 + m2)
    """
    where = graph.source or graph.name
    sw = _sweep.sweep(graph, causality, coenergy=coenergy, source_symbols=source_symbols)
    if coenergy and sw.dependents:
        names = ", ".join(sorted({f"'{d.element}'" for d in sw.dependents}))
        raise DerivativeCausality(
            f"{where}: the co-energy form needs every storage port in integral causality; "
            f"the storage {names} is in derivative causality — derive without coenergy")
    sym = sw.symbols.symbol
    states = [y for y, _ in sw.rows]
    state_set = set(states)
    inputs = list(sw.inputs)
    subst = _Subst()

    # 1. algebraic loops and uninvertible laws, group by group
    groups: dict[int, list] = collections.OrderedDict()
    for u in sw.unknowns:
        if u.kind == "loop":
            groups.setdefault(u.group, []).append(u)
    unresolved_loops: list = []
    for members in groups.values():
        current = [_sweep.Unknown(u.symbol, u.kind, subst(u.residual), u.group) for u in members]
        sol = _solve_loop_group(where, current)
        if sol is None:
            unresolved_loops.extend(members)
        else:
            subst.add(sol)
    field_unknowns = [u for u in sw.unknowns if u.kind == "field"]

    # 2. dependent storage: express the dependent energy variables, then their outputs
    by_element: dict[str, list] = collections.OrderedDict()
    for d in sw.dependents:
        by_element.setdefault(d.element, []).append(d)
    psi: dict[sympy.Symbol, sympy.Expr] = {}
    for members in by_element.values():
        if len(members) == 1:
            d = members[0]
            t = sympy.Dummy("t", real=True)
            inv = _laws.invert(d.law, t, d.state)
            if inv is not None:
                psi[d.state] = inv.xreplace({t: subst(d.received)})
        else:
            cons = [subst(d.constraint) for d in members]
            ys = [d.state for d in members]
            try:
                solutions = sympy.solve(cons, ys, dict=True)
            except (NotImplementedError, ValueError):
                solutions = []
            if len(solutions) == 1 and set(solutions[0]) == set(ys):
                psi.update(solutions[0])
    if psi:
        subst.add(psi)
    blocked = ({u.symbol for u in unresolved_loops} | {u.symbol for u in field_unknowns}
               | {d.output for d in sw.dependents} | {d.state for d in sw.dependents
                                                       if d.state not in psi})
    solvable = [d for d in sw.dependents if d.state in psi
                and not (subst(d.state).free_symbols & blocked)]
    input_dots: dict[sympy.Symbol, sympy.Symbol] = {}
    z_solved: set = set()
    if solvable and len(solvable) <= MAX_DEPENDENT_SOLVE:
        g_cur = sympy.Matrix(len(sw.rows), 1, [subst(e) for _, e in sw.rows])
        zs = [d.output for d in solvable]
        big_g = g_cur.jacobian(zs) if sw.rows else sympy.zeros(0, len(zs))
        if not (big_g.free_symbols & set(zs)):
            g0 = g_cur.xreplace({z: sympy.Integer(0) for z in zs})
            jac = sympy.zeros(len(zs), len(states))
            h = sympy.zeros(len(zs), 1)
            for r, d in enumerate(solvable):
                y = subst(d.state)
                for s in y.free_symbols:
                    if s in state_set:
                        jac[r, states.index(s)] = d.sigma * sympy.diff(y, s)
                    elif s in set(inputs):
                        dot = input_dots.setdefault(s, sym(f"{s.name}_dot"))
                        h[r] += d.sigma * sympy.diff(y, s) * dot
            a = sympy.eye(len(zs)) - jac * big_g
            b = jac * g0 + h
            det = sympy.cancel(a.det())
            if det == 0:
                names = ", ".join(f"'{d.element}'" for d in solvable)
                raise DerivativeCausality(
                    f"{where}: the dependent storage {names} cannot be eliminated: the "
                    "coupling of its derivative into the state equations is singular — check "
                    "the storage in derivative causality")
            sol = [b[0] / a[0, 0]] if len(zs) == 1 else list((a.adjugate() * b) / det)
            subst.add({z: _laws.tidy(s) for z, s in zip(zs, sol)})
            z_solved = set(zs)
    for u in list(input_dots):
        inputs.append(input_dots[u])

    # 3. assemble
    rhs = [_finish(subst(e), simplify) for _, e in sw.rows]
    loop_vars: list[sympy.Symbol] = [u.symbol for u in unresolved_loops + field_unknowns]
    for d in sw.dependents:
        if d.output not in z_solved:
            loop_vars += [d.state, d.output] if d.state not in psi else [d.output]
    columns = set(states) | set(loop_vars)
    input_set = set(inputs)
    extra_rows: list[tuple[dict, sympy.Expr]] = []   # (mass entries by unknown, forcing)
    for u in unresolved_loops + field_unknowns:
        extra_rows.append(({}, _finish(subst(u.residual), simplify)))
    for d in sw.dependents:
        if d.output in z_solved:
            continue
        if d.state not in psi:
            extra_rows.append(({d.state: sympy.Integer(1)}, d.sigma * d.output))
            extra_rows.append(({}, _finish(subst(d.received - d.law), simplify)))
            continue
        y = subst(d.state)
        mass = {}
        forcing_k = d.output
        for s in y.free_symbols:
            if s in columns:
                mass[s] = d.sigma * sympy.diff(y, s)
            elif s in input_set:
                dot = input_dots.setdefault(s, sym(f"{s.name}_dot"))
                if dot not in inputs:
                    inputs.append(dot)
                forcing_k -= d.sigma * sympy.diff(y, s) * dot
        extra_rows.append((mass, forcing_k))
    unknowns = states + loop_vars
    n, total = len(states), len(unknowns)
    if loop_vars:
        form = "implicit"
        column = {u: k for k, u in enumerate(unknowns)}
        mass_matrix = sympy.zeros(total, total)
        for k in range(n):
            mass_matrix[k, k] = 1
        forcing = list(rhs)
        for r, (entries, f) in enumerate(extra_rows, n):
            for s, c in entries.items():
                mass_matrix[r, column[s]] = c
            forcing.append(f)
    else:
        form = "explicit"
        mass_matrix = sympy.eye(n)
        forcing = list(rhs)

    # 4. outputs, bond variables, energy
    detector_map = {sym(k): v for k, v in sw.detector_signals.items()}
    output_map = []
    for o in graph.outputs:
        expr = sw.symbols.canon(o.expr.value).xreplace(detector_map)
        output_map.append(_finish(subst(expr), simplify))
    bond_variables = {}
    for b in graph.bonds:
        bond_variables[b.effort] = subst(sw.values[b.effort])
        bond_variables[b.flow] = subst(sw.values[b.flow])
    energy = subst(sympy.Add(*sw.energy))

    return StateEquations(
        states=tuple(states),
        inputs=tuple(inputs),
        outputs=tuple(sym(o.name) for o in graph.outputs),
        parameters=tuple(p.symbol for p in graph.parameters),
        rhs=sympy.ImmutableMatrix(len(rhs), 1, rhs),
        output_map=sympy.ImmutableMatrix(len(output_map), 1, output_map),
        form=form,
        mass_matrix=sympy.ImmutableMatrix(mass_matrix),
        forcing=sympy.ImmutableMatrix(len(forcing), 1, forcing),
        bond_variables=MappingProxyType(bond_variables),
        energy=energy,
        loop_variables=tuple(loop_vars),
    )


def _finish(expr, simplify: bool):
    return sympy.simplify(expr) if simplify else _laws.tidy(expr)


def equations_to_dict(eqs: StateEquations) -> dict[str, Any]:
    """A JSON-serialisable dict of ``eqs`` (expressions as ``str(expr)``, which sympify reads).

    Examples
    --------
    >>> import json
    >>> from bondgraph import load_model
    >>> from bondgraph.causality import assign_causality
    >>> g = load_model("rlc_circuit")
    >>> d = equations_to_dict(derive_state_equations(g, assign_causality(g)))
    >>> d["form"], d["states"], d["rhs"]["q_C1"]
    ('explicit', ['p_L', 'q_C1'], 'p_L/inductance')
    >>> json.loads(json.dumps(d)) == d
    True
    """
    return {
        "form": eqs.form,
        "states": [s.name for s in eqs.states],
        "inputs": [s.name for s in eqs.inputs],
        "outputs": [s.name for s in eqs.outputs],
        "parameters": [s.name for s in eqs.parameters],
        "loop_variables": [s.name for s in eqs.loop_variables],
        "rhs": {s.name: str(f) for s, f in zip(eqs.states, eqs.rhs)},
        "output_map": {s.name: str(h) for s, h in zip(eqs.outputs, eqs.output_map)},
        "mass_matrix": [[str(eqs.mass_matrix[i, j]) for j in range(eqs.mass_matrix.cols)]
                        for i in range(eqs.mass_matrix.rows)],
        "forcing": [str(f) for f in eqs.forcing],
        "energy": str(eqs.energy),
        "bond_variables": {k: str(v) for k, v in eqs.bond_variables.items()},
    }
