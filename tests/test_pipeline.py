"""The synthesis pipeline on the first seed: each control law against SEED_MATH (Paper 000).

Eq 17 (spool law), Eq 25 (coordination through the passified valve), Eq 27 (joystick law at
E = 0), Eq 29-31 (Omega and lambda), Eq 36/37 (flywheel), Eq 41 (haptics) and Theorem 4
(the composite certificate). Symbolic comparisons are exact (simplify of the difference).
"""

import functools
import json

import pytest
import sympy as sp

from bondgraph import load_model, loads_model
from bondgraph.parameters import parameter_values
from synthesis import SynthesisError, synthesize

SEED = "hydraulic_teleop_1dof"


@functools.cache
def law():
    """The first seed's control law (cached: the result is frozen)."""
    return synthesize(load_model(SEED))


def sym(name):
    """A symbol of the law by name (parameters, measured signals, definitions, states)."""
    L = law()
    pool = {str(s): s for s in law().symbols_needed()}
    pool.update({str(d.symbol): d.symbol for d in L.definitions})
    pool.update({str(s.symbol): s.symbol for s in L.states})
    pool.update({str(e.symbol): e.symbol for e in L.estimates})
    pool.update({p.name: p.symbol for p in load_model(SEED).parameters})
    return pool[name]


def definition(name):
    return next(d.expr for d in law().definitions if str(d.symbol) == name)


def command(name):
    return next(c.expr for c in law().commands if c.name == name)


def equal(a, b):
    return sp.simplify(a - b) == 0


def names(*ns):
    return [sym(n) for n in ns]


def test_steps_run_in_the_declared_order():
    """The three declared steps run in order and each leaves a record."""
    assert [(s.name, s.procedure) for s in law().steps] == [
        ("valve", "passify_valve"), ("coordination", "coordination_law"),
        ("implementation", "flywheel")]


def test_commands_are_the_models_command_ports():
    """The law sets exactly the two command ports, in port order."""
    assert [c.name for c in law().commands] == ["F_q", "u"]


def test_law_reads_only_measured_signals_and_parameters():
    """Nothing but measured outputs and parameters enters from outside."""
    L = law()
    measured = {m.symbol for m in L.measured}
    params = {p for p, _ in L.parameters}
    assert L.symbols_needed() <= measured | params


def test_spool_law_is_eq17():
    """u = -B xv_dot - A P_L - gamma_v B x_v + (eps/B) w_hat_dot + F_x (Eq 17, g2 = 0)."""
    B, A, gv, eps, xv, xvd, PL, Fx, w = names("B", "A", "gamma_v", "epsilon", "x_v", "xv_dot",
                                              "P_L", "F_x", "w_hat_dot")
    assert equal(command("u"), -B * xvd - A * PL - gv * B * xv + eps / B * w + Fx)


def test_estimate_is_of_fx_minus_a_pl():
    """The derivative estimate is of F_x - A P_L (Eq 17's feed-forward)."""
    (e,) = law().estimates
    Fx, A, PL = names("F_x", "A", "P_L")
    assert equal(e.of, Fx - A * PL)


def test_lambda_is_eq31():
    """lambda = gamma_c Kbar^2/(K_sp A_p^2) with K_sp = gamma_v B (Eq 31)."""
    gc, K, B, gv, Ap = names("gamma_c", "Kbar_valve", "B", "gamma_v", "A_p")
    assert equal(definition("lambda_E"), gc * K ** 2 / (gv * B * Ap ** 2))


def test_valve_command_with_vbar_equal_fdot_is_eq25():
    """F_x = A P_L + (K_sp A_p/Kbar)(lambda E + alpha qdot) when vbar = fdot (Eq 25)."""
    A, PL, B, gv, Ap, K, E, al, qd, fd, vb = names(
        "A", "P_L", "B", "gamma_v", "A_p", "Kbar_valve", "E", "alpha", "qdot", "fdot", "vbar")
    lam = definition("lambda_E")
    fx = definition("F_x").xreplace({vb: fd})
    assert equal(fx, A * PL + B * gv * Ap / K * (lam * E + al * qd))


def test_joystick_law_at_coordination_is_eq27():
    """At E = 0, vbar = fdot: F_q = (K_q/(rho A))[-(K_sp A_p/Kbar) alpha x_v - (alpha A_p/Kbar) A P_L]."""
    Kq, rho, A, B, gv, Ap, K, al, xv, PL, E, fd, vb = names(
        "K_q", "rho", "A", "B", "gamma_v", "A_p", "Kbar_valve", "alpha", "x_v", "P_L", "E",
        "fdot", "vbar")
    fq = command("F_q").xreplace({vb: fd, E: 0})
    assert equal(fq, Kq / (rho * A) * (-(B * gv * Ap / K) * al * xv - (al * Ap / K) * A * PL))


def test_flywheel_power_is_corrected_eq36():
    """fdot * M_f fddot = (A A_p P_L/Kbar) dE/dt with vbar = fdot (corrected Eq 36)."""
    (st,) = law().states
    A, Ap, PL, K, al, qd, xv, fd, vb = names("A", "A_p", "P_L", "Kbar_valve", "alpha", "qdot",
                                             "x_v", "fdot", "vbar")
    edot = al * qd - K * xv / Ap
    assert equal(fd * st.inertia * st.derivative.xreplace({vb: fd}), A * Ap * PL / K * edot)


def test_flywheel_initial_speed_is_corrected_eq37():
    """fdot(0) = 1.0996 for E(0) = 2 mm, Pbar = 0.9 P_s, margin 1.25 (SEED_MATH's value)."""
    g = load_model(SEED)
    vals = parameter_values(g)
    sub = {p.symbol: vals[p.name] for p in g.parameters}
    (st,) = law().states
    assert abs(float(st.initial.xreplace(sub)) - 1.0996) < 1e-4
    assert st.initial == law().result("flywheel_initial_speed")


def test_flywheel_initial_speed_against_eq37_computed_here():
    """The same number from Eq 37 evaluated independently: A A_p Pbar |E0| / a with a = Kbar(Pbar)."""
    vals = parameter_values(load_model(SEED))
    a = vals["K_q"] * (1 - 0.9) ** 0.5
    bound = vals["A"] * vals["A_p"] * 0.9 * vals["P_s"] * 2e-3 / a
    fdot0 = (vals["f0"] ** 2 + 2 * 1.25 * bound / vals["M_f"]) ** 0.5
    g = load_model(SEED)
    sub = {p.symbol: vals[p.name] for p in g.parameters}
    assert abs(float(law().states[0].initial.xreplace(sub)) - fdot0) < 1e-5 * fdot0


def test_haptic_property_is_corrected_eq41():
    """M_q qddot = -(alpha^2 K_q K_sp A_p^2/(rho A Kbar^2)) qdot - (alpha K_q/(rho Kbar)) F_env + T_q."""
    eq = law().result("haptic")
    Mq, al, Kq, B, gv, Ap, rho, A, K, qd = names("M_q", "alpha", "K_q", "B", "gamma_v", "A_p",
                                                 "rho", "A", "Kbar_valve", "qdot")
    Fenv, Tq = sp.Symbol("F_env", real=True), sp.Symbol("T_q", real=True)
    assert equal(eq.lhs, Mq * sp.Symbol("qdot_dot", real=True))
    assert equal(eq.rhs, -(al ** 2 * Kq * B * gv * Ap ** 2 / (rho * A * K ** 2)) * qd
                 - al * Kq / (rho * K) * Fenv + Tq)


def test_sigma_breaks_the_gain_cycle():
    """sigma is explicit: it does not depend on lambda_E or Kbar (which depend on sigma)."""
    s = definition("sigma_valve")
    assert not {str(x) for x in s.free_symbols} & {"lambda_E", "Kbar_valve", "sigma_valve"}


def test_definitions_are_in_dependency_order():
    """Each definition uses only earlier definitions."""
    seen = set()
    defined = {d.symbol for d in law().definitions}
    for d in law().definitions:
        assert not (d.expr.free_symbols & defined) - seen, d.symbol
        seen.add(d.symbol)


def test_certificate_is_theorem4_composition():
    """The closed loop's certificate composes valve, controller (weight K_q/A), joystick (weight rho)."""
    cert = law().certificate
    assert law().certificate_holds is True
    assert cert.recheck()
    weights = {p.name: p.weight for p in cert.parts}
    Kq, A, rho = names("K_q", "A", "rho")
    assert equal(weights["controller"], Kq / A) and equal(weights["master joystick"], rho)


def test_certificate_supply_is_the_models_supply_rate():
    """The composite supply is s_total = rho T_q qdot - F_env xp_dot with F_env = A_p P_L."""
    cert = law().certificate
    rho, Mq, PL = names("rho", "M_q", "P_L")
    Tq, p = sp.Symbol("T_q", real=True), sp.Symbol("p_joystick", real=True)
    xv = sym("x_v")
    s = cert.supply.expr
    assert equal(sp.diff(s, Tq), rho * p / Mq)
    assert not s.has(sp.Symbol("F_env", real=True))
    assert s.has(PL) and s.has(xv)


def test_json_round_trip():
    """to_dict() is JSON and its expressions read back with sympify."""
    d = json.loads(json.dumps(law().to_dict()))
    assert d["certificate"]["holds"] is True
    fq = next(c for c in d["commands"] if c["name"] == "F_q")
    assert sp.sympify(fq["expr"]).free_symbols


def test_latex_has_every_command():
    """The LaTeX block lists both commands."""
    tex = law().to_latex()
    assert "F_{q}" in tex and "u &=" in tex


def test_model_without_control_is_refused():
    """A model without [control] steps gets a SynthesisError naming the file."""
    with pytest.raises(SynthesisError, match="rlc_circuit.toml: the model has no \\[control\\]"):
        synthesize(load_model("rlc_circuit"))


def _seed_text():
    from importlib import resources
    return resources.files("models").joinpath(f"{SEED}.toml").read_text()


def test_unset_command_port_is_refused():
    """Without the flywheel step the joystick motor is set by nothing: the error names it."""
    text = _seed_text().replace('steps = ["valve", "coordination", "implementation"]',
                                'steps = ["valve", "coordination"]')
    text = text[:text.index("[control.implementation]")]
    text = "\n".join(line for line in text.splitlines()
                     if not line.startswith(("M_f =", "f0 =", "gamma_c =", "lambda_0 =")))
    g = loads_model(text, source="cut.toml")
    with pytest.raises(SynthesisError, match="F_q"):
        synthesize(g)


def test_relative_degree_two_through_the_valve_is_refused():
    """An output two integrations from the spool (the joystick angle) cannot be set by the valve."""
    text = _seed_text().replace('output = "E"\ninputs = ["F_x"]', 'output = "q"\ninputs = ["F_x"]')
    g = loads_model(text, source="q.toml")
    with pytest.raises(SynthesisError, match="does not depend on the spool"):
        synthesize(g)


# -- the same steps on a machine that is not a seed -------------------------------------

@functools.cache
def wheel_law():
    """The handwheel / laminar servo valve / ram teleoperator (not a seed)."""
    return synthesize(load_model("handwheel_servo_ram"))


def test_non_seed_law_is_certified():
    """The non-seed machine gets a control law with a rechecked composite certificate."""
    L = wheel_law()
    assert L.certificate_holds is True and L.certificate.recheck()
    assert [c.name for c in L.commands] == ["tau_m", "push"]


def test_non_seed_coordination_law_imposes_first_order_error_dynamics():
    """With vbar = fdot and the static valve, d/dt err = -l_e err along the plant (checked here)."""
    L = wheel_law()
    s = {str(x): x for x in L.symbols_needed() | {d.symbol for d in L.definitions}
         | {st.symbol for st in L.states}}
    g = load_model("handwheel_servo_ram")
    p = {q.name: q.symbol for q in g.parameters}
    fv = next(d.expr for d in L.definitions if str(d.symbol) == "F_v")
    lam = next(d.expr for d in L.definitions if str(d.symbol) == "l_e")
    kbar = s["Kbar_servo"]
    x_s = (fv.xreplace({s["vbar"]: s["fdot"]}) - p["a_p"] * s["P"]) / (p["b_s"] * p["g_s"])
    rate = p["k"] * s["omega"] - kbar * x_s / p["A_c"]         # Q = Kbar x_s, A_c xdot = Q
    assert equal(rate, -lam * s["err"])


def test_non_seed_flow_gain_is_its_own_valve_law():
    """Kbar = K_v (1 - sigma P/P_s): the laminar edges' law, not the seed's square root."""
    L = wheel_law()
    kbar = next(d.expr for d in L.definitions if str(d.symbol) == "Kbar_servo")
    g = load_model("handwheel_servo_ram")
    p = {q.name: q.symbol for q in g.parameters}
    sig = next(d.symbol for d in L.definitions if str(d.symbol) == "sigma_servo")
    P = next(m.symbol for m in L.measured if str(m.symbol) == "P")
    assert equal(kbar, p["K_v"] * (1 - sig * P / p["P_s"]))


def test_contact_variant_is_certified_with_the_ball_as_a_part():
    """The tennis-ball file: the ball's spring is a certified part; its force enters the haptics."""
    L = synthesize(load_model("hydraulic_teleop_1dof_contact"))
    assert L.certificate_holds is True
    assert "storage ball" in {p.name for p in L.certificate.parts}
    haptic = L.result("haptic")
    k_env = next(p.symbol for p in load_model("hydraulic_teleop_1dof_contact").parameters
                 if p.name == "k_env")
    assert haptic.rhs.has(k_env)
