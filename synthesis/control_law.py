"""The result of synthesis: a :class:`ControlLaw`, the single input of code generation.

A control law is a sampled-data controller described symbolically:

* **measured signals** — declared outputs of the plant the controller reads;
* **definitions** — named intermediate expressions, evaluated in order (the
  coordination error, the load-dependent flow gain, the saturated flywheel
  speed, …); each may use the measured signals, parameters, internal states
  and earlier definitions;
* **internal states** — with their continuous-time update law and initial
  value (a fictitious flywheel's speed, an estimate), and **derivative
  estimates** ŵ̇ of a defined signal w (implemented by a backward difference
  over one sample period, as the first seed does);
* **commands** — the efforts the controller applies to the plant's command
  ports (a spool force, a joystick motor torque);
* **parameters** — the model's and the design's, with their numeric values;
* the **sample period** and the **passivity certificate** of the closed loop;
* the **steps** that produced it, each with its own text and JSON record.

Examples
--------
>>> import sympy
>>> x, k = sympy.symbols("x k", real=True)
>>> law = ControlLaw(name="p", measured=(Signal(x, "m", "position"),), definitions=(),
...                  states=(), estimates=(), commands=(Command("F", -k*x, "N", "force"),),
...                  parameters=((k, 2.0),), sample_period=1e-3)
>>> law.commands[0].expr
-k*x
>>> law.symbols_needed() == {x, k}
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import sympy

__all__ = ["Signal", "Definition", "InternalState", "DerivativeEstimate", "Command",
           "StepRecord", "ControlLaw"]


@dataclass(frozen=True)
class Signal:
    """A measured signal: a declared output of the plant."""

    symbol: sympy.Symbol
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class Definition:
    """``symbol := expr``, evaluated in order before the commands."""

    symbol: sympy.Symbol
    expr: sympy.Expr
    description: str = ""


@dataclass(frozen=True)
class InternalState:
    """A controller state with its continuous-time law ``d symbol/dt = derivative``.

    ``kind`` tells code generation how to discretise it: ``"flywheel"`` (an
    energy-consistent update of ½·inertia·symbol²) or ``"integrator"``.
    """

    symbol: sympy.Symbol
    derivative: sympy.Expr
    initial: sympy.Expr
    kind: str = "integrator"
    inertia: sympy.Expr = sympy.Integer(1)
    description: str = ""


@dataclass(frozen=True)
class DerivativeEstimate:
    """``symbol`` estimates d/dt of the defined signal ``of`` (a backward difference)."""

    symbol: sympy.Symbol
    of: sympy.Expr
    description: str = ""


@dataclass(frozen=True)
class Command:
    """The effort applied to the plant's command source ``name``."""

    name: str
    expr: sympy.Expr
    unit: str = ""
    description: str = ""


@dataclass(frozen=True)
class StepRecord:
    """What one pipeline step produced: its text, its JSON record and the result object."""

    name: str
    procedure: str
    text: str
    data: Any
    result: Any = field(default=None, compare=False, repr=False)


def _s(expr) -> str:
    return str(expr)


@dataclass(frozen=True)
class ControlLaw:
    """A synthesized controller (see the module docstring).

    Attributes
    ----------
    name : str
        The model's name.
    measured : tuple of Signal
    definitions : tuple of Definition
    states : tuple of InternalState
    estimates : tuple of DerivativeEstimate
    commands : tuple of Command
    parameters : tuple of (Symbol, float or None)
        Every parameter the law uses, with its nominal value.
    sample_period : float
        Seconds.
    certificate : object
        The closed loop's passivity certificate (a
        :class:`~synthesis.compose.CompositeCertificate` or
        :class:`~synthesis.certificate.PassivityResult`), or None.
    steps : tuple of StepRecord
    facts : tuple of str
        Statements the derivation established (each with its proof status).
    ranges : tuple of (Symbol, (float, float))
        The declared operating range of measured signals (``[control].ranges``).
    results : tuple of (str, sympy.Basic)
        Named symbolic results of the steps (e.g. ``"haptic"``: the master's
        dynamics under coordination; ``"flywheel_initial_speed"``).
    """

    name: str
    measured: tuple
    definitions: tuple
    states: tuple
    estimates: tuple
    commands: tuple
    parameters: tuple
    sample_period: float
    certificate: Any = None
    steps: tuple = ()
    facts: tuple = ()
    results: tuple = ()
    ranges: tuple = ()

    def symbols_needed(self) -> set:
        """The symbols the law reads from outside: measured signals and parameters."""
        defined = {d.symbol for d in self.definitions}
        out: set = set()
        for d in self.definitions:
            out |= d.expr.free_symbols
        for c in self.commands:
            out |= c.expr.free_symbols
        for s in self.states:
            out |= s.derivative.free_symbols | s.initial.free_symbols
        for e in self.estimates:
            out |= e.of.free_symbols
        return out - defined - {e.symbol for e in self.estimates} \
            - {s.symbol for s in self.states}

    def result(self, name: str):
        """The named symbolic result ``name`` (``KeyError`` if no step produced it)."""
        for k, v in self.results:
            if k == name:
                return v
        raise KeyError(name)

    def expanded(self, expr) -> sympy.Expr:
        """``expr`` with the definitions substituted (innermost last)."""
        for d in reversed(self.definitions):
            expr = expr.xreplace({d.symbol: d.expr})
        return expr

    @property
    def certificate_holds(self) -> bool | None:
        """Whether the certificate holds (None when there is none)."""
        c = self.certificate
        if c is None:
            return None
        if hasattr(c, "holds"):
            return c.holds
        if hasattr(c, "recheck"):
            checked = c.recheck()
            return None if checked is None else bool(checked)
        return None

    def describe(self) -> str:
        """The law as text: signals, definitions, states, commands, certificate."""
        lines = [f"control law for {self.name} (sample period {self.sample_period:g} s)",
                 "  measured: " + ", ".join(str(m.symbol) for m in self.measured)]
        for d in self.definitions:
            lines.append(f"  {d.symbol} := {d.expr}")
        for e in self.estimates:
            lines.append(f"  {e.symbol} ≈ d/dt({e.of})   (backward difference)")
        for s in self.states:
            lines.append(f"  d/dt {s.symbol} = {s.derivative}   ({s.kind}, {s.symbol}(0) = "
                         f"{s.initial})")
        for c in self.commands:
            lines.append(f"  {c.name} = {c.expr}")
        status = {True: "holds", False: "FAILS", None: "not shown"}[self.certificate_holds]
        lines.append(f"  passivity certificate: {status}")
        for f in self.facts:
            lines.append(f"  {f}")
        return "\n".join(lines)

    def to_latex(self) -> str:
        """The definitions, updates and commands as a LaTeX ``aligned`` block."""
        rows = [rf"{sympy.latex(d.symbol)} &:= {sympy.latex(d.expr)}" for d in self.definitions]
        rows += [rf"{sympy.latex(e.symbol)} &\approx \tfrac{{d}}{{dt}}"
                 rf"\left({sympy.latex(e.of)}\right)" for e in self.estimates]
        rows += [rf"\dot{{{sympy.latex(s.symbol)}}} &= {sympy.latex(s.derivative)}"
                 for s in self.states]
        rows += [rf"{sympy.latex(sympy.Symbol(c.name))} &= {sympy.latex(c.expr)}"
                 for c in self.commands]
        return "\\begin{aligned}\n" + " \\\\\n".join(rows) + "\n\\end{aligned}"

    def _repr_latex_(self) -> str:
        r"""Jupyter's rendering: :meth:`to_latex` as display math.

        Examples
        --------
        >>> x, k = sympy.symbols("x k", real=True)
        >>> law = ControlLaw(name="p", measured=(Signal(x),), definitions=(), states=(),
        ...                  estimates=(), commands=(Command("F", -k*x),),
        ...                  parameters=((k, 2.0),), sample_period=1e-3)
        >>> print(law._repr_latex_())
        $$\begin{aligned}
        F &= - k x
        \end{aligned}$$
        """
        return f"$${self.to_latex()}$$"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: expressions as strings that ``sympy.sympify`` reads back."""
        cert = self.certificate
        return {
            "name": self.name,
            "sample_period": self.sample_period,
            "measured": [{"name": _s(m.symbol), "unit": m.unit, "description": m.description}
                         for m in self.measured],
            "definitions": [{"name": _s(d.symbol), "expr": _s(d.expr),
                             "description": d.description} for d in self.definitions],
            "estimates": [{"name": _s(e.symbol), "of": _s(e.of), "method": "backward difference",
                           "description": e.description} for e in self.estimates],
            "states": [{"name": _s(s.symbol), "derivative": _s(s.derivative),
                        "initial": _s(s.initial), "kind": s.kind, "inertia": _s(s.inertia),
                        "description": s.description} for s in self.states],
            "commands": [{"name": c.name, "expr": _s(c.expr), "unit": c.unit,
                          "description": c.description} for c in self.commands],
            "parameters": {_s(p): v for p, v in self.parameters},
            "certificate": {"holds": self.certificate_holds,
                            **(cert.to_dict() if hasattr(cert, "to_dict") else {})},
            "steps": [{"name": s.name, "procedure": s.procedure, "result": s.data}
                      for s in self.steps],
            "facts": list(self.facts),
            "results": {k: _s(v) for k, v in self.results},
            "ranges": {_s(k): list(v) for k, v in self.ranges},
        }

    def __str__(self) -> str:
        return self.describe()
