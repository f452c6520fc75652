"""Visibility samples of an emitter whose real support has holes: a stratified rule over the support itself.

The ray backend's visible fraction weighs stratified samples of the emitter (one per cell of an n x n grid
on its (s, t) square). With a 0/1 mask at the cell centres a support keeps only the cells whose centre it
covers. Around a hole this drops the whole ring of cells the hole's edge cuts, and where the hole is an
object's footprint (``wavjax.footprints``) that ring is exactly the part of the emitter the object hides
most: the visible fraction came out too large (a floor around a block: 3.5 % of the shot over-delivered).
Here each cell meeting the support gets one sample inside its part of the support (its centroid, or a
point on it where the centroid falls outside) weighted by that part's area over the cell's, so the samples
integrate the support's area exactly. Supports without holes keep the cell-centre mask.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..quadrature import point_mask

__all__ = ["support_samples"]


def support_samples(support, st: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples of a node's support for the visible fraction: (st f[S, 2], weights f[S]).

    ``st`` f[S, 2]: the stratified cell centres (``ray.emitter_samples``, an n x n grid). None: the whole
    square (``st``, ones); a support without holes: ``st`` and the 0/1 mask at the centres; a support with
    holes: one point inside each cell's part of the support and that part's area fraction (0 and the cell
    centre for a cell outside it). Raises ValueError where ``st`` is not a square grid of cell centres."""
    st = np.asarray(st, np.float64)
    if support is None:
        return st, np.ones(len(st))
    if not _has_holes(support):
        return st, point_mask(support, st)
    n = int(round(np.sqrt(len(st))))
    centres = (np.arange(n) + 0.5) / n
    grid = np.stack([a.ravel() for a in np.meshgrid(centres, centres, indexing="ij")], axis=1)
    if n * n != len(st) or not np.allclose(st, grid, rtol=0, atol=1e-12):
        raise ValueError(f"support_samples: st must be the {n} x {n} grid of cell centres (ray.emitter_samples)")
    h = 0.5 / n
    cells = shapely.box(st[:, 0] - h, st[:, 1] - h, st[:, 0] + h, st[:, 1] + h)
    piece = shapely.intersection(support, cells)
    w = shapely.area(piece) * (n * n)
    live = ~shapely.is_empty(piece) & (w > 0)
    out = st.copy()
    whole = live & (w >= 1.0 - 1e-12)  # a cell inside the support keeps its centre
    cut = np.nonzero(live & ~whole)[0]
    if len(cut):
        c = shapely.centroid(piece[cut])
        inside = shapely.intersects(piece[cut], c)
        c[~inside] = shapely.point_on_surface(piece[cut][~inside])  # an L- or ring-shaped piece
        out[cut] = shapely.get_coordinates(c)
    w = np.where(whole, 1.0, np.where(live, w, 0.0))
    return out, w


def _has_holes(support) -> bool:
    """True where some polygon of the support has an interior ring."""
    parts = shapely.get_parts(support)
    return bool(np.any(shapely.get_num_interior_rings(parts[shapely.get_type_id(parts) == 3]) > 0))
