"""The pneumatic seed in closed loop (issue 6 acceptance), both thermodynamic variants.

The compiled controller runs against the plant of the same bond graph; one
synthesis and one controller build per variant serve both scenarios:

* ``free``: the slave starts 2 mm behind the master, the operator pushes and
  pulls the amplified (eta = 10) tool back and forth — coordination in free motion;
* ``wall``: hard contact — the wall force settles at (eta + 1) F_h (Eq 49/50).

Measured from the trajectory itself (not from the metrics module): the
coordination error E = x_m - x_s against the master's motion, the wall force
against the operator force, the flywheel against its threshold, the fault flags.
"""

import numpy as np
import pytest

from bondgraph import load_model
from codegen.closed_loop import synthesized_controller
from codegen.simulate import simulate
from synthesis import synthesize

MODELS = ["pneumatic_teleop_1dof", "pneumatic_teleop_1dof_adiabatic"]


_SETUPS: dict = {}
_RUNS: dict = {}


@pytest.fixture(scope="module")
def run_of(tmp_path_factory):
    """``run_of(model, scenario)``: the closed-loop run, one synthesis and build per model."""
    def get(model, scenario):
        if model not in _SETUPS:
            g = load_model(model)
            law = synthesize(g)
            root = tmp_path_factory.mktemp(model)
            _SETUPS[model] = (g, law, synthesized_controller(law, g, root / "c"), root)
        if (model, scenario) not in _RUNS:
            g, law, setup, root = _SETUPS[model]
            _RUNS[model, scenario] = simulate(
                g, setup.controller, scenario, controller_parameters=setup.parameters,
                xc0=setup.xc0, measured=setup.measured, commands=setup.commands,
                controller_state_names=setup.state_names, build_dir=root / "b")
        return _RUNS[model, scenario]
    return get


def _parameter(model, name):
    return next(v for p, v in _SETUPS[model][1].parameters if p.name == name)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_free_motion_coordination(model, run_of):
    """E(0) = 2 mm falls below 0.5 mm within 0.3 s; after 1 s |E| < 2% of the master's motion."""
    run = run_of(model, "free")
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
    assert np.min(fw) > _parameter(model, "fw_o")          # the tank never empties
    assert not run.fault.any()


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_force_amplification_at_a_wall(model, run_of):
    """Hard contact, eta = 10: the wall force settles at (eta + 1) F_h within 5%, no fault."""
    run = run_of(model, "wall")
    eta = _parameter(model, "eta")
    late = run.t >= run.t[-1] - 0.2
    f_h = run.column("F_h", "w")[late]
    f_es = run.column("F_es", "w")[late]
    ratio = -np.mean(f_es) / np.mean(f_h)
    assert eta == 10.0 and abs(ratio / (eta + 1) - 1) < 0.05
    assert not run.fault.any()
