"""``bondsynth sweep MODEL --vary NAME=±P% ... --samples N``: parameter-uncertainty sweeps.

The controller is synthesized and compiled once on the nominal model; each of
the N samples perturbs the plant (the scenario's ``mismatch``) with values
drawn uniformly from the ``--vary`` ranges, seeded so that sample ``i``
depends only on ``(--seed, i)`` (:mod:`codegen.sweep`). The samples run on an
embedded local engine (default) or on Dask (``--engine dask``: a
``LocalCluster`` of ``--workers`` processes, or ``--scheduler ADDRESS``),
with a progress bar on stderr (:mod:`codegen.sweep_engines`); the results are
the same on either. Written to ``-o DIR`` (default ``out/<model>/sweep``):

* ``sweep.json`` — the plan, the nominal run, every sample's metrics and the
  distributions (min, p5, median, p95, max);
* ``sweep.png`` — histograms of the metrics;
* ``worst.toml`` — the ``--worst`` K worst cases by ``--rank`` as
  ``[scenarios.<scenario>_worst_<k>]`` tables: append them to the model file
  and rerun one with ``bondsynth simulate MODEL --scenario <scenario>_worst_1``.

The ``--vary`` items, the scenario and the duration are checked before the
(slow) synthesis; an error exits 1 with one line naming the file and the
parameter.

Examples
--------
>>> import argparse
>>> parser = argparse.ArgumentParser(prog="bondsynth")
>>> sub = parser.add_subparsers(dest="command")
>>> _ = add_parser(sub)
>>> a = parser.parse_args(["sweep", "m.toml", "--vary", "A_p=±20%", "--samples", "8"])
>>> a.vary, a.samples, a.engine, a.seed
(['A_p=±20%'], 8, 'local', 0)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bondgraph import BondGraphError
from bondsynth._args import error_lines, load_model, model_command

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to an ``argparse`` subparsers object."""
    from codegen.sweep import RANKS
    from codegen.sweep_engines import ENGINES

    text = ("parameter-uncertainty sweep: the nominal controller against N perturbed plants "
            "(seeded); distributions of the coordination error and the passivity margin, "
            "the worst cases as scenarios")
    p = model_command(subparsers, "sweep", text)
    p.add_argument("--vary", action="append", default=[], metavar="NAME=±P%",
                   help="a plant parameter and its range: NAME=±20%% (or +-20%%) around the "
                        "nominal value, or NAME=LO:HI (repeat for several)")
    p.add_argument("--samples", type=int, default=20, metavar="N",
                   help="number of perturbed runs (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.add_argument("--scenario", default=None, metavar="NAME",
                   help="scenario to run (default: the model's first)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="override the scenario's duration")
    p.add_argument("--worst", type=int, default=3, metavar="K",
                   help="worst cases saved as scenarios (default 3)")
    p.add_argument("--rank", choices=tuple(RANKS), default="error_max",
                   help="metric the worst cases are ranked by (default error_max)")
    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="run the samples in this process (default) or on Dask")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler (implies --engine dask)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="processes of the Dask LocalCluster (default 2)")
    p.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="output folder (default out/<model>/sweep)")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(handler=run)
    return p


def _bar(stream):
    def show(done: int, total: int) -> None:
        width = 30
        filled = int(round(width * done / total))
        stream.write(f"\r{'sweep':>16s} [{'#' * filled}{'.' * (width - filled)}] "
                     f"{done}/{total}")
        if done >= total:
            stream.write("\n")
        stream.flush()
    return show


def _check(args, graph) -> None:
    """The fast checks (variations, scenario, duration, counts) before the synthesis."""
    from codegen.plant import plant_from_graph
    from codegen.sweep import SweepError, resolve_variations, scenario_of

    where = graph.source or graph.name
    for flag, value, low in (("--samples", args.samples, 1), ("--seed", args.seed, 0),
                             ("--worst", args.worst, 0), ("--workers", args.workers, 1)):
        if value < low:
            raise SweepError(f"{where}: {flag} {value}; expected an integer >= {low}")
    plant = plant_from_graph(graph)
    scenario = scenario_of(graph, plant, args.scenario, args.duration)
    resolve_variations(graph, plant, args.vary, scenario)


def run(args: argparse.Namespace, *, stdout=None, stderr=None) -> int:
    """Run ``bondsynth sweep``; return the exit status (0 done, 1 error)."""
    stdout = stdout or sys.stdout
    stderr = stderr or sys.stderr
    try:
        return _run(args, stdout, stderr)
    except BondGraphError as exc:
        if getattr(args, "traceback", False):
            raise
        stderr.write("".join(f"{line}\n" for line in error_lines(exc)))
        return 1


def _run(args, stdout, stderr) -> int:
    from codegen.closed_loop import synthesized_controller
    from codegen.sweep import make_plan
    from codegen.sweep_engines import run_sweep, write_sweep
    from synthesis import synthesize

    graph = load_model(args.model)
    _check(args, graph)
    out = Path(args.output) if args.output else Path("out") / graph.name / "sweep"
    quiet = args.quiet or args.json

    def say(message: str) -> None:
        if not quiet:
            stderr.write(f"sweep: {message}\n")
            stderr.flush()

    law = synthesize(graph, progress=say)
    setup = synthesized_controller(law, graph, out / ".controller")
    plan = make_plan(graph, setup, args.vary, samples=args.samples, scenario=args.scenario,
                     seed=args.seed, duration=args.duration)
    say(f"{plan.samples} samples of '{plan.scenario}' on the "
        f"{'dask' if args.scheduler else args.engine} engine")
    result = run_sweep(plan, engine=args.engine, scheduler=args.scheduler,
                       workers=args.workers, rank=args.rank,
                       progress=None if quiet else _bar(stderr))
    files = write_sweep(result, out, worst=args.worst)
    if args.json:
        data = result.to_dict()
        data["files"] = [str(f) for f in files]
        stdout.write(json.dumps(data, indent=2) + "\n")
    else:
        stdout.write(result.describe(args.worst) + "\n")
        stdout.write("wrote " + ", ".join(str(f) for f in files) + "\n")
    return 0
