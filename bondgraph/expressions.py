"""The safe expression parser for model files.

Model files are untrusted input. Their expressions are parsed with
``ast.parse(text, mode="eval")`` and converted node by node into sympy
constructors through a whitelist; nothing from a file ever reaches ``eval``,
``exec``, ``sympify`` or ``parse_expr``.

Accepted: numbers (decimal literals become exact rationals), declared names,
``+ - * / **``, unary ``-``/``+``, the functions of :data:`FUNCTIONS`, the
constant ``pi``; comparisons, ``and``/``or``/``not`` only inside the condition
of ``where``/``piecewise``; matrix literals ``[[a, b], [c, d]]`` only when the
caller asks for a matrix.

Examples
--------
>>> import sympy
>>> x = sympy.Symbol("x", real=True)
>>> parse_expression("2*x**2 + sqrt(x)", {"x": x})
sqrt(x) + 2*x**2
>>> parse_expression("where(x > 0, x, 0.5)", {"x": x})
Piecewise((x, x > 0), (1/2, True))
>>> parse_expression("__import__('os')", {"x": x})
Traceback (most recent call last):
...
bondgraph.errors.ParseError: call of '__import__' is not allowed: only sqrt, exp, log, sin, cos, tan, tanh, abs, sign, min, max, where, piecewise may be called
"""

from __future__ import annotations

import ast
import math
from typing import Callable, Mapping

import sympy

from .errors import ParseError

__all__ = ["FUNCTIONS", "RESERVED", "MAX_LENGTH", "MAX_DEPTH", "MAX_POWER_BITS",
           "parse_expression", "names_in"]

#: Longest accepted expression source, in characters.
MAX_LENGTH = 20_000
#: Deepest accepted nesting of the syntax tree.
MAX_DEPTH = 200
#: Largest accepted size, in bits, of a power of two numbers.
MAX_POWER_BITS = 10_000


def _piecewise(*args):
    pairs = [(args[i], args[i + 1]) for i in range(0, len(args) - 1, 2)]
    return sympy.Piecewise(*pairs, (args[-1], True))


#: The callable functions: name -> (constructor, minimum arity, maximum arity or None).
FUNCTIONS: Mapping[str, tuple[Callable, int, int | None]] = {
    "sqrt": (sympy.sqrt, 1, 1),
    "exp": (sympy.exp, 1, 1),
    "log": (sympy.log, 1, 1),
    "sin": (sympy.sin, 1, 1),
    "cos": (sympy.cos, 1, 1),
    "tan": (sympy.tan, 1, 1),
    "tanh": (sympy.tanh, 1, 1),
    "abs": (sympy.Abs, 1, 1),
    "sign": (sympy.sign, 1, 1),
    "min": (sympy.Min, 2, None),
    "max": (sympy.Max, 2, None),
    "where": (lambda c, a, b: sympy.Piecewise((a, c), (b, True)), 3, 3),
    "piecewise": (_piecewise, 3, None),
}

#: Names that cannot be declared in a model file.
RESERVED = frozenset(FUNCTIONS) | {"pi", "t", "e", "f"}

_CONDITION_ARGS = {"where": {0}, "piecewise": "odd"}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
#: Operators that chain (``a + b - c``, ``a*b/c``): a chain is one level deep, read without
#: recursion along it.
_FAMILY = {ast.Add: "sum", ast.Sub: "sum", ast.Mult: "product", ast.Div: "product"}
_COMPARE = {ast.Lt: sympy.Lt, ast.LtE: sympy.Le, ast.Gt: sympy.Gt, ast.GtE: sympy.Ge,
            ast.Eq: sympy.Eq, ast.NotEq: sympy.Ne}

_NODE_NAMES = {
    ast.Attribute: "attribute accesses", ast.Subscript: "subscripts", ast.Lambda: "lambdas",
    ast.ListComp: "comprehensions", ast.SetComp: "comprehensions",
    ast.DictComp: "comprehensions", ast.GeneratorExp: "comprehensions",
    ast.Dict: "dictionaries", ast.Set: "sets", ast.Tuple: "tuples",
    ast.IfExp: "conditional expressions (use where(c, x, y))", ast.NamedExpr: "assignments",
    ast.Starred: "starred arguments", ast.JoinedStr: "strings", ast.Await: "await",
    ast.Yield: "yield", ast.YieldFrom: "yield", ast.Slice: "slices",
}


def parse_expression(text: str, names: Mapping[str, sympy.Basic], *,
                     matrix: bool = False, where: str | None = None,
                     source: str | None = None) -> sympy.Basic:
    """Parse one model-file expression into sympy through the whitelist.

    Parameters
    ----------
    text : str
        The expression as written in the file.
    names : mapping of str to sympy.Basic
        The names the expression may use and what they stand for.
    matrix : bool, optional
        Accept (and require) a matrix literal ``[[...], ...]``.
    where : str, optional
        The object the expression belongs to, e.g. ``"element 'M', key 'flow'"``;
        put in the message of a :class:`ParseError`.
    source : str, optional
        The file name, put in the message.

    Returns
    -------
    sympy.Basic
        A scalar expression, or an ``ImmutableMatrix`` when ``matrix`` is true.

    Raises
    ------
    ParseError
        For anything outside the whitelist; the message names the offending text
        and what is allowed.

    Examples
    --------
    >>> import sympy
    >>> a, b = sympy.symbols("a b", positive=True)
    >>> parse_expression("[[a, 0], [0, b]]", {"a": a, "b": b}, matrix=True)
    Matrix([
    [a, 0],
    [0, b]])
    >>> parse_expression("a.real", {"a": a})
    Traceback (most recent call last):
    ...
    bondgraph.errors.ParseError: attribute accesses are not allowed ('a.real'); use only numbers, declared names, + - * / ** and the functions sqrt, exp, log, sin, cos, tan, tanh, abs, sign, min, max, where, piecewise
    """
    conv = _Converter(text, names, where=where, source=source)
    return conv.run(matrix=matrix)


def names_in(text: str) -> set[str]:
    """Return the identifiers used in an expression (without converting it).

    Returns an empty set when the text does not parse.

    Examples
    --------
    >>> sorted(names_in("k*q_K + sqrt(b)"))
    ['b', 'k', 'q_K']
    """
    try:
        tree = ast.parse(text, mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return set()
    called = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call)
              and isinstance(n.func, ast.Name)}
    return {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} - called


def _short(text: str, limit: int = 80) -> str:
    """``text``, cut to ``limit`` characters for a message."""
    return text if len(text) <= limit else text[:limit - 3] + "..."


class _Converter:
    def __init__(self, text, names, *, where, source):
        self.text = text
        self.names = names
        self.where = where
        self.source = source

    # -- errors -----------------------------------------------------------
    def fail(self, message: str, offending: str = "") -> ParseError:
        parts = [p for p in (self.source, self.where) if p]
        prefix = ": ".join(parts)
        full = f"{prefix}: {message}" if prefix else message
        return ParseError(full, text=offending or self.text, source=self.source, where=self.where)

    def segment(self, node: ast.AST) -> str:
        seg = ast.get_source_segment(self.text, node)
        return seg if seg is not None else type(node).__name__

    def shown(self, node: ast.AST) -> str:
        """The source of ``node`` for a message, shortened."""
        return _short(self.segment(node))

    # -- entry --------------------------------------------------------------
    def run(self, *, matrix: bool):
        if not isinstance(self.text, str):
            raise self.fail(f"expected an expression as text, found {type(self.text).__name__} "
                            f"{self.text!r}")
        if len(self.text) > MAX_LENGTH:
            raise self.fail(f"expression is {len(self.text)} characters long; at most "
                            f"{MAX_LENGTH} are accepted", self.text[:40] + "...")
        if "\x00" in self.text:
            raise self.fail("expression contains a NUL character")
        if not self.text.strip():
            raise self.fail("expression is empty")
        try:
            tree = ast.parse(self.text.strip(), mode="eval")
        except SyntaxError as exc:
            raise self.fail(f"not a valid expression ({exc.msg}) in {_short(self.text)!r}") \
                from None
        except (ValueError, RecursionError, MemoryError) as exc:
            raise self.fail(f"expression cannot be read ({type(exc).__name__}: "
                            f"{str(exc)[:80]})", self.text[:40]) from None
        self.text = self.text.strip()
        self._check_depth(tree)
        body = tree.body
        if matrix:
            if not isinstance(body, ast.List):
                raise self.fail("expected a matrix literal [[...], ...], found "
                            f"{_short(self.text)!r}")
            return self._matrix(body)
        if isinstance(body, ast.List):
            raise self.fail("a matrix literal is not allowed here; a scalar is expected",
                            self.text)
        return self.scalar(body)

    def _check_depth(self, tree: ast.AST) -> None:
        stack = [(tree, 0)]
        while stack:
            node, depth = stack.pop()
            if depth > MAX_DEPTH:
                raise self.fail(f"expression is nested deeper than {MAX_DEPTH} levels",
                                self.text[:40] + "...")
            family = _FAMILY.get(type(node.op)) if isinstance(node, ast.BinOp) else None
            for child in ast.iter_child_nodes(node):
                chained = (family is not None and child is node.left
                           and isinstance(child, ast.BinOp)
                           and _FAMILY.get(type(child.op)) == family)
                stack.append((child, depth if chained else depth + 1))

    def _matrix(self, node: ast.List):
        rows = []
        for row in node.elts:
            if not isinstance(row, ast.List):
                raise self.fail(f"matrix rows must be lists, found {self.shown(row)!r}")
            rows.append([self.scalar(x) for x in row.elts])
        if not rows or not rows[0]:
            raise self.fail("matrix literal is empty")
        if any(len(r) != len(rows[0]) for r in rows):
            raise self.fail("matrix rows have different lengths "
                            f"({', '.join(str(len(r)) for r in rows)})")
        return sympy.ImmutableMatrix(rows)

    # -- scalars --------------------------------------------------------
    def scalar(self, node: ast.AST):
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            return self._name(node)
        if isinstance(node, ast.BinOp):
            return self._binop(node)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -self.scalar(node.operand)
            if isinstance(node.op, ast.UAdd):
                return self.scalar(node.operand)
            raise self.fail(f"operator {self.shown(node)!r} is not allowed here; "
                            "'not' only inside a condition of where/piecewise")
        if isinstance(node, ast.Call):
            return self._call(node)
        if isinstance(node, (ast.Compare, ast.BoolOp)):
            raise self.fail(f"comparison {self.shown(node)!r} is allowed only as the "
                            "condition of where(...) or piecewise(...)", self.segment(node))
        if isinstance(node, ast.List):
            raise self.fail(f"a matrix literal is not allowed here ({self.shown(node)!r})",
                            self.segment(node))
        what = _NODE_NAMES.get(type(node), f"{type(node).__name__} expressions")
        raise self.fail(f"{what} are not allowed ({self.shown(node)!r}); use only numbers, "
                        "declared names, + - * / ** and the functions "
                        + ", ".join(FUNCTIONS), self.segment(node))

    def _constant(self, node: ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            kind = "strings" if isinstance(v, (str, bytes)) else f"the constant {v!r}"
            raise self.fail(f"{kind} are not allowed in expressions ({self.shown(node)!r})",
                            self.segment(node))
        if isinstance(v, float):
            if not math.isfinite(v):
                raise self.fail(f"number {self.shown(node)!r} is not finite",
                                self.segment(node))
            return sympy.Rational(self.segment(node).replace("_", ""))
        return sympy.Integer(v)

    def _name(self, node: ast.Name):
        if node.id == "pi":
            return sympy.pi
        if node.id in self.names:
            return self.names[node.id]
        if node.id in FUNCTIONS:
            raise self.fail(f"function '{node.id}' must be called, e.g. {node.id}(x)", node.id)
        allowed = ", ".join(sorted(self.names)) or "none"
        raise self.fail(f"unknown name '{node.id}'; names allowed here: {allowed}", node.id)

    def _binop(self, node: ast.BinOp):
        op = _BINOPS.get(type(node.op))
        if op is None:
            raise self.fail(f"operator in {self.shown(node)!r} is not allowed; use + - * / **",
                            self.segment(node))
        family = _FAMILY.get(type(node.op))
        if family is None:
            left = self.scalar(node.left)
            right = self.scalar(node.right)
            self._check_power(left, right, node)
            return left ** right
        links = []  # the chain a + b - c ..., from its first operator on
        while isinstance(node, ast.BinOp) and _FAMILY.get(type(node.op)) == family:
            links.append(node)
            node = node.left
        terms = [self.scalar(node)]
        for link in reversed(links):
            right = self.scalar(link.right)
            if isinstance(link.op, ast.Sub):
                right = -right
            elif isinstance(link.op, ast.Div):
                if right == 0:
                    raise self.fail(f"division by zero in {self.shown(link)!r}",
                                    self.segment(link))
                right = 1 / right
            terms.append(right)
        return sympy.Add(*terms) if family == "sum" else sympy.Mul(*terms)

    def _check_power(self, base, exponent, node):
        if not (base.is_Number and exponent.is_Number):
            if exponent.is_Number and abs(exponent) > 1000:
                raise self.fail(f"exponent in {self.shown(node)!r} is too large "
                                "(at most 1000)", self.segment(node))
            return
        if base == 0 and exponent.is_negative:
            raise self.fail(f"division by zero in {self.shown(node)!r}", self.segment(node))
        b = abs(base)
        if b in (0, 1):
            return
        bits = abs(float(exponent)) * abs(math.log2(float(b))) if b.is_finite else math.inf
        if not math.isfinite(bits) or bits > MAX_POWER_BITS:
            raise self.fail(f"power {self.shown(node)!r} is too large (its result would "
                            f"exceed {MAX_POWER_BITS} bits)", self.segment(node))

    def _call(self, node: ast.Call):
        func = node.func
        if not isinstance(func, ast.Name) or func.id not in FUNCTIONS:
            name = func.id if isinstance(func, ast.Name) else self.segment(func)
            raise self.fail(f"call of '{name}' is not allowed: only {', '.join(FUNCTIONS)} "
                            "may be called", self.segment(node))
        if node.keywords:
            raise self.fail(f"keyword arguments are not allowed in {self.shown(node)!r}",
                            self.segment(node))
        ctor, lo, hi = FUNCTIONS[func.id]
        n = len(node.args)
        if n < lo or (hi is not None and n > hi) or (func.id == "piecewise" and n % 2 == 0):
            expected = {("where"): "3 arguments (condition, value, otherwise)",
                        ("piecewise"): "an odd number ≥ 3 of arguments "
                        "(value, condition, ..., default)"}.get(
                func.id, f"{lo} argument{'s' if lo > 1 else ''}" if hi == lo
                else f"at least {lo} arguments")
            raise self.fail(f"{func.id}() takes {expected}, found {n} in "
                            f"{self.shown(node)!r}", self.segment(node))
        conds = _CONDITION_ARGS.get(func.id, set())
        args = []
        for i, arg in enumerate(node.args):
            is_cond = (i in conds) if isinstance(conds, set) else (i % 2 == 1 and i < n - 1)
            args.append(self._condition(arg) if is_cond else self.scalar(arg))
        try:
            return ctor(*args)
        except (TypeError, ValueError) as exc:
            raise self.fail(f"{func.id}() cannot be applied in {self.shown(node)!r} "
                            f"({exc})", self.segment(node)) from None

    # -- conditions -----------------------------------------------------
    def _condition(self, node: ast.AST):
        if isinstance(node, ast.Compare):
            terms = [self.scalar(node.left)] + [self.scalar(c) for c in node.comparators]
            rels = []
            for op, a, b in zip(node.ops, terms, terms[1:]):
                ctor = _COMPARE.get(type(op))
                if ctor is None:
                    raise self.fail(f"comparison {self.shown(node)!r} is not allowed; use "
                                    "< <= > >= == !=", self.segment(node))
                rels.append(ctor(a, b))
            return sympy.And(*rels) if len(rels) > 1 else rels[0]
        if isinstance(node, ast.BoolOp):
            parts = [self._condition(v) for v in node.values]
            return sympy.And(*parts) if isinstance(node.op, ast.And) else sympy.Or(*parts)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            return sympy.Not(self._condition(node.operand))
        raise self.fail(f"expected a condition (a comparison such as x > 0), found "
                        f"{self.shown(node)!r}", self.segment(node))
