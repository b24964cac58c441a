"""The pneumatic seed in free motion (issue 6 acceptance: coordination in free motion).

The compiled controller runs against the plant of the same bond graph in the
``free`` scenario of both thermodynamic variants: the slave starts 2 mm behind
the master, the operator pushes and pulls the amplified (eta = 10) tool back and
forth. Measured from the trajectory itself (not from the metrics module): the
coordination error E = x_m - x_s against the master's motion, the flywheel
against its threshold, and the passivity audit.
"""

import numpy as np
import pytest

from bondgraph import load_model
from codegen.closed_loop import synthesized_controller
from codegen.simulate import simulate
from synthesis import synthesize


@pytest.mark.slow
@pytest.mark.parametrize("model", ["pneumatic_teleop_1dof", "pneumatic_teleop_1dof_adiabatic"])
def test_free_motion_coordination(model, tmp_path):
    """E(0) = 2 mm falls below 0.5 mm within 0.3 s; after 1 s |E| < 2% of the master's motion."""
    g = load_model(model)
    law = synthesize(g)
    setup = synthesized_controller(law, g, tmp_path / "c")
    run = simulate(g, setup.controller, "free", controller_parameters=setup.parameters,
                   xc0=setup.xc0, measured=setup.measured, commands=setup.commands,
                   controller_state_names=setup.state_names, build_dir=tmp_path / "b")
    x_m, x_s = run.column("x_m", "y"), run.column("x_s", "y")
    e = x_m - x_s
    assert abs(e[0] - 0.002) < 1e-12
    early = (run.t > 0.3) & (run.t < 0.4)
    assert np.max(np.abs(e[early])) < 0.5e-3
    late = run.t >= 1.0
    travel = (np.max(x_m[late]) - np.min(x_m[late])) / 2
    assert travel > 0.01                                   # the tool really moves (> 1 cm)
    assert np.max(np.abs(e[late])) < 0.02 * travel
    fw = run.column("xdot_f", "xc")
    threshold = next(v for p, v in law.parameters if p.name == "fw_o")
    assert np.min(fw) > threshold                          # the tank never empties
    assert not run.fault.any()
