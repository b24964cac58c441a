"""The compiled closed-loop simulation: one C function runs the whole horizon.

:func:`codegen.simulate.simulate` with ``engine="c"`` calls :func:`c_loop`:
the plant's RK4 step and measurement are generated as C
(:func:`codegen.cbuild.generate_c`) together with a loop function
``<model>_simulate`` (:data:`_LOOP`) that calls the compiled controller
through its CasADi C API (a function pointer), writing into caller-provided
arrays — no ``malloc``, fixed-size work arrays on the stack. The horizon runs
in :data:`CHUNKS` chunks, so ``progress`` is called that many times. The
shared library of a generated source is built once per content hash
(:func:`_build_once`).

Private to :mod:`codegen.simulate` (its ``_Setup`` and ``_Buffers`` are the
arguments); split from it by concern (the native loop vs. the API and the
Python loop).

Examples
--------
>>> sorted(_marks(100))[:3], len(_marks(100)) == CHUNKS
([10, 20, 30], True)
"""

from __future__ import annotations

import ctypes
import hashlib
import time
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .cbuild import GeneratedCode, build_shared, dynamic_memory_calls, generate_c, _work_sizes
from .errors import CodegenError
from .plant import plant_measure, rk4_substep

if TYPE_CHECKING:                       # annotations only: simulate imports this module
    from .cbuild import CompiledFunction
    from .simulate import _Buffers, _Setup

__all__ = ["c_loop", "CHUNKS"]

#: Number of chunks the horizon is run in (progress is reported after each).
CHUNKS = 10

_REAL_P = ctypes.POINTER(ctypes.c_double)
_INT = ctypes.c_longlong


def _build_once(code: GeneratedCode) -> Path:
    target = code.directory / f"lib{code.name}-{code.sha256[:12]}.so"
    if target.exists():
        return target
    return build_shared(code, output=target)



def _marks(samples: int) -> set[int]:
    return {max(1, round(samples * i / CHUNKS)) for i in range(1, CHUNKS + 1)}


_LOOP = r"""
/* ---- bondsynth: the closed-loop simulation loop (no dynamic memory) ---- */
#define BS_NX {nx}
#define BS_NXA {nxa}
#define BS_NU {nu}
#define BS_NW {nw}
#define BS_NZ {nz}
#define BS_NY {ny}
#define BS_NXC {nxc}
#define BS_NF {nf}
#define BS_REMEASURE {remeasure}

typedef int (*bs_casadi_fn)(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                            casadi_real* w, int mem);

static int {p}_finite(const casadi_real* v, long long n) {{
  long long i;
  for (i = 0; i < n; ++i) if (!isfinite(v[i])) return 0;
  return 1;
}}

static void {p}_copy(casadi_real* to, const casadi_real* from, long long n) {{
  long long i;
  for (i = 0; i < n; ++i) to[i] = from[i];
}}

/* Runs samples k0 .. k0+count-1 of the loop; returns the number completed and sets
   *status: 0 done, 1 non-finite plant state, 2 controller failed, 3 plant function
   failed, 4 non-finite controller output. xa, xc, u carry the state between calls. */
CASADI_SYMBOL_EXPORT long long {p}_simulate(
    bs_casadi_fn ctrl, const casadi_real** c_arg, casadi_real** c_res, casadi_int* c_iw,
    casadi_real* c_w, int c_mem, const casadi_real* pc, const casadi_real* pp,
    casadi_real* xa, casadi_real* xc, casadi_real* u,
    long long k0, long long count, long long last, casadi_real period, long long substeps,
    const casadi_real* noise, const casadi_real* quant, const long long* meas,
    const long long* src, casadi_real* raw,
    casadi_real* out_xa, casadi_real* out_y, casadi_real* out_u, casadi_real* out_w,
    casadi_real* out_xc, casadi_real* out_fault, casadi_real* out_z, int* status) {{
  const casadi_real* m_arg[{m_arg}];
  casadi_real* m_res[{m_res}];
  casadi_int m_iw[{m_iw}];
  casadi_real m_w[{m_w}];
  const casadi_real* s_arg[{s_arg}];
  casadi_real* s_res[{s_res}];
  casadi_int s_iw[{s_iw}];
  casadi_real s_w[{s_w}];
  casadi_real z[BS_NZ + 1], w[BS_NW + 1], y[BS_NY + 1], u_new[BS_NU + 1];
  casadi_real xc_new[BS_NXC + 1], fault[BS_NF + 1], xa_next[BS_NXA + 1];
  casadi_real w_held[BS_NW + 1] = {{0}};      /* exogenous inputs without a law are 0 */
  casadi_real t, ts, h = period / (casadi_real)substeps;
  long long j, i, s, k;
  *status = 0;
  for (j = 0; j < count; ++j) {{
    k = k0 + j;
    t = (casadi_real)k * period;
    m_arg[0] = xa; m_arg[1] = u; m_arg[2] = w_held; m_arg[3] = &t; m_arg[4] = pp;
    m_res[0] = z; m_res[1] = w;
    if ({p}_measure(m_arg, m_res, m_iw, m_w, 0)) {{ *status = 3; return j; }}
    for (i = 0; i < BS_NY; ++i) {{
      casadi_real v = z[meas[i]] + noise[j * BS_NY + i];
      if (quant[i] > 0) v = quant[i] * round(v / quant[i]);
      raw[k * BS_NY + i] = v;
    }}
    for (i = 0; i < BS_NY; ++i) y[i] = raw[src[k * BS_NY + i] * BS_NY + i];  /* sensor faults */
    c_arg[0] = y; c_arg[1] = xc; c_arg[2] = pc;
    c_res[0] = u_new; c_res[1] = xc_new; c_res[2] = fault;
    if (ctrl(c_arg, c_res, c_iw, c_w, c_mem)) {{ *status = 2; return j; }}
    if (!{p}_finite(u_new, BS_NU) || !{p}_finite(xc_new, BS_NXC)) {{ *status = 4; return j; }}
    if (BS_REMEASURE) {{         /* some output or exogenous law depends on the command */
      m_arg[1] = u_new;
      if ({p}_measure(m_arg, m_res, m_iw, m_w, 0)) {{ *status = 3; return j; }}
    }}
    {p}_copy(out_xa + j * BS_NXA, xa, BS_NXA);
    {p}_copy(out_y + j * BS_NY, y, BS_NY);
    {p}_copy(out_u + j * BS_NU, u_new, BS_NU);
    {p}_copy(out_w + j * BS_NW, w, BS_NW);
    {p}_copy(out_xc + j * BS_NXC, xc, BS_NXC);
    {p}_copy(out_fault + j * BS_NF, fault, BS_NF);
    {p}_copy(out_z + j * BS_NZ, z, BS_NZ);
    {p}_copy(xc, xc_new, BS_NXC);
    {p}_copy(u, u_new, BS_NU);
    if (k == last) continue;
    for (s = 0; s < substeps; ++s) {{
      ts = t + (casadi_real)s * h;
      s_arg[0] = xa; s_arg[1] = u; s_arg[2] = w_held; s_arg[3] = &ts; s_arg[4] = pp;
      s_arg[5] = &h;
      s_res[0] = xa_next;
      if ({p}_rk4(s_arg, s_res, s_iw, s_w, 0)) {{ *status = 3; return j; }}
      {p}_copy(xa, xa_next, BS_NXA);
    }}
    if (!{p}_finite(xa, BS_NXA)) {{ *status = 1; return j + 1; }}
  }}
  return count;
}}
"""


def _loop_source(s: _Setup, step: ca.Function, measure: ca.Function, prefix: str) -> str:
    def sz(f, what):
        return max(int(getattr(f, what)()), 1) + 1
    plant = s.plant
    return _LOOP.format(
        p=prefix, remeasure=int(_depends_on_commands(s)),
        nx=len(plant.states), nxa=len(plant.states) + len(s.integrals),
        nu=s.controller.n_u, nw=len(plant.exogenous), nz=len(plant.outputs),
        ny=len(s.measured), nxc=s.controller.n_xc, nf=s.controller.n_f,
        m_arg=max(sz(measure, "sz_arg"), 6), m_res=max(sz(measure, "sz_res"), 3),
        m_iw=sz(measure, "sz_iw"), m_w=sz(measure, "sz_w"),
        s_arg=max(sz(step, "sz_arg"), 7), s_res=max(sz(step, "sz_res"), 2),
        s_iw=sz(step, "sz_iw"), s_w=sz(step, "sz_w"))


def _depends_on_commands(s: _Setup) -> bool:
    """Whether an output or an exogenous law uses a command (then outputs are re-measured)."""
    commands = {s.plant.symbol(c) for c in s.plant.commands}
    exprs = list(s.plant.equations.output_map) + list(s.scenario.inputs.values())
    return any(e.free_symbols & commands for e in exprs)


class _NativeLoop:
    """The generated plant + loop library and the controller's C entry point."""

    def __init__(self, s: _Setup, directory: Path):
        plant = s.plant
        # what the generated code depends on: the equations and the input laws, not the
        # parameter values or the mismatch (they reach the loop as its parameter vector),
        # so a sweep over plant parameters reuses one built loop
        code_of = {k: v for k, v in plant.to_dict().items() if k != "values"}
        laws = {k: str(v) for k, v in s.scenario.inputs.items()}
        digest = hashlib.sha256(repr((code_of, laws, s.integrals, len(s.measured),
                                      s.controller.n_y, s.controller.n_xc, s.controller.n_u,
                                      s.controller.n_f)).encode("utf-8")).hexdigest()[:10]
        prefix = f"bs_{''.join(c if c.isalnum() else '_' for c in plant.model)}_{digest}"
        step = rk4_substep(plant, exogenous=s.scenario.inputs, integrals=s.integrals,
                           name=f"{prefix}_rk4")
        measure = plant_measure(plant, exogenous=s.scenario.inputs, name=f"{prefix}_measure")
        code = generate_c([step, measure], directory, name=prefix)
        text = code.source.read_text(encoding="utf-8") + _loop_source(s, step, measure, prefix)
        if dynamic_memory_calls(text):
            raise CodegenError(f"{prefix}.c: the simulation loop calls "
                               f"{', '.join(sorted(set(dynamic_memory_calls(text))))}; it must "
                               f"not allocate memory")
        code.source.write_text(text, encoding="utf-8")
        sha = hashlib.sha256(text.encode("utf-8")).hexdigest()
        code = GeneratedCode(name=code.name, directory=code.directory, source=code.source,
                             header=code.header, functions=code.functions, sha256=sha)
        self.library_path = _build_once(code)
        library = ctypes.CDLL(str(self.library_path.resolve()))
        fn = getattr(library, f"{prefix}_simulate")
        fn.restype = _INT
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                       _REAL_P, ctypes.c_int, _REAL_P, _REAL_P, _REAL_P, _REAL_P, _REAL_P,
                       _INT, _INT, _INT, ctypes.c_double, _INT, _REAL_P, _REAL_P,
                       ctypes.POINTER(_INT), ctypes.POINTER(_INT), _REAL_P,
                       _REAL_P, _REAL_P, _REAL_P, _REAL_P, _REAL_P,
                       _REAL_P, _REAL_P, ctypes.POINTER(ctypes.c_int)]
        self.fn = fn
        self._library = library


class _ControllerEntry:
    """The controller's CasADi C API entry point, with its own work arrays and memory slot."""

    def __init__(self, compiled: CompiledFunction):
        library = ctypes.CDLL(str(Path(compiled.path).resolve()))
        name = compiled.name
        self.fn = ctypes.cast(getattr(library, name), ctypes.c_void_p)
        sz_arg, sz_res, sz_iw, sz_w = _work_sizes(library, Path(compiled.path), name)
        self.arg = (_REAL_P * max(sz_arg, 3))()
        self.res = (_REAL_P * max(sz_res, 3))()
        self.iw = np.zeros(max(sz_iw, 1), dtype=np.longlong)
        self.w = np.zeros(max(sz_w, 1))
        incref, self._decref = getattr(library, f"{name}_incref"), \
            getattr(library, f"{name}_decref")
        checkout, self._release = getattr(library, f"{name}_checkout"), \
            getattr(library, f"{name}_release")
        incref.restype = self._decref.restype = self._release.restype = None
        checkout.restype = ctypes.c_int
        self._release.argtypes = [ctypes.c_int]
        incref()
        self.mem = int(checkout())
        self._library = library

    def close(self) -> None:
        self._release(self.mem)
        self._decref()


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_REAL_P)


def c_loop(s: _Setup, directory: Path, progress) -> tuple[_Buffers, tuple, float]:
    """Run the scenario set up in ``s`` in compiled C; (buffers, (wall, cpu) s, build s)."""
    from .simulate import _buffers, _fail, compile_controller
    started = time.perf_counter()
    ctrl = s.controller.function
    if isinstance(ctrl, ca.Function):
        ctrl = compile_controller(ctrl, directory)
    loop = _NativeLoop(s, directory)
    entry = _ControllerEntry(ctrl)
    build_time = time.perf_counter() - started
    b = _buffers(s)
    xa = np.ascontiguousarray(np.concatenate([s.x0, np.zeros(len(s.integrals))]))
    xc = np.concatenate([s.xc0, [0.0]])
    u = np.zeros(max(s.controller.n_u, 1))
    p_ctrl = np.ascontiguousarray(np.concatenate([s.p_ctrl, [0.0]]))
    p_plant = np.ascontiguousarray(np.concatenate([s.p_plant, [0.0]]))
    noise = np.ascontiguousarray(s.noise)
    quant = np.ascontiguousarray(np.concatenate([s.quant, [0.0]]))
    meas = np.ascontiguousarray(np.concatenate([s.measured_index, [0]]).astype(np.int64))
    src = np.ascontiguousarray(np.concatenate([s.sources.reshape(-1), [0]]).astype(np.int64))
    raw = np.zeros(s.samples * len(s.measured) + 1)
    status = ctypes.c_int(0)
    bounds = sorted(_marks(s.samples))
    start, wall, cpu = 0, 0.0, 0.0
    try:
        for stop in bounds:
            count = stop - start
            if count <= 0:
                continue

            def at(a):
                return a[start:].ctypes.data_as(_REAL_P)
            # the arguments are converted before the clock starts: their allocations may
            # trigger Python's garbage collector, which is no part of the loop
            args = (entry.fn, ctypes.cast(entry.arg, ctypes.c_void_p),
                    ctypes.cast(entry.res, ctypes.c_void_p),
                    entry.iw.ctypes.data_as(ctypes.c_void_p), _ptr(entry.w), entry.mem,
                    _ptr(p_ctrl), _ptr(p_plant), _ptr(xa), _ptr(xc), _ptr(u),
                    start, count, s.samples - 1, s.period, s.substeps,
                    noise[start:].ctypes.data_as(_REAL_P), _ptr(quant),
                    meas.ctypes.data_as(ctypes.POINTER(_INT)),
                    src.ctypes.data_as(ctypes.POINTER(_INT)), _ptr(raw),
                    at(b.xa), at(b.y), at(b.u), at(b.w), at(b.xc), at(b.fault), at(b.z),
                    ctypes.byref(status))
            t0, c0 = time.perf_counter(), time.process_time()
            done = loop.fn(*args)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            if status.value:
                what = {1: "the plant state became non-finite",
                        2: "the controller's C function returned an error",
                        3: "a plant function returned an error",
                        4: "the controller returned a non-finite command or state"}
                raise _fail(s, start + max(int(done) - (1 if status.value == 1 else 0), 0),
                            what.get(status.value, f"status {status.value}"))
            start = stop
            if progress is not None:
                progress(stop / s.samples)
    finally:
        entry.close()
    return b, (wall, cpu), build_time


# --------------------------------------------------------------------------- public API
