"""Emitter-weighted visible integrals (wavjax.visibility.weighted) against brute-force quadrature, float64.

The contour reduction int_P f G = sum over boundary pieces of int Phi dtheta is checked against a
high-order product rule on a shapely triangulation of the visible part (clipped to the receiver's
tangent plane), for linear, quadratic and bi-quadratic f and random convex and non-convex occluders.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from wavjax.reference import exact as ref
from wavjax.visibility import weighted as W

LIGHT = np.array([[1.75, 1.75, 2.0], [1.75, 2.25, 2.0], [2.25, 2.25, 2.0], [2.25, 1.75, 2.0]])  # faces -z


def _quad(centre, half, angle, z, tilt=0.0):
    c, s = np.cos(angle), np.sin(angle)
    u = half * np.array([c, s, 0.0])
    v = half * np.array([-s, c, tilt])
    p = np.array([centre[0], centre[1], z], float)
    return np.array([p - u - v, p + u - v, p + u + v, p - u + v])


def _occluder_sets(rng):
    sets = [
        [
            _quad(
                rng.uniform(1.7, 2.3, 2),
                rng.uniform(0.08, 0.2),
                rng.uniform(0, np.pi),
                rng.uniform(1.0, 1.7),
                tilt=rng.uniform(-0.3, 0.3),
            )
            for _ in range(3)
        ]
        for _ in range(2)
    ]
    sets.append(
        [
            np.array([rng.uniform(1.8, 2.2), rng.uniform(1.8, 2.2), rng.uniform(1.0, 1.7)])
            + rng.uniform(-0.2, 0.2, (3, 3))
            for _ in range(4)
        ]
    )
    L = np.array(
        [
            [1.85, 1.85, 1.4],
            [2.15, 1.85, 1.4],
            [2.15, 1.95, 1.4],
            [1.95, 1.95, 1.4],
            [1.95, 2.15, 1.4],
            [1.85, 2.15, 1.4],
        ]
    )
    sets.append([L])  # non-convex
    return sets


def _brute(x, n, region_rings, C, frame, order: int = 30, levels: int = 2) -> float:
    """int f G over the region clipped to x's tangent plane: Duffy-collapsed Gauss product rule on a
    constrained Delaunay triangulation, each triangle split 4^levels times."""
    c, e1, e2, m = frame
    geom = shapely.Polygon()
    for ext, holes in region_rings:
        to2 = lambda p: np.stack([(p - c) @ e1, (p - c) @ e2], axis=1)  # noqa: E731
        geom = geom.union(shapely.Polygon(to2(ext), [to2(h) for h in holes]))
    geom = W._clip_front(geom, x, n, c, e1, e2)
    if geom.is_empty:
        return 0.0
    tris = []
    for g in getattr(geom, "geoms", [geom]):
        if g.geom_type == "Polygon" and g.area > 0:
            parts = shapely.get_parts(shapely.constrained_delaunay_triangles(g))
            tris += [np.asarray(t.exterior.coords)[:3] for t in parts]
    for _ in range(levels):
        nxt = []
        for a, b, cc in tris:
            ab, bc, ca = (a + b) / 2, (b + cc) / 2, (cc + a) / 2
            nxt += [np.array(t) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, cc), (ab, bc, ca))]
        tris = nxt
    xi, wi = np.polynomial.legendre.leggauss(order)
    s, w = (xi + 1) / 2, wi / 2
    S, T = np.meshgrid(s, s, indexing="ij")
    Wt = np.outer(w, w)
    tris = np.array(tris)
    A, B, Cc = tris[:, 0], tris[:, 1], tris[:, 2]
    P = A[:, None, None] + S[None, ..., None] * (B - A)[:, None, None]
    P = P + (S * T)[None, ..., None] * (Cc - B)[:, None, None]
    jac = np.abs((B - A)[:, 0] * (Cc - B)[:, 1] - (B - A)[:, 1] * (Cc - B)[:, 0])[:, None, None] * S[None]
    y = c + P[..., :1] * e1 + P[..., 1:] * e2
    d = y - x
    r2 = np.sum(d * d, axis=-1)
    G = np.maximum(d @ n, 0.0) * (-(d @ m)) / r2**2
    D = C.shape[0] - 1
    f = sum(C[i, j] * P[..., 0] ** i * P[..., 1] ** j for i in range(D + 1) for j in range(D + 1 - i))
    return float(np.sum(Wt[None] * jac * f * G))


def _polys(rng):
    C1 = np.zeros((5, 5))
    C1[0, 0], C1[1, 0], C1[0, 1] = 1.0, rng.uniform(-1, 1), rng.uniform(-1, 1)  # linear
    C2 = np.zeros((5, 5))
    C2[0, 0], C2[2, 0], C2[1, 1], C2[0, 2], C2[1, 0] = 1.0, 3.0, -2.0, 1.5, 0.7  # quadratic
    C4 = np.zeros((5, 5))
    C4[:3, :3] = rng.uniform(-2, 2, (3, 3))  # bi-quadratic, the M3 case (total degree 4)
    C4[0, 0] = 3.0
    return [C1, C2, C4]


def test_radial_moments_closed_form_and_series_agree(x64):
    """float64: H_k by the closed forms and the series on both sides of the switch, against composite Gauss."""
    T = np.array([0.0, 1e-3, 0.124, 0.125, 0.3, 0.5, 0.7, 3.0, 40.0])
    H = W.radial_moments(T, 6)
    xi, wi = np.polynomial.legendre.leggauss(60)
    for k in range(7):
        for Ti, Hi in zip(T, H[k], strict=True):
            # composite Gauss on geometric pieces (the integrand varies on the scale of u)
            want = 0.0
            cuts = [0.0] + [b for b in (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0) if b < Ti] + [Ti]
            for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
                u = lo + (hi - lo) * (xi + 1) / 2
                want += (hi - lo) / 2 * np.sum(wi * u**k / (1 + u * u) ** 2)
            # the recursion's rounding is absolute (eps x atan T): what Phi, dominated by H_2 ~ T^3, can take
            assert abs(Hi - want) <= 1e-13 * abs(want) + 1e-15 * Ti, (k, Ti, Hi, want)


def test_constant_weight_is_lambert(x64, rng):
    """float64: f = 1 gives pi times Lambert's form factor (tilted receivers: tangent-plane clipping)."""
    C = np.zeros((5, 5))
    C[0, 0] = 1.0
    for _ in range(200):
        x = np.array([*rng.uniform(1.0, 3.0, 2), rng.uniform(0.0, 1.8)])
        n = rng.normal(size=3)
        n[2] = abs(n[2]) * 0.3
        n /= np.linalg.norm(n)
        got = W.weighted_integral(x, n, LIGHT, C)
        want = np.pi * ref.point_polygon_form_factor(x[None], n[None], LIGHT)[0]
        # Lambert's contour terms cancel on a sliver behind the tangent plane: its rounding, not ours
        toward = LIGHT.mean(axis=0) - x
        scale = np.pi * ref.point_polygon_form_factor(x[None], (toward / np.linalg.norm(toward))[None], LIGHT)[0]
        assert abs(got - want) <= 1e-11 * abs(want) + 1e-14 * scale


def test_weighted_visible_integral_matches_brute_force(x64, rng):
    """float64, 1e-10 relative: linear / quadratic / bi-quadratic f, random convex and non-convex occluders,
    floor and tilted receivers."""
    frame = W._frame(LIGHT)
    worst = 0.0
    n_shadowed = 0
    for polys in _occluder_sets(rng):
        for C in _polys(rng):
            for _ in range(4):
                x = np.array([*rng.uniform(1.6, 2.4, 2), rng.uniform(0.0, 0.6)])
                n = np.array([0.0, 0.0, 1.0]) if rng.uniform() < 0.5 else rng.normal(size=3)
                n[2] = abs(n[2])
                n /= np.linalg.norm(n)
                got = W.visible_weighted_integral(x, n, LIGHT, polys, C)
                region = ref.visible_light_region(x, LIGHT, polys)
                want = _brute(x, n, region, C, frame)
                full = _brute(x, n, [(LIGHT, [])], C, frame)
                if full == 0.0:  # the light lies wholly behind x's tangent plane
                    assert got == 0.0
                    continue
                n_shadowed += abs(want - full) > 1e-3 * abs(full)
                worst = max(worst, abs(got - want) / abs(full))
    assert n_shadowed >= 10  # the occluders really cut the light
    assert worst <= 1e-10, worst


def test_legendre_monomials_reproduce_the_node_polynomial(x64, rng):
    """float64: the monomials of sum_ab c_ab L_a(s) L_b(t) / sqrt(A) in a rotated, shifted plane frame
    equal the Legendre sum at random points of a skewed parallelogram (k = 2, 3)."""
    from wavjax.basis import legendre_2d

    for k in (2, 3):
        o, u, v = np.array([0.3, -0.2, 0.7]), np.array([1.3, 0.4, 0.0]), np.array([-0.2, 0.9, 0.0])
        m = np.cross(u, v) / np.linalg.norm(np.cross(u, v))
        e1 = np.array([np.cos(0.7), np.sin(0.7), 0.0])
        e2 = np.cross(m, e1)
        c = np.array([0.5, 0.1, 0.7])
        coef = rng.normal(size=k * k)
        C = W.legendre_monomials(k, coef, o, u, v, c, e1, e2)
        st = rng.uniform(0, 1, (50, 2))
        y = o + st[:, :1] * u + st[:, 1:] * v
        want = legendre_2d(k, st[:, 0], st[:, 1]) @ coef / np.sqrt(np.linalg.norm(np.cross(u, v)))
        U, V = (y - c) @ e1, (y - c) @ e2
        D = C.shape[0] - 1
        got = sum(C[i, j] * U**i * V**j for i in range(D + 1) for j in range(D + 1 - i))
        assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want))


@pytest.mark.slow
def test_kernel_weighted_integrals_match_reference(x64, rng):
    """float64, 1e-10 relative: the jitted kernel's weighted integrals against the numpy reference, one
    candidate shape (16 triangles), tilted receivers, bi-quadratic weight. Slow: one compile of the
    weighted kernel (about 90 s on a loaded 2-core machine), the check itself takes a second."""
    from wavjax.visibility import exact as ex

    worst = 0.0
    for polys in _occluder_sets(rng):
        tris = []
        for p in polys:
            tris += (
                [p[[0, 1, 2]], p[[0, 2, 3]], p[[0, 3, 5]], p[[3, 4, 5]]]
                if len(p) == 6
                else [p[[0, i, i + 1]] for i in range(1, len(p) - 1)]
            )
        C = _polys(rng)[2]
        x = np.c_[rng.uniform(1.5, 2.5, (16, 2)), rng.uniform(0.0, 0.8, 16)]
        n = rng.normal(size=(16, 3))
        n[:, 2] = np.abs(n[:, 2])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        wv, wf = ex.weighted_integrals(x, n, LIGHT, np.array(tris), C)
        for i in range(16):
            want_v = W.visible_weighted_integral(x[i], n[i], LIGHT, polys, C)
            want_f = W.weighted_integral(x[i], n[i], LIGHT, C)
            scale = abs(want_f) + 1e-300
            worst = max(worst, abs(wv[i] - want_v) / scale, abs(wf[i] - want_f) / scale)
    assert worst <= 1e-10, worst


def test_degenerate_feet_and_heights(x64, rng):
    """float64: foot of x on an edge line, on a vertex, inside near the plane (h = 1e-9) and just beside
    the light: finite, against brute force (1e-10 of int f G) or pi * Lambert for f = 1 near the plane."""
    frame = W._frame(LIGHT)
    C = _polys(rng)[2]
    up = np.array([0.0, 0.0, 1.0])
    for x in ([2.0, 1.75, 1.2], [1.75, 1.75, 1.0], [2.25, 2.1, 0.6], [1.75 - 1e-9, 2.0, 1.5], [2.6, 2.0, 1.9]):
        x = np.array(x)
        got = W.weighted_integral(x, up, LIGHT, C)
        want = _brute(x, up, [(LIGHT, [])], C, frame)
        assert np.isfinite(got) and abs(got - want) <= 1e-10 * abs(want), (x, got, want)
    one = np.zeros((5, 5))
    one[0, 0] = 1.0
    for x in ([2.1, 2.05, 2.0 - 1e-9], [2.25, 2.0, 2.0 - 1e-6]):  # beneath the light, almost on its plane
        x = np.array(x)
        got = W.weighted_integral(x, up, LIGHT, one)
        want = np.pi * ref.point_polygon_form_factor(x[None], up[None], LIGHT)[0]
        assert np.isfinite(got) and abs(got - want) <= 1e-9 * abs(want), (x, got, want)


def _tris(polys):
    tris = []
    for p in polys:
        tris += (
            [p[[0, 1, 2]], p[[0, 2, 3]], p[[0, 3, 5]], p[[3, 4, 5]]]
            if len(p) == 6
            else [p[[0, i, i + 1]] for i in range(1, len(p) - 1)]
        )
    return np.array(tris)


@pytest.mark.slow
def test_kernel_weights_per_channel_match_brute_force(x64, rng):
    """float64, 1e-10 of int f_c G: one weight per colour channel (three different bi-quadratic f_c, one
    pass of the kernel, f[N, 3]) against the brute-force rule on the visible part, channel by channel, for
    convex and non-convex occluders and tilted receivers. Slow: one compile of the 3-channel kernel."""
    from wavjax.visibility import exact as ex

    frame = W._frame(LIGHT)
    worst = 0.0
    n_shadowed = 0
    for polys in _occluder_sets(rng):
        C3 = np.stack([_polys(rng)[2] for _ in range(3)])
        C3[1, 0, 0] = 1.0  # channels that differ in shape: not multiples of one function
        x = np.c_[rng.uniform(1.6, 2.4, (6, 2)), rng.uniform(0.0, 0.6, 6)]
        n = rng.normal(size=(6, 3))
        n[:, 2] = np.abs(n[:, 2]) + 0.5
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        wv, wf = ex.weighted_integrals(x, n, LIGHT, _tris(polys), C3)
        assert wv.shape == wf.shape == (6, 3)
        for i in range(6):
            region = ref.visible_light_region(x[i], LIGHT, polys)
            for ch in range(3):
                want = _brute(x[i], n[i], region, C3[ch], frame)
                full = _brute(x[i], n[i], [(LIGHT, [])], C3[ch], frame)
                scale = abs(full) + 1e-300
                n_shadowed += abs(want - full) > 1e-3 * abs(full)
                worst = max(worst, abs(wv[i, ch] - want) / scale, abs(wf[i, ch] - full) / scale)
    assert n_shadowed >= 10
    assert worst <= 1e-10, worst


@pytest.mark.slow
def test_compacted_pieces_equal_every_slot(x64, rng, monkeypatch):
    """float64, 1e-13 of int f G: the weighted kernel with its live free pieces gathered into exact.WCAP slots
    equals the kernel over every piece slot (wcap None, the code before the compaction), and so do points
    that overflow a small cap (WCAP = 4: status 3, done again over every slot). Slow: three compiles."""
    from wavjax.visibility import exact as ex

    C = _polys(rng)[2]
    got = {}
    for cap in (None, ex.WCAP, 4):
        monkeypatch.setattr(ex, "WCAP", cap)
        r = np.random.default_rng(7)
        out = []
        for polys in _occluder_sets(r):
            x = np.c_[r.uniform(1.5, 2.5, (40, 2)), r.uniform(0.0, 0.8, 40)]
            nrm = r.normal(size=(40, 3))
            nrm[:, 2] = np.abs(nrm[:, 2])
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            out.append(ex.weighted_integrals(x, nrm, LIGHT, _tris(polys), C))
        got[cap] = out
    for cap in (32, 4):
        for (av, af), (bv, bf) in zip(got[None], got[cap], strict=True):
            scale = np.abs(af) + 1e-300
            assert np.max(np.abs(bv - av) / scale) <= 1e-13, cap
            assert np.max(np.abs(bf - af) / scale) <= 1e-13, cap


def test_proportional_channels_share_one_v(x64, rng):
    """float64: emitters whose unshot channels are multiples of one function (grey, or white light on a
    coloured surface) take the summed weight's path; channels of different shape take one V per channel;
    a constant U takes neither."""
    from types import SimpleNamespace

    from wavjax.visibility import exact as ex

    u = rng.normal(size=9)
    grey = np.repeat(u[:, None], 3, axis=1)
    tinted = u[:, None] * np.array([0.8, 0.3, 0.05])[None]
    mixed = np.stack([u, rng.normal(size=9), u], axis=1)
    const = np.zeros((9, 3))
    const[0] = [1.0, 2.0, 3.0]
    sum_const = np.zeros((9, 3))  # channels vary, their sum does not
    sum_const[0] = 1.0
    sum_const[1] = [0.5, -0.5, 0.0]
    zero = np.zeros((9, 3))
    U = np.stack([grey, tinted, mixed, const, sum_const, zero])
    solver = SimpleNamespace(h=SimpleNamespace(U=U))
    coef, varying, coef_c, coloured = ex._unshot_coefficients(solver, np.arange(6), True)
    assert coloured.tolist() == [False, False, True, False, True, False]
    assert varying.tolist() == [True, True, False, False, False, False]
    np.testing.assert_array_equal(coef_c, U)
    coef0, varying0 = ex._unshot_coefficients(solver, np.arange(6))
    np.testing.assert_array_equal(coef0, coef)
    assert varying0.tolist() == [True, True, True, False, False, False]
