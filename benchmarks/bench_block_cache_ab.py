"""Galerkin solve with and without the link-block cache between passes (``transport.BlockCache``), in one
process, interleaved: median solve seconds (wall and process CPU), the frozen operator's build seconds,
cache hits, and whether the two give the same mesh and B. Compilation is out: one warm-up solve per variant
first. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_block_cache_ab.py \\
        [--scene configs/scenes/cornell_box.mgf] [--basis M3] [--eps 3e-2] [--min-area 1e-3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wavjax as wj
from wavjax import transport
from wavjax.galerkin import GalerkinSolver


def _run(scene, cfg, cached: bool):
    solver = GalerkinSolver(scene, cfg)
    if not cached:
        solver.block_cache = None
    build = [0.0]
    init = transport.FrozenTransport.__init__

    def timed(self, *a, **kw):
        t0 = time.perf_counter()
        init(self, *a, **kw)
        build[0] += time.perf_counter() - t0

    transport.FrozenTransport.__init__ = timed
    c0 = time.process_time()
    try:
        sol = solver.run()
    finally:
        transport.FrozenTransport.__init__ = init
    cpu = time.process_time() - c0
    hits = solver.block_cache.hits if cached else 0
    misses = solver.block_cache.misses if cached else 0
    return sol, build[0], hits, misses, cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="configs/scenes/cornell_box.mgf")
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--eps", type=float, default=3e-2)
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    wj.enable_compilation_cache()  # compilation is not measured here; a rerun need not repeat it
    if args.dtype == "float64":
        wj.enable_x64()
    scene = wj.load_scene(args.scene)
    cfg = wj.SolverConfig(method="galerkin", basis=args.basis, eps=args.eps, min_area=args.min_area, dtype=args.dtype)
    for cached in (False, True):  # warm-up: compile both variants' kernel shapes
        _run(scene, cfg, cached)
    rows = {False: [], True: []}
    sols = {}
    for _ in range(args.repeat):
        for cached in (False, True):
            sol, build, hits, misses, cpu = _run(scene, cfg, cached)
            rows[cached].append((sol.stats["solve_seconds"], build, hits, misses, sol.stats["compile_seconds"], cpu))
            sols[cached] = sol
    a, b = sols[False], sols[True]
    same_mesh = a.stats["patches"] == b.stats["patches"] and a.stats["links"] == b.stats["links"]
    B0, B1 = a.hierarchy.B[: a.hierarchy.size], b.hierarchy.B[: b.hierarchy.size]
    diff = float(np.max(np.abs(B0 - B1)) / np.max(np.abs(B0))) if same_mesh else float("nan")
    print(
        f"{scene.name} {args.basis} eps {args.eps:g} min_area {args.min_area:g} {args.dtype}: "
        f"{a.stats['patches']} patches, {a.stats['links']} links, {a.stats['passes']} passes"
    )
    for cached in (False, True):
        r = np.array(rows[cached])
        med = np.median(r, axis=0)
        runs = ", ".join(f"{x:.2f}" for x in r[:, 0])
        print(
            f"  cache {'on ' if cached else 'off'}: solve {med[0]:.2f} s (runs {runs}), "
            f"process CPU {med[5]:.1f} s, operator build {med[1]:.2f} s, "
            f"block hits {int(med[2])} / {int(med[2] + med[3])}, compile {med[4]:.2f} s"
        )
    off, on = (np.median(np.array(rows[c])[:, 0]) for c in (False, True))
    c_off, c_on = (np.median(np.array(rows[c])[:, 5]) for c in (False, True))
    print(
        f"  solve ratio off / on: wall {off / on:.2f}x, CPU {c_off / c_on:.2f}x; same mesh: {same_mesh}; "
        f"max |B_on - B_off| / max |B|: {diff:.2e}"
    )


if __name__ == "__main__":
    main()
