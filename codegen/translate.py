"""sympy → CasADi SX translation by an explicit table.

:func:`to_casadi` turns sympy expressions and matrices into a named
:class:`casadi.Function` of SX; :func:`sx_of` translates one expression or
matrix over given SX symbols (for code that assembles larger CasADi graphs).
Nothing is printed to text and read back and nothing is evaluated: every
sympy node goes through one entry of a table that maps its class to CasADi
operations. A node without an entry raises :class:`UnsupportedExpression`
naming the node, before anything is built.

The table
---------
* atoms: ``Symbol`` (from the inputs), ``Integer``, ``Rational``, finite
  ``Float``, the number symbols (``pi``, ``E``, ...), ``true``/``false`` (1, 0);
* arithmetic: ``Add``; ``Mul`` (factors with negative exponents and the
  denominator of a rational coefficient become one division); ``Pow`` —
  integer exponents as products (binary powering, ``|n| <= 32``), exponents
  ``p/2`` as powers of ``sqrt``, other constant exponents as CasADi's
  ``constpow`` and symbolic ones as ``pow``;
* functions: ``exp``, ``log``, ``sin``, ``cos``, ``tan``, ``asin``, ``acos``,
  ``atan``, ``atan2``, ``sinh``, ``cosh``, ``tanh``, ``Abs`` (``fabs``),
  ``sign``, ``Heaviside``, ``Max``/``Min`` (n-ary, folded into ``fmax``/``fmin``);
* ``Piecewise`` as nested ``if_else``; its last pair must be ``(expr, True)``
  (a Piecewise without one is undefined where no condition holds and is
  refused); conditions built from ``<``, ``<=``, ``>``, ``>=``, ``Eq``, ``Ne``,
  ``And``, ``Or``, ``Not`` and ``ITE``.

Anything else — ``DiracDelta``, ``Integral``, ``Derivative``, undefined
functions ``f(x)``, ``zoo``, ``nan``, ``oo``, ``I``, matrix symbols — raises
:class:`UnsupportedExpression`.

Semantics at the edges, all as in sympy unless said otherwise:

* ``sign(0) = 0`` (CasADi's ``sign`` is ``x<0 ? -1 : x>0 ? 1 : x``, so also
  ``sign(-0.0) = -0.0`` and ``sign(nan) = nan``);
* ``Heaviside(0)`` is the node's second argument (sympy's default ``1/2``);
* ``Max``/``Min`` are C99 ``fmax``/``fmin``: of a NaN and a number they give
  the number (sympy gives ``nan``);
* ``Piecewise`` evaluates every branch (no short circuit) and selects with
  ``c ? x : 0`` terms, so a NaN or an infinity in a branch that is not taken
  does not reach the result.

Shared subexpressions are found by ``sympy.cse`` over all outputs together and
translated once; every node is also memoised, so equal subtrees become one SX
node. The CasADi Function is built with its own ``cse`` option as well.

Structural preconditions: every free symbol of the outputs is one of the
input symbols (a symbol with other assumptions is another symbol), the input
symbols are distinct, and the names are C identifiers (they name the
generated C function and its arguments).

Examples
--------
>>> import sympy
>>> x, y, k = sympy.symbols("x y k")
>>> f = to_casadi([k * sympy.Max(x, y) ** 2, sympy.Matrix([[x, sympy.sign(y)]])],
...               [(x, y), (k,)], name="demo", input_names=["z", "p"],
...               output_names=["energy", "row"])
>>> f
Function(demo:(z[2],p)->(energy,row[1x2]) SXFunction)
>>> [float(v) for v in f([1.0, -3.0], 2.0)[0].full().ravel()]
[2.0]
>>> f([1.0, 0.0], 2.0)[1].full().tolist()
[[1.0, 0.0]]

References
----------
Andersson, Gillis, Horn, Rawlings & Diehl, "CasADi: a software framework for
nonlinear optimization and optimal control", Math. Prog. Comp. 11 (2019) —
the SX graph and its C code generation.
"""

from __future__ import annotations

import collections
import math
import re
from typing import Any, Callable, Iterable, Mapping, Sequence

import casadi as ca
import sympy
from sympy.core.relational import (Equality, GreaterThan, LessThan, StrictGreaterThan,
                                   StrictLessThan, Unequality)
from sympy.logic.boolalg import ITE, And, BooleanFalse, BooleanTrue, Not, Or

from .errors import CodegenError, UnsupportedExpression, shorten

__all__ = ["to_casadi", "sx_of", "SUPPORTED"]

#: What the table translates (quoted in every UnsupportedExpression message).
SUPPORTED = ("Symbol, Integer, Rational, finite Float, NumberSymbol (pi, E), true/false, Add, "
             "Mul, Pow, exp, log, sin, cos, tan, asin, acos, atan, atan2, sinh, cosh, tanh, "
             "Abs, sign, Heaviside, Max, Min, Piecewise ending in (expr, True), <, <=, >, >=, "
             "Eq, Ne, And, Or, Not, ITE")

#: Largest |n| of an integer power computed as products; larger ones use constpow.
MAX_PRODUCT_POWER = 32

_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while".split())

_UNARY: dict[type, Callable[[Any], Any]] = {
    sympy.exp: ca.exp, sympy.log: ca.log,
    sympy.sin: ca.sin, sympy.cos: ca.cos, sympy.tan: ca.tan,
    sympy.asin: ca.asin, sympy.acos: ca.acos, sympy.atan: ca.atan,
    sympy.sinh: ca.sinh, sympy.cosh: ca.cosh, sympy.tanh: ca.tanh,
    sympy.Abs: ca.fabs, sympy.sign: ca.sign,
}
_RELATIONAL: dict[type, Callable[[Any, Any], Any]] = {
    StrictLessThan: ca.lt, LessThan: ca.le, StrictGreaterThan: ca.gt, GreaterThan: ca.ge,
    Equality: ca.eq, Unequality: ca.ne,
}


# --------------------------------------------------------------------------- the table
def _missing_symbol(tr: "_Translator", expr):
    raise CodegenError(f"symbol '{expr}' has no CasADi value; it must be one of the inputs")


def _number(tr: "_Translator", expr):
    return ca.SX(_finite_float(expr))


def _add(tr: "_Translator", expr):
    terms = [tr(a) for a in expr.args]
    total = terms[0]
    for term in terms[1:]:
        total = total + term
    return total


def _mul(tr: "_Translator", expr):
    numer, denom, negate = [], [], False
    for factor in expr.args:
        if factor.is_Rational and max(abs(int(factor.p)), int(factor.q)) > 2**53:
            numer.append(ca.SX(_finite_float(factor)))      # not exact in double anyway
        elif factor.is_Rational:
            p, q = int(factor.p), int(factor.q)
            if p < 0:
                negate, p = not negate, -p
            if p != 1:
                numer.append(ca.SX(float(p)))
            if q != 1:
                denom.append(ca.SX(float(q)))
        elif factor.is_Pow and factor.exp.is_Rational and factor.exp.is_negative:
            denom.append(_constant_power(tr(factor.base), -factor.exp))
        else:
            numer.append(tr(factor))
    result = _product(numer) if numer else ca.SX(1.0)
    if denom:
        result = result / _product(denom)
    return -result if negate else result


def _pow(tr: "_Translator", expr):
    base, exponent = expr.args
    if exponent.is_Rational:
        if exponent.is_negative:
            return 1 / _constant_power(tr(base), -exponent)
        return _constant_power(tr(base), exponent)
    if exponent.is_Float:
        return ca.constpow(tr(base), ca.SX(_finite_float(exponent)))
    return ca.power(tr(base), tr(exponent))


def _unary(tr: "_Translator", expr):
    return _UNARY[_table_class(expr, _UNARY)](tr(expr.args[0]))


def _atan2(tr: "_Translator", expr):
    y, x = expr.args
    return ca.atan2(tr(y), tr(x))


def _heaviside(tr: "_Translator", expr):
    x = tr(expr.args[0])
    at_zero = tr(expr.args[1]) if len(expr.args) > 1 else ca.SX(0.5)
    return ca.if_else(x > 0, ca.SX(1.0), ca.if_else(ca.eq(x, 0), at_zero, ca.SX(0.0)))


def _fold(op):
    def handler(tr: "_Translator", expr):
        values = [tr(a) for a in expr.args]
        result = values[0]
        for value in values[1:]:
            result = op(result, value)
        return result
    return handler


def _piecewise(tr: "_Translator", expr):
    pairs = expr.args
    result = tr(pairs[-1].expr)
    for pair in reversed(pairs[:-1]):
        result = ca.if_else(tr(pair.cond), tr(pair.expr), result)
    return result


def _relational(tr: "_Translator", expr):
    return _RELATIONAL[_table_class(expr, _RELATIONAL)](tr(expr.lhs), tr(expr.rhs))


def _not(tr: "_Translator", expr):
    return ca.logic_not(tr(expr.args[0]))


def _ite(tr: "_Translator", expr):
    cond, then, other = expr.args
    return ca.if_else(tr(cond), tr(then), tr(other))


def _boolean(value: float):
    def handler(tr: "_Translator", expr):
        return ca.SX(value)
    return handler


_TABLE: dict[type, Callable[["_Translator", Any], Any]] = {
    sympy.Symbol: _missing_symbol,
    sympy.Integer: _number, sympy.Rational: _number, sympy.Float: _number,
    sympy.NumberSymbol: _number,
    BooleanTrue: _boolean(1.0), BooleanFalse: _boolean(0.0),
    sympy.Add: _add, sympy.Mul: _mul, sympy.Pow: _pow,
    **{cls: _unary for cls in _UNARY},
    sympy.atan2: _atan2, sympy.Heaviside: _heaviside,
    sympy.Max: _fold(ca.fmax), sympy.Min: _fold(ca.fmin),
    sympy.Piecewise: _piecewise,
    **{cls: _relational for cls in _RELATIONAL},
    And: _fold(ca.logic_and), Or: _fold(ca.logic_or), Not: _not, ITE: _ite,
}


def _table_class(expr, table: Mapping[type, Any]) -> type | None:
    """The most specific class of ``expr`` that has an entry in ``table``."""
    for cls in type(expr).__mro__:
        if cls in table:
            return cls
    return None


# --------------------------------------------------------------------------- helpers
def _finite_float(number) -> float:
    try:
        value = float(number)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):
        raise UnsupportedExpression(number, reason="the number is not finite in double "
                                    "precision", supported=SUPPORTED)
    return value


def _product(values: list):
    result = values[0]
    for value in values[1:]:
        result = result * value
    return result


def _int_power(base, n: int):
    """``base**n`` for an integer ``n >= 1`` by binary powering (products only)."""
    result = None
    while n:
        if n & 1:
            result = base if result is None else result * base
        n >>= 1
        if n:
            base = base * base
    return result


def _constant_power(base, exponent: sympy.Rational):
    """``base**exponent`` for a positive rational constant."""
    p, q = int(exponent.p), int(exponent.q)
    if q == 2:
        base, q = ca.sqrt(base), 1
    if q == 1 and p <= MAX_PRODUCT_POWER:
        return _int_power(base, p)
    return ca.constpow(base, ca.SX(p / q))


def _check_supported(exprs: Iterable) -> None:
    """Raise UnsupportedExpression for the first node the table cannot translate."""
    seen: set = set()
    for root in exprs:
        context = root
        stack = [root]
        while stack:
            node = stack.pop()
            if node in seen:
                continue
            seen.add(node)
            if isinstance(node, sympy.Piecewise):
                if node.args[-1].cond is not sympy.true:
                    raise UnsupportedExpression(
                        node, context=context, supported=SUPPORTED,
                        reason="its last pair is not (expr, True), so it is undefined where "
                               "no condition holds; add a final (value, True) branch")
                for pair in node.args:
                    stack.extend((pair.expr, pair.cond))
                continue
            if _table_class(node, _TABLE) is None:
                raise UnsupportedExpression(node, context=context, supported=SUPPORTED)
            if isinstance(node, (sympy.Integer, sympy.Rational, sympy.Float)):
                try:
                    _finite_float(node)
                except UnsupportedExpression:
                    raise UnsupportedExpression(
                        node, context=context, supported=SUPPORTED,
                        reason="the number is not finite in double precision") from None
            stack.extend(node.args)


class _Translator:
    """Memoised walk of sympy trees through :data:`_TABLE`."""

    def __init__(self, symbols: Mapping[sympy.Symbol, Any]):
        self._memo: dict = dict(symbols)

    def bind(self, symbol: sympy.Symbol, value) -> None:
        self._memo[symbol] = value

    def __call__(self, expr):
        hit = self._memo.get(expr)
        if hit is not None:
            return hit
        cls = _table_class(expr, _TABLE)
        if cls is None:
            raise UnsupportedExpression(expr, supported=SUPPORTED)
        value = _TABLE[cls](self, expr)
        self._memo[expr] = value
        return value


def _translate(exprs: list, symbols: Mapping[sympy.Symbol, Any], cse: bool) -> list:
    """SX scalars of the (already checked) scalar expressions ``exprs``."""
    tr = _Translator(symbols)
    if cse and exprs:
        replacements, reduced = sympy.cse(
            exprs, symbols=sympy.numbered_symbols("_cse", cls=sympy.Dummy), order="none")
        for symbol, sub in replacements:
            tr.bind(symbol, tr(sub))
        exprs = reduced
    return [tr(e) for e in exprs]


def _as_entries(value, what: str) -> tuple[int, int, list]:
    """``(rows, cols, entries in column-major order)`` of one output."""
    if isinstance(value, sympy.MatrixBase):
        rows, cols = value.shape
        return rows, cols, [value[i, j] for j in range(cols) for i in range(rows)]
    if isinstance(value, sympy.Basic):
        return 1, 1, [value]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return 1, 1, [sympy.Integer(value) if isinstance(value, int) else sympy.Float(value)]
    raise CodegenError(f"{what} is a {type(value).__name__} ({shorten(repr(value))}); expected "
                       f"a sympy expression, a sympy matrix or a number")


def _assemble(rows: int, cols: int, values: list):
    out = ca.SX.zeros(rows, cols)
    for k, value in enumerate(values):
        out[k % rows, k // rows] = value
    return ca.densify(out)


def _check_name(name, what: str) -> str:
    if not isinstance(name, str) or not _IDENTIFIER.match(name) or name in _C_KEYWORDS:
        raise CodegenError(f"{what} {name!r} is not a valid name; expected a C identifier "
                           f"(a letter, then letters, digits or '_'; not a C keyword)")
    return name


def _check_names(names, count: int, default: str, what: str) -> list[str]:
    if names is None:
        return [f"{default}{k}" for k in range(count)]
    if isinstance(names, str):
        raise CodegenError(f"{what} is the string {names!r}; expected a sequence of {count} "
                           f"names, e.g. [{names!r}]")
    names = list(names)
    if len(names) != count:
        raise CodegenError(f"{what} has {len(names)} names {names}; expected {count}, one per "
                           f"{'input group' if default == 'i' else 'output'}")
    for n in names:
        _check_name(n, f"{what[:-1]}")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise CodegenError(f"{what} repeat {', '.join(duplicates)}; each name must be unique")
    return names


def _as_groups(inputs) -> list[tuple[sympy.Symbol, ...]]:
    if isinstance(inputs, (sympy.Basic, sympy.MatrixBase, str)):
        raise CodegenError(f"inputs is {shorten(inputs)}; expected a sequence of groups, each a "
                           f"sequence of sympy Symbols — e.g. [states, inputs, parameters]")
    groups = []
    for k, group in enumerate(inputs):
        if isinstance(group, (sympy.Basic, str)):
            raise CodegenError(f"input group {k} is {shorten(group)}, not a sequence of "
                               f"symbols; wrap it, e.g. [({shorten(group)},)]")
        group = tuple(group)
        for item in group:
            if not isinstance(item, sympy.Symbol):
                raise CodegenError(f"input group {k} contains {shorten(repr(item))} "
                                   f"({type(item).__name__}); expected sympy Symbols only")
        groups.append(group)
    counts = collections.Counter(s for g in groups for s in g)
    duplicates = sorted(str(s) for s, n in counts.items() if n > 1)
    if duplicates:
        raise CodegenError(f"inputs contain {', '.join(duplicates)} more than once; each symbol "
                           f"must be in exactly one input group, once")
    return groups


def _missing_message(missing: set, known: Iterable[sympy.Symbol], where: str,
                     remedy: str) -> str:
    names = ", ".join(sorted(str(s) for s in missing))
    known_names = {str(s) for s in known}
    message = f"{where} symbols that are not among the inputs: {names}; {remedy}"
    alike = sorted(str(s) for s in missing if str(s) in known_names)
    if alike:
        message += (f" ({', '.join(alike)}: an input of the same name has other assumptions, "
                    f"which makes it another sympy symbol)")
    return message


# --------------------------------------------------------------------------- public API
def to_casadi(outputs: Sequence, inputs: Sequence[Sequence[sympy.Symbol]], *, name: str,
              input_names: Sequence[str] | None = None,
              output_names: Sequence[str] | None = None, cse: bool = True) -> ca.Function:
    """A named CasADi Function of SX computing sympy expressions.

    Parameters
    ----------
    outputs : sequence of sympy.Expr, sympy.Matrix or number
        One entry per output; a matrix becomes a dense SX matrix of its shape.
    inputs : sequence of sequences of sympy.Symbol
        One entry per input group; a group of n symbols is one dense n×1 SX
        input (an empty group a 0×1 input).
    name : str, keyword-only
        The Function's name (a C identifier: it names the generated C function).
    input_names, output_names : sequence of str, keyword-only, optional
        Names of the inputs and outputs (C identifiers, unique); default
        ``i0, i1, ...`` and ``o0, o1, ...`` as CasADi's.
    cse : bool, keyword-only
        Build from ``sympy.cse`` output and let CasADi eliminate common
        subexpressions (default True); False translates the raw trees.

    Returns
    -------
    casadi.Function
        ``name:(inputs)->(outputs)`` over SX.

    Raises
    ------
    UnsupportedExpression
        A node is not in the translation table (see the module docstring).
    CodegenError
        A free symbol of the outputs is not an input (the message names all
        such symbols), an input symbol is repeated or is not a Symbol, or a
        name is not a C identifier or the name counts do not match.

    Examples
    --------
    >>> import sympy
    >>> x = sympy.Symbol("x")
    >>> f = to_casadi([sympy.Piecewise((x**2, x > 0), (0, True))], [(x,)], name="ramp2")
    >>> float(f(3.0)), float(f(-3.0))
    (9.0, 0.0)
    """
    _check_name(name, "function name")
    if isinstance(outputs, (sympy.Basic, sympy.MatrixBase, str)):
        raise CodegenError(f"outputs is {shorten(outputs)}; expected a sequence with one "
                           f"expression or matrix per output — e.g. [rhs]")
    shaped = [_as_entries(o, f"output {k}") for k, o in enumerate(outputs)]
    groups = _as_groups(inputs)
    in_names = _check_names(input_names, len(groups), "i", "input_names")
    out_names = _check_names(output_names, len(shaped), "o", "output_names")
    flat = [e for _, _, entries in shaped for e in entries]
    _check_supported(flat)
    known = {s for g in groups for s in g}
    used = set().union(*(e.free_symbols for e in flat)) if flat else set()
    missing = used - known
    if missing:
        raise CodegenError(f"function '{name}': " + _missing_message(
            missing, known, "the outputs use", "add them to an input group"))
    symbols: dict = {}
    in_sx = []
    for group, group_name in zip(groups, in_names):
        if not group:
            in_sx.append(ca.SX.sym(group_name, 0))
            continue
        scalars = [ca.SX.sym(str(s)) for s in group]
        symbols.update(zip(group, scalars))
        in_sx.append(ca.vertcat(*scalars))
    values = _translate(flat, symbols, cse)
    out_sx, start = [], 0
    for rows, cols, entries in shaped:
        out_sx.append(_assemble(rows, cols, values[start:start + len(entries)]))
        start += len(entries)
    options = {"cse": True} if cse else {}
    return ca.Function(name, in_sx, out_sx, in_names, out_names, options)


def sx_of(expr, symbols: Mapping[sympy.Symbol, Any], *, cse: bool = True):
    """The CasADi SX of a sympy expression or matrix over given SX values of its symbols.

    Parameters
    ----------
    expr : sympy.Expr, sympy.Matrix or number
        What to translate.
    symbols : mapping of sympy.Symbol to casadi.SX
        A 1×1 SX (or a number) for every free symbol of ``expr``; extra
        entries are ignored.
    cse : bool, keyword-only
        Build from ``sympy.cse`` output (default True).

    Returns
    -------
    casadi.SX
        1×1 for an expression, the matrix's shape (dense) for a matrix.

    Raises
    ------
    UnsupportedExpression
        A node is not in the translation table.
    CodegenError
        A free symbol has no entry in ``symbols``, or an entry is not a 1×1
        SX or a number.

    Examples
    --------
    >>> import casadi, sympy
    >>> x = sympy.Symbol("x")
    >>> z = casadi.SX.sym("z")
    >>> sx_of(sympy.exp(x) + x**3, {x: z})
    SX(((z*sq(z))+exp(z)))
    """
    rows, cols, entries = _as_entries(expr, "expr")
    values: dict = {}
    for symbol, value in symbols.items():
        if not isinstance(symbol, sympy.Symbol):
            raise CodegenError(f"symbols has the key {shorten(repr(symbol))} "
                               f"({type(symbol).__name__}); expected sympy Symbols")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = ca.SX(float(value))
        if not isinstance(value, ca.SX) or value.shape != (1, 1):
            raise CodegenError(f"symbols['{symbol}'] is {shorten(repr(value))}; expected a "
                               f"1x1 casadi.SX or a number")
        values[symbol] = value
    _check_supported(entries)
    used = set().union(*(e.free_symbols for e in entries)) if entries else set()
    missing = used - set(values)
    if missing:
        raise CodegenError(_missing_message(missing, values, "the expression uses",
                                            "give each a value in the symbols mapping"))
    return _assemble(rows, cols, _translate(entries, values, cse))
