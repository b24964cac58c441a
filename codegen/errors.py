"""Errors of the codegen layer.

They extend the bondsynth exception tree of :mod:`bondgraph.errors`::

    BondGraphError
    └── CodegenError (ValueError)          code cannot be generated, built or loaded as asked
        ├── UnsupportedExpression          a sympy node has no entry in the translation table
        ├── BuildError (RuntimeError)      the C compiler failed (carries its stderr)
        └── ScenarioError                  a [scenarios.<name>] table cannot be read

Messages name the object (expression node, function, file), what was expected,
what was found and the remedy.

Examples
--------
>>> import sympy
>>> from bondgraph.errors import BondGraphError
>>> issubclass(UnsupportedExpression, CodegenError) and issubclass(CodegenError, ValueError)
True
>>> x = sympy.Symbol("x")
>>> err = UnsupportedExpression(sympy.DiracDelta(x))
>>> err.expr, err.node_type
(DiracDelta(x), 'DiracDelta')
"""

from __future__ import annotations

from sympy.core.function import AppliedUndef

from bondgraph.errors import BondGraphError

__all__ = ["CodegenError", "UnsupportedExpression", "BuildError", "ScenarioError", "shorten"]

#: Longest expression text quoted in a message.
MAX_QUOTED = 120


def shorten(text: object, limit: int = MAX_QUOTED) -> str:
    """``str(text)``, cut to ``limit`` characters with ``...`` in the middle.

    Examples
    --------
    >>> shorten("x" * 10, 7)
    'xx...xx'
    """
    text = str(text)
    if len(text) <= limit:
        return text
    keep = max(limit - 3, 2)
    head = (keep + 1) // 2
    return text[:head] + "..." + text[len(text) - (keep - head):]


class CodegenError(BondGraphError, ValueError):
    """Code cannot be generated, built or loaded with what was given.

    The message names the object (function, input, file), what was expected,
    what was found and the remedy.
    """


class UnsupportedExpression(CodegenError):
    """A sympy expression node that the sympy → CasADi table does not translate.

    Parameters
    ----------
    expr : sympy.Basic
        The offending node (not the whole expression it occurs in).
    reason : str, optional
        Why the node is refused, when its type alone does not say it (a
        ``Piecewise`` without a final ``(expr, True)`` branch, a non-finite
        number).
    supported : str, optional
        The list of what is supported, quoted in the message.
    context : sympy.Basic, optional
        The whole expression the node was found in.

    Attributes
    ----------
    expr : sympy.Basic
        The offending node.
    node_type : str
        Its sympy class name (``"DiracDelta"``, ``"Integral"``; the function's
        name for an undefined function ``f(x)``).
    """

    def __init__(self, expr, *, reason: str | None = None, supported: str | None = None,
                 context=None):
        self.expr = expr
        self.node_type = type(expr).__name__
        kind = self.node_type
        if isinstance(expr, AppliedUndef):
            kind = f"undefined function {self.node_type}"
        message = f"cannot translate {kind} node '{shorten(expr)}' to CasADi"
        if context is not None and context != expr:
            message += f" (in '{shorten(context)}')"
        message += f": {reason}" if reason else ": it has no entry in the translation table"
        if supported:
            message += f"; supported are {supported}"
        message += " — rewrite the expression with supported constructs"
        super().__init__(message)


class BuildError(CodegenError, RuntimeError):
    """The C compiler could not build the generated code.

    Attributes
    ----------
    command : tuple of str
        The compiler command line that was run.
    stderr : str
        What the compiler wrote to its standard error.
    returncode : int or None
        The compiler's exit status (None if it could not be started or timed out).
    """

    def __init__(self, message: str, *, command=(), stderr: str = "",
                 returncode: int | None = None):
        super().__init__(message)
        self.command = tuple(command)
        self.stderr = stderr
        self.returncode = returncode


class ScenarioError(CodegenError):
    """A simulation scenario (``[scenarios.<name>]`` of a model file) cannot be read.

    Attributes
    ----------
    source : str or None
        The model file.
    scenario : str
        The scenario's name.
    key : str
        The offending key (``"inputs.F_env"``, ``"duration"``), or ``""`` for
        the table as a whole.
    """

    def __init__(self, message: str, *, source: str | None = None, scenario: str = "",
                 key: str = ""):
        where = f"scenario '{scenario}'" + (f", key '{key}'" if key else "")
        super().__init__(f"{source or 'model'}: {where}: {message}")
        self.source = source
        self.scenario = scenario
        self.key = key
