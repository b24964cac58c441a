"""The synthesis pipeline: run the steps a model file's ``[control]`` table selects.

:func:`synthesize` reads the objective (:func:`synthesis.objective.read_objective`),
derives the plant's state equations once, runs each step's procedure in order
— each step sees what the earlier ones produced — and assembles the
:class:`~synthesis.control_law.ControlLaw`: measured signals, definitions,
internal states, derivative estimates, commands, parameters, the sample
period and the closed loop's passivity certificate. Every command port of the
model (``role = "command"``) must be set by some step.

The procedures (``procedure = ...`` in a step's table; the table of all of
them, with their option schemas, is :data:`synthesis.procedures.PROCEDURE_TABLE`):

``passify_valve``
    :func:`synthesis.passification.passify_valve` — sets the spool-force
    command (Eq 17) and introduces the valve command (F_x) and the estimate
    of d/dt(F_x − A P_L).
``coordination_law``
    Through a passified valve's command: :func:`synthesis.valve_coordination.
    coordinate_through_valve` (Eq 25); through a plant input:
    :func:`synthesis.coordination.coordination_law` (inverse dynamics).
``flywheel``
    :mod:`synthesis.flywheel` — the intrinsically passive implementation
    with a fictitious flywheel (Eq 28–31, 37, 41), which also sets the
    master's command.
``passive_decomposition``, ``shape_backstepping``, ``shape_energy_tank``
    :mod:`synthesis.shape_steps` — master, virtual inertia and slave split into
    locked and shape systems, the shape system's backstepping through the
    actuators' force dynamics derived from the plant, and the energy tank.

Examples
--------
>>> from bondgraph import load_model
>>> law = synthesize(load_model("handwheel_servo_ram"))
>>> [c.name for c in law.commands]
['tau_m', 'push']
>>> law.certificate_holds
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable


from bondgraph.causality import assign_causality
from bondgraph.elements import BondGraph, PortRole
from bondgraph.equations import StateEquations, derive_state_equations
from bondgraph.parameters import parameter_values

from .control_law import (Command, ControlLaw, Definition, Signal, StepRecord)
from .errors import SynthesisError
from .measurement import measurement_map
from .objective import ControlObjective, read_objective
from .procedures import PROCEDURE_TABLE

__all__ = ["synthesize"]


@dataclass
class _Build:
    """What the steps have produced so far (mutable while the pipeline runs)."""

    graph: BondGraph
    objective: ControlObjective
    eqs: StateEquations
    eqs_src: StateEquations                               # every source its own symbol
    mapping: dict
    measured: dict
    src: str
    valves: dict = field(default_factory=dict)            # command name -> PassifiedValve
    definitions: list = field(default_factory=list)
    states: list = field(default_factory=list)
    estimates: list = field(default_factory=list)
    commands: dict = field(default_factory=dict)          # command name -> Command
    laws: dict = field(default_factory=dict)              # step name -> result
    parts: list = field(default_factory=list)             # (name, certificate, weight)
    facts: list = field(default_factory=list)
    records: list = field(default_factory=list)
    connections: dict = field(default_factory=dict)       # compose: input := expression
    closed_supply: Any = None                             # compose: the whole loop's supply
    results: dict = field(default_factory=dict)           # name -> symbolic result
    source_laws: dict = field(default_factory=dict)       # source symbol -> law (measured)
    certificate: Any = None                               # a step's own closed-loop certificate

    def plant_expr(self, expr):
        """A plant expression of ``eqs_src`` in measured signals (source laws substituted)."""
        return expr.xreplace(self.source_laws).xreplace(self.mapping)

    def define(self, symbol, expr, description=""):
        if any(d.symbol == symbol for d in self.definitions):
            raise SynthesisError(f"{self.src}: two steps define '{symbol}'")
        self.definitions.append(Definition(symbol, expr, description))

    def command(self, name, expr, description=""):
        unit = ""
        for o in self.graph.outputs:
            if o.name == name:
                unit = o.unit
        self.commands[name] = Command(name, expr, unit, description)


def _plant_command_names(graph: BondGraph) -> list[str]:
    return [p.element for p in graph.ports if p.role == PortRole.COMMAND]


def _finish_valve_commands(b: _Build) -> None:
    """A passified valve whose command F_x no step turned into a definition: use its law."""
    for name, pv in b.valves.items():
        if any(d.symbol == pv.F_x for d in b.definitions):
            continue
        for result in b.laws.values():
            if getattr(result, "command", None) == name and hasattr(result, "law"):
                b.define(pv.F_x, result.law, f"valve command of '{pv.valve}' (coordination law)")
                break
        else:
            raise SynthesisError(f"{b.src}: the command {name} of the passified valve "
                                 f"'{pv.valve}' is not set by any step; add a coordination_law "
                                 f"step with inputs = [\"{name}\"]")


def synthesize(graph: BondGraph, *, progress: Callable[[str], None] | None = None) -> ControlLaw:
    """Run the model's synthesis pipeline and return its control law.

    Parameters
    ----------
    graph : BondGraph
        A model with a ``[control]`` table listing ``steps``.
    progress : callable, keyword-only
        Called with a short message before each step.

    Returns
    -------
    ControlLaw

    Raises
    ------
    SynthesisError
        No ``[control]`` steps, a step's precondition fails (the message names
        the step and the element), or a command port is left unset.
    """
    say = progress or (lambda message: None)
    src = graph.source or graph.name
    objective = read_objective(graph)
    if objective is None:
        raise SynthesisError(f"{src}: the model has no [control] table with 'steps'; declare "
                             "the control objective (see docs/model-format.md, 'Control')")
    say("deriving the plant's state equations")
    causality = assign_causality(graph)
    eqs = derive_state_equations(graph, causality)
    eqs_src = derive_state_equations(graph, causality, source_symbols=True)
    outs = {y.name: y for y in eqs.outputs}
    measured = {m: outs[m] for m in objective.measured}
    b = _Build(graph, objective, eqs, eqs_src, measurement_map(eqs, objective.measured),
               measured, src)
    for spec in objective.steps:
        say(f"step '{spec.name}' ({spec.procedure})")
        try:
            result = PROCEDURE_TABLE[spec.procedure].run(b, spec)
        except SynthesisError as exc:
            text = str(exc)
            if f"[control.{spec.name}]" not in text:
                text = f"[control.{spec.name}] ({spec.procedure}): {text}"
            raise SynthesisError(text) from exc
        b.laws[spec.name] = result
        b.records.append(StepRecord(spec.name, spec.procedure, result.describe(),
                                    result.to_dict() if hasattr(result, "to_dict")
                                    else result.describe(), result))
    _finish_valve_commands(b)
    missing = [c for c in _plant_command_names(graph) if c not in b.commands]
    if missing:
        raise SynthesisError(f"{src}: the command port(s) {', '.join(missing)} are set by no "
                             "step of [control].steps; add a step that sets them")
    say("composing the closed loop's certificate")
    certificate = b.certificate if b.certificate is not None else (
        _compose(b) if b.parts else None)
    values = parameter_values(graph)
    law = ControlLaw(name=graph.name, measured=tuple(
        Signal(s, next(o.unit for o in graph.outputs if o.name == n),
               next(o.description for o in graph.outputs if o.name == n))
        for n, s in measured.items()),
        definitions=tuple(b.definitions), states=tuple(b.states), estimates=tuple(b.estimates),
        commands=tuple(b.commands[c] for c in _plant_command_names(graph)),
        parameters=(), sample_period=objective.sample_period, certificate=certificate,
        steps=tuple(b.records), facts=tuple(b.facts), results=tuple(b.results.items()),
        ranges=tuple((measured[k], v) for k, v in objective.ranges.items()))
    needed = law.symbols_needed()
    params = tuple((p, values.get(p.name)) for p in eqs.parameters if p in needed)
    extra = tuple((s, None) for s in sorted(needed - set(eqs.parameters)
                                            - set(measured.values()), key=str))
    return ControlLaw(**{**law.__dict__, "parameters": params + extra})


def _compose(b: _Build):
    from .compose import Part, compose

    parts = [Part(name, cert, weight) for name, cert, weight in b.parts]
    if len(parts) == 1:
        return parts[0].certificate
    try:
        return compose(parts, b.connections, supply=b.closed_supply)
    except SynthesisError as exc:
        raise SynthesisError(f"{b.src}: the closed loop's certificate: {exc}") from None
