"""Parameter-only work out of the 1 kHz step: computed once per parameter set.

A control law's expressions mix parameters and signals: ``a_q*c_x*rho/(alpha_1**2*r_2**2)
*cos(q2)`` costs five operations per step of which four depend on parameters
only. Two pieces remove that work from the step:

* :func:`group_parameters` rewrites one ``Add`` or ``Mul`` node so that its
  parameter-only arguments form one sub-node (``(a_q*c_x*rho/(alpha_1**2*r_2**2))
  * cos(q2)``), the same value (sympy's flattening is bypassed with
  ``evaluate=False``); the step walker (:mod:`codegen.controller`) applies it to
  every node before translating it, so parameter-only sub-products become
  subgraphs of their own;
* :func:`split_parametric` then cuts the step's CasADi graph with
  ``casadi.extract_parametric``: ``<name>_prepare:(p) -> pd`` computes every
  maximal parameter-only subexpression (the parameters themselves included),
  ``<name>_core:(y, xc, pd) -> (u, xc_next, fault)`` the rest, so that
  ``core(y, xc, prepare(p))`` is the step, operation for operation (the same
  floating-point operations in the same order: the results are bit-identical).

The guards of parameter-only subexpressions (a division by a parameter that is
0, ...) are parameter-only too: ``prepare`` computes their conditions and the
step's fault flags read them, so a bad parameter still faults every step.

Examples
--------
>>> import sympy, casadi as ca
>>> k, m, x = sympy.symbols("k m x", real=True)
>>> group_parameters(2 * k * x / m, frozenset({k, m}))
x*(2*k/m)
>>> y, xc, p = ca.SX.sym("y"), ca.SX.sym("xc"), ca.SX.sym("p", 2)
>>> step = ca.Function("demo_step", [y, xc, p], [y * p[0] / p[1], xc, ca.SX(0)])
>>> split = split_parametric("demo", step)
>>> split.prepare, split.core
(Function(demo_prepare:(p[2])->(pd[2]) SXFunction), Function(demo_core:(y,xc,pd[2])->(u,xc_next,fault) SXFunction))
>>> float(split.core(3.0, 0.0, split.prepare([2.0, 4.0]))[0])
1.5
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import casadi as ca
import sympy

__all__ = ["ParametricSplit", "group_parameters", "split_parametric"]

_SKIP = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER}


@functools.lru_cache(maxsize=65536)
def group_parameters(node: sympy.Expr, parameters: frozenset) -> sympy.Expr:
    """``node`` (an Add or Mul) with its parameter-only arguments as one sub-node.

    Returns ``node`` itself when there is nothing to group: fewer than two
    parameter-only arguments (numbers count as parameter-only), or no other
    argument (then the whole node is parameter-only already).

    Parameters
    ----------
    node : sympy.Expr
    parameters : frozenset of sympy.Symbol

    Returns
    -------
    sympy.Expr
        Equal to ``node``; an unevaluated ``node.func(P, rest)``.
    """
    if not isinstance(node, (sympy.Add, sympy.Mul)):
        return node
    fixed = [a for a in node.args if a.free_symbols <= parameters]
    other = [a for a in node.args if not a.free_symbols <= parameters]
    if len(fixed) < 2 or not other:
        return node
    rest = other[0] if len(other) == 1 else node.func(*other)
    return node.func(node.func(*fixed), rest, evaluate=False)


def _count(f: ca.Function) -> int:
    return sum(1 for k in range(f.n_instructions()) if f.instruction_id(k) not in _SKIP)


@dataclass(frozen=True)
class ParametricSplit:
    """The step cut into its parameter-only part and the rest.

    Attributes
    ----------
    prepare : casadi.Function
        ``<name>_prepare:(p) -> pd``, every maximal parameter-only subexpression.
    core : casadi.Function
        ``<name>_core:(y, xc, pd) -> (u, xc_next, fault)``.
    prepare_flops, core_flops : int
        Operations of each (inputs, outputs and constants not counted).
    """

    prepare: Any
    core: Any
    prepare_flops: int
    core_flops: int

    @property
    def n_derived(self) -> int:
        """Length of ``pd``."""
        return int(self.prepare.size1_out(0))


def split_parametric(name: str, step: ca.Function) -> ParametricSplit:
    """Cut ``step:(y, xc, p) -> (u, xc_next, fault)`` into ``prepare`` and ``core``.

    The cut is made on the step's common-subexpression-eliminated graph, so a
    parameter-only subexpression used in several places is one entry of ``pd``.

    Parameters
    ----------
    name : str
        Base name of the two Functions.
    step : casadi.Function
        An SX Function with the inputs ``(y, xc, p)`` and three outputs.

    Returns
    -------
    ParametricSplit
    """
    y, xc, p = (step.sx_in(i) for i in range(3))
    groups = step.call([y, xc, p])
    ret, symbols, values = ca.extract_parametric(groups, p, {"extract_trivial": True})
    pd = ca.vertcat(*symbols) if symbols else ca.SX.sym("pd", 0)
    derived = ca.vertcat(*values) if values else ca.SX(0, 1)
    prepare = ca.Function(f"{name}_prepare", [p], [ca.densify(derived)], ["p"], ["pd"],
                          {"cse": True})
    core = ca.Function(f"{name}_core", [y, xc, pd], [ca.densify(r) for r in ret],
                       ["y", "xc", "pd"], ["u", "xc_next", "fault"], {"cse": True})
    return ParametricSplit(prepare=prepare, core=core, prepare_flops=_count(prepare),
                           core_flops=_count(core))
