"""Galerkin solves of the Cornell MGF box with and without ``exact_power.DETAIL_CHECK`` (partly occluded links
from inner emitters refused where the emitter's function misses its leaves' light by more than ``level_tol``),
in one process, interleaved after one warm-up: escaped / emitted power, relative L2 error against the converged
reference of ``bench_galerkin.py`` (read from its cache: build it first with that script's ``--ref-only``),
process CPU and wall seconds, links, passes. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python -u benchmarks/bench_cornell_detail_ab.py --eps 0.1,0.05 [--repeat 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import wavjax as wj
from wavjax import exact_power
from wavjax.reference.converged import relative_l2, sample_points

sys.path.insert(0, str(Path(__file__).parent))
import bench_galerkin as bg  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="configs/scenes/cornell_box.mgf")
    ap.add_argument("--eps", default="0.1,0.05")
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--ref-eps", type=float, default=4e-3)
    ap.add_argument("--ref-cache", default="/tmp/power/cornell")
    args = ap.parse_args()
    wj.enable_compilation_cache()
    scene = wj.load_scene(args.scene)
    pts = sample_points(scene, [s.name for s in scene.surfaces if not s.is_emitter], 16)
    ref, _, _ = bg._reference(scene, pts, argparse.Namespace(ref_eps=args.ref_eps, n=16, ref_cache=args.ref_cache))
    eps_list = [float(e) for e in args.eps.split(",")]
    cfg = wj.SolverConfig(
        method="galerkin",
        basis=args.basis,
        eps=eps_list[0],
        min_area=args.min_area,
        dtype="float32",
        oracle_area="reach",
    )
    t = time.perf_counter()
    wj.solve(scene, cfg)  # warm-up: compiles
    print(f"warm-up: {time.perf_counter() - t:.1f} s", flush=True)
    for eps in eps_list:
        for _ in range(args.repeat):
            for check in (False, True):
                exact_power.DETAIL_CHECK = check
                c0, t0 = time.process_time(), time.perf_counter()
                sol = wj.solve(scene, cfg.replace(eps=eps))
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                st = sol.stats
                esc = np.sum(st["escaped_power"]) / np.sum(st["emitted_power"])
                err = relative_l2(bg._values(sol, pts), ref)
                print(
                    f"eps {eps:g} detail_check {check!s:5s} wall {wall:6.1f} cpu {cpu:6.1f} err {err:.3%} "
                    f"escaped {esc:.3%} patches {st['patches']} links {st['links']} passes {st['passes']}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
