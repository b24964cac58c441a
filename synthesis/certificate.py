"""Passivity certificates, counterexamples and the verifier's result: frozen, self-checking.

A :class:`PassivityCertificate` states the identity

    dW/dt − s = −ψᵀ R ψ + ψᵀ Ω ψ − Σ_k d_k

along the state equations, with ψ the signals (and their definitions in the
states and inputs), ``R`` positive semidefinite by an LDLᵀ proof, ``Ω``
skew-symmetric (so ψᵀΩψ ≡ 0; it is shown because it is the *structure* of the
interconnection) and each ``d_k >= 0`` with its reason. Its constructor runs
:meth:`PassivityCertificate.recheck`, which recomputes dW/dt − s from the
storage, the supply and the right-hand side, redoes the change of variables,
checks the identity exactly (sign normal form, ``cancel``, then ``simplify``
of the difference), the LDLᵀ reconstruction of ``R``, Ω + Ωᵀ = 0 and every
sign reason; a certificate that fails raises :class:`CertificateError` and is
never returned.

A :class:`Counterexample` is a concrete point (states, inputs, parameters)
where dW/dt − s > 0, re-evaluated exactly (30 digits) by its constructor.

Examples
--------
>>> import sympy
>>> from synthesis.passivity import System, verify_passivity
>>> p, F = sympy.symbols("p F", real=True)
>>> m, b = sympy.symbols("m b", positive=True)
>>> msd = System(states=(p,), inputs=(F,), rhs=sympy.Matrix([F - b*p/m]))
>>> res = verify_passivity(msd, p**2/(2*m), F*p/m)
>>> res.holds, res.certificate.R
(True, Matrix([[b/m**2]]))
>>> res.certificate.recheck()
True
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import sympy

from .definite import PSDProof
from .errors import CertificateError
from .signs import Nonnegative, _Prover, is_zero
from .supply import StorageFunction, SupplyRate

__all__ = ["DissipationTerm", "PassivityCertificate", "Counterexample", "PassivityResult",
           "residual_of"]


def residual_of(storage_expr, supply_expr, states, rhs) -> sympy.Expr:
    """``dW/dt − s = Σ ∂W/∂x_i · ẋ_i − s`` (not expanded).

    Examples
    --------
    >>> import sympy
    >>> x, u = sympy.symbols("x u", real=True)
    >>> residual_of(x**2/2, x*u, (x,), sympy.Matrix([-x + u]))
    -u*x + x*(u - x)
    """
    total = sympy.Integer(0)
    for x, f in zip(states, rhs):
        g = sympy.diff(storage_expr, x)
        if g != 0:
            total += g * f
    return total - supply_expr


@dataclass(frozen=True)
class DissipationTerm:
    """A term ``d >= 0`` subtracted in the identity, with the reason it is nonnegative.

    Attributes
    ----------
    expr : sympy.Expr
        ``d`` (in the signals ψ and the remaining variables).
    reason : str
        Why ``d >= 0``.
    """

    expr: sympy.Expr
    reason: str


def _display(expr):
    """``a*sign(a)`` shown as ``Abs(a)`` (display only)."""
    def fix(term):
        if not isinstance(term, sympy.Mul):
            return term
        factors = list(term.args)
        for f in list(factors):
            if isinstance(f, sympy.sign) and f.args[0] in factors:
                factors.remove(f)
                factors.remove(f.args[0])
                factors.append(sympy.Abs(f.args[0]))
        return sympy.Mul(*factors)
    return sympy.Add(*[fix(t) for t in sympy.Add.make_args(expr)])


@dataclass(frozen=True)
class PassivityCertificate:
    """dW/dt − s = −ψᵀRψ + ψᵀΩψ − Σ d_k, proven; constructed only if it rechecks.

    Attributes
    ----------
    storage : StorageFunction
    supply : SupplyRate
    states, inputs : tuple of sympy.Symbol
    rhs : sympy.ImmutableMatrix
        ẋ along which dW/dt is taken.
    residual : sympy.Expr
        dW/dt − s in the states and inputs.
    signals : tuple of sympy.Symbol
        ψ.
    definitions : tuple of (Symbol, Expr)
        Each signal that is not itself a state or input, as an expression in them.
    substitution : tuple of (Symbol, Expr)
        The change of variables used: each eliminated state or input in terms of ψ.
    R : sympy.ImmutableMatrix
        Positive semidefinite (``psd`` is the proof).
    omega : sympy.ImmutableMatrix
        Skew-symmetric.
    psd : PSDProof
    terms : tuple of DissipationTerm
    facts : tuple of Nonnegative
        The declared facts the proof used (in the signals' coordinates).
    assumptions : tuple of str
        Sign assumptions of the symbols that occur in R and the terms.
    domain : tuple of sympy.Expr
        Denominators of the equations, storage or supply assumed nonzero (the
        domain where they are defined), when the change of variables divides by them.
    """

    storage: StorageFunction
    supply: SupplyRate
    states: tuple
    inputs: tuple
    rhs: sympy.ImmutableMatrix
    residual: sympy.Expr
    signals: tuple
    definitions: tuple
    substitution: tuple
    R: sympy.ImmutableMatrix
    omega: sympy.ImmutableMatrix
    psd: PSDProof
    terms: tuple[DissipationTerm, ...] = ()
    facts: tuple[Nonnegative, ...] = ()
    assumptions: tuple[str, ...] = ()
    domain: tuple = ()
    notes: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self):
        problem = self._problem()
        if problem is not None:
            raise CertificateError(f"internal error: a passivity certificate failed its "
                                   f"re-check ({problem}); please report this")

    # -- the identity ------------------------------------------------------
    @property
    def psi(self) -> sympy.ImmutableMatrix:
        """ψ as a column."""
        return sympy.ImmutableMatrix(len(self.signals), 1, list(self.signals))

    def quadratic(self) -> sympy.Expr:
        """−ψᵀRψ."""
        if not self.signals:
            return sympy.Integer(0)
        return -(self.psi.T * self.R * self.psi)[0, 0]

    def skew_part(self) -> sympy.Expr:
        """ψᵀΩψ (identically zero)."""
        if not self.signals:
            return sympy.Integer(0)
        return (self.psi.T * self.omega * self.psi)[0, 0]

    def identity_rhs(self) -> sympy.Expr:
        """−ψᵀRψ + ψᵀΩψ − Σ d_k, in ψ and the remaining variables."""
        return self.quadratic() + self.skew_part() - sympy.Add(*[t.expr for t in self.terms])

    def dissipation(self) -> sympy.Expr:
        """ψᵀRψ + Σ d_k, the nonnegative total: dW/dt = s − dissipation."""
        return -self.quadratic() + sympy.Add(*[t.expr for t in self.terms])

    # -- re-check -------------------------------------------------------------
    def _problem(self) -> str | None:
        r = residual_of(self.storage.expr, self.supply.expr, self.states, self.rhs)
        if not is_zero(r - self.residual, use_simplify=False) and not is_zero(r - self.residual):
            return "the stored residual is not dW/dt - s"
        sub = dict(self.substitution)
        back = dict(self.definitions)
        for var, expr in sub.items():
            if not is_zero(expr.xreplace(back) - var):
                return f"the change of variables does not invert for {var}"
        r_psi = r.xreplace(sub) if sub else r
        if not is_zero(r_psi - self.identity_rhs(),
                       group_by=tuple(self.signals) + tuple(self.inputs)):
            return "the identity dW/dt - s = -psi^T R psi + psi^T Omega psi - sum d_k"
        if not self.psd.recheck() or not all(
                is_zero(x, use_simplify=False) for x in self.R - self.psd.matrix):
            return "the LDL^T reconstruction of R"
        for i in range(self.omega.rows):
            for j in range(self.omega.cols):
                if not is_zero(self.omega[i, j] + self.omega[j, i], use_simplify=False):
                    return f"Omega + Omega^T at ({i}, {j})"
        prover = _Prover(list(self.facts))
        for t in self.psd.terms:
            if prover.nonneg(t.d) is None:
                return f"the sign of the pivot {t.d}"
        for b in self.psd.blocks:
            if prover.nonneg(b.scale) is None:
                return f"the sign of the block scale {b.scale}"
        for t in self.terms:
            if prover.nonneg(t.expr) is None:
                return f"the sign of the term {t.expr}"
        return None

    def recheck(self) -> bool:
        """Re-verify everything the certificate claims; ``True`` (else it could not exist)."""
        return self._problem() is None

    # -- output -------------------------------------------------------------------
    def describe(self) -> str:
        """The certificate as text."""
        lines = ["passivity certificate: dW/dt - s = -psi^T R psi + psi^T Omega psi - sum d_k",
                 f"  storage  {self.storage.name} = {self.storage.expr}",
                 f"  supply   s = {self.supply.expr}"]
        for t in self.supply.terms:
            lines.append(f"           {t.describe()}")
        lines.append(f"  psi = [{', '.join(map(str, self.signals))}]")
        for s, d in self.definitions:
            lines.append(f"    {s} := {d}")
        if self.signals:
            lines.append(f"  R = {self.R.tolist()}")
            lines.append("  R >= 0 by LDL^T (R = sum d w w^T):")
            lines.append(self.psd.describe())
            if any(x != 0 for x in self.omega):
                lines.append(f"  Omega = {self.omega.tolist()}  (Omega + Omega^T = 0)")
        if self.terms:
            lines.append("  nonnegative terms d_k:")
            for t in self.terms:
                lines.append(f"    {_display(t.expr)} >= 0   ({t.reason})")
        if not self.signals and not self.terms:
            lines.append("  dW/dt - s = 0 identically (lossless)")
        if self.assumptions:
            lines.append(f"  assumptions: {', '.join(self.assumptions)}")
        for f in self.facts:
            lines.append(f"  fact: {f}")
        if self.domain:
            lines.append("  on the domain where these are nonzero: "
                         + ", ".join(map(str, self.domain)))
        for n in self.notes:
            lines.append(f"  note: {n}")
        lines.append("  recheck: the identity, R = L D L^T, Omega + Omega^T = 0 and every "
                     "sign reason verified exactly")
        return "\n".join(lines)

    def to_latex(self) -> str:
        """The identity in LaTeX."""
        lhs = rf"\dot{{{sympy.latex(sympy.Symbol(self.storage.name))}}} - s"
        parts = []
        if self.signals:
            parts.append(rf"-\psi^\top {sympy.latex(self.R)} \psi")
            if any(x != 0 for x in self.omega):
                parts.append(rf"+ \psi^\top {sympy.latex(self.omega)} \psi")
        for t in self.terms:
            parts.append(f"- {sympy.latex(_display(t.expr))}")
        body = " ".join(parts) if parts else "0"
        psi = sympy.latex(self.psi) if self.signals else r"\emptyset"
        return (rf"{lhs} = {body}, \quad \psi = {psi}, \quad "
                rf"W = {sympy.latex(self.storage.expr)}, \quad s = {sympy.latex(self.supply.expr)}")

    def _repr_latex_(self) -> str:
        r"""Jupyter's rendering: :meth:`to_latex` as display math.

        Examples
        --------
        >>> import sympy
        >>> from synthesis.passivity import System, verify_passivity
        >>> p, F = sympy.symbols("p F", real=True)
        >>> m, b = sympy.symbols("m b", positive=True)
        >>> msd = System(states=(p,), inputs=(F,), rhs=sympy.Matrix([F - b*p/m]))
        >>> text = verify_passivity(msd, p**2/(2*m), F*p/m).certificate._repr_latex_()
        >>> text.startswith("$$") and text.endswith("$$") and r"\frac{b}{m^{2}}" in text
        True
        """
        return f"$${self.to_latex()}$$"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (expressions as strings sympify reads)."""
        return {
            "storage": str(self.storage.expr),
            "supply": str(self.supply.expr),
            "supply_terms": [{"port": t.name, "scale": str(t.scale), "effort": str(t.effort),
                              "flow": str(t.flow)} for t in self.supply.terms],
            "residual": str(self.residual),
            "psi": [str(s) for s in self.signals],
            "definitions": {str(s): str(d) for s, d in self.definitions},
            "R": [[str(x) for x in row] for row in self.R.tolist()],
            "Omega": [[str(x) for x in row] for row in self.omega.tolist()],
            "pivots": [{"d": str(t.d), "reason": t.reason} for t in self.psd.terms],
            "terms": [{"expr": str(_display(t.expr)), "reason": t.reason} for t in self.terms],
            "assumptions": list(self.assumptions),
            "facts": [{"expr": str(f.expr), "reason": f.reason} for f in self.facts],
            "domain": [str(d) for d in self.domain],
        }


@dataclass(frozen=True)
class Counterexample:
    """A point where dW/dt − s > 0, confirmed by exact evaluation in its constructor.

    Attributes
    ----------
    residual : sympy.Expr
        dW/dt − s.
    point : mapping of sympy.Symbol to float
        Values of every free symbol of the residual (states, inputs, parameters;
        applied undefined functions such as ``K_t(x_v, P_L)`` too).
    value : float
        dW/dt − s at the point (> 0).
    term : sympy.Expr
        The additive term of the residual with the largest positive value there.
    term_value : float
    states, inputs : tuple of sympy.Symbol
        To tell the point's coordinates apart.
    facts : tuple of Nonnegative
        Declared facts, all satisfied at the point.
    seed, samples : int
        The search that found it.
    """

    residual: sympy.Expr
    point: Mapping
    value: float
    term: sympy.Expr
    term_value: float
    states: tuple = ()
    inputs: tuple = ()
    facts: tuple[Nonnegative, ...] = ()
    seed: int = 0
    samples: int = 0

    def __post_init__(self):
        if not self.recheck():
            raise CertificateError("internal error: a counterexample does not give "
                                   "dW/dt - s > 0 (or violates a declared fact) when "
                                   "re-evaluated exactly; please report this")

    def _exact(self, expr):
        rep = {k: sympy.Float(v, 30) for k, v in self.point.items()}
        return sympy.N(expr.xreplace(rep), 30)

    def recheck(self) -> bool:
        """Re-evaluate the residual (and the facts) at the point with 30 digits."""
        val = self._exact(self.residual)
        if not (val.is_real and val > 0):
            return False
        for f in self.facts:
            fv = self._exact(f.expr)
            if not (fv.is_real and fv >= 0):
                return False
        return True

    def part(self, symbols) -> dict[str, float]:
        """The point's values for ``symbols``, by name."""
        return {str(s): float(self.point[s]) for s in symbols if s in self.point}

    @property
    def parameters(self) -> dict[str, float]:
        """The values of everything that is neither a state nor an input."""
        skip = set(self.states) | set(self.inputs)
        return {str(k): float(v) for k, v in self.point.items() if k not in skip}

    def describe(self) -> str:
        """The counterexample as text."""
        lines = [f"counterexample: dW/dt - s = {self.value:.6g} > 0",
                 f"  states:     {self.part(self.states)}",
                 f"  inputs:     {self.part(self.inputs)}",
                 f"  parameters: {self.parameters}",
                 f"  responsible term: {self.term} = {self.term_value:.6g}",
                 f"  (seeded search: seed {self.seed}, {self.samples} samples; "
                 "confirmed with 30 digits)"]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        return {"value": self.value, "states": self.part(self.states),
                "inputs": self.part(self.inputs), "parameters": self.parameters,
                "term": str(self.term), "term_value": self.term_value,
                "residual": str(self.residual), "seed": self.seed, "samples": self.samples}


@dataclass(frozen=True)
class PassivityResult:
    """The verifier's answer.

    Attributes
    ----------
    holds : bool or None
        True: ``certificate`` proves dW/dt <= s. False: ``counterexample``
        shows dW/dt > s somewhere. None: neither (the proof did not go through
        and the search found no violation); ``reason`` says what failed.
    certificate : PassivityCertificate or None
    counterexample : Counterexample or None
    reason : str
        Why the proof failed (empty when it holds).
    residual : sympy.Expr
        dW/dt − s.
    """

    holds: bool | None
    certificate: PassivityCertificate | None = None
    counterexample: Counterexample | None = None
    reason: str = ""
    residual: sympy.Expr = sympy.Integer(0)

    def describe(self) -> str:
        """Text: the certificate, or the failure with its counterexample."""
        if self.holds:
            return self.certificate.describe()
        head = ("NOT PASSIVE" if self.holds is False else "UNDECIDED") + f": {self.reason}"
        lines = [head, f"  dW/dt - s = {self.residual}"]
        if self.counterexample is not None:
            lines.append(self.counterexample.describe())
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        return {"holds": self.holds, "reason": self.reason, "residual": str(self.residual),
                "certificate": self.certificate.to_dict() if self.certificate else None,
                "counterexample": (self.counterexample.to_dict()
                                   if self.counterexample else None)}
