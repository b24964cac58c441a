"""Simulation scenarios: the ``[scenarios.<name>]`` tables of a model file, read and checked.

A scenario says what the world does to the machine during a closed-loop
simulation (:func:`codegen.simulate.simulate`)::

    [scenarios.ball]
    description = "push a stiff ball"
    duration = 2.0                       # s
    plant_rate = 10000.0                 # Hz, RK4 steps per second (default 10000)
    settle = 0.3                         # s, start of the metrics' steady part
    seed = 1                             # of the sensor noise
    inputs = { T_q = "where(t < 1, 0.04, 0.2)", F_env = "k_env*max(x_p - x_c, 0)" }
    initial = { q = 0.002 }              # states; the others start at their declared
                                         # initial value (or 0)
    mismatch = { A_p = 6.6e-4 }          # plant-only parameter values
    noise = { P_L = 1.0e4 }              # std of seeded Gaussian sensor noise
    quantisation = { q = 1.0e-5 }        # sensor resolution
    faults = { delay = { samples = 1 } } # injected faults (codegen.faults)
    default = false                      # not in a full run's default set

``inputs`` gives each **exogenous** input (not a command: the controller sets
those) as an expression in ``t``, the states, the declared outputs and the
parameters, parsed by the whitelist parser
:func:`bondgraph.expressions.parse_expression` (never ``eval``). Outputs are
substituted by their expression in the states; an output that depends on an
exogenous input cannot be used (it would make the input depend on itself).
Exogenous inputs without a law are 0. ``initial`` values and ``mismatch``
values are numbers or expressions in the parameters.

Every problem raises :class:`codegen.errors.ScenarioError` naming the file,
the scenario and the key, what was found and what is expected.

Examples
--------
>>> from bondgraph import dump_model, load_model, loads_model
>>> from codegen.plant import plant_from_graph
>>> text = dump_model(load_model("mass_spring_damper")) + '''
... [scenarios.push]
... duration = 0.5
... inputs = { F = "where(t < 0.1, 1, 0)" }
... initial = { x = 0.01, q_K = 0.01 }
... '''
>>> graph = loads_model(text)
>>> plant = plant_from_graph(graph)
>>> s = read_scenario(graph, "push", plant)
>>> s.duration, s.plant_rate, dict(s.initial)
(0.5, 10000.0, {'x': 0.01, 'q_K': 0.01})
>>> s.inputs["F"]
Piecewise((1, t < 1/10), (0, True))
>>> default_scenarios(graph)
('push',)

References
----------
The scenarios of the first seed's simulation (free motion, tennis ball) are
described in ``/work/shared/SEED_MATH.md``, "Numerical closed-loop simulation".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np
import sympy

from bondgraph import BondGraph
from bondgraph.errors import ParseError
from bondgraph.expressions import parse_expression
from bondgraph.parameters import evaluate

from .errors import CodegenError, ScenarioError
from .faults import Faults, read_faults
from .plant import TIME, Plant

__all__ = ["Scenario", "read_scenario", "read_scenarios", "default_scenarios", "initial_state",
           "sensor_errors", "sampling", "KEYS", "DEFAULT_PLANT_RATE"]

#: Plant integration rate when a scenario gives none (Hz).
DEFAULT_PLANT_RATE = 10000.0

#: The keys a scenario table may have.
KEYS = ("description", "duration", "plant_rate", "settle", "seed", "inputs", "initial",
        "mismatch", "noise", "quantisation", "quasi_static", "faults", "default")


def _frozen(mapping) -> Mapping:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class Scenario:
    """One checked simulation scenario.

    Attributes
    ----------
    name, description : str
    duration : float
        Simulated time in seconds.
    plant_rate : float
        RK4 steps per second.
    settle : float
        Start of the part of the run the steady-state metrics look at (s).
    seed : int
        Seed of the sensor noise.
    inputs : mapping of str to sympy.Expr
        Exogenous input → law in ``t`` (:data:`codegen.plant.TIME`), states,
        commands and parameters (the plant's symbols).
    initial : mapping of str to float
        Initial values of states (the others: declared initial value or 0).
    mismatch : mapping of str to float
        Plant-only parameter values.
    noise, quantisation : mapping of str to float
        Sensor noise standard deviation and resolution per output.
    quasi_static : sympy.Expr or None
        Selects the quasi-static samples (value > 1/2) on which predicted
        steady-state laws (the haptic property) are compared, in the run's
        signals: outputs, states, commands, ``t``.
    source : str or None
        The model file.
    faults : codegen.faults.Faults
        Injected faults (the ``faults`` key; empty by default).
    default : bool
        Whether a full run simulates it (the ``default`` key, default true).
    """

    name: str
    duration: float
    description: str = ""
    plant_rate: float = DEFAULT_PLANT_RATE
    settle: float = 0.0
    seed: int = 0
    inputs: Mapping[str, Any] = field(default_factory=lambda: _frozen({}))
    initial: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    mismatch: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    noise: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    quantisation: Mapping[str, float] = field(default_factory=lambda: _frozen({}))
    quasi_static: Any = None
    source: str | None = None
    faults: Faults = field(default_factory=Faults)
    default: bool = True

    def describe(self) -> str:
        """The scenario as a few lines of text."""
        lines = [f"scenario '{self.name}': {self.duration:g} s, plant at {self.plant_rate:g} Hz"
                 + (f" — {self.description}" if self.description else "")]
        for name, law in self.inputs.items():
            lines.append(f"  {name}(t) = {law}")
        for title, table in (("initial", self.initial), ("mismatch", self.mismatch),
                             ("noise", self.noise), ("quantisation", self.quantisation)):
            if table:
                lines.append(f"  {title}: " + ", ".join(f"{k} = {v:g}" for k, v in table.items()))
        if not self.faults.empty:
            lines += ["  fault: " + line for line in self.faults.describe().splitlines()]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (laws as text)."""
        return {"name": self.name, "description": self.description, "duration": self.duration,
                "plant_rate": self.plant_rate, "settle": self.settle, "seed": self.seed,
                "inputs": {k: str(v) for k, v in self.inputs.items()},
                "initial": dict(self.initial), "mismatch": dict(self.mismatch),
                "noise": dict(self.noise), "quantisation": dict(self.quantisation),
                "quasi_static": None if self.quasi_static is None else str(self.quasi_static),
                "faults": self.faults.to_dict(), "default": self.default}


def default_scenarios(graph: BondGraph) -> tuple[str, ...]:
    """The scenarios a full run simulates: all but those with ``default = false``, in file order."""
    return tuple(name for name, spec in graph.scenarios.items()
                 if not (isinstance(spec, Mapping) and spec.get("default", True) is False))


def read_scenarios(graph: BondGraph, plant: Plant) -> tuple[Scenario, ...]:
    """Every scenario of ``graph``, in file order (see :func:`read_scenario`)."""
    return tuple(read_scenario(graph, name, plant) for name in graph.scenarios)


class _Reader:
    def __init__(self, graph: BondGraph, name: str, plant: Plant):
        self.graph, self.name, self.plant = graph, name, plant
        self.source = graph.source or f"model '{graph.name}'"

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(message, source=self.source, scenario=self.name, key=key)

    def number(self, key: str, value, *, positive=False, nonnegative=False,
               names: Mapping[str, sympy.Basic] | None = None,
               values: Mapping[str, float] | None = None) -> float:
        """A finite float from a TOML number, or from an expression in the parameters."""
        if isinstance(value, str) and names is not None:
            try:
                expr = parse_expression(value, names)
            except ParseError as exc:
                raise self.fail(key, f"{exc}") from None
            params = {p.name: p for p in self.graph.parameters}
            number = evaluate(expr, params) if values is None else evaluate(
                expr.xreplace({s: sympy.Float(values[s.name]) for s in expr.free_symbols
                               if s.name in values}), params)
            if number is None:
                raise self.fail(key, f"{value!r} has no finite numeric value; use numbers and "
                                f"parameters with values")
            value = number
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, found {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"expected a finite number, found {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"expected a positive number, found {value!r}")
        if nonnegative and value < 0:
            raise self.fail(key, f"expected a number >= 0, found {value!r}")
        return value

    def table(self, spec: Mapping, key: str) -> Mapping:
        value = spec.get(key, {})
        if not isinstance(value, Mapping):
            raise self.fail(key, f"expected a table {{ name = value, ... }}, found "
                            f"{type(value).__name__} {value!r}")
        return value

    def names_among(self, key: str, table: Mapping, allowed, what: str) -> None:
        allowed = list(allowed)
        for name in table:
            if name not in allowed:
                raise self.fail(f"{key}.{name}", f"'{name}' is not {what}; expected one of "
                                f"{', '.join(allowed) or 'none'}")

    def read(self) -> Scenario:
        graph, plant, name = self.graph, self.plant, self.name
        if name not in graph.scenarios:
            raise ScenarioError(f"no such scenario; the model declares "
                                f"{', '.join(graph.scenarios) or 'none'} — add "
                                f"[scenarios.{name}] or choose one of them",
                                source=self.source, scenario=name)
        spec = graph.scenarios[name]
        if not isinstance(spec, Mapping):
            raise self.fail("", f"expected a table [scenarios.{name}], found "
                            f"{type(spec).__name__}")
        unknown = [k for k in spec if k not in KEYS]
        if unknown:
            raise self.fail(unknown[0], f"unknown key; a scenario has the keys "
                            f"{', '.join(KEYS)}")
        if "duration" not in spec:
            raise self.fail("duration", "missing; give the simulated time in seconds, e.g. "
                            "duration = 2.0")
        duration = self.number("duration", spec["duration"], positive=True)
        plant_rate = self.number("plant_rate", spec.get("plant_rate", DEFAULT_PLANT_RATE),
                                 positive=True)
        settle = self.number("settle", spec.get("settle", 0.0), nonnegative=True)
        if settle >= duration:
            raise self.fail("settle", f"{settle:g} s is not before the end of the run "
                            f"({duration:g} s); choose 0 <= settle < duration")
        seed = spec.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise self.fail("seed", f"expected an integer >= 0, found {seed!r}")
        description = spec.get("description", "")
        if not isinstance(description, str):
            raise self.fail("description", f"expected text, found {description!r}")
        eq = plant.equations
        param_names = {s.name: s for s in eq.parameters}
        mismatch_spec = self.table(spec, "mismatch")
        self.names_among("mismatch", mismatch_spec, plant.parameters, "a parameter")
        mismatch = {k: self.number(f"mismatch.{k}", v, names=param_names)
                    for k, v in mismatch_spec.items()}
        values = dict(plant.values)
        values.update(mismatch)
        initial_spec = self.table(spec, "initial")
        self.names_among("initial", initial_spec, plant.states, "a state of the plant")
        initial = {k: self.number(f"initial.{k}", v, names=param_names, values=values)
                   for k, v in initial_spec.items()}
        noise, quantisation = {}, {}
        for key, out, kwargs in (("noise", noise, {"nonnegative": True}),
                                 ("quantisation", quantisation, {"nonnegative": True})):
            table = self.table(spec, key)
            self.names_among(key, table, plant.outputs, "a declared output")
            out.update({k: self.number(f"{key}.{k}", v, **kwargs) for k, v in table.items()})
        inputs = self.inputs(self.table(spec, "inputs"))
        quasi = spec.get("quasi_static")
        if quasi is not None:
            if not isinstance(quasi, str):
                raise self.fail("quasi_static", f"expected an expression as text, e.g. "
                                f"\"where(abs(E) < 1e-4, 1, 0)\", found {quasi!r}")
            names = {x.name: x for x in (*eq.parameters, *eq.outputs, *eq.states,
                                          *eq.inputs)}
            names["t"] = TIME
            try:
                quasi = parse_expression(quasi, names)
            except ParseError as exc:
                raise self.fail("quasi_static", f"{exc}") from None
        default = spec.get("default", True)
        if not isinstance(default, bool):
            raise self.fail("default", f"expected true or false, found {default!r}")
        faults = read_faults(spec.get("faults", {}), graph=graph, plant=plant, fail=self.fail)
        return Scenario(name=name, description=description, duration=duration,
                        plant_rate=plant_rate, settle=settle, seed=seed,
                        inputs=_frozen(inputs), initial=_frozen(initial),
                        mismatch=_frozen(mismatch), noise=_frozen(noise),
                        quantisation=_frozen(quantisation), quasi_static=quasi,
                        source=graph.source, faults=faults, default=default)

    def inputs(self, table: Mapping) -> dict[str, sympy.Expr]:
        plant = self.plant
        eq = plant.equations
        for key in table:
            if key in plant.commands:
                raise self.fail(f"inputs.{key}", f"'{key}' is a command input, set by the "
                                f"controller; a scenario gives only the exogenous inputs "
                                f"{', '.join(plant.exogenous) or '(none)'}")
        self.names_among("inputs", table, plant.exogenous, "an exogenous input of the plant")
        exogenous = {plant.symbol(n) for n in plant.exogenous}
        names: dict[str, sympy.Basic] = {s.name: s for s in eq.parameters}
        names.update({s.name: s for s in eq.outputs})
        names.update({s.name: s for s in eq.states})
        names["t"] = TIME
        outputs = dict(zip(eq.outputs, eq.output_map))
        laws = {}
        for key, text in table.items():
            where = f"inputs.{key}"
            if not isinstance(text, (str, int, float)) or isinstance(text, bool):
                raise self.fail(where, f"expected an expression as text or a number, found "
                                f"{type(text).__name__} {text!r}")
            if not isinstance(text, str):
                laws[key] = sympy.Float(float(text)) if isinstance(text, float) \
                    else sympy.Integer(text)
                continue
            try:
                expr = parse_expression(text, names)
            except ParseError as exc:
                raise self.fail(where, f"{exc}") from None
            used = [o for o in eq.outputs if o in expr.free_symbols and o not in eq.states]
            for o in used:
                bad = sorted(s.name for s in outputs[o].free_symbols & exogenous)
                if bad:
                    raise self.fail(where, f"the output '{o}' depends on the exogenous "
                                    f"input(s) {', '.join(bad)}, so it cannot define one; "
                                    f"write the law in the states instead")
            expr = expr.xreplace({o: outputs[o] for o in used})
            laws[key] = expr
        return laws


def read_scenario(graph: BondGraph, name: str, plant: Plant) -> Scenario:
    """Read and check the scenario ``[scenarios.<name>]`` of a model.

    Parameters
    ----------
    graph : BondGraph
        The model (its ``scenarios`` table, kept verbatim by the loader).
    name : str
        The scenario.
    plant : Plant
        The plant it drives (:func:`codegen.plant.plant_from_graph`): its
        states, commands, exogenous inputs, outputs and parameters are the
        names a scenario may use.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        No such scenario, an unknown key, a value of the wrong type or out of
        range, an unknown name (input, state, parameter, output) or an
        expression that does not parse; the message names the file, the
        scenario and the key.
    """
    return _Reader(graph, name, plant).read()


def initial_state(graph: BondGraph, plant: Plant, scenario: Scenario,
                  parameters: Sequence[float]) -> np.ndarray:
    """The plant's initial state: the scenario's ``initial``, else the declared value, else 0.

    ``parameters`` are the plant's parameter values (``plant.parameters`` order,
    mismatch applied); declared initial values are expressions in them.

    Raises
    ------
    CodegenError
        A declared initial value has no numeric value.
    """
    values = dict(zip(plant.parameters, parameters))
    params = {p.name: p for p in graph.parameters}
    x0 = np.zeros(len(plant.states))
    for e in graph.elements:
        for port, expr in e.initial.items():
            state = e.state_name(port)
            if state not in plant.states:
                continue
            known = {s: sympy.Float(float(values[s.name])) for s in expr.value.free_symbols
                     if s.name in values and np.isfinite(values[s.name])}
            v = evaluate(expr.value.xreplace(known), params)
            if v is None:
                raise CodegenError(f"{graph.source or graph.name}: element '{e.name}': initial "
                                   f"value {expr.source!r} has no numeric value")
            x0[plant.states.index(state)] = v
    for name, value in scenario.initial.items():
        x0[plant.states.index(name)] = value
    return x0


def sensor_errors(scenario: Scenario, measured: Sequence[str],
                  samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded Gaussian noise ``(samples, len(measured))`` and the resolution per signal.

    Raises
    ------
    ScenarioError
        Noise or quantisation is declared for a signal that is not measured.
    """
    for key, table in (("noise", scenario.noise), ("quantisation", scenario.quantisation)):
        for name in table:
            if name not in measured:
                raise ScenarioError(f"'{name}' is not measured by the controller (it measures "
                                    f"{', '.join(measured)}); sensor {key} applies to "
                                    f"measured signals", source=scenario.source,
                                    scenario=scenario.name, key=f"{key}.{name}")
    std = np.array([scenario.noise.get(m, 0.0) for m in measured])
    rng = np.random.default_rng(scenario.seed)
    noise = rng.standard_normal((samples, len(measured))) * std
    return noise, np.array([scenario.quantisation.get(m, 0.0) for m in measured])


def sampling(scenario: Scenario, sample_rate: float) -> tuple[int, int]:
    """``(RK4 steps per control period, control periods)`` of a scenario at ``sample_rate``.

    Raises
    ------
    ScenarioError
        The plant rate is not an integer multiple of the sample rate, or the
        run is shorter than one period.
    """
    ratio = scenario.plant_rate / sample_rate
    substeps = int(round(ratio))
    if substeps < 1 or abs(ratio - substeps) > 1e-9 * max(ratio, 1.0):
        raise ScenarioError(f"plant rate {scenario.plant_rate:g} Hz is not an integer multiple "
                            f"of the controller's {sample_rate:g} Hz; choose a multiple",
                            source=scenario.source, scenario=scenario.name, key="plant_rate")
    steps = int(round(scenario.duration * sample_rate))
    if steps < 1:
        raise ScenarioError(f"duration {scenario.duration:g} s is shorter than one control "
                            f"period ({1 / sample_rate:g} s)", source=scenario.source,
                            scenario=scenario.name, key="duration")
    return substeps, steps
