"""Taichi initialisation: one place that calls ti.init (never at import time).

`arch`: "cpu", "gpu" (CUDA, Vulkan or Metal; CPU with one warning where none works —
never ti.gpu, which can segfault probing OpenGL on a machine without a GPU), or a
Taichi backend name ("cuda", "vulkan", "metal", "x64", "arm64"). Re-initialising with
other settings invalidates every field made before (Taichi's rule), so a Simulation
remembers the generation it was built in and refuses to run after a re-init.
"""

from __future__ import annotations

import contextlib
import gc
import io
import logging
import os
import sys
import weakref

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")  # keep stdout clean (schema)
os.environ.setdefault("TI_LOG_LEVEL", "warn")

import taichi as ti  # noqa: E402

log = logging.getLogger("takifx")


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
    Only where the Taichi internals are the ones this was measured on (1.7)."""
    from taichi.lang import kernel_impl
    from taichi.lang.ast import ast_transformer_utils as atu

    context = getattr(atu, "ASTTransformerContext", None)
    if ti.__version__[:2] != (1, 7) or context is None or getattr(context, "_takifx", False) \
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

    kernel_impl.getsourcelines = remembered
    context.get_pos_info = get_pos_info
    context._takifx = True


_lighter_frontend()

_BY_NAME = {"cuda": "cuda", "vulkan": "vulkan", "metal": "metal", "opengl": "opengl",
            "x64": "x64", "arm64": "arm64", "cpu": "cpu"}
_state: dict = {"key": None, "arch": None, "generation": 0}


@contextlib.contextmanager
def _quiet_fd2(quiet: bool):
    """Send file descriptor 2 (where Taichi's C++ logger writes) to /dev/null."""
    if not quiet:
        yield
        return
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def generation() -> int:
    return _state["generation"]


def init(arch: str = "cpu", cpu_threads: int | None = None) -> str:
    """Initialise Taichi (once per settings); returns the backend that actually runs."""
    key = (arch, cpu_threads)
    if _state["key"] == key:
        return _state["arch"]
    return _init(arch, cpu_threads)


_users: "weakref.WeakSet" = weakref.WeakSet()


def register(user: object) -> None:
    """`user` (a Simulation) holds fields of the current generation."""
    _users.add(user)
    _state["used"] = True


def fresh() -> bool:
    """Has no Simulation been built since Taichi was (re-)initialised? Then the next
    one's fields get the SNode tree ids a new process would give them, and its kernels
    come from the offline cache when they were compiled before."""
    return not _state.get("used")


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
        ti.reset()
    kw = {"cpu_max_num_threads": cpu_threads} if cpu_threads else {}
    # ti.init prints its arch (stdout) and, where a backend is missing, raw C++ warnings
    # (fd 2): takifx says what happened in one line instead.
    with contextlib.redirect_stdout(io.StringIO()), _quiet_fd2(arch != "cpu"):
        ti.init(arch=want, offline_cache=True, default_fp=ti.f32, default_ip=ti.i32,
                unrolling_limit=0, **kw)  # expressions unroll by design (modules/_expr.py)
    actual = ti.lang.impl.current_cfg().arch.name
    if arch not in ("cpu", "x64", "arm64") and actual in ("x64", "arm64"):
        what = "no GPU backend (CUDA, Vulkan, Metal) is" if arch == "gpu" else f"{arch} is not"
        log.warning("takifx: %s available on this machine; running on the CPU (%s)", what,
                    actual)
    _state.update(key=key, arch=actual, generation=_state["generation"] + 1, used=False)
    _users.clear()
    return actual
