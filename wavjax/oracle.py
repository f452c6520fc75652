"""The refinement oracle [CAH00, HA04 3.1]: how wrong the light a link would deliver is, and what to refine.

The kernels return, per link, the L2 error of the received irradiance at the testing points (receiver side)
and the part of it that comes from the emitter's variation (emitter side). The oracle weighs both into the
shot's units, adds the power checks (what the link's coefficients hold against the exact power it carries)
and, with ``positivity``, the depth of negative lobes; then a link is accepted, or its receiver or emitter
(whichever the error comes from) is split. Shooting and the Galerkin passes use the same oracle.
"""

from __future__ import annotations

import numpy as np

from . import convergence, energy, exact_power, refine
from .basis import legendre_2d
from .quadrature import fine_square

__all__ = ["Oracle", "MAX_LEAF_PAIRS", "CACHE_ROWS", "reach_area"]

# Link x leaf pairs per call of the emitter's power check (Oracle._emitter_power_error).
MAX_LEAF_PAIRS = 200_000
# Galerkin solves keep each checked pair's power rows between passes (``Oracle.cache_rows``); False: the
# power of U computed anew at every check (benchmarks/bench_power_cache_ab.py switches it)
CACHE_ROWS = True
# Galerkin passes: the emitter check of a link sums the rows of its emitter's partition into the topmost nodes
# whose rows an earlier check made (``exact_power.made_partition``, the partition its LEVEL row is made on)
# instead of its present leaves (it skips rows of leaves split since, which LEVEL links never use); off by default
# because the check and ``level_ok`` then bound the partition's detail, not the leaves' (bench_cornell_rows_ab.py)
MADE_PARTITION = False


def reach_area(solver, emitter: np.ndarray, receiver: np.ndarray, n: int, own=None) -> np.ndarray:
    """Area scale of each of n emitters' links (``SolverConfig.oracle_area``): "reach", the area of the
    surfaces its first links go to (link i from emitter index emitter[i] to surface receiver[i]) plus
    ``own`` (f[n], the emitters' own areas; None for point lights); "scene", the whole scene's: f[n]."""
    if solver.cfg.oracle_area == "scene":
        return np.full(n, solver.area_total)
    A = np.bincount(np.asarray(emitter, np.int64), weights=solver.h.real_area[receiver], minlength=n)
    return np.maximum(A if own is None else A + own, 1e-300)


class Oracle:
    """The oracle of one solve; ``solver`` gives the hierarchy, the reflectances and the budgets."""

    def __init__(self, solver):
        self.solver = solver
        self.h, self.cfg = solver.h, solver.cfg
        self.area_total = solver.area_total
        self.area_ref = solver.area_total  # the area scale of the links being evaluated (``weight``)
        # every receiver's irradiance error is weighed by one scene-wide reflectance, the largest, so eps
        # stays a radiosity tolerance while dark receivers are refined exactly like the brightest one
        rho_max = float(solver.rho.max()) if solver.rho.size else 0.0
        self.rho_ref = rho_max if rho_max > 0 else 1.0
        self.L_test = legendre_2d(solver.k, solver.st_t[:, 0], solver.st_t[:, 1])
        self.P_shot_max = 1.0
        self._leaf_cache: dict[int, np.ndarray] = {}
        self.link_power = None  # exact_power.LinkPower of the last area batch whose power was checked
        # the Galerkin mode's passes check the same links with a new B: the exact power of each basis function
        # of a (source, receiver) pair is kept on the hierarchy (``exact_power.area_rows``) and contracted with
        # the source's U; shooting computes the power of U directly (its memory stays per shot)
        self.cache_rows = CACHE_ROWS and getattr(solver.cfg, "method", "shooting") == "galerkin"

    def start_shot(self, P_shot: np.ndarray, area_ref: float | None = None) -> None:
        """A new shot of power P_shot: the emitter power check's scale; leaves are looked up anew.
        ``area_ref``: the area scale of the shot's links (``reach_area``; default: the whole scene's)."""
        self.P_shot_max = float(np.max(P_shot))
        self.area_ref = self.area_total if area_ref is None else area_ref
        self.new_pass()

    def new_pass(self) -> None:
        """The hierarchy may have changed since the last shot or pass: forget the leaves under each emitter."""
        self._leaf_cache = {}

    def weight(self, r_idx: np.ndarray, area_ref=None) -> np.ndarray:
        """Oracle norm: the L2 norm of the irradiance error over the receiver, sqrt(A_r) * RMS (irradiance,
        not radiosity, so dark and black receivers are refined where their light is wrong), times the scene's
        largest reflectance ``rho_ref`` (the radiosity error of the brightest receiver: eps keeps its meaning),
        made dimensionless by the scale P_shot / A_ref (and thus by sqrt(A_ref) / P_shot). A_ref (float or
        f[L]; default ``self.area_ref``) is the area the emitter's light can reach (``reach_area``), not the
        whole scene's: a room then refines the same alone or beside others it cannot light."""
        A_ref = self.area_ref if area_ref is None else area_ref
        return self.rho_ref * np.sqrt(self.h.area[r_idx] * A_ref)

    def errors(
        self, is_light, e_b, r_b, batch, scale=None, area_ref=None, eps_abs=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(receiver error, emitter error) of each link of a ``LinkResult``, in the shot's units: f[L] each.
        ``scale``: the power each link's relative errors are measured against (default: the shot's);
        ``area_ref``: the links' area scale (``weight``). ``eps_abs`` (``decide``'s threshold; None: check
        every link): links that ``decide`` refines, on a side fixed whatever the power checks say, skip
        those checks (their errors are then the kernel's alone: the decision is the same)."""
        w = self.weight(r_b, area_ref)
        err_r, err_e = batch.err_r * w, batch.err_e * w
        if self.cfg.positivity:
            err_r = np.maximum(err_r, self.negative_lobes(r_b, batch.dH) * w)
        scale = self.P_shot_max if scale is None else scale
        decided, kernel = None, None
        if eps_abs is not None:
            decided, kernel = self.decided(is_light, e_b, r_b, err_r, err_e, eps_abs), (err_r, err_e, eps_abs)
        p_r, p_e = self.power_error(is_light, e_b, r_b, batch, scale, decided, kernel)
        return np.maximum(err_r, p_r), np.maximum(err_e, p_e)

    def decided(self, is_light, e_b, r_b, err_r, err_e, eps_abs) -> np.ndarray | None:
        """Area links whose ``decide`` outcome the power checks cannot change: b[L], or None. Errors only
        grow with the checks, so a link already past eps_abs is refined; where just one side may split, that
        side. Only while the work budget has room for every link's split (``within_budget`` then cuts none)."""
        if is_light:
            return None
        h, cfg, s = self.h, self.cfg, self.solver
        can_r = h.area[r_b] / 4 >= cfg.min_area
        can_e = h.area[e_b] / 4 >= cfg.min_area
        room = min((cfg.max_patches - h.size) // 4, cfg.max_links - s.c.links)
        if int((can_r | can_e).sum()) > max(room, 0) or getattr(s, "budget_hit", None):
            return None
        return (np.maximum(err_r, err_e) > eps_abs) & (can_r != can_e)

    def decide(self, e_b, r_b, err_r, err_e, eps_abs, is_light) -> tuple[np.ndarray, np.ndarray]:
        """(split emitter, split receiver) per link: refine where the error passes eps_abs, on the side it
        comes from, within min_area and the max_patches / max_links budgets."""
        h, cfg = self.h, self.cfg
        refine = np.maximum(err_r, err_e) > eps_abs
        can_r = h.area[r_b] / 4 >= cfg.min_area
        can_e = (h.area[e_b] / 4 >= cfg.min_area) if not is_light else np.zeros(len(r_b), bool)
        can_r, can_e = convergence.within_budget(self.solver, refine, can_r, can_e)
        split_e = refine & can_e & ((err_e > err_r) | ~can_r)
        split_r = refine & can_r & ~split_e
        return split_e, split_r

    def negative_lobes(self, r_idx, dH) -> np.ndarray:
        """How far below zero the light a link delivers dips at the receiver's testing points (inside its
        support), largest channel: f[L] (irradiance, as the oracle's RMS error). M2/M3 projections of a
        shadow or a spike overshoot; with ``positivity`` such links are refined like inaccurate ones."""
        h = self.h
        val = np.einsum("ta,lac->ltc", self.L_test, dH) / np.sqrt(h.area[r_idx])[:, None, None]
        val = np.where(h.m_t[r_idx][..., None] > 0, val, 0.0)
        return np.maximum(-val.min(axis=(1, 2)), 0.0)

    def power_error(self, is_light, e_b, r_b, batch, scale, skip=None, kernel=None) -> tuple[np.ndarray, np.ndarray]:
        """The oracle's power checks, in W per link: (receiver side, emitter side), f[L] each.

        Point lights: the power the link's quadrature sees against the power held by its coefficients (the
        kernel's constant term is exact, Lambert). Area links that nothing occludes: the power held against
        the exact power the emitter sends into the receiver (``energy.area_link_power`` between whole
        parallelograms, ``polygon_power`` where the receiver or a leaf emitter is a masked support).
        A link whose power is wrong is refined even where its testing points agree (a spike between them,
        a grazing light). ``skip`` b[L]: links not checked (zero error, no exact power); ``kernel``: (err_r,
        err_e, eps_abs) of ``errors``, with which links that the receiver-side check alone sends past eps_abs
        on a fixed side (``decided``) skip the emitter-side check."""
        h = self.h
        dH = batch.dH
        err_e = np.zeros(len(r_b))
        self.link_power = exact_power.none(len(r_b))
        P_held = np.sqrt(h.area[r_b])[:, None] * np.einsum("na,nac->nc", h.moment[r_b], dH)
        if is_light:
            return np.max(np.abs(np.asarray(batch.P_inc) - P_held), axis=1), err_e
        ok = np.all(batch.V >= 1.0, axis=1)
        if skip is not None:
            ok &= ~skip
        err = np.zeros(len(r_b))
        if ok.any():
            pos = np.nonzero(ok)[0]
            # masked receivers, masked leaf emitters and emitters not wholly in front of the receiver's plane:
            # over the real supports (polygon_power), the rule the power links of the link then get
            pp = exact_power.rule_for(h, e_b[pos], r_b[pos], False) == exact_power.POLY
            exact = np.full((len(pos), 3), np.nan)
            whole = ~pp
            if whole.any():
                w = pos[whole]
                if self.cache_rows:  # each basis function's power, kept for the next pass (and power_rows)
                    rows = exact_power.area_rows(
                        h, self.solver.support_edges, e_b[w], r_b[w], np.full(len(w), exact_power.FINE), self.solver.q
                    )
                    exact[whole] = np.einsum("ma,mac->mc", rows, h.U[e_b[w]])
                else:
                    st_f, w_f = fine_square(self.solver.q)
                    exact[whole] = energy.area_link_power(
                        h.geom(r_b[w]), h.geom(e_b[w]), h.U[e_b[w]], batch.m_fine[w], self.solver.k, st_f, w_f
                    )
            if pp.any():
                p = pos[pp]
                exact[pp] = exact_power.pair_power(
                    h, self.solver.support_edges, e_b[p], r_b[p], h.U[e_b[p]], np.full(len(p), exact_power.POLY),
                    self.solver.q,
                )  # fmt: skip
            # Lambert's formula has no value where the receiver is not wholly in front of the emitter's plane
            # (both rules): such a link gets no power check and no exact power; NaN anywhere else is a bug
            undefined = ~np.isfinite(exact).all(axis=1)
            if undefined.any():
                _check_undefined(h, e_b[pos[undefined]], r_b[pos[undefined]])
            err[pos[~undefined]] = np.max(np.abs(P_held[pos[~undefined]] - exact[~undefined]), axis=1)
            ok_e = ok
            if kernel is not None:
                late = self.decided(False, e_b, r_b, np.maximum(kernel[0], err), kernel[1], kernel[2])
                ok_e = ok if late is None else ok & ~late
            err_e, leaves = self._emitter_power_error(e_b, r_b, ok_e, exact[ok_e[pos]], scale)
            leaf_rule = leaves[4] if leaves else None
            self.link_power = exact_power.from_oracle(h, e_b, ok, exact, *leaves[:4], r_b=r_b, leaf_rule=leaf_rule)
        return err, err_e

    def leaf_power(self, e_b, r_b) -> np.ndarray:
        """Power f[L, 3] of links from inner emitters e_b i[L] into r_b i[L] on the emitters' leaves of this pass
        (the emitter check's sum, on the leaves even with ``MADE_PARTITION``): what a link with per-leaf power
        links books; NaN where a leaf's rule is undefined."""
        L = len(e_b)
        out = np.full((L, 3), np.nan)
        if L == 0:
            return out
        _, leaves = self._emitter_power_error(e_b, r_b, np.ones(L, bool), np.ones((L, 3)), 1.0, made=False)
        if leaves:
            sel, rep, _, P_leaf, _ = leaves
            bad = np.zeros(L, np.int64)
            np.add.at(bad, rep, ~np.isfinite(P_leaf).all(axis=1))
            fine = np.zeros((L, 3))
            np.add.at(fine, rep, np.nan_to_num(P_leaf, nan=0.0))
            out[sel] = np.where((bad[sel] == 0)[:, None], fine[sel], np.nan)
        return out

    def _emitter_power_error(self, e_b, r_b, ok, exact, scale, made=None) -> np.ndarray:
        """Hierarchical transport from an inner emitter node uses its U, the average of its leaves' U: not
        conservative (a light's spot on the floor sends its walls 4 % less from the floor's root than from its
        leaves). The link's power from the leaves under the emitter against that from its own U, relative
        to the link's power and scaled by ``scale`` (float, or f[L]: the oracle's units): f[L]; and the leaf
        powers (links checked, link and leaf of each pair, their power f[M, 3]) for ``exact_power``.

        The leaves under a node are looked up once per shot or pass: a leaf split later in the same pass
        still stands for its children, which hold the function it had (a regular split pushes the parent's
        polynomial exactly; a rotated discontinuity piece projects it, exact in M1), so the check compares
        the same unshot light on a coarser rule, and the power links keep the sources the check measured.
        ``made``: sum over the made partition instead of the leaves (default ``MADE_PARTITION``; Galerkin only)."""
        h = self.h
        out = np.zeros(len(e_b))
        sel = np.nonzero(ok & (h.n_children[e_b] > 0))[0]
        if len(sel) == 0:
            return out, ()
        cache = self._leaf_cache
        u, inv = np.unique(e_b[sel], return_inverse=True)
        inv = inv.ravel()
        miss = np.array([e for e in u.tolist() if e not in cache], np.int64)  # a loop over distinct emitters
        if len(miss):  # their leaves found together, in ``descendants_by_level`` order
            n_m, under = refine.leaves_under(h, miss)
            cache.update(zip(miss.tolist(), np.split(under, np.cumsum(n_m)[:-1]), strict=True))
        per_u = [cache[e] for e in u.tolist()]
        n_u = np.array([len(lv) for lv in per_u], np.int64)
        flat = np.concatenate(per_u) if per_u else np.zeros(0, np.int64)
        counts = n_u[inv]  # each link's emitter's leaves, link after link
        rep = np.repeat(sel, counts)
        first = np.repeat((np.cumsum(n_u) - n_u)[inv] - np.cumsum(counts) + counts, counts)
        lf = flat[first + np.arange(int(counts.sum()))]
        made = MADE_PARTITION if made is None else made
        if made and self.cache_rows:  # rows made by an earlier check stand for the leaves under them
            rep, lf = exact_power.made_partition(h, e_b, r_b, rep, lf, self.solver.q)
        # leaves are small next to the link: the rule of a leaf emitter's own power check (``exact_power.leaf_square``)
        st_q, w_q = exact_power.leaf_square(self.solver.q)  # the rule of the power links (FINE's: one rule)
        P_leaf = np.zeros((len(lf), 3))
        rule = exact_power.rule_for(h, lf, r_b[rep], True)  # masked leaves or receivers: over the real supports
        for a in range(0, len(lf), MAX_LEAF_PAIRS):  # bounded temporaries; the result does not depend on batching
            c = slice(a, a + MAX_LEAF_PAIRS)
            r_c, l_c, rl = r_b[rep[c]], lf[c], rule[c]
            poly = rl != exact_power.LEAF
            P_c = np.zeros((len(l_c), 3))
            g = ~poly
            if self.cache_rows:
                rows = exact_power.area_rows(h, self.solver.support_edges, l_c[g], r_c[g], rl[g], self.solver.q)
                P_c[g] = np.einsum("ma,mac->mc", rows, h.U[l_c[g]])
            else:
                ones = np.ones((int(g.sum()), len(w_q)))  # LEAF sources are whole (``exact_power.rule_for``)
                P_c[g] = energy.area_link_power(
                    h.geom(r_c[g]), h.geom(l_c[g]), h.U[l_c[g]], ones, self.solver.k, st_q, w_q
                )
            if poly.any():
                P_c[poly] = exact_power.pair_power(
                    h, self.solver.support_edges, l_c[poly], r_c[poly], h.U[l_c[poly]], rl[poly], self.solver.q
                )
            P_leaf[c] = P_c
        # NaN only where the receiver is not wholly in front of the emitter's plane (``power_error`` checked
        # that), then for every leaf and the node alike: that link gets no emitter check and no exact power
        fine = np.zeros((len(e_b), 3))
        np.add.at(fine, rep, np.nan_to_num(P_leaf, nan=0.0))
        pos = np.nonzero(ok)[0]
        ex = np.zeros((len(e_b), 3))
        ex[pos] = exact
        rel = np.abs(fine[sel] - ex[sel]) / np.maximum(np.abs(ex[sel]), 1e-300)
        out[sel] = np.nan_to_num(np.max(rel, axis=1), nan=0.0) * np.broadcast_to(scale, (len(e_b),))[sel]
        return out, (sel, rep, lf, P_leaf, rule)


def _check_undefined(h, e, r) -> None:
    """Raise FloatingPointError unless every receiver node r i[M] has a corner behind emitter node e's plane
    (where the link's exact power is undefined: ``Oracle.power_error``)."""
    bad = exact_power.in_front(h, r, e, scale=e)
    if bad.any():
        i = int(np.argmax(bad))
        raise FloatingPointError(
            f"oracle: {int(bad.sum())} unoccluded links have no exact power with their receiver wholly in front of "
            f"the emitter's plane, first: emitter node {int(e[i])} -> receiver node {int(r[i])}"
        )
