"""An implicit actuator equilibrium x̄ (F_a(x̄, m) = 0) and the chain-rule term it cancels.

The storage of a pneumatic actuator is W_sp = H_a(x, m) − H_a(x̄(m), m) with
x̄ the equilibrium position, F_a(x̄, m) = 0 (pneumatic seed Eq 9–12). Its rate
along the plant is

    dW_sp/dt = −F_a ẋ + Σ_i (μ_i(x) − μ_i(x̄)) ṁ_i
               + (∂H_a/∂x)(x̄, m) · Σ_i (∂x̄/∂m_i) ṁ_i,

μ_i = ∂H_a/∂m_i. When x̄ has no closed form (an adiabatic chamber law: powers
with real exponents) the last term is not removed by substituting x̄. It is
removed here *on the constraint*: :func:`implicit_equilibrium` solves
F_a(x̄, m) = 0 in closed form for one gas content m_j — through the chamber's
pressure force e_j = ±(the terms of F_a in m_j), a positive symbol, which the
chamber law inverts where solving for x̄ is not possible — substitutes it
into the factor (∂H_a/∂x)(x̄, m), computed from the storage H_a (not from
F_a), and rewrites it exactly to 0. So dW_sp/dt = −F_a ẋ + Σ(μ_i(x) − μ_i(x̄))ṁ_i
holds for every x̄ with F_a(x̄, m) = 0 (x̄ a regular root: ∂x̄/∂m finite,
i.e. K_t(x̄) ≠ 0, which the caller states).

Structural preconditions: F_a is a sum in which the terms containing m_j
contain no other gas content; inside them every sum of unknown sign is either
a function of x̄ (a chamber volume, taken as an independent positive symbol:
the identity is then proved for all its positive values, so in particular at
x̄) or of parameters only (a positive symbol by a change of variable, e.g.
γ − 1 = D, γ = D + 1). The rewriting uses sympy's assumption-aware
``expand_power_base``/``powdenest``/``powsimp`` (no ``force``) and
:func:`synthesis.signs.is_zero`. The positivity it needs is returned in
:attr:`ImplicitEquilibrium.domain`. Nothing is sampled: a real exponent
cannot be checked at points.

Examples
--------
Two adiabatic chambers (pressure P_i = c (m_i/V_i)^κ), the piston at x̄:

>>> import sympy
>>> x, xb = sympy.symbols("x xbar", real=True)
>>> m1, m2, c, k, L1, L2, Pa = sympy.symbols("m1 m2 c kappa L1 L2 P_a", positive=True)
>>> H = c*m1*(m1/(L1 + x))**(k - 1)/(k - 1) + c*m2*(m2/(L2 - x))**(k - 1)/(k - 1) + Pa*x
>>> ie = implicit_equilibrium(H, -sympy.diff(H, x), x, (m1, m2), xb)
>>> ie.holds, ie.solved_for
(True, m1)
>>> ie.recheck()
True

References
----------
V. Durbha and P. Y. Li, "Passive bilateral tele-operation and human power
amplification with pneumatic actuators", ASME DSCC 2009: Eq 9–12 (as corrected
in ``SEED_MATH.md``, "Paper 002"). The implicit function theorem gives
∂x̄/∂m_i = −(∂F_a/∂m_i)/(∂F_a/∂x) at x̄.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import sympy

from ._convert import as_expr
from .errors import SynthesisError
from .signs import is_zero

__all__ = ["ImplicitEquilibrium", "implicit_equilibrium", "power_normal_form"]


def power_normal_form(expr) -> sympy.Expr:
    """Combine powers exactly under the symbols' assumptions and cancel each exponent.

    ``expand_power_base``, ``powdenest`` and ``powsimp`` without ``force``: a
    rewriting such as (a b)^c = a^c b^c is applied only where sympy knows the
    bases are positive.

    Examples
    --------
    >>> import sympy
    >>> a, k = sympy.symbols("a kappa", positive=True)
    >>> power_normal_form(((a**(k + 1))**(1/(k + 1))) - a)
    0
    """
    expr = sympy.powdenest(sympy.expand_power_base(as_expr(expr)))
    expr = sympy.powsimp(expr)
    return expr.replace(lambda p: p.is_Pow, lambda p: sympy.Pow(p.base, sympy.cancel(p.exp)))


@dataclass(frozen=True)
class ImplicitEquilibrium:
    """(∂H_a/∂x)(x̄, m) = 0 on F_a(x̄, m) = 0, shown by solving the constraint for a gas content.

    Attributes
    ----------
    xbar : sympy.Symbol
        The equilibrium position (the exact root; not a closed form).
    constraint : sympy.Expr
        F_a(x̄, m).
    chain_factor : sympy.Expr
        (∂H_a/∂x)(x̄, m), from the storage: the factor of the x̄(m) chain-rule term.
    solved_for : sympy.Symbol or None
        The gas content m_j the constraint is solved for.
    pressure : sympy.Symbol or None
        e_j > 0, the chamber's pressure force: sign·(terms of F_a in m_j).
    chamber_force : sympy.Expr or None
        sign·(terms of F_a in m_j), in the domain symbols (= e_j on the solution).
    solution : sympy.Expr or None
        m_j in terms of e_j, the domain symbols and the parameters.
    pressure_value : sympy.Expr or None
        What e_j equals on the constraint: −sign·(the other terms of F_a).
    substitution : tuple of (sympy.Expr, sympy.Expr)
        Domain rewriting: a sum → a positive symbol, or a parameter → a positive symbol + const.
    domain : tuple of str
        The positivity the proof uses (stated by the caller).
    residual : sympy.Expr
        The chain factor on the constraint after the rewriting: 0 when shown.
    holds : bool
    reason : str
        Why it is not shown (empty when it holds).
    """

    xbar: sympy.Symbol
    constraint: sympy.Expr
    chain_factor: sympy.Expr
    solved_for: sympy.Symbol | None
    pressure: sympy.Symbol | None
    chamber_force: sympy.Expr | None
    solution: sympy.Expr | None
    pressure_value: sympy.Expr | None
    substitution: tuple
    domain: tuple[str, ...]
    residual: sympy.Expr
    holds: bool
    reason: str = ""

    def recheck(self) -> bool:
        """Re-verify exactly: the solution inverts the chamber force, the chain factor vanishes."""
        if self.solution is None:
            return False
        inv = power_normal_form(self.chamber_force.xreplace({self.solved_for: self.solution})
                                - self.pressure)
        return bool(is_zero(inv) and is_zero(_on_constraint(self)))

    def describe(self) -> str:
        """Text: the constraint, the solve, the domain and the verdict."""
        if not self.holds:
            return f"implicit equilibrium {self.xbar}: not shown: {self.reason}"
        return "\n".join([
            f"implicit equilibrium {self.xbar}: F_a({self.xbar}, m) = 0 solved for "
            f"{self.solved_for} = {self.solution} (e = {self.pressure_value} on the constraint); "
            f"dH_a/dx at {self.xbar} rewrites exactly to 0",
            *(["  with " + ", ".join(f"{v} = {k}" if not k.is_Symbol else f"{k} = {v}"
                                     for k, v in self.substitution)] if self.substitution else []),
            *[f"  domain: {d}" for d in self.domain]])

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"xbar": str(self.xbar), "constraint": str(self.constraint),
                "solved_for": str(self.solved_for), "solution": str(self.solution),
                "pressure_value": str(self.pressure_value), "domain": list(self.domain),
                "holds": self.holds, "reason": self.reason}


def _on_constraint(ie: ImplicitEquilibrium) -> sympy.Expr:
    """The chain factor with m_j = solution, rewritten, then e_j = its value on the constraint."""
    factor = _apply(ie.chain_factor, ie.substitution).xreplace({ie.solved_for: ie.solution})
    return power_normal_form(factor).xreplace({ie.pressure: ie.pressure_value})


def _apply(expr, substitution) -> sympy.Expr:
    """Sums first (volumes), then parameter changes of variable."""
    expr = expr.xreplace({k: v for k, v in substitution if not k.is_Symbol})
    return expr.xreplace({k: v for k, v in substitution if k.is_Symbol})


def _domain(term, gas, xbar, states):
    """The positivity substitution for the sums of unknown sign in ``term``, or a reason."""
    adds = sorted({s for s in sympy.preorder_traversal(term) if isinstance(s, sympy.Add)
                   and not s.has(*gas) and s.is_positive is not True}, key=sympy.default_sort_key)
    sub, text = [], []
    for k, s in enumerate(adds):
        d = sympy.Dummy(f"D{k}", positive=True)
        if s.free_symbols & states:
            return None, None, (f"the sum {s} in the chamber force depends on "
                                f"{s.free_symbols & states}")
        if s.has(xbar):
            sub.append((s, d))
            text.append(f"{s} > 0 (taken as an independent positive symbol)")
            continue
        p = min(s.free_symbols, key=sympy.default_sort_key)
        sol = sympy.solve(s - d, p)
        if len(sol) != 1:
            return None, None, f"the parameter sum {s} is not linear in {p}"
        sub.append((p, sol[0]))
        text.append(f"{s} > 0")
    return tuple(sub), tuple(text), ""


def implicit_equilibrium(storage, force, position, gas, xbar) -> ImplicitEquilibrium:
    """Show (∂H_a/∂x)(x̄, m) = 0 wherever F_a(x̄, m) = 0, without a closed form for x̄.

    Parameters
    ----------
    storage : sympy.Expr
        H_a(x, m), with −∂H_a/∂x = F_a.
    force : sympy.Expr
        F_a(x, m).
    position : sympy.Symbol
        x.
    gas : sequence of sympy.Symbol
        The gas contents m_i.
    xbar : sympy.Symbol
        The symbol for the exact root x̄.

    Returns
    -------
    ImplicitEquilibrium
        ``holds`` True with the solve and the domain, or False with the reason
        for each gas content tried.

    Raises
    ------
    SynthesisError
        When the force does not depend on the position and a gas content, or
        ``xbar`` already occurs in it.
    """
    H, F, x = as_expr(storage), as_expr(force), position
    gas = tuple(gas)
    if not (F.has(x) and any(F.has(m) for m in gas)) or F.has(xbar):
        raise SynthesisError(f"implicit_equilibrium: the force {F} must depend on the position "
                             f"{x} and on the gas contents {gas}, and not on xbar {xbar}; "
                             "pass F_a(x, m) and a fresh symbol for xbar")
    Fy = F.xreplace({x: xbar})
    factor = sympy.diff(H, x).xreplace({x: xbar})
    states = set(gas) | {x}
    e = sympy.Dummy("e", positive=True)
    reasons = []
    for mj in gas:
        term = sympy.Add(*[t for t in sympy.Add.make_args(Fy) if t.has(mj)])
        rest = Fy - term
        if term.has(*[m for m in gas if m != mj]):
            reasons.append(f"{mj}: its terms of F_a contain other gas contents")
            continue
        sub, domain, why = _domain(term, gas, xbar, states - {mj})
        if sub is None:
            reasons.append(f"{mj}: {why}")
            continue
        M = sympy.Dummy("M", positive=True)
        for sign in (1, -1):
            chamber = _apply(sign * term, sub)
            try:
                sols = sympy.solve(chamber.xreplace({mj: M}) - e, M, check=False,
                                   simplify=False)
            except NotImplementedError:
                sols = []
            sols = [r for r in sols if r.is_positive is True]
            if len(sols) != 1:
                continue
            ie = ImplicitEquilibrium(
                xbar, Fy, factor, mj, e, chamber, sols[0], _apply(-sign * rest, sub), sub,
                domain + (f"{sympy.simplify(sign * term)} > 0 at {xbar} (the chamber's "
                          "pressure force)", f"{mj} > 0 (the solve's only positive root)"),
                sympy.Integer(0), True)
            residual = sympy.cancel(_on_constraint(ie))
            if ie.recheck():
                return replace(ie, residual=residual)
            reasons.append(f"{mj}: the constraint solved for {mj} does not rewrite "
                           f"dH_a/dx at {xbar} to 0 (left {residual})")
        if not any(r.startswith(f"{mj}:") for r in reasons):
            reasons.append(f"{mj}: no unique positive closed-form solution of the constraint")
    return ImplicitEquilibrium(xbar, Fy, factor, None, None, None, None, None, (), (),
                               factor, False, "; ".join(reasons))
