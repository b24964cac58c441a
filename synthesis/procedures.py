"""The procedures a ``[control]`` step may name: their options and their step functions.

Each :class:`Procedure` pairs the option schema that
:func:`synthesis.objective.read_objective` checks with the function that
:func:`synthesis.pipeline.synthesize` runs. Option kinds (:data:`OPTION_KINDS`):
``element`` (an element name), ``output`` (a declared output), ``name`` (a new
identifier), ``expr`` (an expression over known names), ``gains`` (a list of
expressions whose unknown bare names become new positive symbols), ``names``
(a list of identifiers), ``number`` (positive), ``table`` (name → expression).

Examples
--------
>>> sorted(PROCEDURES)[:2]
['coordination_law', 'flywheel']
>>> PROCEDURES["coordination_law"]["output"]
('output', True)
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Mapping

from .locked_plant import locked_plant_step
from .locked_steps import pair_decomposition_step, shape_coordination_step
from .implementation import flywheel_step
from .shape_steps import backstepping_step, decomposition_step, energy_tank_step
from .steps import coordination_step, passify_step

__all__ = ["OPTION_KINDS", "Procedure", "PROCEDURE_TABLE", "PROCEDURES"]

OPTION_KINDS = ("element", "output", "name", "names", "expr", "gains", "number", "table")


@dataclass(frozen=True)
class Procedure:
    """A synthesis procedure: its name, option schema (key → (kind, required)) and step."""

    name: str
    options: Mapping[str, tuple[str, bool]]
    run: Callable[[Any, Any], Any]
    summary: str = ""


_ALL = (
    Procedure("pair_decomposition", {
        "master": ("element", True), "slave": ("element", True), "outputs": ("names", True),
        "power_scaling": ("expr", False)},
        pair_decomposition_step, "master-slave passive decomposition (Eq 13-16)"),
    Procedure("shape_coordination", {
        "inputs": ("names", True), "stiffness": ("gains", True), "damping": ("gains", True)},
        shape_coordination_step, "k-input shape law M_E E'' + C_E E' = -B_E E' - K_E E "
        "(Eq 18/19)"),
    Procedure("passify_valve", {
        "valve": ("element", True), "B": ("expr", True), "A": ("expr", True),
        "gamma_v": ("expr", True), "g2": ("expr", False), "command": ("name", False)},
        passify_step, "passification transform of a valve (Theorem 1, Eq 17)"),
    Procedure("coordination_law", {
        "output": ("output", True), "inputs": ("names", True), "gains": ("gains", True)},
        coordination_step, "impose linear error dynamics on a coordination output (Eq 18, 25)"),
    Procedure("flywheel", {
        "master_command": ("element", True), "storage_gain": ("expr", True),
        "inertia": ("expr", True), "threshold": ("expr", True), "free": ("names", True),
        "bounds": ("table", False), "margin": ("number", False),
        "initial_error": ("expr", False)},
        flywheel_step, "intrinsically passive implementation with a flywheel (Eq 28-41)"),
    Procedure("passive_decomposition", {
        "master": ("element", True), "slave": ("element", True),
        "virtual_inertia": ("expr", True), "positions": ("names", True),
        "actuators": ("names", True), "amplification": ("expr", True),
        "split": ("expr", True)},
        decomposition_step, "passive decomposition with a virtual inertia (Eq 15-24, 31)"),
    Procedure("shape_backstepping", {
        "commands": ("names", True), "K_p": ("expr", True), "K_d": ("expr", True),
        "L_z": ("expr", True), "K_z": ("expr", True), "Lambda": ("expr", True),
        "epsilon": ("expr", True), "newton_steps": ("number", False)},
        backstepping_step, "backstepping of the shape system and valve commands (Eq 12-13, "
        "27, 32-42)"),
    Procedure("shape_energy_tank", {
        "inertia": ("expr", True), "threshold": ("expr", True),
        "initial_speed": ("expr", False)},
        energy_tank_step, "energy tank with regular and emergency modes (Eq 43-48)"),
    Procedure("locked_plant", {
        "order": ("number", True), "commands": ("names", True),
        "load_forces": ("names", True), "rates": ("gains", False),
        "flow_gain": ("gains", False), "leakage": ("gains", False),
        "pressure_gain": ("gains", False), "valve_rate": ("gains", False),
        "spool_rate": ("gains", False), "compliance": ("gains", False)},
        locked_plant_step, "locked-system design on the plant: spool commands for the "
        "4th-order (Eq 20-29) or 2nd-order (Eq 33) locked system"),
)

#: name → Procedure
PROCEDURE_TABLE: Mapping[str, Procedure] = MappingProxyType({p.name: p for p in _ALL})
#: name → option schema (what the model file may write in the step's table)
PROCEDURES: Mapping[str, Mapping[str, tuple[str, bool]]] = MappingProxyType(
    {p.name: MappingProxyType(dict(p.options)) for p in _ALL})
