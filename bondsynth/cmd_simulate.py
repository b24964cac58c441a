"""``bondsynth simulate MODEL [--scenario NAME] -o DIR [--json]``: closed-loop simulation.

For each chosen scenario (default: every scenario without ``default = false``,
in file order) the controller given by a **controller factory** runs against the model's plant
(:func:`codegen.simulate.simulate`); the run's files go to ``DIR/<scenario>/``
(``trajectory.csv``, ``signals.png``, ``error.png``, ``commands.png``,
``passivity.png``) and the metrics of all scenarios to ``DIR/metrics.json``.

The factory is one function argument, ``controller_factory(graph)``, returning
either a :class:`ControllerSetup` or a tuple ``(controller, xc0, p_c)``; the
synthesized control law provides it (:func:`run` takes it as a keyword).

``--monitor`` compiles the controller with its runtime passivity observer
(:mod:`codegen.monitor`, :func:`with_observer`): ``trajectory.csv`` then has
the observer's energy ``xc.observed_energy`` and its flag
``fault.passivity_observer``, and the metrics count the flag (the monitored
controller is built in ``DIR/.controller_monitor``, beside the plain one). Only
``simulate`` takes it: ``codegen`` and ``run`` build and validate the
controller without the observer. An error (the model, a scenario, a model
without ``[control] supply`` under ``--monitor``) exits 1 with one
``error: <file>: ...`` line per problem on stderr, as every command does.

Examples
--------
>>> import argparse
>>> parser = argparse.ArgumentParser(prog="bondsynth")
>>> sub = parser.add_subparsers(dest="command")
>>> _ = add_parser(sub)
>>> args = parser.parse_args(["simulate", "mass_spring_damper", "-o", "out"])
>>> args.model, args.scenario, args.output, args.monitor
('mass_spring_damper', None, 'out', False)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Callable

import bondgraph
from bondgraph import BondGraph, BondGraphError
from codegen.campaign import (SimulationReport, default_error_output,  # noqa: F401 - API
                              simulate_model)
from codegen.closed_loop import ControllerSetup

from bondsynth._args import error_lines, load_model, model_command

__all__ = ["ControllerSetup", "SimulationReport", "add_parser", "run", "simulate_model",
           "default_error_output", "with_observer"]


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
    p.add_argument("--monitor", action="store_true",
                   help="compile the controller with its runtime passivity observer "
                        "(codegen.monitor; needs [control] supply): trajectory.csv gets "
                        "xc.observed_energy and fault.passivity_observer. simulate only: "
                        "codegen and run build the controller without it")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    return p


def with_observer(setup: ControllerSetup, law, graph: BondGraph, directory) -> ControllerSetup:
    """``setup`` with its controller rebuilt with the passivity observer (:mod:`codegen.monitor`).

    The observer starts from the setup's certified storage (the passivity
    audit's W(0)), or from the controller's flywheel energy when there is none;
    the controller is written and built in ``directory`` and loaded, and the
    setup's controller, initial state, parameters, state and fault names are
    those of the monitored step.

    Raises
    ------
    CodegenError
        The model has no ``[control] supply`` output, or the supply cannot be
        expressed in measured signals (:func:`codegen.monitor.passivity_observer`).
    """
    from codegen.artifacts import build_controller, write_controller
    from codegen.cbuild import load
    from codegen.controller import controller_function
    from codegen.monitor import passivity_observer

    observer = passivity_observer(law, graph, storage=setup.storage)
    artifacts = write_controller(law, Path(directory), monitor=observer)
    library = build_controller(artifacts)
    info = artifacts.function
    compiled = load(library, info.name, info.n_in, len(info.output_shapes),
                    list(info.input_shapes) + list(info.output_shapes))
    ctl = controller_function(law, monitor=observer)
    return dataclasses.replace(setup, controller=compiled, xc0=tuple(ctl.initial_state),
                               parameters=tuple(ctl.nominal_parameters),
                               state_names=tuple(s.name for s in ctl.states),
                               fault_names=tuple(ctl.fault_names))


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
        stderr.write(f"error: {args.model or bondgraph.DEFAULT_MODEL}: no controller is "
                     f"available for the model; the simulation needs a "
                     f"controller_factory(graph) from the synthesized control law\n")
        return 1
    try:
        graph = load_model(args.model)
        progress = None if (args.quiet or args.json) else _progress_bar(stderr)
        report = simulate_model(graph, args.output, controller_factory,
                                scenarios=args.scenario, engine=args.engine, progress=progress)
    except BondGraphError as exc:
        if getattr(args, "traceback", False):
            raise
        stderr.write("".join(f"{line}\n" for line in error_lines(exc)))
        return 1
    if args.json:
        stdout.write(json.dumps(report.to_dict(), indent=2) + "\n")
    else:
        stdout.write(report.describe() + "\n")
    return 0
