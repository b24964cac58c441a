"""Running a sweep: the engines (a plain loop, or Dask), the collected result, its files.

:func:`run_sweep` runs the nominal plant and then the samples ``0 .. N-1``
of a :class:`~codegen.sweep.SweepPlan` with :func:`codegen.sweep.run_sample`
on one of :data:`ENGINES`:

* ``"local"`` (default): a plain loop in this process;
* ``"dask"``: :mod:`dask.distributed` — a ``LocalCluster`` of ``workers``
  processes with one thread each, started for the sweep and closed after it,
  or an existing scheduler at ``scheduler`` (``tcp://host:8786``). The plan is
  scattered to every worker once; each worker prepares the model, the plant
  and the shipped controller library once (cached per process) and runs the
  samples it is given. Results are gathered as they complete (``progress``
  is called after each) and put back in index order.

Both engines run the same :func:`~codegen.sweep.run_sample` on the same
draws, so their results are identical (a sample's values depend only on
``(seed, i)``); only the timing differs.

The results are collected in a :class:`SweepResult` (:func:`summarize`):
the distribution of every metric of :data:`codegen.sweep.METRICS` (min, p5,
median, p95, max over the runs that finished) and the worst cases by a metric
of :data:`codegen.sweep.RANKS` (failed runs first). :func:`write_sweep`
writes ``sweep.json`` (:meth:`SweepResult.to_dict`), ``sweep.png``
(histograms of the metrics, the nominal value marked) and ``worst.toml``
(:func:`worst_toml`: the worst cases as scenario tables that ``bondsynth
simulate --scenario`` reruns).

Structural preconditions: for ``"dask"``, the ``dask[distributed]`` package,
and workers that can import bondsynth and compile C (the plant loop is built
on the worker) on the same platform as this process.

Examples
--------
>>> ENGINES
('local', 'dask')

References
----------
Dask Development Team, *Dask: Library for dynamic task scheduling* (2016),
``distributed``: ``Client.scatter``, ``Client.submit``, ``as_completed``.
"""

from __future__ import annotations

import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .errors import CodegenError
from .sweep import METRICS, RANKS, SampleResult, SweepError, SweepPlan, run_sample

__all__ = ["ENGINES", "SweepResult", "summarize", "run_sweep", "run_local", "run_dask",
           "worst_toml", "plot_sweep", "write_sweep"]

#: The sweep engines.
ENGINES = ("local", "dask")


def _stats(values: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"min": float(a.min()), "p5": float(np.percentile(a, 5)),
            "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: the plan, the nominal run, every sample, the distributions.

    Attributes
    ----------
    plan : SweepPlan
    nominal : SampleResult
    samples : tuple of SampleResult
        In index order.
    engine : str
        Which engine ran the samples (``"local"``, ``"dask"``).
    wall_time : float
        Seconds the samples took, from the engine being up to the last result.
    startup_time : float
        Seconds the engine took to start (a Dask cluster), before ``wall_time``.
    rank : str
        The metric of :data:`RANKS` the worst cases are ranked by.
    """

    plan: SweepPlan
    nominal: SampleResult
    samples: tuple
    engine: str
    wall_time: float
    startup_time: float = 0.0
    rank: str = "error_max"

    @property
    def rate(self) -> float:
        """Simulations per second of wall time."""
        return len(self.samples) / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def failed(self) -> tuple[SampleResult, ...]:
        """The samples whose run failed."""
        return tuple(s for s in self.samples if s.failure)

    def distribution(self) -> dict[str, dict[str, float] | None]:
        """Per metric of :data:`METRICS`: min, p5, median, p95, max over the runs that finished."""
        ok = [s for s in self.samples if not s.failure]
        return {name: _stats([s.metric(name) for s in ok if s.metric(name) is not None])
                for name in METRICS}

    def worst(self, k: int) -> tuple[SampleResult, ...]:
        """The ``k`` worst samples by :attr:`rank` (failed runs first, then by index)."""
        larger = RANKS[self.rank]

        def badness(s: SampleResult):
            v = s.metric(self.rank)
            if s.failure or v is None:
                return (0, 0.0, s.index)
            return (1, -v if larger else v, s.index)
        return tuple(sorted(self.samples, key=badness)[:max(k, 0)])

    def describe(self, worst: int = 3) -> str:
        """The plan, the nominal run, the distributions and the worst cases, as text."""
        lines = [self.plan.describe(),
                 f"  {len(self.samples)} runs by the {self.engine} engine in "
                 f"{self.wall_time:.3g} s ({self.rate:.3g} simulations/s"
                 + (f", after {self.startup_time:.3g} s start-up" if self.startup_time > 0.05
                    else "") + "); "
                 f"{len(self.failed)} failed",
                 f"  {self.nominal.describe()}",
                 f"  {'metric':15s} {'min':>11s} {'p5':>11s} {'median':>11s} {'p95':>11s} "
                 f"{'max':>11s}"]
        for name, st in self.distribution().items():
            if st is not None:
                lines.append(f"  {name:15s} " + " ".join(f"{st[q]:11.4g}" for q in
                                                         ("min", "p5", "median", "p95", "max")))
        lines.append(f"  worst by {self.rank}:")
        lines += [f"    {s.describe()}" for s in self.worst(worst)]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"plan": self.plan.to_dict(), "engine": self.engine,
                "wall_time": self.wall_time, "startup_time": self.startup_time,
                "simulations_per_second": self.rate if math.isfinite(self.rate) else None,
                "rank": self.rank, "nominal": self.nominal.to_dict(),
                "distribution": self.distribution(), "failed": len(self.failed),
                "samples": [s.to_dict() for s in self.samples]}


def summarize(plan: SweepPlan, nominal: SampleResult, samples: Sequence[SampleResult], *,
              engine: str, wall_time: float, startup_time: float = 0.0,
              rank: str = "error_max") -> SweepResult:
    """Collect the results of a sweep (any order) into a :class:`SweepResult`.

    Raises
    ------
    SweepError
        ``rank`` is not one of :data:`RANKS`, or the samples are not exactly
        ``0 .. plan.samples-1``.
    """
    if rank not in RANKS:
        raise SweepError(f"rank {rank!r}; expected one of {', '.join(RANKS)}", item=rank)
    ordered = tuple(sorted(samples, key=lambda s: s.index))
    if [s.index for s in ordered] != list(range(plan.samples)):
        raise SweepError(f"sweep of {plan.samples} samples: got results for "
                         f"{[s.index for s in ordered]}")
    return SweepResult(plan=plan, nominal=nominal, samples=ordered, engine=engine,
                       wall_time=float(wall_time), startup_time=float(startup_time), rank=rank)


def run_local(plan: SweepPlan, *,
              progress: Callable[[int, int], None] | None = None) -> list[SampleResult]:
    """Run every sample of ``plan`` in this process, in index order.

    ``progress(done, total)`` is called with 0 first, then after each sample.
    """
    out = []
    if progress is not None:
        progress(0, plan.samples)
    for i in range(plan.samples):
        out.append(run_sample(plan, i))
        if progress is not None:
            progress(i + 1, plan.samples)
    return out


def run_dask(plan: SweepPlan, *, scheduler: str | None = None, workers: int = 2,
             progress: Callable[[int, int], None] | None = None) -> list[SampleResult]:
    """Run every sample of ``plan`` on Dask workers; results in index order.

    Parameters
    ----------
    plan : SweepPlan
    scheduler : str, keyword-only, optional
        Address of a running scheduler; default: a ``LocalCluster`` of
        ``workers`` processes with one thread each.
    workers : int, keyword-only
        Processes of the local cluster (ignored with ``scheduler``).
    progress : callable, keyword-only, optional
        ``progress(done, total)``: with 0 once the workers are up, then after
        each finished sample.

    Raises
    ------
    SweepError
        ``dask.distributed`` is not installed, ``workers`` < 1, or the
        scheduler cannot be reached.
    """
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("the dask engine needs dask.distributed; install it with "
                         "pip install 'dask[distributed]' or use --engine local") from None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"--workers {workers!r}; expected an integer >= 1")
    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout="10s")
    except OSError as exc:
        if cluster is not None:
            cluster.close()
        raise SweepError(f"dask scheduler {scheduler or 'LocalCluster'}: cannot connect "
                         f"({exc}); start one with `dask scheduler` or omit --scheduler",
                         item=scheduler) from None
    try:
        if progress is not None:
            progress(0, plan.samples)
        shared = client.scatter(plan, broadcast=True)
        futures = [client.submit(run_sample, shared, i, pure=False)
                   for i in range(plan.samples)]
        results = []
        for done, future in enumerate(as_completed(futures), start=1):
            results.append(future.result())
            if progress is not None:
                progress(done, plan.samples)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return sorted(results, key=lambda r: r.index)


def run_sweep(plan: SweepPlan, *, engine: str = "local", scheduler: str | None = None,
              workers: int = 2, rank: str = "error_max",
              progress: Callable[[int, int], None] | None = None) -> SweepResult:
    """Run a sweep: the nominal plant here, the samples on ``engine``.

    Parameters
    ----------
    plan : SweepPlan
    engine : {"local", "dask"}, keyword-only
        ``scheduler`` implies ``"dask"``.
    scheduler : str, keyword-only, optional
        Address of an existing Dask scheduler.
    workers : int, keyword-only
        Processes of the Dask ``LocalCluster``.
    rank : str, keyword-only
        The metric the worst cases are ranked by (:data:`codegen.sweep.RANKS`).
    progress : callable, keyword-only, optional
        ``progress(done, total)``: 0 when the engine is up, then after each sample.

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepError
        An unknown engine or rank, or a Dask set-up problem (see :func:`run_dask`).
    CodegenError
        The nominal run cannot be set up (see :func:`codegen.sweep.run_sample`).
    """
    if scheduler is not None:
        engine = "dask"
    if engine not in ENGINES:
        raise SweepError(f"engine {engine!r}; expected one of {', '.join(ENGINES)}",
                         item=str(engine))
    if rank not in RANKS:
        raise SweepError(f"rank {rank!r}; expected one of {', '.join(RANKS)}", item=str(rank))
    nominal = run_sample(plan, None)
    if nominal.failure:
        raise CodegenError(f"{plan.source}: the nominal run of scenario '{plan.scenario}' "
                           f"fails ({nominal.failure}); fix the nominal closed loop first")
    started = time.perf_counter()
    ready = []

    def report(done: int, total: int) -> None:
        if done == 0 and not ready:
            ready.append(time.perf_counter())
        if progress is not None:
            progress(done, total)
    if engine == "local":
        samples = run_local(plan, progress=report)
    else:
        samples = run_dask(plan, scheduler=scheduler, workers=workers, progress=report)
    end = time.perf_counter()
    up = ready[0] if ready else started
    return summarize(plan, nominal, samples, engine=engine, wall_time=end - up,
                     startup_time=up - started, rank=rank)


def worst_toml(result: SweepResult, k: int) -> str:
    """The ``k`` worst cases as ``[scenarios.<scenario>_worst_<j>]`` tables.

    Each is the swept scenario's table with the sample's parameter values
    merged into its ``mismatch`` (and the sweep's duration, if overridden);
    appended to the model file it reruns with ``bondsynth simulate MODEL
    --scenario <scenario>_worst_<j>``.
    """
    from bondgraph import loads_model
    from bondgraph.writer import toml_value

    plan = result.plan
    graph = loads_model(plan.model_text, source=plan.source)
    spec = dict(graph.scenarios[plan.scenario])
    worst = result.worst(k)
    lines = [f"# {len(worst)} worst of {len(result.samples)} samples by {result.rank} "
             f"(bondsynth sweep, seed {plan.seed}): " + "; ".join(v.text for v in plan.variations),
             f"# append to {plan.source} and run: bondsynth simulate {plan.source} "
             f"--scenario {plan.scenario}_worst_1 -o DIR"]
    for j, s in enumerate(worst, start=1):
        table = dict(spec)
        mismatch = dict(table.get("mismatch", {}))
        mismatch.update(dict(s.values))
        table["mismatch"] = mismatch
        if plan.duration is not None:
            table["duration"] = plan.duration
        what = s.failure or f"{result.rank} = {s.metric(result.rank):.6g}"
        table["description"] = (f"sweep worst case {j} of '{plan.scenario}' (seed {plan.seed}, "
                                f"sample {s.index}): {' '.join(what.split())}")
        lines += ["", f"[scenarios.{plan.scenario}_worst_{j}]"]
        lines += [f"{key} = {toml_value(value)}" for key, value in table.items()]
    return "\n".join(lines) + "\n"


def plot_sweep(result: SweepResult, path) -> Path:
    """Histograms of the metrics that vary over the samples, the nominal value marked; a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .metrics import atomic_write_bytes

    ok = [s for s in result.samples if not s.failure]
    shown = [n for n in METRICS if n != "faults"
             and any(s.metric(n) is not None for s in ok)] or ["faults"]
    cols = 2 if len(shown) > 1 else 1
    rows = (len(shown) + cols - 1) // cols
    fig = Figure(figsize=(5 * cols, 3.2 * rows), layout="constrained")
    fig.suptitle(f"{result.plan.model} / {result.plan.scenario}: {len(result.samples)} samples "
                 f"(seed {result.plan.seed}), {len(result.failed)} failed")
    for k, name in enumerate(shown):
        ax = fig.add_subplot(rows, cols, k + 1)
        data = [s.metric(name) for s in ok if s.metric(name) is not None]
        if data:
            ax.hist(data, bins=min(max(len(data) // 3, 5), 30), color="tab:blue", alpha=0.8)
        nominal = result.nominal.metric(name)
        if nominal is not None:
            ax.axvline(nominal, color="tab:red", linestyle="--", label="nominal")
            ax.legend(loc="best", fontsize="small")
        ax.set_xlabel(METRICS[name])
        ax.set_ylabel("samples")
        ax.grid(True, alpha=0.3)
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return atomic_write_bytes(path, buffer.getvalue())


def write_sweep(result: SweepResult, directory, *, worst: int = 3) -> tuple[Path, ...]:
    """Write ``sweep.json``, ``sweep.png`` and ``worst.toml`` (``worst`` cases) into a folder."""
    from .metrics import atomic_write_bytes

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    data = result.to_dict()
    data["worst"] = [s.index for s in result.worst(worst)]
    files = [atomic_write_bytes(out / "sweep.json",
                                (json.dumps(data, indent=2) + "\n").encode("utf-8")),
             plot_sweep(result, out / "sweep.png")]
    if worst > 0:
        files.append(atomic_write_bytes(out / "worst.toml",
                                        worst_toml(result, worst).encode("utf-8")))
    return tuple(files)
