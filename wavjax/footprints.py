"""Contact footprints: the parts of a surface closed off by an object standing on it.

A block modelled without its bottom face (the Cornell box's blocks, most hand-built scenes) stands on the
floor with the bottom edges of its side faces in the floor's plane. The floor under it can neither receive
nor emit: nothing reaches it and what it would send lands on the back of the block's faces. Left in the
floor's support, a floor patch running under the block spreads its light over the hidden part and loses
that part's power into the block. ``find_footprints`` finds such regions from the geometry alone:

- faces are grouped into objects by shared edges (vertices welded within ``rtol`` x the scene's extent);
- an object qualifies when it is a consistently oriented 2-manifold whose open edges (used by one face)
  all lie in the plane of some other surface S, form closed simple loops there, and when all its vertices
  lie on S's front side (one at least strictly);
- the loops, seen from S's front, give the footprint: counter-clockwise loops (outward-facing faces
  enclose the region) minus clockwise ones (an inner wall around a hole). An object whose faces look
  inward (a room using S as its floor) has a clockwise loop only and cuts nothing;
- every surface coplanar with the loops and facing the object loses the footprint's part in it.

Closed objects (no open edge), open shapes whose open edges leave the plane, objects touching S only
along an edge or a point, and T-junctions between faces (edges that do not match end to end) cut nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely import affinity

from .geometry import cluster_points, to_st

__all__ = ["FOOTPRINT_RTOL", "Footprint", "Footprints", "find_footprints", "support_less_cut"]

FOOTPRINT_RTOL = 1e-6  # vertices closer than this times the scene's extent are one vertex; planes as close
CUT_RTOL = 1e-9  # a cut below this fraction of a surface's area is rounding, not a footprint


@dataclass(frozen=True)
class Footprint:
    """What one object cuts from one surface: its index, the object's face names, the cut part (a shapely
    polygon in the surface's plane frame, ``Surface.frame``) and its area."""

    surface: int
    faces: tuple[str, ...]
    polygon: shapely.Geometry
    area: float


@dataclass(frozen=True)
class Footprints:
    """The footprints of a scene (``find_footprints``)."""

    cuts: tuple[Footprint, ...]
    n_surfaces: int
    skipped: tuple[str, ...] = ()  # objects left uncut although their open edges lie in a surface's plane, and why

    def cut(self, i: int):
        """The union of the cuts on surface i (plane-frame polygon), None where nothing is cut."""
        parts = [c.polygon for c in self.cuts if c.surface == i]
        return shapely.union_all(parts) if parts else None

    def visible_polygon(self, scene, i: int):
        """Surface i's polygon less its footprints, in its plane frame (shapely)."""
        poly = shapely.Polygon(scene.surfaces[i].polygon2d)
        cut = self.cut(i)
        return poly if cut is None else shapely.difference(poly, cut)

    def visible_area(self, scene) -> np.ndarray:
        """f[S]: each surface's area less its footprints."""
        out = np.array([s.area for s in scene.surfaces], np.float64)
        for i in sorted({c.surface for c in self.cuts}):
            out[i] = float(self.visible_polygon(scene, i).area)
        return out

    def stats(self, scene) -> dict:
        """{"count": cuts, "area": total area cut, "surfaces": {name: area cut}, "skipped": objects left uncut
        (``skipped``)} (JSON-ready)."""
        per: dict[str, float] = {}
        for c in self.cuts:
            name = scene.surfaces[c.surface].name
            per[name] = per.get(name, 0.0) + c.area
        return {
            "count": len(self.cuts),
            "area": float(sum(per.values())),
            "surfaces": per,
            "skipped": len(self.skipped),
        }


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _loops(a: np.ndarray, b: np.ndarray, pos: np.ndarray) -> tuple[list[np.ndarray], str]:
    """Closed vertex loops of the directed edges a[i] -> b[i], or ([], why not) where a vertex has more or
    fewer than one edge out and one in (edges meeting at a pinch or a T-junction: not simple loops)."""
    out = np.bincount(a, minlength=len(pos))
    into = np.bincount(b, minlength=len(pos))
    bad = np.nonzero((out != into) | (out > 1))[0]
    if len(bad):
        return [], f"open edges at vertex {pos[bad[0]].tolist()} do not form simple loops"
    nxt = dict(zip(a.tolist(), b.tolist(), strict=True))
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        ring, u = [], start
        while u not in seen:
            seen.add(u)
            ring.append(u)
            u = nxt[u]
        loops.append(np.array(ring, np.int64))
    return loops, ""


def find_footprints(scene, rtol: float = FOOTPRINT_RTOL) -> Footprints:
    """The contact footprints of a scene (see the module docstring).

    Raises ValueError for a bad ``rtol`` and for a surface that a footprint would cover wholly (it would be
    left with no support), naming it. An object whose open edges lie in a surface's plane but do not form
    simple loops there (T-junctions, pinches) cuts nothing and is listed in ``Footprints.skipped``.
    """
    from .scene import Scene, SceneError

    if not isinstance(scene, Scene):
        raise ValueError(f"find_footprints: scene must be a wavjax Scene, got {type(scene).__name__}")
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not math.isfinite(rtol) or not 0 < rtol < 1e-2:
        raise ValueError(f"find_footprints: rtol must be a number in (0, 1e-2), got {rtol!r}")
    surfs = scene.surfaces
    n = len(surfs)
    if n < 2:
        return Footprints((), n, ())
    counts = np.array([len(s.vertices) for s in surfs])
    pts = np.concatenate([s.vertices for s in surfs])
    extent = max(float(np.ptp(pts, axis=0).max()), 1e-300)
    tol = rtol * extent
    lab = cluster_points(pts, rtol)  # welded vertex id: the smallest index of its cluster
    own = np.repeat(np.arange(n), counts)
    nxt = np.arange(len(pts)) + 1
    ends = np.cumsum(counts)
    nxt[ends - 1] = ends - counts  # each ring's last vertex closes onto its first
    ea, eb, es = lab, lab[nxt], own
    keep = ea != eb  # a collapsed edge joins nothing
    ea, eb, es = ea[keep], eb[keep], es[keep]
    lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
    key = lo * len(pts) + hi
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    # objects: surfaces joined by a shared edge
    _, at = np.unique(inv, return_index=True)
    graph = coo_matrix((np.ones(len(es)), (es, es[at][inv])), shape=(n, n))  # each use to the edge's first
    obj = connected_components(graph, directed=False)[1]
    # per edge: the directions it is used in (a closed, consistently oriented edge is used once each way)
    fwd = np.bincount(inv, weights=(ea < eb).astype(float), minlength=len(cnt))
    normals = np.stack([s.normal for s in surfs])
    offsets = np.einsum("sc,sc->s", normals, np.stack([s.frame[0] for s in surfs]))
    cuts: list[Footprint] = []
    skipped: list[str] = []  # objects with open edges in a surface's plane that are not simple loops
    for o in np.unique(obj):
        members = np.nonzero(obj == o)[0]
        e_obj = np.isin(es, members)
        k = np.unique(inv[e_obj])
        if (cnt[k] > 2).any() or ((cnt[k] == 2) & (fwd[k] != 1)).any():
            continue  # not an oriented 2-manifold: no inside to speak of
        open_e = e_obj & (cnt[inv] == 1)
        if not open_e.any():
            continue  # closed: it touches surfaces at most along its faces
        a, b = ea[open_e], eb[open_e]
        verts = np.unique(np.concatenate([a, b]))
        obj_pts = pts[np.isin(own, members)]
        d_open = np.abs(pts[verts] @ normals.T - offsets)  # f[V, S]
        d_obj = obj_pts @ normals.T - offsets
        host = (d_open.max(axis=0) <= tol) & (d_obj.min(axis=0) >= -tol) & (d_obj.max(axis=0) > tol)
        host[members] = False
        if not host.any():
            continue
        faces = tuple(surfs[int(m)].name for m in members)
        who = f"object of faces {', '.join(map(repr, faces[:6]))}{', ...' if len(faces) > 6 else ''}"
        loops, why = _loops(a, b, pts)
        if why:
            skipped.append(f"{who}: {why}")
            continue
        for i in np.nonzero(host)[0]:
            s = surfs[int(i)]
            c, e1, e2 = s.frame
            pos, neg = [], []
            for ring in loops:
                xy = np.stack([(pts[ring] - c) @ e1, (pts[ring] - c) @ e2], axis=1)
                if len(ring) < 3:
                    continue
                poly = shapely.Polygon(xy)
                if not poly.is_valid:
                    pos = neg = []
                    why = f"open edges in the plane of surface {s.name!r} cross ({shapely.is_valid_reason(poly)})"
                    skipped.append(f"{who}: {why}")
                    break
                (pos if _signed_area(xy) > 0 else neg).append(poly)
            if not pos:
                continue  # inward-looking faces: S is the object's own floor, not closed off
            foot = shapely.union_all(pos)
            if neg:
                foot = shapely.difference(foot, shapely.union_all(neg))
            surf_poly = shapely.Polygon(s.polygon2d)
            part = shapely.intersection(surf_poly, foot)
            area = float(part.area)
            if area <= CUT_RTOL * s.area:
                continue
            if s.area - area <= CUT_RTOL * s.area:
                raise SceneError(
                    f"surface {s.name!r} lies wholly in the footprint of the {who} (it would keep no support); "
                    "remove it or solve with SolverConfig(footprints=False)"
                )
            cuts.append(Footprint(int(i), faces, part, area))
    return Footprints(tuple(cuts), n, tuple(skipped))


def support_less_cut(surface, par, support, cut):
    """A root's support in its parallelogram's (s, t) (None: the whole parallelogram) less a cut given in the
    surface's plane frame: a shapely polygon or multipolygon in (s, t)."""
    c, e1, e2 = surface.frame
    o, a, b = to_st(par, np.stack([c, c + e1, c + e2]))
    cut_st = affinity.affine_transform(cut, [*(a - o)[:1], *(b - o)[:1], *(a - o)[1:], *(b - o)[1:], *o])
    base = shapely.box(0.0, 0.0, 1.0, 1.0) if support is None else support
    return shapely.normalize(shapely.difference(base, cut_st))
