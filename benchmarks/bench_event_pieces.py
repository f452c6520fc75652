"""Where masked discontinuity / event pieces lose their accuracy in a solve (figure2_area, exact visibility, float64).

One M3 solve per variant (plain M3; M3 + DM; M3 + DM + event lines, pieces filling their parallelograms as the
solver does; M3 + DM + event lines with overhanging pieces, ``driver.EVENT_WHOLE = False``), then for every floor
leaf, on its real support S (its piece; the whole parallelogram for a regular leaf), the L2 error of the
radiosity against the exact one (``reference.exact.exact_direct_radiosity``, a triangulated high-order rule on
S) of:

* ``sol``:   the solved leaf (its coefficients after the solve's push-pull);
* ``link``:  one link from the whole light to the leaf, through the solver's own kernel and visibility
  (``Solver._area_batch``): what the leaf's transport gives before any hierarchy;
* ``par3``:  the solver's rule with the exact irradiance: the q x q Gauss projection over the leaf's whole
  parallelogram, where nodes outside S take the visibility of the point inside S the solver moves them to
  (``Solver._inside_st``) times the unoccluded irradiance at the node;
* ``par3x``: the same rule with the true exact irradiance at every node (no moved visibility);
* ``parL2``: the exact L2 projection over the whole parallelogram of the exact irradiance (no quadrature error);
* ``own``:   the L2 projection over S itself (a piece fitted over its own support: the ``bench_event_fit`` row).

Beside them the oracle's receiver-side estimate for the same light-to-leaf link (``err_r``, the RMS at the
testing points inside S of the fine minus the projected irradiance) against that link's true RMS error over
S, and the eps_abs it is held to. For the pieces' parents (inner nodes with pieces), the error of their pulled
coefficients over their own support against ``own``; the special push-pull bytes. Sums are over leaves of a
class: a regular leaf outside any piece (``full``), a discontinuity piece with an overhang (``piece``), a piece
filling its parallelogram (``piece=par``), a regular descendant of a piece, cut by its support or not (``desc``,
``desc=par``); pieces from an event line and their descendants are counted apart (``ev-...``). Prints figures,
asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_event_pieces.py --eps 1e-4
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np
import shapely

import wavjax as wj
from wavjax.basis import legendre_2d
from wavjax.discontinuity import driver as dm_driver
from wavjax.hierarchy import SplitKind
from wavjax.quadrature import gauss_square, triangle_rule
from wavjax.reference.exact import direct_irradiance_area, exact_direct_radiosity
from wavjax.scenes import figure2_area
from wavjax.solver import METHODS

jax.config.update("jax_enable_x64", True)

# label: (discontinuities, dm_event_lines, driver.EVENT_WHOLE, driver.EVENT_SMOOTH, driver.EVENT_FLUSH,
# driver.SHADOW_FLUSH)
VARIANTS = {
    "M3": (False, False, True, True, True, False),
    "M3+DM": (True, False, True, True, True, False),
    "M3+DMflush": (True, False, True, True, True, True),  # shadow pieces flush with a straight cut
    "M3+DM+EV": (True, True, True, True, True, False),
    "M3+DM+EVflush": (True, True, False, True, True, False),  # event pieces on parallelograms flush with their cut
    "M3+DMflush+EVflush": (True, True, False, True, True, True),  # both
    "M3+DM+EVmask": (True, True, False, True, False, False),  # event pieces overhanging their smallest parallelograms
    "M3+DM+EVmask-clamp": (True, True, False, False, False, False),  # event pieces' samples moved inside
}
N_TRI = 5  # collapsed Gauss points per direction on each quarter triangle of a support (exact to total degree 8)
N_PAR = 8  # Gauss points per direction of the L2 projection over a whole parallelogram


def _rule_on(support) -> tuple[np.ndarray, np.ndarray]:
    """Points f[N, 2] and weights f[N] (summing to the area, in the node's (s, t)) on a support (None: the square);
    triangles split 4 ways once so that a C1 kink inside costs little."""
    geom = shapely.box(0, 0, 1, 1) if support is None else support
    parts = [g for g in shapely.get_parts(geom) if g.geom_type == "Polygon" and g.area > 0]
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(shapely.MultiPolygon(parts)))
    xy = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
    a, b, c = xy[:, 0], xy[:, 1], xy[:, 2]
    ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
    sub = np.concatenate([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return triangle_rule(sub, N_TRI)


class Diagnostic:
    def __init__(self, scene, cfg, summary=False):
        self.scene, self.cfg, self.summary = scene, cfg, summary
        self.floor = scene.surface_index("floor")
        self.light = scene.surface_index("light")
        self.rho = float(scene.surfaces[self.floor].reflectance[0])
        lt = scene.surfaces[self.light]
        self.Lv, self.Le = lt.vertices, float(lt.emission[0])
        self.normal = scene.surfaces[self.floor].normal
        self.occ = [s.vertices for j, s in enumerate(scene.surfaces) if j not in (self.floor, self.light)]

    def exact(self, x, occluded=True):
        """Exact direct radiosity rho H at floor-plane points (also beyond the floor, where an overhang reaches)."""
        occ = self.occ if occluded else []
        H = np.asarray(direct_irradiance_area(x, self.normal, self.Lv, self.Le, occ)).reshape(len(x), -1)
        return self.rho * H[:, 0]

    def unoccluded(self, x):
        return self.exact(x, occluded=False)

    def run(self, label):
        disc, ev, whole, smooth, flush, sflush = VARIANTS[label]
        dm_driver.EVENT_WHOLE, dm_driver.EVENT_SMOOTH, dm_driver.EVENT_FLUSH = whole, smooth, flush
        dm_driver.SHADOW_FLUSH = sflush
        cfg = wj.SolverConfig(**{**self.cfg, "discontinuities": disc, "dm_event_lines": ev})
        solver = METHODS["shooting"](self.scene, cfg)
        event_kids: set[int] = set()
        intro = solver.dm._introduce

        def tagged(r, split, sides):  # which pieces come from an event line (no known side recorded)
            kids = intro(r, split, sides)
            if kids is not None and sides is None:
                event_kids.update(int(k) for k in solver.h.children(r))
            return kids

        solver.dm._introduce = tagged
        t0 = time.process_time()
        sol = solver.run()
        cpu = time.process_time() - t0
        dm_driver.EVENT_WHOLE, dm_driver.EVENT_SMOOTH, dm_driver.EVENT_FLUSH = True, True, True
        dm_driver.SHADOW_FLUSH = False
        h = solver.h
        pts = sol.surface_points("floor", n=64)
        ref = exact_direct_radiosity(self.scene, "floor", pts)
        l2 = float(np.linalg.norm(sol.radiosity(pts, "floor") - ref) / np.linalg.norm(ref))
        print(
            f"\n{label}: eps {cfg.eps:g}, {h.size} patches, {h.memory_bytes() / 1024:.0f} KB "
            f"(special {h.special_bytes / 1024:.0f} KB), L2 (64 x 64) {l2:.3%}, {len(event_kids)} event pieces, "
            f"solve CPU {cpu:.1f} s",
            flush=True,
        )
        return None if self.summary else self.leaves(solver, event_kids)

    def _class(self, h, i, event_kids):
        j, piece = i, None
        while j >= 0:
            if h.kind[j] == SplitKind.PIECE:
                piece = j
                break
            j = h.parent[j]
        if piece is None:
            return "full"
        tag = "ev-" if piece in event_kids else ""
        whole = "" if h.support[i] is not None else "=par"
        return tag + ("desc" if piece != i else "piece") + whole

    def leaves(self, solver, event_kids):
        h, k, q = solver.h, solver.k, solver.q
        root = int(h.roots[self.floor])
        under = [root]
        nodes = []
        while under:
            n = under.pop()
            nodes.append(n)
            under.extend(int(c) for c in h.children(n))
        nodes = np.array(nodes)
        leaves = nodes[(h.n_children[nodes] == 0) & ~h.empty[nodes]]
        # one link from the whole light to each leaf, through the solver's kernel (light's U restored for it)
        lroot = int(h.roots[self.light])
        lnodes = np.nonzero(h.surface[: h.size] == self.light)[0]
        U0 = h.U[lnodes].copy()
        h.U[lnodes] = h.B[lnodes]
        solver.oracle.start_shot(np.max(h.power(np.array([lroot]), h.B), axis=0))
        res = solver._area_batch(self.light, np.full(len(leaves), lroot), leaves)
        eps_abs = self.cfg["eps"] * solver.oracle.P_shot_max
        w = solver.oracle.weight(leaves)
        h.U[lnodes] = U0
        st_q, w_q = gauss_square(q)
        st_p, w_p = gauss_square(N_PAR)
        inside_q = np.broadcast_to(st_q, (len(leaves),) + st_q.shape).copy()
        masked = np.array([h.support[i] is not None for i in leaves.tolist()], bool)
        if masked.any():  # the points the solver samples visibility at (moved inside the support)
            st_vis = np.concatenate([st_q, 0.5 + (solver.st_t - 0.5) * (1.0 - 2e-4)])
            inside_q[masked] = solver._inside_st(leaves[masked], st_vis)[:, : len(st_q)]
        rows = []
        for n, i in enumerate(leaves.tolist()):
            par = h.par(i)
            A = float(h.area[i])
            sup = h.support[i]
            st, wt = _rule_on(sup)
            x = par.point(st[:, 0], st[:, 1])
            Bex = self.exact(x)
            L = legendre_2d(k, st[:, 0], st[:, 1]) / np.sqrt(A)

            def err(c, L=L, Bex=Bex, wt=wt, A=A):
                return float(np.sqrt(A * np.sum(wt * (L @ c - Bex) ** 2)))

            e_sol = err(h.B[i, :, 0])
            e_link = err(self.rho * res.dH[n, :, 0])
            # the solver's rule: nodes outside S see the visibility of the point inside it they are moved to
            xq = par.point(st_q[:, 0], st_q[:, 1])
            Bq = self.exact(xq)
            Lq = legendre_2d(k, st_q[:, 0], st_q[:, 1])
            e_par3x = err(np.sqrt(A) * (w_q * Bq) @ Lq)  # the same rule with the true irradiance at every node
            if sup is not None:
                moved = np.any(np.abs(inside_q[n] - st_q) > 1e-12, axis=1)
                if moved.any():
                    xm = par.point(inside_q[n, moved, 0], inside_q[n, moved, 1])
                    Vm = self.exact(xm) / np.maximum(self.unoccluded(xm), 1e-300)
                    Bq[moved] = self.unoccluded(xq[moved]) * Vm
            e_par3 = err(np.sqrt(A) * (w_q * Bq) @ Lq)
            xp = par.point(st_p[:, 0], st_p[:, 1])
            e_parl2 = err(np.sqrt(A) * (w_p * self.exact(xp)) @ legendre_2d(k, st_p[:, 0], st_p[:, 1]))
            Ls = legendre_2d(k, st[:, 0], st[:, 1])
            G = (Ls * wt[:, None]).T @ Ls
            c_own = np.sqrt(A) * np.linalg.solve(G, (Ls * wt[:, None]).T @ Bex)
            e_own = err(c_own)
            # the oracle's receiver-side estimate (irradiance RMS at the testing points in S) and the truth
            area_s = A * wt.sum()
            true_rms = e_link / np.sqrt(area_s) / self.rho
            V = Bex / np.maximum(self.unoccluded(x), 1e-300)
            zone = "umbra" if V.max() < 1e-9 else ("lit" if V.min() > 1 - 1e-9 else "penumbra")
            rows.append(
                dict(
                    node=i, cls=self._class(h, i, event_kids), zone=zone, area=area_s,
                    norm=float(np.sqrt(A * np.sum(wt * Bex**2))),
                    sol=e_sol, link=e_link, par3=e_par3, par3x=e_par3x, parl2=e_parl2, own=e_own,
                    oracle=float(res.err_r[n]), true_rms=true_rms, over=float(res.err_r[n] * w[n] / eps_abs),
                    err_e=float(res.err_e[n] * w[n] / eps_abs),
                )
            )  # fmt: skip
        pulls = self.pulls(solver, nodes)
        return rows, pulls, h

    def pulls(self, solver, nodes):
        """Inner nodes with discontinuity pieces as children: their pulled B's error over their support, and own."""
        h, k = solver.h, solver.k
        out = []
        for i in nodes.tolist():
            kids = h.children(i)
            if not len(kids) or not np.any(h.kind[kids] == SplitKind.PIECE):
                continue
            par, A = h.par(i), float(h.area[i])
            st, wt = _rule_on(h.support[i])
            Bex = self.exact(par.point(st[:, 0], st[:, 1]))
            Ls = legendre_2d(k, st[:, 0], st[:, 1])
            G = (Ls * wt[:, None]).T @ Ls
            fits = (h.B[i, :, 0], np.sqrt(A) * np.linalg.solve(G, (Ls * wt[:, None]).T @ Bex))
            out.append(tuple(float(np.sqrt(A * np.sum(wt * (Ls @ c / np.sqrt(A) - Bex) ** 2))) for c in fits))
        return out


def report(label, rows, pulls, h):
    tot = np.sqrt(sum(r["norm"] ** 2 for r in rows))
    sol_all = sum(r["sol"] ** 2 for r in rows)
    print(
        f"{label}: {len(rows)} floor leaves; L2 over the leaves' supports {np.sqrt(sol_all) / tot:.3%}; "
        f"errors below are sqrt(sum err^2) / ||B|| of the class's leaves"
    )
    print(
        f"  {'class':>10s} {'zone':>9s} {'leaves':>6s} {'area':>6s} {'share':>6s} {'sol':>9s} {'link':>9s} "
        f"{'par3':>9s} {'par3x':>9s} {'parL2':>9s} {'own':>9s} {'sol/own':>7s} {'orc/true':>8s} {'err_r/eps':>9s}"
    )
    keys = sorted({(r["cls"], r["zone"]) for r in rows})
    for cls, zone in keys:
        sel = [r for r in rows if r["cls"] == cls and r["zone"] == zone]
        s = {f: np.sqrt(sum(r[f] ** 2 for r in sel)) / tot for f in ("sol", "link", "par3", "par3x", "parl2", "own")}
        ratio = [r["oracle"] / r["true_rms"] for r in sel if r["true_rms"] > 0]
        over = np.median([r["over"] for r in sel])
        share = sum(r["sol"] ** 2 for r in sel) / max(sol_all, 1e-300)
        area = sum(r["area"] for r in sel)
        print(
            f"  {cls:>10s} {zone:>9s} {len(sel):6d} {area:6.2f} {share:6.1%} {s['sol']:9.2e} {s['link']:9.2e} "
            f"{s['par3']:9.2e} {s['par3x']:9.2e} {s['parl2']:9.2e} {s['own']:9.2e} "
            f"{(s['sol'] / s['own'] if s['own'] > 0 else float('nan')):7.2f} "
            f"{np.median(ratio) if ratio else float('nan'):8.2f} {over:9.2f}"
        )
    own_all = np.sqrt(sum(r["own"] ** 2 for r in rows)) / tot
    par_all = np.sqrt(sum(r["parl2"] ** 2 for r in rows)) / tot
    print(
        f"  every leaf at its own fit: L2 {own_all:.3%} ({own_all / (np.sqrt(sol_all) / tot):.2f} of the solve's); "
        f"at the exact projection over its parallelogram: {par_all:.3%}"
    )
    if pulls:
        p = np.array(pulls)
        print(
            f"  pulls: {len(p)} parents of pieces; their pulled B's error over their own support "
            f"{np.sqrt((p[:, 0] ** 2).sum()) / tot:.2e}, the L2 fit over it {np.sqrt((p[:, 1] ** 2).sum()) / tot:.2e} "
            f"(these do not reach the floor's leaves: the floor does not shoot anywhere it is measured)"
        )
    print(f"  special push-pull bytes: {h.special_bytes / 1024:.0f} KB of {h.memory_bytes() / 1024:.0f} KB")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eps", default="1e-4")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--min-area", type=float, default=1e-5)
    ap.add_argument("--summary", action="store_true", help="only each solve's patches, KB and L2 (no per-leaf part)")
    ap.add_argument("--jax-cache", default=None, help="persistent JAX compilation cache directory")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    scene = figure2_area()
    for eps in [float(e) for e in args.eps.split(",")]:
        cfg = dict(basis="M3", eps=eps, min_area=args.min_area, visibility="exact", dtype="float64")
        d = Diagnostic(scene, cfg, args.summary)
        for label in args.variants.split(","):
            got = d.run(label)
            if got is not None:
                report(label, *got)


if __name__ == "__main__":
    main()
