"""Files of a closed-loop run: PNG plots (matplotlib, no screen) and a CSV of the trajectory.

The plots are drawn on a :class:`matplotlib.figure.Figure` with the Agg canvas
directly (no ``pyplot``, no global backend switch, nothing shown), every axis
labelled with its quantity and unit. Each file is written atomically
(:func:`codegen.metrics.atomic_write_bytes`: a temporary file beside the
target, then ``os.replace``).

* :func:`plot_trajectory` — one call for a notebook: every state and output
  (or the signals named), one axis each, returned as the ``Figure``;
* :func:`plot_signals` — chosen signals against time, each optionally scaled
  (e.g. the scaled master position ``alpha*q`` next to the slave position);
* :func:`plot_error` — the coordination error, with the ±10% band of ``e(0)``;
* :func:`plot_commands` — the controller's commands;
* :func:`plot_passivity` — the audit ``S(t) + W(0)``, the storage ``W(t)`` and
  the dissipated energy;
* :func:`write_csv` — every column of the trajectory, a header row of names
  (declared outputs by name, the others as ``<group>.<name>``: ``x.p_M``,
  ``u.F``, ``y.x``, ``xc.xc0``) and one of units.

Examples
--------
>>> import tempfile, pathlib, numpy as np
>>> from types import MappingProxyType
>>> from codegen.simulate import Trajectory
>>> t = np.linspace(0.0, 1.0, 11)
>>> z = lambda n: np.zeros((11, n))
>>> run = Trajectory(model="m", scenario="s", engine="c", t=t, x=t[:, None], y=z(0),
...                  u=z(0), w=z(0), xc=z(0), fault=z(0), outputs=z(0), integrals=z(0),
...                  names=MappingProxyType({"x": ("q_K",)}),
...                  units=MappingProxyType({"x": ("m",)}), period=0.1, substeps=10,
...                  wall_time=0.001)
>>> with tempfile.TemporaryDirectory() as tmp:
...     path = write_csv(run, pathlib.Path(tmp) / "run.csv")
...     print(path.read_text().splitlines()[:3])
['t,x.q_K', 's,m', '0,0']
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .errors import CodegenError
from .metrics import atomic_write_bytes

__all__ = ["plot_trajectory", "plot_signals", "plot_error", "plot_commands", "plot_passivity",
           "write_csv"]

_GROUPS = ("x", "y", "u", "w", "xc", "fault", "outputs", "integrals")


def _unit_of(trajectory, name: str) -> str:
    for g in _GROUPS:
        names = trajectory.names.get(g, ())
        if name in names:
            units = trajectory.units.get(g, ())
            i = names.index(name)
            return units[i] if i < len(units) else ""
    return ""


def _save(fig: Figure, path) -> Path:
    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return atomic_write_bytes(path, buffer.getvalue())


def _figure(title: str):
    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.set_xlabel("time t [s]")
    ax.grid(True, alpha=0.3)
    return fig, ax


def _label(quantity: str, unit: str) -> str:
    return f"{quantity} [{unit}]" if unit else quantity


#: The groups an unqualified signal name is looked up in, in order (as ``Trajectory.column``).
_LOOKUP = ("outputs", "x", "u", "w", "xc", "y", "fault", "integrals")


def _find(trajectory, name: str) -> tuple[str, int]:
    """``(group, column)`` of ``name``: ``"<group>.<name>"`` (the CSV header form) or a name."""
    group, dot, rest = name.partition(".")
    if dot and group in _GROUPS and rest in trajectory.names.get(group, ()):
        return group, trajectory.names[group].index(rest)
    for g in _LOOKUP:
        names = trajectory.names.get(g, ())
        if name in names:
            return g, names.index(name)
    known = [n if g == "outputs" else f"{g}.{n}" for g in _GROUPS
             for n in trajectory.names.get(g, ())]
    raise CodegenError(f"plot_trajectory: trajectory of '{trajectory.model}' has no signal "
                       f"'{name}'; give one of {', '.join(known) or '(none)'}")


def plot_trajectory(trajectory, names: Sequence[str] | None = None, *,
                    ax: Axes | Sequence[Axes] | None = None,
                    path: str | os.PathLike | None = None) -> Figure:
    """Plot a trajectory in one call: one axis per signal against time, labelled with units.

    Parameters
    ----------
    trajectory : Trajectory
    names : sequence of str, optional
        The signals, each a name (looked up as :meth:`Trajectory.column` does:
        outputs first, then states, commands, …) or ``"<group>.<name>"`` as in the
        CSV header (``"x.p_M"``, ``"u.F"``). Default: every state (``x.<name>``),
        then every declared output.
    ax : Axes or sequence of Axes, keyword-only, optional
        Where to draw, one axis per signal (a single Axes for a single signal);
        default a new figure with one subplot per signal, sharing the time axis.
    path : path, keyword-only, optional
        Also write the figure as a PNG file there (atomically).

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn on (Agg canvas when new; no display needed).
        Commands (``u``) are drawn as the held staircase.

    Raises
    ------
    CodegenError
        A signal is not in the trajectory, there is nothing to plot, or ``ax``
        does not hold one axis per signal.

    Examples
    --------
    >>> import numpy as np
    >>> from types import MappingProxyType
    >>> from codegen.simulate import Trajectory
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> z = lambda n: np.zeros((11, n))
    >>> run = Trajectory(model="m", scenario="s", engine="c", t=t, x=t[:, None], y=z(0),
    ...                  u=z(0), w=z(0), xc=z(0), fault=z(0), outputs=2 * t[:, None],
    ...                  integrals=z(0), names=MappingProxyType({"x": ("q_K",), "outputs": ("x",)}),
    ...                  units=MappingProxyType({"x": ("m",), "outputs": ("mm",)}), period=0.1,
    ...                  substeps=10, wall_time=0.001)
    >>> fig = plot_trajectory(run)
    >>> [a.get_ylabel() for a in fig.axes]
    ['q_K [m]', 'x [mm]']
    """
    if names is None:
        names = [f"x.{n}" for n in trajectory.names.get("x", ())] + \
            list(trajectory.names.get("outputs", ()))
    names = list(names)
    if not names:
        raise CodegenError(f"plot_trajectory: trajectory of '{trajectory.model}' has no states "
                           "or outputs, and no signals were named; name at least one")
    found = [_find(trajectory, n) for n in names]
    if ax is None:
        fig = Figure(figsize=(8, 1.8 * len(names) + 1), layout="constrained")
        FigureCanvasAgg(fig)
        axes = list(fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0])
        axes[0].set_title(f"{trajectory.model} — {trajectory.scenario}")
    else:
        axes = [ax] if isinstance(ax, Axes) else list(ax)
        if len(axes) != len(names):
            raise CodegenError(f"plot_trajectory: {len(axes)} axes given for {len(names)} "
                               "signals; give one axis per signal")
        fig = axes[0].figure
    for a, (group, i) in zip(axes, found):
        data = getattr(trajectory, group)[:, i]
        if group == "u":
            a.step(trajectory.t, data, where="post")
        else:
            a.plot(trajectory.t, data)
        units = trajectory.units.get(group, ())
        a.set_ylabel(_label(trajectory.names[group][i], units[i] if i < len(units) else ""))
        a.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t [s]")
    if path is not None:
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=100)
        atomic_write_bytes(path, buffer.getvalue())
    return fig


def plot_signals(trajectory, names: Sequence[str], path: str | os.PathLike, *,
                 scales: Mapping[str, float] | None = None, title: str | None = None,
                 ylabel: str | None = None) -> Path:
    """Plot signals of a trajectory against time into a PNG file.

    Parameters
    ----------
    trajectory : Trajectory
    names : sequence of str
        Signals (outputs, states, commands, ...), plotted on one axis.
    path : path
        The PNG file.
    scales : mapping of str to float, keyword-only, optional
        A factor per signal (the legend shows it).
    title, ylabel : str, keyword-only, optional
        Default: the model and scenario; the first signal's unit.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    CodegenError
        A signal is not in the trajectory, or ``names`` is empty.
    """
    if not names:
        raise CodegenError("plot_signals: no signals given; name at least one")
    scales = dict(scales or {})
    fig, ax = _figure(title or f"{trajectory.model} — {trajectory.scenario}")
    units = []
    for name in names:
        factor = float(scales.get(name, 1.0))
        label = name if factor == 1.0 else f"{factor:g}·{name}"
        ax.plot(trajectory.t, factor * trajectory.column(name), label=label)
        units.append(_unit_of(trajectory, name))
    unit = units[0] if len(set(units)) == 1 else ", ".join(dict.fromkeys(u for u in units if u))
    ax.set_ylabel(ylabel or _label("value", unit))
    ax.legend(loc="best")
    return _save(fig, path)


def plot_error(trajectory, error, path: str | os.PathLike, *,
               settle: float | None = None) -> Path:
    """Plot the coordination error with the ±10% band of its initial value.

    ``error``: one output name, or several (a multi-axis coordination: one
    curve and band each, in one panel; they share a unit).
    """
    names = [error] if isinstance(error, str) else list(error)
    fig, ax = _figure(f"coordination error — {trajectory.model}, {trajectory.scenario}")
    for name in names:
        e = trajectory.column(name, "outputs")
        line, = ax.plot(trajectory.t, e, label=name)
        band = 0.1 * abs(float(e[0]))
        if band > 0:
            label = "±10% of e(0)" if len(names) == 1 else f"±10% of {name}(0)"
            ax.axhline(band, color=line.get_color(), linestyle="--", linewidth=0.8,
                       alpha=0.6, label=label)
            ax.axhline(-band, color=line.get_color(), linestyle="--", linewidth=0.8, alpha=0.6)
    if settle:
        ax.axvline(settle, color="black", linestyle=":", linewidth=0.8, label="settle")
    ax.set_ylabel(_label(f"error {', '.join(names)}", _unit_of(trajectory, names[0])))
    ax.legend(loc="best")
    return _save(fig, path)


def plot_commands(trajectory, path: str | os.PathLike, *,
                  units: Mapping[str, str] | None = None) -> Path:
    """Plot every command (one panel each) as the held staircase the plant sees."""
    names = trajectory.names.get("u", ())
    if not names:
        raise CodegenError(f"trajectory of '{trajectory.model}' has no commands to plot")
    fig = Figure(figsize=(8, 2.2 * len(names) + 1), layout="constrained")
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    units = dict(units or {})
    for ax, i, name in zip(axes, range(len(names)), names):
        ax.step(trajectory.t, trajectory.u[:, i], where="post")
        ax.set_ylabel(_label(name, units.get(name, _unit_of(trajectory, name))))
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"commands (zero-order hold) — {trajectory.model}, {trajectory.scenario}")
    axes[-1].set_xlabel("time t [s]")
    return _save(fig, path)


def plot_passivity(trajectory, supplied: np.ndarray, storage: np.ndarray,
                   path: str | os.PathLike) -> Path:
    """Plot the passivity audit ``S(t) + W(0)``, the storage ``W(t)`` and ``D(t)``.

    ``supplied`` is ``S(t) = ∫ s dt`` and ``storage`` is ``W(t)`` at the samples.
    """
    supplied = np.asarray(supplied, dtype=float)
    storage = np.asarray(storage, dtype=float)
    if supplied.shape != trajectory.t.shape or storage.shape != trajectory.t.shape:
        raise CodegenError(f"plot_passivity: S has shape {supplied.shape} and W "
                           f"{storage.shape}; expected {trajectory.t.shape}, one per sample")
    fig, ax = _figure(f"passivity audit — {trajectory.model}, {trajectory.scenario}")
    ax.plot(trajectory.t, supplied + storage[0], label="S(t) + W(0)  (≥ 0)")
    ax.plot(trajectory.t, storage, label="W(t)")
    ax.plot(trajectory.t, supplied - (storage - storage[0]), label="dissipated D(t)")
    ax.axhline(0.0, color="black", linewidth=0.6)
    ax.set_ylabel("energy [J]")
    ax.legend(loc="best")
    return _save(fig, path)


def write_csv(trajectory, path: str | os.PathLike) -> Path:
    """Write every column of a trajectory as CSV: a row of names, a row of units, the samples."""
    names, units, columns = ["t"], ["s"], [trajectory.t]
    for g in _GROUPS:
        group_names = trajectory.names.get(g, ())
        group_units = trajectory.units.get(g, ())
        data = getattr(trajectory, g)
        for i, n in enumerate(group_names):
            names.append(n if g == "outputs" else f"{g}.{n}")
            units.append(group_units[i] if i < len(group_units) else "")
            columns.append(data[:, i])
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    writer.writerow(units)
    table = np.column_stack(columns)
    for row in table:
        writer.writerow([f"{v:.17g}" for v in row])
    return atomic_write_bytes(path, buffer.getvalue().encode("utf-8"))
