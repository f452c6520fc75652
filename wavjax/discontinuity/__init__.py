"""Discontinuity meshing geometry [HA04 3.2, 3.3]: shadow regions, point queries, splits, special push-pull.

Pure numpy + shapely, no jax: the solver's driver calls these between jitted
kernels. All 2D geometry is in the (s, t) parameter plane of the receiver's
parallelogram.

Typical use for one shooter / receiver pair whose refinement is caused by visibility:

    regions = shadow_regions(receiver_par, light_vertices, occluder_polygons)
    lines = event_lines(receiver_par, light_vertices, occluder_polygons, regions.penumbra)  # EV / VE inside it
    query = RegionQuery(regions)                      # classify / on_boundary of (s, t) points
    split = split_patch(patch_polygon_st, regions.umbra)   # or regions.shadow; None: refine regularly
    cover = extend_to_cover(split.parallelograms, parent_par_st, split.pieces)  # parent a cut piece
    pp = special_push_pull(k, parent_par_st, cover.parallelograms, cover.cells)
    mask = piece_mask_weights(piece, par, q)          # quadrature weights of a piece
"""

from wavjax.discontinuity.event_lines import event_lines as event_lines
from wavjax.discontinuity.event_lines import event_segments as event_segments
from wavjax.discontinuity.events import ShadowRegions as ShadowRegions
from wavjax.discontinuity.events import clean_polygonal as clean_polygonal
from wavjax.discontinuity.events import shadow_regions as shadow_regions
from wavjax.discontinuity.events import umbra_at as umbra_at
from wavjax.discontinuity.pushpull import SpecialPushPull as SpecialPushPull
from wavjax.discontinuity.pushpull import special_push_pull as special_push_pull
from wavjax.discontinuity.query import LIT as LIT
from wavjax.discontinuity.query import PENUMBRA as PENUMBRA
from wavjax.discontinuity.query import UMBRA as UMBRA
from wavjax.discontinuity.query import RegionQuery as RegionQuery
from wavjax.discontinuity.split import CoverResult as CoverResult
from wavjax.discontinuity.split import SplitResult as SplitResult
from wavjax.discontinuity.split import composite_rule as composite_rule
from wavjax.discontinuity.split import extend_to_cover as extend_to_cover
from wavjax.discontinuity.split import parallelogram_polygon as parallelogram_polygon
from wavjax.discontinuity.split import piece_mask_weights as piece_mask_weights
from wavjax.discontinuity.split import split_patch as split_patch

__all__ = [
    "ShadowRegions",
    "shadow_regions",
    "clean_polygonal",
    "umbra_at",
    "event_lines",
    "event_segments",
    "RegionQuery",
    "LIT",
    "PENUMBRA",
    "UMBRA",
    "SplitResult",
    "CoverResult",
    "split_patch",
    "extend_to_cover",
    "piece_mask_weights",
    "composite_rule",
    "parallelogram_polygon",
    "SpecialPushPull",
    "special_push_pull",
]
