"""The closed-loop energy balance of a shape controller with an energy tank, as a certificate.

After the ``passive_decomposition``, ``shape_backstepping`` and
``shape_energy_tank`` steps (:mod:`synthesis.shape_steps`), the closed loop —
plant bodies, actuators (chambers and valves), the controller's virtual
inertia M_v and its flywheel M_f — has the storage

    W = Σ_bodies H_I + ½M_v ẋ_v² + Σ_actuators W_sp + ½M_f ẋ_f²,
    W_sp = H_a(x, m) − H_a(x̄(m), m)          (Eq 9–11, F_a(x̄, m) = 0),

and :func:`tank_certificate` proves, mode by mode, the balance

    dW/dt = s_mode + (P̂_c + T_f ẋ_f),   P̂_c + T_f ẋ_f = 0 (regular) or <= 0 (emergency),

so that ∫₀ᵗ s_mode dt ≥ W(t) − W(0) ≥ −W(0): the closed loop is passive with
respect to the supply the controller actually applies — the amplified s_p of
Eq 17 in regular mode (ẋ_f ≥ f_o), and s_p with the desired forces
F̄_d = F̃_d = 0 (no amplification, Eq 48) in emergency mode. The paper states
∫ s_p ≥ −W_t(0) − ½M_fẋ_f(0)² for the amplified s_p throughout; in
emergency mode the amplification is switched off, so the supply it bounds
is the un-amplified one (a precision, not a contradiction).

What is checked, exactly (:func:`synthesis.signs.is_zero` / ``simplify``):

1. per actuator and valve branch (plant variables): −∂H_a/∂x = F_a, x̄
   cancels F_a, and Σ_i (μ_i(x) − μ_i(x̄))Ψ_i = F_a γ_1 — so, by the chain
   rule (the x̄(m) term carries the factor (∂H_a/∂x)(x̄, m) = −F_a(x̄, m) = 0),
   dW_sp/dt = F_a(−ẋ + γ_1 u) along the plant (Eq 12). A closed-form x̄ is
   substituted; an implicit one (no closed form: the controller evaluates it
   by Newton steps) is the exact root of F_a(x̄, m) = 0, and the factor is
   rewritten to 0 on the constraint solved in closed form for one gas content
   (:func:`synthesis.implicit_equilibrium.implicit_equilibrium`);
2. per tank mode (the law's symbols): the body power Σ v·(sources + F_a),
   the virtual body's ẋ_v M_v ẍ_v, Σ dW_sp/dt with the applied valve command
   u = û_1/γ_3 + ẋ_v/γ_1 (Eq 27, 48) and the flywheel's T_f ẋ_f sum to
   s_mode + P̂_c + T_f ẋ_f;
3. the sign of P̂_c + T_f ẋ_f in each mode — the tank's own proofs
   (:func:`synthesis.energy_tank.energy_tank`).

Stated, not proved (listed in :attr:`TankCertificate.stated`): γ_1/γ_3 > 0
(the tank's weights), W_sp ≥ 0 (W_sp(x̄) = 0, ∂W_sp/∂x = −F_a,
∂²W_sp/∂x² = K_t: it holds where K_t > 0 between x and x̄), the valve branch
of the law equals the plant's (sgn(ũ + ẋ_v) = sgn u, i.e. γ_3 > 0). For an
implicit x̄ also the positivity the constraint's solve uses (chamber volume and
pressure force at x̄, γ − 1 > 0), K_t(x̄) > 0, and that the controller's x̄ is
the N-th Newton iterate: the balance is exact at the root, the numeric storage
and γ_1 the controller evaluates are approximate by the Newton residual
F_a(x̄_N, m). When the constraint cannot be solved and shown, item 1 fails by
F_a(x̄_N)·(∂x̄/∂m)Ψu and the certificate is *not shown*
(:attr:`TankCertificate.holds` is None) with that defect named.

Examples
--------
The certificate is built by the pipeline; the pneumatic teleoperator's law
carries one (``bondsynth synthesize`` prints it):

>>> from synthesis.tank_certificate import TankCertificate
>>> [f for f in TankCertificate.__dataclass_fields__][:4]
['storage', 'supply', 'modes', 'checks']

References
----------
V. Durbha and P. Y. Li, "Passive bilateral tele-operation and human power
amplification with pneumatic actuators", ASME DSCC 2009: Eq 9–12, 17, 26–28,
43–48 (as corrected in ``SEED_MATH.md``, "Paper 002").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import sympy

from .errors import SynthesisError
from .implicit_equilibrium import implicit_equilibrium
from .signs import is_zero
from .supply import StorageFunction, SupplyRate

__all__ = ["TankMode", "TankCertificate", "tank_certificate"]


@dataclass(frozen=True)
class TankMode:
    """One mode of the tank: its condition, applied supply and the balance's remainder.

    Attributes
    ----------
    name : str
        ``"regular"`` or ``"emergency"``.
    condition : sympy.Expr
        ẋ_f ≥ f_o, or its negation.
    supply : sympy.Expr
        The supply the controller applies in this mode.
    balance : sympy.Expr
        dW/dt − s_mode − (P̂_c + T_f ẋ_f), assembled from the parts; 0 when checked.
    integrand : sympy.Expr
        P̂_c + T_f ẋ_f with T_f expanded (the tank's proof gives its sign).
    sign : str
        ``"= 0"`` or ``"<= 0"``: what the tank proved about the integrand.
    """

    name: str
    condition: sympy.Expr
    supply: sympy.Expr
    balance: sympy.Expr
    integrand: sympy.Expr
    sign: str

    def to_dict(self) -> dict[str, str]:
        """JSON-serialisable form."""
        return {"name": self.name, "condition": str(self.condition), "supply": str(self.supply),
                "integrand": str(self.integrand), "sign": self.sign}


@dataclass(frozen=True)
class TankCertificate:
    """dW/dt = s_mode + (P̂_c + T_f ẋ_f) with the remainder's sign per mode, checked.

    Attributes
    ----------
    storage : StorageFunction
        W in plant states and controller states.
    supply : SupplyRate
        The declared (regular-mode) supply s_p.
    modes : tuple of TankMode
    checks : tuple of str
        What was verified, one line each.
    stated : tuple of str
        What the certificate assumes without proof.
    defects : tuple of str
        Why it is not shown (empty when it holds).
    actuator_identities : tuple of sympy.Expr
        Σ(μ_i(x) − μ_i(x̄))Ψ_i − F_a γ_1 per actuator and branch, and for an implicit x̄
        (∂H_a/∂x)(x̄, m) on the solved constraint (0 when checked).
    equilibria : tuple of ImplicitEquilibrium
        One per actuator whose x̄ is implicit (Newton steps in the controller).
    """

    storage: StorageFunction
    supply: SupplyRate
    modes: tuple[TankMode, ...]
    checks: tuple[str, ...]
    stated: tuple[str, ...]
    defects: tuple[str, ...]
    actuator_identities: tuple = ()
    equilibria: tuple = ()

    @property
    def holds(self) -> bool | None:
        """True when every check passed and nothing is approximate; None when not shown."""
        return None if self.defects else True

    def recheck(self) -> bool | None:
        """Re-verify each mode's balance and each actuator identity exactly."""
        if self.defects:
            return None
        ok = all(is_zero(m.balance) for m in self.modes) and all(
            is_zero(e) for e in self.actuator_identities) and all(
            ie.recheck() for ie in self.equilibria)
        return bool(ok)

    def describe(self) -> str:
        """Text: storage, each mode's supply and remainder, the checks and what is stated."""
        status = "holds" if self.holds else "NOT SHOWN"
        lines = [f"closed-loop energy balance with an energy tank (Eq 9-12, 26-28, 43-48): "
                 f"{status}",
                 f"  storage W = {self.storage.expr}"]
        for m in self.modes:
            lines.append(f"  {m.name} mode ({m.condition}): dW/dt = s + I, I {m.sign}")
            lines.append(f"    s = {m.supply}")
            lines.append(f"    I = {m.integrand}")
        lines += [f"  checked: {c}" for c in self.checks]
        lines += [f"  stated, not proved: {s}" for s in self.stated]
        lines += [f"  not shown: {d}" for d in self.defects]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"kind": "energy_tank_balance", "storage": str(self.storage.expr),
                "supply": str(self.supply.expr), "modes": [m.to_dict() for m in self.modes],
                "checks": list(self.checks), "stated": list(self.stated),
                "defects": list(self.defects),
                "equilibria": [ie.to_dict() for ie in self.equilibria]}

    def _repr_latex_(self) -> str:
        """Jupyter's LaTeX rendering: :meth:`to_latex` as display math."""
        return "$$" + self.to_latex() + "$$"

    def to_latex(self) -> str:
        """The storage and each mode's balance as a LaTeX ``aligned`` block."""
        rows = [rf"W &= {sympy.latex(self.storage.expr)}"]
        for m in self.modes:
            sign = m.sign.replace("<=", "\\le")
            rows.append(rf"\dot W &= {sympy.latex(m.supply)} + I,\quad I {sign}"
                        rf"\quad ({sympy.latex(m.condition)})")
        return "\\begin{aligned}\n" + " \\\\\n".join(rows) + "\n\\end{aligned}"


def _branch(expr, mode: int):
    """The mode's branch of a two-branch Piecewise (regular first), else ``expr``."""
    if isinstance(expr, sympy.Piecewise) and len(expr.args) == 2:
        return expr.args[mode].expr
    return expr


def _plant_body_power(b, dec) -> sympy.Expr:
    """Σ v·(rate of momentum) of the master and slave, actuator forces as measured symbols."""
    total = sympy.Integer(0)
    for k, name in ((0, dec.bodies[0]), (1, dec.bodies[2])):
        el = b.graph.element(name)
        p = next(x for x in b.eqs.states if x.name == el.state_name(""))
        rhs = b.eqs.rhs[list(b.eqs.states).index(p)]
        force = (rhs - dec.actuator_exprs[k]).xreplace(b.mapping) + dec.actuator_forces[k]
        total += dec.velocities[2 * k] * force
    return total


def _actuator_checks(act, checks: list, defects: list, stated: list, equilibria: list) -> list:
    """Item 1 of the module docstring for one actuator; returns the identities (per branch)."""
    pos, gas = act.position_state, act.gas_states
    same = {c: pos for c in act.position_copies if c != pos}
    F = act.force_expr.xreplace(same)
    if not is_zero(sympy.diff(act.storage, pos) + F):
        raise SynthesisError(f"internal error: -dH_a/dx != F_a for '{act.force_output}'")
    out = []
    if act.equilibrium is None:
        if not act.equilibrium_steps:
            defects.append(f"'{act.force_output}': no x-bar (neither a closed form nor Newton "
                           "steps)")
            return []
        xbar, n = act.equilibrium_steps[-1][0], len(act.equilibrium_steps)
        ie = implicit_equilibrium(act.storage.xreplace(same), F, pos, gas, xbar)
        equilibria.append(ie)
        if not ie.holds:
            defects.append(f"'{act.force_output}': x-bar by Newton steps (no closed form) and "
                           f"dH_a/dx(x-bar, m) = 0 on F_a(x-bar, m) = 0 not shown ({ie.reason}), "
                           "so dW_sp/dt = F_a(-xdot + gamma_1 u) holds only up to "
                           "F_a(x-bar_N)*(d x-bar/dm)*Psi*u")
            return []
        out.append(ie.residual)
        how = (f"x-bar = {xbar} implicit (the exact root of F_a(x-bar, m) = 0, evaluated by {n} "
               f"Newton steps in the controller): the constraint solved for {ie.solved_for} "
               "in closed form rewrites dH_a/dx at x-bar exactly to 0, so the x-bar(m) "
               "chain-rule term vanishes")
        stated.append(f"'{act.force_output}': the domain of the implicit x-bar: "
                      + "; ".join(ie.domain) + f"; x-bar a regular root (K_t({xbar}) > 0, so "
                      "d x-bar/dm = (dF_a/dm)/K_t is finite)")
        stated.append(f"'{act.force_output}': the controller's {xbar} is the {n}-th Newton "
                      "iterate, not the root: the numeric storage W_sp and gamma_1 it evaluates "
                      "are approximate by the Newton residual r = F_a(x-bar_N, m) (W_sp off by "
                      "about r^2/(2 K_t), gamma_1 by about (dmu/dx)(r/K_t) Psi / F_a); the "
                      "balance is exact at the root")
    else:
        xbar = act.equilibrium
        how = "F_a(x-bar, m) = 0 (closed form)"
    mu = [sympy.diff(act.storage, s) for s in gas]
    for branch, (row, g1) in enumerate(zip(act.psi, act.gamma_1)):
        ident = sympy.Add(*[(m_ - m_.xreplace({pos: xbar})) * p for m_, p in zip(mu, row)]) \
            - F * g1
        if not is_zero(ident, use_simplify=False):
            raise SynthesisError(f"internal error: sum (mu(x) - mu(xbar)) Psi != F_a gamma_1 "
                                 f"for '{act.force_output}', branch {branch}")
        out.append(ident)
    checks.append(f"'{act.force_output}': -dH_a/dx = F_a, {how}, "
                  "sum_i (mu_i(x) - mu_i(x-bar)) Psi_i = F_a gamma_1 on both valve branches, so "
                  "dW_sp/dt = F_a(-xdot + gamma_1 u) along the plant (Eq 12)")
    return out


def tank_certificate(b, dec, bs, tk, *, flywheel_speed, torque, applied_u1, applied_fdes,
                     virtual_rate) -> TankCertificate:
    """Build and check the closed loop's energy balance (see the module docstring).

    Parameters
    ----------
    b : synthesis.pipeline._Build
        The pipeline state after the tank step's definitions.
    dec, bs, tk : ShapeDecomposition, ShapeBackstepping, EnergyTank
        The three steps' results.
    flywheel_speed, torque : sympy.Symbol
        ẋ_f and the symbol of T_f.
    applied_u1 : sequence of sympy.Symbol
        The applied û_1 symbols (defined by the tank step).
    applied_fdes : sympy.Symbol
        The applied F̂_des symbol.
    virtual_rate : sympy.Expr
        ẍ_v of the controller's virtual body (with F̂_des).

    Returns
    -------
    TankCertificate

    Raises
    ------
    SynthesisError
        When an identity that must hold by construction fails (an internal error).
    """
    checks, defects, extra, equilibria = [], [], [], []
    identities = []
    for act in bs.actuators:
        identities += _actuator_checks(act, checks, defects, extra, equilibria)
    v_m, v_v, v_s = dec.velocities
    amp = dec.amplification
    M_v = dec.virtual_inertia
    body_power = _plant_body_power(b, dec)
    supply = sympy.expand(amp.supply_rate.xreplace(b.mapping))
    definitions = {d.symbol: d.expr for d in b.definitions}
    expand_syms = set(dec.V_E) | set(dec.F_d) | {dec.F_des} | set(tk.weights)
    xf, T = flywheel_speed, torque

    def expanded(expr):
        for _ in range(4):
            expr = expr.xreplace({s: definitions[s] for s in expand_syms if s in definitions})
        return expr

    modes = []
    for mode, name in ((0, "regular"), (1, "emergency")):
        u1 = {s: _branch(definitions[s], mode) for s in applied_u1}
        fdes = _branch(definitions[applied_fdes], mode)
        efforts = [_branch(e, mode) for e in tk.tank.applied_efforts]
        act_power = sympy.Integer(0)
        for k, act in enumerate(bs.actuators):
            c = bs.commands[k][0]
            u = b.commands[c].expr.xreplace(u1)
            v = act.velocity.xreplace(b.mapping)
            Fa = dec.actuator_forces[k]
            act_power += -Fa * v + Fa * bs.gamma_1[k] * u
        virtual = M_v * v_v * virtual_rate.xreplace({applied_fdes: fdes})
        dW = body_power + virtual + act_power + xf * T
        s_mode = supply if mode == 0 else sympy.expand(
            supply - (amp.F_bar_d * v_m + amp.F_tilde_d * v_s).xreplace(b.mapping))
        p_c = sympy.Add(*[w * F * u1[s] for w, (F, s) in
                          zip(tk.weights, zip(dec.actuator_forces, applied_u1))])
        p_c += sympy.Add(*[e * (-v_e) for e, v_e in zip(efforts, dec.V_E)])
        balance = expanded(dW - s_mode - p_c - T * xf)
        balance = balance.xreplace({w: g1 / g3 for w, g1, g3 in
                                    zip(tk.weights, bs.gamma_1, bs.gamma_3)})
        if not is_zero(balance):
            raise SynthesisError(f"internal error: the {name}-mode energy balance leaves "
                                 f"{sympy.simplify(balance)}")
        integrand = (tk.tank.regular_integrand if mode == 0 else tk.tank.emergency_integrand)
        modes.append(TankMode(name, tk.tank.regular if mode == 0 else sympy.Not(tk.tank.regular),
                              s_mode, balance, integrand, "= 0" if mode == 0 else "<= 0"))
    checks.append("per mode: body power + virtual body + sum dW_sp/dt (applied valve command "
                  "u = u1^/gamma_3 + xdot_v/gamma_1) + T_f xdot_f = s_mode + P_c^ + T_f xdot_f, "
                  "exactly; the remainder's sign: the tank's proofs (Eq 46-48)")
    storage = _storage(b, dec, bs, tk)
    stated = ("gamma_1/gamma_3 > 0 for each actuator (the tank's weights; SEED_MATH Eq 13 [N])",
              "W_sp >= 0: W_sp(x-bar) = 0, dW_sp/dx = -F_a, d2W_sp/dx2 = K_t > 0 between x and "
              "x-bar (the chambers' tangent stiffness)",
              "the law's valve branch sgn(u~ + xdot_v) is the plant's sgn(u) (gamma_3 > 0)",
              *extra)
    return TankCertificate(StorageFunction(storage, "W"), SupplyRate.of(supply), tuple(modes),
                           tuple(checks), stated, tuple(defects), tuple(identities),
                           tuple(equilibria))


def _storage(b, dec, bs, tk) -> sympy.Expr:
    """W in plant states (bodies, chambers) and controller states (x_v', x_f')."""
    total = sympy.Integer(0)
    for name in (dec.bodies[0], dec.bodies[2]):
        total += b.graph.element(name).energy.value
    total += dec.virtual_inertia * dec.velocities[1] ** 2 / 2
    for act in bs.actuators:
        xbar = act.equilibrium if act.equilibrium is not None else act.equilibrium_steps[-1][0]
        total += act.storage - act.storage.xreplace({act.position_state: xbar})
    total += tk.tank.storage
    return total
