"""Tests of codegen.translate: sympy → CasADi SX by the explicit table."""

import functools

import casadi as ca
import mpmath
import numpy as np
import pytest
import sympy

from bondgraph import embedded_models, load_model
from bondgraph.causality import assign_causality
from bondgraph.equations import derive_state_equations
from codegen.errors import CodegenError, UnsupportedExpression
from codegen.translate import SUPPORTED, sx_of, to_casadi

x, y, z = sympy.symbols("x y z")
SEED = 20240611
POINTS = 20
MAX_DRAWS = 1000


@functools.cache
def state_equations(name):
    """The state equations of an embedded model (cached: derivation is the slow part)."""
    graph = load_model(name)
    return derive_state_equations(graph, assign_causality(graph))


@functools.cache
def passified_valve_law():
    """The passified valve law of the first seed machine (cached: takes seconds)."""
    from synthesis.passification import passify_valve
    return passify_valve(load_model("hydraulic_teleop_1dof"), valve="valve", B="B", A="A",
                         gamma_v="gamma_v", g2="g_2").law


def draw(rng, symbols):
    """One random point: (0.5, 2) for positive or nonnegative symbols, (-2, 2) otherwise."""
    return [rng.uniform(0.5, 2.0) if (s.is_positive or s.is_nonnegative) else
            rng.uniform(-2.0, 2.0) for s in symbols]


def compare_with_sympy(outputs, groups, *, points=POINTS, rtol=1e-12):
    """Check to_casadi(outputs, groups) against sympy (40 digits) at seeded random points.

    Points where sympy's value is not defined (a complex comparison) are redrawn;
    entries where it is complex or infinite must come out non-finite. Returns the
    number of entries compared.
    """
    f = to_casadi(outputs, groups, name="f")
    symbols = [s for g in groups for s in g]
    reference = sympy.lambdify(symbols, list(outputs), modules="mpmath", cse=True)
    rng = np.random.default_rng(SEED)
    cuts = np.cumsum([0] + [len(g) for g in groups])
    compared = accepted = 0
    for _ in range(MAX_DRAWS):
        point = draw(rng, symbols)
        try:
            with mpmath.workdps(40):
                expected = reference(*[mpmath.mpf(v) for v in point])
        except TypeError:          # sympy compares a complex number: undefined here
            continue
        got = f.call([point[a:b] for a, b in zip(cuts[:-1], cuts[1:])])
        for want, have in zip(expected, got):
            want = want if isinstance(want, mpmath.matrix) else mpmath.matrix([[want]])
            have = np.array(have.full())
            assert have.shape == (want.rows, want.cols)
            for (i, j), value in np.ndenumerate(have):
                w = want[i, j]
                if isinstance(w, mpmath.mpc) or not mpmath.isfinite(w):
                    assert not np.isfinite(value), (point, i, j)
                    continue
                w = float(w)
                assert abs(value - w) <= rtol * abs(w) + (0 if w else 1e-300), (point, i, j)
                compared += 1
        accepted += 1
        if accepted == points:
            return compared
    pytest.fail(f"only {accepted} of {MAX_DRAWS} random points are in sympy's domain")


@pytest.mark.parametrize("name", embedded_models())
def test_model_state_equations_match_sympy(name):
    """rhs, output_map, mass_matrix and forcing of every model match sympy at 20 points."""
    eqs = state_equations(name)
    groups = [eqs.states + eqs.loop_variables, eqs.inputs, eqs.parameters]
    compared = compare_with_sympy([eqs.rhs, eqs.output_map, eqs.mass_matrix, eqs.forcing],
                                  groups)
    assert compared > 0


def test_passified_valve_law_matches_sympy():
    """The passified valve law of the first seed translates exactly (20 points)."""
    law = passified_valve_law()
    symbols = sorted(law.free_symbols, key=str)
    assert compare_with_sympy([law], [symbols]) == POINTS


def evaluate(expr, **values):
    """``expr`` through to_casadi at the given symbol values, as a float."""
    symbols = sorted(expr.free_symbols, key=str)
    f = to_casadi([expr], [symbols], name="g")
    return float(f([values[str(s)] for s in symbols]))


@pytest.mark.parametrize("expr, at, want", [
    (sympy.sign(x), 0.0, 0.0),
    (sympy.sign(x), -3.0, -1.0),
    (sympy.Abs(x), 0.0, 0.0),
    (sympy.Heaviside(x), 0.0, 0.5),
    (sympy.Heaviside(x, 0), 0.0, 0.0),
    (sympy.Heaviside(x, 1), 0.0, 1.0),
    (sympy.Heaviside(x), -1e-300, 0.0),
    (sympy.Piecewise((1, x > 0), (2, True)), 0.0, 2.0),
    (sympy.Piecewise((1, x >= 0), (2, True)), 0.0, 1.0),
    (sympy.Piecewise((1, x < 1), (2, x < 2), (3, True)), 1.0, 2.0),
    (sympy.Piecewise((1, sympy.Eq(x, 0)), (2, True)), 0.0, 1.0),
    (sympy.Piecewise((1, sympy.Ne(x, 0)), (2, True)), 0.0, 2.0),
    (sympy.Piecewise((1, (x > -1) & (x < 1)), (2, True)), 1.0, 2.0),
    (sympy.Piecewise((1, (x < -1) | (x > 1)), (2, True)), -2.0, 1.0),
    (sympy.Piecewise((1, sympy.Not(x > 0)), (2, True)), 0.0, 1.0),
    (sympy.Piecewise((1, sympy.ITE(x > 0, x < 1, x < -1)), (2, True)), -0.5, 2.0),
    (sympy.Piecewise((sympy.sqrt(x), x > 0), (0, True)), -4.0, 0.0),
])
def test_edge_points(expr, at, want):
    """sign, Abs, Heaviside and Piecewise conditions agree with sympy at their edge points."""
    assert float(expr.subs(x, at)) == want
    assert evaluate(expr, x=at) == want


@pytest.mark.parametrize("expr, want", [
    (sympy.Max(x, y, z), 2.0), (sympy.Min(x, y, z), -1.0),
    (sympy.Max(x, 0), 0.0), (sympy.Min(x, 0), 0.0),
])
def test_max_min_ties_and_nary(expr, want):
    """n-ary Max/Min fold correctly, and ties give the tied value."""
    values = {"x": 0.0, "y": 2.0, "z": -1.0} if len(expr.args) == 3 else {"x": 0.0}
    assert evaluate(expr, **values) == want
    assert float(expr.subs({x: values["x"], y: values.get("y", 0), z: values.get("z", 0)})) \
        == want


@pytest.mark.parametrize("expr, at", [
    (x**3, -2.0), (x**-2, 3.0), (x**5, 1.1), (x**sympy.Rational(3, 2), 2.25),
    (x**sympy.Rational(-1, 2), 4.0), (x**sympy.Rational(1, 3), 8.0), (x**40, 1.01),
    (x**y, 1.5), (2**x, 0.5), (x**2.5, 1.3),
])
def test_powers(expr, at):
    """Integer, half-integer, other rational, float and symbolic powers are exact to rounding."""
    values = {"x": at, "y": 0.7}
    want = float(expr.subs({x: at, y: 0.7}).evalf(30))
    assert evaluate(expr, **values) == pytest.approx(want, rel=1e-14)


def test_integer_powers_are_products():
    """Integer powers become products; only a symbolic exponent calls pow."""
    generator = ca.CodeGenerator("p_check")
    generator.add(to_casadi([x**3 + x**-4], [(x,)], name="p"))
    assert "pow(" not in generator.dump()
    generator = ca.CodeGenerator("q_check")
    generator.add(to_casadi([x**y], [(x, y)], name="q"))
    assert "pow(" in generator.dump()


def test_constants():
    """pi, E, rationals and floats become their double values."""
    expr = sympy.pi * x + sympy.E + sympy.Rational(1, 3) + sympy.Float("0.125")
    assert evaluate(expr, x=2.0) == pytest.approx(2 * np.pi + np.e + 1 / 3 + 0.125, rel=1e-15)


def test_transcendental_functions():
    """exp, log, sin, cos, tan, tanh and the inverse functions match sympy."""
    expr = (sympy.exp(x) + sympy.log(x) + sympy.sin(x) + sympy.cos(x) + sympy.tan(x)
            + sympy.tanh(x) + sympy.asin(x / 2) + sympy.acos(x / 2) + sympy.atan(x)
            + sympy.atan2(x, -1) + sympy.sinh(x) + sympy.cosh(x))
    want = float(expr.subs(x, 0.7).evalf(30))
    assert evaluate(expr, x=0.7) == pytest.approx(want, rel=1e-14)


@pytest.mark.parametrize("expr, node", [
    (sympy.DiracDelta(x), "DiracDelta"),
    (sympy.Integral(x * y, (x, 0, 1)), "Integral"),
    (sympy.Derivative(sympy.Function("f")(x), x), "Derivative"),
    (sympy.Function("f")(x) + 1, "undefined function f"),
    (x + sympy.zoo, "ComplexInfinity"),
    (x * sympy.nan, "NaN"),
    (x + sympy.oo, "Infinity"),
    (x + sympy.I, "ImaginaryUnit"),
    (sympy.Piecewise((x, x > 0)), "Piecewise"),
    (sympy.gamma(x), "gamma"),
])
def test_refused_constructs(expr, node):
    """Each construct outside the table raises UnsupportedExpression naming the node."""
    with pytest.raises(UnsupportedExpression, match=node) as info:
        to_casadi([expr], [(x, y)], name="bad")
    assert info.value.expr in sympy.preorder_traversal(expr)
    assert "supported are" in str(info.value)


def test_piecewise_without_true_branch_says_why():
    """A Piecewise without a final (expr, True) pair is refused with the remedy."""
    with pytest.raises(UnsupportedExpression, match=r"\(expr, True\)"):
        to_casadi([sympy.Piecewise((x, x > 0), (-x, x < 0))], [(x,)], name="bad")


def test_supported_list_names_the_table():
    """The supported list quoted in messages names the main entries."""
    for entry in ("Piecewise", "Max", "sign", "Pow", "Heaviside"):
        assert entry in SUPPORTED


def test_missing_symbols_are_named():
    """Free symbols that are in no input group are all named in one CodegenError."""
    a, b = sympy.symbols("alpha beta")
    with pytest.raises(CodegenError, match="alpha, beta"):
        to_casadi([x + a * b], [(x,)], name="f")


def test_symbol_with_other_assumptions_is_missing():
    """A symbol differing from an input only in assumptions is reported with a hint."""
    xp = sympy.Symbol("x", positive=True)
    with pytest.raises(CodegenError, match="other assumptions"):
        to_casadi([xp], [(x,)], name="f")


def test_names_and_shapes():
    """Inputs and outputs carry their names; matrices keep their shape."""
    f = to_casadi([x * y, sympy.Matrix([[x, y, 1], [2, x * y, 0]])], [(x,), (y, z)], name="h",
                  input_names=["a", "b"], output_names=["prod", "mat"])
    assert f.name() == "h" and f.name_in() == ["a", "b"] and f.name_out() == ["prod", "mat"]
    assert f.size_in(1) == (2, 1) and f.size_out(1) == (2, 3)
    assert f.sparsity_out(1).is_dense()
    assert np.array(f(3.0, [2.0, 5.0])[1].full()).tolist() == [[3, 2, 1], [2, 6, 0]]


def test_default_names():
    """Without names, inputs and outputs are i0, i1, ... and o0, o1, ... as in CasADi."""
    f = to_casadi([x, y], [(x,), (y,)], name="d")
    assert f.name_in() == ["i0", "i1"] and f.name_out() == ["o0", "o1"]


def test_empty_group_is_a_zero_length_input():
    """An empty input group becomes a 0x1 input."""
    f = to_casadi([2 * x], [(x,), ()], name="e")
    assert f.size_in(1) == (0, 1) and float(f(1.5, [])) == 3.0


@pytest.mark.parametrize("kwargs, match", [
    ({"name": "1f"}, "not a valid name"),
    ({"name": "double"}, "not a valid name"),
    ({"name": "f", "input_names": ["a"]}, "expected 2"),
    ({"name": "f", "output_names": ["o", "o"]}, "unique"),
    ({"name": "f", "input_names": "ab"}, "string"),
])
def test_bad_names(kwargs, match):
    """Function, input and output names are checked (C identifiers, counts, uniqueness)."""
    with pytest.raises(CodegenError, match=match):
        to_casadi([x, y], [(x,), (y,)], **kwargs)


@pytest.mark.parametrize("outputs, inputs, match", [
    (sympy.Matrix([x]), [(x,)], "sequence with one"),
    ([x], [x], "not a sequence of symbols"),
    ([x], [(x, x + 1)], "Symbols only"),
    ([x], [(x,), (x,)], "more than once"),
    (["x"], [(x,)], "str"),
])
def test_bad_structure(outputs, inputs, match):
    """Outputs and input groups of the wrong structure raise CodegenError with the fix."""
    with pytest.raises(CodegenError, match=match):
        to_casadi(outputs, inputs, name="f")


def test_cse_shares_subexpressions():
    """With cse, a shared sub-product is computed once: fewer instructions than without."""
    a, b, c, d = sympy.symbols("a b c d")
    outputs = [sympy.sin(a * b * c) + sympy.cos(a * b * d), sympy.exp(a * b * c * d)]
    with_cse = to_casadi(outputs, [(a, b, c, d)], name="w")
    without = to_casadi(outputs, [(a, b, c, d)], name="wo", cse=False)
    assert with_cse.n_instructions() < without.n_instructions()
    point = [0.3, -1.2, 0.7, 2.0]
    assert np.allclose(np.array(with_cse(point)[0].full()), np.array(without(point)[0].full()),
                       rtol=1e-15)


def test_sx_of_translates_over_given_symbols():
    """sx_of builds SX over caller-given symbols, for matrices too."""
    u, v = ca.SX.sym("u"), ca.SX.sym("v")
    out = sx_of(sympy.Matrix([[x * y], [sympy.Max(x, y)]]), {x: u, y: v, z: 3.0})
    assert out.shape == (2, 1)
    g = ca.Function("g", [u, v], [out])
    assert np.array(g(2.0, -1.0).full()).ravel().tolist() == [-2.0, 2.0]


def test_sx_of_requires_every_symbol():
    """sx_of names the symbols its mapping lacks."""
    with pytest.raises(CodegenError, match="y"):
        sx_of(x + y, {x: ca.SX.sym("u")})


def test_sx_of_rejects_non_scalar_values():
    """sx_of wants a 1x1 SX (or a number) per symbol."""
    with pytest.raises(CodegenError, match="1x1"):
        sx_of(x, {x: ca.SX.sym("u", 2)})
