"""The main job: from a model file to a verified, compiled, simulated controller and a report.

:func:`run_pipeline` does, in order, and times each stage:

1. **check** — the model was loaded and validated; causality is assigned;
2. **derive** — the plant's state equations;
3. **synthesize** — the control law of the ``[control]`` pipeline;
4. **verify** — the law's passivity certificate is re-checked exactly;
5. **generate** and 6. **compile** — the C controller (:mod:`codegen.artifacts`);
7. **validate** — the compiled step against the 50-digit reference of the law;
8. **time** — the example ``main.c`` runs the compiled step 100 000 times and
   reports min/median/p99/max ns per step;
9. **simulate** — every scenario of the file (:func:`codegen.campaign.simulate_model`);

and writes ``report.md`` (a summary table, the law, the certificate's
status, the validation, the per-scenario metrics and the plots) into the
output folder. The folder is built beside the target under a temporary name
and renamed into place at the end, so a failure never leaves a half-written
report; an earlier report in the same place is replaced only then.

Examples
--------
>>> import tempfile, pathlib
>>> from bondgraph import load_model
>>> with tempfile.TemporaryDirectory() as d:
...     r = run_pipeline(load_model("handwheel_servo_ram"), pathlib.Path(d) / "out",
...                      validation_samples=5)
...     (r.directory / "report.md").is_file()
True
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from bondgraph.causality import assign_causality
from bondgraph.elements import BondGraph
from bondgraph.equations import derive_state_equations

from .errors import CodegenError

__all__ = ["RunReport", "run_pipeline"]

_TIMING = re.compile(r"min (\d+) ns, median (\d+) ns, p99 (\d+) ns, max (\d+) ns")


@dataclass(frozen=True)
class RunReport:
    """What :func:`run_pipeline` produced.

    Attributes
    ----------
    model : str
    directory : pathlib.Path
        The output folder (``report.md`` in it).
    stages : tuple of (str, float, str)
        Each stage's name, seconds and one-line result.
    certificate : bool or None
        Whether the law's certificate holds (re-checked).
    validation : dict
        The compiled step against the reference (``max_error``, ``passed`` …).
    step_ns : dict
        ``min``, ``median``, ``p99``, ``max`` ns per step of the compiled
        controller (empty when the example could not be run).
    metrics : dict
        Scenario → metrics (``codegen.metrics.Metrics.to_dict``).
    """

    model: str
    directory: Path
    stages: tuple
    certificate: bool | None
    validation: dict
    step_ns: dict
    metrics: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One screen: certificate, coordination error, passivity audit, step time, report."""
        cert = {True: "holds (re-checked exactly)", False: "FAILS", None: "not shown"}[
            self.certificate]
        lines = [f"bondsynth run: {self.model}",
                 f"  certificate        {cert}",
                 f"  validation         max relative error {self.validation.get('max_error'):.3g}"
                 f" over {self.validation.get('compared')} values "
                 f"({'passed' if self.validation.get('passed') else 'FAILED'})"]
        if self.step_ns:
            lines.append(f"  controller step    median {self.step_ns['median']} ns, p99 "
                         f"{self.step_ns['p99']} ns (compiled C, this machine)")
        for name, m in self.metrics.items():
            parts = []
            axes = dict(m.get("error_axes") or {})
            if axes:                     # a multi-axis coordination: every axis
                for axis, a in axes.items():
                    fall = a.get("fall_time")
                    parts.append(f"{axis}(0) = {a['initial']:.3g}, below 10% after "
                                 + (f"{fall:.3g} s" if fall is not None else "never")
                                 + (f", RMS {a['rms']:.3g}" if a.get("rms") is not None else ""))
            elif m.get("error_output"):
                fall = m.get("fall_time")
                parts.append(f"{m['error_output']}(0) = {m['error_initial']:.3g}, below 10% after "
                             + (f"{fall:.3g} s" if fall is not None else "never"))
                if m.get("error_rms") is not None:
                    parts.append(f"RMS {m['error_rms']:.3g}")
            if m.get("audit_min") is not None:
                audit = m["audit_min"]
                verdict = ("(>= 0)" if audit >= 0 else
                           "(< 0; no certified storage for the declared supply: the audit is "
                           "min ∫s dt, W = 0, not a check of the certificate)"
                           if m.get("storage") is None else "(< 0)")
                parts.append(f"audit min {audit:.4g} J {verdict}, D min "
                             f"{m['dissipated_min']:.3g} J")
            if m.get("state_min") is not None:
                parts.append(f"{m['state_output']} min {m['state_min']:.5g}")
            for a in m.get("agreements", ()):
                if a.get("rms_relative") is not None:
                    parts.append(f"{a['signal']} vs prediction {100 * a['rms_relative']:.3g}% RMS")
            lines.append(f"  scenario {name:9s} " + "; ".join(parts))
        lines.append(f"  report             {self.directory / 'report.md'}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"model": self.model, "directory": str(self.directory),
                "stages": [{"stage": s, "seconds": t, "result": r} for s, t, r in self.stages],
                "certificate": self.certificate, "validation": self.validation,
                "step_ns": self.step_ns, "metrics": self.metrics}


def _step_timing(directory: Path) -> dict:
    """Build and run the generated example; parse its timing line."""
    make = shutil.which("make")
    if make is None:
        return {}
    done = subprocess.run([make, "-s", "-C", str(directory), "run"], check=True,
                          capture_output=True, text=True, timeout=300)
    found = _TIMING.search(done.stdout)
    if not found:
        raise CodegenError(f"{directory}: the example's output has no timing line:\n"
                           f"{done.stdout[-500:]}")
    return dict(zip(("min", "median", "p99", "max"), map(int, found.groups())))


def run_pipeline(graph: BondGraph, directory, *, scenarios=None, engine: str = "c",
                 validation_samples: int = 50,
                 progress: Callable[[str], None] | None = None) -> RunReport:
    """Check, derive, synthesize, verify, generate, compile, validate, time, simulate; report.

    Parameters
    ----------
    graph : BondGraph
        A loaded (hence validated) model with ``[control]`` and ``[scenarios]``.
    directory : path
        The output folder; replaced as a whole at the end.
    scenarios : sequence of str, keyword-only, optional
        Default: every scenario of the file.
    engine : {"c", "python"}, keyword-only
        The simulation loop.
    validation_samples : int, keyword-only
        Random points for the compiled step against the reference.
    progress : callable, keyword-only
        Called with a line before each stage.

    Returns
    -------
    RunReport

    Raises
    ------
    BondGraphError
        From the stage that failed (the output folder is left untouched).
    """
    from synthesis import synthesize

    from .artifacts import build_controller, write_controller
    from .closed_loop import synthesized_controller

    say = progress or (lambda message: None)
    target = Path(directory)
    target.parent.mkdir(parents=True, exist_ok=True)
    work = target.parent / f".{target.name}.tmp-{os.getpid()}-{secrets.token_hex(3)}"
    work.mkdir()
    stages: list = []

    def stage(name: str, fn):
        say(f"[{len(stages) + 1}/9] {name}")
        start = time.perf_counter()
        result, text = fn()
        stages.append((name, time.perf_counter() - start, text))
        return result

    try:
        causality = stage("check", lambda: (assign_causality(graph), "valid; causality "
                                            "assigned"))
        eqs = stage("derive", lambda: _derive(graph, causality))
        law = stage("synthesize", lambda: (synthesize(graph), "steps " + ", ".join(
            s.name for s in read_steps(graph))))
        holds = stage("verify", lambda: _verify(law))
        controller_dir = work / "controller"
        artifacts = stage("generate", lambda: (write_controller(law, controller_dir),
                                               f"C controller in {controller_dir.name}/"))
        library = stage("compile", lambda: (build_controller(artifacts), "gcc -std=c99 -Wall "
                                            "-Wextra -Werror -O2"))
        validation = stage("validate", lambda: _validate(law, library, validation_samples))
        step_ns = stage("time", lambda: _timed(controller_dir))
        setup_dir = work / "controller"
        report = stage("simulate", lambda: _simulate(
            graph, work / "simulation", lambda g: synthesized_controller(law, g, setup_dir),
            scenarios, engine, say))
        metrics = {k: v.to_dict() for k, v in report.metrics.items()} if report else {}
        result = RunReport(model=graph.name, directory=target, stages=tuple(stages),
                           certificate=holds, validation=validation.to_dict()
                           if hasattr(validation, "to_dict") else dict(validation),
                           step_ns=step_ns, metrics=metrics)
        (work / "report.md").write_text(_markdown(graph, law, eqs, result, report,
                                                  artifacts))
        _replace(work, target)
        return result
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def _derive(graph, causality):
    eqs = derive_state_equations(graph, causality)
    return eqs, f"{len(eqs.states)} states, {len(eqs.inputs)} inputs ({eqs.form})"


def read_steps(graph: BondGraph):
    """The ``[control]`` steps of a model (for the stage line)."""
    from synthesis import read_objective

    objective = read_objective(graph)
    return objective.steps if objective else ()


def _verify(law):
    holds = law.certificate_holds
    if law.certificate is not None and hasattr(law.certificate, "recheck"):
        checked = law.certificate.recheck()
        holds = None if checked is None else bool(checked)
    text = {True: "certificate holds (re-checked exactly)", False: "certificate FAILS",
            None: "no certificate" if law.certificate is None else
            "certificate not shown (see the law's certificate for why)"}[holds]
    return holds, text


def _validate(law, library, samples):
    from .artifacts import validate_controller

    v = validate_controller(law, library, samples=samples)
    return v, (f"max relative error {v.max_error:.3g} over {v.compared} values at {samples} "
               f"points")


def _timed(directory: Path):
    ns = _step_timing(directory)
    return ns, (f"median {ns['median']} ns, p99 {ns['p99']} ns per step" if ns
                else "make not found: not timed")


def _simulate(graph, directory, factory, scenarios, engine, say):
    from .campaign import simulate_model
    from .scenario import default_scenarios

    if not (scenarios or default_scenarios(graph)):
        return None, "the model declares no scenario"
    report = simulate_model(graph, directory, factory, scenarios=scenarios, engine=engine,
                            progress=lambda name, f: f >= 1.0 and say(f"  scenario {name} done"))
    return report, ", ".join(report.metrics)


def _replace(work: Path, target: Path) -> None:
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{os.getpid()}-{secrets.token_hex(3)}"
        os.replace(target, old)
    os.replace(work, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _fmt(value, spec=".4g") -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return format(value, spec)
    return str(value)


def _markdown(graph, law, eqs, result: RunReport, report, artifacts) -> str:
    lines = [f"# bondsynth run: {graph.name}", "", graph.description, "",
             "## Pipeline", "", "| stage | seconds | result |", "| --- | --- | --- |"]
    lines += [f"| {s} | {t:.2f} | {r} |" for s, t, r in result.stages]
    lines += ["", "## Control law", "", "```text", law.describe(), "```", "",
              "## Generated controller", "",
              f"- files: {', '.join(p.name for p in artifacts.files)} (in `controller/`)",
              f"- step: {artifacts.flops} operations, sample period {artifacts.sample_period:g} s,"
              f" fault flags {', '.join(artifacts.fault_names) or 'none'}",
              f"- validation against the symbolic law: max relative error "
              f"{_fmt(result.validation.get('max_error'), '.3g')} over "
              f"{result.validation.get('compared')} values",
              ]
    if result.step_ns:
        lines.append(f"- time per step (compiled C, this machine): min {result.step_ns['min']} ns, "
                     f"median {result.step_ns['median']} ns, p99 {result.step_ns['p99']} ns, "
                     f"max {result.step_ns['max']} ns")
    if report is not None:
        keys = [("fall_time", "E below 10% [s]"), ("error_rms", "E RMS after settle"),
                ("error_max", "E max after settle"), ("audit_min", "audit min [J]"),
                ("dissipated_min", "D min [J]"), ("state_min", "flywheel min"),
                ("faults", "fault samples"), ("real_time_factor", "real-time factor")]
        lines += ["", "## Closed-loop simulation", "",
                  "| scenario | " + " | ".join(k[1] for k in keys) + " | agreement |",
                  "| --- |" + " --- |" * (len(keys) + 1)]
        for name, m in result.metrics.items():
            agree = "; ".join(f"{a['signal']}: {100 * a['rms_relative']:.3g}% RMS on "
                              f"{a['samples']} samples" for a in m.get("agreements", ())
                              if a.get("rms_relative") is not None) or "—"
            lines.append(f"| {name} | " + " | ".join(_fmt(m.get(k)) for k, _ in keys)
                         + f" | {agree} |")
        lines += ["", "The passivity audit is min over t of ∫₀ᵗ s dt + W(0) with W the "
                  "certified storage; D = ∫ s dt − (W − W(0)) is the energy dissipated "
                  "(negative values are the sampling defect of the 1 kHz controller)."]
        unaudited = [n for n, m in result.metrics.items()
                     if m.get("audit_min") is not None and m.get("storage") is None]
        if unaudited:
            lines.append(f"For {', '.join(unaudited)} no certified storage for the declared "
                         "supply s is audited (W = 0): the law has no certificate, or its "
                         "certificate bounds another supply (see its scope in the synthesis "
                         "output); the audit column is then min ∫s dt, which need not stay ≥ 0.")
        lines.append("")
        for name, files in report.files.items():
            lines.append(f"### {name}")
            lines.append("")
            for f in files:
                if f.suffix == ".png":
                    rel = Path("simulation") / name / f.name
                    lines.append(f"![{f.stem}]({rel.as_posix()})")
            lines.append("")
    return "\n".join(lines) + "\n"
