"""Array-native refinement against the per-link loops it replaced, in one process: same results, time.

``loops`` patches the refinement bookkeeping back to one Python step per refused link
(``refine.child_links_per_link``) and per node (the children of each tree level gathered node by
node, the support flags looked up node by node); ``arrays`` is the library as it is. Each case is
solved once to compile, then alternately with each implementation (``--repeat`` times each); prints
the median seconds, their ratio, the largest relative difference of the radiosity at sample points
and whether the patch / link counts agree. Cases:

- ``tiny``: one point-light shot to n x n tiny coplanar squares (wavjax.studies.stability.tiny_patches)
- ``office``: the office room, direct light (each emitter shoots once), M3
- ``cornell``: the closed Cornell-like box of bench_galerkin.py, galerkin, M3

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_refine.py [--cases tiny,office,cornell] [--n 100]
    [--profile arrays]   # cProfile of one more solve of each case, top functions by own time
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's wavjax
sys.path.insert(0, str(Path(__file__).resolve().parent))
import wavjax as wj  # noqa: E402
from wavjax import refine  # noqa: E402
from wavjax.hierarchy import Hierarchy  # noqa: E402


def _levels_per_node(self, roots):
    out = [np.asarray(roots, np.int64)]
    while True:
        cur = out[-1]
        cur = cur[self.n_children[cur] > 0]
        if len(cur) == 0:
            return out
        fc, nc = self.first_child, self.n_children
        out.append(np.concatenate([np.arange(fc[c], fc[c] + nc[c]) for c in cur]))


def _support_per_node(h, idx):
    return np.fromiter((h.support[int(i)] is not None for i in idx), bool, len(idx))


@contextlib.contextmanager
def implementation(name: str):
    if name == "arrays":
        yield
        return
    saved = (refine.child_links, Hierarchy.descendants_by_level, refine.has_support)
    refine.child_links = refine.child_links_per_link
    Hierarchy.descendants_by_level = _levels_per_node
    refine.has_support = _support_per_node
    try:
        yield
    finally:
        refine.child_links, Hierarchy.descendants_by_level, refine.has_support = saved


def case(name: str, n: int):
    """(scene, config, points per surface) of a case."""
    if name == "tiny":
        from wavjax.scenes import rectangle

        size = 0.01
        surfs = [
            rectangle(((i + 0.5) * size, (j + 0.5) * size, 0), (size / 2, 0, 0), (0, size / 2, 0), name=f"t{i}_{j}")
            for i in range(n)
            for j in range(n)
        ]
        c = n * size / 2
        scene = wj.Scene(surfs, [wj.PointLight((c, c, 0.5), (1.0,) * 3, name="light")], name=f"tiny_{n * n}")
        cfg = wj.SolverConfig(basis="M1", eps=1e-1, min_area=size * size, dtype="float64")
        return scene, cfg, [s.name for s in surfs[:: max(1, len(surfs) // 50)]]
    if name == "office":
        from wavjax.scenes.office import office_room

        scene = office_room()
        n_emit = sum(s.is_emitter for s in scene.surfaces)
        cfg = wj.SolverConfig(basis="M3", dtype="float64", max_shots=n_emit)
        return scene, cfg, [s.name for s in scene.surfaces[::40]]
    if name == "cornell":
        from bench_galerkin import closed_cornell

        scene = closed_cornell()
        cfg = wj.SolverConfig(method="galerkin", basis="M3", eps=1e-2, min_area=1e-3, dtype="float64")
        return scene, cfg, [s.name for s in scene.surfaces if not s.is_emitter]
    raise ValueError(f"--cases: unknown case {name!r} (tiny, office, cornell)")


def values(sol, names) -> np.ndarray:
    return np.concatenate([sol.radiosity(sol.surface_points(s, 3), s) for s in names])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="tiny,office,cornell")
    ap.add_argument("--n", type=int, default=100, help="tiny: n x n squares")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--profile", default="", help="'arrays' or 'loops': cProfile one more solve per case")
    args = ap.parse_args()
    wj.enable_x64()
    print("case       loops s  arrays s  ratio  max rel diff B  counts equal  patches  links")
    for name in args.cases.split(","):
        scene, cfg, names = case(name, args.n)
        wj.solve(scene, cfg)  # compile
        t = {"loops": [], "arrays": []}
        out = {}
        for _ in range(args.repeat):
            for impl in ("loops", "arrays"):
                with implementation(impl):
                    t0 = time.perf_counter()
                    sol = wj.solve(scene, cfg)
                    t[impl].append(time.perf_counter() - t0)
                out[impl] = (values(sol, names), sol.stats["patches"], sol.stats["links"])
        (Bl, pl, ll), (Ba, pa, la) = out["loops"], out["arrays"]
        diff = float(np.max(np.abs(Ba - Bl)) / max(float(np.max(np.abs(Bl))), 1e-300))
        tl, ta = float(np.median(t["loops"])), float(np.median(t["arrays"]))
        print(
            f"{name:9s} {tl:8.2f} {ta:9.2f} {tl / ta:6.2f}  {diff:14.2e}  {str((pl, ll) == (pa, la)):12s} "
            f"{pa:8d} {la:6d}",
            flush=True,
        )
        if args.profile:
            pr = cProfile.Profile()
            with implementation(args.profile):
                pr.enable()
                wj.solve(scene, cfg)
                pr.disable()
            pstats.Stats(pr).sort_stats("tottime").print_stats(15)
            pstats.Stats(pr).sort_stats("cumulative").print_stats(30)


if __name__ == "__main__":
    main()
