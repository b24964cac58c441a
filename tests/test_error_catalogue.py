"""The catalogue of bad inputs: each gets exactly its message; docs/errors.md is current."""

import importlib.util
import re

import pytest

from conftest import ROOT
from error_catalogue import CASES, MODEL, SERVO, Case, model_text, render_markdown, run_case

DOC = ROOT / "docs" / "errors.md"


def _param(case: Case):
    marks = [pytest.mark.slow] if case.command[0] == "simulate" else []
    return pytest.param(case, id=case.name, marks=marks)


def test_catalogue_has_forty_named_cases():
    """At least 40 cases, each with a unique name and a one-line message."""
    names = [c.name for c in CASES]
    assert len(names) >= 40 and len(set(names)) == len(names)
    assert all(c.message and "\n" not in c.message for c in CASES)


def test_every_edit_applies():
    """Each case's edits find their text in the base and change the model."""
    for case in CASES:
        assert case.edits == () or model_text(case) != model_text(
            Case(case.name, case.group, case.description, (), case.command, case.message,
                 case.base, case.status)), case.name


@pytest.mark.parametrize("base", ["tiny", SERVO, "two_link_arm"])
def test_bases_are_valid(base, tmp_path):
    """Unedited, each base passes check, so every message is the edit's."""
    status, err = run_case(Case("base", "", "", (), ("check", "MODEL"), "", base), tmp_path)
    assert (status, err) == (0, "")


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_case_gets_its_message(case, tmp_path):
    """The command exits with the catalogued status and prints exactly the catalogued line."""
    status, err = run_case(case, tmp_path)
    lines = err.splitlines()
    assert status == case.status, err
    if case.status == 1 and case.command[0] != "simulate":
        assert lines == [case.message]
    else:  # argparse's usage line, or simulate's progress lines, come first
        assert lines[-1] == case.message
    assert not any("Traceback" in line for line in lines)


@pytest.mark.parametrize("case", [c for c in CASES if c.command[0] != "simulate"],
                         ids=lambda c: c.name)
def test_case_leaves_no_files(case, tmp_path):
    """A failing command writes nothing into its working directory."""
    run_case(case, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [MODEL]


@pytest.mark.slow
def test_failed_simulate_leaves_no_output_folder(tmp_path):
    """simulate with a bad scenario leaves no -o folder behind."""
    case = next(c for c in CASES if c.name == "scenario-duration")
    run_case(case, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [MODEL]


def test_errors_doc_is_up_to_date():
    """docs/errors.md is what examples/error_catalogue.py writes from the catalogue."""
    assert DOC.read_text(encoding="utf-8") == render_markdown() + "\n"


def test_errors_doc_lists_every_message():
    """Every catalogued message appears verbatim in docs/errors.md."""
    text = DOC.read_text(encoding="utf-8")
    assert all(c.message in text for c in CASES)


def test_errors_doc_uses_only_text_fences():
    """docs/errors.md opens code fences only as ```text (no executable blocks)."""
    fences = re.findall(r"^```(\S*)", DOC.read_text(encoding="utf-8"), flags=re.M)
    assert set(fences) == {"text", ""} and fences.count("text") == fences.count("")


def test_example_writes_the_doc(tmp_path, capsys):
    """examples/error_catalogue.py main(PATH) writes the rendered page to PATH."""
    spec = importlib.util.spec_from_file_location("example_error_catalogue",
                                                  ROOT / "examples" / "error_catalogue.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    target = tmp_path / "errors.md"
    assert module.main([str(target)]) == 0
    assert target.read_text(encoding="utf-8") == render_markdown() + "\n"
    assert str(target) in capsys.readouterr().out
