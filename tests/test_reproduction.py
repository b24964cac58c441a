"""The seed-paper reproduction report: examples/reproduce_seeds.py and docs/reproduction.md.

The script runs here in fast mode with the two slowest models left out (the backhoe and
the adiabatic pneumatic file; their rows must then say so); the committed page is the
full run. Symbolic re-checks are shown to be real by corrupting a law and seeing the
row's identity fail.
"""

import dataclasses
import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "reproduction.md"


def _script():
    """The module examples/reproduce_seeds.py (registered so its dataclasses resolve)."""
    name = "reproduce_seeds"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


R = _script()


@pytest.fixture(scope="module")
def fast(tmp_path_factory):
    """Seeds, rows, figures and page of one fast run (backhoe and adiabatic file skipped)."""
    out = tmp_path_factory.mktemp("reproduce")
    rows, seeds = R.reproduce(out, fast=True, skip=(R.BACKHOE, R.ADB), work=out / "build")
    figs = [(caption, out / "reproduction" / name, "")
            if (out / "reproduction" / name).is_file() else (caption, None, "")
            for name, caption, _ in R.FIGURES]
    return seeds, rows, figs, (out / "reproduction.md").read_text(encoding="utf-8")


def _valid(status: str) -> bool:
    return status == "matches" or bool(re.fullmatch(r"(differs|not reproduced): \S.*", status))


def _table(text: str) -> list[list[str]]:
    """The cells of the page's claim table (header and rule dropped)."""
    rows = [line.split(" | ") for line in text.splitlines() if line.startswith("| ")]
    return [[c.strip(" |") for c in r] for r in rows[2:]]


# -- the fast run -------------------------------------------------------------------------------
@pytest.mark.slow
def test_every_row_has_a_status_with_a_reason(fast):
    """Each row is matches, differs: <why> or not reproduced: <why>."""
    _, rows, _, _ = fast
    bad = [(r.id, r.status) for r in rows if not _valid(r.status)]
    assert not bad


@pytest.mark.slow
def test_rows_are_the_claim_list_in_order(fast):
    """One row per claim, same ids, same order, ids unique."""
    _, rows, _, _ = fast
    ids = [c.id for c in R.CLAIMS]
    assert [r.id for r in rows] == ids and len(set(ids)) == len(ids)


@pytest.mark.slow
def test_matching_rows_with_a_proof_were_rechecked(fast):
    """Every 'matches' row whose symbolic column says proved re-checked its identity (True)."""
    _, rows, _, _ = fast
    for r in rows:
        if r.status == "matches" and r.symbolic.startswith("proved"):
            assert r.checked is True, r.id


@pytest.mark.slow
def test_first_seed_rows_are_reproduced(fast):
    """The first seed's identities all re-check; its rows are matches or explained differences."""
    _, rows, _, _ = fast
    first = [r for r in rows if r.id.startswith("000-")]
    assert all(r.checked is not False for r in first)
    assert {r.id for r in first if r.status == "matches"} >= {
        "000-valve-bandwidth", "000-skew-eq31", "000-flywheel", "000-release",
        "000-loop-passivity"}


@pytest.mark.slow
def test_skipped_models_say_so(fast):
    """Rows of a skipped model are 'not reproduced' and name the skip."""
    _, rows, _, _ = fast
    for r in rows:
        if r.id.startswith("001-") and r.id != "001-experiment":
            assert r.status.startswith("not reproduced: NotRun:") and "skip" in r.status, r.id


@pytest.mark.slow
def test_numbers_are_the_runs(fast):
    """The rows print the runs' numbers: the audit minima, the wall run's RMS q_E."""
    seeds, rows, _, _ = fast
    row = next(r for r in rows if r.id == "000-loop-passivity")
    assert f"free {seeds.metrics(R.FIRST, 'free')['audit_min']:.4g} J" in row.simulated
    e = seeds.trajectory(R.ISO, "wall").column("E", "outputs")
    rms = float((e ** 2).mean() ** 0.5)
    row = next(r for r in rows if r.id == "002-backstepping")
    assert f"(approach, impact, hold) {1e3 * rms:.3g} mm" in row.simulated


@pytest.mark.slow
def test_a_corrupted_spool_law_fails_the_eq17_recheck(fast):
    """A law whose spool command lost its feed-forward term makes the Eq 17 identity fail."""
    seeds, _, _, _ = fast
    law = seeds.law(R.FIRST)
    w = next(e.symbol for e in law.estimates)
    commands = tuple(dataclasses.replace(c, expr=c.expr.xreplace({w: 0})) if c.name == "u"
                     else c for c in law.commands)
    broken = dataclasses.replace(law, commands=commands)
    spoiled = R.Seeds(seeds.work, fast=True)
    spoiled.use_law(R.FIRST, broken)
    assert R.sym_eq17(spoiled)[1] is False
    assert R.sym_eq17(seeds)[1] is True


@pytest.mark.slow
def test_a_corrupted_rate_fails_the_skew_recheck(fast):
    """Doubling the law's lambda_E makes Omega non-skew: the Eq 31 row's identity fails."""
    seeds, _, _, _ = fast
    law = seeds.law(R.FIRST)
    defs = tuple(dataclasses.replace(d, expr=2 * d.expr) if str(d.symbol) == "lambda_E" else d
                 for d in law.definitions)
    spoiled = R.Seeds(seeds.work, fast=True)
    spoiled.use_law(R.FIRST, dataclasses.replace(law, definitions=defs))
    assert R.sym_skew(spoiled)[1] is False


@pytest.mark.slow
def test_page_lists_every_row_and_figure(fast):
    """The rendered table has the claim ids in order; each drawn figure is an image link."""
    _, rows, figs, text = fast
    assert [c[0] for c in _table(text)] == [r.id for r in rows]
    for caption, path, _ in figs:
        if path is not None:
            assert f"![{caption}](reproduction/{path.name})" in text
        else:
            assert f"{caption}: not drawn — NotRun: " in text
    assert sum(p is not None for _, p, _ in figs) >= 3


# -- cheap checks ---------------------------------------------------------------------------
def test_status_rules():
    """matches needs a re-checked identity or a number within tolerance; reasons are kept."""
    assert R.status_of(True, None, "") == "matches"
    assert R.status_of(None, np.bool_(True), "why") == "matches"      # a numpy comparison
    assert R.status_of(None, np.bool_(False), "why") == "differs: why"
    assert R.status_of(None, None, "") .startswith("not reproduced: ")
    assert R.status_of(True, None, "no samples") == "not reproduced: no samples"
    assert R.status_of(True, False, "too big") == "differs: too big"
    assert R.status_of(False, True, "").startswith("differs: the symbolic identity failed")
    assert R.status_of(None, True, "") == "matches"


def test_exact_point_check_detects_a_difference():
    """The seeded rational-point check accepts an identity and refuses a non-identity."""
    x, y = sympy.symbols("x y")
    same = sympy.Matrix([sympy.cos(x) ** 2 * y / (y + 1) - y * sympy.cos(x) ** 2 / (1 + y)])
    assert R._zero_at_points(same)
    assert not R._zero_at_points(sympy.Matrix([sympy.cos(x) - sympy.cos(y)]))


def test_committed_page_rows_are_the_claims():
    """docs/reproduction.md (the full run) has one row per claim, in order, each with a status."""
    table = _table(DOC.read_text(encoding="utf-8"))
    assert [c[0] for c in table] == [c.id for c in R.CLAIMS]
    assert all(_valid(c[-1]) for c in table)


def test_committed_page_images_exist_and_no_block_runs():
    """Its images are in docs/reproduction/; it has no runnable fenced block."""
    text = DOC.read_text(encoding="utf-8")
    images = re.findall(r"!\[[^\]]*\]\((reproduction/[^)]+\.png)\)", text)
    assert images and all((DOC.parent / i).is_file() for i in images)
    assert not re.search(r"(?m)^```(bash|python|toml)", text)
    assert "in fast mode" not in text


def test_unknown_skip_is_refused(capsys):
    """--skip takes only a seed model."""
    with pytest.raises(SystemExit):
        R.main(["--fast", "--skip", "rlc_circuit"])
    assert "invalid choice" in capsys.readouterr().err
