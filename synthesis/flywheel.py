"""The intrinsically passive controller with a fictitious flywheel (Li & Krishnaswamy, §5.2–5.3).

A two-port controller commands an effort F_m at a *master* port (velocity
v_m, power scaling c_m) and an effort F_s at a *slave* port (velocity v_s,
scaling c_s). The slave command is a given law (the coordination law)

    F_s = k_E E + k_m v_m + k_s v_s + b,

linear in the coordination error E and the velocities plus an affine remainder
b (a load feed-forward, free of E, v_m, v_s), and the error moves with the
port velocities, Ė = a_m v_m + a_s v_s. The affine power c_s b v_s is not a
function of ψ and would make the controller non-passive; it is routed through a
fictitious flywheel of inertia M_f and speed ḟ: with ψ = [E, v_m, v_s, ḟ],
storage W_c = ½γ E² + ½M_f ḟ² and

    [γĖ ; c_m F_m ; c_s F_s ; M_f f̈] = Ω ψ,   so   Ẇ_c + Σ c_i F_i v_i = ψᵀΩψ,

:func:`flywheel_controller` constructs Ω (the master command and the
flywheel dynamics are its rows) and solves Ω + Ωᵀ = 0 for the free gains:

* row E is γ[0, a_m, a_s, 0] (the kinematics of the error);
* the slave row is c_s[k_E, k_m, k_s, b/v̄], v̄ the saturated flywheel speed;
* the flywheel takes the affine power and charges it to the master in
  proportion to the kinematics at Ė = 0: Ω(f, s) = −c_s b/v̄,
  Ω(m, f) = −Ω(f, m) = c_s b a_m/(a_s v̄), so M_f f̈ = −(c_s b/(a_s v̄)) Ė;
* the master row is minus the master column (skew by construction);
* the remaining conditions of Ω + Ωᵀ = 0 — (E, s): γ a_s + c_s k_E = 0 and the
  slave diagonal c_s k_s = 0 — are solved for ``free_gains``; with
  ``allow_dissipation=True`` a slave diagonal that is proven ≤ 0 is accepted
  (ψᵀΩψ = Ω(s, s) v_s² ≤ 0).

Then the controller is lossless (dissipative) w.r.t. the supply
−Σ c_i F_i v_i for every v̄ ≠ 0, so the saturation v̄ = ḟ if |ḟ| > f₀ else
sgn(ḟ)f₀ (sgn 0 := +1) keeps the commands bounded without affecting passivity.
With v̄ = ḟ the slave row is the given law and d/dt(½M_fḟ²) = κ_f Ė with
κ_f = −c_s b/a_s, so the flywheel never slows below f₀ while E decays if
½M_f(ḟ(0)² − f₀²) > sup|κ_f| |E(0)| (:meth:`FlywheelController.minimal_initial_speed`).

Structural preconditions (a :class:`SynthesisError` names what is wrong):
exactly two ports, the master without a law and the slave with one; Ė linear
in the two port velocities with coefficients free of ψ and a_s ≠ 0; the slave
law linear in (E, v_m, v_s) with coefficients free of ψ and without ḟ or v̄;
the free gains determined uniquely. Nothing here knows about valves: the
pipeline maps the plant onto the ports.

Examples
--------
>>> import sympy
>>> E, w, v, f, fb, P = sympy.symbols("E w v f fbar P", real=True)
>>> g, k, m, f0, lam = sympy.symbols("gamma k M_f f_0 lambda", positive=True)
>>> hand = ControllerPort("tau", sympy.Symbol("tau", real=True), w, 1, None)
>>> tool = ControllerPort("u", sympy.Symbol("u", real=True), v, 1, P + lam*E + k*w)
>>> fc = flywheel_controller(error=E, error_rate=w - v, ports=[hand, tool], master="tau",
...                          slave="u", storage_gain=g, flywheel_inertia=m, flywheel_speed=f,
...                          saturated_speed=fb, threshold=f0, free_gains=[lam])
>>> fc.gains
{lambda: gamma}
>>> fc.omega[3, :]
Matrix([[0, P/fbar, -P/fbar, 0]])
>>> fc.master_command, fc.flywheel_power_coefficient, fc.lossless
(-E*gamma - P*f/fbar - k*v, P, True)

References
----------
P. Y. Li and K. Krishnaswamy, "Passive bilateral teleoperation of a hydraulic
actuator using an electrohydraulic passive valve", Int. J. Fluid Power 5(2),
2004: Eq 24–31 (ideal control, Ω₂, saturation, λ), Eq 34–35 (W_c, Ω),
Eq 36–38 (flywheel energy, initialisation), Eq 41 (haptic property); with the
corrections of the project's SEED_MATH (ρA/K_q scaling, v̄ and λ restored,
A_p in Eq 36/37, q̇ in Eq 41).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import sympy

from ._convert import as_expr
from .errors import SynthesisError
from .signs import is_zero, prove_nonpositive
from .skew import skew_conditions, solve_skew_conditions

__all__ = ["ControllerPort", "FlywheelController", "HapticDynamics", "flywheel_controller"]

# rows/columns of Ω
_E, _M, _S, _F = 0, 1, 2, 3


def _ser(x) -> str:
    return str(x)


@dataclass(frozen=True)
class ControllerPort:
    """One power port of the controller: power ``scaling * command * velocity``.

    Attributes
    ----------
    name : str
        The port's name (used in messages and to select master and slave).
    command : sympy.Symbol
        The effort the controller outputs at the port.
    velocity : sympy.Symbol
        The conjugate flow at the port.
    scaling : sympy.Expr
        c_i, the port's power scaling (numbers are converted).
    law : sympy.Expr or None
        A given law for the command (the slave's coordination law), or None
        for the command the procedure constructs (the master).
    """

    name: str
    command: sympy.Symbol
    velocity: sympy.Symbol
    scaling: Any = 1
    law: Any = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise SynthesisError(f"ControllerPort: name must be a non-empty str, found "
                                 f"{self.name!r}")
        for what in ("command", "velocity"):
            if not isinstance(getattr(self, what), sympy.Symbol):
                raise SynthesisError(f"ControllerPort '{self.name}': {what} must be a "
                                     f"sympy.Symbol, found {getattr(self, what)!r}")
        object.__setattr__(self, "scaling", as_expr(self.scaling))
        if self.law is not None:
            object.__setattr__(self, "law", as_expr(self.law))
        if is_zero(self.scaling, use_simplify=False):
            raise SynthesisError(f"ControllerPort '{self.name}': the power scaling is 0; "
                                 "give the nonzero c_i of the port power c_i*command*velocity")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (expressions as strings)."""
        return {"name": self.name, "command": _ser(self.command), "velocity": _ser(self.velocity),
                "scaling": _ser(self.scaling),
                "law": None if self.law is None else _ser(self.law)}


@dataclass(frozen=True)
class HapticDynamics:
    """The master's closed loop at E = 0, v̄ = ḟ, coordinated: ``inertia * v̇_m = rhs``.

    Attributes
    ----------
    velocity, acceleration : sympy.Symbol
        The master velocity v_m and the symbol used for its derivative.
    inertia : sympy.Expr
        The master inertia.
    command : sympy.Expr
        The force of the master command on the master (its bond's sign
        applied) under coordinated motion (v_s = −a_m v_m/a_s) with the load
        substitution applied.
    damping : sympy.Expr
        b with ``command = −b v_m + force``.
    force : sympy.Expr
        The part of the command free of v_m (the reflected load).
    operator_force : sympy.Expr
        The external (operator) effort added to the command.
    rhs : sympy.Expr
        ``command + operator_force``.
    """

    velocity: sympy.Symbol
    acceleration: sympy.Symbol
    inertia: sympy.Expr
    command: sympy.Expr
    damping: sympy.Expr
    force: sympy.Expr
    operator_force: sympy.Expr
    rhs: sympy.Expr

    @property
    def equation(self) -> sympy.Eq:
        """``inertia * acceleration = rhs`` as a sympy equation."""
        return sympy.Eq(self.inertia * self.acceleration, self.rhs, evaluate=False)

    def describe(self) -> str:
        """The haptic dynamics as text."""
        return (f"haptic dynamics: {self.inertia}*{self.acceleration} = "
                f"-({self.damping})*{self.velocity} + ({self.force}) + {self.operator_force}")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (expressions as strings)."""
        return {k: _ser(getattr(self, k)) for k in
                ("velocity", "acceleration", "inertia", "command", "damping", "force",
                 "operator_force", "rhs")}


@dataclass(frozen=True)
class FlywheelController:
    """The result of :func:`flywheel_controller`.

    Attributes
    ----------
    psi : tuple of sympy.Symbol
        [E, v_m, v_s, ḟ].
    omega : sympy.ImmutableMatrix
        Ω with the solved gains: ``[γĖ ; c_m F_m ; c_s F_s ; M_f f̈] = Ω ψ``.
    gains : dict
        The free gains solved from Ω + Ωᵀ = 0 (empty when none were free).
    conditions : tuple of (str, str, sympy.Expr)
        The entries of Ω + Ωᵀ that were not zero before solving, named by ψ.
    error, flywheel_speed, saturated_speed : sympy.Symbol
        E, ḟ and v̄.
    error_rate : sympy.Expr
        Ė (with the gains).
    master, slave : ControllerPort
        The ports.
    master_coefficient, slave_coefficient : sympy.Expr
        a_m, a_s of Ė = a_m v_m + a_s v_s.
    affine : sympy.Expr
        b, the remainder of the slave law free of E, v_m, v_s.
    storage_gain, flywheel_inertia, threshold : sympy.Expr
        γ, M_f, f₀.
    master_command, slave_command : sympy.Expr
        F_m and F_s in ψ and v̄.
    static_master_command, static_slave_command : sympy.Expr
        The same with v̄ = ḟ (the slave's equals the given law).
    coordinated_master_command : sympy.Expr
        F_m at E = 0 and v̄ = ḟ (the first seed's Eq 27).
    flywheel_dynamics : sympy.Expr
        M_f f̈ = Ω(f, :) ψ.
    saturation : sympy.Piecewise
        v̄ = ḟ if |ḟ| > f₀, else sgn(ḟ) f₀ with sgn(0) := +1.
    storage : sympy.Expr
        W_c = ½γE² + ½M_f ḟ².
    port_power : sympy.Expr
        Σ c_i F_i v_i (the controller's supply is its negative).
    identity : sympy.Expr
        ψᵀΩψ simplified: 0 (lossless) or Ω(s, s) v_s² (dissipative).
    slave_damping : sympy.Expr
        Ω(s, s) (0 in the lossless case).
    dissipation_reason : str
        Why Ω(s, s) <= 0 (empty when it is 0).
    flywheel_power_coefficient : sympy.Expr
        κ_f with d/dt(½M_fḟ²) = κ_f Ė when v̄ = ḟ; κ_f = −c_s b/a_s.
    checks : tuple of str
        The identities verified exactly during the construction.
    """

    psi: tuple
    omega: sympy.ImmutableMatrix
    gains: dict
    conditions: tuple
    error: sympy.Symbol
    error_rate: sympy.Expr
    master: ControllerPort
    slave: ControllerPort
    master_coefficient: sympy.Expr
    slave_coefficient: sympy.Expr
    affine: sympy.Expr
    storage_gain: sympy.Expr
    flywheel_inertia: sympy.Expr
    flywheel_speed: sympy.Symbol
    saturated_speed: sympy.Symbol
    threshold: sympy.Expr
    master_command: sympy.Expr
    slave_command: sympy.Expr
    static_master_command: sympy.Expr
    static_slave_command: sympy.Expr
    coordinated_master_command: sympy.Expr
    flywheel_dynamics: sympy.Expr
    saturation: sympy.Piecewise
    storage: sympy.Expr
    port_power: sympy.Expr
    identity: sympy.Expr
    slave_damping: sympy.Expr
    dissipation_reason: str
    flywheel_power_coefficient: sympy.Expr
    checks: tuple = field(default=())

    @property
    def lossless(self) -> bool:
        """Ω is skew-symmetric: Ẇ_c + Σ c_i F_i v_i = 0 for every ψ and v̄."""
        return self.identity == 0

    @property
    def flywheel_acceleration(self) -> sympy.Expr:
        """f̈ = Ω(f, :) ψ / M_f."""
        return self.flywheel_dynamics / self.flywheel_inertia

    def kappa_bound(self, *, upper: Mapping | None = None,
                    lower: Mapping | None = None) -> sympy.Expr:
        """sup |κ_f| given |s| <= upper[s] and |s| >= lower[s] > 0 for the symbols bounded.

        κ_f must be a product of powers; a bounded symbol may appear only as a
        base with a numeric exponent (positive: ``upper``, negative: ``lower``).
        Symbols not bounded are taken as constants.

        Raises
        ------
        SynthesisError
            A bounded symbol inside a sum or a function, or a power without the
            bound it needs.

        Examples
        --------
        >>> import sympy
        >>> E, w, v, f, fb, P = sympy.symbols("E w v f fbar P", real=True)
        >>> g, m, f0, c, Pb = sympy.symbols("gamma M_f f_0 c Pbar", positive=True)
        >>> fc = flywheel_controller(error=E, error_rate=w - c*v, ports=[
        ...     ControllerPort("m", sympy.Symbol("F_m"), w),
        ...     ControllerPort("s", sympy.Symbol("F_s"), v, 1, P + g*c*E)], master="m",
        ...     slave="s", storage_gain=g, flywheel_inertia=m, flywheel_speed=f,
        ...     saturated_speed=fb, threshold=f0)
        >>> fc.flywheel_power_coefficient, fc.kappa_bound(upper={P: Pb}, lower={c: 2})
        (P/c, Pbar/2)
        """
        upper = dict(upper or {})
        lower = dict(lower or {})
        bounded = set(upper) | set(lower)
        kappa = sympy.factor(self.flywheel_power_coefficient)
        where = f"flywheel power coefficient kappa_f = {kappa}"
        out = sympy.Integer(1)
        for factor in sympy.Mul.make_args(kappa):
            base, exp = factor.as_base_exp()
            if not base.free_symbols & bounded:
                out *= sympy.Abs(factor)
                continue
            if not (isinstance(base, sympy.Symbol) and exp.is_number and exp.is_real):
                raise SynthesisError(
                    f"{where}: the factor {factor} contains a bounded symbol but is not a "
                    "numeric power of it; give the bound of this factor's magnitude directly "
                    "(bound a new symbol standing for it)")
            if exp > 0:
                if base not in upper:
                    raise SynthesisError(f"{where}: the factor {factor} needs an upper bound "
                                         f"of |{base}|; add it to upper=")
                out *= as_expr(upper[base]) ** exp
            else:
                if base not in lower:
                    raise SynthesisError(f"{where}: the factor {factor} needs a positive lower "
                                         f"bound of |{base}|; add it to lower=")
                out *= as_expr(lower[base]) ** exp
        return out

    def minimal_initial_speed(self, *, error0, upper: Mapping | None = None,
                              lower: Mapping | None = None) -> sympy.Expr:
        """The ḟ(0) with ½M_f(ḟ(0)² − f₀²) = sup|κ_f| |E(0)|; start strictly above it.

        (Corrected Eq 37 of the first seed: A A_p P̄ |E(0)|/a.) ``upper`` and
        ``lower`` as in :meth:`kappa_bound`.
        """
        bound = self.kappa_bound(upper=upper, lower=lower) * sympy.Abs(as_expr(error0))
        return sympy.sqrt(self.threshold ** 2 + 2 * bound / self.flywheel_inertia)

    def haptic_dynamics(self, *, load: Mapping, inertia, operator_force,
                        acceleration: sympy.Symbol | None = None,
                        command_sign: int = 1) -> HapticDynamics:
        """The master dynamics ``inertia * v̇_m = ±F_m + operator_force`` under coordination.

        ``command_sign`` is the sign with which the master command acts on the
        master (−1 when its bond points into the command's source).

        F_m is taken at E = 0, v̄ = ḟ and coordinated motion v_s = −a_m v_m/a_s,
        then ``load`` (a mapping symbol → expression, e.g. the load in terms of
        the environment force) is substituted. ``acceleration`` defaults to
        the symbol ``<v_m>_dot``.
        """
        for k in load:
            if not isinstance(k, sympy.Symbol):
                raise SynthesisError(f"haptic_dynamics: load keys must be sympy Symbols, "
                                     f"found {k!r}")
        vm, vs = self.master.velocity, self.slave.velocity
        coordinated = -self.master_coefficient * vm / self.slave_coefficient
        cmd = command_sign * self.coordinated_master_command.xreplace({vs: coordinated})
        cmd = sympy.cancel(cmd.xreplace({k: as_expr(v) for k, v in load.items()}))
        damping = sympy.factor(-sympy.diff(cmd, vm))
        force = sympy.factor(cmd.xreplace({vm: 0}))
        if not is_zero(cmd - (-damping * vm + force)):
            raise SynthesisError(f"haptic_dynamics: the coordinated master command {cmd} is not "
                                 f"linear in {vm} after the load substitution {dict(load)}")
        acc = acceleration if acceleration is not None else sympy.Symbol(f"{vm.name}_dot",
                                                                          real=True)
        op = as_expr(operator_force)
        return HapticDynamics(velocity=vm, acceleration=acc, inertia=as_expr(inertia),
                              command=cmd, damping=damping, force=force, operator_force=op,
                              rhs=-damping * vm + force + op)

    def describe(self) -> str:
        """The controller as text."""
        names = [str(s) for s in self.psi]
        lines = [f"flywheel controller: psi = [{', '.join(names)}], "
                 f"W_c = {self.storage}",
                 f"  d{self.error}/dt = {self.error_rate}"]
        heads = (f"{self.storage_gain}*d{self.error}/dt",
                 f"({self.master.scaling})*{self.master.command}",
                 f"({self.slave.scaling})*{self.slave.command}",
                 f"{self.flywheel_inertia}*d{self.flywheel_speed}/dt")
        for i, head in enumerate(heads):
            lines.append(f"  {head} = {list(self.omega[i, :])} . psi")
        for (r, c, v) in self.conditions:
            lines.append(f"  skew condition ({r}, {c}): {v} = 0")
        for k, v in self.gains.items():
            lines.append(f"  gain {k} = {v}")
        lines += [f"  {self.master.command} = {self.master_command}",
                  f"  {self.slave.command} = {self.slave_command}",
                  f"  with vbar = fdot: {self.master.command} = {self.static_master_command}, "
                  f"{self.slave.command} = {self.static_slave_command}",
                  f"  at E = 0: {self.master.command} = {self.coordinated_master_command}",
                  f"  M_f*fddot = {self.flywheel_dynamics}",
                  f"  {self.saturated_speed} = {self.saturation}",
                  f"  d/dt(M_f*fdot^2/2) = ({self.flywheel_power_coefficient})*dE/dt "
                  "when vbar = fdot",
                  f"  dW_c/dt + port power = psi^T Omega psi = {self.identity}"
                  + ("  (lossless)" if self.lossless else
                     f"  (dissipative: {self.dissipation_reason})")]
        lines += [f"  verified: {c}" for c in self.checks]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.describe()

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (expressions as strings)."""
        return {
            "psi": [_ser(s) for s in self.psi],
            "omega": [[_ser(x) for x in row] for row in self.omega.tolist()],
            "gains": {_ser(k): _ser(v) for k, v in self.gains.items()},
            "conditions": [[r, c, _ser(v)] for r, c, v in self.conditions],
            "error": _ser(self.error), "error_rate": _ser(self.error_rate),
            "master": self.master.to_dict(), "slave": self.slave.to_dict(),
            "master_coefficient": _ser(self.master_coefficient),
            "slave_coefficient": _ser(self.slave_coefficient),
            "affine": _ser(self.affine), "storage_gain": _ser(self.storage_gain),
            "flywheel_inertia": _ser(self.flywheel_inertia),
            "flywheel_speed": _ser(self.flywheel_speed),
            "saturated_speed": _ser(self.saturated_speed), "threshold": _ser(self.threshold),
            "master_command": _ser(self.master_command),
            "slave_command": _ser(self.slave_command),
            "static_master_command": _ser(self.static_master_command),
            "static_slave_command": _ser(self.static_slave_command),
            "coordinated_master_command": _ser(self.coordinated_master_command),
            "flywheel_dynamics": _ser(self.flywheel_dynamics),
            "saturation": _ser(self.saturation), "storage": _ser(self.storage),
            "port_power": _ser(self.port_power), "identity": _ser(self.identity),
            "lossless": self.lossless, "slave_damping": _ser(self.slave_damping),
            "dissipation_reason": self.dissipation_reason,
            "flywheel_power_coefficient": _ser(self.flywheel_power_coefficient),
            "checks": list(self.checks),
        }


# -- the procedure --------------------------------------------------------------------------
def _linear(expr: sympy.Expr, variables: Sequence[sympy.Symbol]):
    """(coefficients, remainder, problems) of ``expr = Σ a_i x_i + r`` with a_i, r free of x."""
    xs = set(variables)
    coeffs, problems = [], []
    for x in variables:
        a = sympy.cancel(sympy.diff(expr, x))
        if a.free_symbols & xs:
            problems.append(f"its coefficient of {x}, {a}, depends on "
                            f"{', '.join(sorted(map(str, a.free_symbols & xs)))}")
        coeffs.append(a)
    rem = sympy.cancel(expr.xreplace({x: 0 for x in variables}))
    if not problems and not is_zero(expr - sum(a * x for a, x in zip(coeffs, variables)) - rem):
        problems.append("it is not of the form sum(a_i*x_i) + r")
    return coeffs, rem, problems


def _symbol(value, what: str, problems: list) -> sympy.Symbol | None:
    if not isinstance(value, sympy.Symbol):
        problems.append(f"{what} must be a sympy.Symbol, found {value!r}")
        return None
    return value


def flywheel_controller(*, error, error_rate, ports: Sequence[ControllerPort], master: str,
                        slave: str, storage_gain, flywheel_inertia, flywheel_speed,
                        saturated_speed, threshold, free_gains: Sequence = (),
                        allow_dissipation: bool = False) -> FlywheelController:
    """Construct the passive two-port controller with a fictitious flywheel (see the module).

    Parameters
    ----------
    error : sympy.Symbol, keyword-only
        The coordination error E.
    error_rate : sympy.Expr, keyword-only
        Ė = a_m v_m + a_s v_s, linear in the ports' velocities.
    ports : sequence of ControllerPort, keyword-only
        Exactly two: the master (``law`` None) and the slave (with its law).
    master, slave : str, keyword-only
        The ports' names.
    storage_gain, flywheel_inertia : sympy.Expr, keyword-only
        γ and M_f of W_c = ½γE² + ½M_f ḟ².
    flywheel_speed, saturated_speed : sympy.Symbol, keyword-only
        ḟ and v̄ (the saturated speed that divides the affine power).
    threshold : sympy.Expr, keyword-only
        f₀ of the saturation.
    free_gains : sequence of sympy.Symbol, keyword-only
        Gains to solve from Ω + Ωᵀ = 0 (the first seed's λ).
    allow_dissipation : bool, keyword-only
        Accept a slave diagonal Ω(s, s) proven <= 0 (default: Ω must be skew).

    Returns
    -------
    FlywheelController

    Raises
    ------
    SynthesisError
        The inputs do not have the structure above (every problem listed), the
        skew conditions have no solution, several, leave a gain undetermined or
        leave nonzero entries (named), or a diagonal that is not shown <= 0.
    """
    problems: list[str] = []
    E = _symbol(error, "error", problems)
    fdot = _symbol(flywheel_speed, "flywheel_speed", problems)
    vbar = _symbol(saturated_speed, "saturated_speed", problems)
    gamma, mf, f0 = as_expr(storage_gain), as_expr(flywheel_inertia), as_expr(threshold)
    edot = as_expr(error_rate)
    ports = list(ports)
    by_name = {p.name: p for p in ports}
    if len(ports) != 2 or len(by_name) != 2:
        problems.append(f"ports must be two ports with distinct names (master and slave), "
                        f"found {[p.name for p in ports]}")
    pm, ps = by_name.get(master), by_name.get(slave)
    if pm is None or ps is None or master == slave:
        problems.append(f"master={master!r} and slave={slave!r} must name the two different "
                        f"ports {sorted(by_name)}")
    if problems:
        raise SynthesisError("flywheel_controller: " + "; ".join(problems))
    if pm.law is not None:
        problems.append(f"the master port '{pm.name}' has a law ({pm.law}); its command is "
                        "constructed, pass law=None")
    if ps.law is None:
        problems.append(f"the slave port '{ps.name}' has no law; give its coordination law")
    psi = (E, pm.velocity, ps.velocity, fdot)
    if len(set(psi) | {vbar}) != 5:
        problems.append(f"error, the two port velocities, flywheel_speed and saturated_speed "
                        f"must be five different symbols, found {list(psi) + [vbar]}")
    gains_syms = list(free_gains)
    for g in gains_syms:
        if not isinstance(g, sympy.Symbol) or g in psi or g == vbar:
            problems.append(f"free gain {g!r} must be a sympy.Symbol other than psi and vbar")
    if problems:
        raise SynthesisError("flywheel_controller: " + "; ".join(problems))
    variables = psi + (vbar,)
    names = [str(s) for s in psi]

    # Ė = a_m v_m + a_s v_s
    (cE, am, as_, cf, cv), rem, probs = _linear(edot, variables)
    for p in probs:
        problems.append(f"error_rate {edot} is not linear in {names[1]}, {names[2]}: {p}")
    if not probs:
        extra = [f"{x}: {a}" for x, a in ((E, cE), (fdot, cf), (vbar, cv)) if not is_zero(a)]
        if not is_zero(rem):
            extra.append(f"a term free of the velocities: {rem}")
        if extra:
            problems.append(f"error_rate {edot} must be a_m*{names[1]} + a_s*{names[2]} "
                            f"only; it also has {'; '.join(extra)}")
        elif is_zero(as_):
            problems.append(f"error_rate {edot} does not depend on the slave velocity "
                            f"{names[2]} (a_s = 0); the flywheel charges the slave's affine "
                            "power through a_s — swap master and slave or check the error")
    # slave law = k_E E + k_m v_m + k_s v_s + b
    (kE, km, ks, kf, kv), b, probs = _linear(ps.law, variables)
    for p in probs:
        problems.append(f"the slave law {ps.command} = {ps.law} is not linear in "
                        f"{names[0]}, {names[1]}, {names[2]}: {p}")
    if not probs:
        extra = [f"{x}: {a}" for x, a in ((fdot, kf), (vbar, kv)) if not is_zero(a)]
        if extra:
            problems.append(f"the slave law {ps.command} = {ps.law} must not depend on the "
                            f"flywheel ({'; '.join(extra)})")
    if problems:
        raise SynthesisError("flywheel_controller: " + "; ".join(problems))

    cs = ps.scaling
    omega = sympy.zeros(4, 4)
    omega[_E, _M], omega[_E, _S] = gamma * am, gamma * as_
    omega[_S, _E], omega[_S, _M], omega[_S, _S] = cs * kE, cs * km, cs * ks
    omega[_S, _F] = cs * b / vbar
    omega[_F, _S] = -cs * b / vbar
    omega[_F, _M] = -cs * b * am / (as_ * vbar)
    for j in (_E, _S, _F):
        omega[_M, j] = -omega[j, _M]
    omega = omega.applyfunc(sympy.cancel)
    conditions = tuple((names[i], names[j], v) for i, j, v in skew_conditions(omega))

    gains, reduced = _solve_gains(omega, gains_syms, conditions, allow_dissipation, variables)
    omega = sympy.ImmutableMatrix(omega.xreplace(gains).applyfunc(sympy.cancel))
    damping = omega[_S, _S]
    reason = ""
    if reduced and not is_zero(damping):
        reason = prove_nonpositive(damping) or ""
        if not reason:
            raise SynthesisError(
                f"flywheel_controller: the slave diagonal Omega({names[2]}, {names[2]}) = "
                f"{damping} is not shown to be <= 0, so the controller is not passive; declare "
                "the signs of its symbols (positive=True) or remove the slave's "
                f"{names[2]} term")
    else:
        damping = sympy.Integer(0)
    return _assemble(psi=psi, omega=omega, gains=gains, conditions=conditions, E=E, edot=edot,
                     pm=pm, ps=ps, am=am, as_=as_, b=b, gamma=gamma, mf=mf, f0=f0, fdot=fdot,
                     vbar=vbar, damping=damping, reason=reason)


def _solve_gains(omega, gains_syms, conditions, allow_dissipation, variables):
    """(gains, dissipative) from Ω + Ωᵀ = 0, or raise naming the entries."""
    def entries(conds):
        return ", ".join(f"({r}, {c}): {v}" for r, c, v in conds)

    def attempt(m):
        if not skew_conditions(m):
            return [{}]
        return solve_skew_conditions(m, gains_syms) if gains_syms else []

    slave = str(variables[_S])
    diagonal = [c for c in conditions if c[0] == c[1] == slave]
    sols = attempt(omega)
    dissipative = False
    if not sols and allow_dissipation and diagonal:
        off = sympy.Matrix(omega)
        off[_S, _S] = 0
        sols = attempt(off)
        dissipative = True
    if not sols:
        given = (f"for the free gains {', '.join(map(str, gains_syms))}" if gains_syms
                 else "and no free_gains were given")
        raise SynthesisError(
            f"flywheel_controller: Omega + Omega^T = 0 has no solution {given}; the nonzero "
            f"entries are {entries(conditions)} — choose gains that these entries contain "
            "(free_gains=...)" + ("" if allow_dissipation or not diagonal else
                                  ", or pass allow_dissipation=True for a slave damping term"))
    if len(sols) > 1:
        raise SynthesisError(f"flywheel_controller: Omega + Omega^T = 0 has several solutions "
                             f"{sols} for {gains_syms} (entries {entries(conditions)}); fix "
                             "the sign of the gains (positive=True) or give fewer free gains")
    sol = sols[0]
    missing = [g for g in gains_syms if g not in sol]
    if missing:
        raise SynthesisError(f"flywheel_controller: the free gains {missing} are not determined "
                             f"by Omega + Omega^T = 0 (entries {entries(conditions) or 'none'}); "
                             "remove them from free_gains and give their values")
    bad = {g: v for g, v in sol.items() if v.free_symbols & set(variables)}
    if bad:
        raise SynthesisError(f"flywheel_controller: the solved gains {bad} depend on psi or "
                             "vbar, which would make the slave law nonlinear; the structure "
                             "has no constant-gain solution")
    return dict(sol), dissipative


def _tidy(expr):
    return sympy.expand(sympy.cancel(expr))


def _assemble(*, psi, omega, gains, conditions, E, edot, pm, ps, am, as_, b, gamma, mf, f0,
              fdot, vbar, damping, reason) -> FlywheelController:
    """Commands, flywheel, saturation and the verified identities."""
    col = sympy.Matrix(psi)
    sub = dict(gains)
    edot, am, as_, b = (_tidy(x.xreplace(sub)) for x in (edot, am, as_, b))
    cm, cs = pm.scaling.xreplace(sub), ps.scaling.xreplace(sub)
    rows = omega * col
    f_m = _tidy(rows[_M] / cm)
    f_s = _tidy(rows[_S] / cs)
    static = {vbar: fdot}
    st_m = _tidy(f_m.xreplace(static))
    st_s = _tidy(f_s.xreplace(static))
    coord_m = _tidy(st_m.xreplace({E: 0}))
    fly = _tidy(rows[_F])
    storage = gamma * E ** 2 / 2 + mf * fdot ** 2 / 2
    vm, vs = pm.velocity, ps.velocity
    power = cm * f_m * vm + cs * f_s * vs
    checks = []

    def check(expr, what):
        if not is_zero(expr):
            raise SynthesisError(f"internal error in flywheel_controller: {what} does not "
                                 f"hold (residual {sympy.simplify(expr)})")
        checks.append(what)

    quad = sympy.expand((col.T * omega * col)[0, 0])
    check(quad - damping * vs ** 2, "psi^T Omega psi = Omega(s, s)*v_s^2")
    check(gamma * E * edot + fdot * fly + power - damping * vs ** 2,
          "dW_c/dt + sum c_i F_i v_i = psi^T Omega psi (from the laws, dE/dt and fddot)")
    check(rows[_E] - gamma * edot, "row E of Omega psi is gamma*dE/dt")
    check(st_s - ps.law.xreplace(sub), "with vbar = fdot the slave command is the given law")
    kappa = sympy.cancel(-cs * b / as_)
    check(fdot * fly.xreplace(static) - kappa * edot,
          "with vbar = fdot, d/dt(M_f*fdot^2/2) = kappa_f*dE/dt")
    saturation = sympy.Piecewise((fdot, sympy.Abs(fdot) > f0), (f0, fdot >= 0), (-f0, True))
    return FlywheelController(
        psi=psi, omega=omega, gains=gains, conditions=conditions, error=E, error_rate=edot,
        master=pm, slave=ps, master_coefficient=am, slave_coefficient=as_, affine=b,
        storage_gain=gamma, flywheel_inertia=mf, flywheel_speed=fdot, saturated_speed=vbar,
        threshold=f0, master_command=f_m, slave_command=f_s, static_master_command=st_m,
        static_slave_command=st_s, coordinated_master_command=coord_m, flywheel_dynamics=fly,
        saturation=saturation, storage=storage, port_power=power,
        identity=sympy.factor(damping * vs ** 2), slave_damping=damping,
        dissipation_reason=reason, flywheel_power_coefficient=kappa, checks=tuple(checks))
