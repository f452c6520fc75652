"""Link batches split over the JAX devices: the one place that decides blocks, padding and placement.

Every kernel batch is a set of independent links along its leading axis. It is computed in **blocks** of
``block_rows(rows)`` links, a size that depends on the batch alone, never on the device count: the blocks
are dealt out in contiguous runs, one run per device, and every block is one call of the unchanged jitted
kernel, the same single-device program on every device. Every real link is therefore computed by the same
compiled block, at the same position in it, on 1, 2, 3 or 4 devices, and the results are identical bit
for bit (one call on a whole batch of another size is not: XLA's CPU matmuls and fusions round
differently for different shapes). The leading axis is padded with zeros to devices x blocks per device x
block rows; a zero ``valid`` mask (or zero weights) makes padded lanes contribute nothing, and they are
sliced off the outputs.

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
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec, SingleDeviceSharding

from .runtime import executable_cache

__all__ = [
    "AXIS", "BLOCK", "block_rows", "call", "devices", "layout", "limit", "local_devices", "local_rows", "per_link"
]  # fmt: skip

AXIS = "links"
# Links per block: large enough that a block keeps a device busy and the calls per batch are few (the
# one-device overhead against one call on the whole batch), small enough that a batch of 4096 links fills
# four devices.
BLOCK = 1024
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
def _local_mesh(n: int) -> Mesh:
    return Mesh(np.asarray(jax.local_devices()[:n]), (AXIS,))


@functools.cache
def _on_device(kernel, static: tuple, absent: tuple, n_args: int, device) -> Callable:
    """The kernel on one block, compiled for one device (numpy arguments go straight to it). ``absent``:
    positions of optional arguments left out (None)."""
    place = SingleDeviceSharding(device)

    def run(*a):
        it = iter(a)
        return kernel(*[None if i in absent else next(it) for i in range(n_args)], **dict(static))

    run.__name__ = run.__qualname__ = getattr(kernel, "__name__", "run")  # compile logs name the kernel
    return jax.jit(run, in_shardings=place, out_shardings=place)


def _block(key: tuple, device, blocks: list):
    """One block's call of the kernel on ``device``: the jitted program, or where ``runtime.enable_executable_cache``
    is on, the same program lowered by an earlier process (no tracing or lowering of the kernel)."""
    fn = _on_device(*key, device)
    cache = executable_cache()
    if cache is None:
        return fn(*blocks)
    kernel, static, absent, n_args = key
    name = repr((f"{getattr(kernel, '__module__', '')}.{getattr(kernel, '__qualname__', fn.__name__)}", static, absent))
    if " at 0x" in name:  # a static argument without a stable repr (a function object): no key across processes
        return fn(*blocks)
    return cache.get(fn, name, blocks, device)(*blocks)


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

    Every block is one call of the jitted kernel on B rows, the same single-device program on every device,
    dispatched asynchronously so that the devices work at once. Not one SPMD program (``shard_map``): XLA
    compiles a program partitioned over several devices with other fusions, and with them other rounding
    (fused multiply-adds), than the same program on one device (1-2 ulp in the transport blocks, measured).
    Not a ``lax.map`` over the blocks inside one call either: XLA CPU runs a loop body's fusions on one
    thread (1.15-1.5x slower here). The cost is one compilation of each kernel shape per device.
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
    # blocks of padding only are computed under jax.distributed alone (every process gathers equal shares)
    used = rows // B if multi else -(-L // B)
    padded = [_pad(a, used * B) for a in given]
    devs = _ordered_devices(n)
    me = jax.process_index()
    key = (kernel, tuple(sorted(static.items())), absent, len(args))
    outs = [  # every block dispatched before any result is read back: the devices work at once
        _block(key, devs[b // per], [a[b * B : (b + 1) * B] for a in padded])  # runs of per blocks
        for b in range(used)
        if devs[b // per].process_index == me
    ]
    if len(outs) == 1:
        local = jax.tree.map(np.asarray, outs[0])
    else:
        local = jax.tree.map(lambda *o: np.concatenate([np.asarray(x) for x in o]), *outs)
    if multi:  # every process computed its devices' runs: gather them all (a copy, no arithmetic)
        from jax.experimental import multihost_utils

        local = jax.tree.map(np.asarray, multihost_utils.process_allgather(local, tiled=True))
    return jax.tree.map(lambda o: o[:L], local)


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
        # unrolled, not lax.map: XLA CPU runs a loop body's fusions on one thread
        outs = [fn(*[x[i * B : (i + 1) * B] for x in blk], *sh) for i in range(per)]
        return jax.tree.map(lambda *o: jnp.concatenate(o), *outs)

    if n == 1:
        out = body(*padded, *shared)
    else:

        def device(*a):
            return jax.tree.map(lambda o: jax.lax.all_gather(o, AXIS, tiled=True), body(*a))

        specs = (PartitionSpec(AXIS),) * k + (PartitionSpec(),) * len(shared)
        mesh = _local_mesh(n)
        out = jax.shard_map(device, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(), check_vma=False)(
            *padded, *shared
        )
    return out if rows == L else jax.tree.map(lambda o: o[:L], out)
