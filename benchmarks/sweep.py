"""Benchmark: simulations per second of a sweep, local engine versus the Dask LocalCluster.

The first seed with the ball (``hydraulic_teleop_1dof_contact``) is
synthesized and its C controller built once (into a temporary directory); one
plan (:func:`codegen.sweep.make_plan`: ±20% on A_p, K_q, epsilon, M_q and the
contact stiffness k_env, ``--samples`` runs of the ``"ball"`` scenario cut to
``--duration`` seconds) is then run in the same process by both engines of
:func:`codegen.sweep_engines.run_sweep`: the plain local loop, and a Dask
``LocalCluster`` of ``--workers`` processes with one thread each. Printed: a
table with, per engine, the samples, the start-up time (the cluster's), the
wall time of the samples, simulations per second, the mean seconds per sample
(code generation of the plant loop included) and the 1-minute load average;
then the ratio dask / local of the rates, and whether the two engines'
results are identical (they must be: the draws are seeded per sample).

Run ``python benchmarks/sweep.py`` (defaults: 16 samples of 2 s, 2 workers).
On a machine with other work running the ratio is below the number of cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bondgraph import load_model  # noqa: E402
from codegen.closed_loop import synthesized_controller  # noqa: E402
from codegen.sweep import make_plan  # noqa: E402
from codegen.sweep_engines import run_sweep  # noqa: E402
from synthesis import synthesize  # noqa: E402

MODEL = "hydraulic_teleop_1dof_contact"
SCENARIO = "ball"
VARY = ["A_p=±20%", "K_q=±20%", "epsilon=±20%", "M_q=±20%", "k_env=±20%"]


def main(argv=None) -> int:
    """Run both engines on one plan and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    graph = load_model(MODEL)
    with tempfile.TemporaryDirectory(prefix="bondsynth-bench-sweep-") as tmp:
        setup = synthesized_controller(synthesize(graph), graph, Path(tmp))
        plan = make_plan(graph, setup, VARY, samples=args.samples, scenario=SCENARIO,
                         seed=args.seed, duration=args.duration)
        results = {}
        for engine in ("local", "dask"):
            results[engine] = run_sweep(plan, engine=engine, workers=args.workers)
            r = results[engine]
            results[engine] = (r, os.getloadavg()[0])
    print(f"sweep of {MODEL}/{SCENARIO}: {args.samples} samples of {args.duration:g} s, "
          f"{'; '.join(VARY)}, seed {args.seed}, {os.cpu_count()} cores")
    print(f"{'engine':8s} {'samples':>7s} {'start-up s':>10s} {'wall s':>8s} {'sims/s':>8s} "
          f"{'s/sample':>9s} {'load':>5s}")
    for engine, (r, load) in results.items():
        per = sum(s.seconds for s in r.samples) / len(r.samples)
        label = engine if engine == "local" else f"dask x{args.workers}"
        print(f"{label:8s} {len(r.samples):7d} {r.startup_time:10.2f} {r.wall_time:8.2f} "
              f"{r.rate:8.3f} {per:9.3f} {load:5.2f}")
    local, dask = results["local"][0], results["dask"][0]
    print(f"ratio dask/local sims/s: {dask.rate / local.rate:.2f} "
          f"(with the cluster's start-up: "
          f"{local.wall_time / (dask.wall_time + dask.startup_time):.2f})")
    same = local.samples == dask.samples
    print(f"results identical: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
