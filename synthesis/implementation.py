"""The pipeline's ``flywheel`` step: map a coordinated plant onto :func:`flywheel_controller`.

After a ``passify_valve`` and a ``coordination_law`` step through the valve's
command, this step builds the intrinsically passive controller of the first
seed's §5.2 for *any* plant of the same structure:

1. **Ports from the supply rate** (Corollary 1, Eq 24). The master is the
   junction of ``master_command`` (a command source); its flow, in a measured
   signal, is the master velocity v_m, and the operator source bonded there
   carries the master's power scaling ρ — the coefficient of its power in the
   closed loop's supply rate s. The controller must supply what the plant's
   parts do not: s_c = s − ρ·(power of the master junction's sources) −
   s_valve, and this must split as −κ(F_s v_s + c_m F_m v_m) with κ the
   passified valve's power scaling: then c_s = 1 and c_m = ρ/κ.
2. **The controller** (:func:`synthesis.flywheel.flywheel_controller`) with
   E the coordination output, Ė from the coordination step, the free gains
   solved for skew-symmetry (Eq 31), the flywheel and its saturation (Eq 30).
3. **Flywheel initialisation** (corrected Eq 37) from ``bounds`` (upper bounds
   of measured signals; the flow gain's lower bound is the minimum of its
   magnitude over the bounded box, on a grid of 401 points per bounded signal
   and both spool signs), ``initial_error`` and the energy ``margin``.
4. **Haptic property** (corrected Eq 41): the master dynamics at E = 0 with the
   static valve, the measured load written in the plant's inputs.
5. **Certificate of the closed loop** (Theorem 4): parts — the passified valve
   (weight 1), the controller (weight κ, lossless: ψᵀΩψ = 0) and the master's
   inertia (weight ρ) — composed with F_s, F_m and v_m connected; the weighted
   supplies must add up to s exactly (:func:`synthesis.compose.compose`).

The certificate assumes the controller's flow gain equals the plant's
(σ = sgn x_v); while they differ — the demanded and actual spool signs
disagree — the skew defect γE x_v(K̄_ctrl − K̄)/A_p remains (SEED_MATH,
"Implementation subtleties"); this is stated in the law's facts.
"""

from __future__ import annotations

import itertools
import math

import sympy

from bondgraph.elements import ElementKind, PortRole
from bondgraph.parameters import parameter_values

from .control_law import InternalState
from .errors import SynthesisError
from .flywheel import ControllerPort, flywheel_controller
from .passivity import System, verify_passivity
from .valve_coordination import ValveCoordinationLaw

__all__ = ["flywheel_step"]


def _fresh(b, name: str) -> sympy.Symbol:
    taken = {p.name for p in b.graph.parameters} | {y.name for y in b.eqs.outputs} \
        | {s.name for s in b.eqs.states} | {u.name for u in b.eqs.inputs}
    if name in taken:
        raise SynthesisError(f"{b.src}: the flywheel step needs the name '{name}', which the "
                             "model already uses; rename the model's object")
    return sympy.Symbol(name, real=True)


def _master_junction(b, command: str):
    g = b.graph
    bonds = g.bonds_at(command)
    if len(bonds) != 1:
        raise SynthesisError(f"{b.src}: master command '{command}' must have one power bond")
    bond = bonds[0]
    junction = bond.head.element if bond.tail.element == command else bond.tail.element
    if g.element(junction).kind is not ElementKind.ONE:
        raise SynthesisError(f"{b.src}: master command '{command}' must be bonded to a "
                             f"1-junction (a common velocity); it is bonded to '{junction}'")
    flow = b.eqs_src.bond_variables[f"f_{bond.name}"].xreplace(b.source_laws)
    return junction, flow


def _sources_at(b, junction: str):
    """(input symbol, sign, element) of the effort sources bonded at ``junction``."""
    inputs = {u.name: u for u in b.eqs.inputs}
    out = []
    for bond in b.graph.bonds_at(junction):
        other = bond.tail.element if bond.head.element == junction else bond.head.element
        el = b.graph.element(other)
        if el.kind is ElementKind.SE and other in inputs:
            sign = 1 if bond.head.element == junction else -1
            out.append((inputs[other], sign, el))
    return out


def _inertia_at(b, junction: str):
    for bond in b.graph.bonds_at(junction):
        other = bond.tail.element if bond.head.element == junction else bond.head.element
        el = b.graph.element(other)
        if el.kind is ElementKind.I:
            return el
    raise SynthesisError(f"{b.src}: the master junction '{junction}' has no I element (the "
                         "master's inertia)")


def _energy(el, p: sympy.Symbol) -> sympy.Expr:
    """The I element's energy in its momentum ``p``: declared, or the integral of its ``flow``."""
    if el.energy is not None:
        return el.energy.value
    q = sympy.Dummy("p", real=True)
    return sympy.integrate(el.flow.value.xreplace({p: q}), (q, 0, p))


def _values(b) -> dict:
    vals = parameter_values(b.graph)
    return {p.symbol: vals[p.name] for p in b.graph.parameters if p.name in vals}


def _flow_gain_floor(b, coord: ValveCoordinationLaw, upper: dict) -> float:
    """min |K̄| over |signal| <= bound, both spool signs, on a grid (numeric)."""
    expr = coord.flow_gain_expr.xreplace(_values(b))
    grids = [[(-1 + 2 * i / 400) * float(bound) for i in range(401)] for bound in upper.values()]
    syms = list(upper)
    free = expr.free_symbols - set(syms) - {coord.sigma}
    if free:
        raise SynthesisError(f"{b.src}: the flow gain {coord.flow_gain_expr} depends on "
                             f"{', '.join(sorted(map(str, free)))}, which [control.*].bounds does "
                             "not bound")
    f = sympy.lambdify([coord.sigma, *syms], expr, "math")
    low = math.inf
    for sigma in (1, -1):
        for point in itertools.product(*grids):
            low = min(low, abs(float(f(sigma, *point))))
    if not low > 0:
        raise SynthesisError(f"{b.src}: the flow gain vanishes inside the bounds {upper}; "
                             "lower the bound of the load")
    return low


def _break_sign_cycle(b, coord: ValveCoordinationLaw, gains: dict) -> None:
    """σ uses a gain that is solved in K̄(σ): evaluate that gain at the forward branch σ = +1.

    (Eq 25 with Eq 31: λ = γK̄_q²/(K_spA_p²) and K̄_q = K̄_q(sgn Q_L^d) with
    Q_L^d ∝ λE + αq̇ — circular as written; σ := sgn(λ(K̄(+1))E + αq̇) is
    explicit and equals the paper's choice whenever both branches agree.)
    """
    cyclic = {g: v for g, v in gains.items() if g in coord.sigma_expr.free_symbols}
    if not cyclic:
        return
    forward = coord.flow_gain_expr.xreplace({coord.sigma: 1})
    sub = {g: v.xreplace({coord.flow_gain: forward}) for g, v in cyclic.items()}
    for i, d in enumerate(b.definitions):
        if d.symbol == coord.sigma:
            b.definitions[i] = type(d)(d.symbol, d.expr.xreplace(sub), d.description +
                                       "; the gain in it evaluated at the forward branch "
                                       "(sigma = +1), which breaks the cycle sigma -> gain")
    b.facts.append(f"{coord.sigma} uses {', '.join(map(str, cyclic))} evaluated with the "
                   f"forward-branch flow gain: {', '.join(map(str, cyclic))} depends on "
                   f"{coord.flow_gain}(sigma), so the demanded-flow sign of Eq 25 is circular "
                   "as written")


def flywheel_step(b, spec):
    """Run the ``flywheel`` procedure on the pipeline's build state ``b``."""
    o = spec.options
    coord = next((r for r in reversed(list(b.laws.values()))
                  if isinstance(r, ValveCoordinationLaw)), None)
    if coord is None:
        raise SynthesisError(f"{b.src}: [control.{spec.name}] needs an earlier "
                             "coordination_law step through a passified valve's command")
    pv = b.valves[coord.command]
    mc = o["master_command"]
    if mc not in {p.element for p in b.graph.ports if p.role == PortRole.COMMAND}:
        raise SynthesisError(f"{b.src}: [control.{spec.name}].master_command '{mc}' is not a "
                             "command port of the model")
    if b.graph.element(mc).kind is not ElementKind.SE:
        raise SynthesisError(f"{b.src}: [control.{spec.name}].master_command '{mc}' is a "
                             f"{b.graph.element(mc).kind.value}; the master's command must be an "
                             "effort source (Se: a motor force or torque) on the master's "
                             "1-junction")
    junction, flow = _master_junction(b, mc)
    vm = flow.xreplace(b.mapping)
    if not isinstance(vm, sympy.Symbol) or vm not in b.measured.values():
        raise SynthesisError(f"{b.src}: the master velocity {flow} is not a measured signal; "
                             "measure an output equal to it")
    sources = _sources_at(b, junction)
    operators = {p.element for p in b.graph.ports if p.role == PortRole.OPERATOR}
    op = [(u, sgn) for u, sgn, el in sources if el.name in operators]
    if len(op) != 1:
        raise SynthesisError(f"{b.src}: the master junction '{junction}' must carry exactly "
                             f"one operator port; found {len(op)}")
    supply = b.objective.supply if b.objective.supply is not None else next(
        h for y, h in zip(b.eqs_src.outputs, b.eqs_src.output_map)
        if y.name == b.objective.supply_name)
    s = b.plant_expr(supply)
    op_sym, op_sign = op[0]
    rho = sympy.cancel(sympy.diff(s, op_sym) / (op_sign * vm))
    if rho.free_symbols - set(b.eqs.parameters):
        raise SynthesisError(f"{b.src}: the operator's power scaling in the supply rate is "
                             f"{rho}, not a constant")
    master_power = sum(sgn * u * vm for u, sgn, _ in sources)
    s_valve = pv.supply.expr
    kappa = pv.power_scaling
    fm = next(u for u, _, el in sources if el.name == mc)
    fm_sign = next(sgn for _, sgn, el in sources if el.name == mc)
    inertia_el = _inertia_at(b, junction)
    others = _other_storages(b, {pv.spool, inertia_el.name})
    s_c = s - rho * master_power - s_valve - sum(e * f for _, _, _, e, f in others)
    left = sympy.simplify(s_c + kappa * (pv.F_x * pv.x_v) + rho * fm_sign * fm * vm)
    if left != 0:
        raise SynthesisError(f"{b.src}: the supply rate does not split into the plant's parts "
                             f"and the controller's two ports; left over: {left}")
    c_m = sympy.cancel(rho * fm_sign / kappa)
    fdot = _fresh(b, "fdot")
    vbar = _fresh(b, "vbar")
    master = ControllerPort(mc, fm, vm, c_m, None)
    slave = ControllerPort(coord.command, pv.F_x, pv.x_v, 1, coord.law)
    known = {**{q.name: q.symbol for q in b.graph.parameters}, **b.objective.new_symbols}
    missing = [n for n in o["free"] if n not in known]
    if missing:
        raise SynthesisError(f"{b.src}: [control.{spec.name}].free: {', '.join(missing)} is "
                             "neither a parameter nor a gain of an earlier step")
    fc = flywheel_controller(error=coord.output_symbol, error_rate=coord.rate,
                             ports=[master, slave], master=mc, slave=coord.command,
                             storage_gain=o["storage_gain"], flywheel_inertia=o["inertia"],
                             flywheel_speed=fdot, saturated_speed=vbar,
                             threshold=o["threshold"], free_gains=[known[n] for n in o["free"]])
    for gain, value in fc.gains.items():
        b.define(gain, value, "solved from the skew-symmetry of Omega (Eq 31)")
    _break_sign_cycle(b, coord, fc.gains)
    b.define(vbar, fc.saturation, "saturated flywheel speed (Eq 30, sgn(0) := +1)")
    b.define(pv.F_x, fc.slave_command, f"valve command of '{pv.valve}' (row of Omega, Eq 28)")
    b.command(mc, fc.master_command, "master command (row of Omega, Eq 28)")
    # corrected Eq 37
    initial = o["threshold"]
    if "initial_error" in o:
        upper = {}
        for k, v in (o.get("bounds") or {}).items():
            sym = b.measured.get(k)
            if sym is None:
                raise SynthesisError(f"{b.src}: [control.{spec.name}].bounds: '{k}' is not a "
                                     "measured signal")
            upper[sym] = v
        floor = _flow_gain_floor(b, coord, {k: float(v.xreplace(_values(b)))
                                            for k, v in upper.items()})
        floor = sympy.Float(floor, 6)
        margin = sympy.nsimplify(o.get("margin", 1.0), rational=True)
        bound = fc.kappa_bound(upper=upper, lower={coord.flow_gain: floor}) \
            * sympy.Abs(o["initial_error"])
        initial = sympy.sqrt(fc.threshold ** 2 + 2 * margin * bound / fc.flywheel_inertia)
        E, mf, f0 = coord.output_symbol, fc.flywheel_inertia, fc.threshold
        b.facts.append(f"flywheel initialisation (corrected Eq 37): 1/2*{mf}*({fdot}(0)**2 - "
                       f"{f0}**2) = {margin}*sup|kappa_f|*|{E}(0)| with kappa_f = "
                       f"{fc.flywheel_power_coefficient}, |{coord.flow_gain}| >= {float(floor):.6g}"
                       f" (grid minimum over the bounds), {E}(0) = {o['initial_error']}")
    b.results["flywheel_initial_speed"] = initial
    b.results["flywheel_power_coefficient"] = fc.flywheel_power_coefficient
    b.states.append(InternalState(fdot, fc.flywheel_acceleration, initial, "flywheel",
                                  fc.flywheel_inertia, "speed of the fictitious flywheel"))
    # corrected Eq 41
    p = next(x for x in b.eqs.states if x.name == f"p_{inertia_el.name}")
    inertia = 1 / sympy.diff(_energy(inertia_el, p), p, 2)
    load = {y: h for y, h in zip(b.eqs.outputs, b.eqs.output_map)
            if y in fc.coordinated_master_command.free_symbols and y not in (vm, pv.x_v)}
    haptic = fc.haptic_dynamics(load=load, inertia=inertia, operator_force=op_sign * op_sym,
                                command_sign=fm_sign)
    b.facts.append(f"haptic property at E = 0 (corrected Eq 41): {haptic.equation}")
    b.facts.append(f"the certificate assumes the controller's {coord.flow_gain} equals the "
                   f"valve's Q/{pv.x_v} ({coord.sigma} = sgn({pv.x_v})); while the demanded and "
                   f"actual spool signs differ, {fc.storage_gain}*{coord.output_symbol} times the "
                   f"difference of the two rates of {coord.output_symbol} is left as a skew "
                   "defect (SEED_MATH, implementation subtleties)")
    _certificate_parts(b, pv, fc, kappa, rho, vm, p, inertia_el, sources, supply, others)
    b.results["haptic"] = haptic.equation
    b.results["haptic_command"] = sympy.Eq(sympy.Symbol(mc, real=True),
                                           fm_sign * haptic.command)
    return fc


def _other_storages(b, covered: set):
    """(element, state, energy, effort, flow) of the one-port storages not in ``covered``.

    Effort and flow are the element's bond variables in measured signals where
    a measured output provides them (the power is into the element).
    """
    out = []
    for el in b.graph.elements_of(ElementKind.I, ElementKind.C):
        if el.name in covered:
            continue
        (bond,) = b.graph.bonds_at(el.name)
        state = next(x for x in b.eqs.states if x.name in (f"p_{el.name}", f"q_{el.name}"))
        sign = 1 if bond.head.element == el.name else -1
        e = b.plant_expr(b.eqs_src.bond_variables[f"e_{bond.name}"])
        f = b.plant_expr(b.eqs_src.bond_variables[f"f_{bond.name}"])
        # the element's own share of the plant's stored energy (one-port: its state only)
        energy = sympy.Add(*[t for t in sympy.Add.make_args(b.eqs.energy)
                             if state in t.free_symbols])
        if energy.free_symbols & (set(b.eqs.states) - {state}):
            raise SynthesisError(f"{b.src}: the stored energy of '{el.name}' is coupled to "
                                 "other states; the closed loop's certificate needs it separate")
        out.append((el, state, energy, sign * e, f))
    return out


def _certificate_parts(b, pv, fc, kappa, rho, vm, p, inertia_el, sources, supply, others):
    E, fdot = fc.error, fc.flywheel_speed
    ctrl_inputs = tuple(sorted((fc.error_rate.free_symbols | fc.flywheel_acceleration.free_symbols)
                               - {E, fdot} - set(b.eqs.parameters) - set(fc.gains), key=str))
    ctrl = System((E, fdot), ctrl_inputs,
                  sympy.Matrix([fc.error_rate, fc.flywheel_acceleration]))
    res = verify_passivity(ctrl, fc.storage, -fc.port_power, samples=50)
    if not res.holds:
        raise SynthesisError(f"internal error: the flywheel controller is not certified: "
                             f"{res.reason}")
    u_syms = [u for u, _, _ in sources]
    rows = [r for x, r in zip(b.eqs.states, b.eqs.rhs) if x == p]
    master = System((p,), tuple(u_syms), sympy.Matrix(rows))
    m_energy = _energy(inertia_el, p)
    m_supply = sum(sgn * u for u, sgn, _ in sources) * sympy.diff(m_energy, p)
    mres = verify_passivity(master, m_energy, m_supply, samples=50)
    if not mres.holds:
        raise SynthesisError(f"internal error: the master inertia is not certified: "
                             f"{mres.reason}")
    b.parts += [("controller", res.certificate, kappa), ("master " + inertia_el.name,
                                                        mres.certificate, rho)]
    storage_connections = {}
    for el, state, energy, effort, flow in others:
        # a C is driven by its flow, an I by its effort; the supply is the port power
        driven_by_flow = el.kind is ElementKind.C
        v = sympy.Symbol(f"{'flow' if driven_by_flow else 'effort'}_{el.name}", real=True)
        conj = sympy.diff(energy, state)
        part = verify_passivity(System((state,), (v,), sympy.Matrix([v])), energy,
                                conj * v, samples=50)
        if not part.holds:
            raise SynthesisError(f"{b.src}: the storage element '{el.name}' is not certified "
                                 f"lossless with supply {conj}*{v}: {part.reason}")
        b.parts.append((f"storage {el.name}", part.certificate, sympy.Integer(1)))
        storage_connections[v] = flow if driven_by_flow else effort
    vm_plant = sympy.diff(m_energy, p)
    fm = fc.master.command
    b.connections = {**storage_connections, pv.F_x: fc.slave_command.xreplace({vm: vm_plant}),
                     fm: fc.master_command.xreplace({vm: vm_plant}), vm: vm_plant}
    b.closed_supply = b.plant_expr(supply).xreplace({vm: vm_plant})
