"""Stored-link Galerkin radiosity: refine, solve, re-refine on one link hierarchy [HSA91, CAH00].

The same oracle, kernels, visibility and discontinuity splits as the progressive shooting of
``solver`` (``GalerkinSolver`` subclasses ``Solver`` and calls its batch methods), but the links are
kept. A pass evaluates the oracle on every stored link with the current radiosity B of its emitter
(where a shot uses the unshot part), replaces refused links by links to the children of the
receiver or of the emitter, as a shot does, until every link is accepted; then
B = E + rho T B + rho S I is solved on the stored links by ``transport.FrozenTransport`` (jitted
block-sparse matvecs, segment sums over the link arrays) with GMRES, BiCGSTAB or Jacobi sweeps.
Passes repeat until one refines no link (Hanrahan-Salzman-Aupperle's refine / solve loop).

Oracle threshold: a shot's is relative to the power it shoots; a link's here is relative to the
power leaving its emitter's surface (eps * P_surface), so both modes refine a surface's links to
the same relative accuracy. Links whose emitter is still dark (B = 0 before the first solve) are
accepted at the roots and refined in a later pass, once light reaches the emitter.

Energy: the last pass's oracle runs on the final B, so its incident powers give the balance
emitted = absorbed + escaped + residual (leaving power minus delivered power is what escaped: a
closed scene has none), with nothing unshot.
"""

from __future__ import annotations

import time
import warnings
from collections import deque
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from . import clustering, convergence, exact_power, oracle, refine
from .config import ConfigError
from .oracle import reach_area
from .runtime import CompileClock
from .solver import METHODS, Solver
from .transport import LINEAR_SOLVERS, BlockCache, FrozenTransport, Operator

__all__ = ["GalerkinSolver", "MAX_PASSES", "GALERKIN_LINEAR", "BATCH_VISIBILITY", "SKIP_REFINED", "SKIP_IDLE"]

MAX_PASSES = 16  # refine / solve passes before the solve stops unconverged
# relative residual (max norm) below which the linear solve counts as converged, by dtype
LINEAR_OK = {"float64": 1e-8, "float32": 1e-4}
_FACING_CHUNK = 256  # emitter rows per block of the pairwise orientation test
GS_GROUPS = 8  # link groups of a Gauss-Seidel sweep (each sees the groups updated before it)
GALERKIN_LINEAR = LINEAR_SOLVERS + ("gauss_seidel",)
# a batch's new links of every emitter surface in one visibility query (``GalerkinSolver._visibility``);
# False: one query per emitter surface (benchmarks/bench_galerkin_vis_ab.py switches it)
BATCH_VISIBILITY = True
# a pass after the second that refines at most this fraction of the stored links ends the solve without a new
# linear solve: B stays the last solve's (on the links before those few refinements, which the solution keeps
# for ``freeze``), pushed to the new leaves; 0 solves after every refining pass (stats["galerkin"]["skipped"])
SKIP_REFINED = 0.0
# stored area links that see nothing of their emitter (V = 0 everywhere) skip the oracle's re-check in later passes
# (``GalerkinSolver._refine``; False re-checks them: the same links, for A/B runs)
SKIP_IDLE = True


@partial(jax.jit, static_argnums=(0, 5, 6, 7))
def _gauss_seidel(static, arrays, E, I, rho, tol: float, max_iter: int, groups: int = GS_GROUPS):
    """Leaf coefficients of B = E + rho T B + rho S I by block Gauss-Seidel sweeps over the frozen links.

    The block links and the power rows (each sorted by receiver) are cut into ``groups`` groups (one
    group: Jacobi sweeps), group g taking the g-th part of each; each group
    gathers from the current B, its received radiosity replaces its previous one, and B is pushed again
    before the next group, so later groups see the light the earlier ones just delivered. Stops when a
    sweep changes B by less than tol times the largest transported part |B - b| (plus 8 ulp), as the
    Jacobi sweeps do, or after max_iter sweeps. Returns (X f[NL, n2, 3], sweeps)."""
    op = Operator(static, arrays)
    b = op._source(E, I, rho)
    if not op.has_area:
        return b, jnp.asarray(0)
    L, n2 = op.K.shape[0], op.K.shape[1]
    G = min(groups, max(L, op.Kp.shape[0]))
    C, Cp = -(-L // G), -(-op.Kp.shape[0] // G)
    pad, pad_p = G * C - L, G * Cp - op.Kp.shape[0]  # zero blocks / rows into the last receiver: they deliver nothing
    K = jnp.concatenate([op.K, jnp.zeros((pad,) + op.K.shape[1:], op.K.dtype)]).reshape(G, C, n2, n2)
    emi = jnp.concatenate([op.emi, jnp.zeros(pad, op.emi.dtype)]).reshape(G, C)
    rec = jnp.concatenate([op.rec, jnp.full(pad, op.rec[-1], op.rec.dtype)]).reshape(G, C)
    Kp = jnp.concatenate([op.Kp, jnp.zeros((pad_p, n2), op.Kp.dtype)]).reshape(G, Cp, n2)
    emi_p = jnp.concatenate([op.emi_p, jnp.zeros(pad_p, op.emi_p.dtype)]).reshape(G, Cp)
    rec_p = jnp.concatenate([op.rec_p, jnp.full(pad_p, op.rec_p[-1], op.rec_p.dtype)]).reshape(G, Cp)
    rho_n = rho[op.node_surface][:, None, :]
    tol = jnp.asarray(tol, b.dtype)
    ulp8 = jnp.asarray(8 * jnp.finfo(b.dtype).eps, b.dtype)

    def group(c, g):  # a group of block links and a group of power rows (one row each, coefficient 0)
        x, R, Ys, Yp = c
        Xs = op._pull_shots(x)
        Y = op._link_products(K[g], emi[g], Xs)
        R = R.at[rec[g]].add(Y - Ys[g], indices_are_sorted=True)
        P = jnp.einsum("la,lac->lc", Kp[g], Xs[emi_p[g]])
        R = R.at[rec_p[g], 0].add(P - Yp[g], indices_are_sorted=True)
        return (b + op._push(R * rho_n), R, Ys.at[g].set(Y), Yp.at[g].set(P)), None

    def cond(c):
        x, _, _, _, dx, it = c
        return (dx > 0) & (it < max_iter)

    def body(c):
        x, R, Ys, Yp, _, it = c
        (x1, R, Ys, Yp), _ = jax.lax.scan(group, (x, R, Ys, Yp), jnp.arange(G))
        bound = tol * jnp.max(jnp.abs(x1 - b)) + ulp8 * jnp.abs(x1)
        return x1, R, Ys, Yp, jnp.sum(jnp.abs(x1 - x) > bound), it + 1

    R0 = jnp.zeros((op.N, n2, 3), b.dtype)
    Y0 = jnp.zeros((G, C, n2, 3), b.dtype)
    P0 = jnp.zeros((G, Cp, 3), b.dtype)
    x, _, _, _, _, it = jax.lax.while_loop(cond, body, (b, R0, Y0, P0, jnp.asarray(1), jnp.asarray(0)))
    return x, it


_expand = refine.expand
_split_full = refine.split_full


class _Links:
    """Stored links of one kind: emitter node (-1 for a point light), receiver node, light index (-1 for
    an area link), visible fractions V at the receiver's quadrature and testing points (NaN: not yet
    computed), the power each delivered when the oracle last saw it, whether that power came from its
    power links (``exact_power``) and whether those are one LEVEL row (``exact_power.level_ok``)."""

    def __init__(self, e, r, j, V, P=None, X=None, Lv=None):
        self.e, self.r, self.j, self.V = e, r, j, V
        self.P = np.zeros((len(r), 3)) if P is None else P
        self.X = np.zeros(len(r), bool) if X is None else X
        self.Lv = np.zeros(len(r), bool) if Lv is None else Lv

    @staticmethod
    def cat(parts: list, width: int) -> _Links:
        if not parts:
            z = np.zeros(0, np.int64)
            return _Links(z, z, z, np.zeros((0, width)))
        fields = ("e", "r", "j", "V", "P", "X", "Lv")
        return _Links(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))

    def __len__(self):
        return len(self.r)

    def select(self, m: np.ndarray) -> _Links:
        """The links where the mask (or index array) m holds, every field."""
        return _Links(self.e[m], self.r[m], self.j[m], self.V[m], self.P[m], self.X[m], self.Lv[m])


class _Pending:
    """Links still to evaluate, first in first out, kept as a queue of parts: taking a batch slices the front
    parts (views) and new links are appended, so a pass copies each link a constant number of times (the
    rest of the queue is not concatenated again after every batch)."""

    def __init__(self, first: _Links):
        self.parts = deque([first] if len(first) else [])
        self.n = len(first)

    def __len__(self):
        return self.n

    def push(self, links: _Links) -> None:
        if len(links):
            self.parts.append(links)
            self.n += len(links)

    def take(self, nb: int, width: int) -> _Links:
        """The next nb links (fewer at the end): emitter, receiver, light and visibility rows."""
        out = []
        while nb > 0 and self.parts:
            p = self.parts[0]
            if len(p) <= nb:
                out.append(p)
                self.parts.popleft()
            else:
                out.append(_Links(p.e[:nb], p.r[:nb], p.j[:nb], p.V[:nb]))
                self.parts[0] = _Links(p.e[nb:], p.r[nb:], p.j[nb:], p.V[nb:])
            nb -= len(out[-1])
        batch = _Links.cat([_Links(p.e, p.r, p.j, p.V) for p in out], width)
        self.n -= len(batch)
        return batch


def _exact_keys(area: _Links) -> np.ndarray:
    """Sorted (emitter, receiver, LEVEL row or not) keys of the area links that deliver their exact power: i64[X]
    (node indices below 2**30, as ``exact_power``'s keys)."""
    e, r = area.e[area.X].astype(np.int64), area.r[area.X].astype(np.int64)
    return np.sort((e << 33) | (r << 1) | area.Lv[area.X].astype(np.int64))


def _solved_level(solved, e, r) -> np.ndarray:
    """b[M]: exact links (e, r) i[M] that the last linear solve had with a LEVEL power row (``_exact_keys``
    ``solved``, None before the first solve)."""
    if solved is None or len(solved) == 0:
        return np.zeros(len(e), bool)
    key = (np.asarray(e, np.int64) << 33) | (np.asarray(r, np.int64) << 1) | 1
    return solved[np.minimum(np.searchsorted(solved, key), len(solved) - 1)] == key


class GalerkinSolver(Solver):
    """A ``Solver`` whose links are stored and solved as one linear system; ``run`` returns a Solution.

    linear: "gmres" (default), "bicgstab", "jacobi" (fixed-point sweeps, slow when rho is near 1) or
    "gauss_seidel" (block Gauss-Seidel sweeps, ``_gauss_seidel``; the frozen operator ``self.frozen``
    solves with GMRES afterwards, for gradients).
    """

    def __init__(self, scene, config, linear: str = "gmres"):
        super().__init__(scene, config)
        if linear not in GALERKIN_LINEAR:
            raise ConfigError(f"linear: must be one of {GALERKIN_LINEAR}, got {linear!r}")
        self.linear = linear
        self.sweeps = 0  # Gauss-Seidel sweeps of the last solve
        self.restarts = []  # GMRES restarts of each pass's linear solve
        self.gmres_stops = []  # why each pass's GMRES stopped (``transport.GMRES_STOPS``)
        self.gmres_steps = []  # GMRES's Arnoldi steps (one matvec each) of each pass's solve
        self.linear_split = []  # seconds of each pass's operator build and of its linear solve
        self.over_bound = []  # ``transport.over_bound`` of each solved pass's operator
        self.idle_links = 0  # stored area links that the last oracle pass did not re-check (``_refine``)
        self.skipped = 0  # links refined in a last pass whose linear solve was skipped (``SKIP_REFINED``)
        self._V_known = None  # visibility rows of the batch being evaluated (NaN rows still to compute)
        self.passes = 0
        self.residual = float("nan")
        self.frozen = None
        self.timing = {"oracle": 0.0, "solve": 0.0}
        self.bvh = None
        self.cluster_stats = None
        self.block_cache = BlockCache()  # link blocks carried from one pass's operator to the next
        self._level_tol = None  # ``exact_power.level_tol`` of the pass being refined (None: no LEVEL rows)
        self.level_change = np.zeros(3)  # sum of |LEVEL - per-leaf power| over the LEVEL links of the last pass

    # -- visibility: reuse what each stored link already knows ------------------------------------------
    def _visibility(self, e_idx, r_idx, shooter, light_pos=None, extra_st=None):
        known = self._V_known
        if known is None:
            return super()._visibility(e_idx, r_idx, shooter, light_pos, extra_st)
        V = known.copy()
        need = np.isnan(V[:, 0])
        if not need.any():
            return V
        if light_pos is not None:
            V[need] = super()._visibility(None, r_idx[need], shooter, light_pos, extra_st[need])
            return V
        es = self.h.surface[e_idx]
        if BATCH_VISIBILITY and not self.cfg.discontinuities and not self.h.known:
            # no link's side is known (``dm.known_sides`` needs discontinuity meshing): the links of every emitter
            # surface in one query (candidates per surface pair), the same numbers as one call per surface
            V[need] = self.query_visibility(e_idx[need], r_idx[need], es[need])
            return V
        for s in np.unique(es[need]):  # the pair candidates are cached per (emitter surface, receiver surface)
            sel = need & (es == s)
            V[sel] = super()._visibility(e_idx[sel], r_idx[sel], int(s))
        return V

    # -- links ------------------------------------------------------------------------------------------
    def _initial_links(self) -> tuple[_Links, _Links]:
        """Root-to-root links between every pair of surfaces facing each other (the emitter emitting or
        reflecting) that no cluster link proved blocked (``clustering``; only with a visibility backend that
        occludes: with visibility "none" a wall blocks nothing, so no pair is dropped), and from every point
        light to every root in front of it."""
        h, scene = self.h, self.scene
        n = len(scene.surfaces)
        Wa, Wp = self.q * self.q + len(self.st_t), self.q * self.q + len(self.st_t) + 1
        offsets = np.sum(self.centres * self.normals, axis=1)
        active = np.array([s.is_emitter or np.any(s.reflectance > 0) for s in scene.surfaces])
        if self.cfg.clustering and self.vis.queries:
            s, r = self._cluster_pairs()
            # some vertex of r in front of s's plane, and of s in front of r's
            fr = np.einsum("pvk,pk->pv", self.vert_pad[r], self.normals[s]).max(axis=1) - offsets[s] > self.tol_geom
            fs = np.einsum("pvk,pk->pv", self.vert_pad[s], self.normals[r]).max(axis=1) - offsets[r] > self.tol_geom
            keep = fr & fs & active[s]
            s, r = s[keep], r[keep]
        else:
            front = np.zeros((n, n), bool)  # front[s, r]: some vertex of r lies in front of s's plane
            for a in range(0, n, _FACING_CHUNK):
                b = min(n, a + _FACING_CHUNK)
                d = np.einsum("rvk,sk->srv", self.vert_pad, self.normals[a:b]) - offsets[a:b, None, None]
                front[a:b] = d.max(axis=-1) > self.tol_geom
            pair = front & front.T & active[:, None]
            np.fill_diagonal(pair, False)
            s, r = np.nonzero(pair)
        area = _Links(h.roots[s], h.roots[r], np.full(len(s), -1), np.full((len(s), Wa), np.nan))
        self.reach = reach_area(self, s, r, n, own=h.real_area)  # the oracle's area scale per emitter surface
        if scene.point_lights:
            pos = np.stack([p.position for p in scene.point_lights])
            lit = np.sum((pos[:, None] - self.centres[None]) * self.normals[None], axis=-1) > self.tol_geom
            j, r = np.nonzero(lit)
        else:
            j = r = np.zeros(0, np.int64)
        point = _Links(np.full(len(j), -1), h.roots[r], j, np.full((len(j), Wp), np.nan))
        self.reach_light = reach_area(self, j, r, len(scene.point_lights))  # the oracle's area scale per light
        return area, point

    def _cluster_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface pairs (s, r) left by the cluster links (``clustering.cluster_pairs``)."""
        surfs = self.scene.surfaces
        areas = np.array([x.area for x in surfs])
        t0 = time.perf_counter()
        self.bvh = clustering.build_bvh(self.vert_pad, self.normals, areas, self.tol_geom)
        s, r, self.cluster_stats = clustering.cluster_pairs(self.bvh, self.vert_pad, self.normals, self.tol_geom)
        self.cluster_stats["seconds"] = time.perf_counter() - t0
        return s, r

    def _decide(self, e_b, r_b, res, eps_abs, is_light, area_ref):
        """The refinement decision of the shooting oracle, per link: (split emitter, split receiver); each
        link's errors are measured against its emitter's power (eps_abs / eps) and area scale (area_ref,
        float or f[L]: ``oracle.reach_area``), as a shot's are."""
        scale = np.broadcast_to(eps_abs, (len(r_b),)) / self.cfg.eps
        err_r, err_e = self.oracle.errors(is_light, e_b, r_b, res, scale=scale, area_ref=area_ref)
        return self.oracle.decide(e_b, r_b, err_r, err_e, eps_abs, is_light)

    def _delivered(self, r_b, dR, P_inc):
        """Power incident on each receiver, from the received function's exact moments where it reflects
        (as ``Solver._shoot`` books it)."""
        h = self.h
        rho_r = self.rho[h.surface[r_b]]
        P_held = np.sqrt(h.area[r_b])[:, None] * np.einsum("na,nac->nc", h.moment[r_b], dR)
        return np.where(rho_r > 0, P_held / np.where(rho_r > 0, rho_r, 1.0), P_inc)

    def _split(self, nodes: np.ndarray) -> None:
        """Regular 2x2 split of every node that has no children yet (discontinuity pieces stay): whole
        arrays (``Hierarchy.split_regular_many``), masked supports included."""
        h = self.h
        h.split_regular_many(np.unique(nodes[h.n_children[nodes] == 0]))

    def _area_step(self, L: _Links, eps_surf: np.ndarray):
        """Oracle on one batch of area links: (accepted links, new links to evaluate)."""
        h, cfg = self.h, self.cfg
        e_b, r_b = L.e, L.r
        self._V_known = L.V
        try:
            res = self._area_batch(-1, e_b, r_b)
        finally:
            self._V_known = None
        dR, P_inc, V = res.dR, res.P_inc, res.V
        es = h.surface[e_b]
        split_e, split_r = self._decide(e_b, r_b, res, eps_surf[es], False, self.reach[es])
        # as a shot: unoccluded links onto whole receivers deliver their exact power (stored as power links)
        acc = ~(split_e | split_r)
        lp = self.oracle.link_power
        # partly occluded links from inner emitters deliver the node's light, not its leaves': refused where the two
        # differ by more than a LEVEL row's tolerance (``exact_power.detail_refused``); wholly occluded ones deliver
        # nothing whatever the emitter's function (and skip later re-checks: ``SKIP_IDLE``)
        if exact_power.DETAIL_CHECK and self._level_tol is not None:
            occluded = acc & ~lp.mask & np.any(V < 1.0, axis=1) & np.any(V > 0.0, axis=1)
            refused = exact_power.detail_refused(h, e_b, occluded, self._level_tol)
            split_e |= refused
            acc &= ~refused
        at_level = np.zeros(len(e_b), bool)
        if self._level_tol is not None:  # an inner emitter's link books what its LEVEL row delivers (the operator's)
            inner = np.nonzero(lp.mask & acc & (h.n_children[e_b] > 0))[0]
            if len(inner):  # rows the last build made, the others made here and kept for the next build
                e_i, r_i, lv = e_b[inner], r_b[inner], np.full(len(inner), exact_power.LEVEL)
                rows, found = self.block_cache.rows_of(e_i, r_i, lv, h.n2)
                if (~found).any():
                    m = ~found
                    rows[m] = exact_power.level_rows(h, self.support_edges, e_i[m], r_i[m], self.q, cached=True)
                    self.block_cache.put_rows(e_i[m], r_i[m], lv[m], rows[m])
                known = (rows, np.ones(len(inner), bool))
                P_level = exact_power.level_power(h, self.support_edges, e_i, r_i, h.U, self.q, known)
                # else its per-leaf rows; a link takes a LEVEL row well within the tolerance, then keeps it within it
                was_level = _solved_level(getattr(self, "_solved_exact", None), e_i, r_i)
                ok = exact_power.level_ok(lp.P[inner], P_level, self._level_tol, was_level)
                self.level_change += np.abs(P_level[ok] - lp.P[inner[ok]]).sum(axis=0)
                lp.P[inner[ok]] = P_level[ok]
                at_level[inner[ok]] = True
                if oracle.MADE_PARTITION and (~ok).any():  # per-leaf power links book their leaves' power
                    lp.P[inner[~ok]] = self.oracle.leaf_power(e_i[~ok], r_i[~ok])
        dR, _, exact, _ = exact_power.apply(h, r_b, res.dH, self.rho[h.surface[r_b]], lp, acc)
        if cfg.discontinuities and cfg.visibility != "none" and split_r.any():
            for s in np.unique(es[split_r]):  # the two-oracle test works per shooter, as in a shot
                sel = np.nonzero(es == s)[0]
                self.oracle.area_ref = self.reach[s]
                self.dm.splits(int(s), False, e_b[sel], r_b[sel], split_r[sel], eps_surf[s], V[sel])
        self._split(r_b[split_r])
        self._split(e_b[split_e])
        acc = ~(split_e | split_r)
        self.c.refined_receiver += int(split_r.sum())
        self.c.refined_emitter += int(split_e.sum())
        P_acc = self._delivered(r_b[acc], dR[acc], P_inc[acc])
        keep = _Links(e_b[acc], r_b[acc], L.j[acc], V[acc], P_acc, exact[acc], at_level[acc] & exact[acc])
        kr, ke = _expand(h, r_b[split_r], e_b[split_r])
        ke2, kr2 = _expand(h, e_b[split_e], r_b[split_e])
        e_new, r_new = np.concatenate([ke, ke2]), np.concatenate([kr, kr2])
        new = _Links(e_new, r_new, np.full(len(r_new), -1), np.full((len(r_new), V.shape[1]), np.nan))
        return keep, new

    def _point_step(self, j: int, L: _Links, eps_abs: float):
        """Oracle on one batch of links from point light j."""
        h, cfg = self.h, self.cfg
        r_b = L.r
        self._V_known = L.V
        try:
            res = self._point_batch(j, r_b)
        finally:
            self._V_known = None
        dR, P_inc, V = res.dR, res.P_inc, res.V
        _, split_r = self._decide(L.e, r_b, res, eps_abs, True, self.reach_light[j])
        if cfg.discontinuities and cfg.visibility != "none" and split_r.any():
            self.oracle.area_ref = self.reach_light[j]
            self.dm.splits(j, True, L.e, r_b, split_r, eps_abs, V)
        self._split(r_b[split_r])
        acc = ~split_r
        self.c.refined_receiver += int(split_r.sum())
        keep = _Links(L.e[acc], r_b[acc], L.j[acc], V[acc], self._delivered(r_b[acc], dR[acc], P_inc[acc]))
        kr, _ = _expand(h, r_b[split_r], r_b[split_r])
        new = _Links(np.full(len(kr), -1), kr, np.full(len(kr), j), np.full((len(kr), V.shape[1]), np.nan))
        return keep, new

    def _refine(self, area: _Links, point: _Links) -> tuple[_Links, _Links, int]:
        """One oracle pass over every stored link with the current B, until every link is accepted.
        Returns the new link sets and how many links were refined."""
        h, cfg = self.h, self.cfg
        before = self.c.refined_receiver + self.c.refined_emitter
        self.c.links = len(area) + len(point)  # stored links, for the max_links budget
        self.oracle.new_pass()
        eps_surf = cfg.eps * np.maximum(h.power(h.roots, h.B).max(axis=1), 1e-300)
        # LEVEL rows where ``exact_power.level_ok`` holds, by the power leaving every surface (one bounce), once a
        # solve has given B (before it, B = E: a closed room's bounces are unknown, so no link takes a LEVEL row)
        self._level_tol, self.level_change = None, np.zeros(3)
        if exact_power.LEVEL_ROWS and self.frozen is not None:
            leaving = h.power(h.roots, h.B).sum(axis=0) + self.light_unshot.sum(axis=0)
            self._level_tol = exact_power.level_tol(cfg.eps, self.emitted, leaving)
        # links that see nothing of their emitter (V = 0 at every quadrature and testing point: wholly occluded)
        # deliver nothing and have zero kernel errors whatever B is (the kernel multiplies every term by V, and the
        # power checks take unoccluded links only): the oracle would accept them unchanged, so they skip the re-check
        # and are kept as they are, after the others (how many: ``idle_links``)
        idle = np.all(area.V == 0, axis=1) & ~area.X & SKIP_IDLE  # rows still NaN (never evaluated) are not idle
        self.idle_links = int(idle.sum())
        kept_a, pend = [], _Pending(area.select(~idle) if self.idle_links else area)
        while len(pend):  # a loop over batches of max_batch links
            keep, new = self._area_step(pend.take(cfg.max_batch, area.V.shape[1]), eps_surf)
            kept_a.append(keep)
            pend.push(new)
        kept_p = []
        for j, light in enumerate(self.scene.point_lights):  # a loop over lights, not links
            eps_abs = cfg.eps * max(float(np.max(4 * np.pi * light.intensity)), 1e-300)
            sel = point.j == j
            pend = _Pending(_Links(point.e[sel], point.r[sel], point.j[sel], point.V[sel]))
            while len(pend):
                keep, new = self._point_step(j, pend.take(cfg.max_batch, point.V.shape[1]), eps_abs)
                kept_p.append(keep)
                pend.push(new)
        if self.idle_links:
            kept_a.append(area.select(idle))
        refined = self.c.refined_receiver + self.c.refined_emitter - before
        return _Links.cat(kept_a, area.V.shape[1]), _Links.cat(kept_p, point.V.shape[1]), refined

    def _shot_links(self, area: _Links, point: _Links) -> list:
        """The stored links as one ``ShotLinks`` per emitter surface and per point light (freeze's input)."""
        from .solver import ShotLinks

        Q = self.q * self.q
        out = []
        es = self.h.surface[area.e]
        o = np.argsort(es, kind="stable")
        cuts = np.flatnonzero(np.diff(es[o])) + 1
        # power links on the tree as it is now: leaves under an emitter may have been split after its link was seen
        pw = exact_power.current(self.h, area.e[area.X], area.r[area.X], level=area.Lv[area.X])
        p_surf = self.h.surface[pw[0]]
        for g in np.split(o, cuts) if len(o) else []:  # a loop over emitter surfaces
            sel = np.nonzero(p_surf == es[g[0]])[0]
            power = dict(power_emitter=pw[0][sel], power_receiver=pw[1][sel], power_rule=pw[2][sel])
            out.append(
                ShotLinks(int(es[g[0]]), area.e[g], area.r[g], area.V[g, :Q], "surface", exact=area.X[g], **power)
            )
        o = np.argsort(point.j, kind="stable")
        cuts = np.flatnonzero(np.diff(point.j[o])) + 1
        for g in np.split(o, cuts) if len(o) else []:
            out.append(ShotLinks(int(point.j[g[0]]), point.e[g], point.r[g], point.V[g, :Q], shooter_kind="light"))
        return out

    def _solve_links(self, area: _Links, point: _Links) -> None:
        """B on the stored links (leaf coefficients by the frozen operator), pulled up to every node."""
        from .solution import Solution

        h = self.h
        t0 = time.perf_counter()
        self.links = self._shot_links(area, point)
        fr = FrozenTransport(Solution(self.scene, self.cfg, h, {}, self.links), block_cache=self.block_cache)
        t1 = time.perf_counter()
        if self.linear == "gauss_seidel":
            X, sweeps = _gauss_seidel(fr._static, fr._arrays(), *fr._args(None, None, None), float(fr.tol), fr.max_iter)
            self.sweeps = int(sweeps)
            self.residual, B = fr.residual(X)
        else:
            fr.linear = self.linear
            if self.frozen is not None:  # warm start: the last pass's B on these leaves (split leaves: projected)
                x0 = np.zeros((fr.NL, fr.n2, 3), fr._np_dtype)
                x0[: len(fr.leaves)] = h.B[fr.leaves]
                fr.x0 = x0
            X, self.residual, B = fr.solve_residual()  # one compilation per pass, not two
            self.restarts.append(fr.restarts)
            if fr.gmres_stop is not None:
                self.gmres_stops.append(fr.gmres_stop)
                self.gmres_steps.append(fr.gmres_steps)
        if not (np.isfinite(self.residual) and np.isfinite(B).all()):
            K = np.asarray(fr.K)
            raise FloatingPointError(
                f"galerkin solve of {self.scene.name!r}: pass {self.passes}'s linear solve gave residual "
                f"{self.residual:.3g} and {int((~np.isfinite(B)).sum())} non-finite coefficients of B; the stored link "
                f"system has {int((~np.isfinite(K).all(axis=(1, 2))).sum())} non-finite link blocks of {len(K)}"
            )
        self.linear_split.append((t1 - t0, time.perf_counter() - t1))
        self._solved_exact = _exact_keys(area)
        h.B[: h.size] = B[fr._new[: h.size]]
        h.U[: h.size] = h.B[: h.size]  # the oracle's emitter function is the emitter's radiosity
        self.frozen = fr
        self.over_bound.append(fr.over_bound)

    def run(self):
        with CompileClock() as clock:  # every jit's trace and compile, as the shooting solver counts them
            return self._run(clock)

    def _run(self, clock: CompileClock):
        from .solution import Solution

        h, cfg = self.h, self.cfg
        t0 = time.perf_counter()
        h.U[: h.size] = h.B[: h.size]
        area, point = self._initial_links()
        links_converged = False
        bar = None
        if cfg.progress:  # one step per refine / solve pass
            from tqdm import tqdm

            bar = tqdm(desc=f"galerkin ({cfg.basis}, {self.linear})", unit="pass", total=MAX_PASSES)
        for p in range(MAX_PASSES):
            t1 = time.perf_counter()
            area, point, refined = self._refine(area, point)
            t2 = time.perf_counter()
            self.timing["oracle"] += t2 - t1
            self.passes += 1
            # then the last solve was on exactly these links, with the same power links (an emitter split after
            # the oracle saw its link changes whether the link's exact power is defined)
            same = np.array_equal(_exact_keys(area), getattr(self, "_solved_exact", None))
            links_converged = p > 0 and refined == 0 and same
            few = p > 1 and self.frozen is not None and 0 < refined <= SKIP_REFINED * (len(area) + len(point))
            if few:  # a handful of links refined: the last solve stands (their change is below the oracle's eps)
                self.skipped += refined
                links_converged = True
            if not links_converged:
                self._solve_links(area, point)
                self.timing["solve"] += time.perf_counter() - t2
            self.history.append(self._pass_record(p, area, point, refined, t0))
            if bar is not None:
                bar.update(1)
                rec = self.history[-1]
                bar.set_postfix(links=rec["links"], refined=refined, patches=h.size, res=f"{self.residual:.1e}")
            if links_converged:
                break
        if bar is not None:
            bar.close()
        # the last oracle pass saw the final B (unless the pass cap was hit): energy from its links
        delivered = area.P.sum(axis=0) + point.P.sum(axis=0)
        rho_a, rho_p = self.rho[h.surface[area.r]], self.rho[h.surface[point.r]]
        self.absorbed = ((1 - rho_a) * area.P).sum(axis=0) + ((1 - rho_p) * point.P).sum(axis=0)
        leaving = h.power(h.roots, h.B).sum(axis=0) + self.light_unshot.sum(axis=0)
        self.escaped = leaving - delivered
        self.light_unshot = np.zeros_like(self.light_unshot)
        h.U[: h.size] = 0.0  # nothing is left unshot: the system was solved
        self.c.links = len(area) + len(point)
        seconds = time.perf_counter() - t0
        compile_s = clock.seconds
        stats = self._stats(seconds, compile_s)
        linear_ok = bool(self.residual <= LINEAR_OK[cfg.dtype])
        budget = getattr(self, "budget_hit", None)
        stop = budget or ("tolerance" if links_converged else "max_passes")
        stop = "linear_solve" if stop == "tolerance" and not linear_ok else stop
        if stop != "tolerance":
            warnings.warn(
                f"galerkin solve of {self.scene.name!r} stopped on {stop} before converging: {self.passes} passes, "
                f"{h.size} patches, {self.c.links} links, linear residual {self.residual:.3g}. "
                "stats['converged'] is False",
                convergence.ConvergenceWarning,
                stacklevel=3,
            )
        link_bytes = self.frozen.nbytes if self.frozen is not None else 0
        stats.update(
            method="galerkin",
            converged=stop == "tolerance",
            stop_reason=stop,
            unrefined_links=int(getattr(self, "unrefined_links", 0)),
            passes=self.passes,
            stored_links=self.c.links,
            memory_bytes=stats["memory_bytes"] + link_bytes,  # the hierarchy and the stored link system
            link_bytes=link_bytes,
            galerkin={
                "linear_solver": self.linear,
                "linear_residual": self.residual,
                "linear_converged": linear_ok,
                "sweeps": self.sweeps,  # Gauss-Seidel sweeps of the last solve (0 for the other solvers)
                "restarts": list(self.restarts),  # GMRES restarts of each pass's solve (empty for the others)
                "gmres_stops": list(self.gmres_stops),  # why each pass's GMRES stopped (transport.GMRES_STOPS)
                "gmres_steps": list(self.gmres_steps),  # its Arnoldi steps (matvecs; + one per restart) per pass
                "linear_split": [list(x) for x in self.linear_split],  # each solved pass: [build s, solve s]
                "links_converged": links_converged,
                "skipped": self.skipped,  # links refined after the last linear solve (``SKIP_REFINED``)
                # power links with one LEVEL row, and what they change in the power delivered (the last pass, W
                # per channel: at most exact_power.LEVEL_SHARE * eps of the emitted power)
                "level_links": int(area.Lv[area.X].sum()),
                "level_change": self.level_change.tolist(),
                "area_links": len(area),
                # area links whose block breaks the physical bound (``transport.block_bound``), each solved pass:
                # any entry / the constant-constant term; counted, not corrected (such links let rho T create power)
                "links_over_bound": [b["n"] for b in self.over_bound],
                "links_over_bound_00": [b["n_00"] for b in self.over_bound],
                "over_bound_max_ratio": [b["max_ratio"] for b in self.over_bound],
                "idle_links": self.idle_links,  # of them wholly occluded, not re-checked by the last pass
                "point_links": len(point),
                "oracle_seconds": self.timing["oracle"],
                "solve_seconds": self.timing["solve"],
                "clustering": self.cluster_stats,  # cluster links tested / blocked, surface pairs left
            },
        )
        return Solution(self.scene, cfg, h, stats, self.links, self.history)

    def _pass_record(self, p, area, point, refined, t0) -> dict:
        return dict(
            passes=p + 1,
            links=len(area) + len(point),
            refined=int(refined),
            patches=int(self.h.size),
            residual=self.residual,
            seconds=time.perf_counter() - t0,
        )


METHODS["galerkin"] = GalerkinSolver
