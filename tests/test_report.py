"""The main job (bondsynth run) and the first seed's closed-loop acceptance (issue 6).

The acceptance numbers come from the simulation of the synthesized, compiled controller
against the plant of the same bond graph; SEED_MATH's reference simulation gives the
targets: E(0) = 2 mm below 10% within 0.3 s, the passivity audit >= 0, the flywheel above
f0 (corrected Eq 37), the joystick force within 2% of corrected Eq 41 when quasi-static.
"""

import functools
import json

import numpy as np
import pytest

from bondgraph import load_model
from bondsynth.cli import main
from codegen.campaign import simulate_model
from codegen.closed_loop import synthesized_controller
from codegen.metrics import _fall_time
from codegen.report import run_pipeline
from synthesis import SynthesisError, synthesize


def test_run_writes_a_complete_report(tmp_path):
    """run_pipeline on the non-seed machine: every stage, report.md, plots, metrics."""
    out = tmp_path / "out"
    r = run_pipeline(load_model("handwheel_servo_ram"), out, validation_samples=5)
    text = (out / "report.md").read_text()
    assert [s for s, _, _ in r.stages] == ["check", "derive", "synthesize", "verify", "generate",
                                           "compile", "validate", "time", "simulate"]
    assert "## Closed-loop simulation" in text and "![passivity]" in text
    assert (out / "simulation" / "turn" / "passivity.png").is_file()
    assert (out / "controller" / "handwheel_servo_ram.c").is_file()
    assert r.certificate is True and r.validation["passed"]
    assert r.metrics["turn"]["audit_min"] >= 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_run_replaces_an_earlier_report_whole(tmp_path):
    """A second run replaces the folder: a stray file of the first one is gone."""
    out = tmp_path / "out"
    run_pipeline(load_model("handwheel_servo_ram"), out, validation_samples=2)
    (out / "stray.txt").write_text("old")
    run_pipeline(load_model("handwheel_servo_ram"), out, validation_samples=2)
    assert not (out / "stray.txt").exists() and (out / "report.md").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_failed_run_leaves_nothing(tmp_path):
    """A model the synthesis refuses: an error, and no output folder, no temporary folder."""
    with pytest.raises(SynthesisError):
        run_pipeline(load_model("rlc_circuit"), tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_run_command_prints_the_summary(tmp_path, capsys):
    """bondsynth run MODEL -o DIR prints the one-screen summary ending with the report."""
    code = main(["run", "handwheel_servo_ram", "-o", str(tmp_path / "r"), "--samples", "2",
                 "--quiet"])
    out = capsys.readouterr().out
    assert code == 0
    assert "certificate        holds" in out and out.strip().endswith("report.md")


def test_fall_time_ignores_zero_crossings():
    """A ringing error that crosses zero early is not 'fallen' until it stays within 10%."""
    t = np.linspace(0, 1, 1001)
    e = np.exp(-5 * t) * np.cos(60 * t)
    fall = _fall_time(t, e)
    assert fall > 0.4 and np.all(np.abs(e[t >= fall]) <= 0.1 + 1e-12)


# -- the first seed's acceptance -------------------------------------------------------

@functools.cache
def seed_runs(model):
    """All scenarios of a seed file, simulated with its synthesized, compiled controller."""
    import tempfile
    from pathlib import Path

    g = load_model(model)
    law = synthesize(g)
    d = Path(tempfile.mkdtemp(prefix="bondsynth-acceptance-"))
    report = simulate_model(g, d, lambda graph: synthesized_controller(law, graph, d / "c"))
    return {k: v.to_dict() for k, v in report.metrics.items()}, law


@pytest.mark.slow
def test_first_seed_free_motion_acceptance():
    """Free motion: E from 2 mm below 10% within 0.3 s; audit >= 0; flywheel >= f0."""
    m = seed_runs("hydraulic_teleop_1dof")[0]["free"]
    assert m["error_initial"] == pytest.approx(2e-3)
    assert m["fall_time"] is not None and m["fall_time"] < 0.3
    assert m["audit_min"] >= 0 and m["faults"] == 0
    assert m["state_min"] > 1.0                        # f0 = 1 rad/s


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["ball", "press"])
def test_first_seed_contact_acceptance(scenario):
    """Tennis ball: E below 10% within 0.3 s, audit >= 0, no lost energy, flywheel >= f0."""
    m = seed_runs("hydraulic_teleop_1dof_contact")[0][scenario]
    assert m["fall_time"] is not None and m["fall_time"] < 0.3
    assert m["audit_min"] >= 0 and m["dissipated_min"] >= -1e-6 * m["storage_initial"]
    assert m["state_min"] > 1.0 and m["faults"] == 0


@pytest.mark.slow
def test_first_seed_haptic_law_holds_in_contact():
    """Quasi-static pressing: the joystick motor torque is within 2% RMS of corrected Eq 41."""
    m = seed_runs("hydraulic_teleop_1dof_contact")[0]["press"]
    (a,) = m["agreements"]
    assert a["signal"] == "F_q" and a["samples"] > 500
    assert a["rms_relative"] < 0.02
    json.dumps(m)


def test_summary_gives_every_axis_and_flags_an_uncertified_negative_audit(tmp_path):
    """Multi-axis errors are listed per axis; a negative audit without storage says W = 0."""
    from pathlib import Path

    from codegen.report import RunReport
    axes = {"E1": {"initial": 0.002, "max": 2e-5, "rms": 4.7e-6, "settling_time": 0.2,
                   "fall_time": 0.199},
            "E2": {"initial": -0.001, "max": 1e-5, "rms": 1.3e-6, "settling_time": 0.3,
                   "fall_time": None}}
    m = {"error_output": "E1, E2", "error_initial": 0.002, "fall_time": None,
         "error_rms": 4.7e-6, "error_axes": axes, "audit_min": -1.05, "dissipated_min": -1.05,
         "storage": None}
    report = RunReport(model="m", directory=Path(tmp_path), stages=(), certificate=None,
                       validation={"max_error": 1e-13, "compared": 10, "passed": True},
                       step_ns={}, metrics={"dig": m})
    line = next(x for x in report.summary().splitlines() if "scenario dig" in x)
    assert "E1(0) = 0.002, below 10% after 0.199 s, RMS 4.7e-06" in line
    assert "E2(0) = -0.001, below 10% after never" in line
    assert "audit min -1.05 J (< 0; no certified storage for the declared supply" in line
    certified = RunReport(model="m", directory=Path(tmp_path), stages=(), certificate=True,
                          validation=report.validation, step_ns={},
                          metrics={"dig": {**m, "storage": "W", "audit_min": 3.0}})
    assert "audit min 3 J (>= 0)" in certified.summary()
