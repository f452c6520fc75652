"""Shaft candidates of a surface shooter against every receiver of the Cabin living room (2,619 polygons).

``culling.shaft_candidates`` runs once per (shooter, receiver surface) pair, through the solver's
``_pair_candidates`` (its sorted pre-search included, its cache emptied before each pass). For the two ceilings
(the first surface shooters of a full-GI solve) against all other surfaces: CPU seconds per pass, and with
``--old PATH`` (another checkout's wavjax/visibility/culling.py) the same passes with that file's
shaft_candidates, interleaved in one process, and the pairs whose candidate sets differ. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_shaft_candidates.py --old /work/main/wavjax/visibility/culling.py

``--office``: instead, the first-link surface pairs of the office room in galerkin mode with clustering (711
polygons, 103,156 pairs), pair by pair through ``Solver._pair_candidates`` against one
``Solver.fill_pair_candidates`` call (``culling.ShaftBatch``, its set-up included), interleaved in one process,
cache emptied before each pass: CPU seconds per 10k pairs, the pairs the batch sent per pair, and the pairs whose
candidates differ (``--pairs N``: a random N of them).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_shaft_candidates.py --office
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
from wavjax.galerkin import GalerkinSolver  # noqa: E402
from wavjax.solver import Solver  # noqa: E402
from wavjax.visibility import culling  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default=None, help="another culling.py to compare with")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--office", action="store_true", help="office first-link pairs: per pair against the batch")
    ap.add_argument("--pairs", type=int, default=0, help="with --office: a random subset of this many pairs")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if args.office:
        return office(args)
    scene = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
    sol = Solver(scene, wj.SolverConfig(basis="M3", eps=0.02, min_area=0.01, visibility="ray", discontinuities=True))
    names = [s.name for s in scene.surfaces]
    shooters = [i for i, n in enumerate(names) if n.startswith("light_wood.") and n.endswith("_ceiling")]
    fns = {"this": culling.shaft_candidates}
    if args.old:
        spec = importlib.util.spec_from_file_location("culling_old", args.old)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        fns = {"old": mod.shaft_candidates, **fns}

    def one_pass(fn):
        out = {}
        keep = culling.shaft_candidates
        culling.shaft_candidates = fn
        try:
            for sh in shooters:
                sol._pair_cache = {}
                for r in range(len(scene.surfaces)):
                    if r != sh:
                        v = (scene.surfaces[sh].vertices, scene.surfaces[r].vertices)
                        out[(sh, r)] = np.sort(sol._pair_candidates((sh, r), *v, [sh, r]))
        finally:
            culling.shaft_candidates = keep
        return out

    times = {k: [] for k in fns}
    res = {}
    for _ in range(args.repeat):
        for k, fn in fns.items():
            c = time.process_time()
            res[k] = one_pass(fn)
            times[k].append(time.process_time() - c)
    pairs = len(res["this"])
    print(f"shooters {[names[i] for i in shooters]}, {pairs} pairs, {sum(map(len, res['this'].values()))} candidates")
    for k, t in times.items():
        print(f"{k:5s} CPU s per pass: {', '.join(f'{x:.2f}' for x in t)} (median {np.median(t):.2f})")
    if "old" in res:
        diff = [p for p in res["old"] if not np.array_equal(res["old"][p], res["this"][p])]
        print(f"this / old: {np.median(times['this']) / np.median(times['old']):.2f}x; pairs differing: {len(diff)}")


def office(args):
    from wavjax.scenes.office import office_room

    scene = office_room()
    sol = GalerkinSolver(scene, wj.SolverConfig(method="galerkin", eps=0.1, min_area=0.1, clustering=True))
    area, _ = sol._initial_links()  # the first links' root pairs, as galerkin makes them
    s, r = sol.h.surface[area.e], sol.h.surface[area.r]
    if args.pairs:
        pick = np.sort(np.random.default_rng(0).choice(len(s), min(args.pairs, len(s)), replace=False))
        s, r = s[pick], r[pick]
    surfs = scene.surfaces

    def per_pair():
        sol._pair_cache = {}
        return [
            sol._pair_candidates((a, b), surfs[a].vertices, surfs[b].vertices, [a, b])
            for a, b in zip(s.tolist(), r.tolist(), strict=True)
        ]

    def batch():
        sol._pair_cache, sol._shaft_batch = {}, None
        fb = sol.fill_pair_candidates(s, r)
        return [sol._pair_cache[(a, b)] for a, b in zip(s.tolist(), r.tolist(), strict=True)], fb

    times = {"pair": [], "batch": []}
    for _ in range(args.repeat):
        c = time.process_time()
        ref = per_pair()
        times["pair"].append(time.process_time() - c)
        c = time.process_time()
        got, fb = batch()
        times["batch"].append(time.process_time() - c)
    per10k = {k: [x * 1e4 / len(s) for x in v] for k, v in times.items()}
    diff = sum(not np.array_equal(x, y) for x, y in zip(ref, got, strict=True))
    print(f"office first-link pairs {len(s)}, triangles {len(sol.tris)}, candidates {sum(map(len, ref))}")
    for k, t in per10k.items():
        print(f"{k:5s} CPU s per 10k pairs: {', '.join(f'{x:.2f}' for x in t)} (median {np.median(t):.2f})")
    print(f"batch / pair: {np.median(times['batch']) / np.median(times['pair']):.2f}x; batch fallbacks {fb}; "
          f"pairs differing: {diff}")  # fmt: skip


if __name__ == "__main__":
    main()
