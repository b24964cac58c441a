"""Coordination through a passified valve: the inverse of the valve's load-flow law (Eq 9, 25).

A passified valve (:func:`synthesis.passification.passify_valve`) behaves, at
frequencies below its bandwidth, as the static relation F_x − A P_L = K_sp x_v
(Eq 22): its command F_x sets the spool position. A coordination output y
whose rate depends on the spool position x_v through the valve's flow law —
relative degree one in x_v — is then given the first-order error dynamics
ẏ = −λ y by

1. writing ẏ in the measured signals and freezing the spool's sign,
   σ := sgn(x_v) (the flow law is then affine in x_v: ẏ = a + c(σ, P_L) x_v);
2. solving for the demanded spool position x_v^d = (−λ y − a)/c(σ);
3. choosing σ consistently as the sign of the demanded flow: where the valve
   flows normally its flow gain K̄ = Q/x_v has the sign of the no-load gain
   K_q > 0, so with c = (c/K̄)·K̄, σ = sgn(x_v^d) = sgn(−λy − a)·sgn(c/K̄)
   (sgn(0) := +1) — exactly the paper's K̄_q(sgn Q_L^d, P_L) of Eq 9;
4. mapping back through the static valve: F_x = A P_L + K_sp x_v^d (Eq 25).

The closed loop ẏ + λy = 0 is checked symbolically along the plant with the
static valve. Preconditions (a :class:`SynthesisError` says which failed): the
output's rate depends on the spool position and not on the spool velocity
(relative degree one through the valve); the rate is affine in x_v once its
sign is frozen; the coefficient c has a sign in the normal branch; one gain.

Examples
--------
>>> import sympy
>>> from bondgraph import load_model
>>> from synthesis.passification import passify_valve
>>> g = load_model("handwheel_servo_ram")
>>> pv = passify_valve(g, valve="servo", B="b_s", A="a_p", gamma_v="g_s")
>>> lam = sympy.Symbol("lambda_E", positive=True)
>>> law = coordinate_through_valve(g, pv, output="err", gains=[lam],
...                                measured=["theta", "omega", "x_s", "x", "P"])
>>> law.rate
k*omega - Kbar_servo*x_s/A_c
>>> law.law
A_c*b_s*g_s*(err*lambda_E + k*omega)/Kbar_servo + P*a_p
>>> law.verified
'symbolic'

References
----------
P. Y. Li and K. Krishnaswamy, "Passive bilateral teleoperation of a hydraulic
actuator using an electrohydraulic passive valve", Eq 7–9, 22, 25–26.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import sympy

from bondgraph.causality import assign_causality
from bondgraph.elements import BondGraph
from bondgraph.equations import StateEquations, derive_state_equations

from .coordination import _output_expression, _total_derivative
from .errors import SynthesisError
from .measurement import measurement_map
from .passification import PassifiedValve

__all__ = ["ValveCoordinationLaw", "coordinate_through_valve"]


@dataclass(frozen=True)
class ValveCoordinationLaw:
    """The result of :func:`coordinate_through_valve`.

    Attributes
    ----------
    output, command : str
        The coordination output y and the valve command F_x.
    output_symbol : sympy.Symbol
        y as a controller signal (defined by ``output_expr``).
    output_expr : sympy.Expr
        y in the measured signals.
    gain : sympy.Expr
        λ of ẏ = −λy.
    sigma, flow_gain : sympy.Symbol
        σ (the frozen spool sign) and K̄ (the valve's flow gain Q/x_v at σ).
    sigma_expr, flow_gain_expr : sympy.Expr
        Their definitions in the measured signals (σ = sgn of the demanded flow,
        sgn(0) := +1; K̄ = the valve's K̄_q with sgn(x_v) → σ).
    rate : sympy.Expr
        ẏ = a + c·x_v in the measured signals, with K̄ as a symbol.
    rate_offset, rate_coefficient : sympy.Expr
        a and c (c in K̄).
    spool_demand : sympy.Expr
        x_v^d = (−λy − a)/c.
    law : sympy.Expr
        F_x = A P_L + K_sp x_v^d.
    verified : str
        How ẏ + λy = 0 along the plant with the static valve was shown.
    """

    output: str
    command: str
    output_symbol: sympy.Symbol
    output_expr: sympy.Expr
    gain: sympy.Expr
    sigma: sympy.Symbol
    sigma_expr: sympy.Expr
    flow_gain: sympy.Symbol
    flow_gain_expr: sympy.Expr
    rate: sympy.Expr
    rate_offset: sympy.Expr
    rate_coefficient: sympy.Expr
    spool_demand: sympy.Expr
    law: sympy.Expr
    verified: str

    def describe(self) -> str:
        """The derivation as text."""
        return "\n".join([
            f"coordination of {self.output} through the passified valve's command "
            f"{self.command} (static valve, Eq 22): d/dt {self.output} = "
            f"-({self.gain})*{self.output}",
            f"  {self.output} = {self.output_expr}",
            f"  d/dt {self.output} = {self.rate}",
            f"  {self.sigma} := {self.sigma_expr}   (sign of the demanded flow, sgn(0) := +1)",
            f"  {self.flow_gain} := {self.flow_gain_expr}",
            f"  x_v demanded = {self.spool_demand}",
            f"  {self.command} = {self.law}",
            f"  closed loop verified: {self.verified}"])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record."""
        return {"output": self.output, "command": self.command,
                "output_expr": str(self.output_expr), "gain": str(self.gain),
                "sigma": str(self.sigma_expr), "flow_gain": str(self.flow_gain_expr),
                "rate": str(self.rate), "spool_demand": str(self.spool_demand),
                "law": str(self.law), "verified": self.verified}


def _first_branch(expr):
    """``expr`` with every Piecewise replaced by its first branch (the normal branch)."""
    return expr.replace(lambda e: isinstance(e, sympy.Piecewise), lambda e: e.args[0][0])


def coordinate_through_valve(graph: BondGraph, valve: PassifiedValve, *, output: str,
                             gains: Sequence, measured: Sequence[str],
                             equations: StateEquations | None = None) -> ValveCoordinationLaw:
    """Impose ẏ = −λy through a passified valve's command (Eq 25 of the first seed).

    Parameters
    ----------
    graph : BondGraph
        The plant.
    valve : PassifiedValve
        The passified valve whose command F_x is used.
    output : str, keyword-only
        A declared output (the coordination error).
    gains : sequence of one sympy.Expr, keyword-only
        λ.
    measured : sequence of str, keyword-only
        Declared outputs the controller reads; the law is written in them.
    equations : StateEquations, keyword-only, optional
        The plant's equations with every source as its own symbol
        (``derive_state_equations(..., source_symbols=True)``); derived when not
        given. The valve's symbol is replaced by its law in its own signals
        (x_v and the load-pressure detector), so the rate of the output reads
        the measured load pressure however the plant forms it.

    Returns
    -------
    ValveCoordinationLaw

    Raises
    ------
    SynthesisError
        A precondition of the module docstring fails.
    """
    src = graph.source or graph.name
    where = f"{src}: coordination of '{output}' through the valve '{valve.valve}'"
    if equations is None:
        equations = derive_state_equations(graph, assign_causality(graph), source_symbols=True)
    valve_law = {u: valve.flow for u in equations.inputs if u.name == valve.valve}
    gains = tuple(gains)
    if len(gains) != 1:
        raise SynthesisError(f"{where}: a passified valve's command sets the spool position, "
                             f"which reaches the output with relative degree one; give one "
                             f"gain (lambda of dy/dt = -lambda*y), not {len(gains)}")
    (lam,) = gains
    mapping = measurement_map(equations, measured)
    y_plant = _output_expression(graph, equations, output)
    rate_plant = _total_derivative(y_plant, equations).xreplace(valve_law)
    xv = valve.x_v
    p_spool = valve.p_spool
    if p_spool in rate_plant.free_symbols:
        raise SynthesisError(f"{where}: the rate of '{output}' depends on the spool velocity "
                             f"({p_spool}); the static valve relation cannot impose it")
    if xv not in rate_plant.free_symbols:
        raise SynthesisError(f"{where}: the rate of '{output}' does not depend on the spool "
                             f"position {xv}: its relative degree through the valve is above "
                             "one; use a plant input with coordination_law instead")
    y_m = y_plant.xreplace(mapping)
    rate_m = rate_plant.xreplace(mapping)
    sigma = sympy.Symbol(f"sigma_{valve.valve}", real=True)
    kbar = sympy.Symbol(f"Kbar_{valve.valve}", real=True)
    frozen = rate_m.xreplace({sympy.sign(xv): sigma})
    if sympy.simplify(sympy.diff(frozen, xv, 2)) != 0:
        raise SynthesisError(f"{where}: with sgn({xv}) frozen, the rate of '{output}' is not "
                             f"affine in {xv}: {frozen}")
    c = sympy.diff(frozen, xv)
    a = sympy.simplify(frozen.xreplace({xv: sympy.Integer(0)}))
    if xv in c.free_symbols or sympy.simplify(frozen - a - c * xv) != 0:
        raise SynthesisError(f"{where}: the rate does not split as a + c*{xv}: {frozen}")
    kbar_expr = valve.K_qbar.xreplace({sympy.sign(xv): sigma})
    c_in_k = sympy.simplify(sympy.piecewise_fold(c / kbar_expr))
    if c_in_k.free_symbols & (set(equations.states) | set(equations.inputs)
                              | {valve.P_L, sigma} | set(mapping.values())):
        c_sym = c
    else:
        c_sym = c_in_k * kbar
    # the sign of c where the valve flows normally: c = (c/K̄)·K̄ with K̄ > 0 there (K̄ has
    # the sign of the no-load gain K_q > 0); otherwise the sign of c's first branch
    probe = c_in_k if c_sym != c else _first_branch(c)
    if probe.is_negative or probe.is_nonpositive:
        sgn_c = -1
    elif probe.is_positive or probe.is_nonnegative:
        sgn_c = 1
    else:
        raise SynthesisError(f"{where}: the sign of the valve's flow coefficient {probe} in "
                             "the rate of the output is not known from the assumptions; "
                             "declare the parameters positive")
    out_sym = sympy.Symbol(output, real=True)
    numerator = -lam * out_sym - a
    sigma_expr = sympy.Piecewise((1, sgn_c * numerator >= 0), (-1, True))
    xv_d = sympy.expand(-numerator) / sympy.cancel(-c_sym)
    law = valve.A * valve.P_L + valve.K_sp * xv_d
    # the closed loop with the static valve x_v = (F_x - A P_L)/K_sp and sgn(x_v) = sigma
    closed = (frozen.xreplace({xv: sympy.cancel((law - valve.A * valve.P_L) / valve.K_sp)})
              .xreplace({kbar: kbar_expr, out_sym: y_m}))
    residual = sympy.simplify(closed + lam * y_m)
    if residual != 0:
        raise SynthesisError(f"internal error: {where}: the closed loop leaves {residual}")
    return ValveCoordinationLaw(
        output=output, command=valve.F_x.name, output_symbol=out_sym, output_expr=y_m,
        gain=lam, sigma=sigma, sigma_expr=sigma_expr, flow_gain=kbar, flow_gain_expr=kbar_expr,
        rate=sympy.expand(a + c_sym * xv), rate_offset=a, rate_coefficient=c_sym,
        spool_demand=xv_d, law=law, verified="symbolic")
