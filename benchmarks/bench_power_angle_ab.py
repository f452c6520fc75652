"""XLA's float64 arctan (``arctan_angle`` below: ``power_kernel.angle`` before session 18) against
``power_kernel.angle`` (``atan_unit``, Cephes' rational arctan) in the whole parallelograms' power kernels: the
``power_kernel.link_power`` calls of one warm regular solve recorded, then replayed with each angle, interleaved in
one process (the jit caches cleared between variants, so each retraces; compiled programs come from the persistent
cache after the first round). Prints the replay's process CPU s per round and the largest difference relative to
each call's largest power. Asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_power_angle_ab.py [--scene cube_rgb_area] [--rounds 3]
        [--jax-cache DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
from wavjax import power_kernel, sharding  # noqa: E402


def arctan_angle(y, x):
    """arctan2(y, x) for y >= 0 by XLA's arctan of a ratio of magnitude at most 1 (the old ``power_kernel.angle``)."""
    flat = jnp.abs(x) >= y
    num, den = jnp.where(flat, y, x), jnp.where(flat, x, y)
    t = jnp.arctan(num / jnp.where(den == 0, 1.0, den))
    return jnp.where(flat, jnp.where(x >= 0, t, np.pi + t), 0.5 * np.pi - t)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="cube_rgb_area")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    scene = wj.load_scene(ROOT / f"configs/scenes/{args.scene}.toml")
    cfg = wj.SolverConfig(basis="M3", dtype="float32", visibility="ray", eps=1e-3, min_area=2e-3)
    calls, orig = [], power_kernel.link_power

    def recording(*a, **k):
        calls.append((a, k))
        return orig(*a, **k)

    wj.solve(scene, cfg)
    power_kernel.link_power = recording
    try:
        wj.solve(scene, cfg)
    finally:
        power_kernel.link_power = orig
    angles = {"arctan": arctan_angle, "atan_unit": power_kernel.angle}

    def replay(v):
        power_kernel.angle = angles[v]
        jax.clear_caches()
        sharding._on_device.cache_clear()
        [orig(*a, **k) for a, k in calls]  # retraced (every shape) outside the timing
        t0 = time.process_time()
        out = [orig(*a, **k) for a, k in calls]
        return time.process_time() - t0, out

    times, outs = {v: [] for v in angles}, {}
    try:
        for v in angles:
            replay(v)  # warm-up round
        for _ in range(args.rounds):
            for v in angles:
                t, outs[v] = replay(v)
                times[v].append(t)
    finally:
        power_kernel.angle = angles["atan_unit"]
    d = max(
        float(np.nanmax(np.abs(a - b)) / max(np.nanmax(np.abs(a)), 1e-300))
        for a, b in zip(outs["arctan"], outs["atan_unit"], strict=True)
        if a.size
    )
    print(f"{args.scene}: {len(calls)} link_power calls of a warm regular solve, replay CPU s per round")
    for v in angles:
        print(f"  {v}: {', '.join(f'{t:.3f}' for t in times[v])} (median {np.median(times[v]):.3f})")
    ratio = np.median(times["atan_unit"]) / np.median(times["arctan"])
    print(f"  atan_unit / arctan {ratio:.2f}; max |dP| / max P {d:.1e}")


if __name__ == "__main__":
    main()
