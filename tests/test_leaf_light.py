"""wavjax.leaf_light: the leaves' light over the node's function at receiver points, and what it fixes.

float64. The ratio against Lambert's exact point-to-polygon form factor per leaf (constant M1 leaves, so the
leaves' irradiance at x is sum_i u_i F(x -> leaf_i) exactly), on a square and on a triangle emitter (masked
leaves, one child empty); leaf emitters give exactly 1. The slow test: the triangle Cornell box's first wall
shot (back_b, ray visibility with 64 samples, blocks casting shadows) is delivered within the shadowed-shot
tolerance, where it lost 5.0 % before (the partly occluded links from the wall's root carried the root's average light).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol

import wavjax as wj
from wavjax.convergence import ConvergenceWarning
from wavjax.energy import lambert_form_factor
from wavjax.leaf_light import front_samples, leaf_ratio, leaf_strata
from wavjax.quadrature import triangle_rule, triangulate
from wavjax.scene import Scene, Surface
from wavjax.scenes import cornell_box
from wavjax.solver import Solver

# the ratio's relative error with leaf_light's 3 x 3 Gauss points per leaf (leaves 0.5 wide, a unit emitter), at
# distance 1 and at distance >= 0.5: measured 1.9e-5 and 1.6e-4 (the rule's error on the kernel, which the ratio
# keeps; 4 x 4 points gave 1e-6 and 8e-6 at 1.8x the cost)
LEAF_RATIO_FAR = 5e-5
LEAF_RATIO_NEAR = 5e-4
SHOT_DELIVERY_SHADOWED = tol("float64", "shot_delivery_shadowed")
# the leaf-sampled V rho (one ray per leaf, weighted by the leaf's light) against the brute-force visible
# irradiance, |error| / H_leaf at the receiver points of partly occluded links, a triangle emitter behind a strip
# split 4 times (136 leaves): measured max 0.068, mean 0.015; split twice (10 leaves) max 0.25, mean 0.048. The
# backend's V (16 samples on the node's square, 6-10 of them in the triangle) times rho: max 0.35, mean 0.084 at
# both depths (it does not see the leaves)
LEAF_V_MAX = 0.1
LEAF_V_MEAN = 0.025
LEAF_V_MAX_COARSE = 0.3
LEAF_V_MEAN_COARSE = 0.06
LEAF_V_GAIN = 3.0  # the backend's mean error over the leaf-sampled one at 136 leaves: measured 5.6 (1.75 at 10)


def _pair(triangle: bool) -> Solver:
    em = [[0, 0, 0], [1, 0, 0], [0, 1, 0]] if triangle else [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    rec = [[-0.5, -0.5, 1.0], [-0.5, 1.5, 1.0], [1.5, 1.5, 1.0], [1.5, -0.5, 1.0]]  # facing down
    scene = Scene(
        [
            Surface(np.array(em, float), emission=np.ones(3), name="emitter"),
            Surface(np.array(rec, float), name="receiver"),
        ]
    )
    return Solver(scene, wj.SolverConfig(basis="M1", dtype="float64", visibility="none"))


def _leaf_polygon(h, n) -> np.ndarray:
    """The leaf's real support in 3D: f[V, 3]."""
    sup = h.support[int(n)]
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) if sup is None else np.asarray(sup.exterior.coords)[:-1]
    return h.origin[n] + st[:, :1] * h.u[n] + st[:, 1:] * h.v[n]


@pytest.mark.parametrize("triangle", [False, True])
def test_leaf_ratio_is_the_leaves_irradiance_over_the_nodes_float64(triangle, rng, x64):
    """float64: rho(x) = sum_i u_i F(x -> leaf_i) / (u_node F(x -> node)) per channel to LEAF_RATIO_*, with
    leaves holding different constants and the node their area-weighted mean (the pull)."""
    sv = _pair(triangle)
    h = sv.h
    root = int(h.roots[0])
    kids = h.split_regular(root)
    kids = kids[~h.empty[kids]]
    L0 = 1.0  # M1: the basis function is 1 / sqrt(area)
    u = rng.uniform(0.2, 2.0, (len(kids), 3))
    h.U[kids, 0] = u * np.sqrt(h.area[kids])[:, None] / L0
    polys = [_leaf_polygon(h, c) for c in kids]
    areas = np.array([0.5 * np.abs(np.cross(p[1:-1] - p[0], p[2:] - p[0]).sum(0)[2]) for p in polys])
    u_node = (areas[:, None] * u).sum(0) / areas.sum()
    h.U[root, 0] = u_node * np.sqrt(h.area[root]) / L0
    x = np.concatenate([rng.uniform(-0.5, 1.5, (12, 2)), np.full((12, 1), 1.0)], axis=1)
    x[:4, 2] = rng.uniform(0.5, 0.9, 4)  # some closer points (still >= 0.5 away)
    n_r = np.array([0.0, 0.0, -1.0])
    got = leaf_ratio(h, np.array([root]), x[None], n_r[None], np.array([[0.0, 0.0, 1.0]]))[0]
    F = np.stack([lambert_form_factor(x, n_r, p) for p in polys], axis=1)  # f[P, leaves]
    ref = (F @ u) / (F.sum(1, keepdims=True) * u_node)
    np.testing.assert_allclose(got[4:], ref[4:], rtol=LEAF_RATIO_FAR)
    np.testing.assert_allclose(got[:4], ref[:4], rtol=LEAF_RATIO_NEAR)
    assert np.abs(ref - 1).max() > 1e-2  # the leaves' light differs from the node's where the test looks


def test_leaf_ratio_of_leaf_emitters_is_one(x64):
    """A leaf emitter's own function is its light: rho = 1 exactly."""
    sv = _pair(False)
    h = sv.h
    x = np.array([[[0.3, 0.4, 1.0], [0.9, 0.1, 1.0]]])
    got = leaf_ratio(h, h.roots[:1], x, np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_array_equal(got, np.ones((1, 2, 3)))


def _occluded_pair(depth: int):
    """A unit triangle emitter (z = 0, facing up) split ``depth`` times, a strip at z = 0.45 across it and a
    receiver square at z = 1 (facing down) split twice; ray visibility, 16 samples. The leaves hold light
    rising across the triangle (different per channel), the root their area-weighted mean (M1's pull).
    Returns (solver, root, leaves, their light u f[N, 3], the root's u_node f[3])."""
    em = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    rec = [[-0.5, -0.5, 1.0], [-0.5, 1.5, 1.0], [1.5, 1.5, 1.0], [1.5, -0.5, 1.0]]
    occ = [[0.25, -1.0, 0.45], [0.25, 2.0, 0.45], [0.55, 2.0, 0.45], [0.55, -1.0, 0.45]]
    scene = Scene(
        [
            Surface(np.array(em, float), emission=np.ones(3), name="emitter"),
            Surface(np.array(rec, float), name="receiver"),
            Surface(np.array(occ, float), name="strip"),
        ]
    )
    sv = Solver(scene, wj.SolverConfig(basis="M1", dtype="float64", visibility="ray", samples=16))
    h = sv.h
    root = int(h.roots[0])
    leaves = np.array([root])
    for _ in range(depth):  # a loop over levels
        kids = np.concatenate([h.split_regular(int(n)) for n in leaves])
        leaves = kids[~h.empty[kids]]
    c = h.origin[leaves] + 0.5 * h.u[leaves] + 0.5 * h.v[leaves]
    u = np.stack([0.2 + 3 * c[:, 0], 0.2 + 3 * c[:, 1], np.ones(len(c))], axis=1)
    h.U[leaves, 0] = u * np.sqrt(h.area[leaves])[:, None]  # M1: the basis function is 1 / sqrt(area)
    areas = np.array([shapely.area(h.support[int(n)]) if h.support[int(n)] is not None else 1.0 for n in leaves])
    areas = areas * h.area[leaves]
    u_node = (areas[:, None] * u).sum(0) / areas.sum()
    h.U[root, 0] = u_node * np.sqrt(h.area[root])
    return sv, root, leaves, u, u_node


def _visible_irradiance(sv, leaves, u, x, xv, order: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Brute force, float64: sum over leaves of u_l int_leaf G(x, y) vis(xv, y) dA (order x order collapsed
    Gauss per triangle of each leaf's real support, a float64 segment test against the strip) and the same
    without vis: (E_vis, H_leaf) f[P, 3] at the points x f[P, 3] (rays from xv f[P, 3])."""
    h = sv.h
    ys, ws, us = [], [], []
    for n, un in zip(leaves, u, strict=True):
        sup = h.support[int(n)]
        st, w = triangle_rule(triangulate(sup if sup is not None else shapely.box(0, 0, 1, 1)), order)
        ys.append(h.origin[n] + st[:, :1] * h.u[n] + st[:, 1:] * h.v[n])
        ws.append(w * h.area[n])
        us.append(np.repeat(un[None], len(w), axis=0))
    y, w, uy = np.concatenate(ys), np.concatenate(ws), np.concatenate(us)
    occ = sv.tris[sv.tri_owner == 2].reshape(-1, 3, 3)
    v0, e1, e2 = occ[:, 0], occ[:, 1] - occ[:, 0], occ[:, 2] - occ[:, 0]
    E, H = np.zeros((len(x), 3)), np.zeros((len(x), 3))
    for p in range(len(x)):  # a loop over the test's points
        d = y - x[p]
        r2 = (d * d).sum(1)
        G = np.maximum(-d[:, 2], 0) ** 2 / (np.pi * r2 * r2) * w  # both planes horizontal, facing each other
        dd = y - xv[p]
        pp = np.cross(dd[:, None], e2[None])
        inv = 1.0 / (pp * e1[None]).sum(-1)
        tv = xv[p] - v0
        a = (tv[None] * pp).sum(-1) * inv
        q = np.cross(tv, e1)
        b = (dd[:, None] * q[None]).sum(-1) * inv
        t = (q[None] * e2[None]).sum(-1) * inv
        hit = ((a >= 0) & (b >= 0) & (a + b <= 1) & (t > 1e-9) & (t < 1 - 1e-9)).any(1)
        E[p], H[p] = (G * ~hit) @ uy, G @ uy
    return E, H


def test_leaf_strata_are_the_leaves_with_a_sample_inside_each(x64):
    """One stratum per leaf (its rule points one run), each sample one of its own points; below the leaf
    count the subtrees at a coarser cut, the rule's points and weights unchanged."""
    sv, root, leaves, _, _ = _occluded_pair(2)
    h = sv.h
    c, starts, stratum, y, w, _ = leaf_strata(h, root)
    assert len(c) == len(starts) == len(leaves)
    np.testing.assert_array_equal(stratum, np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(y)])))
    for s in range(len(c)):  # each sample is a point of its stratum
        assert np.min(np.linalg.norm(y[stratum == s] - c[s], axis=1)) == 0.0
    c4, starts4, stratum4, y4, w4, _ = leaf_strata(h, root, max_strata=4)
    assert len(c4) == len(h.children(root)[~h.empty[h.children(root)]])
    np.testing.assert_allclose(np.sort(w4), np.sort(w), rtol=0, atol=0)
    with pytest.raises(ValueError, match="max_strata"):
        leaf_strata(h, root, max_strata=0)


def test_leaf_sampled_visibility_against_the_brute_force_float64(x64):
    """float64 (the ray test float32 in each link's frame): the solver's V rho on the partly occluded links
    from the triangle emitter's root (``Solver._leaf_light``, the ray backend) times H_node = u_node F(x ->
    triangle) (Lambert) is the visible irradiance of the leaves' light, against ``_visible_irradiance``:
    |error| / H_leaf within LEAF_V_MAX at every point and LEAF_V_MEAN on average with the emitter split 4 times
    (136 leaves, one ray each), within LEAF_V_*_COARSE split twice (10 leaves), the finer mean at most half
    the coarser (the estimator converges with the leaves), and the backend's V (16 samples on the node's
    square) times rho at least LEAF_V_GAIN times worse on average at 136 leaves."""
    errs = {}
    for d in (2, 4):
        sv, root, leaves, u, u_node = _occluded_pair(d)
        h = sv.h
        r_idx = np.concatenate([h.split_regular(int(k)) for k in h.split_regular(int(h.roots[1]))])
        e_idx = np.full(len(r_idx), root)
        V = sv.query_visibility(e_idx, r_idx, 0)
        part = np.nonzero(np.any(V < 1, 1) & np.any(V > 0, 1))[0]
        assert len(part) >= 8  # the strip shades the receiver's middle
        got = sv._leaf_light(e_idx, r_idx, V, V)[part]
        x = sv._points(r_idx[part], np.concatenate([sv.st_q, sv.st_t]))
        xv = sv._vis_points(r_idx[part])
        n_r, n_e = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])
        old = V[part][..., None] * leaf_ratio(
            h, e_idx[part], x, np.tile(n_r, (len(part), 1)), np.tile(n_e, (len(part), 1))
        )
        tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
        err, err_old = [], []
        for li in range(len(part)):  # a loop over the test's links
            Hn = lambert_form_factor(x[li], n_r, tri)[:, None] * u_node
            E, H = _visible_irradiance(sv, leaves, u, x[li], xv[li])
            err.append(np.abs(got[li] * Hn - E) / H)
            err_old.append(np.abs(old[li] * Hn - E) / H)
        err, err_old = np.concatenate(err), np.concatenate(err_old)
        errs[d] = (err, err_old)
    (e2, _), (e4, e4_old) = errs[2], errs[4]
    assert e4.max() <= LEAF_V_MAX and e4.mean() <= LEAF_V_MEAN, (e4.max(), e4.mean())
    assert e2.max() <= LEAF_V_MAX_COARSE and e2.mean() <= LEAF_V_MEAN_COARSE, (e2.max(), e2.mean())
    assert e4.mean() <= 0.5 * e2.mean(), (e4.mean(), e2.mean())  # converges with the leaves
    assert e4_old.mean() >= LEAF_V_GAIN * e4.mean(), (e4_old.mean(), e4.mean())


@pytest.mark.slow  # three shots of the Cornell box with ray visibility, 64 samples: 5-10 min on a shared 2-core machine
def test_cornell_box_of_triangles_delivers_the_back_walls_shot_float64():
    """Triangle Cornell box, M1, float64, default eps and min_area, ray visibility with 64 samples per query:
    the first three shots (the light's two triangles, then the back wall's back_b, lit unevenly and shadowed by
    both blocks) each deliver their power within SHOT_DELIVERY_SHADOWED. The room is closed, so the Monte Carlo
    reference of each shot (wavjax.energy_occluded) lands all of it: the power shot is the reference. Measured
    0.010 %, 0.064 %, 0.26 % lost (V of the partly occluded links from inner nodes: a ray to every leaf-rule
    point, samples > solver.PER_POINT_SAMPLES); back_b lost 5.04 % before leaf_light (its partly occluded links
    from the wall's root carried the root's average light), 0.13 % with the 64-sample grid V x rho (closer on
    this shot by cancellation: per link that grid was further from a brute-force V). At the default 16 samples
    (one ray per leaf) back_b loses 0.31 %, not pinned here."""
    cfg = wj.SolverConfig(basis="M1", dtype="float64", max_shots=3, samples=64)
    with pytest.warns(ConvergenceWarning, match="max_shots"):
        sol = wj.solve(cornell_box(True), cfg)
    assert [s["shooter"] for s in sol.history] == ["light_a", "light_b", "back_b"]
    for s in sol.history:
        P, D = np.array(s["shot_power"]), np.array(s["delivered"])
        assert np.all(np.abs(P - D) <= SHOT_DELIVERY_SHADOWED * P), (s["shooter"], (P - D) / P)


def test_cornell_block_face_on_the_floor_sees_the_floor_up_to_its_diagonal_float64(x64):
    """The solver's leaf rays (``Solver._leaf_blocked``, float32 kernels) on the triangle Cornell box, floor_a's
    root onto the tall block's face triangle tall_4_b: from points on the diagonal tall_4_b shares with its
    coplanar sibling tall_4_a, and just above the floor, to floor_a points in front of the face (some hidden by
    the short block, some within 1e-3 of the tall block's base line). Every ray's answer is a float64 segment
    test's (t in (1e-9, 1 - 1e-9)) against every triangle but the floor's and the receiver's own; before, the
    sibling blocked rays from the diagonal (floor_a's shot lost 1 % of its power on these links)."""
    from wavjax.geometry import segments_hit

    scene = cornell_box(True)
    sv = Solver(scene, wj.SolverConfig(basis="M1", dtype="float64", visibility="ray"))
    e, r = scene.surface_index("floor_a"), scene.surface_index("tall_4_b")
    R, F = scene.surfaces[r].vertices, scene.surfaces[e].vertices  # R: (0, top far, bottom far)
    s = np.linspace(0.01, 0.99, 15)[:, None]
    x = np.concatenate([R[0] + s * (R[1] - R[0]), R[0] + s * (R[2] - R[0]) + [0.0, 1e-4, 0.0]])
    n = sv.normals[r]
    a, b = np.meshgrid(np.linspace(0.01, 0.99, 24), np.linspace(0.01, 0.99, 24), indexing="ij")
    keep = a + b < 1
    y = F[0] + a[keep][:, None] * (F[1] - F[0]) + b[keep][:, None] * (F[2] - F[0])
    base = R[2] - R[0]
    t = (y - R[0]) @ base / (base @ base)
    near = R[0] + np.clip(t, 0, 1)[:, None] * base + 1e-3 * n  # the base line's points 1 mm in front
    y = np.concatenate([y, near[::7]])
    y = y[(y - R[0]) @ n > 0]  # in front of the face
    root = lambda i: np.array([int(sv.h.roots[i])])  # noqa: E731
    got = sv._leaf_blocked(root(e), root(r), x[None], y)[0]
    occ = sv.tris[(sv.tri_owner != e) & (sv.tri_owner != r)]
    want = segments_hit(np.repeat(x, len(y), axis=0), np.tile(y, (len(x), 1)), occ, 1e-9).reshape(got.shape)
    assert 0.2 < want.mean() < 0.8  # the short block hides part of the floor
    np.testing.assert_array_equal(got, want)


def test_front_samples_move_a_straddling_stratums_sample_in_front_of_the_receiver():
    """Four strata of rule points on the floor z = 0, one link's receiver plane x = 0 (normal +x, so the front is
    x > 0): a stratum wholly in front and one wholly behind keep their samples; one straddling the plane with
    its sample behind gets its front point nearest the front part's centroid (area weighted); one straddling
    with its sample in front keeps it. A second link whose plane lies past every point keeps all four."""
    g = np.linspace(-1.0, 1.0, 5)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    offs = [(3.0, 0.0), (-3.0, 0.0), (-0.4, 5.0), (0.6, 10.0)]  # in front, behind, straddling x2
    y = np.concatenate([np.c_[grid + o, np.zeros(len(grid))] for o in offs])
    w = np.ones(len(y))
    w[2 * 25 : 3 * 25][grid[:, 0] > 0.9] = 3.0  # the straddling stratum's front part weighs more at x = 0.6
    starts = np.arange(4) * 25
    stratum = np.repeat(np.arange(4), 25)
    c = y[starts + 12]  # each stratum's centre point
    got = front_samples(c, starts, stratum, y, w, np.array([[0.0, 0, 0], [20.0, 0, 0]]), np.array([[1.0, 0, 0]] * 2))
    assert got.shape == (2, 4, 3)
    np.testing.assert_array_equal(got[0, [0, 1, 3]], c[[0, 1, 3]])
    np.testing.assert_array_equal(got[1], c)
    part = y[50:75]
    front = part[:, 0] > 0
    cen = (w[50:75][front, None] * part[front]).sum(0) / w[50:75][front].sum()
    want = part[front][np.argmin(np.sum((part[front] - cen) ** 2, axis=1))]
    assert got[0, 2, 0] > 0
    np.testing.assert_array_equal(got[0, 2], want)
