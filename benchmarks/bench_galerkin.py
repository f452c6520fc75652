"""Time to 5 %, 2 %, 1 % relative L2 error on a closed Cornell-like box, full global illumination:
galerkin (stored links, GMRES) vs shooting, per basis, compile time printed apart.

Scene: a closed 1 m box (white floor, ceiling, back and front walls, red left and green right walls),
two boxes on the floor, a 0.25 m square lamp under the ceiling: 20 input polygons, nothing escapes
except through the lamp's black back side. Reference: galerkin M3 in float64 at ``--ref-eps``
(min_area as small), checked against the same at twice the eps (the change is printed). Error:
relative L2 over a 16 x 16 grid on every non-emitting surface (wavjax.reference.converged).
Each setting is solved twice in one process; the second run has every kernel compiled. Prints
figures, asserts nothing.

    .venv/bin/python benchmarks/bench_galerkin.py [--bases M3] [--eps 0.1,0.03,0.01] [--ref-eps 5e-4]

``--scene configs/scenes/cornell_box.mgf`` (any file ``wj.load_scene`` reads) solves that scene instead;
``--min-area`` sets the swept runs' min_area (the reference's stays ``--ref-eps``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import jax
import numpy as np

import wavjax as wj
from wavjax.reference.converged import relative_l2, sample_points
from wavjax.scene import scene_digest
from wavjax.scenes import box_faces, rectangle


def closed_cornell() -> wj.Scene:
    white, red, green = (0.75,) * 3, (0.63, 0.06, 0.04), (0.15, 0.48, 0.09)
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=white, skip=("west", "east"))
    faces += box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=red, skip=_all_but("west"))
    faces += box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=green, skip=_all_but("east"))
    faces += box_faces(
        (0.15, 0.55, 0), (0.45, 0.85, 0.6), inward=False, prefix="tall_", reflectance=white, skip=("bottom",)
    )
    faces += box_faces(
        (0.55, 0.15, 0), (0.85, 0.45, 0.3), inward=False, prefix="short_", reflectance=white, skip=("bottom",)
    )
    lamp = rectangle(
        (0.5, 0.5, 0.995), (0.125, 0, 0), (0, -0.125, 0), reflectance=(0, 0, 0), emission=(40,) * 3, name="lamp"
    )
    return wj.Scene(faces + [lamp], name="closed_cornell")


def _all_but(face: str) -> tuple[str, ...]:
    return tuple(f for f in ("bottom", "top", "south", "north", "west", "east") if f != face)


def _values(sol, pts: dict) -> np.ndarray:
    return np.concatenate([sol.radiosity(p, s) for s, p in pts.items()])


def _reference(scene: wj.Scene, pts: dict, args) -> tuple[np.ndarray, np.ndarray, float]:
    """Galerkin M3 float64 at ref_eps and at twice it, at pts; read from / written to ``--ref-cache``."""
    key = hashlib.sha256(json.dumps([scene_digest(scene), args.ref_eps, args.n, sorted(pts)]).encode()).hexdigest()[:16]
    path = Path(args.ref_cache) / f"bench_galerkin-{scene.name}-{key}.npz" if args.ref_cache else None
    if path is not None and path.exists():
        z = np.load(path)
        return z["ref"], z["coarse"], float(z["seconds"])
    # JAX's 64-bit mode also changes float32 solves' host arithmetic: with --ref-cache, build the reference
    # with --ref-only first, so that the swept runs start with it off
    wj.enable_x64()
    t0 = time.perf_counter()
    ref_cfg = wj.SolverConfig(method="galerkin", eps=args.ref_eps, min_area=args.ref_eps, dtype="float64")
    ref = _values(wj.solve(scene, ref_cfg), pts)
    coarse = _values(wj.solve(scene, ref_cfg.replace(eps=2 * args.ref_eps)), pts)
    seconds = time.perf_counter() - t0
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, ref=ref, coarse=coarse, seconds=seconds)
    return ref, coarse, seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bases", default="M3")
    ap.add_argument("--methods", default="galerkin,shooting")
    ap.add_argument("--eps", default="0.1,0.03,0.01,0.003")
    ap.add_argument("--ref-eps", type=float, default=5e-4)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--scene", default=None, help="a scene file (MGF, .rad, TOML) instead of the built-in box")
    ap.add_argument("--min-area", type=float, default=1e-4)
    ap.add_argument("--oracle-areas", default="reach", help="SolverConfig.oracle_area values to compare: reach,scene")
    ap.add_argument("--ref-cache", default=None, help="folder for the reference values (computed once per setting)")
    ap.add_argument("--ref-only", action="store_true", help="build (or read) the reference and stop")
    ap.add_argument(
        "--jax-cache", action="store_true", help="JAX's persistent compilation cache on (the compile column shrinks)"
    )
    args = ap.parse_args()
    if args.jax_cache:
        wj.enable_compilation_cache()
    scene = closed_cornell() if args.scene is None else wj.load_scene(args.scene)
    names = [s.name for s in scene.surfaces if not s.is_emitter]
    pts = sample_points(scene, names, args.n)
    ref, coarse, ref_s = _reference(scene, pts, args)
    print(
        f"{scene.name}: {len(scene.surfaces)} surfaces; reference galerkin M3 eps {args.ref_eps:g} float64 "
        f"({ref_s:.0f} s), change vs eps x2: {relative_l2(coarse, ref):.2%}"
    )
    if args.ref_only:
        return
    if jax.config.jax_enable_x64 and args.dtype == "float32":
        print("note: JAX's 64-bit mode is on (the reference was built in this process)")
    print(
        f"{'method':9s} {'area':6s} {'basis':5s} {'eps':>7s} {'solve s':>8s} {'compile':>8s} {'patches':>8s} "
        f"{'links':>8s} {'L2 err':>7s}"
    )
    for method, area in ((m, a) for m in args.methods.split(",") for a in args.oracle_areas.split(",")):
        for basis in args.bases.split(","):
            reached = {}
            for eps in (float(e) for e in args.eps.split(",")):
                cfg = wj.SolverConfig(
                    method=method, basis=basis, eps=eps, min_area=args.min_area, dtype=args.dtype, oracle_area=area
                )
                compile_s = wj.solve(scene, cfg).stats["compile_seconds"]  # the first run compiles
                sol = wj.solve(scene, cfg)
                s = sol.stats
                err = relative_l2(_values(sol, pts), ref)
                print(
                    f"{method:9s} {area:6s} {basis:5s} {eps:7.3g} {s['solve_seconds']:8.2f} {compile_s:8.2f} "
                    f"{s['patches']:8d} {s['links']:8d} {err:7.2%}",
                    flush=True,
                )
                for goal in (0.05, 0.02, 0.01):
                    if err <= goal and goal not in reached:
                        reached[goal] = s["solve_seconds"]
            print(
                f"  {method} {area} {basis}: time to "
                + ", ".join(
                    f"{g:.0%}: {reached[g]:.2f} s" if g in reached else f"{g:.0%}: not reached"
                    for g in (0.05, 0.02, 0.01)
                )
            )


if __name__ == "__main__":
    main()
