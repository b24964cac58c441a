"""codegen — numbers and code: sympy → CasADi → C, compilation, loading.

* :mod:`codegen.translate`: sympy expressions and matrices → named
  ``casadi.Function`` of SX through an explicit table (:func:`to_casadi`,
  :func:`sx_of`);
* :mod:`codegen.cbuild`: C source and header without dynamic memory
  (:func:`generate_c`), a shared library built with gcc (:func:`build_shared`)
  and loaded with ctypes (:func:`load`) — three separate steps;
* :mod:`codegen.controller`: the discretised, guarded controller step of a
  control law as one CasADi Function (:func:`controller_function`) and its
  high-precision sympy reference (:func:`reference_step`);
* :mod:`codegen.artifacts`: the controller's files — C source, documented
  header, example ``main.c``, ``Makefile``, ``manifest.json``
  (:func:`write_controller`), built (:func:`build_controller`) and validated
  against the reference (:func:`validate_controller`);
* :mod:`codegen.plant`: the plant's RK4 step over a control period from the
  bond graph's state equations (:func:`plant_from_graph`, :func:`plant_step`);
* :mod:`codegen.scenario`: the ``[scenarios]`` of a model file (:func:`read_scenario`);
* :mod:`codegen.simulate`: the closed loop — compiled controller under zero-order
  hold, RK4 plant, both in one generated C loop (:func:`simulate` → :class:`Trajectory`);
* :mod:`codegen.closed_loop`: the synthesized law's controller compiled and set up
  for the simulation, with the certified storage for the passivity audit
  (:func:`synthesized_controller`);
* :mod:`codegen.metrics`, :mod:`codegen.plots`: coordination error, passivity
  audit, agreement with a predicted law; CSV and PNG plots;
* :mod:`codegen.errors`: ``CodegenError`` → ``UnsupportedExpression``,
  ``BuildError``.

Depends on :mod:`bondgraph`, :mod:`synthesis`, casadi and numpy.

Examples
--------
>>> import sympy
>>> from codegen import to_casadi
>>> x = sympy.Symbol("x")
>>> float(to_casadi([sympy.Abs(x)], [(x,)], name="absolute")(-2.5))
2.5
"""

from .cbuild import (CompiledFunction, FunctionInfo, GeneratedCode, build_shared,
                     dynamic_memory_calls, generate_c, load)
from .artifacts import (Artifacts, Validation, build_controller, validate_controller,
                        write_controller)
from .controller import (Channel, ControllerFunction, StepValues, controller_function,
                         reference_step)
from .closed_loop import ControllerSetup, audit_storage, synthesized_controller
from .errors import BuildError, CodegenError, ScenarioError, UnsupportedExpression
from .metrics import Agreement, Metrics, agreement, compute_metrics, write_metrics
from .plant import Plant, plant_from_graph, plant_measure, plant_step
from .scenario import Scenario, default_scenarios, read_scenario
from .simulate import Trajectory, compile_controller, simulate
from .translate import sx_of, to_casadi

__all__ = [
    "to_casadi", "sx_of",
    "generate_c", "build_shared", "load", "dynamic_memory_calls",
    "GeneratedCode", "FunctionInfo", "CompiledFunction",
    "CodegenError", "UnsupportedExpression", "BuildError",
    "controller_function", "reference_step", "ControllerFunction", "StepValues", "Channel",
    "write_controller", "build_controller", "validate_controller", "Artifacts", "Validation",
    "ScenarioError", "Plant", "plant_from_graph", "plant_step", "plant_measure", "Scenario",
    "read_scenario", "default_scenarios", "Trajectory", "simulate", "compile_controller",
    "Metrics", "compute_metrics", "agreement", "Agreement", "write_metrics",
    "ControllerSetup", "synthesized_controller", "audit_storage",
]
