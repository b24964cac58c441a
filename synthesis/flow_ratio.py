"""The equivalent load-flow law of a 4-way valve on a single-rod cylinder (Remark 5; Eq 3–7).

Remark 5 of the first seed: the passification of Theorem 1 carries over to a
valve whose outlet and return flows are in a constant, known ratio (a
single-rod cylinder, areas A_1 on the cap side and A_2 on the rod side) once
the flow/pressure relation is re-derived for that case and the load pressure
is taken as the **flow-ratio-weighted** pressure difference

    P_L = P_1 − (A_2/A_1) P_2 = F_L / A_1,     F_L = A_1 P_1 − A_2 P_2,

because then the hydraulic power is Q_1 P_1 − Q_2 P_2 = Q_1 P_L when
Q_2 = (A_2/A_1) Q_1 (incompressible chambers). :func:`flow_ratio_valve`
derives that relation symbolically from the two metering orifices of a
critically centred spool, Q = K_v x_v √Δp on the open edges:

* x_v ≥ 0 (supply → cap, rod → tank): from Q_2/Q_1 = A_2/A_1 and the two orifice
  laws, P_1 = (A_1²F_L + A_2³P_s)/(A_1³ + A_2³) and
  Q_1 = A_1 K_Q x_v √(1 − F_L/(A_1 P_s));
* x_v < 0 (cap → tank, supply → rod): P_2 = (A_1³P_s − A_2²F_L)/(A_1³ + A_2³) and
  Q_1 = A_1 K_Q x_v √(1 + F_L/(A_2 P_s)), with K_Q now taken with A_2;

so that, with A_s = A_1 (x_v ≥ 0) or A_2 (x_v < 0), the backhoe paper's

    Q_i = A_i (K_Q x_v − K_T F_L),
    K_Q = K_v √(A_s P_s / (A_1³ + A_2³))                           (Eq 5)
    K_T = (K_Q x_v / F_L)(1 − √(1 − sgn(x_v) F_L/(A_s P_s)))  ≥ 0   (Eq 6, 7)

(Krishnaswamy & Li; ``SEED_MATH.md`` restores the cube powers and the root
the OCR dropped). Every step is checked exactly: the chamber pressures solve
both orifice equations and the flow ratio, they reproduce F_L, and the
resulting flow equals the Eq 3–7 form on each branch. The load-flow law in
P_L, Q_1 = A_1 K_Q x_v √(1 − sgn(x_v) A_1 P_L/(A_s P_s)), is what a model
file declares for the valve's modulated flow source on the P_L junction;
:func:`synthesis.passification.passify_valve` passifies it (its no-load gain
K_Q differs between x_v >= 0 and x_v < 0, which the procedure hands to
:mod:`synthesis.passification_signed`; structural preconditions as there).

Preconditions (a :class:`SynthesisError` names the violation): A_1, A_2, K_v,
P_s positive symbols or numbers; tank pressure 0 (gauge).

Examples
--------
>>> import sympy
>>> A1, A2, Kv, Ps = sympy.symbols("A_1 A_2 K_v P_s", positive=True)
>>> v = flow_ratio_valve(A1, A2, Kv, Ps)
>>> sympy.simplify(v.K_Q[0] - Kv*sympy.sqrt(A1*Ps/(A1**3 + A2**3)))
0
>>> v.A_s, v.verified
((A_1, A_2), True)

References
----------
P. Y. Li and K. Krishnaswamy, "Passive bilateral teleoperation of a hydraulic
actuator using an electrohydraulic passive valve", Remark 5 (paper 000);
K. Krishnaswamy and P. Y. Li, "Bond graph based approach to passive
teleoperation of a hydraulic backhoe", Eq 3–7 (paper 001), as corrected in
``SEED_MATH.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import sympy

from ._convert import as_expr
from .errors import SynthesisError
from .signs import is_zero

__all__ = ["FlowRatioValve", "flow_ratio_valve"]


@dataclass(frozen=True)
class FlowRatioValve:
    """The single-rod valve's equivalent flow law, per spool branch (x_v ≥ 0, x_v < 0).

    Attributes
    ----------
    areas : tuple of sympy.Expr
        (A_1, A_2): cap and rod areas.
    x_v, F_L, P_L : sympy.Symbol
        Spool position, load force A_1P_1 − A_2P_2 and P_L = F_L/A_1.
    pressures : tuple of tuple
        Per branch, the chamber pressures (P_1, P_2) in F_L.
    A_s : tuple of sympy.Expr
        The area of the supplied chamber per branch (A_1, A_2).
    K_Q, K_T : tuple of sympy.Expr
        Eq 5 and Eq 6 per branch.
    flow : tuple of sympy.Expr
        Q_1 in x_v and F_L per branch (the derived law).
    load_flow : sympy.Piecewise
        Q_1 in x_v and P_L: the law a model file gives the valve's flow source.
    verified : bool
        All identities checked exactly.
    """

    areas: tuple
    x_v: sympy.Symbol
    F_L: sympy.Symbol
    P_L: sympy.Symbol
    pressures: tuple
    A_s: tuple
    K_Q: tuple
    K_T: tuple
    flow: tuple
    load_flow: sympy.Expr
    verified: bool

    def describe(self) -> str:
        """The derivation's results, one line each."""
        lines = ["single-rod 4-way valve (Remark 5, Eq 3-7): P_L = F_L/A_1 = P_1 - (A_2/A_1) P_2"]
        for k, name in enumerate(("x_v >= 0", "x_v < 0")):
            lines += [f"  {name}: P_1, P_2 = {self.pressures[k][0]}, {self.pressures[k][1]}",
                      f"    A_s = {self.A_s[k]}, K_Q = {self.K_Q[k]}, K_T = {self.K_T[k]}",
                      f"    Q_1 = {self.flow[k]}"]
        lines.append(f"  load-flow law Q_1(x_v, P_L) = {self.load_flow}")
        lines.append("  verified exactly: orifice equations, flow ratio, F_L, Eq 3-7 form")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"areas": [str(a) for a in self.areas], "A_s": [str(a) for a in self.A_s],
                "K_Q": [str(k) for k in self.K_Q], "K_T": [str(k) for k in self.K_T],
                "pressures": [[str(p) for p in ps] for ps in self.pressures],
                "flow": [str(q) for q in self.flow], "load_flow": str(self.load_flow),
                "verified": self.verified}


def _positive(name: str, value) -> sympy.Expr:
    e = as_expr(value)
    if not (e.is_positive or (e.is_number and e > 0)):
        raise SynthesisError(f"flow_ratio_valve: {name} = {e} is not shown positive; give a "
                             "positive symbol or number")
    return e


def flow_ratio_valve(A_1, A_2, K_v, P_s) -> FlowRatioValve:
    """Derive the single-rod valve's load-flow law from its two metering orifices.

    Parameters
    ----------
    A_1, A_2 : sympy.Expr
        Cap-side and rod-side piston areas.
    K_v : sympy.Expr
        Orifice coefficient: Q = K_v x_v √Δp on an open edge.
    P_s : sympy.Expr
        Supply pressure (gauge; tank at 0).

    Returns
    -------
    FlowRatioValve

    Raises
    ------
    SynthesisError
        A coefficient not shown positive, or (internal) a failed identity.
    """
    A1, A2, Kv, Ps = (_positive(n, v) for n, v in
                      (("A_1", A_1), ("A_2", A_2), ("K_v", K_v), ("P_s", P_s)))
    x = sympy.Symbol("x_v", real=True)
    F = sympy.Symbol("F_L", real=True)
    PL = sympy.Symbol("P_L", real=True)
    P1, P2 = sympy.symbols("P_1 P_2", real=True)
    xp = sympy.Symbol("x_v", positive=True)        # x_v > 0 for the root manipulations
    cube = A1 ** 3 + A2 ** 3
    branches = (
        # (supplied area, sign, Q_1 orifice radicand, Q_2 orifice radicand)
        (A1, 1, Ps - P1, P2),
        (A2, -1, P1, Ps - P2),
    )
    pressures, A_s, K_Q, K_T, flows = [], [], [], [], []
    for As, sgn, d1, d2 in branches:
        # flow ratio Q_2/Q_1 = A_2/A_1 with Q = K_v x_v sqrt(dp): d2/d1 = (A_2/A_1)^2,
        # together with F_L = A_1 P_1 - A_2 P_2 (linear in P_1, P_2)
        sol = sympy.solve([sympy.Eq(A1 ** 2 * d2, A2 ** 2 * d1),
                           sympy.Eq(A1 * P1 - A2 * P2, F)], [P1, P2], dict=True)
        if len(sol) != 1:
            raise SynthesisError("internal error: the chamber pressures are not unique")
        p1, p2 = sympy.factor(sol[0][P1]), sympy.factor(sol[0][P2])
        r1 = sympy.factor(d1.xreplace({P1: p1, P2: p2}))
        r2 = sympy.factor(d2.xreplace({P1: p1, P2: p2}))
        kq = Kv * sympy.sqrt(As * Ps / cube)
        root = sympy.sqrt(1 - sgn * F / (As * Ps))
        q1 = A1 * kq * x * root
        checks = [
            is_zero(A1 * p1 - A2 * p2 - F),
            # both orifice laws in flow-ratio: Q_1 = K_v x sqrt(r1), Q_2 = (A_2/A_1) Q_1
            is_zero(sympy.expand(r1) - sympy.expand((A1 * kq * root / Kv) ** 2)),
            is_zero(sympy.expand(A1 ** 2 * r2) - sympy.expand(A2 ** 2 * r1)),
        ]
        if not all(checks):
            raise SynthesisError(f"internal error: the single-rod valve identities fail on the "
                                 f"branch sgn(x_v) = {sgn}: {checks}")
        kt = kq * x / F * (1 - root)
        if not is_zero((q1 - A1 * (kq * x - kt * F)).xreplace({x: xp})):
            raise SynthesisError("internal error: Q_1 is not of the Eq 3-7 form")
        pressures.append((p1, p2))
        A_s.append(As)
        K_Q.append(kq)
        K_T.append(kt)
        flows.append(q1)
    load_flow = sympy.Piecewise((flows[0].xreplace({F: A1 * PL}), x >= 0),
                                (flows[1].xreplace({F: A1 * PL}), True))
    return FlowRatioValve(areas=(A1, A2), x_v=x, F_L=F, P_L=PL, pressures=tuple(pressures),
                          A_s=tuple(A_s), K_Q=tuple(K_Q), K_T=tuple(K_T), flow=tuple(flows),
                          load_flow=load_flow, verified=True)
