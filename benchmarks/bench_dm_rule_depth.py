"""Whether a coarser rule over the discontinuity pieces' supports (``polygon_power.POLY_DEPTH`` levels of cells,
2 now: 16 cells x 9 nodes over a whole node; 1: 4 cells) is still exact enough for the oracle's power checks
(issue 19: DM CPU with area lights), on the cube under three coloured area lights, M3 + DM, float32, ray.

``--part error``: one DM solve at depth 2, every batch of ``polygon_power.node_link_power`` with node rules
(leaf and clipped rules are not depth-dependent here and are left out) computed again with depth 1 and depth 3
rules; per link, the largest |P_d - P_3| over the emitter's basis rows relative to the largest |P_3|: quantiles,
and sum |error| / sum |P| over the batch rows. ``--part solves``: warm DM solves at depth 2 and 1 interleaved
(after a warm-up round), CPU s, patches, links, KB, and on the black-cube variant (bench_visibility.py's
``cube_black``, whose floor radiosity is the direct light alone) the floor's relative L2 error against
``exact_direct_radiosity``. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_rule_depth.py --part error,solves [--eps 1e-3]
        [--jax-cache DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy
sys.path.insert(0, str(ROOT / "benchmarks"))

import wavjax as wj  # noqa: E402
from wavjax import polygon_power  # noqa: E402
from wavjax.reference.exact import exact_direct_radiosity  # noqa: E402

CUBE = ROOT / "configs/scenes/cube_rgb_area.toml"
DEPTH_FNS = ("_support_rule", "_support_rules", "whole_rule")  # their default depth is bound at definition


def _set_depth(d: int) -> None:
    for f in DEPTH_FNS:
        getattr(polygon_power, f).__defaults__ = (d,)


def _cfg(eps, min_area):
    return wj.SolverConfig(
        basis="M3", dtype="float32", discontinuities=True, visibility="ray", eps=eps, min_area=min_area
    )


def part_error(eps, min_area):
    orig = polygon_power.node_link_power
    rec, counted = {1: [], 2: []}, [0, 0]

    def wrapped(h, supports, r_idx, e_idx, U_e, e_rule, q, e_cut=None):
        out = orig(h, supports, r_idx, e_idx, U_e, e_rule, q, e_cut)
        st, w = polygon_power.rules(h, e_idx, "node", q)
        if st.shape != e_rule[0].shape or not (np.array_equal(st, e_rule[0]) and np.array_equal(w, e_rule[1])):
            counted[0] += len(r_idx)  # a leaf or clipped rule: left out
            return out
        saved, res = getattr(h, "_poly_rules", None), {}
        for d in (1, 3):
            h._poly_rules = (q, {})  # the hierarchy's rule cache, emptied for depth d and put back after
            _set_depth(d)
            try:
                res[d] = orig(h, supports, r_idx, e_idx, U_e, polygon_power.rules(h, e_idx, "node", q), q, e_cut)
            finally:
                _set_depth(polygon_power.POLY_DEPTH)
                h._poly_rules = saved
        ref = res[3]
        scale = np.abs(ref).max(axis=1)
        ok = np.isfinite(scale) & (scale > 0)
        for d, val in ((1, res[1]), (2, out)):
            e = np.abs(val - ref).max(axis=1)
            rec[d].append(np.stack([e[ok] / scale[ok], e[ok], scale[ok]], 1))
        counted[1] += len(r_idx)
        return out

    polygon_power.node_link_power = wrapped
    try:
        wj.solve(wj.load_scene(CUBE), _cfg(eps, min_area))
    finally:
        polygon_power.node_link_power = orig
    print(f"cube, eps {eps:g}: node-rule links compared {counted[1]}, leaf / clipped-rule links left out {counted[0]}")
    for d in (1, 2):
        a = np.concatenate(rec[d])
        rel = a[:, 0]
        q = ", ".join(f"p{int(p * 100)} {np.quantile(rel, p):.1e}" for p in (0.5, 0.9, 0.99))
        print(f"depth {d} vs 3: {q}, max {rel.max():.1e}; sum |err| / sum |P| {a[:, 1].sum() / a[:, 2].sum():.1e}")


def part_solves(eps, min_area):
    from bench_visibility import cube_black

    scenes = {"cube_black (floor L2)": cube_black(), "cube_rgb_area": wj.load_scene(CUBE)}
    print("| scene | depth | CPU s | patches | leaves | links | KB | floor L2 vs exact |")
    print("|---|---|---|---|---|---|---|---|")
    for name, scene in scenes.items():
        pts = ref = None
        for rnd in range(2):
            for d in (2, 1):
                _set_depth(d)
                try:
                    t0 = time.process_time()
                    sol = wj.solve(scene, _cfg(eps, min_area))
                    t = time.process_time() - t0 - sol.stats["compile_seconds"]
                finally:
                    _set_depth(polygon_power.POLY_DEPTH)
                if rnd == 0:
                    continue
                err = ""
                if name.startswith("cube_black"):
                    if pts is None:
                        pts = sol.surface_points("floor", n=64)
                        ref = exact_direct_radiosity(scene, "floor", pts)
                    B = sol.radiosity(pts, "floor")
                    err = f"{float(np.linalg.norm(B - ref) / np.linalg.norm(ref)):.4e}"
                s = sol.stats
                print(f"| {name} | {d} | {t:.2f} | {s['patches']} | {s['leaves']} | {s['links']} | "
                      f"{s['memory_bytes'] / 1024:.1f} | {err} |", flush=True)  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="error,solves")
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--min-area", type=float, default=2e-3)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    for part in args.part.split(","):
        {"error": part_error, "solves": part_solves}[part](args.eps, args.min_area)
        print()


if __name__ == "__main__":
    main()
