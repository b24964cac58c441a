"""The controller step function (codegen.controller): discretisation, guards, reference."""

import functools
import json
import math

import numpy as np
import pytest
import sympy

from bondgraph import load_model
from codegen import CodegenError, controller_function, reference_step
from synthesis import synthesize
from synthesis.control_law import (Command, ControlLaw, Definition, DerivativeEstimate,
                                   InternalState, Signal)

MODELS = ["hydraulic_teleop_1dof", "handwheel_servo_ram"]

#: Per model: (load-pressure signal, supply-pressure parameter, master velocity signal);
#: at P_L = ±P_s with the demanded flow of the same sign the flow gain K̄ is exactly 0.
SINGULAR_POINT = {"hydraulic_teleop_1dof": ("P_L", "P_s", "qdot"),
                  "handwheel_servo_ram": ("P", "P_s", "omega")}


@functools.cache
def law_of(model: str):
    return synthesize(load_model(model))


@functools.cache
def controller_of(model: str):
    return controller_function(law_of(model))


def _index(names, name):
    return [str(n) for n in names].index(name)


def _random_point(law, ctl, rng):
    y = [rng.uniform(lo, hi) for _, (lo, hi) in law.ranges]
    xc = list(ctl.initial_state)
    for i in range(len(law.states)):
        xc[i] *= rng.uniform(0.5, 2.0)
    return y, xc, list(ctl.nominal_parameters)


def _all_finite(step):
    return all(math.isfinite(v) for v in step.u + step.xc_next + step.fault)


def _relerr(a, b):
    return max((abs(x - y) / abs(y) if y else abs(x)) for x, y in zip(a, b))


@pytest.mark.parametrize("model", MODELS)
def test_signature_follows_the_law(model):
    """Inputs y, xc, p and outputs u, xc_next, fault have the law's sizes and order."""
    law, ctl = law_of(model), controller_of(model)
    f = ctl.function
    assert f.name() == f"{law.name}_step"
    assert f.name_in() == ["y", "xc", "p"] and f.name_out() == ["u", "xc_next", "fault"]
    assert [c.name for c in ctl.inputs] == [str(m.symbol) for m in law.measured]
    assert [c.name for c in ctl.outputs] == [c.name for c in law.commands]
    assert [n for n, _ in ctl.parameters] == [str(s) for s, _ in law.parameters]
    nx = len(law.states) + len(law.estimates) + 1
    assert f.size1_in(1) == nx == len(ctl.initial_state) and ctl.states[-1].name == "initialised"
    assert f.size1_out(2) == len(ctl.fault_names)


@pytest.mark.parametrize("model", MODELS)
def test_casadi_step_matches_reference(model):
    """The CasADi step agrees with the 50-digit sympy reference to 1e-10 at seeded points."""
    law, ctl = law_of(model), controller_of(model)
    rng = np.random.default_rng(1)
    for _ in range(10):
        y, xc, p = _random_point(law, ctl, rng)
        xc[-1] = 1.0
        got, want = ctl.step(y, xc, p), reference_step(law, y, xc, p)
        assert got.fault == want.fault == (0.0,) * len(ctl.faults)
        assert _relerr(got.u + got.xc_next, want.u + want.xc_next) <= 1e-10


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_vanishing_flow_gain_falls_back(model, sign):
    """P_L = ±P_s with the matching demanded-flow sign: division_by_zero, u = 0, state held."""
    law, ctl = law_of(model), controller_of(model)
    pressure, supply, velocity = SINGULAR_POINT[model]
    p = list(ctl.nominal_parameters)
    y = [0.0] * len(law.measured)
    y[_index([m.symbol for m in law.measured], pressure)] = \
        sign * p[_index([s for s, _ in law.parameters], supply)]
    y[_index([m.symbol for m in law.measured], velocity)] = sign * 0.5
    xc = list(ctl.initial_state[:-1]) + [1.0]
    for step in (ctl.step(y, xc, p), reference_step(law, y, xc, p)):
        assert "division_by_zero" in step.faults_set
        assert _all_finite(step)
        assert step.u == (0.0,) * len(law.commands) and step.xc_next == tuple(xc)


@pytest.mark.parametrize("model", MODELS)
def test_zero_flywheel_speed_is_finite_and_flagged(model):
    """ḟ = 0: the saturation v̄ keeps the commands finite; the flywheel is reported empty."""
    law, ctl = law_of(model), controller_of(model)
    rng = np.random.default_rng(2)
    y, xc, p = _random_point(law, ctl, rng)
    xc[0] = 0.0
    for step in (ctl.step(y, xc, p), reference_step(law, y, xc, p)):
        assert _all_finite(step)
        assert step.faults_set == ("flywheel_low",)
        assert step.xc_next[0] == 0.0 and any(u != 0.0 for u in step.u)


@pytest.mark.parametrize("model", MODELS)
def test_all_zero_inputs(model):
    """y = 0, xc = 0, p = 0: finite outputs, division_by_zero, zero commands, state held."""
    law, ctl = law_of(model), controller_of(model)
    y, xc, p = [0.0] * len(law.measured), [0.0] * len(ctl.states), [0.0] * len(law.parameters)
    for step in (ctl.step(y, xc, p), reference_step(law, y, xc, p)):
        assert _all_finite(step) and "division_by_zero" in step.faults_set
        assert step.u == (0.0,) * len(law.commands) and step.xc_next == tuple(xc)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("huge", [1e300, -1e300])
def test_huge_inputs_are_flagged_not_propagated(model, huge):
    """±1e300 measured signals and state: finite outputs, non_finite set, zero commands."""
    law, ctl = law_of(model), controller_of(model)
    p = list(ctl.nominal_parameters)
    y = [huge] * len(law.measured)
    for xc in (list(ctl.initial_state), [huge] * (len(ctl.states) - 1) + [1.0]):
        for step in (ctl.step(y, xc, p), reference_step(law, y, xc, p)):
            assert _all_finite(step) and "non_finite" in step.faults_set
            assert step.u == (0.0,) * len(law.commands) and step.xc_next == tuple(xc)


@pytest.mark.parametrize("model", MODELS)
def test_flywheel_update_conserves_energy(model):
    """½Mḟ'² − ½Mḟ² = T·ḟ·M·f̈ (the port power into the flywheel over one step)."""
    law, ctl = law_of(model), controller_of(model)
    y, xc, p = _random_point(law, ctl, np.random.default_rng(3))
    state = law.states[0]
    values = {m.symbol: sympy.Float(v, 50) for m, v in zip(law.measured, y)}
    values.update({s: sympy.Float(v, 50) for (s, _), v in zip(law.parameters, p)})
    values[state.symbol] = sympy.Float(xc[0], 50)
    rate = law.expanded(state.derivative).xreplace(values).evalf(50)
    inertia = state.inertia.xreplace(values).evalf(50)
    period, f = law.sample_period, sympy.Float(xc[0], 50)
    supplied = period * f * inertia * rate
    for step in (reference_step(law, y, xc, p), ctl.step(y, xc, p)):
        f_next = sympy.Float(step.xc_next[0], 50)
        gained = inertia * (f_next ** 2 - f ** 2) / 2
        assert abs(gained - supplied) <= 1e-12 * abs(inertia * f ** 2)
    assert supplied != 0


def _estimated_command(law, y, xc, rate):
    values = {m.symbol: v for m, v in zip(law.measured, y)}
    values.update({s: v for s, v in law.parameters})
    values.update({s.symbol: v for s, v in zip(law.states, xc)})
    values[law.estimates[0].symbol] = rate
    return [float(law.expanded(c.expr).xreplace(values).evalf(30)) for c in law.commands]


def _signal(law, y, xc):
    values = {m.symbol: v for m, v in zip(law.measured, y)}
    values.update({s: v for s, v in law.parameters})
    values.update({s.symbol: v for s, v in zip(law.states, xc)})
    return float(law.expanded(law.estimates[0].of).xreplace(values).evalf(30))


@pytest.mark.parametrize("model", MODELS)
def test_estimates_are_backward_differences(model):
    """First call: estimate 0, w stored; second call: estimate (w₂ − w₁)/T in the commands."""
    law, ctl = law_of(model), controller_of(model)
    rng = np.random.default_rng(4)
    y1, xc, p = _random_point(law, ctl, rng)
    y2 = [v * 1.02 for v in y1]
    first = ctl.step(y1, xc, p)
    w1 = _signal(law, y1, xc)
    assert first.xc_next[len(law.states)] == pytest.approx(w1, rel=1e-12)
    assert first.xc_next[-1] == 1.0
    assert first.u == pytest.approx(_estimated_command(law, y1, xc, 0.0), rel=1e-12)
    second = ctl.step(y2, first.xc_next, p)
    w2 = _signal(law, y2, first.xc_next)
    rate = (w2 - first.xc_next[len(law.states)]) / law.sample_period
    assert rate != 0.0
    assert second.u == pytest.approx(_estimated_command(law, y2, first.xc_next, rate),
                                     rel=1e-9)


x, k, z = sympy.symbols("x k z", real=True)


def _tiny_law(command, states=(), estimates=(), definitions=()):
    return ControlLaw(name="tiny", measured=(Signal(x, "m", "position"),),
                      definitions=tuple(definitions), states=tuple(states),
                      estimates=tuple(estimates), commands=(Command("F", command, "N"),),
                      parameters=((k, 2.0),), sample_period=0.01)


def test_integrator_is_forward_euler():
    """An integrator state advances by T times its law at the current values."""
    law = _tiny_law(k * z, states=(InternalState(z, -k * x + z, sympy.Integer(3)),))
    ctl = controller_function(law)
    step = ctl.step([0.5], [3.0, 0.0], [2.0])
    assert step.xc_next[0] == pytest.approx(3.0 + 0.01 * (-2.0 * 0.5 + 3.0), rel=1e-15)
    assert step.u == (6.0,)


@pytest.mark.parametrize("command,bad,flag", [
    (sympy.sqrt(x), -1.0, "negative_sqrt"),
    (x ** sympy.Rational(1, 3), -8.0, "negative_sqrt"),
    (sympy.log(x), 0.0, "log_domain"),
    (sympy.asin(x), 2.0, "inverse_trig_domain"),
    (k / x, 0.0, "division_by_zero"),
    (sympy.exp(1000 * x), 1.0, "non_finite"),
])
def test_generic_guards(command, bad, flag):
    """Each singular node found in the tree sets its named flag and zeroes the command."""
    law = _tiny_law(command)
    ctl = controller_function(law)
    assert flag in ctl.fault_names
    for step in (ctl.step([bad], ctl.initial_state, [2.0]),
                 reference_step(law, [bad], ctl.initial_state, [2.0])):
        assert step.faults_set == (flag,) and step.u == (0.0,) and _all_finite(step)
    assert ctl.step([0.5], ctl.initial_state, [2.0]).faults_set == ()


def test_guard_in_untaken_branch_is_inactive():
    """1/x inside a Piecewise branch that is not taken does not flag x = 0."""
    law = _tiny_law(sympy.Piecewise((1 / x, x > 0), (0, True)))
    step = controller_function(law).step([0.0], [0.0], [2.0])
    assert step.faults_set == () and step.u == (0.0,)
    assert controller_function(law).step([4.0], [0.0], [2.0]).u == (0.25,)


def test_provably_safe_sqrt_has_no_guard():
    """sqrt(Abs(x)) is nonnegative for every real x, so no negative_sqrt flag exists."""
    ctl = controller_function(_tiny_law(sympy.sqrt(sympy.Abs(x))))
    assert "negative_sqrt" not in ctl.fault_names


def test_sign_of_zero_is_zero():
    """CasADi's sign(0) = 0, as sympy's, in the step and in the reference."""
    law = _tiny_law(sympy.sign(x) + 1)
    assert controller_function(law).step([0.0], [0.0], [2.0]).u == (1.0,)
    assert reference_step(law, [0.0], [0.0], [2.0]).u == (1.0,)


def test_definition_using_an_estimate_of_a_measured_signal_is_a_backward_difference():
    """A definition may read the estimate of a measured signal: (x_k - x_{k-1})/T."""
    w = sympy.Symbol("w", real=True)
    law = _tiny_law(z, definitions=(Definition(z, 3 * w),),
                    estimates=(DerivativeEstimate(w, x),))
    ctl = controller_function(law)
    first = ctl.step([0.2], list(ctl.initial_state), list(ctl.nominal_parameters))
    second = ctl.step([0.5], list(first.xc_next), list(ctl.nominal_parameters))
    assert second.u[0] == pytest.approx(3 * (0.5 - 0.2) / law.sample_period)


def test_definition_using_an_estimate_of_itself_is_refused():
    """A definition reading the estimate of a signal it defines is a structural error."""
    w = sympy.Symbol("w", real=True)
    law = _tiny_law(z, definitions=(Definition(z, w + x),),
                    estimates=(DerivativeEstimate(w, z),))
    with pytest.raises(CodegenError, match="definition 'z' uses the estimate w"):
        controller_function(law)


def test_undeclared_symbol_is_refused():
    """A free symbol that is no signal, parameter, state or definition is named."""
    with pytest.raises(CodegenError, match="symbol 'z'"):
        controller_function(_tiny_law(x * z))


def test_reference_checks_lengths():
    """reference_step names the vector of the wrong length."""
    with pytest.raises(CodegenError, match="y has 2 entries; expected 1"):
        reference_step(_tiny_law(x), [1.0, 2.0], [0.0], [2.0])


@pytest.mark.parametrize("model", MODELS)
def test_describe_and_to_dict(model):
    """describe() names the function and units; to_dict() is JSON with the flop count."""
    ctl = controller_of(model)
    text = ctl.describe()
    assert ctl.function_name in text and "[Pa]" in text
    data = json.loads(json.dumps(ctl.to_dict()))
    assert data["flops"] == ctl.flops > 50 and data["faults"][0]["name"] == ctl.fault_names[0]
