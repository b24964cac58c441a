"""The control objective of a model file: the ``[control]`` table, read and checked.

A model file declares what the controller must achieve and how bondsynth
derives it::

    [control]
    sample_rate = 1000.0                          # Hz; the controller's loop rate
    measured = ["q", "qdot", "x_v", "P_L"]         # declared outputs the controller reads
    supply = "s_total"                             # the supply rate of the closed loop
    steps = ["valve", "coordination", "implementation"]

    [control.valve]                                # one table per step, in order
    procedure = "passify_valve"
    valve = "valve"
    ...

Each step names a **procedure** (a function of :mod:`synthesis`) and its
options; the options of each procedure are listed in :data:`PROCEDURES`.
Expressions are parsed by the whitelist parser
(:func:`bondgraph.expressions.parse_expression`) over the model's parameters
and the names that earlier steps introduce (a gain such as ``lambda_E`` that
the file does not declare as a parameter becomes a new positive symbol where
the procedure allows it: the keys of kind ``"gains"``). Nothing from the file
reaches ``eval`` or ``sympify``.

The ``[control.passivity]`` table (read by :func:`synthesis.verify.verify_model`)
may sit beside the steps.

Examples
--------
>>> from bondgraph import load_model
>>> obj = read_objective(load_model("handwheel_servo_ram"))
>>> obj.sample_rate, [s.procedure for s in obj.steps]
(1000.0, ['passify_valve', 'coordination_law', 'flywheel'])
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import sympy

from bondgraph.elements import BondGraph
from bondgraph.errors import ParseError
from bondgraph.expressions import parse_expression

from .errors import SynthesisError
from .procedures import PROCEDURES

__all__ = ["PROCEDURES", "StepSpec", "ControlObjective", "read_objective"]

_TOP_KEYS = {"sample_rate": "a number (Hz)", "measured": "a list of output names",
             "supply": "an output name or an expression", "steps": "a list of step names",
             "passivity": "a table (read by bondsynth verify)",
             "ranges": "a table: measured signal = [low, high], the operating range"}


@dataclass(frozen=True)
class StepSpec:
    """One step of the synthesis pipeline as the file declares it.

    Attributes
    ----------
    name : str
        The step's table name (``[control.<name>]``).
    procedure : str
        The procedure it runs (a key of :data:`PROCEDURES`).
    options : mapping
        The options, converted: expressions as sympy, names as str, numbers as float.
    raw : mapping
        The options as written (for messages and JSON).
    """

    name: str
    procedure: str
    options: Mapping[str, Any]
    raw: Mapping[str, Any]

    def option(self, key: str, default=None):
        """The converted option ``key`` (``default`` when the file leaves it out)."""
        return self.options.get(key, default)


@dataclass(frozen=True)
class ControlObjective:
    """The ``[control]`` table of a model, checked.

    Attributes
    ----------
    sample_rate : float
        The controller's loop rate in Hz (default 1000).
    measured : tuple of str
        Declared outputs the controller reads.
    supply : sympy.Expr
        The supply rate the closed loop must be passive with respect to, in the
        model's states, inputs and parameters (an output's expression when the
        file names an output).
    supply_name : str
        The output named, or the expression as written.
    steps : tuple of StepSpec
        The pipeline, in order.
    new_symbols : mapping of str to sympy.Symbol
        Names the steps introduce (undeclared gains), positive.
    ranges : mapping of str to (float, float)
        The operating range of each measured signal that ``[control].ranges``
        declares (code generation validates the generated controller there).
    source : str
        The file, for messages.
    """

    sample_rate: float
    measured: tuple
    supply: sympy.Expr
    supply_name: str
    steps: tuple
    new_symbols: Mapping[str, sympy.Symbol]
    source: str
    ranges: Mapping[str, tuple] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def sample_period(self) -> float:
        """1/sample_rate in seconds."""
        return 1.0 / self.sample_rate

    def step(self, procedure: str) -> StepSpec | None:
        """The first step running ``procedure``, or None."""
        return next((s for s in self.steps if s.procedure == procedure), None)


class _Reader:
    def __init__(self, graph: BondGraph):
        self.g = graph
        self.src = graph.source or graph.name
        self.names: dict[str, sympy.Basic] = {p.name: p.symbol for p in graph.parameters}
        self.new: dict[str, sympy.Symbol] = {}
        self.outputs = {o.name: o for o in graph.outputs}
        self.elements = {e.name for e in graph.elements}

    def fail(self, where: str, message: str):
        raise SynthesisError(f"{self.src}: {where} {message}")

    def expr(self, text, where: str, names=None):
        if isinstance(text, bool) or not isinstance(text, (str, int, float)):
            self.fail(where, f"expected an expression (a string or a number), found {text!r}")
        if isinstance(text, (int, float)):
            if not math.isfinite(text):
                self.fail(where, f"expected a finite number, found {text!r}")
            return sympy.nsimplify(text, rational=True) if isinstance(text, float) else \
                sympy.Integer(text)
        try:
            return parse_expression(text, names if names is not None else self._all(),
                                    where=where, source=self.g.source)
        except ParseError as exc:
            raise SynthesisError(str(exc)) from exc

    def _all(self):
        return {**self.names, **self.new}

    def gain(self, text, where: str):
        if isinstance(text, str) and text.isidentifier() and text not in self._all():
            if text in self.outputs or text in self.elements:
                self.fail(where, f"'{text}' is an output or element of the model, not a gain")
            self.new[text] = sympy.Symbol(text, positive=True)
        return self.expr(text, where)

    def option(self, step: str, key: str, kind: str, value):
        where = f"[control.{step}].{key}"
        if kind == "element":
            if not isinstance(value, str) or value not in self.elements:
                self.fail(where, f"expected the name of an element of the model, found {value!r}")
            return value
        if kind == "output":
            if not isinstance(value, str) or value not in self.outputs:
                self.fail(where, f"expected a declared output (one of "
                          f"{', '.join(sorted(self.outputs)) or 'none'}), found {value!r}")
            return value
        if kind == "name":
            if not isinstance(value, str) or not value.isidentifier():
                self.fail(where, f"expected an identifier, found {value!r}")
            return value
        if kind == "names":
            if not isinstance(value, list) or not all(isinstance(v, str) and v.isidentifier()
                                                       for v in value) or not value:
                self.fail(where, f"expected a non-empty list of names, found {value!r}")
            return tuple(value)
        if kind == "gains":
            if not isinstance(value, list) or not value:
                self.fail(where, f"expected a non-empty list of gains, found {value!r}")
            return tuple(self.gain(v, f"{where}[{i}]") for i, v in enumerate(value))
        if kind == "number":
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                self.fail(where, f"expected a positive number, found {value!r}")
            return float(value)
        if kind == "table":
            if not isinstance(value, dict):
                self.fail(where, f"expected a table of name = expression, found {value!r}")
            return MappingProxyType({k: self.expr(v, f"{where}.{k}") for k, v in value.items()})
        return self.expr(value, where)

    def step(self, name: str) -> StepSpec:
        table = self.g.control.get(name)
        if not isinstance(table, Mapping):
            self.fail("[control].steps", f"lists the step '{name}' but there is no table "
                      f"[control.{name}]; add one with a 'procedure' key")
        proc = table.get("procedure")
        if not isinstance(proc, str) or proc not in PROCEDURES:
            self.fail(f"[control.{name}]", f"'procedure' must be one of "
                      f"{', '.join(sorted(PROCEDURES))}; found {proc!r}")
        schema = PROCEDURES[proc]
        unknown = sorted(set(table) - set(schema) - {"procedure", "description"})
        if unknown:
            self.fail(f"[control.{name}]", f"unknown key(s) {', '.join(unknown)} for procedure "
                      f"'{proc}'; valid keys: {', '.join(sorted(schema))}")
        options: dict[str, Any] = {}
        for key, (kind, required) in schema.items():
            if key not in table:
                if required:
                    self.fail(f"[control.{name}]", f"missing key '{key}' (procedure '{proc}')")
                continue
            options[key] = self.option(name, key, kind, table[key])
            if kind == "name":
                self.names[options[key]] = sympy.Symbol(options[key], real=True)
        return StepSpec(name, proc, MappingProxyType(options), MappingProxyType(dict(table)))


def read_objective(graph: BondGraph) -> ControlObjective | None:
    """Read and check a model's ``[control]`` table.

    Parameters
    ----------
    graph : BondGraph

    Returns
    -------
    ControlObjective or None
        None when the model has no ``steps`` in ``[control]`` (nothing to synthesize).

    Raises
    ------
    SynthesisError
        Naming the file and the key: an unknown key, a step without its table,
        an unknown procedure or option, a missing option, an expression outside
        the whitelist or with an unknown name, a measured name that is not an
        output.

    Examples
    --------
    >>> from bondgraph import load_model
    >>> read_objective(load_model("rlc_circuit")) is None
    True
    """
    control = graph.control
    if "steps" not in control:
        return None
    r = _Reader(graph)
    steps = control.get("steps")
    if not isinstance(steps, list) or not steps or not all(isinstance(s, str) for s in steps):
        r.fail("[control].steps", f"expected a non-empty list of step names, found {steps!r}")
    if len(set(steps)) != len(steps):
        r.fail("[control].steps", f"lists a step twice: {steps!r}")
    for key in control:
        if key not in _TOP_KEYS and key not in control.get("steps", []):
            r.fail("[control]", f"unknown key or table '{key}'; valid keys: "
                   f"{', '.join(sorted(_TOP_KEYS))} and the tables of the listed steps")
    rate = control.get("sample_rate", 1000.0)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) \
            or rate <= 0:
        r.fail("[control].sample_rate", f"expected a positive number of Hz, found {rate!r}")
    measured = control.get("measured", [])
    if not isinstance(measured, list):
        r.fail("[control].measured", f"expected a list of output names, found {measured!r}")
    for m in measured:
        if not isinstance(m, str):
            r.fail("[control].measured", f"expected a list of output names, found {m!r} in it")
        if m not in r.outputs:
            r.fail("[control].measured", f"'{m}' is not a declared output; the controller "
                   f"measures outputs (declared: {', '.join(sorted(r.outputs))})")
    supply_text = control.get("supply")
    if supply_text is None:
        r.fail("[control]", "missing key 'supply': the supply rate the closed loop must be "
               "passive with respect to (an output name or an expression)")
    if isinstance(supply_text, str) and supply_text in r.outputs:
        supply = None               # resolved from the output map by the pipeline
    else:
        supply = r.expr(supply_text, "[control].supply")
    ranges = control.get("ranges", {})
    if not isinstance(ranges, dict):
        r.fail("[control].ranges", f"expected a table of signal = [low, high], found {ranges!r}")
    checked = {}
    for k, v in ranges.items():
        if k not in measured:
            r.fail(f"[control].ranges.{k}", "is not a measured signal (list it in "
                   "[control].measured)")
        ok = (isinstance(v, list) and len(v) == 2
              and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                      and math.isfinite(x) for x in v) and v[0] < v[1])
        if not ok:
            r.fail(f"[control].ranges.{k}", f"expected [low, high] with low < high, finite "
                   f"numbers; found {v!r}")
        checked[k] = (float(v[0]), float(v[1]))
    specs = tuple(r.step(s) for s in steps)
    return ControlObjective(sample_rate=float(rate), measured=tuple(measured),
                            supply=supply, supply_name=str(supply_text), steps=specs,
                            new_symbols=MappingProxyType(dict(r.new)), source=r.src,
                            ranges=MappingProxyType(checked))
