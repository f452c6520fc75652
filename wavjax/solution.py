"""A solved radiosity: the patch trees with their coefficients, evaluation, save/load."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import shapely

from .basis import CHILD_OFFSETS, legendre_2d
from .config import SolverConfig
from .geometry import to_st
from .scene import Scene, SceneError

__all__ = ["Solution"]


class Solution:
    def __init__(self, scene: Scene, config: SolverConfig, hierarchy, stats: dict, links=None, history=None):
        self.scene = scene
        self.config = config
        self.hierarchy = hierarchy
        self.stats = stats
        self.links = links or []
        self.history = history or []

    # -- evaluation -----------------------------------------------------------------------------------------
    def locate(self, points: np.ndarray, surface) -> tuple[np.ndarray, np.ndarray]:
        """Leaf node containing each point and the point's (s, t) in that leaf: (i[N], f[N, 2])."""
        h = self.hierarchy
        si = self.scene.surface_index(surface)
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contain NaN or inf")
        root = int(h.roots[si])
        node = np.full(len(pts), root, np.int64)
        st = to_st(h.par(root), pts)
        while True:
            inner = h.n_children[node] > 0
            if not inner.any():
                return node, st
            for n in np.unique(node[inner]):
                sel = np.nonzero(node == n)[0]
                kids = h.children(int(n))
                if np.all(h.pull_idx[kids] < 8):  # regular 2x2 split
                    c = (st[sel, 0] >= 0.5).astype(int) + 2 * (st[sel, 1] >= 0.5).astype(int)
                    node[sel] = kids[c]
                    st[sel] = 2.0 * st[sel] - 2.0 * CHILD_OFFSETS[c]
                else:  # discontinuity pieces: the piece whose polygon holds the point
                    world = h.par(int(n)).point(st[sel, 0], st[sel, 1])
                    best = np.full(len(sel), -1)
                    dist = np.full(len(sel), np.inf)
                    for kid in kids:
                        kst = to_st(h.par(int(kid)), world)
                        sup = h.support[int(kid)]
                        geom = sup if sup is not None else shapely.box(0, 0, 1, 1)
                        d = shapely.distance(geom, shapely.points(kst))
                        better = d < dist
                        best[better], dist[better] = kid, d[better]
                    node[sel] = best
                    for kid in np.unique(best):
                        m = best == kid
                        st[sel[m]] = to_st(h.par(int(kid)), world[m])

    def radiosity(self, points, surface) -> np.ndarray:
        """Radiosity (W/m^2, RGB) at points on a surface (index or name), from the leaf wavelets: f[N, 3]."""
        h = self.hierarchy
        node, st = self.locate(points, surface)
        L = legendre_2d(h.k, st[:, 0], st[:, 1])
        return np.einsum("na,nac->nc", L, h.B[node]) / np.sqrt(h.area[node])[:, None]

    def surface_points(self, surface, n: int = 64, margin: float = 1e-6) -> np.ndarray:
        """A regular grid of n x n points over the real part of a surface: f[M, 3] (helper for errors)."""
        si = self.scene.surface_index(surface)
        h = self.hierarchy
        par = h.par(int(h.roots[si]))
        x = (np.arange(n) + 0.5) / n
        s, t = np.meshgrid(x, x, indexing="ij")
        st = np.stack([s.ravel(), t.ravel()], axis=1)
        sup = h.support[int(h.roots[si])]
        if sup is not None:
            st = st[shapely.contains_xy(sup, st[:, 0], st[:, 1])]
        return par.point(st[:, 0], st[:, 1])

    # -- display -----------------------------------------------------------------------------------------------
    def patch_arrays(self) -> dict:
        """Leaf patches for display: origin/u/v f[P,3], polygons (support in the patch's (s,t) or None),
        coeffs f[P,k*k,3] with B(s,t) = sum coeffs[i*k+j] L_i(s) L_j(t), order, surface_id.

        A leaf whose support has several parts (a concave input polygon cut by a regular split) gives one
        entry per part, all with the leaf's coefficients; a part with holes is given as its constrained
        Delaunay triangles (each an entry), since a display polygon is a single ring."""
        h = self.hierarchy
        leaves = h.leaves()
        leaves = leaves[~h.empty[leaves]]
        rows, polys = [], []
        for i in leaves:
            sup = h.support[int(i)]
            if sup is None:
                rows.append(i)
                polys.append(None)
                continue
            for part in shapely.get_parts(sup):
                if part.geom_type != "Polygon" or part.area <= 0:
                    continue
                rings = shapely.get_parts(shapely.constrained_delaunay_triangles(part)) if part.interiors else [part]
                for ring in rings:
                    rows.append(i)
                    polys.append(np.asarray(ring.exterior.coords)[:-1])
        rows = np.asarray(rows, dtype=np.int64)
        return dict(
            origin=h.origin[rows].copy(),
            u=h.u[rows].copy(),
            v=h.v[rows].copy(),
            polygons=polys,
            coeffs=h.B[rows] / np.sqrt(h.area[rows])[:, None, None],
            order=h.k,
            surface_id=h.surface[rows].copy(),
        )

    # -- save / load ------------------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write ``<path>.npz`` (arrays) and ``<path>.json`` (config, stats, scene); returns the npz path."""
        path = Path(path)
        h = self.hierarchy
        n = h.size
        arrays = {name: getattr(h, name)[:n] for name in h._array_names()}
        arrays["mats"] = np.stack(h.mats)
        arrays["roots"] = h.roots
        # hex WKB, exact: WKT rounds (6 decimals by default), which moves vertices and can make a
        # near-degenerate piece invalid after loading
        supports = [None if s is None else shapely.to_wkb(s, hex=True) for s in h.support]
        meta = {
            "config": self.config.to_dict(),
            "stats": self.stats,
            "supports": supports,
            "special_bytes": h.special_bytes,
            "scene": _scene_to_dict(self.scene),
        }
        npz = path.with_suffix(".npz")
        np.savez_compressed(npz, **arrays)
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
        return npz

    @classmethod
    def load(cls, path) -> Solution:
        from .hierarchy import Hierarchy

        path = Path(path)
        npz, js = path.with_suffix(".npz"), path.with_suffix(".json")
        for p in (npz, js):
            if not p.exists():
                raise ValueError(f"solution file {p} does not exist")
        meta = json.loads(js.read_text())
        scene = _scene_from_dict(meta["scene"])
        config = SolverConfig.from_dict(meta["config"])
        h = Hierarchy(scene, config.k, config.q)
        data = np.load(npz)
        n = len(data["area"])
        h._grow(n)
        h.size = n
        for name in h._array_names():
            getattr(h, name)[:n] = data[name]
        h.mats = list(data["mats"])
        h.roots = data["roots"]
        h.support = [None if s is None else _geometry(s) for s in meta["supports"]]
        h.special_bytes = meta["special_bytes"]
        return cls(scene, config, h, meta["stats"])


def _geometry(text: str):
    """A support saved as hex WKB (or as WKT, by files written before 2026-12-13)."""
    return shapely.from_wkt(text) if text[:1].isalpha() else shapely.from_wkb(text)  # hex WKB starts "01"


def _scene_to_dict(scene: Scene) -> dict:
    return {
        "name": scene.name,
        "surfaces": [
            dict(
                name=s.name,
                vertices=s.vertices.tolist(),
                reflectance=s.reflectance.tolist(),
                emission=s.emission.tolist(),
            )
            for s in scene.surfaces
        ],
        "point_lights": [
            dict(name=p.name, position=p.position.tolist(), intensity=p.intensity.tolist()) for p in scene.point_lights
        ],
    }


def _scene_from_dict(d: dict) -> Scene:
    from .scene import PointLight, Surface

    try:
        return Scene(
            [Surface(**s) for s in d["surfaces"]],
            [PointLight(**p) for p in d["point_lights"]],
            name=d.get("name", "scene"),
        )
    except (KeyError, TypeError) as exc:
        raise SceneError(f"saved scene is malformed: {exc}") from exc
