"""Notebook rendering: LaTeX of the result objects, SVG of a bond graph, one-call trajectory plots."""

import functools
import re
import xml.etree.ElementTree as ET
from types import MappingProxyType

import numpy as np
import pytest
import sympy
from matplotlib.figure import Figure

from bondgraph import load_model, loads_model
from bondgraph.causality import assign_causality
from bondgraph.equations import derive_state_equations
from bondgraph.inverse import derive_inverse
from bondsynth.cli import main
from codegen.errors import CodegenError
from codegen.plots import plot_trajectory
from codegen.simulate import Trajectory
from conftest import MODEL_FILES, ROOT

MODELS = [p.stem for p in MODEL_FILES]
SVG = "{http://www.w3.org/2000/svg}"


@functools.cache
def equations(name):
    g = load_model(name)
    return derive_state_equations(g, assign_causality(g))


@functools.cache
def latex(name):
    return equations(name).to_latex()


@functools.cache
def servo_law():
    """A synthesized law whose composite certificate has a part name with ``_`` and spaces."""
    from synthesis import synthesize

    return synthesize(load_model("handwheel_servo_ram"))


def msd_certificate():
    from synthesis.passivity import System, verify_passivity

    p, F = sympy.symbols("p F", real=True)
    m, b = sympy.symbols("m b", positive=True)
    system = System(states=(p,), inputs=(F,), rhs=sympy.Matrix([F - b * p / m]))
    return verify_passivity(system, p**2 / (2 * m), F * p / m).certificate


def balanced(tex: str) -> bool:
    """Braces (other than ``\\{``, ``\\}``) and ``\\begin``/``\\end`` environments nest properly."""
    depth, stack = 0, []
    for token in re.finditer(r"\\[{}]|\\(begin|end)\{(\w+)\}|[{}]", tex):
        text = token.group(0)
        if text in ("\\{", "\\}"):
            continue
        if token.group(1) == "begin":
            stack.append((token.group(2), depth))
        elif token.group(1) == "end":
            if not stack or stack.pop() != (token.group(2), depth):
                return False
        elif text == "{":
            depth += 1
        else:
            depth -= 1
            if depth < 0:
                return False
    return depth == 0 and not stack


def display_body(text: str) -> str:
    """The LaTeX inside Jupyter's ``$$…$$``."""
    assert isinstance(text, str) and text.startswith("$$") and text.endswith("$$")
    return text[2:-2]


# -- StateEquations ---------------------------------------------------------------------------

def test_state_equations_repr_latex_is_to_latex_as_display_math():
    """_repr_latex_ is to_latex() between $$ delimiters, an aligned block."""
    eqs = equations("mass_spring_damper")
    body = display_body(eqs._repr_latex_())
    assert body == eqs.to_latex()
    assert body.startswith("\\begin{aligned}") and body.endswith("\\end{aligned}")


@pytest.mark.parametrize("name", MODELS)
def test_state_equations_latex_has_every_state_derivative(name):
    """Every state appears as \\dot{x} on the left of its row, and the LaTeX is balanced."""
    eqs = equations(name)
    tex = latex(name)
    for x in eqs.states:
        assert f"\\dot{{{sympy.latex(x)}}} &= " in tex, x
    assert balanced(tex)


@pytest.mark.parametrize("name", MODELS)
def test_state_equations_latex_carries_every_rhs_and_output(name):
    """sympy.latex of each right-hand side and output map is the right side of its row."""
    eqs = equations(name)
    rows = latex(name).split("\n")[1:-1]
    for x, f in zip(eqs.states, eqs.rhs):
        assert f"\\dot{{{sympy.latex(x)}}} &= {sympy.latex(f)}" in rows[eqs.states.index(x)]
    for y, h in zip(eqs.outputs, eqs.output_map):
        assert any(r.rstrip(" \\") == f"{sympy.latex(y)} &= {sympy.latex(h)}" for r in rows), y


def test_implicit_state_equations_latex_shows_the_mass_matrix_row():
    """An unsolved loop adds the row M z' = F with the loop variable in z and the forcing."""
    text = (ROOT / "models" / "rr_algebraic_loop.toml").read_text()
    g = loads_model(text.replace('effort = "R_shunt*f"', 'effort = "R_shunt*(f + sin(f))"'))
    eqs = derive_state_equations(g, assign_causality(g))
    tex = eqs.to_latex()
    assert eqs.form == "implicit"
    assert f"M = {sympy.latex(eqs.mass_matrix)}" in tex
    assert f"F = {sympy.latex(eqs.forcing)}" in tex
    assert sympy.latex(sympy.Matrix(eqs.unknowns).T) in tex and balanced(tex)


def test_cli_equations_latex_prints_the_method(capsys):
    """bondsynth equations --latex prints StateEquations.to_latex() of the model."""
    assert main(["equations", "rlc_circuit", "--latex"]) == 0
    assert capsys.readouterr().out == latex("rlc_circuit") + "\n"


# -- InverseModel -----------------------------------------------------------------------------

def test_inverse_latex_has_law_path_states_and_zero_dynamics():
    """The inverse's rows: each input's law, each path state, each zero-dynamics derivative."""
    inv = derive_inverse(load_model("mass_spring_damper"), outputs="x", inputs="F")
    tex = display_body(inv._repr_latex_())
    assert tex == inv.to_latex() and balanced(tex)
    for u, e in inv.law.items():
        assert f"{sympy.latex(sympy.Symbol(u))} &= {sympy.latex(e)}" in tex
    for x, e in inv.state_map.items():
        assert f"{sympy.latex(x)} &= {sympy.latex(e)}" in tex
    for x, e in zip(inv.zero_dynamics_states, inv.zero_dynamics):
        assert f"\\dot{{{sympy.latex(x)}}} &= {sympy.latex(e)}" in tex


def test_inverse_latex_without_zero_dynamics_has_no_dotted_row():
    """An inverse that fixes every state (rlc charge by V_s) has no \\dot row."""
    inv = derive_inverse(load_model("rlc_circuit"), outputs="charge", inputs="V_s")
    tex = inv.to_latex()
    assert inv.zero_dynamics_states == () and "\\dot" not in tex
    assert f"V_{{s}} &= {sympy.latex(inv.law['V_s'])}" in tex


# -- ControlLaw and certificates --------------------------------------------------------------

def test_control_law_repr_latex_shows_every_definition_and_command():
    """The synthesized law's LaTeX carries each definition and command expression."""
    law = servo_law()
    tex = display_body(law._repr_latex_())
    assert tex == law.to_latex() and balanced(tex)
    for d in law.definitions:
        assert f"{sympy.latex(d.symbol)} &:= {sympy.latex(d.expr)}" in tex
    for c in law.commands:
        assert f"&= {sympy.latex(c.expr)}" in tex


def test_passivity_certificate_repr_latex_shows_the_identity():
    """The certificate's LaTeX has its R, storage and supply."""
    cert = msd_certificate()
    tex = display_body(cert._repr_latex_())
    assert tex == cert.to_latex() and balanced(tex)
    for part in (cert.R, cert.storage.expr, cert.supply.expr):
        assert sympy.latex(part) in tex


def test_composite_certificate_latex_names_parts_and_their_dissipation():
    """Each part of the synthesized law's certificate appears with W_i, s_i and w_i D_i."""
    cert = servo_law().certificate
    tex = display_body(cert._repr_latex_())
    assert tex == cert.to_latex() and balanced(tex)
    assert f"W &= {sympy.latex(cert.storage.expr)}" in tex
    for p in cert.parts:
        tag = "\\mathrm{" + p.name.replace("_", "\\_").replace(" ", "\\ ") + "}"
        assert f"W_{{{tag}}} &= {sympy.latex(p.certificate.storage.expr)}" in tex
        assert f"D_{{{tag}}} &= {sympy.latex(cert.dissipation_by_part()[p.name])}" in tex


def test_composite_certificate_latex_shows_weights_and_connections():
    """Lemma 1's weight gamma_1 multiplies B's dissipation; each connection is a := row."""
    from synthesis.compose import lemma1
    from synthesis.passivity import System, verify_passivity

    p, q, u1, u2, w1, w2 = sympy.symbols("p q u1 u2 w1 w2", real=True)
    m, k, b, g1, g2 = sympy.symbols("m k b gamma_1 gamma_2", positive=True)
    a = verify_passivity(System((p,), (u1, u2), sympy.Matrix([u1 + g1 * u2 - b * p / m])),
                         p**2 / (2 * m), u1 * p / m + g1 * u2 * p / m).certificate
    bb = verify_passivity(System((q,), (w1, w2), sympy.Matrix([g2 * w2 - w1])),
                          k * q**2 / 2, -w1 * k * q + g2 * w2 * k * q).certificate
    tex = lemma1(a, bb, gamma1=g1, connections={u2: k * q, w1: p / m}).to_latex()
    assert "\\gamma_{1} D_{\\mathrm{B}} &= 0" in tex
    assert "D_{\\mathrm{A}} &= \\frac{b p^{2}}{m^{2}}" in tex
    assert "u_{2} &:= k q" in tex and "w_{1} &:= \\frac{p}{m}" in tex


# -- BondGraph --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", MODELS)
def test_bond_graph_repr_svg_is_a_well_formed_svg_document(name):
    """_repr_svg_ is XML with an <svg> root whose title is the model's name."""
    g = load_model(name)
    root = ET.fromstring(g._repr_svg_())
    assert root.tag == f"{SVG}svg" and root.find(f"{SVG}title").text == g.name


def test_bond_graph_repr_svg_draws_every_element():
    """Each element is one <g class="element"> titled with its label."""
    g = load_model("hydraulic_teleop_1dof")
    root = ET.fromstring(g._repr_svg_())
    groups = [e for e in root.iter(f"{SVG}g") if e.get("class") == "element"]
    titles = {e.find(f"{SVG}title").text.split("\n")[0].split(" ")[0] for e in groups}
    assert len(groups) == len(g.elements)
    assert {e.label for e in g.elements} <= titles


# -- Trajectory plots -------------------------------------------------------------------------

def synthetic_run() -> Trajectory:
    """Two states, a command and an output named like a state, with distinct data and units."""
    t = np.linspace(0.0, 1.0, 21)
    empty = np.zeros((21, 0))
    return Trajectory(
        model="m", scenario="s", engine="python", t=t,
        x=np.column_stack([np.sin(t), t**2]), y=empty, u=np.column_stack([np.cos(t)]),
        w=empty, xc=empty, fault=empty, outputs=np.column_stack([3 * t]), integrals=empty,
        names=MappingProxyType({"x": ("p_M", "x"), "u": ("F",), "outputs": ("x",)}),
        units=MappingProxyType({"x": ("N*s", "m"), "u": ("N",), "outputs": ("mm",)}),
        period=0.05, substeps=1, wall_time=0.0)


def test_default_plot_has_one_axis_per_state_and_output():
    """No names: a Figure with one axis for each state, then each output, units in the labels."""
    fig = plot_trajectory(synthetic_run())
    assert isinstance(fig, Figure)
    assert [a.get_ylabel() for a in fig.axes] == ["p_M [N*s]", "x [m]", "x [mm]"]
    assert fig.axes[-1].get_xlabel() == "time t [s]"


def test_named_signals_get_one_axis_each_with_the_data():
    """Given names: one axis each, in order, holding that signal's samples."""
    run = synthetic_run()
    fig = plot_trajectory(run, ["F", "x.x", "x"])
    assert [a.get_ylabel() for a in fig.axes] == ["F [N]", "x [m]", "x [mm]"]
    np.testing.assert_array_equal(fig.axes[1].lines[0].get_ydata(), run.x[:, 1])
    np.testing.assert_array_equal(fig.axes[2].lines[0].get_ydata(), run.outputs[:, 0])


def test_commands_are_drawn_as_the_held_staircase():
    """A command's line steps after each sample (zero-order hold)."""
    line = plot_trajectory(synthetic_run(), ["F"]).axes[0].lines[0]
    assert line.get_drawstyle() == "steps-post"


def test_unknown_signal_raises_naming_it():
    """A name that is not in the trajectory is a CodegenError naming it and the choices."""
    with pytest.raises(CodegenError, match=r"'nope'.*x\.p_M"):
        plot_trajectory(synthetic_run(), ["nope"])


def test_given_axes_are_drawn_on():
    """ax=: the signals go to the given axes, and the figure returned is theirs."""
    fig = Figure()
    axes = fig.subplots(2, 1)
    assert plot_trajectory(synthetic_run(), ["x.p_M", "F"], ax=axes) is fig
    assert [a.get_ylabel() for a in axes] == ["p_M [N*s]", "F [N]"]


def test_wrong_number_of_axes_raises():
    """ax= with a different number of axes than signals is a CodegenError."""
    fig = Figure()
    with pytest.raises(CodegenError, match="1 axes given for 2 signals"):
        plot_trajectory(synthetic_run(), ["x.p_M", "F"], ax=fig.add_subplot())


def test_path_also_writes_a_png(tmp_path):
    """path=: the figure is written as a PNG file as well."""
    out = tmp_path / "run.png"
    plot_trajectory(synthetic_run(), path=out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_trajectory_plot_delegates_to_plot_trajectory():
    """Trajectory.plot(names) draws what plot_trajectory draws."""
    run = synthetic_run()
    fig = run.plot(["x"])
    assert [a.get_ylabel() for a in fig.axes] == ["x [mm]"]
    np.testing.assert_array_equal(fig.axes[0].lines[0].get_ydata(), run.outputs[:, 0])


def test_plot_of_a_simulated_run():
    """A real closed-loop run plots its three states and its output in one call."""
    import casadi as ca

    from bondgraph import dump_model
    from codegen.simulate import simulate

    text = dump_model(load_model("mass_spring_damper")).replace(
        'role = "operator"', 'role = "command"')
    graph = loads_model(text + "\n[scenarios.hold]\nduration = 0.1\n"
                               "initial = { x = 0.01, q_K = 0.01 }\n")
    y, xc, p = ca.SX.sym("y", 1), ca.SX.sym("xc", 0), ca.SX.sym("p", 1)
    law = ca.Function("p_step", [y, xc, p], [-p[0] * y[0], xc, ca.SX(0)],
                      ["y", "xc", "p"], ["u", "xc_next", "fault"])
    run = simulate(graph, law, "hold", controller_parameters=[400.0], xc0=[],
                   measured=["x"], engine="python")
    fig = run.plot()
    assert len(fig.axes) == len(run.names["x"]) + len(run.names["outputs"]) == 4
    assert fig.axes[-1].get_ylabel() == "x [m]"
    np.testing.assert_allclose(fig.axes[-1].lines[0].get_ydata(), run.column("x", "outputs"))
