"""Link batches split over the JAX devices: the one place that decides blocks, padding and placement.

Every kernel batch is a set of independent links along its leading axis. It is computed in **blocks** of
``block_rows(rows)`` links, a size that depends on the batch alone, never on the device count: the blocks
are dealt out in contiguous runs, one run per device, and each device maps the unchanged kernel over its
run (``lax.map``) in the same single-device program. Every real link is therefore computed by the same
compiled block, at the same position in it, on 1, 2, 3 or 4 devices, and the results are identical bit
for bit (one call on a whole batch of another size is not: XLA's CPU matmuls and fusions round
differently for different shapes). The leading axis is padded with zeros to devices x blocks per device x
block rows; a zero ``valid`` mask (or zero weights) makes padded lanes contribute nothing, and they are
sliced off the outputs. On one device a batch of one block is the plain jitted call.

Two entry points: ``call`` for a host-side batch (numpy in, numpy out), and ``per_link`` inside a jitted
computation (the frozen transport's matvec: each device multiplies its links' blocks, the products are
all-gathered, and the scatter into receivers runs replicated in one fixed order).

Under ``jax.distributed`` (several processes, see wavjax/distributed.py) ``call`` deals the runs over
every process's devices. Each process holds the whole host-side hierarchy (replicated: every process runs
the same deterministic driver, so no hierarchy is ever sent between hosts); each computes only its own
devices' runs of a batch, and the outputs are all-gathered so that every process sees the whole result.
``per_link`` runs inside one jitted solve whose arrays are process-local, so it spans the local devices.

    out = sharding.call(kernels.transport_blocks, rec, emi, m_emi, full, V_q, valid, k=3, q=4)
"""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

__all__ = [
    "AXIS", "BLOCK", "block_rows", "call", "devices", "layout", "limit", "local_devices", "local_rows", "per_link"
]  # fmt: skip

AXIS = "links"
# Links per block: large enough that a block's matmuls run at full speed and the per-block loop costs
# nothing, small enough that batches of a few thousand links fill four devices.
BLOCK = 256
MATVEC_BLOCK = 2048  # links per block of the frozen matvec's products (a few flops per link: larger blocks)
_limit: list[int | None] = [None]  # devices cap set by ``limit`` (benchmarks, tests)


def devices() -> int:
    """Number of devices a link batch is sharded over (those of every process under jax.distributed)."""
    n = jax.device_count()
    return n if _limit[0] is None else min(n, _limit[0])


def local_devices() -> int:
    """Devices ``per_link`` splits over (this process's, within ``limit``)."""
    n = jax.local_device_count()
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


def block_rows(rows: int, block: int | None = None) -> int:
    """Rows of one block of a batch of ``rows`` links: min(rows, block (default BLOCK)), whatever the device count."""
    block = BLOCK if block is None else block
    if rows < 1:
        raise ValueError(f"sharding.block_rows: rows must be positive, got {rows}")
    return min(int(rows), int(block))


def layout(rows: int, n: int, block: int | None = None) -> tuple[int, int, int]:
    """(block rows B, blocks per device, padded rows = n * blocks per device * B) of a batch on n devices."""
    B = block_rows(rows, block)
    blocks = -(-rows // B)
    per = -(-blocks // n)
    return B, per, n * per * B


def local_rows(rows: int, n: int | None = None, block: int | None = None) -> int:
    """Rows of one device's run of blocks of a batch of ``rows`` links."""
    n = devices() if n is None else n
    B, per, _ = layout(rows, n, block)
    return per * B


@functools.cache
def _mesh(n: int, local: bool = False) -> Mesh:
    return Mesh(np.asarray((jax.local_devices() if local else jax.devices())[:n]), (AXIS,))


def _blocked(kernel, per: int, B: int, kw: dict, absent: tuple = (), n_args: int = 0):
    """The kernel mapped over ``per`` blocks of B rows of its arguments (one block: the kernel itself)."""

    def run(*a):
        if absent:
            it = iter(a)
            a = [None if i in absent else next(it) for i in range(n_args)]
        return kernel(*a, **kw)

    if per == 1:
        return run

    def mapped(*a):
        split = [x.reshape((per, B) + x.shape[1:]) for x in a]
        out = jax.lax.map(lambda blk: run(*blk), split)
        return jax.tree.map(lambda o: o.reshape((per * B,) + o.shape[2:]), out)

    return mapped


@functools.cache
def _blocked_jit(kernel, per: int, B: int, static: tuple, absent: tuple, n_args: int):
    """jit of the kernel mapped over ``per`` blocks of B rows: the one program every device runs."""
    return jax.jit(_blocked(kernel, per, B, dict(static), absent, n_args))


def _pad(a, rows: int):
    a = np.asarray(a)
    if a.shape[0] == rows:
        return a
    out = np.zeros((rows,) + a.shape[1:], a.dtype)  # zeros: valid=False, weights 0 in padded lanes
    out[: a.shape[0]] = a
    return out


def _ordered_devices(n: int) -> list:
    """The first n devices, each process's devices contiguous and in process order (the gather's order)."""
    return sorted(jax.devices(), key=lambda d: (d.process_index, d.id))[:n]


def call(kernel, *args, n: int | None = None, **static):
    """kernel(*args, **static) with the leading (link) axis of every argument split into blocks over n devices.

    args: arrays with the same leading length L (the link axis), None for an optional argument left out;
    static: the kernel's static arguments. n: devices to use (default ``devices()``). Returns the kernel's
    outputs, each with leading length L, identical whatever n.

    Each device runs the same single-device program (the kernel mapped over its run of blocks), dispatched
    asynchronously so that the devices work at once. Not one SPMD program (``shard_map``): XLA compiles a
    program partitioned over several devices with other fusions, and with them other rounding (fused
    multiply-adds), than the same program on one device, measured as 1-2 ulp in the transport blocks.
    The cost is one compilation of each kernel shape per device.
    """
    n = devices() if n is None else n
    if not 1 <= n <= jax.device_count():
        raise ValueError(f"sharding.call: n must be in 1..{jax.device_count()} (devices), got {n}")
    multi = jax.process_count() > 1
    if multi and n != jax.device_count():
        raise ValueError(f"sharding.call: under jax.distributed n must be every device ({jax.device_count()}), got {n}")
    absent = tuple(i for i, a in enumerate(args) if a is None)  # optional kernel arguments left out
    given = [a for a in args if a is not None]
    L = {np.shape(a)[0] if np.ndim(a) else None for a in given}
    if len(L) != 1 or None in L or 0 in L:
        shapes = [np.shape(a) for a in given]
        raise ValueError(f"sharding.call({kernel.__name__}): arguments need one non-empty leading link axis: {shapes}")
    (L,) = L
    B, per, rows = layout(L, n)
    if n == 1 and per == 1 and not multi:  # one block on one device: the plain jitted call
        return kernel(*args, **static)
    fn = _blocked_jit(kernel, per, B, tuple(sorted(static.items())), absent, len(args))
    padded = [_pad(a, rows) for a in given]
    run = per * B  # rows of each device's run of blocks
    devs = _ordered_devices(n)
    me = jax.process_index()
    outs = [  # dispatched to every local device before any result is read back
        fn(*[jax.device_put(a[i * run : (i + 1) * run], d) for a in padded])
        for i, d in enumerate(devs)
        if d.process_index == me
    ]
    local = jax.tree.map(lambda *o: np.concatenate([np.asarray(x) for x in o]), *outs)
    if multi:  # every process computed its devices' runs: gather them all (a copy, no arithmetic)
        from jax.experimental import multihost_utils

        local = jax.tree.map(np.asarray, multihost_utils.process_allgather(local, tiled=True))
    return local if rows == L else jax.tree.map(lambda o: o[:L], local)


def per_link(fn, links: tuple, shared: tuple = (), *, n: int | None = None, block: int | None = None):
    """fn(*link_blocks, *shared) inside a jitted computation, over blocks of the links' leading axis.

    links: traced arrays with one leading link axis L; shared: arrays every block reads whole (replicated).
    fn maps a block of links to outputs with the same leading block axis. The blocks are split over n devices
    (default ``local_devices()``) and the outputs all-gathered, so the caller continues on replicated arrays,
    in the same order whatever n. Returns the outputs for the L links.
    """
    n = local_devices() if n is None else n
    L = links[0].shape[0]
    B, per, rows = layout(L, n, block)
    padded = [x if rows == L else jnp.pad(x, [(0, rows - L)] + [(0, 0)] * (x.ndim - 1)) for x in links]
    k = len(padded)

    def body(*a):
        blk, sh = a[:k], a[k:]
        if per == 1:
            return fn(*blk, *sh)
        split = [x.reshape((per, B) + x.shape[1:]) for x in blk]
        out = jax.lax.map(lambda b: fn(*b, *sh), split)
        return jax.tree.map(lambda o: o.reshape((per * B,) + o.shape[2:]), out)

    if n == 1:
        out = body(*padded, *shared)
    else:

        def device(*a):
            return jax.tree.map(lambda o: jax.lax.all_gather(o, AXIS, tiled=True), body(*a))

        specs = (PartitionSpec(AXIS),) * k + (PartitionSpec(),) * len(shared)
        mesh = _mesh(n, local=True)
        out = jax.shard_map(device, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(), check_vma=False)(
            *padded, *shared
        )
    return out if rows == L else jax.tree.map(lambda o: o[:L], out)
