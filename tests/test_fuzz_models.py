"""Structure-aware fuzzing of the model files: every command succeeds or fails cleanly.

Each case parses a file of ``models/`` with tomllib, mutates the data (delete,
duplicate or rename elements and bonds, flip power and signal directions,
corrupt expressions, inject code, huge/NaN/inf numbers, Unicode names, cyclic
signals, wrong types), writes it back with a small TOML writer and runs the
command line in-process. A command must return 0, or 1 with one line per
problem on stderr, none a traceback or an internal error, each naming the file;
it must finish in bounded time, create no file outside its ``-o`` folder and
leave that folder either absent or complete.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import random
import re
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from bondgraph.writer import toml_value
from bondsynth.cli import main
from conftest import MODEL_FILES, ROOT

#: Models whose check, equations and verify take well under a second (named, so that
#: a model added to models/ does not change what a seed draws).
FAST = [ROOT / "models" / f"{name}.toml" for name in (
    "coupled_inertias", "dc_motor_gear_load", "handwheel_servo_ram",
    "hydraulic_chamber_orifice", "hydraulic_teleop_1dof", "hydraulic_teleop_1dof_contact",
    "mass_spring_damper", "rlc_circuit", "rr_algebraic_loop", "servo_valve_ram")]
#: The model whose synthesis takes about two seconds.
SYNTH = ROOT / "models" / "handwheel_servo_ram.toml"
CASE = "case.toml"
SECONDS = 30

INJECTIONS = ["__import__('os').system('x')", "().__class__", "().__class__.__bases__[0]",
              "lambda: 0", "(lambda x: x)(1)", "9**9**9", "exec('1')", "eval('1')",
              "open('/etc/passwd')", "[x for x in ()]", "{}", "'text'", "b'x'", "x if 1 else 2",
              "(y := 1)", "__builtins__", "globals()", "f'{1}'", "1 @ 2", "a[0]", "*a",
              "sqrt(x, y)", "where(1, 2)", "min(1)", "sign()", "10**10**10", "2.0**99999",
              "0**-1", "1/0", "1e999", "nan", "inf", "1 < 2", "not 1", "x.real", "a and b",
              "", "   ", "\x00", "1 +", "((1)", "piecewise(1, 2)", "sqrt", "λ*2", "π",
              "x\u200b", "1_000.5e3", "[[1, 2], [3]]", "pi**pi**pi**pi"]
NUMBERS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 1e-320, 0, 0.0, -1.0, -0.0,
           10**18, 2**63 - 1, True, "1e308*1e308", "0/0", "-1", "nan", "1e-400"]
UNICODE = ["masse_ü", "质量", "Ω", "x\u0301", "e\u200bx", "𝑥", "ﬁ", "K\u212a", "a b", "1x",
           "", "_x", "p_new", "lambda", "pi", "x" * 65, "sqrt"]
OTHER_TYPES = [1, 2.5, True, "x", [], ["a", 1], {}, {"a": 1}, [{"from": "a"}]]


# -- a minimal TOML writer for tomllib's data -----------------------------------------
def _string(s: str) -> str:
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


_value = toml_value       # values: the project's own TOML formatter


def _is_table_list(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps_toml(data: dict) -> str:
    """Write tomllib-shaped data (dicts, lists, str, int, float, bool) as TOML text."""
    lines: list[str] = []

    def table(path: list[str], d: dict) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_table_list(v):
                lines.append(f"{_string(k)} = {_value(v)}")
        for k, v in d.items():
            header = ".".join(_string(p) for p in path + [k])
            if isinstance(v, dict):
                lines.append(f"\n[{header}]")
                table(path + [k], v)
            elif _is_table_list(v):
                for item in v:
                    lines.append(f"\n[[{header}]]")
                    for ik, iv in item.items():
                        lines.append(f"{_string(ik)} = {_value(iv)}")

    table([], data)
    return "\n".join(lines) + "\n"


# -- mutations on the data ----------------------------------------------------------
def _leaves(node, kinds):
    """(container, key) of every leaf of the given types, in document order."""
    out = []
    stack = [node]
    while stack:
        item = stack.pop()
        pairs = item.items() if isinstance(item, dict) else enumerate(item)
        for k, v in pairs:
            if isinstance(v, (dict, list)):
                stack.append(v)
            elif isinstance(v, kinds):
                out.append((item, k))
    return out


def _tables(node):
    """Every dict in the data."""
    out, stack = [], [node]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            out.append(item)
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return out


def _elements(d):
    e = d.get("elements")
    return e if isinstance(e, dict) and e else None


def _list(d, key):
    v = d.get(key)
    return v if isinstance(v, list) and v else None


def m_delete_element(d, rng):
    if (els := _elements(d)):
        del els[rng.choice(list(els))]


def m_duplicate_element(d, rng):
    if (els := _elements(d)):
        name = rng.choice(list(els))
        els[name + "2"] = copy.deepcopy(els[name])


def m_rename_element_key(d, rng):
    if (els := _elements(d)):
        name = rng.choice(list(els))
        els[rng.choice(UNICODE + [name + "_renamed"])] = els.pop(name)


def m_rename_element_everywhere(d, rng):
    """Rename an element and every reference to it, to a valid or an invalid name."""
    if not (els := _elements(d)):
        return
    old = rng.choice(list(els))
    new = rng.choice(UNICODE + [old + "_b", "B" + old])
    els[new] = els.pop(old)
    word = re.compile(rf"\b([pq]_)?{re.escape(old)}\b")
    for container, key in _leaves(d, str):
        container[key] = word.sub(lambda m: (m.group(1) or "") + new, container[key])


def m_delete_bond(d, rng):
    for key in ("bonds", "signals"):
        if (bonds := _list(d, key)) and rng.random() < 0.7:
            del bonds[rng.randrange(len(bonds))]


def m_duplicate_bond(d, rng):
    if (bonds := _list(d, rng.choice(["bonds", "signals"]))):
        bonds.insert(rng.randrange(len(bonds)), copy.deepcopy(rng.choice(bonds)))


def m_flip_bond(d, rng):
    if (bonds := _list(d, rng.choice(["bonds", "bonds", "signals"]))):
        b = rng.choice(bonds)
        if isinstance(b, dict):
            b["from"], b["to"] = b.get("to"), b.get("from")
            for k in ("from", "to"):
                if b[k] is None:
                    del b[k]


def m_retarget_bond(d, rng):
    if (bonds := _list(d, "bonds")) and (els := _elements(d)):
        b = rng.choice(bonds)
        if isinstance(b, dict):
            b[rng.choice(["from", "to"])] = rng.choice(
                [rng.choice(list(els)), rng.choice(list(els)) + ".9", "ghost", "", "a.b.c",
                 rng.choice(list(els)) + ".1"])


def m_cyclic_signals(d, rng):
    """Signals from an element to itself, both ways between two elements, to a detector."""
    if not (els := _elements(d)):
        return
    names = list(els)
    a, b = rng.choice(names), rng.choice(names)
    sig = d.setdefault("signals", [])
    if isinstance(sig, list):
        sig.extend([{"from": a, "to": a}, {"from": a, "to": b}, {"from": b, "to": a}])


def m_corrupt_expression(d, rng):
    strings = _leaves(d, str)
    if not strings:
        return
    container, key = rng.choice(strings)
    text = container[key]
    op = rng.randrange(4)
    if op == 0:
        container[key] = rng.choice(INJECTIONS)
    elif op == 1:
        container[key] = f"{text} + {rng.choice(INJECTIONS)}"
    elif op == 2 and text:
        i = rng.randrange(len(text))
        container[key] = text[:i] + rng.choice("()[]{}.,*+-/_'\"#=<>xq0λ\\") + text[i + 1:]
    else:
        container[key] = text[:rng.randrange(len(text) + 1)]


def m_bad_number(d, rng):
    params = d.get("parameters")
    if isinstance(params, dict) and params and rng.random() < 0.6:
        name = rng.choice(list(params))
        spec = params[name]
        value = rng.choice(NUMBERS)
        if isinstance(spec, dict):
            spec["value"] = value
        else:
            params[name] = value
        return
    numbers = _leaves(d, (int, float))
    if numbers:
        container, key = rng.choice(numbers)
        container[key] = rng.choice(NUMBERS)


def m_wrong_type(d, rng):
    leaves = _leaves(d, (str, int, float, bool))
    tables = [t for t in _tables(d) if t]
    if leaves and rng.random() < 0.7:
        container, key = rng.choice(leaves)
    elif tables:
        container = rng.choice(tables)
        key = rng.choice(list(container))
    else:
        return
    container[key] = copy.deepcopy(rng.choice(OTHER_TYPES))


def m_delete_key(d, rng):
    tables = [t for t in _tables(d) if t]
    if tables:
        t = rng.choice(tables)
        del t[rng.choice(list(t))]


def m_unicode_name(d, rng):
    section = rng.choice(["parameters", "outputs", "ports", "elements", "scenarios"])
    table = d.get(section)
    if isinstance(table, dict) and table:
        old = rng.choice(list(table))
        table[rng.choice(UNICODE)] = table.pop(old)


def m_control(d, rng):
    control = d.get("control")
    if not isinstance(control, dict):
        return
    steps = [k for k, v in control.items() if isinstance(v, dict)]
    op = rng.randrange(5)
    if op == 0 and steps:
        control[rng.choice(steps)]["procedure"] = rng.choice(
            ["no_such_procedure", "flywheel", "passify_valve", "coordination_law", ""])
    elif op == 1 and steps:
        del control[rng.choice(steps)]
    elif op == 2 and isinstance(control.get("steps"), list):
        control["steps"].append(rng.choice(["ghost", "valve", "passivity"]))
    elif op == 3 and steps:
        table = control[rng.choice(steps)]
        key = rng.choice(list(table))
        if key != "procedure":
            del table[key]
    elif isinstance(control.get("measured"), list):
        control["measured"].append(rng.choice(["ghost", "p_x", "q"]))


_SWAPS = {"0": "1", "1": "0", "Se": "Sf", "Sf": "Se", "I": "C", "C": "I", "TF": "GY",
          "GY": "TF", "De": "Df", "Df": "De", "MSe": "MSf", "MSf": "MSe", "MTF": "MGY",
          "MGY": "MTF", "R": "MR", "MR": "R"}


def m_swap_kind(d, rng):
    """Turn an element into its dual kind (a 0- into a 1-junction, an I into a C, ...)."""
    if not (els := _elements(d)):
        return
    spec = els[rng.choice(list(els))]
    if isinstance(spec, dict) and spec.get("kind") in _SWAPS:
        spec["kind"] = _SWAPS[spec["kind"]]
        if spec["kind"] in ("Sf", "MSf", "I") and "effort" in spec:
            spec["flow"] = spec.pop("effort")
        elif spec["kind"] in ("Se", "MSe", "C") and "flow" in spec:
            spec["effort"] = spec.pop("flow")


def m_extreme_value(d, rng):
    """Scale a numeric parameter value by 1e-150 or 1e150 (finite, sign kept)."""
    params = d.get("parameters")
    if not isinstance(params, dict):
        return
    numeric = [(n, s) for n, s in params.items()
               if isinstance(s, dict) and isinstance(s.get("value"), float)]
    if numeric:
        name, spec = rng.choice(numeric)
        spec["value"] *= rng.choice([1e-150, 1e150, 1e-300])
        spec.pop("range", None)


MUTATIONS = [m_delete_element, m_duplicate_element, m_rename_element_key,
             m_rename_element_everywhere, m_delete_bond, m_duplicate_bond, m_flip_bond,
             m_retarget_bond, m_cyclic_signals, m_corrupt_expression, m_corrupt_expression,
             m_bad_number, m_wrong_type, m_delete_key, m_unicode_name, m_control,
             m_swap_kind, m_swap_kind, m_extreme_value, m_extreme_value]


def mutated(path: Path, rng: random.Random) -> tuple[str, list[str]]:
    """The text of ``path`` after one to three random mutations, and their names."""
    data = tomllib.loads(path.read_text())
    names = []
    for _ in range(rng.choice([1, 1, 2, 3])):
        m = rng.choice(MUTATIONS)
        m(data, rng)
        names.append(m.__name__)
    return dumps_toml(data), names


# -- running a command -------------------------------------------------------------
class _Timeout(BaseException):
    """Raised by the alarm: a command took longer than its bound."""


@contextlib.contextmanager
def _bounded(seconds: int):
    def ring(signum, frame):
        raise _Timeout(f"no result after {seconds} s")

    old = signal.signal(signal.SIGALRM, ring)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """Run ``bondsynth ARGV`` in-process within the time bound: (status, stdout, stderr)."""
    capsys.readouterr()
    with _bounded(SECONDS):
        try:
            rc = main(argv)
        except SystemExit as exc:
            if isinstance(exc.code, str):
                print(exc.code, file=sys.stderr)
            rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return rc, out, err


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _model_files() -> set[str]:
    return {p.name for p in (ROOT / "models").glob("*.toml")}


def assert_clean(rc: int, out: str, err: str, context: str, *, result_ok: bool) -> None:
    """Status 0, or 1 with clean error lines each naming the file (``result_ok``: a
    failed proof printed on stdout is a result, not an error)."""
    assert rc in (0, 1), f"{context}: status {rc}\n{err}"
    lines = err.splitlines()
    for line in lines:
        assert "Traceback" not in line and "internal error" not in line, f"{context}: {err}"
        assert line.strip(), f"{context}: empty stderr line in {err!r}"
        assert CASE in line, f"{context}: line does not name the file: {line!r}"
    if rc == 1 and not lines:
        assert result_ok and out.strip(), f"{context}: status 1 without a message"


def fuzz_case(path: Path, rng: random.Random, tmp: Path, capsys, commands) -> None:
    """Mutate ``path``, run each command on it and check the outcome."""
    text, names = mutated(path, rng)
    (tmp / CASE).write_text(text, encoding="utf-8")
    before = _files(tmp)
    models_before = _model_files()
    for argv in commands(text):
        rc, out, err = run_cli([argv[0], CASE, *argv[1:]], capsys)
        context = f"{path.name} {names} bondsynth {' '.join(argv)}"
        assert_clean(rc, out, err, context, result_ok=argv[0] in ("verify", "synthesize"))
        assert _files(tmp) == before, f"{context}: files created {_files(tmp) - before}"
    assert _model_files() == models_before


def _symbolic_commands(text: str) -> list[list[str]]:
    cmds = [["check"], ["check", "--json"], ["equations"], ["verify", "--samples", "20",
                                                             "--quiet"]]
    return cmds


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty working directory (the cases' files and outputs go here)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


# -- the writer ----------------------------------------------------------------------
@pytest.mark.parametrize("path", MODEL_FILES, ids=[p.stem for p in MODEL_FILES])
def test_writer_round_trips_every_model(path):
    """dumps_toml of a model's data reads back as the same data."""
    data = tomllib.loads(path.read_text())
    assert tomllib.loads(dumps_toml(data)) == data


def test_writer_round_trips_awkward_values():
    """NaN, infinities, Unicode, control characters and nested lists survive the writer."""
    data = {"a": {"b c": [1, 2.5, "x\x7f\"\\\n", ["ü"]], "d": {"e": -math.inf, "f": True}},
            "t": [{"x": {"y": 1}}], "n": math.inf}
    back = tomllib.loads(dumps_toml(data))
    assert back == data


def test_mutations_are_deterministic():
    """The same seed gives the same mutated text."""
    texts = [mutated(FAST[0], random.Random(7))[0] for _ in range(2)]
    assert texts[0] == texts[1]


# -- the checker itself ----------------------------------------------------------------
@pytest.mark.parametrize("err", [
    "internal error: TypeError: unhashable type: 'list' (run again with --traceback)\n",
    "error: the weight -rho of part 'master' is not shown to be >= 0\n",
    "Traceback (most recent call last):\n",
    f"error: {CASE}: one\n\nerror: {CASE}: two\n"])
def test_checker_rejects_unclean_errors(err):
    """assert_clean fails on an internal error, a line without the file, a traceback, a gap."""
    with pytest.raises(AssertionError):
        assert_clean(1, "", err, "test", result_ok=False)


def test_checker_rejects_silent_failures():
    """assert_clean fails on status 1 without a message, and on status 2."""
    with pytest.raises(AssertionError):
        assert_clean(1, "", "", "test", result_ok=False)
    with pytest.raises(AssertionError):
        assert_clean(2, "", f"error: {CASE}: x\n", "test", result_ok=False)


def test_bound_interrupts_a_hang():
    """The time bound stops a command that does not return."""
    with pytest.raises(_Timeout), _bounded(1):
        while True:
            pass


# -- the fuzz cases --------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_symbolic_commands_on_mutated_models(seed, workdir, capsys):
    """check, equations and verify on 12 mutated fast models per seed end cleanly."""
    rng = random.Random(seed)
    for _ in range(12):
        fuzz_case(rng.choice(FAST), rng, workdir, capsys, _symbolic_commands)


@pytest.mark.parametrize("seed", range(3))
def test_synthesize_on_mutated_models(seed, workdir, capsys):
    """synthesize on 3 mutated copies of a model with [control] per seed ends cleanly."""
    rng = random.Random(100 + seed)
    for _ in range(3):
        fuzz_case(SYNTH, rng, workdir, capsys, lambda text: [["synthesize", "--quiet"]])


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in MODEL_FILES if p not in FAST],
                         ids=lambda p: p.stem)
def test_check_and_equations_on_mutated_large_models(path, workdir, capsys):
    """check and equations on 6 mutated copies of each large model end cleanly."""
    rng = random.Random(path.stem)
    for _ in range(6):
        fuzz_case(path, rng, workdir, capsys, lambda text: [["check"], ["equations"]])


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(2))
def test_synthesize_on_mutated_seed_model(seed, workdir, capsys):
    """synthesize on 3 mutated copies of the first seed's model per seed ends cleanly."""
    rng = random.Random(200 + seed)
    for _ in range(3):
        fuzz_case(ROOT / "models" / "hydraulic_teleop_1dof.toml", rng, workdir, capsys,
                  lambda text: [["synthesize", "--quiet"]])


# -- hang-prone inputs, in a subprocess with a timeout ------------------------------------
_MSD = (ROOT / "models" / "mass_spring_damper.toml").read_text()
HANG_PRONE = {
    "nesting-10000": _MSD.replace('expr = "x"', 'expr = "' + "(" * 9990 + "x" + ")" * 9990
                                  + '"'),
    "power-tower": _MSD.replace("value = 2.0", 'value = "9**9**9**9"'),
    "exponent-1e9": _MSD.replace('effort = "k*q_K"', 'effort = "k*q_K**(10**9)"'),
    "megabyte": _MSD.replace('effort = "k*q_K"', 'effort = "k*(' + "+".join(["q_K"] * 250_000)
                             + ')"'),
}
#: Inputs the parser bounds cheaply: run in-process, within the alarm's bound.
BOUNDED = {
    "float-power": _MSD.replace("value = 2.0", 'value = "1.0000001**(10**12)"'),
    "nested-calls": _MSD.replace('effort = "k*q_K"', 'effort = "k*' + "sqrt(" * 150 + "q_K"
                                 + ")" * 150 + '"'),
    "wide-sum": _MSD.replace('effort = "k*q_K"', 'effort = "k*(' + "+".join(
        f"q_K**{i % 7}" for i in range(800)) + ')"'),
    "many-pieces": _MSD.replace('effort = "k*q_K"', 'effort = "k*piecewise(' + ", ".join(
        f"{i}, q_K < {i}" for i in range(300)) + ', q_K)"'),
}


@pytest.mark.parametrize("name", sorted(HANG_PRONE))
def test_hang_prone_input_ends_in_time(name, tmp_path):
    """bondsynth equations on a hang-prone file ends within 60 s with clean errors."""
    (tmp_path / CASE).write_text(HANG_PRONE[name], encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "bondsynth", "equations", CASE],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert_clean(done.returncode, done.stdout, done.stderr, name, result_ok=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == [CASE]


@pytest.mark.parametrize("name", sorted(BOUNDED))
def test_large_input_ends_in_time(name, workdir, capsys):
    """bondsynth equations on a large but bounded expression ends cleanly within the bound."""
    (workdir / CASE).write_text(BOUNDED[name], encoding="utf-8")
    rc, out, err = run_cli(["equations", CASE], capsys)
    assert_clean(rc, out, err, name, result_ok=False)
    assert sorted(p.name for p in workdir.iterdir()) == [CASE]


# -- commands that write a folder -------------------------------------------------------
_COMPLETE = {"codegen": "manifest.json", "simulate": "metrics.json", "run": "report.md"}
_BENIGN = [m_bad_number, m_corrupt_expression, m_delete_key, m_control]


def _writing_case(command: str, seed: int) -> str:
    rng = random.Random(f"{command}{seed}")
    data = tomllib.loads(SYNTH.read_text())
    if seed:
        rng.choice(_BENIGN)(data, rng)
    return dumps_toml(data)


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(_COMPLETE))
@pytest.mark.parametrize("seed", range(2))
def test_writing_command_leaves_no_partial_folder(command, seed, workdir, capsys):
    """codegen/simulate/run -o DIR end cleanly; DIR is complete on success, absent on failure."""
    (workdir / CASE).write_text(_writing_case(command, seed), encoding="utf-8")
    extra = {"codegen": ["--samples", "5"], "run": ["--samples", "5"], "simulate": []}
    rc, out, err = run_cli([command, CASE, "-o", "out", "--quiet", *extra[command]], capsys)
    lines = [ln for ln in err.splitlines() if not ln.startswith(f"{command}: ")]
    assert_clean(rc, out, "\n".join(lines), f"{command} seed {seed}", result_ok=True)
    assert {p.name for p in workdir.iterdir()} <= {CASE, "out"}
    if (workdir / "out").exists():
        assert (workdir / "out" / _COMPLETE[command]).is_file(), err


# -- regressions: the bugs the fuzzing found ---------------------------------------------
@pytest.mark.slow
def test_synthesize_error_of_the_composition_names_the_file(workdir, capsys):
    """A flipped operator bond makes the composition fail with a message naming the file."""
    text = (ROOT / "models" / "hydraulic_teleop_1dof.toml").read_text()
    old = 'from = "T_q"\nto = "joystick_rate"'
    assert old in text
    (workdir / CASE).write_text(text.replace(old, 'from = "joystick_rate"\nto = "T_q"'))
    rc, out, err = run_cli(["synthesize", CASE, "--quiet"], capsys)
    assert_clean(rc, out, err, "flipped T_q", result_ok=False)


@pytest.mark.slow
def test_run_with_a_bad_scenario_leaves_no_folder(workdir, capsys):
    """run -o DIR whose scenario fails after synthesis and compilation leaves no DIR."""
    text = SYNTH.read_text()
    assert "duration = 4.0" in text
    (workdir / CASE).write_text(text.replace("duration = 4.0", "duration = 4.0\nseed = -1"))
    rc, out, err = run_cli(["run", CASE, "-o", "out", "--quiet", "--samples", "5"], capsys)
    assert rc == 1 and "seed" in err, err
    assert sorted(p.name for p in workdir.iterdir()) == [CASE]


def test_verify_error_of_a_dependent_storage_names_the_file(workdir, capsys):
    """A flow source on a mass (storage depending on an input) fails naming the file."""
    text = (ROOT / "models" / "mass_spring_damper.toml").read_text()
    assert 'kind = "Se"' in text
    (workdir / CASE).write_text(text.replace('kind = "Se"', 'kind = "Sf"', 1))
    rc, out, err = run_cli(["verify", CASE, "--quiet"], capsys)
    assert_clean(rc, out, err, "Sf on a mass", result_ok=False)


def test_synthesize_with_a_flow_source_as_master_command_fails_cleanly(workdir, capsys):
    """A master command turned into a flow source fails with a message naming the file."""
    text = SYNTH.read_text()
    old = '[elements.tau_m]\nkind = "Se"'
    assert old in text
    (workdir / CASE).write_text(text.replace(old, '[elements.tau_m]\nkind = "Sf"'))
    rc, out, err = run_cli(["synthesize", CASE, "--quiet"], capsys)
    assert_clean(rc, out, err, "tau_m as Sf", result_ok=False)


def test_verify_with_an_orifice_on_a_0_junction_fails_cleanly(workdir, capsys):
    """The orifice's 1-junction turned into a 0-junction: verify ends without an internal error."""
    text = (ROOT / "models" / "hydraulic_chamber_orifice.toml").read_text()
    old = '[elements.orifice_path]\nkind = "1"'
    assert old in text
    (workdir / CASE).write_text(text.replace(old, '[elements.orifice_path]\nkind = "0"'))
    rc, out, err = run_cli(["verify", CASE, "--quiet", "--samples", "20"], capsys)
    assert_clean(rc, out, err, "orifice on a 0-junction", result_ok=True)


def test_wide_sum_is_read(workdir, capsys):
    """An 800-term sum is one level deep, not 800: equations accepts it."""
    (workdir / CASE).write_text(BOUNDED["wide-sum"], encoding="utf-8")
    rc, out, err = run_cli(["equations", CASE], capsys)
    assert (rc, err) == (0, "") and "d/dt p_M" in out


@pytest.mark.parametrize("value", ['["I"]', '{ kind = "I" }', "1"])
def test_field_port_of_another_type_is_reported(value, workdir, capsys):
    """A field port whose kind is a list, table or number is reported, naming the port."""
    text = (ROOT / "models" / "two_link_arm.toml").read_text()
    old = 'ports = { w1 = "I"'
    assert old in text
    (workdir / CASE).write_text(text.replace(old, f"ports = {{ w1 = {value}"))
    rc, out, err = run_cli(["check", CASE], capsys)
    assert_clean(rc, out, err, value, result_ok=False)
    assert rc == 1 and "port 'w1' has kind" in err
