"""Exact visibility weighted by the emitter's unshot radiosity, against the plain visible fraction.

Scene: figure2_area (floor, square occluder, area light) plus a reflecting wall beside the occluder: the
wall, lit unevenly by the light, is a secondary shooter whose M3 unshot radiosity is far from constant,
and the occluder casts its shadow on the floor. M3, float64, exact visibility; full global illumination.
For each eps the floor radiosity (48 x 48 points) of a solve with V weighted by U
(``exact.WEIGHT_UNSHOT = True``) and with the plain fraction is compared with a reference: the weighted
solve at ``--ref-eps`` (a plain one at that eps is printed too, to show the bias that does not shrink).
Second solve of each setting timed (compile apart).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_visibility_weighted.py --eps 1e-2,3e-3,1e-3 --ref-eps 1e-4
"""

from __future__ import annotations

import argparse

import numpy as np

import wavjax as wj
from wavjax.reference.exact import exact_direct_radiosity
from wavjax.scene import Scene
from wavjax.scenes import figure2_area, rectangle
from wavjax.visibility import exact as ex


def scene() -> Scene:
    base = figure2_area()
    wall = rectangle((3.2, 2.0, 0.9), (0.0, 0.0, 0.9), (0.0, 1.0, 0.0), reflectance=(0.8,) * 3, name="wall")
    return Scene(list(base.surfaces) + [wall], name="figure2_area_wall")


def solve(sc, eps, weighted, min_area):
    ex.WEIGHT_UNSHOT = weighted
    cfg = wj.SolverConfig(basis="M3", eps=eps, min_area=min_area, visibility="exact", dtype="float64")
    first = wj.solve(sc, cfg)
    sol = wj.solve(sc, cfg)
    return sol, first.stats["compile_seconds"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--eps", default="1e-2,3e-3,1e-3")
    ap.add_argument("--ref-eps", type=float, default=1e-4)
    ap.add_argument("--min-area", type=float, default=1e-4)
    a = ap.parse_args()
    wj.enable_x64()
    sc = scene()
    ref_sol, _ = solve(sc, a.ref_eps, True, a.min_area)
    pts = ref_sol.surface_points("floor", n=48)
    ref = ref_sol.radiosity(pts, "floor")
    plain_ref, _ = solve(sc, a.ref_eps, False, a.min_area)
    indirect = np.linalg.norm(ref - exact_direct_radiosity(sc, "floor", pts))
    diff = np.linalg.norm(plain_ref.radiosity(pts, "floor") - ref)
    print(
        f"reference: weighted, eps {a.ref_eps:g}, {ref_sol.stats['patches']} patches; plain at that eps differs by "
        f"{diff / np.linalg.norm(ref):.3e} of the floor radiosity, {diff / indirect:.3e} of its indirect part"
    )
    head = f"{'V':>9s} {'eps':>8s} {'solve s':>8s} {'compile':>8s} {'vis s':>7s} {'patches':>8s}"
    print(head + f" {'weighted pts':>12s} {'L2 err':>9s} {'w - p / indirect':>16s}")
    for eps in [float(e) for e in a.eps.split(",")]:
        prev = None
        for weighted in (False, True):
            sol, comp = solve(sc, eps, weighted, a.min_area)
            B = sol.radiosity(pts, "floor")
            err = np.linalg.norm(B - ref) / np.linalg.norm(ref)
            wp = "" if prev is None else f"{np.linalg.norm(B - prev) / indirect:16.3e}"
            prev = B
            v = sol.stats["visibility"]
            print(
                f"{'weighted' if weighted else 'plain':>9s} {eps:8.1e} {sol.stats['solve_seconds']:8.2f} {comp:8.2f} "
                f"{v.get('exact_kernel_seconds', 0.0):7.2f} {sol.stats['patches']:8d} "
                f"{v.get('exact_weighted_points', 0):12d} {err:9.3e} {wp}",
                flush=True,
            )


if __name__ == "__main__":
    main()
