"""Fault injection: the scenario key `faults`, how each fault is applied, the fault matrix doc."""

import dataclasses
import functools
import importlib.util

import casadi as ca
import numpy as np
import pytest
import sympy

from bondgraph import dump_model, load_model, loads_model
from codegen.errors import ScenarioError
from codegen.faults import (faulted_plant, read_faults, released_inputs, sensor_sources)
from codegen.plant import TIME, parameter_vector, plant_from_graph
from codegen.scenario import default_scenarios, read_scenario
from codegen.simulate import simulate
from conftest import ROOT

SEEDS = ("hydraulic_teleop_1dof", "hydraulic_teleop_1dof_contact", "pneumatic_teleop_1dof")

MSD_SCENARIOS = '''
[scenarios.push]
duration = 0.05
inputs = { F = "where(t < 0.02, 1, 0)" }
initial = { x = 0.01, q_K = 0.01 }

[scenarios.faulty]
duration = 0.05
initial = { x = 0.01, q_K = 0.01 }
faults = { dropout = { signal = "x", from = 0.01, to = 0.02 }, delay = { samples = 2 } }
default = false
'''


@functools.cache
def _msd():
    text = dump_model(load_model("mass_spring_damper")).replace(
        'role = "operator"', 'role = "command"') + MSD_SCENARIOS
    return loads_model(text, source="msd.toml")


def _p_law():
    y, xc, p = ca.SX.sym("y", 1), ca.SX.sym("xc", 0), ca.SX.sym("p", 1)
    return ca.Function("p_step", [y, xc, p], [-p[0] * y[0], xc, ca.SX(0)],
                       ["y", "xc", "p"], ["u", "xc_next", "fault"])


def _faults(graph, table, commands=None):
    plant = plant_from_graph(graph, commands=commands)
    return read_faults(table, graph=graph, plant=plant), plant


def test_default_false_is_left_out_of_a_full_run():
    """A scenario with default = false is not among the default scenarios."""
    assert default_scenarios(_msd()) == ("push",)


def test_unknown_fault_key_is_named():
    """An unknown key of faults raises, naming it."""
    g = load_model("mass_spring_damper")
    with pytest.raises(ScenarioError, match="faults.bogus"):
        _faults(g, {"bogus": 1}, commands=["F"])


def test_law_fault_needs_a_modulated_element():
    """A law limit on an element without a modulated law lists the valid elements."""
    g = load_model("hydraulic_teleop_1dof")
    with pytest.raises(ScenarioError, match="expected one of valve"):
        _faults(g, {"law": {"element": "spool", "saturation": 1.0}})


def test_law_signal_must_be_used_by_the_law():
    """A law limit's signal must be a symbol of the element's law."""
    g = load_model("hydraulic_teleop_1dof")
    with pytest.raises(ScenarioError, match="'q' is not used by the law of 'valve'"):
        _faults(g, {"law": {"element": "valve", "signal": "q", "stroke": 1e-3}})


def test_dropout_interval_must_be_ordered():
    """A dropout whose end is not after its start raises."""
    g = load_model("mass_spring_damper")
    with pytest.raises(ScenarioError, match="dropout.to"):
        _faults(g, {"dropout": {"signal": "x", "from": 1.0, "to": 0.5}}, commands=["F"])


def test_sensor_sources_compose_delay_and_dropout():
    """Delay shifts the source sample; a dropout holds the last delayed source."""
    g = load_model("mass_spring_damper")
    faults, _ = _faults(g, {"delay": {"samples": 2},
                            "dropout": {"signal": "x", "from": 0.004, "to": 0.006}},
                        commands=["F"])
    src = sensor_sources(faults, ("x",), samples=8, period=1e-3)[:, 0]
    assert src.tolist() == [0, 0, 0, 1, 1, 1, 4, 5]


def test_command_saturation_reaches_the_plant():
    """The plant's rhs with a saturated command equals the rhs at the saturation value."""
    g = load_model("mass_spring_damper")
    faults, plant = _faults(g, {"commands": {"F": {"saturation": 2.0, "deadband": 0.5}}},
                            commands=["F"])
    limited = faulted_plant(g, plant, faults)
    p = parameter_vector(plant)
    x = [0.0, 0.01, 0.01]
    f = np.asarray(limited.rhs(x, [10.0], [], p)).ravel()
    assert np.allclose(f, np.asarray(plant.rhs(x, [2.0], [], p)).ravel())     # clamped
    assert np.allclose(np.asarray(limited.rhs(x, [1.0], [], p)).ravel(),
                       np.asarray(plant.rhs(x, [0.5], [], p)).ravel())         # 1 - 0.5
    assert np.allclose(np.asarray(limited.rhs(x, [0.3], [], p)).ravel(),
                       np.asarray(plant.rhs(x, [0.0], [], p)).ravel())         # in the band


def test_valve_flow_saturation_limits_the_piston_speed():
    """A saturated valve law caps the piston velocity at Q_max/A_p."""
    g = load_model("hydraulic_teleop_1dof")
    faults, plant = _faults(g, {"law": {"element": "valve", "saturation": 4.0e-5}})
    limited = faulted_plant(g, plant, faults)
    p = parameter_vector(plant)
    x = np.zeros(len(plant.states))
    x[plant.states.index("x_v")] = 1.0e-3           # full stroke: 5e-4 m^3/s unlimited
    w = np.zeros(len(plant.exogenous))
    u = np.zeros(len(plant.commands))
    xp = plant.states.index("x_p")
    a_p = dict(zip(plant.parameters, p))["A_p"]
    assert float(np.asarray(limited.rhs(x, u, w, p))[xp, 0]) == pytest.approx(4.0e-5 / a_p)
    assert float(np.asarray(plant.rhs(x, u, w, p))[xp, 0]) > 10 * 4.0e-5 / a_p


def test_release_zeroes_the_operator_input_only():
    """After release the operator's input law is 0; before, unchanged; others untouched."""
    g = load_model("hydraulic_teleop_1dof")
    plant = plant_from_graph(g)
    s = read_scenario(g, "fault_release", plant)
    laws = released_inputs(g, s.inputs, s.faults.release)
    qdot = sympy.Symbol("qdot", real=True)
    late = laws["T_q"].xreplace({TIME: sympy.Float(2.5)})
    assert late == 0
    early = laws["T_q"].xreplace({TIME: sympy.Float(1.0)})
    assert sympy.simplify(early - s.inputs["T_q"].xreplace({TIME: sympy.Float(1.0)})) == 0
    assert laws["F_env"] == s.inputs["F_env"] and qdot not in laws["F_env"].free_symbols


def test_sensor_faults_reach_the_controller():
    """The controller receives the delayed and held sensor values, in the C loop."""
    run = simulate(_msd(), _p_law(), "faulty", controller_parameters=[400.0], xc0=[],
                   measured=["x"])
    x = run.column("x", "outputs")
    y = run.y[:, 0]
    assert y[5] == x[3] and y[0] == x[0] and y[1] == x[0]            # two samples late
    assert np.all(y[10:20] == x[7])                                  # held: source of k = 9
    assert y[20] == x[18]


def test_c_and_python_engines_agree_under_faults():
    """Both engines apply the same sensor faults (same trajectory)."""
    kw = dict(controller_parameters=[400.0], xc0=[], measured=["x"])
    c = simulate(_msd(), _p_law(), "faulty", **kw)
    py = simulate(_msd(), _p_law(), "faulty", engine="python", **kw)
    assert np.allclose(c.y, py.y, rtol=1e-12, atol=1e-15)
    assert np.allclose(c.x, py.x, rtol=1e-12, atol=1e-15)


def test_controller_state_fault_sets_the_initial_state():
    """controller_state replaces the named entry of xc0."""
    graph = load_model("hydraulic_teleop_1dof")
    plant = plant_from_graph(graph)
    s = read_scenario(graph, "fault_flywheel_low", plant)
    s = dataclasses.replace(s, duration=0.002)
    y, xc, p = ca.SX.sym("y", 6), ca.SX.sym("xc", 2), ca.SX.sym("p", 0)
    hold = ca.Function("hold", [y, xc, p], [ca.SX.zeros(2), xc, ca.SX(0)],
                       ["y", "xc", "p"], ["u", "xc_next", "fault"])
    run = simulate(graph, hold, s, controller_parameters=[], xc0=[1.0, 7.0],
                   controller_state_names=["fdot", "other"], engine="python", plant=plant)
    assert run.xc[0].tolist() == [0.05, 7.0]


@pytest.mark.parametrize("model", SEEDS)
def test_seed_fault_scenarios_read_and_are_not_default(model):
    """Every fault_* scenario of a seed reads, declares a fault or input change, and is opt-in."""
    g = load_model(model)
    plant = plant_from_graph(g)
    names = [n for n in g.scenarios if n.startswith("fault_")]
    assert len(names) >= 5
    for name in names:
        s = read_scenario(g, name, plant)
        assert s.default is False and name not in default_scenarios(g)


def _fault_matrix():
    spec = importlib.util.spec_from_file_location("fault_matrix",
                                                  ROOT / "examples" / "fault_matrix.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fault_matrix_doc_matches_cached_json():
    """docs/robustness.md's fault-matrix section is the rendering of examples/fault_matrix.json."""
    assert _fault_matrix().main(["--check"]) == 0


def test_fault_matrix_covers_every_fault_scenario():
    """The cached matrix has one row per fault scenario of each seed, each with a verdict."""
    import json

    data = json.loads((ROOT / "examples" / "fault_matrix.json").read_text())
    for block in data["models"]:
        g = load_model(block["model"])
        expected = {n for n in g.scenarios if n.startswith("fault_")}
        rows = {r["scenario"]: r for r in block["rows"]}
        assert expected <= set(rows)
        assert all(r["verdict"] in ("survived", "degraded", "failed") for r in rows.values())


def test_fault_matrix_commands_are_finite_and_flags_named():
    """In every cached fault run the commands stayed finite and each raised flag is a known one."""
    import json

    from codegen.controller import FAULTS

    data = json.loads((ROOT / "examples" / "fault_matrix.json").read_text())
    for block in data["models"]:
        for r in block["rows"]:
            assert r["stopped"] is None and r["finite_commands"], r["scenario"]
            assert set(r["flags"]) <= set(FAULTS), r["scenario"]
