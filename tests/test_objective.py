"""Reading the [control] table: every malformed objective is refused with the file and the key."""

from importlib import resources

import pytest

from bondgraph import load_model, loads_model
from synthesis import PROCEDURES, SynthesisError, read_objective

SEED = resources.files("models").joinpath("hydraulic_teleop_1dof.toml").read_text()


def graph(text, name="obj.toml"):
    return loads_model(text, source=name)


def edited(old, new):
    assert old in SEED, old
    return graph(SEED.replace(old, new, 1))


def test_seed_objective_is_read():
    """The first seed declares three steps, a 1 kHz rate and six measured signals."""
    obj = read_objective(load_model("hydraulic_teleop_1dof"))
    assert [s.name for s in obj.steps] == ["valve", "coordination", "implementation"]
    assert obj.sample_period == pytest.approx(1e-3)
    assert obj.measured == ("q", "qdot", "x_v", "xv_dot", "x_p", "P_L")
    assert obj.supply is None and obj.supply_name == "s_total"


def test_undeclared_gain_becomes_a_positive_symbol():
    """lambda_E is not a parameter: it becomes a new positive symbol."""
    obj = read_objective(load_model("hydraulic_teleop_1dof"))
    lam = obj.new_symbols["lambda_E"]
    assert lam.is_positive


def test_model_without_steps_has_no_objective():
    """No steps: read_objective returns None."""
    assert read_objective(load_model("mass_spring_damper")) is None


def test_every_procedure_has_a_schema():
    """Each procedure lists its options with a kind and whether it is required."""
    kinds = {"element", "output", "name", "names", "expr", "gains", "number", "table"}
    for proc, schema in PROCEDURES.items():
        assert all(k in kinds and isinstance(r, bool) for k, r in schema.values()), proc


@pytest.mark.parametrize("old,new,match", [
    ('sample_rate = 1000.0', 'sample_rate = -5.0', r"\[control\]\.sample_rate expected a positive"),
    ('sample_rate = 1000.0', 'sample_rate = "fast"', r"sample_rate expected a positive"),
    ('measured = ["q",', 'measured = ["nope", "q",', r"'nope' is not a declared output"),
    ('supply = "s_total"\n', '', r"missing key 'supply'"),
    ('supply = "s_total"', 'supply = "__import__(1)"', r"supply"),
    ('steps = ["valve", "coordination", "implementation"]',
     'steps = ["valve", "coordination", "implementation", "ghost"]',
     r"lists the step 'ghost' but there is no table \[control.ghost\]"),
    ('steps = ["valve", "coordination", "implementation"]',
     'steps = ["valve", "valve"]', r"lists a step twice"),
    ('procedure = "passify_valve"', 'procedure = "magic"', r"'procedure' must be one of"),
    ('procedure = "passify_valve"', 'procedure = "passify_valve"\nstrength = 3',
     r"unknown key\(s\) strength for procedure 'passify_valve'"),
    ('valve = "valve"\n', '', r"\[control.valve\] missing key 'valve'"),
    ('valve = "valve"', 'valve = "nozzle"', r"\[control.valve\].valve expected the name of an element"),
    ('output = "E"', 'output = "E_typo"', r"expected a declared output"),
    ('gains = ["lambda_E"]', 'gains = []', r"non-empty list of gains"),
    ('gains = ["lambda_E"]', 'gains = ["q"]', r"'q' is an output or element of the model"),
    ('B = "B"', 'B = "B +* 2"', r"control.valve\].B"),
    ('margin = 1.25', 'margin = -1.0', r"margin expected a positive number"),
    ('bounds = { P_L = "0.9*P_s" }', 'bounds = "P_s"', r"bounds expected a table"),
    ('inputs = ["F_x"]', 'inputs = "F_x"', r"inputs expected a non-empty list of names"),
])
def test_malformed_objective_is_refused(old, new, match):
    """Each malformed [control] entry raises a SynthesisError naming the file and the key."""
    g = edited(old, new)
    with pytest.raises(SynthesisError, match=match) as info:
        read_objective(g)
    assert str(info.value).startswith("obj.toml: ")


def test_unknown_top_level_key_is_refused():
    """A table under [control] that no step lists is a typo: refused, naming it."""
    g = edited("[control.implementation]", "[control.implementaton]")
    with pytest.raises(SynthesisError, match="unknown key or table 'implementaton'"):
        read_objective(g)
