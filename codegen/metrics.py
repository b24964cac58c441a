"""Metrics of a closed-loop run: coordination, settling, passivity audit, energy, speed.

:func:`compute_metrics` reads a :class:`codegen.simulate.Trajectory`:

* **coordination error** (a declared output named by the caller): max and
  RMS of ``|e|`` over ``t >= settle``, and the **settling time** — the first
  sample time after which ``|e|`` stays below 10% of ``|e(0)|`` (None if it
  never does; 0 if ``e(0) = 0``);
* **passivity audit** for a supply rate ``s`` (a declared output) and a
  storage ``W`` (a sympy expression in the plant's states, the controller's
  state names, declared outputs and parameters — the certificate's storage):
  ``S(t) = ∫_0^t s dt`` (from the RK4 quadrature of the trajectory when
  ``s`` was integrated, otherwise the trapezoidal rule on the samples),
  ``audit(t) = S(t) + W(0)``, reported as its minimum over ``t`` and its
  final value — passivity ``W(t) - W(0) <= S(t)`` with ``W >= 0`` makes it
  ``>= 0`` up to integration and sampling error — and the **dissipated
  energy** ``D(t) = S(t) - (W(t) - W(0))`` (final value and minimum);
* the minimum of a named controller state (a flywheel speed);
* the real-time factor of the run.

:func:`agreement` compares a signal with a predicted expression (a force
scaling law) on the samples where a condition holds (quasi-static contact):
the RMS and max deviation relative to the RMS of the prediction.

:func:`write_metrics` writes ``metrics.json`` atomically.

Examples
--------
>>> import numpy as np
>>> from types import MappingProxyType
>>> from codegen.simulate import Trajectory
>>> t = np.linspace(0.0, 1.0, 101)
>>> e = 0.002 * np.exp(-10 * t)
>>> z = lambda n: np.zeros((101, n))
>>> run = Trajectory(model="m", scenario="s", engine="c", t=t, x=z(0), y=z(0), u=z(0),
...                  w=z(0), xc=z(0), fault=z(0), outputs=e[:, None], integrals=z(0),
...                  names=MappingProxyType({"outputs": ("E",)}),
...                  units=MappingProxyType({"outputs": ("m",)}), period=0.01,
...                  substeps=10, wall_time=0.001)
>>> m = compute_metrics(run, error="E", settle=0.5)
>>> round(m.settling_time, 2)                 # exp(-10 t) = 0.1 at t = 0.23
0.24
>>> round(m.error_max * 1e6, 1)             # um: 2 mm * exp(-5), at t = settle
13.5
"""

from __future__ import annotations

import json
import math
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import sympy

from .errors import CodegenError
from .translate import to_casadi

__all__ = ["Metrics", "Agreement", "compute_metrics", "agreement", "write_metrics",
           "atomic_write_bytes",
           "storage_values", "expression_values", "supply_integral", "SETTLE_FRACTION"]

#: Settling means |e| below this fraction of |e(0)|.
SETTLE_FRACTION = 0.1


@dataclass(frozen=True)
class Metrics:
    """Metrics of one closed-loop run (None where not asked for or not defined).

    Attributes
    ----------
    model, scenario : str
    duration, real_time_factor, cpu_real_time_factor : float
        Simulated time; simulated seconds per wall second and per CPU second.
    error_output : str or None
        The coordination-error output (several: their names joined by ", ").
    settle : float
        Start of the steady part (s).
    error_initial, error_max, error_rms : float or None
        ``e(0)``; max and RMS of ``|e|`` for ``t >= settle``.
    settling_time : float or None
        First time after which ``|e| <= 0.1 |e(0)|`` holds to the end.
    fall_time : float or None
        First time from which ``|e| <= 0.1 |e(0)|`` holds for :data:`FALL_WINDOW`
        seconds (the initial error's decay, before a later excitation by the
        operator; the window keeps a ringing error's zero crossings out).
    supply_output : str or None
    storage : str or None
        The storage expression (text).
    storage_initial, storage_final : float or None
        ``W(0)``, ``W(t_end)``.
    supplied_energy : float or None
        ``S(t_end) = ∫ s dt``.
    audit_min, audit_final : float or None
        ``min_t (S(t) + W(0))`` and ``S(t_end) + W(0)``.
    dissipated_energy, dissipated_min : float or None
        ``D(t_end)`` and ``min_t D(t)``, ``D = S - (W - W(0))``.
    integration : str or None
        How S was computed: ``"rk4"`` or ``"trapezoid"``.
    state_output : str or None
        The controller state whose minimum is reported.
    state_min : float or None
    faults : int
        Samples with a nonzero fault flag.
    fault_flags : tuple of (str, int)
        Each flag the controller raised and on how many samples (the
        trajectory's ``fault`` names; codegen.faults scenarios report them).
    agreements : tuple of dict
        :class:`Agreement` records of predicted laws on quasi-static samples
        (the haptic property), added by the caller.
    error_axes : tuple of (str, dict)
        With several error outputs (a multi-axis coordination): each output's
        ``initial``, ``max``, ``rms``, ``settling_time`` and ``fall_time``; the
        ``error_*`` fields then give the worst axis (the largest max, RMS and
        times; the initial error of largest magnitude).
    """

    model: str
    scenario: str
    duration: float
    real_time_factor: float
    cpu_real_time_factor: float = math.inf
    settle: float = 0.0
    error_output: str | None = None
    error_initial: float | None = None
    error_max: float | None = None
    error_rms: float | None = None
    settling_time: float | None = None
    fall_time: float | None = None
    supply_output: str | None = None
    storage: str | None = None
    storage_initial: float | None = None
    storage_final: float | None = None
    supplied_energy: float | None = None
    audit_min: float | None = None
    audit_final: float | None = None
    dissipated_energy: float | None = None
    dissipated_min: float | None = None
    integration: str | None = None
    state_output: str | None = None
    state_min: float | None = None
    faults: int = 0
    agreements: tuple = ()
    fault_flags: tuple = ()
    error_axes: tuple = ()

    def describe(self) -> str:
        """The metrics as a short table."""
        lines = [f"metrics of '{self.model}' in scenario '{self.scenario}' "
                 f"({self.duration:g} s, real-time factor {self.real_time_factor:.3g}, per CPU "
                 f"second {self.cpu_real_time_factor:.3g})"]
        for key, value in self.to_dict().items():
            if key in ("model", "scenario", "duration", "real_time_factor",
                       "cpu_real_time_factor", "agreements", "fault_flags",
                       "error_axes") or value is None:
                continue
            shown = f"{value:.6g}" if isinstance(value, float) else str(value)
            lines.append(f"  {key:18s} {shown}")
        for name, axis in self.error_axes:
            lines.append(f"  error {name:12s} " + ", ".join(
                f"{k} {v:.4g}" for k, v in axis.items() if v is not None))
        if self.fault_flags:
            lines.append("  fault flags        " + ", ".join(f"{n} on {k} samples"
                                                         for n, k in self.fault_flags))
        for a in self.agreements:
            rms = a.get("rms_relative")
            lines.append(f"  agreement          {a['signal']}: " + (
                f"RMS {100 * rms:.3g}% on {a['samples']} quasi-static samples"
                if rms is not None else "no quasi-static samples"))
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (non-finite numbers as None)."""
        out = {}
        for key in self.__dataclass_fields__:
            value = getattr(self, key)
            if isinstance(value, float) and not math.isfinite(value):
                value = None
            out[key] = value
        out["agreements"] = [dict(a) for a in self.agreements]
        out["fault_flags"] = dict(self.fault_flags)
        out["error_axes"] = {name: dict(axis) for name, axis in self.error_axes}
        return out


#: Seconds the error must stay within 10% of e(0) for the fall time.
FALL_WINDOW = 0.1


def _fall_time(t: np.ndarray, e: np.ndarray) -> float | None:
    e0 = abs(float(e[0]))
    inside = np.abs(e) <= SETTLE_FRACTION * e0
    if e0 == 0.0:
        return 0.0
    for k in np.nonzero(inside)[0]:
        window = (t >= t[k]) & (t <= t[k] + FALL_WINDOW)
        if t[-1] >= t[k] + FALL_WINDOW and inside[window].all():
            return float(t[k] - t[0])
    return None


def _settling_time(t: np.ndarray, e: np.ndarray) -> float | None:
    e0 = abs(float(e[0]))
    if e0 == 0.0:
        return 0.0
    outside = np.nonzero(np.abs(e) > SETTLE_FRACTION * e0)[0]
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    if last == len(t) - 1:
        return None
    return float(t[last + 1] - t[0])


def supply_integral(trajectory, supply: str) -> tuple[np.ndarray, str]:
    """``S(t_k) = ∫_0^{t_k} s dt`` and how it was computed (``"rk4"`` or ``"trapezoid"``)."""
    name = f"int_{supply}"
    if name in trajectory.names.get("integrals", ()):
        return trajectory.column(name, "integrals").copy(), "rk4"
    s = trajectory.column(supply, "outputs")
    dt = np.diff(trajectory.t)
    return np.concatenate([[0.0], np.cumsum(dt * (s[1:] + s[:-1]) / 2)]), "trapezoid"


def storage_values(trajectory, storage: sympy.Expr,
                   parameters: Mapping[str, float]) -> np.ndarray:
    """The storage ``W`` at every sample (see :func:`expression_values`)."""
    return expression_values(trajectory, storage, parameters)


def expression_values(trajectory, expr: sympy.Expr,
                      parameters: Mapping[str, float]) -> np.ndarray:
    """A sympy expression evaluated at every sample of a trajectory.

    Parameters
    ----------
    trajectory : Trajectory
    expr : sympy.Expr
        In symbols named like the trajectory's states, controller states,
        declared outputs, commands, exogenous inputs or ``parameters``
        (matched by name; Booleans such as ``v < 0.01`` give 1.0 or 0.0).
    parameters : mapping of str to float
        Values of the parameters the expression uses.

    Raises
    ------
    CodegenError
        A symbol of the expression is none of these.
    """
    if not isinstance(expr, sympy.Basic):
        expr = sympy.Float(float(expr))
    columns: dict[str, np.ndarray] = {}
    for group in ("w", "u", "outputs", "xc", "x"):
        for i, n in enumerate(trajectory.names.get(group, ())):
            columns[n] = getattr(trajectory, group)[:, i]
    symbols = sorted(expr.free_symbols, key=lambda s: s.name)
    data, consts = [], {}
    for s in symbols:
        if s.name in columns:
            data.append(s)
        elif s.name in parameters:
            consts[s] = sympy.Float(float(parameters[s.name]))
        else:
            raise CodegenError(f"expression '{expr}': symbol '{s.name}' is not a state, a "
                               f"controller state, an output, an input or a parameter of the "
                               f"run; known: {', '.join(sorted(columns))}")
    expr = expr.xreplace(consts)
    n = len(trajectory.t)
    if not data:
        return np.full(n, float(expr))
    f = to_casadi([expr], [tuple(data)], name="values")
    values = np.vstack([columns[s.name] for s in data])
    return np.asarray(f.map(n)(values)).reshape(-1)


def _error_metrics(t: np.ndarray, e: np.ndarray, settle: float) -> dict:
    """e(0), max and RMS of |e| after ``settle``, settling and fall times of one error."""
    steady = np.abs(e[t - t[0] >= settle])
    return {"initial": float(e[0]),
            "max": float(steady.max()) if steady.size else None,
            "rms": float(np.sqrt(np.mean(steady ** 2))) if steady.size else None,
            "settling_time": _settling_time(t, e), "fall_time": _fall_time(t, e)}


def compute_metrics(trajectory, *, error: str | None = None, settle: float = 0.0,
                    supply: str | None = None, storage: sympy.Expr | None = None,
                    parameters: Mapping[str, float] | None = None,
                    state: str | None = None) -> Metrics:
    """Metrics of a trajectory.

    Parameters
    ----------
    trajectory : Trajectory
    error : str or sequence of str, keyword-only, optional
        The declared output that is the coordination error, or the outputs of a
        multi-axis coordination (see :attr:`Metrics.error_axes`).
    settle : float, keyword-only
        Start of the steady part for max/RMS of the error (s).
    supply : str, keyword-only, optional
        The declared output that is the supply rate (for the audit).
    storage : sympy.Expr, keyword-only, optional
        The storage W (default 0: the audit is then ``min S(t)``).
    parameters : mapping of str to float, keyword-only, optional
        Parameter values for the storage.
    state : str, keyword-only, optional
        A controller state whose minimum is reported (a flywheel speed).

    Returns
    -------
    Metrics

    Raises
    ------
    CodegenError
        A named signal is not in the trajectory.
    """
    t = trajectory.t
    fields: dict[str, Any] = {"model": trajectory.model, "scenario": trajectory.scenario,
                              "duration": trajectory.duration,
                              "real_time_factor": trajectory.real_time_factor,
                              "cpu_real_time_factor": trajectory.cpu_real_time_factor,
                              "settle": float(settle)}
    if error is not None:
        names = [error] if isinstance(error, str) else list(error)
        axes = [(name, _error_metrics(t, trajectory.column(name, "outputs"), settle))
                for name in names]
        if len(axes) == 1:
            fields.update(error_output=error, **{f"error_{k}" if k in ("initial", "max", "rms")
                                                 else k: v for k, v in axes[0][1].items()})
        else:
            def worst(key):
                values = [a[key] for _, a in axes]
                return None if any(v is None for v in values) else max(values)
            fields.update(error_output=", ".join(names),
                          error_initial=max((a["initial"] for _, a in axes), key=abs),
                          error_max=worst("max"), error_rms=worst("rms"),
                          settling_time=worst("settling_time"), fall_time=worst("fall_time"),
                          error_axes=tuple(axes))
    if supply is not None:
        s_int, how = supply_integral(trajectory, supply)
        w = storage_values(trajectory, storage if storage is not None else sympy.Integer(0),
                           parameters or {})
        audit = s_int + w[0]
        dissipated = s_int - (w - w[0])
        fields.update(supply_output=supply, storage=str(storage) if storage is not None else None,
                      storage_initial=float(w[0]), storage_final=float(w[-1]),
                      supplied_energy=float(s_int[-1]), audit_min=float(audit.min()),
                      audit_final=float(audit[-1]), dissipated_energy=float(dissipated[-1]),
                      dissipated_min=float(dissipated.min()), integration=how)
    if state is not None:
        fields.update(state_output=state, state_min=float(trajectory.column(state, "xc").min()))
    if trajectory.fault.size:
        fields["faults"] = int(np.count_nonzero(np.any(trajectory.fault != 0, axis=1)))
        fields["fault_flags"] = tuple(
            (n, int(np.count_nonzero(trajectory.fault[:, i])))
            for i, n in enumerate(trajectory.names.get("fault", ()))
            if np.any(trajectory.fault[:, i]))
    return Metrics(**fields)


@dataclass(frozen=True)
class Agreement:
    """How well a signal matches a prediction on selected samples.

    Attributes
    ----------
    signal, predicted, where : str
        The signal, the predicted expression and the selecting condition (text).
    samples : int
        Samples where the condition holds.
    rms_relative, max_relative : float or None
        RMS and max of ``|signal - predicted|`` over the RMS of ``predicted``
        (None without samples or with a zero prediction).
    """

    signal: str
    predicted: str
    where: str
    samples: int
    rms_relative: float | None
    max_relative: float | None

    def describe(self) -> str:
        """One line."""
        if self.rms_relative is None:
            return f"{self.signal} vs {self.predicted}: no samples where {self.where}"
        return (f"{self.signal} vs {self.predicted} on {self.samples} samples where "
                f"{self.where}: RMS deviation {100 * self.rms_relative:.3g}%, max "
                f"{100 * self.max_relative:.3g}%")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def agreement(trajectory, signal: str, predicted: sympy.Expr, *,
              where: sympy.Basic = sympy.true,
              parameters: Mapping[str, float] | None = None) -> Agreement:
    """Compare a signal with a predicted expression on the samples where ``where`` holds.

    Parameters
    ----------
    trajectory : Trajectory
    signal : str
        A signal of the trajectory (an output, command, state, ...).
    predicted : sympy.Expr
        The prediction, in the trajectory's signals and ``parameters``.
    where : sympy condition, keyword-only
        Selects the samples (default: all), e.g. ``abs(v) < 1e-3``.
    parameters : mapping of str to float, keyword-only, optional

    Returns
    -------
    Agreement
    """
    parameters = parameters or {}
    actual = trajectory.column(signal)
    expected = expression_values(trajectory, predicted, parameters)
    if where is sympy.true:
        mask = np.ones(len(actual), dtype=bool)
    else:
        condition = sympy.Piecewise((1, where), (0, True))
        mask = expression_values(trajectory, condition, parameters) > 0.5
    rms, worst = None, None
    if mask.any():
        scale = float(np.sqrt(np.mean(expected[mask] ** 2)))
        if scale > 0:
            deviation = np.abs(actual[mask] - expected[mask])
            rms = float(np.sqrt(np.mean(deviation ** 2)) / scale)
            worst = float(deviation.max() / scale)
    return Agreement(signal=signal, predicted=str(predicted), where=str(where),
                     samples=int(mask.sum()), rms_relative=rms, max_relative=worst)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a new file beside it, then ``os.replace``.

    The file gets the usual permissions (``0o666`` less the umask); on any
    failure the temporary file is removed and the target left as it was.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}-{os.getpid()}-{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, target)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise
    return target


def write_metrics(metrics, path: str | os.PathLike) -> Path:
    """Write metrics (a :class:`Metrics`, or a dict of them by scenario) as JSON, atomically."""
    data = metrics.to_dict() if isinstance(metrics, Metrics) else {
        k: (v.to_dict() if isinstance(v, Metrics) else v) for k, v in dict(metrics).items()}
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    return atomic_write_bytes(path, text.encode("utf-8"))
