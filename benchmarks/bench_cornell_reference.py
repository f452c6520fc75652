"""Closed Cornell box (wavjax.scenes.cornell_box): radiosity error of the triangle and quad variants against
a Mitsuba 3 path-traced reference at the same points.

Points: an n x n grid of cell centres on the floor, back wall, right wall and tall block's top (the quad
variant's faces; in the triangle variant each point goes to the triangle of the face that holds it), less
the points under the blocks (``wavjax.footprints``: no light reaches them; Mitsuba's probe starts inside the
block there). The
reference is Mitsuba's unbounded path tracer (``wavjax.compare.mitsuba_radiosity``, llvm variant) on the
quad variant, whose geometry is the same room; its own noise (standard error over the points, relative
L2) is printed beside it. Prints, per variant, the relative L2 error of wavjax's radiosity (float64, ray
visibility) over all points. Run from the repository root:

    .venv/bin/python benchmarks/bench_cornell_reference.py [--basis M1] [--eps 0.05] [--min-area 0.01]
        [--variants triangles,quads] [--jax-cache DIR]

To measure another version of the library, put its ``wavjax`` first on PYTHONPATH.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import shapely

import wavjax as wj
from wavjax.compare import mitsuba_radiosity
from wavjax.footprints import find_footprints
from wavjax.scenes import cornell_box

FACES = ("floor", "back", "right", "tall_top")


def grid_points(surface, n: int) -> np.ndarray:
    """Cell centres of an n x n grid on a planar quad (bilinear in its corners): f[n*n, 3]."""
    v = surface.vertices
    s = (np.arange(n) + 0.5) / n
    S, T = (a.ravel()[:, None] for a in np.meshgrid(s, s, indexing="ij"))
    return (1 - S) * (1 - T) * v[0] + S * (1 - T) * v[1] + S * T * v[2] + (1 - S) * T * v[3]


def _in_triangle(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    inside = np.ones(len(p), bool)
    for i in range(3):
        a, b = tri[i], tri[(i + 1) % 3]
        inside &= np.cross(b - a, p - a) @ n >= -1e-12 * (n @ n)
    return inside


def visible(scene, face: str, p: np.ndarray) -> np.ndarray:
    """The points of p on a face that lie outside its footprints (``wavjax.footprints``)."""
    i = scene.surface_index(face)
    cut = find_footprints(scene).cut(i)
    if cut is None:
        return p
    c, e1, e2 = scene.surfaces[i].frame
    inside = shapely.contains_xy(cut, (p - c) @ e1, (p - c) @ e2)
    print(f"{face}: {int(inside.sum())} of {len(p)} points under a block left out")
    return p[~inside]


def radiosity(sol, scene, points: dict) -> np.ndarray:
    """wavjax's radiosity at each face's points, stacked in FACES order: f[N, 3]."""
    by_name = {s.name: s for s in scene.surfaces}
    out = []
    for face, p in points.items():
        if face in by_name:
            out.append(np.asarray(sol.radiosity(p, face)))
            continue
        B = np.full((len(p), 3), np.nan)
        for tag in ("a", "b"):
            tri = by_name[f"{face}_{tag}"]
            sel = _in_triangle(p, tri.vertices) & np.isnan(B[:, 0])
            if sel.any():
                B[sel] = np.asarray(sol.radiosity(p[sel], tri.name))
        assert not np.isnan(B).any(), face
        out.append(B)
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--basis", default="M1")
    ap.add_argument("--eps", type=float, default=0.05)
    ap.add_argument("--min-area", type=float, default=0.01)
    ap.add_argument("--n", type=int, default=8, help="grid points per side of each face")
    ap.add_argument("--spp", type=int, default=4096, help="Mitsuba samples per point")
    ap.add_argument(
        "--variants",
        default="triangles,quads",
        help="comma-separated: triangles, quads (one per process to run both at once)",
    )
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    ap.add_argument("--save", default=None, help="npz file: the points, the reference and each variant's radiosity")
    args = ap.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in ("triangles", "quads")]
    if bad or not variants:
        raise ValueError(f"--variants: expected triangles and/or quads, got {args.variants!r}")
    wj.enable_x64()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    quad = cornell_box(False)
    faces = {s.name: s for s in quad.surfaces}
    points = {f: visible(quad, f, grid_points(faces[f], args.n)) for f in FACES}
    t0 = time.perf_counter()
    ref = mitsuba_radiosity(quad, points, args.spp, seed=1)
    R = np.concatenate([ref.values[f] for f in FACES])
    noise = np.linalg.norm(np.concatenate([ref.stderr[f] for f in FACES])) / np.linalg.norm(R)
    print(f"reference: Mitsuba {ref.variant}, {args.spp} spp, {len(R)} points, noise {noise:.2%} (L2 of the standard")
    print(f"  error over the points), {time.perf_counter() - t0:.0f} s")
    print("variant    basis  eps     min_area  rel. L2 vs reference  escaped / emitted (G)  patches  seconds")
    saved = {}
    for triangles in [v == "triangles" for v in variants]:
        scene = cornell_box(triangles)
        t0 = time.perf_counter()
        cfg = wj.SolverConfig(basis=args.basis, dtype="float64", eps=args.eps, min_area=args.min_area)
        sol = wj.solve(scene, cfg)
        B = radiosity(sol, scene, points)
        err = np.linalg.norm(B - R) / np.linalg.norm(R)
        st = sol.stats
        lost = st["escaped_power"][1] / st["emitted_power"][1]
        name = "triangles" if triangles else "quads"
        print(
            f"{name:10s} {args.basis:5s}  {args.eps:<6g}  {args.min_area:<8g}  {err:20.2%}  {lost:21.2%}  "
            f"{st['patches']:7d}  {time.perf_counter() - t0:7.0f}",
            flush=True,
        )
        sizes = np.cumsum([0] + [len(points[f]) for f in FACES])
        per_face = []
        for f, a, b in zip(FACES, sizes[:-1], sizes[1:], strict=True):
            d, r = B[a:b] - R[a:b], R[a:b]
            per_face.append(f"{f} {np.linalg.norm(d) / np.linalg.norm(r):.2%} (mean {np.mean(d) / np.mean(r):+.2%})")
        print("  per face, rel. L2 (mean difference):", ", ".join(per_face), flush=True)
        saved[name] = B
        if args.save:
            np.savez(args.save, R=R, stderr=np.concatenate([ref.stderr[f] for f in FACES]), sizes=sizes, **saved)


if __name__ == "__main__":
    main()
