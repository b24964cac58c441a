"""The controller as files: C source, documented header, example loop, Makefile, manifest.

Three separate steps, each a function:

* :func:`write_controller` writes, into one directory,

  - ``<name>.c`` — CasADi's C code of ``<name>_step``
    (:func:`codegen.controller.controller_function`), written as
    ``<name>_core(y, xc, <name>_prepare(p))`` (:mod:`codegen.parametric`: the
    parameter-only subexpressions apart), followed by a convenience wrapper
    ``<name>_control`` with static work arrays that runs ``<name>_prepare`` only
    when the parameters change and ``<name>_core`` every step;
  - ``<name>.h`` — every input, state, output, fault flag and parameter
    with its unit and description, the sample period, index macros, the
    parameter struct ``<name>_params`` with its nominal values as the
    initialiser ``<NAME>_PARAMS_DEFAULT``, the initial state
    ``<NAME>_XC_INITIAL`` and the prototypes;
  - ``main.c`` — runs the loop on synthetic sinusoidal measured data inside
    the declared ranges and prints the per-step time (min, median, p99, max
    in ns, ``clock_gettime``);
  - ``Makefile`` — ``gcc -std=c99 -Wall -Wextra -Werror -O2 -fno-math-errno
    $(ARCH)``, ``ARCH ?= -march=native`` (:data:`MAKE_ARCH`; ``make ARCH=`` for a
    portable build); targets ``main`` (the default), ``lib<name>.so``, ``run``,
    ``clean``;
  - ``manifest.json`` — sha256 of the law's canonical JSON, of the
    generator's own source, the casadi/sympy/bondsynth versions and the
    sha256 of every file. When it matches and the files are intact, nothing
    is rewritten (``force=True`` rewrites).

  No file calls a dynamic-memory function (checked before anything is
  written); every file is written atomically (a temporary file beside it, then
  ``os.replace``), the manifest last.
* :func:`build_controller` compiles ``<name>.c`` into a shared library
  (:func:`codegen.cbuild.build_shared`, a content-hashed file name).
* :func:`validate_controller` loads the library with ctypes, calls
  ``<name>_control`` at seeded random points — measured signals in
  ``law.ranges``, nominal parameters, states in a box around their initial
  values — for two consecutive steps each (the first uninitialised, the
  second with the first's state), and compares every output with
  :func:`codegen.controller.reference_step` (relative error ≤ 1e-10 where the
  reference is finite; fault flags equal).

The C API (see the header)::

    int <name>_control(const double* y, double* xc, const <name>_params* p,
                       double* u, double* fault);

updates ``xc`` in place and returns the number of fault flags set (0: a clean
step) or -1 if a CasADi function failed. It uses static work arrays and keeps
the derived parameters ``pd`` of the last ``*p`` (recomputed when ``*p`` differs
byte for byte), so it is not re-entrant; ``<name>_prepare`` and ``<name>_core``
(CasADi's C API) are, with caller-owned ``pd`` and work arrays.

Structural preconditions: those of :func:`~codegen.controller.controller_function`;
parameter names are C identifiers.

Examples
--------
>>> import tempfile, sympy
>>> from synthesis.control_law import ControlLaw, Signal, Command
>>> x, k = sympy.symbols("x k", real=True)
>>> law = ControlLaw(name="spring", measured=(Signal(x, "m", "position"),), definitions=(),
...                  states=(), estimates=(), commands=(Command("F", -k * x, "N", "force"),),
...                  parameters=((k, 2.0),), sample_period=1e-3, ranges=((x, (-1.0, 1.0)),))
>>> with tempfile.TemporaryDirectory() as tmp:
...     files = write_controller(law, tmp)
...     again = write_controller(law, tmp)
...     check = validate_controller(law, build_controller(files), samples=5)
>>> files.regenerated, again.regenerated, check.passed
(True, False, True)
>>> [p.name for p in files.files]
['spring.c', 'spring.h', 'main.c', 'Makefile', 'manifest.json']

References
----------
CasADi's C code generation (Andersson et al., Math. Prog. Comp. 11, 2019); the
first seed's 1 kHz digital controller (SEED_MATH, "Numerical closed-loop
simulation").
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import sympy

import bondgraph

from .cbuild import FunctionInfo, GeneratedCode, build_shared, dynamic_memory_calls, generate_c
from .controller import SINGULAR, ControllerFunction, controller_function, reference_step
from .errors import CodegenError

__all__ = ["Artifacts", "Validation", "write_controller", "build_controller",
           "validate_controller", "TOLERANCE"]

#: Largest relative error accepted by :func:`validate_controller`.
TOLERANCE = 1e-10

#: Steps run by the example main.c (override with ``make CFLAGS+=-DN_STEPS=...``).
MAIN_STEPS = 100000

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while".split())
_SOURCES = ("controller.py", "artifacts.py", "translate.py", "cbuild.py")


@dataclass(frozen=True)
class Artifacts:
    """The files written by :func:`write_controller`.

    Attributes
    ----------
    name : str
        Base name (``<name>.c``, ``<name>_step``, ``<name>_control``).
    directory : pathlib.Path
    files : tuple of pathlib.Path
        ``<name>.c``, ``<name>.h``, ``main.c``, ``Makefile``, ``manifest.json``.
    law_sha256 : str
        sha256 of the law's canonical JSON.
    regenerated : bool
        False when the manifest matched and nothing was rewritten.
    function : FunctionInfo
        The signature of ``<name>_step``.
    flops : int
        Operations of the step.
    fault_names : tuple of str
    sample_period : float
    """

    name: str
    directory: Path
    files: tuple
    law_sha256: str
    regenerated: bool
    function: FunctionInfo
    flops: int
    fault_names: tuple
    sample_period: float

    @property
    def source(self) -> Path:
        """``<name>.c``."""
        return self.files[0]

    @property
    def header(self) -> Path:
        """``<name>.h``."""
        return self.files[1]

    @property
    def manifest(self) -> Path:
        """``manifest.json``."""
        return self.files[-1]

    def describe(self) -> str:
        """The files, the step's signature and whether they were rewritten."""
        state = "regenerated" if self.regenerated else "reused (manifest matches)"
        return (f"{self.directory}: {', '.join(p.name for p in self.files)} — {state}\n"
                f"  {self.function.describe()}, {self.flops} operations, sample period "
                f"{self.sample_period:g} s")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"name": self.name, "directory": str(self.directory),
                "files": [str(p) for p in self.files], "law_sha256": self.law_sha256,
                "regenerated": self.regenerated, "function": self.function.to_dict(),
                "flops": self.flops, "faults": list(self.fault_names),
                "sample_period": self.sample_period}


@dataclass(frozen=True)
class Validation:
    """The compiled controller compared with :func:`reference_step`.

    Attributes
    ----------
    library : pathlib.Path
    samples : int
        Random points (two steps each).
    compared : int
        Output values compared (the reference finite).
    max_error : float
        Largest relative error (absolute where the reference is 0).
    worst : str
        Where it occurred (step, output, sample).
    fault_mismatches : int
        Steps whose fault flags differ.
    faulted_steps : int
        Steps with a flag set (in the reference).
    tolerance : float
    """

    library: Path
    samples: int
    compared: int
    max_error: float
    worst: str
    fault_mismatches: int
    faulted_steps: int
    tolerance: float = TOLERANCE

    @property
    def passed(self) -> bool:
        """Whether every error is within the tolerance and every flag agrees."""
        return self.max_error <= self.tolerance and self.fault_mismatches == 0

    def describe(self) -> str:
        """One paragraph: the verdict, the largest error and where."""
        verdict = "passed" if self.passed else "FAILED"
        return (f"validation {verdict}: {self.samples} points x 2 steps, {self.compared} values, "
                f"max relative error {self.max_error:.3g} (tolerance {self.tolerance:g}) at "
                f"{self.worst}; fault flags differ in {self.fault_mismatches} steps; "
                f"{self.faulted_steps} steps flagged")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"library": str(self.library), "samples": self.samples,
                "compared": self.compared, "max_error": self.max_error, "worst": self.worst,
                "fault_mismatches": self.fault_mismatches, "faulted_steps": self.faulted_steps,
                "tolerance": self.tolerance, "passed": self.passed}


# --------------------------------------------------------------------------- hashing
def _law_sha256(law) -> str:
    try:
        text = json.dumps(law.to_dict(), sort_keys=True, separators=(",", ":"),
                          ensure_ascii=False, allow_nan=True)
    except TypeError as exc:
        raise CodegenError(f"control law '{law.name}': to_dict() is not JSON-serialisable "
                           f"({exc}); the manifest needs its canonical JSON") from None
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _generator_sha256() -> str:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in _SOURCES:
        digest.update((here / name).read_bytes())
    return digest.hexdigest()


def _versions() -> dict[str, str]:
    return {"casadi": ca.__version__, "sympy": sympy.__version__,
            "bondsynth": bondgraph.__version__}


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
        mask = os.umask(0)                # mkstemp makes the file 0600; use the usual mode
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# --------------------------------------------------------------------------- C text
def _comment(text: str) -> str:
    return str(text).replace("*/", "* /").replace("/*", "/ *")


def _num(value: float) -> str:
    if not math.isfinite(value):
        raise CodegenError(f"value {value!r} is not finite; the header needs finite numbers")
    text = repr(float(value))
    return text if any(c in text for c in ".eE") else text + ".0"


def _c_names(names, what: str) -> None:
    bad = [n for n in names if not _IDENTIFIER.match(n) or n in _C_KEYWORDS]
    if bad:
        raise CodegenError(f"{what} {', '.join(map(repr, bad))} cannot be C identifiers; "
                           f"rename them in the model file (letters, digits, '_')")


def _ranges(law) -> list[tuple[float, float]]:
    declared = {s: (float(lo), float(hi)) for s, (lo, hi) in law.ranges}
    return [declared.get(m.symbol, (-1.0, 1.0)) for m in law.measured]


def _header(law, ctl: ControllerFunction, casadi_header: str) -> str:
    name, up = ctl.name, ctl.name.upper()
    fn = ctl.function_name
    ranges = {s: r for s, r in law.ranges}
    lines = [f"/* {name}.h: the discretised controller of model '{_comment(law.name)}'.",
             f" * Generated by bondsynth {bondgraph.__version__} (CasADi {ca.__version__}, "
             f"sympy {sympy.__version__}); do not edit, regenerate with `bondsynth codegen`.",
             " *",
             f" * Sample period: {ctl.sample_period!r} s: call {name}_control once per period.",
             f" * Step: {ctl.flops} operations, {ctl.guards} guard sites, no dynamic memory;",
             f" * {ctl.prepare_flops} more, parameter-only, once per parameter set ({name}_control",
             " * recomputes them when *p differs byte for byte from the previous call's).",
             " *"]

    def block(title, chans, extra=None, units=True):
        lines.append(f" * {title}")
        for k, c in enumerate(chans):
            unit = f" [{_comment(c.unit or 'unit not declared')}]" if units else ""
            more = f" {extra(k)}" if extra else ""
            lines.append(f" *   [{k}] {c.name}{unit}: {_comment(c.description)}{more}")
        lines.append(" *")

    block(f"Inputs y[{up}_NY], the measured signals:", ctl.inputs,
          lambda k: "(declared range {} .. {})".format(*ranges[law.measured[k].symbol])
          if law.measured[k].symbol in ranges else "(no declared range)")
    block(f"Controller state xc[{up}_NX] (start from {up}_XC_INITIAL; updated in place):",
          ctl.states)
    block(f"Outputs u[{up}_NU], the commands:", ctl.outputs)
    block(f"Fault flags fault[{up}_NFAULT] (0.0 or 1.0):", ctl.faults, units=False)
    singular = ", ".join(n for n in ctl.fault_names if n in SINGULAR)
    lines += [f" * When a flag among {singular} is set the step falls back: every command is 0",
              " * (zero effort) and xc is held. flywheel_low only reports an empty flywheel.",
              " * The first step (initialised = 0) takes every derivative estimate as 0.",
              " *"]
    if "passivity_observer" in ctl.fault_names:
        lines += [" * Passivity observer (codegen.monitor, Hannaford & Ryu): xc ends with the",
                  " * previous values it needs and observed_energy [J] = W(0) + T*sum(s), s the",
                  f" * supply rate in measured signals (index {up}_XC_observed_energy);",
                  " * passivity_observer is set while it is below 0 (or not computable). It only",
                  " * reports: the commands are unchanged; the caller decides how to react.",
                  " *"]
    lines += [
              f" * Parameters ({name}_params members; nominal values in {up}_PARAMS_DEFAULT;"
              " units as declared in the model file):"]
    lines += [f" *   {n} = {_num(v)}" for n, v in ctl.parameters]
    lines += [" */", f"#ifndef {up}_H", f"#define {up}_H", "",
              "/* ---- CasADi's declarations of the step function ---- */",
              casadi_header.strip(), "", "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
              f"#define {up}_SAMPLE_PERIOD {_num(ctl.sample_period)}",
              f"#define {up}_NY {len(ctl.inputs)}", f"#define {up}_NX {len(ctl.states)}",
              f"#define {up}_NU {len(ctl.outputs)}", f"#define {up}_NP {len(ctl.parameters)}",
              f"#define {up}_NFAULT {len(ctl.faults)}",
              f"#define {up}_NPD {ctl.prepare.size1_out(0)}", ""]
    for prefix, chans in (("Y", ctl.inputs), ("XC", ctl.states), ("U", ctl.outputs),
                          ("FAULT", ctl.faults)):
        lines += [f"#define {up}_{prefix}_{c.name} {k}" for k, c in enumerate(chans)]
    members = [f"    double {n};" for n, _ in ctl.parameters] or \
        ["    char unused; /* the law has no parameters */"]
    default = ", ".join(f".{n} = {_num(v)}" for n, v in ctl.parameters) or ".unused = 0"
    initial = ", ".join(_num(v) for v in ctl.initial_state)
    lines += ["", "/* The parameters, in the order of the step's input p. */",
              f"typedef struct {name}_params {{", *members, f"}} {name}_params;", "",
              f"#define {up}_PARAMS_DEFAULT {{ {default} }}",
              f"#define {up}_XC_INITIAL {{ {initial} }}", "",
              "/* One step: reads y and xc, writes u and fault, replaces xc by xc_next.",
              " * Returns the number of fault flags set (0: a clean step), -1 if a CasADi",
              f" * function failed. Equals {fn}(y, xc, p) = {ctl.core.name()}(y, xc,",
              f" * {ctl.prepare.name()}(p)); the pd of the last p is kept in static storage and",
              " * recomputed when *p changes. Static work arrays: not re-entrant. */",
              f"int {name}_control(const double* y, double* xc, const {name}_params* p, "
              f"double* u, double* fault);", "", "#ifdef __cplusplus", "}", "#endif",
              f"#endif /* {up}_H */", ""]
    return "\n".join(lines)


def _wrapper(ctl: ControllerFunction) -> str:
    name, up = ctl.name, ctl.name.upper()
    core, prep = ctl.core.name(), ctl.prepare.name()
    copies = "\n".join(f"    pv[{k}] = p->{n};" for k, (n, _) in enumerate(ctl.parameters))
    if not ctl.parameters:
        copies = "    (void)pv;"
    return f"""
/* ---- bondsynth: the convenience wrapper of {core} and {prep} ---- */
#include <string.h>
#include "{name}.h"

#define {up}_ATLEAST1(n) ((n) > 0 ? (n) : 1)
#define {up}_MAX(a, b) ((a) > (b) ? (a) : (b))

int {name}_control(const double* y, double* xc, const {name}_params* p, double* u,
                   double* fault) {{
  static casadi_int iw[{up}_ATLEAST1({up}_MAX({core}_SZ_IW, {prep}_SZ_IW))];
  static casadi_real w[{up}_ATLEAST1({up}_MAX({core}_SZ_W, {prep}_SZ_W))];
  static casadi_real pv[{up}_ATLEAST1({up}_NP)];
  static casadi_real pd[{up}_ATLEAST1({up}_NPD)];
  static casadi_real xn[{up}_ATLEAST1({up}_NX)];
  static casadi_real nothing[1];
  static {name}_params prepared_for;
  static int prepared = 0;
  const casadi_real* arg[{up}_ATLEAST1({up}_MAX({core}_SZ_ARG, {prep}_SZ_ARG))];
  casadi_real* res[{up}_ATLEAST1({up}_MAX({core}_SZ_RES, {prep}_SZ_RES))];
  int k, set = 0;
  for (k = 0; k < {up}_ATLEAST1({up}_MAX({core}_SZ_ARG, {prep}_SZ_ARG)); ++k) arg[k] = 0;
  for (k = 0; k < {up}_ATLEAST1({up}_MAX({core}_SZ_RES, {prep}_SZ_RES)); ++k) res[k] = 0;
  if (!prepared || memcmp(&prepared_for, p, sizeof prepared_for) != 0) {{
    /* a new parameter set: its parameter-only subexpressions, once */
{copies}
    arg[0] = pv;
    res[0] = {up}_NPD > 0 ? pd : nothing;
    prepared = 0;
    if ({prep}(arg, res, iw, w, 0) != 0) return -1;
    prepared_for = *p;
    prepared = 1;
  }}
  arg[0] = y;
  arg[1] = xc;
  arg[2] = pd;
  res[0] = {up}_NU > 0 ? u : nothing;
  res[1] = xn;
  res[2] = {up}_NFAULT > 0 ? fault : nothing;
  if ({core}(arg, res, iw, w, 0) != 0) return -1;
  for (k = 0; k < {up}_NX; ++k) xc[k] = xn[k];
  for (k = 0; k < {up}_NFAULT; ++k) set += fault[k] != 0.0;
  return set;
}}
"""


def _c_functions(ctl: ControllerFunction) -> list:
    """``<name>_step`` as ``core(y, xc, prepare(p))``, then ``core`` and ``prepare``."""
    f = ctl.function
    y, xc, p = (ca.MX.sym(f.name_in(i), f.size_in(i)) for i in range(3))
    (pd,) = ctl.prepare.call([p])
    step = ca.Function(f.name(), [y, xc, p], ctl.core.call([y, xc, pd]),
                       ["y", "xc", "p"], ["u", "xc_next", "fault"])
    return [step, ctl.core, ctl.prepare]


def _main_c(law, ctl: ControllerFunction) -> str:
    name, up = ctl.name, ctl.name.upper()
    ranges = _ranges(law)
    lo = ", ".join(_num(a) for a, _ in ranges) or "0.0"
    hi = ", ".join(_num(b) for _, b in ranges) or "0.0"
    freq = ", ".join(_num(0.5 + 0.37 * k) for k in range(len(ranges))) or "0.0"
    return f"""/* main.c: runs {name}_control on synthetic sinusoidal measured signals inside the
 * declared ranges (a signal without a range: -1 .. 1) and prints the per-step time.
 * Build and run: make run. No dynamic memory. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{name}.h"

#ifndef N_STEPS
#define N_STEPS {MAIN_STEPS}
#endif
#define AT_LEAST_1(n) ((n) > 0 ? (n) : 1)

static double step_ns[N_STEPS];
static const double lo[AT_LEAST_1({up}_NY)] = {{ {lo} }};
static const double hi[AT_LEAST_1({up}_NY)] = {{ {hi} }};
static const double hz[AT_LEAST_1({up}_NY)] = {{ {freq} }};

static int by_value(const void* a, const void* b) {{
  double x = *(const double*)a, z = *(const double*)b;
  return (x > z) - (x < z);
}}

int main(void) {{
  const double two_pi = 6.283185307179586;
  {name}_params p = {up}_PARAMS_DEFAULT;
  double xc[AT_LEAST_1({up}_NX)] = {up}_XC_INITIAL;
  double y[AT_LEAST_1({up}_NY)], u[AT_LEAST_1({up}_NU)], fault[AT_LEAST_1({up}_NFAULT)];
  double checksum = 0.0, total = 0.0;
  long k, faulted = 0;
  int i, status;
  struct timespec t0, t1;
  for (k = 0; k < N_STEPS; ++k) {{
    double t = (double)k * {up}_SAMPLE_PERIOD;
    for (i = 0; i < {up}_NY; ++i)
      y[i] = 0.5 * (lo[i] + hi[i]) + 0.45 * (hi[i] - lo[i]) * sin(two_pi * hz[i] * t + i);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    status = {name}_control(y, xc, &p, u, fault);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    if (status < 0) {{
      fprintf(stderr, "{name}_control failed at step %ld\\n", k);
      return 1;
    }}
    faulted += status > 0;
    step_ns[k] = (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
    total += step_ns[k];
    for (i = 0; i < {up}_NU; ++i) checksum += u[i];
  }}
  qsort(step_ns, N_STEPS, sizeof step_ns[0], by_value);
  printf("{name}: %d steps, per-step time min %.0f ns, median %.0f ns, p99 %.0f ns, "
         "max %.0f ns (mean %.1f ns)\\n", N_STEPS, step_ns[0], step_ns[N_STEPS / 2],
         step_ns[(N_STEPS * 99) / 100], step_ns[N_STEPS - 1], total / N_STEPS);
  printf("steps with a fault flag: %ld; sum of commands %.17g\\n", faulted, checksum);
  return 0;
}}
"""


#: The Makefile's default ``ARCH``: the build machine's instruction set. C99 without
#: FMA contraction (``-std=c99`` implies ``-ffp-contract=off``), so the results are
#: those of the portable build; VEX encoding saves register copies and spills.
MAKE_ARCH = "-march=native"


def _makefile(name: str) -> str:
    return (f"# Builds the example loop and the shared library of {name} (bondsynth codegen).\n"
            "# ARCH: the target's instruction set (default: this machine's). Set ARCH= for a\n"
            "# portable x86-64/generic build, or the target's -march/-mcpu when cross-compiling.\n"
            "CC = gcc\n"
            f"ARCH ?= {MAKE_ARCH}\n"
            "CFLAGS = -std=c99 -Wall -Wextra -Werror -O2 -fno-math-errno $(ARCH)\n"
            "LDLIBS = -lm\n\n"
            "main: main.c " f"{name}.c {name}.h\n"
            f"\t$(CC) $(CFLAGS) -o $@ main.c {name}.c $(LDLIBS)\n\n"
            f"lib{name}.so: {name}.c {name}.h\n"
            f"\t$(CC) $(CFLAGS) -fPIC -shared -o $@ {name}.c $(LDLIBS)\n\n"
            "run: main\n\t./main\n\n"
            f"clean:\n\trm -f main lib{name}.so\n\n"
            ".PHONY: run clean\n")


# --------------------------------------------------------------------------- public API
def _file_names(name: str) -> tuple[str, ...]:
    return (f"{name}.c", f"{name}.h", "main.c", "Makefile", "manifest.json")


def _reuse(directory: Path, name: str, key: dict) -> Artifacts | None:
    """The artifacts described by a matching manifest with intact files, else None."""
    manifest = directory / "manifest.json"
    try:
        data = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or any(data.get(k) != v for k, v in key.items()):
        return None
    files = data.get("files", {})
    for fname in _file_names(name)[:-1]:
        try:
            if _sha((directory / fname).read_text(encoding="utf-8")) != files.get(fname):
                return None
        except (OSError, UnicodeDecodeError):
            return None
    info = data["function"]
    function = FunctionInfo(name=info["name"], input_names=tuple(info["input_names"]),
                            output_names=tuple(info["output_names"]),
                            input_shapes=tuple(tuple(s) for s in info["input_shapes"]),
                            output_shapes=tuple(tuple(s) for s in info["output_shapes"]))
    return Artifacts(name=name, directory=directory,
                     files=tuple(directory / f for f in _file_names(name)),
                     law_sha256=key["law_sha256"], regenerated=False, function=function,
                     flops=int(data["flops"]), fault_names=tuple(data["faults"]),
                     sample_period=float(data["sample_period"]))


def write_controller(law, directory, *, name: str | None = None,
                     force: bool = False, monitor=None) -> Artifacts:
    """Write the controller's C files, example loop, Makefile and manifest.

    Parameters
    ----------
    law : synthesis.ControlLaw
    directory : path
        Created if missing.
    name : str, keyword-only, optional
        Base name (a C identifier); default ``law.name``.
    force : bool, keyword-only
        Rewrite even when the manifest matches.
    monitor : codegen.monitor.PassivityObserver, keyword-only, optional
        Generate the step with the runtime passivity observer (off by
        default; :func:`validate_controller` checks controllers without it).

    Returns
    -------
    Artifacts
        ``regenerated`` tells whether the files were (re)written.

    Raises
    ------
    CodegenError
        The law breaks a precondition, a name is not a C identifier, or the
        generated text would call a dynamic-memory function (nothing is written).
    """
    name = law.name if name is None else name
    directory = Path(directory)
    key = {"name": name, "law_sha256": _law_sha256(law), "generator_sha256": _generator_sha256(),
           "versions": _versions()}
    key["monitor"] = None if monitor is None else monitor.to_dict()
    if not force:
        reused = _reuse(directory, name, key)
        if reused is not None:
            return reused
    ctl = controller_function(law, name=name, monitor=monitor)
    _c_names([n for n, _ in ctl.parameters], "parameter names")
    _c_names([c.name for c in ctl.inputs + ctl.outputs + ctl.states], "signal names")
    with tempfile.TemporaryDirectory(prefix="bondsynth-codegen-") as tmp:
        generated = generate_c(_c_functions(ctl), tmp, name=name)
        casadi_source = generated.source.read_text(encoding="utf-8")
        casadi_header = generated.header.read_text(encoding="utf-8")
    texts = {f"{name}.c": casadi_source + _wrapper(ctl),
             f"{name}.h": _header(law, ctl, casadi_header),
             "main.c": _main_c(law, ctl), "Makefile": _makefile(name)}
    for fname, text in texts.items():
        calls = sorted(set(dynamic_memory_calls(text)))
        if calls:
            raise CodegenError(f"{fname}: the generated text calls {', '.join(calls)}; the "
                               f"controller must not allocate memory")
    function = generated.functions[0]
    manifest = {**key, "function": function.to_dict(), "flops": ctl.flops,
                "faults": list(ctl.fault_names), "sample_period": ctl.sample_period,
                "controller": ctl.to_dict(),
                "files": {f: _sha(t) for f, t in texts.items()}}
    directory.mkdir(parents=True, exist_ok=True)
    for fname, text in texts.items():
        _write_atomic(directory / fname, text)
    _write_atomic(directory / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True)
                  + "\n")
    return Artifacts(name=name, directory=directory,
                     files=tuple(directory / f for f in _file_names(name)),
                     law_sha256=key["law_sha256"], regenerated=True, function=function,
                     flops=ctl.flops, fault_names=ctl.fault_names,
                     sample_period=ctl.sample_period)


def build_controller(artifacts: Artifacts, *, compiler: str = "gcc") -> Path:
    """Compile ``<name>.c`` into a shared library (``lib<name>-<hash>.so`` beside it).

    Raises
    ------
    BuildError
        The compiler is missing or fails (its stderr is in the message).
    """
    source = artifacts.source.read_text(encoding="utf-8")
    header = artifacts.header.read_text(encoding="utf-8")
    code = GeneratedCode(name=artifacts.name, directory=artifacts.directory,
                         source=artifacts.source, header=artifacts.header,
                         functions=(artifacts.function,),
                         sha256=hashlib.sha256((source + "\0" + header).encode()).hexdigest())
    return build_shared(code, compiler=compiler)


class _Library:
    """``<name>_control`` of a built library, called through ctypes."""

    def __init__(self, path: Path, name: str, law):
        try:
            lib = ctypes.CDLL(str(Path(path).resolve()))
        except OSError as exc:
            raise CodegenError(f"{path}: cannot be loaded ({exc}); build it with "
                               f"build_controller") from None
        try:
            fn = getattr(lib, f"{name}_control")
        except AttributeError:
            raise CodegenError(f"{Path(path).name}: no function '{name}_control'; was it built "
                               f"from write_controller(..., name={name!r})?") from None
        fields = [(str(s), ctypes.c_double) for s, _ in law.parameters] or \
            [("unused", ctypes.c_char)]
        self.params_type = type(f"{name}_params", (ctypes.Structure,), {"_fields_": fields})
        dbl = ctypes.POINTER(ctypes.c_double)
        fn.restype = ctypes.c_int
        fn.argtypes = [dbl, dbl, ctypes.POINTER(self.params_type), dbl, dbl]
        self.fn, self.lib = fn, lib
        self.sizes = (len(law.measured), len(law.states) + len(law.estimates) + 1,
                      len(law.commands))

    def __call__(self, y, xc, p, n_fault: int):
        dbl = ctypes.POINTER(ctypes.c_double)
        ny, nx, nu = self.sizes
        yv = np.ascontiguousarray(y, dtype=float).reshape(ny)
        xv = np.array(xc, dtype=float).reshape(nx)
        uv, fv = np.zeros(max(nu, 1)), np.zeros(max(n_fault, 1))
        params = self.params_type(*[float(v) for v in p])
        status = self.fn(yv.ctypes.data_as(dbl), xv.ctypes.data_as(dbl), ctypes.byref(params),
                         uv.ctypes.data_as(dbl), fv.ctypes.data_as(dbl))
        if status < 0:
            raise CodegenError("the controller's CasADi function returned an error")
        return uv[:nu], xv, fv[:n_fault], status


def _relative(c: float, r: float) -> float:
    return abs(c - r) / abs(r) if r != 0.0 else abs(c)


def validate_controller(law, library, *, samples: int = 200, seed: int = 0,
                        name: str | None = None) -> Validation:
    """Compare the compiled controller with :func:`reference_step` at seeded random points.

    Parameters
    ----------
    law : synthesis.ControlLaw
    library : path
        From :func:`build_controller`.
    samples : int, keyword-only
        Random points; each is run for two consecutive steps.
    seed : int, keyword-only
    name : str, keyword-only, optional
        Base name the library was written with (default ``law.name``).

    Returns
    -------
    Validation

    Raises
    ------
    CodegenError
        The library cannot be loaded or lacks ``<name>_control``.
    """
    name = law.name if name is None else name
    lib = _Library(Path(library), name, law)
    ctl_initial = controller_function(law, name=name)
    p = list(ctl_initial.nominal_parameters)
    n_fault = len(ctl_initial.faults)
    ranges = np.array(_ranges(law), dtype=float).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    ns = len(law.states)
    compared = mismatches = faulted = 0
    worst, worst_at = 0.0, "nowhere"
    for k in range(samples):
        y = rng.uniform(ranges[:, 0], ranges[:, 1])
        xc = list(ctl_initial.initial_state)
        for i in range(ns):
            x0 = xc[i]
            xc[i] = float(rng.uniform(0.5 * x0, 2.0 * x0) if x0 != 0 else rng.uniform(-1, 1))
        for step in (1, 2):
            u, xn, fault, _ = lib(y, xc, p, n_fault)
            ref = reference_step(law, y, xc, p)
            if tuple(fault) != ref.fault:
                mismatches += 1
            faulted += bool(ref.faults_set)
            for what, got, want in (("u", u, ref.u), ("xc_next", xn, ref.xc_next)):
                for j, (c, r) in enumerate(zip(got, want)):
                    if not math.isfinite(r):
                        continue
                    compared += 1
                    err = _relative(float(c), r)
                    if not err <= worst:
                        worst = err if math.isfinite(err) else math.inf
                        worst_at = f"step {step} {what}[{j}] of sample {k}"
            xc = list(ref.xc_next)
            y = np.clip(y + 0.01 * (ranges[:, 1] - ranges[:, 0]) * rng.standard_normal(len(y)),
                        ranges[:, 0], ranges[:, 1])
    return Validation(library=Path(library), samples=samples, compared=compared,
                      max_error=worst, worst=worst_at, fault_mismatches=mismatches,
                      faulted_steps=faulted)
