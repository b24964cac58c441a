"""The plant of a closed-loop simulation: CasADi RK4 steps from a bond graph's state equations.

:func:`plant_from_graph` derives the state equations of a bond graph
(:func:`bondgraph.assign_causality`, :func:`bondgraph.derive_state_equations`)
and translates them through the explicit sympy → CasADi table
(:func:`codegen.translate.to_casadi`) into two CasADi Functions of SX:

* ``rhs(x, u, w, p) -> xdot``: ``d/dt states``;
* ``outputs(x, u, w, p) -> y``: every declared output.

The inputs are split by role: ``u`` are the **command** inputs (the sources
of the ports with role ``"command"``, set by the controller and held over a
control period), ``w`` the **exogenous** ones (operator, environment and any
other input), whose values a scenario gives as a law ``w = w(t, x, u, p)``
(:mod:`codegen.scenario`). :func:`plant_step` builds one control period of
``substeps`` classical RK4 steps, ``plant_step(x, u, w, t, p)``: the
exogenous laws are evaluated inside every RK4 stage — so a contact spring
``F_env = k*max(x_p - x_c, 0)`` acts at the plant rate, not at the control
rate — while ``u`` and the exogenous inputs without a law (their ``w``
entries, e.g. logged data) are held over the period (zero-order hold).
Time integrals of chosen outputs (a supply rate) are integrated by the same
RK4 steps as extra states (quadratures). :func:`plant_measure` gives the
outputs and the exogenous inputs at a time instant.

The units of the states and inputs (:attr:`Plant.state_units`, shown in a
trajectory's CSV and plots) are found by dimensional analysis
(:mod:`codegen.units`); a unit that does not follow stays blank.

Structural preconditions: the state equations are explicit (an implicit form
— an unsolved algebraic loop, a large mass matrix — raises
:class:`CodegenError` naming the model), every parameter the equations use
has a numeric value, and every name is a C identifier.

Examples
--------
>>> import numpy as np
>>> from bondgraph import load_model
>>> plant = plant_from_graph(load_model("mass_spring_damper"), commands=["F"])
>>> plant.states, plant.commands, plant.exogenous
(('p_M', 'q_K', 'x'), ('F',), ())
>>> step = plant_step(plant, period=1e-3, substeps=10)
>>> x1 = step([0.0, 0.01, 0.01], [0.0], [], 0.0, parameter_vector(plant))[0]
>>> bool(float(x1[0]) < 0.0)                  # the spring pushes the mass back
True

References
----------
Karnopp, Margolis & Rosenberg, *System Dynamics*, ch. 5 (state equations of
causal bond graphs). BIPM, *The International System of Units (SI)*, 9th ed.,
sec. 2.3 (base and coherent derived units; rad = 1). Hairer, Nørsett & Wanner, *Solving Ordinary Differential
Equations I*, sec. II.1 (the classical fourth-order Runge–Kutta method).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np
import sympy

from bondgraph import BondGraph, Expression, PortRole, assign_causality, derive_state_equations
from bondgraph.equations import StateEquations
from bondgraph.parameters import evaluate

from .errors import CodegenError
from .translate import sx_of, to_casadi
from .units import _units

__all__ = ["Plant", "plant_from_graph", "plant_step", "rk4_substep", "plant_measure",
           "parameter_vector", "TIME"]

#: The time symbol of exogenous laws (``t`` is reserved in model files, so no name clashes).
TIME = sympy.Symbol("t", real=True)


@dataclass(frozen=True)
class Plant:
    """The plant of a simulation: state equations as CasADi Functions, with named vectors.

    Attributes
    ----------
    model : str
        The bond graph's name.
    source : str or None
        The model file (for messages).
    states, commands, exogenous, parameters, outputs : tuple of str
        Names of the entries of ``x``, ``u``, ``w``, ``p`` and ``y``.
    output_units : tuple of str
        The declared unit of each output.
    equations : bondgraph.equations.StateEquations
        The state equations (explicit form).
    rhs : casadi.Function
        ``<model>_rhs(x, u, w, p) -> (xdot)``.
    output_function : casadi.Function
        ``<model>_outputs(x, u, w, p) -> (y)``.
    values : mapping of str to float
        The model's numeric parameter values (derived ones resolved).
    state_units, command_units, exogenous_units : tuple of str
        The unit of each state, command and exogenous input, derived by
        dimensional analysis from the declared units of the parameters, inputs
        and outputs (the state equations, the output equations and the stored
        energy in J; see :func:`unit_dimension` for the unit texts read); ``""``
        where it cannot be derived. A state equal to a declared output of the
        same dimension shows that output's unit text (``rad``).
    """

    model: str
    source: str | None
    states: tuple[str, ...]
    commands: tuple[str, ...]
    exogenous: tuple[str, ...]
    parameters: tuple[str, ...]
    outputs: tuple[str, ...]
    output_units: tuple[str, ...]
    equations: StateEquations
    rhs: Any
    output_function: Any
    values: Mapping[str, float]
    state_units: tuple[str, ...] = ()
    command_units: tuple[str, ...] = ()
    exogenous_units: tuple[str, ...] = ()

    def symbol(self, name: str) -> sympy.Symbol:
        """The sympy symbol of a state, input, parameter or output called ``name``."""
        eq = self.equations
        for group in (eq.states, eq.inputs, eq.parameters, eq.outputs):
            for s in group:
                if s.name == name:
                    return s
        raise CodegenError(f"model '{self.model}': no state, input, parameter or output "
                           f"'{name}'")

    def output_expression(self, name: str) -> sympy.Expr:
        """The declared output ``name`` in the states and inputs."""
        return self.equations.output_map[self.outputs.index(name)]

    def describe(self) -> str:
        """A short text: the vectors of the plant."""
        return "\n".join([
            f"plant of '{self.model}': {len(self.states)} states",
            f"  x = ({', '.join(self.states)})",
            f"  u = ({', '.join(self.commands)})  [commands, held over a control period]",
            f"  w = ({', '.join(self.exogenous)})  [exogenous, from the scenario]",
            f"  y = ({', '.join(self.outputs)})"])

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"model": self.model, "states": list(self.states),
                "commands": list(self.commands), "exogenous": list(self.exogenous),
                "parameters": list(self.parameters), "outputs": list(self.outputs),
                "output_units": list(self.output_units),
                "state_units": list(self.state_units),
                "command_units": list(self.command_units),
                "exogenous_units": list(self.exogenous_units),
                "rhs": [str(e) for e in self.equations.rhs],
                "output_map": [str(e) for e in self.equations.output_map],
                "values": dict(self.values)}


def _where(graph: BondGraph) -> str:
    return graph.source or f"model '{graph.name}'"


def plant_from_graph(graph: BondGraph, *, commands: Sequence[str] | None = None,
                     equations: StateEquations | None = None) -> Plant:
    """The plant of a bond graph, its inputs split into commands and exogenous inputs.

    Parameters
    ----------
    graph : BondGraph
        The machine.
    commands : sequence of str, keyword-only, optional
        The command inputs in the order of the controller's ``u`` vector;
        default: the elements of the ports with role ``"command"``, in port order.
    equations : StateEquations, keyword-only, optional
        Already derived state equations of ``graph`` (derived when omitted).

    Returns
    -------
    Plant

    Raises
    ------
    CodegenError
        The equations are implicit, a command is not an input of the
        equations, or a parameter the equations use has no numeric value.
    """
    where = _where(graph)
    eq = equations if equations is not None else derive_state_equations(
        graph, assign_causality(graph))
    if eq.form != "explicit":
        raise CodegenError(
            f"{where}: the state equations of '{graph.name}' are implicit (loop variables "
            f"{', '.join(map(str, eq.loop_variables))}); the RK4 plant needs the explicit form "
            f"dx/dt = f(x, u) — remove the algebraic loop or the dependent storage")
    inputs = [s.name for s in eq.inputs]
    if commands is None:
        commands = [p.element for p in graph.ports if p.role is PortRole.COMMAND]
    commands = [str(c) for c in commands]
    unknown = [c for c in commands if c not in inputs]
    if unknown:
        raise CodegenError(f"{where}: command(s) {', '.join(unknown)} are not inputs of the state "
                           f"equations of '{graph.name}'; the inputs are "
                           f"{', '.join(inputs) or 'none'}")
    if len(set(commands)) != len(commands):
        raise CodegenError(f"{where}: commands {commands} name an input more than once")
    exogenous = [i for i in inputs if i not in commands]
    by_name = {s.name: s for s in eq.inputs}
    u = tuple(by_name[c] for c in commands)
    w = tuple(by_name[c] for c in exogenous)
    used = set().union(*(e.free_symbols for e in (*eq.rhs, *eq.output_map)))
    values = _values(graph)
    missing = sorted(s.name for s in eq.parameters if s in used and s.name not in values)
    if missing:
        raise CodegenError(f"{where}: parameter(s) {', '.join(missing)} have no numeric value; "
                           f"the simulation needs one — give them a value in [parameters]")
    prefix = _c_name(graph.name)
    groups = [eq.states, u, w, eq.parameters]
    names = ["x", "u", "w", "p"]
    rhs = to_casadi([eq.rhs], groups, name=f"{prefix}_rhs", input_names=names,
                    output_names=["xdot"])
    outputs = to_casadi([eq.output_map], groups, name=f"{prefix}_outputs",
                        input_names=names, output_names=["y"])
    units = {o.name: o.unit for o in graph.outputs}
    derived = _units(graph, eq)
    return Plant(model=graph.name, source=graph.source,
                 states=tuple(s.name for s in eq.states), commands=tuple(commands),
                 exogenous=tuple(exogenous), parameters=tuple(s.name for s in eq.parameters),
                 outputs=tuple(s.name for s in eq.outputs),
                 output_units=tuple(units.get(s.name, "") for s in eq.outputs),
                 equations=eq, rhs=rhs, output_function=outputs, values=dict(values),
                 state_units=tuple(derived.get(s.name, "") for s in eq.states),
                 command_units=tuple(derived.get(c, "") for c in commands),
                 exogenous_units=tuple(derived.get(c, "") for c in exogenous))


def _c_name(name: str) -> str:
    text = "".join(c if c.isalnum() or c == "_" else "_" for c in name)
    return text if text[:1].isalpha() else f"m_{text}"


def _values(graph: BondGraph, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """Numeric parameter values, ``overrides`` replacing declared values before derivation."""
    params = {p.name: p for p in graph.parameters}
    for name, value in (overrides or {}).items():
        number = sympy.Float(float(value))
        params[name] = dataclasses.replace(params[name], value=Expression(repr(value), number))
    out = {}
    for name, p in params.items():
        if p.value is None:
            continue
        v = evaluate(p.value.value, params)
        if v is not None:
            out[name] = v
    return out


def parameter_vector(plant: Plant, graph: BondGraph | None = None,
                     mismatch: Mapping[str, float] | None = None) -> np.ndarray:
    """The plant's parameter vector ``p``: the model's values, ``mismatch`` applied.

    Parameters
    ----------
    plant : Plant
    graph : BondGraph, optional
        Needed with ``mismatch`` (derived parameters are re-derived from the
        changed values).
    mismatch : mapping of str to float, optional
        Plant-only parameter values that differ from the model's.

    Returns
    -------
    numpy.ndarray
        One value per ``plant.parameters`` (NaN for a parameter without a
        value; the equations do not use such parameters).

    Raises
    ------
    CodegenError
        A mismatched name is not a parameter, or ``graph`` is missing.
    """
    values = dict(plant.values)
    if mismatch:
        if graph is None:
            raise CodegenError("parameter_vector: mismatch needs the graph, to re-derive the "
                               "derived parameters; pass graph=")
        unknown = sorted(set(mismatch) - set(plant.parameters))
        if unknown:
            raise CodegenError(f"model '{plant.model}': mismatch of {', '.join(unknown)}, which "
                               f"are not parameters; the parameters are "
                               f"{', '.join(plant.parameters)}")
        values = _values(graph, mismatch)
    return np.array([values.get(n, np.nan) for n in plant.parameters], dtype=float)


def _exogenous_sx(plant: Plant, laws: Mapping[str, sympy.Expr] | None, x, u, w, t, p):
    """SX of the exogenous inputs at (t, x, u, p); an input without a law is its held ``w``."""
    laws = laws or {}
    eq = plant.equations
    symbols = {TIME: t}
    symbols.update({s: x[i] for i, s in enumerate(eq.states)})
    symbols.update({plant.symbol(c): u[i] for i, c in enumerate(plant.commands)})
    symbols.update({s: p[i] for i, s in enumerate(eq.parameters)})
    out = []
    for name in plant.exogenous:
        law = laws.get(name)
        out.append(w[len(out)] if law is None else sx_of(law, symbols))
    return ca.vertcat(*out) if out else ca.SX(0, 1)


def _check_integrals(plant: Plant, integrals: Sequence[str]) -> list[int]:
    index = []
    for name in integrals:
        if name not in plant.outputs:
            raise CodegenError(f"model '{plant.model}': cannot integrate '{name}', which is not a "
                               f"declared output; the outputs are {', '.join(plant.outputs)}")
        index.append(plant.outputs.index(name))
    return index


def _symbols(plant: Plant):
    nx, nu, np_ = len(plant.states), len(plant.commands), len(plant.parameters)
    return (ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("w", len(plant.exogenous)),
            ca.SX.sym("t"), ca.SX.sym("p", np_))


def rk4_substep(plant: Plant, *, exogenous: Mapping[str, sympy.Expr] | None = None,
                integrals: Sequence[str] = (), name: str | None = None):
    """One classical RK4 step of the plant, its step size an input.

    Returns the CasADi Function ``<name>(xa, u, w, t, p, h) -> (xa_next)`` on
    the augmented state ``xa = (x, ∫y_i)`` for the outputs named in
    ``integrals``; ``w`` holds the exogenous inputs that have no law.
    """
    index = _check_integrals(plant, integrals)
    x, u, w_held, t, p = _symbols(plant)
    nx = x.numel()
    xa = ca.SX.sym("xa", nx + len(index))
    h = ca.SX.sym("h")

    def f(state, time):
        xs = state[:nx]
        w = _exogenous_sx(plant, exogenous, xs, u, w_held, time, p)
        dx = plant.rhs(xs, u, w, p)
        if not index:
            return dx
        y = plant.output_function(xs, u, w, p)
        return ca.vertcat(dx, *[y[i] for i in index])

    k1 = f(xa, t)
    k2 = f(xa + h / 2 * k1, t + h / 2)
    k3 = f(xa + h / 2 * k2, t + h / 2)
    k4 = f(xa + h * k3, t + h)
    nxt = xa + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    fname = name or f"{_c_name(plant.model)}_rk4"
    return ca.Function(fname, [xa, u, w_held, t, p, h], [nxt], ["xa", "u", "w", "t", "p", "h"],
                       ["xa_next"],
                       {"cse": True})


def plant_step(plant: Plant, *, period: float, substeps: int = 10,
               exogenous: Mapping[str, sympy.Expr] | None = None,
               integrals: Sequence[str] = (), name: str | None = None):
    """One control period of the plant: ``substeps`` RK4 steps with the command held.

    Parameters
    ----------
    plant : Plant
    period : float, keyword-only
        The control period T in seconds (the RK4 step is ``T/substeps``).
    substeps : int, keyword-only
        RK4 steps per period (default 10: a 10 kHz plant under a 1 kHz controller).
    exogenous : mapping of str to sympy.Expr, keyword-only, optional
        The law of each exogenous input in :data:`TIME`, the states, the
        commands and the parameters (their symbols in ``plant.equations``),
        evaluated in every RK4 stage; an input without a law takes its
        value from the ``w`` input, held over the period (zero-order hold).
    integrals : sequence of str, keyword-only
        Declared outputs whose time integrals over the period are returned too.
    name : str, keyword-only, optional
        The Function's name (default ``<model>_plant_step``).

    Returns
    -------
    casadi.Function
        ``(x, u, w, t, p) -> (x_next, q)``: the state at ``t + T`` and the
        integrals of the ``integrals`` outputs over ``[t, t + T]``; ``w`` has
        one entry per exogenous input (used only where there is no law).

    Raises
    ------
    CodegenError
        ``period`` or ``substeps`` is not positive, or an integral names no output.
    """
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise CodegenError(f"plant_step: substeps={substeps!r}; expected an integer >= 1")
    if not (float(period) > 0 and np.isfinite(float(period))):
        raise CodegenError(f"plant_step: period={period!r}; expected a positive time in s")
    sub = rk4_substep(plant, exogenous=exogenous, integrals=integrals)
    x, u, w, t, p = _symbols(plant)
    h = float(period) / int(substeps)
    xa = ca.vertcat(x, ca.SX.zeros(len(integrals), 1))
    for k in range(int(substeps)):
        xa = sub(xa, u, w, t + k * h, p, h)
    nx = x.numel()
    fname = name or f"{_c_name(plant.model)}_plant_step"
    return ca.Function(fname, [x, u, w, t, p], [xa[:nx], xa[nx:]], ["x", "u", "w", "t", "p"],
                       ["x_next", "q"])


def plant_measure(plant: Plant, *, exogenous: Mapping[str, sympy.Expr] | None = None,
                  name: str | None = None):
    """The declared outputs and the exogenous inputs at one instant.

    Returns the CasADi Function ``(x, u, w, t, p) -> (y, w_used)``: every
    declared output (``plant.outputs`` order) and the value of every exogenous
    input (``plant.exogenous`` order) — its law where it has one, else the
    given ``w`` — as in :func:`plant_step`.
    """
    x, u, w_held, t, p = _symbols(plant)
    w = _exogenous_sx(plant, exogenous, x, u, w_held, t, p)
    y = plant.output_function(x, u, w, p)
    fname = name or f"{_c_name(plant.model)}_measure"
    return ca.Function(fname, [x, u, w_held, t, p], [y, w], ["x", "u", "w", "t", "p"],
                       ["y", "w_used"],
                       {"cse": True})
