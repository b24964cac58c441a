"""The controller step function: one named CasADi Function per :class:`~synthesis.ControlLaw`.

:func:`controller_function` discretises a control law for its sample period T
and builds ``<name>_step:(y, xc, p) -> (u, xc_next, fault)``:

* ``y`` — the measured signals, in ``law.measured`` order;
* ``xc`` — the controller state: the internal states (``law.states`` order),
  then the previous value of each estimated signal (``law.estimates`` order),
  then an ``initialised`` flag (0 before the first call, 1 after);
* ``p`` — the parameters, in ``law.parameters`` order;
* ``u`` — the commands (``law.commands`` order), ``xc_next`` — the next
  controller state, ``fault`` — one 0.0/1.0 flag per fault name.

One step, in order: the definitions (every one, every step); the derivative
estimates ŵ̇ = (w − w_prev)/T, a backward difference — **0 on the first call**
(``initialised = 0``), when there is no previous value; the state updates and
the commands, all from the current values.

Discretisation of the internal states
-------------------------------------
* ``"flywheel"``: energy-consistent. With H = ½Mḟ², the update is
  H' = H + T·ḟ·M·f̈ (f̈ the state's law at the current values: the port power
  into the flywheel times T), ḟ' = sgn(ḟ)·√(2H'/M) with sgn(0) := +1. M cancels:
  ḟ'² = ḟ² + 2T·ḟ·f̈, so the update itself never divides by M. If H' ≤ 0 the
  flywheel is empty: ḟ' := 0 and the flag ``flywheel_low`` is set (an
  energy-floor report: the commands of this step are kept; it is not set on
  a step that falls back, see below, since the state is then held).
* ``"integrator"``: forward Euler, x' = x + T·ẋ.

Guards (no input makes an output NaN or Inf)
--------------------------------------------
Found generically by walking the sympy trees; each site is active only on the
path where its value is used (inside a ``Piecewise`` branch only when that
branch is taken, with the branch's earlier conditions false):

* ``division_by_zero`` — a negative power whose base is exactly 0 (a
  vanishing flow gain K̄ as P_L → P_s, a zero parameter); the base is replaced
  by 1 so nothing non-finite is computed;
* ``negative_sqrt`` — a non-integer power (sqrt, constpow) of a negative base,
  or a symbolic power of a base < 0 (or of 0 with a negative exponent); the
  base is replaced by 0 (by 1 for a negative exponent);
* ``log_domain`` — ``log`` of an argument ≤ 0 (replaced by 1);
* ``inverse_trig_domain`` — ``asin``/``acos`` of |argument| > 1 (replaced by 0);
* ``non_finite`` — a value outside ±DBL_MAX (or NaN): checked for every
  estimate, state derivative, next state and command, and for every argument
  of a node that could hide a non-finite value (a comparison, ``sign``,
  ``Max``/``Min``, ``atan``, ``exp``, 1/x, ...; ``Add``, ``Mul``, positive
  integer powers, ``Abs``, ``sin``/``cos``/``tan``/``sinh``/``cosh`` propagate
  it to a checked value). A definition is not checked itself: its Inf or NaN
  either propagates to one of those, or stops at a node whose arguments are
  checked, or sits in a ``Piecewise`` branch that is not taken (and does not
  matter).

Cheap forms (the same values and flags, fewer operations in the C step): a
divisor guard is ``d + (d == 0)``; the path-free ``non_finite`` checks are one
test ``Σ v·z == 0`` (z a run-time zero: v·0 is NaN exactly when v is ±Inf or
NaN); a product with several factors 1/dᵢⁿ is one division by the product of
the guarded dᵢⁿ (rounding may differ from sequential division by a few ulps;
in double, where that product overflows the quotient is 0, and where it
underflows to 0 the quotient is non-finite and flagged — only for divisors
beyond ~1e154 or below ~1e-154);
repeated conditions are dropped and the flags are or-ed as balanced trees.

A site is skipped when the sympy assumptions prove it safe for *every real
value* of its free symbols (e.g. ``sqrt(Abs(z))``) — parameters are inputs, so
their declared positivity is not relied on. The flags present are those with
at least one site (``non_finite`` always; ``flywheel_low`` with a flywheel).
With ``monitor=`` (:mod:`codegen.monitor`, off by default) the step also
integrates the supply rate as a runtime passivity observer: extra state entries
and the report-only flag ``passivity_observer``.
If any flag other than ``flywheel_low`` or ``passivity_observer`` is set, the
step **falls back**: every command is 0 (zero effort) and ``xc_next = xc`` (the
state is held). Once a
value is non-finite, the other flags of that step may differ between double
and exact arithmetic (a NaN compares false); the fallback is the same.

Signs at zero: CasADi's ``sign(0) = 0``; the law's own ``Piecewise`` choices
(e.g. σ with sgn(0) := +1 or the v̄ saturation) define the rest; the flywheel
update uses sgn(0) := +1.

Structural preconditions: every free symbol is a measured signal, a
parameter, an internal state, a definition or an estimate; a definition may
use an estimate once everything the estimate differentiates is defined; state kinds are ``"flywheel"`` or ``"integrator"``; initial
values depend on parameters only, and every parameter has a nominal value.

:func:`reference_step` evaluates the same step from the sympy law with 50-digit
sympy arithmetic (values outside ±DBL_MAX count as non-finite, as in double).

Examples
--------
>>> import sympy
>>> from synthesis.control_law import ControlLaw, Signal, Command
>>> x, k = sympy.symbols("x k", real=True)
>>> law = ControlLaw(name="p", measured=(Signal(x, "m"),), definitions=(), states=(),
...                  estimates=(), commands=(Command("F", -k / x, "N"),),
...                  parameters=((k, 2.0),), sample_period=1e-3)
>>> ctl = controller_function(law)
>>> ctl.function
Function(p_step:(y,xc,p)->(u,xc_next,fault[2]) SXFunction)
>>> ctl.fault_names
('division_by_zero', 'non_finite')
>>> ctl.step([4.0], ctl.initial_state, [2.0]).u
(-0.5,)
>>> ctl.step([0.0], ctl.initial_state, [2.0]).faults_set
('division_by_zero',)

References
----------
P. Y. Li and K. Krishnaswamy, "Passive bilateral teleoperation of a hydraulic
actuator using an electrohydraulic passive valve", Int. J. Fluid Power 5(2),
2004: Eq 17 (the backward-difference estimate), Eq 28–35 (the controller),
Section 5.3 (the flywheel); SEED_MATH, "Numerical closed-loop simulation"
(the energy-consistent update H_f += T·ḟ·M_f f̈).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from typing import Any, Sequence

import casadi as ca
import numpy as np
import sympy
from sympy.core.relational import Relational
from sympy.logic.boolalg import BooleanAtom, BooleanFunction

from .errors import CodegenError, shorten
from .parametric import group_parameters, split_parametric
from .translate import sx_of

__all__ = ["Channel", "ControllerFunction", "StepValues", "controller_function",
           "reference_step", "FAULTS", "DBL_MAX"]

#: Largest finite double; |v| > DBL_MAX (or NaN) is non-finite.
DBL_MAX = 1.7976931348623157e308

#: Every fault flag, in the order they appear in ``fault``, with its meaning.
FAULTS = {
    "division_by_zero": "a divisor (base of a negative power) is exactly 0",
    "negative_sqrt": "a sqrt or other non-integer power of a negative number",
    "log_domain": "log of a number <= 0",
    "inverse_trig_domain": "asin or acos of a number outside [-1, 1]",
    "non_finite": "an intermediate value is Inf or NaN (overflow)",
    "flywheel_low": "a flywheel's energy would become <= 0; its speed is set to 0",
    "passivity_observer": "the observed energy W(0) + T*sum(s) is below 0 (codegen.monitor; "
                          "a report, the step does not fall back)",
}
#: Flags that make the step fall back to zero commands and a held state.
SINGULAR = ("division_by_zero", "negative_sqrt", "log_domain", "inverse_trig_domain",
            "non_finite")
#: Nodes through which an Inf/NaN argument always reaches the node's value.
_PROPAGATING = (sympy.Add, sympy.Mul, sympy.Abs, sympy.sin, sympy.cos, sympy.tan, sympy.sinh,
                sympy.cosh)
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_DPS = 50


@dataclass(frozen=True)
class Channel:
    """One entry of an input or output vector: its name, unit and description."""

    name: str
    unit: str = ""
    description: str = ""

    def to_dict(self) -> dict[str, str]:
        """JSON-serialisable form."""
        return {"name": self.name, "unit": self.unit, "description": self.description}


@dataclass(frozen=True)
class StepValues:
    """The outputs of one controller step.

    Attributes
    ----------
    u, xc_next, fault : tuple of float
        Commands, next controller state, fault flags (0.0/1.0).
    fault_names : tuple of str
        The name of each flag.
    """

    u: tuple
    xc_next: tuple
    fault: tuple
    fault_names: tuple

    @property
    def faults_set(self) -> tuple[str, ...]:
        """The names of the flags that are set."""
        return tuple(n for n, v in zip(self.fault_names, self.fault) if v != 0.0)

    def describe(self) -> str:
        """The three vectors and the set flags as text."""
        return (f"u = {list(self.u)}\nxc_next = {list(self.xc_next)}\n"
                f"faults: {', '.join(self.faults_set) or 'none'}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"u": list(self.u), "xc_next": list(self.xc_next),
                "fault": dict(zip(self.fault_names, self.fault))}


@dataclass(frozen=True)
class ControllerFunction:
    """The discretised controller of a control law (see :func:`controller_function`).

    Attributes
    ----------
    name : str
        Base name; the CasADi Function is ``<name>_step``.
    function : casadi.Function
        ``<name>_step:(y, xc, p) -> (u, xc_next, fault)``.
    inputs : tuple of Channel
        The measured signals ``y``.
    outputs : tuple of Channel
        The commands ``u``.
    states : tuple of Channel
        The controller state ``xc``.
    faults : tuple of Channel
        The flags of ``fault`` (unit "").
    parameters : tuple of (str, float)
        Parameter names and nominal values (the order of ``p``).
    initial_state : tuple of float
        ``xc`` before the first call (states at their initial values with the
        nominal parameters, previous values 0, ``initialised`` 0).
    sample_period : float
        T in seconds.
    flops : int
        Operations of one step once the parameters are prepared: those of
        ``core`` (inputs, outputs and constants not counted).
    guards : int
        Number of guard sites in the step.
    prepare : casadi.Function
        ``<name>_prepare:(p) -> pd``, the step's parameter-only subexpressions
        (:func:`codegen.parametric.split_parametric`); run once per parameter set.
    core : casadi.Function
        ``<name>_core:(y, xc, pd) -> (u, xc_next, fault)``; ``core(y, xc,
        prepare(p))`` equals ``function(y, xc, p)`` bit for bit.
    prepare_flops : int
        Operations of ``prepare``.
    """

    name: str
    function: Any
    inputs: tuple
    outputs: tuple
    states: tuple
    faults: tuple
    parameters: tuple
    initial_state: tuple
    sample_period: float
    flops: int
    guards: int
    prepare: Any = None
    core: Any = None
    prepare_flops: int = 0

    @property
    def function_name(self) -> str:
        """``<name>_step``."""
        return self.function.name()

    @property
    def fault_names(self) -> tuple[str, ...]:
        """Names of the fault flags, in order."""
        return tuple(f.name for f in self.faults)

    @property
    def nominal_parameters(self) -> tuple[float, ...]:
        """The nominal parameter vector ``p``."""
        return tuple(v for _, v in self.parameters)

    def step(self, y: Sequence[float], xc: Sequence[float], p: Sequence[float]) -> StepValues:
        """Evaluate one step with the CasADi Function (double precision, in Python)."""
        u, xn, fault = (np.asarray(v.full(), dtype=float).ravel()
                        for v in self.function(np.asarray(y, float), np.asarray(xc, float),
                                               np.asarray(p, float)))
        return StepValues(tuple(map(float, u)), tuple(map(float, xn)),
                          tuple(map(float, fault)), self.fault_names)

    def describe(self) -> str:
        """The signature, the vectors with units, and the size of the step."""
        def row(c: Channel) -> str:
            unit = f" [{c.unit}]" if c.unit else ""
            return f"    {c.name}{unit}" + (f" — {c.description}" if c.description else "")
        lines = [f"{self.function_name}: sample period {self.sample_period:g} s, "
                 f"{self.flops} operations per step (+{self.prepare_flops} once per "
                 f"parameter set), {self.guards} guard sites"]
        for title, chans in (("y (measured)", self.inputs), ("xc (state)", self.states),
                             ("u (commands)", self.outputs), ("fault", self.faults)):
            lines.append(f"  {title}:")
            lines += [row(c) for c in chans]
        lines.append("  p (parameters): " + ", ".join(f"{n}={v:g}" for n, v in self.parameters))
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (without the CasADi Function itself)."""
        return {"name": self.name, "function": self.function_name,
                "inputs": [c.to_dict() for c in self.inputs],
                "outputs": [c.to_dict() for c in self.outputs],
                "states": [c.to_dict() for c in self.states],
                "faults": [c.to_dict() for c in self.faults],
                "parameters": {n: v for n, v in self.parameters},
                "initial_state": list(self.initial_state),
                "sample_period": self.sample_period, "flops": self.flops,
                "prepare_flops": self.prepare_flops, "guards": self.guards}


# --------------------------------------------------------------------------- backends
class _SX:
    """CasADi SX arithmetic for the step walker (a condition None means "always")."""

    const = staticmethod(ca.SX)
    sqrt = staticmethod(ca.sqrt)
    # conditions are 0.0/1.0: not, or, and as 1 - a, (a + b > 0), a*b, and an or of
    # many as one sum > 0 — branch-free in C (CasADi prints || and && as C's
    # short-circuit operators, i.e. jumps; fmax is a libm call)
    not_ = staticmethod(lambda a: 1 - a)
    or_ = staticmethod(lambda a, b: ca.gt(a + b, 0))
    any_ = staticmethod(lambda conds: conds[0] if len(conds) == 1
                        else ca.gt(_reduce(lambda a, c: a + c, list(conds)), 0))
    select = staticmethod(ca.if_else)
    finite = staticmethod(lambda v: ca.le(ca.fabs(v), DBL_MAX))
    eq0 = staticmethod(lambda v: ca.eq(v, 0))
    lt0 = staticmethod(lambda v: ca.lt(v, 0))
    le0 = staticmethod(lambda v: ca.le(v, 0))
    absgt1 = staticmethod(lambda v: ca.gt(ca.fabs(v), 1))
    and_ = staticmethod(lambda a, b: b if a is None else a if b is None else a * b)
    #: ``1`` where the flag ``zero`` (0/1) is set, else ``v``: ``v + zero`` is exact (one op).
    nonzero = staticmethod(lambda zero, v: v + zero)

    @staticmethod
    def all_finite(values: list):
        """1 if every value is finite, else 0: Σ v·z == 0 with z = 0 built at run time.

        v·0 is ±0 for a finite v and NaN for ±Inf or NaN; the sum is NaN as soon as
        one term is. z = (a < 0) && !(a < 0) is 0 for every a (NaN included) but not
        a constant CasADi or C may fold, so v·z is evaluated: two floating-point
        operations per value instead of |v| <= DBL_MAX and a logical and.
        """
        zero = ca.logic_and(ca.lt(values[0], 0), ca.logic_not(ca.lt(values[0], 0)))
        return ca.eq(_reduce(lambda a, c: a + c, [v * zero for v in values]), 0)

    @staticmethod
    def same(p, q) -> bool:
        """Two path conditions (None: always) are the same SX expression."""
        if p is None or q is None:
            return p is None and q is None
        return bool(ca.is_equal(p, q, 8))

    @staticmethod
    def unique(conds: list) -> list:
        """``conds`` without repeats of the same SX node."""
        out: list = []
        for c in conds:
            if not any(ca.is_equal(c, d, 0) for d in out):
                out.append(c)
        return out

    @staticmethod
    def number(node):
        return sx_of(node, {}, cse=False)

    @staticmethod
    def apply(node, args):
        """``node``'s operator applied to the values of its non-numeric arguments."""
        mapping, rebuilt = {}, []
        for a, v in zip(node.args, args):
            if v is None:
                rebuilt.append(a)
            else:
                d = sympy.Dummy() if _is_boolean(a) else sympy.Dummy(real=True)
                mapping[d] = v
                rebuilt.append(d)
        return sx_of(node.func(*rebuilt, evaluate=False) if isinstance(node, sympy.Pow)
                     else node.func(*rebuilt), mapping, cse=False)


def _known(v, test) -> bool:
    """``test(v)`` for a finite sympy number, False otherwise (as a NaN compares in C)."""
    return bool(v.is_finite) and bool(test(v))


class _Exact:
    """50-digit sympy arithmetic for the step walker (values: sympy numbers and bools)."""

    const = staticmethod(lambda value: sympy.Float(value, _DPS))
    sqrt = staticmethod(lambda v: sympy.sqrt(v).evalf(_DPS))
    not_ = staticmethod(lambda a: not a)
    or_ = staticmethod(lambda a, b: a or b)
    select = staticmethod(lambda c, a, b: a if (c is None or c) else b)
    finite = staticmethod(lambda v: _known(v, lambda z: abs(z) <= DBL_MAX))
    eq0 = staticmethod(lambda v: bool(v.is_zero))
    lt0 = staticmethod(lambda v: _known(v, lambda z: z < 0))
    le0 = staticmethod(lambda v: _known(v, lambda z: z <= 0))
    absgt1 = staticmethod(lambda v: v.is_finite is False or _known(v, lambda z: abs(z) > 1))
    and_ = staticmethod(lambda a, b: b if a is None else a if b is None else (a and b))
    nonzero = staticmethod(lambda zero, v: sympy.Float(1, _DPS) if zero else v)
    all_finite = staticmethod(lambda values: all(_Exact.finite(v) for v in values))
    unique = staticmethod(list)
    same = staticmethod(lambda p, q: p == q)
    any_ = staticmethod(any)

    @staticmethod
    def number(node):
        if isinstance(node, BooleanAtom):
            return bool(node)
        return node if node.is_Float else sympy.Float(node.evalf(_DPS), _DPS)

    @staticmethod
    def apply(node, args):
        result = node.func(*[a if v is None else v for a, v in zip(node.args, args)])
        if isinstance(result, (bool, Relational, BooleanAtom, BooleanFunction)):
            return bool(result)
        return result.evalf(_DPS)


def _is_boolean(node) -> bool:
    return isinstance(node, (Relational, BooleanFunction, BooleanAtom))


def _is_number(node) -> bool:
    return isinstance(node, BooleanAtom) or (isinstance(node, sympy.Expr) and node.is_number)


def _reciprocal(node) -> bool:
    """Whether ``node`` is d^n with a negative integer n and a non-numeric base d."""
    return bool(isinstance(node, sympy.Pow) and node.exp.is_Integer and node.exp.is_negative
                and not _is_number(node.base))


def _real(expr):
    """``expr`` with its free symbols replaced by real symbols without other assumptions."""
    return expr.xreplace({s: sympy.Dummy(real=True) for s in expr.free_symbols})


@functools.lru_cache(maxsize=4096)
def _proved(node, prop: str) -> bool:
    """Whether ``node`` has ``prop`` for every real value of its free symbols."""
    real = _real(node)
    return real.is_zero is False if prop == "is_nonzero" else bool(getattr(real, prop))


class _Walker:
    """Evaluates sympy trees with a backend and records guard sites (flag, condition)."""

    def __init__(self, backend, values: dict, parameters: frozenset = frozenset()):
        self.b = backend
        self.values = dict(values)
        self.parameters = parameters     # grouped into parameter-only sub-nodes (SX only)
        self.memo: dict = {}
        self.sites: dict[str, list] = {}
        self.finite: list = []           # values of the path-free non_finite sites
        self._seen: set = set()

    def site(self, flag: str, path, key, node, cond) -> None:
        token = (flag, node, key)
        if token in self._seen:
            return
        self._seen.add(token)
        self.sites.setdefault(flag, []).append((path, cond))

    def check_finite(self, value, path, key, node) -> None:
        if path is not None:
            self.site("non_finite", path, key, ("finite", node), self.b.not_(self.b.finite(value)))
            return
        token = ("non_finite", ("finite", node), key)
        if token not in self._seen:
            self._seen.add(token)
            self.finite.append(value)

    def __call__(self, node, path=None, key=()):
        if self.parameters and isinstance(node, (sympy.Add, sympy.Mul)):
            node = group_parameters(node, self.parameters)
        return self._visit(node, path, key)

    def _visit(self, node, path, key):
        if isinstance(node, sympy.Symbol):
            try:
                return self.values[node]
            except KeyError:
                raise CodegenError(f"symbol '{node}' is neither a measured signal, a parameter, "
                                   f"an internal state, a definition nor an estimate of the "
                                   f"law; declare it") from None
        if _is_number(node):
            if node not in self.memo:
                self.memo[node] = self.b.number(node)
            return self.memo[node]
        if isinstance(node, sympy.Piecewise):
            return self._piecewise(node, path, key)
        if isinstance(node, sympy.Mul) and sum(map(_reciprocal, node.args)) > 1:
            return self._quotient(node, path, key)
        args = [None if _is_number(a) else self(a, path, key) for a in node.args]
        if isinstance(node, sympy.Pow):
            return self._pow(node, args, path, key)
        b = self.b
        if isinstance(node, sympy.log):
            (a,) = args
            if not _proved(node.args[0], "is_extended_positive"):
                bad = b.le0(a)
                self.site("log_domain", path, key, node, bad)
                args = [b.select(bad, b.const(1.0), a)]
        elif isinstance(node, (sympy.asin, sympy.acos)):
            (a,) = args
            bad = b.absgt1(a)
            self.site("inverse_trig_domain", path, key, node, bad)
            args = [b.select(bad, b.const(0.0), a)]
        elif not isinstance(node, _PROPAGATING) and not isinstance(node, BooleanFunction):
            for a, v in zip(node.args, args):
                if v is not None and not _is_boolean(a):
                    self.check_finite(v, path, key, a)
        if node in self.memo:
            return self.memo[node]
        value = b.apply(node, args)
        self.memo[node] = value
        return value

    def _quotient(self, node, path, key):
        """A product with several factors 1/d^n as one division by the product of the d^n.

        The guards of each d are those of 1/d^n (``_pow``); one division instead of
        several (the rounding differs from sequential division by a few ulps).
        """
        num, den = [], []
        for a in node.args:
            if _reciprocal(a):
                den.append(self._pow(a, [self(a.args[0], path, key), None], path, key,
                                     denominator=True))
            elif not _is_number(a):
                num.append(self(a, path, key))
        if node in self.memo:
            return self.memo[node]
        coeff = [self.b.number(a) for a in node.args if _is_number(a)]
        num = coeff + num
        value = _reduce(lambda x, z: x * z, num) if num else self.b.const(1.0)
        value = value / _reduce(lambda x, z: x * z, den)
        self.memo[node] = value
        return value

    def _pow(self, node, args, path, key, *, denominator: bool = False):
        b = self.b
        base, exponent = node.args
        bv, ev = args
        if bv is None:                       # a constant base: only the exponent can be bad
            self.check_finite(ev, path, key, exponent)
        elif ev is None:
            negative = bool(exponent.is_negative)
            integer = bool(exponent.is_integer)
            bad = None
            if negative:
                self.check_finite(bv, path, key, base)
                if not _proved(base, "is_nonzero"):
                    zero = b.eq0(bv)
                    self.site("division_by_zero", path, key, node, zero)
                    bad = zero
            if not integer and not _proved(base, "is_extended_nonnegative"):
                neg = b.lt0(bv)
                self.site("negative_sqrt", path, key, node, neg)
                bad = neg if bad is None else b.or_(bad, neg)
            if bad is not None and integer:    # only the zero test: bv + (bv == 0)
                bv = b.nonzero(bad, bv)
            elif bad is not None:
                bv = b.select(bad, b.const(1.0 if negative else 0.0), bv)
            if denominator:                     # the guarded d^n of a factor 1/d^n
                mkey = ("denominator", node)
                if mkey not in self.memo:
                    self.memo[mkey] = b.apply(sympy.Pow(base, -exponent, evaluate=False),
                                              [bv, None])
                return self.memo[mkey]
        else:
            self.check_finite(bv, path, key, base)
            self.check_finite(ev, path, key, exponent)
            neg = b.lt0(bv)
            if not _proved(base, "is_extended_nonnegative"):
                self.site("negative_sqrt", path, key, node, neg)
            zero = b.and_(b.eq0(bv), b.lt0(ev))
            self.site("division_by_zero", path, key, node, zero)
            bv = b.select(b.or_(neg, zero), b.const(1.0), bv)
        if node in self.memo:
            return self.memo[node]
        value = b.apply(node, [bv, ev])
        self.memo[node] = value
        return value

    def _piecewise(self, node, path, key):
        b = self.b
        none_before = None
        conds, exprs = [], []
        for i, pair in enumerate(node.args):
            cpath = b.and_(path, none_before)
            cv = self(pair.cond, cpath, key + ((node, i, "c"),))
            take = b.and_(none_before, cv) if pair.cond is not sympy.true else none_before
            exprs.append(self(pair.expr, b.and_(path, take), key + ((node, i, "e"),)))
            conds.append(cv)
            if pair.cond is not sympy.true:
                nb = b.not_(cv)
                none_before = nb if none_before is None else b.and_(none_before, nb)
        if node in self.memo:
            return self.memo[node]
        result = exprs[-1]
        for cv, ev in zip(reversed(conds[:-1]), reversed(exprs[:-1])):
            result = b.select(cv, ev, result)
        self.memo[node] = result
        return result


# --------------------------------------------------------------------------- the step
def _check_law(law) -> None:
    problems = []
    estimates = {e.symbol: e for e in law.estimates}
    later = {d.symbol for d in law.definitions}
    for d in law.definitions:
        later.discard(d.symbol)
        for sym in sorted(d.expr.free_symbols & set(estimates), key=str):
            needs = estimates[sym].of.free_symbols & (later | {d.symbol})
            if needs:
                problems.append(f"definition '{d.symbol}' uses the estimate {sym} of "
                                f"{estimates[sym].of}, which needs the later definition(s) "
                                f"{', '.join(sorted(map(str, needs)))}; an estimate can only "
                                f"be used after everything it differentiates is defined")
    for s in law.states:
        if s.kind not in ("flywheel", "integrator"):
            problems.append(f"internal state '{s.symbol}' has kind {s.kind!r}; expected "
                            f"'flywheel' or 'integrator'")
    missing = [str(p) for p, v in law.parameters if v is None]
    if missing:
        problems.append(f"parameter(s) {', '.join(missing)} have no nominal value; give each a "
                        f"value in the model file")
    if not (isinstance(law.sample_period, (int, float)) and law.sample_period > 0):
        problems.append(f"sample period {law.sample_period!r} is not a positive number of "
                        f"seconds")
    if problems:
        raise CodegenError(f"control law '{law.name}' cannot be discretised: "
                           + "; ".join(problems))


def _step(law, backend, y, xc, p, *, group: bool = False):
    """``(u, xc_next, flags, guard count)`` of one step with ``backend`` values.

    ``group``: parameter-only arguments of every Add/Mul form one sub-node
    (:func:`codegen.parametric.group_parameters`), for the split of the SX step.
    """
    b = backend
    parameters = frozenset(s for s, _ in law.parameters) if group else frozenset()
    ns = len(law.states)
    values = {m.symbol: v for m, v in zip(law.measured, y)}
    values.update({s: v for (s, _), v in zip(law.parameters, p)})
    values.update({s.symbol: v for s, v in zip(law.states, xc[:ns])})
    walk = _Walker(b, values, parameters)
    roots = []
    period = b.const(float(law.sample_period))
    initialised = b.not_(b.eq0(xc[-1]))
    signals: dict = {}

    def estimate(k, e):
        # the backward difference of e.of, once everything it reads is available
        w = walk(e.of)
        rate = b.select(initialised, (w - xc[ns + k]) / period, b.const(0.0))
        walk.values[e.symbol] = rate
        signals[k] = w
        roots.extend([(e.of, w), (e.symbol, rate)])

    for d in law.definitions:
        for k, e in enumerate(law.estimates):
            if k not in signals and e.symbol in d.expr.free_symbols:
                estimate(k, e)
        walk.values[d.symbol] = walk(d.expr)   # an Inf/NaN here reaches a checked root
    for k, e in enumerate(law.estimates):
        if k not in signals:
            estimate(k, e)
    signals = [signals[k] for k in range(len(law.estimates))]
    next_states, low = [], None
    for s, x in zip(law.states, xc[:ns]):
        rate = walk(s.derivative)
        roots.append((s.symbol, rate))
        if s.kind == "flywheel":
            square = x * x + 2 * period * x * rate
            empty = b.le0(square)
            low = empty if low is None else b.or_(low, empty)
            sgn = b.select(b.lt0(x), b.const(-1.0), b.const(1.0))
            nxt = b.select(empty, b.const(0.0), sgn * b.sqrt(b.select(empty, b.const(1.0),
                                                                      square)))
            roots.append((("square", s.symbol), square))
        else:
            nxt = x + period * rate
        roots.append((("next", s.symbol), nxt))
        next_states.append(nxt)
    commands = []
    for c in law.commands:
        v = walk(c.expr)
        roots.append((c.name, v))
        commands.append(v)
    for name, v in roots:
        walk.check_finite(v, None, (), ("root", name))
    flags = {}
    for name in FAULTS:
        if name == "flywheel_low":
            if low is not None:
                flags[name] = low
            continue
        conds = _by_path(b, walk.sites.get(name, []))
        if name == "non_finite" and walk.finite:
            conds = [b.not_(b.all_finite(b.unique(walk.finite)))] + conds
        if conds:
            flags[name] = b.any_(conds)
    guards = (sum(len(v) for v in walk.sites.values()) + len(walk.finite)
              + (len(law.states) if low is not None else 0))
    present = [flags[name] for name in SINGULAR if name in flags]
    singular = b.any_(present) if present else None
    if "flywheel_low" in flags and singular is not None:
        flags["flywheel_low"] = b.and_(flags["flywheel_low"], b.not_(singular))
    raw = next_states + signals + [b.const(1.0)]
    if singular is None:                  # nothing can fault
        return commands, raw, flags, guards
    zero = b.const(0.0)
    u = [b.select(singular, zero, v) for v in commands]
    xn = [b.select(singular, old, new) for old, new in zip(xc, raw)]
    return u, xn, flags, guards


def _by_path(b, sites: list) -> list:
    """One condition per distinct path: ``path and (c1 or c2 ...)`` for its sites' cᵢ.

    The same flag as or-ing every ``path_i and c_i``; the inner or of conditions
    that depend on parameters only is then parameter-only itself (computed once
    by ``<name>_prepare``), so the step pays one ``and`` and ``or`` per path.
    """
    groups: list = []
    for path, cond in sites:
        for group in groups:
            if b.same(group[0], path):
                group[1].append(cond)
                break
        else:
            groups.append([path, [cond]])
    return b.unique([b.and_(path, b.any_(b.unique(conds))) for path, conds in groups])


def _reduce(op, items: list):
    """``op`` over ``items`` as a balanced tree (short dependency chains in the C code)."""
    while len(items) > 1:
        items = [op(items[i], items[i + 1]) if i + 1 < len(items) else items[i]
                 for i in range(0, len(items), 2)]
    return items[0]


def _channels(law):
    inputs = tuple(Channel(str(m.symbol), m.unit, m.description) for m in law.measured)
    outputs = tuple(Channel(c.name, c.unit, c.description) for c in law.commands)
    states = tuple(Channel(str(s.symbol), "", f"{s.description} ({s.kind}: d/dt "
                           f"{s.symbol} = {shorten(s.derivative, 80)})".lstrip())
                   for s in law.states)
    states += tuple(Channel(f"{e.symbol}_prev", "", f"previous value of {shorten(e.of, 80)} "
                            f"(for the backward difference {e.symbol})") for e in law.estimates)
    states += (Channel("initialised", "", "0 before the first step, 1 after"),)
    return inputs, outputs, states


def _initial_state(law) -> tuple[float, ...]:
    walk = _Walker(_Exact(), {s: sympy.Float(v, _DPS) for s, v in law.parameters})
    out = []
    for s in law.states:
        value = walk(s.initial)
        if not (value.is_real and value.is_finite and abs(value) <= DBL_MAX):
            raise CodegenError(f"internal state '{s.symbol}': the initial value "
                               f"{shorten(s.initial)} is {value} with the nominal parameters; "
                               f"expected a finite real number")
        out.append(float(value))
    return tuple(out) + (0.0,) * len(law.estimates) + (0.0,)


def controller_function(law, *, name: str | None = None, monitor=None) -> ControllerFunction:
    """The controller step of ``law`` as one named CasADi Function.

    Parameters
    ----------
    law : synthesis.ControlLaw
        The synthesized controller.
    name : str, keyword-only, optional
        Base name (a C identifier); default ``law.name``. The Function is
        ``<name>_step``.
    monitor : codegen.monitor.PassivityObserver, keyword-only, optional
        Adds the runtime passivity observer (off by default): extra entries at
        the end of ``xc`` (the last is ``observed_energy``) and the flag
        ``passivity_observer`` at the end of ``fault``.

    Returns
    -------
    ControllerFunction

    Raises
    ------
    CodegenError
        The law breaks a structural precondition (module docstring), or the
        name is not a C identifier.
    UnsupportedExpression
        An expression has a node without a CasADi translation.

    Examples
    --------
    >>> import sympy
    >>> from synthesis.control_law import ControlLaw, Signal, Command, InternalState
    >>> x, v = sympy.symbols("x v", real=True)
    >>> law = ControlLaw(name="fw", measured=(Signal(x),), definitions=(), estimates=(),
    ...                  states=(InternalState(v, -x, sympy.Integer(2), kind="flywheel"),),
    ...                  commands=(Command("F", v * x),), parameters=(), sample_period=0.5)
    >>> ctl = controller_function(law)
    >>> ctl.initial_state
    (2.0, 0.0)
    >>> ctl.step([1.0], [2.0, 0.0], []).xc_next    # v'^2 = 4 + 2*0.5*2*(-1) = 2
    (1.4142135623730951, 1.0)
    """
    name = law.name if name is None else name
    if not isinstance(name, str) or not _IDENTIFIER.match(name):
        raise CodegenError(f"controller name {name!r} is not a C identifier; pass name= with "
                           f"a letter followed by letters, digits or '_'")
    _check_law(law)
    ny, np_ = len(law.measured), len(law.parameters)
    nx = len(law.states) + len(law.estimates) + 1
    nm = 0 if monitor is None else len(monitor.state_names)
    y, xc, p = ca.SX.sym("y", ny), ca.SX.sym("xc", nx + nm), ca.SX.sym("p", np_)
    ys, xcs, ps = [y[i] for i in range(ny)], [xc[i] for i in range(nx + nm)], \
        [p[i] for i in range(np_)]
    u, xn, flags, guards = _step(law, _SX(), ys, xcs[:nx], ps, group=True)
    if monitor is not None:               # codegen.monitor: the passivity observer
        extra, flags["passivity_observer"] = monitor.extend(law, ys, xcs[:nx], xcs[nx:], ps, u)
        xn = list(xn) + extra
    fn = ca.Function(f"{name}_step", [y, xc, p],
                     [ca.densify(ca.vertcat(*u)) if u else ca.SX(0, 1),
                      ca.densify(ca.vertcat(*xn)),
                      ca.densify(ca.vertcat(*flags.values()))],
                     ["y", "xc", "p"], ["u", "xc_next", "fault"], {"cse": True})
    split = split_parametric(name, fn)
    inputs, outputs, states = _channels(law)
    initial = _initial_state(law)
    if monitor is not None:
        states += tuple(Channel(n, "J" if n == "observed_energy" else "",
                                "passivity observer (codegen.monitor)")
                        for n in monitor.state_names)
        initial += (0.0,) * nm
    return ControllerFunction(
        name=name, function=fn, inputs=inputs, outputs=outputs, states=states,
        faults=tuple(Channel(n, "", FAULTS[n]) for n in flags),
        parameters=tuple((str(s), float(v)) for s, v in law.parameters),
        initial_state=initial, sample_period=float(law.sample_period),
        flops=split.core_flops, guards=guards, prepare=split.prepare, core=split.core,
        prepare_flops=split.prepare_flops)


def reference_step(law, y: Sequence[float], xc: Sequence[float],
                   p: Sequence[float]) -> StepValues:
    """One controller step evaluated from the sympy law in 50-digit arithmetic.

    The same discretisation, guards and fallbacks as :func:`controller_function`
    (module docstring), with every node evaluated by sympy at 50 significant
    digits; a value beyond ±DBL_MAX counts as non-finite, as it would in double.
    The inputs are taken as exact binary doubles; results are rounded to double.

    Parameters
    ----------
    law : synthesis.ControlLaw
    y, xc, p : sequence of float
        Measured signals, controller state and parameters, as for the step.

    Returns
    -------
    StepValues

    Raises
    ------
    CodegenError
        A vector has the wrong length, or the law breaks a precondition.

    Examples
    --------
    >>> import sympy
    >>> from synthesis.control_law import ControlLaw, Signal, Command
    >>> x = sympy.Symbol("x", real=True)
    >>> law = ControlLaw(name="r", measured=(Signal(x),), definitions=(), states=(),
    ...                  estimates=(), commands=(Command("F", sympy.sqrt(x)),), parameters=(),
    ...                  sample_period=1e-3)
    >>> reference_step(law, [2.0], [0.0], []).u
    (1.4142135623730951,)
    >>> reference_step(law, [-2.0], [0.0], []).faults_set
    ('negative_sqrt',)
    """
    _check_law(law)
    sizes = (len(law.measured), len(law.states) + len(law.estimates) + 1, len(law.parameters))
    vectors = []
    for what, vec, n in zip(("y", "xc", "p"), (y, xc, p), sizes):
        vec = [float(v) for v in vec]
        if len(vec) != n:
            raise CodegenError(f"reference_step('{law.name}'): {what} has {len(vec)} entries; "
                               f"expected {n}")
        vectors.append([sympy.Float(v, _DPS) for v in vec])
    u, xn, flags, _ = _step(law, _Exact(), *vectors)
    return StepValues(tuple(float(v) for v in u), tuple(float(v) for v in xn),
                      tuple(1.0 if v else 0.0 for v in flags.values()), tuple(flags))
