"""Benchmark: real-time factor of the first seed's closed-loop simulation.

The first seed (``hydraulic_teleop_1dof``) is synthesized, its C controller
written, built and loaded (:func:`codegen.closed_loop.synthesized_controller`,
into a temporary directory), and the 10 s ``"free"`` scenario simulated with
:func:`codegen.simulate.simulate`: the compiled loop (``engine="c"``, the
plant's RK4 and the controller in C) and, as the baseline in the same process,
the Python loop (``engine="python"``, the same compiled controller called per
sample). Printed, one JSON line per engine::

    {"engine": "c", "simulated_seconds": 10.0, "wall_seconds": ...,
     "cpu_seconds": ..., "real_time_factor": ..., "cpu_real_time_factor": ...,
     "build_seconds": ...}

``real_time_factor`` is simulated seconds per wall-clock second of the loop
(``Trajectory.real_time_factor``), ``cpu_real_time_factor`` per CPU second;
``load_average`` is the 1-minute load when the row is printed (on a busy
machine the wall-clock factor drops, the CPU one much less); the time to
generate and compile code (``build_seconds``: the controller's
setup, and the C loop's own build) is excluded from both and reported. The C
loop's row also gives ``speedup_vs_python`` (ratio of the real-time factors).
The C engine runs ``--repeat`` times (default 3; its generated loop is built
once and reused) and the best run is reported.

Run ``python benchmarks/closed_loop.py`` or ``--quick`` (the Python loop on
the first 1 s of the run only: its real-time factor is per simulated second, so
it stays comparable). Target (issue 6): >= 500x real time for the C loop.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bondgraph import load_model  # noqa: E402
from codegen.closed_loop import synthesized_controller  # noqa: E402
from codegen.plant import plant_from_graph  # noqa: E402
from codegen.scenario import read_scenario  # noqa: E402
from codegen.simulate import simulate  # noqa: E402
from synthesis import synthesize  # noqa: E402

MODEL = "hydraulic_teleop_1dof"
SCENARIO = "free"


def run(graph, plant, setup, scenario, engine: str, build_dir: Path | None) -> dict:
    """One simulation; its timing row."""
    traj = simulate(graph, setup.controller, scenario, controller_parameters=setup.parameters,
                    xc0=setup.xc0, measured=setup.measured, commands=setup.commands,
                    controller_state_names=setup.state_names, engine=engine,
                    build_dir=build_dir, plant=plant)
    return {"engine": engine, "simulated_seconds": round(traj.duration, 6),
            "samples": int(len(traj.t)), "wall_seconds": round(traj.wall_time, 4),
            "cpu_seconds": round(traj.cpu_time, 4),
            "real_time_factor": round(traj.real_time_factor, 3),
            "cpu_real_time_factor": round(traj.cpu_real_time_factor, 3),
            "build_seconds": round(traj.build_time, 3)}


def main(argv: list[str] | None = None) -> int:
    """Print one JSON line per engine, then a short summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="the Python baseline on the first 1 s of the scenario only")
    parser.add_argument("--repeat", type=int, default=3, help="runs of the C engine (best kept)")
    args = parser.parse_args(argv)
    graph = load_model(MODEL)
    law = synthesize(graph)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bondsynth-bench-") as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        setup = synthesized_controller(law, graph, tmp / "controller")
        controller_build = time.perf_counter() - start
        plant = plant_from_graph(graph, commands=setup.commands)
        scenario = read_scenario(graph, SCENARIO, plant)
        best = None
        for _ in range(max(args.repeat, 1)):
            row = run(graph, plant, setup, scenario, "c", tmp / "loop")
            if best is None or row["wall_seconds"] < best["wall_seconds"]:
                best = row
        best["controller_build_seconds"] = round(controller_build, 2)
        python_scenario = scenario
        if args.quick:
            python_scenario = dataclasses.replace(scenario, duration=min(scenario.duration, 1.0))
        base = run(graph, plant, setup, python_scenario, "python", None)
        best["speedup_vs_python"] = round(best["real_time_factor"] / base["real_time_factor"], 1)
        rows = [best, base]
    for row in rows:
        sys.stdout.write(json.dumps({"model": MODEL, "scenario": SCENARIO, **row,
                                     "load_average": round(os.getloadavg()[0], 2)}) + "\n")
    c, py = rows
    sys.stdout.write(
        f"{MODEL} '{SCENARIO}' ({c['simulated_seconds']:g} s simulated): C loop "
        f"{c['real_time_factor']:.0f}x real time ({c['cpu_real_time_factor']:.0f}x per CPU "
        f"second; build {c['build_seconds']:.1f} s + controller {c['controller_build_seconds']:.1f}"
        f" s, excluded), Python loop {py['real_time_factor']:.2f}x; C/Python "
        f"{c['speedup_vs_python']:.0f}x (target >= 500x real time)\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
