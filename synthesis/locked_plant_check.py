"""Exact check of a locked-system law along the plant: the closed loop as a truncated Taylor series.

:func:`check_closed_loop` verifies what :mod:`synthesis.locked_plant` claims —
the desired locked system along the plant's **own** state equations closed by
every command (the earlier steps' and the new law) — without expanding the
law: at a seeded random point of the plant's state, parameter and signal
space, the solution x(t) is a power series in t, obtained by Picard steps
x_(j+1) = [f(x(t), u(x(t), w(t)), w(t))]_j/(j + 1) on truncated series, with
each exogenous signal w(t) a random polynomial (its derivative symbols
``w_dk`` are that polynomial's derivatives). The desired-system rows are then
evaluated on the series, with true time derivatives (series coefficients),
and must vanish.

Arithmetic is exact, in the field of integers modulo the prime 2¹²⁷ − 1: the
point's coordinates are small rationals (their images), each cos/sin value an
independent field element — consistent with the differentiation rules, since
no identity such as cos² + sin² = 1 is used by the derivations — and each
square root of a leading coefficient is a rational the point was built to
have (one state per active sqrt argument is moved so that the argument is a
rational square). A pass proves the identity with probability 1 − ε
(Schwartz–Zippel), a failure is exact. Branches (``Piecewise``, ``sign``,
``Abs``) are chosen by a double-precision shadow of each leading coefficient;
a point closer than 1e-9 (relative) to a switching surface is drawn again.

Examples
--------
>>> s = _Series.const(3, _lift(2))
>>> _to_int(_mul(s, s)[0]), s.lead
(4, 2.0)

References
----------
J. T. Schwartz, "Fast probabilistic algorithms for verification of polynomial
identities", J. ACM 27(4), 1980.
"""

from __future__ import annotations

import random
from fractions import Fraction
from math import comb, factorial

import sympy

from ._convert import as_expr
from .errors import SynthesisError

__all__ = ["check_closed_loop"]

P = 2 ** 127 - 1


def _lift(q) -> int:
    q = Fraction(q)
    return q.numerator % P * pow(q.denominator % P, P - 2, P) % P


def _to_int(v: int) -> int:
    return v if v <= P // 2 else v - P


class _Series:
    """Coefficients modulo P and a float shadow of the leading one."""

    __slots__ = ("c", "lead")

    def __init__(self, c, lead):
        self.c, self.lead = c, lead

    @staticmethod
    def const(n, value: int, lead=None):
        return _Series([value] + [0] * (n - 1), float(_to_int(value)) if lead is None
                       else lead)

    def __getitem__(self, j):
        return self.c[j]


def _mul(a, b):
    n = len(a.c)
    return [sum(a.c[i] * b.c[j - i] for i in range(j + 1)) % P for j in range(n)]


class _Singular(Exception):
    """The random point fell where the law is not smooth (drawn again)."""


class _Taylor:
    """Evaluates sympy trees on truncated series (see the module docstring)."""

    def __init__(self, n, rng, values, trig, roots):
        self.n, self.rng, self.values = n, rng, values
        self.trig, self.roots = trig, roots
        self.memo: dict = {}

    def const(self, q):
        return _Series.const(self.n, _lift(q), float(q))

    def mul(self, a, b):
        return _Series(_mul(a, b), a.lead * b.lead)

    def inv(self, a):
        if a.c[0] == 0 or a.lead == 0:
            raise _Singular("division by a series with zero leading term")
        i0 = pow(a.c[0], P - 2, P)
        out = [i0]
        for j in range(1, self.n):
            out.append(-sum(a.c[i] * out[j - i] for i in range(1, j + 1)) * i0 % P)
        return _Series(out, 1.0 / a.lead)

    def power(self, a, p):
        if p.is_Integer:
            e = int(p)
            base = a if e >= 0 else self.inv(a)
            out = _Series.const(self.n, 1, 1.0)
            for _ in range(abs(e)):
                out = self.mul(out, base)
            return out
        if not (p * 2).is_Integer or a.lead <= 0 or a.c[0] not in self.roots:
            raise _Singular(f"({a.lead})**{p}: no rational root at this point")
        root, lead_root = self.roots[a.c[0]]
        e = int(p * 2)
        r0 = pow(root, e, P) if e >= 0 else pow(pow(root, P - 2, P), -e, P)
        pf = Fraction(int(p.p), int(p.q))
        pn, pd = pf.numerator, pf.denominator
        inv_a0 = pow(a.c[0], P - 2, P)
        out = [r0]
        for j in range(1, self.n):
            acc = sum((pn * i - pd * (j - i)) * a.c[i] * out[j - i] for i in range(1, j + 1))
            out.append(acc * pow(pd * j, P - 2, P) % P * inv_a0 % P)
        return _Series(out, lead_root ** e)

    def trig_of(self, a, fn):
        key = a.c[0]
        if key not in self.trig:
            self.trig[key] = (self.rng.randrange(1, P), self.rng.randrange(1, P))
        c0, s0 = self.trig[key]
        delta = _Series([0] + a.c[1:], 0.0)
        cs, sn = [0] * self.n, [0] * self.n
        term = _Series.const(self.n, 1, 1.0)
        for m in range(self.n):
            coef = _lift(Fraction((-1) ** (m // 2), factorial(m)))
            target = cs if m % 2 == 0 else sn
            for j in range(self.n):
                target[j] = (target[j] + coef * term.c[j]) % P
            term = self.mul(term, delta)
        if fn is sympy.cos:
            c = [(c0 * x - s0 * y) % P for x, y in zip(cs, sn)]
            return _Series(c, float(sympy.cos(a.lead)))
        c = [(s0 * x + c0 * y) % P for x, y in zip(cs, sn)]
        return _Series(c, float(sympy.sin(a.lead)))

    def truth(self, c):
        if c in (sympy.true, True):
            return True
        if c in (sympy.false, False):
            return False
        if isinstance(c, sympy.And):
            return all(self.truth(a) for a in c.args)
        if isinstance(c, sympy.Or):
            return any(self.truth(a) for a in c.args)
        if isinstance(c, sympy.Not):
            return not self.truth(c.args[0])
        if isinstance(c, sympy.ITE):
            return self.truth(c.args[1] if self.truth(c.args[0]) else c.args[2])
        if isinstance(c, sympy.core.relational.Relational):
            lhs, rhs = self(c.lhs).lead, self(c.rhs).lead
            if abs(lhs - rhs) <= 1e-9 * max(abs(lhs), abs(rhs), 1e-300):
                raise _Singular(f"the point is on the switching surface {c}")
            return bool(c.func(sympy.Float(lhs - rhs), 0))
        raise SynthesisError(f"internal error: condition {c} not supported by the check")

    def sign_of(self, a):
        if abs(a.lead) < 1e-300 or a.c[0] == 0:
            raise _Singular("sign at 0")
        return 1 if a.lead > 0 else -1

    def __call__(self, node):
        if node in self.memo:
            return self.memo[node]
        if node.is_Symbol:
            out = self.values[node]
        elif node.is_Rational:
            out = self.const(Fraction(int(node.p), int(node.q)))
        elif node.is_Number:
            out = self.const(Fraction(float(node)))
        elif node.is_Add:
            parts = [self(a) for a in node.args]
            out = _Series([sum(p.c[j] for p in parts) % P for j in range(self.n)],
                          sum(p.lead for p in parts))
        elif node.is_Mul:
            out = _Series.const(self.n, 1, 1.0)
            for a in node.args:
                out = self.mul(out, self(a))
        elif node.is_Pow:
            out = self.power(self(node.base), node.exp)
        elif node.func in (sympy.cos, sympy.sin):
            out = self.trig_of(self(node.args[0]), node.func)
        elif node.func is sympy.Abs:
            a = self(node.args[0])
            sg = self.sign_of(a)
            out = a if sg > 0 else _Series([-x % P for x in a.c], -a.lead)
        elif node.func is sympy.sign:
            out = _Series.const(self.n, self.sign_of(self(node.args[0])) % P,
                                float(self.sign_of(self(node.args[0]))))
        elif isinstance(node, sympy.Piecewise):
            out = next(self(e) for e, c in node.args if self.truth(c))
        else:
            raise SynthesisError(f"internal error: the exact check cannot expand {node.func}")
        self.memo[node] = out
        return out


# -- points ------------------------------------------------------------------------------
def _active_roots(expr, point, out):
    """The non-integer powers on the branches a point selects (conditions on states)."""
    if isinstance(expr, sympy.Piecewise):
        for e, c in expr.args:
            if bool(c.xreplace(point)):
                _active_roots(e, point, out)
                return
        return
    if expr.is_Pow and not expr.exp.is_Integer:
        out.add(expr.base)
    for a in expr.args:
        _active_roots(a, point, out)


def _branch_at(expr, point):
    """``expr`` with every Piecewise replaced by its branch active at ``point``."""
    pieces = {pw: next(e for e, c in pw.args if bool(c.xreplace(point)))
              for pw in expr.atoms(sympy.Piecewise)}
    return expr.xreplace(pieces) if pieces else expr


def _affine_in(expr, s) -> bool:
    try:
        return sympy.degree(expr, s) == 1
    except sympy.PolynomialError:
        return False


def _square_roots(rhs, state0, params, rng) -> dict:
    """Move one state per active sqrt argument so that it is a rational square; the roots."""
    at = {**params, **state0}
    args: set = set()
    for f in rhs:
        _active_roots(f, at, args)
    moved: set = set()
    roots = {}
    for arg in sorted(args, key=str):
        inner = arg.args[0] if arg.func is sympy.Abs else arg
        # a state a Piecewise condition reads is not moved (its branch could flip);
        # the other Piecewise nodes are their branch at the point
        held = set().union(*[c.free_symbols for pw in inner.atoms(sympy.Piecewise)
                             for _, c in pw.args])
        inner = _branch_at(inner, at)
        free = [s for s in sorted(inner.free_symbols & set(state0), key=str)
                if s not in moved and s not in held and _affine_in(inner, s)]
        if not free:
            raise SynthesisError(f"internal error: the exact check needs each sqrt argument "
                                 f"affine in a state no other argument was solved for; {arg} "
                                 f"is not")
        s = free[0]
        moved.add(s)
        root = sympy.Rational(rng.randint(1, 97), rng.randint(1, 89))
        target = root ** 2 * (rng.choice((-1, 1)) if arg.func is sympy.Abs else 1)
        sol = sympy.solve(sympy.Eq(inner.xreplace({t: v for t, v in at.items() if t != s}),
                                   target), s)
        if len(sol) != 1:
            raise _Singular("no solution")
        state0[s] = sol[0]
        at[s] = sol[0]
        roots[_lift(Fraction(int((root ** 2).p), int((root ** 2).q)))] = (
            _lift(Fraction(int(root.p), int(root.q))), float(root))
    return roots


def _rand(rng, signed=False):
    q = sympy.Rational(rng.randint(1, 97), rng.randint(1, 89))
    return q * rng.choice((-1, 1)) if signed else q


def check_closed_loop(b, x, laws, *, points: int = 1, seed: int = 0) -> str:
    """Check the desired locked system along the plant closed by every command.

    Parameters
    ----------
    b : the pipeline's build state
    x, laws : dict
        The design's quantities (:mod:`synthesis.locked_plant`).
    points : int, keyword-only
        How many random points.
    seed : int, keyword-only

    Returns
    -------
    str
        What was checked.

    Raises
    ------
    SynthesisError
        A row does not vanish (an internal error), or no smooth point was found.
    """
    eqs, jet, plant, r = b.eqs, x["jet"], x["plant"], x["r"]
    n = r + 1
    rng = random.Random(seed)
    law_of = {**{w: plant.earlier[w.name] for w in eqs.inputs if w.name in plant.earlier},
              **dict(zip(x["u"], laws["law"]))}
    done = tries = 0
    while done < points:
        tries += 1
        if tries > 50:
            raise SynthesisError("internal error: no smooth random point for the exact check")
        params = {p: _rand(rng) for p in eqs.parameters}
        params.update({s: _rand(rng) for s in jet.constants - set(eqs.parameters)})
        state0 = {s: _rand(rng, True) for s in eqs.states}
        try:
            roots = _square_roots(eqs.rhs, state0, params, rng)
        except _Singular:
            continue
        base = {s: _Series.const(n, _lift(Fraction(int(v.p), int(v.q))), float(v))
                for s, v in params.items()}
        series = {s: [_lift(Fraction(int(v.p), int(v.q)))] + [0] * (n - 1)
                  for s, v in state0.items()}
        exo = {w: [_rand(rng, True) for _ in range(n + r + 2)] for w in plant.exogenous}
        trig: dict = {}
        try:
            for _ in range(n):
                ev, rhs = _evaluate(b, x, base, series, state0, exo, law_of, n, rng, trig,
                                    roots)
                for s, f in zip(eqs.states, rhs):
                    series[s] = [series[s][0]] + [f.c[j] * pow(j + 1, P - 2, P) % P
                                                  for j in range(n - 1)]
            ev, _ = _evaluate(b, x, base, series, state0, exo, law_of, n, rng, trig, roots)
            residual = _rows(x, laws, ev, n)
        except _Singular:
            continue
        if any(v % P for v in residual):
            raise SynthesisError(f"internal error: {b.src}: the locked-system law does not give "
                                 f"the desired locked system along the plant (rows "
                                 f"{[i for i, v in enumerate(residual) if v % P]} do not "
                                 f"vanish); please report the model")
        done += 1
    return (f"exact at {points} seeded random point(s) (truncated Taylor series of order "
            f"{n - 1} in t of the plant's own state equations closed by every command, "
            f"arithmetic modulo 2^127 - 1): {len(residual)} desired-system rows vanish")


def _evaluate(b, x, base, series, state0, exo, law_of, n, rng, trig, roots):
    eqs, jet, plant = b.eqs, x["jet"], x["plant"]
    vals = dict(base)
    vals.update({s: _Series(list(c), float(state0[s])) for s, c in series.items()})
    for w, coeffs in exo.items():
        vals[w] = _Series([_lift(Fraction(int(q.p), int(q.q))) for q in coeffs[:n]],
                          float(coeffs[0]))
    ev = _Taylor(n, rng, vals, trig, roots)
    out_expr = dict(zip(eqs.outputs, eqs.output_map))
    for y in plant.meas.values():
        vals[y] = ev(out_expr[y])
    for sym, (signal, order) in jet.exo.items():
        w = next(u for u in plant.exogenous if plant.to_meas.get(u) == signal)
        c = exo[w]
        coeffs = [Fraction(int(c[j + order].p), int(c[j + order].q))
                  * Fraction(factorial(j + order), factorial(j)) for j in range(n)]
        vals[sym] = _Series([_lift(q) for q in coeffs], float(coeffs[0]))
    for s, e, _ in jet.defs:
        vals[s] = ev(e)
    for w in eqs.inputs:
        if w in law_of:
            vals[w] = ev(law_of[w])
    ev.memo.clear()
    return ev, [ev(f) for f in eqs.rhs]


def _rows(x, laws, ev, n):
    """The desired system's rows at t = 0 (true time derivatives from the series)."""
    k, r = x["k"], x["r"]

    def deriv(s, m):
        return s[m] * factorial(m) % P

    def at0(e):
        return ev(as_expr(e)).c[0]

    def dser(c):
        return [c[j + 1] * (j + 1) % P for j in range(n - 1)] + [0]

    def lin(mat, vecs):
        return [[sum(at0(mat[i, j]) * vecs[j][m] for j in range(k)) % P for m in range(n)]
                for i in range(k)]

    z = [ev.values[s].c for s in x["z"]]
    v_L = [ev.values[s].c for s in x["v_L"]]
    M_L = sympy.Matrix(x["M_L"])
    Pt = M_L * x["inv_s"]
    C_L = x["Lb"].T * x["C"] * x["Lb"]
    out = []
    for i in range(k):                      # M_L v_L' + C_L v_L − u_ext − Ψ̃z (Eq 20)
        out.append((sum(at0(M_L[i, j]) * deriv(v_L[j], 1) + at0(C_L[i, j]) * v_L[j][0]
                        - at0(Pt[i, j]) * z[j][0] for j in range(k))
                    - at0(x["u_ext"][i])) % P)
    g = laws["gains"]
    if x["order"] == 2:
        for i in range(k):
            out.append(sum(at0(g.get(f"k_{j}", 1)) * deriv(z[i], j) for j in range(r + 1)) % P)
        return out
    e = laws["extra"]
    kq_inv = e["K_Q"].inv()
    w_ser = [ev(sum((Pt[jj, i] * x["v_L"][jj] for jj in range(k)), sympy.Integer(0))).c
             for i in range(k)]
    zd = [dser(c) for c in z]
    inner = [[(a + b_ + c) % P for a, b_, c in zip(p, q, t)]
             for p, q, t in zip(lin(e["C_F"], zd), w_ser, lin(e["K_T"], z))]
    z2 = lin(kq_inv, inner)                 # C_F z' = −Ψ̃ᵀv_L − K_T z + K_Q z_2 defines z_2
    s0 = [[(a + b_ + c) % P for a, b_, c in zip(p, q, t)]
          for p, q, t in zip([dser(c) for c in z2], lin(e["Gamma"], z), lin(e["Omega"], z2))]
    m = r - 2
    lam = at0(e["lam"]) if m else 0
    for i in range(k):                      # (d/dt + λ)^(r−2) s = 0
        out.append(sum(comb(m, j) * pow(lam, m - j, P) * deriv(s0[i], j)
                       for j in range(m + 1)) % P)
    return out
