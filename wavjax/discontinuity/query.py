"""Point queries against shadow regions: lit / penumbra / umbra, and on-discontinuity tests.

Both queries are vectorised over points. The regions are shapely-prepared (GEOS
builds an edge index, so a point-in-polygon test costs O(log n) expected in the
number of region edges) and the boundary lines go into an STRtree of segments.
"""

from __future__ import annotations

import numpy as np
import shapely

from wavjax.checks import finite_array
from wavjax.discontinuity.events import ShadowRegions

__all__ = ["LIT", "PENUMBRA", "UMBRA", "RegionQuery"]

LIT, PENUMBRA, UMBRA = 0, 1, 2


def _points(st) -> np.ndarray:
    return finite_array(st, "st", ("N", 2))


class RegionQuery:
    """Classify (s, t) points of a receiver against its ShadowRegions.

    The regions are copied and prepared once; queries do not modify them.
    """

    def __init__(self, regions: ShadowRegions):
        if not isinstance(regions, ShadowRegions):
            raise ValueError(f"regions: expected ShadowRegions, got {type(regions).__name__}")
        self.regions = regions
        self._umbra = shapely.from_wkb(shapely.to_wkb(regions.umbra))
        self._penumbra = shapely.from_wkb(shapely.to_wkb(regions.penumbra))
        shapely.prepare(self._umbra)
        shapely.prepare(self._penumbra)
        # One tree entry per segment keeps each distance query local.
        segs = []
        for line in regions.boundaries:
            c = np.asarray(line.coords)
            segs.extend(shapely.linestrings(np.stack([c[:-1], c[1:]], axis=1)))
        self._segments = np.array(segs, dtype=object)
        self._tree = shapely.STRtree(self._segments) if len(segs) else None

    def classify(self, st) -> np.ndarray:
        """0 lit, 1 penumbra, 2 umbra for each point st f[N, 2]: i[N].

        Interior semantics (shapely ``contains``): a point exactly on a region's
        boundary counts as outside it.
        """
        st = _points(st)
        out = np.full(len(st), LIT, dtype=np.int64)
        if not self._penumbra.is_empty:
            out[shapely.contains_xy(self._penumbra, st[:, 0], st[:, 1])] = PENUMBRA
        if not self._umbra.is_empty:
            out[shapely.contains_xy(self._umbra, st[:, 0], st[:, 1])] = UMBRA
        return out

    def on_boundary(self, st, tol: float) -> np.ndarray:
        """Whether each point st f[N, 2] lies within distance tol (in s, t units) of a discontinuity: bool[N]."""
        st = _points(st)
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"tol must be a number >= 0, got {tol!r}")
        out = np.zeros(len(st), dtype=bool)
        if self._tree is None or len(st) == 0:
            return out
        pts = shapely.points(st)
        idx = self._tree.query(pts, predicate="dwithin", distance=tol)
        out[np.unique(idx[0])] = True
        return out
