"""Write ``docs/reproduction.md``: every claim of the three seed papers against bondsynth's runs.

For each claim of the seed papers (SEED_MATH.md: 000 passive valve teleoperation, 001
backhoe, 002 pneumatic teleoperation) one row: the paper's statement or number, the
symbolic result of ``synthesize`` on the seed file re-checked here (``proved``: an exact
identity; ``stated``: a condition the law declares; ``not shown``: none), the number the
closed-loop simulation of the synthesized, compiled controller gives (the simulate stage
of ``bondsynth run``: :func:`codegen.closed_loop.synthesized_controller`,
:func:`codegen.simulate.simulate`, :func:`codegen.metrics.compute_metrics`), the tolerance
and a status: ``matches``, ``differs: <why>`` or ``not reproduced: <why>``. Every number
is computed by the run; where the paper's experiment had a valve deadband, quantised and
noisy sensors or friction, the effect is added to the simulation where the model can
carry it and both numbers are reported.

Run: ``python examples/reproduce_seeds.py --out docs`` (the full report: about 15 minutes
on a busy 2-core machine, most of it ``bondsynth run`` on each seed)
or ``--fast`` (scenarios capped at a few seconds, the order-2 backhoe variant skipped,
written to a temporary folder); ``--skip MODEL`` leaves a model out (its rows say so).
The full report also runs ``bondsynth run`` (:func:`codegen.report.run_pipeline`) on each
seed for the same scenarios and shows that its metrics are the rows' numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import random
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Callable

import numpy as np
import sympy

from bondgraph.errors import BondGraphError

ROOT = Path(__file__).resolve().parent.parent
FIRST, CONTACT = "hydraulic_teleop_1dof", "hydraulic_teleop_1dof_contact"
BACKHOE = "backhoe_2dof"
ISO, ADB = "pneumatic_teleop_1dof", "pneumatic_teleop_1dof_adiabatic"
MODELS = (FIRST, CONTACT, BACKHOE, ISO, ADB)
#: Scenario durations are capped at this many seconds in fast mode.
FAST_DURATION = 6.0
#: The statuses a row may have (each followed by ": <why>" except the first).
STATUSES = ("matches", "differs", "not reproduced")


class NotRun(BondGraphError):
    """A model was left out of this run (``--skip``)."""


@dataclass(frozen=True)
class Row:
    """One claim of a seed paper against bondsynth.

    Attributes
    ----------
    id, paper, equation, statement : str
        The claim: its id, the paper, the equation or section, the paper's statement.
    symbolic : str
        ``proved: …``, ``stated: …`` or ``not shown: …`` (re-checked by this script).
    simulated, tolerance : str
        The simulated number(s) and what counts as agreement.
    status : str
        ``matches``, ``differs: <why>`` or ``not reproduced: <why>``.
    checked : bool or None
        Whether the symbolic identity held when re-checked (None: nothing to check).
    """

    id: str
    paper: str
    equation: str
    statement: str
    symbolic: str
    simulated: str
    tolerance: str
    status: str
    checked: bool | None = None

    def describe(self) -> str:
        """The row as text."""
        return (f"{self.id} ({self.paper}, {self.equation}): {self.status}\n  paper: "
                f"{self.statement}\n  symbolic: {self.symbolic}\n  simulated: {self.simulated}"
                f" (tolerance: {self.tolerance})")

    def to_dict(self) -> dict:
        """JSON-serialisable data."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Claim:
    """A claim and how to reproduce it.

    ``symbolic(seeds)`` → (text, checked); ``simulated(seeds)`` → (text, ok, why): ok is
    whether the number is within tolerance (None: no number), why explains a difference
    or the absence of a number.
    """

    id: str
    paper: str
    equation: str
    statement: str
    tolerance: str
    symbolic: Callable
    simulated: Callable


# -- exact checks --------------------------------------------------------------------------
def _zero(expr) -> bool:
    """Exactly zero (simplify of the expression)."""
    return sympy.simplify(expr) == 0


def _all_zero(matrix) -> bool:
    return all(_zero(e) for e in sympy.Matrix(matrix))


def _zero_at_points(matrix, points: int = 3, seed: int = 1) -> bool:
    """Exactly zero at seeded rational points, each function value an independent rational.

    With cos(…), sin(…) taken as independent indeterminates this tests a rational-function
    identity, which implies the trigonometric one.
    """
    m = sympy.Matrix(matrix)
    funcs = sorted({f for e in m for f in e.atoms(sympy.Function)}, key=str)
    rng = random.Random(seed)

    def value():
        return sympy.Rational(rng.randint(1, 97), rng.randint(1, 89))
    for _ in range(points):
        fixed = m.xreplace({f: value() for f in funcs})
        syms = sorted({s for e in fixed for s in e.free_symbols}, key=str)
        fixed = fixed.xreplace({s: value() for s in syms})
        if any(sympy.cancel(e) != 0 for e in fixed):
            return False
    return True


def _fmt(value, unit: str = "", spec: str = ".3g") -> str:
    if value is None:
        return "—"
    return f"{format(value, spec)} {unit}".strip()


def _reason(exc: BaseException) -> str:
    """The first line of an error, with its class."""
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"


# -- the runs -------------------------------------------------------------------------------
class Seeds:
    """The seed models' laws and closed-loop runs, each computed once (a builder).

    Parameters
    ----------
    work : Path
        Where the generated controllers and simulation builds go.
    fast : bool, keyword-only
        Cap scenario durations at :data:`FAST_DURATION`; skip the order-2 backhoe.
    skip : sequence of str, keyword-only
        Models left out: their laws and runs raise :class:`NotRun`.
    """

    def __init__(self, work: Path, *, fast: bool, skip=()):
        self.work, self.fast, self.skip = Path(work), fast, frozenset(skip)
        self._graphs: dict = {}
        self._bases: dict = {}
        self._memo: dict = {}
        self._laws: dict = {}
        self._setups: dict = {}
        self._runs: dict = {}

    def graph(self, model: str):
        """The loaded model (``model`` may name a registered variant)."""
        if model not in self._graphs:
            from bondgraph import load_model
            self._graphs[model] = load_model(model)
        return self._graphs[model]

    def add_variant(self, name: str, graph, base: str) -> None:
        """Register a model built here from the seed file ``base`` under ``name``."""
        self._graphs[name] = graph
        self._bases[name] = base

    def memo(self, key, make: Callable):
        """``make()`` computed once per ``key`` (an error it raises is raised again)."""
        if key not in self._memo:
            try:
                self._memo[key] = make()
            except BondGraphError as exc:
                self._memo[key] = exc
        if isinstance(self._memo[key], BaseException):
            raise self._memo[key]
        return self._memo[key]

    def use_law(self, model: str, law) -> None:
        """Use ``law`` for ``model`` instead of synthesizing it (a test's corrupted law)."""
        self._laws[model] = law

    def law(self, model: str):
        """The synthesized law; the SynthesisError it raised is raised again each time."""
        from synthesis import synthesize

        if self._bases.get(model, model) in self.skip:
            raise NotRun(f"{model} skipped in this run (--skip); the full report runs it")
        if model not in self._laws:
            try:
                self._laws[model] = synthesize(self.graph(model))
            except BondGraphError as exc:
                self._laws[model] = exc
        if isinstance(self._laws[model], BaseException):
            raise self._laws[model]
        return self._laws[model]

    def values(self, model: str) -> dict:
        from bondgraph.parameters import parameter_values
        return parameter_values(self.graph(model))

    def run(self, model: str, scenario: str, *, variant: str = "", change=None):
        """(trajectory, metrics dict) of a scenario of the file; ``change(graph, plant,
        scenario)`` returns a modified scenario (remembered as ``variant``)."""
        from codegen.closed_loop import synthesized_controller
        from codegen.metrics import agreement, compute_metrics
        from codegen.plant import parameter_vector, plant_from_graph
        from codegen.scenario import read_scenario
        from codegen.simulate import simulate

        key = (model, scenario, variant)
        if key not in self._runs:
            try:
                g, law = self.graph(model), self.law(model)
                if model not in self._setups:
                    self._setups[model] = synthesized_controller(law, g, self.work / model)
                setup = self._setups[model]
                plant = plant_from_graph(g, commands=setup.commands)
                s = read_scenario(g, scenario, plant)
                if self.fast:
                    s = dataclasses.replace(s, duration=min(s.duration, FAST_DURATION))
                if change is not None:
                    s = change(g, plant, s)
                run = simulate(g, setup.controller, s, controller_parameters=setup.parameters,
                               xc0=setup.xc0, measured=setup.measured,
                               commands=setup.commands, plant=plant,
                               controller_state_names=setup.state_names,
                               build_dir=self.work / model / "build")
                values = dict(zip(plant.parameters,
                                  parameter_vector(plant, g, dict(s.mismatch))))
                supply = dict(g.control or {}).get("supply")
                m = compute_metrics(run, error=setup.error, settle=s.settle,
                                    supply=supply if supply in plant.outputs else None,
                                    storage=setup.storage, parameters=values,
                                    state=setup.flywheel)
                if setup.predictions and s.quasi_static is not None:
                    m = dataclasses.replace(m, agreements=tuple(
                        agreement(run, sig, pred, where=s.quasi_static > 0.5,
                                  parameters=values).to_dict()
                        for sig, pred in setup.predictions))
                self._runs[key] = (run, m.to_dict())
            except BondGraphError as exc:
                self._runs[key] = exc
        if isinstance(self._runs[key], BaseException):
            raise self._runs[key]
        return self._runs[key]

    def metrics(self, model: str, scenario: str, **kw) -> dict:
        return self.run(model, scenario, **kw)[1]

    def trajectory(self, model: str, scenario: str, **kw):
        return self.run(model, scenario, **kw)[0]


# -- symbols of a law -------------------------------------------------------------------------
def _pool(seeds: Seeds, model: str = FIRST) -> dict:
    """A law's symbols by name: parameters, measured signals, definitions, states, estimates."""
    law, g = seeds.law(model), seeds.graph(model)
    pool = {str(s): s for s in law.symbols_needed()}
    pool.update({str(d.symbol): d.symbol for d in law.definitions})
    pool.update({str(s.symbol): s.symbol for s in law.states})
    pool.update({str(e.symbol): e.symbol for e in law.estimates})
    pool.update({p.name: p.symbol for p in g.parameters})
    return pool


def _definition(law, name):
    return next(d.expr for d in law.definitions if str(d.symbol) == name)


def _command(law, name):
    return next(c.expr for c in law.commands if c.name == name)


def _names(*exprs) -> dict:
    """Free symbols of expressions or matrices by name."""
    return {x.name: x for e in exprs for x in e.free_symbols}


def _step(law, name):
    return next(s.result for s in law.steps if s.name == name)


def _kind(law, kind_name):
    return next(s.result for s in law.steps if type(s.result).__name__ == kind_name)


# == paper 000 ================================================================================
def sym_eq17(seeds):
    law, p = seeds.law(FIRST), _pool(seeds)
    B, A, gv, eps, xv, xvd, PL, Fx, w = (p[n] for n in (
        "B", "A", "gamma_v", "epsilon", "x_v", "xv_dot", "P_L", "F_x", "w_hat_dot"))
    u = _command(law, "u")
    ok = _zero(u - (-B * xvd - A * PL - gv * B * xv + eps / B * w + Fx)) \
        and law.certificate.recheck() is True
    return (f"proved: u = {u} is Eq 17 (g₂ = 0); the composite certificate, valve part "
            f"included, re-checks exactly", ok)


def _sampling_variant(seeds: Seeds, rate: float) -> str:
    """The first seed at a faster controller rate (a variant model), registered in seeds."""
    from bondgraph import loads_model
    name = f"{FIRST}_{int(rate)}hz"
    text = Path(seeds.graph(FIRST).source).read_text()
    seeds.add_variant(name, loads_model(re.sub(r"(?m)^sample_rate = .*$",
                                               f"sample_rate = {rate}", text, count=1),
                                        source=f"{name}.toml"), FIRST)
    return name


def sim_valve_dissipation(seeds):
    runs = {s: seeds.metrics(m, s) for m, s in ((FIRST, "free"), (CONTACT, "ball"),
                                                 (CONTACT, "press"))}
    rel = {s: m["dissipated_min"] / m["storage_initial"] for s, m in runs.items()}
    text = ("loop dissipation D(t_end): " + ", ".join(
        f"{s} {m['dissipated_energy']:.4g} J" for s, m in runs.items()) + "; min_t D: "
        + ", ".join(f"{s} {m['dissipated_min']:.3g} J" for s, m in runs.items()))
    worst = min(rel, key=rel.get)
    ok = rel[worst] >= -1e-3 and all(m["dissipated_energy"] > 0 for m in runs.values())
    why = ""
    if not ok:
        fast = _sampling_variant(seeds, 10000.0)
        m10 = seeds.metrics(fast, "free", change=lambda g, plant, s: dataclasses.replace(
            s, plant_rate=100000.0))
        text += (f"; free run with the controller at 10 kHz (plant 100 kHz): min_t D "
                 f"{m10['dissipated_min']:.3g} J")
        why = (f"D dips to {runs[worst]['dissipated_min']:.3g} J ({rel[worst]:.2g} W(0)) in "
               f"'{worst}': the sampling defect of the 1 kHz zero-order-hold controller "
               f"(its backward-difference estimate of d/dt(F_x − AP_L)); at 10 kHz it is "
               f"{m10['dissipated_min']:.3g} J; the continuous-time identity is proved and "
               f"the audit stays ≥ 0")
    return text, ok, why


def sym_bandwidth(seeds):
    law, p = seeds.law(FIRST), _pool(seeds)
    B, A, gv, eps, xv, xvd, PL, Fx, w = (p[n] for n in (
        "B", "A", "gamma_v", "epsilon", "x_v", "xv_dot", "P_L", "F_x", "w_hat_dot"))
    s, X, V = sympy.symbols("s X V")
    # eps xv'' = u in Laplace form, with an ideal estimate w_hat_dot = d/dt(F_x - A P_L)
    u = _command(law, "u").xreplace({xvd: s * X, w: s * V, xv: X, Fx: V + A * PL})
    tf = sympy.solve(sympy.Eq(eps * s ** 2 * X, u), X)[0] / V
    eq21 = (s + B / eps) / (B * (s * (s + B / eps) + gv * B / eps))
    den = sympy.expand(s * (s + B / eps) + gv * B / eps)
    critical = sympy.solve(sympy.discriminant(den, s), gv)
    ok = (_zero(tf - eq21) and critical == [B / (4 * eps)]
          and _zero(tf.subs(s, 0) - 1 / (gv * B))
          and _zero(den.subs(gv, B / (4 * eps)) - (s + B / (2 * eps)) ** 2))
    return ("proved: the law's spool loop has the transfer function Eq 21, DC gain 1/(γ_v B) "
            f"(Eq 22); the discriminant vanishes only at γ_v = {critical[0] if critical else '—'}"
            ", where the denominator is (s + B/(2ε))²", ok)


def sim_bandwidth(seeds):
    v = seeds.values(FIRST)
    crit = math.isclose(v["gamma_v"], v["B"] / (4 * v["epsilon"]))
    return (f"evaluated, not simulated: B/ε = {v['B'] / v['epsilon']:.4g} rad/s, γ_v = "
            f"{v['gamma_v']:.4g} 1/s (critical: {crit}), B_w = B/(2ε) = "
            f"{v['B'] / (2 * v['epsilon']):.4g} rad/s, K_sp = {v['K_sp']:.4g} N/m",
            crit, "the file's γ_v is not the critical value")


def sim_time_constant(seeds):
    v = seeds.values(FIRST)
    tau = v["epsilon"] / v["B"]
    return (f"ε/B = {tau:.4g} s from the file's B/ε = {1 / tau:.4g} rad/s",
            math.isclose(tau, 0.049, rel_tol=0.05),
            f"the paper's two numbers disagree: 1/30 s = {1 / 30:.4g} s, and 0.049 s would be "
            f"B/ε = {1 / 0.049:.3g} rad/s; the model keeps B/ε = 30 rad/s")


def _omega(p, lam):
    """Ω of Eq 35 (SEED_MATH's corrected entries) in the law's symbols."""
    gc, al, B, gv, Ap, K, A, PL, vb = (p[n] for n in (
        "gamma_c", "alpha", "B", "gamma_v", "A_p", "Kbar_valve", "A", "P_L", "vbar"))
    Ksp = gv * B
    return sympy.Matrix([
        [0, gc * al, -gc * K / Ap, 0],
        [-gc * al, 0, -al * Ksp * Ap / K, -al * Ap * A * PL / (vb * K)],
        [lam * Ksp * Ap / K, al * Ksp * Ap / K, 0, A * PL / vb],
        [0, al * Ap * A * PL / (vb * K), -A * PL / vb, 0]])


def sym_skew(seeds):
    law, p = seeds.law(FIRST), _pool(seeds)
    lam = sympy.Symbol("lambda")
    roots = sympy.solve((_omega(p, lam) + _omega(p, lam).T)[0, 2], lam)
    lam_law = _definition(law, "lambda_E")
    om = _omega(p, lam_law)
    rows = om * sympy.Matrix([p["E"], p["qdot"], p["x_v"], p["fdot"]])
    (st,) = law.states
    ok = (len(roots) == 1 and _zero(roots[0] - lam_law) and _all_zero(om + om.T)
          and _zero(p["rho"] * p["A"] / p["K_q"] * _command(law, "F_q") - rows[1])
          and _zero(_definition(law, "F_x") - rows[2])
          and _zero(st.inertia * st.derivative - rows[3]))
    return ("proved: the law's (ρA/K_q)F_q, F_x and M_f f̈ are rows 2-4 of Ωψ; Ω + Ωᵀ = 0 "
            f"exactly with the law's λ = {lam_law}, the unique root", ok)


def sim_identity(seeds):
    return ("not simulated (an algebraic identity)", None, "")


def sym_exponential(seeds):
    law, p = seeds.law(FIRST), _pool(seeds)
    A, PL, B, gv, Ap, K, E, al, qd, fd, vb = (p[n] for n in (
        "A", "P_L", "B", "gamma_v", "A_p", "Kbar_valve", "E", "alpha", "qdot", "fdot", "vbar"))
    lam = _definition(law, "lambda_E")
    fx = _definition(law, "F_x").xreplace({vb: fd})
    static_xv = (fx - A * PL) / (B * gv)                         # Eq 22
    ok = (_zero(fx - (A * PL + B * gv * Ap / K * (lam * E + al * qd)))
          and _zero(al * qd - K * static_xv / Ap + lam * E))
    return ("proved: the law's F_x is Eq 25 and, with the static valve x_v = (F_x − AP_L)/K_sp, "
            "αq̇ − K̄x_v/A_p = −λE", ok)


def _valve_loop_poles(seeds) -> np.ndarray:
    """Poles of the linearised coordination loop with the valve's G_n(s) (SEED_MATH)."""
    v = seeds.values(FIRST)
    bw, lam = v["B"] / (2 * v["epsilon"]), v["lambda_0"]
    # 2 s (s + B_w)^2 + lambda B_w (s + 2 B_w) = 0
    return np.roots([2, 4 * bw, 2 * bw ** 2 + lam * bw, 2 * lam * bw ** 2])


def sim_exponential(seeds):
    m, run = seeds.metrics(FIRST, "free"), seeds.trajectory(FIRST, "free")
    lam0 = seeds.values(FIRST)["lambda_0"]
    t, e = run.t, run.column("E", "outputs")
    sel = (t >= 0.05) & (t <= 0.3)
    rate = -float(np.polyfit(t[sel], np.log(np.abs(e[sel]) + 1e-12), 1)[0])
    poles = _valve_loop_poles(seeds)
    slow = min(poles, key=lambda z: -z.real)
    text = (f"free run (hand still until 0.5 s): E(0) = 2 mm below 10% after "
            f"{_fmt(m['fall_time'], 's')} (ideal ln 10/λ₀ = {math.log(10) / lam0:.3g} s); "
            f"fitted decay rate over 0.05-0.3 s {rate:.3g} 1/s against λ₀ = {lam0:.3g} 1/s")
    ok = abs(rate / lam0 - 1) < 0.15
    why = (f"Eq 26 assumes the static valve (Eq 22); with the spool's bandwidth B_w = "
           f"{seeds.values(FIRST)['B'] / (2 * seeds.values(FIRST)['epsilon']):.3g} rad/s the "
           f"linearised loop 2s(s + B_w)² + λ₀B_w(s + 2B_w) = 0 has poles "
           + ", ".join(f"{z.real:.3g}" + (f"{z.imag:+.3g}j" if abs(z.imag) > 1e-9 else "")
                       for z in poles)
           + f": its slowest mode decays at {-slow.real:.3g} 1/s (oscillating at "
           f"{abs(slow.imag):.3g} rad/s), near the fitted rate; E still falls below 10% "
           f"within 0.3 s" if m["fall_time"] is not None and
           m["fall_time"] < 0.3 else "E does not fall below 10% within 0.3 s")
    return text, ok, why


def sym_flywheel(seeds):
    law, g, p = seeds.law(FIRST), seeds.graph(FIRST), _pool(seeds)
    (st,) = law.states
    A, Ap, PL, K, al, qd, xv, fd, vb = (p[n] for n in (
        "A", "A_p", "P_L", "Kbar_valve", "alpha", "qdot", "x_v", "fdot", "vbar"))
    v = seeds.values(FIRST)
    a = v["K_q"] * (1 - 0.9) ** 0.5                 # Kbar at Pbar = 0.9 P_s
    bound = v["A"] * v["A_p"] * 0.9 * v["P_s"] * 2e-3 / a
    fdot0 = (v["f0"] ** 2 + 2 * 1.25 * bound / v["M_f"]) ** 0.5
    fdot_law = float(st.initial.xreplace({q.symbol: v[q.name] for q in g.parameters}))
    ok = (_zero(fd * st.inertia * st.derivative.xreplace({vb: fd})
                - A * Ap * PL / K * (al * qd - K * xv / Ap))
          and abs(fdot_law - fdot0) < 1e-5 * fdot0)
    return (f"proved: ḟ·M_f f̈ = (AA_pP_L/K̄)Ė (corrected Eq 36); ḟ(0) = {fdot_law:.5g} is "
            f"corrected Eq 37 evaluated here ({fdot0:.5g}; P̄ = 0.9P_s, margin 1.25)", ok)


def sim_flywheel(seeds):
    runs = {s: seeds.metrics(m, s) for m, s in ((FIRST, "free"), (CONTACT, "ball"),
                                                 (CONTACT, "press"))}
    f0 = seeds.values(FIRST)["f0"]
    return ("min ḟ: " + ", ".join(f"{s} {m['state_min']:.5g}" for s, m in runs.items())
            + f" (f₀ = {f0:g})", all(m["state_min"] > f0 for m in runs.values()),
            "the flywheel fell to f₀")


def sym_haptic(seeds):
    law, p = seeds.law(FIRST), _pool(seeds)
    eq = law.result("haptic")
    Mq, al, Kq, B, gv, Ap, rho, A, K, qd = (p[n] for n in (
        "M_q", "alpha", "K_q", "B", "gamma_v", "A_p", "rho", "A", "Kbar_valve", "qdot"))
    Fenv, Tq = sympy.Symbol("F_env", real=True), sympy.Symbol("T_q", real=True)
    ok = (_zero(eq.lhs - Mq * sympy.Symbol("qdot_dot", real=True))
          and _zero(eq.rhs - (-(al ** 2 * Kq * B * gv * Ap ** 2 / (rho * A * K ** 2)) * qd
                              - al * Kq / (rho * K) * Fenv + Tq)))
    return f"proved: the law's haptic result is corrected Eq 41: M_q q̈ = {eq.rhs}", ok


def sim_haptic(seeds):
    m = seeds.metrics(CONTACT, "press")
    a = (m["agreements"] or [{}])[0]
    rms = a.get("rms_relative")
    return (f"press run: joystick motor torque F_q against Eq 41 on {a.get('samples', 0)} "
            f"quasi-static samples in contact: {_fmt(None if rms is None else 100 * rms, '%')}"
            " RMS", None if rms is None else rms < 0.02,
            "no quasi-static samples in this run" if rms is None else
            "the deviation exceeds 2% RMS")


def sym_release(seeds):
    p = _pool(seeds)
    coeff = sympy.diff(seeds.law(FIRST).result("haptic").rhs, sympy.Symbol("F_env", real=True))
    ok = _zero(coeff + p["alpha"] * p["K_q"] / (p["rho"] * p["Kbar_valve"]))
    return (f"proved: ∂(M_q q̈)/∂F_env = {coeff} in Eq 41: with T_q = 0 a positive environment "
            f"force turns the joystick back (K̄ > 0)", ok)


def sim_release(seeds):
    run = seeds.trajectory(CONTACT, "ball")
    alpha = seeds.values(CONTACT)["alpha"]
    win = (run.t >= 3.5) & (run.t <= 4.5)          # the first push is released at 3.5 s
    aq = alpha * run.column("q", "outputs")[win]
    xp = run.column("x_p", "outputs")[win]
    f0 = float(run.column("F_ball", "outputs")[win][0])
    dq, dx = float(aq[-1] - aq[0]), float(xp[-1] - xp[0])
    return (f"ball run, released at 3.5 s with the ball force at {f0:.4g} N: over 3.5-4.5 s "
            f"αq moves {1e3 * dq:.3g} mm and x_p {1e3 * dx:.3g} mm",
            f0 > 0 and dq < 0 and dx < 0, "the joystick does not spring back")


def sym_theorem4(seeds):
    ok = all(seeds.law(m).certificate.recheck() is True for m in (FIRST, CONTACT))
    return ("proved: both files' composite certificates (valve, controller weight K_q/A, "
            "joystick weight ρ; the ball's spring in the contact file) re-check exactly", ok)


def sim_theorem4(seeds):
    runs = {s: seeds.metrics(m, s) for m, s in ((FIRST, "free"), (CONTACT, "ball"),
                                                 (CONTACT, "press"))}
    return ("passivity audit min_t(∫s dt + W(0)): " + ", ".join(
        f"{s} {m['audit_min']:.4g} J" for s, m in runs.items()),
        all(m["audit_min"] >= 0 for m in runs.values()), "the audit went negative")


def sym_none(seeds):
    return "not shown: an experimental number, no identity", None


def _lag_explanation(seeds, model, scenario, paper_mm):
    """Why an error bigger than the paper's: the velocity lag of first-order coordination."""
    run = seeds.trajectory(model, scenario)
    xp = run.column("x_p", "outputs")
    v = float(np.max(np.abs(np.gradient(xp, run.t))))
    lam0 = seeds.values(model)["lambda_0"]
    return (f"the paper's operator motion is not given; the assumed hand torques (SEED_MATH "
            f"'{scenario}') move the actuator at up to {1e3 * v:.3g} mm/s, and first-order "
            f"coordination lags by about v/λ₀ = {1e3 * v / lam0:.3g} mm; the error grows with "
            f"the speed, so the paper's {paper_mm} mm is not comparable without its motion")


def sim_free_error(seeds):
    from codegen.faults import read_faults
    dead = 5.0e-5

    def deadband(g, plant, s):
        return dataclasses.replace(s, faults=read_faults(
            {"law": {"element": "valve", "signal": "x_v", "deadband": dead}}, graph=g,
            plant=plant))
    ideal = seeds.metrics(FIRST, "free")
    worn = seeds.metrics(FIRST, "free", variant="deadband", change=deadband)
    e0, e1 = ideal["error_max"], worn["error_max"]
    text = (f"free run after 0.3 s: max |E| {1e3 * e0:.3g} mm (ideal valve); {1e3 * e1:.3g} mm "
            f"with a spool deadband of ±{1e6 * dead:.0f} µm (assumed; the paper gives no width; "
            f"audit min {worn['audit_min']:.4g} J)")
    return text, max(e0, e1) <= 1.2e-3, _lag_explanation(seeds, FIRST, "free", 1.2)


def sim_ball_error(seeds):
    def sensors(g, plant, s):
        return dataclasses.replace(s, noise=MappingProxyType({"P_L": 2.0e4}),
                                   quantisation=MappingProxyType({"P_L": 5.0e3, "q": 1.0e-4}),
                                   seed=3)
    ideal = seeds.metrics(CONTACT, "ball")
    noisy = seeds.metrics(CONTACT, "ball", variant="sensors", change=sensors)
    e0, e1 = ideal["error_max"], noisy["error_max"]
    text = (f"ball run after 0.3 s: max |E| {1e3 * e0:.3g} mm; {1e3 * e1:.3g} mm with a noisy "
            f"(20 kPa) and quantised (5 kPa) pressure sensor and a 1e-4 rad joystick encoder "
            f"(assumed; audit min {noisy['audit_min']:.4g} J)")
    return text, max(e0, e1) <= 1.1e-3, _lag_explanation(seeds, CONTACT, "ball", 1.1)


def sim_friction_000(seeds):
    return ("not simulated", None,
            "the first seed's piston is massless and incompressible (x_p is set by the valve "
            "flow), so a Coulomb friction force would be an algebraic function of the flow "
            "that the model cannot carry; adding it needs a piston mass or compressibility")


# == paper 001 ================================================================================
def _inv(m):
    return m.adjugate() / m.det()


def _backhoe_steps(seeds):
    """(decomposition, coordination, note): the law's two steps, or, when the whole synthesis
    fails, the same two steps run alone on the file's [control] options (the note says so)."""
    from synthesis.errors import SynthesisError
    try:
        law = seeds.law(BACKHOE)
        return _step(law, "decompose"), _step(law, "coordinate"), ""
    except SynthesisError as exc:
        note = f" (steps run alone: synthesize fails: {_reason(exc)})"

    def alone():
        from bondgraph import assign_causality, derive_state_equations
        from synthesis.locked_steps import pair_decomposition, shape_coordination
        g = seeds.graph(BACKHOE)
        eqs = derive_state_equations(g, assign_causality(g))
        par = {q.name: q.symbol for q in g.parameters}
        dec, coo = g.control["decompose"], g.control["coordinate"]
        d = pair_decomposition(g, master=dec["master"], slave=dec["slave"],
                               outputs=list(dec["outputs"]),
                               power_scaling=par[dec["power_scaling"]], equations=eqs)
        c = shape_coordination(g, d, inputs=list(coo["inputs"]),
                               stiffness=[par[n] for n in coo["stiffness"]],
                               damping=[par[n] for n in coo["damping"]], equations=eqs)
        return d, c
    d, c = seeds.memo("backhoe steps alone", alone)
    return d, c, note


def sym_backhoe_decomposition(seeds):
    d, _, note = _backhoe_steps(seeds)
    p = {q.name: q.symbol for q in seeds.graph(BACKHOE).parameters}
    mq, mx = sympy.Matrix(d.M_master), sympy.Matrix(d.M_slave)
    a, rho = p["alpha_1"], p["rho"]
    scal = {p["alpha_2"]: a}
    ml = rho * mq / a ** 2 + mx
    ok = (_zero_at_points(sympy.Matrix(d.Psi).xreplace(scal)
                          - a * _inv(rho * _inv(mx) * mq + a ** 2 * sympy.eye(2)))
          and _zero_at_points(sympy.Matrix(d.M_L).xreplace(scal) - ml)
          and _zero_at_points(sympy.Matrix(d.M_E).xreplace(scal)
                              - mx * _inv(ml) * rho * mq / a ** 2))
    return ("proved (exact at 3 seeded rational points, trigonometric values independent): Ψ, "
            "M_L = ρM_q/α² + M_x and M_E = M_xM_L⁻¹ρM_q/α² for the file's configuration-"
            f"dependent inertias (α₂ := α₁ as in the paper){note}", ok)


def sym_backhoe_coordination(seeds):
    _, shape, note = _backhoe_steps(seeds)
    t_q = sympy.Matrix(sympy.symbols("T_q1 T_q2", real=True))
    ok = _zero_at_points(sympy.Matrix(shape.law).jacobian(t_q) + sympy.eye(2))
    return (f"proved: the joystick motors cancel the hand torque (∂F_q/∂T_q = −I); the step "
            f"checked Eq 19 along the plant: {shape.closed_loop_verified}{note}", ok)


def sim_backhoe_coordination(seeds):
    run, m = seeds.run(BACKHOE, "dig")
    e = [run.column(f"E{i}", "outputs") for i in (1, 2)]
    late = run.t >= m["settle"]
    rms = [float(np.sqrt(np.mean(x[late] ** 2))) for x in e]
    end = max(abs(x[-1]) for x in e) / max(abs(x[0]) for x in e)
    return (f"dig run: E(0) = ({1e3 * e[0][0]:.3g}, {1e3 * e[1][0]:.3g}) mm; RMS after "
            f"{m['settle']:g} s: E1 {1e3 * rms[0]:.3g} mm, E2 {1e3 * rms[1]:.3g} mm; "
            f"max |E(t_end)|/max |E(0)| = {end:.3g}", end < 0.1,
            "E does not return below 10% of E(0)")


def _locked_balance(design) -> bool:
    """Eq 28/29 from the desired system (Eq 21, s = 0) with the design's K_Q, K_T, Γ, Ω."""
    k = len(design.commands)
    v, z, z2, u = (sympy.Matrix(sympy.symbols(f"{n}1:{k + 1}", real=True))
                   for n in ("v", "z", "w", "u"))
    ml = sympy.Matrix(k, k, lambda i, j: sympy.Symbol(f"m{min(i, j)}{max(i, j)}"))
    pt = sympy.Matrix(k, k, lambda i, j: sympy.Symbol(f"p{i}{j}"))
    cf = sympy.Matrix(design.C_F)
    KQ, KT, Gm, Om = (sympy.Matrix(design.gains[n]) for n in ("K_Q", "K_T", "Gamma", "Omega"))
    om_bar = KQ * Gm.inv() * Om
    vdot = ml.inv() * (u + pt * z)
    zdot = cf.inv() * (-pt.T * v - KT * z + KQ * z2)
    z2dot = (KQ * Gm.inv()).inv() * (-KQ * z - om_bar * z2)
    hdot = (v.T * ml * vdot + z.T * cf * zdot + z2.T * KQ * Gm.inv() * z2dot)[0]
    return _zero(hdot - (v.T * u - z.T * KT * z - z2.T * om_bar * z2)[0])


def _locked_certificate(law) -> tuple[str, bool]:
    """The law's locked-loop certificate (synthesis.locked_certificate): text and recheck."""
    cert = law.certificate
    if cert is None or not hasattr(cert, "scope"):
        return "the law has no locked-loop certificate", False
    return (f"the closed-loop certificate (desired locked system + shape system, storage "
            f"H_L + W_E, supply v_Lᵀu_ext) re-checks: {cert.recheck()}; not covered: "
            f"{'; '.join(cert.scope)}", cert.recheck() is True)


def sym_locked4(seeds):
    law = seeds.law(BACKHOE)
    design = _step(law, "locked")
    text, holds = _locked_certificate(law)
    return ("proved here: Eq 28/29 (Ḣ_L) follows from the desired system Eq 21 with the step's "
            f"K_Q, K_T, Γ, Ω; the step checked Eq 21 along the plant: {design.verified}; "
            f"{text} (the law is Eq 26/27 on the paper's linear 1-DOF valve: "
            "tests/test_locked_eq27.py)", _locked_balance(design) and holds)


def _locked_forces(seeds, model):
    run, m = seeds.run(model, "dig")
    f = [run.column(f"F_L{i}", "outputs") for i in (1, 2)]
    ok = bool(all(np.all(np.isfinite(x)) for x in f)) and m["faults"] == 0
    return (f"dig run (obstacle at x1 = 15 mm): F_L1 in [{min(f[0]):.4g}, {max(f[0]):.4g}] N, "
            f"F_L2 in [{min(f[1]):.4g}, {max(f[1]):.4g}] N; {m['faults']} fault samples", ok,
            "the run raised fault flags")


def sim_locked4(seeds):
    return _locked_forces(seeds, BACKHOE)


def _order2(seeds) -> str:
    """The backhoe file with order = 2 (Eq 33), registered in seeds."""
    from bondgraph import loads_model
    name = f"{BACKHOE}_order2"
    if seeds.fast:
        raise NotRun("fast mode skips the order-2 variant (a second backhoe synthesis); the "
                     "full report runs it")
    text = Path(seeds.graph(BACKHOE).source).read_text()
    if not re.search(r"(?m)^order = 4$", text):
        raise NotRun(f"{BACKHOE}.toml has no 'order = 4' line to vary")
    seeds.add_variant(name, loads_model(re.sub(r"(?m)^order = 4$", "order = 2", text),
                                        source=f"{name}.toml"), BACKHOE)
    return name


def sym_locked2(seeds):
    law = seeds.law(_order2(seeds))
    design = _step(law, "locked")
    gains = ", ".join(f"{k} = {v}" for k, v in design.gains.items())
    text, holds = _locked_certificate(law)
    return f"stated by the step (gains {gains}): {design.verified}; {text}", holds


def sim_locked2(seeds):
    return _locked_forces(seeds, _order2(seeds))


def _locked_force_range(seeds, model) -> list[float]:
    """Range (max − min) per axis of the locked-system force (ρ/α_i)T_h,i − F_env,i in dig."""
    run, _ = seeds.run(model, "dig")
    values = seeds.values(BACKHOE)
    out = []
    for i in (1, 2):
        u = (values["rho"] / values[f"alpha_{i}"] * run.column(f"T_h{i}", "y")
             - run.column(f"F_env{i}", "y"))
        out.append(float(u.max() - u.min()))
    return out


def sim_locked_force_ratio(seeds):
    four = _locked_force_range(seeds, BACKHOE)
    two = _locked_force_range(seeds, _order2(seeds))
    ratio = [b / a for a, b in zip(four, two)]
    return (f"dig run, range of the locked-system force (ρ/α)T_h − F_env: order 4 "
            f"{four[0]:.4g} N / {four[1]:.4g} N, order 2 {two[0]:.4g} N / {two[1]:.4g} N "
            f"(axis 1 / axis 2): order 2 needs {ratio[0]:.3g}× / {ratio[1]:.3g}× the order-4 "
            f"range", max(ratio) < 1.0,
            "here the 2nd-order design needs MORE locked force, not less: the operator is a "
            "hand impedance tracking the same reference with both designs, and the desired "
            "2nd-order system is the bare locked inertia M_L, which the hand must accelerate "
            "(and stop at the obstacle) itself, while the 4th-order one adds the valve's "
            "compliance C_F and damping Ω̄ between hand and tool; the paper's experiment "
            "(a human, 'at similar speeds', a real valve) is not reproduced by this scenario")


def sim_not_recoverable(what):
    def simulated(seeds):
        return "—", None, f"not recoverable: {what}"
    return simulated


# == paper 002 ================================================================================
def sym_pneumatic_decomposition(seeds):
    d = _kind(seeds.law(ISO), "ShapeDecomposition").decomposition
    n = _names(d.M_E)
    Mm, Ms, Mv = n["M_m"], n["M_s"], n["M_v"]
    ML = Mm + Ms + Mv
    expected = sympy.Matrix([[Mm * (Ms + Mv), -Mm * Ms], [-Mm * Ms, (Mm + Mv) * Ms]]) / ML
    return ("proved: the law's M_L = M_m + M_v + M_s and M_E are Eq 22/23 exactly",
            _all_zero(sympy.Matrix(d.M_E) - expected) and _zero(d.M_L[0, 0] - ML))


def sim_pneumatic_decomposition(seeds):
    m = seeds.metrics(ISO, "free")
    return (f"free run: q_E(0) = {1e3 * m['error_initial']:.3g} mm below 10% after "
            f"{_fmt(m['fall_time'], 's')}", m["fall_time"] is not None,
            "q_E does not fall below 10%")


def sym_backstepping(seeds):
    bl = _kind(seeds.law(ISO), "ShapeBackstepping").law
    d = {k: sympy.Matrix(getattr(bl, k)) for k in
         ("M_E", "K_a", "K_p", "K_d", "L_z", "K_z", "Lambda", "q_E", "V_E", "F_zeta",
          "F_d_dot", "F_ex_hat")}
    M, Ka, Kp, Kd, Lz, Kz = (d[k] for k in ("M_E", "K_a", "K_p", "K_d", "L_z", "K_z"))
    q, v, fz, fdd, fh = (d[k] for k in ("q_E", "V_E", "F_zeta", "F_d_dot", "F_ex_hat"))
    eps = bl.epsilon
    Z = fz + Kp * q + Kd * v + fh
    fh_dot = -d["Lambda"].inv() * (-M.inv().T * Kd.T * Lz.inv().T * Z - (v + eps * q))
    eq40 = (fdd - fh_dot - Lz * eps * q - (Lz + Kp - Ka) * v - Kd * M.inv() * fz - Kz * Z
            - Kd * M.inv() * fh)
    ok = (_all_zero(sympy.Matrix(bl.K_a_u_tilde) - eq40)
          and _all_zero(sympy.Matrix(bl.estimate_rate) - fh_dot))
    return ("proved: the law's K_aũ₁ is corrected Eq 40 and its estimator Eq 41, exactly; "
            "stated: K_p + εK_d − ε²M_E > 0 and K_d − εM_E > 0 (the law's conditions)", ok)


def _tracking_rms(seeds, model) -> tuple[float, float]:
    """RMS q_E: free motion after its settle time, the wall run over the whole contact task."""
    free = seeds.metrics(model, "free")["error_rms"]
    e = seeds.trajectory(model, "wall").column("E", "outputs")
    return free, float(np.sqrt(np.mean(e ** 2)))


def sim_backstepping(seeds):
    free, wall = _tracking_rms(seeds, ISO)
    return (f"RMS q_E: free motion after settling {1e3 * free:.3g} mm; wall run (approach, "
            f"impact, hold) {1e3 * wall:.3g} mm", free <= 1.0e-3 and wall <= 3.5e-3,
            "the simulated RMS exceeds the paper's")


def sym_tank(seeds):
    cert = seeds.law(ISO).certificate
    return ("proved: the tank certificate re-checks exactly (regular-mode balance = 0, "
            "emergency ≤ 0); stated: γ₁/γ₃ > 0",
            cert.recheck() is True and [m.sign for m in cert.modes] == ["= 0", "<= 0"])


def sim_tank(seeds):
    runs = {s: seeds.metrics(ISO, s) for s in ("free", "wall")}
    return ("audit min: " + ", ".join(f"{s} {m['audit_min']:.4g} J" for s, m in runs.items())
            + "; min ẋ_f: " + ", ".join(f"{s} {m['state_min']:.4g}" for s, m in runs.items()),
            all(m["audit_min"] >= 0 for m in runs.values()), "the audit went negative")


def _eta(seeds) -> float:
    return next(v for p, v in seeds.law(ISO).parameters if p.name == "eta")


def _wall_forces(seeds, model, **kw):
    run = seeds.trajectory(model, "wall", **kw)
    late = run.t >= run.t[-1] - 0.2
    f_h = float(np.mean(run.column("F_h", "w")[late]))
    f_es = float(np.mean(run.column("F_es", "w")[late]))
    f_a = float(np.mean((run.column("F_am", "outputs") + run.column("F_as", "outputs"))[late]))
    return f_h, f_es, f_a


def sym_amplification(seeds):
    d = _kind(seeds.law(ISO), "ShapeDecomposition").decomposition
    n = _names(d.locked_force[0])
    return ("proved: the locked system is M_LV̇_L = (η + 1)F_h + F_em + F_es (Eq 20) exactly",
            _zero(d.locked_force[0] - ((n["eta"] + 1) * n["F_h"] + n["F_em"] + n["F_es"])))


def sim_amplification(seeds):
    eta = _eta(seeds)
    text, ok = [], True
    for model in (ISO, ADB):
        f_h, f_es, f_a = _wall_forces(seeds, model)
        text.append(f"{'adiabatic' if model == ADB else 'isothermal'} −F_es/F_h = "
                    f"{-f_es / f_h:.4g}, (F_am + F_as)/F_h = {f_a / f_h:.4g}")
        ok = ok and abs(-f_es / f_h / (eta + 1) - 1) < 0.05
    return (f"wall run, last 0.2 s (η = {eta:g}): " + "; ".join(text), ok,
            "the wall force is off (η + 1)F_h by more than 5%")


def sim_friction_002(seeds):
    eta, f_c = _eta(seeds), 5.0

    def friction(g, plant, s):
        p_s = next(x for x in plant.equations.states if x.name == "p_mass_s")
        m_s = next(q.symbol for q in g.parameters if q.name == "M_s")
        inputs = dict(s.inputs)
        inputs["F_es"] = inputs["F_es"] - f_c * sympy.tanh(p_s / m_s / sympy.Float(1e-3))
        return dataclasses.replace(s, inputs=MappingProxyType(inputs))
    f_h, f_es, _ = _wall_forces(seeds, ISO)
    g_h, g_es, _ = _wall_forces(seeds, ISO, variant="friction", change=friction)
    r0, r1 = -f_es / f_h, -g_es / g_h
    free = seeds.metrics(ISO, "free", variant="friction", change=friction)
    return (f"wall run: −F_es/F_h = {r0:.4g} without friction, {r1:.4g} with {f_c:g} N "
            f"Coulomb friction on the slave (tanh, 1 mm/s; assumed, the paper gives none); "
            f"free-run RMS q_E with it {1e3 * free['error_rms']:.3g} mm",
            abs(r1 / (eta + 1) - 1) < 0.05,
            f"at rest against the wall the friction is not zero: the ratio moves by "
            f"{abs(r1 - r0):.3g}")


def sym_iso_adiabatic(seeds):
    iso, adb = seeds.law(ISO).certificate, seeds.law(ADB).certificate
    return ("proved: both tank certificates re-check (the adiabatic x̄ is the implicit root "
            "of F_a(x̄, m) = 0, evaluated by Newton steps in the controller)",
            iso.recheck() is True and adb.recheck() is True)


def sim_iso_adiabatic(seeds):
    (fi, wi), (fa, wa) = _tracking_rms(seeds, ISO), _tracking_rms(seeds, ADB)
    return (f"RMS q_E (free after settling / whole wall run): isothermal {1e3 * fi:.3g} / "
            f"{1e3 * wi:.3g} mm; adiabatic {1e3 * fa:.3g} / {1e3 * wa:.3g} mm",
            max(fi, fa) <= 1.0e-3 and max(wi, wa) <= 3.5e-3,
            "the simulated RMS exceeds the paper's")


# == the claims ================================================================================
P000, P001, P002 = "000 (Li & Krishnaswamy)", "001 (Krishnaswamy & Li)", "002 (Li & Durbha)"
CLAIMS: tuple[Claim, ...] = (
    Claim("000-valve-passivity", P000, "Theorem 1, Eq 17-20",
          "the spool law Eq 17 makes valve + spool passive with supply (K_q/A)F_x x_v − P_LQ_L; "
          "it dissipates (K_qB/(Aγ))z² + K_tP_L² ≥ 0",
          "D(t_end) > 0, min D ≥ −1e-3·W(0)", sym_eq17, sim_valve_dissipation),
    Claim("000-valve-bandwidth", P000, "Eq 21, 22, 43/44",
          "x_v/(F_x − AP_L) = (s + B/ε)/(B[s(s + B/ε) + γB/ε]); K_sp = γB; critically damped "
          "at γ = B/(4ε), bandwidth B_w = B/(2ε); B/ε = 30 rad/s (Sec. 6)",
          "exact", sym_bandwidth, sim_bandwidth),
    Claim("000-sec6-time-constant", P000, "Sec. 6",
          "ε/B = 0.049 s (with B/ε = 30 rad/s): the robustness term is 5-8% of F_x − AP_L",
          "5%", lambda seeds: ("not shown: a number, no identity", None), sim_time_constant),
    Claim("000-skew-eq31", P000, "Eq 28-31, 35",
          "Ω (Eq 35) is skew-symmetric when λ = γK̄_q²/(K_spA_p²) (Eq 31): the controller "
          "W_c = ½γE² + ½M_fḟ² is lossless", "exact", sym_skew, sim_identity),
    Claim("000-exponential", P000, "Eq 25/26, 42",
          "with the static valve (Eq 22) and v̄ = ḟ, Ė = −λE: exponential coordination",
          "fitted rate within 15% of λ₀", sym_exponential, sim_exponential),
    Claim("000-flywheel", P000, "Eq 36-38, Theorem 3",
          "with ḟ(0) from Eq 37 the flywheel speed never falls to f₀ (so v̄ = ḟ throughout)",
          "min ḟ > f₀", sym_flywheel, sim_flywheel),
    Claim("000-haptic-eq41", P000, "Eq 41 (corrected)",
          "M_qq̈ = −(α²K_qK_spA_p²/(ρAK̄_q²))q̇ − (αK_q/(ρK̄_q))F_env + T_q: the operator feels "
          "the environment force scaled by about α/ρ, plus a damping", "2% RMS",
          sym_haptic, sim_haptic),
    Claim("000-release", P000, "Sec. 6, Fig. 6-7",
          "after the human releases the joystick the tennis ball pushes the actuator back and "
          "the joystick springs back too", "αq and x_p both move back",
          sym_release, sim_release),
    Claim("000-loop-passivity", P000, "Theorem 4, Eq 39/40",
          "the teleoperator is passive with supply ρT_qq̇ − F_envẋ_p: ∫s dt ≥ −c²", "≥ 0",
          sym_theorem4, sim_theorem4),
    Claim("000-free-error", P000, "Sec. 6, Fig. 5",
          "free motion: maximum coordination error 1.2 mm, where the joystick is nearly "
          "stationary, because of the valve's significant deadband", "≤ 1.2 mm",
          sym_none, sim_free_error),
    Claim("000-ball-error", P000, "Sec. 6, Fig. 6-7",
          "tennis ball: the coordination error stays within 1.1 mm", "≤ 1.1 mm",
          sym_none, sim_ball_error),
    Claim("000-friction", P000, "Sec. 6-7",
          "the experiments include actuator friction (outside the analysis)", "—",
          lambda seeds: ("not shown: the model has no friction element", None),
          sim_friction_000),
    Claim("001-decomposition", P001, "Eq 13-16 (corrected Eq 14)",
          "the joystick/arm pair splits M-orthogonally into a locked system (M_L) and a shape "
          "system (M_E), Ψ = α(ρM_x⁻¹M_q + α²I)⁻¹", "exact",
          sym_backhoe_decomposition, sim_identity),
    Claim("001-coordination", P001, "Eq 17-19",
          "the joystick law Eq 18 gives M_EË + C_EĖ = −B_EĖ − K_EE: E → 0",
          "|E(t_end)| < 10% of |E(0)|", sym_backhoe_coordination, sim_backhoe_coordination),
    Claim("001-locked-order4", P001, "Eq 20-29",
          "the spool law makes the locked system follow a passive desired locked system "
          "(Eq 21): Ḣ_L = v_Lᵀu_ext − zᵀK_Tz − z_2ᵀΩ̄z_2",
          "finite run, no fault flags", sym_locked4, sim_locked4),
    Claim("001-locked-order2", P001, "Eq 33",
          "the 2nd-order design: the locked system tends to M_Lv̇_L + C_Lv_L = u_ext",
          "finite run, no fault flags", sym_locked2, sim_locked2),
    Claim("001-locked-force", P001, "Sec. 5, locked-system force figures",
          "the range of the locked-system force (ρT_q − F_e) on the 2nd-order locked system "
          "is only a fraction of that on the 4th-order one at similar speeds",
          "order 2 / order 4 < 1", sym_none, sim_locked_force_ratio),
    Claim("001-experiment", P001, "experiments",
          "the experiments' gains, α, ρ, coordination errors and pump data", "—",
          lambda seeds: ("not shown", None),
          sim_not_recoverable("the OCR dropped every digit 0-5 ('α = in./rad', "
                              "'ρ = Watt/Watt'; SEED_MATH)")),
    Claim("002-decomposition", P002, "Eq 20-24, 31",
          "master, virtual inertia and slave split into a locked system M_L = M_m + M_v + M_s "
          "and a shape system M_E (Eq 23)", "q_E falls below 10%",
          sym_pneumatic_decomposition, sim_pneumatic_decomposition),
    Claim("002-backstepping", P002, "Eq 34-42 (corrected Eq 40)",
          "backstepping on the actuator forces gives V̇₂ ≤ 0; tracking RMS 1 mm in free motion, "
          "3.5 mm in hard contact (isothermal experiment)", "≤ 1 mm / 3.5 mm",
          sym_backstepping, sim_backstepping),
    Claim("002-energy-tank", P002, "Eq 43-48",
          "the flywheel energy tank keeps ∫s_p ≥ −W_t(0) − ½M_fẋ_f(0)² in both modes",
          "audit ≥ 0", sym_tank, sim_tank),
    Claim("002-amplification", P002, "Eq 20, 49/50",
          "force amplification at a hard contact: F_es ≈ (η + 1)F_h, F_am + F_as ≈ ηF_h "
          "(η = 10)", "5% of η + 1", sym_amplification, sim_amplification),
    Claim("002-friction", P002, "Eq 50",
          "F_es ≈ (η + 1)F_h 'assuming that the friction forces are small'", "5% of η + 1",
          lambda seeds: ("not shown: friction is outside the analysis", None),
          sim_friction_002),
    Claim("002-isothermal-adiabatic", P002, "Sec. 7, Fig. 7-10",
          "no clear difference between the isothermal and adiabatic controllers: RMS 1 / 3.5 mm "
          "(isothermal), 0.8 / 2.5 mm (adiabatic), free / hard contact",
          "each ≤ 1 mm (free), 3.5 mm (wall)", sym_iso_adiabatic, sim_iso_adiabatic),
    Claim("002-experiment", P002, "Sec. 7",
          "the experiment's controller gains, masses and valve data", "—",
          lambda seeds: ("not shown", None),
          sim_not_recoverable("the paper gives no gains, masses or valve data; the model "
                              "file's values are assumed (see its header)")),
)


def status_of(checked: bool | None, ok: bool | None, why: str) -> str:
    """matches, differs: why, or not reproduced: why.

    ``ok`` None with an empty ``why`` means there is nothing to simulate (an identity):
    the row matches when the identity was re-checked.
    """
    checked = None if checked is None else bool(checked)     # numpy booleans too
    ok = None if ok is None else bool(ok)
    if checked is False:
        return "differs: the symbolic identity failed its re-check"
    if ok is True or (ok is None and not why and checked is True):
        return "matches"
    if ok is False:
        return f"differs: {why}"
    return f"not reproduced: {why or 'the symbolic result could not be re-checked'}"


def evaluate(claim: Claim, seeds: Seeds) -> Row:
    """A claim's row: the symbolic re-check, then the runs."""
    failed = ""
    try:
        symbolic, checked = claim.symbolic(seeds)
    except BondGraphError as exc:
        failed = _reason(exc)
        symbolic, checked = f"not shown: {failed}", None
    try:
        simulated, ok, why = claim.simulated(seeds)
        status = status_of(checked, ok, why or failed)
    except BondGraphError as exc:
        simulated, status = "not run", f"not reproduced: {_reason(exc)}"
    return Row(claim.id, claim.paper, claim.equation, claim.statement, symbolic, simulated,
               claim.tolerance, status, checked)


def build_rows(seeds: Seeds) -> list[Row]:
    """Every claim's row, in :data:`CLAIMS` order."""
    return [evaluate(c, seeds) for c in CLAIMS]


# == figures ===================================================================================
def _figure(panels, path: Path, title: str) -> Path:
    """panels: [(ylabel, [(t, y, label), …]), …] → a PNG at ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 2.1 * len(panels) + 0.7))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (ylabel, lines) in zip(axes, panels):
        for t, y, label in lines:
            ax.plot(t, y, label=label, lw=1.1)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    return path


def _hydraulic_panels(seeds, model, scenario):
    run = seeds.trajectory(model, scenario)
    a, t, out = seeds.values(model)["alpha"], run.t, (lambda n: run.column(n, "outputs"))
    panels = [("displacement [mm]", [(t, 1e3 * a * out("q"), "α·q (joystick)"),
                                     (t, 1e3 * out("x_p"), "x_p (actuator)")])]
    if "F_ball" in run.names["outputs"]:
        panels.append(("force [N]", [(t, out("F_ball"), "F_env (ball on the piston)")]))
    panels.append(("spool [mm]", [(t, 1e3 * out("x_v"), "x_v")]))
    return panels


def _backhoe_panels(seeds, model):
    run = seeds.trajectory(model, "dig")
    v, t, out = seeds.values(BACKHOE), run.t, (lambda n: run.column(n, "outputs"))
    panels = [(f"axis {i} [mm]", [(t, 1e3 * v[f"alpha_{i}"] * out(f"q{i}"), f"α{i}·q{i}"),
                                  (t, 1e3 * out(f"x{i}"), f"x{i}")]) for i in (1, 2)]
    panels.append(("locked force [N]", [(t, out(f"F_L{i}"), f"F_L{i}") for i in (1, 2)]))
    return panels


def _pneumatic_panels(seeds, model, scenario):
    run = seeds.trajectory(model, scenario)
    t, out = run.t, (lambda n: run.column(n, "outputs"))
    return [("position [mm]", [(t, 1e3 * out("x_m"), "x_m (master)"),
                               (t, 1e3 * out("x_s"), "x_s (slave)")]),
            ("force [N]", [(t, out("F_am"), "F_am"), (t, out("F_as"), "F_as"),
                           (t, run.column("F_h", "w"), "F_h"),
                           (t, run.column("F_es", "w"), "F_es")])]


#: The figures that correspond to the papers' plots: (file, caption, panels(seeds)).
FIGURES = (
    ("000_free.png", "Paper 000, Fig. 5: free motion — α·q and x_p, spool displacement",
     lambda s: _hydraulic_panels(s, FIRST, "free")),
    ("000_ball.png", "Paper 000, Fig. 6-7: tennis ball — α·q and x_p, environment force, spool",
     lambda s: _hydraulic_panels(s, CONTACT, "ball")),
    ("001_dig.png", "Paper 001: digging — displacement trajectories, locked-system forces",
     lambda s: _backhoe_panels(s, BACKHOE)),
    ("002_free.png", "Paper 002, Fig. 7: free motion, isothermal — positions, forces",
     lambda s: _pneumatic_panels(s, ISO, "free")),
    ("002_wall.png", "Paper 002, Fig. 7, 9: hard contact, isothermal — positions, forces",
     lambda s: _pneumatic_panels(s, ISO, "wall")),
    ("002_wall_adiabatic.png", "Paper 002, Fig. 8, 10: hard contact, adiabatic",
     lambda s: _pneumatic_panels(s, ADB, "wall")),
)


def figures(seeds: Seeds, folder: Path) -> list[tuple[str, Path | None, str]]:
    """Write the figures; (caption, file or None, why not) for each."""
    out = []
    for name, caption, panels in FIGURES:
        try:
            out.append((caption, _figure(panels(seeds), Path(folder) / name, caption), ""))
        except BondGraphError as exc:
            out.append((caption, None, _reason(exc)))
    return out


# == bondsynth run ==============================================================================
#: The scenarios the rows use, per seed file: what ``bondsynth run`` simulates here.
RUN_SCENARIOS = {FIRST: ("free",), CONTACT: ("ball", "press"), BACKHOE: ("dig",),
                 ISO: ("free", "wall"), ADB: ("free", "wall")}


def _agreement(seeds: Seeds, model: str, metrics: dict) -> str:
    """How the pipeline's metrics compare with the rows' own runs of the same scenarios."""
    worst = 0.0
    for scenario, m in metrics.items():
        mine = seeds.metrics(model, scenario)
        for key in ("error_max", "audit_min", "dissipated_energy", "state_min"):
            a, b = m.get(key), mine.get(key)
            if a is not None and b is not None:
                worst = max(worst, abs(a - b) / max(abs(a), abs(b), 1e-300))
    return f"metrics agree with the rows' runs to a relative {worst:.2g}"


def pipeline_runs(seeds: Seeds, work: Path) -> list[tuple[str, str]]:
    """``bondsynth run`` (:func:`codegen.report.run_pipeline`) on each seed: (model, summary)."""
    from codegen.report import run_pipeline

    out = []
    for model, scenarios in RUN_SCENARIOS.items():
        if model in seeds.skip:
            out.append((model, "skipped (--skip)"))
            continue
        try:
            report = run_pipeline(seeds.graph(model), Path(work) / "run" / model,
                                  scenarios=list(scenarios), validation_samples=20)
            out.append((model, report.summary().replace(str(report.directory / "report.md"),
                                                        "(temporary folder)")
                        + "\n  " + _agreement(seeds, model, report.metrics)))
        except BondGraphError as exc:
            out.append((model, f"bondsynth run {model}: failed: {_reason(exc)}"))
    return out


# == the page ==================================================================================
def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(rows, figs, *, fast: bool, runs=(), image_dir: str = "reproduction") -> str:
    """The Markdown page (``runs``: the :func:`pipeline_runs` summaries)."""
    counts = {s: sum(r.status.startswith(s) for r in rows) for s in STATUSES}
    lines = [
        "# Reproduction of the seed papers", "",
        "Generated by `python examples/reproduce_seeds.py --out docs`"
        + (" in fast mode (short scenarios)" if fast else "") + "; do not edit by hand.", "",
        "One row per claim of the three seed papers (SEED_MATH.md gives their corrected "
        "equations). *symbolic* is the result of `synthesize` on the seed file, re-checked "
        "here (proved: an exact identity; stated: a condition the law declares; not shown: "
        "none). *simulated* comes from closed-loop runs of the synthesized, compiled "
        "controller on the file's scenarios (the simulate stage of `bondsynth run`), with the "
        "added effects the row names. Every number is computed by the run.", "",
        "Summary: " + ", ".join(f"{n} {s}" for s, n in counts.items()) + ".", "",
        "| id | paper, equation | the paper | symbolic (bondsynth) | simulated | tolerance | "
        "status |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(x) for x in (
            r.id, f"{r.paper}, {r.equation}", r.statement, r.symbolic, r.simulated,
            r.tolerance, r.status)) + " |")
    lines += ["", "## bondsynth run on each seed", ""]
    if runs:
        lines += ["The main job (check, derive, synthesize, verify, generate, compile, validate, "
                  "time, simulate) on each seed file, for the scenarios the rows use:", "",
                  "```text"] + [text for _, text in runs] + ["```"]
    else:
        lines.append("Not run in fast mode.")
    lines += ["", "## Figures", ""]
    for caption, path, why in figs:
        lines.append(f"![{caption}]({image_dir}/{path.name})" if path is not None
                     else f"{caption}: not drawn — {why}")
        lines.append("")
    return "\n".join(lines)


def reproduce(out: Path, *, fast: bool, skip=(), work: Path | None = None):
    """Run every claim; write ``out/reproduction.md`` and ``out/reproduction/*.png``.

    Returns the rows and the :class:`Seeds` (its laws and runs stay usable in memory).
    """
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="bondsynth-reproduce-") as tmp:
        seeds = Seeds(Path(work) if work else Path(tmp), fast=fast, skip=skip)
        rows = build_rows(seeds)
        figs = figures(seeds, out / "reproduction")
        runs = () if fast else pipeline_runs(seeds, seeds.work)
    (out / "reproduction.md").write_text(render(rows, figs, fast=fast, runs=runs) + "\n",
                                         encoding="utf-8")
    return rows, seeds


def main(argv: list[str] | None = None) -> int:
    """``--out DIR`` (default docs), ``--fast`` (default a temporary folder), ``--skip``."""
    parser = argparse.ArgumentParser(prog="reproduce_seeds", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="folder for reproduction.md (default docs; with --fast a "
                             "temporary folder)")
    parser.add_argument("--fast", action="store_true",
                        help=f"scenarios capped at {FAST_DURATION:g} s, no order-2 variant")
    parser.add_argument("--skip", action="append", default=[], choices=MODELS, metavar="MODEL",
                        help="leave a seed model out (repeat)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.out is not None:
        out = Path(args.out)
    else:
        out = Path(tempfile.mkdtemp(prefix="bondsynth-reproduction-")) if args.fast \
            else ROOT / "docs"
    out.mkdir(parents=True, exist_ok=True)
    rows, _ = reproduce(out, fast=args.fast, skip=args.skip)
    print(f"wrote {out / 'reproduction.md'}: {len(rows)} claims")
    for r in rows:
        print(f"  {r.id:26s} {r.status[:100]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
