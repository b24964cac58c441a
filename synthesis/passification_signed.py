"""Passification of a valve whose no-load flow gain depends on the spool's sign (Remark 5).

A 4-way valve on a single-rod cylinder, with the flow-ratio-weighted load
pressure P_L = P_1 − (A_2/A_1) P_2 (:mod:`synthesis.flow_ratio`), has the
load-flow law Q_L(x_v, P_L) with the no-load gain

    κ(x_v) := Q_L(x_v, 0)/x_v = K_Q1 for x_v >= 0,  K_Q2 for x_v < 0,

which Theorem 1 of the first seed (one gain K_q, :func:`synthesis.
passification.passify_valve`) cannot scale its storage by: (K_q/A)εz²/(2γ_v)
would jump at x_v = 0 while z ≠ 0. :func:`passify_signed_valve` takes a
constant positive reference gain K̄ for the z-part and scales only the spring
by κ(x_v)/K̄ (w := F_x − A P_L, z := ẋ_v − w/B, ŵ̇ the estimate of ẇ,
Δ := ŵ̇ − ẇ):

* u = −Bẋ_v − AP_L − γ_vB(κ(x_v)/K̄)x_v + (ε/B)(ŵ̇ − g₂ sgn z) + F_x
  (generalised Eq 17; κ(x_v)x_v is continuous: a piecewise-linear spring);
* W_v = (1/A)[½Bκ(x_v)x_v² + K̄εz²/(2γ_v)]  (continuous and C¹ in x_v);
* s = (κ(x_v)/A)F_x x_v − P_L Q_L  (the command port's power scaling is κ/A);
* K_t := (κ(x_v)x_v − Q_L)/P_L >= 0 on each branch;
* Ẇ_v = s − (K̄B/(Aγ_v))z² − K_tP_L² + (K̄ε/(ABγ_v))|z|(sgn(z)Δ − g₂), exact
  on each branch;
* F_x − AP_L = K_sp(x_v)x_v with K_sp = γ_vBκ(x_v)/K̄ (Eq 22 per branch).

On each branch this is Theorem 1 itself with (K_q, γ_v) replaced by
(κ_b, γ_vκ_b/K̄): the storages, supplies, rates and laws coincide term by term.
So each branch is derived and certified by the same machinery as
:func:`~synthesis.passification.passify_valve` (the graph's own spool rows
closed by u, :func:`synthesis.passivity.verify_passivity`, Eq 21 twice), with
the spool position a symbol carrying the branch's sign (x_v > 0 or x_v < 0:
the Piecewise and sign(x_v) of the law are resolved by that assumption, not
sampled). The hyperplane x_v = 0 follows by continuity: W_v is C¹, the closed
loop and Q_L are continuous in x_v (checked), so dW_v/dt − s, ≤ 0 on both open
half-spaces, is ≤ 0 there too.

With equal gains K_Q1 = K_Q2 = K_q and K̄ = K_q every expression is today's
Theorem 1. K̄ > 0 is free as far as passivity goes; it sets the damping:
Eq 21 on branch b has γ_v replaced by γ_vκ_b/K̄, so γ_v = B/(4ε) is critical on
a branch with κ_b = K̄ and overdamped on a branch with κ_b < K̄. The default K̄
is therefore the larger branch gain: sympy's ``Max`` of the two when it
decides, else the branch gain that is larger at the model's parameter values
(the symbol itself, the choice recorded in ``K_bar_reason``), else the
unevaluated ``Max``.

Structural preconditions: those of :func:`~synthesis.passification.
passify_valve`, except the gain: on x_v > 0 and on x_v < 0 the no-load flow
is κ_b x_v with κ_b free of x_v and P_L and shown positive, and the two
branches of Q_L meet at x_v = 0. A :class:`SynthesisError` names the valve
otherwise. Internal signal names that the model already uses (the lever model
has an element ``z``) get the valve's name appended (``z_valve``).

Examples
--------
>>> from bondgraph import load_model
>>> pv = passify_signed_valve(load_model("lever_single_rod_lift"), valve="valve", B=1,
...                           A=1, gamma_v="critical")
>>> pv.branch_gains, pv.K_bar, pv.K_sp
((K_Q1, K_Q2), K_Q1, Piecewise((1/(4*m_sp), x_v >= 0), (K_Q2/(4*K_Q1*m_sp), True)))
>>> pv.branch_damping, pv.holds
(('critical', 'overdamped'), True)

References
----------
P. Y. Li and K. Krishnaswamy, "Passive bilateral teleoperation of a hydraulic
actuator using an electrohydraulic passive valve", Theorem 1, Eq 17–22 and
Remark 5 (paper 000); K. Krishnaswamy and P. Y. Li, "Bond graph based approach
to passive teleoperation of a hydraulic backhoe", Eq 1–7 (paper 001), as
corrected in ``SEED_MATH.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import sympy

from bondgraph.elements import BondGraph
from bondgraph.parameters import parameter_values

from .errors import SynthesisError
from .passification import PassifiedValve, _eq17, _theorem1, _verdict
from .valve_structure import _fresh, _resolve, _spool_rows, _spring_and_g2, _valve_structure, _where
from .passivity import System, verify_passivity
from .signs import Nonnegative, is_zero
from .supply import StorageFunction, SupplyRate, SupplyTerm

__all__ = ["SignedPassifiedValve", "passify_signed_valve"]

_BRANCHES = ("x_v > 0", "x_v < 0")


@dataclass(frozen=True)
class SignedPassifiedValve(PassifiedValve):
    """The result of :func:`passify_signed_valve`: Theorem 1 generalised to κ(x_v).

    The fields of :class:`~synthesis.passification.PassifiedValve` keep their
    meaning, written with κ(x_v) = Piecewise((K_Q1, x_v >= 0), (K_Q2, True)):
    ``K_q`` is κ(x_v), ``power_scaling`` κ/A, ``K_sp`` γ_vBκ/K̄, ``K_t`` and
    ``K_qbar`` Piecewise per branch, ``transfer_function`` Eq 21 per branch
    (a small-signal response on that branch), ``law``/``storage``/``supply``/
    ``rate``/``dissipation`` the glued expressions of the module docstring,
    ``system``/``robust_system`` the glued closed loops. ``critical_gamma_v``,
    ``bandwidth``, ``double_pole`` and ``critical_K_sp`` are those of a branch
    whose gain equals K̄. ``certificate``/``robust_certificate`` are the
    verifier's answers for the glued closed loop on all x_v, with the fact
    K_tP_L² >= 0 (``kt_fact``) proven per branch; ``holds`` requires them and
    both branches' certificates.

    Attributes
    ----------
    branches : tuple of PassifiedValve
        Theorem 1 on x_v > 0 and on x_v < 0, with K_q = κ_b and γ_v replaced by
        γ_vκ_b/K̄; their ``x_v`` is a symbol with that sign.
    K_bar_reason : str
        How K̄ was chosen.
    branch_critical_gamma_v : tuple of sympy.Expr
        Per branch, the γ_v that makes it critically damped: BK̄/(4εκ_b).
    branch_damping : tuple of str
        Per branch at the chosen γ_v: ``critical``, ``overdamped``,
        ``underdamped`` or ``undetermined``.
    damping_reason : str
        How ``branch_damping`` was decided (symbolically or at the model's
        parameter values).
    continuity : str
        What was checked at x_v = 0 (Q_L, κx_v and W_v continuous).
    """

    branches: tuple = ()
    K_bar_reason: str = ""
    branch_critical_gamma_v: tuple = ()
    branch_damping: tuple = ()
    damping_reason: str = ""
    continuity: str = ""

    @property
    def holds(self) -> bool:
        """Whether the glued certificates and every branch's certificates hold."""
        glued = PassifiedValve.holds.fget(self)
        return bool(glued and self.branches and all(b.holds for b in self.branches))

    def describe(self) -> str:
        """The derivation as text: the glued law and each branch's certificate."""
        k1, k2 = self.branch_gains
        lines = [f"passified valve {self.valve} with a sign-dependent no-load gain (spool "
                 f"{self.spool}, force {self.spool_force}, load junction {self.load_junction})",
                 f"  Q_L = {self.flow}",
                 f"  kappa(x_v) = {self.K_q}   (x_v >= 0: {k1}; x_v < 0: {k2})",
                 f"  K_bar = {self.K_bar}   ({self.K_bar_reason})",
                 f"  K_t = {self.K_t}",
                 f"  {self.z} := {self.z_expr}",
                 f"  u = {self.law}",
                 f"  W_v = {self.storage.expr}",
                 f"  s = {self.supply.expr}   (command power scaling {self.power_scaling})",
                 f"  dW_v/dt = {self.rate}",
                 f"  K_sp = {self.K_sp}",
                 f"  steady state: z = {self.steady_z}",
                 f"  continuity at x_v = 0: {self.continuity}",
                 "  glued closed loop, ideal estimate: " + _verdict(self.certificate)]
        if self.robust_certificate is not None:
            lines.append("  glued, with g2 >= sgn(z)*Delta: " + _verdict(self.robust_certificate))
        for name, br, crit, damp in zip(_BRANCHES, self.branches,
                                        self.branch_critical_gamma_v, self.branch_damping):
            kt = br.kt_fact.reason if br.kt_fact else "NOT SHOWN: " + br.kt_reason
            lines += [f"  branch {name}: gain {br.K_q}, gamma_v*kappa/K_bar = {br.gamma_v}",
                      f"    K_t >= 0: {kt}",
                      f"    x_v/(F_x - A P_L) = {br.transfer_function}",
                      f"    critical gamma_v = {crit}; at gamma_v = {self.gamma_v}: {damp}",
                      "    ideal estimate: " + _verdict(br.certificate)]
            if br.robust_certificate is not None:
                lines.append("    with g2 >= sgn(z)*Delta: " + _verdict(br.robust_certificate))
        lines.append(f"  damping decided {self.damping_reason}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (expressions as strings)."""
        def res(r):
            return None if r is None else {"holds": r.holds, "reason": r.reason}
        return {
            "valve": self.valve, "spool": self.spool, "spool_force": self.spool_force,
            "load_junction": self.load_junction, "flow": str(self.flow),
            "branch_gains": [str(k) for k in self.branch_gains], "K_bar": str(self.K_bar),
            "K_bar_reason": self.K_bar_reason, "K_q": str(self.K_q), "K_t": str(self.K_t),
            "law": str(self.law), "storage": str(self.storage.expr),
            "supply": str(self.supply.expr), "power_scaling": str(self.power_scaling),
            "rate": str(self.rate), "K_sp": str(self.K_sp), "steady_z": str(self.steady_z),
            "continuity": self.continuity, "holds": self.holds,
            "certificate": res(self.certificate),
            "robust_certificate": res(self.robust_certificate),
            "branches": [{"where": name, "gain": str(br.K_q), "K_t": str(br.K_t),
                          "transfer_function": str(br.transfer_function),
                          "critical_gamma_v": str(crit), "damping": damp,
                          "kt_fact": br.kt_fact.reason if br.kt_fact else None,
                          "certificate": res(br.certificate),
                          "robust_certificate": res(br.robust_certificate)}
                         for name, br, crit, damp in zip(
                             _BRANCHES, self.branches, self.branch_critical_gamma_v,
                             self.branch_damping)],
            "damping_reason": self.damping_reason}


def _branch_gains(where: str, label: str, flow, xv, pl):
    """Per branch (x_v > 0, x_v < 0): (branch symbol, Q_L there, κ_b), or raise."""
    out = []
    for name, xb in zip(_BRANCHES, (sympy.Symbol(xv.name, positive=True),
                                    sympy.Symbol(xv.name, negative=True))):
        fb = sympy.piecewise_fold(flow.xreplace({xv: xb}))
        no_load = sympy.piecewise_fold(fb.xreplace({pl: sympy.Integer(0)}))
        k = sympy.cancel(no_load / xb)
        head = (f"{where}: {label}: at zero load the flow is not linear in {xv} with a "
                f"positive gain on each side of {xv} = 0: on the branch {name}")
        if xb in k.free_symbols or pl in k.free_symbols or k.has(sympy.Piecewise, sympy.sign):
            raise SynthesisError(f"{head} it is {no_load}, not K*{xv} with one constant gain K; "
                                 "the passification needs a no-load gain that is constant on "
                                 f"{xv} >= 0 and on {xv} < 0 (piecewise constant in sgn({xv}))")
        if k.is_positive is not True:
            raise SynthesisError(f"{head} its gain Q_L/{xv} is {k}, not shown positive (check "
                                 "the parameters' assumptions and the bond orientation)")
        out.append((xb, fb, k))
    return out


def _reference_gain(graph: BondGraph, K_bar, k1, k2, names: dict):
    """(K̄, reason): given, or the larger branch gain (see the module docstring)."""
    where = _where(graph)
    if K_bar is not None:
        kb = _resolve(graph, K_bar, "the reference gain K_bar", names)
        if kb.is_positive is not True:
            raise SynthesisError(f"{where}: the reference gain K_bar = {kb} is not shown "
                                 "positive; give a positive expression or parameter")
        return kb, "given"
    if is_zero(k1 - k2):
        return k1, "the branch gains are equal"
    top = sympy.Max(k1, k2)
    if not isinstance(top, sympy.Max):
        return top, "the larger branch gain (decided symbolically)"
    pv = parameter_values(graph)
    vals = {p.symbol: sympy.Float(pv[p.name]) for p in graph.parameters if p.name in pv}
    n1, n2 = (k.xreplace(vals) for k in (k1, k2))
    if n1.is_number and n2.is_number:
        kb = k1 if float(n1) >= float(n2) else k2
        return kb, (f"the larger branch gain at the model's parameter values ({k1} = "
                    f"{float(n1):.6g}, {k2} = {float(n2):.6g})")
    return top, "the larger branch gain (undecided: sympy Max)"


def _damping(graph: BondGraph, gaps):
    """Per branch, the sign of critical γ_v − γ_v: overdamped (> 0), critical, underdamped."""
    pv = parameter_values(graph)
    vals = {p.symbol: sympy.Float(pv[p.name]) for p in graph.parameters if p.name in pv}
    words, hows = [], []
    for name, gap in zip(_BRANCHES, gaps):
        how = "symbolically"
        sign = 0 if is_zero(gap) else 1 if gap.is_positive else -1 if gap.is_negative else None
        if sign is None:
            num = gap.xreplace(vals)
            sign = 1 if num.is_positive else -1 if num.is_negative else None
            how = "at the model's parameter values" if sign is not None else \
                f"not decided (critical gamma_v - gamma_v = {gap})"
        words.append({0: "critical", 1: "overdamped", -1: "underdamped",
                      None: "undetermined"}[sign])
        hows.append(f"{name}: {how}")
    return tuple(words), "; ".join(hows)


def _signal_names(graph: BondGraph, valve: str, command: str, xv, pl, eqs, names: dict):
    """The fresh signal symbols; an internal name the model uses gets ``_<valve>`` appended."""
    taken = {p.name for p in graph.parameters} | {s.name for s in eqs.states} | {
        s.name for s in eqs.inputs} | {e.name for e in graph.elements} | set(names)
    taken -= {xv.name, pl.name}
    fx = _fresh(graph, command, taken)
    out = [fx]
    for base in (f"{xv.name}_dot", f"{command}_dot", f"{pl.name}_dot", "w_hat_dot", "Delta",
                 "z", "s"):
        out.append(_fresh(graph, base if base not in taken else f"{base}_{valve}", taken))
    return tuple(out)


def passify_signed_valve(graph: BondGraph, *, valve: str, B, A, gamma_v, g2=0,
                         command: str = "F_x", K_bar=None) -> SignedPassifiedValve:
    """Derive and certify the passification of a valve with a sign-dependent no-load gain.

    Parameters
    ----------
    graph : BondGraph
        The model (structure as for :func:`~synthesis.passification.passify_valve`).
    valve : str, keyword-only
        The valve element.
    B, A, gamma_v, g2, command : keyword-only
        As for :func:`~synthesis.passification.passify_valve`; ``gamma_v =
        "critical"`` is B/(4ε), critical on a branch whose gain equals K̄.
    K_bar : sympy.Expr or str, keyword-only
        The reference gain K̄ > 0 of the storage's z-part; default the larger
        branch gain (module docstring).

    Returns
    -------
    SignedPassifiedValve

    Raises
    ------
    SynthesisError
        A precondition fails (a branch gain not constant or not positive, a law
        discontinuous at x_v = 0, the structure of ``passify_valve``), or (an
        internal error) an identity between the glued and branch forms fails.
    """
    where = _where(graph)
    v = _valve_structure(graph, valve)
    el, flow, xv, pl = v["el"], v["flow"], v["xv"], v["pl"]
    (xp, fp, k1), (xn, fn, k2) = _branch_gains(where, el.label, flow, xv, pl)
    # the branches meet at x_v = 0 (Q_L continuous; then kappa*x_v and W_v are too)
    q_plus, q_minus = fp.xreplace({xp: xv}), fn.xreplace({xn: xv})
    if not is_zero((q_plus - q_minus).xreplace({xv: sympy.Integer(0)})):
        raise SynthesisError(f"{where}: {el.label}: the flow law jumps at {xv} = 0 ({q_plus} "
                             f"against {q_minus} there); the branches must meet")
    names = {p.name: p.symbol for p in graph.parameters}
    b = _resolve(graph, B, "the damping B", names)
    a = _resolve(graph, A, "the pressure-feedback gain A", names)
    spool = _spool_rows(graph, el, v["inertia"], v["detector"], v["force"])
    eqs, p, x, x_rhs, eps, c_u = spool
    gv, g_2 = _spring_and_g2(graph, b, a, eps, gamma_v, g2, names)
    kb, kb_reason = _reference_gain(graph, K_bar, k1, k2, names)
    syms = _signal_names(graph, el.name, command, xv, pl, eqs, names)
    fx, vel, fxd, pld, what, delta, zs, lap = syms

    # each branch: Theorem 1 with (K_q, gamma_v) -> (kappa_b, gamma_v*kappa_b/K_bar)
    branches = tuple(_theorem1(graph, v, spool, fb, k, xb, xb, (b, a, gv * k / kb, g_2), syms,
                               command) for xb, fb, k in ((xp, fp, k1), (xn, fn, k2)))

    # the glued expressions in the real x_v
    kappa = k1 if is_zero(k1 - k2) else sympy.Piecewise((k1, xv >= 0), (k2, True))

    def glue(e_plus, e_minus):
        e_plus, e_minus = e_plus.xreplace({xp: xv}), e_minus.xreplace({xn: xv})
        return e_plus if e_plus == e_minus else sympy.Piecewise(
            (e_plus, xv >= 0), (e_minus, True))

    z_expr = vel - (fx - a * pl) / b
    u_law = _eq17(b, a, gv * kappa / kb, eps, vel, xv, pl, fx, what, g_2)
    storage = StorageFunction((b * kappa * xv**2 / 2 + kb * eps * z_expr**2 / (2 * gv)) / a,
                              "W_v")
    supply = SupplyRate((SupplyTerm("command", kappa / a, fx, xv, command, xv.name),
                         SupplyTerm("load", -1, pl, flow, pl.name, "Q_L")))
    dissipation = kb * b / (a * gv) * zs**2 + (kappa * xv - flow) * pl
    rate = (supply.expr - dissipation
            + kb * eps / (a * b * gv) * sympy.Abs(zs) * (sympy.sign(zs) * delta - g_2))
    k_sp = sympy.cancel(gv * b * k1 / kb) if not isinstance(kappa, sympy.Piecewise) else \
        sympy.Piecewise((sympy.cancel(gv * b * k1 / kb), xv >= 0),
                        (sympy.cancel(gv * b * k2 / kb), True))
    for xb, br in ((xp, branches[0]), (xn, branches[1])):
        on = {xv: xb}
        pairs = ((u_law, br.law), (storage.expr, br.storage.expr), (supply.expr, br.supply.expr),
                 (rate, br.rate), (k_sp, br.K_sp))
        if not all(is_zero(g.xreplace(on) - e) for g, e in pairs):
            raise SynthesisError(f"{where}: internal error: the glued law, storage, supply or "
                                 f"rate differs from Theorem 1 on the branch {xb} "
                                 f"{'> 0' if xb.is_positive else '< 0'}; please report this")

    # the glued closed loops (states x_v, p, F_x, P_L), as in passify_valve
    true_dot = fxd - a * pld
    to_state = {vel: p / eps, xv: x}
    u_cl = u_law.xreplace({what: true_dot + delta}).xreplace(to_state)
    u_ideal = _eq17(b, a, gv * kappa / kb, eps, vel, xv, pl, fx, true_dot, 0).xreplace(to_state)
    states, params = (x, p, fx, pl), tuple(v["params"].values())
    robust_system = System(states, (fxd, pld, delta), sympy.Matrix([x_rhs, u_cl, fxd, pld]),
                           parameters=params)
    system = System(states, (fxd, pld), sympy.Matrix([x_rhs, u_ideal, fxd, pld]),
                    parameters=params)

    # K_t >= 0 on both branches -> on all x_v (the fact is continuous in x_v)
    facts = [br.kt_fact for br in branches]
    if all(facts):
        kt_fact = Nonnegative((kappa * xv - flow) * pl,
                              "per branch: " + "; ".join(f"{n}: {f.reason}" for n, f in
                                                         zip(_BRANCHES, facts))
                              + "; at x_v = 0 by continuity")
        kt_reason = ""
    else:
        kt_fact = None
        kt_reason = "; ".join(f"{n}: {br.kt_reason}" for n, br in zip(_BRANCHES, branches)
                              if br.kt_fact is None)

    # the glued closed loop, certified on all x_v with that fact (as passify_valve does)
    w_states = storage.expr.xreplace(to_state)
    s_states = supply.expr.xreplace({xv: x})
    psi = {zs: z_expr.xreplace(to_state)}
    glued_facts = [Nonnegative(kt_fact.expr.xreplace({xv: x}), kt_fact.reason)] if kt_fact else []
    certificate = verify_passivity(system, StorageFunction(w_states, "W_v"), s_states, psi=psi,
                                   assumptions=glued_facts)
    robust = None
    if g_2 != 0:
        eq18 = Nonnegative(g_2 - sympy.sign(zs) * delta, "Eq 18: g2 >= sgn(z)*Delta")
        robust = verify_passivity(robust_system, StorageFunction(w_states, "W_v"), s_states,
                                  psi=psi, assumptions=glued_facts + [eq18])

    crit = tuple(sympy.cancel(br.critical_gamma_v * kb / k) for br, k in zip(branches, (k1, k2)))
    damping, how = _damping(graph, [sympy.cancel(c - gv) for c in crit])
    w0 = (b * kappa * xv**2 / 2 + kb * eps * zs**2 / (2 * gv)) / a
    continuity = (f"Q_L(0+, P_L) = Q_L(0-, P_L) = {sympy.simplify(q_plus.xreplace({xv: 0}))}; "
                  f"kappa*x_v -> 0 from both sides, so W_v = {w0} (z fixed) and its "
                  f"x_v-derivative {sympy.diff(w0, xv)} are continuous")
    k_qbar = glue(branches[0].K_qbar, branches[1].K_qbar)
    k_t = glue(branches[0].K_t, branches[1].K_t)
    tf = glue(branches[0].transfer_function, branches[1].transfer_function)
    steady_z = -k_sp * xv / b
    if not is_zero(z_expr.xreplace({vel: 0, fx: k_sp * xv + a * pl}) - steady_z):
        raise SynthesisError(f"{where}: internal error: the steady-state z is not {steady_z}")
    first = branches[0]
    return SignedPassifiedValve(
        valve=el.name, spool=v["inertia"].name, spool_force=v["force"].name,
        spool_junction=v["junction"], load_junction=v["load_junction"], law=u_law,
        source_value=c_u * u_law, storage=storage, supply=supply, power_scaling=kappa / a,
        rate=rate, dissipation=dissipation, flow=flow, K_q=kappa, K_qbar=k_qbar, K_t=k_t,
        kt_fact=kt_fact, kt_reason=kt_reason, K_sp=k_sp, transfer_function=tf,
        critical_gamma_v=first.critical_gamma_v, bandwidth=first.bandwidth,
        critical_K_sp=first.critical_K_sp, double_pole=first.double_pole, steady_z=steady_z,
        certificate=certificate, robust_certificate=robust,
        system=system, robust_system=robust_system, B=b, A=a, gamma_v=gv, g2=g_2,
        epsilon=eps, x_v=xv, xv_dot=vel, p_spool=p, P_L=pl, F_x=fx, F_x_dot=fxd, P_L_dot=pld,
        w_hat_dot=what, Delta=delta, z=zs, z_expr=z_expr, s=lap, velocity=p / eps,
        derived=first.derived, branch_gains=(k1, k2), K_bar=kb, branches=branches,
        K_bar_reason=kb_reason, branch_critical_gamma_v=crit, branch_damping=damping,
        damping_reason=how, continuity=continuity)
