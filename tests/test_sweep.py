"""Parameter sweeps: --vary syntax, seeded draws, per-sample metrics, worst cases, engines, CLI."""

import atexit
import functools
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from bondgraph import load_model, loads_model
from bondsynth.cli import main
from codegen.sweep import (SweepError, make_plan, parse_variation, plant_parameters,
                           run_sample, sample_values)
from codegen.sweep_engines import summarize
from conftest import ROOT

HANDWHEEL = ROOT / "models" / "handwheel_servo_ram.toml"
VARY = ["K_v=±20%", "J_w=0.004:0.006"]


@functools.cache
def _nominal():
    """The handwheel model and its synthesized, compiled controller (built once)."""
    from codegen.closed_loop import synthesized_controller
    from synthesis import synthesize

    graph = load_model("handwheel_servo_ram")
    folder = tempfile.mkdtemp(prefix="bondsynth-test-sweep-")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return graph, synthesized_controller(synthesize(graph), graph, folder)


@functools.cache
def _local_sweep():
    """A 3-sample local sweep of 0.8 s runs of the handwheel's 'turn' scenario."""
    from codegen.sweep_engines import run_sweep

    graph, setup = _nominal()
    plan = make_plan(graph, setup, VARY, samples=3, seed=5, duration=0.8)
    return run_sweep(plan, engine="local")


def _cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_relative_variation_bounds():
    """±P%, +-P% and P% all mean nominal·(1 ± P/100)."""
    for text in ("A_p=±20%", "A_p=+-20%", "A_p = 20 %"):
        assert parse_variation(text).bounds(5.0) == pytest.approx((4.0, 6.0), rel=1e-15)


def test_absolute_variation_bounds():
    """NAME=LO:HI gives [LO, HI] whatever the nominal value."""
    assert parse_variation("k_env=1e4:5e4").bounds(-3.0) == (1.0e4, 5.0e4)


@pytest.mark.parametrize("text", ["A_p", "A_p=20", "A_p=2:1", "=±2%", "A_p=±0%", "A_p=±120%",
                                  "A-p=±2%", "A_p=±x%"])
def test_bad_variation_syntax_raises(text):
    """A --vary item that is not NAME=±P% or NAME=LO:HI is refused, quoting it."""
    with pytest.raises(SweepError, match="--vary"):
        parse_variation(text)


def test_draws_depend_only_on_seed_and_index():
    """Sample i's values are the same whatever was drawn before; other i or seed differ."""
    ranges = (("a", 0.0, 1.0), ("b", 10.0, 20.0))
    first = [sample_values(3, i, ranges) for i in range(4)]
    again = [sample_values(3, i, ranges) for i in reversed(range(4))][::-1]
    assert first == again
    assert first[0] != first[1] and first[0] != sample_values(4, 0, ranges)
    assert all(0 <= v["a"] <= 1 and 10 <= v["b"] <= 20 for v in first)


def test_draws_are_uniform():
    """The draws of one parameter over many samples fill its range uniformly."""
    values = np.array([sample_values(0, i, (("a", 2.0, 4.0),))["a"] for i in range(2000)])
    counts, _ = np.histogram(values, bins=4, range=(2.0, 4.0))
    assert values.min() >= 2.0 and values.max() <= 4.0 and counts.min() > 420


def test_plant_parameters_exclude_design_gains():
    """The first seed's plant uses A_p, K_q (and its bases), k_env, not the gain gamma_c."""
    from codegen.plant import plant_from_graph
    from codegen.scenario import read_scenario

    graph = load_model("hydraulic_teleop_1dof_contact")
    plant = plant_from_graph(graph)
    used = plant_parameters(graph, plant, read_scenario(graph, "ball", plant))
    assert {"A_p", "K_q", "C_d", "epsilon", "M_q", "k_env"} <= set(used)
    assert not {"gamma_c", "lambda_0", "M_f"} & set(used)


def test_varied_derived_parameter_is_set_directly():
    """A mismatch of the derived K_q sets K_q itself; its bases keep their values."""
    from codegen.plant import parameter_vector, plant_from_graph

    graph = load_model("hydraulic_teleop_1dof_contact")
    plant = plant_from_graph(graph)
    p = dict(zip(plant.parameters, parameter_vector(plant, graph, {"K_q": 0.4})))
    assert p["K_q"] == 0.4 and p["C_d"] == plant.values["C_d"]


@pytest.mark.parametrize("vary, words", [
    ("K_vv=±20%", ["handwheel_servo_ram.toml", "'K_vv'", "not a parameter"]),
    ("c_E=±20%", ["handwheel_servo_ram.toml", "'c_E'", "design parameter"]),
    ("K_v=20", ["--vary 'K_v=20'"]),
])
def test_cli_bad_vary_exits_1(capsys, vary, words):
    """An unknown parameter, a controller gain or bad syntax: exit 1, one line naming it."""
    code, out, err = _cli(capsys, "sweep", str(HANDWHEEL), "--vary", vary, "--samples", "2")
    assert code == 1 and out == "" and err.count("\n") == 1
    assert all(w in err for w in words)


def test_cli_without_vary_exits_1(capsys):
    """A sweep with nothing to vary is refused before any synthesis."""
    code, _, err = _cli(capsys, "sweep", str(HANDWHEEL), "--samples", "2")
    assert code == 1 and "no parameter to vary" in err and "--vary" in err


def test_cli_unknown_scenario_exits_1(capsys):
    """An unknown --scenario: exit 1 naming the file and the scenario."""
    code, _, err = _cli(capsys, "sweep", str(HANDWHEEL), "--vary", "K_v=±20%",
                        "--scenario", "spin")
    assert code == 1 and "handwheel_servo_ram.toml" in err and "'spin'" in err


def test_cli_duration_before_settle_exits_1(capsys):
    """A --duration that ends before the scenario's settle time is refused."""
    code, _, err = _cli(capsys, "sweep", str(HANDWHEEL), "--vary", "K_v=±20%",
                        "--duration", "0.2")
    assert code == 1 and "--duration 0.2" in err and "settle" in err


def test_nominal_metrics_match_compute_metrics():
    """The nominal sample's metrics equal codegen.metrics.compute_metrics on the same run."""
    import dataclasses

    from codegen.metrics import compute_metrics
    from codegen.plant import parameter_vector, plant_from_graph
    from codegen.scenario import read_scenario
    from codegen.simulate import simulate

    graph, setup = _nominal()
    nominal = _local_sweep().nominal
    plant = plant_from_graph(graph, commands=setup.commands)
    scenario = dataclasses.replace(read_scenario(graph, "turn", plant), duration=0.8)
    run = simulate(graph, setup.controller, scenario, controller_parameters=setup.parameters,
                   xc0=setup.xc0, measured=setup.measured, commands=setup.commands,
                   controller_state_names=setup.state_names, plant=plant)
    values = dict(zip(plant.parameters, parameter_vector(plant, graph)))
    m = compute_metrics(run, error=setup.error, settle=scenario.settle, supply="s",
                        storage=setup.storage, parameters=values, state=setup.flywheel)
    assert nominal.error_max == m.error_max and nominal.error_rms == m.error_rms
    assert nominal.flywheel_min == m.state_min and nominal.faults == m.faults
    assert nominal.audit_min == pytest.approx(m.audit_min, rel=1e-9)
    assert nominal.dissipated_min == pytest.approx(m.dissipated_min, abs=1e-9)


def test_samples_use_their_drawn_values():
    """Each sample records the values sample_values draws for its (seed, index)."""
    result = _local_sweep()
    plan = result.plan
    assert [dict(s.values) for s in result.samples] == \
        [sample_values(5, i, plan.ranges) for i in range(3)]
    assert len({s.error_max for s in result.samples}) == 3


def test_distribution_is_over_the_samples():
    """min/median/max of a metric are those of the samples' values."""
    result = _local_sweep()
    errors = [s.error_max for s in result.samples]
    d = result.distribution()["error_max"]
    assert (d["min"], d["median"], d["max"]) == (min(errors), float(np.median(errors)),
                                                 max(errors))
    assert d["p5"] == float(np.percentile(errors, 5))


def test_worst_cases_are_ranked():
    """worst(k) are the k largest errors, largest first; by audit_min, the smallest margins."""
    import dataclasses

    result = _local_sweep()
    errors = sorted((s.error_max for s in result.samples), reverse=True)
    assert [s.error_max for s in result.worst(2)] == errors[:2]
    by_audit = dataclasses.replace(result, rank="audit_min")
    assert [s.audit_min for s in by_audit.worst(3)] == sorted(s.audit_min
                                                             for s in result.samples)


def test_failed_run_is_recorded_and_ranked_first():
    """A perturbation that makes the run diverge gives a failed sample, ranked worst."""
    graph, setup = _nominal()
    plan = make_plan(graph, setup, ["J_w=1e-9:2e-9"], samples=1, duration=0.8)
    failed = run_sample(plan, 0)
    assert failed.failure and "non-finite" in failed.failure and failed.error_max is None
    ok = _local_sweep()
    mixed = summarize(plan, ok.nominal, [failed], engine="local", wall_time=1.0)
    assert mixed.worst(1) == (failed,) and mixed.distribution()["error_max"] is None


def test_worst_case_scenario_reproduces_the_sample(tmp_path):
    """A saved worst case, appended to the model, reruns with bondsynth simulate's metrics."""
    from bondgraph import dump_model
    from codegen.campaign import simulate_model
    from codegen.sweep_engines import worst_toml

    graph, setup = _nominal()
    result = _local_sweep()
    worst = result.worst(1)[0]
    text = dump_model(graph) + "\n" + worst_toml(result, 1)
    again = loads_model(text, source="handwheel_worst.toml")
    report = simulate_model(again, tmp_path, lambda g: setup, scenarios=["turn_worst_1"])
    m = report.metrics["turn_worst_1"]
    assert m.error_max == worst.error_max and m.state_min == worst.flywheel_min
    assert m.audit_min == pytest.approx(worst.audit_min, rel=1e-9)


def test_write_sweep_files(tmp_path):
    """write_sweep writes sweep.json (every sample), sweep.png and worst.toml."""
    from codegen.sweep_engines import write_sweep

    files = write_sweep(_local_sweep(), tmp_path, worst=2)
    assert [f.name for f in files] == ["sweep.json", "sweep.png", "worst.toml"]
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert len(data["samples"]) == 3 and data["plan"]["seed"] == 5 and len(data["worst"]) == 2
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "worst.toml").read_text().count("[scenarios.turn_worst_") == 2


@pytest.mark.slow
def test_dask_results_equal_local():
    """The Dask LocalCluster engine gives exactly the local engine's results."""
    from codegen.sweep_engines import run_sweep

    local = _local_sweep()
    dask = run_sweep(local.plan, engine="dask", workers=2)
    assert dask.engine == "dask" and dask.samples == local.samples
    assert dask.nominal == local.nominal


@pytest.mark.slow
def test_cli_sweep_writes_report(capsys, tmp_path):
    """bondsynth sweep runs end to end and prints the distribution table."""
    code, out, _ = _cli(capsys, "sweep", str(HANDWHEEL), "--vary", "K_v=±20%", "--samples", "2",
                        "--duration", "0.8", "--worst", "1", "-o", str(tmp_path), "--quiet")
    assert code == 0 and "error_max" in out and "audit_min" in out
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert [s["index"] for s in data["samples"]] == [0, 1]
    assert Path(tmp_path / "worst.toml").exists()


def test_docs_sweep_section_matches_the_draws():
    """docs/robustness.md's first-seed sweep shows the ranges and draws the code gives now."""
    import re
    import tomllib

    from codegen.plant import plant_from_graph
    from codegen.sweep import resolve_variations, scenario_of

    text = (ROOT / "docs" / "robustness.md").read_text(encoding="utf-8")
    section = text[text.index("<!-- section: sweeps"):]
    command = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    vary = re.findall(r'--vary "([^"]+)"', command)
    graph = load_model("hydraulic_teleop_1dof_contact")
    plant = plant_from_graph(graph)
    ranges = resolve_variations(graph, plant, vary, scenario_of(graph, plant, "ball"))
    shown = re.search(r"```text\n(.*?)```", section, re.S).group(1)
    for (name, lo, hi), item in zip(ranges, vary):
        assert f"  {parse_variation(item).describe()}: [{lo:.6g}, {hi:.6g}]" in shown
    table = tomllib.loads(re.search(r"```toml\n(.*?)```", section, re.S).group(1))
    worst = table["scenarios"]["ball_worst_1"]
    index = int(re.search(r"sample (\d+)", worst["description"]).group(1))
    assert worst["mismatch"] == sample_values(0, index, ranges)
