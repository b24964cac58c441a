"""Pipeline steps for a teleoperator with a virtual inertia: decomposition, backstepping, tank.

Three steps of :func:`synthesis.pipeline.synthesize` (procedures
``passive_decomposition``, ``shape_backstepping`` and ``shape_energy_tank``) that
derive the second seed's controller (Li & Durbha, pneumatic teleoperation with
human power amplification) for any plant of the same structure:

1. :func:`decomposition_step` — master and slave are I elements bonded to
   1-junctions; the controller adds a virtual inertia M_v with
   M_v ẍ_v = F_des − Σ F_a (Eq 15). The step checks, on the plant's state
   equations, that each body's momentum rate is its effort sources plus the
   named actuator-force output and that the named position outputs integrate
   the body velocities, runs :func:`synthesis.decomposition.passive_decomposition`
   with V_E = [ẋ_m − ẋ_v; ẋ_s − ẋ_v] (Eq 18–24), splits the amplified operator
   force (:func:`synthesis.energy_tank.amplification_split`, Eq 16/17), derives
   F_ex1 = M_E V̇_E − F_a + F_d (Eq 31) and checks the supply rate s_p against
   ``[control].supply``. The virtual body's position and velocity become
   controller states.
2. :func:`backstepping_step` — for each actuator (its force output and its
   valve command) :func:`actuator_model` derives, from the plant's C-fields and
   modulated flow sources, the force rate Ḟ_a = −K_t ẋ + K_t γ_3 u with the
   tangent stiffness K_t = −∂F_a/∂x at fixed gas content, γ_3 = (∂F_a/∂m)Ψ/K_t
   (Eq 13) and γ_1 = (1/F_a)(∂W_sp/∂m)Ψ (Eq 12, corrected sign) with
   W_sp = H_a(x, m) − H_a(x̄, m), x̄ the equilibrium F_a(x̄, m) = 0; then
   :func:`synthesis.backstepping.backstepping_shape_control` (Eq 34–42,
   corrected) and :func:`synthesis.backstepping.valve_commands` (Eq 27, 32).
3. :func:`energy_tank_step` — the flywheel with regular and emergency modes
   (:func:`synthesis.energy_tank.energy_tank`, Eq 43–48); it replaces the
   commands and the virtual body's force by their applied (switched) values.

Structural preconditions (checked, :class:`~synthesis.errors.SynthesisError`):
the bodies are I elements on 1-junctions; each actuator force is a declared
output that is a function of C-field states only: position copies (rate = the
body velocity, equal initial values) and gas contents (rate = command × Ψ, a
law with one branch per command sign); the C-fields' energies H with
−∂(ΣH)/∂x − F_a a constant (an atmosphere source); every gas content is
recoverable from a measured output (a pressure) and the position; the operator
force is measured (an output equal to a constant times it).

Choices the seed's structure forces, each stated in the law's facts:
the valve branch (which chamber charges) is taken from the sign of ũ + ẋ_v,
which is the sign of u = Γ_3⁻¹(ũ + ẋ_v) when γ_3 > 0 on both branches (stated,
not proved: SEED_MATH shows it numerically); the choked/unchoked branches stay
exact (Piecewise); F_ex1 is treated as constant by the estimator (Eq 41); Ḟ_h
is a backward-difference estimate; x̄ is the closed-form root when sympy finds
one (selected at the nominal initial state) and otherwise ``newton_steps``
Newton iterations from x (an approximation: ∂W/∂m then misses F_a(x̄)∂x̄/∂m).

Examples
--------
The steps are registered as procedures; a model selects them in ``[control]``
(``bondsynth synthesize pneumatic_teleop_1dof`` runs all three):

>>> from synthesis.procedures import PROCEDURES
>>> sorted(PROCEDURE_NAMES)
['passive_decomposition', 'shape_backstepping', 'shape_energy_tank']
>>> PROCEDURES["shape_backstepping"]["commands"]
('names', True)
>>> from bondgraph import load_model
>>> [s.procedure for s in __import__("synthesis").read_objective(
...     load_model("pneumatic_teleop_1dof")).steps]
['passive_decomposition', 'shape_backstepping', 'shape_energy_tank']

References
----------
V. Durbha and P. Y. Li, "Passive bilateral tele-operation and human power
amplification with pneumatic actuators", ASME DSCC 2009: Eq 12, 13, 15–48 as
corrected in ``SEED_MATH.md`` ("Paper 002").
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import sympy

from bondgraph.elements import ElementKind, PortRole
from bondgraph.parameters import parameter_values

from .backstepping import BacksteppingLaw, backstepping_shape_control, valve_commands
from .control_law import DerivativeEstimate, InternalState
from .decomposition import PassiveDecomposition, model_inertia, passive_decomposition
from .energy_tank import EnergyTank, PowerAmplification, amplification_split, energy_tank
from .errors import SynthesisError
from .measurement import in_measured
from .signs import is_zero

__all__ = ["ActuatorModel", "ShapeDecomposition", "ShapeBackstepping", "ShapeEnergyTank",
           "actuator_model", "decomposition_step", "backstepping_step", "energy_tank_step",
           "PROCEDURE_NAMES"]

#: the procedure names these steps are registered under (synthesis.procedures)
PROCEDURE_NAMES = ("passive_decomposition", "shape_backstepping", "shape_energy_tank")


# -- result objects ------------------------------------------------------------------
def _txt(val):
    if isinstance(val, sympy.MatrixBase):
        return [str(x) for x in val]
    if isinstance(val, (tuple, list)):
        return [_txt(x) for x in val]
    if isinstance(val, sympy.Basic):
        return str(val)
    return val


@dataclass(frozen=True)
class ShapeDecomposition:
    """The decomposition of master, virtual inertia and slave with the amplification split.

    Attributes
    ----------
    decomposition : PassiveDecomposition
        In the measured velocities (master, virtual, slave).
    amplification : PowerAmplification
        Eq 16/17 in the plant's operator and environment inputs.
    bodies : tuple of str
        Master element, ``"virtual"``, slave element.
    positions, velocities : tuple of sympy.Symbol
        (x_m, x_v, x_s) and (ẋ_m, ẋ_v, ẋ_s): measured signals and the virtual body's states.
    actuator_forces : tuple of sympy.Symbol
        The measured actuator-force outputs (master, slave).
    actuator_exprs : tuple of sympy.Expr
        Their expressions in the plant's states.
    operator, operator_measured : sympy.Symbol
        The operator's force input and the measured output that reads it.
    q_E, V_E, F_d : tuple of sympy.Symbol
        The shape position and velocity (2-vectors, Eq 32) and [F̄_d, F̃_d].
    F_des : sympy.Symbol
        The amplified force η F_h (a definition).
    F_ex1 : sympy.ImmutableMatrix
        M_E V̇_E − F_a + F_d (Eq 31) in the inputs and measured forces.
    virtual_inertia : sympy.Expr
    virtual_force : sympy.Expr
        F_des − Σ F_a (Eq 15).
    supply_rate : sympy.Expr
        s_p (Eq 17), checked equal to ``[control].supply``.
    """

    decomposition: PassiveDecomposition
    amplification: PowerAmplification
    bodies: tuple
    positions: tuple
    velocities: tuple
    actuator_forces: tuple
    actuator_exprs: tuple
    operator: sympy.Symbol
    operator_measured: sympy.Symbol
    q_E: tuple
    V_E: tuple
    F_d: tuple
    F_des: sympy.Symbol
    F_ex1: sympy.ImmutableMatrix
    virtual_inertia: sympy.Expr
    virtual_force: sympy.Expr
    supply_rate: sympy.Expr

    def describe(self) -> str:
        """The decomposition, the split and F_ex1 as text."""
        d = self.decomposition
        return "\n".join([
            d.describe(), self.amplification.describe(),
            f"  virtual inertia: {self.virtual_inertia}*d/dt {self.velocities[1]} = "
            f"{self.virtual_force} (Eq 15)",
            f"  F_ex1 = {list(self.F_ex1)} (Eq 31)",
            f"  supply rate s_p = {self.supply_rate} (Eq 17; equals [control].supply)"])

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        d = self.decomposition
        return {"bodies": list(self.bodies), "S": _txt(d.S), "M_L": _txt(d.M_L),
                "M_E": [[str(x) for x in row] for row in d.M_E.tolist()],
                "locked_force": _txt(d.locked_force), "shape_force": _txt(d.shape_force),
                "amplification": self.amplification.to_dict(), "F_ex1": _txt(self.F_ex1),
                "virtual_force": str(self.virtual_force), "supply_rate": str(self.supply_rate),
                "positions": _txt(self.positions), "velocities": _txt(self.velocities)}


@dataclass(frozen=True)
class ActuatorModel:
    """An actuator's force dynamics Ḟ_a = −K_t ẋ + K_t γ_3 u, derived from the plant.

    Expressions are in the plant's states (position ``position_state``, gas
    contents ``gas_states``); ``to_measured`` rewrites them in measured signals.
    Branch tuples are (u >= 0, u < 0).

    Attributes
    ----------
    force_output, command : str
    force, force_expr : sympy.Symbol, sympy.Expr
        The measured output and F_a in the states.
    position_state, position_copies, gas_states : sympy.Symbol, tuple, tuple
    velocity : sympy.Expr
        The body velocity in the states.
    storage : sympy.Expr
        H_a(x, m) with −∂H_a/∂x = F_a (C-field energies plus the constant sources' work).
    K_t : sympy.Expr
        −∂F_a/∂x at fixed gas content (tangent stiffness, Eq 13 corrected).
    psi : tuple of tuple
        Ψ_i per branch: ṁ_i = u Ψ_i.
    gamma_1, gamma_3 : tuple of sympy.Expr
        Per branch (Eq 12 with the corrected sign, Eq 13).
    equilibrium : sympy.Expr or None
        x̄(m) in closed form (None when Newton steps are used).
    equilibrium_steps : tuple of (Symbol, Expr)
        The Newton definitions (measured form) when no closed form exists.
    to_measured : dict
        State → measured expression.
    verification : str
    """

    force_output: str
    command: str
    force: sympy.Symbol
    force_expr: sympy.Expr
    position_state: sympy.Symbol
    position_copies: tuple
    gas_states: tuple
    velocity: sympy.Expr
    storage: sympy.Expr
    K_t: sympy.Expr
    psi: tuple
    gamma_1: tuple
    gamma_3: tuple
    equilibrium: sympy.Expr | None
    equilibrium_steps: tuple
    to_measured: dict
    verification: str

    def describe(self) -> str:
        """The actuator model as text."""
        xbar = (f"xbar = {self.equilibrium}" if self.equilibrium is not None else
                f"xbar by {len(self.equilibrium_steps)} Newton steps from x (approximate)")
        return "\n".join([
            f"actuator {self.force_output} (command {self.command}): "
            f"d/dt {self.force} = -K_t*v + K_t*gamma_3*{self.command}",
            f"  K_t = {self.K_t}", f"  {xbar}",
            f"  gamma_3 (u>=0) = {self.gamma_3[0]}", f"  gamma_3 (u<0) = {self.gamma_3[1]}",
            f"  verified: {self.verification}"])

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        return {"force_output": self.force_output, "command": self.command,
                "force_expr": str(self.force_expr), "K_t": str(self.K_t),
                "storage": str(self.storage), "gamma_1": _txt(self.gamma_1),
                "gamma_3": _txt(self.gamma_3), "psi": _txt(self.psi),
                "equilibrium": None if self.equilibrium is None else str(self.equilibrium),
                "equilibrium_steps": [[str(s), str(e)] for s, e in self.equilibrium_steps],
                "verification": self.verification}


@dataclass(frozen=True)
class ShapeBackstepping:
    """The backstepping law of the shape system and the valve commands that realise it.

    Attributes
    ----------
    actuators : tuple of ActuatorModel
    law : BacksteppingLaw
        With ``commands`` (Eq 27, 32).
    K_t, gamma_1, gamma_3, F_zeta, F_ex_hat, u_tilde, u_1 : tuple of sympy.Symbol
        The controller's symbols per actuator (definitions or states).
    F_h_dot : sympy.Symbol
        The backward-difference estimate of the operator force's rate.
    commands : tuple of (str, sympy.Expr)
        The valve commands u = Γ_3⁻¹u_1 + Γ_1⁻¹V_v.
    """

    actuators: tuple
    law: BacksteppingLaw
    K_t: tuple
    gamma_1: tuple
    gamma_3: tuple
    F_zeta: tuple
    F_ex_hat: tuple
    u_tilde: tuple
    u_1: tuple
    F_h_dot: sympy.Symbol
    commands: tuple

    def describe(self) -> str:
        """The actuator models, the law and the commands as text."""
        return "\n".join([a.describe() for a in self.actuators] + [self.law.describe()]
                         + [f"  {n} = {e}" for n, e in self.commands])

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        return {"actuators": [a.to_dict() for a in self.actuators], "law": self.law.to_dict(),
                "commands": [[n, str(e)] for n, e in self.commands]}


@dataclass(frozen=True)
class ShapeEnergyTank:
    """The energy tank of the shape controller and the switched commands it applies.

    Attributes
    ----------
    tank : EnergyTank
    weights : tuple of sympy.Expr
        γ_1/γ_3 per actuator (assumed > 0, stated in the facts).
    applied : tuple of (sympy.Symbol, sympy.Expr)
        The switched definitions (û_1, F̂_des) and the commands.
    """

    tank: EnergyTank
    weights: tuple
    applied: tuple

    def describe(self) -> str:
        """The tank and the applied values as text."""
        return "\n".join([self.tank.describe()] + [f"  {s} = {e}" for s, e in self.applied])

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        return {"tank": self.tank.to_dict(), "weights": _txt(self.weights),
                "applied": [[str(s), str(e)] for s, e in self.applied]}


# -- helpers --------------------------------------------------------------------------
def _fail(b, spec, message: str):
    raise SynthesisError(f"{b.src}: [control.{spec.name}] {message}")


def _fresh(b, spec, name: str) -> sympy.Symbol:
    taken = ({p.name for p in b.graph.parameters} | {y.name for y in b.eqs.outputs}
             | {s.name for s in b.eqs.states} | {u.name for u in b.eqs.inputs}
             | {e.name for e in b.graph.elements} | {d.symbol.name for d in b.definitions}
             | {s.symbol.name for s in b.states} | set(b.objective.new_symbols))
    if name in taken:
        _fail(b, spec, f"needs the name '{name}', which the model or an earlier step already "
              "uses; rename the model's object")
    return sympy.Symbol(name, real=True)


def _other(bond, element: str) -> str:
    return bond.head.element if bond.tail.element == element else bond.tail.element


def _junction(b, spec, element: str) -> str:
    bonds = b.graph.bonds_at(element)
    if len(bonds) != 1 or b.graph.element(_other(bonds[0], element)).kind is not ElementKind.ONE:
        _fail(b, spec, f"the body '{element}' must be bonded once, to a 1-junction (its "
              "velocity)")
    return _other(bonds[0], element)


def _sources(b, junction: str):
    """(input symbol, sign) of the effort sources without a value at ``junction``."""
    inputs = {u.name: u for u in b.eqs.inputs}
    out = []
    for bond in b.graph.bonds_at(junction):
        other = _other(bond, junction)
        if b.graph.element(other).kind is ElementKind.SE and other in inputs:
            out.append((inputs[other], 1 if bond.head.element == junction else -1))
    return out


def _output(b, spec, name: str, key: str):
    if name not in b.measured:
        _fail(b, spec, f"{key}: '{name}' is not a measured output; list it in "
              "[control].measured")
    i = [y.name for y in b.eqs.outputs].index(name)
    return b.measured[name], b.eqs.output_map[i]


def _rate(b, expr):
    """d/dt expr along the plant's state equations."""
    return sum((sympy.diff(expr, x) * r for x, r in zip(b.eqs.states, b.eqs.rhs)
                if expr.has(x)), sympy.Integer(0))


def _initial(b, state: sympy.Symbol):
    for el in b.graph.elements:
        for port, e in dict(getattr(el, "initial", {}) or {}).items():
            if el.state_name(port if el.kind.is_field else "") == state.name:
                return e.value
    return None


def _latest(b, kind):
    return next((r for r in reversed(list(b.laws.values())) if isinstance(r, kind)), None)


def _values(b) -> dict:
    vals = parameter_values(b.graph)
    return {p.symbol: sympy.Float(vals[p.name]) for p in b.graph.parameters if p.name in vals}


def _supply(b):
    if b.objective.supply is not None:
        return b.objective.supply
    return next(h for y, h in zip(b.eqs.outputs, b.eqs.output_map)
                if y.name == b.objective.supply_name)


# -- step 1: decomposition ---------------------------------------------------------------
def decomposition_step(b, spec):
    """The ``passive_decomposition`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    names = (o["master"], o["slave"])
    positions, actuators = tuple(o["positions"]), tuple(o["actuators"])
    for key, val in (("positions", positions), ("actuators", actuators)):
        if len(val) != 2:
            _fail(b, spec, f"{key} must list two measured outputs (master, slave); found "
                  f"{list(val)}")
    operators = {p.element for p in b.graph.ports if p.role == PortRole.OPERATOR}
    vel_meas, vel_plant, pos_meas, fa_meas, fa_plant, srcs = [], [], [], [], [], []
    for k, name in enumerate(names):
        body = model_inertia(b.graph, name)
        el = b.graph.element(name)
        junction = _junction(b, spec, name)
        p = next(x for x in b.eqs.states if x.name == el.state_name(""))
        v = sympy.diff(el.energy.value, p) if el.energy is not None else el.flow.value
        vm = v.xreplace(b.mapping)
        if vm not in b.measured.values():
            _fail(b, spec, f"the velocity {v} of '{name}' is not a measured signal; measure an "
                  "output equal to it")
        xs, xh = _output(b, spec, positions[k], "positions")
        if not is_zero(_rate(b, xh) - v):
            _fail(b, spec, f"positions: d/dt {positions[k]} = {_rate(b, xh)} is not the "
                  f"velocity {v} of '{name}'")
        fs, fh = _output(b, spec, actuators[k], "actuators")
        src = _sources(b, junction)
        rhs = b.eqs.rhs[list(b.eqs.states).index(p)]
        rest = sympy.expand(rhs - sum(s * u for u, s in src) - fh)
        if not is_zero(rest):
            _fail(b, spec, f"actuators: the force on '{name}' is {rhs}; with its sources it "
                  f"leaves {rest} besides {actuators[k]}; name the output of the actuator's "
                  "force")
        if body.inertia.shape != (1, 1):
            _fail(b, spec, f"'{name}' has {body.inertia.rows} velocities; this step handles "
                  "one-velocity bodies")
        vel_meas.append(vm)
        vel_plant.append(v)
        pos_meas.append(xs)
        fa_meas.append(fs)
        fa_plant.append(fh)
        srcs.append(src)
    op = [(u, s) for u, s in srcs[0] if u.name in operators]
    if len(op) != 1:
        _fail(b, spec, f"the master '{names[0]}' must carry exactly one operator port; found "
              f"{len(op)}")
    (F_h, h_sign), = op
    F_h_meas = F_h.xreplace(b.mapping)
    if F_h_meas == F_h or not F_h_meas.free_symbols <= set(b.measured.values()) | set(
            b.eqs.parameters):
        _fail(b, spec, f"the operator force {F_h} is not measured; add an output equal to it "
              "to [control].measured (the force sensor)")
    F_em = sum((s * u for u, s in srcs[0] if u != F_h), sympy.Integer(0))
    F_es = sum((s * u for u, s in srcs[1]), sympy.Integer(0))
    x_v, v_v = _fresh(b, spec, "x_v"), _fresh(b, spec, "xdot_v")
    M_v = o["virtual_inertia"]
    eta, eta_1 = o["amplification"], o["split"]
    F_des = _fresh(b, spec, "F_des")
    amp = amplification_split(F_h=h_sign * F_h, eta=eta, eta_1=eta_1, F_em=F_em, F_es=F_es,
                              x_m_dot=vel_meas[0], x_s_dot=vel_meas[1], x_v_dot=v_v)
    Fam, Fas = fa_meas
    forces = {names[0]: h_sign * F_h + F_em + Fam, "virtual": amp.F_des - Fam - Fas,
              names[1]: F_es + Fas}
    bodies = [(names[0], model_inertia(b.graph, names[0]).inertia, [vel_meas[0]]),
              ("virtual", M_v, [v_v]),
              (names[1], model_inertia(b.graph, names[1]).inertia, [vel_meas[1]])]
    try:
        dec = passive_decomposition(bodies, coordination=[(names[0], "virtual"),
                                                          (names[1], "virtual")],
                                    forces=forces)
    except SynthesisError as exc:
        _fail(b, spec, str(exc))
    F_d = sympy.Matrix([amp.F_bar_d, amp.F_tilde_d])
    F_ex1 = (sympy.Matrix(dec.shape_force) - sympy.Matrix([Fam, Fas]) + F_d).applyfunc(
        sympy.expand)
    to_plant = {vel_meas[0]: vel_plant[0], vel_meas[1]: vel_plant[1]}
    supply = sympy.expand(_supply(b))
    left = sympy.expand(amp.supply_rate.xreplace(to_plant) - supply)
    if not is_zero(left):
        _fail(b, spec, f"[control].supply = {supply} is not the amplified supply rate s_p = "
              f"{amp.supply_rate} (Eq 17); left over {left}")
    q_E = (_fresh(b, spec, "q_E1"), _fresh(b, spec, "q_E2"))
    V_E = tuple(_fresh(b, spec, s.name) for s in dec.shape_symbols)
    F_dsym = (_fresh(b, spec, "F_bar_d"), _fresh(b, spec, "F_tilde_d"))
    b.define(F_des, amp.F_des.xreplace({F_h: F_h_meas}), "amplified operator force eta*F_h "
             "(Eq 16)")
    b.define(F_dsym[0], amp.F_bar_d.xreplace({F_h: F_h_meas}), "F_bar_d = eta_1*F_h (Eq 16)")
    b.define(F_dsym[1], amp.F_tilde_d.xreplace({F_h: F_h_meas}),
             "F_tilde_d = (eta - eta_1)*F_h (Eq 16)")
    for k in range(2):
        b.define(q_E[k], pos_meas[k] - x_v, f"shape position {k + 1}: {positions[k]} - x_v "
                 "(Eq 32: q_E as a 2-vector)")
        b.define(V_E[k], dec.shape_velocity[k], f"shape velocity {k + 1} (Eq 19)")
    x0 = _initial(b, next(iter(_output(b, spec, positions[0], "positions")[1].free_symbols
                               & set(b.eqs.states))))
    b.states.append(InternalState(x_v, v_v, x0 if x0 is not None else sympy.Integer(0),
                                  "integrator", sympy.Integer(1),
                                  "position of the virtual inertia (starts at the master's)"))
    virtual_force = F_des - Fam - Fas
    b.states.append(InternalState(v_v, virtual_force / M_v, sympy.Integer(0), "integrator",
                                  sympy.Integer(1), f"velocity of the virtual inertia: "
                                  f"{M_v}*d/dt xdot_v = F_des - {Fam} - {Fas} (Eq 15)"))
    status = "verified exactly" if dec.verified else "not checked"
    b.facts.append(f"passive decomposition (Eq 22-24): M_L = {dec.M_L[0, 0]}, M-orthogonality "
                   f"and the kinetic-energy split {status}; s_p (Eq 17) equals "
                   "[control].supply exactly")
    b.results["M_E"] = sympy.ImmutableMatrix(dec.M_E)
    b.results["F_ex1"] = sympy.ImmutableMatrix(F_ex1)
    return ShapeDecomposition(
        decomposition=dec, amplification=amp, bodies=(names[0], "virtual", names[1]),
        positions=(pos_meas[0], x_v, pos_meas[1]), velocities=(vel_meas[0], v_v, vel_meas[1]),
        actuator_forces=(Fam, Fas), actuator_exprs=tuple(fa_plant), operator=F_h,
        operator_measured=F_h_meas, q_E=q_E, V_E=V_E, F_d=F_dsym, F_des=F_des,
        F_ex1=sympy.ImmutableMatrix(F_ex1), virtual_inertia=M_v,
        virtual_force=virtual_force, supply_rate=amp.supply_rate)


# -- step 2: the actuators and the backstepping law ---------------------------------------
def _field_of(b, state: sympy.Symbol):
    for el in b.graph.elements:
        if el.kind is ElementKind.C_FIELD and state.name in el.state_names():
            return el
    return None


def _branch(expr, u: sympy.Symbol, sign: int, d: sympy.Symbol):
    """expr with the command u = sign*d (d > 0): the Piecewise picks the branch of sgn u."""
    return expr.xreplace({u: sign * d})


def _inverse_gas(b, spec, m, pos, copies, what):
    """m from a measured output (taken > 0: an absolute pressure) and the position.

    Returns (solution, how it was checked). The candidate of ``solve`` is
    substituted back: exactly when simplify shows it, otherwise at the nominal
    parameter values on a 3 × 3 grid of output and position values (relative
    residual < 1e-9), which is stated.
    """
    allowed = {m, pos}
    vals = _values(b)
    for name, sym in b.measured.items():
        h = b.eqs.output_map[[y.name for y in b.eqs.outputs].index(name)]
        h = h.xreplace({c: pos for c in copies})
        states = h.free_symbols & set(b.eqs.states)
        if not (m in states and states <= allowed):
            continue
        y = sympy.Dummy(name, positive=True)
        sols = sympy.solve(sympy.Eq(y, h), m, check=False, simplify=False)
        if len(sols) != 1:
            continue
        sol = sympy.simplify(sols[0])
        residual = h.xreplace({m: sol}) - y
        if sympy.simplify(residual) == 0:
            return sol.xreplace({y: sym}), f"{m} from {name}: exact"
        x0 = _initial(b, pos)
        x0 = float(x0.xreplace(vals)) if x0 is not None else 0.0
        ok = True
        for yv in (0.5, 1.0, 2.0):
            for xv in (0.5 * x0, x0, 1.5 * x0):
                y_ref = h.xreplace({m: _initial(b, m)}).xreplace({pos: x0}).xreplace(vals)
                point = {y: yv * y_ref, pos: sympy.Float(xv)}
                r = complex(sympy.N(residual.xreplace(point).xreplace(vals)))
                ok = ok and abs(r) < 1e-9 * abs(complex(sympy.N(point[y])))
        if ok:
            return sol.xreplace({y: sym}), (f"{m} from {name}: substituted back, zero at the "
                                             "nominal parameters on a 3x3 grid (numeric)")
    _fail(b, spec, f"the gas content {m} of {what} is not recoverable from a measured output "
          "(a chamber pressure) and the position; measure one")


def _equilibrium_root(b, spec, F, pos, gas, energies, what):
    """The closed-form root x̄ of F(x̄, m) = 0 selected at the nominal initial state, or None."""
    y = sympy.Dummy("xbar", real=True)
    num = sympy.numer(sympy.together(F.xreplace({pos: y})))
    if not num.is_polynomial(y) or sympy.degree(num, y) > 4:
        return None                 # no closed form sought beyond a quartic in xbar
    try:
        roots = sympy.solve(num, y, check=False, simplify=False)
    except NotImplementedError:
        return None
    if not roots:
        return None
    vals = _values(b)
    point = {s: _initial(b, s) for s in gas + (pos,)}
    if any(v is None for v in point.values()):
        return None
    point = {s: v.xreplace(vals) for s, v in point.items()}
    good = []
    for r in roots:
        rv = r.xreplace(point).xreplace(vals)
        rv = sympy.N(rv)
        if not rv.is_real:
            continue
        ok = all(sympy.N(h.xreplace({pos: rv}).xreplace(point).xreplace(vals)).is_real
                 for h in energies)
        if ok:
            good.append(r)
    if len(good) != 1:
        _fail(b, spec, f"the equilibrium of {what} has {len(good)} admissible closed-form roots "
              "at the nominal initial state; expected one")
    return good[0]


def actuator_model(b, spec, *, force_output: str, command: str, velocity,
                   newton_steps: int | None = None, prefix: str = "") -> ActuatorModel:
    """An actuator's Ḟ_a = −K_t ẋ + K_t γ_3 u with γ_1, γ_3, from the plant (Eq 12, 13).

    Parameters
    ----------
    b, spec
        The pipeline's build state and the calling step.
    force_output : str
        A measured output: the actuator's force, a function of C-field states.
    command : str
        The plant input that modulates the gas flows.
    velocity : sympy.Expr
        The body velocity in the plant's states (the rate of the position copies).
    newton_steps : int, optional
        Newton iterations for x̄ when sympy finds no closed-form root.
    prefix : str
        Name stem of the Newton definitions.

    Returns
    -------
    ActuatorModel

    Raises
    ------
    SynthesisError
        A force that depends on something else than position copies and gas
        contents, copies with different initial values, a gas rate not linear in
        the command on each branch, a storage whose x-derivative is not −F_a up to
        a constant, an unmeasurable gas content, or no closed form for x̄ and no
        ``newton_steps``.
    """
    what = f"actuator '{force_output}'"
    Fs, F_a = _output(b, spec, force_output, "actuators")
    u = next((x for x in b.eqs.inputs if x.name == command), None)
    if u is None:
        _fail(b, spec, f"commands: '{command}' is not an input of the plant")
    rates = dict(zip(b.eqs.states, b.eqs.rhs))
    copies, gas = [], []
    for s in sorted(F_a.free_symbols & set(b.eqs.states), key=lambda x: b.eqs.states.index(x)):
        r = rates[s]
        if r.has(u):
            gas.append(s)
        elif is_zero(r - velocity):
            copies.append(s)
        else:
            _fail(b, spec, f"{what} depends on {s}, whose rate {r} is neither the body "
                  f"velocity nor modulated by '{command}'")
    if not copies or not gas:
        _fail(b, spec, f"{what} must depend on the body position and on gas contents "
              f"modulated by '{command}'; found positions {copies}, gas {gas}")
    other = [x for x, r in rates.items() if r.has(u) and x not in gas]
    if other:
        _fail(b, spec, f"'{command}' also drives {other}, which {what} does not contain")
    inits = {_initial(b, c) for c in copies}
    if len(inits) != 1:
        _fail(b, spec, f"the position copies {copies} of {what} start at different values "
              f"{inits}; they stay equal only if they start equal")
    pos = copies[0]
    same = {c: pos for c in copies[1:]}
    F = F_a.xreplace(same)
    K_t = -sympy.diff(F, pos)
    motion = sum((sympy.diff(F_a, c) * rates[c] for c in copies), sympy.Integer(0))
    if not is_zero((motion + K_t * velocity).xreplace(same)):
        raise SynthesisError(f"internal error: the position part of d/dt {force_output} is "
                             "not -K_t*v")
    fields = []
    for s in gas:
        el = _field_of(b, s)
        if el is None or el.energy is None:
            _fail(b, spec, f"the gas content {s} of {what} is not a state of a C-field with an "
                  "energy function")
        if el not in fields:
            fields.append(el)
    H = sum((el.energy.value for el in fields), sympy.Integer(0)).xreplace(same)
    const = sympy.cancel(sympy.diff(H, pos) + F)
    if const.free_symbols & set(b.eqs.states):
        _fail(b, spec, f"the C-fields' energy of {what} does not give its force: "
              f"dH/dx + F_a = {const} depends on the states")
    H_a = H - const * pos
    energies = [el.energy.value.xreplace(same) for el in fields]
    d = sympy.Dummy("d", positive=True)
    psi, g3 = [], []
    for sign in (1, -1):
        row = []
        for s in gas:
            flow = _branch(rates[s], u, sign, d) / (sign * d)
            if flow.has(d):
                flow = sympy.powsimp(sympy.factor_terms(flow))
            if flow.has(d):
                _fail(b, spec, f"the rate of {s} is not linear in '{command}' on the branch "
                      f"{command} {'>=' if sign > 0 else '<'} 0: {rates[s]}")
            row.append(flow.xreplace(same))
        psi.append(tuple(row))
        g3.append(sum((sympy.diff(F, s) * p for s, p in zip(gas, row)),
                      sympy.Integer(0)) / K_t)
    # x̄ and γ_1 = (1/F_a) Σ (μ_i(x) − μ_i(x̄)) Ψ_i   (W_sp = H_a(x) − H_a(x̄))
    mu = [sympy.diff(H_a, s) for s in gas]
    inverses = {s: _inverse_gas(b, spec, s, pos, copies, what) for s in gas}
    to_meas = {s: v for s, (v, _) in inverses.items()}
    pos_meas = pos.xreplace(b.mapping)
    if pos_meas == pos and pos.name not in b.measured:
        _fail(b, spec, f"the position {pos} of {what} is not measured")
    to_meas = {k: v.xreplace({pos: pos_meas}) for k, v in to_meas.items()}
    to_meas[pos] = pos_meas
    for c in copies[1:]:
        to_meas[c] = pos_meas
    root = _equilibrium_root(b, spec, F, pos, tuple(gas), energies, what)
    steps = ()
    if root is not None:
        xbar = root
        check = sympy.simplify(F.xreplace({pos: root}))
        if check != 0:
            raise SynthesisError(f"internal error: the root of {what} does not cancel F_a")
        how = ("closed-form root of F_a(xbar, m) = 0, the one with real chamber energies at "
               "the nominal initial state")
    else:
        if newton_steps is None:
            _fail(b, spec, f"the equilibrium xbar of {what} (F_a(xbar, m) = 0) has no closed "
                  "form; give newton_steps = N to use N Newton iterations from x")
        n = int(newton_steps)
        gas_meas = {k: v for k, v in to_meas.items() if k in gas}
        y_prev, out = pos_meas, []
        for k in range(n):
            y = _fresh(b, spec, f"xbar_{prefix}{k + 1}")
            out.append((y, y_prev + (F / K_t).xreplace({pos: y_prev}).xreplace(gas_meas)))
            y_prev = y
        steps = tuple(out)
        xbar = steps[-1][0]
        how = (f"{n} Newton steps from x on F_a(xbar, m) = 0 (approximate: no closed form; "
               "gamma_1 then misses F_a(xbar)*dxbar/dm)")
    g1 = []
    for row in psi:
        dW = [m_ - m_.xreplace({pos: xbar}) for m_ in mu]
        g1.append(sum((w * p for w, p in zip(dW, row)), sympy.Integer(0)) / F)
    verification = (f"K_t*v = -(position part of d/dt {force_output}) exactly; "
                    f"-dH_a/dx = {force_output} exactly (H_a = C-field energies + "
                    f"({-const})*x); {how}; "
                    + "; ".join(h for _, h in inverses.values()))
    return ActuatorModel(
        force_output=force_output, command=command, force=Fs, force_expr=F_a,
        position_state=pos, position_copies=tuple(copies), gas_states=tuple(gas),
        velocity=velocity, storage=H_a, K_t=K_t, psi=tuple(psi), gamma_1=tuple(g1),
        gamma_3=tuple(g3), equilibrium=xbar if root is not None else None,
        equilibrium_steps=steps, to_measured=to_meas, verification=verification)


def backstepping_step(b, spec):
    """The ``shape_backstepping`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    dec = _latest(b, ShapeDecomposition)
    if dec is None:
        _fail(b, spec, "needs an earlier passive_decomposition step (master, virtual inertia, "
              "slave)")
    commands = tuple(o["commands"])
    ports = {p.element for p in b.graph.ports if p.role == PortRole.COMMAND}
    if len(commands) != 2:
        _fail(b, spec, f"commands must list two valve commands (master, slave); found "
              f"{list(commands)}")
    for c in commands:
        if c not in ports:
            _fail(b, spec, f"commands: '{c}' is not a command port of the model")
    steps = o.get("newton_steps")
    if steps is not None and (steps != int(steps) or steps > 20):
        _fail(b, spec, f"newton_steps must be a whole number from 1 to 20; found {steps}")
    names = (dec.bodies[0], dec.bodies[2])
    acts = []
    for k, (name, c) in enumerate(zip(names, commands)):
        el = b.graph.element(name)
        p = next(x for x in b.eqs.states if x.name == el.state_name(""))
        v = sympy.diff(el.energy.value, p)
        out = next(y.name for y in b.eqs.outputs if b.measured.get(y.name) ==
                   dec.actuator_forces[k])
        acts.append(actuator_model(b, spec, force_output=out, command=c, velocity=v,
                                   newton_steps=steps, prefix=f"{c}_"))
    v_v = dec.velocities[1]
    Kt = tuple(_fresh(b, spec, f"K_t_{c}") for c in commands)
    g = {(k, s, br): _fresh(b, spec, f"gamma_{k}{br}_{c}") for k in (1, 3)
         for s, c in enumerate(commands) for br in ("p", "n")}
    g1 = tuple(_fresh(b, spec, f"gamma_1_{c}") for c in commands)
    g3 = tuple(_fresh(b, spec, f"gamma_3_{c}") for c in commands)
    fz = tuple(_fresh(b, spec, f"F_zeta_{c}") for c in commands)
    fhat = tuple(_fresh(b, spec, f"Fhat_ex1_{c}") for c in commands)
    ut = tuple(_fresh(b, spec, f"u_tilde_{c}") for c in commands)
    u1 = tuple(_fresh(b, spec, f"u_1_{c}") for c in commands)
    stem = dec.operator_measured if isinstance(dec.operator_measured, sympy.Symbol) \
        else dec.operator
    fh_dot = _fresh(b, spec, f"{stem}_dot")
    amp = dec.amplification
    F_d_dot = [sympy.cancel(amp.F_bar_d / dec.operator) * fh_dot,
               sympy.cancel(amp.F_tilde_d / dec.operator) * fh_dot]
    eye = sympy.eye(2)
    try:
        law = backstepping_shape_control(
            M_E=dec.decomposition.M_E, K_a=sympy.diag(*Kt), K_p=o["K_p"] * eye,
            K_d=o["K_d"] * eye, L_z=o["L_z"] * eye, K_z=o["K_z"] * eye,
            Lambda=o["Lambda"] * eye, epsilon=o["epsilon"], q_E=list(dec.q_E),
            V_E=list(dec.V_E), F_zeta=list(fz), F_d_dot=F_d_dot, F_ex_hat=list(fhat))
        cmds = valve_commands(list(ut), Gamma_1=sympy.diag(*g1), Gamma_3=sympy.diag(*g3),
                              V_v=[v_v, v_v])
    except SynthesisError as exc:
        _fail(b, spec, str(exc))
    law = replace(law, commands=cmds)
    bad = [c for c in law.conditions if c.holds is False]
    if bad:
        _fail(b, spec, "the gains violate " + "; ".join(c.describe() for c in bad))
    for c in law.conditions:
        if c.holds is None:
            b.facts.append(f"backstepping condition stated, not proved: {c.describe()}")
    for k, (a, c) in enumerate(zip(acts, commands)):
        for y, e in a.equilibrium_steps:
            b.define(y, e, f"Newton iterate for the equilibrium xbar of '{a.force_output}'")
        b.define(Kt[k], a.K_t.xreplace(a.to_measured), f"tangent stiffness -dF_a/dx of "
                 f"'{a.force_output}' at fixed gas content (Eq 13, corrected)")
        for s, br in ((0, "p"), (1, "n")):
            b.define(g[(3, k, br)], a.gamma_3[s].xreplace(a.to_measured),
                     f"gamma_3 of '{c}' for {c} {'>=' if s == 0 else '<'} 0 (Eq 13)")
            ratio = (a.gamma_1[s] * a.force_expr.xreplace(dict.fromkeys(
                a.position_copies[1:], a.position_state))).xreplace(a.to_measured) / a.force
            b.define(g[(1, k, br)], sympy.Piecewise((g[(3, k, br)], sympy.Eq(a.force, 0)),
                                                    (ratio, True)),
                     f"gamma_1 of '{c}' for {c} {'>=' if s == 0 else '<'} 0 (Eq 12, sign "
                     "corrected; its limit gamma_3 where F_a = 0)")
        b.define(fz[k], a.force - dec.F_d[k], f"F_zeta = {a.force} - {dec.F_d[k]} (Eq 35)")
    for k in range(2):
        b.define(ut[k], law.u_tilde[k], "shape input u~ (Eq 40 corrected, divided by K_t)")
    for k, c in enumerate(commands):
        cond = ut[k] + v_v >= 0
        b.define(g3[k], sympy.Piecewise((g[(3, k, "p")], cond), (g[(3, k, "n")], True)),
                 f"gamma_3 at the branch sgn(u~ + xdot_v) = sgn({c}) (gamma_3 > 0)")
        b.define(g1[k], sympy.Piecewise((g[(1, k, "p")], cond), (g[(1, k, "n")], True)),
                 f"gamma_1 at the branch sgn(u~ + xdot_v) = sgn({c})")
    out = []
    for k, c in enumerate(commands):
        u1_def = ut[k] - (g3[k] / g1[k] - 1) * v_v
        if not is_zero(sympy.expand(cmds.u_1[k] - u1_def), use_simplify=False):
            raise SynthesisError("internal error: u_1 differs from valve_commands' u_1")
        b.define(u1[k], u1_def, "u_1 = u~ - (gamma_3/gamma_1 - 1)*xdot_v (Eq 32, sign "
                 "corrected)")
        expr = u1[k] / g3[k] + v_v / g1[k]
        check = sympy.cancel(expr.xreplace({u1[k]: u1_def}) - (ut[k] + v_v) / g3[k])
        if check != 0:
            raise SynthesisError("internal error: u != (u~ + xdot_v)/gamma_3")
        b.command(c, expr, "valve command u = u_1/gamma_3 + xdot_v/gamma_1 (Eq 27)")
        out.append((c, expr))
    for k in range(2):
        b.states.append(InternalState(fhat[k], law.estimate_rate[k], sympy.Integer(0),
                                      "integrator", sympy.Integer(1),
                                      f"estimate of F_ex1[{k}] (Eq 41, F_ex1 taken constant)"))
    b.estimates.append(DerivativeEstimate(fh_dot, dec.operator_measured,
                                          "backward-difference estimate of the operator "
                                          "force's rate (F_d' = [eta_1, eta - eta_1]*F_h')"))
    _check_measured(b, spec)
    b.facts += [
        "backstepping (Eq 34-42, corrected): V_2' = -[V;q;Z]^T diag(K_d - eps M_E, eps K_p, "
        f"L_z^-1 K_z)[V;q;Z] {'verified exactly' if law.verified else 'NOT verified'}",
        f"exogenous derivative needed: d/dt {dec.operator_measured} (F_h'), estimated by a "
        f"backward difference ({fh_dot})",
        "the estimator (Eq 41) treats F_ex1 (operator, environment and split forces) as "
        "constant; V_2' is exact only while F_ex1' = 0",
        "valve branch: gamma_1, gamma_3 are taken at sgn(u~ + xdot_v), which is sgn(u) "
        "because u = (u~ + xdot_v)/gamma_3, provided gamma_3 > 0 on both branches (stated, "
        "not proved; SEED_MATH Eq 13 [N]); choked/unchoked flow stays exact (Piecewise)",
        "gamma_1 (Eq 12) is 0/0 at x = xbar; its limit there is gamma_3 (L'Hopital with the "
        "Maxwell relation d mu_i/dx = -dF_a/dm_i of H_a), which the law uses where F_a = 0"]
    for a in acts:
        b.facts.append(f"actuator '{a.force_output}': {a.verification}")
    b.results["K_a_u_tilde"] = sympy.ImmutableMatrix(law.K_a_u_tilde)
    b.results["F_ex1_hat_rate"] = sympy.ImmutableMatrix(law.estimate_rate)
    return ShapeBackstepping(actuators=tuple(acts), law=law, K_t=Kt, gamma_1=g1, gamma_3=g3,
                             F_zeta=fz, F_ex_hat=fhat, u_tilde=ut, u_1=u1, F_h_dot=fh_dot,
                             commands=tuple(out))


def _check_measured(b, spec):
    """Every definition, state rate and command uses measured signals and controller symbols."""
    allowed = (set(b.measured.values()) | set(b.eqs.parameters)
               | {d.symbol for d in b.definitions} | {s.symbol for s in b.states}
               | {e.symbol for e in b.estimates} | set(b.objective.new_symbols.values()))
    items = ([(d.expr, f"definition {d.symbol}") for d in b.definitions]
             + [(s.derivative, f"the rate of {s.symbol}") for s in b.states]
             + [(c.expr, f"command {c.name}") for c in b.commands.values()])
    for expr, what in items:
        in_measured(expr, {}, allowed, what=f"[control.{spec.name}] {what}", source=b.src)


# -- step 3: the energy tank ------------------------------------------------------------------
def energy_tank_step(b, spec):
    """The ``shape_energy_tank`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    bs = _latest(b, ShapeBackstepping)
    dec = _latest(b, ShapeDecomposition)
    if bs is None or dec is None:
        _fail(b, spec, "needs earlier passive_decomposition and shape_backstepping steps")
    xf = _fresh(b, spec, "xdot_f")
    T_f = _fresh(b, spec, "T_f")
    weights = tuple(_fresh(b, spec, f"w_{c}") for c, _ in bs.commands)
    for w, g1, g3 in zip(weights, bs.gamma_1, bs.gamma_3):
        b.define(w, g1 / g3, "power weight gamma_1/gamma_3 of the valve port (Eq 28)")
    facts = [(w, "declared: gamma_1/gamma_3 > 0 (SEED_MATH Eq 13 [N]), not proved")
             for w in weights]
    initial = o.get("initial_speed", o["threshold"])
    try:
        tank = energy_tank(
            command_terms=[(w, a.force, u1) for w, a, u1 in zip(weights, bs.actuators, bs.u_1)],
            power_terms=[(dec.F_d[0], -dec.V_E[0]), (dec.F_d[1], -dec.V_E[1])],
            flywheel_speed=xf, threshold=o["threshold"], inertia=o["inertia"], facts=facts,
            initial_speed=initial)
    except SynthesisError as exc:
        _fail(b, spec, str(exc))
    regular = tank.regular
    u1a = tuple(_fresh(b, spec, f"{u1}_applied") for u1 in bs.u_1)
    fdes_a = _fresh(b, spec, f"{dec.F_des}_applied")
    applied = []
    b.define(T_f, tank.torque, "flywheel torque: regular -P_c/xdot_f, emergency "
             "sum(gamma_1/gamma_3 F_a^2)/f_o (Eq 46-48)")
    for k, (c, _) in enumerate(bs.commands):
        b.define(u1a[k], tank.applied_commands[k], "u_1 applied: regular u_1, emergency -F_a "
                 "(Eq 48)")
        applied.append((u1a[k], tank.applied_commands[k]))
    b.define(fdes_a, sympy.Piecewise((dec.F_des, regular), (sympy.Integer(0), True)),
             "F_des applied to the virtual inertia: regular eta*F_h, emergency 0 (F_d := 0, "
             "Eq 48)")
    applied.append((fdes_a, b.definitions[-1].expr))
    for k, (c, _) in enumerate(bs.commands):
        expr = u1a[k] / bs.gamma_3[k] + dec.velocities[1] / bs.gamma_1[k]
        b.command(c, expr, "valve command with the applied u_1 (Eq 27, 48)")
        applied.append((sympy.Symbol(c, real=True), expr))
    v_v = dec.velocities[1]
    for i, s in enumerate(b.states):
        if s.symbol == v_v:
            b.states[i] = InternalState(s.symbol, s.derivative.xreplace({dec.F_des: fdes_a}),
                                        s.initial, s.kind, s.inertia,
                                        s.description + "; F_des switched by the tank")
    b.states.append(InternalState(xf, T_f / tank.inertia, initial, "flywheel", tank.inertia,
                                  "speed of the energy tank's flywheel (Eq 43-48)"))
    _check_measured(b, spec)
    b.facts += [
        f"energy tank (Eq 43-48): {'; '.join(p.statement for p in tank.proofs)} — proved",
        "the emergency proof assumes gamma_1/gamma_3 > 0 for both actuators (declared, not "
        "proved; SEED_MATH shows it numerically for the isothermal model when one chamber "
        "charges and the other vents)",
        f"integral of s_p >= -W_t(0) - {tank.d0_squared} (d0^2 = {tank.d0_squared}) with "
        "W_t = kinetic + sum W_sp (W_sp >= 0)"]
    b.results["tank_bound"] = tank.bound
    b.results["d0_squared"] = tank.d0_squared
    return ShapeEnergyTank(tank=tank, weights=weights, applied=tuple(applied))
