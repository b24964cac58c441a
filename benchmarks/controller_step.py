"""Benchmark: ns per call of the compiled controller step, against its flop lower bound.

For each model (the first seed ``hydraulic_teleop_1dof``, the non-seed
``handwheel_servo_ram`` and, when a law synthesizes for it, ``backhoe_2dof``)
the law is synthesized (:func:`synthesis.synthesize`), its C controller written
and built into a temporary directory (:func:`codegen.artifacts.write_controller`,
:func:`~codegen.artifacts.build_controller`), and a small C driver compiled with
the generated Makefile's flags (``-std=c99 ... -O2 -fno-math-errno`` and its
default ``ARCH``, ``-march=native``) calls ``<name>_control`` N times on 1024
precomputed measured vectors (sinusoids inside the declared ranges), timing the
whole loop with ``clock_gettime``: ``c_ns_per_call`` from the thread's CPU
clock (robust when other processes share the cores), ``c_wall_ns_per_call``
from the monotonic clock; the best of several repetitions (``*_median`` their
median); ``c_portable_ns_per_call`` the same driver built without ``ARCH``.
The parameters are those of the first call throughout, so the step's
parameter-only part (``<name>_prepare``, :mod:`codegen.parametric`) runs once.
Printed per model, one JSON line::

    {"model": ..., "c_ns_per_call": ..., "step_flops": ..., "law_flops": ...,
     "clock_mhz": ..., "bound_ns": ..., "ratio_to_bound": ..., ...}

* ``step_flops`` — operations of one generated step (``ControllerFunction.flops``:
  the law, its discretisation, the guards and the fault flags, without the
  parameter-only part, ``prepare_flops``);
* ``law_flops`` — operations per step of the same discretised law without any
  guard (a CasADi Function of the unguarded expressions, with CSE, its
  parameter-only subexpressions cut off the same way: ``law_prepare_flops``;
  ``law_flops_unsplit`` without the cut): the arithmetic the step cannot avoid;
* ``bound_ns`` = ``law_flops`` / clock, one operation per cycle on one core
  (``step_bound_ns`` the same for ``step_flops``); the clock is the largest
  ``cpu MHz`` of /proc/cpuinfo (``--measure-clock``, or no /proc/cpuinfo: the
  measured one); ``measured_mhz`` is always given — iterations per CPU
  microsecond of a one-cycle dependent-add loop, lower than the nominal clock
  when a hyperthread sibling is busy;
* the bound counts one operation per cycle; a superscalar core retires several
  per cycle, so a ratio below 1 is possible: it is the issue's yardstick, not
  a hard limit;
* in the same run, the time per call of ``sympy.lambdify`` of the unguarded law
  (the law's definitions as its common subexpressions, in order) (``modules="math"``, called with numpy float64 scalars; the
  numpy printer's ``select`` for Piecewise refuses scalars) and of the CasADi
  Function called from Python, as ratios to the C time.

``load_average`` is the 1-minute load after the row's timings: on a busy
machine (load above the core count) every time is inflated.

Run ``python benchmarks/controller_step.py`` or ``--quick`` (fewer calls and
repetitions, first seed only); ``--model NAME`` picks models. Targets (issue 6): the 1-DOF controller within
3x of its lower bound; the 2-DOF backhoe controller under 1 us.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import sympy

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import casadi as ca  # noqa: E402

from bondgraph import load_model  # noqa: E402
from codegen.artifacts import MAKE_ARCH, build_controller, write_controller  # noqa: E402
from codegen.controller import controller_function  # noqa: E402
from codegen.parametric import group_parameters  # noqa: E402
from codegen.translate import sx_of  # noqa: E402
from synthesis import synthesize  # noqa: E402
from synthesis.errors import SynthesisError  # noqa: E402

MODELS = ("hydraulic_teleop_1dof", "handwheel_servo_ram", "backhoe_2dof")
QUICK_MODELS = ("hydraulic_teleop_1dof",)
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fno-math-errno")

_DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "@NAME@.h"
#define AT_LEAST_1(n) ((n) > 0 ? (n) : 1)
#define NS 1024
static double ys[NS][AT_LEAST_1(@UP@_NY)];
static const double lo[AT_LEAST_1(@UP@_NY)] = { @LO@ };
static const double hi[AT_LEAST_1(@UP@_NY)] = { @HI@ };
static double now(clockid_t clock) {
  struct timespec t;
  clock_gettime(clock, &t);
  return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}
static int by_value(const void* a, const void* b) {
  double x = *(const double*)a, z = *(const double*)b;
  return (x > z) - (x < z);
}
int main(int argc, char** argv) {
  long n = argc > 1 ? atol(argv[1]) : 1000000, k;
  int reps = argc > 2 ? atoi(argv[2]) : 7, r, i;
  @NAME@_params p = @UP@_PARAMS_DEFAULT;
  const double xc0[AT_LEAST_1(@UP@_NX)] = @UP@_XC_INITIAL;
  double xc[AT_LEAST_1(@UP@_NX)], u[AT_LEAST_1(@UP@_NU)], fault[AT_LEAST_1(@UP@_NFAULT)];
  double per[64], cpu[64], checksum = 0.0;
  long faulted = 0;
  if (reps > 64) reps = 64;
  for (k = 0; k < NS; ++k)
    for (i = 0; i < @UP@_NY; ++i)
      ys[k][i] = 0.5 * (lo[i] + hi[i])
                 + 0.45 * (hi[i] - lo[i]) * sin(6.283185307179586 * (0.5 + 0.37 * i) * k / NS + i);
  for (r = 0; r < reps; ++r) {
    double t0, t1, c0, c1;
    for (i = 0; i < @UP@_NX; ++i) xc[i] = xc0[i];
    faulted = 0;
    c0 = now(CLOCK_THREAD_CPUTIME_ID);
    t0 = now(CLOCK_MONOTONIC);
    for (k = 0; k < n; ++k) {
      faulted += @NAME@_control(ys[k & (NS - 1)], xc, &p, u, fault) != 0;
      checksum += u[0];
    }
    t1 = now(CLOCK_MONOTONIC);
    c1 = now(CLOCK_THREAD_CPUTIME_ID);
    per[r] = (t1 - t0) / (double)n;
    cpu[r] = (c1 - c0) / (double)n;
  }
  qsort(per, (size_t)reps, sizeof per[0], by_value);
  qsort(cpu, (size_t)reps, sizeof cpu[0], by_value);
  printf("%.3f %.3f %.3f %.3f %ld %.17g\n", cpu[0], cpu[reps / 2], per[0], per[reps / 2],
         faulted, checksum);
  return 0;
}
"""

_CLOCK = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
int main(void) {
  unsigned long x = 0, k, n = 400000000UL;
  struct timespec t0, t1;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t0);
  for (k = 0; k < n; ++k) { x += k; __asm__ volatile("" : "+r"(x)); }
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t1);
  printf("%.3f %lu\n", n / ((t1.tv_sec - t0.tv_sec) * 1e6 + (t1.tv_nsec - t0.tv_nsec) * 1e-3),
         x & 1UL);
  return 0;
}
"""


def cpuinfo_mhz() -> float | None:
    """The largest ``cpu MHz`` of /proc/cpuinfo, or None."""
    try:
        text = Path("/proc/cpuinfo").read_text(encoding="utf-8")
    except OSError:
        return None
    values = [float(line.split(":")[1]) for line in text.splitlines()
              if line.startswith("cpu MHz")]
    return max(values) if values else None


def measured_mhz(directory: Path) -> float:
    """Iterations per CPU microsecond of a one-cycle dependent integer add loop (≈ MHz)."""
    src = directory / "clock.c"
    src.write_text(_CLOCK, encoding="utf-8")
    exe = directory / "clock"
    subprocess.run(["gcc", "-O2", "-o", str(exe), str(src)], check=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    return float(out.split()[0])


def unguarded(law):
    """``(symbols, assignments, outputs)``: the discretised law without guards, unexpanded.

    ``symbols`` are the step's inputs (measured, controller state, parameters);
    ``assignments`` the law's definitions and derivative estimates as ordered
    ``(symbol, expr)`` pairs (each uses only inputs and earlier symbols: the
    law's own common subexpressions — expanding them is exponential for a law
    built by the chain rule, such as the backhoe's); ``outputs`` the commands then
    the next controller state, as in the step (estimates by the backward
    difference times the ``initialised`` flag, the flywheel by the
    energy-consistent update, integrators by forward Euler), in those symbols.
    """
    T = sympy.Float(float(law.sample_period))
    ys = [m.symbol for m in law.measured]
    xs = [s.symbol for s in law.states]
    prev = [sympy.Symbol(f"{e.symbol}_prev", real=True) for e in law.estimates]
    init = sympy.Symbol("initialised", real=True)
    ps = [s for s, _ in law.parameters]
    inputs = ys + xs + prev + [init] + ps
    pending = {d.symbol: d.expr for d in law.definitions}
    pending.update({e.symbol: init * (e.of - q) / T for e, q in zip(law.estimates, prev)})
    known, assignments = set(inputs), []
    while pending:                                # topological order over both kinds
        ready = [s for s, e in pending.items() if e.free_symbols <= known]
        if not ready:
            raise RuntimeError(f"definitions depend on unknown symbols: "
                               f"{sorted(map(str, pending))[:5]}")
        for s in ready:
            assignments.append((s, pending.pop(s)))
            known.add(s)
    nxt = []
    for s in law.states:
        x, rate = s.symbol, s.derivative
        if s.kind == "flywheel":
            sgn = sympy.Piecewise((-1, x < 0), (1, True))
            nxt.append(sgn * sympy.sqrt(sympy.Max(x**2 + 2 * T * x * rate, 0)))
        else:
            nxt.append(x + T * rate)
    outputs = [c.expr for c in law.commands] + nxt
    outputs += [e.of for e in law.estimates] + [sympy.Integer(1)]
    return inputs, assignments, outputs


def _grouped(expr, parameters: frozenset):
    """``expr`` with every Add/Mul's parameter-only arguments as one sub-node."""
    if expr.is_Atom:
        return expr
    args = [_grouped(a, parameters) for a in expr.args]
    if isinstance(expr, (sympy.Add, sympy.Mul)):
        return group_parameters(expr.func(*args, evaluate=False), parameters)
    return expr.func(*args)


def law_flops(symbols, assignments, outputs, parameters=()) -> tuple[int, int]:
    """``(per step, once)``: operations of the CSE'd unguarded law, split as the step is.

    The parameter-only subexpressions (grouped as :func:`group_parameters` does
    for the step) are cut off with ``casadi.extract_parametric``: the first
    number is what remains to be computed every step, the second what is
    computed once per parameter set. Without ``parameters``: ``(all, 0)``.
    """
    parameters = frozenset(parameters)
    sx = ca.SX.sym("v", len(symbols))
    env = {s: sx[i] for i, s in enumerate(symbols)}
    for s, e in assignments:
        env[s] = sx_of(_grouped(e, parameters), env)
    values = ca.vertcat(*[sx_of(_grouped(e, parameters), env) for e in outputs])
    fn = ca.Function("law", [sx], [values], {"cse": True})
    skip = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER}

    def count(f):
        return sum(1 for k in range(f.n_instructions()) if f.instruction_id(k) not in skip)

    if not parameters:
        return count(fn), 0
    v = fn.sx_in(0)
    par = ca.vertcat(*[v[i] for i, s in enumerate(symbols) if s in parameters])
    ret, syms, vals = ca.extract_parametric(fn.call([v])[0], par, {"extract_trivial": True})
    once = ca.Function("once", [v], [ca.vertcat(*vals)], {"cse": True}) if vals else None
    step = ca.Function("step", [v, ca.vertcat(*syms)] if syms else [v], [ret], {"cse": True})
    return count(step), (count(once) if once is not None else 0)


def _c_list(values) -> str:
    return ", ".join(repr(float(v)) for v in values) or "0.0"


def c_timing(law, name: str, directory: Path, calls: int, reps: int) -> dict:
    """Write, build and time ``<name>_control`` from a C loop."""
    start = time.perf_counter()
    artifacts = write_controller(law, directory, name=name)
    build_controller(artifacts)
    declared = {s: (float(lo), float(hi)) for s, (lo, hi) in law.ranges}
    ranges = [declared.get(m.symbol, (-1.0, 1.0)) for m in law.measured]
    text = (_DRIVER.replace("@NAME@", name).replace("@UP@", name.upper())
            .replace("@LO@", _c_list(a for a, _ in ranges))
            .replace("@HI@", _c_list(b for _, b in ranges)))
    (directory / "bench.c").write_text(text, encoding="utf-8")
    outs = {}
    for tag, flags in (("", (*CFLAGS, MAKE_ARCH)), ("portable_", CFLAGS)):
        exe = directory / f"bench{tag}"
        subprocess.run(["gcc", *flags, "-o", str(exe), str(directory / "bench.c"),
                        str(artifacts.source), "-lm"], check=True)
        outs[tag] = subprocess.run([str(exe), str(calls), str(reps)], check=True,
                                   capture_output=True, text=True).stdout.split()
    build = time.perf_counter() - start
    out, portable = outs[""], outs["portable_"]
    return {"c_ns_per_call": float(out[0]), "c_ns_median": float(out[1]),
            "c_wall_ns_per_call": float(out[2]), "c_wall_ns_median": float(out[3]),
            "c_portable_ns_per_call": float(portable[0]),
            "c_portable_ns_median": float(portable[1]),
            "arch_flags": MAKE_ARCH, "c_faulted_calls": int(out[4]), "c_calls": calls,
            "build_seconds": round(build, 2), "inputs": ranges}


def python_timings(law, ranges, calls: int) -> dict:
    """ns per call of the lambdified unguarded law and of the CasADi step from Python."""
    symbols, assignments, outputs = unguarded(law)
    ctl = controller_function(law)
    rng = np.random.default_rng(0)
    y = np.array([rng.uniform(lo, hi) for lo, hi in ranges])
    xc = np.asarray(ctl.initial_state, float).copy()
    xc[-1] = 1.0
    p = np.asarray(ctl.nominal_parameters, float)
    # the law's own definitions are the common subexpressions (sympy's cse hook)
    f = sympy.lambdify(symbols, outputs, modules="math",
                       cse=lambda exprs: (assignments, list(exprs)))
    args = [np.float64(v) for v in list(y) + list(xc) + list(p)]
    f(*args)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(calls):
            f(*args)
        best = min(best, (time.perf_counter() - t0) / calls)
    fn = ctl.function
    fn(y, xc, p)
    best_ca = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn(y, xc, p)
        best_ca = min(best_ca, (time.perf_counter() - t0) / calls)
    per_step, once = law_flops(symbols, assignments, outputs, [s for s, _ in law.parameters])
    return {"lambdify_ns_per_call": round(best * 1e9, 1),
            "casadi_python_ns_per_call": round(best_ca * 1e9, 1),
            "step_flops": ctl.flops, "prepare_flops": ctl.prepare_flops, "guards": ctl.guards,
            "law_flops": per_step, "law_prepare_flops": once,
            "law_flops_unsplit": law_flops(symbols, assignments, outputs)[0]}


def measure(model: str, directory: Path, mhz: float, calls: int, reps: int,
            py_calls: int) -> dict:
    """One model's row (see the module docstring)."""
    graph = load_model(model)
    start = time.perf_counter()
    try:
        law = synthesize(graph)
    except SynthesisError as exc:
        return {"model": model, "skipped": f"no control law synthesizes: {exc}"}
    row = {"model": model, "synthesis_seconds": round(time.perf_counter() - start, 2)}
    c = c_timing(law, law.name, directory / model, calls, reps)
    row.update(python_timings(law, c.pop("inputs"), py_calls))
    row.update(c)
    ns = row["c_ns_per_call"]
    row["clock_mhz"] = mhz
    row["bound_ns"] = round(row["law_flops"] / mhz * 1e3, 2)
    row["step_bound_ns"] = round(row["step_flops"] / mhz * 1e3, 2)
    row["ratio_to_bound"] = round(ns / row["bound_ns"], 2)
    row["ratio_to_step_bound"] = round(ns / row["step_bound_ns"], 2)
    row["lambdify_over_c"] = round(row["lambdify_ns_per_call"] / ns, 1)
    row["casadi_python_over_c"] = round(row["casadi_python_ns_per_call"] / ns, 1)
    return row


def summary(row: dict) -> str:
    """One human-readable line of a row."""
    if "skipped" in row:
        return f"{row['model']}: skipped — {row['skipped'][:200]}"
    return (f"{row['model']}: C step {row['c_ns_per_call']:.1f} ns/call with "
            f"{row['arch_flags']} ({row['c_portable_ns_per_call']:.1f} portable; "
            f"{row['step_flops']} ops per step + {row['prepare_flops']} once per parameter "
            f"set, {row['guards']} guard sites; unguarded law "
            f"{row['law_flops']} ops per step -> bound {row['bound_ns']:.1f} ns at "
            f"{row['clock_mhz']:.0f} MHz, ratio {row['ratio_to_bound']:.2f}x); "
            f"lambdify {row['lambdify_over_c']:.0f}x, CasADi from Python "
            f"{row['casadi_python_over_c']:.0f}x slower")


def main(argv: list[str] | None = None) -> int:
    """Print one JSON line per model, then a short summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="first seed only, fewer calls and repetitions")
    parser.add_argument("--model", action="append", metavar="NAME", choices=MODELS,
                        help="benchmark only this model (repeatable; default: all, or the "
                             "first seed with --quick)")
    parser.add_argument("--measure-clock", action="store_true",
                        help="measure the clock with a dependent-add loop instead of "
                             "reading /proc/cpuinfo")
    args = parser.parse_args(argv)
    models = tuple(args.model) if args.model else (QUICK_MODELS if args.quick else MODELS)
    calls, reps, py_calls = (200000, 3, 2000) if args.quick else (2000000, 9, 20000)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bondsynth-bench-") as tmp:
        tmp = Path(tmp)
        measured = round(measured_mhz(tmp), 1)
        mhz = None if args.measure_clock else cpuinfo_mhz()
        clock_source = "/proc/cpuinfo" if mhz else "measured"
        if mhz is None:
            mhz = measured
        for model in models:
            row = measure(model, tmp, mhz, calls, reps, py_calls)
            row["clock_source"] = clock_source
            row["measured_mhz"] = measured
            row["load_average"] = round(os.getloadavg()[0], 2)
            rows.append(row)
            sys.stdout.write(json.dumps(row) + "\n")
            sys.stdout.flush()
    sys.stdout.write("\n".join(summary(r) for r in rows) + "\n")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(main())
