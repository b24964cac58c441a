"""The controller's files (codegen.artifacts) and ``bondsynth codegen``."""

import argparse
import functools
import json
import math
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from bondgraph import load_model
from bondsynth.cmd_codegen import add_parser, run
from codegen import (build_controller, dynamic_memory_calls, load, reference_step,
                     validate_controller, write_controller)
from codegen.controller import controller_function
from synthesis import synthesize

MODELS = ["hydraulic_teleop_1dof", "handwheel_servo_ram"]
EXPECTED = {"main.c", "Makefile", "manifest.json"}


@functools.cache
def law_of(model: str):
    return synthesize(load_model(model))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Per model: (law, artifacts, library), written and built once for the module."""
    out = {}
    for model in MODELS:
        law = law_of(model)
        artifacts = write_controller(law, tmp_path_factory.mktemp(model))
        out[model] = (law, artifacts, build_controller(artifacts))
    return out


@pytest.mark.parametrize("model", MODELS)
def test_library_builds_with_werror(built, model):
    """<name>.c compiles with -std=c99 -Wall -Wextra -Werror -O2 into a loadable library."""
    law, artifacts, library = built[model]
    assert library.is_file() and library.parent == artifacts.directory
    step = load(library, f"{law.name}_step", 3, 3, artifacts.function.sizes)
    assert step.output_shapes[0] == (len(law.commands), 1)


@pytest.mark.parametrize("model", MODELS)
def test_no_dynamic_memory_in_any_file(built, model):
    """No written file calls malloc, calloc, realloc, free or alloca."""
    _, artifacts, _ = built[model]
    for path in artifacts.files:
        assert dynamic_memory_calls(path.read_text()) == (), path.name


@pytest.mark.parametrize("model", MODELS)
def test_compiled_controller_matches_reference(built, model):
    """The C wrapper agrees with the sympy reference at seeded points (≤ 1e-10, same flags)."""
    law, _, library = built[model]
    check = validate_controller(law, library, samples=25, seed=7)
    assert check.passed, check.describe()
    assert check.compared == 25 * 2 * (len(law.commands) + len(law.states)
                                       + len(law.estimates) + 1)
    assert check.max_error <= 1e-10


@pytest.mark.parametrize("model", MODELS)
def test_compiled_guards_are_finite(built, model):
    """In C, zero and ±1e300 inputs give finite outputs and the reference's fault flags."""
    law, artifacts, library = built[model]
    step = load(library, f"{law.name}_step", 3, 3, artifacts.function.sizes)
    ctl = controller_function(law)
    p0 = list(ctl.nominal_parameters)
    ny, nx, npar = len(law.measured), len(ctl.states), len(p0)
    cases = [([0.0] * ny, [0.0] * nx, [0.0] * npar), ([0.0] * ny, [0.0] * nx, p0)]
    cases += [([h] * ny, list(ctl.initial_state), p0) for h in (1e300, -1e300)]
    cases += [([h] * ny, [h] * (nx - 1) + [1.0], p0) for h in (1e300, -1e300)]
    for y, xc, p in cases:
        u, xn, fault = (a.ravel() for a in step(y, xc, p))
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(xn))
        assert tuple(fault) == reference_step(law, y, xc, p).fault
        assert fault.any()


def test_wrapper_reprepares_when_the_parameters_change(built):
    """<name>_control recomputes the parameter-only part for a new p (no stale pd) and back."""
    from codegen.artifacts import _Library

    law, _, library = built[MODELS[0]]
    lib = _Library(library, law.name, law)
    ctl = controller_function(law)
    p0 = list(ctl.nominal_parameters)
    p1 = [v * 1.37 if v else 0.5 for v in p0]
    y = [0.5 * (lo + hi) + 0.1 * (hi - lo) for lo, hi in
         (dict(law.ranges).get(m.symbol, (-1.0, 1.0)) for m in law.measured)]
    xc = list(ctl.initial_state)
    for p in (p0, p1, p1, p0):
        u, _, fault, _ = lib(y, xc, p, len(ctl.faults))
        ref = reference_step(law, y, xc, p)
        assert tuple(fault) == ref.fault
        for got, want in zip(u, ref.u):
            assert abs(got - want) <= 1e-10 * max(abs(want), 1e-300)
    assert reference_step(law, y, xc, p0).u != reference_step(law, y, xc, p1).u


def test_manifest_reuse_and_force(tmp_path):
    """A second write rewrites nothing; force=True rewrites; a changed file is regenerated."""
    law = law_of(MODELS[0])
    first = write_controller(law, tmp_path)
    stamps = {p: p.stat().st_mtime_ns for p in first.files}
    again = write_controller(law, tmp_path)
    assert first.regenerated and not again.regenerated
    assert {p: p.stat().st_mtime_ns for p in again.files} == stamps
    assert again.function == first.function and again.flops == first.flops
    assert write_controller(law, tmp_path, force=True).regenerated
    first.source.write_text(first.source.read_text() + "\n/* edited */\n")
    assert write_controller(law, tmp_path).regenerated


def test_manifest_records_hashes_and_versions(built):
    """manifest.json holds the law's hash, the tool versions and every file's sha256."""
    import hashlib

    _, artifacts, _ = built[MODELS[0]]
    data = json.loads(artifacts.manifest.read_text())
    assert data["law_sha256"] == artifacts.law_sha256
    assert set(data["versions"]) == {"casadi", "sympy", "bondsynth"}
    for path in artifacts.files[:-1]:
        assert data["files"][path.name] == hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("model", MODELS)
def test_no_temporary_files_left(built, model):
    """Atomic writes leave only the five files and the built library."""
    law, artifacts, library = built[model]
    names = {p.name for p in artifacts.directory.iterdir()}
    assert names == EXPECTED | {f"{law.name}.c", f"{law.name}.h", library.name}


@pytest.mark.parametrize("model", MODELS)
def test_header_documents_the_interface(built, model):
    """The header names each signal with its unit, the period, the struct and the wrapper."""
    law, artifacts, _ = built[model]
    text = artifacts.header.read_text()
    up = law.name.upper()
    for m in law.measured:
        assert re.search(rf"\] {re.escape(str(m.symbol))} \[{re.escape(m.unit)}\]", text)
    assert f"#define {up}_SAMPLE_PERIOD 0.001" in text
    assert f"typedef struct {law.name}_params {{" in text
    assert f"#define {up}_PARAMS_DEFAULT {{ .{law.parameters[0][0]} = " in text
    assert f"int {law.name}_control(const double* y, double* xc, const {law.name}_params* p, " \
           f"double* u, double* fault);" in text


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
@pytest.mark.parametrize("model", MODELS)
def test_example_main_builds_and_reports_timing(built, model, tmp_path):
    """make builds main.c with -Werror; it runs and prints min/median/p99/max per-step times."""
    _, artifacts, _ = built[model]
    for path in artifacts.files:
        shutil.copy(path, tmp_path / path.name)
    subprocess.run(["make", "-s", "main", "CFLAGS=-std=c99 -Wall -Wextra -Werror -O2 "
                    "-fno-math-errno -DN_STEPS=20000"], cwd=tmp_path, check=True,
                   capture_output=True, text=True)
    out = subprocess.run([str(tmp_path / "main")], check=True, capture_output=True,
                         text=True).stdout
    found = re.search(r"20000 steps, per-step time min (\d+) ns, median (\d+) ns, p99 (\d+) ns, "
                      r"max (\d+) ns", out)
    assert found, out
    lo, med, p99, hi = map(int, found.groups())
    assert 0 < lo <= med <= p99 <= hi


def _parser():
    parser = argparse.ArgumentParser(prog="bondsynth")
    add_parser(parser.add_subparsers(dest="command"))
    return parser


def test_cli_codegen_writes_builds_and_validates(tmp_path, capsys):
    """`bondsynth codegen MODEL -o DIR --json` writes, builds, validates; a rerun reuses."""
    out = tmp_path / "ctl"
    argv = ["codegen", MODELS[1], "-o", str(out), "--json", "--samples", "5", "--quiet"]
    assert run(_parser().parse_args(argv)) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["regenerated"] and data["validation"]["passed"]
    assert os.path.isfile(data["library"]) and data["flops"] > 0
    assert run(_parser().parse_args(argv[:-4] + ["--no-build"])) == 0
    text = capsys.readouterr().out
    assert "reused (manifest matches)" in text and "validation" not in text


def test_cli_codegen_usage_error(tmp_path, capsys):
    """--samples 0 is a usage error (exit status 2) naming the argument."""
    with pytest.raises(SystemExit) as info:
        _parser().parse_args(["codegen", MODELS[1], "-o", str(tmp_path), "--samples", "0"])
    assert info.value.code == 2
    assert "argument --samples: expected an integer >= 1, got '0'" in capsys.readouterr().err


def test_validation_reports_errors_as_numbers(built):
    """The Validation record is JSON with a finite max error and its location."""
    law, _, library = built[MODELS[0]]
    data = json.loads(json.dumps(validate_controller(law, library, samples=2).to_dict()))
    assert data["passed"] and math.isfinite(data["max_error"]) and "sample" in data["worst"]
