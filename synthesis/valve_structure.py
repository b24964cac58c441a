"""The structure of a passifiable valve on the bond graph (for :mod:`synthesis.passification`).

Finds, from the signal bonds, the detectors' ``at`` and the junction adjacency
(never from element names), the valve's load-pressure 0-junction, its spool
1-junction with the spool mass and force, the spool-position and load-pressure
signals, the spool's own state rows, and resolves the design gains given by
name or value. Every failure is a :class:`SynthesisError` naming the valve and
what the graph has instead. The preconditions are listed in
:mod:`synthesis.passification`.

Examples
--------
>>> from bondgraph import load_model
>>> v = _valve_structure(load_model("servo_valve_ram"), "servo")
>>> v["el"].label, v["detector"].name, v["pressure"].name, v["inertia"].name
('MSf:servo', 'pos', 'P_load', 'mass')
"""

from __future__ import annotations

import re

import sympy

from bondgraph.causality import assign_causality
from bondgraph.elements import BondGraph, Element, ElementKind
from bondgraph.equations import derive_state_equations
from bondgraph.expressions import parse_expression

from ._convert import as_expr
from .errors import SynthesisError
from .signs import is_zero

__all__: list[str] = []

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _where(graph: BondGraph) -> str:
    return graph.source or graph.name


def _junction_of(graph: BondGraph, at: str | None, kind: ElementKind) -> str | None:
    """The junction of ``kind`` a detector's ``at`` names (directly, or a bond's end there)."""
    if at is None:
        return None
    try:
        el = graph.element(at)
    except KeyError:
        el = None
    if el is not None:
        return el.name if el.kind is kind else None
    try:
        bond = graph.bond(at)
    except KeyError:
        return None
    for end in (bond.tail.element, bond.head.element):
        if graph.element(end).kind is kind:
            return end
    return None


def _spool_parts(graph: BondGraph, valve: Element, detector: Element):
    """(junction, I element, Se element) of the spool, or raise."""
    where = _where(graph)
    junction = _junction_of(graph, detector.at, ElementKind.ONE)
    if junction is None:
        raise SynthesisError(f"{where}: {valve.label}: the spool position {detector.label} "
                             f"reads '{detector.at}', which is not a 1-junction; the spool "
                             "position must integrate the velocity of the spool's 1-junction")
    inertias, efforts, others = [], [], []
    for b in graph.bonds_at(junction):
        el = graph.element(b.other(junction).element)
        if el.kind is ElementKind.I:
            inertias.append(el)
        elif el.kind is ElementKind.SE and el.effort is None:
            efforts.append(el)
        else:
            others.append(el)
    if len(inertias) != 1 or len(efforts) != 1 or others:
        found = ", ".join(graph.element(b.other(junction).element).label
                          for b in graph.bonds_at(junction))
        raise SynthesisError(f"{where}: {valve.label}: the spool junction 1:{junction} (read by "
                             f"{detector.label}) must carry exactly one I (the spool mass) and "
                             f"one effort source without a law (the spool force) and nothing "
                             f"else; it carries {found} — model the spool as a bare mass "
                             "driven by a force (springs and damping belong to the control law)")
    return junction, inertias[0], efforts[0]


def _find_signals(graph: BondGraph, valve: Element, load_junction: str, valve_bond):
    """(spool detector, load-pressure detector or None) among the signals into the valve."""
    where = _where(graph)
    spool, pressure, other = [], [], []
    for sig in graph.signals_to(valve.name):
        try:
            el = graph.element(sig.source)
        except KeyError:
            other.append(sig.source)
            continue
        if el.kind is ElementKind.DF and el.integrate:
            spool.append(el)
        elif el.kind is ElementKind.DE and not el.integrate and (
                el.at in (load_junction, valve_bond.name)):
            pressure.append(el)
        else:
            other.append(el.label)
    if not spool:
        raise SynthesisError(f"{where}: {valve.label}: no spool-position signal — expected an "
                             "integrated Df (integrate = true) at the spool's 1-junction, "
                             "signal-bonded to the valve; the passification needs the spool "
                             "to be a mass driven by a force")
    if len(spool) > 1:
        names = ", ".join(e.label for e in spool)
        raise SynthesisError(f"{where}: {valve.label}: several spool-position signals ({names}); "
                             "a single-stage valve has one spool (multi-stage valves are not "
                             "supported yet)")
    if other:
        raise SynthesisError(f"{where}: {valve.label}: the law receives signals other than the "
                             f"spool position and the load pressure: {', '.join(other)}")
    if len(pressure) > 1:
        raise SynthesisError(f"{where}: {valve.label}: several load-pressure detectors "
                             f"({', '.join(e.label for e in pressure)}); expected one")
    return spool[0], (pressure[0] if pressure else None)


def _mass(graph: BondGraph, valve: Element, inertia: Element, p: sympy.Symbol, eqs):
    """ε from the spool's energy p²/(2ε), or raise."""
    where = _where(graph)
    h = sympy.diff(eqs.energy, p)          # the flow of the I: ∂H/∂p
    inv = sympy.cancel(sympy.diff(h, p))
    if (p in inv.free_symbols or not is_zero(h - inv * p) or inv.is_positive is not True):
        raise SynthesisError(f"{where}: {valve.label}: the spool {inertia.label} must be a "
                             f"constant positive mass (energy p**2/(2*epsilon)); its flow is "
                             f"{h}")
    return sympy.cancel(1 / inv)


def _resolve(graph: BondGraph, value, what: str, names: dict, nonneg: bool = False):
    """A gain given as a sympy expression, a parameter name or an expression string."""
    if isinstance(value, str):
        if _IDENT.match(value):
            if value in names:
                return names[value]
            sym = (sympy.Symbol(value, real=True, nonnegative=True) if nonneg
                   else sympy.Symbol(value, positive=True))
            names[value] = sym
            return sym
        return parse_expression(value, names, where=what, source=graph.source)
    return as_expr(value)


def _fresh(graph: BondGraph, name: str, taken: set) -> sympy.Symbol:
    if name in taken:
        raise SynthesisError(f"{_where(graph)}: the name '{name}' that the passification uses "
                             "for a signal is already a name in the model; rename it there "
                             "(or choose another command name)")
    taken.add(name)
    return sympy.Symbol(name, real=True)


def _valve_structure(graph: BondGraph, valve: str) -> dict:
    """The valve, its spool and detectors, and its law Q_L(x_v, P_L) into the load junction."""
    where = _where(graph)
    try:
        el = graph.element(valve)
    except KeyError:
        raise SynthesisError(f"{where}: there is no element '{valve}' to passify") from None
    if el.kind not in (ElementKind.MSF, ElementKind.MR):
        raise SynthesisError(f"{where}: {el.label} is not a modulated flow source (MSf) or an "
                             "MR; the passification transform applies to a valve whose flow "
                             "law is modulated by its spool position")
    bonds = graph.bonds_at(el.name)
    if len(bonds) != 1:
        raise SynthesisError(f"{where}: {el.label} has {len(bonds)} power bonds; expected one")
    bond = bonds[0]
    load_junction = bond.other(el.name).element
    if graph.element(load_junction).kind is not ElementKind.ZERO:
        raise SynthesisError(f"{where}: {el.label}: its bond reaches "
                             f"{graph.element(load_junction).label}, not a 0-junction; the "
                             "valve must feed a load-pressure 0-junction")
    detector, pressure = _find_signals(graph, el, load_junction, bond)
    junction, inertia, force = _spool_parts(graph, el, detector)

    # the load-flow law Q_L(x_v, P_L), oriented into the load junction
    params = {p.name: p.symbol for p in graph.parameters}
    out_sign = 1 if bond.tail.element == el.name else -1
    if el.kind is ElementKind.MSF:
        if el.flow is None:
            raise SynthesisError(f"{where}: {el.label} has no flow law")
        law = el.flow.value
        xv = next((s for s in law.free_symbols if s.name == detector.name), None)
        if pressure is None:
            raise SynthesisError(f"{where}: {el.label}: no load-pressure signal — expected a De "
                                 f"at 0:{load_junction} (or at the valve's bond) signal-bonded "
                                 "to the valve")
        pl = next((s for s in law.free_symbols if s.name == pressure.name), None)
        if pl is None:
            pl = sympy.Symbol(pressure.name, real=True)
        flow = out_sign * law
    else:
        if el.flow is None:
            raise SynthesisError(f"{where}: {el.label}: an MR valve needs a flow law in e "
                                 "(its bond effort, the load pressure)")
        law = el.flow.value
        xv = next((s for s in law.free_symbols if s.name == detector.name), None)
        e_sym = next((s for s in law.free_symbols if s.name == "e"), sympy.Symbol("e", real=True))
        name = pressure.name if pressure is not None else f"P_{load_junction}"
        pl = sympy.Symbol(name, real=True)
        # the law's f is the flow INTO the MR (power e*f positive into it, whichever way the
        # bond is drawn), so the flow it delivers to the junction is -f, at pressure e
        flow = -law.xreplace({e_sym: pl})
        if pressure is not None:
            flow = flow.xreplace({s: pl for s in law.free_symbols if s.name == pressure.name})
    if xv is None:
        raise SynthesisError(f"{where}: {el.label}: the law {law} does not use the spool "
                             f"position {detector.name}")
    extra = {s for s in flow.free_symbols if s not in (xv, pl) and s.name not in params}
    if extra:
        raise SynthesisError(f"{where}: {el.label}: the law uses "
                             f"{', '.join(sorted(map(str, extra)))} besides the spool position, "
                             "the load pressure and parameters")
    return dict(el=el, load_junction=load_junction, detector=detector, pressure=pressure,
                junction=junction, inertia=inertia, force=force, params=params, law=law,
                flow=flow, xv=xv, pl=pl)


def _spool_rows(graph: BondGraph, el: Element, inertia: Element, detector: Element,
                force: Element):
    """(equations, p, x, ẋ_v row, ε, c_u) of the spool: d/dt p = c_u u, d/dt x = p/ε."""
    where = _where(graph)
    causality = assign_causality(graph)
    eqs = derive_state_equations(graph, causality)
    p = next((s for s in eqs.states if s.name == inertia.state_name()), None)
    x = next((s for s in eqs.states if s.name == detector.name), None)
    u_in = next((s for s in eqs.inputs if s.name == force.name), None)
    if p is None or x is None or u_in is None:
        raise SynthesisError(f"{where}: {el.label}: the spool {inertia.label} and its position "
                             f"{detector.label} must be states and {force.label} an input of "
                             "the state equations (integral causality)")
    eps = _mass(graph, el, inertia, p, eqs)
    row = dict(zip(eqs.states, eqs.rhs))
    p_rhs, x_rhs = row[p], row[x]
    c_u = sympy.diff(p_rhs, u_in)
    if c_u not in (1, -1) or not is_zero(p_rhs - c_u * u_in):
        raise SynthesisError(f"{where}: {el.label}: the spool momentum obeys d/dt {p} = {p_rhs}; "
                             f"a bare mass driven by {force.label} gives +-{u_in}")
    if not is_zero(x_rhs - p / eps):
        raise SynthesisError(f"{where}: {el.label}: d/dt {x} = {x_rhs} is not the spool "
                             f"velocity {p}/{eps}")
    return eqs, p, x, x_rhs, eps, c_u


def _spring_and_g2(graph: BondGraph, b, a, eps, gamma_v, g2, names: dict):
    """(γ_v, g₂) resolved ("critical": γ_v = B/(4ε)); B, A, γ_v shown positive, g₂ >= 0."""
    where = _where(graph)
    if isinstance(gamma_v, str) and gamma_v == "critical":
        gv = b / (4 * eps)
    else:
        gv = _resolve(graph, gamma_v, "the spring rate gamma_v", names)
    g_2 = _resolve(graph, g2, "the robustness gain g2", names, nonneg=True)
    for label, val in (("B", b), ("A", a), ("gamma_v", gv)):
        if val.is_positive is not True:
            raise SynthesisError(f"{where}: the passification gain {label} = {val} is not shown "
                                 "positive; give a positive expression or a parameter with "
                                 "assume = [\"positive\"]")
    if g_2.is_nonnegative is not True:
        raise SynthesisError(f"{where}: the robustness gain g2 = {g_2} is not shown nonnegative")
    return gv, g_2


# -- the procedure ----------------------------------------------------------------------------
