"""The runtime passivity observer in the generated controller step (codegen.monitor)."""

import dataclasses
import functools

import numpy as np
import pytest
import sympy

from bondgraph import assign_causality, derive_state_equations, load_model
from bondgraph.parameters import parameter_values
from codegen.closed_loop import audit_storage
from codegen.controller import controller_function
from codegen.errors import CodegenError
from codegen.metrics import compute_metrics
from codegen.monitor import FLAG, passivity_observer, supply_in_measured
from codegen.plant import parameter_vector, plant_from_graph
from codegen.scenario import read_scenario
from codegen.simulate import simulate
from synthesis import synthesize

MODEL = "hydraulic_teleop_1dof"


@functools.cache
def _seed():
    graph = load_model(MODEL)
    law = synthesize(graph)
    storage = audit_storage(law, graph)
    observer = passivity_observer(law, graph, storage=storage)
    return graph, law, storage, observer, plant_from_graph(graph)


@functools.cache
def _controller(monitored: bool):
    _, law, _, observer, _ = _seed()
    return controller_function(law, monitor=observer if monitored else None)


@functools.cache
def _run(scenario: str, duration: float, monitored: bool = True):
    graph, law, _, _, plant = _seed()
    ctl = _controller(monitored)
    s = dataclasses.replace(read_scenario(graph, scenario, plant), duration=duration)
    return simulate(graph, ctl.function, s, controller_parameters=ctl.nominal_parameters,
                    xc0=ctl.initial_state, controller_state_names=[c.name for c in ctl.states],
                    fault_names=ctl.fault_names, plant=plant)


def _symbols(*names):
    return [sympy.Symbol(n, real=True) for n in names]


def test_supply_solves_the_unmeasured_hand_torque():
    """The hand torque comes from the joystick's state equation: T_q = M_q*d(qdot)/dt - F_q."""
    graph = load_model(MODEL)
    eqs = derive_state_equations(graph, assign_causality(graph))
    names = [o.name for o in eqs.outputs]
    measured = graph.control["measured"]
    rate, rates = supply_in_measured(eqs, eqs.output_map[names.index("s_total")], measured,
                                     ["F_q", "u"])
    qdot, d_qdot, f_q, p_l, x_v = _symbols("qdot", "d_qdot", "F_q", "P_L", "x_v")
    k_q, p_s, a_p, m_q, rho = (next(s for s in eqs.parameters if s.name == n)
                               for n in ("K_q", "P_s", "A_p", "M_q", "rho"))
    q_l = sympy.Piecewise((k_q * x_v * sympy.sqrt(sympy.Abs(1 - sympy.sign(x_v) * p_l / p_s)),
                           sympy.sign(x_v) * p_l < p_s),
                          (-k_q * x_v * sympy.sqrt(sympy.Abs(sympy.sign(x_v) * p_l / p_s - 1)),
                           True))
    by_name = {s.name: s for s in rate.free_symbols}
    expected = (rho * (m_q * d_qdot - f_q) * qdot - p_l * q_l).xreplace(
        {s: by_name[s.name] for s in (qdot, d_qdot, f_q, p_l, x_v)})
    assert rates == ("qdot",)
    points = [(0.3, 2.0, 0.01, 1e6, 1e-4), (-0.2, -5.0, -0.02, -3e6, -2e-4)]
    for point in points:
        values = dict(zip([by_name[n] for n in ("qdot", "d_qdot", "F_q", "P_L", "x_v")],
                          map(sympy.Float, point)))
        values.update({s: sympy.Float(v) for s, v in
                       ((k_q, 0.498), (p_s, 10.3e6), (a_p, 6.5e-4), (m_q, 2e-3), (rho, 4e4))})
        assert sympy.simplify((rate - expected).xreplace(values)) == 0


def test_unmeasurable_supply_is_refused_by_name():
    """A supply that needs an unmeasured state (the ball's compression) raises, naming it."""
    graph = load_model("hydraulic_teleop_1dof_contact")
    eqs = derive_state_equations(graph, assign_causality(graph))
    supply = eqs.output_map[[o.name for o in eqs.outputs].index("s_total")]
    with pytest.raises(CodegenError, match="uses q_ball"):
        supply_in_measured(eqs, supply, graph.control["measured"], ["F_q", "u"])


def test_observer_is_off_by_default():
    """Without monitor= the step has no observer state or flag."""
    ctl = _controller(False)
    assert FLAG not in ctl.fault_names
    assert "observed_energy" not in [s.name for s in ctl.states]


def test_observer_adds_states_and_the_last_flag():
    """With the observer, xc ends with its states and fault with passivity_observer."""
    ctl, plain = _controller(True), _controller(False)
    _, _, _, observer, _ = _seed()
    assert ctl.fault_names == plain.fault_names + (FLAG,)
    assert [s.name for s in ctl.states] == [s.name for s in plain.states] + list(
        observer.state_names)
    assert ctl.states[-1].unit == "J"


def test_observer_does_not_change_the_commands():
    """The monitored controller commands exactly what the plain one does."""
    a, b = _run("free", 1.0, True), _run("free", 1.0, False)
    assert np.array_equal(a.u, b.u)


def test_observer_starts_at_the_certified_storage():
    """E(0) is the certified storage at the first sample, as the passivity audit's W(0)."""
    graph, _, storage, _, plant = _seed()
    run = _run("free", 1.0)
    values = dict(zip(plant.parameters, parameter_vector(plant)))
    m = compute_metrics(run, supply="s_total", storage=storage, parameters=values)
    assert run.column("observed_energy", "xc")[1] == pytest.approx(m.storage_initial, rel=1e-9)


def test_observer_energy_is_the_sum_of_the_logged_supply():
    """E_k - E_1 equals an independent numpy sum of T*s over the logged y and u."""
    graph, law, _, _, _ = _seed()
    run = _run("free", 1.0)
    v = parameter_values(graph)
    y = {n: run.y[:, i] for i, n in enumerate(run.names["y"])}
    f_q = run.column("F_q", "u")
    T = run.period
    mid = {n: (c[1:] + c[:-1]) / 2 for n, c in y.items()}
    d_qdot = np.diff(y["qdot"]) / T
    x_v, p_l = mid["x_v"], mid["P_L"]
    s = np.sign(x_v)
    q_l = np.where(s * p_l < v["P_s"], v["K_q"] * x_v * np.sqrt(np.abs(1 - s * p_l / v["P_s"])),
                   -v["K_q"] * x_v * np.sqrt(np.abs(s * p_l / v["P_s"] - 1)))
    t_q = v["M_q"] * d_qdot - f_q[:-1]
    supply = v["rho"] * t_q * mid["qdot"] - p_l * q_l
    energy = run.column("observed_energy", "xc")          # row k: E after step k-1
    expected = energy[1] + np.cumsum(T * supply)[:-1]
    assert np.allclose(energy[2:], expected, rtol=1e-9, atol=1e-9 * abs(energy[1]))


def test_observer_tracks_the_passivity_audit():
    """The observer's E stays within 0.1% of the simulation's audit W(0) + ∫s dt (RK4)."""
    _, _, storage, _, plant = _seed()
    run = _run("free", 4.0)
    s_int = run.column("int_s_total", "integrals")
    energy = run.column("observed_energy", "xc")
    audit = energy[1] + s_int
    assert np.max(np.abs(energy[2:] - audit[1:-1])) < 1e-3 * energy[1]


def test_observer_does_not_trip_in_the_nominal_run():
    """The nominal free-motion run never raises passivity_observer."""
    run = _run("free", 4.0)
    assert not np.any(run.column(FLAG, "fault"))


@pytest.mark.slow
def test_observer_trips_when_energy_is_drained():
    """With the joystick sensors dropped out the loop turns active: audit < 0 and the flag trips."""
    graph, _, storage, _, plant = _seed()
    run = _run("fault_dropout", 4.0)
    flag = run.column(FLAG, "fault")
    energy = run.column("observed_energy", "xc")
    values = dict(zip(plant.parameters, parameter_vector(plant)))
    m = compute_metrics(run, supply="s_total", storage=storage, parameters=values)
    assert m.audit_min < 0                      # the independent audit agrees: not passive
    assert np.any(flag)
    assert dict(m.fault_flags)[FLAG] == int(np.count_nonzero(flag))    # reported by name
    first = int(np.argmax(flag))
    assert energy[first + 1] < 0 <= energy[first]   # raised on the step E went below 0


@pytest.mark.slow
@pytest.mark.parametrize("scenario", [n for n in load_model(MODEL).scenarios
                                      if n.startswith("fault_")])
def test_fault_scenarios_never_command_nan(scenario):
    """In every fault scenario the commands are finite and the flags are named and reported."""
    run = _run(scenario, 2.0)
    assert np.all(np.isfinite(run.u))
    assert run.names["fault"] == _controller(True).fault_names
    assert set(np.unique(run.fault)) <= {0.0, 1.0}
