"""Progressive hierarchical shooting with the refinement oracle and push-pull [CAH00, HA04].

Each shot: the surface (or point light) with the largest unshot power shoots
to every receiver that faces it. Links start at the two roots and are refined
breadth-first in padded batches: the oracle kernel returns, for every link,
the coefficients it would deliver and its error; accepted links deliver,
refused ones are replaced by links to the children of the receiver or of the
emitter, whichever the error comes from. Transport coefficients are never
stored [SSSS98, CAH00]. After the shot every touched tree is push-pulled.
"""

from __future__ import annotations

import time

import numpy as np
import shapely

from . import clustering, convergence, energy, exact_power, leaf_light, refine, sharding
from .checks import check_dtype_range
from .config import SolverConfig
from .discontinuity.driver import DiscontinuityDriver
from .geometry import triangulate_surface
from .hierarchy import Hierarchy
from .kernels import N_TEST, area_link_kernel, far_field, point_link_kernel
from .linkbatch import LinkBatch, LinkResult
from .oracle import Oracle, reach_area
from .padding import bucket, buckets
from .quadrature import fine_square, gauss_square, point_mask, test_points
from .runtime import CompileClock, require_x64
from .scene import Scene
from .solution import ShotLinks
from .stats import Counters, SolveStats
from .supports import SupportEdges
from .visibility import culling
from .visibility.backends import get_backend as visibility_backend
from .visibility.candidates import LinkCandidates
from .visibility.ray import emitter_samples, link_hits, link_tiled
from .visibility.support_samples import support_samples

__all__ = ["solve", "Solver", "ShotLinks"]

# a visibility query over at least this many uncached surface pairs fills their shaft candidates in one array
# pass (``Solver.fill_pair_candidates``), fewer go pair by pair (the batch's fixed cost is a few ms)
PAIR_BATCH_MIN = 16
# (link, candidate) entries per array step of ``Solver.link_candidates`` (bounds its temporaries to ~100 MB)
LINK_ENTRY_CHUNK = 1 << 20
# with more visibility samples than this (SolverConfig.samples), the partly occluded links from inner emitter
# nodes cast a ray to every point of the leaves' 3 x 3 rule, not one per leaf (``leaf_light.leaf_strata``):
# ``samples`` stays the knob of the visibility's accuracy there too
PER_POINT_SAMPLES = 16


def _foot_st(p: np.ndarray, o: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(s, t) of the orthogonal projection of point p on each parallelogram (o, u, v): f[L, 2] (unclamped)."""
    d = p - o
    uu, uv, vv = np.sum(u * u, 1), np.sum(u * v, 1), np.sum(v * v, 1)
    du, dv = np.sum(d * u, 1), np.sum(d * v, 1)
    det = uu * vv - uv * uv
    return np.stack([(vv * du - uv * dv) / det, (uu * dv - uv * du) / det], axis=1)


class Solver:
    """State of one solve; ``run`` shoots until converged and returns a Solution."""

    def __init__(self, scene: Scene, config: SolverConfig):
        if not isinstance(scene, Scene):
            raise ValueError(f"solve: scene must be a wavjax.Scene, got {type(scene).__name__}")
        if not isinstance(config, SolverConfig):
            raise ValueError(f"solve: config must be a wavjax.SolverConfig, got {type(config).__name__}")
        if config.dtype == "float64":
            require_x64("dtype")
        check_dtype_range(scene, config.dtype)
        self.scene, self.cfg = scene, config
        self.k, self.q = config.k, config.q
        self.dtype = np.float64 if config.dtype == "float64" else np.float32
        self.h = Hierarchy(scene, self.k, self.q, footprints=config.footprints)
        self.c = Counters()
        self.links: list[ShotLinks] = []
        surfs = scene.surfaces
        self.rho = np.stack([s.reflectance for s in surfs])
        self.normals = np.stack([s.normal for s in surfs])
        self.tol_geom = 1e-9 * max(1.0, scene.bounding_radius)
        tris = [triangulate_surface(s) for s in surfs]
        self.tris = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
        self.tri_owner = np.concatenate([np.full(len(t), i) for i, t in enumerate(tris)])
        self.tri_lo, self.tri_hi = self.tris.min(axis=1), self.tris.max(axis=1)
        self.centres = np.stack([s.vertices.mean(axis=0) for s in surfs])
        vmax = max(len(s.vertices) for s in surfs)
        # vertices padded by repeating the last one (max over vertices is unchanged)
        self.vert_pad = np.stack(
            [np.concatenate([s.vertices, s.vertices[-1:].repeat(vmax - len(s.vertices), 0)]) for s in surfs]
        )
        self._pair_cache: dict = {}
        self._shaft_batch = None  # culling.ShaftBatch of the scene (see fill_pair_candidates)
        self._tri_sorted = None  # triangles sorted along the scene's longest axis (see _pair_candidates)
        emitted_surf = np.array([s.emission for s in surfs]) * self.h.real_area[:, None]  # footprints emit nothing
        emitted_light = np.array([4 * np.pi * p.intensity for p in scene.point_lights]).reshape(-1, 3)
        self.emitted = emitted_surf.sum(axis=0) + emitted_light.sum(axis=0)
        self.P_ref = float(np.max(self.emitted))
        self.area_total = float(sum(s.area for s in surfs))
        self.light_unshot = emitted_light.copy()
        self.absorbed = np.zeros(3)
        self.escaped = np.zeros(3)
        self.shots = 0
        self.shot_surfaces: set[int] = set()
        self.shot_lights: set[int] = set()
        self.st_samples = emitter_samples(config.samples)
        self.st_q, self.w_q = gauss_square(self.q)
        self.st_t = test_points(N_TEST)
        self.st_f, _ = fine_square(self.q)
        self._sample_mask_cache: dict[int, np.ndarray] = {}
        self._inside_pts: np.ndarray | None = None  # f[nodes, P, 2], see _inside_st
        self._inside_done: np.ndarray | None = None
        self.support_edges = SupportEdges(self.h)  # emitters' real supports for the exact (Lambert) term
        self.history: list[dict] = []
        self.oracle = Oracle(self)  # link errors, power checks, what to refine
        self.dm = DiscontinuityDriver(self)  # shadow regions, known sides, splits along shadows
        self.vis = visibility_backend(config.visibility)
        self.vis.prepare(self)
        self.H_in = np.zeros((self.h.cap, self.h.n2, 3))  # irradiance coefficients received per node (energy check)
        self.audit = energy.EnergyAudit(self.emitted)

    # -- candidates -----------------------------------------------------------------------------------------
    def _pair_candidates(self, key, verts_a, verts_b, exclude) -> np.ndarray:
        """Shaft candidates of a pair (cached by key), looking only at the triangles whose extent along the
        scene's longest axis can overlap the pair's box (a sorted search, not a scan of every triangle)."""
        cand = self._pair_cache.get(key)
        if cand is not None:
            return cand
        if self._tri_sorted is None:
            ax = int(np.argmax(np.ptp(self.tri_lo, axis=0) if len(self.tri_lo) else np.zeros(3)))
            o = np.argsort(self.tri_lo[:, ax], kind="stable")
            reach = float(np.max(self.tri_hi[:, ax] - self.tri_lo[:, ax])) if len(o) else 0.0
            self._tri_sorted = (ax, o, self.tri_lo[o, ax], reach)
        ax, o, lo_sorted, reach = self._tri_sorted
        pts = np.concatenate([np.atleast_2d(verts_a), np.atleast_2d(verts_b)])
        pad = 1e-6 * (float(np.max(np.ptp(pts, axis=0))) + 1e-300)  # wider than shaft_candidates' box tolerance
        a = np.searchsorted(lo_sorted, pts[:, ax].min() - reach - pad, side="left")
        b = np.searchsorted(lo_sorted, pts[:, ax].max() + pad, side="right")
        ids = np.sort(o[a:b])
        ids = ids[~np.isin(self.tri_owner[ids], exclude)]
        cand = culling.shaft_candidates(verts_a, verts_b, self.tris[ids], ids)
        self._pair_cache[key] = cand
        if len(cand):
            self.c.pairs_with_occluders += 1
        else:
            self.c.pairs_without_occluders += 1
        return cand

    def fill_pair_candidates(self, s: np.ndarray, r: np.ndarray) -> int:
        """``_pair_candidates`` of many surface pairs (s[P], r[P]) at once into the pair cache
        (``culling.ShaftBatch``: array operations, the same candidates); pairs already cached are skipped.
        Returns how many pairs went through the per-pair path inside it."""
        n_surf = len(self.scene.surfaces)
        u = np.unique(np.asarray(s, np.int64) * n_surf + np.asarray(r, np.int64))  # each pair once
        s, r = u // n_surf, u % n_surf
        keys = list(zip(s.tolist(), r.tolist(), strict=True))
        new = ~np.fromiter(map(self._pair_cache.__contains__, keys), bool, len(keys))
        s, r = s[new], r[new]
        if not len(s):
            return 0
        if self._shaft_batch is None:
            nv = np.array([len(x.vertices) for x in self.scene.surfaces])
            self._shaft_batch = culling.ShaftBatch(self.vert_pad, nv, self.tris, self.tri_owner)
        flat, start, counts, fb = self._shaft_batch.candidates(s, r)
        runs = map(slice, start.tolist(), (start + counts).tolist())  # each pair's run of flat, no Python loop
        self._pair_cache.update(zip(zip(s.tolist(), r.tolist(), strict=True), map(flat.__getitem__, runs), strict=True))
        nz = int(np.count_nonzero(counts))
        self.c.pairs_with_occluders += nz
        self.c.pairs_without_occluders += len(s) - nz
        self.c.pairs_batched += len(s)
        self.c.pairs_batch_fallbacks += fb
        return fb

    def _unblocked(self, shooter: int, blockers: bool = False):
        """b[n]: the surfaces no cluster shell separates from the shooter (``clustering.shooter_receivers``);
        blockers: with the shell surfaces that separate the others, (b[n], i[B])."""
        if getattr(self, "bvh", None) is None:
            areas = np.array([s.area for s in self.scene.surfaces])
            self.bvh = clustering.build_bvh(self.vert_pad, self.normals, areas, self.tol_geom)
        args = (self.bvh, shooter, self.vert_pad, self.normals, self.tol_geom)
        return clustering.shooter_receivers(*args, blockers=blockers)

    # -- masks of emitter nodes -------------------------------------------------------------------------------
    def _fine_mask(self, i: int) -> np.ndarray:
        return self.support_edges.fine_masks([i])[0]

    def _sample_mask(self, i: int) -> np.ndarray:
        return self._sample_rule(i)[1]

    def _sample_st(self, idx) -> np.ndarray:
        """Visibility sample positions of emitter nodes idx i[L] (``support_samples``): f[L, S, 2]."""
        u, inv = np.unique(np.asarray(idx, np.int64), return_inverse=True)
        if not len(u):
            return np.zeros((0,) + self.st_samples.shape)
        return np.stack([self._sample_rule(int(i))[0] for i in u])[inv.ravel()]  # once per distinct node

    def _sample_rule(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        sup = self.h.support[i]
        if sup is None:
            return self.st_samples, np.ones(len(self.st_samples))
        m = self._sample_mask_cache.get(i)
        if m is None:
            m = self._sample_mask_cache[i] = support_samples(sup, self.st_samples)
        return m

    def _inside_st(self, idx: np.ndarray, st: np.ndarray) -> np.ndarray:
        """Visibility sample positions of nodes whose real support is a polygon: f[len(idx), P, 2]. Points
        outside a node's support are moved to the nearest point inside, so the received function is extended
        from the node's own side (a lit piece is not darkened by the umbra its parallelogram overlaps)
        [HA04 3.2.3]. ``st`` is always the solver's quadrature + testing points; each node's positions are
        made once (a few vectorised GEOS calls per batch of new nodes) and kept in an array by node."""
        n = len(self.h.support)
        if self._inside_pts is None or len(self._inside_pts) < n:
            grow = max(n, 2 * (0 if self._inside_pts is None else len(self._inside_pts)))
            pts = np.zeros((grow, len(st), 2))
            done = np.zeros(grow, dtype=bool)
            if self._inside_pts is not None:
                pts[: len(self._inside_pts)] = self._inside_pts
                done[: len(self._inside_done)] = self._inside_done
            self._inside_pts, self._inside_done = pts, done
        new = np.unique(idx[~self._inside_done[idx]])
        if len(new):
            sup = np.empty(len(new), dtype=object)
            sup[:] = [self.h.support[i] for i in new]
            out = np.broadcast_to(st, (len(new),) + st.shape).copy()
            outside = ~shapely.intersects_xy(sup[:, None], st[None, :, 0], st[None, :, 1])
            outside &= ~shapely.is_empty(sup)[:, None]  # an empty support (no area, no links) keeps st
            outside &= ~self.dm.pieces_smooth(new)[:, None]  # event-line pieces: the light continues smoothly
            rows, cols = np.nonzero(outside)
            if len(rows):
                urows, at = np.unique(rows, return_inverse=True)
                polys = sup[urows]
                inner = shapely.buffer(polys, -1e-4 * np.sqrt(np.maximum(shapely.area(polys), 1e-300)))
                target = np.where(shapely.is_empty(inner), polys, inner)
                lines = shapely.shortest_line(target[at], shapely.points(st[cols]))
                out[rows, cols] = shapely.get_coordinates(lines)[0::2]
            self._inside_pts[new] = out
            self._inside_done[new] = True
        return self._inside_pts[idx]

    # -- visibility ------------------------------------------------------------------------------------------
    def _points(self, idx: np.ndarray, st: np.ndarray) -> np.ndarray:
        h = self.h
        return h.origin[idx, None] + st[None, :, 0, None] * h.u[idx, None] + st[None, :, 1, None] * h.v[idx, None]

    def _visibility(self, e_idx, r_idx, shooter: int, light_pos=None, extra_st=None, channels: bool = False):
        """Visible fractions at the receivers' quadrature nodes and testing points: f[L, Q + T]
        (f[L, Q + T + 1] with one extra point per link, extra_st f[L, 2]). ``channels``: (V, Vc) with Vc one
        V per colour channel f[L, Q + T, 3] where a backend gives them (``VisibilityBackend.per_channel``:
        emitters whose channels of U differ in shape), else None."""
        known = self.dm.known_sides(e_idx, r_idx, shooter, light_pos is not None)
        if known is not None:  # pieces wholly lit or wholly in the umbra need no query [HA04 4.3]
            return self._visibility_known(known, e_idx, r_idx, shooter, light_pos, extra_st, channels)
        return self.query_visibility(e_idx, r_idx, shooter, light_pos, extra_st, channels)

    def query_visibility(self, e_idx, r_idx, shooter, light_pos=None, extra_st=None, channels: bool = False):
        """``_visibility`` by the backend's queries, no link's side known: ``shooter`` is the emitter surface
        (int) or, for area links of several emitter surfaces at once, each link's i[L] (the Galerkin passes:
        one backend call per batch, not one per emitter surface; each link's numbers are those of its own
        surface's call)."""
        h = self.h
        L = len(r_idx)
        # Testing points on the patch boundary are moved a hair inside, so that a shadow boundary
        # running along a patch edge gives them the value of this patch's side [HA04 3.2.2].
        st = np.concatenate([self.st_q, 0.5 + (self.st_t - 0.5) * (1.0 - 2e-4)])
        V = np.ones((L, len(st) + (0 if extra_st is None else 1)))
        if not self.vis.queries or L == 0:
            return (V, None) if channels else V
        rsurf = h.surface[r_idx]
        n_surf = len(self.scene.surfaces)
        # links grouped by (emitter surface, receiver surface): one shaft's candidates per pair
        ssurf = np.zeros(L, np.int64) if light_pos is not None else np.broadcast_to(np.asarray(shooter, np.int64), (L,))
        pair = ssurf * n_surf + rsurf
        up, inv = np.unique(pair, return_inverse=True)  # the query's surface pairs, each link's pair
        inv = inv.ravel()
        if light_pos is None:
            keys = list(zip((up // n_surf).tolist(), (up % n_surf).tolist(), strict=True))
        else:
            keys = [("light", shooter, r) for r in (up % n_surf).tolist()]
        cache = self._pair_cache
        miss = np.nonzero(~np.fromiter(map(cache.__contains__, keys), bool, len(keys)))[0]
        if light_pos is None and len(self.tris) and len(miss) >= PAIR_BATCH_MIN:
            # many new surface pairs: their shaft candidates in one array pass
            self.fill_pair_candidates(up[miss] // n_surf, up[miss] % n_surf)  # fills every pair it is given
            miss = miss[:0]
        for i in miss.tolist():  # the few pairs left (fewer than PAIR_BATCH_MIN, or a point light's)
            s, r = divmod(int(up[i]), n_surf)
            if light_pos is None:
                self._pair_candidates(keys[i], self.scene.surfaces[s].vertices, self.scene.surfaces[r].vertices, [s, r])
            else:
                self._pair_candidates(keys[i], light_pos[None], self.scene.surfaces[r].vertices, [r])
        got = list(map(cache.__getitem__, keys))
        counts = np.fromiter(map(len, got), np.int64, len(got))
        flat = np.concatenate(got).astype(np.int64) if counts.sum() else np.zeros(0, np.int64)
        pair_cands = LinkCandidates(flat, np.cumsum(counts) - counts, counts)  # one row per surface pair
        P = V.shape[1]
        self.c.vis_points += L * P
        if not len(pair_cands.flat):  # nothing can come between any pair: no visibility work
            self.c.vis_culled_points += L * P
            return (V, None) if channels else V
        x = self._vis_points(r_idx, st)  # [L, P, 3]
        if extra_st is not None:
            xe = h.origin[r_idx] + extra_st[:, :1] * h.u[r_idx] + extra_st[:, 1:] * h.v[r_idx]
            x = np.concatenate([x, xe[:, None, :]], axis=1)
        # per-link box culling inside the pair's candidates
        if light_pos is None:
            ey = self._points(e_idx, np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float))
        else:
            ey = np.broadcast_to(light_pos, (L, 1, 3))
        xr = self._points(r_idx, np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float))
        allp = np.concatenate([ey, xr], axis=1)
        lo, hi = allp.min(axis=1), allp.max(axis=1)
        per_link = self.link_candidates(inv, pair_cands, lo, hi)
        counts = per_link.counts
        need = np.nonzero(counts > 0)[0]
        self.c.vis_culled_points += (L - len(need)) * P
        if len(need) == 0:
            return (V, None) if channels else V
        if channels and self.vis.per_channel:
            Vc = self.vis.fill(self, V, x, e_idx, r_idx, need, per_link, counts, light_pos, channels=True)
            return V, Vc
        self.vis.fill(self, V, x, e_idx, r_idx, need, per_link, counts, light_pos)  # visibility.backends
        return (V, None) if channels else V

    def link_candidates(self, pair_of, pair_cands: LinkCandidates, lo: np.ndarray, hi: np.ndarray) -> LinkCandidates:
        """Each link's candidate occluders: those of its surface pair (row ``pair_of[l]`` of ``pair_cands``)
        whose boxes meet the link's box (lo, hi f[L, 3]), in the pair's order; one array pass over the
        (link, candidate) entries, in chunks of about ``LINK_ENTRY_CHUNK`` entries (a loop over chunks)."""
        pair_of = np.asarray(pair_of, np.int64)
        L = len(pair_of)
        n = pair_cands.counts[pair_of]
        ends = np.cumsum(n)
        cuts = np.searchsorted(ends, np.arange(LINK_ENTRY_CHUNK, int(ends[-1]) if L else 0, LINK_ENTRY_CHUNK), "left")
        bounds = np.unique(np.concatenate([[0], cuts + 1, [L]]).clip(0, L))
        parts, kept = [], []
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):  # a loop over entry chunks
            c = LinkCandidates.of_groups(pair_of[a:b], pair_cands)
            rows = np.repeat(np.arange(a, b), c.counts)
            keep = culling.boxes_overlap_rows(lo[rows], hi[rows], self.tri_lo[c.flat], self.tri_hi[c.flat])
            parts.append(c.flat[keep])
            kept.append(np.bincount(rows[keep] - a, minlength=b - a))
        flat = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        counts = np.concatenate(kept).astype(np.int64) if kept else np.zeros(0, np.int64)
        return LinkCandidates(flat, np.cumsum(counts) - counts, counts)

    def _visibility_known(self, known, e_idx, r_idx, shooter, light_pos, extra_st, channels: bool = False):
        """``_visibility`` with the links of known receivers answered without a query (``dm.known_sides``)."""
        P = len(self.st_q) + len(self.st_t) + (0 if extra_st is None else 1)
        V = np.repeat(np.where(known < 0, 1.0, known)[:, None], P, axis=1)
        n_known = int(np.sum(known >= 0)) * P
        self.c.vis_points += n_known
        self.c.vis_known_points += n_known
        sel = np.nonzero(known < 0)[0]
        Vc = None
        if len(sel):
            got = self._visibility(
                None if e_idx is None else e_idx[sel],
                r_idx[sel],
                shooter,
                light_pos=light_pos,
                extra_st=None if extra_st is None else extra_st[sel],
                channels=channels,
            )
            V[sel], Vc_sel = got if channels else (got, None)
            if Vc_sel is not None:  # known sides are 0 or 1 in every channel
                Vc = np.repeat(V[..., None], Vc_sel.shape[-1], axis=-1)
                Vc[sel] = Vc_sel
        return (V, Vc) if channels else V

    # -- one batch of links --------------------------------------------------------------------------------
    def _area_batch(self, shooter: int, e_idx: np.ndarray, r_idx: np.ndarray, force_visible: bool = False):
        h = self.h
        L = len(r_idx)
        Vc = None  # one V per colour channel f[L, P, 3] where the emitter's channels differ (shooting only:
        # galerkin's stored links, shooter -1, keep one V for the B they transport in every pass)
        if force_visible:
            V = np.ones((L, self.q * self.q + len(self.st_t)))
        elif shooter >= 0:
            V, Vc = self._visibility(e_idx, r_idx, shooter, channels=True)
        else:
            V = self._visibility(e_idx, r_idx, shooter)
        Vk = V if Vc is None else Vc  # what the transport multiplies H by (the oracle and DM read V)
        if shooter >= 0 and not force_visible and not self.cfg.record_links:
            Vk = self._leaf_light(e_idx, r_idx, V, Vk)
        Q = self.q * self.q
        full = self.support_edges.is_full(e_idx).astype(float)
        m_fine = self.support_edges.fine_masks(e_idx)  # every new emitter node's quarter masks at once
        rg, eg = h.geom(r_idx), h.geom(e_idx)
        far = far_field(rg, eg)
        self.c.far_links += int(far.sum())
        self.c.near_links += int(L - far.sum())
        out = [np.zeros((L, self.k * self.k, 3)), np.zeros(L), np.zeros(L), np.zeros((L, 3))]
        # near links of masked emitters subtract the exact term over their real support, in groups by padded
        # edge count (one polygon with many vertices must not pad the batch); group 0: far or full emitters
        group = np.where(far | (full > 0), 0, self.support_edges.bucket_of(e_idx))
        for near, eb in [(False, 0)] + [(True, int(g)) for g in np.unique(group)]:
            sel = np.nonzero((far != near) & (group == eb))[0]
            if len(sel) == 0:
                continue
            b = LinkBatch(len(sel), self.dtype)
            args = (
                b.pad(rg[sel]),
                b.pad(eg[sel]),
                b.pad(h.U[e_idx[sel]]),
                b.pad(np.ones((len(sel), 3))),  # irradiance: the oracle's error does not scale with rho
                b.pad(self.support_edges.weights(r_idx[sel])),
                b.pad(self.support_edges.weights(e_idx[sel])),
                b.pad(m_fine[sel]),
                b.pad(full[sel]),
                b.pad(h.m_t[r_idx[sel]]),
                b.pad(Vk[sel, :Q]),
                b.pad(Vk[sel, Q:]),
                b.valid,
            )
            edges = edge_ok = proj = None
            if eb:
                edges, edge_ok = (b.pad(a) for a in self.support_edges.gather(e_idx[sel], eb))
            if self.support_edges.fitted(r_idx[sel]).any():  # masked receivers: projection over the support
                proj = b.pad(self.support_edges.receive_rule(r_idx[sel]))
            args += (edges, edge_ok, proj)
            self.c.kernel_calls += 1
            res = b.call(area_link_kernel, *args, k=self.k, q=self.q, near=near)
            for o, r in zip(out, res, strict=True):
                o[sel] = r
        dH, err_r, err_e, P_inc = out
        dR = self.rho[h.surface[r_idx]][:, None, :] * dH
        return LinkResult(dR, dH, err_r, err_e, P_inc, V, m_fine)

    def _leaf_light(self, e_idx: np.ndarray, r_idx: np.ndarray, V: np.ndarray, Vk: np.ndarray) -> np.ndarray:
        """Vk times the leaves' light over the node's (``leaf_light.leaf_ratio``) on the partly occluded links
        from inner emitter nodes, which get no exact power: f[L, P, 3] where some link has it, else Vk. With
        the ray backend V itself is resampled there, one ray per leaf weighted by that leaf's light at the
        point, or where the user asks for more than ``PER_POINT_SAMPLES`` samples one ray per point of the
        leaves' 3 x 3 rule (``leaf_light.visible_leaf_light``): the backend's grid on the node's square weighs a
        few point values of the leaves' light and does not converge on a triangle's root (issue 20). Other
        backends keep their V. The oracle and DM read the backend's V.
        Not with ``record_links``: the frozen transport's blocks are linear in the node's coefficients and
        replay one V_q per link, so a recorded solve keeps V H_node and its freeze stays the solve.
        With the ray backend also the links it finds wholly dark (V = 0 at every point) from inner nodes that
        straddle the receiver's plane (``straddles_receiver_plane``): the backend's samples with kernel weight
        lie in front of that plane, and where none of its grid does it falls back to the unweighted fraction of
        samples behind it (the triangle Cornell box: floor_a's root onto the short block's faces, V = 0 where
        float64 segments see the whole visible part, about 0.6 % of the floor's shot)."""
        h = self.h
        inner = h.n_children[e_idx] > 0
        part = np.any(V < 1.0, axis=1) & np.any(V > 0.0, axis=1) & inner
        if self.vis.name == "ray":
            dark = np.nonzero(np.all(V <= 0.0, axis=1) & inner)[0]
            if len(dark):
                part[dark[self.straddles_receiver_plane(e_idx[dark], r_idx[dark])]] = True
        if not part.any():
            return Vk
        sel = np.nonzero(part)[0]
        x = self._points(r_idx[sel], np.concatenate([self.st_q, self.st_t]))
        n_r, n_e = self.normals[h.surface[r_idx[sel]]], self.normals[h.surface[e_idx[sel]]]
        out = np.repeat(Vk[..., None], 3, axis=-1) if Vk.ndim == 2 else Vk.copy()
        if self.vis.name == "ray":  # V resampled on the leaves, with the leaves' light as weights
            es, rs = e_idx[sel], r_idx[sel]
            xv = self._vis_points(rs)
            out[sel] = leaf_light.visible_leaf_light(
                h,
                es,
                x,
                xv,
                n_r,
                n_e,
                out[sel],
                lambda li, c: self._leaf_blocked(es[li], rs[li], xv[li], c),
                per_point=self.cfg.samples > PER_POINT_SAMPLES,
            )
            return out
        out[sel] *= leaf_light.leaf_ratio(h, e_idx[sel], x, n_r, n_e)
        return out

    def straddles_receiver_plane(self, e_idx: np.ndarray, r_idx: np.ndarray) -> np.ndarray:
        """b[L]: the emitter node's parallelogram has corners on both sides of the receiver's plane (farther than
        1e-9 of the node's size from it): some of the emitter lies behind the receiver, where it sends nothing."""
        h = self.h
        e_idx, r_idx = np.asarray(e_idx, np.int64), np.asarray(r_idx, np.int64)
        o, u, v = h.origin[e_idx], h.u[e_idx], h.v[e_idx]
        corners = np.stack([o, o + u, o + v, o + u + v], axis=1)  # f[L, 4, 3]
        n = self.normals[h.surface[r_idx]]
        d = np.einsum("lkc,lc->lk", corners - h.origin[r_idx, None], n)
        tol = 1e-9 * (np.linalg.norm(u, axis=1) + np.linalg.norm(v, axis=1))
        return (d.max(axis=1) > tol) & (d.min(axis=1) < -tol)

    def _vis_points(self, r_idx: np.ndarray, st: np.ndarray | None = None) -> np.ndarray:
        """The points ``query_visibility`` casts its rays from, f[L, P, 3]: the receivers' points at st f[P, 2]
        (default: the quadrature points and the testing points a hair inside the patch), those of masked
        receivers moved inside their supports (made once per node)."""
        h = self.h
        if st is None:
            st = np.concatenate([self.st_q, 0.5 + (self.st_t - 0.5) * (1.0 - 2e-4)])
        x = self._points(r_idx, st)
        sel = np.nonzero(refine.has_support(h, r_idx))[0]
        if len(sel):
            i = r_idx[sel]
            st_in = self._inside_st(i, st)
            x[sel] = h.origin[i, None] + st_in[..., :1] * h.u[i, None] + st_in[..., 1:] * h.v[i, None]
        return x

    def _leaf_blocked(self, e_idx: np.ndarray, r_idx: np.ndarray, xv: np.ndarray, c: np.ndarray) -> np.ndarray:
        """b[L, P, S]: whether the ray backend finds the segment from xv[l, p] to the emitter sample c[s] (or
        c[l, s]) blocked, for area links e_idx -> r_idx (i[L]) whose samples c f[S, 3] (the same for every
        link) or f[L, S, 3] (each link's) lie on the emitter node. The candidates are the surface pair's shaft
        candidates whose boxes meet the link's (points and samples)."""
        h = self.h
        L, P, S = len(r_idx), xv.shape[1], c.shape[-2]
        out = np.zeros((L, P, S), bool)
        if L == 0 or S == 0 or not len(self.tris):
            return out
        c = np.broadcast_to(c, (L, S, 3))
        se, sr = h.surface[e_idx], h.surface[r_idx]
        lo = np.minimum(xv.min(axis=1), c.min(axis=1))
        hi = np.maximum(xv.max(axis=1), c.max(axis=1))
        n_surf, surf = len(self.scene.surfaces), self.scene.surfaces
        up, inv = np.unique(se * n_surf + sr, return_inverse=True)  # the links' surface pairs (cached by now)
        got = [
            self._pair_candidates((a, b), surf[a].vertices, surf[b].vertices, [a, b])
            for a, b in zip((up // n_surf).tolist(), (up % n_surf).tolist(), strict=True)
        ]
        n = np.fromiter(map(len, got), np.int64, len(got))
        flat = np.concatenate(got).astype(np.int64) if n.sum() else np.zeros(0, np.int64)
        per_link = self.link_candidates(inv.ravel(), LinkCandidates(flat, np.cumsum(n) - n, n), lo, hi)
        need = np.nonzero(per_link.counts > 0)[0]
        if len(need) == 0:
            return out
        width = buckets(per_link.counts[need], 8)
        for C in np.unique(width):  # links grouped by candidate count, as the ray backend's fill
            li = need[width == C]
            Sp = S if link_tiled(S, int(C)) else bucket(S, 8)  # tiled: no kernel shape depends on S
            Ln = bucket(len(li), 8)
            idx, tv = per_link.padded(li, int(C), rows=Ln)
            tris = np.where(tv[..., None], self.tris[idx].reshape(Ln, int(C), 9), 0.0)
            xx = np.zeros((Ln, P, 3))
            xx[: len(li)] = xv[li]
            yy = np.zeros((Ln, Sp, 3))
            yy[: len(li)] = np.concatenate([c[li], np.repeat(c[li, :1], Sp - S, axis=1)], axis=1)
            ny = np.zeros((Ln, 3))
            ny[: len(li)] = self.normals[se[li]]
            nx = np.zeros((Ln, 3))
            nx[: len(li)] = self.normals[sr[li]]
            out[li] = link_hits(xx, yy, tris, tv, ny, nx)[: len(li), :, :S]
        self.c.vis_rays += len(need) * P * S
        return out

    def _point_batch(self, j: int, r_idx: np.ndarray, force_visible: bool = False):
        h = self.h
        light = self.scene.point_lights[j]
        L = len(r_idx)
        # the foot of the light on each patch: a close light's peak lies between the testing points
        st_x = np.clip(_foot_st(light.position, h.origin[r_idx], h.u[r_idx], h.v[r_idx]), 0.0, 1.0)
        m_x = np.ones(L)
        for i in np.nonzero(refine.has_support(h, r_idx))[0]:
            m_x[i] = point_mask(h.support[int(r_idx[i])], st_x[i : i + 1])[0]
        if force_visible:
            V = np.ones((L, self.q * self.q + len(self.st_t) + 1))
        else:
            V = self._visibility(None, r_idx, j, light_pos=light.position, extra_st=st_x)
        Q = self.q * self.q
        T = len(self.st_t)
        b = LinkBatch(L, self.dtype)
        args = (
            b.pad(h.geom(r_idx)),
            b.pad(np.broadcast_to(light.position, (L, 3))),
            b.pad(np.broadcast_to(light.intensity, (L, 3))),
            b.pad(np.ones((L, 3))),  # irradiance: the oracle's error does not scale with rho
            b.pad(h.m_q[r_idx]),
            b.pad(h.m_t[r_idx]),
            b.pad(V[:, :Q]),
            b.pad(V[:, Q : Q + T]),
            b.valid,
            b.pad(st_x),
            b.pad(V[:, Q + T]),
            b.pad(m_x),
        )
        self.c.kernel_calls += 1
        dH, err_r, P_inc = b.call(point_link_kernel, *args, k=self.k, q=self.q)
        dR = self.rho[h.surface[r_idx]][:, None, :] * dH
        return LinkResult(dR, dH, err_r, np.zeros(L), P_inc, V, None)

    # -- shots ------------------------------------------------------------------------------------------------
    def _nonempty_children(self, i: int) -> np.ndarray:
        kids = self.h.split_regular(i)
        return kids[~self.h.empty[kids]]

    def _shoot(self, shooter: int, is_light: bool):
        """One shot; returns the power shot and delivered (per channel)."""
        h, cfg, scene = self.h, self.cfg, self.scene
        n_surf = len(scene.surfaces)
        if is_light:
            light = scene.point_lights[shooter]
            receivers = list(np.nonzero(((light.position - self.centres) * self.normals).sum(-1) > self.tol_geom)[0])
            P_shot = self.light_unshot[shooter].copy()
        else:
            # orientation culling, vectorised over receivers: some part of each in front of the other
            n_s, c_s = self.normals[shooter], self.centres[shooter]
            r_front = np.max((self.vert_pad - c_s) @ n_s, axis=1) > self.tol_geom
            offsets = np.sum(self.centres * self.normals, axis=1)
            s_front = np.max(self.normals @ self.vert_pad[shooter].T - offsets[:, None], axis=1) > self.tol_geom
            faces = r_front & s_front
            if cfg.clustering and self.vis.queries:  # surfaces behind a closed cluster's wall: no link, no query
                faces &= self._unblocked(shooter)
            faces[shooter] = False
            receivers = list(np.nonzero(faces)[0])
            shooter_nodes = np.concatenate(h.descendants_by_level(h.roots[[shooter]]))
            leaves = shooter_nodes[h.n_children[shooter_nodes] == 0]
            P_shot = h.power(leaves, h.U).sum(axis=0)
        self.c.skipped_receivers += n_surf - len(receivers) - (0 if is_light else 1)
        R = np.zeros((h.cap, h.n2, 3))
        delivered = np.zeros(3)
        recorded = []
        pend_e = np.full(len(receivers), -1 if is_light else h.roots[shooter], np.int64)
        pend_r = h.roots[np.array(receivers, np.int64)] if receivers else np.zeros(0, np.int64)
        # The oracle's error is relative to the power of this shot, so that every shot is as
        # accurate as the first and a long run of weak shots cannot create or lose energy.
        eps_abs = cfg.eps * max(float(np.max(P_shot)), 1e-300)
        reference = self.audit.reference(self, shooter, is_light, receivers)
        rec = np.array(receivers, np.int64)
        own = None if is_light else h.real_area[[shooter]]
        self.oracle.start_shot(P_shot, area_ref=float(reach_area(self, np.zeros(len(rec)), rec, 1, own)[0]))
        while len(pend_r):
            e_b, r_b = pend_e[: cfg.max_batch], pend_r[: cfg.max_batch]
            pend_e, pend_r = pend_e[cfg.max_batch :], pend_r[cfg.max_batch :]
            res = self._point_batch(shooter, r_b) if is_light else self._area_batch(shooter, e_b, r_b)
            dR, dH, P_inc, Vq = res.dR, res.dH, res.P_inc, res.V[:, : self.q * self.q]
            err_r, err_e = self.oracle.errors(is_light, e_b, r_b, res, eps_abs=eps_abs)
            split_e, split_r = self.oracle.decide(e_b, r_b, err_r, err_e, eps_abs, is_light)
            accept = ~(split_e | split_r)
            exact = power = None
            if not is_light:  # unoccluded links onto whole receivers deliver their exact power
                rho_b = self.rho[h.surface[r_b]]
                dR, dH, exact, power = exact_power.apply(h, r_b, dH, rho_b, self.oracle.link_power, accept)
            new_e, new_r = [], []
            disc_kids = {}
            if cfg.discontinuities and self.vis.queries:
                disc_kids = self.dm.splits(shooter, is_light, e_b, r_b, split_r, eps_abs, res.V)
            if split_r.any() or split_e.any():  # children from the hierarchy's tables, whole arrays
                ne, nr = refine.child_links(h, e_b, r_b, split_e, split_r, disc_kids)
                new_e, new_r = [ne], [nr]
            self.c.refined_receiver += int(split_r.sum())
            self.c.refined_emitter += int(split_e.sum())
            if h.cap > len(R):
                R = np.concatenate([R, np.zeros((h.cap - len(R), h.n2, 3))])
            if h.cap > len(self.H_in):
                self.H_in = np.concatenate([self.H_in, np.zeros((h.cap - len(self.H_in), h.n2, 3))])
            acc = np.nonzero(accept)[0]
            np.add.at(R, r_b[acc], dR[acc])
            np.add.at(self.H_in, r_b[acc], dH[acc])
            rho_r = self.rho[h.surface[r_b[acc]]]
            # The delivered power is that of the received irradiance on the receiver's real support (exact
            # moments), so the bookkeeping matches the unshot power it creates, for black receivers too.
            P_inc = np.array(P_inc)
            P_inc[acc] = np.sqrt(h.area[r_b[acc]])[:, None] * np.einsum("na,nac->nc", h.moment[r_b[acc]], dH[acc])
            delivered += P_inc[acc].sum(axis=0)
            self.absorbed += ((1.0 - rho_r) * P_inc[acc]).sum(axis=0)
            self.c.links += len(acc)
            if cfg.record_links and len(acc):
                recorded.append((e_b[acc], r_b[acc], Vq[acc], None if exact is None else exact[acc], power))
            if new_r:
                pend_e = np.concatenate([pend_e] + new_e)
                pend_r = np.concatenate([pend_r] + new_r)
        # push-pull every receiver tree, then move the shot radiosity into B and U
        if receivers:
            roots = h.roots[np.array(receivers, np.int64)]
            dB = h.push_pull(R[: h.size], roots)
            nodes = np.concatenate(h.descendants_by_level(roots))
            h.B[nodes] += dB[nodes]
            h.U[nodes] += dB[nodes]
        if is_light:
            self.light_unshot[shooter] = 0.0
        else:
            nodes = np.concatenate(h.descendants_by_level(h.roots[[shooter]]))
            h.U[nodes] = 0.0
        self.escaped += P_shot - delivered
        self.audit.add(P_shot, delivered, reference)
        if cfg.record_links and recorded:
            self.links.append(
                ShotLinks(
                    shooter=shooter,
                    emitter=np.concatenate([r[0] for r in recorded]),
                    receiver=np.concatenate([r[1] for r in recorded]),
                    V_q=np.concatenate([r[2] for r in recorded]),
                    shooter_kind="light" if is_light else "surface",
                    **({} if is_light else exact_power.recorded([r[3] for r in recorded], [r[4] for r in recorded])),
                )
            )
        return P_shot, delivered

    def unshot_powers(self, clamp: bool = True) -> np.ndarray:
        """Unshot power per surface: f[n_surfaces, 3].

        M2/M3 polynomials can dip below zero in shadows, so a surface's unshot power can be slightly
        negative: clamped for choosing shooters, kept as it is for the energy balance."""
        h = self.h
        leaves = h.leaves()
        p = h.power(leaves, h.U)
        out = np.zeros((len(self.scene.surfaces), 3))
        np.add.at(out, h.surface[leaves], p)
        return np.maximum(out, 0.0) if clamp else out

    def run(self):
        with CompileClock() as clock:  # every jit's trace and compile, the ray kernel's too
            return self._run(clock)

    def _run(self, clock: CompileClock):
        from .solution import Solution

        cfg = self.cfg
        t0 = time.perf_counter()
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(desc=f"shooting ({cfg.basis})", unit="shot")
        target = cfg.shoot_tol * self.P_ref
        stop = "max_shots"
        while self.shots < cfg.max_shots:
            surf_unshot = self.unshot_powers()
            cand_surf = surf_unshot.sum(axis=1)
            cand_light = self.light_unshot.sum(axis=1)
            remaining = float(np.max(surf_unshot.sum(axis=0) + self.light_unshot.sum(axis=0)))
            # every light shoots at least once, however dim next to the others (a 1e-6 light still lights)
            first = [i for i, s in enumerate(self.scene.surfaces) if s.is_emitter and i not in self.shot_surfaces]
            first_light = [j for j in range(len(cand_light)) if cand_light[j] > 0 and j not in self.shot_lights]
            if remaining <= target and not first and not first_light:
                stop = "tolerance"
                break
            if remaining <= target:
                if first_light:
                    cand_light = np.where(np.isin(np.arange(len(cand_light)), first_light), cand_light, -1.0)
                    cand_surf = np.full_like(cand_surf, -2.0)
                else:
                    cand_surf = np.where(np.isin(np.arange(len(cand_surf)), first), cand_surf, -1.0)
                    cand_light = np.full_like(cand_light, -2.0)
            if len(cand_light) and cand_light.max() >= (cand_surf.max() if len(cand_surf) else 0):
                j = int(np.argmax(cand_light))
                P_shot, delivered = self._shoot(j, is_light=True)
                self.shot_lights.add(j)
                who = self.scene.point_lights[j].name
            else:
                j = int(np.argmax(cand_surf))
                P_shot, delivered = self._shoot(j, is_light=False)
                self.shot_surfaces.add(j)
                who = self.scene.surfaces[j].name
            self.shots += 1
            self.history.append(
                dict(
                    shot=self.shots,
                    shooter=who,
                    shot_power=P_shot.tolist(),
                    delivered=delivered.tolist(),
                    unshot=remaining,
                    patches=self.h.size,
                    links=self.c.links,
                    seconds=time.perf_counter() - t0,
                )
            )
            if bar is not None:
                bar.update(1)
                bar.set_postfix(shooter=who, unshot=f"{remaining / self.P_ref:.2e}", patches=self.h.size)
            if budget := convergence.budget_spent(self):
                stop = budget
                break
        if bar is not None:
            bar.close()
        seconds = time.perf_counter() - t0
        stats = convergence.finish(self, self._stats(seconds, clock.seconds), stop)
        return Solution(self.scene, cfg, self.h, stats, self.links, self.history)

    def _stats(self, seconds: float, compile_seconds: float) -> dict:
        footprints = self.h.footprints.stats(self.scene)  # what the supports leave out (wavjax.footprints)
        return self.solve_stats(seconds, compile_seconds).to_dict() | {"footprints": footprints}

    def solve_stats(self, seconds: float, compile_seconds: float) -> SolveStats:
        arrived = energy.received_power(self.h, self.H_in, len(self.scene.surfaces)).sum(axis=0)
        return SolveStats(
            patches=int(self.h.size),
            leaves=int(len(self.h.leaves())),
            memory_bytes=self.h.memory_bytes(),
            seconds=seconds,
            compile_seconds=compile_seconds,
            shots=int(self.shots),
            emitted=self.emitted,
            absorbed=self.absorbed,
            unshot=self.unshot_powers(clamp=False).sum(axis=0) + self.light_unshot.sum(axis=0),
            escaped=self.escaped,
            counters=self.c,
            visibility=self.cfg.visibility,
            discontinuities=self.cfg.discontinuities,
            special_bytes=int(self.h.special_bytes),
            devices=sharding.devices(),
            energy=self.audit.stats(arrived, self.escaped),
            visibility_backend=self.vis.stats(self),
        )


# Solver class by SolverConfig.method; other methods register themselves (wavjax.galerkin), so none is imported here.
METHODS: dict = {"shooting": Solver}


def solve(scene: Scene, config: SolverConfig | None = None):
    """Solve the scene's radiosity; returns a ``Solution`` (see shared/API.md)."""
    config = config or SolverConfig()
    return METHODS[getattr(config, "method", "shooting")](scene, config).run()
