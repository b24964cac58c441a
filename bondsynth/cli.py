"""The ``bondsynth`` command: the outermost layer. Each subcommand calls one library
function and prints its result; only this module and the command modules it
wires in (``cmd_*.py``, one per larger command) print.

Exit status: 0 on success, 1 for an error in the model or the work (one line
per problem on stderr, each naming the file and the element), 2 for a usage
error. ``--traceback`` shows the Python stack of an error.

``MODEL`` is a model file or an embedded model's name. ``check`` also takes a
directory: every ``*.toml`` in it (sorted, not recursive), one line each, exit
1 and the number that failed if any does; every other command refuses a
directory with one line (:mod:`bondsynth._args`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from pathlib import Path
from typing import Sequence

import bondgraph
from bondsynth import _args
from bondgraph import BondGraph, BondGraphError
from bondsynth._args import load_model, positive_int

__all__ = ["main", "build_parser", "summary"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``bondsynth`` command (also used to document it)."""
    parser = argparse.ArgumentParser(
        prog="bondsynth",
        description="From a bond-graph model of a machine to a verified passive controller. "
                    "MODEL is a path to a .toml file or the name of an embedded model "
                    f"(default: {bondgraph.DEFAULT_MODEL}).")
    parser.add_argument("--version", action="version",
                        version=f"bondsynth {bondgraph.__version__}")
    parser.add_argument("--traceback", action="store_true",
                        help="show the Python stack when an error occurs")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def model_command(name: str, help_text: str) -> argparse.ArgumentParser:
        return _args.model_command(sub, name, help_text)

    _args.model_command(sub, "check", "parse and validate a model, assign causality; print a "
                                      "one-screen summary (a directory: every .toml file in it, "
                                      "one line each)", directory=True)
    draw = model_command("draw", "draw the bond graph as an SVG file, with causal strokes")
    draw.add_argument("-o", "--output", required=True, metavar="FILE.svg",
                      help="where to write the drawing")
    draw.add_argument("--no-causality", action="store_true",
                      help="draw without causal strokes")
    eqs = model_command("equations", "derive the state equations dx/dt = f(x, u), y = h(x, u)")
    eqs.add_argument("--latex", action="store_true", help="print LaTeX")
    eqs.add_argument("--simplify", action="store_true",
                     help="simplify every expression (slow on large models)")
    eqs.add_argument("--port-hamiltonian", action="store_true",
                     help="print the port-Hamiltonian form dx/dt = (J - R) grad H + g u, "
                          "y = g^T grad H, with its checks")
    inv = model_command("inverse", "invert the model for outputs and inputs (bicausal bond "
                                   "graph): print the causal paths and the inverse law")
    inv.add_argument("--output", action="append", required=True, metavar="OUTPUT",
                     help="declared output or detector (repeat for several)")
    inv.add_argument("--input", action="append", required=True, metavar="INPUT",
                     help="source or declared input (one per output, repeat for several)")
    inv.add_argument("--draw", metavar="FILE.svg",
                     help="also draw the bond graph with the bicausal strokes of the inverse")
    verify = model_command("verify", "certify passivity symbolically (storage, supply, "
                                     "dW/dt - s = -psi^T R psi + ...), or print a "
                                     "counterexample and exit 1")
    verify.add_argument("--latex", action="store_true", help="print LaTeX")
    verify.add_argument("--samples", type=positive_int, default=2000, metavar="N",
                        help="points tried by the counterexample search (default 2000)")
    verify.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    verify.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    syn = model_command("synthesize", "derive the controller the model's [control] table "
                                      "asks for: each step's result, the control law and the "
                                      "closed loop's passivity certificate")
    syn.add_argument("--latex", action="store_true", help="print the control law as LaTeX")
    syn.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    from bondsynth import cmd_codegen, cmd_run, cmd_simulate, cmd_sweep

    cmd_codegen.add_parser(sub)
    cmd_simulate.add_parser(sub)
    cmd_run.add_parser(sub)
    cmd_sweep.add_parser(sub)
    models = sub.add_parser("models", help="list the embedded models",
                            description="list the embedded models")
    models.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def summary(graph: BondGraph) -> dict:
    """The one-screen summary of a model as a JSON-serialisable dict."""
    kinds = Counter(e.kind.value for e in graph.elements)
    return {
        "model": graph.name,
        "source": graph.source,
        "description": graph.description,
        "elements": dict(sorted(kinds.items())),
        "element_count": len(graph.elements),
        "bonds": len(graph.bonds),
        "signals": len(graph.signals),
        "parameters": {p.name: {"value": p.value.source if p.value is not None else None,
                                "unit": p.unit,
                                "assume": [a.value for a in p.assumptions]}
                       for p in graph.parameters},
        "inputs": list(graph.source_inputs()) + [i.name for i in graph.inputs],
        "energy_variables": list(graph.state_names()),
        "ports": {p.name: {"element": p.element, "role": p.role.value} for p in graph.ports},
        "outputs": {o.name: o.expr.source for o in graph.outputs},
        "has_control": bool(graph.control),
        "scenarios": list(graph.scenarios),
    }


def _print_summary(s: dict) -> None:
    print(f"model {s['model']}  ({s['source']})")
    if s["description"]:
        print(f"  {s['description']}")
    kinds = ", ".join(f"{n} {k}-junction" if k in ("0", "1") else f"{n} {k}"
                      for k, n in s["elements"].items())
    print(f"elements   {s['element_count']}: {kinds}")
    print(f"bonds      {s['bonds']} power, {s['signals']} signal")
    params = s["parameters"]
    if params:
        shown = []
        for name, p in params.items():
            value = p["value"] if p["value"] is not None else "symbolic"
            unit = f" {p['unit']}" if p["unit"] else ""
            shown.append(f"{name}={value}{unit}")
        print(f"parameters {len(params)}: " + "; ".join(shown))
    print("energy     " + (", ".join(s["energy_variables"]) or "none"))
    print("inputs     " + (", ".join(s["inputs"]) or "none"))
    if s["ports"]:
        print("ports      " + ", ".join(f"{n} ({p['role']}: {p['element']})"
                                       for n, p in s["ports"].items()))
    if s["outputs"]:
        shown = [f"{n} = {_one_line(e)}" if len(_one_line(e)) <= 30 else n
                 for n, e in s["outputs"].items()]
        print("outputs    " + ", ".join(shown))
    c = s["causality"]
    text = ", ".join(c["classification"])
    if c["derivative_storage"]:
        text += "; dependent storage " + ", ".join(c["derivative_storage"])
    for loop in c["algebraic_loops"]:
        text += "; algebraic loop through " + ", ".join(loop["resistors"])
    print(f"causality  {text}")
    print("valid      yes")


def causality_summary(causality) -> dict:
    """The causality part of the summary (classification, dependent storage, loops)."""
    return {
        "classification": sorted(c.value for c in causality.classification),
        "derivative_storage": [str(p) for p in causality.derivative_storage],
        "algebraic_loops": [{"resistors": list(loop.resistors), "bonds": list(loop.bonds),
                             "tears": list(loop.tears)} for loop in causality.algebraic_loops],
        "arbitrary_bonds": list(causality.arbitrary),
    }


def _cmd_check(args) -> int:
    from bondgraph.causality import assign_causality

    if _args.is_directory(args.model):
        return _check_directory(args)
    graph = load_model(args.model)
    s = summary(graph)
    s["causality"] = causality_summary(assign_causality(graph))
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        _print_summary(s)
    return 0


def _check_directory(args) -> int:
    """``check DIR``: every ``*.toml`` of DIR (sorted, not recursive), one line each."""
    from bondgraph.causality import assign_causality

    files = sorted(p for p in Path(args.model).glob("*.toml") if p.is_file())
    if not files:
        raise bondgraph.ModelError(
            f"{args.model}: is a directory without model files (*.toml); give a directory "
            f"holding .toml files, a model file or an embedded model name",
            source=str(args.model), where="file")
    width = max(len(str(p)) for p in files)
    results = []
    for path in files:
        try:
            graph = load_model(str(path))
            s = summary(graph)
            s["causality"] = causality_summary(assign_causality(graph))
            results.append({"file": str(path), "ok": True, "summary": s})
            line = (f"ok      {path!s:<{width}}  {s['model']}: {s['element_count']} elements, "
                    f"{s['bonds']} bonds, causality "
                    f"{', '.join(s['causality']['classification'])}")
        except BondGraphError as exc:
            if getattr(args, "traceback", False):
                raise
            lines = _args.error_lines(exc)
            sys.stdout.flush()
            print("\n".join(lines), file=sys.stderr, flush=True)
            results.append({"file": str(path), "ok": False,
                            "errors": [x.removeprefix("error: ") for x in lines]})
            line = (f"FAILED  {path!s:<{width}}  {len(lines)} problem"
                    f"{'s' if len(lines) != 1 else ''} (on stderr)")
        if not args.json:
            print(line, flush=True)
    failed = sum(not r["ok"] for r in results)
    if args.json:
        print(json.dumps({"directory": str(args.model), "checked": len(results),
                          "failed": failed, "files": results}, indent=2))
    else:
        print(f"checked {len(results)} model file{'s' if len(results) != 1 else ''} in "
              f"{args.model}: " + (f"{failed} failed" if failed else "all valid"))
    return 1 if failed else 0


def _cmd_draw(args) -> int:
    from bondgraph.draw import write_svg

    graph = load_model(args.model)
    strokes = None
    if not args.no_causality:
        from bondgraph.causality import assign_causality

        strokes = assign_causality(graph).strokes()
    out = Path(args.output)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    write_svg(graph, out, strokes=strokes)
    if args.json:
        print(json.dumps({"model": graph.name, "svg": str(out),
                          "elements": len(graph.elements), "bonds": len(graph.bonds)}))
    else:
        print(f"wrote {out} ({len(graph.elements)} elements, {len(graph.bonds)} bonds)")
    return 0


def _cmd_equations(args) -> int:
    from bondgraph.causality import assign_causality
    from bondgraph.equations import derive_state_equations, equations_to_dict

    graph = load_model(args.model)
    causality = assign_causality(graph)
    eqs = derive_state_equations(graph, causality, simplify=args.simplify)
    if args.port_hamiltonian:
        return _print_port_hamiltonian(graph, causality, eqs, args)
    if args.json:
        data = {"model": graph.name, **equations_to_dict(eqs)}
        if args.latex:
            data["latex"] = eqs.to_latex()
        print(json.dumps(data, indent=2))
    elif args.latex:
        print(eqs.to_latex())
    else:
        print(f"model {graph.name}: {eqs.describe()}")
    return 0


def _print_port_hamiltonian(graph, causality, eqs, args) -> int:
    import sympy

    from bondgraph.port_hamiltonian import derive_port_hamiltonian, port_hamiltonian_to_dict

    ph = derive_port_hamiltonian(graph, causality, equations=eqs)
    latex = {name: sympy.latex(getattr(ph, name)) for name in ("H", "J", "R", "g")}
    if args.json:
        data = {"model": graph.name, **port_hamiltonian_to_dict(ph)}
        if args.latex:
            data["latex"] = latex
        print(json.dumps(data, indent=2))
    elif args.latex:
        print("\n".join(f"{name} = {text}" for name, text in latex.items()))
    else:
        print(f"model {graph.name}: {ph.describe()}")
    return 0


def _cmd_inverse(args) -> int:
    from bondgraph.inverse import derive_inverse, inverse_to_dict

    graph = load_model(args.model)
    inv = derive_inverse(graph, outputs=args.output, inputs=args.input)
    if args.draw:
        from bondgraph.draw import write_svg

        out = Path(args.draw)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_svg(graph, out, strokes=inv.strokes(),
                  title=f"{graph.name}: inverse {', '.join(args.output)} by "
                        f"{', '.join(args.input)}")
    if args.json:
        data = {"model": graph.name, **inverse_to_dict(inv)}
        if args.draw:
            data["svg"] = args.draw
        print(json.dumps(data, indent=2))
    else:
        print(f"model {graph.name}: {inv.describe()}")
        if args.draw:
            print(f"wrote {args.draw}")
    return 0


def _cmd_verify(args) -> int:
    from synthesis import verify_model

    graph = load_model(args.model)

    def progress(message: str) -> None:
        print(f"verify: {message}", file=sys.stderr, flush=True)

    result = verify_model(graph, samples=args.samples, seed=args.seed,
                          progress=None if args.quiet else progress)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    elif args.latex:
        print(result.to_latex())
    else:
        print(result.describe())
    return result.exit_status


def _cmd_synthesize(args) -> int:
    from synthesis import synthesize

    graph = load_model(args.model)

    def progress(message: str) -> None:
        print(f"synthesize: {message}", file=sys.stderr, flush=True)

    law = synthesize(graph, progress=None if args.quiet else progress)
    if args.json:
        print(json.dumps(law.to_dict(), indent=2))
    elif args.latex:
        print(law.to_latex())
    else:
        for record in law.steps:
            print(f"== step {record.name} ({record.procedure})")
            print(record.text)
        print("== control law")
        print(law.describe())
        if law.certificate is not None:
            print("== certificate")
            print(law.certificate.describe())
    return 0 if law.certificate_holds is not False else 1


def _cmd_models(args) -> int:
    names = bondgraph.embedded_models()
    if args.json:
        print(json.dumps({"models": names, "default": bondgraph.DEFAULT_MODEL}))
    else:
        for name in names:
            mark = "  (default)" if name == bondgraph.DEFAULT_MODEL else ""
            print(f"{name}{mark}")
    return 0


def _cmd_simulate(args) -> int:
    from bondsynth import cmd_simulate
    from codegen.closed_loop import synthesized_controller
    from synthesis import synthesize

    def progress(message: str) -> None:
        print(f"simulate: {message}", file=sys.stderr, flush=True)

    def factory(graph):
        quiet = args.quiet or args.json
        law = synthesize(graph, progress=None if quiet else progress)
        setup = synthesized_controller(law, graph, Path(args.output) / ".controller")
        if args.monitor:
            setup = cmd_simulate.with_observer(setup, law, graph,
                                               Path(args.output) / ".controller_monitor")
        return setup

    return cmd_simulate.run(args, controller_factory=factory)


_COMMANDS = {"check": _cmd_check, "draw": _cmd_draw, "equations": _cmd_equations,
             "inverse": _cmd_inverse, "verify": _cmd_verify, "synthesize": _cmd_synthesize,
             "simulate": _cmd_simulate, "models": _cmd_models}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        handler = _COMMANDS.get(args.command) or args.handler
        return handler(args)
    except BondGraphError as exc:
        if args.traceback:
            raise
        for line in _args.error_lines(exc):
            print(line, file=sys.stderr)
        return 1
    except BrokenPipeError:
        # the reader went away (``bondsynth ... | head``): stop quietly
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - replaces the closed stream
        return 0
    except OSError as exc:
        if args.traceback:
            raise
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the outermost layer never shows a traceback
        if args.traceback:
            raise
        print(f"internal error: {type(exc).__name__}: {_one_line(str(exc))} "
              "(run again with --traceback and report it)", file=sys.stderr)
        return 1


def _one_line(text: str) -> str:
    return " ".join(text.split())
