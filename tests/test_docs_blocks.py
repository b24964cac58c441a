"""Every fenced code block in README.md and docs/**/*.md runs, so the docs cannot drift.

Blocks by language:

* ``bash``: each command runs in a scratch directory holding links to ``models/``
  and ``examples/``; a line starting with ``bondsynth`` runs in-process
  (``bondsynth.cli.main``), ``python`` runs as ``sys.executable``, anything else
  (``make``, ``gcc``, ``./loop``) as a subprocess without a shell. Each must exit 0.
* ``python``: executed in order, one namespace per file, in the same directory.
* ``toml``: a block with a ``[model]`` table is checked as ``bondsynth check`` does
  (``loads_model``, then ``assign_causality``); any other block must be valid TOML.
* ``json``: must parse. ``c``: must be written to a file (see ``file:``) for a later
  ``bash`` block to compile. ``text``: output or prose, not run.

Markers, HTML comments on the lines right before a fence (blank lines allowed):

* ``<!-- not-run: REASON -->``: skipped (the reason must be given).
* ``<!-- exit-status: N -->``: a one-command ``bash`` block expected to exit with N;
  on a ``toml`` model, N = 1 means the model must fail the check.
* ``<!-- file: NAME -->``: the block's text is written to NAME in the scratch directory.
* ``<!-- slow -->``: the block runs only in the slow test (as the ``bash`` blocks that
  run ``synthesize``, ``codegen``, ``simulate`` or ``run`` do).
* ``<!-- output -->``: a ``text`` block that must appear in what the block before it
  printed (stdout, then stderr, command by command); a line ``...`` stands for any
  number of omitted lines.

The blocks that run ``bondsynth synthesize``, ``codegen``, ``simulate`` or ``run``
(3-60 s each) run only in the slow test of their file; the quick test of that file
runs the rest, so nothing after such a block may depend on its files.
"""

from __future__ import annotations

import contextlib
import difflib
import importlib.util
import io
import json
import re
import shlex
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from bondgraph import BondGraphError, assign_causality, loads_model
from conftest import ROOT

DOC_FILES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md"]
IDS = [str(p.relative_to(ROOT)) for p in DOC_FILES]
LANGUAGES = {"bash", "python", "toml", "json", "c", "text"}
MARKERS = {"not-run", "exit-status", "file", "output", "slow"}
EXPENSIVE = {"codegen", "simulate", "run"}
SLOW = EXPENSIVE | {"synthesize"}          # 3-10 s each
#: The most expensive blocks the docs may hold (CI time: about 10-30 s each).
MAX_EXPENSIVE = 3

#: The README's installation lines, skipped by name: they create a virtual environment
#: and install into it (CI's .ci/run does exactly that, in a fresh environment).
INSTALL_LINES = {
    "python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/bondsynth run":
        "installs the package into a fresh virtual environment, then runs `bondsynth run`",
    "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest":
        "installs into a fresh virtual environment and runs the whole test suite (.ci/run)",
}

_FENCE = re.compile(r"^```([A-Za-z0-9_+-]*)\s*$")
_MARKER = re.compile(r"^<!--\s*([A-Za-z][\w-]*)\s*(?::\s*(.*?))?\s*-->\s*$")
_SHELL = ("&&", "||", "|", ";", ">", "<", "$(", "`")
_SKIPPED = object()           # the output of a block that did not run


@dataclass(frozen=True)
class Block:
    """One fenced block: where it is, its language, its text and its markers."""

    path: Path
    line: int
    lang: str
    text: str
    markers: dict = field(default_factory=dict)

    @property
    def where(self) -> str:
        shown = self.path.relative_to(ROOT) if self.path.is_relative_to(ROOT) else self.path.name
        return f"{shown}:{self.line}"

    def commands(self) -> list[str]:
        """The block's shell lines, continuations joined, comments dropped."""
        joined = self.text.replace("\\\n", " ")
        return [s.strip() for s in joined.splitlines()
                if s.strip() and not s.strip().startswith("#")]

    def subcommands(self) -> set[str]:
        """The ``bondsynth`` subcommands a bash block runs."""
        if self.lang != "bash":
            return set()
        argvs = [shlex.split(c) for c in self.commands()]
        return {argv[1] for argv in argvs if argv[:1] == ["bondsynth"] and len(argv) > 1}

    @property
    def expensive(self) -> bool:
        """Whether the block runs ``bondsynth codegen``, ``simulate`` or ``run``."""
        return bool(self.subcommands() & EXPENSIVE)

    @property
    def slow(self) -> bool:
        """Whether the block runs only in the slow test (expensive, or a synthesis)."""
        return "slow" in self.markers or bool(self.subcommands() & SLOW)


def blocks(path: Path) -> list[Block]:
    """Every fenced block of a markdown file, with the markers right before it."""
    lines = path.read_text().splitlines()
    found, i = [], 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start = i
        i += 1
        while i < len(lines) and lines[i].rstrip() != "```":
            i += 1
        assert i < len(lines), f"{path.name}:{start + 1}: unclosed code fence"
        markers, j = {}, start - 1
        while j >= 0 and (not lines[j].strip() or _MARKER.match(lines[j])):
            if lines[j].strip():
                key, value = _MARKER.match(lines[j]).groups()
                markers[key] = value or ""
            j -= 1
        found.append(Block(path, start + 1, m.group(1), "\n".join(lines[start + 1:i]) + "\n",
                           markers))
        i += 1
    return found


def _run_line(line: str, cwd: Path) -> tuple[int, str, str]:
    """Run one command line: bondsynth in-process, anything else as a subprocess."""
    argv = shlex.split(line)
    if argv[0] == "bondsynth":
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            from bondsynth.cli import main

            try:
                code = main(argv[1:])
            except SystemExit as exc:          # argparse usage errors and --help
                code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
        return code, out.getvalue(), err.getvalue()
    if argv[0] in ("python", "python3"):
        argv = [sys.executable, *argv[1:]]
    done = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=300,
                          check=False)
    return done.returncode, done.stdout, done.stderr


def _check_output(shown: str, actual: str, where: str) -> None:
    """The shown lines appear in order; runs without a ``...`` line are consecutive."""
    got = [s.rstrip() for s in actual.splitlines()]
    segments, current = [], []
    for line in shown.splitlines():
        if line.strip() == "...":
            segments.append(current)
            current = []
        else:
            current.append(line.rstrip())
    segments.append(current)
    pos = 0
    for seg in (s for s in segments if s):
        for k in range(pos, len(got) - len(seg) + 1):
            if got[k:k + len(seg)] == seg:
                pos = k + len(seg)
                break
        else:
            raise AssertionError(f"{where}: the shown output is not what the command prints "
                                 f"now; first unmatched line {seg[0]!r}; it prints:\n{actual}")


def _run_bash(block: Block, cwd: Path) -> str:
    expected = int(block.markers.get("exit-status", 0))
    commands = block.commands()
    if "exit-status" in block.markers:
        assert len(commands) == 1, f"{block.where}: an exit-status block holds one command"
    printed = []
    for line in commands:
        if block.path.name == "README.md" and line in INSTALL_LINES:
            continue
        assert not any(tok in line for tok in _SHELL), (
            f"{block.where}: {line!r} needs a shell; write one command per line "
            "or mark the block <!-- not-run: REASON -->")
        assert not re.search(r"-m venv|pip install", line), (
            f"{block.where}: {line!r} installs packages; mark it <!-- not-run: REASON -->")
        code, out, err = _run_line(line, cwd)
        assert code == expected, (f"{block.where}: {line!r} exited {code}, expected "
                                  f"{expected}\n--- stdout\n{out}\n--- stderr\n{err}")
        printed.append(out + err)
    return "".join(printed)


def _check_model(block: Block) -> None:
    """What ``bondsynth check`` does: load, validate, assign causality."""
    if block.markers.get("exit-status", "0") == "0":
        assign_causality(loads_model(block.text, source=block.where))
        return
    with pytest.raises(BondGraphError):
        assign_causality(loads_model(block.text, source=block.where))


def run_file(path: Path, cwd: Path, *, slow: bool) -> list[Block]:
    """Run a file's blocks in order in ``cwd``; return the blocks that ran."""
    (cwd / "models").symlink_to(ROOT / "models")
    (cwd / "examples").symlink_to(ROOT / "examples")
    namespace: dict = {"__name__": "__docs__"}
    ran, previous = [], None
    for block in blocks(path):
        if "not-run" in block.markers or (block.slow and not slow):
            previous = _SKIPPED
            continue
        if "output" in block.markers and previous is _SKIPPED:
            continue
        if "file" in block.markers:
            target = cwd / block.markers["file"]
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(block.text)
        output_of, previous = previous, None
        if block.lang == "bash":
            previous = _run_bash(block, cwd)
        elif block.lang == "python":
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                exec(compile(block.text, block.where, "exec"), namespace)  # noqa: S102
            previous = out.getvalue()
        elif block.lang == "toml":
            if re.search(r"^\[model\]", block.text, re.M):
                _check_model(block)
            else:
                tomllib.loads(block.text)
        elif block.lang == "json":
            json.loads(block.text)
        elif block.lang == "c":
            assert "file" in block.markers, (f"{block.where}: a C block must be written to a "
                                             "file (<!-- file: NAME -->) and compiled")
        elif block.lang == "text" and "output" in block.markers:
            assert output_of is not None, f"{block.where}: <!-- output --> follows no run block"
            _check_output(block.text, output_of, block.where)
        ran.append(block)
    return ran


@pytest.mark.parametrize("path", DOC_FILES, ids=IDS)
def test_blocks_are_well_formed(path):
    """Each block has a known language, no misspelt marker, and not-run gives its reason."""
    for block in blocks(path):
        assert block.lang in LANGUAGES, (f"{block.where}: language {block.lang!r}; expected "
                                         f"one of {sorted(LANGUAGES)}")
        for key in set(block.markers) - MARKERS:      # other comments (sections) may stand there
            assert not difflib.get_close_matches(key.lower(), MARKERS, cutoff=0.6), (
                f"{block.where}: marker {key!r}; did you mean one of {sorted(MARKERS)}?")
        if "not-run" in block.markers:
            assert block.markers["not-run"].strip(), f"{block.where}: not-run without a reason"
        if "output" in block.markers:
            assert block.lang == "text", f"{block.where}: only a text block can be output"


@pytest.mark.parametrize("path", DOC_FILES, ids=IDS)
def test_every_fence_is_collected(path):
    """The collector sees every fence of the file; none is indented or ~~~ (it would not run)."""
    lines = path.read_text().splitlines()
    assert len([s for s in lines if s.startswith("```")]) == 2 * len(blocks(path))
    unseen = [n for n, s in enumerate(lines, 1) if re.match(r"\s+```|\s*~~~", s)]
    assert not unseen, f"{path.name}: indented or ~~~ code fences at lines {unseen}"


@pytest.mark.parametrize("path", DOC_FILES, ids=IDS)
def test_blocks_run(path, tmp_path, monkeypatch):
    """Every block of the file runs in order, except the slow ones (see SLOW)."""
    monkeypatch.chdir(tmp_path)
    run_file(path, tmp_path, slow=False)


SLOW_FILES = [p for p in DOC_FILES if any(b.slow for b in blocks(p))]


@pytest.mark.slow
@pytest.mark.parametrize("path", SLOW_FILES, ids=[str(p.relative_to(ROOT)) for p in SLOW_FILES])
def test_blocks_run_with_the_slow_ones(path, tmp_path, monkeypatch):
    """Every block of the file runs in order, synthesize, codegen, simulate and run included."""
    monkeypatch.chdir(tmp_path)
    ran = run_file(path, tmp_path, slow=True)
    assert any(b.slow for b in ran)


def test_expensive_blocks_are_few():
    """The docs hold at most MAX_EXPENSIVE codegen/simulate/run blocks (CI time)."""
    found = [b.where for p in DOC_FILES for b in blocks(p)
             if b.expensive and "not-run" not in b.markers]
    assert len(found) <= MAX_EXPENSIVE, found


def test_readme_install_lines_exist():
    """Each skipped installation line is still in the README, word for word."""
    commands = [c for b in blocks(ROOT / "README.md") if b.lang == "bash" for c in b.commands()]
    for line in INSTALL_LINES:
        assert line in commands, line


def test_output_check_detects_drift():
    """An <!-- output --> block that the command no longer prints fails the check."""
    _check_output("a\n...\nc\n", "a\nb\nc\n", "here")
    with pytest.raises(AssertionError, match="first unmatched line 'a'"):
        _check_output("a\nb\n", "a\nx\nb\n", "here")


_BROKEN = """A page with a command that fails.

```bash
bondsynth check models/mass_spring_damper.toml
bondsynth check no_such_model.toml
```
"""


def test_a_failing_command_fails_its_file(tmp_path, monkeypatch):
    """A command that exits 1 without an exit-status marker fails the file's run."""
    page = tmp_path / "page.md"
    page.write_text(_BROKEN)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    with pytest.raises(AssertionError, match="no_such_model.toml' exited 1, expected 0"):
        run_file(page, work, slow=False)


def test_an_expected_failure_must_fail(tmp_path, monkeypatch):
    """A block marked exit-status 1 whose command succeeds fails the file's run."""
    page = tmp_path / "page.md"
    page.write_text("<!-- exit-status: 1 -->\n```bash\nbondsynth models\n```\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(AssertionError, match="exited 0, expected 1"):
        run_file(page, tmp_path, slow=False)


_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _prose(path: Path) -> str:
    return re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)


def anchors(path: Path) -> set[str]:
    """The heading anchors of a markdown file, as GitHub makes them."""
    found: set[str] = set()
    for title in re.findall(r"^#+ (.+)$", _prose(path), re.M):
        slug = re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")
        n = sum(1 for a in found if a == slug or re.fullmatch(re.escape(slug) + r"-\d+", a))
        found.add(f"{slug}-{n}" if n else slug)
    return found


@pytest.mark.parametrize("path", DOC_FILES, ids=IDS)
def test_relative_links_resolve(path):
    """Every relative link of the file points at an existing file, and at a heading."""
    for target in _LINK.findall(_prose(path)):
        if re.match(r"[a-z]+:", target):
            continue
        name, _, anchor = target.partition("#")
        file = path.parent / name if name else path
        assert file.exists(), f"{path.name}: {target}"
        if anchor and file.suffix == ".md":
            assert anchor in anchors(file), f"{path.name}: {target}: no such heading"


def test_anchors_are_githubs():
    """Heading anchors: lower case, punctuation dropped, spaces as hyphens, repeats numbered."""
    assert "control-the-objective-control" in anchors(ROOT / "docs" / "model-format.md")
    assert "3-the-first-seed-a-hydraulic-teleoperator" in anchors(ROOT / "docs" / "tutorial.md")


def _command_reference():
    spec = importlib.util.spec_from_file_location(
        "command_reference", ROOT / "examples" / "command_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_command_reference_is_current():
    """docs/commands.md is exactly what examples/command_reference.py renders now."""
    assert (ROOT / "docs" / "commands.md").read_text() == _command_reference().render()


def test_command_reference_documents_every_subcommand():
    """Each subcommand of the parser has a section with its every visible option."""
    import argparse

    from bondsynth.cli import build_parser

    text = (ROOT / "docs" / "commands.md").read_text()
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in sub.choices.items():
        assert f"\n## `bondsynth {name}`\n" in text, name
        section = text.split(f"\n## `bondsynth {name}`\n")[1].split("\n## ")[0]
        for action in parser._actions:
            if action.help != argparse.SUPPRESS:
                for option in action.option_strings:
                    assert f"`{option}" in section, (name, option)


def test_command_reference_check_mode(tmp_path):
    """command_reference.py --check exits 0 on the current file, 1 on a stale one."""
    module = _command_reference()
    assert module.main(["--check"]) == 0
    stale = tmp_path / "commands.md"
    stale.write_text("# stale\n")
    assert module.main(["--check", "--path", str(stale)]) == 1
