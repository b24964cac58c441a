"""The command line's polish: simulate's error lines, directories as MODEL, --monitor, units."""

import csv
import json
import shutil
from pathlib import Path

import pytest

from bondgraph import ValidationError, load_model
from bondsynth import cmd_simulate
from bondsynth.cli import build_parser, main
from codegen.plant import plant_from_graph
from codegen.units import unit_dimension, unit_text

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
REFUSAL = "is a directory; expected a model file (.toml) or an embedded model name"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _bad_model(tmp_path, tiny_text) -> Path:
    """A model with two problems (an unknown kind and a negative mass)."""
    path = tmp_path / "bad.toml"
    path.write_text(tiny_text.replace('kind = "R"', 'kind = "Q"').replace("1.5", "-1.5"))
    return path


# -- 1. simulate's errors are the error lines of every command ------------------------------
def test_simulate_prints_the_same_error_lines_as_check(capsys, tmp_path, tiny_text):
    """simulate of a bad model: exit 1 and exactly check's 'error: <file>: ...' lines."""
    bad = _bad_model(tmp_path, tiny_text)
    _, _, expected = run(capsys, "check", bad)
    code, out, err = run(capsys, "simulate", bad, "-o", tmp_path / "out", "--quiet")
    assert code == 1 and out == "" and err == expected
    assert len(err.splitlines()) >= 2 and all(
        line.startswith(f"error: {bad}: ") for line in err.splitlines())


def test_simulate_json_error_leaves_stdout_empty(capsys, tmp_path, tiny_text):
    """simulate --json of a bad model prints nothing on stdout and the error lines on stderr."""
    bad = _bad_model(tmp_path, tiny_text)
    code, out, err = run(capsys, "simulate", bad, "-o", tmp_path / "out", "--json")
    assert code == 1 and out == "" and err.startswith(f"error: {bad}: ")


def test_simulate_traceback_reraises(tmp_path, tiny_text):
    """--traceback simulate re-raises the model's ValidationError."""
    bad = _bad_model(tmp_path, tiny_text)
    with pytest.raises(ValidationError, match="unknown element kind 'Q'"):
        main(["--traceback", "simulate", str(bad), "-o", str(tmp_path / "out")])


def test_simulate_without_factory_names_the_model(tmp_path, capsys):
    """cmd_simulate.run without a controller factory: one 'error: <model>: ...' line."""
    args = build_parser().parse_args(["simulate", "mass_spring_damper", "-o", str(tmp_path)])
    assert cmd_simulate.run(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: mass_spring_damper: no controller") and err.count("\n") == 1


def test_sweep_prints_the_same_error_lines_as_check(capsys, tmp_path, tiny_text):
    """sweep of a bad model: exit 1 and exactly check's error lines (no 'bondsynth sweep:')."""
    bad = _bad_model(tmp_path, tiny_text)
    _, _, expected = run(capsys, "check", bad)
    code, _, err = run(capsys, "sweep", bad, "--vary", "m=±10%", "-o", tmp_path / "sw")
    assert code == 1 and err == expected


# -- 2. a directory as MODEL ------------------------------------------------------------------
def _folder(tmp_path, tiny_text) -> Path:
    """Two valid models, one bad, a .toml in a sub-folder and a non-.toml file."""
    folder = tmp_path / "machines"
    (folder / "sub").mkdir(parents=True)
    shutil.copy(MODELS / "rlc_circuit.toml", folder / "b_rlc.toml")
    shutil.copy(MODELS / "mass_spring_damper.toml", folder / "a_msd.toml")
    _bad_model(tmp_path, tiny_text).rename(folder / "c_bad.toml")
    shutil.copy(MODELS / "rlc_circuit.toml", folder / "sub" / "nested.toml")
    (folder / "notes.txt").write_text("not a model")
    return folder


def test_check_directory_checks_each_toml_sorted(capsys, tmp_path, tiny_text):
    """check DIR: one line per *.toml (sorted, not recursive), exit 1, the failure counted."""
    folder = _folder(tmp_path, tiny_text)
    code, out, err = run(capsys, "check", folder)
    lines = out.splitlines()
    assert code == 1 and len(lines) == 4
    assert [line.split()[:2] for line in lines[:3]] == [
        ["ok", f"{folder}/a_msd.toml"], ["ok", f"{folder}/b_rlc.toml"],
        ["FAILED", f"{folder}/c_bad.toml"]]
    assert "mass_spring_damper: 6 elements, 4 bonds" in lines[0]
    assert lines[3] == f"checked 3 model files in {folder}: 1 failed"
    assert err and all(x.startswith(f"error: {folder}/c_bad.toml: ") for x in err.splitlines())


def test_check_directory_of_valid_models_exits_0(capsys, tmp_path):
    """check DIR of valid models exits 0 and says all are valid."""
    for name in ("rlc_circuit", "mass_spring_damper"):
        shutil.copy(MODELS / f"{name}.toml", tmp_path / f"{name}.toml")
    code, out, err = run(capsys, "check", tmp_path)
    assert code == 0 and err == ""
    assert out.splitlines()[-1] == f"checked 2 model files in {tmp_path}: all valid"


def test_check_directory_json(capsys, tmp_path, tiny_text):
    """check DIR --json: one object with every file's summary or errors and the counts."""
    folder = _folder(tmp_path, tiny_text)
    code, out, _ = run(capsys, "check", folder, "--json")
    data = json.loads(out)
    assert code == 1 and (data["checked"], data["failed"]) == (3, 1)
    assert [f["ok"] for f in data["files"]] == [True, True, False]
    assert data["files"][1]["summary"]["model"] == "rlc_circuit"
    assert data["files"][2]["errors"][0].startswith(f"{folder}/c_bad.toml: element 'D'")


def test_check_relative_dot_directory(capsys, tmp_path, monkeypatch):
    """check . in a folder of models names the files relative to it."""
    shutil.copy(MODELS / "rlc_circuit.toml", tmp_path / "rlc_circuit.toml")
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, "check", ".")
    assert code == 0 and out.splitlines()[0].split()[:2] == ["ok", "rlc_circuit.toml"]


def test_check_empty_directory_is_one_error(capsys, tmp_path):
    """check of a directory without *.toml: exit 1, one line naming the directory."""
    (tmp_path / "readme.txt").write_text("nothing here")
    code, out, err = run(capsys, "check", tmp_path)
    assert code == 1 and out == "" and err.count("\n") == 1
    assert err.startswith(f"error: {tmp_path}: is a directory without model files (*.toml)")


@pytest.mark.parametrize("argv", [
    ["equations", "DIR"], ["draw", "DIR", "-o", "OUT/x.svg"], ["synthesize", "DIR"],
    ["verify", "DIR"], ["inverse", "DIR", "--output", "x", "--input", "F"],
    ["simulate", "DIR", "-o", "OUT"], ["codegen", "DIR", "-o", "OUT"], ["run", "DIR", "-o", "OUT"],
    ["sweep", "DIR", "--vary", "m=±10%", "-o", "OUT"]], ids=lambda a: a[0])
def test_other_commands_refuse_a_directory(argv, capsys, tmp_path):
    """Every command but check: exit 1, the one refusal line naming DIR, nothing written."""
    folder = tmp_path / "dir"
    folder.mkdir()
    shutil.copy(MODELS / "mass_spring_damper.toml", folder / "m.toml")
    args = [str(folder) if a == "DIR" else a.replace("OUT", str(tmp_path / "out")) for a in argv]
    code, out, err = run(capsys, *args)
    assert (code, out, err) == (1, "", f"error: {folder}: {REFUSAL}\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir"]


def test_embedded_name_wins_over_a_same_named_directory(capsys, tmp_path, monkeypatch):
    """A folder called like an embedded model does not hide the model (no separator given)."""
    (tmp_path / "mass_spring_damper").mkdir()
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, "check", "mass_spring_damper", "--json")
    assert code == 0 and json.loads(out)["model"] == "mass_spring_damper"


# -- 3. simulate --monitor ------------------------------------------------------------------
def _short_servo(folder: Path) -> Path:
    """The handwheel servo with its scenario shortened to 0.3 s (settle 0.1 s)."""
    text = (MODELS / "handwheel_servo_ram.toml").read_text()
    assert "duration = 4.0" in text and "settle = 0.5" in text
    path = folder / "servo.toml"
    path.write_text(text.replace("duration = 4.0", "duration = 0.3")
                    .replace("settle = 0.5", "settle = 0.1"))
    return path


def _csv(folder: Path):
    with open(folder / "turn" / "trajectory.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1], rows[2:]


@pytest.fixture(scope="module")
def monitored(tmp_path_factory):
    """``simulate --monitor --json`` of the short servo: (exit status, JSON, output folder)."""
    folder = tmp_path_factory.mktemp("monitor")
    out = folder / "out"
    code = main(["simulate", str(_short_servo(folder)), "-o", str(out), "--monitor", "--quiet",
                 "--json"])
    return code, out


def test_monitor_flag_is_off_by_default_and_documented():
    """simulate --monitor defaults to off and its help says simulate only."""
    parser = build_parser()
    assert parser.parse_args(["simulate", "-o", "x"]).monitor is False
    sub = next(a for a in parser._actions if a.dest == "command").choices["simulate"]
    text = " ".join(sub.format_help().split())
    assert "--monitor" in text and "simulate only" in text and "passivity observer" in text


@pytest.mark.slow
def test_monitor_writes_the_observer_columns(monitored):
    """--monitor: trajectory.csv has xc.observed_energy (J) and fault.passivity_observer."""
    code, out = monitored
    header, units, _ = _csv(out)
    assert code == 0
    last = {g: max(i for i, h in enumerate(header) if h.startswith(g)) for g in ("xc.", "fault.")}
    assert header[last["xc."]] == "xc.observed_energy"
    assert header[last["fault."]] == "fault.passivity_observer"
    assert units[header.index("fault.passivity_observer")] == "1"


@pytest.mark.slow
def test_monitor_energy_starts_at_the_audited_storage(monitored):
    """The observer's E after the first step is the certified storage W(0) of metrics.json."""
    _, out = monitored
    header, _, rows = _csv(out)
    metrics = json.loads((out / "metrics.json").read_text())["turn"]
    energy = [float(r[header.index("xc.observed_energy")]) for r in rows]
    assert energy[0] == 0.0
    assert energy[1] == pytest.approx(metrics["storage_initial"], rel=1e-9)


@pytest.mark.slow
def test_monitor_does_not_trip_in_the_nominal_run(monitored):
    """The nominal short run never raises passivity_observer (the audit stays positive)."""
    _, out = monitored
    header, _, rows = _csv(out)
    metrics = json.loads((out / "metrics.json").read_text())["turn"]
    assert metrics["audit_min"] > 0
    assert {r[header.index("fault.passivity_observer")] for r in rows} == {"0"}


# -- 4. units of the plant's states and inputs --------------------------------------------
def test_unit_dimension_reads_coherent_si():
    """Unit texts of SI names, products, quotients and powers reduce to the same dimension."""
    assert unit_dimension("N*s/m") == unit_dimension("kg/s")
    assert unit_dimension("kg*m^2") == unit_dimension("J*s^2")
    assert unit_dimension("m**-1") == unit_dimension("1/m") == unit_dimension("m^(-1)")
    assert tuple(2 * e for e in unit_dimension("s*K^(1/2)/m")) == unit_dimension("s^2*K/m^2")
    assert unit_dimension("rad/s") == unit_dimension("Hz") == unit_dimension("1/s")


@pytest.mark.parametrize("text", ["", "mm", "bar", "L/min", "N*", "2*m", "m^x", "deg"])
def test_unit_dimension_refuses_what_it_cannot_read(text):
    """Empty, prefixed, non-SI or malformed unit texts have no dimension (nothing converted)."""
    assert unit_dimension(text) is None


def test_unit_text_names_derived_units():
    """Dimensions print as N, N*m, N*s, Wb, C or SI base units."""
    shown = [unit_text(unit_dimension(u)) for u in
             ("kg*m/s^2", "J", "kg*m/s", "V*s", "A*s", "m^3/s", "1/s", "rad", "kg/m^3")]
    assert shown == ["N", "N*m", "N*s", "Wb", "C", "m^3/s", "1/s", "1", "kg/m^3"]


def test_mass_spring_damper_state_and_input_units():
    """p_M is a momentum (N*s), q_K and x lengths (m), the force F in N."""
    plant = plant_from_graph(load_model("mass_spring_damper"), commands=["F"])
    assert plant.states == ("p_M", "q_K", "x")
    assert plant.state_units == ("N*s", "m", "m") and plant.command_units == ("N",)


def test_rlc_circuit_state_units():
    """The inductor's flux linkage in Wb, the capacitor's charge in C, the source in V."""
    plant = plant_from_graph(load_model("rlc_circuit"))
    assert dict(zip(plant.states, plant.state_units)) == {"p_L": "Wb", "q_C1": "C"}
    assert dict(zip(plant.commands + plant.exogenous,
                    plant.command_units + plant.exogenous_units)) == {"V_s": "V"}


def test_angle_state_shows_the_declared_output_unit():
    """The servo's wheel angle is dimensionless; it shows its output's 'rad', momenta N*m*s."""
    plant = plant_from_graph(load_model("handwheel_servo_ram"))
    units = dict(zip(plant.states, plant.state_units))
    assert units == {"p_wheel_inertia": "N*m*s", "theta": "rad", "p_spool": "N*s",
                     "x_s": "m", "x": "m"}


def test_unknown_parameter_units_leave_states_blank():
    """Parameters in units not read (g, kN/m, none) leave p_M, q_K and F blank; x keeps m."""
    from bondgraph import loads_model

    text = (MODELS / "mass_spring_damper.toml").read_text()
    for old, unit in (('"kg"', '"g"'), ('"N/m"', '"kN/m"'), ('"N*s/m"', '""')):
        assert text.count(f"unit = {old}") == 1
        text = text.replace(f"unit = {old}", f"unit = {unit}")
    plant = plant_from_graph(loads_model(text, source="g.toml"))
    assert dict(zip(plant.states, plant.state_units)) == {"p_M": "", "q_K": "", "x": "m"}
    assert plant.exogenous_units == ("",)


def test_force_balance_gives_the_momentum_without_the_mass_unit():
    """With only the mass's unit unreadable, p_M still follows from dp/dt = F - b*v - k*q: N*s."""
    from bondgraph import loads_model

    text = (MODELS / "mass_spring_damper.toml").read_text().replace('unit = "kg"', 'unit = "g"')
    plant = plant_from_graph(loads_model(text, source="g.toml"))
    assert plant.state_units == ("N*s", "m", "m") and plant.exogenous_units == ("N",)


@pytest.mark.slow
def test_trajectory_csv_has_state_and_input_units(monitored):
    """The CSV's unit row gives the plant states and inputs their derived units."""
    _, out = monitored
    header, units, _ = _csv(out)
    unit = dict(zip(header, units))
    assert (unit["x.p_wheel_inertia"], unit["x.theta"], unit["x.p_spool"]) == (
        "N*m*s", "rad", "N*s")
    assert (unit["u.tau_m"], unit["u.push"], unit["w.load"]) == ("N*m", "N", "N")
