"""Structural validation of a bond graph: every problem, at once.

:func:`validate` returns the problems of a :class:`~bondgraph.elements.BondGraph`
(built from a file or by hand); :func:`check` raises them as one
:class:`~bondgraph.errors.ValidationError`.

Examples
--------
>>> from bondgraph.elements import BondGraph, Element, ElementKind, Port, Bond, Endpoint
>>> g = BondGraph("bad", elements=(Element("J", ElementKind.ONE),),
...               bonds=(Bond("b1", Endpoint("J"), Endpoint("M")),))
>>> for p in validate(g):
...     print(p.format(None))
bond 'b1': 'to' names element 'M', which is not declared; declared elements are J
1-junction 'J': has 1 bond; a junction joins at least two bonds
"""

from __future__ import annotations

from collections import Counter, defaultdict

import networkx as nx

from .elements import BondGraph, ElementKind, PortRole
from .errors import Problem, ValidationError
from .parameters import numeric_value

__all__ = ["validate", "check"]


def check(graph: BondGraph) -> BondGraph:
    """Return ``graph`` if it is valid, else raise every problem in one ValidationError."""
    problems = validate(graph)
    if problems:
        raise ValidationError(problems, source=graph.source)
    return graph


def validate(graph: BondGraph) -> list[Problem]:
    """Return every structural problem of ``graph`` (an empty list when it is valid).

    Checks: duplicate names; bonds to unknown elements or ports, to detectors,
    from an element to itself; every port bonded exactly once; junctions with
    at least two bonds; signals from a detector or input to a modulated
    element, every modulated element fed and every signal used; detectors
    reading an existing junction or bond; external ports naming sources or
    inputs; parameters and inputs used somewhere; values consistent with
    assumptions and ranges; derived parameters without cycles or missing
    values; mass matrices matching the field's I-ports.
    """
    v = _Validator(graph)
    v.run()
    return v.problems


def _where(element) -> str:
    if element.kind.is_junction:
        return f"{element.kind.value}-junction '{element.name}'"
    return f"element '{element.name}' ({element.kind.value})"


class _Validator:
    def __init__(self, graph: BondGraph):
        self.g = graph
        self.problems: list[Problem] = []
        self.elements = {e.name: e for e in graph.elements}

    def add(self, where: str, message: str) -> None:
        self.problems.append(Problem(where, message))

    def run(self) -> None:
        self.names()
        self.bonds()
        self.junctions_and_ports()
        self.signals()
        self.detectors()
        self.external_ports()
        self.usage()
        self.parameters()
        self.fields()

    def names(self) -> None:
        seen: dict[str, str] = {}
        groups = [("parameter", [p.name for p in self.g.parameters]),
                  ("input", [i.name for i in self.g.inputs]),
                  ("element", [e.name for e in self.g.elements])]
        for what, names in groups:
            for n in names:
                if n in seen:
                    self.add(f"{what} '{n}'", f"name already declared as a {seen[n]}; names of "
                             "parameters, inputs and elements must be unique")
                else:
                    seen[n] = what
        for what, names in (("bond", [b.name for b in self.g.bonds]),
                            ("port", [p.name for p in self.g.ports]),
                            ("output", [o.name for o in self.g.outputs])):
            for n, count in Counter(names).items():
                if count > 1:
                    hint = (" (two bonds join the same ends: give them a name)"
                            if what == "bond" else "")
                    self.add(f"{what} '{n}'", f"declared {count} times{hint}")
        params_inputs = {p.name for p in self.g.parameters} | {i.name for i in self.g.inputs}
        for o in self.g.outputs:
            if o.name in params_inputs:
                self.add(f"output '{o.name}'", "has the name of a parameter or input")

    def bonds(self) -> None:
        declared = ", ".join(self.elements) or "none"
        for b in self.g.bonds:
            where = f"bond '{b.name}'"
            for key, end in (("from", b.tail), ("to", b.head)):
                e = self.elements.get(end.element)
                if e is None:
                    self.add(where, f"'{key}' names element '{end.element}', which is not "
                             f"declared; declared elements are {declared}")
                    continue
                if e.kind.is_detector:
                    self.add(where, f"'{key}' names detector '{e.name}'; detectors carry no "
                             "power bond: use 'at' to say what it reads")
                elif e.kind.is_junction:
                    if end.port:
                        self.add(where, f"'{key}' names port '{end.port}' of junction "
                                 f"'{e.name}'; junctions have no named ports")
                elif e.kind.is_one_port:
                    if end.port:
                        self.add(where, f"'{key}' names port '{end.port}' of one-port "
                                 f"'{e.name}'; write just '{e.name}'")
                else:
                    names = [p.name for p in e.ports]
                    if end.port not in names:
                        found = f"port '{end.port}'" if end.port else "no port"
                        self.add(where, f"'{key}' gives {found} of {e.kind.value} '{e.name}'; "
                                 "its ports are " + ", ".join(f"'{e.name}.{n}'" for n in names))
            if b.tail.element == b.head.element and b.tail.element in self.elements:
                self.add(where, f"joins element '{b.tail.element}' to itself")

    def junctions_and_ports(self) -> None:
        uses: dict[tuple[str, str], list[str]] = defaultdict(list)
        junction_bonds: Counter = Counter()
        for b in self.g.bonds:
            for end in (b.tail, b.head):
                e = self.elements.get(end.element)
                if e is None:
                    continue
                if e.kind.is_junction:
                    junction_bonds[e.name] += 1
                else:
                    uses[(end.element, end.port)].append(b.name)
        for e in self.g.elements:
            if e.kind.is_junction:
                n = junction_bonds[e.name]
                if n < 2:
                    self.add(_where(e), f"has {n} bond{'s' if n != 1 else ''}; a junction joins "
                             "at least two bonds")
                continue
            for p in e.ports:
                bonded = uses.get((e.name, p.name), [])
                label = f"port '{p.name}'" if p.name else "its port"
                if not bonded:
                    self.add(_where(e), f"{label} is not bonded; every port takes exactly one "
                             "bond")
                elif len(bonded) > 1:
                    self.add(_where(e), f"{label} is bonded {len(bonded)} times ("
                             + ", ".join(f"'{n}'" for n in bonded) + "); a port takes exactly "
                             "one bond")

    def signals(self) -> None:
        detectors = {e.name for e in self.g.elements if e.kind.is_detector}
        inputs = {i.name for i in self.g.inputs}
        fed: dict[str, set[str]] = defaultdict(set)
        badly_fed: set[str] = set()  # targets of a signal whose source is already reported
        for s in self.g.signals:
            where = f"signal '{s.source}' -> '{s.target}'"
            valid_source = s.source in detectors or s.source in inputs
            if not valid_source:
                self.add(where, f"source '{s.source}' is neither a detector (De, Df) nor a "
                         "declared input; a signal starts at one of them")
            target = self.elements.get(s.target)
            if target is None:
                self.add(where, f"target '{s.target}' is not a declared element")
                continue
            if not target.kind.is_modulated:
                self.add(where, f"target '{s.target}' is a {target.kind.value}, which takes no "
                         "signal; only MSe, MSf, MR, MTF, MGY are modulated")
                continue
            if s.source in fed[s.target]:
                self.add(where, "declared twice")
            if valid_source:
                fed[s.target].add(s.source)
            else:
                badly_fed.add(s.target)
        for e in self.g.elements:
            if not e.kind.is_modulated:
                continue
            if not fed[e.name]:
                if e.name in badly_fed:
                    continue
                self.add(_where(e), "is modulated but no signal bond brings it a signal; add "
                         "[[signals]] from a detector or input, or use the unmodulated kind")
                continue
            used = set().union(*(law.free_names for law in e.laws().values())) \
                if e.laws() else set()
            for name in sorted(fed[e.name] - used):
                self.add(_where(e), f"receives signal '{name}' but its law does not use it")

    def detectors(self) -> None:
        bonds = {b.name for b in self.g.bonds}
        for e in self.g.elements:
            if not e.kind.is_detector or e.at is None:
                continue
            target = self.elements.get(e.at)
            if target is not None and target.kind.is_junction:
                want = ElementKind.ZERO if e.kind is ElementKind.DE else ElementKind.ONE
                if target.kind is not want:
                    var = "effort" if e.kind is ElementKind.DE else "flow"
                    self.add(_where(e), f"reads {target.kind.value}-junction '{e.at}', which "
                             f"has no common {var}; put a {e.kind.value} at a "
                             f"{want.value}-junction, or at a bond")
            elif e.at not in bonds:
                self.add(_where(e), f"'at' = '{e.at}' is neither a junction nor a bond")

    def external_ports(self) -> None:
        inputs = {i.name for i in self.g.inputs}
        for p in self.g.ports:
            where = f"port '{p.name}'"
            e = self.elements.get(p.element)
            if p.element in inputs:
                if p.role is not PortRole.COMMAND:
                    self.add(where, f"input '{p.element}' is a signal, so its role must be "
                             f"'command', found '{p.role.value}'")
            elif e is None:
                self.add(where, f"element '{p.element}' is neither a declared element nor an "
                         "input")
            elif not (e.kind.is_source or e.kind is ElementKind.SS):
                self.add(where, f"element '{p.element}' is a {e.kind.value}; an external port "
                         "is a source (Se, Sf, MSe, MSf), an SS or an input")

    def usage(self) -> None:
        used: set[str] = set()
        for p in self.g.parameters:
            if p.value is not None:
                used |= p.value.free_names
        for e in self.g.elements:
            for law in e.laws().values():
                used |= law.free_names
            for v in e.initial.values():
                used |= v.free_names
        for o in self.g.outputs:
            used |= o.expr.free_names
        used |= {s.source for s in self.g.signals}
        used |= {p.element for p in self.g.ports}
        used |= _names_in_tables(self.g.control) | _names_in_tables(self.g.scenarios)
        for p in self.g.parameters:
            if p.name not in used:
                self.add(f"parameter '{p.name}'", "is declared but not used by any law, value, "
                         "output, control or scenario; remove it or use it")
        for i in self.g.inputs:
            if i.name not in used:
                self.add(f"input '{i.name}'", "is declared but no signal, port or output uses it")

    def parameters(self) -> None:
        params = {p.name: p for p in self.g.parameters}
        deps = nx.DiGraph()
        for p in self.g.parameters:
            deps.add_node(p.name)
            if p.value is not None:
                for n in p.value.free_names:
                    if n in params:
                        deps.add_edge(p.name, n)
        cyclic: set[str] = set()
        order = {name: i for i, name in enumerate(params)}
        for cycle in _cycles(deps, order):
            cyclic |= set(cycle)
            self.add(f"parameter '{cycle[0]}'", "value depends on itself through "
                     + " -> ".join(cycle + [cycle[0]]))
            if len(cyclic) > 20:
                break
        for p in self.g.parameters:
            if p.value is None or p.name in cyclic:
                continue
            missing = sorted(n for n in nx.descendants(deps, p.name)
                             if params[n].value is None)
            if missing:
                self.add(f"parameter '{p.name}'", "value needs "
                         + ", ".join(f"'{m}'" for m in missing) + ", which "
                         + ("has" if len(missing) == 1 else "have") + " no value")
                continue
            if nx.descendants(deps, p.name) & cyclic:
                continue
            value = numeric_value(p, params)
            if value is None:
                self.add(f"parameter '{p.name}'", f"value {p.value.source!r} is not a finite "
                         "real number")
                continue
            for a in p.assumptions:
                if not a.holds(value):
                    self.add(f"parameter '{p.name}'", f"value {value:g} contradicts the "
                             f"assumption '{a.value}'")
            if p.range is not None and not (p.range[0] <= value <= p.range[1]):
                self.add(f"parameter '{p.name}'", f"value {value:g} lies outside its range "
                         f"[{p.range[0]:g}, {p.range[1]:g}]")

    def fields(self) -> None:
        for e in self.g.elements:
            if not e.kind.is_field or e.mass_matrix is None:
                continue
            n_i = sum(1 for p in e.ports if p.storage is not None and p.storage.value == "I")
            shape = e.mass_matrix.value.shape
            if shape[0] != shape[1]:
                self.add(_where(e), f"mass_matrix is {shape[0]}x{shape[1]}; it must be square")
            elif shape[0] != n_i:
                self.add(_where(e), f"mass_matrix is {shape[0]}x{shape[1]} but the field has "
                         f"{n_i} I-port{'s' if n_i != 1 else ''}; one row and column per I-port")
            elif e.mass_matrix.value != e.mass_matrix.value.T:
                self.add(_where(e), "mass_matrix is not symmetric")


def _cycles(deps: nx.DiGraph, order: dict[str, int]):
    """The simple cycles of ``deps``, each starting at its first declared name (the order
    networkx finds them in depends on string hashing)."""
    found = []
    for cycle in nx.simple_cycles(deps):
        i = min(range(len(cycle)), key=lambda k: order[cycle[k]])
        found.append(cycle[i:] + cycle[:i])
        if len(found) > 20:
            break
    return sorted(found, key=lambda c: [order[n] for n in c])


def _names_in_tables(table) -> set[str]:
    from .expressions import names_in

    out: set[str] = set()
    stack = [table]
    while stack:
        item = stack.pop()
        if isinstance(item, str):
            out |= names_in(item) if len(item) < 2000 else set()
        elif isinstance(item, dict) or hasattr(item, "values"):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return out
