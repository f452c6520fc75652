"""Does a split along an EV / VE event line pay per leaf, and what does a piece's overhang cost? Q2 fits of the
exact irradiance (float64).

Figure 2(b)'s floor: squares of side 1/16 and 1/32 of the floor (in its (s, t)) wholly inside the penumbra,
centred near the middle of each event line longer than three sides (``discontinuity.event_lines``). On each,
the relative L2 error (40 x 40 points) of a 3 x 3 Legendre (M3's space) fit of the exact irradiance
(``reference.exact.direct_irradiance_area``), at equal leaves where it says so:

* ``whole``: one leaf, the L2 projection over the square;
* ``quarters``: four leaves, the regular split;
* two leaves, the square cut along the line, each piece with
  * ``minpar``: the L2 projection over its smallest enclosing parallelogram (``split.piece_parallelogram``,
    the split's default): its overhang may lie across the line, on the other side's branch;
  * ``minpar3``: the same with the solver's rule (3 x 3 Gauss on the parallelogram, the true light at every node:
    ``driver.EVENT_SMOOTH``);
  * ``flush``: the L2 projection over the parallelogram flush with the cut (``split.flush_parallelogram``): its
    overhang lies beyond the square's other sides, on the piece's own side of the line;
  * ``flush3``: the same with the solver's rule;
  * ``masked3``: the solver's rule for masked input polygons on the smallest parallelogram: moment-fitted
    weights (``supports.fitted_weights``) and the projection over the piece (``supports.support_projection``);
  * ``masked3x4``: the same with the 3 x 3 rule on each quarter of the parallelogram (36 nodes, a 4x finer rule);
  * ``own``: the L2 projection over the piece itself (exact: no overhang, no quadrature error).

``masked3`` against ``own`` is the quadrature's cost of a rule on the piece (3 x 3 nodes exact to degree 2 per
axis for an integrand of degree 2 + the light's), amplified by cond(G), the conditioning of the piece's Gram
matrix on its parallelogram; ``masked3x4`` says how much of it a finer rule removes. Medians over the squares.
Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_event_fit.py
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.polynomial.legendre import legvander2d

from wavjax.basis import legendre_2d
from wavjax.discontinuity import event_lines, shadow_regions, split_patch
from wavjax.discontinuity.split import flush_parallelogram, to_local
from wavjax.geometry import Parallelogram
from wavjax.quadrature import gauss_square
from wavjax.reference.exact import direct_irradiance_area
from wavjax.scenes import figure2_area
from wavjax.supports import fitted_weights, support_projection


def _fit(pts, f, o, u, v):
    """The least-squares Q2 fit on parallelogram (o, u, v) from samples (pts, f): a function of (s, t) points."""
    Ai = np.linalg.inv(np.stack([u, v], 1))

    def basis(st):
        ab = (st - o) @ Ai.T
        return legvander2d(2 * ab[:, 0] - 1, 2 * ab[:, 1] - 1, [2, 2])

    c, *_ = np.linalg.lstsq(basis(pts), f, rcond=None)
    return lambda st: basis(st) @ c


def _rule3(E, o, u, v, support=None, quarters=False):
    """The solver's receiver rule: 3 x 3 Gauss on parallelogram (o, u, v) with the light E at every node; with a
    support (in the parallelogram's local (a, b)), moment-fitted weights and the projection over the support;
    quarters: the 3 x 3 rule on each quarter of the parallelogram (36 nodes), moment-fitted per quarter."""
    ab, w = gauss_square(3)
    if quarters:
        boxes = np.array([(0, 0.5, 0, 0.5), (0.5, 1, 0, 0.5), (0, 0.5, 0.5, 1), (0.5, 1, 0.5, 1)], float)
        m = np.concatenate([fitted_weights(support, 3, b) for b in boxes]) / 4
        ab = np.concatenate([np.stack([b[0] + 0.5 * ab[:, 0], b[2] + 0.5 * ab[:, 1]], 1) for b in boxes])
        w = np.tile(w, 4)
    f = E(o + ab[:, :1] * u + ab[:, 1:] * v)
    L = legendre_2d(3, ab[:, 0], ab[:, 1])
    if support is None:
        c = L.T @ (w * f)
    elif quarters:
        c = support_projection(support, 3) @ (L.T @ (w * m * f))
    else:
        c = support_projection(support, 3) @ (L.T @ (w * fitted_weights(support, 3) * f))

    def at(st):
        xy = to_local((o, u, v), st)
        return legendre_2d(3, xy[:, 0], xy[:, 1]) @ c

    return at


def _gram_cond(support) -> float:
    from wavjax.supports import integrate_many

    def LL(st, g):
        L = legendre_2d(3, st[:, 0], st[:, 1])
        return L[:, :, None] * L[:, None, :]

    return float(np.linalg.cond(integrate_many([support], LL, 6)[0]))


COLUMNS = ("whole", "quarters", "minpar", "minpar3", "flush", "flush3", "masked3", "masked3x4", "own")


def main():
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="16,32", help="square sides as fractions 1/n of the floor, comma-separated")
    args = ap.parse_args()
    floor, occ, light = figure2_area().surfaces
    corners = floor.vertices
    par = Parallelogram(corners[0], corners[1] - corners[0], corners[3] - corners[0])
    reg = shadow_regions(par, light.vertices, [occ.vertices])
    lines = event_lines(par, light.vertices, [occ.vertices], reg.penumbra)

    def E(st):
        x = par.point(st[:, 0], st[:, 1])
        return direct_irradiance_area(x, np.array([0, 0, 1.0]), light.vertices, 40.0, [occ.vertices])

    g = (np.arange(40) + 0.5) / 40
    G = (np.arange(30) + 0.5) / 30
    A_, B_ = (a.ravel()[:, None] for a in np.meshgrid(G, G))

    def proj(po, pu, pv):  # the L2 projection over a parallelogram (least squares on its 30 x 30 midpoints)
        pst = po + A_ * pu + B_ * pv
        return _fit(pst, E(pst), po, pu, pv)

    print(f"figure2_area: {len(lines)} event lines inside the penumbra")
    for size in [1 / float(n) for n in args.sizes.split(",")]:
        rows, conds, over = [], [], []
        for line in lines:
            if line.length < 3 * size:
                continue
            mid = np.asarray(line.interpolate(0.5, normalized=True).coords)[0]
            o = mid - size * np.array([0.37, 0.61])
            sq = shapely.box(o[0], o[1], o[0] + size, o[1] + size)
            if not reg.penumbra.contains(sq):
                continue
            S, T = np.meshgrid(o[0] + size * g, o[1] + size * g)
            st = np.stack([S.ravel(), T.ravel()], 1)
            f = E(st)
            xy = np.asarray(line.coords)
            d = (xy[-1] - xy[0]) / np.linalg.norm(xy[-1] - xy[0])
            nr = np.array([-d[1], d[0]])
            half = shapely.Polygon([mid - 5 * d, mid + 5 * d, mid + 5 * d + 5 * nr, mid - 5 * d + 5 * nr])
            split = split_patch(sq, half, max_vertices=8)
            if split is None:
                continue
            out = {c: np.zeros_like(f) for c in COLUMNS}
            out["whole"] = proj(o, np.array([size, 0]), np.array([0, size]))(st)
            for qa in (0, 1):
                for qb in (0, 1):
                    qo = o + 0.5 * size * np.array([qa, qb])
                    inside = (st[:, 0] >= qo[0]) & (st[:, 0] < qo[0] + size / 2)
                    inside &= (st[:, 1] >= qo[1]) & (st[:, 1] < qo[1] + size / 2)
                    qu, qv = np.array([size / 2, 0]), np.array([0, size / 2])
                    out["quarters"][inside] = proj(qo, qu, qv)(st[inside])
            for piece, (po, pu, pv) in zip(split.pieces, split.parallelograms, strict=True):
                inside = shapely.contains_xy(piece, st[:, 0], st[:, 1])
                fo, fu, fv = flush_parallelogram(piece, d)
                local = shapely.Polygon(to_local((po, pu, pv), np.asarray(piece.exterior.coords)))
                out["minpar"][inside] = proj(po, pu, pv)(st[inside])
                out["minpar3"][inside] = _rule3(E, po, pu, pv)(st[inside])
                out["flush"][inside] = proj(fo, fu, fv)(st[inside])
                out["flush3"][inside] = _rule3(E, fo, fu, fv)(st[inside])
                out["masked3"][inside] = _rule3(E, po, pu, pv, local)(st[inside])
                out["masked3x4"][inside] = _rule3(E, po, pu, pv, local, quarters=True)(st[inside])
                out["own"][inside] = _fit(st[inside], f[inside], po, pu, pv)(st[inside])
                conds.append(_gram_cond(local))
                over.append(
                    (abs(pu[0] * pv[1] - pu[1] * pv[0]) / piece.area, abs(fu[0] * fv[1] - fu[1] * fv[0]) / piece.area)
                )
            n = np.linalg.norm(f)
            rows.append([np.linalg.norm(out[c] - f) / n for c in COLUMNS])
        r = np.median(np.array(rows), axis=0)
        ov = np.median(np.array(over), axis=0)
        print(f"side {size:.4f} ({len(rows)} squares), median relative L2 of the fit:")
        print("  " + "  ".join(f"{c} {x:.2e}" for c, x in zip(COLUMNS, r, strict=True)))
        print(
            f"  parallelogram / piece area: smallest {ov[0]:.2f}, flush {ov[1]:.2f}; the pieces' Gram cond on "
            f"their smallest parallelogram: median {np.median(conds):.3g}, max {np.max(conds):.3g}"
        )


if __name__ == "__main__":
    main()
