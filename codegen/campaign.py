"""Simulating a model's scenarios with a controller: metrics, CSV and plots per scenario.

:func:`simulate_model` runs the chosen scenarios of a model (default: all, in
file order) against the controller a **factory** gives
(``controller_factory(graph)`` → :class:`~codegen.closed_loop.ControllerSetup`
or ``(controller, xc0, p_c)``), and writes ``DIR/<scenario>/`` (``trajectory.csv``,
``signals.png``, ``error.png``, ``commands.png``, ``passivity.png``) and
``DIR/metrics.json``. ``bondsynth simulate`` and ``bondsynth run`` call it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from bondgraph import BondGraph

from .closed_loop import ControllerSetup

__all__ = ["SimulationReport", "simulate_model", "default_error_output"]


@dataclass(frozen=True)
class SimulationReport:
    """The runs of :func:`simulate_model`: metrics and files per scenario."""

    model: str
    directory: Path
    metrics: Mapping[str, Any]
    files: Mapping[str, tuple[Path, ...]]

    def describe(self) -> str:
        """The metrics of every scenario, as text."""
        parts = [f"simulated '{self.model}' into {self.directory}"]
        for name, m in self.metrics.items():
            parts.append(m.describe())
            parts.append("  files: " + ", ".join(p.name for p in self.files[name]))
        return "\n".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"model": self.model, "directory": str(self.directory),
                "scenarios": {n: {"metrics": m.to_dict(),
                                  "files": [str(p) for p in self.files[n]]}
                              for n, m in self.metrics.items()}}


def default_error_output(graph: BondGraph) -> str | None:
    """The first ``output = "<declared output>"`` found in the ``[control]`` step tables."""
    outputs = {o.name for o in graph.outputs}
    control = graph.control if isinstance(graph.control, Mapping) else {}
    for value in control.values():
        if isinstance(value, Mapping) and isinstance(value.get("output"), str) \
                and value["output"] in outputs:
            return value["output"]
    return None


def _as_setup(made) -> ControllerSetup:
    if isinstance(made, ControllerSetup):
        return made
    if isinstance(made, tuple) and len(made) == 3:
        return ControllerSetup(controller=made[0], xc0=made[1], parameters=made[2])
    raise TypeError(f"the controller factory returned {type(made).__name__}; expected a "
                    f"ControllerSetup or a tuple (controller, xc0, p_c)")


def simulate_model(graph: BondGraph, directory: str | Path,
                   controller_factory: Callable[[BondGraph], Any], *,
                   scenarios: Sequence[str] | None = None, engine: str = "c",
                   progress: Callable[[str, float], None] | None = None) -> SimulationReport:
    """Simulate scenarios of a model and write metrics, CSV and plots.

    Parameters
    ----------
    graph : BondGraph
    directory : path
        Output folder (``metrics.json`` and one sub-folder per scenario).
    controller_factory : callable
        ``controller_factory(graph)`` → :class:`ControllerSetup` or ``(controller, xc0, p_c)``.
    scenarios : sequence of str, keyword-only, optional
        Default: :func:`codegen.scenario.default_scenarios`.
    engine : {"c", "python"}, keyword-only
    progress : callable, keyword-only, optional
        ``progress(scenario, fraction)``.

    Returns
    -------
    SimulationReport

    Raises
    ------
    CodegenError
        No scenario, a scenario that cannot be read, or a run that fails.
    """
    out = Path(directory)
    existed = out.exists()
    try:
        return _simulate_model(graph, out, controller_factory, scenarios=scenarios,
                               engine=engine, progress=progress)
    except BaseException:
        if not existed and out.exists():       # nothing half-written is left behind
            import shutil
            shutil.rmtree(out, ignore_errors=True)
        raise


def _simulate_model(graph, out: Path, controller_factory, *, scenarios, engine, progress):
    from codegen.errors import CodegenError
    from codegen.metrics import compute_metrics, storage_values, supply_integral, write_metrics
    from codegen.plant import parameter_vector, plant_from_graph
    from codegen.plots import (plot_commands, plot_error, plot_passivity, plot_signals,
                               write_csv)
    from codegen.scenario import default_scenarios, read_scenario
    from codegen.simulate import simulate

    setup = _as_setup(controller_factory(graph))
    names = list(scenarios) if scenarios else list(default_scenarios(graph))
    if not names:
        raise CodegenError(f"{graph.source or graph.name}: the model declares no scenario; add "
                           f"a [scenarios.<name>] table (see codegen.scenario)")
    plant = plant_from_graph(graph, commands=setup.commands)
    build = out / ".build"
    control = graph.control if isinstance(graph.control, Mapping) else {}
    supply = control.get("supply") if control.get("supply") in plant.outputs else None
    error = setup.error or default_error_output(graph)
    metrics, files = {}, {}
    for name in names:
        scenario = read_scenario(graph, name, plant)
        run = simulate(graph, setup.controller, scenario,
                       controller_parameters=setup.parameters, xc0=setup.xc0,
                       measured=setup.measured, commands=setup.commands,
                       controller_state_names=setup.state_names, engine=engine,
                       build_dir=build, plant=plant, fault_names=setup.fault_names,
                       progress=(lambda f, n=name: progress(n, f)) if progress else None)
        values = dict(zip(plant.parameters, parameter_vector(plant, graph,
                                                             dict(scenario.mismatch))))
        m = compute_metrics(run, error=error, settle=scenario.settle, supply=supply,
                            storage=setup.storage, parameters=values, state=setup.flywheel)
        if setup.predictions and scenario.quasi_static is not None:
            import dataclasses

            from codegen.metrics import agreement
            found = tuple(agreement(run, signal, predicted, where=scenario.quasi_static > 0.5,
                                    parameters=values).to_dict()
                          for signal, predicted in setup.predictions)
            m = dataclasses.replace(m, agreements=found)
        metrics[name] = m
        folder = out / name
        written = [write_csv(run, folder / "trajectory.csv")]
        signals = list(setup.plot) if setup.plot else _default_plot(run, error)
        written.append(plot_signals(run, signals, folder / "signals.png",
                                    scales=setup.plot_scales))
        if error is not None:
            written.append(plot_error(run, error, folder / "error.png", settle=scenario.settle))
        if run.names["u"]:
            written.append(plot_commands(run, folder / "commands.png"))
        if supply is not None:
            import sympy
            s_int, _ = supply_integral(run, supply)
            w = storage_values(run, setup.storage if setup.storage is not None
                               else sympy.Integer(0), values)
            written.append(plot_passivity(run, s_int, w, folder / "passivity.png"))
        files[name] = tuple(written)
    write_metrics(metrics, out / "metrics.json")
    return SimulationReport(model=graph.name, directory=out, metrics=metrics, files=files)


def _default_plot(run, error) -> list[str]:
    """Measured signals in the unit of the error output (positions), else all measured."""
    measured = list(run.names["y"])
    if error is not None:
        error = error if isinstance(error, str) else error[0]
        unit = run.units["outputs"][run.names["outputs"].index(error)]
        same = [m for m in measured if run.units["y"][measured.index(m)] == unit]
        if same:
            return same
    return measured or list(run.names["x"])
