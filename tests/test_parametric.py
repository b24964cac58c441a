"""Parameter-only work cut out of the step (codegen.parametric, codegen.controller)."""

import numpy as np
import sympy

from codegen.controller import controller_function, reference_step
from codegen.parametric import group_parameters
from synthesis.control_law import Command, ControlLaw, Signal

k, m, c, x, v = sympy.symbols("k m c x v", real=True)
PARAMS = frozenset({k, m, c})


def _law():
    """A law whose every term mixes parameters and signals, with a parameter divisor."""
    expr = (2 * k * c * x / m + k * c * v * x / (m * (1 + x**2)) - c * m * v
            + k / (m * c) + sympy.sqrt(k * m) * sympy.Abs(v) * x)
    return ControlLaw(name="mixed", measured=(Signal(x, "m"), Signal(v, "m/s")), definitions=(),
                      states=(), estimates=(), commands=(Command("F", expr, "N"),),
                      parameters=((k, 3.0), (m, 2.0), (c, 0.5)), sample_period=1e-3,
                      ranges=((x, (-1.0, 1.0)), (v, (-2.0, 2.0))))


def test_grouping_keeps_the_value():
    """group_parameters returns an expression equal to the node (simplify of the difference is 0)."""
    node = 2 * k * c * x / m
    grouped = group_parameters(node, PARAMS)
    assert grouped is not node
    assert sympy.simplify(grouped - node) == 0


def test_grouping_makes_one_parameter_sub_node():
    """The grouped Mul has exactly two arguments: the parameter-only product and the rest."""
    grouped = group_parameters(k * c * x * v / m, PARAMS)
    assert len(grouped.args) == 2
    fixed = [a for a in grouped.args if a.free_symbols <= PARAMS]
    assert len(fixed) == 1 and sympy.simplify(fixed[0] - k * c / m) == 0


def test_grouping_leaves_nodes_without_two_parameter_arguments():
    """A node with one parameter-only argument, or only parameters, is returned as is."""
    for node in (k * x, 2 * x * v, k * c / m, x + v + k):
        assert group_parameters(node, PARAMS) is node


def test_core_of_prepare_equals_the_step_bit_for_bit():
    """core(y, xc, prepare(p)) equals the unsplit step exactly at seeded points and parameters."""
    ctl = controller_function(_law())
    rng = np.random.default_rng(3)
    for _ in range(20):
        y = rng.uniform(-2, 2, 2)
        p = rng.uniform(0.1, 5.0, 3)
        xc = list(ctl.initial_state)
        whole = [np.asarray(a.full()) for a in ctl.function(y, xc, p)]
        split = [np.asarray(a.full()) for a in ctl.core(y, xc, ctl.prepare(p))]
        for a, b in zip(whole, split):
            assert np.array_equal(a, b)


def test_split_matches_the_exact_reference():
    """The split step agrees with the 50-digit sympy reference (relative error <= 1e-12)."""
    law = _law()
    ctl = controller_function(law)
    p = list(ctl.nominal_parameters)
    for y in ([0.3, -1.2], [-0.9, 0.4], [1.0, 2.0]):
        got = float(ctl.core(y, list(ctl.initial_state), ctl.prepare(p))[0])
        want = reference_step(law, y, ctl.initial_state, p).u[0]
        assert abs(got - want) <= 1e-12 * abs(want)


def test_parameter_fault_survives_the_split():
    """A zero parameter divisor (m = 0) still sets division_by_zero in the split step."""
    law = _law()
    ctl = controller_function(law)
    p = [3.0, 0.0, 0.5]
    fault = np.asarray(ctl.core([0.2, 0.1], list(ctl.initial_state), ctl.prepare(p))[2].full())
    ref = reference_step(law, [0.2, 0.1], ctl.initial_state, p)
    assert "division_by_zero" in ref.faults_set
    assert tuple(fault.ravel()) == ref.fault


def test_per_step_work_shrinks():
    """The per-step operation count is below that of the unsplit step; prepare does the rest."""
    from codegen.parametric import _count
    ctl = controller_function(_law())
    assert ctl.flops < _count(ctl.function)
    assert ctl.prepare_flops > 0
