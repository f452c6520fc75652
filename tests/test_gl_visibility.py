"""GL (OSMesa) visibility backend against brute-force float64 ray casting (numpy Moller-Trumbore).

The GL backend rasterises in float32; the references are float64. Tolerances: 0.02 absolute per query against a
dense (128 x 128) reference of the visible area fraction; at most one sample (1 / m^2) per query against a
reference on the backend's own m x m grid of cell centres (a sample within float32 rounding of an occluder edge
may fall either way).
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

from wavjax import glcontext
from wavjax.visibility import gl as glvis

GL_SAMPLE_COUNT = tol("float64", "gl_sample_count")
GL_VS_RAY_GRAZING = tol("float64", "gl_vs_ray_grazing")


def mt_blocked(origins: np.ndarray, targets: np.ndarray, tris: np.ndarray, eps: float = glvis.RAY_EPS) -> np.ndarray:
    """Brute-force any-hit test, float64: does segment origins[i] -> targets[i] hit a triangle (t in (eps, 1-eps))?"""
    d = targets - origins
    hit = np.zeros(len(origins), dtype=bool)
    for a, b, c in tris:
        e1, e2 = b - a, c - a
        p = np.cross(d, e2)
        det = p @ e1
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = origins - a
            u = np.einsum("ij,ij->i", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("ij,ij->i", d, q) * inv
            t = (q @ e2) * inv
        hit |= (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > eps) & (t < 1 - eps)
    return hit


def grid(m: int) -> np.ndarray:
    x = (np.arange(m) + 0.5) / m
    s, t = np.meshgrid(x, x, indexing="ij")
    return np.stack([s.ravel(), t.ravel()], axis=1)


def reference_fraction(points, emitters, tris, st) -> np.ndarray:
    """Visible fraction of each emitter over the emitter samples st f[S, 2] (float64)."""
    out = np.empty(len(points))
    for i, (p, (o, u, v)) in enumerate(zip(points, emitters, strict=True)):
        y = o + st[:, :1] * u + st[:, 1:] * v
        out[i] = 1.0 - mt_blocked(np.broadcast_to(p, y.shape), y, tris).mean()
    return out


def random_scene(seed: int, n: int = 60, n_tris: int = 4):
    """Random emitter parallelograms facing random receiver points, triangles scattered between them."""
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(helper, normal)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    # Emitter: a skewed parallelogram; receivers lie on the front side of u x v.
    u = rng.uniform(0.5, 1.5) * e1 + rng.uniform(-0.3, 0.3) * e2
    v = rng.uniform(0.5, 1.5) * e2 + rng.uniform(-0.3, 0.3) * e1
    o = rng.normal(size=3)
    emitter = np.stack([o, u, v])
    front = np.cross(u, v)
    front /= np.linalg.norm(front)
    centre = o + 0.5 * (u + v)
    points = centre + rng.uniform(-1.5, 1.5, (n, 1)) * e1 + rng.uniform(-1.5, 1.5, (n, 1)) * e2
    points = points + rng.uniform(0.3, 2.0, (n, 1)) * front
    # Triangles between the receiver region and the emitter.
    c = centre + rng.uniform(-1, 1, (n_tris, 1)) * e1 + rng.uniform(-1, 1, (n_tris, 1)) * e2
    c = c + rng.uniform(0.1, 0.25, (n_tris, 1)) * front
    # Roughly parallel to the emitter (so they cast sizeable shadows), tilted a little.
    w = rng.normal(scale=0.5, size=(n_tris, 3, 2))
    tris = c[:, None, :] + w[..., :1] * e1 + w[..., 1:] * e2 + rng.normal(scale=0.05, size=(n_tris, 3, 1)) * front
    return points, np.broadcast_to(emitter, (n, 3, 3)).copy(), tris


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_area_fraction_matches_dense_reference(seed):
    """float32 GL, 32 x 32 samples, against a float64 128 x 128 reference: 0.02 absolute per query."""
    points, emitters, tris = random_scene(seed)
    got = glvis.area_fraction(points, emitters, tris, samples=1024)
    ref = reference_fraction(points, emitters, tris, grid(128))
    assert got.dtype == np.float64 and got.shape == (len(points),)
    assert np.abs(got - ref).max() <= 0.02
    assert 0.05 < ref.mean() < 0.98  # the scenes do cast shadows on some queries


@pytest.mark.parametrize("samples, m", [(16, 4), (60, 8), (1024, 32)])
def test_area_fraction_is_its_grid_of_cell_centres(samples, m):
    """Each tile pixel is the emitter point ((a + 1/2)/m, (b + 1/2)/m): same-grid float64 reference, 1 sample."""
    points, emitters, tris = random_scene(7, n=40)
    got = glvis.area_fraction(points, emitters, tris, samples=samples)
    ref = reference_fraction(points, emitters, tris, grid(m))
    assert np.abs(got - ref).max() <= 1.0 / m**2 + 1e-12
    assert np.mean(got != ref) <= 0.1


def test_area_fraction_agrees_with_ray_backend():
    ray = pytest.importorskip("wavjax.visibility.ray")
    points, emitters, tris = random_scene(3, n=50)
    got = glvis.area_fraction(points, emitters, tris, samples=64)
    other = ray.area_fraction(points, emitters, tris, samples=64)
    assert np.abs(got - other).max() <= 1.0 / 64 + 1e-12


def test_area_fraction_half_plane_closed_form_and_close_points():
    """Unit emitter on z = 1 facing down, occluder half plane x < 0.3 at height z: blocked columns known exactly.

    From p the edge x = x_e at height z projects onto the emitter plane at x0 + (x_e - x0) / t_z, with t_z the
    segment parameter of height z. Points very close to the emitter (h = 1e-3) exercise a nearly hemispherical
    view that a finite-FOV camera could not cover.
    """
    m = 32
    emitter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # u x v = -z
    x_e = 0.3
    cases = []
    for x0, h, z in [(0.5, 1.0, 0.5), (0.4, 1.0, 0.8), (0.5, 1e-3, 0.9995), (0.2, 1e-3, 0.9999)]:
        p = np.array([x0, 0.5, 1.0 - h])
        big = 50.0
        tri = np.array([[x_e, -big, z], [x_e, big, z], [x_e - big, 0.5, z]])
        tz = (z - p[2]) / (1.0 - p[2])
        x_proj = x0 + (x_e - x0) / tz
        blocked_cols = np.sum((np.arange(m) + 0.5) / m < x_proj)  # emitter s runs along v = +x
        cases.append((p, tri, 1.0 - blocked_cols / m))
    for p, tri, expect in cases:
        got = glvis.area_fraction(p[None], emitter[None], tri[None], samples=m * m)
        assert got[0] == pytest.approx(expect, abs=GL_SAMPLE_COUNT)


def test_area_fraction_degenerate_positions_do_not_crash():
    emitter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    tri = np.array([[[0.2, 0.2, 1.5], [0.8, 0.2, 1.5], [0.5, 0.8, 1.5]]])
    points = np.array([[0.5, 0.5, 2.0], [3.0, 0.5, 1.0], [0.5, 0.5, 1.0]])  # behind, in the plane, on the emitter
    got = glvis.area_fraction(points, np.broadcast_to(emitter, (3, 3, 3)), tri, samples=256)
    ref = reference_fraction(points[:1], emitter[None], tri, grid(16))
    # from behind: the same geometric segment test
    assert got[0] == pytest.approx(ref[0], abs=tol("float32", "gl_one_sample_of_256"))
    assert got[0] < 0.9
    assert np.all(got[1:] == 1.0)


def test_area_fraction_chunks_over_several_draws():
    """m = 256 tiles: 16 x 16 per 4096^2 framebuffer, so 300 queries take two draws; chunks must not interact.

    A query's tile position changes the float32 rounding of its window coordinates, so a sample lying on an
    occluder edge may flip: at most 4 of the 65536 samples per query.
    """
    points, emitters, tris = random_scene(5, n=300, n_tris=3)
    got = glvis.area_fraction(points, emitters, tris, samples=256 * 256)
    parts = np.concatenate(
        [glvis.area_fraction(points[a:b], emitters[a:b], tris, samples=256 * 256) for a, b in ((0, 100), (100, 300))]
    )
    assert np.abs(got - parts).max() <= 4.0 / 256**2
    ref = reference_fraction(points[::10], emitters[::10], tris, grid(64))
    assert np.abs(got[::10] - ref).max() <= 0.02


def test_area_fraction_trivial_inputs():
    emitter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    assert glvis.area_fraction(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((1, 3, 3))).shape == (0,)
    np.testing.assert_array_equal(glvis.area_fraction(np.zeros((2, 3)), np.stack([emitter] * 2), []), [1.0, 1.0])


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(points=np.zeros((2, 2))), "points"),
        (dict(emitters=np.zeros((3, 3, 3))), "emitters has 3 rows"),
        (dict(points=np.array([[0, 0, np.nan], [0, 0, 0]])), r"points\[0\]"),
        (dict(emitters=np.zeros((2, 3, 3))), r"emitters\[0\] is degenerate"),
        (dict(occluders=np.zeros((1, 4, 3))), "occluders"),
        (dict(samples=0), "samples"),
    ],
)
def test_area_fraction_bad_input_names_the_culprit(kwargs, word):
    emitter = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    args = dict(points=np.zeros((2, 3)), emitters=np.stack([emitter] * 2), occluders=np.zeros((1, 3, 3)), samples=16)
    args.update(kwargs)
    samples = args.pop("samples")
    with pytest.raises(ValueError, match=word):
        glvis.area_fraction(**args, samples=samples)


def test_point_fraction_clear_cases():
    light = np.array([0.0, 0.0, 2.0])
    occ = np.array([[[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.0, 0.5, 1.0]]])
    points = np.array([[0.0, 0.0, 0.0], [0.0, -0.1, 0.0], [3.0, 3.0, 0.0], [-4.0, 1.0, 0.0], [0.0, 0.0, 1.5]])
    got = glvis.point_fraction(points, light, occ)
    np.testing.assert_array_equal(got, [0.0, 0.0, 1.0, 1.0, 1.0])  # the last point is between occluder and light


@pytest.mark.parametrize("seed", [0, 1])
def test_point_fraction_matches_exact_segments(seed):
    """Random triangles around a light in all directions (every cube face), 4000 points: equal to float64 MT."""
    rng = np.random.default_rng(seed)
    light = rng.normal(size=3)
    centres = light + rng.normal(size=(60, 3)) * 1.5
    tris = centres[:, None, :] + rng.normal(scale=0.3, size=(60, 3, 3))
    points = light + rng.normal(size=(4000, 3)) * 3.0
    got = glvis.point_fraction(points, light, tris, resolution=256)
    ref = 1.0 - mt_blocked(points, np.broadcast_to(light, points.shape), tris)
    assert 0.05 < ref.mean() < 0.95
    # Exact: ambiguous shadow-map neighbourhoods are re-tested in float64 (no texel-thin occluders here).
    np.testing.assert_array_equal(got, ref)
    ray = pytest.importorskip("wavjax.visibility.ray")
    other = ray.point_fraction(points, light, tris)  # float32 JAX: may differ on a grazing segment
    assert np.mean(got != other) <= GL_VS_RAY_GRAZING


def test_point_fraction_bad_input():
    with pytest.raises(ValueError, match="light"):
        glvis.point_fraction(np.zeros((1, 3)), [0.0, 1.0], np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match="resolution"):
        glvis.point_fraction(np.zeros((1, 3)), [0.0, 1.0, 2.0], np.ones((1, 3, 3)), resolution=3)


def test_missing_osmesa_names_the_debian_package(monkeypatch):
    def no_osmesa():
        raise ImportError("libOSMesa.so.8: cannot open shared object file")

    monkeypatch.setattr(glcontext, "_import_osmesa", no_osmesa)
    monkeypatch.setattr(glcontext, "_CONTEXT", None)
    with pytest.raises(glvis.GLUnavailableError, match="libosmesa6") as info:
        glvis.gl_context()
    assert "PYOPENGL_PLATFORM=osmesa" in str(info.value) and "libOSMesa.so.8" in str(info.value)
    monkeypatch.setenv("PYOPENGL_PLATFORM", "egl")
    with pytest.raises(glvis.GLUnavailableError, match="'egl'"):
        glvis.area_fraction(np.zeros((1, 3)), [[[0, 0, 1.0], [0, 1.0, 0], [1.0, 0, 0]]], np.ones((1, 3, 3)))


def test_context_is_a_singleton():
    assert glvis.gl_context() is glvis.gl_context()
    assert glvis.gl_context().version.startswith(("3.3", "4."))
