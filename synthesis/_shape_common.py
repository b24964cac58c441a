"""Helpers shared by the pneumatic shape-system steps (private).

Build-state look-ups (junctions, sources, outputs, rates along the plant,
initial values, parameter values, the supply rate) used by
:mod:`synthesis.shape_steps` and :mod:`synthesis.actuator_model`.
"""

from __future__ import annotations

import sympy

from bondgraph.elements import ElementKind
from bondgraph.parameters import parameter_values

from .errors import SynthesisError


def _txt(val):
    if isinstance(val, sympy.MatrixBase):
        return [str(x) for x in val]
    if isinstance(val, (tuple, list)):
        return [_txt(x) for x in val]
    if isinstance(val, sympy.Basic):
        return str(val)
    return val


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
