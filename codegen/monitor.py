"""A runtime passivity observer inside the generated controller step (optional).

Hannaford & Ryu's passivity observer watches the energy that has flowed
through a network's ports, E(n) = E(0) + T·Σ_k s(k), and flags the network as
active when E goes below its bound. :func:`passivity_observer` builds it for a
synthesized law: the supply rate of the model's ``[control].supply`` output,
**expressed in what the controller measures**, its commands and the rates of
its measured signals, is integrated with the sample period T as an extra
internal state of ``<name>_step``; the flag ``passivity_observer`` is raised
on every step where the observed energy is below 0.

Expressing the supply (plant states and inputs) in measured signals:

1. every plant variable covered by a measured output ``y = c·v`` or
   ``y = c·w + r(x)`` (:func:`synthesis.measurement.measurement_map`) is
   replaced;
2. an exogenous input ``w`` that is still left (a hand torque no sensor
   reads) is solved from a state equation ẋ_j = a·w + r whose state is
   measured: ``w = (ẋ_j − r)/a``, ẋ_j by the chain rule in the rates of the
   measured signals and ``r`` rewritten by step 1, or as a measured output
   plus such terms (an actuator force sensor);
3. parameters the law does not take are constants at the model's values.

Discretisation (step k ≥ 1 covers the interval [t_{k−1}, t_k]): a measured
signal is the midpoint ``(y_k + y_{k−1})/2``, its rate the backward
difference ``(y_k − y_{k−1})/T``, a command the value ``u_{k−1}`` held over
the interval (zero-order hold). E is a state: ``E_k = E_{k−1} + T·s_k``; on
the first call ``E_0`` is the bound's reference, the **initial storage**:
the given storage expression W (the closed loop's certified storage,
:func:`codegen.closed_loop.audit_storage`) evaluated at the first
measurement and controller state — then E mirrors the simulation's
passivity audit ``W(0) + ∫s dt`` — or by default the controller's own
initial storage W_c(0) = Σ ½·M·ḟ(0)² of its flywheel states. A non-finite
increment is not added (E is held) and raises the flag too.

The observer only **reports**: the step's commands are unchanged, the flag
does not make the step fall back (a real-time system decides what to do —
Hannaford & Ryu's passivity controller adds damping). It is **off by
default**: ``controller_function(law, monitor=passivity_observer(law, graph))``
adds, after the law's controller state, the previous value of each measured
signal and command the supply uses (``<y>_obs_prev``, ``<u>_obs_prev``) and
``observed_energy`` (J, the last entry of ``xc``/``xc_next``), and the flag
``passivity_observer`` as the last entry of ``fault``.

Structural preconditions: the model declares ``[control].supply`` as an
output; every plant variable of the supply can be expressed by the rules
above (else :class:`CodegenError` names what is left).

Examples
--------
>>> from bondgraph import load_model
>>> from synthesis import synthesize
>>> from codegen.controller import controller_function
>>> g = load_model("handwheel_servo_ram")
>>> law = synthesize(g)
>>> obs = passivity_observer(law, g)
>>> obs.supply, obs.signals, obs.commands, obs.state_names[-1]
('s', ('omega', 'x_s', 'P'), ('tau_m',), 'observed_energy')
>>> ctl = controller_function(law, monitor=obs)
>>> ctl.fault_names[-1], ctl.states[-1].name
('passivity_observer', 'observed_energy')

References
----------
B. Hannaford and J.-H. Ryu, "Time-domain passivity control of haptic
interfaces", IEEE Trans. Robotics and Automation 18(1), 2002 (the passivity
observer E_obs(n) = ΔT Σ f(k) v(k) and its sign test; cited by the first seed's
introduction); P. Y. Li and
K. Krishnaswamy, Int. J. Fluid Power 5(2), 2004, Eq 16/23 (the supply rate
of the first seed) and Eq 17 (the backward-difference estimate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import casadi as ca
import sympy

from bondgraph import BondGraph, assign_causality, derive_state_equations
from bondgraph.parameters import parameter_values
from synthesis.measurement import measurement_map

from .errors import CodegenError, shorten
from .translate import sx_of

__all__ = ["PassivityObserver", "passivity_observer", "supply_in_measured", "FLAG"]

#: The observer's fault flag.
FLAG = "passivity_observer"
_DBL_MAX = 1.7976931348623157e308


def _rate_symbol(name: str) -> sympy.Symbol:
    return sympy.Symbol(f"d_{name}", real=True)


def supply_in_measured(eqs, supply: sympy.Expr, measured: Sequence[str],
                       commands: Sequence[str]) -> tuple[sympy.Expr, tuple[str, ...]]:
    """The supply rate in measured outputs, commands and rates ``d_<y>`` of measured outputs.

    Parameters
    ----------
    eqs : bondgraph.equations.StateEquations
    supply : sympy.Expr
        In the plant's states, inputs and parameters.
    measured, commands : sequence of str
        Names of the measured outputs and of the command inputs.

    Returns
    -------
    (sympy.Expr, tuple of str)
        The expression (symbols: the output and input symbols of ``eqs``,
        parameters, ``d_<y>``) and the measured outputs whose rates it uses.

    Raises
    ------
    CodegenError
        A plant variable cannot be expressed (named in the message).
    """
    outs = {o.name: (o, h) for o, h in zip(eqs.outputs, eqs.output_map)}
    mapping = dict(measurement_map(eqs, measured))
    for name in measured:
        o, h = outs[name]
        if isinstance(h, sympy.Symbol) and h != o and h in set(eqs.states) | set(eqs.inputs):
            mapping.setdefault(h, o)
    known = {outs[m][0] for m in measured} | set(eqs.parameters) | {
        s for s in eqs.inputs if s.name in commands}
    exogenous = [s for s in eqs.inputs if s.name not in commands]

    def left(e) -> set:
        return e.free_symbols - known - {_rate_symbol(m) for m in measured}

    def rewrite(e):
        """``e`` in measured outputs, or as a measured output plus such terms, or None."""
        m = e.xreplace(mapping)
        if not left(m):
            return m
        for name in measured:
            if not outs[name][1].free_symbols & e.free_symbols - known:
                continue
            rest = sympy.expand(e - outs[name][1]).xreplace(mapping)
            if not left(rest):
                return outs[name][0] + rest
        return None

    expr, rates = supply.xreplace(mapping), []
    for w in exogenous:
        if w not in expr.free_symbols:
            continue
        for x, f in zip(eqs.states, eqs.rhs):
            a = sympy.diff(f, w)
            xm = x.xreplace(mapping)
            if a == 0 or w in a.free_symbols or left(a) or left(xm):
                continue
            rest = rewrite(sympy.expand(f - a * w))
            if rest is None:
                continue
            used = sorted((o for o in xm.free_symbols if o.name in measured), key=str)
            dx = sum((sympy.diff(xm, o) * _rate_symbol(o.name) for o in used), sympy.Integer(0))
            expr = expr.xreplace({w: (dx - rest) / a.xreplace(mapping)})
            rates += [o.name for o in used]
            break
    missing = sorted(map(str, left(expr)))
    if missing:
        raise CodegenError(f"the supply rate {shorten(supply)} uses {', '.join(missing)}, which "
                           f"no measured signal ({', '.join(measured)}) covers, and no state "
                           f"equation of a measured state solves for it; measure it (add it to "
                           f"[control] measured) or build the controller without the observer")
    return expr, tuple(dict.fromkeys(rates))


@dataclass(frozen=True)
class PassivityObserver:
    """The passivity observer of a law (see the module docstring).

    Attributes
    ----------
    supply : str
        The supply-rate output.
    rate : sympy.Expr
        The supply rate in the law's measured signals, command names
        (``Symbol(<command>)``), rates ``d_<y>`` and the law's parameters.
    signals : tuple of str
        Measured signals the rate uses (their previous values are states).
    commands : tuple of str
        Commands the rate uses.
    storage : sympy.Expr
        E's initial value: an expression in measured signals, controller
        states and the law's parameters, or a number.
    storage_kind : str
        ``"certified storage"`` or ``"controller storage"``.
    """

    supply: str
    rate: Any
    signals: tuple
    commands: tuple
    storage: Any
    storage_kind: str

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the extra controller-state entries, in order."""
        return tuple(f"{n}_obs_prev" for n in (*self.signals, *self.commands)) \
            + ("observed_energy",)

    def describe(self) -> str:
        """The observed supply and the bound's reference as text."""
        return (f"passivity observer of {self.supply}: E += T*({shorten(self.rate, 160)}); "
                f"E(0) = {self.storage_kind} {shorten(self.storage, 120)}; flag "
                f"'{FLAG}' when E < 0")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"supply": self.supply, "rate": str(self.rate), "signals": list(self.signals),
                "commands": list(self.commands), "storage": str(self.storage),
                "storage_kind": self.storage_kind, "states": list(self.state_names),
                "flag": FLAG}

    # ---------------------------------------------------------------- the step
    def extend(self, law, y: list, xc: list, extra: list, p: list, u: list):
        """SX of the observer: ``(next extra states, flag)``.

        ``y``, ``xc``, ``p``: the step's inputs (``xc`` the law's part, its last
        entry the ``initialised`` flag); ``extra``: the observer's states;
        ``u``: the step's commands (after any fallback).
        """
        period = float(law.sample_period)
        measured = [m.symbol for m in law.measured]
        index = {s.name: i for i, s in enumerate(measured)}
        cmd_index = {c.name: i for i, c in enumerate(law.commands)}
        ns, nu = len(self.signals), len(self.commands)
        prev_y, prev_u, energy = extra[:ns], extra[ns:ns + nu], extra[-1]
        values: dict = {s: v for (s, _), v in zip(law.parameters, p)}
        for name, prev in zip(self.signals, prev_y):
            now = y[index[name]]
            values[measured[index[name]]] = (now + prev) / 2
            values[_rate_symbol(name)] = (now - prev) / period
        for name, prev in zip(self.commands, prev_u):
            values[sympy.Symbol(name, real=True)] = prev
        increment = period * sx_of(self.rate, values, cse=False)
        start = dict(zip(measured, y))
        start.update({s: v for (s, _), v in zip(law.parameters, p)})
        start.update({s.symbol: v for s, v in zip(law.states, xc)})
        initial = sx_of(self.storage, start, cse=False)
        finite_inc = ca.le(ca.fabs(increment), _DBL_MAX)
        finite_w0 = ca.le(ca.fabs(initial), _DBL_MAX)
        running = ca.if_else(finite_inc, energy + increment, energy)
        first = ca.if_else(finite_w0, initial, 0.0)
        started = ca.logic_not(ca.eq(xc[-1], 0))
        nxt = ca.if_else(started, running, first)
        bad = ca.if_else(started, ca.logic_not(finite_inc), ca.logic_not(finite_w0))
        flag = ca.logic_or(ca.lt(nxt, 0), bad)
        states = [y[index[n]] for n in self.signals] + [u[cmd_index[n]] for n in self.commands]
        return states + [nxt], flag


def passivity_observer(law, graph: BondGraph, *, storage: sympy.Expr | None = None,
                       equations=None) -> PassivityObserver:
    """The passivity observer of ``law`` on the plant ``graph`` (module docstring).

    Parameters
    ----------
    law : synthesis.ControlLaw
    graph : BondGraph
        The plant the law was synthesized for, with ``[control].supply``.
    storage : sympy.Expr, keyword-only, optional
        The initial storage E(0) as an expression in plant states, declared
        outputs, controller states and parameters (e.g.
        :func:`codegen.closed_loop.audit_storage`); default the controller's
        flywheel energy Σ ½·M·ḟ² at the first call's controller state.
    equations : StateEquations, keyword-only, optional
        The graph's state equations (derived when omitted).

    Returns
    -------
    PassivityObserver

    Raises
    ------
    CodegenError
        No ``[control].supply`` output, or a variable of the supply or of the
        storage cannot be expressed in measured signals.
    """
    control = graph.control if hasattr(graph.control, "get") else {}
    supply = control.get("supply")
    eqs = equations if equations is not None else derive_state_equations(
        graph, assign_causality(graph))
    names = [o.name for o in eqs.outputs]
    if not isinstance(supply, str) or supply not in names:
        raise CodegenError(f"{graph.source or graph.name}: the passivity observer needs "
                           f"[control] supply = \"<declared output>\"; found {supply!r}")
    measured = [str(m.symbol) for m in law.measured]
    commands = [c.name for c in law.commands]
    rate, rates = supply_in_measured(eqs, eqs.output_map[names.index(supply)], measured,
                                     commands)
    law_params = {s.name for s, _ in law.parameters}
    values = parameter_values(graph)

    def constants(e):
        return e.xreplace({s: sympy.Float(values[s.name]) for s in e.free_symbols
                           if s.name in values and s.name not in law_params})

    rate = constants(rate)
    by_name = {m.name: m for m in (law.measured[i].symbol for i in range(len(law.measured)))}
    swap = {s: by_name[s.name] for s in rate.free_symbols if s.name in by_name}
    swap.update({s: sympy.Symbol(s.name, real=True) for s in rate.free_symbols
                 if s.name in commands})
    law_syms = {s.name: s for s, _ in law.parameters}
    swap.update({s: law_syms[s.name] for s in rate.free_symbols if s.name in law_syms})
    rate = rate.xreplace(swap)
    signals = tuple(n for n in measured if by_name[n] in rate.free_symbols or n in rates)
    used_cmds = tuple(c for c in commands if sympy.Symbol(c, real=True) in rate.free_symbols)
    if storage is None:
        kind = "controller storage"
        w0 = sum((s.inertia * s.symbol ** 2 / 2 for s in law.states if s.kind == "flywheel"),
                 sympy.Integer(0))
    else:
        kind = "certified storage"
        mapping = dict(measurement_map(eqs, measured))
        w0 = storage.xreplace(mapping)
    w0 = constants(sympy.Float(w0) if isinstance(w0, (int, float)) else w0)
    w0 = w0.xreplace({s: by_name.get(s.name, law_syms.get(s.name, s)) for s in w0.free_symbols})
    allowed = set(by_name.values()) | {s for s, _ in law.parameters} | {
        s.symbol for s in law.states}
    left = sorted(str(s) for s in w0.free_symbols - allowed)
    if left:
        raise CodegenError(f"the observer's initial storage {shorten(w0)} uses {', '.join(left)}, "
                           f"which are not measured signals, controller states or parameters "
                           f"of the law; pass storage= in those, or none (the controller's "
                           f"flywheel energy)")
    return PassivityObserver(supply=supply, rate=rate, signals=signals, commands=used_cmds,
                             storage=w0, storage_kind=kind)
