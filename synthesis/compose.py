"""Composition of passivity certificates (Lemma 1 of the first seed).

Certificates of parts (each ``dW_i/dt − s_i = −D_i`` with ``D_i >= 0`` for
*every* value of its inputs), weighted by ``w_i >= 0`` and interconnected by
substitutions ``input := expression`` (another part's output), certify the
whole:

    W = Σ w_i W_i,   dW/dt − s = Σ w_i (dW_i/dt − s_i) + (Σ w_i s_i − s) = −Σ w_i D_i

provided the **supply identity** ``Σ w_i s_i = s`` holds after the
substitutions (the internal port powers cancel). :func:`compose` checks that
identity exactly and the weights' signs, and reports which part carries which
dissipation. Two-port Lemma 1: A with ``S_A = u_A¹y_A¹ + γ₁u_A²y_A²`` and B
with ``S_B = −u_B¹y_B¹ + γ₂u_B²y_B²``, joined by ``u_A² := y_B¹``,
``u_B¹ := y_A²``, give ``S_A + γ₁S_B = u_A¹y_A¹ + γ₁γ₂u_B²y_B²`` with storage
``W_A + γ₁W_B`` (:func:`lemma1`).

Examples
--------
>>> import sympy
>>> from synthesis.passivity import System, verify_passivity
>>> p, q, u1, u2, w1, w2 = sympy.symbols("p q u1 u2 w1 w2", real=True)
>>> m, k, b, g1, g2 = sympy.symbols("m k b gamma_1 gamma_2", positive=True)
>>> a = verify_passivity(System((p,), (u1, u2), sympy.Matrix([u1 + g1*u2 - b*p/m])),
...                      p**2/(2*m), u1*p/m + g1*u2*p/m).certificate
>>> bb = verify_passivity(System((q,), (w1, w2), sympy.Matrix([g2*w2 - w1])),
...                       k*q**2/2, -w1*k*q + g2*w2*k*q).certificate
>>> c = lemma1(a, bb, gamma1=g1, connections={u2: k*q, w1: p/m})
>>> sympy.expand(c.supply.expr)
gamma_1*gamma_2*k*q*w2 + p*u1/m
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import sympy

from ._convert import as_expr
from .certificate import PassivityCertificate
from .errors import CertificateError, SynthesisError
from .signs import _Prover, is_zero
from .supply import StorageFunction, SupplyRate

__all__ = ["Part", "CompositeCertificate", "compose", "lemma1"]


@dataclass(frozen=True)
class Part:
    """A certified part of a machine and its weight (power scaling) in the whole.

    Attributes
    ----------
    name : str
        E.g. ``"valve"``, ``"controller"``.
    certificate : PassivityCertificate
    weight : sympy.Expr
        ``w >= 0`` (shown from the assumptions when composed).
    """

    name: str
    certificate: PassivityCertificate
    weight: sympy.Expr = sympy.Integer(1)

    def __post_init__(self):
        object.__setattr__(self, "weight", as_expr(self.weight))


def _resolve(connections: Mapping) -> dict:
    """Substitutions with no key in any value (cycles are an error)."""
    conn = {as_expr(k): as_expr(v) for k, v in connections.items()}
    for _ in range(len(conn) + 1):
        new = {k: v.xreplace(conn) for k, v in conn.items()}
        if new == conn:
            break
        conn = new
    loop = ", ".join(str(k) for k, v in conn.items() if v.free_symbols & set(conn))
    if not loop:
        return conn
    raise SynthesisError(f"the interconnection is an algebraic loop through {loop}: "
                         "each connected input must be given by outputs that do not depend "
                         "on it")


@dataclass(frozen=True)
class CompositeCertificate:
    """A certificate of an interconnection, built from certified parts.

    Attributes
    ----------
    parts : tuple of Part
    connections : tuple of (Symbol, Expr)
        ``input := expression``.
    storage : StorageFunction
        ``Σ w_i W_i``.
    supply : SupplyRate
        The supply of the interconnection (``Σ w_i s_i`` after the connections).
    """

    parts: tuple[Part, ...]
    connections: tuple
    storage: StorageFunction
    supply: SupplyRate

    def __post_init__(self):
        problem = self._problem()
        if problem is not None:
            raise CertificateError(f"internal error: a composite certificate failed its "
                                   f"re-check ({problem}); please report this")

    def weighted_supply(self) -> sympy.Expr:
        """``Σ w_i s_i`` with the connections substituted."""
        conn = dict(self.connections)
        return sympy.Add(*[p.weight * p.certificate.supply.expr.xreplace(conn)
                           for p in self.parts])

    def _problem(self) -> str | None:
        prover = _Prover([])
        for p in self.parts:
            if prover.nonneg(p.weight) is None:
                return f"the weight {p.weight} of part '{p.name}' is not shown >= 0"
            if not p.certificate.recheck():
                return f"part '{p.name}'"
        if not is_zero(self.weighted_supply() - self.supply.expr):
            return "the supply identity sum w_i s_i = s"
        total = sympy.Add(*[p.weight * p.certificate.storage.expr for p in self.parts])
        if not is_zero(total - self.storage.expr, use_simplify=False):
            return "the storage sum w_i W_i"
        return None

    def recheck(self) -> bool:
        """Re-verify every part, the weights, the supply identity and the storage sum."""
        return self._problem() is None

    def dissipation_by_part(self) -> dict[str, sympy.Expr]:
        """Each part's weighted dissipation ``w_i D_i`` (connections substituted), by name."""
        conn = dict(self.connections)
        out = {}
        for p in self.parts:
            c = p.certificate
            d = c.dissipation()
            back = dict(c.definitions)
            d = d.xreplace(back) if back else d
            out[p.name] = sympy.factor_terms(p.weight * d.xreplace(conn))
        return out

    def describe(self) -> str:
        """Text: storage, supply, and which part carries which dissipation."""
        lines = ["composite passivity certificate (Lemma 1): dW/dt - s = -sum w_i D_i",
                 f"  storage W = {self.storage.expr}",
                 f"  supply  s = {self.supply.expr}"]
        for k, v in self.connections:
            lines.append(f"  connection {k} := {v}")
        for p in self.parts:
            c = p.certificate
            lines.append(f"  part '{p.name}' (weight {p.weight}): W = {c.storage.expr}, "
                         f"s = {c.supply.expr}")
            if not c.signals and not c.terms:
                lines.append("    lossless")
            for t in c.psd.terms:
                lines.append(f"    dissipates ({t.d})*({(t.w.T * c.psi)[0, 0]})**2   "
                             f"({t.reason})")
            for t in c.terms:
                lines.append(f"    dissipates {t.expr}   ({t.reason})")
        lines.append("  recheck: every part, the weights, sum w_i s_i = s and sum w_i W_i "
                     "verified exactly")
        return "\n".join(lines)

    def to_latex(self) -> str:
        r"""Storage, supply, connections and each part's weighted dissipation, in LaTeX.

        An ``aligned`` block: ``\dot{W} - s = -\sum_i w_i D_i``, then ``W``, ``s``,
        each connection ``u := y``, each part's ``W_i`` and ``s_i``, and each
        part's weighted dissipation ``w_i D_i`` (connections substituted).

        Examples
        --------
        >>> import sympy
        >>> from synthesis.passivity import System, verify_passivity
        >>> x, u = sympy.symbols("x u", real=True)
        >>> c = verify_passivity(System((x,), (u,), sympy.Matrix([u - x])), x**2/2, x*u)
        >>> print(compose([Part("plant", c.certificate)]).to_latex())
        \begin{aligned}
        \dot{W} - s &= -\sum_i w_i D_i \\
        W &= \frac{x^{2}}{2} \\
        s &= u x \\
        W_{\mathrm{plant}} &= \frac{x^{2}}{2}, \quad s_{\mathrm{plant}} = u x \\
        D_{\mathrm{plant}} &= x^{2}
        \end{aligned}
        """
        def name(text: str) -> str:   # a part's name as upright text, specials escaped
            text = "".join("\\" + c if c in "{}_&%$# " else c for c in text if c not in "\\^~")
            return rf"\mathrm{{{text}}}"

        rows = [r"\dot{W} - s &= -\sum_i w_i D_i",
                rf"W &= {sympy.latex(self.storage.expr)}",
                rf"s &= {sympy.latex(self.supply.expr)}"]
        rows += [rf"{sympy.latex(k)} &:= {sympy.latex(v)}" for k, v in self.connections]
        for p in self.parts:
            rows.append(rf"W_{{{name(p.name)}}} &= {sympy.latex(p.certificate.storage.expr)}, "
                        rf"\quad s_{{{name(p.name)}}} = {sympy.latex(p.certificate.supply.expr)}")
        dissipation = self.dissipation_by_part()
        for p in self.parts:
            weight = "" if p.weight == 1 else sympy.latex(p.weight) + " "
            rows.append(rf"{weight}D_{{{name(p.name)}}} &= {sympy.latex(dissipation[p.name])}")
        return "\\begin{aligned}\n" + " \\\\\n".join(rows) + "\n\\end{aligned}"

    def _repr_latex_(self) -> str:
        """Jupyter's rendering: :meth:`to_latex` as display math."""
        return f"$${self.to_latex()}$$"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        return {"storage": str(self.storage.expr), "supply": str(self.supply.expr),
                "connections": {str(k): str(v) for k, v in self.connections},
                "parts": [{"name": p.name, "weight": str(p.weight),
                           "certificate": p.certificate.to_dict()} for p in self.parts],
                "dissipation": {k: str(v) for k, v in self.dissipation_by_part().items()}}


def compose(parts: Sequence[Part], connections: Mapping | None = None, *,
            supply=None) -> CompositeCertificate:
    """Combine certified parts into a certificate of their interconnection.

    Parameters
    ----------
    parts : sequence of Part
        The certified parts with their weights.
    connections : mapping of Symbol to Expr
        ``input := expression`` for each connected input.
    supply : SupplyRate or sympy.Expr, keyword-only
        The claimed supply of the whole; default ``Σ w_i s_i`` after the
        connections (expanded).

    Returns
    -------
    CompositeCertificate

    Raises
    ------
    SynthesisError
        A weight is not shown >= 0, the connections form an algebraic loop, or
        the weighted supplies do not add up to the claimed supply (the message
        gives what is left over).
    """
    parts = tuple(parts)
    conn = _resolve(connections or {})
    prover = _Prover([])
    for p in parts:
        if prover.nonneg(p.weight) is None:
            raise SynthesisError(f"the weight {p.weight} of part '{p.name}' is not shown to "
                                 "be >= 0 from the assumptions; a power scaling must be "
                                 "nonnegative")
    total = sympy.Add(*[p.weight * p.certificate.supply.expr.xreplace(conn) for p in parts])
    if supply is None:
        supply = SupplyRate.of(sympy.expand(total))
    elif not isinstance(supply, SupplyRate):
        supply = SupplyRate.of(supply)
    left = total - supply.expr
    if not is_zero(left):
        raise SynthesisError(f"the weighted supply rates do not add up to the supply of the "
                             f"interconnection: {sympy.factor(sympy.expand(left))} is left "
                             "over — check the connections and the power scalings")
    storage = StorageFunction(sympy.Add(*[p.weight * p.certificate.storage.expr
                                          for p in parts]), "W")
    return CompositeCertificate(parts, tuple(conn.items()), storage, supply)


def lemma1(a: PassivityCertificate, b: PassivityCertificate, *, gamma1,
           connections: Mapping, supply=None) -> CompositeCertificate:
    """Lemma 1: two two-ports A and B joined by ``u_A² := y_B¹, u_B¹ := y_A²``.

    ``A`` carries weight 1 and ``B`` weight ``gamma1``; the interconnection's
    supply is ``S_A + γ₁ S_B`` after the connections (for the lemma's supply
    rates, ``u_A¹y_A¹ + γ₁γ₂u_B²y_B²``).
    """
    return compose([Part("A", a, 1), Part("B", b, gamma1)], connections, supply=supply)
