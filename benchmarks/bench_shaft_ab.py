"""``culling.ShaftBatch.candidates`` of this checkout against another culling.py, interleaved in one process.

The pairs are the office room's galerkin first links' surface pairs (eps 0.1, min_area 0.1, clustering: 103,156
pairs per room, what ``Solver.fill_pair_candidates`` hands the shaft test in pass 1 of a full-GI solve), ``--k``
rooms side by side (``bench_scaling.rooms``; every room's pairs), in galerkin's calls of ``--batch``
pairs (0: one call). Each round runs both variants (order alternating), CPU seconds per pass over all pairs;
the outputs (flat, start, counts, fallbacks) are compared. ``--variants``: the new ShaftBatch's ``cells:block``
(cells per axis of its triangle groups, triangles per culled block; several: each a variant). ``--whole``: then
whole galerkin solves of the scene with the old or the new class (``culling.ShaftBatch`` replaced), wall / CPU /
candidates CPU per solve and the solutions compared. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_shaft_ab.py --old /tmp/old_culling.py --rounds 3
    PYTHONPATH=$PWD nice -n 10 .venv/bin/python benchmarks/bench_shaft_ab.py --old /tmp/old_culling.py --rounds 1 \
        --whole new,old,new
    (/tmp/old_culling.py: e.g. ``git show main:wavjax/visibility/culling.py > /tmp/old_culling.py``)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

from bench_office_visibility import load  # noqa: E402  (another checkout's module file, as a module of this package)

import wavjax as wj  # noqa: E402
from wavjax.galerkin import GalerkinSolver  # noqa: E402
from wavjax.visibility import culling  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="another culling.py (the 'before')")
    ap.add_argument("--k", type=int, default=1, help="office rooms side by side")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=0, help="pairs per candidates call (0: all in one call)")
    ap.add_argument("--variants", default="8:8", help="comma list of the new ShaftBatch's cells:block")
    ap.add_argument("--pairs", type=int, default=0, help="only every n-th pair (0: all)")
    ap.add_argument("--whole", default="", help="then whole galerkin solves, e.g. new,old,new (the first compiles)")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/wavjax/jax"), help="JAX compilation cache")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    wj.enable_compilation_cache(args.cache)
    old = load("wavjax.visibility._culling_old", Path(args.old))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_scaling import rooms  # the replicated rooms of the scaling benchmark

    scene = rooms("office", args.k)
    sol = GalerkinSolver(scene, wj.SolverConfig(method="galerkin", eps=0.1, min_area=0.1, clustering=True))
    area, _ = sol._initial_links()
    es, rs = sol.h.surface[area.e], sol.h.surface[area.r]
    n = len(scene.surfaces)
    u = np.unique(es * n + rs)
    if args.pairs:
        u = u[:: args.pairs]
    a, b = u // n, u % n
    nv = np.array([len(x.vertices) for x in scene.surfaces])
    B = args.batch or len(a)
    calls = [slice(i, i + B) for i in range(0, len(a), B)]
    print(f"office k = {args.k}: {n} polygons, {len(sol.tris)} triangles, {len(a)} pairs in {len(calls)} calls",
          flush=True)  # fmt: skip
    variants = {"old": lambda: old.ShaftBatch(sol.vert_pad, nv, sol.tris, sol.tri_owner)}
    for v in args.variants.split(","):
        c, bl = (int(x) for x in v.split(":"))
        variants[f"new {c}:{bl}"] = lambda c=c, bl=bl: culling.ShaftBatch(
            sol.vert_pad, nv, sol.tris, sol.tri_owner, cells=c, block=bl
        )
    names = list(variants)
    t = {k: [] for k in names}
    res = {}
    for rnd in range(args.rounds):
        for k in names if rnd % 2 == 0 else names[::-1]:
            c = time.process_time()
            sb = variants[k]()  # the scene's part (made once per solver) is inside the time: it is small
            out = [sb.candidates(a[s], b[s]) for s in calls]
            t[k].append(time.process_time() - c)
            res[k] = out
    ref = res["old"]
    for k in names:
        same = all(
            all(np.array_equal(x, y) for x, y in zip(r[:3], q[:3], strict=True)) and r[3] == q[3]
            for r, q in zip(ref, res[k], strict=True)
        )
        ent = sum(len(r[0]) for r in res[k])
        print(f"{k:14s} CPU s {', '.join(f'{x:.2f}' for x in t[k])}; median {np.median(t[k]):.2f}; "
              f"/old {np.median(t[k]) / np.median(t['old']):.3f}; candidates {ent:,}; identical to old: {same}",
              flush=True)  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.1f}", flush=True)
    if args.whole:
        whole(scene, old, args.whole.split(","))


def whole(scene, old, order):
    """Whole galerkin solves of the scene (bench_scaling's settings) with ``culling.ShaftBatch`` the old or the
    new class: wall, process CPU and the CPU inside ``candidates`` per solve; the patches' B compared."""
    new_cls, acc, Bs = culling.ShaftBatch, [0.0, 0], {}

    def timed(cls):
        class Timed(cls):
            def candidates(self, a, b):
                c = time.process_time()
                out = super().candidates(a, b)
                acc[0] += time.process_time() - c
                acc[1] += len(a)
                return out

        return Timed

    cfg = wj.SolverConfig(
        method="galerkin", eps=0.1, min_area=0.1, max_shots=100_000, clustering=True, oracle_area="reach"
    )  # bench_scaling's full-GI run
    try:
        for i, name in enumerate(order):
            culling.ShaftBatch = timed(old.ShaftBatch if name == "old" else new_cls)
            acc[:] = [0.0, 0]
            t0, c0 = time.perf_counter(), time.process_time()
            sol = wj.solve(scene, cfg)
            st, h = sol.stats, sol.hierarchy
            print(f"solve {i} ({name}): wall {time.perf_counter() - t0:.1f} s, process CPU "
                  f"{time.process_time() - c0:.1f} s, compile {st['compile_seconds']:.1f} s, links {st['links']}, "
                  f"patches {st['patches']}, candidates CPU {acc[0]:.1f} s ({acc[1]} pairs), load "
                  f"{os.getloadavg()[0]:.1f}", flush=True)  # fmt: skip
            Bs[i] = np.asarray(h.B[: h.size]).copy()
    finally:
        culling.ShaftBatch = new_cls
    same = all(Bs[0].shape == x.shape and np.array_equal(Bs[0], x) for x in Bs.values())
    print(f"B of every solve identical to solve 0's: {same}")


if __name__ == "__main__":
    main()
