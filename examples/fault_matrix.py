"""The fault matrix of docs/robustness.md: every fault scenario of the seed machines, simulated.

For each seed machine the synthesized controller is generated with the
runtime passivity observer (:mod:`codegen.monitor`), compiled, and run
through the model's nominal scenario and each ``fault_*`` scenario
(:mod:`codegen.faults`); each run is classified:

* **failed** — the run stopped (a non-finite state), a command was
  non-finite, the passivity audit ``W(0) + ∫s dt`` went below 0 (by more
  than 1e-6 of W(0)), or the storage balance ``D = ∫s dt − (W(t) − W(0))``
  did (by more than 1% of the nominal run's W(0): energy was generated
  inside the loop; the sampled nominal run itself is slightly negative);
* **degraded** — passive and finite, but the generated code raised a fault
  flag, or the coordination error after ``settle`` exceeds twice the nominal
  run's;
* **survived** — otherwise.

``python examples/fault_matrix.py`` runs everything (one to three minutes on
two cores), writes ``examples/fault_matrix.json`` and replaces the
fault-matrix section of ``docs/robustness.md``; ``--render`` rewrites the
section from the cached JSON without simulating; ``--check`` renders it from
the cached JSON and exits 1 if the document differs (what
``tests/test_faults.py`` does).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
JSON = ROOT / "examples" / "fault_matrix.json"
DOC = ROOT / "docs" / "robustness.md"
MARKER = "<!-- section: fault-matrix (owned by the fault-injection work) -->"
MODELS = ("hydraulic_teleop_1dof", "hydraulic_teleop_1dof_contact", "pneumatic_teleop_1dof")
#: Why a run failed, as read from its numbers (shown under the model's table).
NOTES = {
    ("hydraulic_teleop_1dof", "fault_dropout"):
        "with q and qdot held for 0.2 s the coordination law and the flywheel's power "
        "bookkeeping run on stale signals, so the power matrix is no longer lossless: the loop "
        "generates energy and delivers it to the hand's damping",
    ("hydraulic_teleop_1dof", "fault_delay"):
        "one sample of delay on every signal destabilises the free-motion gains (alpha = 3, "
        "rho = 40000); the contact file's gains (0.15, 900) survive the same delay",
    ("hydraulic_teleop_1dof", "fault_hard_wall"):
        "against the 1e8 N/m wall P_L rises to P_s, beyond the certified bound "
        "|P_L| <= 0.9 P_s (from t = 0.89 s); the flywheel empties (flywheel_low) and the loop "
        "turns active",
    ("hydraulic_teleop_1dof", "fault_supply_pressure"):
        "P_L = 0.97 P_s is outside the certificate's bound |P_L| <= 0.9 P_s: the storage, "
        "which divides by the vanishing flow gain K_qbar, grows by more than the supplied "
        "energy (the audit itself stays >= 0)",
    ("hydraulic_teleop_1dof", "fault_release"):
        "without the hand's damping the sampled loop diverges (qdot reaches 8e7 rad/s and "
        "x_v 1e4 m: the plant has no stroke limits); the supply is 0 after the release, so the "
        "audit stays >= 0 while the storage grows without bound and the observer, fed with "
        "the diverging signals, drifts from the audit",
    ("pneumatic_teleop_1dof", "fault_delay"):
        "the delay makes the sampled loop generate about 330 J; the tank's 450 J covers it, so "
        "the audit and the observer stay >= 0",
    ("pneumatic_teleop_1dof", "fault_tank_low"):
        "with 0.125 J in the tank (below the emergency threshold) the loop still generates "
        "about 5 J by this balance. Not necessarily a breach of the certificate: in "
        "emergency mode the certificate (synthesis/tank_certificate.py) bounds the "
        "UN-amplified supply (F_bar_d = F_tilde_d = 0), while this balance integrates the "
        "amplified s_p, so it also counts the amplification power the controller no longer "
        "applies (not separated here)",
}


def _observer(law, graph):
    """The observer with the certified storage, else the controller's storage, else None."""
    from codegen.closed_loop import audit_storage
    from codegen.errors import CodegenError
    from codegen.monitor import passivity_observer

    storage = audit_storage(law, graph)
    attempts = ([storage] if storage is not None else []) + [None]
    why = ""
    for s in attempts:
        try:
            return passivity_observer(law, graph, storage=s), storage
        except CodegenError as exc:
            why = str(exc)
    return why, storage


def run_model(model: str, build: Path) -> dict:
    """Simulate a model's nominal scenario and every fault scenario; the matrix rows."""
    import numpy as np

    from bondgraph import load_model
    from codegen.campaign import default_error_output
    from codegen.controller import controller_function
    from codegen.errors import CodegenError
    from codegen.metrics import compute_metrics
    from codegen.plant import parameter_vector, plant_from_graph
    from codegen.scenario import default_scenarios, read_scenario
    from codegen.simulate import simulate
    from synthesis import synthesize

    graph = load_model(model)
    law = synthesize(graph)
    observer, storage = _observer(law, graph)
    monitor = observer if not isinstance(observer, str) else None
    ctl = controller_function(law, monitor=monitor)
    plant = plant_from_graph(graph, commands=[c.name for c in law.commands])
    supply = graph.control["supply"]
    found = dict(law.results).get("coordination_output")
    error = (str(found) if found is not None else None) or next(
        (str(s.result.output) for s in law.steps
         if hasattr(s.result, "output") and hasattr(s.result, "gain")), None) \
        or default_error_output(graph)
    nominal = default_scenarios(graph)[0]
    names = [nominal] + [n for n in graph.scenarios if n.startswith("fault_")]
    rows = []
    base = read_scenario(graph, nominal, plant)
    for name in names:
        scenario = read_scenario(graph, name, plant)
        row = {"scenario": name, "description": scenario.description,
               "faults": _fault_text(graph, scenario, base)}
        try:
            run = simulate(graph, ctl.function, scenario,
                           controller_parameters=ctl.nominal_parameters, xc0=ctl.initial_state,
                           measured=[str(m.symbol) for m in law.measured],
                           commands=[c.name for c in law.commands],
                           controller_state_names=[s.name for s in ctl.states],
                           fault_names=ctl.fault_names, build_dir=build, plant=plant)
        except CodegenError as exc:
            row.update(stopped=str(exc))
            rows.append(row)
            continue
        values = dict(zip(plant.parameters,
                          parameter_vector(plant, graph, dict(scenario.mismatch))))
        m = compute_metrics(run, error=error, settle=scenario.settle, supply=supply,
                            storage=storage, parameters=values)
        flags = {n: int(np.count_nonzero(run.fault[:, i]))
                 for i, n in enumerate(run.names["fault"]) if np.any(run.fault[:, i])}
        row.update(stopped=None, audit_min=m.audit_min, storage_initial=m.storage_initial,
                   dissipated_min=m.dissipated_min,
                   audit_final=m.audit_final, error_max=m.error_max, error_rms=m.error_rms,
                   finite_commands=bool(np.all(np.isfinite(run.u))), flags=flags,
                   samples=len(run.t))
        if monitor is not None:
            energy = run.column("observed_energy", "xc")[1:]
            flag = run.column("passivity_observer", "fault")
            row.update(observer_min=float(energy.min()), observer_final=float(energy[-1]),
                       observer_first=float(run.t[int(np.argmax(flag))]) if np.any(flag)
                       else None)
        rows.append(row)
    for row in rows:
        row["verdict"] = verdict(row, rows[0])
    return {"model": model, "error_output": error, "supply": supply,
            "storage": "certified storage" if storage is not None else "none (W = 0)",
            "observer": monitor.to_dict() if monitor is not None else None,
            "observer_missing": None if monitor is not None else observer, "rows": rows}


def _fault_text(graph, scenario, base) -> str:
    """What the scenario injects (against the nominal scenario ``base``), in one line."""
    from bondgraph import PortRole

    parts = [] if scenario.faults.empty else scenario.faults.describe().splitlines()
    for key in ("noise", "quantisation"):
        table = getattr(scenario, key)
        if table:
            parts.append(f"sensor {key} " + ", ".join(f"{k} {v:g}" for k, v in table.items()))
    nominal = scenario.name == base.name
    env = {p.element for p in graph.ports if p.role is PortRole.ENVIRONMENT}
    parts += [f"{k} = {v}" for k, v in scenario.inputs.items()
              if k in env and v != base.inputs.get(k)]
    if scenario.plant_rate != base.plant_rate:
        parts.append(f"plant at {scenario.plant_rate:g} Hz")
    return "; ".join(parts) or ("none (nominal)" if nominal else "operator input only")


def verdict(row: dict, nominal: dict) -> str:
    """survived / degraded / failed against the nominal run's row (module docstring)."""
    if row.get("stopped") or not row.get("finite_commands", False):
        return "failed"
    tol = 1e-6 * max(1.0, abs(row["storage_initial"]))
    if row["audit_min"] < -tol or row["dissipated_min"] < -0.01 * max(
            1.0, abs(nominal.get("storage_initial") or 0.0)):
        return "failed"
    reference = nominal.get("error_max") or 0.0
    if row["flags"] or (row["error_max"] is not None and reference > 0
                        and row["error_max"] > 2 * reference):
        return "degraded"
    return "survived"


def _g(value, scale=1.0) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value * scale:.4g}"


def render(data: dict) -> str:
    """The fault-matrix section (from the marker line to before the next marker)."""
    lines = [MARKER, "## Fault matrix", "",
             "Every `fault_*` scenario of the seed machines (keys in `codegen.faults`; they are "
             "`default = false`, so `bondsynth run` skips them; `bondsynth simulate MODEL "
             "--scenario NAME` runs one), simulated with the synthesized controller compiled "
             "with its runtime passivity observer (`codegen.monitor`). Regenerate with "
             "`python examples/fault_matrix.py` (the numbers below are from "
             "`examples/fault_matrix.json`).", "",
             "Verdicts: **failed** — the run stopped, a command was NaN/Inf, the passivity "
             "audit min(W(0) + ∫s dt) < 0, or the storage balance "
             "min(∫s dt − (W(t) − W(0))) "
             "< −1% of the nominal run's W(0) (energy generated inside the loop; the sampled "
             "nominal run's own balance is slightly negative); **degraded** — passive and "
             "finite, but the "
             "generated code raised a fault flag or the coordination error after `settle` is "
             "more than twice the nominal run's; **survived** — otherwise. Audit, balance and "
             "observer are in J; the errors (after `settle`) in mm; flags are the number of "
             "samples each flag "
             "was set.", ""]
    for block in data["models"]:
        obs = block["observer"]
        observer = (f"observer: E(0) = {obs['storage_kind']}, E += T·s with s in "
                    f"{', '.join(obs['signals'])} (midpoints and backward differences) and "
                    f"the held commands {', '.join(obs['commands']) or '(none)'}" if obs else
                    "no observer: " + block["observer_missing"].split("; measure")[0])
        lines += [f"### {block['model']}", "",
                  f"Supply `{block['supply']}`, storage: {block['storage']}, error output "
                  f"`{block['error_output']}`; {observer}.", "",
                  "| scenario | fault | verdict | audit min | balance min | W(0) | "
                  "observer min | max error | RMS error | NaN/Inf command | flags raised |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in block["rows"]:
            fault = r["faults"].replace("|", "\\|")
            if r.get("stopped"):
                lines.append(f"| `{r['scenario']}` | {fault} | failed | run stopped: "
                             f"{r['stopped'].split(': ', 2)[-1]} | | | | | | | |")
                continue
            flags = ", ".join(f"{k} {v}" for k, v in r["flags"].items()) or "none"
            lines.append(f"| `{r['scenario']}` | {fault} | {r['verdict']} | "
                         f"{_g(r['audit_min'])} | {_g(r['dissipated_min'])} | "
                         f"{_g(r['storage_initial'])} | "
                         f"{_g(r.get('observer_min'))} | {_g(r['error_max'], 1e3)} | "
                         f"{_g(r['error_rms'], 1e3)} | "
                         f"{'no' if r['finite_commands'] else 'yes'} | {flags} |")
        lines.append("")
        notes = [(r["scenario"], NOTES.get((block["model"], r["scenario"])))
                 for r in block["rows"] if r.get("verdict") == "failed"]
        for name, note in notes:
            first = next(r.get("observer_first") for r in block["rows"]
                         if r["scenario"] == name)
            trip = f" The observer first flags it at t = {first:g} s." if first is not None \
                else ""
            lines.append(f"* `{name}`: {note or 'not analysed'}.{trip}")
        if notes:
            lines.append("")
    lines += ["Where the audit is negative it says by how much passivity was lost "
              "(the energy the machine delivered beyond W(0) plus what it was given); the "
              "observer column is the same balance computed inside the controller from its "
              "measurements (with the controller's storage as W(0) where the certified "
              "storage is not measurable), so a negative value there is a flag the real-time "
              "system sees.", ""]
    return "\n".join(lines)


def replace_section(text: str, section: str) -> str:
    """``text`` with the fault-matrix section (marker line to the next marker) replaced."""
    start = text.index(MARKER)
    nxt = text.find("<!-- section:", start + len(MARKER))
    end = len(text) if nxt < 0 else nxt
    return text[:start] + section + ("\n" if nxt >= 0 else "") + text[end:]


def main(argv=None) -> int:
    """Run the matrix (or, with --check, compare the document with the cached JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="render from examples/fault_matrix.json and compare with the doc")
    parser.add_argument("--render", action="store_true",
                        help="rewrite the doc section from examples/fault_matrix.json")
    parser.add_argument("--models", nargs="*", default=list(MODELS))
    args = parser.parse_args(argv)
    if args.check or args.render:
        data = json.loads(JSON.read_text(encoding="utf-8"))
        expected = replace_section(DOC.read_text(encoding="utf-8"), render(data))
        if args.render:
            DOC.write_text(expected, encoding="utf-8")
        elif expected != DOC.read_text(encoding="utf-8"):
            sys.stderr.write(f"{DOC}: the fault-matrix section differs from {JSON}; run "
                             f"python examples/fault_matrix.py\n")
            return 1
        return 0
    with tempfile.TemporaryDirectory(prefix="bondsynth-faults-") as tmp:
        data = {"models": [run_model(m, Path(tmp)) for m in args.models]}
    JSON.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    DOC.write_text(replace_section(DOC.read_text(encoding="utf-8"), render(data)),
                   encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
