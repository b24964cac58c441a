"""The synthesized controller, compiled, ready for the closed-loop simulation.

:func:`synthesized_controller` turns a :class:`~synthesis.control_law.ControlLaw`
into what :func:`codegen.simulate.simulate` runs: it writes and builds the C
controller (:func:`codegen.artifacts.write_controller`, reused when its
manifest matches), loads the compiled step, and prepares the passivity audit's
storage — the closed loop's certified storage W with the composite
certificate's connections and the law's definitions expanded, so that W reads
only plant states, declared outputs, controller states and parameters; the
controller's own parameters (gains, the flywheel's inertia, …) take the
law's nominal values, the plant's are left to the run (a scenario may perturb
them). An unevaluated ``Integral`` in an energy (a unilateral contact spring)
is evaluated in closed form.

Examples
--------
>>> import tempfile
>>> from bondgraph import load_model
>>> from synthesis import synthesize
>>> g = load_model("handwheel_servo_ram")
>>> with tempfile.TemporaryDirectory() as d:
...     setup = synthesized_controller(synthesize(g), g, d)
>>> setup.measured[:2], setup.commands, setup.flywheel
(('theta', 'omega'), ('tau_m', 'push'), 'fdot')
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import sympy

from bondgraph.elements import BondGraph

from .artifacts import build_controller, write_controller
from .cbuild import load
from .controller import controller_function

__all__ = ["ControllerSetup", "synthesized_controller", "audit_storage"]


@dataclass(frozen=True)
class ControllerSetup:
    """What a controller factory gives the simulation.

    Attributes
    ----------
    controller : casadi.Function or codegen.cbuild.CompiledFunction
        ``(y, xc, p) -> (u, xc_next, fault)``.
    xc0, parameters : sequence of float
        Initial controller state and controller parameters.
    measured, commands : sequence of str or None
        Order of ``y`` and ``u`` (default: ``[control] measured``, the command ports).
    state_names : sequence of str or None
        Names of the entries of ``xc``.
    storage : sympy.Expr or None
        The certified storage W, for the passivity audit.
    error : str, tuple of str or None
        The coordination-error output (default: the first coordination step's output),
        or the outputs of a multi-axis coordination (one per axis).
    flywheel : str or None
        A controller state whose minimum is reported.
    plot : sequence of str or None
        Signals drawn in ``signals.png``, with ``plot_scales`` factors.
    law : ControlLaw or None
        The law the controller implements.
    predictions : tuple of (str, sympy.Expr)
        Signals and the law predicts for them on quasi-static samples (the
        master's command under coordination: the haptic property).
    fault_names : sequence of str or None
        Names of the controller's fault flags, in order (the simulation reports them).
    """

    controller: Any
    xc0: Sequence[float]
    parameters: Sequence[float]
    measured: Sequence[str] | None = None
    commands: Sequence[str] | None = None
    state_names: Sequence[str] | None = None
    storage: Any = None
    error: str | tuple[str, ...] | None = None
    flywheel: str | None = None
    plot: Sequence[str] | None = None
    plot_scales: Mapping[str, float] | None = None
    law: Any = None
    predictions: tuple = ()
    fault_names: Sequence[str] | None = None


def audit_storage(law, graph: BondGraph) -> sympy.Expr | None:
    """The law's certified storage in plant states, outputs and controller states.

    Returns None when the law has no certificate with a storage function, or
    when its certificate is not shown (then nothing certified can be audited).
    """
    cert = law.certificate
    if law.certificate_holds is None:
        return None             # not shown: no certified storage to audit
    storage = getattr(getattr(cert, "storage", None), "expr", None)
    if storage is None and getattr(cert, "certificate", None) is not None:
        storage = cert.certificate.storage.expr
    if storage is None:
        return None
    for k, v in getattr(cert, "connections", ()):
        storage = storage.xreplace({k: v})
    storage = law.expanded(storage)
    storage = storage.replace(lambda e: isinstance(e, sympy.Integral), lambda e: e.doit())
    return _controller_values(law, graph, storage)


def _error_terms(graph: BondGraph, error, law):
    """The coordinated signals of ``error = c_1 y_1 − c_2 y_2``: names and scales |c_i|.

    (E = αq − x_p gives q scaled by α and x_p: the scaled master against the slave.)
    Several error outputs: their signals in turn (None when one is not of that form).
    """
    if isinstance(error, tuple):
        plot, scales = [], {}
        for e in error:
            p, sc = _error_terms(graph, e, law)
            if p is None:
                return None, None
            plot += [y for y in p if y not in plot]
            scales.update(sc)
        return tuple(plot), scales
    out = next((o for o in graph.outputs if o.name == error), None)
    if out is None:
        return None, None
    from bondgraph.parameters import parameter_values

    values = parameter_values(graph)
    names = {o.name for o in graph.outputs}
    # a state that a declared output returns as it is (x1 = q_arm_x1) reads as that output
    alias = {o.expr.value.name: o.name for o in graph.outputs
             if isinstance(o.expr.value, sympy.Symbol) and o.expr.value.name not in names}
    plot, scales = [], {}
    for term in sympy.Add.make_args(out.expr.value):
        signals = [s for s in term.free_symbols if s.name in names or s.name in alias]
        if len(signals) != 1:
            return None, None
        (y,) = signals
        if y.name not in names:
            term = term.xreplace({y: sympy.Symbol(alias[y.name], real=True)})
            y = sympy.Symbol(alias[y.name], real=True)
        coeff = sympy.Integer(0) + (term / y).xreplace(
            {p.symbol: sympy.Float(values[p.name]) for p in graph.parameters if p.name in values})
        if coeff.free_symbols or not coeff.is_number:
            return None, None
        plot.append(y.name)
        scales[y.name] = abs(float(coeff))
    return tuple(plot), scales


def _controller_values(law, graph: BondGraph, expr):
    """``expr`` with the design parameters (those the plant does not use) at their values."""
    design = _controller_only(law, graph)
    return expr.xreplace({p: sympy.Float(v) for p, v in law.parameters
                          if v is not None and p.name in design})


def _controller_only(law, graph: BondGraph) -> set:
    """Names of parameters the plant's equations do not use (design parameters)."""
    from bondgraph.causality import assign_causality
    from bondgraph.equations import derive_state_equations

    eqs = derive_state_equations(graph, assign_causality(graph))
    used = {p.name for p in eqs.parameters}
    for h in eqs.output_map:
        used |= {s.name for s in h.free_symbols}
    return {p.name for p in graph.parameters} - used


def synthesized_controller(law, graph: BondGraph, directory, *,
                           force: bool = False) -> ControllerSetup:
    """Write, build and load a law's C controller; the setup for :func:`simulate`.

    Parameters
    ----------
    law : ControlLaw
    graph : BondGraph
        The plant the law was synthesized for.
    directory : path
        Where the controller's files go (reused when unchanged).
    force : bool, keyword-only
        Regenerate even when the manifest matches.

    Returns
    -------
    ControllerSetup
    """
    artifacts = write_controller(law, Path(directory), force=force)
    library = build_controller(artifacts)
    info = artifacts.function
    compiled = load(library, info.name, info.n_in, len(info.output_shapes),
                    list(info.input_shapes) + list(info.output_shapes))
    ctl = controller_function(law)
    states = [s.name for s in ctl.states]
    error = dict(law.results).get("coordination_output")
    if isinstance(error, sympy.Tuple):
        error = tuple(str(e) for e in error)
    else:
        error = str(error) if error is not None else next(
            (str(step.result.output) for step in law.steps
             if hasattr(step.result, "output") and hasattr(step.result, "gain")), None)
    flywheel = next((str(s.symbol) for s in law.states if s.kind == "flywheel"), None)
    predictions = []
    for name, value in law.results:
        if name == "haptic_command":
            predictions.append((str(value.lhs), _controller_values(law, graph,
                                                                   law.expanded(value.rhs))))
    plot, scales = _error_terms(graph, error, law)
    return ControllerSetup(controller=compiled, xc0=tuple(ctl.initial_state),
                           parameters=tuple(ctl.nominal_parameters),
                           measured=tuple(str(m.symbol) for m in law.measured),
                           commands=tuple(c.name for c in law.commands), state_names=tuple(states),
                           storage=audit_storage(law, graph), error=error, flywheel=flywheel,
                           law=law, predictions=tuple(predictions), plot=plot,
                           plot_scales=scales, fault_names=tuple(ctl.fault_names))
