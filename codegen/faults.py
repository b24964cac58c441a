"""Fault injection for closed-loop simulations: the ``faults = { ... }`` key of a scenario.

A scenario (:mod:`codegen.scenario`) may declare faults of the world around
the controller; :func:`codegen.simulate.simulate` applies them, so the
generated controller code runs unchanged and its fault flags are recorded::

    [scenarios.stuck_sensor]
    duration = 3.0
    inputs = { T_q = "0.05*sin(2*pi*t) - 0.1*qdot", F_env = "0" }
    faults = { dropout = { signal = "q", from = 1.0, to = 1.2 }, delay = { samples = 1 } }
    default = false                      # not simulated by a full `bondsynth run`

The keys of ``faults`` (every one optional):

========================  =========================================================
``law``                   **plant side.** ``{ element = "valve", signal = "x_v",
                          stroke = 1.0e-3, deadband = 5.0e-5, saturation = 2.0e-4 }``
                          (or a list of such tables): the constitutive law of a
                          modulated element is limited. Its input ``signal`` is
                          clamped to ``±stroke`` (a spool stroke limit: the
                          metering opening cannot exceed the stroke), then a
                          deadband of half-width ``deadband`` is removed
                          (an overlapped spool: no flow while
                          ``|signal| <= deadband``, opening
                          ``signal − deadband·sgn(signal)`` beyond), and the
                          law's value is clamped to ``±saturation`` (a flow
                          saturation). Declared outputs keep their declared
                          expressions; the spool's own motion is not stopped
                          (no end-stop impact is modelled).
``commands``              **actuator side.** ``{ F_q = { saturation = 0.1,
                          deadband = 1.0e-3 } }``: the plant receives
                          ``clamp(dead(u), ±saturation)`` instead of the
                          command ``u`` the controller computed (the trajectory
                          records the computed command).
``dropout``               **sensor side.** ``{ signal = "q", from = 1.0, to = 1.2 }``
                          (or a list): over the samples ``from <= t < to`` the
                          controller receives the last value before ``from``
                          (a held value).
``delay``                 **sensor side.** ``{ samples = 1, signals = ["q"] }``:
                          the measured signals (default all) reach the
                          controller ``samples`` control periods late (the
                          first sample is repeated at the start).
``release``               ``2.0``: at ``t >= 2.0`` s every exogenous input of an
                          operator port is 0 (the hand lets go; its damping
                          goes too).
``controller_state``      ``{ fdot = 0.05 }``: the controller's initial state
                          entries by name (a nearly depleted flywheel or tank).
========================  =========================================================

Sensor noise and quantisation are the scenario keys ``noise`` and
``quantisation``; a hard wall, a load pressure near the supply pressure and
other environment faults are laws of the exogenous ``inputs``. Sensor faults
act after noise and quantisation, in the order delay, then dropout.

Structural preconditions: a ``law`` element is modulated (MSe, MSf, MR, MTF,
MGY) with a scalar ``effort`` or ``flow`` law that uses ``signal``; dropout and
delay signals are measured by the controller (checked by the simulation).

Examples
--------
>>> from bondgraph import load_model
>>> from codegen.plant import plant_from_graph
>>> g = load_model("mass_spring_damper")
>>> plant = plant_from_graph(g, commands=["F"])
>>> faults = read_faults({"commands": {"F": {"saturation": 2.0}},
...                       "dropout": {"signal": "x", "from": 0.002, "to": 0.004}},
...                      graph=g, plant=plant)
>>> print(faults.describe())
command F: saturation 2
dropout of x for 0.002 <= t < 0.004 s
>>> sensor_sources(faults, ("x",), samples=6, period=1e-3)[:, 0].tolist()
[0, 1, 1, 1, 4, 5]

References
----------
B. Hannaford and J.-H. Ryu, "Time-domain passivity control of haptic
interfaces", IEEE Trans. Robotics and Automation 18(1), 2002 (sampling, stiff
virtual walls and the passivity observer checked in the fault runs); P. Y. Li
and K. Krishnaswamy, Int. J. Fluid Power 5(2), 2004, Sec. 5.3 (the flywheel's
energy floor) and Eq 3 (the valve law the ``law`` limits act on).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import sympy

from bondgraph import BondGraph, Expression, PortRole, assign_causality, derive_state_equations

from .errors import ScenarioError
from .plant import TIME, Plant, plant_from_graph

__all__ = ["Faults", "LawLimit", "CommandLimit", "Dropout", "read_faults", "faulted_plant",
           "released_inputs", "sensor_sources", "controller_initial", "FAULT_KEYS"]

#: The keys of a scenario's ``faults`` table.
FAULT_KEYS = ("law", "commands", "dropout", "delay", "release", "controller_state")


@dataclass(frozen=True)
class LawLimit:
    """Limits on one element's constitutive law (plant side; module docstring)."""

    element: str
    signal: str | None = None
    stroke: float | None = None
    deadband: float | None = None
    saturation: float | None = None

    def describe(self) -> str:
        """One line of text."""
        parts = [f"{k} {getattr(self, k):g}" for k in ("stroke", "deadband", "saturation")
                 if getattr(self, k) is not None]
        on = f" (signal {self.signal})" if self.signal else ""
        return f"law of {self.element}{on}: " + ", ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class CommandLimit:
    """Saturation and deadband of one command as the plant receives it (actuator side)."""

    command: str
    saturation: float | None = None
    deadband: float | None = None

    def describe(self) -> str:
        """One line of text."""
        parts = [f"{k} {getattr(self, k):g}" for k in ("saturation", "deadband")
                 if getattr(self, k) is not None]
        return f"command {self.command}: " + ", ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Dropout:
    """A sensor dropout: ``signal`` is held over ``start <= t < stop`` (sensor side)."""

    signal: str
    start: float
    stop: float

    def describe(self) -> str:
        """One line of text."""
        return f"dropout of {self.signal} for {self.start:g} <= t < {self.stop:g} s"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Faults:
    """The checked ``faults`` table of a scenario (empty: no fault).

    Attributes
    ----------
    laws : tuple of LawLimit
    commands : tuple of CommandLimit
    dropouts : tuple of Dropout
    delay : int
        Control periods of sensor delay (0: none).
    delayed : tuple of str
        The delayed signals (empty: every measured signal).
    release : float or None
        Time at which the operator's inputs become 0.
    controller_state : mapping of str to float
        Initial controller-state entries by name.
    """

    laws: tuple = ()
    commands: tuple = ()
    dropouts: tuple = ()
    delay: int = 0
    delayed: tuple = ()
    release: float | None = None
    controller_state: Mapping[str, float] = field(
        default_factory=lambda: MappingProxyType({}))

    @property
    def empty(self) -> bool:
        """True when nothing is injected."""
        return not (self.laws or self.commands or self.dropouts or self.delay
                    or self.release is not None or self.controller_state)

    def describe(self) -> str:
        """One line per fault."""
        lines = [x.describe() for x in (*self.laws, *self.commands, *self.dropouts)]
        if self.delay:
            lines.append(f"sensor delay of {self.delay} sample(s) on "
                         + (", ".join(self.delayed) or "every measured signal"))
        if self.release is not None:
            lines.append(f"operator released at t = {self.release:g} s")
        if self.controller_state:
            lines.append("controller initial state: " + ", ".join(
                f"{k} = {v:g}" for k, v in self.controller_state.items()))
        return "\n".join(lines) or "no fault"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"laws": [x.to_dict() for x in self.laws],
                "commands": [x.to_dict() for x in self.commands],
                "dropouts": [x.to_dict() for x in self.dropouts], "delay": self.delay,
                "delayed": list(self.delayed), "release": self.release,
                "controller_state": dict(self.controller_state)}


# --------------------------------------------------------------------------- reading
class _Reader:
    def __init__(self, fail: Callable[[str, str], Exception]):
        self.fail = fail

    def table(self, value, key: str, keys: Sequence[str]) -> Mapping:
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a table {{ {', '.join(f'{k} = ...' for k in keys)} "
                            f"}}, found {type(value).__name__} {value!r}")
        unknown = [k for k in value if k not in keys]
        if unknown:
            raise self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                            f"unknown key; expected one of "
                            f"{', '.join(keys)}")
        return value

    def tables(self, value, key: str, keys: Sequence[str]) -> list:
        items = value if isinstance(value, list) else [value]
        return [self.table(v, key, keys) for v in items]

    def number(self, value, key: str, *, positive: bool = False,
               signed: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(float(value)):
            raise self.fail(key, f"expected a finite number, found {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"expected a positive number, found {value!r}")
        if value < 0 and not signed:
            raise self.fail(key, f"expected a number >= 0, found {value!r}")
        return float(value)

    def optional(self, spec: Mapping, name: str, key: str) -> float | None:
        return None if name not in spec else self.number(spec[name], f"{key}.{name}",
                                                         positive=True)


def _law_of(element):
    law = element.flow if element.flow is not None else element.effort
    if law is None or not element.kind.is_modulated or not isinstance(law.value, sympy.Expr):
        return None
    return law


def read_faults(table, *, graph: BondGraph, plant: Plant,
                fail: Callable[[str, str], Exception] | None = None) -> Faults:
    """Check a scenario's ``faults`` table (keys in the module docstring).

    Parameters
    ----------
    table : mapping
        The TOML table.
    graph : BondGraph
    plant : Plant
        Its plant (command and output names).
    fail : callable, keyword-only, optional
        ``fail(key, message)`` → the exception to raise (the scenario reader
        names the file and scenario); default a :class:`ScenarioError`.

    Returns
    -------
    Faults

    Raises
    ------
    ScenarioError
        An unknown key or name, a value of the wrong type or range.
    """
    if fail is None:
        def fail(key, message):
            return ScenarioError(message, source=graph.source, key=key)
    r = _Reader(lambda key, message: fail(f"faults.{key}" if key else "faults", message))
    spec = r.table(table, "", FAULT_KEYS)
    laws = []
    for item in r.tables(spec.get("law", []), "law",
                         ("element", "signal", "stroke", "deadband", "saturation")):
        name = item.get("element")
        element = next((e for e in graph.elements if e.name == name), None)
        law = _law_of(element) if element is not None else None
        if law is None:
            modulated = [e.name for e in graph.elements if _law_of(e) is not None]
            raise r.fail("law.element", f"{name!r} is not a modulated element with a scalar "
                         f"law; expected one of {', '.join(modulated) or 'none'}")
        signal = item.get("signal")
        if signal is not None and signal not in law.free_names:
            raise r.fail("law.signal", f"{signal!r} is not used by the law of '{name}'; it "
                         f"uses {', '.join(sorted(law.free_names))}")
        limit = LawLimit(name, signal, r.optional(item, "stroke", "law"),
                         r.optional(item, "deadband", "law"),
                         r.optional(item, "saturation", "law"))
        if signal is None and (limit.stroke is not None or limit.deadband is not None):
            raise r.fail("law.signal", "stroke and deadband act on the law's input; give "
                         "signal = \"<name>\"")
        laws.append(limit)
    commands = []
    table_c = r.table(spec.get("commands", {}), "commands", plant.commands)
    for name, item in table_c.items():
        item = r.table(item, f"commands.{name}", ("saturation", "deadband"))
        commands.append(CommandLimit(name, r.optional(item, "saturation", f"commands.{name}"),
                                     r.optional(item, "deadband", f"commands.{name}")))
    dropouts = []
    for item in r.tables(spec.get("dropout", []), "dropout", ("signal", "from", "to")):
        signal = item.get("signal")
        if signal not in plant.outputs:
            raise r.fail("dropout.signal", f"{signal!r} is not a declared output; expected one "
                         f"of {', '.join(plant.outputs)}")
        if "from" not in item or "to" not in item:
            raise r.fail("dropout", "give the interval: from = <s>, to = <s>")
        start = r.number(item["from"], "dropout.from")
        stop = r.number(item["to"], "dropout.to")
        if stop <= start:
            raise r.fail("dropout.to", f"{stop:g} s is not after from = {start:g} s")
        dropouts.append(Dropout(signal, start, stop))
    delay, delayed = 0, ()
    if "delay" in spec:
        item = r.table(spec["delay"], "delay", ("samples", "signals"))
        samples = item.get("samples", 1)
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
            raise r.fail("delay.samples", f"expected an integer >= 0, found {samples!r}")
        delayed = item.get("signals", [])
        if not isinstance(delayed, list) or any(s not in plant.outputs for s in delayed):
            raise r.fail("delay.signals", f"expected a list of declared outputs "
                         f"({', '.join(plant.outputs)}), found {delayed!r}")
        delay, delayed = samples, tuple(delayed)
    release = None if "release" not in spec else r.number(spec["release"], "release")
    state = spec.get("controller_state", {})
    state = r.table(state, "controller_state", tuple(state) if isinstance(state, Mapping) else ())
    state = {k: r.number(v, f"controller_state.{k}", signed=True) for k, v in state.items()}
    return Faults(laws=tuple(laws), commands=tuple(commands), dropouts=tuple(dropouts),
                  delay=delay, delayed=delayed, release=release,
                  controller_state=MappingProxyType(state))


# --------------------------------------------------------------------------- applying
def _clamp(x, limit: float | None):
    if limit is None:
        return x
    c = sympy.Float(limit)
    return sympy.Min(sympy.Max(x, -c), c)


def _dead(x, width: float | None):
    if width is None:
        return x
    d = sympy.Float(width)
    return sympy.Piecewise((x - d, x > d), (x + d, x < -d), (0, True))


def _limited_graph(graph: BondGraph, laws: Sequence[LawLimit]) -> BondGraph:
    elements = list(graph.elements)
    for limit in laws:
        i = next(k for k, e in enumerate(elements) if e.name == limit.element)
        e = elements[i]
        attr = "flow" if e.flow is not None else "effort"
        law = getattr(e, attr)
        value = law.value
        if limit.signal is not None:
            s = next(x for x in value.free_symbols if x.name == limit.signal)
            value = value.xreplace({s: _dead(_clamp(s, limit.stroke), limit.deadband)})
        value = _clamp(value, limit.saturation)
        text = f"faulted({law.source})"
        elements[i] = dataclasses.replace(e, **{attr: Expression(text, value)})
    return dataclasses.replace(graph, elements=tuple(elements))


def faulted_plant(graph: BondGraph, plant: Plant, faults: Faults) -> Plant:
    """The plant with the plant-side (``law``) and actuator-side (``commands``) faults.

    The state equations are re-derived from the graph with the limited laws;
    each limited command ``u`` is replaced in them by ``clamp(dead(u))``.
    Without such faults ``plant`` itself is returned.
    """
    if not (faults.laws or faults.commands):
        return plant
    if faults.laws:
        g = _limited_graph(graph, faults.laws)
        eq = derive_state_equations(g, assign_causality(g))
    else:
        g, eq = graph, plant.equations
    swap = {}
    for c in faults.commands:
        u = plant.symbol(c.command)
        swap[u] = _clamp(_dead(u, c.deadband), c.saturation)
    if swap:
        eq = dataclasses.replace(eq, rhs=eq.rhs.xreplace(swap),
                                 output_map=eq.output_map.xreplace(swap))
    return plant_from_graph(g, commands=plant.commands, equations=eq)


def released_inputs(graph: BondGraph, inputs: Mapping[str, Any],
                    release: float | None) -> dict:
    """The exogenous laws with every operator-port input set to 0 from ``release`` on."""
    laws = dict(inputs)
    if release is None:
        return laws
    operators = {p.element for p in graph.ports if p.role is PortRole.OPERATOR}
    for name in operators & set(laws):
        laws[name] = sympy.Piecewise((laws[name], TIME < sympy.Float(release)), (0, True))
    return laws


def sensor_sources(faults: Faults, measured: Sequence[str], *, samples: int,
                   period: float, source: str | None = None,
                   scenario: str = "") -> np.ndarray:
    """For each sample and measured signal, the sample whose sensor value the controller gets.

    ``(samples, len(measured))`` integers ``<=`` the row index: the row itself
    without a fault; ``k − delay`` (at least 0) for a delayed signal; during a
    dropout, the source of the last sample before it.

    Raises
    ------
    ScenarioError
        A dropout or delay names a signal the controller does not measure.
    """
    measured = list(measured)
    for name in [d.signal for d in faults.dropouts] + list(faults.delayed):
        if name not in measured:
            raise ScenarioError(f"'{name}' is not measured by the controller (it measures "
                                f"{', '.join(measured)}); sensor faults apply to measured "
                                f"signals", source=source, scenario=scenario, key="faults")
    k = np.arange(samples, dtype=np.int64)
    src = np.repeat(k[:, None], len(measured), axis=1)
    delayed = faults.delayed or tuple(measured)
    for name in delayed if faults.delay else ():
        src[:, measured.index(name)] = np.maximum(k - faults.delay, 0)
    for d in faults.dropouts:
        i = measured.index(d.signal)
        first = int(math.ceil(d.start / period - 1e-9))
        stop = min(int(math.ceil(d.stop / period - 1e-9)), samples)
        if first < stop:
            src[first:stop, i] = src[max(first - 1, 0), i]
    return src


def controller_initial(faults: Faults, xc0: Sequence[float], state_names: Sequence[str], *,
                       source: str | None = None, scenario: str = "") -> np.ndarray:
    """``xc0`` with the ``controller_state`` entries replaced.

    Raises
    ------
    ScenarioError
        A name is not a controller state.
    """
    xc = np.array(xc0, dtype=float)
    names = list(state_names)
    for name, value in faults.controller_state.items():
        if name not in names:
            raise ScenarioError(f"'{name}' is not a controller state; the states are "
                                f"{', '.join(names) or 'none'}", source=source,
                                scenario=scenario, key=f"faults.controller_state.{name}")
        xc[names.index(name)] = value
    return xc
