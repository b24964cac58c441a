"""Tests of the closed-loop simulation: scenarios, the C and Python loops, metrics, files, CLI."""

import argparse
import dataclasses
import functools
import json
import math
import shutil

import casadi as ca
import numpy as np
import pytest
import sympy

from bondgraph import loads_model
from bondsynth import cmd_simulate
from codegen.errors import CodegenError, ScenarioError
from codegen.metrics import agreement, compute_metrics, storage_values
from codegen.plant import parameter_vector, plant_from_graph, plant_step
from codegen.scenario import default_scenarios, read_scenario
from codegen.simulate import compile_controller, simulate

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

M, K, B = 2.0, 200.0, 4.0

PUSHED_MASS = '''
[model]
name = "pushed_mass"
description = "a mass on a spring and a damper, pushed by a hand and an actuator"

[parameters]
m = { value = 2.0, unit = "kg", assume = ["positive"] }
k = { value = 200.0, unit = "N/m", assume = ["positive"] }
b = { value = 4.0, unit = "N*s/m", assume = ["nonnegative"] }
x_w = { value = 0.004, unit = "m" }
k_w = { value = 5000.0, unit = "N/m", assume = ["positive"] }

[elements.F_h]
kind = "Se"

[elements.F_c]
kind = "Se"

[elements.v_mass]
kind = "1"

[elements.M]
kind = "I"
energy = "p_M**2/(2*m)"

[elements.K]
kind = "C"
effort = "k*q_K"

[elements.D]
kind = "R"
effort = "b*f"

[elements.x]
kind = "Df"
at = "v_mass"
integrate = true

[[bonds]]
from = "F_h"
to = "v_mass"

[[bonds]]
from = "F_c"
to = "v_mass"

[[bonds]]
from = "v_mass"
to = "M"

[[bonds]]
from = "v_mass"
to = "K"

[[bonds]]
from = "v_mass"
to = "D"

[ports.hand]
element = "F_h"
role = "operator"

[ports.actuator]
element = "F_c"
role = "command"

[outputs]
x = { expr = "x", unit = "m" }
v = { expr = "p_M/m", unit = "m/s" }
s = { expr = "(F_h + F_c)*p_M/m", unit = "W", description = "supply rate" }

[control]
sample_rate = 1000.0
measured = ["x", "v"]
supply = "s"

[scenarios.release]
description = "released from 1 cm"
duration = 1.0
settle = 0.5
initial = { x = 0.01, q_K = 0.01 }

[scenarios.push]
duration = 1.0
inputs = { F_h = "0.5*sin(10*t) + 0.2*where(t < 0.3, 1, 0)" }

[scenarios.short]
duration = 0.2
inputs = { F_h = "-k_w*max(x - x_w, 0) + 0.3*sin(7*t)" }
initial = { x = 0.01, q_K = 0.01 }

[scenarios.noisy]
duration = 1.0
seed = 5
initial = { x = 0.01, q_K = 0.01 }
noise = { x = 1.0e-4 }
quantisation = { v = 1.0e-3 }

[scenarios.stiff]
duration = 0.3
initial = { x = 0.01, q_K = 0.01 }
mismatch = { k = 800.0 }
'''


@functools.cache
def graph():
    """The pushed mass with its scenarios (cached)."""
    return loads_model(PUSHED_MASS)


@functools.cache
def plant():
    """The pushed mass's plant (cached)."""
    return plant_from_graph(graph())


def law(name, u, xc_next, ny=2, nxc=0, npar=2):
    """A controller Function (y, xc, p) -> (u, xc_next, fault) from a builder of SX."""
    y, xc, p = ca.SX.sym("y", ny), ca.SX.sym("xc", nxc), ca.SX.sym("p", npar)
    return ca.Function(name, [y, xc, p], [u(y, xc, p), xc_next(y, xc, p), ca.SX(0)],
                       ["y", "xc", "p"], ["u", "xc_next", "fault"])


@functools.cache
def pd():
    """u = -kp*x - kd*v."""
    return law("pd_step", lambda y, xc, p: -p[0] * y[0] - p[1] * y[1], lambda y, xc, p: xc)


@functools.cache
def counter():
    """u = xc, xc_next = xc + 1: the command steps by 1 N every period."""
    return law("count_step", lambda y, xc, p: xc[0], lambda y, xc, p: xc + 1, nxc=1, npar=0)


@functools.cache
def zero():
    """u = 0."""
    return law("zero_step", lambda y, xc, p: ca.SX(0), lambda y, xc, p: xc, npar=0)


BUILD = {}


@pytest.fixture(scope="module", autouse=True)
def build_dir(tmp_path_factory):
    """One build folder for the module, so unchanged generated code is compiled once."""
    BUILD["dir"] = tmp_path_factory.mktemp("simulation-build")
    yield BUILD["dir"]
    BUILD.clear()


def run(controller, scenario, p=(400.0, 40.0), xc0=(), **kwargs):
    """Simulate the pushed mass (C code built in the module's build folder)."""
    kwargs.setdefault("build_dir", BUILD.get("dir"))
    return simulate(graph(), controller, scenario, controller_parameters=list(p), xc0=list(xc0),
                    plant=plant(), **kwargs)


def test_default_scenarios_are_in_file_order():
    """default_scenarios lists every scenario in file order."""
    assert default_scenarios(graph()) == ("release", "push", "short", "noisy", "stiff")


@needs_gcc
def test_pd_controlled_mass_converges():
    """A PD force brings the released mass to rest at 0 (C loop)."""
    traj = run(pd(), "release")
    assert abs(traj.column("x")[-1]) < 1e-6          # 1e-4 of the initial 1 cm
    assert compute_metrics(traj, error="x", settle=0.5).settling_time < 0.5


@needs_gcc
def test_metrics_of_several_error_outputs_give_each_axis_and_the_worst(tmp_path):
    """Two error outputs (x, v): per-axis metrics equal the single-output ones; the summary is the worst."""
    from codegen.plots import plot_error
    traj = run(pd(), "release")
    one = {n: compute_metrics(traj, error=n, settle=0.2) for n in ("x", "v")}
    both = compute_metrics(traj, error=("x", "v"), settle=0.2)
    axes = dict(both.error_axes)
    for n, m in one.items():
        assert axes[n] == {"initial": m.error_initial, "max": m.error_max, "rms": m.error_rms,
                           "settling_time": m.settling_time, "fall_time": m.fall_time}
    assert both.error_output == "x, v"
    assert both.error_max == max(m.error_max for m in one.values())
    assert both.error_rms == max(m.error_rms for m in one.values())
    assert both.error_initial == one["x"].error_initial      # |x(0)| = 1 cm, v(0) = 0
    assert both.to_dict()["error_axes"]["v"]["max"] == one["v"].error_max
    assert "error v" in both.describe()
    assert plot_error(traj, ("x", "v"), tmp_path / "e.png").stat().st_size > 0


@needs_gcc
def test_c_and_python_loops_agree():
    """The compiled loop and the Python loop give the same trajectory."""
    a = run(pd(), "short", engine="c")
    b = run(pd(), "short", engine="python")
    for key in ("x", "y", "u", "w", "outputs", "integrals"):
        assert np.max(np.abs(getattr(a, key) - getattr(b, key))) <= 1e-12 * (
            1 + np.max(np.abs(getattr(b, key))))


@needs_gcc
def test_command_is_held_over_each_period():
    """Each period the plant integrates exactly the command computed at its start (ZOH)."""
    traj = run(counter(), "release", p=(), xc0=(0.0,))
    assert traj.u[:5, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
    step = plant_step(plant(), period=1e-3, substeps=10)
    pv = parameter_vector(plant())
    for k in (0, 1, 7, 300):
        x_next = np.asarray(step(traj.x[k], traj.u[k], traj.w[k], traj.t[k], pv)[0]).ravel()
        assert np.max(np.abs(x_next - traj.x[k + 1])) < 1e-15 + 1e-12 * np.max(np.abs(x_next))


@needs_gcc
def test_compiled_controller_runs_like_its_function(tmp_path):
    """A CompiledFunction controller gives the same run as the casadi.Function it came from."""
    from_function = run(pd(), "push")
    from_library = run(compile_controller(pd(), tmp_path), "push")
    assert np.array_equal(from_function.x, from_library.x)


@needs_gcc
def test_noise_is_seeded_and_reproducible():
    """Two runs of a noisy scenario measure exactly the same signals."""
    a = run(pd(), "noisy")
    b = run(pd(), "noisy")
    assert np.array_equal(a.y, b.y)


@needs_gcc
def test_noise_has_the_declared_deviation():
    """The measured x differs from the true x by noise of the declared standard deviation."""
    traj = run(pd(), "noisy")
    deviation = np.std(traj.y[:, 0] - traj.column("x", "outputs"))
    assert 0.9e-4 < deviation < 1.1e-4


@needs_gcc
def test_another_seed_gives_other_noise():
    """Changing the seed changes the noise."""
    scenario = read_scenario(graph(), "noisy", plant())
    other = dataclasses.replace(scenario, seed=6)
    assert not np.array_equal(run(pd(), scenario).y, run(pd(), other).y)


@needs_gcc
def test_quantisation_rounds_to_the_resolution():
    """A quantised measurement is a multiple of its resolution."""
    v = run(pd(), "noisy").y[:, 1]
    assert np.max(np.abs(v / 1e-3 - np.round(v / 1e-3))) < 1e-9


@needs_gcc
def test_mismatch_changes_the_plant_only():
    """With k = 800 N/m in the plant, the free response has the stiffer plant's frequency."""
    traj = run(zero(), "stiff", p=())
    wn, zeta = math.sqrt(800.0 / M), B / (2 * math.sqrt(800.0 * M))
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = traj.t
    exact = 0.01 * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    assert np.max(np.abs(traj.column("q_K", "x") - exact)) < 1e-9


@needs_gcc
def test_passivity_audit_of_passive_plant_stays_nonnegative():
    """With zero control the audit min S(t) + W(0) and the dissipated energy stay >= 0."""
    traj = run(zero(), "push", p=())
    storage = sympy.Symbol("p_M") ** 2 / (2 * sympy.Symbol("m")) \
        + sympy.Symbol("k") * sympy.Symbol("q_K") ** 2 / 2
    m = compute_metrics(traj, supply="s", storage=storage, parameters={"m": M, "k": K})
    scale = max(abs(m.supplied_energy), m.storage_final, 1e-12)
    assert m.integration == "rk4"
    assert m.audit_min >= -1e-9 * scale
    assert m.dissipated_min >= -1e-9 * scale


@needs_gcc
def test_dissipated_energy_is_the_damper_loss():
    """D(T) = S - (W(T) - W(0)) equals the integral of b v² over the run."""
    traj = run(zero(), "push", p=())
    storage = sympy.Symbol("p_M") ** 2 / (2 * sympy.Symbol("m")) \
        + sympy.Symbol("k") * sympy.Symbol("q_K") ** 2 / 2
    m = compute_metrics(traj, supply="s", storage=storage, parameters={"m": M, "k": K})
    v = traj.column("v")
    loss = np.trapezoid(B * v ** 2, traj.t)
    assert m.dissipated_energy == pytest.approx(loss, rel=1e-4)


@needs_gcc
def test_agreement_of_the_command_with_its_law():
    """The recorded command matches -kp*x - kd*v exactly, and 'where' selects samples."""
    traj = run(pd(), "release")
    x, v = sympy.symbols("x v")
    full = agreement(traj, "F_c", -400 * x - 40 * v)
    assert full.samples == len(traj.t) and full.rms_relative < 1e-12
    positive = agreement(traj, "F_c", -400 * x - 40 * v, where=x > 0)
    assert positive.samples == int(np.count_nonzero(traj.column("x") > 0))


def test_storage_with_unknown_symbol_is_refused():
    """A storage symbol that is no signal or parameter of the run is named."""
    traj = run(zero(), "short", p=(), engine="python")
    with pytest.raises(CodegenError, match="'zeta'"):
        storage_values(traj, sympy.Symbol("zeta") ** 2, {})


def _broken(table):
    return loads_model(PUSHED_MASS + "\n[scenarios.bad]\n" + table)


@pytest.mark.parametrize("table, key", [
    ('duration = 1.0\ninputs = { F_z = "1" }\n', "inputs.F_z"),
    ('duration = 1.0\ninputs = { F_h = "2*" }\n', "inputs.F_h"),
    ('duration = 1.0\ninputs = { F_h = "sqrt(q_Z)" }\n', "inputs.F_h"),
    ('duration = 1.0\ninitial = { q_Z = 0.1 }\n', "initial.q_Z"),
    ('duration = 1.0\ninputs = { F_c = "1" }\n', "inputs.F_c"),
    ('duration = -1.0\n', "duration"),
    ('durations = 1.0\n', "durations"),
    ('duration = 1.0\nmismatch = { k_Z = 1.0 }\n', "mismatch.k_Z"),
    ('duration = 1.0\ninputs = { F_h = "s" }\n', "inputs.F_h"),
])
def test_scenario_errors_name_scenario_and_key(table, key):
    """A bad scenario entry raises ScenarioError naming the file's scenario and the key."""
    with pytest.raises(ScenarioError, match=f"scenario 'bad', key '{key}'") as info:
        read_scenario(_broken(table), "bad", plant())
    assert info.value.key == key and info.value.scenario == "bad"


def test_unknown_scenario_lists_the_declared_ones():
    """Asking for a scenario the model lacks lists the ones it has."""
    with pytest.raises(ScenarioError, match="release, push"):
        read_scenario(graph(), "nowhere", plant())


def test_noise_on_unmeasured_signal_is_refused():
    """Sensor noise on a signal the controller does not measure names the key."""
    with pytest.raises(ScenarioError, match="noise.s"):
        run(pd(), read_scenario(_broken('duration = 1.0\nnoise = { s = 1.0 }\n'), "bad",
                                plant()), engine="python")


def test_plant_rate_must_be_a_multiple_of_the_control_rate():
    """A plant rate that is not an integer multiple of 1 kHz is refused."""
    bad = read_scenario(_broken('duration = 1.0\nplant_rate = 2500.0\n'), "bad", plant())
    with pytest.raises(ScenarioError, match="plant_rate"):
        run(pd(), bad, engine="python")


def test_controller_size_mismatch_is_refused():
    """A controller measuring a different number of signals than declared is refused."""
    one = law("one_step", lambda y, xc, p: -y[0], lambda y, xc, p: xc, ny=1, npar=0)
    with pytest.raises(CodegenError, match="2 measured signals"):
        run(one, "short", p=(), engine="python")


@needs_gcc
def test_diverging_loop_reports_the_time():
    """An unstable loop stops with an error naming the time at which the state blew up."""
    with pytest.raises(CodegenError, match=r"non-finite.*t = "):
        run(pd(), "release", p=(-1e12, 0.0))


@needs_gcc
def test_generated_loop_allocates_no_memory():
    """The generated plant and loop source calls no malloc/calloc/realloc/free."""
    from codegen.cbuild import dynamic_memory_calls

    run(pd(), "short")
    sources = list(BUILD["dir"].glob("bs_pushed_mass_*.c"))
    assert sources
    for source in sources:
        text = source.read_text()
        assert "_simulate(" in text and dynamic_memory_calls(text) == ()


@needs_gcc
def test_progress_is_reported_in_tenths():
    """The progress callback is called ten times, ending at 1."""
    seen = []
    run(pd(), "release", progress=seen.append)
    assert len(seen) == 10 and seen[-1] == 1.0 and seen == sorted(seen)


@needs_gcc
def test_real_time_factor_is_reported():
    """The run reports a positive real-time factor (no timing assertion)."""
    traj = run(pd(), "release")
    assert traj.real_time_factor > 0 and "real-time factor" in traj.describe()


def factory(g):
    """The PD controller as a controller setup of the CLI hook."""
    storage = sympy.Symbol("p_M") ** 2 / (2 * sympy.Symbol("m")) \
        + sympy.Symbol("k") * sympy.Symbol("q_K") ** 2 / 2
    return cmd_simulate.ControllerSetup(controller=pd(), xc0=[], parameters=[400.0, 40.0],
                                        storage=storage, error="x")


def _write_model(tmp_path):
    path = tmp_path / "pushed_mass.toml"
    path.write_text(PUSHED_MASS, encoding="utf-8")
    return path


@needs_gcc
def test_files_are_written_without_temporaries(tmp_path):
    """metrics.json, the CSV and the PNGs are written and no temporary file is left."""
    report = cmd_simulate.simulate_model(graph(), tmp_path / "out", factory,
                                         scenarios=["release"])
    folder = tmp_path / "out" / "release"
    names = sorted(p.name for p in folder.iterdir())
    assert names == ["commands.png", "error.png", "passivity.png", "signals.png",
                     "trajectory.csv"]
    assert (folder / "signals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = (folder / "trajectory.csv").read_text().splitlines()[:2]
    assert header[0].startswith("t,x.p_M") and header[1].startswith("s,")
    leftovers = [p for p in (tmp_path / "out").rglob("*") if p.name.endswith(".tmp")
                 or (p.name.startswith(".") and p.name != ".build")
                 and ".build" not in p.parts]
    assert leftovers == []
    data = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert data["release"]["real_time_factor"] > 0
    assert report.metrics["release"].error_max < 1e-3


def test_failed_write_leaves_target_and_no_temporary(tmp_path):
    """An atomic write that fails keeps the old file and leaves no temporary file."""
    from codegen.metrics import atomic_write_bytes

    target = tmp_path / "metrics.json"
    target.write_text("old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]


@needs_gcc
def test_cli_runs_with_a_controller_factory(tmp_path, capsys):
    """`bondsynth simulate MODEL -o DIR --json` with a factory exits 0 and prints the metrics."""
    parser = argparse.ArgumentParser()
    cmd_simulate.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["simulate", str(_write_model(tmp_path)), "--scenario", "short",
                              "-o", str(tmp_path / "out"), "--json"])
    assert cmd_simulate.run(args, controller_factory=factory) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["scenarios"]) == ["short"]


def test_cli_without_controller_fails_cleanly(tmp_path, capsys):
    """Without a controller factory the command exits 1 with a message on stderr."""
    parser = argparse.ArgumentParser()
    cmd_simulate.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["simulate", str(_write_model(tmp_path)), "-o", str(tmp_path)])
    assert cmd_simulate.run(args) == 1
    assert "controller" in capsys.readouterr().err


HANDWHEEL_SCENARIO = '''
[scenarios.offset]
duration = 0.6
initial = { theta = 0.05 }
inputs = { load = "200*sin(5*t)" }
'''


@needs_gcc
def test_p_law_coordinates_the_handwheel_servo():
    """A P law on the spool (tracking k*theta) with a PD spool loop drives err below 10%."""
    from bondgraph import dump_model, load_model
    g = loads_model(dump_model(load_model("handwheel_servo_ram")) + HANDWHEEL_SCENARIO)
    # y = (theta, omega, x_s, v_s, x, P); u = (tau_m, push); p = (c, kp, kd, b_w)
    y, xc, p = ca.SX.sym("y", 6), ca.SX.sym("xc", 0), ca.SX.sym("p", 4)
    err = 0.02 * y[0] - y[4]
    u = ca.vertcat(-p[3] * y[1], -p[1] * (y[2] - p[0] * err) - p[2] * y[3])
    f = ca.Function("servo_step", [y, xc, p], [u, xc, ca.SX(0)], ["y", "xc", "p"],
                    ["u", "xc_next", "fault"])
    traj = simulate(g, f, "offset", controller_parameters=[0.05, 2000.0, 8.8, 0.1], xc0=[])
    e = traj.column("err")
    assert e[0] == pytest.approx(1e-3)
    assert np.max(np.abs(e[traj.t >= 0.4])) < 1e-4
