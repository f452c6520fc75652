"""The JAX process settings wavjax relies on, each switched on explicitly, and compile time from JAX's own events.

Importing wavjax changes no JAX setting. Applications (the CLI, the test suite,
benchmarks, experiment scripts) call ``enable_x64`` before solving in float64
and may call ``enable_compilation_cache`` so that a second run does not compile
again. ``CompileClock`` measures the wall time JAX spends tracing, lowering and
compiling any jitted function (or reading it from the persistent cache) from
the spans JAX reports through ``jax.monitoring``.

JAX's persistent cache is keyed by the lowered program, so a new process still traces and lowers every kernel
shape before it can find the compiled one (the Cabin's first surface shot: 167 shapes, 18 of its 104 CPU s).
``enable_executable_cache`` keeps the lowered programs on disk, keyed by what the kernel is called with
(``ExecutableCache``): a new process loads them without tracing or lowering the kernels.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
import types
import warnings
from pathlib import Path

import jax
import jax.monitoring
import numpy as np

__all__ = [
    "enable_x64", "x64_enabled", "require_x64", "X64Error", "enable_compilation_cache", "CompileClock",
    "ExecutableCache", "enable_executable_cache", "disable_executable_cache", "executable_cache",
]  # fmt: skip

# jax._src.dispatch's event names: a jit is traced, lowered to MLIR, then compiled (or read from the cache).
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


class X64Error(ValueError):
    """float64 was asked for while JAX's 64-bit mode is off."""


def enable_x64() -> None:
    """Switch JAX's 64-bit mode on for the process (before any array is built), so that float64 solves run."""
    jax.config.update("jax_enable_x64", True)


def x64_enabled() -> bool:
    return bool(jax.config.jax_enable_x64)


def require_x64(what: str) -> None:
    """Raise ``X64Error`` naming ``what`` unless JAX's 64-bit mode is on."""
    if not x64_enabled():
        raise X64Error(
            f"{what}: float64 needs JAX's 64-bit mode, which is off; call wavjax.enable_x64() at start-up "
            "(or set JAX_ENABLE_X64=1)"
        )


CACHE_OFF = ("off", "0", "none", "false")


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Persist compiled kernels on disk (default ``$WAVJAX_JAX_CACHE`` or ~/.cache/wavjax/jax).

    ``WAVJAX_JAX_CACHE=off`` (or ``0``/``none``) keeps the cache off whatever the caller asks (the test suite
    sets it, so that no run depends on what an earlier one left on disk).
    Returns the folder, or None where the cache is off or cannot be created (a read-only home: runs go on
    without the cache).
    """
    setting = os.environ.get("WAVJAX_JAX_CACHE", "")
    if setting.strip().lower() in CACHE_OFF:
        return None
    default = Path.home() / ".cache" / "wavjax" / "jax"
    folder = Path(path or setting or default)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


class CompileClock:
    """Seconds JAX spent compiling inside a ``with`` block: the union of its trace / lower / compile spans.

    Spans nest (a jit traced inside another one's trace), so their union is taken, not their sum.
    """

    def __init__(self):
        self._spans: list[tuple[float, float]] = []

    def _listen(self, event: str, start_time: float, end_time: float, **_) -> None:
        if event in COMPILE_EVENTS:
            self._spans.append((start_time, end_time))

    def __enter__(self) -> CompileClock:
        jax.monitoring.register_event_time_span_listener(self._listen)
        return self

    def __exit__(self, *exc) -> None:
        jax.monitoring.unregister_event_time_span_listener(self._listen)

    @property
    def count(self) -> int:
        """Compile events seen (each stage of each compilation counts once)."""
        return len(self._spans)

    @property
    def seconds(self) -> float:
        total, end = 0.0, -float("inf")
        for s, e in sorted(self._spans):
            if e > end:
                total += e - max(s, end)
                end = e
        return total


# Values that lowering reads besides the kernel's arguments: part of every executable's key.
_CONFIG_KEYS = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_numpy_rank_promotion",
    "jax_numpy_dtype_promotion",
)
_GLOBAL_TYPES = (bool, int, float, complex, str, bytes, tuple, frozenset, type(None), np.generic, np.ndarray)


def _source_digest(package: str = "wavjax") -> str:
    """sha256 over every .py file of the package (its name and bytes): any edit of the code makes new keys."""
    root = Path(sys.modules[package].__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _globals_digest(package: str = "wavjax") -> str:
    """sha256 over the module-level constants (numbers, strings, tuples, arrays) of the package's loaded modules:
    a kernel that reads one while it is traced (``ray.B_EPS``) bakes it in, so a value set at run time (a test,
    a benchmark's switch) makes other keys rather than reusing an executable traced with another value."""
    h = hashlib.sha256()
    for name in sorted(m for m in sys.modules if m == package or m.startswith(package + ".")):
        mod = sys.modules[name]
        if not isinstance(mod, types.ModuleType):
            continue
        for k, v in sorted(vars(mod).items()):
            if k.startswith("__") or not isinstance(v, _GLOBAL_TYPES):
                continue
            h.update(f"{name}.{k}=".encode())
            h.update(v.tobytes() + repr((v.dtype, v.shape)).encode() if isinstance(v, np.ndarray) else repr(v).encode())
    return h.hexdigest()


class ExecutableCache:
    """Lowered kernels on disk, one file per (kernel, static arguments, argument shapes and dtypes, device).

    ``get(fn, name, args, device)`` returns a jitted function computing ``fn`` (a jitted function of positional
    arrays, its static arguments bound) for ``args``' shapes and dtypes, and placed on ``device``: the kernel's
    program as ``jax.export`` lowered it, from memory, else from the file, else traced and lowered now and
    written (atomically). The returned function calls that stored program: a new process neither traces nor
    lowers the kernel, only the few-line wrapper around it, whose executable comes from the persistent
    compilation cache (``enable_compilation_cache``; compiled once per machine, since the wrapper is a new
    program for XLA). The file's key also holds the JAX / jaxlib versions, the device's platform and kind, the
    JAX settings lowering reads (``_CONFIG_KEYS``), XLA_FLAGS, a digest of the wavjax sources and one of their
    module-level constants (``_globals_digest``): a program is reused only where tracing would have made the
    same one. A file that cannot be read back is warned about and lowered again.

    Why not the compiled executables themselves: jaxlib 0.10.2's CPU client serialises an executable that it
    loaded from the persistent cache into bytes that do not run (``NOT_FOUND: Function ... not found``), and
    ``Exported.serialize`` needs the ``flatbuffers`` package, which this environment lacks; the Exported object
    is pickled instead (its fields are plain data, less the VJP builder, which a forward call never uses).
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._memory: dict = {}
        self._source = _source_digest()
        self.loaded = self.exported = 0

    def _key(self, name: str, sig: tuple, device) -> str:
        parts = (
            name, sig, device.platform, getattr(device, "device_kind", ""), device.id, jax.__version__,
            _jaxlib_version(), os.environ.get("XLA_FLAGS", ""),
            tuple(repr(getattr(jax.config, k, None)) for k in _CONFIG_KEYS), self._source, _globals_digest(),
        )  # fmt: skip
        return hashlib.sha256(repr(parts).encode()).hexdigest()

    def get(self, fn, name: str, args, device):
        sig = tuple((np.shape(a), np.result_type(a).str) for a in args)
        got = self._memory.get((fn, sig))
        if got is not None:
            return got
        import dataclasses

        from jax.sharding import SingleDeviceSharding

        path = self.folder / f"{self._key(name, sig, device)}.exported"
        exp = None
        if path.exists():
            try:
                exp = pickle.loads(path.read_bytes())
                self.loaded += 1
            except Exception as exc:  # noqa: BLE001 (any unreadable entry is lowered again)
                warnings.warn(f"executable cache: {path} unreadable ({exc!r}); lowering {name} again", stacklevel=2)
        if exp is None:
            exp = jax.export.export(fn)(*args)
            self.exported += 1
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            try:
                tmp.write_bytes(pickle.dumps(dataclasses.replace(exp, _get_vjp=None)))
                os.replace(tmp, path)
            except OSError:  # a read-only or full disk: the run goes on with the program in memory
                tmp.unlink(missing_ok=True)
        place = SingleDeviceSharding(device)
        got = jax.jit(exp.call, in_shardings=place, out_shardings=place)
        self._memory[(fn, sig)] = got
        return got


def _jaxlib_version() -> str:
    try:
        import jaxlib

        return jaxlib.__version__
    except (ImportError, AttributeError):
        return ""


_executables: list[ExecutableCache | None] = [None]


def enable_executable_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Keep lowered kernels on disk (``ExecutableCache``; default ``$WAVJAX_JAX_CACHE``/executables or
    ~/.cache/wavjax/executables), so that a new process runs them without tracing or lowering them.
    ``WAVJAX_JAX_CACHE=off`` keeps it off, as for ``enable_compilation_cache``; ``disable_executable_cache``
    switches it off again. Returns the folder, or None where it is off or cannot be made."""
    setting = os.environ.get("WAVJAX_JAX_CACHE", "")
    if setting.strip().lower() in CACHE_OFF:
        _executables[0] = None
        return None
    default = Path(setting) / "executables" if setting else Path.home() / ".cache" / "wavjax" / "executables"
    try:
        _executables[0] = ExecutableCache(path or default)
    except OSError:
        _executables[0] = None
        return None
    return _executables[0].folder


def disable_executable_cache() -> None:
    _executables[0] = None


def executable_cache() -> ExecutableCache | None:
    """The process's executable cache (``enable_executable_cache``), or None where it is off."""
    return _executables[0]
