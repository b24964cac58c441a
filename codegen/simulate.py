"""Closed-loop simulation: a sampled controller under zero-order hold on an RK4 plant.

:func:`simulate` runs a controller with the step interface of
:mod:`codegen.controller` — inputs ``y`` (measured signals), ``xc``
(controller state), ``p`` (controller parameters), outputs ``u`` (commands),
``xc_next``, ``fault`` (flags) — against the plant of the same bond graph
(:mod:`codegen.plant`) in a scenario (:mod:`codegen.scenario`). Every control
period T (``[control] sample_rate``, default 1 kHz), at ``t_k = k T``:

1. ``y_k`` = the measured outputs at ``(x_k, u_{k-1}, t_k)``, plus seeded
   Gaussian noise, then quantised: ``q·round(y/q)``;
2. ``(u_k, xc_{k+1}, fault_k) = controller(y_k, xc_k, p_c)``;
3. ``u_k`` is held while the plant takes ``n = plant_rate·T`` RK4 steps over
   ``[t_k, t_k + T]``, the scenario's exogenous laws evaluated in every RK4
   stage; time integrals of chosen outputs (the supply rate) are integrated
   as extra RK4 states.

The samples ``k = 0 .. N`` (``N = duration / T``) are recorded: states,
measured signals, commands, exogenous inputs, controller states (before the
update), fault flags and every declared output (at ``(x_k, u_k, t_k)``).

Two engines run the same arithmetic:

* ``"c"`` (default): the plant's RK4 step and measurement are generated as C
  (:func:`codegen.cbuild.generate_c`) together with a loop function
  ``<model>_simulate`` that calls the **compiled** controller through its
  CasADi C API (a function pointer), writing into caller-provided arrays —
  no ``malloc``, fixed-size work arrays on the stack. A ``casadi.Function``
  controller is compiled first; a :class:`codegen.cbuild.CompiledFunction`
  is used as loaded. The horizon runs in chunks of 10%, so ``progress`` is
  called ten times (:mod:`codegen.native_loop`).
* ``"python"``: the same CasADi Functions called from a Python loop (slow; a
  fallback without a C compiler, and an independent check of the C loop).

The wall time of the loop (not of code generation) gives the real-time factor
(simulated seconds per wall second); the loop's CPU time is reported too, as
wall time on a shared machine includes time the process was not running.

Structural preconditions: explicit state equations; a controller whose inputs
are ``(y, xc, p)`` and outputs ``(u, xc_next, fault)``, dense column vectors;
an integer number of plant steps per control period.

Examples
--------
A proportional force on the mass–spring–damper, as a CasADi Function, from x = 1 cm:

>>> import casadi as ca
>>> from bondgraph import dump_model, load_model, loads_model
>>> text = dump_model(load_model("mass_spring_damper")).replace('role = "operator"',
...     'role = "command"') + '''
... [scenarios.hold]
... duration = 0.5
... initial = { x = 0.01, q_K = 0.01 }
... '''
>>> graph = loads_model(text)
>>> y, xc, p = ca.SX.sym("y", 1), ca.SX.sym("xc", 0), ca.SX.sym("p", 1)
>>> law = ca.Function("p_step", [y, xc, p], [-p[0] * y[0], xc, ca.SX(0)],
...                   ["y", "xc", "p"], ["u", "xc_next", "fault"])
>>> run = simulate(graph, law, "hold", controller_parameters=[400.0], xc0=[],
...                measured=["x"], engine="python")
>>> run.x.shape, run.u.shape
((501, 3), (501, 1))
>>> float(run.u[0, 0])                        # -400 N/m * 0.01 m
-4.0
>>> bool(abs(run.column("x")).max() <= 0.01)
True

References
----------
Franklin, Powell & Workman, *Digital Control of Dynamic Systems*, ch. 4
(sampled systems with zero-order hold); Hairer, Nørsett & Wanner, *Solving
ODEs I*, sec. II.1 (RK4). The first seed's simulation set-up:
``/work/shared/SEED_MATH.md``, "Numerical closed-loop simulation".
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from bondgraph import BondGraph

from .cbuild import CompiledFunction, generate_c, load
from .errors import CodegenError
from .native_loop import _build_once, _marks, c_loop
from .faults import controller_initial, faulted_plant, released_inputs, sensor_sources
from .plant import Plant, parameter_vector, plant_from_graph, plant_measure, rk4_substep
from .scenario import Scenario, initial_state, read_scenario, sampling, sensor_errors

__all__ = ["Trajectory", "simulate", "compile_controller", "ENGINES", "DEFAULT_SAMPLE_RATE"]

#: Controller rate when the model's ``[control]`` table gives none (Hz).
DEFAULT_SAMPLE_RATE = 1000.0
#: The simulation engines.
ENGINES = ("c", "python")



@dataclass(frozen=True)
class Trajectory:
    """The samples of a closed-loop run (one row per control instant ``t_k = k T``).

    Attributes
    ----------
    model, scenario, engine : str
    t : numpy.ndarray, shape (N+1,)
        Sample times (s).
    x : numpy.ndarray, shape (N+1, n_x)
        Plant states at ``t_k``.
    y : numpy.ndarray, shape (N+1, n_y)
        Measured signals given to the controller (with noise and quantisation).
    u : numpy.ndarray, shape (N+1, n_u)
        Commands computed at ``t_k`` and held over ``[t_k, t_k + T)``.
    w : numpy.ndarray, shape (N+1, n_w)
        Exogenous inputs at ``t_k``.
    xc : numpy.ndarray, shape (N+1, n_xc)
        Controller states at ``t_k`` (before the update).
    fault : numpy.ndarray, shape (N+1, n_f)
        The controller's fault flags.
    outputs : numpy.ndarray, shape (N+1, n_z)
        Every declared output at ``(x_k, u_k, t_k)``, without noise.
    integrals : numpy.ndarray, shape (N+1, n_i)
        ``∫_0^{t_k}`` of the outputs named in ``names["integrals"]`` (RK4).
    names, units : mapping of str to tuple of str
        Per array (``"x"``, ``"y"``, ``"u"``, ``"w"``, ``"xc"``, ``"fault"``,
        ``"outputs"``, ``"integrals"``): the column names and units (the states'
        and inputs' derived by :func:`codegen.plant.plant_from_graph`, ``""`` where
        they cannot be derived; controller states have none).
    period : float
        Control period T (s).
    substeps : int
        RK4 steps per period.
    wall_time, cpu_time : float
        Wall-clock and CPU seconds the loop took (code generation and
        compilation excluded).
    build_time : float
        Seconds spent generating and compiling code.
    """

    model: str
    scenario: str
    engine: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    w: np.ndarray
    xc: np.ndarray
    fault: np.ndarray
    outputs: np.ndarray
    integrals: np.ndarray
    names: Mapping[str, tuple[str, ...]]
    units: Mapping[str, tuple[str, ...]]
    period: float
    substeps: int
    wall_time: float
    build_time: float = 0.0
    cpu_time: float = 0.0

    @property
    def duration(self) -> float:
        """Simulated time (s)."""
        return float(self.t[-1] - self.t[0])

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second of the loop (inf if too fast to time)."""
        return self.duration / self.wall_time if self.wall_time > 0 else math.inf

    @property
    def cpu_real_time_factor(self) -> float:
        """Simulated seconds per CPU second of the loop (inf if too fast to time)."""
        return self.duration / self.cpu_time if self.cpu_time > 0 else math.inf

    def column(self, name: str, group: str | None = None) -> np.ndarray:
        """The samples of the signal ``name`` (searched in ``group``, or in every group).

        Raises
        ------
        CodegenError
            No such signal.
        """
        groups = [group] if group else ["outputs", "x", "u", "w", "xc", "y", "fault",
                                        "integrals"]
        for g in groups:
            names = self.names.get(g, ())
            if name in names:
                return getattr(self, g)[:, names.index(name)]
        known = sorted({n for g in groups for n in self.names.get(g, ())})
        raise CodegenError(f"trajectory of '{self.model}' / '{self.scenario}': no signal "
                           f"'{name}'; the signals are {', '.join(known)}")

    def describe(self) -> str:
        """A short text: what was simulated and how fast."""
        return (f"'{self.model}' in scenario '{self.scenario}': {self.duration:g} s simulated, "
                f"{len(self.t)} samples at {1 / self.period:g} Hz, {self.substeps} RK4 steps per "
                f"period ({self.engine} engine); loop {self.wall_time:.3g} s, real-time factor "
                f"{self.real_time_factor:.3g} (CPU: {self.cpu_real_time_factor:.3g})")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (arrays as nested lists)."""
        out = {"model": self.model, "scenario": self.scenario, "engine": self.engine,
               "period": self.period, "substeps": self.substeps, "wall_time": self.wall_time,
               "cpu_time": self.cpu_time, "cpu_real_time_factor": self.cpu_real_time_factor,
               "build_time": self.build_time, "real_time_factor": self.real_time_factor,
               "names": {k: list(v) for k, v in self.names.items()},
               "units": {k: list(v) for k, v in self.units.items()}}
        for key in ("t", "x", "y", "u", "w", "xc", "fault", "outputs", "integrals"):
            out[key] = getattr(self, key).tolist()
        return out

    def plot(self, names=None, *, ax=None, path=None):
        """Plot the signals ``names`` (default: states and outputs) in one call: a ``Figure``.

        See :func:`codegen.plots.plot_trajectory`, which this calls.

        Examples
        --------
        >>> import numpy as np
        >>> from types import MappingProxyType
        >>> t, z = np.linspace(0.0, 1.0, 11), np.zeros((11, 0))
        >>> run = Trajectory(model="m", scenario="s", engine="c", t=t, x=t[:, None], y=z, u=z,
        ...                  w=z, xc=z, fault=z, outputs=z, integrals=z,
        ...                  names=MappingProxyType({"x": ("q_K",)}),
        ...                  units=MappingProxyType({"x": ("m",)}), period=0.1, substeps=10,
        ...                  wall_time=0.001)
        >>> run.plot().axes[0].get_ylabel()
        'q_K [m]'
        """
        from .plots import plot_trajectory

        return plot_trajectory(self, names, ax=ax, path=path)


# --------------------------------------------------------------------------- controller
@dataclass(frozen=True)
class _Controller:
    function: Any               # casadi.Function or CompiledFunction
    n_y: int
    n_xc: int
    n_p: int
    n_u: int
    n_f: int


def _shapes_of(controller) -> tuple[list, list]:
    if isinstance(controller, ca.Function):
        ins = [(int(controller.size1_in(i)), int(controller.size2_in(i)))
               for i in range(controller.n_in())]
        outs = [(int(controller.size1_out(i)), int(controller.size2_out(i)))
                for i in range(controller.n_out())]
        return ins, outs
    if isinstance(controller, CompiledFunction):
        return list(controller.input_shapes), list(controller.output_shapes)
    raise CodegenError(f"controller {controller!r} is a {type(controller).__name__}; expected a "
                       f"casadi.Function (y, xc, p) -> (u, xc_next, fault) or a "
                       f"codegen.cbuild.CompiledFunction loaded from such a function")


def _check_controller(controller) -> _Controller:
    ins, outs = _shapes_of(controller)
    name = controller.name() if isinstance(controller, ca.Function) else controller.name
    if len(ins) != 3 or len(outs) != 3:
        raise CodegenError(f"controller '{name}' has {len(ins)} inputs and {len(outs)} outputs; "
                           f"expected (y, xc, p) -> (u, xc_next, fault)")
    for shape in ins + outs:
        if shape[1] != 1 and shape[0] * shape[1] != 0:
            raise CodegenError(f"controller '{name}': shapes {ins} -> {outs}; expected column "
                               f"vectors")
    n = [r * c for r, c in ins + outs]
    if n[1] != n[4]:
        raise CodegenError(f"controller '{name}': xc has {n[1]} entries but xc_next {n[4]}; "
                           f"they must match")
    if isinstance(controller, ca.Function) and controller.has_free():
        raise CodegenError(f"controller '{name}' has free variables; build it from its inputs only")
    return _Controller(controller, n_y=n[0], n_xc=n[1], n_p=n[2], n_u=n[3], n_f=n[5])


def compile_controller(function: ca.Function, directory: str | os.PathLike) -> CompiledFunction:
    """Generate, build (unless already built from the same code) and load a controller.

    Parameters
    ----------
    function : casadi.Function
        ``(y, xc, p) -> (u, xc_next, fault)``.
    directory : path
        Where the C source and the library go.

    Returns
    -------
    codegen.cbuild.CompiledFunction
    """
    _check_controller(function)
    name = f"{function.name()}_sim"
    code = generate_c(function, Path(directory), name=name)
    library = _build_once(code)
    info = code.function(function.name())
    return load(library, info.name, info.n_in, info.n_out, info.sizes)


@dataclass(frozen=True)
class _Setup:
    plant: Plant
    scenario: Scenario
    controller: _Controller
    period: float
    substeps: int
    samples: int                       # N + 1
    p_plant: np.ndarray
    p_ctrl: np.ndarray
    x0: np.ndarray
    xc0: np.ndarray
    measured_index: np.ndarray
    noise: np.ndarray                  # (N+1, n_y)
    sources: np.ndarray                # (N+1, n_y) sample whose sensor value y_k carries
    quant: np.ndarray                  # (n_y,)
    integrals: tuple[str, ...]
    measured: tuple[str, ...]
    state_names: tuple[str, ...]
    fault_names: tuple[str, ...]


def _setup(graph, controller, scenario, *, controller_parameters, xc0, measured, commands,
           integrals, sample_rate, controller_state_names, plant, fault_names=None) -> _Setup:
    ctrl = _check_controller(controller)
    where = graph.source or f"model '{graph.name}'"
    if plant is None:
        plant = plant_from_graph(graph, commands=commands)
    elif commands is not None and tuple(commands) != plant.commands:
        raise CodegenError(f"{where}: commands {list(commands)} differ from the plant's "
                           f"{list(plant.commands)}")
    if isinstance(scenario, str):
        scenario = read_scenario(graph, scenario, plant)
    if not isinstance(scenario, Scenario):
        raise CodegenError(f"scenario {scenario!r}: expected a scenario name or a Scenario")
    faults = scenario.faults               # injected faults (codegen.faults)
    plant = faulted_plant(graph, plant, faults)
    if faults.release is not None:
        scenario = dataclasses.replace(scenario, inputs=MappingProxyType(
            released_inputs(graph, scenario.inputs, faults.release)))
    control = graph.control if isinstance(graph.control, Mapping) else {}
    if measured is None:
        measured = control.get("measured")
        if measured is None:
            raise CodegenError(f"{where}: no measured signals; pass measured=[...] (the "
                               f"controller's y, in order) or declare [control] measured")
    measured = tuple(str(m) for m in measured)
    unknown = [m for m in measured if m not in plant.outputs]
    if unknown:
        raise CodegenError(f"{where}: measured signal(s) {', '.join(unknown)} are not declared "
                           f"outputs; the outputs are {', '.join(plant.outputs)}")
    if len(measured) != ctrl.n_y:
        raise CodegenError(f"{where}: {len(measured)} measured signals {list(measured)} but the "
                           f"controller's y has {ctrl.n_y} entries")
    if len(plant.commands) != ctrl.n_u:
        raise CodegenError(f"{where}: the plant has {len(plant.commands)} commands "
                           f"{list(plant.commands)} but the controller's u has {ctrl.n_u}; "
                           f"pass commands=[...] in the controller's order")
    noise, quant = sensor_errors(scenario, measured, 0)
    rate = float(sample_rate if sample_rate is not None
                 else control.get("sample_rate", DEFAULT_SAMPLE_RATE))
    if not rate > 0:
        raise CodegenError(f"{where}: sample rate {rate!r} Hz; expected a positive number")
    period = 1.0 / rate
    substeps, steps = sampling(scenario, rate)
    if integrals is None:
        supply = control.get("supply")
        integrals = (supply,) if isinstance(supply, str) and supply in plant.outputs else ()
    integrals = tuple(str(i) for i in integrals)
    p_plant = parameter_vector(plant, graph, dict(scenario.mismatch))
    p_ctrl = np.asarray(controller_parameters, dtype=float).reshape(-1)
    if p_ctrl.size != ctrl.n_p:
        raise CodegenError(f"controller_parameters has {p_ctrl.size} values; the controller's p "
                           f"has {ctrl.n_p}")
    xc_init = np.asarray(xc0, dtype=float).reshape(-1)
    if xc_init.size != ctrl.n_xc:
        raise CodegenError(f"xc0 has {xc_init.size} values; the controller's xc has "
                           f"{ctrl.n_xc}")
    if not (np.all(np.isfinite(p_ctrl)) and np.all(np.isfinite(xc_init))):
        raise CodegenError("controller_parameters and xc0 must be finite numbers")
    names = tuple(controller_state_names) if controller_state_names is not None \
        else tuple(f"xc{i}" for i in range(ctrl.n_xc))
    if len(names) != ctrl.n_xc:
        raise CodegenError(f"controller_state_names has {len(names)} names; xc has "
                           f"{ctrl.n_xc} entries")
    noise, quant = sensor_errors(scenario, measured, steps + 1)
    where_s = {"source": scenario.source, "scenario": scenario.name}
    xc_init = controller_initial(faults, xc_init, names, **where_s)
    sources = sensor_sources(faults, measured, samples=steps + 1, period=period, **where_s)
    if fault_names is None:
        fault_names = tuple(f"fault{i}" for i in range(ctrl.n_f))
    if len(fault_names) != ctrl.n_f:
        raise CodegenError(f"fault_names has {len(fault_names)} names; the controller's fault "
                           f"has {ctrl.n_f} entries")
    return _Setup(plant=plant, scenario=scenario, controller=ctrl, period=period,
                  substeps=substeps, samples=steps + 1, p_plant=p_plant, p_ctrl=p_ctrl,
                  x0=initial_state(graph, plant, scenario, p_plant), xc0=xc_init,
                  measured_index=np.array([plant.outputs.index(m) for m in measured],
                                          dtype=np.int64),
                  noise=noise, sources=sources, quant=quant, integrals=integrals,
                  measured=measured, state_names=names, fault_names=tuple(fault_names))


# --------------------------------------------------------------------------- engines
@dataclass
class _Buffers:
    xa: np.ndarray
    y: np.ndarray
    u: np.ndarray
    w: np.ndarray
    xc: np.ndarray
    fault: np.ndarray
    z: np.ndarray


def _buffers(s: _Setup) -> _Buffers:
    n = s.samples
    nxa = len(s.plant.states) + len(s.integrals)
    return _Buffers(xa=np.zeros((n, nxa)), y=np.zeros((n, len(s.measured))),
                    u=np.zeros((n, s.controller.n_u)), w=np.zeros((n, len(s.plant.exogenous))),
                    xc=np.zeros((n, s.controller.n_xc)), fault=np.zeros((n, s.controller.n_f)),
                    z=np.zeros((n, len(s.plant.outputs))))


def _fail(s: _Setup, k: int, what: str) -> CodegenError:
    return CodegenError(f"scenario '{s.scenario.name}' of '{s.plant.model}': {what} at "
                        f"t = {k * s.period:.6g} s (sample {k}); check the controller gains, "
                        f"the initial state and the plant rate")


def _python_loop(s: _Setup, progress) -> _Buffers:
    plant = s.plant
    step = rk4_substep(plant, exogenous=s.scenario.inputs, integrals=s.integrals)
    measure = plant_measure(plant, exogenous=s.scenario.inputs)
    ctrl = s.controller.function
    b = _buffers(s)
    nx = len(plant.states)
    xa = np.concatenate([s.x0, np.zeros(len(s.integrals))])
    xc = s.xc0.copy()
    u = np.zeros(s.controller.n_u)
    w_held = np.zeros(len(plant.exogenous))        # inputs without a law are 0
    h = s.period / s.substeps
    last = s.samples - 1
    marks = _marks(s.samples)
    raw = np.zeros((s.samples, len(s.measured)))
    columns = np.arange(len(s.measured))
    for k in range(s.samples):
        t = k * s.period
        z = np.asarray(measure(xa[:nx], u, w_held, t, s.p_plant)[0]).reshape(-1)
        raw[k] = _sensor(z[s.measured_index] + s.noise[k], s.quant)
        y = raw[s.sources[k], columns]
        out = ctrl(y, xc, s.p_ctrl)
        u_new, xc_new, fault = (np.asarray(v, dtype=float).reshape(-1) for v in out)
        if not (np.all(np.isfinite(u_new)) and np.all(np.isfinite(xc_new))):
            raise _fail(s, k, "the controller returned a non-finite command or state")
        zw = measure(xa[:nx], u_new, w_held, t, s.p_plant)
        b.xa[k], b.y[k], b.u[k], b.xc[k], b.fault[k] = xa, y, u_new, xc, fault
        b.z[k] = np.asarray(zw[0]).reshape(-1)
        b.w[k] = np.asarray(zw[1]).reshape(-1)
        xc, u = xc_new, u_new
        if k < last:
            for j in range(s.substeps):
                xa = np.asarray(step(xa, u, w_held, t + j * h, s.p_plant, h)).reshape(-1)
            if not np.all(np.isfinite(xa)):
                raise _fail(s, k, "the plant state became non-finite")
        if progress is not None and k + 1 in marks:
            progress((k + 1) / s.samples)
    return b


def _sensor(y: np.ndarray, quant: np.ndarray) -> np.ndarray:
    q = quant > 0
    y = np.array(y, dtype=float)
    y[q] = quant[q] * np.round(y[q] / quant[q])
    return y


def simulate(graph: BondGraph, controller, scenario: str | Scenario, *,
             controller_parameters: Sequence[float], xc0: Sequence[float],
             measured: Sequence[str] | None = None, commands: Sequence[str] | None = None,
             integrals: Sequence[str] | None = None, sample_rate: float | None = None,
             controller_state_names: Sequence[str] | None = None, engine: str = "c",
             build_dir: str | os.PathLike | None = None, plant: Plant | None = None,
             progress: Callable[[float], None] | None = None,
             fault_names: Sequence[str] | None = None) -> Trajectory:
    """Simulate a sampled controller on the plant of ``graph`` in a scenario.

    The scenario's ``faults`` (:mod:`codegen.faults`) are applied: plant-side
    and actuator-side ones to the plant's equations, sensor-side ones
    (dropout, delay) between the plant's outputs and ``y`` — the trajectory's
    ``y`` is what the controller received — and ``controller_state`` to ``xc0``.

    Parameters
    ----------
    graph : BondGraph
        The machine (plant equations, scenarios, ``[control]`` defaults).
    controller : casadi.Function or codegen.cbuild.CompiledFunction
        ``(y, xc, p) -> (u, xc_next, fault)``, column vectors.
    scenario : str or Scenario
        A scenario name of ``graph`` or a read :class:`~codegen.scenario.Scenario`.
    controller_parameters : sequence of float, keyword-only
        The controller's ``p``.
    xc0 : sequence of float, keyword-only
        The controller's initial state.
    measured : sequence of str, keyword-only, optional
        Declared outputs forming ``y``, in order (default ``[control] measured``).
    commands : sequence of str, keyword-only, optional
        Plant inputs set by ``u``, in order (default: the command ports).
    integrals : sequence of str, keyword-only, optional
        Outputs integrated over time by RK4 (default: ``[control] supply`` if declared).
    sample_rate : float, keyword-only, optional
        Controller rate in Hz (default ``[control] sample_rate``, else 1000).
    controller_state_names : sequence of str, keyword-only, optional
        Names of the entries of ``xc`` (default ``xc0, xc1, ...``).
    engine : {"c", "python"}, keyword-only
        Compiled loop (default) or Python loop.
    build_dir : path, keyword-only, optional
        Where generated code and libraries go (reused when the code is
        unchanged); default a temporary directory, removed afterwards.
    plant : Plant, keyword-only, optional
        An already built plant of ``graph`` (saves its derivation).
    progress : callable, keyword-only, optional
        Called with the fraction done (0..1] after each tenth of the run.
    fault_names : sequence of str, keyword-only, optional
        Names of the entries of ``fault`` (default ``fault0, fault1, ...``;
        ``ControllerFunction.fault_names`` for a generated controller).

    Returns
    -------
    Trajectory

    Raises
    ------
    CodegenError
        The controller's interface does not match (sizes, numbers of measured
        signals or commands), the plant is implicit, the state or a command
        becomes non-finite (the message gives the time).
    ScenarioError
        The scenario cannot be read, or its noise names an unmeasured signal.
    """
    if engine not in ENGINES:
        raise CodegenError(f"engine {engine!r}; expected one of {', '.join(ENGINES)}")
    s = _setup(graph, controller, scenario, controller_parameters=controller_parameters,
               xc0=xc0, measured=measured, commands=commands, integrals=integrals,
               sample_rate=sample_rate, controller_state_names=controller_state_names,
               plant=plant, fault_names=fault_names)
    if engine == "python":
        t0, c0 = time.perf_counter(), time.process_time()
        b = _python_loop(s, progress)
        wall, build_time = (time.perf_counter() - t0, time.process_time() - c0), 0.0
    elif build_dir is not None:
        directory = Path(build_dir)
        directory.mkdir(parents=True, exist_ok=True)
        b, wall, build_time = c_loop(s, directory, progress)
    else:
        with tempfile.TemporaryDirectory(prefix="bondsynth-sim-") as tmp:
            b, wall, build_time = c_loop(s, Path(tmp), progress)
    return _trajectory(s, b, engine, wall, build_time)


def _trajectory(s: _Setup, b: _Buffers, engine: str, wall: tuple[float, float],
                build_time: float) -> Trajectory:
    plant = s.plant
    nx = len(plant.states)
    units_of = dict(zip(plant.outputs, plant.output_units))
    names = {"x": plant.states, "y": s.measured, "u": plant.commands, "w": plant.exogenous,
             "xc": s.state_names, "fault": s.fault_names, "outputs": plant.outputs,
             "integrals": tuple(f"int_{i}" for i in s.integrals)}
    units = {"x": _units_or_blank(plant.state_units, nx),
             "y": tuple(units_of[m] for m in s.measured),
             "u": _units_or_blank(plant.command_units, len(plant.commands)),
             "w": _units_or_blank(plant.exogenous_units, len(plant.exogenous)),
             "xc": ("",) * len(s.state_names), "fault": ("1",) * len(s.fault_names),
             "outputs": plant.output_units,
             "integrals": tuple(_times_s(units_of[i]) for i in s.integrals)}
    return Trajectory(model=plant.model, scenario=s.scenario.name, engine=engine,
                      t=np.arange(s.samples) * s.period, x=b.xa[:, :nx].copy(), y=b.y, u=b.u,
                      w=b.w, xc=b.xc, fault=b.fault, outputs=b.z, integrals=b.xa[:, nx:].copy(),
                      names=MappingProxyType({k: tuple(v) for k, v in names.items()}),
                      units=MappingProxyType(units), period=s.period, substeps=s.substeps,
                      wall_time=wall[0], cpu_time=wall[1], build_time=build_time)


def _units_or_blank(units: tuple[str, ...], n: int) -> tuple[str, ...]:
    """The plant's derived units (:class:`~codegen.plant.Plant`), blank where unknown."""
    return tuple(units) if len(units) == n else ("",) * n


def _times_s(unit: str) -> str:
    if unit == "W":
        return "J"
    return f"{unit}*s" if unit else "s"
