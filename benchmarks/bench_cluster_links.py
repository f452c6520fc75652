"""First links of the galerkin solve with and without clustering, on k closed rooms side by side: how many
root-to-root links the oracle starts from, how many cluster links were tested and dropped as blocked, the
seconds to make them, and the fitted exponent of the link count against input polygons (no solve; counts
are exact, seconds are this machine's). ``own shells`` is the clustered search with each cluster link tested
against its two ends' own shell walls only (before ``BVH.inherited``), run in the same process on the same BVH
right after the default one: its facing pairs and the seconds of ``cluster_pairs`` alone for both.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cluster_links.py [--room office] [--ks 1,2,4,8,16]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's wavjax, not an installed copy
from bench_scaling import rooms  # noqa: E402

import wavjax as wj  # noqa: E402
from wavjax import clustering  # noqa: E402
from wavjax.galerkin import GalerkinSolver  # noqa: E402


def facing_count(solver, s, r) -> int:
    """How many of the pairs (s, r) pass galerkin's orientation test (``GalerkinSolver._initial_links``)."""
    off = np.sum(solver.centres * solver.normals, axis=1)
    fr = np.einsum("pvk,pk->pv", solver.vert_pad[r], solver.normals[s]).max(axis=1) - off[s] > solver.tol_geom
    fs = np.einsum("pvk,pk->pv", solver.vert_pad[s], solver.normals[r]).max(axis=1) - off[r] > solver.tol_geom
    return int(np.sum(fr & fs))


def own_vs_inherited(solver, repeat: int = 2) -> dict:
    """cluster_pairs on the solver's BVH with inherited blockers and with own shells only, interleaved:
    facing pairs and best-of-repeat seconds of each."""
    trees = {"inherited": solver.bvh, "own": clustering.BVH(**{**solver.bvh.__dict__, "inherited": None})}
    out = {k: [np.inf, 0] for k in trees}
    for _ in range(repeat):
        for name, tree in trees.items():
            t0 = time.perf_counter()
            s, r, _ = clustering.cluster_pairs(tree, solver.vert_pad, solver.normals, solver.tol_geom)
            out[name][0] = min(out[name][0], time.perf_counter() - t0)
            out[name][1] = facing_count(solver, s, r)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="office", choices=("small", "office"))
    ap.add_argument("--ks", default="1,2,4,8,16")
    ap.add_argument("--no-plain-above", type=int, default=16, help="skip the unclustered count above this k")
    args = ap.parse_args()
    print(f"room {args.room}: first (root-to-root) area links of the galerkin solve")
    print(f"{'k':>3} {'polys':>6} {'plain links':>12} {'plain s':>8} {'clustered':>10} {'cl. s':>7} {'tested':>8} "
          f"{'blocked':>8} {'own shells':>10} {'pairs s own / inh.':>19}")  # fmt: skip
    rows = []
    for k in (int(x) for x in args.ks.split(",")):
        scene = rooms(args.room, k)
        out = {}
        for cl in (False, True):
            if not cl and k > args.no_plain_above:
                out[cl] = (np.nan, np.nan, None)
                continue
            solver = GalerkinSolver(scene, wj.SolverConfig(method="galerkin", clustering=cl))
            t0 = time.perf_counter()
            area, _ = solver._initial_links()
            out[cl] = (len(area), time.perf_counter() - t0, solver.cluster_stats)
        ab = own_vs_inherited(solver)
        cs = out[True][2]
        rows.append((len(scene.surfaces), out[False][0], out[True][0]))
        print(f"{k:3d} {len(scene.surfaces):6d} {out[False][0]:12.0f} {out[False][1]:8.2f} {out[True][0]:10d} "
              f"{out[True][1]:7.2f} {cs['cluster_links']:8d} {cs['blocked']:8d} {ab['own'][1]:10d} "
              f"{ab['own'][0]:9.2f} / {ab['inherited'][0]:5.2f}", flush=True)  # fmt: skip
    if len(rows) >= 2:
        n = np.log([r[0] for r in rows])
        for name, col in (("plain", 1), ("clustered", 2)):
            y = np.array([r[col] for r in rows], float)
            ok = np.isfinite(y)
            if ok.sum() >= 2:
                print(
                    f"  {name}: fitted exponent of first links vs polygons {np.polyfit(n[ok], np.log(y[ok]), 1)[0]:.2f}"
                )


if __name__ == "__main__":
    main()
