"""Tests of codegen.plant: the RK4 plant step, measurement and parameters."""

import dataclasses
import functools
import math

import numpy as np
import pytest
import sympy

from bondgraph import assign_causality, derive_state_equations, load_model, loads_model
from codegen.errors import CodegenError
from codegen.plant import (TIME, parameter_vector, plant_from_graph, plant_measure, plant_step,
                           rk4_substep)

MSD = load_model("mass_spring_damper")
M, K, B = 2.0, 200.0, 4.0


@functools.cache
def msd_plant():
    """The mass-spring-damper plant, the force F exogenous (cached)."""
    return plant_from_graph(MSD)


def free_response(t, x0):
    """Analytic spring deflection of the damped mass released at rest from x0."""
    wn = math.sqrt(K / M)
    zeta = B / (2 * math.sqrt(K * M))
    wd = wn * math.sqrt(1 - zeta ** 2)
    return x0 * math.exp(-zeta * wn * t) * (math.cos(wd * t)
                                            + zeta * wn / wd * math.sin(wd * t))


def numpy_rk4(f, x, t0, t1, n):
    """Classical RK4 with n steps of a numpy right-hand side f(t, x)."""
    h = (t1 - t0) / n
    t = t0
    for _ in range(n):
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return x


def test_split_of_inputs_follows_port_roles():
    """Commands are the command ports' sources; every other input is exogenous."""
    graph = load_model("handwheel_servo_ram")
    plant = plant_from_graph(graph)
    assert plant.commands == ("tau_m", "push")
    assert plant.exogenous == ("tau_h", "load")


def test_rk4_step_matches_analytic_free_response():
    """100 control periods of the RK4 plant follow the analytic damped oscillation."""
    plant = msd_plant()
    step = plant_step(plant, period=1e-3, substeps=10)
    p = parameter_vector(plant)
    x = np.array([0.0, 0.01, 0.01])
    for k in range(100):
        x = np.asarray(step(x, [], [0.0], k * 1e-3, p)[0]).reshape(-1)
    assert abs(x[1] - free_response(0.1, 0.01)) < 1e-10


def test_held_exogenous_input_is_constant_over_the_period():
    """An exogenous input without a law is its held w: a constant force gives the analytic step."""
    plant = msd_plant()
    x = np.asarray(plant_step(plant, period=0.01, substeps=100)(
        [0.0, 0.0, 0.0], [], [2.0], 0.0, parameter_vector(plant))[0]).ravel()
    # static deflection F/k = 1 cm, released from 0: x = 0.01 * (1 - free response/0.01)
    assert abs(x[1] - (0.01 - free_response(0.01, 0.01))) < 1e-12


def test_exogenous_law_acts_in_every_rk4_stage():
    """A contact spring F = -k_w*max(x - x_w, 0) in the plant matches a numpy RK4 of it."""
    plant = msd_plant()
    x_sym = plant.symbol("x")
    law = {"F": -5000 * sympy.Max(x_sym - 0.004, 0) + sympy.sin(20 * TIME)}
    step = plant_step(plant, period=1e-3, substeps=10, exogenous=law)
    p = parameter_vector(plant)

    def f(t, x):
        force = -5000 * max(x[2] - 0.004, 0.0) + math.sin(20 * t)
        return np.array([force - B * x[0] / M - K * x[1], x[0] / M, x[0] / M])

    x_ca = np.array([0.0, 0.01, 0.01])
    x_np = x_ca.copy()
    for k in range(50):
        x_ca = np.asarray(step(x_ca, [], [0.0], k * 1e-3, p)[0]).reshape(-1)
        x_np = numpy_rk4(f, x_np, k * 1e-3, (k + 1) * 1e-3, 10)
    assert np.max(np.abs(x_ca - x_np)) < 1e-12


def test_rk4_converges_at_fourth_order():
    """Halving the RK4 step cuts the error against a fine-step solution about 16 times."""
    plant = msd_plant()
    p = parameter_vector(plant)
    x0 = np.array([0.0, 0.01, 0.01])
    errors = []
    for n in (2, 4):
        x = np.asarray(plant_step(plant, period=0.02, substeps=n)(x0, [], [0.0], 0.0, p)[0]).ravel()
        errors.append(abs(x[1] - free_response(0.02, 0.01)))
    assert 12 < errors[0] / errors[1] < 20


def test_quadrature_integrates_an_output():
    """The integral of the output x over a period equals the integral of the analytic x(t)."""
    plant = msd_plant()
    step = plant_step(plant, period=0.01, substeps=100, integrals=["x"])
    x1, q = step([0.0, 0.01, 0.01], [], [0.0], 0.0, parameter_vector(plant))
    ts = np.linspace(0.0, 0.01, 20001)
    exact = np.trapezoid([free_response(t, 0.01) for t in ts], ts)
    assert abs(float(q[0]) - exact) < 1e-10


def test_measure_gives_outputs_and_exogenous_inputs():
    """The measurement returns the declared outputs and the exogenous law's value."""
    graph = load_model("handwheel_servo_ram")
    plant = plant_from_graph(graph)
    law = {"load": sympy.Integer(500) + TIME}
    measure = plant_measure(plant, exogenous=law)
    x = np.array([0.001, 0.1, 0.0, 1e-4, 0.002])
    y, w = measure(x, [0.0, 0.0], [7.0, 0.0], 0.5, parameter_vector(plant))
    y = dict(zip(plant.outputs, np.asarray(y).ravel()))
    assert y["P"] == pytest.approx(500.5 / 5.0e-4, rel=1e-14)
    assert y["err"] == pytest.approx(0.02 * 0.1 - 0.002, rel=1e-14)
    assert np.asarray(w).ravel().tolist() == [7.0, 500.5]          # tau_h held, load law


def test_mismatch_rederives_derived_parameters():
    """A plant-only value of m_s changes m_s and the derived g_s = b_s/(4 m_s)."""
    graph = load_model("handwheel_servo_ram")
    plant = plant_from_graph(graph)
    p = dict(zip(plant.parameters, parameter_vector(plant, graph, {"m_s": 0.04})))
    assert p["m_s"] == 0.04
    assert p["g_s"] == pytest.approx(0.6 / (4 * 0.04), rel=1e-15)


def test_implicit_equations_are_refused_naming_the_model():
    """An implicit form raises CodegenError naming the model."""
    eqs = derive_state_equations(MSD, assign_causality(MSD))
    implicit = dataclasses.replace(eqs, form="implicit", loop_variables=(sympy.Symbol("e_1"),))
    with pytest.raises(CodegenError, match="mass_spring_damper.*implicit"):
        plant_from_graph(MSD, equations=implicit)


def test_unknown_command_is_refused():
    """A command that is not an input of the equations is refused, listing the inputs."""
    with pytest.raises(CodegenError, match="nothing are not inputs.*the inputs are F"):
        plant_from_graph(MSD, commands=["nothing"])


def test_parameter_without_value_is_refused():
    """A parameter the equations use without a value is named in the error."""
    text = TEXT_SYMBOLIC
    with pytest.raises(CodegenError, match="parameter.*'?m'?.*no numeric value"):
        plant_from_graph(loads_model(text))


def test_rk4_substep_has_named_interface():
    """The single RK4 step takes (xa, u, w, t, p, h) and returns xa_next."""
    f = rk4_substep(msd_plant(), integrals=["x"])
    assert f.name_in() == ["xa", "u", "w", "t", "p", "h"]
    assert f.size1_in(0) == 4 and f.name_out() == ["xa_next"]


TEXT_SYMBOLIC = '''
[model]
name = "symbolic_mass"

[parameters]
m = { unit = "kg", assume = ["positive"] }

[elements.F]
kind = "Se"

[elements.J]
kind = "1"

[elements.M]
kind = "I"
flow = "p_M/m"

[[bonds]]
from = "F"
to = "J"

[[bonds]]
from = "J"
to = "M"

[ports.hand]
element = "F"
role = "operator"

[outputs]
v = "p_M/m"
'''
