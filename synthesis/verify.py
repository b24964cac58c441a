"""``bondsynth verify``: certify a model's passivity with respect to its ports.

:func:`verify_model` derives the state equations, takes the storage (the
stored energy H by default) and the supply (the power of the external ports,
all roles, by default), runs :func:`synthesis.passivity.verify_passivity` and
returns a :class:`VerifyResult` the command line prints as text, LaTeX or
JSON (exit status 1 unless the result holds).

A model may declare other choices in an optional ``[control.passivity]``
table; every expression is parsed by the whitelist parser with the model's
names (parameters, states, inputs, outputs, bond variables ``e_<bond>``/
``f_<bond>``, and the names of the signals ``psi`` declares)::

    [control.passivity]
    storage = "p_M**2/(2*m) + k*q_K**2/2"     # default: the stored energy H
    supply = "F*p_M/m"                        # default: the ports' power (scaled)
    scalings = { operator = "rho" }           # power scaling per port (default 1)
    roles = ["operator", "environment"]       # ports in the default supply (default all)
    psi = { v = "p_M/m" }                     # named signals (or a list of expressions)
    assume = ["g2 - sign(z)*Delta"]           # declared facts: each expression >= 0

When the proof fails, the counterexample comes with a power audit: the power
each internal source (not a port) and each resistor delivers into the machine
at that point, the largest named as responsible. For the first seed's plant
this is the valve, a modulated flow source whose law depends on P_L: it
stores nothing, so with x_v held constant it is not passive with respect to
its absorbed power −P_L·Q_L.

Examples
--------
>>> from bondgraph import load_model
>>> r = verify_model(load_model("mass_spring_damper"))
>>> r.holds, r.exit_status
(True, 0)
>>> from bondgraph import loads_model
>>> from bondgraph.registry import resolve_model
>>> text, _ = resolve_model("mass_spring_damper")      # the same machine, damper flipped
>>> r = verify_model(loads_model(text.replace('effort = "b*f"', 'effort = "-b*f"')),
...                  samples=300)
>>> r.holds, r.exit_status, r.audit[0].label
(False, 1, 'R:D')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import sympy

from bondgraph.causality import assign_causality
from bondgraph.elements import BondGraph, ElementKind
from bondgraph.equations import derive_state_equations
from bondgraph.expressions import parse_expression
from bondgraph.parameters import evaluate, numeric_value

from .certificate import PassivityResult
from .counterexample import DEFAULT_SAMPLES
from .errors import SynthesisError
from .passivity import verify_passivity
from .signs import Nonnegative
from .supply import StorageFunction, SupplyRate, _effort_label, _flow_label, model_names

__all__ = ["ElementPower", "VerifyResult", "verify_model"]

_KEYS = {"storage", "supply", "scalings", "roles", "psi", "assume"}


@dataclass(frozen=True)
class ElementPower:
    """The power an element delivers into the rest of the machine.

    Attributes
    ----------
    label : str
        ``MSf:valve``, ``R:D``.
    power : sympy.Expr
        In the states and inputs.
    text : str
        ``e*f`` with readable names.
    value : float or None
        At the counterexample.
    """

    label: str
    power: sympy.Expr
    text: str
    value: float | None = None


@dataclass(frozen=True)
class VerifyResult:
    """What ``bondsynth verify`` prints.

    Attributes
    ----------
    model : str
    result : PassivityResult
    storage : StorageFunction
    supply : SupplyRate
    declared : bool
        Whether a ``[control.passivity]`` table was used.
    audit : tuple of ElementPower
        At a counterexample: internal sources and resistors, largest delivered power first.
    findings : tuple of str
        Plain sentences on what failed and why.
    """

    model: str
    result: PassivityResult
    storage: StorageFunction
    supply: SupplyRate
    declared: bool = False
    audit: tuple[ElementPower, ...] = ()
    findings: tuple[str, ...] = ()

    @property
    def holds(self) -> bool | None:
        """True (certificate), False (counterexample) or None (undecided)."""
        return self.result.holds

    @property
    def exit_status(self) -> int:
        """0 when the certificate holds, 1 otherwise."""
        return 0 if self.holds else 1

    def describe(self) -> str:
        """The report as text."""
        what = "declared in [control.passivity]" if self.declared else "the model's defaults"
        lines = [f"model {self.model}: passivity with respect to its ports ({what})",
                 f"  storage {self.storage.name} = {self.storage.expr}",
                 "  supply  s = " + str(self.supply.expr)]
        for t in self.supply.terms:
            lines.append(f"          {t.describe()}")
        for p in self.supply.signal_ports:
            lines.append(f"          {p}: a command signal, no power")
        lines.append(self.result.describe())
        if self.audit:
            lines.append("  power delivered into the machine at this point:")
            for a in self.audit:
                val = "?" if a.value is None else f"{a.value:.6g}"
                lines.append(f"    {a.label}: {a.text} = {val}")
        for f in self.findings:
            lines.append(f"  finding: {f}")
        verdict = {True: "PASSIVE (certificate re-checked)", False: "NOT PASSIVE (counterexample)",
                   None: "UNDECIDED"}[self.holds]
        lines.append(f"verdict: {verdict}; exit status {self.exit_status}")
        return "\n".join(lines)

    def to_latex(self) -> str:
        """The certificate's identity (or the failing residual) in LaTeX."""
        if self.result.holds:
            return self.result.certificate.to_latex()
        return (rf"\dot W - s = {sympy.latex(self.result.residual)} \not\le 0"
                if self.result.holds is False else
                rf"\dot W - s = {sympy.latex(self.result.residual)}")

    def to_dict(self) -> dict[str, Any]:
        """One JSON object (expressions as strings sympify reads)."""
        d = {"model": self.model, "holds": self.holds, "declared": self.declared,
             "storage": str(self.storage.expr), "supply": str(self.supply.expr),
             "supply_terms": [{"port": t.name, "scale": str(t.scale), "effort": str(t.effort),
                               "flow": str(t.flow)} for t in self.supply.terms],
             "signal_ports": list(self.supply.signal_ports),
             "audit": [{"element": a.label, "power": str(a.power), "text": a.text,
                        "value": a.value} for a in self.audit],
             "findings": list(self.findings)}
        d.update({k: v for k, v in self.result.to_dict().items() if k != "holds"})
        return d


def _parse(text, names, where, graph):
    if not isinstance(text, str):
        raise SynthesisError(f"{graph.source or graph.name}: [control.passivity] {where} must "
                             f"be an expression string; got {text!r}")
    return parse_expression(text, names, where=f"[control.passivity] {where}",
                            source=graph.source)


def _declared(graph: BondGraph, eqs, names):
    table = graph.control.get("passivity") if hasattr(graph.control, "get") else None
    if table is None:
        return None
    if not hasattr(table, "items"):
        raise SynthesisError(f"{graph.source or graph.name}: [control.passivity] must be a "
                             "table")
    unknown = sorted(set(table) - _KEYS)
    if unknown:
        raise SynthesisError(f"{graph.source or graph.name}: [control.passivity] has unknown "
                             f"key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(_KEYS))}")
    out: dict = {}
    names = dict(names)
    psi = table.get("psi")
    if psi is not None:
        if hasattr(psi, "items"):
            out["psi"] = {}
            for k, v in psi.items():
                if k in names:
                    raise SynthesisError(f"{graph.source or graph.name}: [control.passivity] "
                                         f"psi name '{k}' is already a name of the model")
                sym = sympy.Symbol(k, real=True)
                out["psi"][sym] = _parse(v, names, f"psi '{k}'", graph)
            names.update({s.name: s for s in out["psi"]})
        else:
            out["psi"] = [_parse(v, names, f"psi[{i}]", graph) for i, v in enumerate(psi)]
    if "storage" in table:
        out["storage"] = _parse(table["storage"], names, "storage", graph)
    if "supply" in table:
        out["supply"] = _parse(table["supply"], names, "supply", graph)
    out["scalings"] = dict(table.get("scalings", {}))
    out["roles"] = table.get("roles")
    out["assume"] = [Nonnegative(_parse(v, names, f"assume[{i}]", graph),
                                 f"declared in [control.passivity]: {v} >= 0")
                     for i, v in enumerate(table.get("assume", []))]
    return out


def _search_domain(graph: BondGraph, eqs):
    params = {p.name: p for p in graph.parameters}
    values, ranges = {}, {}
    for p in graph.parameters:
        sym = p.symbol
        if p.range is not None:
            ranges[sym] = p.range
        if p.value is None:
            continue
        v = p.value.value
        if v.free_symbols:
            values[sym] = v            # derived: evaluated from the drawn base values
        else:
            num = numeric_value(p, params)
            if num is not None:
                values[sym] = num
    box = {}
    for el in graph.elements:
        for port, expr in el.initial.items():
            name = el.state_name(port)
            try:
                x0 = evaluate(expr.value, params)
            except (TypeError, ValueError):
                x0 = None
            if name is None or x0 is None:
                continue
            scale = abs(x0) if x0 != 0 else 1.0
            box[name] = (x0 - scale, x0 + scale)
    return values, ranges, box


def _output_label(eqs, expr) -> str | None:
    """The name of a declared output equal to ``expr`` (structurally), if any."""
    for y, h in zip(eqs.outputs, eqs.output_map):
        if h == expr or (sympy.count_ops(h) < 200 and sympy.expand(h - expr) == 0):
            return y.name
    return None


def _signal_value(graph: BondGraph, eqs, name: str, rep: dict) -> float | None:
    """The value of a signal (input, state, output or detector) at a point."""
    for sym, v in rep.items():
        if str(sym) == name:
            return float(v)
    expr = None
    for y, h in zip(eqs.outputs, eqs.output_map):
        if y.name == name:
            expr = h
    if expr is None:
        try:
            det = graph.element(name)
        except KeyError:
            return None
        if det.kind.is_detector and det.at is not None:
            bonds = [b for b in graph.bonds if b.name == det.at] or list(graph.bonds_at(det.at))
            if bonds:
                key = bonds[0].effort if det.kind is ElementKind.DE else bonds[0].flow
                expr = eqs.bond_variables[key]
    if expr is None:
        return None
    v = sympy.N(expr.xreplace(rep), 15)
    return float(v) if v.is_number and v.is_real else None


def _audit(graph: BondGraph, eqs, port_elements: set) -> list[ElementPower]:
    out = []
    for el in graph.elements:
        internal_source = el.kind.is_source and el.name not in port_elements
        if not (internal_source or el.kind in (ElementKind.R, ElementKind.MR)):
            continue
        bonds = graph.bonds_at(el.name)
        if len(bonds) != 1:
            continue
        b = bonds[0]
        away = 1 if b.tail.element == el.name else -1   # +1: power leaves the element
        e, f = eqs.bond_variables[b.effort], eqs.bond_variables[b.flow]
        e_lab = (_effort_label(graph, b) or _output_label(eqs, e)
                 or (el.name if el.kind in (ElementKind.SE, ElementKind.MSE) else b.effort))
        f_lab = (_flow_label(graph, b) or _output_label(eqs, f)
                 or (el.name if el.kind in (ElementKind.SF, ElementKind.MSF) else b.flow))
        text = f"{e_lab}*{f_lab}" if away > 0 else f"-{e_lab}*{f_lab}"
        out.append(ElementPower(el.label, away * e * f, text))
    return out


def verify_model(graph: BondGraph, *, samples: int = DEFAULT_SAMPLES, seed: int = 0,
                 progress: Callable[[str], None] | None = None) -> VerifyResult:
    """Certify a model's passivity with respect to its ports, or refute it with a point.

    Parameters
    ----------
    graph : BondGraph
        The model (``bondgraph.load_model``).
    samples, seed : int, keyword-only
        The counterexample search.
    progress : callable, keyword-only
        Called with a short message per step (the command line prints them on stderr).

    Returns
    -------
    VerifyResult

    Raises
    ------
    SynthesisError
        A malformed ``[control.passivity]`` table.
    bondgraph.errors.BondGraphError
        The model's causality or equations cannot be derived.
    """
    say = progress or (lambda message: None)
    say(f"{graph.name}: causality and state equations")
    eqs = derive_state_equations(graph, assign_causality(graph))
    names = model_names(graph, eqs)
    decl = _declared(graph, eqs, names)
    declared = decl is not None
    decl = decl or {"scalings": {}, "roles": None, "assume": []}
    if "storage" in decl:
        storage = StorageFunction(decl["storage"], "W")
    else:
        storage = StorageFunction.from_equations(eqs)
    if "supply" in decl:
        supply = SupplyRate.of(decl["supply"])
    else:
        supply = SupplyRate.from_ports(graph, eqs, scalings=decl["scalings"],
                                       roles=decl["roles"])
    values, ranges, box = _search_domain(graph, eqs)
    try:
        result = verify_passivity(eqs, storage, supply, psi=decl.get("psi"),
                                  assumptions=decl["assume"], samples=samples, seed=seed,
                                  box=box, parameter_values=values, parameter_ranges=ranges,
                                  progress=say)
    except SynthesisError as exc:
        where = graph.source or f"model '{graph.name}'"
        if str(exc).startswith(where):
            raise
        raise SynthesisError(f"{where}: {exc}") from None
    audit: tuple = ()
    findings: list[str] = []
    if result.counterexample is not None:
        cx = result.counterexample
        rep = {k: sympy.Float(v, 30) for k, v in cx.point.items()}
        items = []
        for a in _audit(graph, eqs, {p.element for p in graph.ports}):
            v = sympy.N(a.power.xreplace(rep), 15)
            val = float(v) if v.is_number and v.is_real else None
            items.append(ElementPower(a.label, a.power, a.text, val))
        items.sort(key=lambda a: -(a.value if a.value is not None else float("-inf")))
        audit = tuple(items)
        if audit and audit[0].value is not None and audit[0].value > 0:
            top = audit[0]
            el = graph.element(top.label.split(":", 1)[1])
            mods = [s.source for s in graph.signals_to(el.name)]
            vals = [(m, _signal_value(graph, eqs, m, rep)) for m in mods]
            at = ", ".join(f"{m} = {v:.4g}" for m, v in vals if v is not None)
            held = f" (with {at} held constant)" if at else ""
            findings.append(
                f"{top.label} delivers {top.text} = {top.value:.6g} into the machine at the "
                f"counterexample{held}; it stores no energy, so it is not passive with "
                f"respect to the power it absorbs, -({top.text}).")
    elif result.holds is None:
        findings.append("neither a certificate nor a counterexample was found: " +
                        result.reason)
    return VerifyResult(graph.name, result, storage, supply, declared, audit, tuple(findings))
