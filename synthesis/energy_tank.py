"""Energy tank (flywheel) switching of a controller's port power, with sign proofs.

A controller that draws the port power

    P_c = Σ_i w_i F_i u_i + Σ_j e_j f_j

(weighted force–command terms, e.g. (γ_1/γ_3)F_a u_1 of pneumatic actuators,
and effort–flow terms, e.g. the desired force F̄_d on the flow −V_E1) is
connected to a fictitious flywheel M_f ẍ_f = T_f, storage ½M_f ẋ_f². The
procedure derives the switching law of the two modes and proves the sign of
the integrand P_c + T_f ẋ_f of the passivity bound:

* regular mode (ẋ_f ≥ f_o): the commands are applied and T_f is solved from
  P_c + T_f ẋ_f = 0, so T_f = −P_c/ẋ_f and the integrand is 0 (shown
  identically zero; ẋ_f ≥ f_o > 0 so ẋ_f ≠ 0);
* emergency mode (ẋ_f < f_o): the efforts are set to 0 and each command to
  u_i = −F_i; T_f = −P̂_c/f_o = Σ w_iF_i²/f_o is proved >= 0, and the integrand,
  shown equal to (ẋ_f/f_o − 1)Σ w_iF_i², is proved <= 0 from the mode's
  condition f_o − ẋ_f >= 0 (ẋ_f >= 0 is not needed).

The proofs use :mod:`synthesis.signs` only (assumptions of the symbols,
structure, declared facts). With the plant balance Ẇ_t = s_p + P_c (the applied
P_c) and W_t >= 0, W_tot = W_t + ½M_fẋ_f² gives
∫₀ᵗ s_p ≥ −W_t(0) − ½M_fẋ_f(0)², i.e. d₀² = ½M_fẋ_f(0)² beyond the plant's
own initial energy.

Structural preconditions (checked, :class:`~synthesis.errors.SynthesisError`):
every weight shown >= 0 (γ_1/γ_3 > 0; by assumptions or facts), f_o shown
> 0, M_f shown > 0; terms given as (weight, force, command) and (effort, flow).

:func:`amplification_split` is the human power amplification split of the
desired force and the supply rate (Eq 16, 17), with the balance that turns the
plant's power into s_p − F̄_dV_E1 − F̃_dV_E2 (Eq 26, 28) checked exactly.

Examples
--------
>>> import sympy
>>> w = sympy.Symbol("w", positive=True)
>>> F, u, e, f = sympy.symbols("F u e f", real=True)
>>> xf = sympy.Symbol("xdot_f", real=True)
>>> fo, mf = sympy.symbols("f_o M_f", positive=True)
>>> tank = energy_tank(command_terms=[(w, F, u)], power_terms=[(e, f)],
...                    flywheel_speed=xf, threshold=fo, inertia=mf)
>>> tank.emergency_torque
F**2*w/f_o
>>> sympy.factor(tank.emergency_integrand)
-F**2*w*(f_o - xdot_f)/f_o
>>> all(p.holds for p in tank.proofs)
True

References
----------
V. Durbha and P. Y. Li, "Passive bilateral tele-operation and human power
amplification with pneumatic actuators", ASME DSCC 2009: Eq 16, 17, 26, 28,
43–48; P. Y. Li and R. Horowitz, "Passive velocity field control of
mechanical manipulators", IEEE TRA 1999 (the flywheel).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import sympy

from ._convert import as_expr
from .errors import CertificateError, SynthesisError
from .signs import Nonnegative, as_fact, is_zero, prove_nonnegative, prove_nonpositive

__all__ = ["SignProof", "EnergyTank", "PowerAmplification", "energy_tank",
           "amplification_split"]


@dataclass(frozen=True)
class SignProof:
    """One proved statement about the tank: what, under which mode, and why.

    Attributes
    ----------
    statement : str
        E.g. ``"emergency: T_f >= 0"``.
    expr : sympy.Expr
        The expression the statement is about.
    holds : bool
        True (the procedure raises rather than return an unproved statement).
    reason : str
        The proof (from :mod:`synthesis.signs` or :func:`~synthesis.signs.is_zero`).
    """

    statement: str
    expr: sympy.Expr
    holds: bool
    reason: str

    def describe(self) -> str:
        """One line: statement, expression, reason."""
        return f"{self.statement}: {self.expr} — {self.reason}"

    def to_dict(self) -> dict:
        """JSON-serialisable form."""
        return {"statement": self.statement, "expr": str(self.expr), "holds": self.holds,
                "reason": self.reason}


@dataclass(frozen=True)
class EnergyTank:
    """The flywheel switching law of a controller, with the proofs of its integrand's sign.

    Attributes
    ----------
    flywheel_speed, threshold, inertia : sympy.Expr
        ẋ_f, f_o, M_f.
    port_power : sympy.Expr
        P_c with the commanded values.
    regular : sympy.Rel
        The regular-mode condition ẋ_f ≥ f_o.
    torque : sympy.Piecewise
        T_f (Eq 46–48).
    applied_commands : tuple of sympy.Piecewise
        Per command term: u_i in regular mode, −F_i in emergency.
    applied_efforts : tuple of sympy.Piecewise
        Per effort term: e_j in regular mode, 0 in emergency.
    applied_port_power : sympy.Piecewise
        P_c with the applied values.
    integrand : sympy.Piecewise
        P_c + T_f ẋ_f with the applied values (Eq 45).
    regular_torque, emergency_torque, regular_integrand, emergency_integrand : sympy.Expr
        The branches.
    storage : sympy.Expr
        ½M_f ẋ_f².
    proofs : tuple of SignProof
        Regular integrand = 0; emergency T_f >= 0; emergency integrand <= 0;
        storage >= 0; storage rate = T_f ẋ_f.
    initial_speed, initial_energy : sympy.Expr
        ẋ_f(0) and the plant's W_t(0).
    bound : sympy.Expr
        −W_t(0) − ½M_fẋ_f(0)², the lower bound of ∫₀ᵗ s_p.
    d0_squared : sympy.Expr
        ½M_fẋ_f(0)².
    facts : tuple of Nonnegative
        The declared facts used.
    """

    flywheel_speed: sympy.Expr
    threshold: sympy.Expr
    inertia: sympy.Expr
    port_power: sympy.Expr
    regular: sympy.Basic
    torque: sympy.Expr
    applied_commands: tuple
    applied_efforts: tuple
    applied_port_power: sympy.Expr
    integrand: sympy.Expr
    regular_torque: sympy.Expr
    emergency_torque: sympy.Expr
    regular_integrand: sympy.Expr
    emergency_integrand: sympy.Expr
    storage: sympy.Expr
    proofs: tuple
    initial_speed: sympy.Expr
    initial_energy: sympy.Expr
    bound: sympy.Expr
    d0_squared: sympy.Expr
    facts: tuple = ()

    def describe(self) -> str:
        """The switching law and the proofs as text."""
        lines = [f"energy tank: flywheel {self.inertia}*{self.flywheel_speed}'' = T_f, "
                 f"storage {self.storage}",
                 f"  P_c = {self.port_power}",
                 f"  T_f = {self.torque}"]
        lines += [f"  applied command {i}: {c}" for i, c in enumerate(self.applied_commands)]
        lines += [f"  applied effort {j}: {e}" for j, e in enumerate(self.applied_efforts)]
        lines += ["  " + p.describe() for p in self.proofs]
        lines.append(f"  integral of s_p >= {self.bound}  (d0^2 = {self.d0_squared}, "
                     "given W_t >= 0 and W_t' = s_p + P_c)")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        out = {k: str(getattr(self, k)) for k in (
            "flywheel_speed", "threshold", "inertia", "port_power", "regular", "torque",
            "applied_port_power", "integrand", "regular_torque", "emergency_torque",
            "regular_integrand", "emergency_integrand", "storage", "initial_speed",
            "initial_energy", "bound", "d0_squared")}
        out["applied_commands"] = [str(c) for c in self.applied_commands]
        out["applied_efforts"] = [str(e) for e in self.applied_efforts]
        out["proofs"] = [p.to_dict() for p in self.proofs]
        out["facts"] = [str(f) for f in self.facts]
        return out


@dataclass(frozen=True)
class PowerAmplification:
    """The split of the amplified human force and the supply rate (Eq 16, 17).

    Attributes
    ----------
    F_des, F_bar_d, F_tilde_d : sympy.Expr
        ηF_h, η_1F_h, (η − η_1)F_h.
    supply_rate : sympy.Expr
        s_p = ((η_1+1)F_h + F_em)ẋ_m + ((η−η_1)F_h + F_es)ẋ_s.
    port_power : sympy.Expr
        The plant's non-actuator power of Eq 26,
        (F_h+F_em+F_des)ẋ_m + F_esẋ_s + F_des(ẋ_v − ẋ_m).
    power_terms : tuple
        ((F̄_d, −V_E1), (F̃_d, −V_E2)) with V_E1 = ẋ_m − ẋ_v, V_E2 = ẋ_s − ẋ_v:
        the effort–flow terms of the controller's port power for :func:`energy_tank`.
    verification : str
        The identities checked exactly.
    """

    F_des: sympy.Expr
    F_bar_d: sympy.Expr
    F_tilde_d: sympy.Expr
    supply_rate: sympy.Expr
    port_power: sympy.Expr
    power_terms: tuple
    verification: str

    def describe(self) -> str:
        """The split as text."""
        return "\n".join([f"F_des = {self.F_des} = {self.F_bar_d} + {self.F_tilde_d}",
                          f"s_p = {self.supply_rate}", f"verified: {self.verification}"])

    def to_dict(self) -> dict:
        """JSON-serialisable form."""
        return {"F_des": str(self.F_des), "F_bar_d": str(self.F_bar_d),
                "F_tilde_d": str(self.F_tilde_d), "supply_rate": str(self.supply_rate),
                "port_power": str(self.port_power),
                "power_terms": [[str(e), str(f)] for e, f in self.power_terms],
                "verification": self.verification}


def _expr(name: str, value) -> sympy.Expr:
    try:
        return as_expr(value)
    except TypeError as exc:
        raise SynthesisError(f"{name}: {exc}; pass a sympy expression or a number") from exc


def _terms(name: str, terms, size: int, labels: str) -> list[tuple]:
    out = []
    for k, t in enumerate(terms):
        if not isinstance(t, (tuple, list)) or len(t) != size:
            raise SynthesisError(f"{name}[{k}] = {t!r} is not a {labels} tuple; pass one "
                                 f"{labels} per term")
        out.append(tuple(_expr(f"{name}[{k}]", x) for x in t))
    return out


def _proved(statement: str, expr, reason: str | None) -> SignProof:
    if reason is None:
        raise SynthesisError(f"energy tank: {statement} is not shown for {expr}; declare "
                             "the missing sign facts (facts=...) or assumptions")
    return SignProof(statement, expr, True, reason)


def energy_tank(*, command_terms: Sequence, power_terms: Sequence = (), flywheel_speed,
                threshold, inertia, facts: Iterable = (), initial_speed=None,
                initial_energy=None) -> EnergyTank:
    """Derive the flywheel switching law and prove the sign of its integrand.

    Parameters
    ----------
    command_terms : sequence of (weight, force, command)
        The weighted terms w_i F_i u_i of P_c (e.g. (γ_1/γ_3, F_a, u_1)); each
        weight must be shown >= 0.
    power_terms : sequence of (effort, flow), optional
        The terms e_j f_j of P_c (e.g. (F̄_d, −V_E1)); the efforts are the
        commanded values set to 0 in emergency mode.
    flywheel_speed : sympy.Expr
        ẋ_f.
    threshold : sympy.Expr
        f_o, shown > 0.
    inertia : sympy.Expr
        M_f, shown > 0.
    facts : iterable, optional
        Declared facts (:func:`synthesis.signs.as_fact`), e.g. ``Gt(w, 0)``.
    initial_speed, initial_energy : sympy.Expr, optional
        ẋ_f(0) and W_t(0) for the bound (defaults: symbols ``<ẋ_f>_0`` real and
        ``W_0`` nonnegative).

    Returns
    -------
    EnergyTank

    Raises
    ------
    SynthesisError
        A malformed term, a weight not shown positive (>= 0), f_o or M_f not
        shown > 0, or a sign that is not shown.

    Examples
    --------
    >>> import sympy
    >>> g1, g3, fo, mf = sympy.symbols("gamma_1 gamma_3 f_o M_f", positive=True)
    >>> Fa, u1, xf = sympy.symbols("F_a u_1 xdot_f", real=True)
    >>> t = energy_tank(command_terms=[(g1/g3, Fa, u1)], flywheel_speed=xf,
    ...                 threshold=fo, inertia=mf)
    >>> t.torque
    Piecewise((-F_a*gamma_1*u_1/(gamma_3*xdot_f), f_o <= xdot_f),
              (F_a**2*gamma_1/(f_o*gamma_3), True))
    >>> t.d0_squared
    M_f*xdot_f_0**2/2
    """
    facts = [as_fact(f) for f in facts]
    cterms = _terms("command_terms", command_terms, 3, "(weight, force, command)")
    pterms = _terms("power_terms", power_terms, 2, "(effort, flow)")
    xf = _expr("flywheel_speed", flywheel_speed)
    fo = _expr("threshold", threshold)
    mf = _expr("inertia", inertia)
    problems = []
    if not cterms:
        problems.append("no command terms; expected at least one (weight, force, command)")
    for k, (w, _, _) in enumerate(cterms):
        if prove_nonnegative(w, facts) is None:
            problems.append(f"the weight {w} of command term {k} is not shown positive "
                            "(>= 0 is needed, e.g. gamma_1/gamma_3 > 0); declare it by "
                            "assumptions or a fact")
    for name, val in (("threshold f_o", fo), ("inertia M_f", mf)):
        if not (val.is_positive or (prove_nonnegative(val, facts) is not None
                                    and val.is_nonzero)):
            problems.append(f"the {name} = {val} is not shown > 0; give it a positive "
                            "symbol or number")
    if problems:
        raise SynthesisError("energy_tank: " + "; ".join(problems))

    command_power = sum((w * F * u for w, F, u in cterms), sympy.Integer(0))
    effort_power = sum((e * f for e, f in pterms), sympy.Integer(0))
    p_c = command_power + effort_power
    regular = sympy.Ge(xf, fo)

    # Regular mode: T_f from P_c + T_f ẋ_f = 0.
    T = sympy.Dummy("T_f")
    sols = sympy.solve(sympy.Eq(p_c + T * xf, 0), T)
    if len(sols) != 1:
        raise CertificateError("T_f is not uniquely solvable (internal error)")
    T_reg = sols[0]
    I_reg = p_c + T_reg * xf
    if not is_zero(I_reg):
        raise CertificateError("regular-mode integrand is not zero (internal error)")
    proofs = [SignProof("regular mode (xdot_f >= f_o): P_c + T_f*xdot_f = 0", I_reg, True,
                        f"T_f = -P_c/{xf} solved from the integrand; the integrand cancels "
                        f"identically ({xf} >= {fo} > 0, so {xf} != 0)")]

    # Emergency mode: efforts 0, commands −F; T_f = −P̂_c/f_o (g = 1/f_o).
    p_em = sum((w * F * (-F) for w, F, _ in cterms), sympy.Integer(0))
    T_em = sympy.expand(-p_em / fo)
    I_em = p_em + T_em * xf
    S = sum((w * F**2 for w, F, _ in cterms), sympy.Integer(0))
    factored = (xf / fo - 1) * S
    if not is_zero(I_em - factored):
        raise CertificateError("emergency integrand differs from (xf/f_o - 1)*S (internal "
                               "error)")
    mode_fact = Nonnegative(fo - xf, f"emergency mode: {xf} < {fo}")
    proofs.append(_proved("emergency mode: T_f >= 0 (the flywheel is refilled)", T_em,
                          prove_nonnegative(T_em, facts)))
    proofs.append(_proved("emergency mode (xdot_f < f_o): P_c + T_f*xdot_f <= 0", factored,
                          prove_nonpositive(factored, facts + [mode_fact])))
    storage = mf * xf**2 / 2
    proofs.append(_proved("flywheel storage >= 0", storage, prove_nonnegative(storage, facts)))
    accel = sympy.Dummy("xddot_f")
    rate = sympy.diff(storage, xf) * accel
    if not is_zero(rate.xreplace({accel: T / mf}) - T * xf):
        raise CertificateError("flywheel storage rate is not T_f*xdot_f (internal error)")
    proofs.append(SignProof("flywheel storage rate = T_f*xdot_f (M_f xddot_f = T_f)",
                            T * xf, True,
                            "d/dt(M_f xdot_f**2/2) = M_f xdot_f xddot_f = T_f xdot_f, exactly"))

    pw = sympy.Piecewise
    applied_commands = tuple(pw((u, regular), (-F, True)) for _, F, u in cterms)
    applied_efforts = tuple(pw((e, regular), (sympy.Integer(0), True)) for e, _ in pterms)
    x0 = (_expr("initial_speed", initial_speed) if initial_speed is not None
          else sympy.Symbol(f"{xf}_0", real=True))
    w0 = (_expr("initial_energy", initial_energy) if initial_energy is not None
          else sympy.Symbol("W_0", nonnegative=True))
    d0 = mf * x0**2 / 2
    return EnergyTank(
        flywheel_speed=xf, threshold=fo, inertia=mf, port_power=p_c, regular=regular,
        torque=pw((T_reg, regular), (T_em, True)), applied_commands=applied_commands,
        applied_efforts=applied_efforts, applied_port_power=pw((p_c, regular), (p_em, True)),
        integrand=pw((sympy.Integer(0), regular), (factored, True)),
        regular_torque=T_reg, emergency_torque=T_em, regular_integrand=sympy.Integer(0),
        emergency_integrand=factored, storage=storage, proofs=tuple(proofs),
        initial_speed=x0, initial_energy=w0, bound=-w0 - d0, d0_squared=d0,
        facts=tuple(facts))


def amplification_split(*, F_h, eta, eta_1, F_em, F_es, x_m_dot, x_s_dot,
                        x_v_dot) -> PowerAmplification:
    """Split the amplified human force and form the supply rate (Eq 16, 17).

    F_des = ηF_h = F̄_d + F̃_d with F̄_d = η_1F_h (applied on the master side)
    and F̃_d = (η − η_1)F_h (slave side). The supply rate s_p is the power of
    the human and environment forces plus the split desired force at the master
    and slave velocities; the identity
    (F_h+F_em+F_des)ẋ_m + F_esẋ_s + F_des(ẋ_v − ẋ_m) = s_p − F̄_dV_E1 − F̃_dV_E2
    (Eq 26 → 28) is checked exactly.

    Examples
    --------
    >>> import sympy
    >>> Fh, Fem, Fes, eta, eta1, xm, xs, xv = sympy.symbols(
    ...     "F_h F_em F_es eta eta_1 xdot_m xdot_s xdot_v", real=True)
    >>> a = amplification_split(F_h=Fh, eta=eta, eta_1=eta1, F_em=Fem, F_es=Fes,
    ...                         x_m_dot=xm, x_s_dot=xs, x_v_dot=xv)
    >>> a.F_tilde_d
    F_h*(eta - eta_1)
    """
    Fh, eta, eta1, Fem, Fes, xm, xs, xv = (_expr(n, x) for n, x in (
        ("F_h", F_h), ("eta", eta), ("eta_1", eta_1), ("F_em", F_em), ("F_es", F_es),
        ("x_m_dot", x_m_dot), ("x_s_dot", x_s_dot), ("x_v_dot", x_v_dot)))
    F_des = eta * Fh
    F_bar = eta1 * Fh
    F_tilde = (eta - eta1) * Fh
    VE1, VE2 = xm - xv, xs - xv
    port = (Fh + Fem + F_des) * xm + Fes * xs + F_des * (xv - xm)
    s_p = (Fh + Fem + F_bar) * xm + (Fes + F_tilde) * xs
    checks = [is_zero(F_bar + F_tilde - F_des),
              is_zero(port - (s_p - F_bar * VE1 - F_tilde * VE2))]
    if not all(checks):
        raise CertificateError("the power split failed its exact check (internal error)")
    s_p = sympy.collect(sympy.expand(s_p), [xm, xs])
    how = ("F_bar_d + F_tilde_d = F_des; Eq 26 port power = s_p - F_bar_d V_E1 - "
           "F_tilde_d V_E2 (Eq 28), exactly")
    return PowerAmplification(F_des, F_bar, F_tilde, s_p, port,
                              ((F_bar, -VE1), (F_tilde, -VE2)), how)
