"""Sharded link batches (wavjax.sharding) on 1, 2 and 4 CPU devices: transport kernel and whole Galerkin solve.

Each device count runs in its own subprocess (XLA_FLAGS=--xla_force_host_platform_device_count=N must
be set before jax is imported). Per count: M3 ``kernels.transport_blocks`` (near variant, near-field
batch of bench_kernels.py, q = 3, float32) through ``sharding.call``, inputs as numpy (placement and
read-back included, as the solver calls it), median of the repeats after a warm-up; and a whole
stored-link Galerkin solve of Figure 2 with the area light (M2, float32, ray visibility), solved twice,
the second (warm, nothing left to compile) timed. On one device it also times the overhead of the
sharded path: the plain kernel call on the whole batch vs ``sharding.call`` (the batch in blocks of
``sharding.BLOCK`` links, one call each), both read back to numpy, in shuffled order per round, median of
the per-round ratios.
Prints figures, asserts nothing. Forced host devices share the same CPU cores: on this 2-core machine
the scaling shows the cost of splitting, not the gain of real devices.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_sharding.py [--links 4096] [--repeats 9] [--eps 5e-4]
        [--devices 1,2,4]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _median_time(fn, repeats: int) -> float:
    import jax
    import numpy as np

    jax.block_until_ready(fn())  # compile + warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def child(args) -> dict:
    import jax
    import numpy as np

    sys.path.insert(0, str(HERE))
    from bench_kernels import make_near_links

    import wavjax as wj
    from wavjax import sharding
    from wavjax.kernels import transport_blocks
    from wavjax.scenes import figure2_area

    L, k, q = args.links, 3, 3
    _, tb = make_near_links(L, k, q, "float32")
    n = sharding.devices()
    out = {"devices": n, "local_devices": jax.local_device_count(), "block": sharding.BLOCK}
    call = lambda: sharding.call(transport_blocks, *tb, k=k, q=q)  # noqa: E731
    if n > 1:
        out["kernel_s"] = _median_time(call, args.repeats)
    else:  # the sharded path's overhead on one device, both variants in shuffled order so load hits them alike
        import random

        # both read back to numpy, as the solver does with every batch
        fns = {"plain_s": lambda: np.asarray(transport_blocks(*tb, k=k, q=q)), "kernel_s": lambda: np.asarray(call())}
        times = {key: [] for key in fns}
        for fn in fns.values():
            jax.block_until_ready(fn())  # compile + warm up
        order = random.Random(0)
        for _ in range(4 * args.repeats):
            keys = list(fns)
            order.shuffle(keys)
            for key in keys:
                t0 = time.perf_counter()
                jax.block_until_ready(fns[key]())
                times[key].append(time.perf_counter() - t0)
        for key, ts in times.items():
            out[key] = float(np.median(ts))
        out["kernel_ratio"] = float(np.median(np.array(times["kernel_s"]) / np.array(times["plain_s"])))
    cfg = wj.SolverConfig(basis="M2", eps=args.eps, min_area=args.eps / 2, method="galerkin")
    scene = figure2_area()
    t0 = time.perf_counter()
    wj.solve(scene, cfg)  # compiles every kernel shape of this solve, once per device
    out["cold_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sol = wj.solve(scene, cfg)
    out["solve_s"] = time.perf_counter() - t0
    out["solve_devices"] = sol.stats["devices"]
    out["patches"], out["links"] = sol.stats["patches"], sol.stats["links"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--links", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--eps", type=float, default=5e-4)
    ap.add_argument("--devices", default="1,2,4")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args)))
        return
    rows = []
    for n in (int(x) for x in args.devices.split(",")):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}")
        env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent), env.get("PYTHONPATH", "")])
        cmd = [sys.executable, __file__, "--child", f"--links={args.links}", f"--repeats={args.repeats}"]
        res = subprocess.run(cmd + [f"--eps={args.eps}"], env=env, check=True, capture_output=True, text=True)
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    print(f"M3 transport_blocks, near batch, q = 3, float32, {args.links} links per call (numpy in, placed)")
    print(f"whole solve: figure2_area, galerkin, M2, float32, eps {args.eps:g}, warm second solve")
    print(f"{'devices':>7s} {'kernel ms':>10s} {'blocks/s':>10s} {'x 1 dev':>8s} {'solve s':>8s} {'x 1 dev':>8s}")
    k1, s1 = rows[0]["kernel_s"], rows[0]["solve_s"]
    for r in rows:
        print(
            f"{r['devices']:7d} {1e3 * r['kernel_s']:10.2f} {args.links / r['kernel_s']:10.3e} "
            f"{k1 / r['kernel_s']:8.2f} {r['solve_s']:8.2f} {s1 / r['solve_s']:8.2f}"
        )
    cold = [round(r["cold_s"], 1) for r in rows]
    print(f"solves: {rows[0]['patches']} patches, {rows[0]['links']} links; devices in stats: "
          f"{[r['solve_devices'] for r in rows]}; first (cold) solve s: {cold}")  # fmt: skip
    one = next((r for r in rows if "plain_s" in r), None)
    if one is not None:
        print(
            f"one device, shuffled rounds: plain call on the whole batch {1e3 * one['plain_s']:.2f} ms; "
            f"sharding.call (blocks of {one['block']}) {1e3 * one['kernel_s']:.2f} ms; paired median ratio "
            f"{one['kernel_ratio']:.3f} (goal < 1.05)"
        )


if __name__ == "__main__":
    main()
