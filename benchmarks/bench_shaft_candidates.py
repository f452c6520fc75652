"""Shaft candidates of a surface shooter against every receiver of the Cabin living room (2,619 polygons).

``culling.shaft_candidates`` runs once per (shooter, receiver surface) pair, through the solver's
``_pair_candidates`` (its sorted pre-search included, its cache emptied before each pass). For the two ceilings
(the first surface shooters of a full-GI solve) against all other surfaces: CPU seconds per pass, and with
``--old PATH`` (another checkout's wavjax/visibility/culling.py) the same passes with that file's
shaft_candidates, interleaved in one process, and the pairs whose candidate sets differ. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_shaft_candidates.py --old /work/main/wavjax/visibility/culling.py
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
from wavjax.solver import Solver  # noqa: E402
from wavjax.visibility import culling  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default=None, help="another culling.py to compare with")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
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


if __name__ == "__main__":
    main()
