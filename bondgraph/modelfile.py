"""Reading model files (TOML, format 1) into a :class:`~bondgraph.elements.BondGraph`.

The reader checks the schema of every table, parses every expression through
the whitelist parser and then runs the structural validation
(:func:`bondgraph.validate.validate`); every problem is collected and reported
at once in one :class:`~bondgraph.errors.ValidationError`.

Examples
--------
>>> from bondgraph import loads_model
>>> g = loads_model('''
... [model]
... name = "tiny"
... [parameters]
... m = { value = 1.5, unit = "kg", assume = ["positive"] }
... [elements.F]
... kind = "Se"
... [elements.J]
... kind = "1"
... [elements.M]
... kind = "I"
... flow = "p_M/m"
... [elements.v]
... kind = "Df"
... at = "J"
... [[bonds]]
... from = "F"
... to = "J"
... [[bonds]]
... from = "J"
... to = "M"
... [outputs]
... v = "v"
... ''')
>>> [b.name for b in g.bonds]
['F_J', 'J_M']
>>> g.element("M").flow.value
p_M/m
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from types import MappingProxyType
from typing import Any

import sympy

from .elements import (Assumption, Bond, BondGraph, Element, ElementKind, Endpoint, Expression,
                       ExternalPort, Input, Output, Parameter, Port, PortRole, Signal,
                       StoragePort, parameter_symbol)
from .errors import ModelError, ParseError, Problem, ValidationError
from .expressions import RESERVED, parse_expression
from .registry import resolve_model

__all__ = ["load_model", "loads_model", "FORMAT_VERSION", "TOP_LEVEL_KEYS", "KIND_KEYS"]

FORMAT_VERSION = 1
TOP_LEVEL_KEYS = ("model", "parameters", "inputs", "elements", "bonds", "signals", "ports",
                  "outputs", "control", "scenarios")

_COMMON = {"kind", "description"}
#: The keys each element kind takes (besides ``kind`` and ``description``).
KIND_KEYS: dict[ElementKind, frozenset[str]] = {
    ElementKind.SE: frozenset({"effort"}),
    ElementKind.SF: frozenset({"flow"}),
    ElementKind.MSE: frozenset({"effort"}),
    ElementKind.MSF: frozenset({"flow"}),
    ElementKind.I: frozenset({"flow", "energy", "initial"}),
    ElementKind.C: frozenset({"effort", "energy", "initial"}),
    ElementKind.R: frozenset({"effort", "flow"}),
    ElementKind.MR: frozenset({"effort", "flow"}),
    ElementKind.TF: frozenset({"ratio"}),
    ElementKind.GY: frozenset({"ratio"}),
    ElementKind.MTF: frozenset({"ratio"}),
    ElementKind.MGY: frozenset({"ratio"}),
    ElementKind.ZERO: frozenset(),
    ElementKind.ONE: frozenset(),
    ElementKind.DE: frozenset({"at", "integrate", "initial"}),
    ElementKind.DF: frozenset({"at", "integrate", "initial"}),
    ElementKind.SS: frozenset({"effort", "flow"}),
    ElementKind.C_FIELD: frozenset({"ports", "energy", "initial"}),
    ElementKind.I_FIELD: frozenset({"ports", "energy", "mass_matrix", "potential", "initial"}),
    ElementKind.IC_FIELD: frozenset({"ports", "energy", "mass_matrix", "potential", "initial"}),
}

_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}\Z")
_KEYWORDS = frozenset({"and", "or", "not", "if", "else", "for", "in", "is", "lambda", "None",
                       "True", "False", "def", "class", "return", "import", "from", "as",
                       "with", "while", "try", "except", "finally", "raise", "del", "pass",
                       "break", "continue", "global", "nonlocal", "assert", "yield", "async",
                       "await", "elif"})
_STATE_PREFIXES = ("p_", "q_", "e_", "f_")
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def load_model(model: str | Path | None = None) -> BondGraph:
    """Read a model file, or an embedded model by name, and validate it.

    Parameters
    ----------
    model : str or Path, optional
        A path to a ``.toml`` file, or the name of a model shipped in
        ``models/`` (see :func:`bondgraph.registry.embedded_models`). ``None``
        reads the embedded default model.

    Returns
    -------
    BondGraph

    Raises
    ------
    ModelError
        The file is missing, unreadable or not TOML.
    ValidationError
        Every problem found, each naming the file and the element, bond or
        parameter.

    Examples
    --------
    >>> g = load_model("rlc_circuit")
    >>> g.element("L").kind.value
    'I'
    """
    text, source = resolve_model(model)
    return loads_model(text, source=source)


def loads_model(text: str, *, source: str = "<string>") -> BondGraph:
    """Read a model from TOML text (see :func:`load_model`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{source}: not a valid TOML file: {exc}", source=source,
                         where="file") from None
    reader = _Reader(data, source)
    graph = reader.read()
    from .validate import validate  # the structural checks, on the finished value

    # a name used only by an expression that failed to parse is not "unused": that
    # expression's own problem is the one to report
    problems = reader.problems + [
        p for p in validate(graph)
        if not (p.message.startswith("is declared but not used")
                and p.where.partition(" ")[2].strip("'") in reader.unparsed_names)]
    if problems:
        raise ValidationError(problems, source=source)
    return graph


class _Reader:
    """Turns the TOML data into a BondGraph, collecting problems instead of stopping."""

    def __init__(self, data: dict, source: str):
        self.data = data
        self.source = source
        self.problems: list[Problem] = []
        self.param_symbols: dict[str, sympy.Symbol] = {}
        self.unparsed_names: set[str] = set()

    def problem(self, where: str, message: str) -> None:
        self.problems.append(Problem(where, message))

    def table(self, key: str, where: str) -> dict:
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            self.problem(where, f"expected a table, found {_describe(value)}")
            return {}
        return value

    def unread(self, value: Any) -> None:
        """Note the names in text that is not read (a failed expression, a skipped table)."""
        stack = [value]
        while stack:
            item = stack.pop()
            if isinstance(item, str):
                self.unparsed_names.update(_WORD.findall(item))
            elif isinstance(item, dict):
                stack.extend(item.values())
            elif isinstance(item, list):
                stack.extend(item)

    def name_ok(self, name: str, where: str) -> bool:
        if not isinstance(name, str) or not _IDENT.match(name):
            self.problem(where, f"name {name!r} is not an identifier: use ASCII letters, "
                                "digits and '_', starting with a letter, at most 64 characters")
            return False
        if name in RESERVED or name in _KEYWORDS:
            self.problem(where, f"name {name!r} is reserved; choose another name")
            return False
        if name.startswith(_STATE_PREFIXES):
            self.problem(where, f"name {name!r} begins with one of "
                                f"{', '.join(_STATE_PREFIXES)}, which belong to generated "
                                "state and bond variables; choose another name")
            return False
        return True

    def expr(self, raw: Any, names: dict, where: str, *, matrix: bool = False) -> Expression | None:
        if isinstance(raw, bool) or not isinstance(raw, (str, int, float)):
            self.problem(where, f"expected an expression (text or number), found {_describe(raw)}")
            return None
        if isinstance(raw, float) and not math.isfinite(raw):
            self.problem(where, f"number {raw!r} is not finite")
            return None
        text = raw if isinstance(raw, str) else repr(raw)
        try:
            value = parse_expression(text, names, matrix=matrix)
        except ParseError as exc:
            self.problem(where, str(exc))
            self.unread(text)
            return None
        return Expression(text, value)

    # -- sections ---------------------------------------------------------
    def read(self) -> BondGraph:
        for key in self.data:
            if key not in TOP_LEVEL_KEYS:
                self.problem(f"table [{key}]", "unknown top-level table; valid ones are "
                             + ", ".join(TOP_LEVEL_KEYS))
        name, description = self.read_meta()
        parameters = self.read_parameters()
        inputs = self.read_inputs()
        bonds = self.read_bonds()
        signals = self.read_signals()
        elements = self.read_elements(signals)
        ports = self.read_ports()
        outputs = self.read_outputs(elements, inputs)
        control = self.verbatim("control")
        scenarios = self.verbatim("scenarios")
        return BondGraph(name=name, description=description, parameters=parameters,
                         inputs=inputs, elements=elements, bonds=bonds, signals=signals,
                         ports=ports, outputs=outputs, control=control, scenarios=scenarios,
                         source=self.source)

    def verbatim(self, key: str):
        value = self.data.get(key, {})
        if not isinstance(value, dict):
            self.problem(f"table [{key}]", f"expected a table, found {_describe(value)}")
            return MappingProxyType({})
        return MappingProxyType(value)

    def read_meta(self) -> tuple[str, str]:
        meta = self.data.get("model")
        if not isinstance(meta, dict):
            self.problem("table [model]", "missing: every model file starts with [model] "
                         "and a name, e.g. name = \"my_machine\"")
            return "unnamed", ""
        for key in meta:
            if key not in ("name", "description", "format"):
                self.problem("table [model]", f"unknown key {key!r}; valid keys are name, "
                             "description, format")
        name = meta.get("name")
        if name is None:
            self.problem("table [model]", "missing key 'name'")
            name = "unnamed"
        elif not isinstance(name, str) or not _IDENT.match(name):
            self.problem("table [model]", f"name {name!r} is not an identifier")
            name = "unnamed"
        fmt = meta.get("format", FORMAT_VERSION)
        if fmt != FORMAT_VERSION or isinstance(fmt, bool):
            self.problem("table [model]", f"format {fmt!r} is not supported; this bondsynth "
                         f"reads format {FORMAT_VERSION}")
        description = meta.get("description", "")
        if not isinstance(description, str):
            self.problem("table [model]", "description must be text")
            description = ""
        return name, description

    def read_parameters(self) -> tuple[Parameter, ...]:
        table = self.table("parameters", "table [parameters]")
        specs = {}
        for name, spec in table.items():
            where = f"parameter '{name}'"
            if not self.name_ok(name, where):
                continue
            shorthand = not isinstance(spec, dict)
            if shorthand:
                spec = {"value": spec}
            unknown = set(spec) - {"value", "unit", "assume", "range", "description"}
            for key in sorted(unknown):
                self.problem(where, f"unknown key {key!r}; valid keys are value, unit, assume, "
                             "range, description")
            assumptions = []
            raw_assume = spec.get("assume", [])
            if isinstance(raw_assume, str):
                raw_assume = [raw_assume]
            if not isinstance(raw_assume, list):
                self.problem(where, f"assume must be a list, found {_describe(raw_assume)}")
                raw_assume = []
            for a in raw_assume:
                try:
                    assumptions.append(Assumption(a))
                except ValueError:
                    self.problem(where, f"unknown assumption {a!r}; valid ones are "
                                 + ", ".join(x.value for x in Assumption))
            specs[name] = (spec, tuple(assumptions), shorthand)
            self.param_symbols[name] = parameter_symbol(name, tuple(assumptions))
        params = []
        for name, (spec, assumptions, shorthand) in specs.items():
            where = f"parameter '{name}'"
            value = None
            if "value" in spec:
                others = {k: v for k, v in self.param_symbols.items() if k != name}
                value = self.expr(spec["value"], others, where)
            unit = spec.get("unit", "")
            if not isinstance(unit, str):
                self.problem(where, f"unit must be text, e.g. \"N*s/m\", found {_describe(unit)}")
                unit = ""
            rng = self.read_range(spec.get("range"), where)
            desc = spec.get("description", "")
            if not isinstance(desc, str):
                self.problem(where, "description must be text")
                desc = ""
            params.append(Parameter(name, value, unit, assumptions, rng, desc, shorthand))
        return tuple(params)

    def read_range(self, raw, where) -> tuple[float, float] | None:
        if raw is None:
            return None
        ok = (isinstance(raw, list) and len(raw) == 2
              and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                      and math.isfinite(x) for x in raw))
        if not ok:
            self.problem(where, f"range must be [low, high] with two finite numbers, found {raw!r}")
            return None
        lo, hi = float(raw[0]), float(raw[1])
        if lo > hi:
            self.problem(where, f"range [{lo}, {hi}] has low > high")
            return None
        return (lo, hi)

    def read_inputs(self) -> tuple[Input, ...]:
        out = []
        for name, spec in self.table("inputs", "table [inputs]").items():
            where = f"input '{name}'"
            if not self.name_ok(name, where):
                continue
            if not isinstance(spec, dict):
                spec = {}
            for key in sorted(set(spec) - {"unit", "description"}):
                self.problem(where, f"unknown key {key!r}; valid keys are unit, description")
            out.append(Input(name, str(spec.get("unit", "")), str(spec.get("description", ""))))
        return tuple(out)

    def read_bonds(self) -> tuple[Bond, ...]:
        raw = self.data.get("bonds", [])
        if not isinstance(raw, list):
            self.problem("bonds", f"expected a list of bonds, found {_describe(raw)}")
            return ()
        bonds = []
        for i, spec in enumerate(raw, 1):
            where = f"bond {i}"
            if not isinstance(spec, dict):
                self.problem(where, f"expected a table with from and to, found {_describe(spec)}")
                continue
            if isinstance(spec.get("name"), str):
                where = f"bond '{spec['name']}'"
            for key in sorted(set(spec) - {"name", "from", "to", "description"}):
                self.problem(where, f"unknown key {key!r}; valid keys are name, from, to")
            ends = []
            for key in ("from", "to"):
                end = spec.get(key)
                if not isinstance(end, str) or not end:
                    self.problem(where, f"missing or invalid {key!r}: expected an element name "
                                 "or element.port")
                    break
                element, _, port = end.partition(".")
                ends.append(Endpoint(element, port))
            if len(ends) != 2:
                continue
            if "name" in spec:
                name, named = spec["name"], True
                if not self.name_ok(name, where):
                    continue
            else:
                name = "_".join(part for e in ends for part in (e.element, e.port) if part)
                named = False
            bonds.append(Bond(name, ends[0], ends[1], named))
        return tuple(bonds)

    def read_signals(self) -> tuple[Signal, ...]:
        raw = self.data.get("signals", [])
        if not isinstance(raw, list):
            self.problem("signals", f"expected a list of signal bonds, found {_describe(raw)}")
            return ()
        out = []
        for i, spec in enumerate(raw, 1):
            where = f"signal {i}"
            if not isinstance(spec, dict) or not all(
                    isinstance(spec.get(k), str) for k in ("from", "to")):
                self.problem(where, f"expected a table with from and to, found {spec!r}")
                continue
            for key in sorted(set(spec) - {"from", "to", "description"}):
                self.problem(where, f"unknown key {key!r}; valid keys are from, to")
            out.append(Signal(spec["from"], spec["to"]))
        return tuple(out)

    def read_elements(self, signals: tuple[Signal, ...]) -> tuple[Element, ...]:
        table = self.table("elements", "table [elements]")
        if not table and "elements" not in self.data:
            self.problem("table [elements]", "missing: a model needs elements")
        out = []
        for name, spec in table.items():
            element = self.read_element(name, spec, signals)
            if element is not None:
                out.append(element)
        return tuple(out)

    def read_element(self, name: str, spec: Any, signals) -> Element | None:
        where = f"element '{name}'"
        if not self.name_ok(name, where):
            self.unread(spec)
            return None
        if not isinstance(spec, dict):
            self.problem(where, f"expected a table with a kind, found {_describe(spec)}")
            return None
        if "kind" not in spec:
            self.problem(where, "missing key 'kind'; valid kinds are "
                         + ", ".join(k.value for k in ElementKind))
            self.unread(spec)
            return None
        try:
            kind = ElementKind.parse(spec["kind"])
        except ValueError as exc:
            self.problem(where, str(exc))
            self.unread(spec)
            return None
        where = f"element '{name}' ({kind.value})"
        allowed = KIND_KEYS[kind] | _COMMON
        for key in spec:
            if key not in allowed:
                valid = ", ".join(sorted(allowed - {"kind"}))
                self.problem(where, f"unknown key {key!r} for kind {kind.value}; valid keys are "
                             f"{valid}")
        ports = self.element_ports(kind, spec, where)
        params = dict(self.param_symbols)
        states = {}
        probe = Element(name, kind, ports)
        for p in ports:
            s = probe.state_name(p.name)
            if s is not None:
                states[s] = sympy.Symbol(s, real=True)
        sig = {}
        if kind.is_modulated:
            for s in signals:
                if s.target == name:
                    sig[s.source] = sympy.Symbol(s.source, real=True)
        laws: dict[str, Expression | None] = {}

        def law(key: str, names: dict, matrix: bool = False):
            if key in spec and key in KIND_KEYS[kind]:
                laws[key] = self.expr(spec[key], names, f"{where}, key '{key}'", matrix=matrix)

        if kind in (ElementKind.SE, ElementKind.SF):
            law("effort", params)
            law("flow", params)
        elif kind in (ElementKind.MSE, ElementKind.MSF):
            key = "effort" if kind is ElementKind.MSE else "flow"
            if key not in spec:
                self.problem(where, f"missing key {key!r}: a modulated source needs its {key} "
                             "as an expression of the signals bonded to it")
            law(key, params | sig)
        elif kind in (ElementKind.I, ElementKind.C):
            key = "flow" if kind is ElementKind.I else "effort"
            present = [k for k in (key, "energy") if k in spec]
            if len(present) != 1:
                self.problem(where, f"give exactly one of {key!r} (the law) or 'energy'; found "
                             + (", ".join(present) or "neither"))
            law(key, params | states)
            law("energy", params | states)
        elif kind in (ElementKind.R, ElementKind.MR):
            present = [k for k in ("effort", "flow") if k in spec]
            if len(present) != 1:
                self.problem(where, "give exactly one law: 'effort' (in f) or 'flow' (in e); "
                             "found " + (", ".join(present) or "neither"))
            local_e = {"f": sympy.Symbol("f", real=True)}
            local_f = {"e": sympy.Symbol("e", real=True)}
            law("effort", params | sig | local_e)
            law("flow", params | sig | local_f)
        elif kind.is_two_port:
            if "ratio" not in spec:
                self.problem(where, "missing key 'ratio' (the modulus)")
            law("ratio", params | sig)
        elif kind is ElementKind.SS:
            law("effort", params)
            law("flow", params)
        elif kind.is_field:
            self.field_laws(kind, spec, where, ports, params, states, law)
        initial = self.read_initial(kind, spec, where, ports, params)
        at = spec.get("at") if kind.is_detector else None
        if kind.is_detector:
            if not isinstance(at, str):
                self.problem(where, "missing key 'at': the junction or bond the detector reads")
                at = None
        integrate = spec.get("integrate", False)
        if not isinstance(integrate, bool):
            self.problem(where, f"integrate must be true or false, found {_describe(integrate)}")
            integrate = False
        desc = spec.get("description", "")
        if not isinstance(desc, str):
            self.problem(where, "description must be text")
            desc = ""
        return Element(name, kind, ports, initial=MappingProxyType(initial), at=at,
                       integrate=integrate, description=desc,
                       **{k: v for k, v in laws.items() if v is not None})

    def field_laws(self, kind, spec, where, ports, params, states, law):
        has_matrix = "mass_matrix" in spec
        if has_matrix == ("energy" in spec):
            self.problem(where, "give exactly one of 'energy' or 'mass_matrix' (+ 'potential')")
        if "potential" in spec and not has_matrix:
            self.problem(where, "'potential' goes with 'mass_matrix'; put it into 'energy'")
        law("energy", params | states)
        c_states = {s: v for s, v in states.items() if s.startswith("q_")}
        law("mass_matrix", params | c_states, matrix=True)
        law("potential", params | c_states)

    def element_ports(self, kind, spec, where) -> tuple[Port, ...]:
        if kind.is_one_port:
            return (Port(""),)
        if kind.is_two_port:
            return (Port("1"), Port("2"))
        if not kind.is_field:
            return ()
        raw = spec.get("ports")
        if not isinstance(raw, dict) or not raw:
            self.problem(where, "missing or empty 'ports': a table port -> \"I\" or \"C\", "
                         "e.g. ports = { x = \"C\", m = \"C\" }")
            return ()
        allowed = {ElementKind.C_FIELD: {"C"}, ElementKind.I_FIELD: {"I"},
                   ElementKind.IC_FIELD: {"I", "C"}}[kind]
        ports = []
        for pname, pkind in raw.items():
            if not isinstance(pname, str) or not re.match(r"[A-Za-z0-9][A-Za-z0-9_]{0,31}\Z",
                                                          pname):
                self.problem(where, f"port name {pname!r} is not an identifier")
                continue
            if not isinstance(pkind, str) or pkind not in allowed:
                self.problem(where, f"port '{pname}' has kind {pkind!r}; a {kind.value} takes "
                             + " or ".join(f'"{a}"' for a in sorted(allowed)))
                continue
            ports.append(Port(pname, StoragePort(pkind)))
        if kind is ElementKind.IC_FIELD and ports and len({p.storage for p in ports}) < 2:
            self.problem(where, "an IC-field needs both I- and C-ports; use an I-field or a "
                         "C-field")
        return tuple(ports)

    def read_initial(self, kind, spec, where, ports, params) -> dict[str, Expression]:
        if "initial" not in spec or "initial" not in KIND_KEYS[kind]:
            return {}
        raw = spec["initial"]
        out = {}
        if kind.is_field:
            if not isinstance(raw, dict):
                self.problem(where, "initial of a field is a table port -> value")
                return {}
            names = {p.name for p in ports}
            for pname, value in raw.items():
                if pname not in names:
                    self.problem(where, f"initial names port {pname!r}, which the field does "
                                 "not have; ports are " + ", ".join(sorted(names)))
                    continue
                e = self.expr(value, params, f"{where}, initial '{pname}'")
                if e is not None:
                    out[pname] = e
        else:
            e = self.expr(raw, params, f"{where}, key 'initial'")
            if e is not None:
                out[""] = e
        return out

    def read_ports(self) -> tuple[ExternalPort, ...]:
        out = []
        for name, spec in self.table("ports", "table [ports]").items():
            where = f"port '{name}'"
            if not self.name_ok(name, where):
                continue
            if not isinstance(spec, dict):
                self.problem(where, "expected a table with element and role")
                continue
            for key in sorted(set(spec) - {"element", "role", "description"}):
                self.problem(where, f"unknown key {key!r}; valid keys are element, role, "
                             "description")
            element = spec.get("element")
            if not isinstance(element, str):
                self.problem(where, "missing key 'element': a source element or an input")
                continue
            try:
                role = PortRole(spec.get("role"))
            except ValueError:
                self.problem(where, f"role {spec.get('role')!r} is not valid; valid roles are "
                             + ", ".join(r.value for r in PortRole))
                continue
            out.append(ExternalPort(name, element, role, str(spec.get("description", ""))))
        return tuple(out)

    def read_outputs(self, elements, inputs) -> tuple[Output, ...]:
        names = dict(self.param_symbols)
        for i in inputs:
            names[i.name] = sympy.Symbol(i.name, real=True)
        for e in elements:
            for s in e.state_names():
                names[s] = sympy.Symbol(s, real=True)
            if e.kind.is_detector or (e.kind in (ElementKind.SE, ElementKind.SF)
                                      and e.effort is None and e.flow is None):
                names[e.name] = sympy.Symbol(e.name, real=True)
        out = []
        for name, spec in self.table("outputs", "table [outputs]").items():
            where = f"output '{name}'"
            if not self.name_ok(name, where):
                continue
            shorthand = not isinstance(spec, dict)
            if shorthand:
                spec = {"expr": spec}
            for key in sorted(set(spec) - {"expr", "unit", "description"}):
                self.problem(where, f"unknown key {key!r}; valid keys are expr, unit, description")
            if "expr" not in spec:
                self.problem(where, "missing key 'expr'")
                continue
            e = self.expr(spec["expr"], names, where)
            if e is not None:
                out.append(Output(name, e, str(spec.get("unit", "")),
                                  str(spec.get("description", "")), shorthand))
        return tuple(out)


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{type(value).__name__} {text}"
