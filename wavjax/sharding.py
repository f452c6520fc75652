"""Link batches sharded over the local JAX devices: the one place that decides mesh, padding and placement.

Every kernel batch is a set of independent links along its leading axis, so a batch is split into one
contiguous block of links per device (``shard_map`` over a 1-D mesh named ``links``): each device runs
the unchanged kernel on its block, with no collective. The leading axis is padded with zeros to a
multiple of the device count; a zero ``valid`` mask (or zero weights) makes padded lanes contribute
nothing, and they are sliced off the outputs. On one device ``call`` is the plain jitted call.

Under ``jax.distributed`` (several processes, see wavjax/distributed.py) the mesh spans every process's
devices. Each process holds the whole host-side hierarchy (replicated: every process runs the same
deterministic driver, so no hierarchy is ever sent between hosts); each places only its own devices'
blocks of a batch, and the outputs are all-gathered so that every process sees the whole result.

    out = sharding.call(kernels.transport_blocks, rec, emi, m_emi, full, V_q, valid, k=3, q=4)
"""

from __future__ import annotations

import contextlib
import functools

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["AXIS", "call", "devices", "local_rows", "limit", "sharded"]

AXIS = "links"
_limit: list[int | None] = [None]  # devices cap set by ``limit`` (benchmarks, tests)


def devices() -> int:
    """Number of devices a link batch is sharded over (those of every process under jax.distributed)."""
    n = jax.device_count()
    return n if _limit[0] is None else min(n, _limit[0])


@contextlib.contextmanager
def limit(n: int):
    """Shard over at most n devices inside the block (n=1: plain calls)."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"sharding.limit: n must be a positive int, got {n!r}")
    old, _limit[0] = _limit[0], n
    try:
        yield
    finally:
        _limit[0] = old


def local_rows(rows: int, n: int | None = None) -> int:
    """Rows of one device's block of a batch of ``rows`` links (after padding to a multiple of n)."""
    n = devices() if n is None else n
    return -(-rows // n)


@functools.cache
def _mesh(n: int) -> Mesh:
    return Mesh(np.asarray(jax.devices()[:n]), (AXIS,))


@functools.cache
def _sharded(kernel, n: int, static: tuple, gather: bool = False, absent: tuple = (), n_args: int = 0):
    """jit(shard_map(kernel)) over n devices, every argument split along its leading axis; the outputs
    too, or all-gathered (replicated on every device) with ``gather``. ``absent``: positions of optional
    arguments passed as None (not sharded, given back to the kernel as None)."""
    kw = dict(static)
    spec = PartitionSpec(AXIS)

    def body(*a):
        if absent:
            it = iter(a)
            a = [None if i in absent else next(it) for i in range(n_args)]
        out = kernel(*a, **kw)
        return jax.tree.map(lambda o: jax.lax.all_gather(o, AXIS, tiled=True), out) if gather else out

    # check_vma off: the kernels' own lax.cond guards return unsharded zeros beside sharded values
    out_spec = PartitionSpec() if gather else spec
    return jax.jit(jax.shard_map(body, mesh=_mesh(n), in_specs=spec, out_specs=out_spec, check_vma=False))


def sharded(kernel, n: int, **static):
    """The kernel as ``call`` runs it split over n devices, also for n = 1 (to measure the split's overhead)."""
    return _sharded(kernel, n, tuple(sorted(static.items())))


def _pad(a, rows: int):
    a = np.asarray(a)
    if a.shape[0] == rows:
        return a
    out = np.zeros((rows,) + a.shape[1:], a.dtype)  # zeros: valid=False, weights 0 in padded lanes
    out[: a.shape[0]] = a
    return out


def _place_global(a: np.ndarray, place: NamedSharding):
    return jax.make_array_from_callback(a.shape, place, lambda idx: a[idx])


def call(kernel, *args, n: int | None = None, **static):
    """kernel(*args, **static) with the leading (link) axis of every argument sharded over n devices.

    args: arrays with the same leading length L (the link axis); static: the kernel's static arguments.
    n: devices to use (default ``devices()``). Returns the kernel's outputs, each with leading length L.
    """
    n = devices() if n is None else n
    if not 1 <= n <= jax.device_count():
        raise ValueError(f"sharding.call: n must be in 1..{jax.device_count()} (devices), got {n}")
    multi = jax.process_count() > 1
    if multi and n != jax.device_count():
        raise ValueError(f"sharding.call: under jax.distributed n must be every device ({jax.device_count()}), got {n}")
    if n == 1 and not multi:
        return kernel(*args, **static)
    absent = tuple(i for i, a in enumerate(args) if a is None)  # optional kernel arguments left out
    n_args = len(args)
    args = [a for a in args if a is not None]
    L = {np.shape(a)[0] if np.ndim(a) else None for a in args}
    if len(L) != 1 or None in L:
        shapes = [np.shape(a) for a in args]
        raise ValueError(f"sharding.call({kernel.__name__}): arguments need one leading link axis, got {shapes}")
    (L,) = L
    rows = n * local_rows(L, n)
    place = NamedSharding(_mesh(n), PartitionSpec(AXIS))
    if multi:  # every process holds the whole batch and places its own devices' blocks
        placed = [_place_global(_pad(a, rows), place) for a in args]
    else:
        placed = [jax.device_put(_pad(a, rows), place) for a in args]
    out = _sharded(kernel, n, tuple(sorted(static.items())), multi, absent, n_args)(*placed)
    return out if rows == L else jax.tree.map(lambda o: o[:L], out)
