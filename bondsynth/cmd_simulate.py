"""``bondsynth simulate MODEL [--scenario NAME] -o DIR [--json]``: closed-loop simulation.

For each chosen scenario (default: every scenario without ``default = false``,
in file order) the controller given by a **controller factory** runs against the model's plant
(:func:`codegen.simulate.simulate`); the run's files go to ``DIR/<scenario>/``
(``trajectory.csv``, ``signals.png``, ``error.png``, ``commands.png``,
``passivity.png``) and the metrics of all scenarios to ``DIR/metrics.json``.

The factory is one function argument, ``controller_factory(graph)``, returning
either a :class:`ControllerSetup` or a tuple ``(controller, xc0, p_c)``; the
synthesized control law provides it (:func:`run` takes it as a keyword).

Examples
--------
>>> import argparse
>>> parser = argparse.ArgumentParser(prog="bondsynth")
>>> sub = parser.add_subparsers(dest="command")
>>> _ = add_parser(sub)
>>> args = parser.parse_args(["simulate", "mass_spring_damper", "-o", "out"])
>>> args.model, args.scenario, args.output
('mass_spring_damper', None, 'out')
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Callable

import bondgraph
from bondgraph import BondGraph, BondGraphError, load_model
from codegen.campaign import (SimulationReport, default_error_output,  # noqa: F401 - API
                              simulate_model)
from codegen.closed_loop import ControllerSetup

from bondsynth._args import model_command

__all__ = ["ControllerSetup", "SimulationReport", "add_parser", "run", "simulate_model",
           "default_error_output"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``simulate`` subcommand to an ``argparse`` subparsers object."""
    text = ("simulate the closed loop (compiled controller at its sample rate, RK4 plant) in "
            "the model's scenarios; write metrics.json, CSV and PNG plots")
    p = model_command(subparsers, "simulate", text)
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="scenario to run (repeat for several; default: every scenario not marked default = false, in file order)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--engine", choices=("c", "python"), default="c",
                   help="compiled simulation loop (default) or a Python loop")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    return p


def _progress_bar(stream):
    def show(scenario: str, fraction: float) -> None:
        width = 30
        done = int(round(width * fraction))
        stream.write(f"\r{scenario:>16s} [{'#' * done}{'.' * (width - done)}] "
                     f"{100 * fraction:3.0f}%")
        if fraction >= 1.0:
            stream.write("\n")
        stream.flush()
    return show


def run(args: argparse.Namespace, *, controller_factory: Callable[[BondGraph], Any] | None = None,
        stdout=None, stderr=None) -> int:
    """Run ``bondsynth simulate``; return the exit status (0 done, 1 error).

    ``controller_factory(graph)`` gives the controller (see :class:`ControllerSetup`).
    """
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    if controller_factory is None:
        stderr.write("bondsynth simulate: no controller is available for the model; the "
                     "simulation needs a controller_factory(graph) from the synthesized "
                     "control law\n")
        return 1
    try:
        graph = load_model(args.model or bondgraph.DEFAULT_MODEL)
        progress = None if (args.quiet or args.json) else _progress_bar(stderr)
        report = simulate_model(graph, args.output, controller_factory,
                                scenarios=args.scenario, engine=args.engine, progress=progress)
    except BondGraphError as exc:
        if getattr(args, "traceback", False):
            raise
        stderr.write(f"bondsynth simulate: {exc}\n")
        return 1
    if args.json:
        stdout.write(json.dumps(report.to_dict(), indent=2) + "\n")
    else:
        stdout.write(report.describe() + "\n")
    return 0
