"""Run by tests/test_sharding.py in a fresh process whose XLA_FLAGS ask for several CPU devices.

Small float64 solves, each run twice: under ``sharding.limit(1)`` (one device) and over every local device:
Figure 2 with a point light (M2, coarse eps, ray visibility, links recorded, and its freeze), with an area
light by the stored-link Galerkin solve (its GMRES runs the frozen matvec) and its freeze, and with the
area light by shooting with the exact visibility backend. Blocks are made small here (kernel batches 32
links, frozen matvec 64) so that these small scenes' batches span several blocks and every device, as a
large scene's do with the default sizes. Every kernel's largest batch in the one-device runs is recorded
and replayed over all devices and over 3 (so that the block count needs padding).
Writes the arrays to the .npz named by argv[1].
"""

from __future__ import annotations

import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import wavjax as wj  # noqa: E402
from wavjax import scenes, sharding  # noqa: E402

sharding.BLOCK = 32
sharding.MATVEC_BLOCK = 64


def _np(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _rows(args) -> int:
    return len(next(a for a in args if a is not None))


def main(path: str) -> None:
    base = wj.SolverConfig(basis="M2", eps=2e-2, min_area=2e-2, dtype="float64", record_links=True)
    runs = {
        "figure2_point": (scenes.figure2_point(), base),
        "figure2_area_exact": (scenes.figure2_area(), base.replace(visibility="exact", record_links=False)),
        "figure2_area_galerkin": (scenes.figure2_area(), base.replace(method="galerkin")),
    }
    calls: dict[str, tuple] = {}
    sizes: dict[str, int] = {}
    plain = sharding.call

    def record(kernel, *args, **static):
        out = plain(kernel, *args, **static)
        rows = _rows(args)
        if rows > sizes.get(kernel.__name__, 0):  # each kernel's largest batch
            sizes[kernel.__name__] = rows
            calls[kernel.__name__] = (kernel, args, static, _np(out))
        return out

    out: dict[str, np.ndarray] = {}
    for key, (scene, cfg) in runs.items():
        for tag, n in (("one", 1), ("many", sharding.devices())):
            with sharding.limit(n):
                sharding.call = record if n == 1 else plain
                try:
                    sol = wj.solve(scene, cfg)
                    frozen = wj.freeze(sol) if cfg.record_links else None
                    X = frozen.coefficients() if frozen is not None else None
                finally:
                    sharding.call = plain
            h = sol.hierarchy
            out[f"{key}/B/{tag}"] = np.asarray(h.B[: h.size])
            out[f"{key}/size/{tag}"] = np.asarray(h.size)
            out[f"{key}/links/{tag}"] = np.asarray(sol.stats["links"])
            out[f"{key}/devices/{tag}"] = np.asarray(sol.stats["devices"])
            out[f"{key}/absorbed/{tag}"] = np.asarray(sol.stats["absorbed_power"])
            out[f"{key}/emitted/{tag}"] = np.asarray(sol.stats["emitted_power"])
            if frozen is not None:
                out[f"{key}/frozen_K/{tag}"] = np.asarray(frozen.K)
                out[f"{key}/frozen_v/{tag}"] = np.asarray(frozen.v)
                out[f"{key}/frozen_X/{tag}"] = np.asarray(X)
    for name, (kernel, args, static, ref) in calls.items():
        for n in (sharding.devices(), 3):
            with sharding.limit(n):
                got = _np(sharding.call(kernel, *args, **static))
            for i, (a, b) in enumerate(zip(ref, got, strict=True)):
                out[f"kernel/{name}/{i}/n{n}/one"] = a
                out[f"kernel/{name}/{i}/n{n}/many"] = b
        out[f"rows/{name}"] = np.asarray(_rows(args))
    out["kernels"] = np.array(sorted(calls))
    out["local_devices"] = np.asarray(jax.local_device_count())
    np.savez(path, **out)


if __name__ == "__main__":
    main(sys.argv[1])
