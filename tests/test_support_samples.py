"""Supports with holes (a floor less a block's footprint): their exact power and their visibility samples.

float64 throughout. The exact power over a holed square (``polygon_power``) against a converged Gauss sum
over the eight rectangles around the hole; the stratified samples of a holed support
(``visibility.support_samples``) integrate its area and give the ray backend's visible fraction around a
bottomless block standing in the hole without the bias of cell-centre masks, which drop the ring of cells
the hole's edge cuts (the part of the floor the block hides most); supports without holes keep the masks.
"""

import numpy as np
import pytest
import shapely
from conftest import tol

from wavjax import polygon_power
from wavjax.energy import lambert_edges
from wavjax.quadrature import gauss_square, point_mask
from wavjax.scenes.primitives import box_faces
from wavjax.supports import support_edges
from wavjax.visibility import ray
from wavjax.visibility.support_samples import support_samples

HOLED_POLY_POWER = tol("float64", "holed_poly_power")
HOLED_VISIBILITY_BIAS = tol("float64", "holed_visibility_bias")
QUADRATURE = tol("float64", "quadrature")

XS, YS = (0.0, 0.3, 0.65, 1.0), (0.0, 0.35, 0.7, 1.0)  # the hole is [0.3, 0.65] x [0.35, 0.7]
HOLE = shapely.box(XS[1], YS[1], XS[2], YS[2])
HOLED = shapely.box(0.0, 0.0, 1.0, 1.0).difference(HOLE)


def _around_hole(n):
    """Points (s, t) f[N, 2] and weights f[N] of the n x n Gauss rule on each rectangle around the hole."""
    g, w = gauss_square(n)
    st, wt = [], []
    for i in range(3):
        for j in range(3):
            if i == j == 1:
                continue
            ds, dt = XS[i + 1] - XS[i], YS[j + 1] - YS[j]
            st.append(np.stack([XS[i] + ds * g[:, 0], YS[j] + dt * g[:, 1]], axis=1))
            wt.append(w * ds * dt)
    return np.concatenate(st), np.concatenate(wt)


def test_holed_emitter_power_matches_brute_force_float64():
    """The power a unit square with a hole sends to a facing unit square 0.5 above (polygon_power, its rule
    on the real support, Lambert on the receiver's edges) equals a 64 x 64 Gauss sum per rectangle around
    the hole within 1e-5 (measured 1.5e-6), and full square minus hole square within the same; float64."""
    emi = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # z = 0, facing +z
    rec = np.array([[0.0, 1.0, 0.5], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # z = 0.5, facing -z

    def power(geom, sup):
        e_ed, r_ed = support_edges(sup), support_edges(None)
        e_st, e_w = polygon_power._support_rule(shapely.box(0, 0, 1, 1) if sup is None else sup, 3)
        r_st, r_w = polygon_power._support_rule(shapely.box(0, 0, 1, 1), 3)
        U = np.full((1, 1, 1), np.sqrt(np.linalg.norm(np.cross(geom[1], geom[2]))))  # radiosity 1
        args = (rec[None], r_ed[None], np.ones((1, len(r_ed))), r_st[None], r_w[None])
        return polygon_power.link_power(
            *args, geom[None], e_ed[None], np.ones((1, len(e_ed))), e_st[None], e_w[None], U, 1
        )[0, 0]

    st, w = _around_hole(64)
    a = rec[0] + np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) @ rec[1:]
    y = np.concatenate([st, np.zeros((len(st), 1))], axis=1)
    F = lambert_edges(y[None], a[None], np.roll(a, -1, axis=0)[None], np.array([[0.0, 0.0, 1.0]]))[0]
    brute = float(np.sum(w * F))
    hole = np.array([[XS[1], YS[1], 0.0], [XS[2] - XS[1], 0.0, 0.0], [0.0, YS[2] - YS[1], 0.0]])
    assert power(emi, HOLED) == pytest.approx(brute, rel=HOLED_POLY_POWER)
    assert power(emi, None) - power(hole, None) == pytest.approx(brute, rel=HOLED_POLY_POWER)


def test_holed_support_samples_integrate_its_area_and_lie_in_it_float64():
    """float64: the samples' weights of a holed square sum to its area (16 cells); each weighted sample lies in
    the support; cells inside keep their centre and weight 1; the whole square and supports without holes
    (a triangle, an L) keep the cell centres and the 0/1 mask, bit for bit."""
    for n in (16, 64):
        st = ray.emitter_samples(n)
        pts, w = support_samples(HOLED, st)
        assert w.sum() / len(st) == pytest.approx(HOLED.area, rel=QUADRATURE)
        assert np.all(shapely.intersects_xy(HOLED, pts[w > 0, 0], pts[w > 0, 1]))
        whole = w == 1.0
        assert whole.sum() >= len(st) // 2 and np.array_equal(pts[whole], st[whole])
        assert np.all((w >= 0) & (w <= 1))
        ell = shapely.box(0, 0, 1, 1).difference(shapely.box(0.5, 0.5, 1, 1))
        for sup in (shapely.Polygon([(0, 0), (1, 0), (0, 1)]), ell):
            p, m = support_samples(sup, st)
            assert np.array_equal(p, st) and np.array_equal(m, point_mask(sup, st))
        p, m = support_samples(None, st)
        assert np.array_equal(p, st) and np.array_equal(m, np.ones(len(st)))
    with pytest.raises(ValueError, match="st"):
        support_samples(HOLED, np.random.default_rng(0).uniform(size=(16, 2)))


def test_visible_fraction_around_a_footprint_has_no_bias_float64():
    """A bottomless 0.35 x 0.35 x 0.4 block standing in the hole of a unit floor: the ray backend's visible
    fraction of the floor (16 kernel-weighted samples) at 5 x 5 points on each wall and the ceiling, against
    a 16 x 16 Gauss rule per rectangle around the hole (2,048 samples). Mean error over the points (the
    bias the power sees): within 1e-2 with the support's samples (measured 2.8e-3); the cell-centre mask,
    which leaves the ring around the block unsampled, is above it (measured 3.3e-2: light created); float64
    geometry, the ray kernel's float32."""
    lo, hi = (XS[1], YS[1], 0.0), (XS[2], YS[2], 0.4)
    faces = box_faces(lo, hi, inward=False, prefix="b_", reflectance=(0.5,) * 3, skip=("bottom",))
    tris = np.array([[f.vertices[0], f.vertices[i], f.vertices[i + 1]] for f in faces for i in (1, 2)]).reshape(-1, 9)
    g = (np.arange(5) + 0.5) / 5
    a, b = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
    z, o = np.zeros_like(a), np.ones_like(a)
    x = np.stack([np.stack(p, 1) for p in ((a, z, b), (a, o, b), (z, a, b), (o, a, b), (a, b, o))])
    nx = np.array([[0, 1.0, 0], [0, -1.0, 0], [1.0, 0, 0], [-1.0, 0, 0], [0, 0, -1.0]])
    L = len(x)
    ny = np.tile([0.0, 0.0, 1.0], (L, 1))

    def fraction(st, w):
        y = np.concatenate([st, np.zeros((len(st), 1))], axis=1)
        y, w = np.broadcast_to(y, (L,) + y.shape), np.broadcast_to(w, (L, len(w)))
        occ = np.broadcast_to(tris, (L,) + tris.shape)
        return np.asarray(ray.link_fractions(x, y, w, occ, np.ones((L, len(tris)), bool), nx, ny))

    reference = fraction(*_around_hole(16))
    st = ray.emitter_samples(16)
    new = np.mean(fraction(*support_samples(HOLED, st)) - reference)
    old = np.mean(fraction(st, point_mask(HOLED, st)) - reference)
    assert abs(new) < HOLED_VISIBILITY_BIAS, new
    assert old > HOLED_VISIBILITY_BIAS, old
