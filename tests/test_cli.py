"""The bondsynth command: exit codes, one-line errors, --json, the embedded default."""

import json
import subprocess
import sys

import pytest

from bondgraph import DEFAULT_MODEL
from bondsynth.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_check_embedded_model(capsys):
    """check of an embedded model prints the summary and exits 0."""
    code, out, err = run(capsys, "check", "mass_spring_damper")
    assert code == 0 and err == ""
    assert "model mass_spring_damper" in out and "energy     p_M, q_K, x" in out


def test_check_json_is_one_object(capsys):
    """check --json prints one JSON object with the counts."""
    code, out, _ = run(capsys, "check", "mass_spring_damper", "--json")
    data = json.loads(out)
    assert code == 0 and data["bonds"] == 4 and data["elements"]["I"] == 1
    assert data["energy_variables"] == ["p_M", "q_K", "x"]


def test_check_default_model(capsys):
    """With no MODEL the embedded default model is checked."""
    code, out, _ = run(capsys, "check", "--json")
    assert code == 0 and json.loads(out)["model"] == DEFAULT_MODEL


def test_missing_file_exits_1_with_one_line(capsys, tmp_path):
    """A missing file: exit 1, one line on stderr naming it, nothing on stdout."""
    code, out, err = run(capsys, "check", str(tmp_path / "gone.toml"))
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "gone.toml: no such file" in err


def test_broken_toml_exits_1_with_one_line(capsys, tmp_path):
    """A TOML syntax error: exit 1, one line naming the file."""
    p = tmp_path / "broken.toml"
    p.write_text("[model\n")
    code, _, err = run(capsys, "check", str(p))
    assert code == 1 and err.count("\n") == 1 and "broken.toml: not a valid TOML file" in err


def test_unknown_kind_exits_1_naming_file_and_element(capsys, tmp_path, tiny_text):
    """An unknown element kind: exit 1, a line naming the file and the element."""
    p = tmp_path / "bad.toml"
    p.write_text(tiny_text.replace('kind = "R"', 'kind = "Q"'))
    code, _, err = run(capsys, "check", str(p))
    assert code == 1
    assert err.startswith(f"error: {p}: element 'D': unknown element kind 'Q'")


def test_malicious_expression_exits_1_without_side_effect(capsys, tmp_path, tiny_text):
    """A malicious expression: a ParseError line, exit 1, no side effect."""
    marker = tmp_path / "pwned"
    p = tmp_path / "evil.toml"
    p.write_text(tiny_text.replace('flow = "p_M/m"',
                                   f'flow = "__import__(\'os\').system(\'touch {marker}\')"'))
    code, _, err = run(capsys, "check", str(p))
    assert code == 1 and "element 'M' (I), key 'flow': call of" in err
    assert not marker.exists()


def test_every_problem_line_names_the_file(capsys, tmp_path, tiny_text):
    """Several problems give one line each, every one prefixed with the file."""
    p = tmp_path / "many.toml"
    p.write_text(tiny_text.replace('kind = "R"', 'kind = "Q"').replace("1.5", "-1.5"))
    code, _, err = run(capsys, "check", str(p))
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) >= 2 and all(ln.startswith(f"error: {p}: ") for ln in lines)


def test_usage_error_exits_2(capsys):
    """An unknown command is a usage error: exit 2."""
    with pytest.raises(SystemExit) as info:
        main(["frobnicate"])
    assert info.value.code == 2


def test_traceback_flag_shows_the_exception(tmp_path):
    """--traceback re-raises so the stack is visible."""
    with pytest.raises(Exception, match="no such file"):
        main(["--traceback", "check", str(tmp_path / "gone.toml")])


def test_draw_writes_svg(capsys, tmp_path):
    """draw -o writes an SVG containing the element labels."""
    out_file = tmp_path / "sub" / "msd.svg"
    code, out, _ = run(capsys, "draw", "mass_spring_damper", "-o", str(out_file))
    assert code == 0 and "wrote" in out
    svg = out_file.read_text()
    for label in ("Se:F", "I:M", "C:K", "R:D"):
        assert label in svg


def test_models_lists_embedded(capsys):
    """models --json lists the embedded models and the default."""
    code, out, _ = run(capsys, "models", "--json")
    data = json.loads(out)
    assert code == 0 and "mass_spring_damper" in data["models"] and data["default"] == DEFAULT_MODEL


def test_version_and_module_entry_point():
    """python -m bondsynth --version runs and prints the version."""
    res = subprocess.run([sys.executable, "-m", "bondsynth", "--version"], capture_output=True,
                         text=True, check=True)
    assert res.stdout.startswith("bondsynth ")


def test_no_traceback_by_default_in_a_real_process(tmp_path):
    """In a real process an error prints no Python traceback."""
    p = tmp_path / "bad.toml"
    p.write_text("[model]\nname = 3\n")
    res = subprocess.run([sys.executable, "-m", "bondsynth", "check", str(p)],
                         capture_output=True, text=True)
    assert res.returncode == 1 and "Traceback" not in res.stderr and res.stderr.startswith("error:")


def test_synthesize_prints_steps_law_and_certificate(capsys):
    """synthesize prints each step, the control law and the certificate, exit 0."""
    code, out, err = run(capsys, "synthesize", "handwheel_servo_ram")
    assert code == 0
    assert "== step passify (passify_valve)" in out and "== step passive (flywheel)" in out
    assert "passivity certificate: holds" in out and "== certificate" in out
    assert "synthesize: step 'track' (coordination_law)" in err


def test_synthesize_json_and_quiet(capsys):
    """synthesize --json --quiet prints one JSON object and nothing on stderr."""
    code, out, err = run(capsys, "synthesize", "handwheel_servo_ram", "--json", "--quiet")
    data = json.loads(out)
    assert code == 0 and err == ""
    assert [c["name"] for c in data["commands"]] == ["tau_m", "push"]
    assert data["certificate"]["holds"] is True and len(data["steps"]) == 3


def test_synthesize_latex(capsys):
    """synthesize --latex prints an aligned block."""
    code, out, _ = run(capsys, "synthesize", "handwheel_servo_ram", "--latex", "--quiet")
    assert code == 0 and out.startswith("\\begin{aligned}")


def test_synthesize_without_objective_exits_1(capsys):
    """A model without [control] steps: one error line naming the file, exit 1."""
    code, out, err = run(capsys, "synthesize", "rlc_circuit")
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "rlc_circuit.toml" in err and "[control]" in err
