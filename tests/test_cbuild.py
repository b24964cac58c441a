"""Tests of codegen.cbuild: C generation, gcc build and ctypes loading."""

import functools
import json
import os
import shutil

import casadi as ca
import numpy as np
import pytest
import sympy

from bondgraph import embedded_models, load_model
from bondgraph.causality import assign_causality
from bondgraph.equations import derive_state_equations
from codegen.cbuild import (DEFAULT_FLAGS, GeneratedCode, build_shared, dynamic_memory_calls,
                            generate_c, load)
from codegen.errors import BuildError, CodegenError
from codegen.translate import to_casadi

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

SEED = 7
POINTS = 20
x, y = sympy.symbols("x y")


@functools.cache
def model_function(name):
    """The CasADi Function of a model's rhs, output_map, mass_matrix and forcing (cached)."""
    graph = load_model(name)
    eqs = derive_state_equations(graph, assign_causality(graph))
    return to_casadi([eqs.rhs, eqs.output_map, eqs.mass_matrix, eqs.forcing],
                     [eqs.states + eqs.loop_variables, eqs.inputs, eqs.parameters],
                     name=f"{name}_eqs", input_names=["x", "u", "p"],
                     output_names=["rhs", "y", "mass_matrix", "forcing"])


@functools.cache
def valve_law_function():
    """The CasADi Function of the passified valve law of the first seed (cached)."""
    from synthesis.passification import passify_valve
    law = passify_valve(load_model("hydraulic_teleop_1dof"), valve="valve", B="B", A="A",
                        gamma_v="gamma_v", g2="g_2").law
    return to_casadi([law], [sorted(law.free_symbols, key=str)], name="valve_law",
                     input_names=["z"], output_names=["F_x"])


def compile_and_load(f, directory, name):
    """Generate, build and load one function; return (generated code, compiled function)."""
    code = generate_c(f, directory, name=name)
    info = code.function(f.name())
    return code, load(build_shared(code), f.name(), info.n_in, info.n_out, info.sizes)


def assert_matches_casadi(f, compiled, *, rtol=1e-10):
    """The compiled C function equals the CasADi Function at seeded random points."""
    rng = np.random.default_rng(SEED)
    for _ in range(POINTS):
        args = [rng.uniform(0.5, 2.0, f.size_in(i)[0]) for i in range(f.n_in())]
        want = [np.array(v.full()) for v in f.call(args)]
        got = compiled(*args)
        for w, g in zip(want, got):
            assert g.shape == w.shape
            finite = np.isfinite(w)
            assert np.array_equal(finite, np.isfinite(g))
            assert np.all(np.abs(g[finite] - w[finite]) <= rtol * np.abs(w[finite]) + 1e-300)


@pytest.mark.parametrize("name", embedded_models())
def test_model_c_code_matches_casadi(name, tmp_path):
    """Every model's equations, compiled with gcc -Werror, match CasADi at 20 points."""
    f = model_function(name)
    _, compiled = compile_and_load(f, tmp_path, "model")
    assert_matches_casadi(f, compiled)


def test_valve_law_c_code_matches_casadi(tmp_path):
    """The passified valve law, compiled, matches CasADi at 20 points."""
    f = valve_law_function()
    _, compiled = compile_and_load(f, tmp_path, "valve")
    assert_matches_casadi(f, compiled)


def test_piecewise_and_sign_edges_in_c(tmp_path):
    """sign(0) = 0, Max ties and Piecewise boundaries are the same in C as in CasADi."""
    f = to_casadi([sympy.Matrix([sympy.sign(x), sympy.Max(x, y), sympy.Heaviside(x),
                                 sympy.Piecewise((sympy.sqrt(x), x > 0), (y, True))])],
                  [(x, y)], name="edges")
    _, compiled = compile_and_load(f, tmp_path, "edges")
    assert compiled([0.0, 0.0])[0].ravel().tolist() == [0.0, 0.0, 0.5, 0.0]
    assert compiled([-1.0, 3.0])[0].ravel().tolist() == [-1.0, 3.0, 0.0, 3.0]


def test_no_dynamic_memory_in_generated_code(tmp_path):
    """The generated .c and .h of several models call no malloc/calloc/realloc/free."""
    code = generate_c([model_function(n) for n in ("backhoe_2dof", "pneumatic_teleop_1dof",
                                                   "two_link_arm")], tmp_path, name="three")
    for path in (code.source, code.header):
        assert dynamic_memory_calls(path.read_text()) == ()


def test_code_that_allocates_is_refused(tmp_path, monkeypatch):
    """If the generated text called malloc, generate_c would refuse it and write nothing."""
    import codegen.cbuild

    monkeypatch.setattr(codegen.cbuild, "dynamic_memory_calls", lambda text: ("malloc",))
    with pytest.raises(CodegenError, match="malloc"):
        generate_c(model_function("rlc_circuit"), tmp_path, name="rlc")
    assert os.listdir(tmp_path) == []


def test_dynamic_memory_calls_finds_calls_only():
    """The scanner finds allocation calls and ignores names that contain them."""
    text = "w = malloc(n); q = calloc (2, 8); f_free_mem(m); freeze(x); free(w); realloc(q, 9);"
    assert dynamic_memory_calls(text) == ("malloc", "calloc", "free", "realloc")


def test_generate_writes_exactly_source_and_header(tmp_path):
    """generate_c leaves only <name>.c and <name>.h (no temporary files)."""
    generate_c(model_function("mass_spring_damper"), tmp_path, name="msd")
    assert sorted(os.listdir(tmp_path)) == ["msd.c", "msd.h"]


def test_build_leaves_only_the_library(tmp_path):
    """build_shared adds only the library, named with the content hash."""
    code = generate_c(model_function("mass_spring_damper"), tmp_path, name="msd")
    library = build_shared(code)
    assert library.name == f"libmsd-{code.sha256[:12]}.so"
    assert sorted(os.listdir(tmp_path)) == sorted(["msd.c", "msd.h", library.name])


def test_regeneration_replaces_files_atomically(tmp_path):
    """Generating again over existing files replaces them and leaves no temporary file."""
    first = generate_c(model_function("rlc_circuit"), tmp_path, name="c")
    second = generate_c(model_function("mass_spring_damper"), tmp_path, name="c")
    assert first.sha256 != second.sha256
    assert "mass_spring_damper_eqs" in (tmp_path / "c.h").read_text()
    assert sorted(os.listdir(tmp_path)) == ["c.c", "c.h"]


def test_generation_is_deterministic(tmp_path):
    """The same function generates the same text (the same hash)."""
    a = generate_c(model_function("rlc_circuit"), tmp_path / "a", name="c")
    b = generate_c(model_function("rlc_circuit"), tmp_path / "b", name="c")
    assert a.sha256 == b.sha256


def test_header_declares_the_api(tmp_path):
    """The header declares the function and its work-size query with casadi_real = double."""
    code = generate_c(model_function("rlc_circuit"), tmp_path, name="rlc")
    header = code.header.read_text()
    assert "int rlc_circuit_eqs(const casadi_real** arg, casadi_real** res" in header
    assert "rlc_circuit_eqs_work(" in header and "#define casadi_real double" in header


def test_failed_build_reports_stderr_and_leaves_nothing(tmp_path):
    """A compiler error raises BuildError quoting stderr; no library or temp file remains."""
    code = generate_c(model_function("rlc_circuit"), tmp_path, name="rlc")
    code.source.write_text(code.source.read_text() + "\nint broken(void) { return }\n")
    with pytest.raises(BuildError, match="error") as info:
        build_shared(code)
    assert "broken" in info.value.stderr and info.value.returncode != 0
    assert sorted(os.listdir(tmp_path)) == ["rlc.c", "rlc.h"]


def test_missing_compiler_is_a_build_error(tmp_path):
    """A compiler that does not exist raises BuildError naming it."""
    code = generate_c(model_function("rlc_circuit"), tmp_path, name="rlc")
    with pytest.raises(BuildError, match="no-such-cc"):
        build_shared(code, compiler="no-such-cc")
    assert sorted(os.listdir(tmp_path)) == ["rlc.c", "rlc.h"]


def test_flags_must_be_a_sequence_of_strings(tmp_path):
    """A flags string (a shell command line) is refused."""
    code = generate_c(model_function("rlc_circuit"), tmp_path, name="rlc")
    with pytest.raises(CodegenError, match="sequence of strings"):
        build_shared(code, flags="-O2 -shared")


def test_default_flags_are_strict():
    """The default flags are c99 with every warning an error, -O2, -fno-math-errno."""
    for flag in ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fno-math-errno"):
        assert flag in DEFAULT_FLAGS


@pytest.mark.parametrize("n_in, n_out, sizes, match", [
    (2, 1, [(1, 1), (1, 1), (1, 1)], "inputs"),
    (1, 1, [(3, 1), (1, 1)], "shapes"),
    (1, 1, [(1, 1)], "n_in \\+ n_out"),
])
def test_load_checks_the_signature(tmp_path, n_in, n_out, sizes, match):
    """load compares the expected counts and shapes with the library's own."""
    f = to_casadi([x * y], [(x, y)], name="prod")
    library = build_shared(generate_c(f, tmp_path, name="prod"))
    assert load(library, "prod", 1, 1, [(2, 1), (1, 1)])([2.0, 3.0])[0].item() == 6.0
    with pytest.raises(CodegenError, match=match):
        load(library, "prod", n_in, n_out, sizes)


def test_load_unknown_function(tmp_path):
    """Loading a function the library does not define names the missing symbol."""
    f = to_casadi([x], [(x,)], name="ident")
    library = build_shared(generate_c(f, tmp_path, name="ident"))
    with pytest.raises(CodegenError, match="other_name"):
        load(library, "other_name", 1, 1, [(1, 1), (1, 1)])


def test_load_missing_library(tmp_path):
    """A library path that does not exist raises CodegenError."""
    with pytest.raises(CodegenError, match="cannot be loaded"):
        load(tmp_path / "libnone.so", "f", 1, 1, [(1, 1), (1, 1)])


def test_call_checks_arguments(tmp_path):
    """The loaded function checks the number and sizes of its arguments."""
    f = to_casadi([x * y], [(x, y)], name="prod")
    code, compiled = compile_and_load(f, tmp_path, "prod")
    with pytest.raises(CodegenError, match="expected 1"):
        compiled([1.0, 2.0], [3.0])
    with pytest.raises(CodegenError, match="shape"):
        compiled([1.0, 2.0, 3.0])


def test_matrix_outputs_are_column_major(tmp_path):
    """A matrix output comes back with its shape and entries in place."""
    f = to_casadi([sympy.Matrix([[x, 2 * x, 3 * x], [y, 2 * y, 3 * y]])], [(x, y)], name="mat")
    _, compiled = compile_and_load(f, tmp_path, "mat")
    assert compiled(np.array([[1.0], [10.0]]))[0].tolist() == [[1, 2, 3], [10, 20, 30]]


def test_several_functions_in_one_file(tmp_path):
    """Several functions share one source; each loads by name."""
    f, g = to_casadi([x + y], [(x, y)], name="add"), to_casadi([x * y], [(x, y)], name="mul")
    code = generate_c([f, g], tmp_path, name="both")
    library = build_shared(code)
    assert [i.name for i in code.functions] == ["add", "mul"]
    assert load(library, "mul", 1, 1, code.function("mul").sizes)([2.0, 4.0])[0].item() == 8.0
    assert load(library, "add", 1, 1, code.function("add").sizes)([2.0, 4.0])[0].item() == 6.0


@pytest.mark.parametrize("case, name, match", [
    ("none", "g", "no functions"),
    ("text", "g", "expected casadi.Function"),
    ("one", "bad-name", "C identifier"),
    ("twice", "g", "more than once"),
])
def test_generate_checks_its_arguments(tmp_path, case, name, match):
    """generate_c refuses no functions, non-Functions, bad names and duplicate names."""
    f = to_casadi([x], [(x,)], name="same")
    functions = {"none": [], "text": ["f"], "one": [f], "twice": [f, f]}[case]
    with pytest.raises(CodegenError, match=match):
        generate_c(functions, tmp_path, name=name)
    assert os.listdir(tmp_path) == []


def test_sparse_outputs_are_refused(tmp_path):
    """A function with a sparse output is refused (the loader works on dense arrays)."""
    u = ca.SX.sym("u")
    f = ca.Function("sparse", [u], [ca.SX(2, 2)])
    with pytest.raises(CodegenError, match="sparse"):
        generate_c(f, tmp_path, name="sp")


def test_result_objects_describe_and_serialise(tmp_path):
    """GeneratedCode has describe() text and a JSON-serialisable to_dict()."""
    code = generate_c(model_function("rlc_circuit"), tmp_path, name="rlc")
    assert isinstance(code, GeneratedCode)
    assert "rlc_circuit_eqs(x[2x1], u[1x1], p[" in code.describe()
    data = json.loads(json.dumps(code.to_dict()))
    assert data["functions"][0]["output_names"] == ["rhs", "y", "mass_matrix", "forcing"]
