"""The passification transform of an electrohydraulic valve (Li 2000; Li & Ngwompo 2002).

:func:`passify_valve` takes a bond graph whose valve is a modulated flow
source (``MSf``) — or an ``MR`` — with a load-flow law Q_L(x_v, P_L), and
derives, from that law and the graph's own spool equations, the spool control
law of Theorem 1 of the first seed (Li & Krishnaswamy, Eq 17), the storage
function W_v, the supply rate, the exact rate identity, the low-frequency
relation (Eq 22), the transfer function (Eq 21) and the critical-damping design
(Eq 43/44). The closed loop is certified passive by
:func:`synthesis.passivity.verify_passivity`.

Structural preconditions, checked on the graph (a :class:`SynthesisError`
names the element and what is wrong):

* the valve is an ``MSf`` (or an ``MR`` with a ``flow`` law in ``e``) with one
  power bond, to a 0-junction (the load-pressure junction);
* its law uses exactly two signals besides parameters: the **spool position**
  x_v, an integrated ``Df`` at a 1-junction that carries exactly one ``I``
  (the spool mass ε, energy p²/(2ε) with ε constant and positive) and one
  effort source without a law (the spool force u) and nothing else; and the
  **load pressure** P_L, a ``De`` at the valve's 0-junction or at its bond
  (for an ``MR``, its bond effort ``e``);
* the flow at no load is linear in x_v with a positive gain K_q (a gain that
  depends on sgn(x_v), as for a single-rod cylinder, goes to
  :mod:`synthesis.passification_signed`).

Nothing depends on the elements' names: the spool, its force and the
detectors are found through the signal bonds, the detectors' ``at`` and the
junction adjacency.

What is derived (z := ẋ_v − (F_x − A P_L)/B, ŵ̇ the estimate of
d/dt(F_x − A P_L), Δ := ŵ̇ − (Ḟ_x − A Ṗ_L)):

* K_q = ∂Q_L/∂x_v at P_L = 0, K̄_q = Q_L/x_v, K_t = (K_q x_v − Q_L)/P_L (Eq 4–7)
  and a proof that K_t ≥ 0 (:func:`synthesis.signs.nonincreasing_fact`);
* u = −Bẋ_v − AP_L − γ_v B x_v + (ε/B)(ŵ̇ − g₂ sgn z) + F_x (Eq 17);
* W_v = (K_q/A)[½Bx_v² + εz²/(2γ_v)], s = (K_q/A)F_x x_v − P_L Q_L (Eq 19);
* Ẇ_v = s − (K_qB/(Aγ_v))z² − K_tP_L² + (K_qε/(ABγ_v))|z|(sgn(z)Δ − g₂), checked
  exactly along the closed loop;
* x_v/(F_x − AP_L) = (s + B/ε)/(B[s(s + B/ε) + γ_vB/ε]) (Eq 21), K_sp = γ_vB
  (Eq 22), γ_v = B/(4ε) (critical damping), B_w = B/(2ε), K_sp = εB_w² (Eq 43/44).

The closed loop that is verified is the graph's own spool rows (from
:func:`bondgraph.equations.derive_state_equations`) with u substituted; F_x
and P_L enter it as free signals (states driven by their derivatives Ḟ_x,
Ṗ_L), so the certificate holds for every command and every load. Eq 21 is
derived twice — from ε s² X = u(X, sX, W, sW) and, in the state space (x_v, z),
by :func:`bondgraph.linearize.transfer_function` — and the two must agree.

Examples
--------
>>> from bondgraph import load_model
>>> pv = passify_valve(load_model("servo_valve_ram"), valve="servo", B="B", A="A",
...                    gamma_v="gamma_v")
>>> pv.K_q, pv.K_t, pv.K_sp
(K_v, G_l, B*gamma_v)
>>> pv.critical_gamma_v, pv.bandwidth, pv.double_pole
(B/(4*m_s), B/(2*m_s), -B/(2*m_s))
>>> pv.holds
True

References
----------
P. Y. Li, "Toward safe and human friendly hydraulics: the passive valve",
ASME J. Dyn. Syst. Meas. Control 122 (2000). P. Y. Li and R. F. Ngwompo,
"Power scaling bond graph approach to the passification of mechatronic
systems", ASME J. Dyn. Syst. Meas. Control (2005; ICBGM 2002). P. Y. Li and
K. Krishnaswamy, "Passive bilateral teleoperation of a hydraulic actuator
using an electrohydraulic passive valve" (Theorem 1, Eq 17–22, 43/44).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy

from bondgraph.elements import BondGraph
from bondgraph.linearize import Linearization, transfer_function

from .errors import SynthesisError
from .valve_structure import (
    _fresh,
    _resolve,
    _spool_rows,
    _spring_and_g2,
    _valve_structure,
    _where,
)
from .passivity import System, verify_passivity
from .signs import Nonnegative, is_zero, nonincreasing_fact
from .supply import StorageFunction, SupplyRate, SupplyTerm

__all__ = ["PassifiedValve", "passify_valve"]



@dataclass(frozen=True)
class PassifiedValve:
    """The result of :func:`passify_valve`: Theorem 1 of the first seed for one valve.

    Attributes
    ----------
    valve, spool, spool_force, spool_junction, load_junction : str
        The elements found: the valve, the spool ``I``, its effort source, the
        spool's 1-junction and the valve's 0-junction.
    law : sympy.Expr
        The spool force u (Eq 17) in the measured signals and the estimate.
    source_value : sympy.Expr
        The value to give the spool's effort source (``law`` with the sign of
        its bond orientation; equal to ``law`` for a source bonded towards the spool).
    storage : StorageFunction
        W_v in the signals (x_v, ẋ_v, F_x, P_L).
    supply : SupplyRate
        s = (K_q/A) F_x x_v − P_L Q_L: the command port and the load port.
    power_scaling : sympy.Expr
        K_q/A, the command port's power scaling.
    rate : sympy.Expr
        The exact Ẇ_v in the signals, with z and Δ as symbols.
    dissipation : sympy.Expr
        s − Ẇ_v for an ideal estimate: (K_qB/(Aγ_v))z² + K_tP_L².
    flow, K_q, K_qbar, K_t : sympy.Expr
        Q_L(x_v, P_L) as it enters the load junction; the no-load gain; Q_L/x_v;
        (K_q x_v − Q_L)/P_L.
    kt_fact : Nonnegative or None
        K_t P_L² >= 0 written without division, or None when it was not shown.
    kt_reason : str
        Why ``kt_fact`` is None (empty otherwise).
    K_sp, transfer_function, critical_gamma_v, bandwidth, critical_K_sp : sympy.Expr
        γ_vB (Eq 22); x_v/(F_x − AP_L) in ``s`` (Eq 21); B/(4ε); B/(2ε); εB_w².
    double_pole : sympy.Expr
        −B/(2ε), the pole of multiplicity two at critical damping.
    steady_z : sympy.Expr
        z in steady state (ẋ_v = 0, F_x − AP_L = K_sp x_v): −γ_v x_v (Remark 4, corrected).
    certificate : PassivityResult
        The verifier's answer for the ideal estimate (Δ = 0, g₂ = 0).
    robust_certificate : PassivityResult or None
        The verifier's answer with Δ free and the fact g₂ ≥ sgn(z)Δ (Eq 18);
        None when g₂ = 0 (there is no robustness term, and Eq 18 would demand
        sgn(z)Δ <= 0).
    system, robust_system : System
        The closed loops verified: states (x_v, p, F_x, P_L), inputs
        (Ḟ_x, Ṗ_L) and, robust, Δ.
    B, A, gamma_v, g2, epsilon : sympy.Expr
        The gains and the spool mass.
    x_v, xv_dot, p_spool, P_L, F_x, F_x_dot, P_L_dot, w_hat_dot, Delta, z, s : sympy.Symbol
        The symbols used (measured signals, command, derivatives, estimate,
        estimation error, sliding variable, Laplace variable).
    z_expr : sympy.Expr
        ẋ_v − (F_x − AP_L)/B.
    velocity : sympy.Expr
        ẋ_v in the spool state (p/ε).
    derived : tuple of (Symbol, Expr)
        The model's derived parameters (value an expression of other
        parameters), for :meth:`expand`.
    branch_gains, K_bar : tuple of sympy.Expr, sympy.Expr
        The no-load gains on x_v >= 0 and x_v < 0 and the reference gain K̄ of
        the storage (here all K_q; see :mod:`synthesis.passification_signed`).
    """

    valve: str
    spool: str
    spool_force: str
    spool_junction: str
    load_junction: str
    law: sympy.Expr
    source_value: sympy.Expr
    storage: StorageFunction
    supply: SupplyRate
    power_scaling: sympy.Expr
    rate: sympy.Expr
    dissipation: sympy.Expr
    flow: sympy.Expr
    K_q: sympy.Expr
    K_qbar: sympy.Expr
    K_t: sympy.Expr
    kt_fact: Nonnegative | None
    kt_reason: str
    K_sp: sympy.Expr
    transfer_function: sympy.Expr
    critical_gamma_v: sympy.Expr
    bandwidth: sympy.Expr
    critical_K_sp: sympy.Expr
    double_pole: sympy.Expr
    steady_z: sympy.Expr
    certificate: object
    robust_certificate: object
    system: System
    robust_system: System
    B: sympy.Expr
    A: sympy.Expr
    gamma_v: sympy.Expr
    g2: sympy.Expr
    epsilon: sympy.Expr
    x_v: sympy.Symbol
    xv_dot: sympy.Symbol
    p_spool: sympy.Symbol
    P_L: sympy.Symbol
    F_x: sympy.Symbol
    F_x_dot: sympy.Symbol
    P_L_dot: sympy.Symbol
    w_hat_dot: sympy.Symbol
    Delta: sympy.Symbol
    z: sympy.Symbol
    z_expr: sympy.Expr
    s: sympy.Symbol
    velocity: sympy.Expr
    derived: tuple = ()
    branch_gains: tuple = ()
    K_bar: sympy.Expr | None = None

    @property
    def holds(self) -> bool:
        """Whether the certificates hold (ideal, and robust when g₂ is not 0)."""
        robust = self.robust_certificate is None or self.robust_certificate.holds
        return bool(self.certificate.holds and robust)

    @property
    def measured(self) -> tuple:
        """The signals the law reads: x_v, ẋ_v, P_L, F_x and the estimate ŵ̇."""
        return (self.x_v, self.xv_dot, self.P_L, self.F_x, self.w_hat_dot)

    def expand(self, expr):
        """``expr`` with the model's derived parameters replaced by their definitions.

        (See the module's example: ``pv.expand(pv.K_q)`` gives C_d w √P_s/√ρ_h.)
        """
        sub = dict(self.derived)
        if not isinstance(expr, sympy.Basic):
            raise TypeError(f"expand() takes a sympy expression, found {type(expr).__name__}")
        for _ in range(len(sub) + 1):
            new = expr.xreplace(sub)
            if new == expr:
                break
            expr = new
        return expr

    def describe(self) -> str:
        """The derivation as text."""
        kt = self.kt_fact.reason if self.kt_fact else "NOT SHOWN: " + self.kt_reason
        head = (f"passified valve {self.valve} (spool {self.spool}, force {self.spool_force}, "
                f"load junction {self.load_junction})")
        design = (f"  K_sp = {self.K_sp}; critical gamma_v = {self.critical_gamma_v}, double "
                  f"pole {self.double_pole}, bandwidth {self.bandwidth}, "
                  f"K_sp = {self.critical_K_sp}")
        lines = [head,
                 f"  Q_L = {self.flow}",
                 f"  K_q = {self.K_q}",
                 f"  K_qbar = {self.K_qbar}",
                 f"  K_t = {self.K_t}",
                 f"  K_t >= 0: {kt}",
                 f"  z := {self.z_expr}",
                 f"  u = {self.law}",
                 f"  W_v = {self.storage.expr}",
                 f"  s = {self.supply.expr}   (command power scaling {self.power_scaling})",
                 f"  dW_v/dt = {self.rate}",
                 f"  x_v/(F_x - A P_L) = {self.transfer_function}",
                 design,
                 f"  steady state: z = {self.steady_z}",
                 "  ideal estimate: " + _verdict(self.certificate)]
        if self.robust_certificate is not None:
            lines.append("  with g2 >= sgn(z)*Delta: " + _verdict(self.robust_certificate))
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.describe()


def _verdict(res) -> str:
    if res.holds:
        return "passive (certificate rechecked)"
    if res.holds is False:
        value = res.counterexample.value
        return f"NOT passive: {res.reason}; counterexample dW/dt - s = {value:.4g}"
    return f"undecided: {res.reason}"


# -- structure ------------------------------------------------------------------------------
def _eq17(b, a, gv, eps, vel, xv, pl, fx, what, g_2):
    """Eq 17: u = -B xv_dot - A P_L - gamma_v B x_v + (eps/B)(w_hat_dot - g2 sgn z) + F_x."""
    z_expr = vel - (fx - a * pl) / b
    return (-b * vel - a * pl - gv * b * xv
            + (eps / b) * (what - g_2 * sympy.sign(z_expr)) + fx)


def _direct_tf(u_law, eps, xv, vel, pl, fx, what, a, lap, where):
    """x_v/(F_x - A P_L) from eps s^2 X = u(X, sX, W, sW); ``u_law`` without the g2 term."""
    big_x, big_w = sympy.Dummy("X"), sympy.Dummy("W")
    u_lin = sympy.expand(u_law.xreplace({fx: big_w + a * pl}))
    u_lin = u_lin.xreplace({xv: big_x, vel: lap * big_x, what: lap * big_w})
    if pl in u_lin.free_symbols:
        raise SynthesisError(f"{where}: internal error: the spool law does not depend on F_x "
                             "and P_L only through F_x - A*P_L")
    char = sympy.expand(eps * lap**2 * big_x - u_lin)
    return sympy.factor(sympy.cancel(-sympy.diff(char, big_w) / sympy.diff(char, big_x)))


def _branchwise(expr, fn):
    if isinstance(expr, sympy.Piecewise):
        return sympy.Piecewise(*[(fn(v), c) for v, c in expr.args])
    return fn(expr)


def passify_valve(graph: BondGraph, *, valve: str, B, A, gamma_v, g2=0,
                  command: str = "F_x", K_bar=None) -> PassifiedValve:
    """Derive and certify the passification of a valve (Theorem 1 of the first seed).

    Parameters
    ----------
    graph : BondGraph
        The model (see the module docstring for the structure it must have).
    valve : str, keyword-only
        The valve element (an ``MSf``, or an ``MR`` with a ``flow`` law in ``e``).
    B, A, gamma_v : sympy.Expr or str, keyword-only
        Damping, pressure-feedback gain and spring-rate parameter γ_v (1/s). A
        name that is a parameter of the model stands for it; another name
        becomes a new symbol with ``positive=True``; other strings are parsed as
        expressions over the model's parameters and these names. ``gamma_v``
        may also be ``"critical"``: γ_v = B/(4ε). All three must be positive.
    g2 : sympy.Expr or str, keyword-only
        The robustness gain g₂ (default 0); a new name gets ``nonnegative=True``.
    command : str, keyword-only
        Name of the valve command symbol F_x (its derivative is ``<command>_dot``).
    K_bar : sympy.Expr or str, keyword-only
        Reference gain K̄ > 0 of the storage's z-part (default: the larger branch
        gain). A law whose no-load gain depends on sgn(x_v), or any law when
        K_bar is given, is passified by :mod:`synthesis.passification_signed`.

    Returns
    -------
    PassifiedValve
        The derivation with both certificates (a
        :class:`~synthesis.passification_signed.SignedPassifiedValve` for a
        sign-dependent gain). A law that is not shown nonincreasing in P_L (K_t ≥ 0 not shown) is no error: the certificates
        then come back with ``holds`` False (a counterexample) or None.

    Raises
    ------
    SynthesisError
        A structural precondition fails (the message names the element), a
        gain is not positive, a name clashes with the model's, or (an internal
        error) the exact rate identity does not hold.

    Examples
    --------
    >>> from bondgraph import load_model
    >>> pv = passify_valve(load_model("servo_valve_ram"), valve="servo", B="B", A="A",
    ...                    gamma_v="critical")
    >>> pv.transfer_function
    4*m_s*(B + m_s*s)/(B*(B + 2*m_s*s)**2)
    """
    where = _where(graph)
    v = _valve_structure(graph, valve)
    el, detector, inertia, force = v["el"], v["detector"], v["inertia"], v["force"]
    params, flow, xv, pl = v["params"], v["flow"], v["xv"], v["pl"]

    # flow gains (Eq 4-7)
    no_load = sympy.piecewise_fold(flow.xreplace({pl: sympy.Integer(0)}))
    k_q = sympy.cancel(no_load / xv)
    if K_bar is not None or xv in k_q.free_symbols or k_q.has(sympy.Piecewise, sympy.sign):
        # a gain that depends on sgn(x_v) (single-rod cylinder): the generalised Theorem 1
        from .passification_signed import passify_signed_valve
        return passify_signed_valve(graph, valve=valve, B=B, A=A, gamma_v=gamma_v, g2=g2,
                                    command=command, K_bar=K_bar)
    if k_q.is_positive is not True:
        raise SynthesisError(f"{where}: {el.label}: the no-load flow gain K_q = {k_q} is not "
                             "shown positive (check the parameters' assumptions and the "
                             "bond orientation)")
    # gains, symbols and the spool equations
    names = dict(params)
    b = _resolve(graph, B, "the damping B", names)
    a = _resolve(graph, A, "the pressure-feedback gain A", names)
    spool = _spool_rows(graph, el, inertia, detector, force)
    gv, g_2 = _spring_and_g2(graph, b, a, spool[4], gamma_v, g2, names)
    taken = set(params) | {s.name for s in spool[0].states} | {
        s.name for s in spool[0].inputs} | {e.name for e in graph.elements} | set(names)
    taken -= {xv.name, pl.name}
    syms = tuple(_fresh(graph, n, taken) for n in (
        command, f"{xv.name}_dot", f"{command}_dot", f"{pl.name}_dot", "w_hat_dot", "Delta",
        "z", "s"))
    return _theorem1(graph, v, spool, flow, k_q, xv, spool[2], (b, a, gv, g_2), syms, command)


def _theorem1(graph: BondGraph, v: dict, spool: tuple, flow, k_q, xv, x, gains: tuple,
              syms: tuple, command: str) -> PassifiedValve:
    """Theorem 1 for the law ``flow`` with gain ``k_q``; ``x`` is the spool state, ``xv`` the
    law's symbol (both may carry a branch's sign assumption, as for a signed gain)."""
    where, el, pl, params = _where(graph), v["el"], v["pl"], v["params"]
    _, p, _, x_rhs, eps, c_u = spool          # x_rhs = p/eps (checked by _spool_rows)
    b, a, gv, g_2 = gains
    fx, vel, fxd, pld, what, delta, zs, lap = syms
    k_qbar = _branchwise(flow, lambda v: sympy.cancel(v / xv))
    k_t = _branchwise(flow, lambda v: sympy.cancel((k_q * xv - v) / pl))
    try:
        kt_fact = nonincreasing_fact(flow, pl)
        kt_reason = ""
    except SynthesisError as exc:
        kt_fact, kt_reason = None, str(exc)

    # Eq 17
    z_expr = vel - (fx - a * pl) / b
    u_law = _eq17(b, a, gv, eps, vel, xv, pl, fx, what, g_2)
    source_value = c_u * u_law

    # storage, supply, rate
    scale = k_q / a
    storage = StorageFunction(scale * (b * xv**2 / 2 + eps * z_expr**2 / (2 * gv)), "W_v")
    supply = SupplyRate((SupplyTerm("command", scale, fx, xv, command, xv.name),
                         SupplyTerm("load", -1, pl, flow, pl.name, "Q_L")))
    kt_pl2 = (k_q * xv - flow) * pl
    dissipation = k_q * b / (a * gv) * zs**2 + kt_pl2
    rate = (supply.expr - dissipation
            + k_q * eps / (a * b * gv) * sympy.Abs(zs) * (sympy.sign(zs) * delta - g_2))

    # the closed loop in the states (x_v, p, F_x, P_L); w_hat_dot = true + Delta
    true_dot = fxd - a * pld
    to_state = {vel: p / eps}
    u_cl = u_law.xreplace({what: true_dot + delta}).xreplace(to_state)
    states = (x, p, fx, pl)
    rhs_r = sympy.Matrix([x_rhs, u_cl, fxd, pld])
    robust_system = System(states, (fxd, pld, delta), rhs_r, parameters=tuple(params.values()))
    u_ideal = _eq17(b, a, gv, eps, vel, xv, pl, fx, true_dot, 0).xreplace(to_state)
    system = System(states, (fxd, pld), sympy.Matrix([x_rhs, u_ideal, fxd, pld]),
                    parameters=tuple(params.values()))
    rep_x = {xv: x}
    w_states = storage.expr.xreplace(to_state).xreplace(rep_x)
    s_states = supply.expr.xreplace(rep_x)

    # exact rate identity, in the coordinates (x_v, z, F_x, P_L)
    wdot = sum(sympy.diff(w_states, v) * f for v, f in zip(states, rhs_r))
    back = {p: eps * (zs + (fx - a * pl) / b)}
    target = rate.xreplace(rep_x)
    if not is_zero(wdot.xreplace(back) - target, use_simplify=False) and not is_zero(
            wdot.xreplace(back) - target):
        raise SynthesisError(f"{where}: internal error: the exact rate identity of W_v does not "
                             "hold along the closed loop; please report this")

    # certificates
    facts = [kt_fact] if kt_fact is not None else []
    facts = [Nonnegative(f.expr.xreplace(rep_x), f.reason) for f in facts]
    z_states = z_expr.xreplace(to_state).xreplace(rep_x)
    certificate = verify_passivity(system, StorageFunction(w_states, "W_v"), s_states,
                                   psi={zs: z_states}, assumptions=facts)
    robust = None
    if g_2 != 0:
        eq18 = Nonnegative(g_2 - sympy.sign(zs) * delta, "Eq 18: g2 >= sgn(z)*Delta")
        robust = verify_passivity(robust_system, StorageFunction(w_states, "W_v"), s_states,
                                  psi={zs: z_states}, assumptions=facts + [eq18])

    # Eq 21 directly, with γ_v a dummy (for the critical-damping solve)
    g_dummy = sympy.Dummy("gamma", positive=True)
    tf_g = _direct_tf(_eq17(b, a, g_dummy, eps, vel, xv, pl, fx, what, 0), eps,
                      xv, vel, pl, fx, what, a, lap, where)
    tf = sympy.factor(sympy.cancel(tf_g.xreplace({g_dummy: gv})))
    tf_direct = _direct_tf(_eq17(b, a, gv, eps, vel, xv, pl, fx, what, 0), eps, xv, vel, pl,
                           fx, what, a, lap, where)
    if sympy.cancel(tf - tf_direct) != 0:
        raise SynthesisError(f"{where}: internal error: Eq 21 depends on how gamma_v is given")
    # ... and through the state space (x_v, z) with input w = F_x - A P_L (bondgraph.linearize)
    w_in = sympy.Symbol("w", real=True)
    to_z = {p: eps * (zs + (fx - a * pl) / b)}
    zdot = (u_ideal / eps - true_dot / b).xreplace(to_z)
    rows = sympy.Matrix([x_rhs.xreplace(to_z), zdot]).xreplace({fx: w_in + a * pl})
    rows = rows.applyfunc(sympy.expand)
    jac_x, jac_u = rows.jacobian([x, zs]), rows.jacobian([w_in])
    affine = rows - jac_x * sympy.Matrix([x, zs]) - jac_u * sympy.Matrix([w_in])
    if (rows.free_symbols & {pl, fxd, pld}
            or (jac_x.free_symbols | jac_u.free_symbols) & {x, zs, w_in}
            or any(sympy.expand(v) != 0 for v in affine)):
        raise SynthesisError(f"{where}: internal error: the closed spool loop is not linear in "
                             "(x_v, z, F_x - A P_L)")
    lin = Linearization((x.name, zs.name), ("w",), (), sympy.ImmutableMatrix(jac_x),
                        sympy.ImmutableMatrix(jac_u), sympy.ImmutableMatrix(0, 2, []),
                        sympy.ImmutableMatrix(0, 1, []))
    tf_ss = transfer_function(lin, "w", x.name, s=lap)
    if sympy.cancel(tf_ss - tf) != 0:
        raise SynthesisError(f"{where}: internal error: the two derivations of Eq 21 disagree "
                             f"({tf} and {tf_ss})")

    # Eq 22, 43/44
    k_sp = sympy.cancel(1 / tf.xreplace({lap: 0}))
    den = sympy.fraction(sympy.cancel(tf_g))[1]
    c2, c1, c0 = sympy.Poly(den, lap).all_coeffs()
    sols = sympy.solve(c1**2 - 4 * c2 * c0, g_dummy)
    if len(sols) != 1:
        raise SynthesisError(f"{where}: internal error: the critical-damping condition has "
                             f"{len(sols)} solutions")
    gamma_crit = sympy.cancel(sols[0])
    double_pole = sympy.cancel((-c1 / (2 * c2)).xreplace({g_dummy: gamma_crit}))
    if sympy.cancel(den.xreplace({g_dummy: gamma_crit})
                    - c2 * (lap - double_pole)**2) != 0:
        raise SynthesisError(f"{where}: internal error: no double pole at critical damping")
    bandwidth = sympy.cancel(-double_pole)
    critical_k_sp = sympy.cancel(eps * bandwidth**2)
    steady = {vel: 0, fx: k_sp * xv + a * pl}
    steady_z = sympy.cancel(z_expr.xreplace(steady))

    derived = tuple((p_.symbol, p_.value.value) for p_ in graph.parameters
                    if p_.value is not None and p_.value.value.free_symbols)
    return PassifiedValve(
        valve=el.name, spool=v["inertia"].name, spool_force=v["force"].name,
        spool_junction=v["junction"],
        load_junction=v["load_junction"], law=u_law, source_value=source_value, storage=storage,
        supply=supply, power_scaling=scale, rate=rate, dissipation=dissipation, flow=flow,
        K_q=k_q, K_qbar=k_qbar, K_t=k_t, kt_fact=kt_fact, kt_reason=kt_reason, K_sp=k_sp,
        transfer_function=tf, critical_gamma_v=gamma_crit, bandwidth=bandwidth,
        critical_K_sp=critical_k_sp, double_pole=double_pole, steady_z=steady_z,
        certificate=certificate, robust_certificate=robust, system=system,
        robust_system=robust_system, B=b, A=a, gamma_v=gv, g2=g_2, epsilon=eps, x_v=xv,
        xv_dot=vel, p_spool=p, P_L=pl, F_x=fx, F_x_dot=fxd, P_L_dot=pld, w_hat_dot=what,
        Delta=delta, z=zs, z_expr=z_expr, s=lap, velocity=p / eps, derived=derived,
        branch_gains=(k_q, k_q), K_bar=k_q)
