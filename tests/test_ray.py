"""Ray-cast visibility (wavjax.visibility.ray) against a brute-force numpy float64 Moller-Trumbore.

The backend computes in float32; random seeded segments whose hit lies within
1e-3 of a triangle edge or of a segment end are left out, so the two must
agree exactly on every remaining (segment, triangle) decision.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

from wavjax.visibility import ray

RAY_WEIGHTED_FRACTION = tol("float32", "ray_weighted_fraction")


MARGIN = 1e-3  # barycentric / segment-parameter margin of the unambiguous cases


def mt_numpy(p0, p1, tris):
    """Brute-force Moller-Trumbore: hit b[R, T], and whether the decision is ambiguous (float64).

    A decision is ambiguous when moving the triangle's edges or the segment's ends by MARGIN
    (in barycentric / segment parameter) could flip it; those are left out of the comparison.
    """
    d = (p1 - p0)[:, None, :]
    v0, e1, e2 = tris[None, :, 0], tris[None, :, 1] - tris[None, :, 0], tris[None, :, 2] - tris[None, :, 0]
    p = np.cross(d, e2)
    det = np.sum(e1 * p, axis=-1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0[:, None, :] - v0
    u = np.sum(s * p, axis=-1) * inv
    qv = np.cross(s, e1)
    v = np.sum(d * qv, axis=-1) * inv
    t = np.sum(e2 * qv, axis=-1) * inv

    def inside(m):
        return ok & (u >= m) & (v >= m) & (u + v <= 1 - m) & (t > -ray.T_NEAR + m) & (t < 1 - ray.T_FAR - m)

    hit = inside(0.0)
    return hit, inside(MARGIN) != inside(-MARGIN)


def random_scene(rng, n_tris=60, n_rays=400):
    centres = rng.uniform(-1, 1, size=(n_tris, 1, 3))
    tris = centres + 0.4 * rng.normal(size=(n_tris, 3, 3))
    p0 = rng.uniform(-1.5, 1.5, size=(n_rays, 3))
    p1 = rng.uniform(-1.5, 1.5, size=(n_rays, 3))
    return p0, p1, tris


def test_segments_blocked_matches_brute_force(rng):
    p0, p1, tris = random_scene(rng)
    hit, ambiguous = mt_numpy(p0, p1, tris)
    clear = ~ambiguous.any(axis=1)
    assert clear.sum() > 200  # most segments are unambiguous
    blocked = ray.segments_blocked(p0, p1, tris)
    assert blocked.dtype == bool and blocked.shape == (len(p0),)
    expect = hit.any(axis=1)
    np.testing.assert_array_equal(blocked[clear], expect[clear])
    assert 0.1 < expect[clear].mean() < 0.9  # both outcomes are exercised


def test_segments_blocked_edge_cases():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    p0 = np.array([[0.2, 0.2, 1.0], [0.2, 0.2, 1.0], [0.2, 0.2, 1.0], [2.0, 2.0, 1.0], [0.2, 0.2, 0.0], [0.2, 0.2, 1]])
    p1 = np.array(
        [[0.2, 0.2, -1.0], [0.2, 0.2, 0.5], [0.2, 0.2, -0.0], [2.0, 2.0, -1.0], [0.2, 0.2, 1.0], [0.3, 0.3, 1]]
    )
    # through; stops short; ends on the triangle (the emitter's end surface, not a blocker); misses; starts on
    # it (a receiver point under an occluder in contact: blocked); parallel
    np.testing.assert_array_equal(ray.segments_blocked(p0, p1, tri), [True, False, False, False, True, False])
    # from both sides
    assert ray.segments_blocked(p1[:1], p0[:1], tri)[0]
    # nothing to test against
    assert ray.segments_blocked(p0, p1, np.zeros((0, 3, 3))).tolist() == [False] * 6
    assert ray.segments_blocked(np.zeros((0, 3)), np.zeros((0, 3)), tri).shape == (0,)


def _numpy_fraction(x, y, w, tris):
    """Weighted visible fraction from each x[i] to the samples y[i, j] (weights w[i, j])."""
    out = np.empty(len(x))
    for i in range(len(x)):
        hit, _ = mt_numpy(np.broadcast_to(x[i], y[i].shape), y[i], tris)
        out[i] = np.sum(w[i] * ~hit.any(axis=1)) / w[i].sum()
    return out


def _emitter_sample_points(emitters, samples):
    st = ray.emitter_samples(samples)
    return (
        emitters[:, None, 0] + st[None, :, 0, None] * emitters[:, None, 1] + st[None, :, 1, None] * emitters[:, None, 2]
    )


def test_area_fraction_matches_brute_force_float64(rng):
    # receiver points on z = 0, emitters above z = 2, occluders in between
    n = 40
    x = np.c_[rng.uniform(0, 2, size=(n, 2)), np.zeros(n)]
    emitters = np.broadcast_to(np.array([[0.5, 0.5, 2.0], [1.0, 0, 0], [0, 1.0, 0]]), (n, 3, 3)).copy()
    tris = np.c_[rng.uniform(0, 2, size=(30, 3, 2)), rng.uniform(0.5, 1.5, size=(30, 3, 1))]
    frac = ray.area_fraction(x, emitters, tris, samples=16)
    y = _emitter_sample_points(emitters, 16)
    # only points with every decision clear of edges
    clear = np.array([not mt_numpy(np.broadcast_to(x[i], y[i].shape), y[i], tris)[1].any() for i in range(n)])
    assert clear.sum() > 10
    ref = _numpy_fraction(x, y, np.ones(y.shape[:2]), tris)
    np.testing.assert_allclose(frac[clear], ref[clear], rtol=0, atol=tol("float64", "ray_fraction"))
    assert np.any((ref > 0) & (ref < 1))  # penumbra points are exercised


def test_point_fraction_is_binary_and_matches():
    tri = np.array([[[0.0, 0, 1], [1, 0, 1], [0, 1, 1]]])
    pts = np.array([[0.2, 0.2, 0.0], [0.9, 0.9, 0.0]])
    np.testing.assert_array_equal(ray.point_fraction(pts, [0.2, 0.2, 2.0], tri), [0.0, 1.0])


def test_link_fractions_with_per_link_candidates_and_weights(rng):
    """Per-link occluder lists (padded, tri_valid) and emitter sample weights (masked supports)."""
    L, P, S, C = 8, 5, 9, 8
    x = np.c_[rng.uniform(0, 2, size=(L * P, 2)), np.zeros(L * P)].reshape(L, P, 3)
    y = np.c_[rng.uniform(0, 2, size=(L * S, 2)), np.full(L * S, 2.0)].reshape(L, S, 3)
    w = rng.integers(0, 2, size=(L, S)).astype(float)
    w[:, 0] = 1.0
    w[-1] = 0.0  # an emitter with no real samples: fraction 1 (nothing to see, nothing blocked)
    tris = np.c_[rng.uniform(0, 2, size=(L, C, 3, 2)), rng.uniform(0.5, 1.5, size=(L, C, 3, 1))]
    n_valid = rng.integers(0, C + 1, size=L)
    tv = np.arange(C)[None] < n_valid[:, None]
    tris[~tv] = rng.uniform(0, 2, size=(int((~tv).sum()), 3, 3))  # garbage in invalid slots: must be ignored
    frac = ray.link_fractions(x, y, w, tris.reshape(L, C, 9), tv)
    assert frac.shape == (L, P)
    checked = 0
    for li in range(L):
        occ = tris[li][tv[li]]
        for p in range(P):
            if w[li].sum() == 0:
                assert frac[li, p] == 1.0
                continue
            if len(occ) == 0:
                assert frac[li, p] == 1.0
                continue
            hit, ambiguous = mt_numpy(np.broadcast_to(x[li, p], y[li].shape), y[li], occ)
            if not ambiguous.any():
                checked += 1
                ref = np.sum(w[li] * ~hit.any(axis=1)) / w[li].sum()
                assert frac[li, p] == pytest.approx(ref, abs=RAY_WEIGHTED_FRACTION)
    assert checked > L * P // 2


def test_emitter_samples_are_stratified():
    for n in (1, 16, 17, 64):
        st = ray.emitter_samples(n)
        m = int(np.ceil(np.sqrt(n)))
        assert len(st) == m * m >= n
        cells = np.floor(st * m).astype(int)
        assert len({tuple(c) for c in cells}) == m * m  # one sample per cell


def _diagonal_rays(angle_deg=25.0):
    """A unit square occluder (two triangles sharing a diagonal) at z = 1, rotated like Figure 2's, a light at
    (2, 2, 2) and floor points whose segment to the light crosses the shared diagonal: all in its shadow."""
    a = np.radians(angle_deg)
    c = np.array([2.0, 2.0, 1.0])
    r = 0.5 * np.array([[np.cos(a), np.sin(a), 0.0], [-np.sin(a), np.cos(a), 0.0]])
    quad = np.array([c - r[0] - r[1], c + r[0] - r[1], c + r[0] + r[1], c - r[0] + r[1]])
    tris = np.array([quad[[0, 1, 2]], quad[[0, 2, 3]]])
    light = np.array([2.0, 2.0, 2.0])
    s = np.linspace(0.05, 0.95, 37)[:, None]
    on_diag = quad[0] + s * (quad[2] - quad[0])
    return 2 * on_diag - light, light, tris


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 0.37, 1.0, 1e3, 1e6])
def test_ray_through_shared_edge_is_blocked_at_every_scale(scale):
    # float32 kernels: a segment through the edge two triangles share falls into neither without the barycentric
    # margin (the scaled Figure 2 lost the shadow under the occluder's centre); coordinates in float64 here
    x, light, tris = _diagonal_rays()
    x, light, tris = x * scale, light * scale, tris * scale
    assert ray.segments_blocked(x, np.broadcast_to(light, x.shape), tris).all()
    L = len(x)
    frac = ray.link_fractions(
        x[:, None, :],
        np.broadcast_to(light, (L, 1, 3)),
        np.ones((L, 1)),
        np.broadcast_to(tris.reshape(1, 2, 9), (L, 2, 9)),
        np.ones((L, 2), bool),
    )
    np.testing.assert_array_equal(frac, 0.0)


def test_link_fractions_scale_invariant(rng):
    # float32 kernels on coordinates relative to each link and divided by its length scale: the same decisions
    # for the scene scaled by 1e-4 and 1e4 (clear cases only, as above)
    L, P, S, C = 8, 5, 9, 8
    x = np.c_[rng.uniform(0, 2, size=(L * P, 2)), np.zeros(L * P)].reshape(L, P, 3)
    y = np.c_[rng.uniform(0, 2, size=(L * S, 2)), np.full(L * S, 2.0)].reshape(L, S, 3)
    w = np.ones((L, S))
    tris = np.c_[rng.uniform(0, 2, size=(L, C, 3, 2)), rng.uniform(0.5, 1.5, size=(L, C, 3, 1))]
    tv = np.ones((L, C), bool)
    nz = np.broadcast_to([0.0, 0.0, 1.0], (L, 3))
    ref = ray.link_fractions(x, y, w, tris.reshape(L, C, 9), tv, nz, -nz)
    for f in (1e-4, 1e4):
        frac = ray.link_fractions(x * f, y * f, w, tris.reshape(L, C, 9) * f, tv, nz, -nz)
        np.testing.assert_allclose(frac, ref, rtol=0, atol=tol("float32", "ray_scale_invariance"))


def test_link_fractions_are_exactly_one_unhit_and_zero_all_hit_in_any_batch(rng):
    """float32 fractions, kernel-weighted: a receiver point that no sample's ray hits sees exactly 1 and one
    that every ray hits exactly 0, whatever batch the link is evaluated in (the oracle's unoccluded test is
    V >= 1; two float32 sums of the same weights used to round apart by the batch's reduction order)."""
    P, S = 7, 16
    x = np.c_[rng.uniform(0, 2, size=(P, 2)), np.zeros(P)]
    y = np.c_[rng.uniform(0, 2, size=(S, 2)), np.full(S, 2.0)]
    w = rng.uniform(0.1, 1.0, size=S)
    nz = np.array([0.0, 0.0, 1.0])
    far = np.array([[10.0, 10, 1], [11, 10, 1], [10, 11, 1]])  # blocks nothing
    plate = np.array([[-50.0, -50, 1], [50, -50, 1], [0, 50, 1]])  # between every point and sample
    for occ, want in ((far, 1.0), (plate, 0.0)):
        for L in (1, 3, 40, 129):
            xs, ys = rng.uniform(0, 2, size=(L, P, 3)), rng.uniform(0, 2, size=(L, S, 3))
            xs[..., 2], ys[..., 2] = 0.0, 2.0
            xs[0], ys[0] = x, y  # the same link in batches of several sizes, beside others
            ws = np.broadcast_to(w, (L, S)).copy()
            tris = np.broadcast_to(occ.reshape(1, 1, 9), (L, 1, 9)).copy()
            frac = ray.link_fractions(
                xs, ys, ws, tris, np.ones((L, 1), bool), np.tile(nz, (L, 1)), -np.tile(nz, (L, 1))
            )
            assert np.all(frac == want), (L, want, frac[0])


def test_a_face_behind_the_emitters_plane_does_not_shade_grazing_rays():
    """float32 kernels: a unit cube's west face (x = 1.5, normal -x) lights floor points a hair in front of its
    plane, past the cube's corner; the rays clear the north face's edge (x = 1.5, y = 2.5) by 0.7-1e-6 m, inside
    B_EPS of it, but that face lies behind the emitter's plane and cannot block them: V exactly 1. The same
    face turned in front of the plane (a concave corner) blocks the same rays."""
    st = (np.arange(4) + 0.5) / 4
    sz, sy = np.meshgrid(st, st, indexing="ij")
    y = np.c_[np.full(16, 1.5), 2.375 + 0.125 * sy.ravel(), 0.125 * sz.ravel()]  # emitter samples
    x = np.c_[np.full(5, 1.5 - 1.25e-5), 2.625 + 0.125 * np.linspace(1e-4, 1 - 1e-4, 5), np.zeros(5)]
    north = np.array(
        [[[1.5, 2.5, 0.0], [1.5, 2.5, 1.0], [2.5, 2.5, 1.0]], [[1.5, 2.5, 0.0], [2.5, 2.5, 1.0], [2.5, 2.5, 0.0]]]
    )
    concave = north.copy()
    concave[..., 0] = 3.0 - concave[..., 0]  # the same face mirrored across x = 1.5, on the emitter's lit side
    nx, ny = np.array([[0.0, 0.0, 1.0]]), np.array([[-1.0, 0.0, 0.0]])
    frac = [
        ray.link_fractions(x[None], y[None], np.ones((1, 16)), occ.reshape(1, 2, 9), np.ones((1, 2), bool), nx, ny)[0]
        for occ in (north, concave)
    ]
    np.testing.assert_array_equal(frac[0], 1.0)
    assert np.all(frac[1] < 1.0)


def _block_on_floor(scale: float, shift: np.ndarray):
    """A block standing on the floor z = 0, its front face (normal n, rotated 0.3 rad about z) split along its
    diagonal into two coplanar triangles: the receiver triangle ``rec`` (the lower right one) and ``other``, a
    candidate occluder of the pair. Behind the face: the block's sides and back; in front of it, standing on
    the floor, a thin wall ``wall`` that crosses some rays. Receiver points x: on the shared diagonal and a
    hair (1e-7 of the face) on either side of it, and just above the floor (float64); floor samples y: in
    front of the face (within 1e-3 of its base line, and farther) and behind the block. Everything times ``scale``
    plus ``shift``. Returns (x f[P,3], y f[S,3], candidates f[C,3,3], receiver normal n f[3], floor normal,
    b[S] the samples behind the block whose segments cross it)."""
    a = 0.3
    w, H, D = 0.16, 0.33, 0.17
    A = np.zeros(3)
    B = w * np.array([np.cos(a), np.sin(a), 0.0])
    up = np.array([0.0, 0.0, H])
    n = np.array([np.sin(a), -np.cos(a), 0.0])  # the face's front (outside the block)
    back = -D * n
    rec = np.array([A, B, B + up])  # counter-clockwise seen from n
    other = np.array([A, B + up, A + up])
    quads = [
        (A, A + back, A + back + up, A + up),  # a side
        (B, B + up, B + back + up, B + back),  # the other side
        (A + back, B + back, B + back + up, A + back + up),  # the back
        (A + up, A + back + up, B + back + up, B + up),  # the top
    ]
    tris = [other] + [np.array([q[0], q[1], q[2]]) for q in quads] + [np.array([q[0], q[2], q[3]]) for q in quads]
    c = A + 0.5 * B + 0.12 * n  # a thin wall on the floor in front of the face
    t = np.array([np.cos(a), np.sin(a), 0.0])
    wall = [c - 0.03 * t, c + 0.03 * t, c + 0.03 * t + 0.05 * up / H, c - 0.03 * t + 0.05 * up / H]
    tris += [np.array([wall[0], wall[1], wall[2]]), np.array([wall[0], wall[2], wall[3]])]
    s = np.linspace(0.02, 0.98, 13)
    diag = A + s[:, None] * (B + up - A)
    perp = np.cross(n, B + up - A)
    perp /= np.linalg.norm(perp)
    low = A + s[:, None] * (B - A) + np.array([0.0, 0.0, 1e-4 * H])
    x = np.concatenate([diag, diag + 1e-7 * w * perp, diag - 1e-7 * w * perp, low])
    u = np.linspace(-0.05, w + 0.05, 9)
    v = np.concatenate([[1e-4, 1e-3], np.linspace(0.01, 0.3, 6), [-D - 0.05, -D - 0.1]])
    U, Vv = np.meshgrid(u, v, indexing="ij")
    y = A + U.ravel()[:, None] * t + Vv.ravel()[:, None] * n
    assert np.allclose(np.cross(rec[1] - rec[0], rec[2] - rec[0]) / (w * H), n)
    through = (Vv.ravel() < -D) & (U.ravel() > 0) & (U.ravel() < w)  # the segments to these cross the block
    f = lambda p: np.asarray(p) * scale + shift  # noqa: E731
    return f(x), f(y), f(np.array(tris)), n, np.array([0.0, 0.0, 1.0]), through


@pytest.mark.parametrize("scale,shift", [(1.0, 0.0), (1e-3, 0.0), (0.37, 3.1), (1e3, -700.0)])
def test_block_face_on_the_floor_is_lit_up_to_its_diagonal(scale, shift):
    """float32 kernels against a float64 segment test (t in (1e-9, 1 - 1e-9), every candidate): rays from a block
    face's points on (or a hair beside) the diagonal it shares with its coplanar sibling triangle, or just above
    the floor, to floor points in front of the face are not blocked by that sibling nor by the block behind the
    face (the triangle Cornell box's floor shot lost 1 % on them); the rays that a wall standing in front
    crosses, and those to floor points behind the face (through the block), stay blocked."""
    from wavjax.geometry import segments_hit

    x, y, tris, n, nf, through = _block_on_floor(scale, np.full(3, shift))
    P, S, C = len(x), len(y), len(tris)
    X, Y = np.repeat(x, S, axis=0), np.tile(y, (P, 1))
    want = segments_hit(X, Y, tris, 1e-9).reshape(P, S)
    front = ((y - x[:1]) @ n > 0)[None, :]
    assert (want & front).mean() > 0.05 and (~want & front).mean() > 0.3  # the wall blocks some, not all
    assert through.sum() >= 10 and want[:, through].all()  # behind the block: through it
    got = ray.link_hits(x[None], y[None], tris.reshape(1, C, 9), np.ones((1, C), bool), nf[None], n[None])[0]
    np.testing.assert_array_equal(got, want)
    frac = ray.link_fractions(
        x[None], y[None], np.ones((1, S)), tris.reshape(1, C, 9), np.ones((1, C), bool), n[None], nf[None]
    )[0]
    r = y[None] - x[:, None]
    g = np.maximum(r @ n, 0) * np.maximum(-(r @ nf), 0) / np.sum(r * r, axis=-1) ** 2
    np.testing.assert_allclose(frac, (g * ~want).sum(1) / g.sum(1), rtol=1e-5, atol=1e-6)


def _tiled_links(rng, L=6, P=7, S=150, C=40):
    """Links from small receiver patches (z = 0) to emitter squares (z = 2) with C candidate triangles each
    between them: big and small, some crossing the emitter's and the receiver's planes, the last slots invalid
    (garbage in them), and one link whose samples all coincide. Returns x, y, tris f[L,C,9], tv, ny, nx."""
    cx = rng.uniform(-2, 2, size=(L, 1, 2))
    x = np.concatenate([cx + rng.uniform(0, 0.2, size=(L, P, 2)), np.zeros((L, P, 1))], axis=-1)
    ey = rng.uniform(-2, 2, size=(L, 1, 2))
    y = np.concatenate([ey + rng.uniform(0, 1.5, size=(L, S, 2)), np.full((L, S, 1), 2.0)], axis=-1)
    y[-1] = y[-1, :1]  # one sample repeated
    t = rng.uniform(0, 1, size=(L, C, 1, 1))
    centre = (1 - t) * x.mean(axis=1)[:, None, None] + t * y.mean(axis=1)[:, None, None]
    size = np.where(rng.uniform(size=(L, C, 1, 1)) < 0.2, 1.5, 0.1)
    tris = centre + size * rng.normal(size=(L, C, 3, 3))
    tv = np.arange(C)[None] < rng.integers(C // 2, C + 1, size=L)[:, None]
    tris[~tv] = rng.uniform(-3, 3, size=(int((~tv).sum()), 3, 3))
    tris[0, 1] = [[-50, -50, 1], [50, -50, 1], [0, 50, 1]]  # link 0: a wall between, after a small candidate
    tv[0, :2] = True
    up = np.broadcast_to([0.0, 0.0, 1.0], (L, 3))
    return x, y, tris.reshape(L, C, 9), tv, -up, up


@pytest.mark.parametrize("tile", [16, 7, 64])
def test_link_hits_tiles_give_the_whole_links_answers(rng, tile):
    """float32 kernel, float64 reference: ``link_hits`` with its samples cut into Morton tiles, each culled
    against its own box, answers every segment as the whole-link test (tile=0) does, bit for bit, and both
    agree with a float64 Moller-Trumbore on every unambiguous segment (valid candidates only). Link 0 has a wall
    between its patches (its tiles stop early, all blocked), the others a mix."""
    x, y, tris, tv, ny, nx = _tiled_links(rng)
    L, P, S = x.shape[0], x.shape[1], y.shape[1]
    whole = ray.link_hits(x, y, tris, tv, ny, nx, tile=0)
    got = ray.link_hits(x, y, tris, tv, ny, nx, tile=tile)
    assert got.shape == (L, P, S) and got.dtype == bool
    np.testing.assert_array_equal(got, whole)
    assert whole[0].all() and 0.05 < whole[1:].mean() < 0.95  # both outcomes
    checked = 0
    for li in range(L):
        occ = tris[li][tv[li]].reshape(-1, 3, 3)
        p0 = np.repeat(x[li], S, axis=0)
        hit, amb = mt_numpy(p0, np.tile(y[li], (P, 1)), occ)
        clear = ~amb.any(axis=1)
        np.testing.assert_array_equal(got[li].ravel()[clear], hit.any(axis=1)[clear])
        checked += clear.sum()
    assert checked > 0.8 * L * P * S


def test_link_hits_tiles_on_the_block_face_and_bad_tile():
    """The contact case of ``test_block_face_on_the_floor_is_lit_up_to_its_diagonal`` (every one of its rays
    decided by the receiver-plane rule) tiled as whole: equal; a negative tile is a ValueError."""
    x, y, tris, n, nf, _ = _block_on_floor(0.37, np.full(3, 3.1))
    C = len(tris)
    args = (x[None], y[None], tris.reshape(1, C, 9), np.ones((1, C), bool), nf[None], n[None])
    whole = ray.link_hits(*args, tile=0)
    for tile in (4, 16, 32):
        np.testing.assert_array_equal(ray.link_hits(*args, tile=tile), whole)
    with pytest.raises(ValueError, match="tile"):
        ray.link_hits(*args, tile=-1)


def _grazing(rng, x, y, tris, tv, n=12):
    """Each link's first n valid slots after slot 1 replaced by small triangles with a vertex on one of the link's
    segments, or 1e-6 / 1e-4 / 1e-3 of the frame beside it: what a tile's box or shaft plane would wrongly cull
    if its margins fell short."""
    L, P, S = x.shape[0], x.shape[1], y.shape[1]
    t3 = tris.reshape(L, -1, 3, 3).copy()
    for li in range(L):
        for k in range(2, 2 + n):
            p, s = x[li, rng.integers(P)], y[li, rng.integers(S)]
            on = p + rng.uniform(0.1, 0.9) * (s - p)
            side = np.cross(s - p, rng.normal(size=3))
            side /= np.linalg.norm(side)
            off = [0.0, 1e-6, 1e-4, 1e-3][k % 4] * 4.0
            a = on + off * side
            t3[li, k] = [a, a + 0.05 * side + 0.02 * rng.normal(size=3), a + 0.05 * side + 0.02 * rng.normal(size=3)]
            tv[li, k] = True
    return t3.reshape(tris.shape), tv


@pytest.mark.parametrize("tile", [16, 7])
def test_link_hits_shaft_planes_give_the_boxes_answers(rng, tile):
    """float32 kernel, float64 reference: the tiles culled by their shafts' side planes (``planes=True``) answer
    every segment bit for bit as the boxes alone and as the whole-link test (tile=0), also with small triangles
    touching (or 1e-6 .. 1e-3 of the frame beside) segments of every link, and agree with a float64
    Moller-Trumbore on every unambiguous segment; the planes keep fewer (tile, candidate) pairs than the boxes
    (the receivers are small, the emitters off to the side: diagonal shafts) and every pair the float64 test
    says may hit (within its margin)."""
    x, y, tris, tv, ny, nx = _tiled_links(rng)
    tris, tv = _grazing(rng, x, y, tris, tv)
    L, P, S = x.shape[0], x.shape[1], y.shape[1]
    whole = ray.link_hits(x, y, tris, tv, ny, nx, tile=0)
    boxes = ray.link_hits(x, y, tris, tv, ny, nx, tile=tile, planes=False)
    got = ray.link_hits(x, y, tris, tv, ny, nx, tile=tile, planes=True)
    np.testing.assert_array_equal(boxes, whole)
    np.testing.assert_array_equal(got, whole)
    checked = 0
    for li in range(L):
        occ = tris[li][tv[li]].reshape(-1, 3, 3)
        hit, amb = mt_numpy(np.repeat(x[li], S, axis=0), np.tile(y[li], (P, 1)), occ)
        clear = ~amb.any(axis=1)
        np.testing.assert_array_equal(got[li].ravel()[clear], hit.any(axis=1)[clear])
        checked += clear.sum()
    assert checked > 0.7 * L * P * S
    # the culling itself, in link_hits' frames: the planes keep a subset of the boxes' pairs, fewer of them,
    # and every pair whose triangle float64 Moller-Trumbore hits (or nearly: within MARGIN) from a tile segment
    xf, yf, tf, vf, _, _ = ray._link_frame(x, y, tris, tv, ny, nx)
    T = -(-S // tile)
    order = np.argsort(ray._morton(yf), axis=1, kind="stable")
    order = np.concatenate([order, np.repeat(order[:, :1], T * tile - S, axis=1)], axis=1)
    ys = np.take_along_axis(yf, order[..., None], axis=1).reshape(L, T, tile, 3)
    t3 = tf.reshape(L, -1, 3, 3)
    ext = (t3.max(axis=2) - t3.min(axis=2)).max(axis=-1)
    kb = ray._tile_keep(xf, ys, t3, vf, ext, planes=False)
    kp = ray._tile_keep(xf, ys, t3, vf, ext, planes=True)
    assert not (kp & ~kb).any() and kp.sum() < 0.8 * kb.sum()
    for li in range(L):
        for ti in range(T):
            p0 = np.repeat(xf[li], tile, axis=0)
            p1 = np.tile(ys[li, ti], (P, 1))
            hit, amb = mt_numpy(p0, p1, t3[li])
            may = (hit | amb).any(axis=0) & vf[li]
            assert kp[li, ti][may].all(), (li, ti)
