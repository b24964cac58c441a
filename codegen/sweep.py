"""Parameter-uncertainty sweeps: the nominal controller against perturbed plants.

A sweep runs ``N`` closed-loop simulations of one scenario
(:func:`codegen.simulate.simulate`). The controller is synthesized and
compiled **once**, on the nominal model; each sample perturbs only the
**plant**, through the scenario's ``mismatch`` table (plant-only parameter
values, :mod:`codegen.scenario`), so the controller keeps its nominal gains
while the machine it drives differs. Per sample the coordination error (max
and RMS after ``settle``), the passivity audit (its minimum
``min_t S(t) + W(0)``, the margin, and the minimum of the dissipated energy
``D = S - (W - W(0))``, with ``W`` the certified storage at the *perturbed*
plant's values), the flywheel's minimum and the fault flags are recorded; a
run that fails (a non-finite state) is recorded as failed, with its message.

The plan (:class:`SweepPlan`, made by :func:`make_plan`) is plain picklable
data — the model text, the compiled controller library's bytes and the
storage — so any engine (:mod:`codegen.sweep_engines`: a plain loop in
process, or Dask workers on other processes and machines) can run sample
``i`` with :func:`run_sample`. Sample ``i``'s parameter values depend only on
``(seed, i)`` (:func:`sample_values`: a NumPy ``Generator`` seeded with
``[seed, i]``, one uniform draw per varied parameter, in the order given), so
every engine gives identical results.

Variations (:func:`parse_variation`) are ``NAME=±P%`` (also ``+-P%`` or
``P%``: uniform in ``nominal·(1 ± P/100)``) or ``NAME=LO:HI`` (uniform in
``[LO, HI]``). NAME must be a parameter of the plant's equations (or of the
scenario's inputs, which the plant's parameter vector carries, e.g. a contact
stiffness): a pure design parameter of the controller (a gain) is refused,
since the controller is designed on the nominal model. Varying a **derived**
parameter (``K_q = C_d*w*sqrt(P_s/rho_h)``) sets its value directly in the
plant, its base parameters unchanged; varying a base parameter (``C_d``)
re-derives the plant's derived ones (:func:`codegen.plant.parameter_vector`).

Structural preconditions: the model's scenario and controller run in
:func:`codegen.simulate.simulate`; the varied parameters have finite nominal
values; workers of a distributed engine run the same platform (the compiled
controller's bytes are shipped to them and loaded there).

Examples
--------
>>> v = parse_variation("A_p=±20%")
>>> v.name, v.relative, v.bounds(6.5e-4) == (6.5e-4 * 0.8, 6.5e-4 * 1.2)
('A_p', 0.2, True)
>>> parse_variation("k_env=1e4:5e4").bounds(3.0e4)
(10000.0, 50000.0)
>>> a = sample_values(7, 3, (("A_p", 5.2e-4, 7.8e-4), ("k_env", 1e4, 5e4)))
>>> a == sample_values(7, 3, (("A_p", 5.2e-4, 7.8e-4), ("k_env", 1e4, 5e4)))
True
>>> 5.2e-4 <= a["A_p"] <= 7.8e-4 and 1e4 <= a["k_env"] <= 5e4
True

References
----------
The first seed's plant and controller (Li & Krishnaswamy, paper 000: the
passified valve Eq 17 and Theorem 1, the coordination law Eq 25 and the
flywheel implementation Eq 28-31 designed on nominal A_p, K_q, epsilon, M_q)
and its passivity audit: ``/work/shared/SEED_MATH.md``, "Numerical
closed-loop simulation".
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import shutil
import tempfile
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import BuildError, CodegenError, ScenarioError

__all__ = ["Variation", "SweepPlan", "SampleResult", "SweepError", "parse_variation",
           "plant_parameters", "resolve_variations", "sample_values", "scenario_of", "make_plan",
           "run_sample", "METRICS", "RANKS"]

#: Per-sample metrics with their distribution in the report, and their meaning.
METRICS = {
    "error_max": "max |coordination error| after settle",
    "error_rms": "RMS coordination error after settle",
    "audit_min": "passivity audit margin min_t S(t) + W(0) (J)",
    "dissipated_min": "min_t of the dissipated energy S - (W - W(0)) (J)",
    "storage_initial": "certified storage W(0) at the start (J)",
    "flywheel_min": "minimum of the flywheel state",
    "faults": "samples with a fault flag set",
}
#: Metrics a sweep can rank its worst cases by: True when larger is worse.
RANKS = {"error_max": True, "error_rms": True, "audit_min": False, "dissipated_min": False,
         "flywheel_min": False}

_NAME = r"[A-Za-z_][A-Za-z0-9_]*"
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_RELATIVE = re.compile(rf"(?:±|\+-|\+/-)?\s*({_NUMBER})\s*%")
_ABSOLUTE = re.compile(rf"({_NUMBER})\s*:\s*({_NUMBER})")


class SweepError(CodegenError):
    """A sweep cannot be planned as asked (a variation, a parameter, a sample count).

    Attributes
    ----------
    item : str or None
        The offending ``--vary`` text or parameter name.
    """

    def __init__(self, message: str, *, item: str | None = None):
        super().__init__(message)
        self.item = item


@dataclass(frozen=True)
class Variation:
    """One varied parameter: ``NAME=±P%`` (``relative = P/100``) or ``NAME=LO:HI``.

    Attributes
    ----------
    name : str
    text : str
        As given.
    relative : float or None
        Half-width relative to the nominal value.
    low, high : float or None
        Absolute bounds.
    """

    name: str
    text: str
    relative: float | None = None
    low: float | None = None
    high: float | None = None

    def bounds(self, nominal: float) -> tuple[float, float]:
        """``(low, high)`` of the uniform distribution, given the nominal value."""
        if self.relative is None:
            return float(self.low), float(self.high)
        a, b = nominal * (1 - self.relative), nominal * (1 + self.relative)
        return (min(a, b), max(a, b))

    def describe(self) -> str:
        """One line."""
        if self.relative is None:
            return f"{self.name} uniform in [{self.low:g}, {self.high:g}]"
        return f"{self.name} uniform in nominal ± {100 * self.relative:g}%"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return dataclasses.asdict(self)


def parse_variation(text: str) -> Variation:
    """Read a ``--vary`` item: ``NAME=±P%``, ``NAME=+-P%``, ``NAME=P%`` or ``NAME=LO:HI``.

    Raises
    ------
    SweepError
        The text is not of one of these forms, P is not in (0, 100], or LO >= HI.
    """
    forms = "NAME=±P% (or NAME=+-P%) or NAME=LO:HI, e.g. A_p=±20% or k_env=1e4:5e4"
    name, sep, rest = str(text).partition("=")
    name, rest = name.strip(), rest.strip()
    if not sep or not re.fullmatch(_NAME, name):
        raise SweepError(f"--vary {text!r}: expected {forms}", item=str(text))
    rel, ab = _RELATIVE.fullmatch(rest), _ABSOLUTE.fullmatch(rest)
    if rel:
        p = float(rel.group(1))
        if not 0 < p <= 100:
            raise SweepError(f"--vary {text!r}: {p:g}% is not in (0, 100]; give a half-width "
                             f"such as ±20%", item=str(text))
        return Variation(name=name, text=str(text), relative=p / 100)
    if ab:
        lo, hi = float(ab.group(1)), float(ab.group(2))
        if not lo < hi:
            raise SweepError(f"--vary {text!r}: the range {lo:g}:{hi:g} is empty; give LO < HI",
                             item=str(text))
        return Variation(name=name, text=str(text), low=lo, high=hi)
    raise SweepError(f"--vary {text!r}: cannot read {rest!r}; expected {forms}", item=str(text))


def plant_parameters(graph, plant, scenario=None) -> tuple[str, ...]:
    """The parameters the plant's run uses: in its equations, outputs, initial values or inputs.

    The bases of a used derived parameter count as used (varying ``C_d``
    re-derives ``K_q``). ``scenario`` (a :class:`codegen.scenario.Scenario`)
    adds its exogenous laws' parameters (a contact stiffness); the rest of
    ``plant.parameters`` are design parameters of the controller.
    """
    eq = plant.equations
    exprs = [*eq.rhs, *eq.output_map]
    exprs += [v.value for e in graph.elements for v in e.initial.values()]
    if scenario is not None:
        exprs += list(scenario.inputs.values())
    used = {s.name for e in exprs for s in e.free_symbols}
    values = {p.name: p.value.value for p in graph.parameters if p.value is not None}
    todo = list(used)
    while todo:                            # the bases of used derived parameters
        name = todo.pop()
        for s in getattr(values.get(name), "free_symbols", ()):
            if s.name not in used:
                used.add(s.name)
                todo.append(s.name)
    return tuple(n for n in plant.parameters if n in used)


def resolve_variations(graph, plant, variations: Sequence[Variation | str], scenario=None
                       ) -> tuple[tuple[str, float, float], ...]:
    """``(name, low, high)`` per variation, checked against the plant's parameters.

    Parameters
    ----------
    graph : BondGraph
    plant : codegen.plant.Plant
        Its parameters (:func:`plant_parameters`, with ``plant.values``) are
        what a variation may name.
    variations : sequence of Variation or str
    scenario : Scenario, optional
        The swept scenario (its inputs' parameters may be varied too).

    Raises
    ------
    SweepError
        No variation, a name given twice, a name that is not a plant parameter
        (a controller design parameter is named as such), or a relative
        variation of a parameter without a finite nonzero nominal value.
    """
    where = graph.source or f"model '{graph.name}'"
    items = [v if isinstance(v, Variation) else parse_variation(v) for v in variations]
    if not items:
        raise SweepError(f"{where}: no parameter to vary; give --vary NAME=±P% (one per "
                         f"parameter)")
    seen, out = set(), []
    declared = {p.name for p in graph.parameters}
    usable = plant_parameters(graph, plant, scenario)
    for v in items:
        if v.name in seen:
            raise SweepError(f"{where}: parameter '{v.name}' is varied twice; give one --vary "
                             f"per parameter", item=v.name)
        seen.add(v.name)
        if v.name not in usable:
            if v.name in declared:
                raise SweepError(f"{where}: '{v.name}' is not used by the plant (a design "
                                 f"parameter of the controller); a sweep perturbs the plant "
                                 f"only, the controller is designed on the nominal model — "
                                 f"vary one of {', '.join(usable)}", item=v.name)
            raise SweepError(f"{where}: '{v.name}' is not a parameter of the model; the plant's "
                             f"parameters are {', '.join(usable)}", item=v.name)
        nominal = plant.values.get(v.name, math.nan)
        if v.relative is not None and not (math.isfinite(nominal) and nominal != 0):
            raise SweepError(f"{where}: parameter '{v.name}' has nominal value {nominal!r}, so "
                             f"±{100 * v.relative:g}% is no range; give LO:HI", item=v.name)
        out.append((v.name, *v.bounds(nominal)))
    return tuple(out)


def sample_values(seed: int, index: int,
                  ranges: Sequence[tuple[str, float, float]]) -> dict[str, float]:
    """The parameter values of sample ``index``: uniform draws of ``Generator([seed, index])``."""
    rng = np.random.default_rng([int(seed), int(index)])
    u = rng.random(len(ranges))
    return {name: float(lo + (hi - lo) * x) for (name, lo, hi), x in zip(ranges, u)}


@dataclass(frozen=True)
class SweepPlan:
    """Everything a worker needs to run a sample: picklable, engine-independent.

    Attributes
    ----------
    model, source : str
        The model's name and file (for messages).
    model_text : str
        The model as TOML (:func:`bondgraph.dump_model`).
    scenario : str
    duration : float or None
        Overrides the scenario's duration.
    ranges : tuple of (str, float, float)
        The varied parameters and their bounds, in the order drawn.
    variations : tuple of Variation
    samples, seed : int
    library : bytes
        The compiled controller's shared library; ``library_name`` its file name.
    function, n_in, sizes
        The controller's C function name, number of inputs, input and output shapes.
    xc0, parameters, measured, commands, state_names
        As :class:`codegen.closed_loop.ControllerSetup`.
    storage : sympy.Expr or None
        The certified storage (controller design parameters at their values).
    error, flywheel, supply : str or None
        The coordination-error output, the flywheel state, the supply-rate output.
    fault_names : tuple of str
    key : str
        A content hash (a worker's cache key).
    """

    model: str
    source: str
    model_text: str
    scenario: str
    duration: float | None
    ranges: tuple
    variations: tuple
    samples: int
    seed: int
    library: bytes = field(repr=False)
    library_name: str
    function: str
    n_in: int
    sizes: tuple
    xc0: tuple
    parameters: tuple
    measured: tuple
    commands: tuple
    state_names: tuple
    storage: Any
    error: str | None
    flywheel: str | None
    supply: str | None
    fault_names: tuple
    key: str = ""

    def values(self, index: int) -> dict[str, float]:
        """The varied parameters' values of sample ``index`` (:func:`sample_values`)."""
        return sample_values(self.seed, index, self.ranges)

    def describe(self) -> str:
        """What is swept, as text."""
        lines = [f"sweep of '{self.model}' in scenario '{self.scenario}'"
                 + (f" (duration {self.duration:g} s)" if self.duration else "")
                 + f": {self.samples} samples, seed {self.seed}"]
        lines += [f"  {v.describe()}: [{lo:.6g}, {hi:.6g}]"
                  for v, (_, lo, hi) in zip(self.variations, self.ranges)]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (without the library)."""
        return {"model": self.model, "source": self.source, "scenario": self.scenario,
                "duration": self.duration, "samples": self.samples, "seed": self.seed,
                "variations": [v.to_dict() for v in self.variations],
                "ranges": [{"name": n, "low": lo, "high": hi} for n, lo, hi in self.ranges],
                "error": self.error, "supply": self.supply, "flywheel": self.flywheel,
                "storage": None if self.storage is None else str(self.storage),
                "key": self.key}


def scenario_of(graph, plant, name: str | None = None, duration: float | None = None):
    """The swept scenario: ``name`` (default the model's first), its duration overridden.

    Raises
    ------
    ScenarioError
        No scenario, no such scenario, or a duration not after its settle time.
    """
    from .scenario import default_scenarios, read_scenario

    names = default_scenarios(graph)
    if name is None:
        if not names:
            raise ScenarioError("the model declares no scenario; add a [scenarios.<name>] "
                                "table", source=graph.source or graph.name)
        name = names[0]
    scenario = read_scenario(graph, name, plant)
    if duration is not None:
        if not (math.isfinite(duration) and duration > scenario.settle):
            raise ScenarioError(f"--duration {duration!r}: expected a number of seconds after "
                                f"the scenario's settle time ({scenario.settle:g} s)",
                                source=graph.source, scenario=name, key="duration")
        scenario = dataclasses.replace(scenario, duration=float(duration))
    return scenario


def make_plan(graph, setup, variations: Sequence[Variation | str], *, samples: int,
              scenario: str | None = None, seed: int = 0,
              duration: float | None = None) -> SweepPlan:
    """The plan of a sweep: the nominal controller, the scenario and the sample draws.

    Parameters
    ----------
    graph : BondGraph
    setup : codegen.closed_loop.ControllerSetup
        The nominal controller; its ``controller`` must be a compiled
        :class:`codegen.cbuild.CompiledFunction` (its library is shipped to workers).
    variations : sequence of Variation or str
        ``--vary`` items.
    samples : int, keyword-only
        Number of perturbed runs (>= 1).
    scenario : str, keyword-only, optional
        Default: the model's first scenario.
    seed : int, keyword-only
        Seed of the draws (>= 0).
    duration : float, keyword-only, optional
        Overrides the scenario's duration (s).

    Returns
    -------
    SweepPlan

    Raises
    ------
    SweepError
        See :func:`resolve_variations`; samples < 1, seed < 0, or a controller
        that is not compiled.
    ScenarioError
        No such scenario, or a duration not after its settle time.
    """
    from bondgraph import dump_model

    from .campaign import default_error_output
    from .cbuild import CompiledFunction
    from .plant import plant_from_graph

    where = graph.source or f"model '{graph.name}'"
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise SweepError(f"{where}: --samples {samples!r}; expected an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SweepError(f"{where}: --seed {seed!r}; expected an integer >= 0")
    ctrl = setup.controller
    if not isinstance(ctrl, CompiledFunction):
        raise SweepError(f"{where}: the controller is a {type(ctrl).__name__}; a sweep ships "
                         f"the compiled library to its workers — pass the ControllerSetup of "
                         f"codegen.closed_loop.synthesized_controller")
    plant = plant_from_graph(graph, commands=setup.commands)
    read = scenario_of(graph, plant, scenario, duration)
    items = tuple(v if isinstance(v, Variation) else parse_variation(v) for v in variations)
    ranges = resolve_variations(graph, plant, items, read)
    control = graph.control if isinstance(graph.control, Mapping) else {}
    supply = control.get("supply") if control.get("supply") in plant.outputs else None
    library = Path(ctrl.path).read_bytes()
    plan = SweepPlan(
        model=graph.name, source=graph.source or graph.name, model_text=dump_model(graph),
        scenario=read.name, duration=None if duration is None else float(duration),
        ranges=ranges, variations=items, samples=samples, seed=seed, library=library,
        library_name=Path(ctrl.path).name, function=ctrl.name, n_in=len(ctrl.input_shapes),
        sizes=tuple(tuple(s) for s in (*ctrl.input_shapes, *ctrl.output_shapes)),
        xc0=tuple(float(v) for v in setup.xc0),
        parameters=tuple(float(v) for v in setup.parameters),
        measured=tuple(setup.measured) if setup.measured is not None else None,
        commands=tuple(setup.commands) if setup.commands is not None else None,
        state_names=tuple(setup.state_names) if setup.state_names is not None else None,
        storage=setup.storage, error=setup.error or default_error_output(graph),
        flywheel=setup.flywheel, supply=supply, fault_names=_fault_names(setup))
    digest = hashlib.sha256(repr((plan.model_text, plan.scenario, plan.duration, plan.ranges,
                                  plan.samples, plan.seed, hashlib.sha256(library).hexdigest(),
                                  plan.parameters, plan.xc0, str(plan.storage))).encode())
    return dataclasses.replace(plan, key=digest.hexdigest())


def _fault_names(setup) -> tuple[str, ...]:
    if setup.law is None:
        return ()
    from .controller import controller_function

    return tuple(controller_function(setup.law).fault_names)


@dataclass(frozen=True)
class SampleResult:
    """The metrics of one sample (``index`` None: the nominal plant).

    Attributes
    ----------
    index : int or None
    values : tuple of (str, float)
        The varied parameters' values.
    error_max, error_rms, audit_min, dissipated_min, storage_initial, flywheel_min : float or None
        See :data:`METRICS` (None where not defined or the run failed).
    faults : int
        Samples of the run with a fault flag set.
    fault_counts : tuple of (str, int)
        Per flag, the samples it was set (flags never set are left out).
    failure : str or None
        Why the run failed (a non-finite state or command), else None.
    seconds : float
        Wall time of the sample, code generation included (not compared).
    """

    index: int | None
    values: tuple
    error_max: float | None = None
    error_rms: float | None = None
    audit_min: float | None = None
    dissipated_min: float | None = None
    storage_initial: float | None = None
    flywheel_min: float | None = None
    faults: int = 0
    fault_counts: tuple = ()
    failure: str | None = None
    seconds: float = field(default=0.0, compare=False)

    def metric(self, name: str) -> float | None:
        """The value of a metric of :data:`METRICS`."""
        return getattr(self, name)

    def describe(self) -> str:
        """One line."""
        which = "nominal" if self.index is None else f"sample {self.index}"
        vals = ", ".join(f"{k} = {v:.6g}" for k, v in self.values)
        if self.failure:
            return f"{which} ({vals}): FAILED — {self.failure}"
        shown = ", ".join(f"{k} {self.metric(k):.4g}" for k in RANKS
                          if self.metric(k) is not None)
        return f"{which} ({vals}): {shown}, faults {self.faults}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        out = dataclasses.asdict(self)
        out["values"] = dict(self.values)
        out["fault_counts"] = dict(self.fault_counts)
        return out


class _Prepared:
    """A process's copy of a plan's model, plant, scenario and controller (built once)."""

    def __init__(self, plan: SweepPlan):
        from bondgraph import loads_model

        from .cbuild import load
        from .plant import plant_from_graph

        root = Path(tempfile.mkdtemp(prefix="bondsynth-sweep-"))
        self._cleanup = weakref.finalize(self, shutil.rmtree, root, ignore_errors=True)
        self.graph = loads_model(plan.model_text, source=plan.source)
        self.plant = plant_from_graph(self.graph, commands=plan.commands)
        self.scenario = scenario_of(self.graph, self.plant, plan.scenario, plan.duration)
        library = root / plan.library_name
        library.write_bytes(plan.library)
        self.controller = load(library, plan.function, plan.n_in, len(plan.sizes) - plan.n_in,
                               plan.sizes)
        self.build = root / "loop"
        self.storage = None
        if plan.storage is not None and plan.supply is not None:
            self.storage = self._storage_function(plan.storage, plan.state_names or ())

    def _storage_function(self, storage, state_names):
        """``W(columns, parameters)`` as one CasADi Function (mapped over the samples)."""
        from .translate import to_casadi

        p = self.plant
        columns = set(p.states) | set(p.outputs) | set(p.commands) | set(p.exogenous)
        columns |= set(state_names)
        symbols = sorted(storage.free_symbols, key=lambda s: s.name)
        data = tuple(s for s in symbols if s.name in columns)
        params = tuple(s for s in symbols if s.name not in columns)
        unknown = [s.name for s in params if s.name not in p.parameters]
        if unknown:
            raise CodegenError(f"{self.graph.source}: the storage uses {', '.join(unknown)}, "
                               f"which are neither signals of the run nor plant parameters")
        return to_casadi([storage], [data, params], name="sweep_storage"), data, params


_PREPARED: dict[str, _Prepared] = {}


def _prepared(plan: SweepPlan) -> _Prepared:
    """The process-wide prepared copy of ``plan`` (built on first use)."""
    found = _PREPARED.get(plan.key)
    if found is None:
        _PREPARED.clear()                  # one plan at a time per process
        found = _Prepared(plan)
        _PREPARED[plan.key] = found
    return found


def run_sample(plan: SweepPlan, index: int | None) -> SampleResult:
    """Run sample ``index`` of a plan (None: the nominal plant) and measure it.

    The controller, plant and scenario are prepared once per process and
    reused. A run whose state or command becomes non-finite gives a result
    with ``failure`` set; errors of the set-up (a compiler failure, a bad
    scenario) are raised.

    Raises
    ------
    BuildError, ScenarioError
        The simulation loop cannot be built, or the scenario cannot be read.
    SweepError
        ``index`` is not in ``0 .. samples-1``.
    """
    from .metrics import compute_metrics, supply_integral
    from .plant import parameter_vector
    from .simulate import simulate

    if index is not None and not 0 <= index < plan.samples:
        raise SweepError(f"sample {index!r} of a sweep of {plan.samples} samples")
    started = time.perf_counter()
    prep = _prepared(plan)
    values = plan.values(index) if index is not None else {}
    base = prep.scenario
    mismatch = dict(base.mismatch)
    mismatch.update(values)
    scenario = dataclasses.replace(base, mismatch=MappingProxyType(mismatch))
    record = tuple(values.items())
    try:
        run = simulate(prep.graph, prep.controller, scenario,
                       controller_parameters=plan.parameters, xc0=plan.xc0,
                       measured=plan.measured, commands=plan.commands,
                       controller_state_names=plan.state_names, build_dir=prep.build,
                       plant=prep.plant)
    except (BuildError, ScenarioError):
        raise
    except CodegenError as exc:
        return SampleResult(index=index, values=record, failure=str(exc),
                            seconds=time.perf_counter() - started)
    m = compute_metrics(run, error=plan.error, settle=scenario.settle, state=plan.flywheel)
    audit = dissipated = w0 = None
    if plan.supply is not None:
        s_int, _ = supply_integral(run, plan.supply)
        w = np.zeros_like(s_int)
        if prep.storage is not None:
            f, data, params = prep.storage
            p = dict(zip(prep.plant.parameters, parameter_vector(prep.plant, prep.graph,
                                                                 mismatch)))
            cols = np.vstack([run.column(s.name) for s in data]) if data \
                else np.zeros((0, len(run.t)))
            pv = np.array([[p[s.name]] for s in params]) if params else np.zeros((0, 1))
            w = np.asarray(f.map(len(run.t))(cols, np.repeat(pv, len(run.t), axis=1))
                           ).reshape(-1)
        w0 = float(w[0])
        audit = float((s_int + w[0]).min())
        dissipated = float((s_int - (w - w[0])).min())
    names = plan.fault_names if len(plan.fault_names) == run.fault.shape[1] \
        else run.names["fault"]
    counts = tuple((n, int(c)) for n, c in zip(names, np.count_nonzero(run.fault, axis=0))
                   if c)
    return SampleResult(index=index, values=record, error_max=m.error_max,
                        error_rms=m.error_rms, audit_min=audit, dissipated_min=dissipated,
                        storage_initial=w0,
                        flywheel_min=m.state_min, faults=m.faults, fault_counts=counts,
                        seconds=time.perf_counter() - started)
