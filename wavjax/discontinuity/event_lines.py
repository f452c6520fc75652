"""EV and VE event lines inside the penumbra of an area light [HA04 3.3, 3.2.4] (numpy + shapely).

Inside a penumbra the visible part of a polygonal light, seen from a receiver point X, changes its shape
(a light vertex enters or leaves the projected occluder, or a projected occluder vertex crosses a light
edge) along the traces on the receiver plane of two kinds of event wedges:

* EV: a light vertex l and an occluder edge (a, b): the plane (l, a, b) beyond the edge; its trace is the
  shadow of the edge seen from l, the segment between the projections of a and b from l.
* VE: a light edge (l1, l2) and an occluder vertex p: the plane (l1, l2, p) beyond p; its trace is the
  segment between the projections of p from l1 and from l2.

Across such a line the irradiance is continuous but one of its derivatives jumps (the first where the
occluder edge is parallel to the light edge it slides along, else the second). Between them it is smooth
(the contour integral of Lambert's formula over a polygon of fixed topology), so a polynomial basis fits
each piece with few leaves. The umbra and outer shadow boundaries are events of the same kinds; they are
``shadow_regions``' job, and the lines here are only the parts strictly inside the penumbra.

All lines are in the (s, t) plane of the receiver parallelogram, as ``shadow_regions`` returns its regions.
Occluders are taken as given polygons (their own vertices and edges: a triangulation's inner edges are no
events); each is first clipped to the slab strictly between the receiver plane and the light's plane.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString
from shapely.geometry.base import BaseGeometry

from wavjax.checks import finite_array
from wavjax.geometry import Parallelogram, newell_normal, to_st

__all__ = ["event_lines", "event_segments"]

_HEIGHT_RTOL = 1e-6  # an occluder point this close (relative) to a light vertex's height projects nowhere finite


def _clip_below(p: np.ndarray, h: np.ndarray, limit: float, closed: bool) -> np.ndarray:
    """The part of polygon (closed) or segment p f[k, 3] whose heights h f[k] are <= limit (Sutherland-Hodgman)."""
    g = limit - h
    if np.all(g >= 0):
        return p
    out = []
    n = len(p)
    for i in range(n if closed else n - 1):
        j = (i + 1) % n
        if g[i] >= 0:
            out.append(p[i])
        if (g[i] >= 0) != (g[j] >= 0):
            out.append(p[i] + (p[j] - p[i]) * (g[i] / (g[i] - g[j])))
    if not closed and g[-1] >= 0:
        out.append(p[-1])
    return np.array(out).reshape(-1, 3)


def _project(src: np.ndarray, pts: np.ndarray, n_r: np.ndarray, d_r: float) -> np.ndarray:
    """Projections from the point src through pts f[k, 3] onto the receiver plane n_r.x = d_r (pts lower than src)."""
    hs = src @ n_r - d_r
    hp = pts @ n_r - d_r
    t = hs / (hs - hp)
    return src + t[:, None] * (pts - src)


def event_segments(receiver: Parallelogram, light, occluders: list) -> list[tuple[str, np.ndarray]]:
    """Every EV and VE event trace on the receiver plane, unclipped: [(kind "EV" | "VE", st f[2, 2])].

    light: a planar polygon f[m, 3] (area light, facing the receiver); occluders: planar polygons f[k, 3].
    An occluder's part outside the slab between the receiver plane and the light is dropped (behind the
    receiver it hides nothing, at or above a light vertex's height its wedge does not reach the receiver).
    Raises ValueError naming the culprit for malformed input or a light not wholly in front of the receiver.
    """
    if not isinstance(receiver, Parallelogram):
        raise ValueError(f"receiver: expected a Parallelogram, got {type(receiver).__name__}")
    L = finite_array(light, "light", ("k", 3), min_rows=3, rows="vertices")
    occ = [finite_array(p, f"occluders[{i}]", ("k", 3), min_rows=3, rows="vertices") for i, p in enumerate(occluders)]
    n_r = receiver.normal
    d_r = float(n_r @ receiver.origin)
    scale = float(np.ptp(np.concatenate([receiver.corners, L] + occ), axis=0).max())
    hl = L @ n_r - d_r
    if np.min(hl) <= 1e-9 * scale:
        raise ValueError("light: every vertex must lie strictly in front of the receiver plane")
    nl = newell_normal(L)
    if float(nl @ n_r) >= 0:
        raise ValueError("light: it must face the receiver (its vertices counter-clockwise seen from it)")
    out: list[tuple[str, np.ndarray]] = []
    m = len(L)
    for p in occ:
        hp = p @ n_r - d_r
        keep = _clip_below(p, -hp, 0.0, closed=True)  # nothing behind the receiver: keep -h <= 0
        if len(keep) < 3:
            continue
        hk = keep @ n_r - d_r
        if np.max(hk) <= 1e-9 * scale:
            continue  # lies on the receiver: hides nothing
        k = len(keep)
        for i in range(m):  # EV: light vertex i, occluder edge (j, j + 1)
            limit = (1.0 - _HEIGHT_RTOL) * hl[i]
            for j in range(k):
                seg = keep[[j, (j + 1) % k]]
                seg = _clip_below(seg, seg @ n_r - d_r, limit, closed=False)
                if len(seg) == 2:
                    out.append(("EV", to_st(receiver, _project(L[i], seg, n_r, d_r))))
        for i in range(m):  # VE: light edge (i, i + 1), occluder vertex j
            edge = L[[i, (i + 1) % m]]
            for j in range(k):
                he = edge @ n_r - d_r
                e2 = _clip_below(edge, -he, -(hk[j] + _HEIGHT_RTOL * max(hk[j], 1e-300) + 1e-12 * scale), closed=False)
                if len(e2) != 2:
                    continue
                ends = np.stack([_project(e, keep[j][None], n_r, d_r)[0] for e in e2])
                out.append(("VE", to_st(receiver, ends)))
    return out


def event_lines(receiver: Parallelogram, light, occluders: list, penumbra: BaseGeometry) -> list[LineString]:
    """The EV / VE event lines strictly inside ``penumbra`` (a polygonal geometry in the receiver's (s, t), e.g.
    ``shadow_regions(...).penumbra``): LineStrings in (s, t).

    Each trace is clipped on its own (lines are not noded at their crossings: a split follows a whole trace);
    the parts along the penumbra's own boundary (the umbra's and the shadow's edges, themselves events) are
    removed; so are pieces shorter than 1e-9 of the domain, and a trace repeated by another wedge.
    """
    if not isinstance(penumbra, BaseGeometry):
        raise ValueError(f"penumbra: expected a shapely geometry, got {type(penumbra).__name__}")
    segs = event_segments(receiver, light, occluders)
    if not segs or penumbra.is_empty:
        return []
    lines = shapely.linestrings(np.stack([s for _, s in segs]))
    lines = lines[shapely.length(lines) > 0]
    if not len(lines):
        return []
    size = max(float(np.sqrt(penumbra.area)), 1e-300)
    tol = 1e-9 * max(size, 1.0)
    inner = shapely.intersection(lines, penumbra)
    inner = shapely.difference(inner, shapely.buffer(penumbra.boundary, tol))
    parts = [g for g in shapely.get_parts(inner) if g.geom_type in ("LineString", "MultiLineString")]
    flat = [q for g in parts for q in shapely.get_parts(g)]
    out, seen = [], set()
    for q in flat:  # each trace once (two wedges can have the same trace: parallel edges)
        if q.is_empty or q.length <= tol:
            continue
        xy = np.asarray(q.coords)
        key = tuple(sorted(map(tuple, np.round(xy[[0, -1]] / tol).astype(np.int64).tolist())))
        if key not in seen:
            seen.add(key)
            out.append(q)
    return out
