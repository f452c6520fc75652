"""The discontinuity-meshing driver of a solve [HA04 3.2, 4.3]: a part the solver owns, between its kernels.

Two services: ``known_sides`` (receivers known to be wholly lit or wholly in the umbra of this shot's light,
answered without a visibility query) and ``splits`` (the two-oracle test: receivers refused because of a
shadow boundary alone are cut along it, with special push-pull coefficients). It keeps the shot's shadow
regions and the umbra memo; the solver keeps links, kernels and visibility.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely
import shapely.affinity

from ..geometry import edge_connected_groups
from ..hierarchy import SplitKind
from .event_lines import event_lines
from .events import ShadowRegions, clean_polygonal, shadow_regions, umbra_work_ahead
from .pushpull import special_push_pull
from .split import extend_to_cover, flush_parallelogram, split_patch

__all__ = ["DiscontinuityDriver", "EEE_TOL", "EVENT_CHORD", "MAX_UMBRA_WORK", "MAX_SOLID_FACES"]

# Polyline tolerance of EEE (curved) shadow boundaries, in the receiver patch's (s, t) units: 1 % of its
# side. 1e-3 made the three-lights cube 13x slower (87 s vs 6.5 s) for boundaries the mesh cannot follow.
EEE_TOL = 1e-2
# Work bound of the exact EEE umbra refinement per split (points tested x occluder pieces): an office floor
# under its lit ceiling took 15 s in one call for an umbra no simple split could follow.
MAX_UMBRA_WORK = 50_000
_CLIP_MARGIN = 1e-3  # of the patch's side: the surface's regions clipped a little wider than the patch
# a patch on an EEE-band surface that crosses the shadow clear of U_sup is split along the surface's mapped shadow,
# without its own EEE-refined regions (``DiscontinuityDriver._clear_of_umbra_sup``); False: its own regions
SHADOW_ONLY = True
# a patch on an EEE-band surface whose own EEE refinement would stop at MAX_UMBRA_WORK before it tests a point
# (predicted from the surface's band and occluder pieces, ``DiscontinuityDriver._refinement_stops``) is split along
# the surface's mapped shadow, without its own regions; False: its own regions
PREDICT_STOP = True
# An event line is cut along (extended to the patch's border) when it runs along at least this share of its chord
# through the patch: lines end at their junctions, and the extension costs nothing (both pieces are whole
# parallelograms, see _event_cut). 0 / 0.3 / 0.6 / 1 made the same meshes to within 2 % on Figure 2(b).
EVENT_CHORD = 0.5
# Event-line pieces must fill their parallelograms (see _event_cut); False also takes pieces that overhang them
# (their fit over the parallelogram reaches the other side's branch: benchmarks/bench_event_pieces.py)
EVENT_WHOLE = True
# Event-line pieces (and their regular descendants) sample visibility at their parallelogram's quadrature nodes
# where those lie beyond the piece, instead of at the nearest point inside it (``pieces_smooth``): across an event
# line the light is continuous and C1, so its own continuation is smooth, where the nearest point's visibility
# adds a kink along the line (benchmarks/bench_event_pieces.py). False: every piece moves its samples inside.
EVENT_SMOOTH = True
# With EVENT_SMOOTH and EVENT_WHOLE False: an event-line piece lives on the parallelogram flush with its cut
# (``split.flush_parallelogram``), so that its overhang lies beyond the patch's other sides, on its own side of the
# line, where its samples see the continuation of its own branch of the light, instead of on its smallest
# parallelogram, whose overhang may lie across the line (benchmarks/bench_event_fit.py). False: the smallest.
EVENT_FLUSH = True
# A shadow split of two pieces whose cut through the patch is one straight segment: each piece on the parallelogram
# flush with the cut, its samples beyond its support kept (``pieces_smooth``), as event pieces with EVENT_FLUSH:
# the overhang lies beyond the patch on the piece's own side of the shadow boundary. False: the smallest
# parallelograms, samples moved inside. Off: it pays on figure2_area only (0.81-0.93x DM's memory at equal error);
# with the same mesh it is less accurate on figure2_point and cube_area, 2.2x the error on the cube at eps 3e-3
# (benchmarks/bench_shadow_flush.py).
SHADOW_FLUSH = False
OUTLINE_GRID = 1e-12  # grid (of a split node's square) the pieces are snapped to in special_from_outlines
MAX_SOLID_FACES = 32  # edge-connected surfaces taken together as one solid for the umbra (boxes, furniture)


class DiscontinuityDriver:
    """Discontinuity meshing for one solve; ``solver`` gives the hierarchy, scene, counters and batches."""

    def __init__(self, solver):
        self.solver = solver
        self.h, self.cfg, self.scene, self.c = solver.h, solver.cfg, solver.scene, solver.c
        self._solid_labels: tuple | None = None  # see _solids, computed on the first discontinuity split
        self._umbra_memo: dict = {}  # exact umbra tests by (light, point), shared by the discontinuity splits
        self._regions_memo: dict = {}  # shadow regions per (shooter, emitter node, receiver surface): _regions_on
        self._prepared_memo: dict = {}  # their shadows and umbrae prepared for point-in-polygon tests
        self._lines_memo: dict = {}  # EV / VE event lines per (shooter, emitter node, receiver surface): _lines_on
        self._regions_shot: tuple | None = None
        self._unknown_last: tuple | None = None  # (shooter key, e_idx, r_idx) of the links last found unknown
        self.event_pieces: set[int] = set()  # pieces of event-line splits (``_introduce``), see pieces_smooth
        self.flush_pieces: set[int] = set()  # shadow pieces on parallelograms flush with their cut (SHADOW_FLUSH)
        self.flush_cut: dict[int, np.ndarray] = {}  # split node -> its cut's direction where its pieces are flush
        self.n_stop_predicted = 0  # split candidates split along the mapped shadow by _refinement_stops

    def pieces_smooth(self, idx) -> np.ndarray:
        """b[len(idx)]: whether a node's nearest discontinuity piece (itself or an ancestor) comes from an event-line
        split (``EVENT_SMOOTH``) or is a shadow piece flush with its cut (``SHADOW_FLUSH``): its visibility samples
        beyond its support stay there (``Solver._inside_st``)."""
        h = self.h
        j = np.asarray(idx, np.int64).copy()
        out = np.zeros(len(j), bool)
        smooth = (self.event_pieces if EVENT_SMOOTH else set()) | self.flush_pieces
        if not smooth:
            return out
        event = np.fromiter(smooth, np.int64)
        live = np.ones(len(j), bool)
        while live.any():  # one step up the tree per pass: the depth, not the nodes
            piece = live & (h.kind[np.maximum(j, 0)] == SplitKind.PIECE) & (j >= 0)
            out[piece] = np.isin(j[piece], event)
            live &= ~piece & (j >= 0)
            j[live] = h.parent[j[live]]
            live &= j >= 0
        return out

    @staticmethod
    def _shooter_key(shooter: int, is_light: bool) -> tuple:
        return ("light" if is_light else "surface", int(shooter))

    def known_sides(self, e_idx, r_idx, shooter: int, is_light: bool) -> np.ndarray | None:
        """Per link, the visible fraction its receiver is known to have from its emitter: 1 (wholly lit),
        0 (wholly in the umbra) or -1 (unknown); None when no link's receiver is known [HA04 4.3].

        Known are the discontinuity pieces (and their descendants) recorded by ``_record_sides``, and
        every patch of a surface on which this shot's shadow has been computed (``_surface_regions``)
        that lies wholly outside the shadow or inside an exact umbra; those are recorded too. A side
        found for emitter node e holds for e and its descendants (parts of that light), never for a
        larger emitter."""
        h = self.h
        key = self._shooter_key(shooter, is_light)
        if self._unknown_last is not None and self._same_links(self._unknown_last, key, e_idx, r_idx):
            return None  # the links just found unknown, asked again for their query: still unknown
        self._unknown_last = None
        if self.cfg.discontinuities:
            # only surfaces this shot has refined below their root: a root link is queried (as cheap as the
            # surface's shadow, and most surfaces of a furnished room stop at their root), and a surface
            # whose root was refused asks for its shadow with its children's links
            deeper = np.asarray(r_idx) != h.roots[h.surface[r_idx]]
            self.shadows_of_shot(shooter, is_light, np.unique(h.surface[r_idx][deeper]))
        mine = {k: v for k, v in self._regions_memo.items() if k[0] == key and isinstance(v, ShadowRegions)}
        if not h.known and not mine:
            return None
        out = np.full(len(r_idx), -1.0)
        facing = self._facing(e_idx, r_idx, is_light)
        anc = {}  # emitter node -> its ancestors, itself first (one chain per distinct emitter, not per link)
        for e0 in [-1] if is_light else np.unique(np.asarray(e_idx)[facing]).tolist():
            chain = [e0]
            while chain[-1] >= 0 and h.parent[chain[-1]] >= 0:
                chain.append(int(h.parent[chain[-1]]))
            anc[e0] = chain
        if h.known and anc:
            recorded = np.isin(r_idx, np.fromiter(h.known, np.int64, len(h.known)))
            for li in np.nonzero(facing & recorded)[0]:  # only links whose receiver has recorded sides
                chain = anc[-1 if is_light else int(e_idx[li])]
                for k, e_node, side in h.known[int(r_idx[li])]:
                    if k == key and e_node in chain:
                        out[li] = side
                        break
        if mine and len(anc):
            self._classify_on_surfaces(out, e_idx, r_idx, key, mine, anc, is_light, facing)
        if np.all(out < 0):
            return None
        unknown = out < 0
        self._unknown_last = (key, None if e_idx is None else np.asarray(e_idx)[unknown], np.asarray(r_idx)[unknown])
        return out

    @staticmethod
    def _same_links(last, key, e_idx, r_idx) -> bool:
        k, e0, r0 = last
        if k != key or (e0 is None) != (e_idx is None) or not np.array_equal(r0, r_idx):
            return False
        return e0 is None or np.array_equal(e0, e_idx)

    def _facing(self, e_idx, r_idx, is_light: bool) -> np.ndarray:
        """Links whose receiver lies wholly in front of the emitter's plane and whose emitter lies wholly in
        front of the receiver's plane (either may touch the other's plane along an edge): bool[L]. Only
        there is the ray backend's kernel-weighted fraction the share of the light that the shadow regions
        describe (elsewhere it may fall back to a plain fraction of samples that send nothing)."""
        h = self.h
        if is_light:
            return np.ones(len(r_idx), bool)
        unit = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float)
        xr, xe = self.solver._points(r_idx, unit), self.solver._points(e_idx, unit)  # [L, 4, 3]
        nr, ne = self.solver.normals[h.surface[r_idx]], self.solver.normals[h.surface[e_idx]]
        tol = self.solver.tol_geom
        # in front, touching allowed (a box's face standing on the floor): the samples inside still send
        hr = np.einsum("lpc,lc->lp", xr - h.origin[e_idx][:, None], ne)
        he = np.einsum("lpc,lc->lp", xe - h.origin[r_idx][:, None], nr)
        front = lambda g: (g.min(axis=1) >= -tol) & (g.max(axis=1) > tol)  # noqa: E731
        return front(hr) & front(he)

    def shadows_of_shot(self, shooter: int, is_light: bool, surfaces) -> None:
        """The shooter's shadow on each receiver surface with occluders in its shaft, once per shot: with it
        every patch wholly lit or wholly in the umbra is answered without a visibility query [HA04 4.3]."""
        if self._regions_shot != (shooter, is_light):  # regions are forgotten after the shot
            self._regions_shot, self._regions_memo, self._prepared_memo = (shooter, is_light), {}, {}
            self._lines_memo = {}
        e = -1 if is_light else int(self.h.roots[shooter])
        light = None
        for rs in surfaces:
            rs = int(rs)
            pair = ("light", shooter, rs) if is_light else (shooter, rs)
            if pair not in self.solver._pair_cache:  # the shaft test comes first (its candidates are the occluders)
                verts = self.scene.point_lights[shooter].position[None] if is_light else None
                if verts is None:
                    verts = self.scene.surfaces[shooter].vertices
                exclude = [rs] if is_light else [shooter, rs]
                self.solver._pair_candidates(pair, verts, self.scene.surfaces[rs].vertices, exclude)
            if len(self.solver._pair_cache[pair]) == 0:
                continue
            light = self._light_polygon(shooter, is_light, e) if light is None else light
            try:
                self._surface_regions(shooter, is_light, e, rs, light)
            except (ValueError, shapely.errors.GEOSException):  # remembered: the surface stays unknown
                pass

    def _classify_on_surfaces(self, out, e_idx, r_idx, key, mine: dict, anc: dict, is_light: bool, facing) -> None:
        """Fill out[li] = 1 / 0 for unknown links whose receiver patch lies wholly outside the shadow, or
        inside the exact umbra, of its emitter (or an ancestor) on its surface; record the side found."""
        h = self.h
        rsurf = h.surface[r_idx]
        todo: dict = {}
        open_ = np.nonzero((out < 0) & facing)[0]
        if not len(open_):
            return
        e0s = np.full(len(open_), -1, np.int64) if is_light else np.asarray(e_idx, np.int64)[open_]
        pairs, inv = np.unique(np.stack([e0s, rsurf[open_]], axis=1), axis=0, return_inverse=True)
        for p, (e0, rs) in enumerate(pairs.tolist()):  # per distinct (emitter, receiver surface), not per link
            for e in anc[e0]:
                if (key, e, rs) in mine:
                    todo.setdefault((e, rs), []).append(open_[inv.ravel() == p])
                    break
        todo = {er: np.sort(np.concatenate(lists)) for er, lists in todo.items()}
        todo = dict(sorted(todo.items(), key=lambda item: item[1][0]))  # in the order of their first link
        for (e, rs), links in todo.items():
            regions = mine[(key, e, rs)]
            links = np.array(links)
            r = r_idx[links]
            root = int(h.roots[rs])
            A = np.stack([h.u[root], h.v[root]], axis=1)
            G = np.linalg.solve(A.T @ A, A.T)
            corners = np.stack(
                [h.origin[r], h.origin[r] + h.u[r], h.origin[r] + h.u[r] + h.v[r], h.origin[r] + h.v[r]], axis=1
            )
            polys = shapely.polygons((corners - h.origin[root]) @ G.T)  # the patches in the root's (s, t)
            shadow = self._prepared(regions, "shadow")
            lit = ~shapely.intersects(shadow, polys)
            dark = np.zeros(len(links), bool)
            if regions.n_eee == 0 and not regions.umbra.is_empty:
                dark = shapely.contains(self._prepared(regions, "umbra"), polys) & ~lit
            for li, node, is_lit in zip(links[lit | dark], r[lit | dark], lit[lit | dark], strict=True):
                side = 1.0 if is_lit else 0.0
                out[li] = side
                h.known[int(node)] = h.known.get(int(node), ()) + ((key, e, side),)

    def _prepared(self, regions, which: str):
        """The regions' shadow or umbra as a prepared geometry (kept with the regions' memo entry)."""
        g = self._prepared_memo.get((id(regions), which))
        if g is None:
            g = shapely.from_wkb(shapely.to_wkb(self._surface_shadow(regions) if which == "shadow" else regions.umbra))
            shapely.prepare(g)
            self._prepared_memo[(id(regions), which)] = g
        return g

    def splits(self, shooter, is_light, e_b, r_b, split_r, eps_abs, V) -> dict:
        """For links refused because of visibility alone, split the receiver along a shadow boundary.

        The two-oracle test [HA04 3.2.2]: a link whose receiver the oracle wants refined, whose
        visibility varies over the receiver, and which the oracle accepts when the emitter is
        assumed fully visible, is refined because of a shadow boundary. Returns {link: children}.
        """
        h = self.h
        cand = [li for li in np.nonzero(split_r)[0] if h.n_children[r_b[li]] == 0 and np.ptp(V[li]) > 0]
        if not cand:
            return {}
        cand = np.array(cand)
        self.c.disc_two_oracle += len(cand)
        if is_light:
            res = self.solver._point_batch(shooter, r_b[cand], force_visible=True)
        else:
            res = self.solver._area_batch(shooter, e_b[cand], r_b[cand], force_visible=True)
        err_r, err_e = res.err_r, res.err_e
        w = self.solver.oracle.weight(r_b[cand])
        only_vis = np.maximum(err_r, err_e) * w <= eps_abs
        out = {}
        for li in cand[only_vis]:
            kids = self._split_along_shadow(shooter, is_light, int(e_b[li]), int(r_b[li]))
            if kids is not None:
                out[int(li)] = kids
        return out

    def _light_polygon(self, shooter, is_light, e: int) -> np.ndarray:
        if is_light:
            return self.scene.point_lights[shooter].position
        h = self.h
        sup = h.support[e]
        par = h.par(e)
        if sup is None:
            return par.corners
        ring = np.asarray(max(shapely.get_parts(sup), key=lambda g: g.area).exterior.coords)[:-1]
        return par.point(ring[:, 0], ring[:, 1])

    def _solids(self) -> tuple[np.ndarray, np.ndarray]:
        """Surfaces labelled by edge-connected group (the faces of a box), and which labels are small solids
        (at most MAX_SOLID_FACES faces: furniture, not the walls of a room joined to everything)."""
        if self._solid_labels is None:
            labels = edge_connected_groups([s.vertices for s in self.scene.surfaces], self.solver.tol_geom)
            sizes = np.bincount(labels, minlength=len(labels))
            self._solid_labels = (labels, (sizes >= 2) & (sizes <= MAX_SOLID_FACES))
        return self._solid_labels

    def _occluders_for(self, shooter, is_light, rs: int, pts: np.ndarray | None) -> np.ndarray:
        """Surfaces that can come between the shooter and receiver surface rs (the pair's shaft candidates,
        box-culled against pts when given), with every face of the small solids among them."""
        key = ("light", shooter, rs) if is_light else (shooter, rs)
        tri_ids = self.solver._pair_cache.get(key, np.zeros(0, np.int64))
        if pts is not None:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            tri_ids = tri_ids[np.all((self.solver.tri_hi[tri_ids] >= lo) & (self.solver.tri_lo[tri_ids] <= hi), axis=1)]
        owners = np.unique(self.solver.tri_owner[tri_ids])
        if len(owners) == 0:
            return owners
        # every face of a small solid (a box) that has a face here: the faces together are one convex
        # occluder for the umbra, which leaves no EEE band between them (discontinuity.events)
        solid, small = self._solids()
        extra = np.nonzero(np.isin(solid, solid[owners]) & small[solid])[0]
        extra = extra[(extra != rs) & ((extra != shooter) | is_light)]  # never the receiver or the light itself
        return np.unique(np.concatenate([owners, extra]))

    def _surface_regions(self, shooter, is_light, e: int, rs: int, light):
        """Shadow regions of emitter node e (or the point light) on the whole receiver surface rs, in its
        root's (s, t), computed once per (shooter, e, rs): every patch of rs cut along this light's shadow
        reuses them. None when nothing occludes; raises as ``shadow_regions``."""
        memo_key = (self._shooter_key(shooter, is_light), e, rs)
        if memo_key in self._regions_memo:
            hit = self._regions_memo[memo_key]
            if isinstance(hit, Exception):
                raise hit
            return hit
        owners = self._occluders_for(shooter, is_light, rs, None)
        out = None
        if len(owners):
            self.c.disc_computed += 1
            try:
                out = shadow_regions(
                    self.h.par(int(self.h.roots[rs])),
                    light,
                    [self.scene.surfaces[o].vertices for o in owners],
                    eec_tol=EEE_TOL,
                    refine_eee=False,  # with an EEE band the patches' own regions are used (_regions_on)
                )
            except (ValueError, shapely.errors.GEOSException) as exc:
                self._regions_memo[memo_key] = exc
                raise
        self._regions_memo[memo_key] = out
        return out

    def _regions_on(self, shooter, is_light, e: int, r: int, light, mapped: bool):
        """Shadow regions of emitter node e on patch r, in r's (s, t), and their shadow; None when nothing
        occludes.

        mapped: the surface's regions (computed once per shot, emitter and surface) clipped to the patch
        and mapped to its (s, t) where they hold no EEE band (else False): an affine map of exact polygons,
        the same regions the patch's own computation finds, up to rounding. Otherwise computed for the
        patch: with the patch's occluders and EEE_TOL of the patch."""
        h = self.h
        rs = int(h.surface[r])
        regions = self._surface_regions(shooter, is_light, e, rs, light)
        if regions is None:
            return None
        if mapped:
            return self._mapped(regions, r) if regions.n_eee == 0 else False
        pts = np.concatenate([np.atleast_2d(light), h.par(r).corners])
        owners = self._occluders_for(shooter, is_light, rs, pts)
        if len(owners) == 0:
            return None
        self.c.disc_computed += 1
        regions = shadow_regions(
            h.par(r),
            light,
            [self.scene.surfaces[o].vertices for o in owners],
            eec_tol=EEE_TOL,
            umbra_memo=self._umbra_memo,
            max_umbra_work=MAX_UMBRA_WORK,
        )
        return regions, regions.shadow

    def _root_to_node(self, r: int):
        """The affine map of root (s, t) to node r's (s, t) as shapely's [a, b, d, e, xoff, yoff], and node r's
        square (with the clip margin) in the root's (s, t)."""
        h = self.h
        root = int(h.roots[int(h.surface[r])])
        A = np.stack([h.u[root], h.v[root]], axis=1)
        G = np.linalg.solve(A.T @ A, A.T)
        M = G @ np.stack([h.u[r], h.v[r]], axis=1)
        c = G @ (h.origin[r] - h.origin[root])
        m = _CLIP_MARGIN
        sq = np.array([[-m, -m], [1 + m, -m], [1 + m, 1 + m], [-m, 1 + m]])
        Mi = np.linalg.inv(M)
        ci = -Mi @ c
        return [Mi[0, 0], Mi[0, 1], Mi[1, 0], Mi[1, 1], ci[0], ci[1]], shapely.polygons(sq @ M.T + c)

    def _lines_on(self, shooter, e: int, r: int, light, regions):
        """The EV / VE event lines inside the penumbra of emitter node e on patch r's surface (computed once per
        shot, emitter and surface, in the root's (s, t)), clipped to patch r and mapped to its (s, t)."""
        h = self.h
        rs = int(h.surface[r])
        memo_key = (self._shooter_key(shooter, False), e, rs)
        lines = self._lines_memo.get(memo_key)
        if lines is None:
            owners = self._occluders_for(shooter, False, rs, None)
            try:
                lines = event_lines(
                    h.par(int(h.roots[rs])), light, [self.scene.surfaces[o].vertices for o in owners], regions.penumbra
                )
            except ValueError:  # a light facing away, or behind the receiver: no lines
                lines = []
            lines = self._lines_memo[memo_key] = shapely.MultiLineString(lines) if lines else None
        if lines is None:
            return []
        aff, clip = self._root_to_node(r)
        if r != int(h.roots[rs]):
            lines = shapely.intersection(lines, clip)
            if lines.is_empty:
                return []
            lines = shapely.affinity.affine_transform(lines, aff)
        return [g for g in shapely.get_parts(lines) if g.geom_type == "LineString" and not g.is_empty]

    @staticmethod
    def _event_cut(patch, lines, max_vertices: int):
        """A split of the patch along one event line (the longest chord first) into pieces that each fill their
        parallelogram, or None (then it is refined regularly). The line is extended to the patch's border where
        it runs along at least EVENT_CHORD of its chord.

        Why whole parallelograms only: a piece's coefficients are the projection over its whole parallelogram of
        the received light, visibility included, so a piece's overhang beyond the line fits the other side's
        branch again. Measured on Figure 2(b) (exact visibility, M3, eps 3e-5): with overhanging (masked) pieces
        1,489 patches at 0.094 % against 875 at 0.073 % without event lines."""
        x0, y0, x1, y1 = patch.bounds
        size = max(x1 - x0, y1 - y0)
        tol = 1e-3 * size
        chords = []
        for line in lines:
            xy = np.asarray(line.coords)
            a, b = xy[0], xy[-1]
            d = b - a
            nd = np.linalg.norm(d)
            if nd <= tol:
                continue
            d = d / nd
            far = shapely.LineString([a - 4 * size * d, b + 4 * size * d])
            full = shapely.intersection(patch, far)
            inner = shapely.intersection(patch, line)
            if full.is_empty or full.length <= tol or inner.length < EVENT_CHORD * full.length - tol:
                continue  # does not cross the patch (or ends inside it)
            chords.append((inner.length, a, d))
        for _, a, d in sorted(chords, key=lambda c: -c[0]):
            nrm = np.array([-d[1], d[0]])
            big = 8 * size
            half = shapely.Polygon([a - big * d, a + big * d, a + big * d + big * nrm, a - big * d + big * nrm])
            try:
                split = split_patch(patch, half, max_vertices=max_vertices)
            except (ValueError, shapely.errors.GEOSException):
                split = None
            if split is None or any(len(p.interiors) for p in split.pieces):
                continue
            if not EVENT_WHOLE and EVENT_SMOOTH and EVENT_FLUSH:
                try:
                    pars = [flush_parallelogram(p, d) for p in split.pieces]
                except ValueError:
                    continue
                split = replace(split, parallelograms=pars, flush=np.asarray(d, np.float64) if len(pars) == 2 else None)
            # each piece must fill its parallelogram: a piece's coefficients are the projection over its whole
            # parallelogram, so an overhang would reach across the line and fit both sides' branches again
            areas = [abs(u[0] * v[1] - u[1] * v[0]) for _, u, v in split.parallelograms]
            if not EVENT_WHOLE or all(p.area >= (1 - 1e-6) * a for p, a in zip(split.pieces, areas, strict=True)):
                return split
        return None

    def _mapped(self, regions, r: int):
        """The surface's EEE-free regions on patch r, in r's (s, t): clipped to r's square (with a margin,
        so that a region holding the whole patch still contains it after rounding), then mapped."""
        h = self.h
        root = int(h.roots[int(h.surface[r])])
        umbra, shadow = regions.umbra, self._surface_shadow(regions)
        if r != root:
            aff, clip = self._root_to_node(r)
            umbra, shadow = (
                clean_polygonal(shapely.affinity.affine_transform(g, aff))
                for g in shapely.intersection([umbra, shadow], clip)
            )
        out = replace(
            regions,
            umbra=umbra,
            penumbra=clean_polygonal(shapely.difference(shadow, umbra)),
            boundaries=[],  # not mapped: the split needs the regions only
            domain=shapely.box(-_CLIP_MARGIN, -_CLIP_MARGIN, 1 + _CLIP_MARGIN, 1 + _CLIP_MARGIN),
            piece_shadows=(),
        )
        return out, shadow

    def _surface_shadow(self, regions):
        """regions.shadow (an overlay), computed once per memo entry."""
        g = self._prepared_memo.get((id(regions), "shadow-raw"))
        if g is None:
            g = self._prepared_memo[(id(regions), "shadow-raw")] = regions.shadow
        return g

    @staticmethod
    def _crosses(patch, regions, shadow) -> bool:
        """Whether the boundary of the umbra (if exact) or of the shadow crosses the patch."""
        for region in [regions.umbra, shadow] if regions.umbra_exact else [shadow]:
            if region.is_empty:
                continue
            if shapely.intersects(region, patch) and not shapely.contains(region, patch):
                return True
        return False

    def _wholly_penumbra_or_lit(self, shooter, e: int, r: int, light, patch) -> bool:
        """On a surface whose shadow holds an EEE band: whether patch r lies wholly outside the shadow, or wholly
        inside it and clear of U_sup (the surface's unrefined umbra, which contains the exact one). The shadow is
        exact without the refinement, so then neither the umbra's nor the shadow's boundary crosses the patch
        and the patch's own regions (with the EEE refinement) could not split it."""
        regions = self._surface_regions(shooter, False, e, int(self.h.surface[r]), light)
        mapped, shadow = self._mapped(regions, r)
        umbra_sup = mapped.umbra
        if not shapely.intersects(shadow, patch):
            return True
        return shapely.contains(shadow, patch) and (umbra_sup.is_empty or not shapely.intersects(umbra_sup, patch))

    def _clear_of_umbra_sup(self, shooter, e: int, r: int, light, patch):
        """On a surface whose shadow holds an EEE band: the surface's regions mapped to patch r and their shadow
        (``_mapped``) where the patch lies clear of U_sup (the surface's unrefined umbra, which contains the exact
        one), else None. The shadow is exact without the refinement and the umbra cannot meet the patch, so the
        split the patch's own (EEE-refined) regions give is the one along this shadow: the same pieces up to the
        rounding of the affine map (``SHADOW_ONLY``)."""
        regions = self._surface_regions(shooter, False, e, int(self.h.surface[r]), light)
        mapped, shadow = self._mapped(regions, r)
        if mapped.umbra.is_empty or not shapely.intersects(mapped.umbra, patch):
            return mapped, shadow
        return None

    def _refinement_stops(self, shooter, e: int, r: int, light) -> bool:
        """On a surface whose shadow holds an EEE band: whether patch r's own EEE refinement would stop at
        MAX_UMBRA_WORK before it tests any point (``events.umbra_work_ahead``), so that its umbra would be U_sup
        and its split the one along its shadow, which the surface's mapped shadow gives up to rounding.

        Predicted from the surface's band clipped to the patch (mapped to its (s, t) and clipped to its square,
        as the patch's own band is) and the surface's occluder pieces whose shadow meets it: the patch's own band
        holds it up to rounding (its slivers are removed at the patch's scale, finer than the surface's), so the
        work predicted is, up to rounding, no more than the patch's own refinement counts."""
        h = self.h
        regions = self._surface_regions(shooter, False, e, int(h.surface[r]), light)
        if regions.eee_region.is_empty or not regions.piece_shadows:
            return False
        aff, clip = self._root_to_node(r)
        band = shapely.intersection(regions.eee_region, clip)
        if band.is_empty:
            return False
        tree = self._prepared_memo.get((id(regions), "piece-tree"))
        if tree is None:
            tree = self._prepared_memo[(id(regions), "piece-tree")] = shapely.STRtree(regions.piece_shadows)
        n_pieces = len(tree.query(band, predicate="intersects"))
        band = clean_polygonal(
            shapely.intersection(shapely.affinity.affine_transform(band, aff), shapely.box(0, 0, 1, 1))
        )
        return umbra_work_ahead(band, n_pieces, EEE_TOL) > MAX_UMBRA_WORK

    def _split_along_shadow(self, shooter, is_light, e: int, r: int):
        h, cfg = self.h, self.cfg
        light = self._light_polygon(shooter, is_light, e)
        patch = h.support[r] if h.support[r] is not None else shapely.box(0, 0, 1, 1)
        try:
            found = self._regions_on(shooter, is_light, e, r, light, mapped=True)
            if found and not self._crosses(patch, *found):
                if cfg.dm_event_lines and not is_light:  # wholly in the penumbra (or lit): its event lines
                    regions = self._surface_regions(shooter, False, e, int(h.surface[r]), light)
                    split = self._event_cut(patch, self._lines_on(shooter, e, r, light, regions), cfg.max_vertices)
                    if split is not None:
                        return self._introduce(r, split, None)
                self.c.disc_discarded += 1  # the patch lies wholly in the penumbra (or lit): nothing to split
                return None
            if found is False and not is_light and self._wholly_penumbra_or_lit(shooter, e, r, light, patch):
                self.c.disc_discarded += 1  # the same answer, without the patch's own EEE refinement
                return None
            if found is False and not is_light and SHADOW_ONLY:  # only the shadow can cut it: the surface's
                found = self._clear_of_umbra_sup(shooter, e, r, light, patch) or False
            if found is False and not is_light and PREDICT_STOP and self._refinement_stops(shooter, e, r, light):
                self.n_stop_predicted += 1  # its own umbra would be U_sup: the split is along the shadow
                found = self._mapped(self._surface_regions(shooter, False, e, int(h.surface[r]), light), r)
            # an EEE band on the surface: the patch's own regions; a point light's too (cheap, and its
            # pieces' parallelograms touch the hard shadow, where rounding decides the known sides)
            if found is False or (found and is_light):
                found = self._regions_on(shooter, is_light, e, r, light, mapped=False)
        except (ValueError, shapely.errors.GEOSException):  # light behind, or a GEOS topology failure
            self.c.disc_discarded += 1
            return None
        if found is None:
            return None
        regions, shadow = found
        split = None
        # (splitting along each light vertex's shadow too, the EV events inside the penumbra, was
        # tried: on Figure 2(b) it doubled the patches and raised the error, so only these two)
        # an umbra left unresolved (too intricate: max_umbra_work) is not split along; the shadow is exact
        candidates = [regions.umbra, shadow] if regions.umbra_exact else [shadow]
        for region in candidates:
            if region is None or region.is_empty:
                continue
            try:
                split = split_patch(patch, region, max_vertices=cfg.max_vertices)
            except (ValueError, shapely.errors.GEOSException):  # a support that is not one polygon
                split = None
            if split is not None and any(len(p.interiors) for p in split.pieces):
                split = None  # a shadow inside the patch: refine regularly until its boundary crosses a patch
            if split is not None:
                break
        if split is None:
            self.c.disc_discarded += 1
            return None
        d = self._straight_cut(split) if SHADOW_FLUSH else None
        if d is not None:
            try:
                split = replace(split, parallelograms=[flush_parallelogram(p, d) for p in split.pieces], flush=d)
            except ValueError:
                d = None
        kids = self._introduce(r, split, (shooter, is_light, e, region is regions.umbra, regions))
        if d is not None and kids is not None:
            self.flush_pieces.update(int(k) for k in self.h.children(r))
        return kids

    @staticmethod
    def _straight_cut(split):
        """The unit direction f[2] of the cut between a split's two pieces where it is one straight segment, else
        None."""
        if len(split) != 2:
            return None
        a, b = split.pieces
        x0, y0, x1, y1 = shapely.union(a, b).bounds
        tol = 1e-9 * max(x1 - x0, y1 - y0)
        cut = shapely.line_merge(shapely.intersection(a.boundary, b.boundary))
        if cut.geom_type != "LineString" or cut.length <= 1e3 * tol:
            return None
        xy = np.asarray(cut.coords)
        d = xy[-1] - xy[0]
        nrm = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        if np.max(np.abs((xy - xy[0]) @ nrm)) > tol:
            return None  # a polyline: no parallelogram is flush with all of it
        return d / np.linalg.norm(d)

    def _introduce(self, r: int, split, sides):
        """Split node r into the split's pieces with their special push-pull; sides (shooter, is_light, e, umbra,
        regions) records the pieces' known sides (None for an event-line split: both sides are penumbra)."""
        h = self.h
        unit = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
        try:
            if h.support[r] is None:
                pars, cells = split.parallelograms, split.pieces
            else:  # a piece cut again: the children's parallelograms must cover the parent's [HA04 3.2.5]; flush
                # pieces stay flush, each on its side of the cut (split.flush)
                cover = extend_to_cover(split.parallelograms, unit, split.pieces, direction=split.flush)
                pars, cells = cover.parallelograms, cover.cells
            pp = special_push_pull(self.solver.k, unit, pars, cells)
        except (ValueError, shapely.errors.GEOSException):  # degenerate cells: refine regularly instead
            self.c.disc_discarded += 1
            return None
        kids = h.split_pieces(r, pars, split.pieces, pp.C, pp.D)
        if split.flush is not None:
            self.flush_cut[int(r)] = np.asarray(split.flush, np.float64)
        self.c.disc_introduced += 1
        if sides is None:
            self.c.disc_event_splits += 1
            self.event_pieces.update(int(k) for k in kids)
        else:
            shooter, is_light, e, umbra, regions = sides
            self._record_sides(shooter, is_light, e, kids, split, umbra=umbra, regions=regions)
        return kids[~h.empty[kids]]

    def special_from_outlines(self, r: int):
        """The special push-pull (``pushpull.SpecialPushPull``) of split node r computed again from what the
        hierarchy keeps anyway: the children's parallelograms and supports (their outlines) and, for flush
        pieces, the cut's direction (``flush_cut``). Equal to the stored matrices to rounding (tested): they
        need not be stored (benchmarks/README.md, the DM memory rows)."""
        h = self.h
        kids = h.children(int(r))
        if len(kids) == 0 or not np.all(h.kind[kids] == SplitKind.PIECE):
            raise ValueError(f"r: node {r} is not split into discontinuity pieces")
        square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        pars, pieces = [], []
        for kid in kids.tolist():
            o, u, v = h.frame_in(kid, int(r))
            pars.append((o, u, v))
            sup = shapely.Polygon(square) if h.support[kid] is None else h.support[kid]
            piece = shapely.affinity.affine_transform(sup, [u[0], v[0], u[1], v[1], o[0], o[1]])
            # the round trip through 3D leaves ~1e-15 noise on shared edges, on which GEOS's union (the tiling
            # check) can drop a whole cell: snap to a 1e-12 grid of r's square (moves C and D by ~1e-12)
            pieces.append(shapely.set_precision(piece, OUTLINE_GRID))
        unit = (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
        if h.support[r] is None:
            cells = pieces
        else:
            cells = extend_to_cover(pars, unit, pieces, direction=self.flush_cut.get(int(r))).cells
        return special_push_pull(self.solver.k, unit, pars, cells)

    def _record_sides(self, shooter, is_light, e: int, kids, split, umbra: bool, regions) -> None:
        """Remember the pieces known to lie wholly in the umbra (split along an exact, EEE-free umbra) or
        wholly lit (outside the exact shadow) of emitter node e [HA04 4.3]. The shadow was computed with
        every occluder of the pair's shaft, so the side is that of the whole scene; it holds only for
        the light polygon used, so an emitter whose support has several parts records nothing."""
        h = self.h
        if not is_light and h.support[e] is not None and len(shapely.get_parts(h.support[e])) != 1:
            return
        if umbra and regions.n_eee:
            return  # an umbra resolved numerically (EEE) is only within EEE_TOL of the true one
        entry_e = -1 if is_light else int(e)
        key = self._shooter_key(shooter, is_light)
        for kid, inside in zip(kids, split.inside, strict=True):
            # inside the umbra: V = 0; outside the shadow: V = 1 (a point light's umbra is its whole shadow)
            if inside == umbra or (is_light and not inside):
                h.known[int(kid)] = h.known.get(int(kid), ()) + ((key, entry_e, 0.0 if inside and umbra else 1.0),)
