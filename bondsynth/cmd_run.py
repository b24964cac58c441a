"""``bondsynth run [MODEL] [-o DIR]``: the main job, from a model file to a report.

Check, derive, synthesize, verify, generate, compile, validate, time and
simulate (:func:`codegen.report.run_pipeline`); write ``DIR/report.md`` (default
``out/<model>``) with the plots and the metrics, and print a one-screen summary
ending with the report's path. With no MODEL the embedded default model runs.

Examples
--------
>>> import argparse
>>> parser = argparse.ArgumentParser(prog="bondsynth")
>>> sub = parser.add_subparsers(dest="command")
>>> _ = add_parser(sub)
>>> parser.parse_args(["run"]).output is None
True
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bondsynth._args import load_model, model_command, positive_int

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``run`` subcommand."""
    text = ("the main job: check, derive, synthesize, verify, generate C, compile, validate, "
            "time and simulate every scenario; write DIR/report.md and print a summary")
    p = model_command(subparsers, "run", text)
    p.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="output folder (default: out/<model>)")
    p.add_argument("--scenario", action="append", metavar="NAME",
                   help="scenario to simulate (repeat; default: all)")
    p.add_argument("--samples", type=positive_int, default=50, metavar="N",
                   help="points for validating the compiled controller (default 50)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(handler=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``bondsynth run``; 0 when the certificate holds and validation passed, else 1."""
    from codegen.report import run_pipeline

    graph = load_model(args.model)
    out = Path(args.output) if args.output else Path("out") / graph.name

    def progress(message: str) -> None:
        print(f"run: {message}", file=sys.stderr, flush=True)

    report = run_pipeline(graph, out, scenarios=args.scenario, validation_samples=args.samples,
                          progress=None if args.quiet else progress)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(report.summary())
    ok = report.certificate is not False and report.validation.get("passed", False)
    return 0 if ok else 1
