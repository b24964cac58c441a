"""C code from CasADi Functions: generate, build a shared library, load it with ctypes.

Three separate steps, each a function:

* :func:`generate_c` writes ``<name>.c`` and ``<name>.h`` with
  ``casadi.CodeGenerator`` (``casadi_real`` = ``double``, ``casadi_int`` =
  ``long long int``, a header, no memory objects: ``with_mem`` off). SX
  functions keep their intermediate values in local scalars and get the
  work arrays ``iw``/``w`` from the caller, so the code allocates nothing:
  the generated text is checked for ``malloc``/``calloc``/``realloc``/
  ``free``/``alloca`` calls and refused if it has any. Files are written
  atomically (into a temporary directory beside them, then ``os.replace``).
* :func:`build_shared` compiles the source with ``subprocess.run([...])``
  (never a shell string) into ``lib<name>-<hash>.so`` — the content hash in
  the name means a changed controller never reuses a library the process
  has already loaded (``dlopen`` caches by path).
* :func:`load` opens the library with ctypes and returns a callable that
  owns its argument, result and work arrays (allocated once, numpy).

The generated source starts with one addition to CasADi's text: a
``#pragma GCC diagnostic ignored "-Wunused-parameter"``. The CasADi C API
passes ``iw``, ``w`` and ``mem`` to every function, and functions that need
no work arrays leave them unused, which ``-Wextra -Werror`` would reject;
every other warning stays an error.

The C API of a generated function ``f`` (CasADi's)::

    int f(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
    int f_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);

with dense inputs and outputs stored column-major.

Structural preconditions: the functions have distinct names that are C
identifiers, and dense inputs and outputs (as :func:`codegen.translate.to_casadi`
makes them).

Examples
--------
>>> import tempfile, sympy
>>> from codegen.translate import to_casadi
>>> x, k = sympy.symbols("x k")
>>> f = to_casadi([k * x**2 / 2], [(x,), (k,)], name="spring_energy",
...               input_names=["x", "k"], output_names=["H"])
>>> with tempfile.TemporaryDirectory() as tmp:
...     code = generate_c(f, tmp, name="spring")
...     energy = load(build_shared(code), "spring_energy", 2, 1, code.functions[0].sizes)
...     energy([3.0], [2.0])
(array([[9.]]),)
>>> print(code.describe())
spring.c, spring.h: 1 function
  spring_energy(x[1x1], k[1x1]) -> (H[1x1])

References
----------
CasADi's C code generation and its C API: Andersson et al., Math. Prog. Comp. 11
(2019), and the CasADi user guide, section "Generating C code".
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np

from .errors import BuildError, CodegenError, shorten

__all__ = ["FunctionInfo", "GeneratedCode", "CompiledFunction", "DEFAULT_FLAGS",
           "generate_c", "build_shared", "load", "dynamic_memory_calls"]

#: Default compiler flags (the library also links ``-lm``).
DEFAULT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fno-math-errno", "-fPIC",
                 "-shared")

#: Options of ``casadi.CodeGenerator``; ``casadi_int`` is fixed so that the loader knows it.
CODEGEN_OPTIONS = {"casadi_real": "double", "casadi_int": "long long int", "with_header": True,
                   "with_mem": False, "avoid_stack": False, "main": False, "mex": False,
                   "cpp": False, "with_export": True}

#: Seconds a compiler run may take.
COMPILE_TIMEOUT = 300

_PROLOGUE = """\
/* bondsynth: the CasADi C API passes iw, w and mem to every function; functions that need
   no work arrays leave them unused. Every other warning is kept. */
#if defined(__GNUC__)
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
"""

_DYNAMIC = re.compile(r"\b(malloc|calloc|realloc|free|alloca)\s*\(")
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_CASADI_INT = ctypes.c_longlong
_REAL_P = ctypes.POINTER(ctypes.c_double)


def dynamic_memory_calls(text: str) -> tuple[str, ...]:
    """The dynamic-memory calls (``malloc(``, ``free(``, ...) in C text, in order.

    Names that merely contain them (``f_free_mem(``) do not count.

    Examples
    --------
    >>> dynamic_memory_calls("p = malloc(8); f_free_mem(m); free (p);")
    ('malloc', 'free')
    """
    return tuple(m.group(1) for m in _DYNAMIC.finditer(text))


@dataclass(frozen=True)
class FunctionInfo:
    """The signature of one generated function.

    Attributes
    ----------
    name : str
        The C function's name.
    input_names, output_names : tuple of str
        Names of its inputs and outputs.
    input_shapes, output_shapes : tuple of (int, int)
        ``(rows, cols)`` of each (dense, column-major) input and output.
    """

    name: str
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_shapes: tuple[tuple[int, int], ...]
    output_shapes: tuple[tuple[int, int], ...]

    @property
    def n_in(self) -> int:
        """Number of inputs."""
        return len(self.input_shapes)

    @property
    def n_out(self) -> int:
        """Number of outputs."""
        return len(self.output_shapes)

    @property
    def sizes(self) -> tuple[tuple[int, int], ...]:
        """Input shapes then output shapes: the ``sizes`` argument of :func:`load`."""
        return self.input_shapes + self.output_shapes

    def describe(self) -> str:
        """``name(in[rxc], ...) -> (out[rxc], ...)``."""
        ins = ", ".join(f"{n}[{r}x{c}]" for n, (r, c) in zip(self.input_names, self.input_shapes))
        outs = ", ".join(f"{n}[{r}x{c}]" for n, (r, c) in zip(self.output_names,
                                                              self.output_shapes))
        return f"{self.name}({ins}) -> ({outs})"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"name": self.name, "input_names": list(self.input_names),
                "output_names": list(self.output_names),
                "input_shapes": [list(s) for s in self.input_shapes],
                "output_shapes": [list(s) for s in self.output_shapes]}


@dataclass(frozen=True)
class GeneratedCode:
    """C source and header written by :func:`generate_c`.

    Attributes
    ----------
    name : str
        Base name of the files (``<name>.c``, ``<name>.h``).
    directory : pathlib.Path
        Where they are.
    source, header : pathlib.Path
        The two files.
    functions : tuple of FunctionInfo
        The functions the source defines, in the order given.
    sha256 : str
        Hex digest of the source followed by the header.
    """

    name: str
    directory: Path
    source: Path
    header: Path
    functions: tuple[FunctionInfo, ...]
    sha256: str

    def function(self, name: str) -> FunctionInfo:
        """The :class:`FunctionInfo` of the function called ``name``.

        Raises
        ------
        CodegenError
            No function of that name was generated.
        """
        for info in self.functions:
            if info.name == name:
                return info
        raise CodegenError(f"{self.source.name}: no function '{name}'; it defines "
                           f"{', '.join(f.name for f in self.functions)}")

    def describe(self) -> str:
        """The files and the signature of each function."""
        count = len(self.functions)
        lines = [f"{self.source.name}, {self.header.name}: {count} "
                 f"function{'s' if count != 1 else ''}"]
        lines += [f"  {info.describe()}" for info in self.functions]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (paths as strings)."""
        return {"name": self.name, "directory": str(self.directory),
                "source": str(self.source), "header": str(self.header),
                "functions": [f.to_dict() for f in self.functions], "sha256": self.sha256}


def _info(f: ca.Function) -> FunctionInfo:
    def shapes(sparsities, names, what):
        out = []
        for sp, n in zip(sparsities, names):
            if not sp.is_dense():
                raise CodegenError(f"function '{f.name()}': {what} '{n}' is sparse "
                                   f"({sp.nnz()} of {sp.numel()} entries); expected dense "
                                   f"inputs and outputs — wrap the expression in casadi.densify")
            out.append((int(sp.size1()), int(sp.size2())))
        return tuple(out)

    ins, outs = f.name_in(), f.name_out()
    return FunctionInfo(
        name=f.name(), input_names=tuple(ins), output_names=tuple(outs),
        input_shapes=shapes([f.sparsity_in(i) for i in range(f.n_in())], ins, "input"),
        output_shapes=shapes([f.sparsity_out(i) for i in range(f.n_out())], outs, "output"))


def generate_c(functions: ca.Function | Sequence[ca.Function], directory: str | os.PathLike,
               *, name: str) -> GeneratedCode:
    """Write C source and header for CasADi Functions.

    Parameters
    ----------
    functions : casadi.Function or sequence of casadi.Function
        The functions, with distinct names that are C identifiers.
    directory : path
        Where to write (created if missing).
    name : str, keyword-only
        Base name of ``<name>.c`` and ``<name>.h`` and prefix of CasADi's
        internal symbols (a C identifier).

    Returns
    -------
    GeneratedCode

    Raises
    ------
    CodegenError
        A name is not a C identifier, two functions share a name, an input or
        output is sparse, or the generated text calls a dynamic-memory
        function (nothing is written then).
    """
    funcs = [functions] if isinstance(functions, ca.Function) else list(functions)
    if not funcs:
        raise CodegenError(f"generate_c('{name}'): no functions given; pass at least one "
                           f"casadi.Function")
    for f in funcs:
        if not isinstance(f, ca.Function):
            raise CodegenError(f"generate_c('{name}'): {shorten(repr(f))} is a "
                               f"{type(f).__name__}; expected casadi.Function")
    if not isinstance(name, str) or not _IDENTIFIER.match(name):
        raise CodegenError(f"generate_c: name {name!r} is not a C identifier; expected a letter "
                           f"followed by letters, digits or '_'")
    names = [f.name() for f in funcs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise CodegenError(f"generate_c('{name}'): functions named {', '.join(duplicates)} are "
                           f"given more than once; each C function needs its own name")
    infos = tuple(_info(f) for f in funcs)
    out_dir = Path(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    source, header = out_dir / f"{name}.c", out_dir / f"{name}.h"
    # Everything is written inside a temporary directory beside the targets, then renamed
    # over them (os.replace on one file system), so a failure never leaves half a file.
    work = Path(tempfile.mkdtemp(dir=out_dir, prefix=f".{name}-gen-"))
    try:
        generator = ca.CodeGenerator(f"{name}.c", dict(CODEGEN_OPTIONS))
        for f in funcs:
            generator.add(f)
        generator.generate(str(work) + os.sep)
        source_text = (work / source.name).read_text(encoding="utf-8")
        header_text = (work / header.name).read_text(encoding="utf-8")
        calls = sorted(set(dynamic_memory_calls(source_text + header_text)))
        if calls:
            raise CodegenError(f"{name}.c: the generated code calls {', '.join(calls)}; the "
                               f"controller must not allocate memory — generate SX functions "
                               f"(codegen.translate.to_casadi) without memory objects")
        source_text = _PROLOGUE + source_text
        (work / source.name).write_text(source_text, encoding="utf-8")
        os.replace(work / header.name, header)
        os.replace(work / source.name, source)
    finally:
        shutil.rmtree(work)
    digest = hashlib.sha256((source_text + "\0" + header_text).encode("utf-8")).hexdigest()
    return GeneratedCode(name=name, directory=out_dir, source=source, header=header,
                         functions=infos, sha256=digest)


def build_shared(generated: GeneratedCode, *, compiler: str | os.PathLike = "gcc",
                 flags: Sequence[str] = DEFAULT_FLAGS,
                 output: str | os.PathLike | None = None) -> Path:
    """Compile generated C into a shared library.

    Parameters
    ----------
    generated : GeneratedCode
        From :func:`generate_c`.
    compiler : str or path, keyword-only
        The C compiler (default ``gcc``).
    flags : sequence of str, keyword-only
        Compiler flags (default :data:`DEFAULT_FLAGS`); ``-lm`` is appended.
    output : path, keyword-only, optional
        The library to write; default ``lib<name>-<first 12 hex digits of
        sha256>.so`` next to the source.

    Returns
    -------
    pathlib.Path
        The library, written atomically (compiled into a temporary directory
        beside it, then renamed).

    Raises
    ------
    BuildError
        The compiler is missing, failed (the message quotes its stderr) or
        timed out; nothing is left behind.
    CodegenError
        ``flags`` is not a sequence of strings.
    """
    if isinstance(flags, str) or not all(isinstance(f, str) for f in flags):
        raise CodegenError(f"build_shared: flags {flags!r} must be a sequence of strings, one "
                           f"per argument, e.g. ('-O2', '-fPIC')")
    target = Path(output) if output is not None else \
        generated.directory / f"lib{generated.name}-{generated.sha256[:12]}.so"
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}-build-"))
    built = work / target.name
    command = [str(compiler), *flags, str(generated.source), "-o", str(built), "-lm"]
    try:
        try:
            subprocess.run(command, check=True, capture_output=True, text=True,
                           timeout=COMPILE_TIMEOUT)
        except FileNotFoundError:
            raise BuildError(f"{generated.source.name}: compiler '{compiler}' not found; install "
                             f"it or pass compiler=<path>", command=command) from None
        except subprocess.CalledProcessError as exc:
            raise BuildError(f"{generated.source.name}: '{compiler}' failed with status "
                             f"{exc.returncode}:\n{exc.stderr.strip()}", command=command,
                             stderr=exc.stderr, returncode=exc.returncode) from None
        except subprocess.TimeoutExpired:
            raise BuildError(f"{generated.source.name}: '{compiler}' took more than "
                             f"{COMPILE_TIMEOUT} s; simplify the expressions or build by hand",
                             command=command) from None
        os.replace(built, target)
    finally:
        shutil.rmtree(work)
    return target


def _dense_shape(pattern) -> tuple[int, int] | None:
    """``(rows, cols)`` of a CasADi sparsity pattern if it is dense, else None.

    The pattern is ``[rows, cols, 1]`` for a dense matrix (CasADi's compressed
    form) and ``[rows, cols, colind[0..cols], row...]`` otherwise.
    """
    rows, cols = int(pattern[0]), int(pattern[1])
    if int(pattern[2]) == 1:
        return rows, cols
    nnz = int(pattern[2 + cols])
    return (rows, cols) if nnz == rows * cols else None


def _symbol(library: ctypes.CDLL, path: Path, function: str, symbol: str):
    """The library's ``symbol``, or a CodegenError naming the library and the function."""
    try:
        return getattr(library, symbol)
    except AttributeError:
        raise CodegenError(f"{path.name}: no symbol '{symbol}'; was the library built from "
                           f"code that defines the function '{function}'?") from None


def _work_sizes(library: ctypes.CDLL, path: Path, function: str) -> tuple[int, int, int, int]:
    """``(sz_arg, sz_res, sz_iw, sz_w)`` of a CasADi C function, from its ``<function>_work``."""
    work = _symbol(library, path, function, f"{function}_work")
    work.restype = ctypes.c_int
    work.argtypes = [ctypes.POINTER(_CASADI_INT)] * 4
    sz = [_CASADI_INT() for _ in range(4)]
    if work(*[ctypes.byref(v) for v in sz]) != 0:
        raise CodegenError(f"{path.name}: {function}_work failed")
    return tuple(int(v.value) for v in sz)


class CompiledFunction:
    """A generated C function loaded from a shared library (see :func:`load`).

    Calling it with one array-like per input (``rows*cols`` numbers each,
    column-major when 1-D, or an array of the input's shape) returns one
    ``(rows, cols)`` float array per output. The object owns its argument,
    result and work arrays (allocated once), so it is not re-entrant: use
    one object per thread.
    """

    def __init__(self, library: ctypes.CDLL, path: Path, name: str,
                 sizes: tuple[tuple[int, int], ...], n_in: int):
        self.path = path
        self.name = name
        self.input_shapes = sizes[:n_in]
        self.output_shapes = sizes[n_in:]
        self._library = library
        fn = self._symbol(name)
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.POINTER(_REAL_P), ctypes.POINTER(_REAL_P),
                       ctypes.POINTER(_CASADI_INT), _REAL_P, ctypes.c_int]
        sz_arg, sz_res, sz_iw, sz_w = _work_sizes(library, path, name)
        self._inputs = [np.zeros(r * c) for r, c in self.input_shapes]
        self._outputs = [np.zeros(r * c) for r, c in self.output_shapes]
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.longlong)
        self._w = np.zeros(max(sz_w, 1))
        self._arg = (_REAL_P * max(sz_arg, n_in, 1))()
        self._res = (_REAL_P * max(sz_res, len(self._outputs), 1))()
        for k, buf in enumerate(self._inputs):
            self._arg[k] = buf.ctypes.data_as(_REAL_P)
        for k, buf in enumerate(self._outputs):
            self._res[k] = buf.ctypes.data_as(_REAL_P)
        self._fn = fn
        self._iw_p = self._iw.ctypes.data_as(ctypes.POINTER(_CASADI_INT))
        self._w_p = self._w.ctypes.data_as(_REAL_P)
        incref, decref = self._symbol(f"{name}_incref"), self._symbol(f"{name}_decref")
        checkout, release = self._symbol(f"{name}_checkout"), self._symbol(f"{name}_release")
        incref.restype = decref.restype = release.restype = None
        checkout.restype = ctypes.c_int
        release.argtypes = [ctypes.c_int]
        incref()
        self._mem = int(checkout())
        self._finalizer = weakref.finalize(self, _release, release, decref, self._mem)

    def _symbol(self, symbol: str):
        return _symbol(self._library, self.path, self.name, symbol)

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        if len(args) != len(self._inputs):
            raise CodegenError(f"{self.name}: called with {len(args)} inputs; expected "
                               f"{len(self._inputs)} of shapes {list(self.input_shapes)}")
        for k, (arg, buf, shape) in enumerate(zip(args, self._inputs, self.input_shapes)):
            value = np.asarray(arg, dtype=float)
            if value.shape == shape:
                value = value.ravel(order="F")
            elif value.ndim <= 1 and value.size == buf.size:
                value = value.reshape(-1)
            else:
                raise CodegenError(f"{self.name}: input {k} has shape {value.shape}; expected "
                                   f"{shape} or {buf.size} numbers")
            buf[:] = value
        status = self._fn(self._arg, self._res, self._iw_p, self._w_p, self._mem)
        if status != 0:
            raise CodegenError(f"{self.name}: the C function returned {status}")
        return tuple(buf.reshape(shape, order="F").copy()
                     for buf, shape in zip(self._outputs, self.output_shapes))

    def close(self) -> None:
        """Release the function's memory slot (also done when the object is collected)."""
        self._finalizer()

    def __repr__(self) -> str:
        return f"CompiledFunction({self.name!r} from {self.path.name})"


def _release(release, decref, mem: int) -> None:
    release(mem)
    decref()


def load(library_path: str | os.PathLike, function_name: str, n_in: int, n_out: int,
         sizes: Sequence[tuple[int, int]]) -> CompiledFunction:
    """Load a generated function from a shared library.

    Parameters
    ----------
    library_path : path
        From :func:`build_shared`.
    function_name : str
        The CasADi Function's name.
    n_in, n_out : int
        Expected numbers of inputs and outputs.
    sizes : sequence of (int, int)
        Expected ``(rows, cols)`` of the inputs then the outputs
        (:attr:`FunctionInfo.sizes`).

    Returns
    -------
    CompiledFunction

    Raises
    ------
    CodegenError
        The library cannot be opened, lacks the function, or the function's
        numbers or shapes of inputs and outputs (read from the library) differ
        from the expected ones.

    Notes
    -----
    A library stays loaded for the life of the process, and loading the same
    path again returns the code first loaded; the default library names of
    :func:`build_shared` carry a content hash for that reason.
    """
    path = Path(library_path)
    try:
        library = ctypes.CDLL(str(path.resolve()))
    except OSError as exc:
        raise CodegenError(f"{path}: cannot be loaded ({exc}); build it with build_shared") \
            from None
    try:
        sizes = tuple((int(r), int(c)) for r, c in sizes)
    except (TypeError, ValueError):
        raise CodegenError(f"load('{function_name}'): sizes {sizes!r} must be (rows, cols) "
                           f"pairs, inputs then outputs (FunctionInfo.sizes)") from None
    if len(sizes) != n_in + n_out:
        raise CodegenError(f"load('{function_name}'): sizes has {len(sizes)} shapes; expected "
                           f"n_in + n_out = {n_in + n_out} (inputs, then outputs)")
    counts = []
    for suffix in ("n_in", "n_out"):
        counter = _symbol(library, path, function_name, f"{function_name}_{suffix}")
        counter.restype = _CASADI_INT
        counts.append(int(counter()))
    if counts != [n_in, n_out]:
        raise CodegenError(f"{path.name}: '{function_name}' has {counts[0]} inputs and "
                           f"{counts[1]} outputs; expected {n_in} and {n_out}")
    found = []
    for suffix, count in (("sparsity_in", n_in), ("sparsity_out", n_out)):
        getter = _symbol(library, path, function_name, f"{function_name}_{suffix}")
        getter.restype = ctypes.POINTER(_CASADI_INT)
        getter.argtypes = [_CASADI_INT]
        for i in range(count):
            found.append(_dense_shape(getter(i)))
    if tuple(found) != sizes:
        raise CodegenError(f"{path.name}: '{function_name}' has input and output shapes "
                           f"{found} (None: sparse); expected {list(sizes)}")
    return CompiledFunction(library, path, function_name, sizes, n_in)
