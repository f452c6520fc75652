"""A point light's lit discontinuity pieces against the exact direct light, float64 [HA04 3.2.3, 4.3]."""

import numpy as np
import pytest
import shapely

import wavjax as wj
from wavjax.basis import legendre_2d
from wavjax.reference.exact import exact_direct_radiosity
from wavjax.scenes import figure2_point


def _lit_piece_error(scene, sol) -> tuple[float, int]:
    """Largest |B - B_exact| / max B_exact over 8 x 8 points well inside each lit leaf cut by a shadow
    boundary (a triangle or another part of its parallelogram), and the number of such leaves."""
    h = sol.hierarchy
    g = (np.arange(8) + 0.5) / 8
    st = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    worst, count = 0.0, 0
    for n in h.leaves():
        n = int(n)
        if h.surface[n] != 0 or h.support[n] is None:
            continue
        ins = shapely.contains_xy(shapely.buffer(h.support[n], -0.02), st[:, 0], st[:, 1])
        if not ins.any():
            continue
        par = h.par(n)
        ex = exact_direct_radiosity(scene, "floor", par.origin + st[ins, :1] * par.u + st[ins, 1:] * par.v)[:, 0]
        if ex.min() <= 0.0:
            continue  # a piece in the umbra
        B = legendre_2d(h.k, st[ins, 0], st[ins, 1]) @ h.B[n, :, 0] / np.sqrt(h.area[n])
        worst, count = max(worst, float(np.max(np.abs(B - ex)) / ex.max())), count + 1
    return worst, count


@pytest.mark.slow
def test_lit_pieces_along_a_hard_shadow_are_reconstructed_and_the_error_falls_with_eps():
    """float64, M3, min_area 1e-4, figure 2(a): the lit pieces whose parallelogram overlaps the hard shadow
    (their quadrature nodes lie on the shadow's edge or past it) reconstruct the smooth lit field within
    1 % at interior points (a node sampled on the edge gave 94 %), and the floor's L2 error at eps 1e-3 is
    no larger than at 3e-3."""
    scene = figure2_point()
    errs = []
    for eps in (3e-3, 1e-3):
        cfg = wj.SolverConfig(basis="M3", eps=eps, min_area=1e-4, discontinuities=True, dtype="float64")
        sol = wj.solve(scene, cfg)
        pts = sol.surface_points("floor", 64)
        ref = exact_direct_radiosity(scene, "floor", pts)
        errs.append(float(np.linalg.norm(sol.radiosity(pts, "floor") - ref) / np.linalg.norm(ref)))
    worst, count = _lit_piece_error(scene, sol)
    assert count >= 4
    assert worst < 1e-2, worst
    assert errs[1] <= errs[0], errs
