"""Taichi initialisation: one place that calls ti.init (never at import time).

`arch`: "cpu", "gpu" (CUDA, Vulkan or Metal; CPU with one warning where none works —
never ti.gpu, which can segfault probing OpenGL on a machine without a GPU), or a
Taichi backend name ("cuda", "vulkan", "metal", "x64", "arm64"). Re-initialising with
other settings invalidates every field made before (Taichi's rule), so a Simulation
remembers the generation it was built in and refuses to run after a re-init.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import io
import logging
import os
import sys
import textwrap
import weakref

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")  # keep stdout clean (schema)
os.environ.setdefault("TI_LOG_LEVEL", "warn")

import taichi as ti  # noqa: E402

log = logging.getLogger("takifx")
# the Taichi whose internals the patches and fast paths below were written against and
# measured on (1.7.4; pyproject pins <1.8); any other takes Taichi's own paths
TAICHI_1_7 = tuple(ti.__version__[:2]) == (1, 7)
# TAKIFX_TAICHI_PATCHES=0 turns every patch and fast path below off (Taichi's own paths):
# they change speed, never results (tests/runtime/test_taichi_patches.py holds that)
PATCHED = TAICHI_1_7 and os.environ.get("TAKIFX_TAICHI_PATCHES", "1") != "0"


def _lighter_frontend() -> None:
    """Make Taichi 1.7's Python front end (which runs for every kernel, even one the
    offline cache then loads) about 2.5x cheaper; the kernels are unchanged.

    - Every AST node's error location was a multi-line string wrapped by `textwrap`
      (`ASTTransformerContext.get_pos_info`, 30,000 calls for the PBD test scene: half of
      the front end's time). It becomes file, line, function, the source line and a
      caret, the same facts without the wrapping.
    - `inspect.getsourcelines` tokenised a function's file again for every kernel that
      inlines it. It is remembered per code object (a code object's source does not
      change; a reloaded file makes new code objects).
    - Each inlined function's lines went through `textwrap.fill` (pure Python, one call a
      line) and `textwrap.dedent` again: ~13 ms of pbd_basic's ~200 ms first frame. Their
      results are remembered per line and per source (the same strings in, the same out).
    Only where the Taichi internals are the ones this was measured on (1.7)."""
    from taichi.lang import kernel_impl
    from taichi.lang.ast import ast_transformer_utils as atu

    context = getattr(atu, "ASTTransformerContext", None)
    if not PATCHED or context is None or getattr(context, "_takifx", False) \
            or not callable(getattr(kernel_impl, "getsourcelines", None)):
        return
    getsourcelines, sources = kernel_impl.getsourcelines, {}

    def remembered(func):
        code = getattr(func, "__code__", None)
        if code is None:
            return getsourcelines(func)
        if code not in sources:
            sources[code] = getsourcelines(func)
        lines, start = sources[code]
        return list(lines), start

    def get_pos_info(self, node):
        line = self.src[node.lineno - 1]
        start = self.indent + node.col_offset
        end = self.indent + node.end_col_offset if node.end_lineno == node.lineno \
            else len(line.rstrip())
        return (f'File "{self.file}", line {node.lineno + self.lineno_offset}, in '
                f'{self.func.func.__name__}:\n{line}\n{" " * start}{"^" * max(end - start, 1)}\n')

    class Textwrap:  # kernel_impl's `textwrap`: fill and dedent remembered
        fill = staticmethod(functools.lru_cache(maxsize=1 << 16)(textwrap.fill))
        dedent = staticmethod(functools.lru_cache(maxsize=1 << 12)(textwrap.dedent))

    kernel_impl.getsourcelines = remembered
    if getattr(kernel_impl, "textwrap", None) is textwrap:
        kernel_impl.textwrap = Textwrap
    context.get_pos_info = get_pos_info
    context._takifx = True


_lighter_frontend()

TRACEBACK_FRAMES = 8  # a field's declaration place: the innermost frames, as Taichi prints


def _lighter_fields() -> None:
    """Make Taichi 1.7's field declarations cheaper: every `ti.field` and `dense` kept
    a formatted traceback of the whole Python stack as its debug info (`get_traceback`:
    every frame's source line read and formatted, ~1 ms under pytest's deep stacks; a
    third of the time some tests spend building graphs of many fields). The debug info
    becomes the innermost TRACEBACK_FRAMES frames in the same format, walked from the
    frame objects. Only where the Taichi internals are the ones this was measured on."""
    import linecache

    from taichi.lang import _ndarray, impl, matrix, snode, util

    users = (impl, snode, matrix, _ndarray)
    if not PATCHED or getattr(util.get_traceback, "_takifx", False) \
            or not all(getattr(m, "get_traceback", None) is util.get_traceback for m in users):
        return

    def get_traceback(stacklevel=1):
        frame, frames = sys._getframe(1), []
        for _ in range(stacklevel):  # extract_stack()[: -1 - stacklevel]
            frame = frame.f_back if frame is not None else None
        while frame is not None and len(frames) < TRACEBACK_FRAMES:
            frames.append(frame)
            frame = frame.f_back
        out = []
        for f in reversed(frames):
            code = f.f_code
            out.append(f'  File "{code.co_filename}", line {f.f_lineno}, in {code.co_name}\n')
            line = linecache.getline(code.co_filename, f.f_lineno).strip()
            if line:
                out.append(f"    {line}\n")
        return "".join(out)

    get_traceback._takifx = True
    for m in (util, *users):
        m.get_traceback = get_traceback


_lighter_fields()


def _lighter_matrix_ops() -> None:
    """Make Taichi 1.7's vector reductions cheap to trace: `v.norm()`, `norm_sqr`, `sum`,
    `dot`, `cross`, `normalized`, `norm_inv`, `max` and `min` are `pyfunc`s, which in a
    kernel the front end parses and transforms again at every call, nested (`norm` ->
    `norm_sqr` -> `sum` -> `_reduce`): ~4 ms a `norm()`, ~90 ms of a granular scene's
    ~300 ms front end. In a kernel each becomes the Python that builds the same
    operations in the same order on the same copies of its arguments (the pyfunc's
    body, traced once, without the call); the shipped assets step bitwise as before.
    Taichi's own argument checks (`preconditions`) are kept; outside a kernel Taichi's
    function runs.
    Only where the Taichi internals are the ones this was measured on."""
    from taichi.lang import impl, matrix_ops
    from taichi.lang import matrix_ops_utils as mu
    from taichi.lang import ops as ops_mod

    from takifx.modules._ti import element as at  # mat[index] as the front end subscripts
    from takifx.modules._ti import vector

    names = ("sum", "norm_sqr", "norm", "norm_inv", "normalized", "dot", "cross", "max", "min")
    if not PATCHED or getattr(matrix_ops, "_takifx", False) \
            or not all(callable(getattr(matrix_ops, n, None)) for n in names):
        return

    def reduce(mat, fun):  # matrix_ops._reduce
        shape = mat.get_shape()
        if len(shape) == 1:
            result = at(mat, 0)
            for i in range(1, shape[0]):
                result = fun(result, at(mat, i))
            return result
        result = at(mat, 0, 0)
        for i in range(shape[0]):
            for j in range(shape[1]):
                if i != 0 or j != 0:
                    result = fun(result, at(mat, i, j))
        return result

    def sum_(mat):
        return reduce(mat, ops_mod.add)

    def norm_sqr(mat):
        return sum_(mat * mat)

    def norm(mat, eps=0.0):
        return ops_mod.sqrt(norm_sqr(mat) + eps)

    def norm_inv(mat, eps=0.0):
        return ops_mod.rsqrt(norm_sqr(mat) + eps)

    def normalized(vec, eps=0.0):
        invlen = 1 / (norm(vec) + eps)
        return invlen * vec

    def dot(vec_x, vec_y):
        return sum_(vec_x * vec_y)

    def cross(x, y):
        n = x.get_shape()[0]
        if n == 2:
            return at(x, 0) * at(y, 1) - at(x, 1) * at(y, 0)
        if n == 3:
            return vector([at(x, 1) * at(y, 2) - at(x, 2) * at(y, 1),
                           at(x, 2) * at(y, 0) - at(x, 0) * at(y, 2),
                           at(x, 0) * at(y, 1) - at(x, 1) * at(y, 0)])
        return None

    checks = {  # taichi/lang/matrix_ops.py's preconditions of each
        "sum": (mu.assert_tensor,), "norm_sqr": (mu.assert_tensor,),
        "norm": (mu.arg_at(0, mu.assert_tensor),), "norm_inv": (mu.arg_at(0, mu.assert_tensor),),
        "normalized": (mu.arg_at(0, mu.assert_vector()),),
        "dot": (mu.arg_at(0, mu.assert_vector("lhs for dot is not a vector")),
                mu.arg_at(1, mu.assert_vector("rhs for dot is not a vector"))),
        "cross": (mu.arg_at(0, mu.assert_vector("lhs for cross is not a vector")),
                  mu.arg_at(1, mu.assert_vector("rhs for cross is not a vector")),
                  mu.same_shapes, mu.arg_at(0, mu.dim_lt(0, 4))),
        "max": (mu.assert_tensor,), "min": (mu.assert_tensor,)}
    fast = {"sum": sum_, "norm_sqr": norm_sqr, "norm": norm, "norm_inv": norm_inv,
            "normalized": normalized, "dot": dot, "cross": cross,
            "max": lambda mat: reduce(mat, ops_mod.max_impl),
            "min": lambda mat: reduce(mat, ops_mod.min_impl)}

    def either_of(name):
        taichis, mine = getattr(matrix_ops, name), fast[name]

        @functools.wraps(taichis)
        @mu.preconditions(*checks[name])
        def either(*args, **kwargs):
            if not impl.inside_kernel():
                return taichis(*args, **kwargs)
            # each argument copied to a local, as the front end passes a function's
            # (ast_transformer.build_FunctionDef): evaluated once, read from there
            return mine(*map(impl.expr_init_func, args),
                        **{k: impl.expr_init_func(v) for k, v in kwargs.items()})
        return either

    for n in names:
        setattr(matrix_ops, n, either_of(n))
    matrix_ops._takifx = True


_lighter_matrix_ops()


def _lighter_func_decorator() -> None:
    """Make Taichi 1.7's `ti.func` decorator cheaper: to tell whether a function is
    defined in a class body (`data_oriented`), it read the source line of the
    decorating frame with `inspect.getframeinfo` (~0.04 ms: it checks the file on disk
    each time), 149 times a pbd_basic build (~6 ms). The same line comes from
    `linecache` (~1 us), and the same patterns decide. Only where the Taichi internals
    are the ones this was measured on."""
    import linecache

    from taichi.lang import kernel_impl

    patterns = getattr(kernel_impl, "_KERNEL_CLASS_STACKFRAME_STMT_RES", None)
    if not PATCHED or patterns is None or getattr(kernel_impl._inside_class, "_takifx", False):
        return

    def inside_class(level_of_class_stackframe):
        try:
            frame = sys._getframe(level_of_class_stackframe)
        except ValueError:
            return False
        line = linecache.getline(frame.f_code.co_filename, frame.f_lineno).strip()
        return any(p.match(line) for p in patterns)

    inside_class._takifx = True
    kernel_impl._inside_class = inside_class


_lighter_func_decorator()


class Launcher:
    """`kernel(*args)` for a @ti.kernel whose arguments are all i32 or f32 scalars and
    which returns nothing, launched without Taichi 1.7's Python argument machinery after
    its first call: 4.7 µs instead of 27 for four arguments (1.5 instead of 14 for none),
    the same compiled kernel, the same launch. A frame launches a stage kernel per stage,
    iteration and substep: ~140 launches a frame for a granular scene of 16 substeps.

    The first call goes through Taichi (it compiles, or loads from the offline cache);
    the later ones set the arguments on a launch context and launch the compiled kernel
    data the first call left. Anything else (another Taichi, a kernel that prints, other
    argument types) always takes Taichi's path. A re-init drops every direct launch (its
    kernel data dies with the program, and what it holds is freed now, not when the
    garbage collector finds the old Simulation's cycles: a live preview's rebuilds grew
    ~10 MB each without it); a Simulation refuses to run after one (`generation`)."""

    def __init__(self, kernel):
        self.kernel = kernel
        self._go = None
        _launchers.add(self)

    def __call__(self, *args):
        if self._go:
            return self._go(args)
        out = self.kernel(*args)
        if self._go is None:
            self._go = _fast_launch(self.kernel, args) or False
        return out


_launchers: "weakref.WeakSet[Launcher]" = weakref.WeakSet()


def _fast_launch(kernel, args) -> "Callable | None":
    """The direct launch of `kernel` (compiled by a call with `args`), or None."""
    from taichi.lang import impl
    from taichi.types import primitive_types

    prim = getattr(kernel, "_primal", None)
    if not PATCHED or prim is None or prim.return_type is not None \
            or getattr(prim, "has_print", True) or prim.runtime.target_tape is not None:
        return None
    setters = []
    for a in prim.arguments:
        t = id(a.annotation)
        if t == id(primitive_types.i32):
            setters.append("set_arg_int")
        elif t == id(primitive_types.f32):
            setters.append("set_arg_float")
        else:
            return None
    try:
        t_kernel = prim.compiled_kernels[prim.ensure_compiled(*args)]
        prog = impl.get_runtime().prog
        data = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
    except Exception:  # internals other than 1.7's: Taichi's own path
        return None
    launch, make = prog.launch_kernel, t_kernel.make_launch_context
    context = type(make())
    sets = [((i,), getattr(context, s), int if s == "set_arg_int" else float)
            for i, s in enumerate(setters)]

    def go(values):
        if len(values) != len(sets):
            raise TypeError(f"{prim.func.__name__} takes {len(sets)} arguments, "
                            f"not {len(values)}")
        ctx = make()
        for (i, put, cast), v in zip(sets, values):
            put(ctx, i, cast(v))
        launch(data, ctx)
    return go


class Scalar:
    """A 0-d field read (`get()`) and written (`set(v)`) from Python scope as
    `field[None]` is, through the same host accessor without Taichi 1.7's per-access
    Python checks after the first: ~3 µs instead of 6-11 (a frame reads and writes ~13 of
    an emitter's counters). Set up on first use (the first access materialises Taichi's
    pending fields, as field[None] does); anything else than the Taichi this was
    measured on keeps `field[None]`."""

    def __init__(self, field):
        self.field = field

    def get(self):
        v = self.field[None]
        self._settle()
        return v

    def set(self, v) -> None:
        self.field[None] = v
        self._settle()

    def _settle(self) -> None:
        """After the first access: get and set become the host accessor's own read and
        write, or stay field[None] for good where that is not possible."""
        self.get, self.set = self._direct() or (lambda: self.field[None], self._put)

    def _put(self, v) -> None:
        self.field[None] = v

    def _direct(self):
        """(read, write) through the host accessor, or None."""
        from taichi._lib import core

        if not PATCHED or self.field.shape != ():
            return None
        try:
            snode, key = self.field._snode.ptr, (0,) * core.get_max_num_indices()
            dtype = snode.data_type()
        except Exception:
            return None
        if core.is_real(dtype):
            read, write = snode.read_float, snode.write_float
        elif core.is_signed(dtype):
            read, write = snode.read_int, snode.write_int
        else:
            read, write = snode.read_uint, snode.write_uint
        return (lambda: read(key)), (lambda v: write(key, v))


_BY_NAME = {"cuda": "cuda", "vulkan": "vulkan", "metal": "metal", "opengl": "opengl",
            "x64": "x64", "arm64": "arm64", "cpu": "cpu"}
_state: dict = {"key": None, "arch": None, "generation": 0}


@contextlib.contextmanager
def _captured_fd2(capture: bool):
    """Send file descriptor 2 (where Taichi's C++ logger writes) to a temporary file;
    yields a list that holds its text afterwards."""
    text: list[str] = []
    if not capture:
        yield text
        return
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        try:
            os.dup2(sink.fileno(), 2)
            yield text
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text.append(sink.read().decode("utf-8", "replace"))


# Device names of software implementations of Vulkan/OpenGL (Mesa's lavapipe/llvmpipe,
# softpipe; Google's SwiftShader): correct, and slower than Taichi's CPU backend
SOFTWARE_DEVICES = ("llvmpipe", "lavapipe", "softpipe", "swiftshader")


def device() -> str:
    """The device the current program runs on, as its driver names it ("" where Taichi
    did not say: the CPU backends, CUDA)."""
    return _state.get("device", "")


def software_device() -> bool:
    """Is the current program's GPU backend a software driver (lavapipe, SwiftShader)?"""
    return any(n in device().lower() for n in SOFTWARE_DEVICES)


GPU_BACKENDS = ("cuda", "vulkan", "metal", "opengl")


def probe(arch: str, timeout: float = 30.0) -> dict:
    """What asking for `arch` gives on this machine, tried in a process of its own (a
    missing backend may abort or hang the process that probes it): {"runs": the backend
    that ran ("" if none), "device": its device name, "software": a software driver,
    "problem": why not, ""}."""
    import json
    import subprocess

    code = ("import json; from takifx.runtime import backend; a = backend.init(%r); "
            "print(json.dumps({'runs': a, 'device': backend.device(), "
            "'software': backend.software_device()}))" % arch)
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"runs": "", "device": "", "software": False,
                "problem": f"no answer within {timeout:.0f} s"}
    lines = r.stdout.strip().splitlines()
    if r.returncode != 0 or not lines:
        last = f"its probe crashed (signal {-r.returncode})" if r.returncode < 0 else \
            (r.stderr.strip().splitlines() or [f"exit {r.returncode}"])[-1]
        return {"runs": "", "device": "", "software": False, "problem": last[:200]}
    got = json.loads(lines[-1])
    if asks_for_gpu(arch) and got["runs"] in CPU_ARCHES:
        return {**got, "runs": "", "problem": "not available (falls back to the CPU)"}
    return {**got, "problem": ""}


def _device_from_log(text: str) -> str:
    import re

    m = re.search(r'Vulkan Device "([^"]+)"', text) or re.search(r"Found Vulkan Device \d+ \((.+)\)", text)
    return m.group(1) if m else ""


# The SPIR-V backends (Taichi's gfx runtime)
GFX_ARCHES = ("vulkan", "metal", "opengl", "gles")


def on_gfx() -> bool:
    """Does the current program run on a SPIR-V backend (Vulkan, Metal, OpenGL)?"""
    return _state["arch"] in GFX_ARCHES


def scalar_field(dtype) -> "ti.Field":
    """A 0-d field of `dtype`. On the SPIR-V backends Taichi 1.7 packs root fields with no
    alignment padding and finds an element from its byte offset with a right shift: a
    64-bit field at an offset of 4 mod 8 is read and written one slot low, over the last
    element of the field placed before it (taichi-dev/taichi#8803; seen here as a PBD
    overlap sum written over a nan_count). There a 64-bit field gets a tree of its own,
    at offset 0. Checked on Taichi 1.7.4."""
    if on_gfx() and dtype in (ti.i64, ti.u64, ti.f64):
        builder = ti.FieldsBuilder()
        f = ti.field(dtype)
        builder.place(f)
        builder.finalize()
        return f
    return ti.field(dtype, ())


def threads() -> int:
    """The CPU threads the current program runs its parallel loops on."""
    return ti.lang.impl.current_cfg().cpu_max_num_threads


# Taichi's offline cache evicts its least recently used quarter past 100 MB by default;
# the test suite's kernels alone are ~90 MB (granular contacts are large), so every run
# would compile some again
OFFLINE_CACHE_BYTES = 1 << 30


CPU_ARCHES = ("cpu", "x64", "arm64")  # the --arch values of Taichi's CPU backends


def asks_for_gpu(arch: str) -> bool:
    """Does the --arch value `arch` ask for a GPU backend (gpu, cuda, vulkan, ...)?"""
    return arch not in CPU_ARCHES


def on_cpu() -> bool:
    """Does the current program run on the CPU (x64, arm64)?"""
    return _state["arch"] in ("x64", "arm64")


def generation() -> int:
    return _state["generation"]


def default_arch() -> str:
    """The arch a Simulation takes when given none: TAKIFX_ARCH, else "cpu" (the CLI's
    --arch reads the same variable)."""
    return os.environ.get("TAKIFX_ARCH") or "cpu"


def init(arch: str = "cpu", cpu_threads: int | None = None) -> str:
    """Initialise Taichi (once per settings; again where `restart_at_next_init` asked);
    returns the backend that actually runs."""
    key = (arch, cpu_threads)
    if _state["key"] == key:
        if _state.get("pending"):
            restart()
        return _state["arch"]
    return _init(arch, cpu_threads)


def restart_at_next_init() -> None:
    """restart() when the next Simulation initialises Taichi, not now (the test suite's
    fresh program for each test that builds one: one that builds none, 44 of ~350,
    pays no restart, ~0.12 s each)."""
    _state["pending"] = True


_users: "weakref.WeakSet" = weakref.WeakSet()


def register(user: object) -> None:
    """`user` (a Simulation) holds fields of the current generation."""
    _users.add(user)
    _state["used"] = True


def fresh() -> bool:
    """Has no field been made (by a Simulation or anyone) since Taichi was
    (re-)initialised? Then the next Simulation's fields get the SNode ids a new process
    would give them, and its kernels come from the offline cache when they were compiled
    before. (A field made outside a Simulation, as a test's own, shifts the ids too.)"""
    return not _state.get("used") and not (_state["key"] and ti.lang.impl.get_runtime().global_vars)


def sole_user(user: object) -> bool:
    """True if no other live object holds fields of the current generation, so that a
    restart() frees memory without invalidating anyone else."""
    if len(_users) > 1:
        gc.collect()  # Simulations that are gone but wait in reference cycles
    return all(u is user for u in _users)


def restart() -> None:
    """Re-initialise Taichi with the same settings: frees every field, SNode tree and
    compiled kernel of the old program (Taichi frees compiled kernels only with their
    program). Unchanged kernels compile again from the offline cache."""
    arch, cpu_threads = _state["key"]
    # ti.reset() carries every Kernel object ever made into the new program (so that
    # module-level kernels keep working); our stage kernels are closures over fields
    # that die with the old program: drop them, or each rebuild would keep its kernels
    # (~1 MB). Module-level ones (the mesh bake's) are kept, as Taichi's own.
    rt = ti.lang.impl.get_runtime()
    rt.kernels[:] = [k for k in rt.kernels if _module_level(k)
                     or not getattr(k.func, "__module__", "").startswith("takifx.")]
    _init(arch, cpu_threads)
    # The kept (Taichi's own) kernels map template arguments, fields included, to their
    # compiled instances; reset() dropped the instances but not the map, which would
    # keep every field that was ever read back with to_numpy alive.
    for k in ti.lang.impl.get_runtime().kernels:
        mapper = getattr(k, "mapper", None)
        if mapper is not None:
            mapper.mapping.clear()


def _module_level(kernel) -> bool:
    """Is this Taichi Kernel a module's global (@ti.kernel at module level)?"""
    func = getattr(kernel, "func", None)
    glob = getattr(sys.modules.get(getattr(func, "__module__", "")), getattr(func, "__name__", ""), None)
    return getattr(glob, "_primal", None) is kernel


def _init(arch: str, cpu_threads: int | None) -> str:
    key = (arch, cpu_threads)
    if arch == "gpu":
        want = [ti.cuda, ti.vulkan, ti.metal]
    elif arch in _BY_NAME:
        want = getattr(ti, _BY_NAME[arch])
    else:
        raise ValueError(f"unknown arch {arch!r}: use cpu, gpu or one of {', '.join(_BY_NAME)}")
    if _state["key"] is not None:
        for launcher in list(_launchers):
            launcher._go = None
        ti.reset()
    kw = {"cpu_max_num_threads": cpu_threads} if cpu_threads else {}
    # ti.init prints its arch (stdout) and, where a backend is missing, raw C++ warnings
    # (fd 2): takifx says what happened in one line instead.
    # (where a GPU backend is asked for, Taichi's trace log during ti.init names the
    # device it picked: read from the captured text, then its level back to warn)
    gpu = asks_for_gpu(arch)
    if gpu:
        kw["log_level"] = ti.TRACE
    with contextlib.redirect_stdout(io.StringIO()), _captured_fd2(gpu) as log_text:
        try:
            ti.init(arch=want, offline_cache=True, default_fp=ti.f32, default_ip=ti.i32,
                    unrolling_limit=0,  # expressions unroll by design (modules/_expr.py)
                    offline_cache_max_size_of_files=OFFLINE_CACHE_BYTES, **kw)
        finally:
            if gpu:
                ti.set_logging_level(os.environ.get("TI_LOG_LEVEL", "warn"))
    actual = ti.lang.impl.current_cfg().arch.name
    on_gpu = actual not in CPU_ARCHES
    _state["device"] = _device_from_log("".join(log_text)) if on_gpu else ""
    if gpu and not on_gpu:
        what = "no GPU backend (CUDA, Vulkan, Metal) is" if arch == "gpu" else f"{arch} is not"
        log.warning("takifx: %s available on this machine; running on the CPU (%s)", what,
                    actual)
    elif software_device():
        say_software(actual, device())
    _state.update(key=key, arch=actual, generation=_state["generation"] + 1, used=False,
                  pending=False)
    _users.clear()
    return actual


_said_software: set = set()  # the backends whose software driver was named (once)


def say_software(arch: str, name: str) -> None:
    """Warn, once a process per backend, that `arch` runs on a software driver."""
    if arch in _said_software:
        return
    _said_software.add(arch)
    api = {"vulkan": "Vulkan", "opengl": "OpenGL", "gles": "OpenGL ES"}.get(arch, arch)
    if arch == "vulkan" and "llvmpipe" in name:
        name = f"lavapipe: {name}"
    log.warning("takifx: software %s (%s): slower than --arch cpu", api, name)
