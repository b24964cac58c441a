"""The actuators' force dynamics from a plant's chambers and valves (pneumatic seed Eq 12/13).

:func:`actuator_model` derives, from the plant's own state equations, the
actuator force F_a of a cylinder (a declared output), its time derivative
along the plant split into the part proportional to the valve command and
the rest — the tangent stiffness K_t = −∂F_a/∂x at fixed gas content, γ₃ and
γ₁ (corrected Eq 12/13) — for each sign branch of the command. It is the
first half of the ``shape_backstepping`` step (:mod:`synthesis.shape_steps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy

from bondgraph.elements import ElementKind

from ._shape_common import (_fail, _fresh, _initial, _output, _txt, _values)
from .errors import SynthesisError
from .signs import is_zero

__all__ = ["ActuatorModel", "actuator_model"]


@dataclass(frozen=True)
class ActuatorModel:
    """An actuator's force dynamics Ḟ_a = −K_t ẋ + K_t γ_3 u, derived from the plant.

    Expressions are in the plant's states (position ``position_state``, gas
    contents ``gas_states``); ``to_measured`` rewrites them in measured signals.
    Branch tuples are (u >= 0, u < 0).

    Attributes
    ----------
    force_output, command : str
    force, force_expr : sympy.Symbol, sympy.Expr
        The measured output and F_a in the states.
    position_state, position_copies, gas_states : sympy.Symbol, tuple, tuple
    velocity : sympy.Expr
        The body velocity in the states.
    storage : sympy.Expr
        H_a(x, m) with −∂H_a/∂x = F_a (C-field energies plus the constant sources' work).
    K_t : sympy.Expr
        −∂F_a/∂x at fixed gas content (tangent stiffness, Eq 13 corrected).
    psi : tuple of tuple
        Ψ_i per branch: ṁ_i = u Ψ_i.
    gamma_1, gamma_3 : tuple of sympy.Expr
        Per branch (Eq 12 with the corrected sign, Eq 13).
    equilibrium : sympy.Expr or None
        x̄(m) in closed form (None when Newton steps are used).
    equilibrium_steps : tuple of (Symbol, Expr)
        The Newton definitions (measured form) when no closed form exists.
    to_measured : dict
        State → measured expression.
    verification : str
    """

    force_output: str
    command: str
    force: sympy.Symbol
    force_expr: sympy.Expr
    position_state: sympy.Symbol
    position_copies: tuple
    gas_states: tuple
    velocity: sympy.Expr
    storage: sympy.Expr
    K_t: sympy.Expr
    psi: tuple
    gamma_1: tuple
    gamma_3: tuple
    equilibrium: sympy.Expr | None
    equilibrium_steps: tuple
    to_measured: dict
    verification: str

    def describe(self) -> str:
        """The actuator model as text."""
        xbar = (f"xbar = {self.equilibrium}" if self.equilibrium is not None else
                f"xbar: the implicit root of F_a(xbar, m) = 0, evaluated by "
                f"{len(self.equilibrium_steps)} Newton steps from x")
        return "\n".join([
            f"actuator {self.force_output} (command {self.command}): "
            f"d/dt {self.force} = -K_t*v + K_t*gamma_3*{self.command}",
            f"  K_t = {self.K_t}", f"  {xbar}",
            f"  gamma_3 (u>=0) = {self.gamma_3[0]}", f"  gamma_3 (u<0) = {self.gamma_3[1]}",
            f"  verified: {self.verification}"])

    def to_dict(self) -> dict:
        """JSON-serialisable form (expressions as text)."""
        return {"force_output": self.force_output, "command": self.command,
                "force_expr": str(self.force_expr), "K_t": str(self.K_t),
                "storage": str(self.storage), "gamma_1": _txt(self.gamma_1),
                "gamma_3": _txt(self.gamma_3), "psi": _txt(self.psi),
                "equilibrium": None if self.equilibrium is None else str(self.equilibrium),
                "equilibrium_steps": [[str(s), str(e)] for s, e in self.equilibrium_steps],
                "verification": self.verification}


def _field_of(b, state: sympy.Symbol):
    for el in b.graph.elements:
        if el.kind is ElementKind.C_FIELD and state.name in el.state_names():
            return el
    return None


def _branch(expr, u: sympy.Symbol, sign: int, d: sympy.Symbol):
    """expr with the command u = sign*d (d > 0): the Piecewise picks the branch of sgn u."""
    return expr.xreplace({u: sign * d})


def _inverse_gas(b, spec, m, pos, copies, what):
    """m from a measured output (taken > 0: an absolute pressure) and the position.

    Returns (solution, how it was checked). The candidate of ``solve`` is
    substituted back: exactly when simplify shows it, otherwise at the nominal
    parameter values on a 3 × 3 grid of output and position values (relative
    residual < 1e-9), which is stated.
    """
    allowed = {m, pos}
    vals = _values(b)
    for name, sym in b.measured.items():
        h = b.eqs.output_map[[y.name for y in b.eqs.outputs].index(name)]
        h = h.xreplace({c: pos for c in copies})
        states = h.free_symbols & set(b.eqs.states)
        if not (m in states and states <= allowed):
            continue
        y = sympy.Dummy(name, positive=True)
        sols = sympy.solve(sympy.Eq(y, h), m, check=False, simplify=False)
        if len(sols) != 1:
            continue
        sol = sympy.simplify(sols[0])
        residual = h.xreplace({m: sol}) - y
        if sympy.simplify(residual) == 0:
            return sol.xreplace({y: sym}), f"{m} from {name}: exact"
        x0 = _initial(b, pos)
        x0 = float(x0.xreplace(vals)) if x0 is not None else 0.0
        ok = True
        for yv in (0.5, 1.0, 2.0):
            for xv in (0.5 * x0, x0, 1.5 * x0):
                y_ref = h.xreplace({m: _initial(b, m)}).xreplace({pos: x0}).xreplace(vals)
                point = {y: yv * y_ref, pos: sympy.Float(xv)}
                r = complex(sympy.N(residual.xreplace(point).xreplace(vals)))
                ok = ok and abs(r) < 1e-9 * abs(complex(sympy.N(point[y])))
        if ok:
            return sol.xreplace({y: sym}), (f"{m} from {name}: substituted back, zero at the "
                                             "nominal parameters on a 3x3 grid (numeric)")
    _fail(b, spec, f"the gas content {m} of {what} is not recoverable from a measured output "
          "(a chamber pressure) and the position; measure one")


def _equilibrium_root(b, spec, F, pos, gas, energies, what):
    """The closed-form root x̄ of F(x̄, m) = 0 selected at the nominal initial state, or None."""
    y = sympy.Dummy("xbar", real=True)
    num = sympy.numer(sympy.together(F.xreplace({pos: y})))
    if not num.is_polynomial(y) or sympy.degree(num, y) > 4:
        return None                 # no closed form sought beyond a quartic in xbar
    try:
        roots = sympy.solve(num, y, check=False, simplify=False)
    except NotImplementedError:
        return None
    if not roots:
        return None
    vals = _values(b)
    point = {s: _initial(b, s) for s in gas + (pos,)}
    if any(v is None for v in point.values()):
        return None
    point = {s: v.xreplace(vals) for s, v in point.items()}
    good = []
    for r in roots:
        rv = r.xreplace(point).xreplace(vals)
        rv = sympy.N(rv)
        if not rv.is_real:
            continue
        ok = all(sympy.N(h.xreplace({pos: rv}).xreplace(point).xreplace(vals)).is_real
                 for h in energies)
        if ok:
            good.append(r)
    if len(good) != 1:
        _fail(b, spec, f"the equilibrium of {what} has {len(good)} admissible closed-form roots "
              "at the nominal initial state; expected one")
    return good[0]


def actuator_model(b, spec, *, force_output: str, command: str, velocity,
                   newton_steps: int | None = None, prefix: str = "") -> ActuatorModel:
    """An actuator's Ḟ_a = −K_t ẋ + K_t γ_3 u with γ_1, γ_3, from the plant (Eq 12, 13).

    Parameters
    ----------
    b, spec
        The pipeline's build state and the calling step.
    force_output : str
        A measured output: the actuator's force, a function of C-field states.
    command : str
        The plant input that modulates the gas flows.
    velocity : sympy.Expr
        The body velocity in the plant's states (the rate of the position copies).
    newton_steps : int, optional
        Newton iterations for x̄ when sympy finds no closed-form root.
    prefix : str
        Name stem of the Newton definitions.

    Returns
    -------
    ActuatorModel

    Raises
    ------
    SynthesisError
        A force that depends on something else than position copies and gas
        contents, copies with different initial values, a gas rate not linear in
        the command on each branch, a storage whose x-derivative is not −F_a up to
        a constant, an unmeasurable gas content, or no closed form for x̄ and no
        ``newton_steps``.
    """
    what = f"actuator '{force_output}'"
    Fs, F_a = _output(b, spec, force_output, "actuators")
    u = next((x for x in b.eqs.inputs if x.name == command), None)
    if u is None:
        _fail(b, spec, f"commands: '{command}' is not an input of the plant")
    rates = dict(zip(b.eqs.states, b.eqs.rhs))
    copies, gas = [], []
    for s in sorted(F_a.free_symbols & set(b.eqs.states), key=lambda x: b.eqs.states.index(x)):
        r = rates[s]
        if r.has(u):
            gas.append(s)
        elif is_zero(r - velocity):
            copies.append(s)
        else:
            _fail(b, spec, f"{what} depends on {s}, whose rate {r} is neither the body "
                  f"velocity nor modulated by '{command}'")
    if not copies or not gas:
        _fail(b, spec, f"{what} must depend on the body position and on gas contents "
              f"modulated by '{command}'; found positions {copies}, gas {gas}")
    other = [x for x, r in rates.items() if r.has(u) and x not in gas]
    if other:
        _fail(b, spec, f"'{command}' also drives {other}, which {what} does not contain")
    inits = {_initial(b, c) for c in copies}
    if len(inits) != 1:
        _fail(b, spec, f"the position copies {copies} of {what} start at different values "
              f"{inits}; they stay equal only if they start equal")
    pos = copies[0]
    same = {c: pos for c in copies[1:]}
    F = F_a.xreplace(same)
    K_t = -sympy.diff(F, pos)
    motion = sum((sympy.diff(F_a, c) * rates[c] for c in copies), sympy.Integer(0))
    if not is_zero((motion + K_t * velocity).xreplace(same)):
        raise SynthesisError(f"internal error: the position part of d/dt {force_output} is "
                             "not -K_t*v")
    fields = []
    for s in gas:
        el = _field_of(b, s)
        if el is None or el.energy is None:
            _fail(b, spec, f"the gas content {s} of {what} is not a state of a C-field with an "
                  "energy function")
        if el not in fields:
            fields.append(el)
    H = sum((el.energy.value for el in fields), sympy.Integer(0)).xreplace(same)
    const = sympy.cancel(sympy.diff(H, pos) + F)
    if const.free_symbols & set(b.eqs.states):
        _fail(b, spec, f"the C-fields' energy of {what} does not give its force: "
              f"dH/dx + F_a = {const} depends on the states")
    H_a = H - const * pos
    energies = [el.energy.value.xreplace(same) for el in fields]
    d = sympy.Dummy("d", positive=True)
    psi, g3 = [], []
    for sign in (1, -1):
        row = []
        for s in gas:
            flow = _branch(rates[s], u, sign, d) / (sign * d)
            if flow.has(d):
                flow = sympy.powsimp(sympy.factor_terms(flow))
            if flow.has(d):
                _fail(b, spec, f"the rate of {s} is not linear in '{command}' on the branch "
                      f"{command} {'>=' if sign > 0 else '<'} 0: {rates[s]}")
            row.append(flow.xreplace(same))
        psi.append(tuple(row))
        g3.append(sum((sympy.diff(F, s) * p for s, p in zip(gas, row)),
                      sympy.Integer(0)) / K_t)
    # x̄ and γ_1 = (1/F_a) Σ (μ_i(x) − μ_i(x̄)) Ψ_i   (W_sp = H_a(x) − H_a(x̄))
    mu = [sympy.diff(H_a, s) for s in gas]
    inverses = {s: _inverse_gas(b, spec, s, pos, copies, what) for s in gas}
    to_meas = {s: v for s, (v, _) in inverses.items()}
    pos_meas = pos.xreplace(b.mapping)
    if pos_meas == pos and pos.name not in b.measured:
        _fail(b, spec, f"the position {pos} of {what} is not measured")
    to_meas = {k: v.xreplace({pos: pos_meas}) for k, v in to_meas.items()}
    to_meas[pos] = pos_meas
    for c in copies[1:]:
        to_meas[c] = pos_meas
    root = _equilibrium_root(b, spec, F, pos, tuple(gas), energies, what)
    steps = ()
    if root is not None:
        xbar = root
        check = sympy.simplify(F.xreplace({pos: root}))
        if check != 0:
            raise SynthesisError(f"internal error: the root of {what} does not cancel F_a")
        how = ("closed-form root of F_a(xbar, m) = 0, the one with real chamber energies at "
               "the nominal initial state")
    else:
        if newton_steps is None:
            _fail(b, spec, f"the equilibrium xbar of {what} (F_a(xbar, m) = 0) has no closed "
                  "form; give newton_steps = N to use N Newton iterations from x")
        n = int(newton_steps)
        gas_meas = {k: v for k, v in to_meas.items() if k in gas}
        y_prev, out = pos_meas, []
        for k in range(n):
            y = _fresh(b, spec, f"xbar_{prefix}{k + 1}")
            out.append((y, y_prev + (F / K_t).xreplace({pos: y_prev}).xreplace(gas_meas)))
            y_prev = y
        steps = tuple(out)
        xbar = steps[-1][0]
        how = (f"{n} Newton steps from x on F_a(xbar, m) = 0 (no closed form: xbar is the "
               "implicit root, the steps are how the controller evaluates it; see "
               "synthesis.implicit_equilibrium)")
    g1 = []
    for row in psi:
        dW = [m_ - m_.xreplace({pos: xbar}) for m_ in mu]
        g1.append(sum((w * p for w, p in zip(dW, row)), sympy.Integer(0)) / F)
    verification = (f"K_t*v = -(position part of d/dt {force_output}) exactly; "
                    f"-dH_a/dx = {force_output} exactly (H_a = C-field energies + "
                    f"({-const})*x); {how}; "
                    + "; ".join(h for _, h in inverses.values()))
    return ActuatorModel(
        force_output=force_output, command=command, force=Fs, force_expr=F_a,
        position_state=pos, position_copies=tuple(copies), gas_states=tuple(gas),
        velocity=velocity, storage=H_a, K_t=K_t, psi=tuple(psi), gamma_1=tuple(g1),
        gamma_3=tuple(g3), equilibrium=xbar if root is not None else None,
        equilibrium_steps=steps, to_measured=to_meas, verification=verification)
