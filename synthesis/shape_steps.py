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
Newton iterations from x (x̄ is then the implicit root, the iterations how the
controller evaluates it; the certificate proves ∂H_a/∂x vanishes on
F_a(x̄, m) = 0, :mod:`synthesis.implicit_equilibrium`).

Examples
--------
The steps are registered as procedures; a model selects them in ``[control]``
(the pneumatic teleoperator in ``models/`` runs all three):

>>> from synthesis.procedures import PROCEDURES
>>> sorted(PROCEDURE_NAMES)
['passive_decomposition', 'shape_backstepping', 'shape_energy_tank']
>>> PROCEDURES["shape_backstepping"]["commands"]
('names', True)

References
----------
V. Durbha and P. Y. Li, "Passive bilateral tele-operation and human power
amplification with pneumatic actuators", ASME DSCC 2009: Eq 12, 13, 15–48 as
corrected in ``SEED_MATH.md`` ("Paper 002").
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import sympy

from bondgraph.elements import PortRole

from .backstepping import BacksteppingLaw, backstepping_shape_control, valve_commands
from .control_law import DerivativeEstimate, InternalState
from .decomposition import PassiveDecomposition, model_inertia, passive_decomposition
from .energy_tank import EnergyTank, PowerAmplification, amplification_split, energy_tank
from ._shape_common import (_fail, _fresh, _initial, _junction, _latest, _output,
                            _rate, _sources, _supply, _txt)
from .actuator_model import ActuatorModel, actuator_model
from .tank_certificate import tank_certificate
from .errors import SynthesisError
from .measurement import in_measured
from .signs import is_zero

__all__ = ["ActuatorModel", "ShapeDecomposition", "ShapeBackstepping", "ShapeEnergyTank",
           "actuator_model", "decomposition_step", "backstepping_step", "energy_tank_step",
           "PROCEDURE_NAMES"]

#: the procedure names these steps are registered under (synthesis.procedures)
PROCEDURE_NAMES = ("passive_decomposition", "shape_backstepping", "shape_energy_tank")


# -- result objects ------------------------------------------------------------------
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
    coordination = _difference_output(b, spec, positions)
    if coordination is not None:
        b.results["coordination_output"] = sympy.Symbol(coordination, real=True)
    b.results["F_ex1"] = sympy.ImmutableMatrix(F_ex1)
    return ShapeDecomposition(
        decomposition=dec, amplification=amp, bodies=(names[0], "virtual", names[1]),
        positions=(pos_meas[0], x_v, pos_meas[1]), velocities=(vel_meas[0], v_v, vel_meas[1]),
        actuator_forces=(Fam, Fas), actuator_exprs=tuple(fa_plant), operator=F_h,
        operator_measured=F_h_meas, q_E=q_E, V_E=V_E, F_d=F_dsym, F_des=F_des,
        F_ex1=sympy.ImmutableMatrix(F_ex1), virtual_inertia=M_v,
        virtual_force=virtual_force, supply_rate=amp.supply_rate)


# -- step 2: the actuators and the backstepping law ---------------------------------------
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
def _difference_output(b, spec, positions) -> str | None:
    """A declared output equal to ``positions[0] − positions[1]`` (the coordination error), or None."""
    x_m = _output(b, spec, positions[0], "positions")[1]
    x_s = _output(b, spec, positions[1], "positions")[1]
    for y, h in zip(b.eqs.outputs, b.eqs.output_map):
        if y.name not in positions and h.free_symbols and is_zero(h - (x_m - x_s)):
            return y.name
    return None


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
    virtual_rate = next(s.derivative for s in b.states if s.symbol == v_v)
    b.certificate = tank_certificate(b, dec, bs, ShapeEnergyTank(tank, weights, ()),
                                     flywheel_speed=xf, torque=T_f, applied_u1=u1a,
                                     applied_fdes=fdes_a, virtual_rate=virtual_rate)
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
