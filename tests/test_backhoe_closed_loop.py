"""The backhoe seed in closed loop (issue 6 acceptance): both locked-system designs dig.

The compiled controller (coordination through the joystick motors, Eq 18/19;
the locked-system law through the spool forces, order 4 = Eq 21-29, order 2 =
Eq 33) runs against the plant of the same bond graph in the scenario ``dig``:
the hand (an impedance on each joystick axis) moves the stick cylinder out
into a buried obstacle at x1 = 15 mm and curls the bucket, from a coordination
error E(0) = (2 mm, -1 mm). The order-2 design is the same file with its one
``order`` line changed. One synthesis, build and run per design.

Measured from the trajectory itself (not from the metrics module): the
coordination error E_i = alpha_i q_i - x_i from the joystick and cylinder
positions, the obstacle force, the fault flags.
"""


import numpy as np
import pytest

from bondgraph.parameters import parameter_values
from codegen.closed_loop import synthesized_controller
from codegen.simulate import simulate
from backhoe_laws import backhoe_law, backhoe_model

_RUNS: dict = {}


@pytest.fixture(scope="module")
def dig(tmp_path_factory):
    """``dig(order)``: (graph, run) of the scenario ``dig`` with that locked-system design."""
    def get(order):
        if order not in _RUNS:
            g, law = backhoe_model(order), backhoe_law(order)
            root = tmp_path_factory.mktemp(f"backhoe_order{order}")
            setup = synthesized_controller(law, g, root / "c")
            _RUNS[order] = g, simulate(
                g, setup.controller, "dig", controller_parameters=setup.parameters,
                xc0=setup.xc0, measured=setup.measured, commands=setup.commands,
                controller_state_names=setup.state_names, build_dir=root / "b")
        return _RUNS[order]
    return get


def _value(g, name):
    return parameter_values(g)[name]


@pytest.mark.slow
@pytest.mark.parametrize("order", [4, 2])
def test_dig_coordinates_both_axes(order, dig):
    """From E(0) = (2, -1) mm, |E_i| stays below 2% of the axis's stroke after 0.5 s."""
    g, run = dig(order)
    t = run.t
    for i, e0 in ((1, 2e-3), (2, -1e-3)):
        q, x = run.column(f"q{i}", "y"), run.column(f"x{i}", "y")
        e = _value(g, f"alpha_{i}") * q - x
        assert abs(e[0] - e0) < 1e-12
        stroke = x.max() - x.min()
        assert stroke > 0.01                        # the arm really moves (> 10 mm)
        assert np.abs(e[t >= 0.5]).max() < 0.02 * stroke, (i, np.abs(e[t >= 0.5]).max())


@pytest.mark.slow
@pytest.mark.parametrize("order", [4, 2])
def test_dig_pushes_into_the_obstacle_without_fault(order, dig):
    """The stick ends past x_obst against the obstacle (> 100 N, held for the last second); no fault."""
    g, run = dig(order)
    t = run.t
    x1, f = run.column("x1", "y"), run.column("F_env1", "y")
    assert x1[-1] > _value(g, "x_obst")
    assert f[t >= run.t[-1] - 1.0].min() > 100.0
    assert not run.fault.any()
