"""Shots with and without the cluster-wall culling (``SolverConfig.clustering``), interleaved in one process.

For each k (closed rooms side by side, ``bench_scaling.rooms``) both variants are solved once to compile,
then timed ``--repeat`` times alternately; prints one JSON row per k: median solve seconds, links, patches,
skipped receivers, absorbed power, and the largest relative difference of B where the meshes agree. Prints
figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_shot_culling_ab.py --room small --ks 1,2,4,8,16
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's wavjax, not an installed copy
import bench_scaling as bs  # noqa: E402

import wavjax as wj  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="small", choices=("small", "office"))
    ap.add_argument("--ks", default="1,2,4,8,16")
    ap.add_argument("--run", default="direct", choices=("direct", "shooting"))
    ap.add_argument("--eps", type=float, default=1e-2)
    ap.add_argument("--min-area", type=float, default=1e-2)
    ap.add_argument("--oracle-area", default="reach", choices=("reach", "scene"))
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    for k in (int(x) for x in args.ks.split(",")):
        scene = bs.rooms(args.room, k)
        n_emit = sum(s.is_emitter for s in scene.surfaces)
        cfgs = {
            cl: wj.SolverConfig(
                method="shooting",
                eps=args.eps,
                min_area=args.min_area,
                max_shots=n_emit if args.run == "direct" else 100_000,
                clustering=cl,
                oracle_area=args.oracle_area,
            )
            for cl in (False, True)
        }
        for cfg in cfgs.values():
            wj.solve(scene, cfg)
        ts, sol = {False: [], True: []}, {}
        for _ in range(args.repeat):
            for cl, cfg in cfgs.items():
                t = time.perf_counter()
                sol[cl] = wj.solve(scene, cfg)
                ts[cl].append(time.perf_counter() - t)
        a, b = sol[False], sol[True]
        ha, hb = a.hierarchy, b.hierarchy
        d = float("nan")
        if ha.size == hb.size:
            d = float(np.max(np.abs(ha.B[: ha.size] - hb.B[: hb.size])) / np.max(np.abs(ha.B[: ha.size])))
        row = dict(k=k, polygons=len(scene.surfaces), before_s=float(np.median(ts[False])),
                   after_s=float(np.median(ts[True])), B_rel_maxdiff=d)  # fmt: skip
        for key in ("links", "patches", "skipped_receivers", "absorbed_power"):
            row[f"{key}_before"], row[f"{key}_after"] = a.stats[key], b.stats[key]
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
