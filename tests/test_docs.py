"""The documentation's model examples are real: they parse, and the worked example ships."""

import re

import pytest

from bondgraph import load_model, loads_model
from conftest import ROOT

DOCS = [ROOT / "README.md", ROOT / "docs" / "model-format.md"]


def toml_blocks(path):
    return re.findall(r"```toml\n(.*?)```", path.read_text(), re.S)


@pytest.mark.parametrize("path", DOCS, ids=[p.name for p in DOCS])
def test_complete_model_examples_parse(path):
    """Every complete model (a block starting with [model]) in the docs is valid."""
    blocks = [b for b in toml_blocks(path) if b.lstrip().startswith("[model]")]
    assert blocks
    for block in blocks:
        loads_model(block, source=path.name)


def test_worked_example_is_the_shipped_model():
    """The format reference's worked example is models/mass_spring_damper.toml."""
    block = next(b for b in toml_blocks(ROOT / "docs" / "model-format.md")
                 if "mass_spring_damper" in b)
    assert loads_model(block) == load_model("mass_spring_damper")


def test_readme_equations_output_is_current(capsys):
    """The README's printed equations are what `bondsynth equations` prints now."""
    from bondsynth.cli import main

    block = re.findall(r"```text\n(.*?)```", (ROOT / "README.md").read_text(), re.S)[0]
    assert main(["equations", str(ROOT / "models" / "mass_spring_damper.toml")]) == 0
    assert capsys.readouterr().out == block


def test_control_example_is_the_first_seeds_objective():
    """The format reference's [control] example is the first seed's (ranges aside)."""
    import tomllib

    block = next(b for b in toml_blocks(ROOT / "docs" / "model-format.md")
                 if b.lstrip().startswith("[control]"))
    shown = tomllib.loads(block)["control"]
    shipped = {k: v for k, v in load_model("hydraulic_teleop_1dof").control.items()
               if k != "ranges"}
    strip = {name: {k: v for k, v in table.items() if k != "description"}
             if isinstance(table, dict) else table for name, table in shipped.items()}
    assert shown == strip


def test_every_procedure_is_documented():
    """Each procedure of the pipeline has a row in the format reference."""
    from synthesis import PROCEDURES

    text = (ROOT / "docs" / "model-format.md").read_text()
    for name in PROCEDURES:
        assert f"| `{name}` |" in text, name
