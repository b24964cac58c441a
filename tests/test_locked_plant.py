"""The locked-system design on the backhoe plant (synthesis.locked_plant), both desired systems."""

import dataclasses
import functools
from types import MappingProxyType

import pytest
import sympy

from bondgraph import assign_causality, derive_state_equations, load_model
from synthesis import locked_plant as lp
from synthesis.errors import SynthesisError
from synthesis.locked_plant_check import check_closed_loop
from synthesis.measurement import measurement_map
from synthesis.objective import StepSpec, read_objective
from synthesis.pipeline import _Build
from synthesis.procedures import PROCEDURE_TABLE, PROCEDURES


@functools.cache
def _base(name: str):
    """The build state after the file's decomposition and shape-coordination steps."""
    g = load_model(name)
    objective = read_objective(g)
    causality = assign_causality(g)
    eqs = derive_state_equations(g, causality)
    eqs_src = derive_state_equations(g, causality, source_symbols=True)
    outs = {y.name: y for y in eqs.outputs}
    measured = {m: outs[m] for m in objective.measured}
    b = _Build(g, objective, eqs, eqs_src, measurement_map(eqs, objective.measured), measured,
               g.source or g.name)
    for spec in objective.steps[:2]:
        b.laws[spec.name] = PROCEDURE_TABLE[spec.procedure].run(b, spec)
    return b, objective.steps[2]


def _fresh(b):
    """A copy of the build state whose containers the step may fill."""
    return dataclasses.replace(
        b, definitions=list(b.definitions), states=list(b.states),
        estimates=list(b.estimates), commands=dict(b.commands), laws=dict(b.laws),
        parts=list(b.parts), facts=list(b.facts), records=list(b.records),
        results=dict(b.results))


def _spec(spec, **changes):
    return StepSpec(spec.name, spec.procedure, MappingProxyType({**spec.options, **changes}),
                    spec.raw)


@functools.cache
def _run(order: int):
    """The file's locked step with ``order`` (the file declares 4)."""
    b0, spec = _base("backhoe_2dof")
    b = _fresh(b0)
    return b, lp.locked_plant_step(b, _spec(spec, order=float(order)))


def test_procedure_is_registered_with_its_options():
    """`locked_plant` is a pipeline procedure; order, commands and load forces are required."""
    schema = PROCEDURES["locked_plant"]
    assert {k for k, (_, req) in schema.items() if req} == {"order", "commands", "load_forces"}


@pytest.mark.slow
def test_order_4_sets_both_spool_commands_with_relative_degree_2():
    """Order 4 on the backhoe: z has relative degree 2 (first-order spool) and u_1, u_2 are set."""
    b, d = _run(4)
    assert (d.order, d.relative_degree) == (4, 2)
    assert set(b.commands) >= {"u_1", "u_2", "F_q1", "F_q2"}
    assert len(d.desired) == 4 and d.z_2 is not None


@pytest.mark.slow
def test_order_2_sets_both_spool_commands():
    """Order 2 (Eq 33): z'' + 2 lambda z' + lambda^2 z = 0, no z_2."""
    b, d = _run(2)
    assert (d.order, d.relative_degree, d.z_2) == (2, 2, None)
    assert set(b.commands) >= {"u_1", "u_2"}


@pytest.mark.slow
def test_exogenous_derivatives_are_listed_and_estimated():
    """The law needs d1, d2 of both hand torques and environment forces, as chained differences."""
    b, d = _run(4)
    names = sorted(map(str, d.signal_derivatives))
    assert names == sorted(f"{w}_d{k}" for w in ("T_h1", "T_h2", "F_env1", "F_env2")
                           for k in (1, 2))
    of = {str(e.symbol): str(e.of) for e in b.estimates}
    assert of["T_h1_d1_raw"] == "T_h1" and of["T_h1_d2_raw"] == "T_h1_d1_raw"
    assert any("T_h1_d1" in f and "F_env2_d2" in f for f in b.facts)


@pytest.mark.slow
def test_law_reads_only_measured_signals_parameters_and_its_own_symbols():
    """Every spool command is in measured signals, parameters, definitions and estimates."""
    b, _ = _run(4)
    own = ({dd.symbol for dd in b.definitions} | {e.symbol for e in b.estimates}
           | {s.symbol for s in b.states} | set(b.measured.values()) | set(b.eqs.parameters))
    for name in ("u_1", "u_2"):
        assert b.commands[name].expr.free_symbols <= own


@pytest.mark.slow
def test_exact_check_refuses_a_perturbed_law():
    """The closed-loop Taylor check fails, exactly, for a law scaled by 1.01."""
    b0, spec = _base("backhoe_2dof")
    spec = _spec(spec, order=2.0)
    b = _fresh(b0)
    x = lp._design(b, spec)
    laws = lp._laws(x, spec.options, b, spec)
    assert "rows vanish" in check_closed_loop(b, x, laws, points=1)
    bad = {**laws, "law": laws["law"] * sympy.Rational(101, 100)}
    with pytest.raises(SynthesisError, match="does not give the desired locked system"):
        check_closed_loop(b, x, bad, points=1)


@pytest.mark.slow
def test_order_3_is_refused_by_name():
    """An order other than 2 or 4 is refused, naming the step."""
    b0, spec = _base("backhoe_2dof")
    with pytest.raises(SynthesisError, match=r"\[control.locked\] order = 3"):
        lp.locked_plant_step(_fresh(b0), _spec(spec, order=3.0))


@pytest.mark.slow
def test_load_forces_must_be_one_output_per_axis():
    """A single load force for two axes is refused."""
    b0, spec = _base("backhoe_2dof")
    with pytest.raises(SynthesisError, match="load_forces"):
        lp.locked_plant_step(_fresh(b0), _spec(spec, load_forces=("F_L1",)))


@pytest.mark.slow
def test_spool_rate_without_a_spool_layer_is_refused():
    """spool_rate on a plant where z has relative degree 2 is refused, naming the option."""
    b0, spec = _base("backhoe_2dof")
    with pytest.raises(SynthesisError, match="spool_rate is given"):
        lp.locked_plant_step(_fresh(b0), _spec(spec, spool_rate=(sympy.Integer(100),)))
