"""Does a split along an EV / VE event line pay per leaf? Q2 fits of the exact irradiance (float64).

Figure 2(b)'s floor: squares of side 1/16 and 1/32 of the floor (in its (s, t)) wholly inside the penumbra,
centred near the middle of each event line longer than three sides (``discontinuity.event_lines``). On each,
the relative L2 error (40 x 40 points) of a 3 x 3 Legendre (M3's space) least-squares fit of the exact
irradiance (``reference.exact.direct_irradiance_area``): over the whole square; over each of the two pieces cut
along the line, projected over the piece's whole enclosing parallelogram (the solver's rule for pieces:
the received light is evaluated on all of it, so the part outside the piece reaches across the line); and
over each piece by a fit on the piece's own points. Medians over the squares. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_event_fit.py
"""

from __future__ import annotations

import numpy as np
import shapely
from numpy.polynomial.legendre import legvander2d

from wavjax.discontinuity import event_lines, shadow_regions, split_patch
from wavjax.geometry import Parallelogram
from wavjax.reference.exact import direct_irradiance_area
from wavjax.scenes import figure2_area


def _fit(pts, f, o, u, v):
    """The least-squares Q2 fit on parallelogram (o, u, v) from samples (pts, f): a function of (s, t) points."""
    Ai = np.linalg.inv(np.stack([u, v], 1))

    def basis(st):
        ab = (st - o) @ Ai.T
        return legvander2d(2 * ab[:, 0] - 1, 2 * ab[:, 1] - 1, [2, 2])

    c, *_ = np.linalg.lstsq(basis(pts), f, rcond=None)
    return lambda st: basis(st) @ c


def main():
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
    print(f"figure2_area: {len(lines)} event lines inside the penumbra")
    for size in (1 / 16, 1 / 32):
        rows = []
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
            whole = _fit(st, f, o, np.array([size, 0]), np.array([0, size]))(st)
            xy = np.asarray(line.coords)
            d = (xy[-1] - xy[0]) / np.linalg.norm(xy[-1] - xy[0])
            nr = np.array([-d[1], d[0]])
            half = shapely.Polygon([mid - 5 * d, mid + 5 * d, mid + 5 * d + 5 * nr, mid - 5 * d + 5 * nr])
            split = split_patch(sq, half, max_vertices=8)
            if split is None:
                continue
            on_par, own = np.zeros_like(f), np.zeros_like(f)
            for piece, (po, pu, pv) in zip(split.pieces, split.parallelograms, strict=True):
                inside = shapely.contains_xy(piece, st[:, 0], st[:, 1])
                pst = po + A_ * pu + B_ * pv
                on_par[inside] = _fit(pst, E(pst), po, pu, pv)(st[inside])
                own[inside] = _fit(st[inside], f[inside], po, pu, pv)(st[inside])
            n = np.linalg.norm(f)
            rows.append([np.linalg.norm(r - f) / n for r in (whole, on_par, own)])
        r = np.median(np.array(rows), axis=0)
        print(
            f"side {size:.4f} ({len(rows)} squares): relative L2 of the fit: whole square {r[0]:.2e}, "
            f"pieces over their parallelograms {r[1]:.2e}, pieces over themselves {r[2]:.2e}"
        )


if __name__ == "__main__":
    main()
