"""``bondsynth codegen MODEL -o DIR``: the controller as C files, built and validated.

Synthesizes the model's control law (progress on stderr), writes ``<name>.c``,
``<name>.h``, ``main.c``, ``Makefile`` and ``manifest.json``
(:func:`codegen.write_controller`; unchanged inputs are reused unless
``--force``), builds the shared library (:func:`codegen.build_controller`),
compares it with the symbolic law at seeded random points
(:func:`codegen.validate_controller`) and prints a summary: the files, the
operation count, the validation's largest error, and whether the files were
regenerated or reused. ``--no-build`` stops after writing.

Exit status: 0 on success, 1 when the validation fails (or a bondgraph,
synthesis or codegen error, which propagates to the CLI and is printed on one
line), 2 for a usage error.

Examples
--------
>>> import argparse
>>> parser = argparse.ArgumentParser(prog="bondsynth")
>>> sub = parser.add_subparsers(dest="command")
>>> _ = add_parser(sub)
>>> args = parser.parse_args(["codegen", "my_model", "-o", "out", "--no-build"])
>>> args.output, args.no_build, args.samples
('out', True, 200)
"""

from __future__ import annotations

import argparse
import json
import sys

from bondsynth._args import model_command, positive_int

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``codegen`` subcommand to an ``argparse`` subparsers object; return its parser."""
    text = ("generate the controller's C code (<name>.c, <name>.h, main.c, Makefile, "
            "manifest.json), build it and validate it against the symbolic law")
    p = model_command(subparsers, "codegen", text)
    p.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="directory to write the files into (created if missing)")
    p.add_argument("--force", action="store_true",
                   help="rewrite the files even when manifest.json says they are up to date")
    p.add_argument("--no-build", action="store_true",
                   help="only write the files: do not build or validate")
    p.add_argument("--samples", type=positive_int, default=200, metavar="N",
                   help="random points of the validation (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the validation (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    p.set_defaults(handler=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``bondsynth codegen`` with parsed arguments; return the exit status."""
    from bondsynth._args import load_model
    from codegen import build_controller, validate_controller, write_controller
    from synthesis import synthesize

    def progress(message: str) -> None:
        if not args.quiet:
            print(f"codegen: {message}", file=sys.stderr, flush=True)

    graph = load_model(args.model)
    law = synthesize(graph, progress=progress)
    progress(f"writing the controller into {args.output}")
    artifacts = write_controller(law, args.output, force=args.force)
    result = {"model": graph.name, **artifacts.to_dict(), "library": None, "validation": None}
    validation = None
    if not args.no_build:
        progress("building the shared library")
        library = build_controller(artifacts)
        progress(f"validating against the symbolic law at {args.samples} points")
        validation = validate_controller(law, library, samples=args.samples, seed=args.seed)
        result["library"] = str(library)
        result["validation"] = validation.to_dict()
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        state = "regenerated" if artifacts.regenerated else "reused (manifest matches)"
        print(f"controller {artifacts.name} in {artifacts.directory}: {state}")
        print("files      " + ", ".join(p.name for p in artifacts.files))
        print(f"step       {artifacts.function.describe()}")
        print(f"operations {artifacts.flops}; sample period {artifacts.sample_period:g} s")
        print("faults     " + ", ".join(artifacts.fault_names))
        if validation is not None:
            print(f"library    {result['library']}")
            print(f"validation {validation.describe()}")
        print(f"example    make -C {artifacts.directory} run")
    if validation is not None and not validation.passed:
        print(f"error: {validation.describe()}", file=sys.stderr)
        return 1
    return 0
