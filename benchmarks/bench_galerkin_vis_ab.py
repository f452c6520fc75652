"""Galerkin solve with the visibility queries of a batch's new links made per emitter surface (before) or in
one query per batch (``galerkin.BATCH_VISIBILITY``), in one process, interleaved: median solve seconds
(wall and process CPU), seconds in ``GalerkinSolver._visibility`` and its backend calls, and whether the two
give the same mesh and B. Compilation is out: one warm-up solve per variant first. Prints figures, asserts
nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_galerkin_vis_ab.py \\
        [--scene configs/scenes/cornell_box.mgf] [--basis M3] [--eps 3e-2] [--min-area 1e-3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wavjax as wj
from wavjax import galerkin
from wavjax.galerkin import GalerkinSolver
from wavjax.visibility import ray


def _run(scene, cfg, batched: bool):
    galerkin.BATCH_VISIBILITY = batched
    acc = {"vis": 0.0, "calls": 0}
    orig_vis, orig_lf = GalerkinSolver._visibility, ray.link_fractions

    def vis(self, *a, **kw):
        t0 = time.perf_counter()
        try:
            return orig_vis(self, *a, **kw)
        finally:
            acc["vis"] += time.perf_counter() - t0

    def lf(*a, **kw):
        acc["calls"] += 1
        return orig_lf(*a, **kw)

    GalerkinSolver._visibility, ray.link_fractions = vis, lf
    c0 = time.process_time()
    try:
        sol = GalerkinSolver(scene, cfg).run()
    finally:
        GalerkinSolver._visibility, ray.link_fractions = orig_vis, orig_lf
        galerkin.BATCH_VISIBILITY = True
    return sol, acc["vis"], acc["calls"], time.process_time() - c0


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
    for batched in (False, True):  # warm-up: compile both variants' kernel shapes
        _run(scene, cfg, batched)
    rows = {False: [], True: []}
    sols = {}
    for _ in range(args.repeat):
        for batched in (False, True):
            sol, vis, calls, cpu = _run(scene, cfg, batched)
            rows[batched].append((sol.stats["solve_seconds"], vis, calls, cpu))
            sols[batched] = sol
    a, b = sols[False], sols[True]
    same_mesh = a.stats["patches"] == b.stats["patches"] and a.stats["links"] == b.stats["links"]
    B0, B1 = a.hierarchy.B[: a.hierarchy.size], b.hierarchy.B[: b.hierarchy.size]
    diff = float(np.max(np.abs(B0 - B1)) / np.max(np.abs(B0))) if same_mesh else float("nan")
    print(
        f"{scene.name} {args.basis} eps {args.eps:g} min_area {args.min_area:g} {args.dtype}: "
        f"per surface {a.stats['patches']} patches, {a.stats['links']} links, {a.stats['passes']} passes; "
        f"batched {b.stats['patches']} patches, {b.stats['links']} links, {b.stats['passes']} passes"
    )
    for batched in (False, True):
        r = np.array(rows[batched])
        med = np.median(r, axis=0)
        runs = ", ".join(f"{x:.2f}" for x in r[:, 0])
        print(
            f"  {'batched    ' if batched else 'per surface'}: solve {med[0]:.2f} s (runs {runs}), process CPU "
            f"{med[3]:.1f} s, visibility {med[1]:.2f} s, ray backend calls {int(med[2])}"
        )
    off, on = (np.median(np.array(rows[c])[:, 0]) for c in (False, True))
    v_off, v_on = (np.median(np.array(rows[c])[:, 1]) for c in (False, True))
    print(
        f"  ratio per surface / batched: solve {off / on:.2f}x, visibility {v_off / v_on:.2f}x; same mesh: "
        f"{same_mesh}; max |B_batched - B_per_surface| / max |B|: {diff:.2e}"
    )


if __name__ == "__main__":
    main()
