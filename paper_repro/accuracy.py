"""Accuracy of a figure's solves against the exact direct light, for the equal-time comparisons of [HA04].

A figure whose solves carry direct light only (every shot is a light: ``max_shots`` equal to the number of point
lights and emitting surfaces) can be compared with ``wavjax.reference.exact_direct_radiosity``: exact visibility
(the light clipped by every other polygon, point lights by exact segment tests) and Lambert's formula, no
quadrature. The comparison points are drawn uniformly by area over the receiving (non-emitting) surfaces, inside
the experiment's ``crop`` box when it has one (the part of the scene the figure looks at), with a fixed seed; the
error of a solve is the relative L2 norm over those points and the three channels,
``|B - B_ref| / |B_ref|``, the measure of ``figures/errtime``.

The reference (points and exact radiosity) is cached under ``runs/paper_cache/`` by a hash of the scene, the box,
the number of points and the seed.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

SEED = 20040621  # EGSR 2004


@dataclass
class DirectReference:
    """Comparison points per surface (name -> f[n, 3]) and the exact direct radiosity there (name -> f[n, 3])."""

    points: dict
    exact: dict

    @property
    def n_points(self) -> int:
        return sum(len(p) for p in self.points.values())

    def l2_error(self, solution) -> float:
        """Relative L2 error of ``solution.radiosity`` over every comparison point and channel."""
        num = den = 0.0
        for name, x in self.points.items():
            d = solution.radiosity(x, name) - self.exact[name]
            num += float(np.sum(d * d))
            den += float(np.sum(self.exact[name] ** 2))
        return float(np.sqrt(num / den)) if den > 0 else float("nan")


def check_direct_only(scene, max_shots, where: str) -> None:
    """ValueError (naming ``where``) unless the solves of ``scene`` with ``max_shots`` shots carry direct light only."""
    n_lights = len(scene.point_lights) + sum(s.is_emitter for s in scene.surfaces)
    if max_shots is None or int(max_shots) != n_lights:
        raise ValueError(
            f"{where}: error_points compares with the exact direct light, which needs max_shots = the number of "
            f"lights ({n_lights}, so that only the lights shoot); got max_shots = {max_shots!r}"
        )


def _reference_key(scene, box, n: int, seed: int) -> str:
    from wavjax.reference.converged import scene_digest

    return hashlib.sha256(f"{scene_digest(scene)} {box!r} {n} {seed}".encode()).hexdigest()[:16]


def sample_points(scene, n: int, box=None, seed: int = SEED) -> dict:
    """Points uniform by area over the receiving surfaces: about n over all of them, of which those inside
    box = {lo, hi} (when given) are kept: name -> f[k, 3].

    Each surface gets Poisson(n A_s / A) points in its polygon shrunk by 1e-6 of its size (rejection in its plane
    frame, so that every point passes the on-surface checks), kept where they lie in the box.
    """
    import shapely

    rng = np.random.default_rng(seed)
    recv = [s for s in scene.surfaces if not s.is_emitter]
    if not recv:
        raise ValueError("error_points: the scene has no receiving (non-emitting) surface")
    areas = np.array([s.area for s in recv])
    lo, hi = (np.asarray(box["lo"], float), np.asarray(box["hi"], float)) if box else (None, None)
    out = {}
    for s, a in zip(recv, areas, strict=True):
        k = int(rng.poisson(n * a / areas.sum()))
        if k == 0:
            continue
        centre, e1, e2 = s.frame
        size = float(np.sqrt(s.area))
        poly = shapely.Polygon(s.polygon2d).buffer(-1e-6 * size)
        if poly.is_empty:
            continue
        blo, bhi = np.asarray(poly.bounds[:2]), np.asarray(poly.bounds[2:])
        frac = max(poly.area / max(float(np.prod(bhi - blo)), 1e-300), 1e-3)
        uv = np.zeros((0, 2))
        while len(uv) < k:  # rejection sampling in the bounding rectangle
            cand = rng.uniform(blo, bhi, size=(int(1.5 * (k - len(uv)) / frac) + 8, 2))
            uv = np.concatenate([uv, cand[shapely.contains_xy(poly, cand[:, 0], cand[:, 1])]])
        x = centre + uv[:k, :1] * e1 + uv[:k, 1:] * e2
        if lo is not None:
            x = x[np.all((x >= lo) & (x <= hi), axis=1)]
        if len(x):
            out[s.name] = x
    if not out:
        raise ValueError("error_points: no comparison point falls on a receiving surface inside the crop box")
    return out


def direct_reference(scene, n: int, box=None, cache_dir=None, seed: int = SEED) -> DirectReference:
    """Comparison points and the exact direct radiosity there (cached in cache_dir when given)."""
    from wavjax.reference.exact import exact_direct_radiosity

    path = None
    if cache_dir is not None:
        path = cache_dir / f"direct_reference_{_reference_key(scene, box, n, seed)}.npz"
        if path.exists():
            with np.load(path) as z:
                names = [str(v) for v in z["names"]]
                return DirectReference(
                    {k: z[f"p{i}"] for i, k in enumerate(names)}, {k: z[f"b{i}"] for i, k in enumerate(names)}
                )
    points = sample_points(scene, n, box, seed)
    exact = {name: exact_direct_radiosity(scene, name, x) for name, x in points.items()}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"p{i}": points[k] for i, k in enumerate(points)} | {f"b{i}": exact[k] for i, k in enumerate(points)}
        np.savez(path, names=np.array(list(points)), **arrays)
    return DirectReference(points, exact)
