"""Units of a plant's states and inputs by dimensional analysis.

The declared units of parameters, inputs and outputs (coherent SI names only,
:func:`unit_dimension`), the state equations (d x/dt has x's unit per
second), the output equations, and the stored energy in J: every sum's terms,
an equation's sides and a function's dimensionless argument share one
dimension. A unit that does not follow from these stays blank. Used by
:func:`codegen.plant.plant_from_graph` (``Plant.state_units``).

Examples
--------
>>> unit_text(unit_dimension("kg*m/s^2"))
'N'

References
----------
BIPM, *The International System of Units (SI)*, 9th ed., sec. 2.3 (base and
coherent derived units; rad = 1).
"""

from __future__ import annotations

import re
from fractions import Fraction

import sympy

from bondgraph import BondGraph
from bondgraph.equations import StateEquations

__all__ = ["unit_dimension", "unit_text"]

# Dimensions are exponent vectors over the SI base units; only coherent SI unit names are
# read (a prefixed or non-SI unit such as "mm", "bar" or "L/min" is unknown, not converted).
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd")


def _vec(**exps) -> tuple:
    return tuple(Fraction(exps.get(b, 0)) for b in _BASE)


_ONE = _vec()
_SI = {"kg": _vec(kg=1), "m": _vec(m=1), "s": _vec(s=1), "A": _vec(A=1), "K": _vec(K=1),
       "mol": _vec(mol=1), "cd": _vec(cd=1), "rad": _ONE, "sr": _ONE, "Hz": _vec(s=-1),
       "N": _vec(kg=1, m=1, s=-2), "J": _vec(kg=1, m=2, s=-2), "W": _vec(kg=1, m=2, s=-3),
       "Pa": _vec(kg=1, m=-1, s=-2), "C": _vec(s=1, A=1), "V": _vec(kg=1, m=2, s=-3, A=-1),
       "F": _vec(kg=-1, m=-2, s=4, A=2), "Ohm": _vec(kg=1, m=2, s=-3, A=-2),
       "ohm": _vec(kg=1, m=2, s=-3, A=-2), "S": _vec(kg=-1, m=-2, s=3, A=2),
       "Wb": _vec(kg=1, m=2, s=-2, A=-1), "T": _vec(kg=1, s=-2, A=-1),
       "H": _vec(kg=1, m=2, s=-2, A=-2)}
#: Names shown for a derived dimension, in order of preference (else SI base units; a
#: torque and an energy share kg*m^2/s^2, shown as N*m).
_SHOWN = (("N", _SI["N"]), ("N*m", _SI["J"]), ("W", _SI["W"]), ("Pa", _SI["Pa"]),
          ("C", _SI["C"]), ("V", _SI["V"]), ("Wb", _SI["Wb"]), ("H", _SI["H"]), ("F", _SI["F"]),
          ("Ohm", _SI["Ohm"]), ("N*s", _vec(kg=1, m=1, s=-1)), ("N*m*s", _vec(kg=1, m=2, s=-1)),
          ("Pa*s", _vec(kg=1, m=-1, s=-1)))
_TOKEN = re.compile(r"\s*(?:([A-Za-z]+|1)(?:\s*(?:\^|\*\*)\s*(-?\d+|\(-?\d+(?:/[1-9]\d*)?\)))?"
                    r"|([*/()]))")


def unit_dimension(text: str) -> tuple | None:
    """The SI dimension of a unit text such as ``"N*s/m"`` or ``"kg*m^2"``, or None.

    None when the text is empty or uses anything but coherent SI unit names
    (``kg m s A K mol cd rad sr Hz N J W Pa C V F Ohm S Wb T H``, ``1``), ``*``,
    ``/``, ``^`` or ``**`` with an integer exponent (or a fraction in parentheses,
    ``K^(1/2)``), and parentheses.

    Examples
    --------
    >>> unit_dimension("N*s/m") == unit_dimension("kg/s")
    True
    >>> unit_dimension("mm") is None, unit_dimension("") is None
    (True, True)
    """
    items, pos, text = [], 0, text.strip()
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            return None
        items.append(match.groups())
        pos = match.end()
    stack, value, op, want = [], None, "*", True     # want: an operand comes next
    for name, power, sym in items:
        if want and name is not None:
            base = _ONE if name == "1" else _SI.get(name)
            if base is None:
                return None
            n = Fraction(power.strip("()")) if power else 1
            operand = tuple(n * e for e in base)
        elif want and sym == "(":
            stack.append((value, op))
            value, op = None, "*"
            continue
        elif not want and sym in ("*", "/"):
            op, want = sym, True
            continue
        elif not want and sym == ")" and stack:
            operand, (value, op) = value, stack.pop()
        else:
            return None
        value = operand if value is None else tuple(
            a + b if op == "*" else a - b for a, b in zip(value, operand))
        want = False
    return None if want or stack else value


def unit_text(dimension: tuple) -> str:
    """A unit text for an SI dimension (``""`` for a non-integer power).

    Examples
    --------
    >>> unit_text(unit_dimension("kg*m/s^2")), unit_text(unit_dimension("m^3/s"))
    ('N', 'm^3/s')
    """
    if any(e.denominator != 1 for e in dimension):
        return ""
    if dimension == _ONE:
        return "1"
    for name, vec in _SHOWN:
        if vec == dimension:
            return name

    def part(base, e):
        return base if abs(e) == 1 else f"{base}^{abs(e)}"

    num = [part(b, e) for b, e in zip(_BASE, dimension) if e > 0]
    den = [part(b, e) for b, e in zip(_BASE, dimension) if e < 0]
    text = "*".join(num) or "1"
    if den:
        text += "/" + (den[0] if len(den) == 1 else f"({'*'.join(den)})")
    return text


class _Dimensions:
    """One pass of dimensional analysis: each expression's dimension is ``a + sum(c_u*d_u)``
    over the unknown symbols ``u``. Equal dimensions — the terms of a sum, the two sides of
    an equation, the branches of a piecewise or min/max, the sides of a comparison, the
    argument of exp, log or a trigonometric function and 1 — solve an unknown that is the
    only one left in an expression whose dimension is known (:attr:`found`)."""

    def __init__(self, known: dict, targets: set):
        self.known, self.targets = known, targets
        self.found: dict = {}
        self.conflict: set = set()
        self._memo: dict = {}

    def pair(self, lhs, rhs) -> None:
        """Equate the dimensions of two expressions (the sides of an equation)."""
        left, right = self.walk(lhs), self.walk(rhs)
        self.equate([left, right])
        if left is not None and not left[1]:
            self.expect(rhs, left[0])
        if right is not None and not right[1]:
            self.expect(lhs, right[0])

    def equate(self, dims) -> None:
        dims = [d for d in dims if d is not None]
        ref = next((d for d in dims if not d[1]), None)
        if ref is None:
            return
        for a, coeffs in dims:
            if len(coeffs) == 1:
                (u, c), = coeffs.items()
                value = tuple((r - x) / c for r, x in zip(ref[0], a))
                if self.found.get(u, value) != value:
                    self.conflict.add(u)
                self.found[u] = value

    def expect(self, e, dim) -> None:
        """``e`` has the dimension ``dim``: pass it down to the unknown parts."""
        if e.is_Add or isinstance(e, (sympy.Min, sympy.Max)):
            for a in e.args:
                self.expect(a, dim)
        elif isinstance(e, sympy.Piecewise):
            for v, _ in e.args:
                self.expect(v, dim)
        elif e.is_Mul:
            parts = [(a, self.walk(a)) for a in e.args]
            open_ = [a for a, d in parts if d is None or d[1]]
            if len(open_) == 1:
                rest = [d[0] for _, d in parts if d is not None and not d[1]]
                self.expect(open_[0], tuple(x - sum(r[i] for r in rest)
                                            for i, x in enumerate(dim)))
        elif e.is_Pow and e.exp.is_Rational and e.exp != 0:
            n = Fraction(int(e.exp.p), int(e.exp.q))
            self.expect(e.base, tuple(x / n for x in dim))
        elif isinstance(e, sympy.Abs):
            self.expect(e.args[0], dim)
        else:
            self.equate([self.walk(e), (dim, {})])

    def walk(self, e):
        """The dimension of ``e`` as ``(a, {u: c_u})``, or None when it cannot be told."""
        if e not in self._memo:
            self._memo[e] = self._walk(e)
        return self._memo[e]

    def _walk(self, e):
        if e.is_Symbol:
            if e in self.known:
                return self.known[e], {}
            return (_ONE, {e: Fraction(1)}) if e in self.targets else None
        if e.is_Number and e == 0:
            return None         # 0 has every dimension (max(x, 0), a branch of 0)
        if e.is_Number or e.is_NumberSymbol:
            return _ONE, {}
        if e.is_Mul:
            parts = [self.walk(a) for a in e.args]
            if any(p is None for p in parts):
                return None
            a, coeffs = _ONE, {}
            for pa, pc in parts:
                a = tuple(x + y for x, y in zip(a, pa))
                for u, c in pc.items():
                    coeffs[u] = coeffs.get(u, 0) + c
            return a, {u: c for u, c in coeffs.items() if c != 0}
        if e.is_Pow:
            base = self.walk(e.base)
            if e.exp.is_Rational:
                if base is None:
                    return None
                n = Fraction(int(e.exp.p), int(e.exp.q))
                return tuple(n * x for x in base[0]), {u: n * c for u, c in base[1].items()}
            self.equate([self.walk(e.exp), (_ONE, {})])
            self.equate([base, (_ONE, {})])
            return (_ONE, {}) if base == (_ONE, {}) else None
        if e.is_Add or isinstance(e, (sympy.Min, sympy.Max)):
            return self.same(e.args)
        if isinstance(e, sympy.Piecewise):
            for _, cond in e.args:
                self.walk(cond)
            return self.same([v for v, _ in e.args])
        if isinstance(e, sympy.Abs):
            return self.walk(e.args[0])
        if isinstance(e, sympy.sign):
            self.walk(e.args[0])
            return _ONE, {}
        if isinstance(e, (sympy.exp, sympy.log, sympy.sin, sympy.cos, sympy.tan, sympy.tanh)):
            self.expect(e.args[0], _ONE)
            return _ONE, {}
        if isinstance(e, sympy.core.relational.Relational):
            self.pair(e.lhs, e.rhs)
        elif isinstance(e, sympy.logic.boolalg.BooleanFunction):
            for a in e.args:
                self.walk(a)
        return None

    def same(self, exprs):
        """The dimension of expressions that must all have the same one (a known one if any)."""
        dims = [self.walk(a) for a in exprs]
        self.equate(dims)
        ref = next((d for d in dims if d is not None and not d[1]), None)
        if ref is not None:
            for a, d in zip(exprs, dims):
                if d is None or d[1]:
                    self.expect(a, ref[0])
            return ref
        dims = [d for d in dims if d is not None]
        return min(dims, key=lambda d: len(d[1])) if dims else None


def _units(graph: BondGraph, eq: StateEquations) -> dict[str, str]:
    """Units of the states and inputs derived from the declared units (see :func:`Plant`)."""
    declared = {p.name: p.unit for p in graph.parameters}
    declared.update({i.name: i.unit for i in graph.inputs})
    declared.update({o.name: o.unit for o in graph.outputs})
    known = {}
    for s in (*eq.parameters, *eq.inputs, *eq.outputs):
        dim = unit_dimension(declared.get(s.name, ""))
        if dim is not None:
            known[s] = dim
    second, energy = sympy.Dummy("second"), sympy.Dummy("energy")
    known.update({second: _vec(s=1), energy: _SI["J"]})
    equations = [(x / second, f) for x, f in zip(eq.states, eq.rhs)]
    equations += list(zip(eq.outputs, eq.output_map)) + [(energy, eq.energy)]
    targets = (set(eq.states) | set(eq.inputs)) - set(known)
    while targets:
        solver = _Dimensions(known, targets)
        for lhs, rhs in equations:
            solver.pair(lhs, rhs)
        targets -= solver.conflict
        new = {u: d for u, d in solver.found.items() if u in targets}
        if not new:
            break
        known.update(new)
        targets -= set(new)
    shown = {}
    for s in (*eq.states, *eq.inputs):
        if s not in known or s in targets:
            continue
        same = [o.name for o, h in zip(eq.outputs, eq.output_map)
                if h == s and known.get(o) == known[s] and declared.get(o.name)]
        shown[s.name] = declared[same[0]] if same else unit_text(known[s])
    return shown
