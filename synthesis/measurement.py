"""Rewriting a law from plant variables into the signals the controller measures.

The derivations work in the plant's states and inputs (``p_joystick``,
``F_env``); a controller reads declared outputs (``qdot``, ``P_L``). A measured
output whose expression is a nonzero parameter coefficient times one state or
input, ``y = c·v``, lets every occurrence of ``v`` be replaced by ``y/c``; an
output that *is* a state keeps it; an output ``y = c·w + r(x)`` that is linear
in one exogenous input ``w`` (a load pressure that sums an environment force
and a contact spring's force) replaces ``w`` by ``(y − r(x))/c``. What is left that no measured output
covers is reported by name.

Examples
--------
>>> from bondgraph import load_model, assign_causality, derive_state_equations
>>> g = load_model("handwheel_servo_ram")
>>> eqs = derive_state_equations(g, assign_causality(g))
>>> m = measurement_map(eqs, ["theta", "omega", "P"])
>>> sorted((str(k), str(v)) for k, v in m.items())
[('load', 'A_c*P'), ('p_wheel_inertia', 'J_w*omega')]
"""

from __future__ import annotations

from typing import Iterable, Mapping

import sympy

from bondgraph.equations import StateEquations

from .errors import SynthesisError

__all__ = ["measurement_map", "in_measured"]


def measurement_map(eqs: StateEquations, measured: Iterable[str]) -> dict:
    """Plant variable → expression in a measured output, for outputs ``y = c·v``.

    Parameters
    ----------
    eqs : StateEquations
    measured : iterable of str
        Names of declared outputs.

    Returns
    -------
    dict of Symbol to Expr
        Only the variables that need replacing (an output equal to a state of
        the same name maps to nothing).
    """
    params = set(eqs.parameters)
    out_syms = {y.name: (y, h) for y, h in zip(eqs.outputs, eqs.output_map)}
    variables = set(eqs.states) | set(eqs.inputs)
    mapping: dict = {}
    for name in measured:
        if name not in out_syms:
            continue
        y, h = out_syms[name]
        free = h.free_symbols
        core = free & variables
        if len(core) == 1 and free - core <= params:
            (v,) = core
            c = sympy.cancel(h / v)
            if c.free_symbols & variables or c == 0:
                continue
            if h == v and v.name == name:
                continue
            mapping.setdefault(v, y / c)
            continue
        # y = c·w + rest(states) with w an input: w = (y − rest)/c
        for w in [u for u in eqs.inputs if u in core and u not in mapping]:
            c = sympy.diff(h, w)
            if c == 0 or c.free_symbols & variables:
                continue
            rest = sympy.expand(h - c * w)
            if w in rest.free_symbols:
                continue
            mapping[w] = (y - rest) / c
            break
    # an input solved from an output may keep states that other entries map:
    # rewrite those too, so that one xreplace gives measured signals only
    states = {v: e for v, e in mapping.items() if v in set(eqs.states)}
    return {v: (e.xreplace(states) if v not in states else e) for v, e in mapping.items()}


def in_measured(expr, mapping: Mapping, allowed: Iterable, *, what: str, source: str) -> sympy.Expr:
    """``expr`` in measured signals; SynthesisError naming anything not measured.

    Parameters
    ----------
    expr : sympy.Expr
    mapping : mapping
        From :func:`measurement_map` (plus any other known replacements).
    allowed : iterable of Symbol
        Symbols the controller may read (measured outputs, parameters, its own
        states and definitions).
    what, source : str
        For the message: the law's name and the file.
    """
    out = expr.xreplace(dict(mapping))
    missing = sorted(str(s) for s in out.free_symbols - set(allowed))
    if missing:
        raise SynthesisError(f"{source}: {what} needs {', '.join(missing)}, which no measured "
                             "signal provides; add an output for it to [control].measured "
                             "(an output equal to a constant times that variable)")
    return out
