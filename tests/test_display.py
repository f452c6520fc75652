"""Display: fragment-shader rendering vs numpy ray casting of the PatchSet, Gouraud M1, wireframe, camera, PNG.

Renders are float32 (GL); references are float64 numpy. Tolerance: 1e-4 relative per pixel and channel (radiosity
kept positive so that relative error is meaningful), compared away from patch edges (the 3x3 neighbourhood of the
pixel sees the same patch), where a pixel centre cannot fall on either side of an edge.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import tol
from PIL import Image

import wavjax as wj
from wavjax.basis import BASES
from wavjax.display import PatchSet, triangulate
from wavjax.display.camera import Camera
from wavjax.display.gl import count_wire_edges, render_patches, wire_edges
from wavjax.display.gouraud import interpolate, vertex_values
from wavjax.display.png import auto_exposure, tone_map, write_png

ARITH = tol("float64", "arith")
CONTINUITY_ACROSS_EDGE = tol("float64", "continuity_across_edge")
GEOMETRY = tol("float64", "geometry")
RENDER_CENTRE_PIXEL = tol("float64", "render_centre_pixel")


RTOL = 1e-4


def trace(patches: PatchSet, camera: Camera, width: int, height: int):
    """Nearest patch hit through each pixel centre: (patch id i[H, W] (-1 = miss), st f[H, W, 2], front b[H, W])."""
    d = camera.ray_directions(width, height).reshape(-1, 3)
    c = camera.position
    best = np.full(len(d), np.inf)
    pid = np.full(len(d), -1)
    st = np.zeros((len(d), 2))
    for p in range(len(patches)):
        o, u, v = patches.origin[p], patches.u[p], patches.v[p]
        n = np.cross(u, v)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((o - c) @ n) / (d @ n)
        x = c + t[:, None] * d - o
        g = np.array([[u @ u, u @ v], [u @ v, v @ v]])
        q = np.linalg.solve(g, np.stack([x @ u, x @ v])).T
        poly = shapely.Polygon(patches.support(p))
        inside = shapely.contains_xy(poly, q[:, 0], q[:, 1])
        hit = (t > 0) & inside & (t < best)
        best[hit], pid[hit], st[hit] = t[hit], p, q[hit]
    front = np.zeros(len(d), dtype=bool)
    has = pid >= 0
    normals = np.cross(patches.u, patches.v)
    front[has] = np.einsum("ij,ij->i", d[has], normals[pid[has]]) < 0
    return pid.reshape(height, width), st.reshape(height, width, 2), front.reshape(height, width)


def interior(pid: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood sees the same patch (a hit): b[H, W]."""
    h, w = pid.shape
    ok = np.zeros_like(pid, dtype=bool)
    core = pid[1:-1, 1:-1]
    same = np.ones_like(core, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            same &= pid[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx] == core
    ok[1:-1, 1:-1] = same & (core >= 0)
    return ok


def random_coeffs(rng, P: int, k: int) -> np.ndarray:
    """Random Legendre coefficients with a dominant constant term, so that B > 0 everywhere."""
    c = rng.uniform(-1.0, 1.0, (P, k * k, 3))
    c[:, 0, :] = rng.uniform(30.0, 40.0, (P, 3))
    return c


def square_patches(rects, order, coeffs, surface_id=None, polygons=None, z=0.0):
    """Axis-aligned patches [x0, x1] x [y0, y1] on the plane z, facing +z."""
    rects = np.asarray(rects, dtype=np.float64)
    P = len(rects)
    origin = np.stack([rects[:, 0], rects[:, 2], np.full(P, z)], axis=1)
    u = np.stack([rects[:, 1] - rects[:, 0], np.zeros(P), np.zeros(P)], axis=1)
    v = np.stack([np.zeros(P), rects[:, 3] - rects[:, 2], np.zeros(P)], axis=1)
    sid = np.zeros(P, dtype=int) if surface_id is None else np.asarray(surface_id)
    return PatchSet(origin, u, v, polygons or [None] * P, coeffs, order, sid)


def quadtree(depth_of_child0: bool):
    """Unit square split 2x2; optionally child 0 ([0, .5]^2) split again: 4 or 7 leaf rectangles."""
    rects = [(0.5, 1, 0, 0.5), (0, 0.5, 0.5, 1), (0.5, 1, 0.5, 1)]
    if depth_of_child0:
        rects += [(0, 0.25, 0, 0.25), (0.25, 0.5, 0, 0.25), (0, 0.25, 0.25, 0.5), (0.25, 0.5, 0.25, 0.5)]
    else:
        rects += [(0, 0.5, 0, 0.5)]
    return rects


def mixed_scene(order: int, seed: int = 0) -> PatchSet:
    """A floor of four patches, a tilted wall, a triangle on its parallelogram and a non-convex sub-patch."""
    rng = np.random.default_rng(seed)
    origin = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0], [2.1, 0.0, 0.0], [0.2, 0.2, 1.0]]
    u = [[1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0.0], [2, 0, 0], [0, 1.6, 0], [0.8, 0, 0]]
    v = [[0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 0.3, 1.2], [0.0, 0.2, 1.0], [0.3, 0.6, 0]]
    polygons = [None, None, None, [[0, 0], [1, 0], [0, 1]], None, [[0, 0], [1, 0], [1, 1], [0.5, 0.3], [0, 1]], None]
    P = len(origin)
    return PatchSet(np.array(origin, float), np.array(u, float), np.array(v, float), polygons,
                    random_coeffs(rng, P, order), order, np.arange(P))  # fmt: skip


CAMERA = Camera(position=(1.0, -1.4, 1.9), look_at=(1.05, 1.1, 0.3), up=(0, 0, 1), fov=60.0)


@pytest.mark.parametrize("order", sorted(BASES.values()))
def test_render_equals_patch_evaluation_under_each_pixel(order):
    """Every registered basis: the generated GLSL L() against numpy's legendre_2d, pixel by pixel."""
    patches = mixed_scene(order)
    W, H = 120, 90
    background = (0.25, 0.5, 0.75)
    img = render_patches(patches, CAMERA, W, H, background=background)
    assert img.dtype == np.float32 and img.shape == (H, W, 3)
    pid, st, front = trace(patches, CAMERA, W, H)
    ok = interior(pid)
    assert ok.sum() > 0.2 * W * H
    ref = patches.evaluate(np.where(pid >= 0, pid, 0), st)
    ref[~front] = 0.0  # the back side is black
    err = np.abs(img - ref)
    sel = ok & front
    assert np.all(err[sel] <= RTOL * np.abs(ref[sel]))
    assert np.all(img[ok & ~front] == 0.0)  # the wall (patch 5) is seen from behind
    assert (ok & ~front).sum() > 20
    miss = interior(np.where(pid == -1, 0, -1))  # the 3x3 neighbourhood hits nothing: background, exactly
    assert miss.sum() > 0.2 * W * H
    np.testing.assert_array_equal(img[miss], np.broadcast_to(np.float32(background), img[miss].shape))


def test_m3_patch_with_random_coefficients_renders_exactly():
    """One M3 patch seen obliquely, over a third of a 64x64 image: every interior pixel is the biquadratic."""
    rng = np.random.default_rng(42)
    coeffs = rng.uniform(-3.0, 3.0, (1, 9, 3))
    coeffs[0, 0] = [50.0, 60.0, 70.0]
    patches = PatchSet(np.array([[-1.0, -1.0, 0.0]]), np.array([[2.0, 0.3, 0.0]]), np.array([[-0.2, 2.0, 0.1]]),
                       [None], coeffs, 3, np.zeros(1, int))  # fmt: skip
    cam = Camera(position=(0.3, -1.2, 1.5), look_at=(0.0, 0.1, 0.0), fov=70.0)
    img = render_patches(patches, cam, 64, 64)
    pid, st, front = trace(patches, cam, 64, 64)
    ok = interior(pid)
    assert ok.sum() > 0.35 * 64 * 64 and front[ok].all()
    ref = patches.evaluate(np.zeros(pid.shape, int), st)
    assert np.all(np.abs(img[ok] - ref[ok]) <= RTOL * np.abs(ref[ok]))
    # The picture really varies quadratically: not just the mean.
    assert np.ptp(ref[ok][:, 0]) > 5.0


def test_gouraud_vertex_values_and_continuity_with_t_vertices():
    """M1 quadtree with T-vertices: the Gouraud function agrees from both sides of every leaf boundary."""
    rng = np.random.default_rng(3)
    rects = quadtree(True)
    patches = square_patches(rects, 1, rng.uniform(1.0, 5.0, (len(rects), 1, 3)))
    values = vertex_values(patches)
    const = patches.coeffs[:, 0, :]
    # Corner (0.5, 0.5) is shared by leaves 0, 1, 2 and 6 (child 0's top-right grandchild): their mean.
    np.testing.assert_allclose(values[0][3], const[[0, 1, 2, 6]].mean(axis=0), rtol=ARITH)
    # T-vertex (0.25, 0.5) on leaf 1's bottom edge samples that edge: the mean of its ends' values.
    # Corners run (0,0), (1,0), (1,1), (0,1): (.25, .5) is corner 2 of leaf 5 = [0, .25] x [.25, .5], and leaf 1 =
    # [0, .5] x [.5, 1] has it inside its bottom edge from corner 0 = (0, .5) to corner 1 = (.5, .5).
    np.testing.assert_allclose(values[5][2], 0.5 * (values[1][0] + values[1][1]), rtol=ARITH)
    np.testing.assert_allclose(values[6][3], values[5][2], rtol=ARITH)

    def leaf_value(x, y):
        for p, (x0, x1, y0, y1) in enumerate(rects):
            if x0 <= x <= x1 and y0 <= y <= y1:
                return interpolate(patches, values, p, [[(x - x0) / (x1 - x0), (y - y0) / (y1 - y0)]])[0]
        raise AssertionError((x, y))

    d = 1e-9
    for a in np.linspace(0.0, 1.0, 41):
        for line in (0.25, 0.5):
            if line == 0.25 and a > 0.5:
                continue
            np.testing.assert_allclose(leaf_value(line - d, a), leaf_value(line + d, a), atol=CONTINUITY_ACROSS_EDGE)
            np.testing.assert_allclose(leaf_value(a, line - d), leaf_value(a, line + d), atol=CONTINUITY_ACROSS_EDGE)


def test_gouraud_render_is_continuous_across_a_shared_edge():
    """Two M1 patches (B = 1 and 3): the render equals the continuous Gouraud function on every pixel, edge
    pixels included, while the plain M1 render jumps by 2 there."""
    patches = square_patches([(0, 1, 0, 1), (1, 2, 0, 1)], 1, np.array([[[1.0, 1, 1]], [[3.0, 3, 3]]]))
    cam = Camera(position=(1.0, 0.5, 2.0), look_at=(1.0, 0.5, 0.0), up=(0, 1, 0), fov=40.0)
    W, H = 96, 64
    img = render_patches(patches, cam, W, H, gouraud=True)
    pid, st, _ = trace(patches, cam, W, H)
    values = vertex_values(patches)
    for p in (0, 1):
        np.testing.assert_allclose(values[p][[1, 2] if p == 0 else [0, 3]], 2.0, rtol=ARITH)  # shared edge x = 1
    hit = interior(np.where(pid >= 0, 0, -1))  # away from the outer silhouette only
    ref = np.zeros((H, W, 3))
    for p in (0, 1):
        m = hit & (pid == p)
        ref[m] = interpolate(patches, values, p, st[m])
    assert np.all(np.abs(img[hit] - ref[hit]) <= RTOL * ref[hit])
    row = img[H // 2, :, 0]
    steps = np.abs(np.diff(row[hit[H // 2]]))
    assert steps.max() < 0.1  # continuous: no jump of 2 anywhere along the row
    plain = render_patches(patches, cam, W, H)[H // 2, :, 0]
    assert np.abs(np.diff(plain[hit[H // 2]])).max() == pytest.approx(2.0)


def test_gouraud_only_for_order_1():
    patches = square_patches([(0, 1, 0, 1)], 2, np.ones((1, 4, 3)))
    with pytest.raises(ValueError, match="order 1"):
        render_patches(patches, CAMERA, 16, 16, gouraud=True)
    with pytest.raises(ValueError, match="M1"):
        vertex_values(patches)


@pytest.mark.parametrize("split_again, edges", [(False, 12), (True, 22)])
def test_wireframe_draws_each_patch_edge_once(split_again, edges):
    """2x2 split: 4 x 4 sides - 4 shared = 12. Child 0 split again: 12 small + 10 large (two T-edges stay whole)."""
    rects = quadtree(split_again)
    patches = square_patches(rects, 1, np.full((len(rects), 1, 3), 2.0))
    assert count_wire_edges(patches) == edges
    assert wire_edges(patches).shape == (edges, 2, 3)
    cam = Camera(position=(0.5, 0.5, 1.5), look_at=(0.5, 0.5, 0.0), up=(0, 1, 0), fov=45.0)
    W = H = 101
    img = render_patches(patches, cam, W, H, wireframe=True, wire_color=(1.0, 0.0, 1.0))
    wire = np.all(img == np.float32([1.0, 0.0, 1.0]), axis=-1)
    shade = np.all(img == np.float32(2.0), axis=-1)
    # Where the lines x = 0.5 and y = 0.5 project (the image centre column / row): wire along the square's span.
    d = cam.ray_directions(W, H)
    x = cam.position[0] + d[..., 0] * (-cam.position[2] / d[..., 2])
    inside_cols = np.nonzero(np.abs(x[H // 2] - 0.5) < 0.45)[0]
    centre = np.argmin(np.abs(x[H // 2] - 0.5))
    assert wire[inside_cols, centre].mean() > 0.95 and wire[centre, inside_cols].mean() > 0.95
    quarter = np.argmin(np.abs(x[H // 2] - 0.25))  # x = 0.25 exists only in the split child (bottom half: y < .5)
    lower = inside_cols[inside_cols > H // 2 + 2]  # image rows below the centre are y < 0.5
    upper = inside_cols[inside_cols < H // 2 - 2]
    assert wire[lower, quarter].mean() > 0.9 if split_again else not wire[lower, quarter].any()
    assert not wire[upper, quarter].any()
    assert shade.sum() > 0.6 * W * H and wire.sum() < 0.2 * W * H
    plain = render_patches(patches, cam, W, H)
    assert not np.any(np.all(plain == np.float32([1.0, 0.0, 1.0]), axis=-1))


def test_triangulate_nonconvex_polygon_covers_its_area():
    poly = np.array([[0, 0], [1, 0], [1, 1], [0.5, 0.3], [0, 1.0]])
    tris = triangulate(poly)
    a, b, c = poly[tris[:, 0]], poly[tris[:, 1]], poly[tris[:, 2]]
    areas = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    assert tris.shape == (3, 3) and np.all(areas > 0)
    assert areas.sum() == pytest.approx(shapely.Polygon(poly).area, rel=GEOMETRY)


def test_missing_osmesa_gives_the_promised_error(monkeypatch):
    from wavjax import glcontext

    def no_osmesa():
        raise ImportError("libOSMesa.so.8: cannot open shared object file")

    monkeypatch.setattr(glcontext, "_import_osmesa", no_osmesa)
    monkeypatch.setattr(glcontext, "_CONTEXT", None)
    patches = square_patches([(0, 1, 0, 1)], 1, np.ones((1, 1, 3)))
    with pytest.raises(glcontext.GLUnavailableError, match="libosmesa6.*PYOPENGL_PLATFORM=osmesa"):
        render_patches(patches, CAMERA, 8, 8)


def test_render_validates_arguments():
    patches = square_patches([(0, 1, 0, 1)], 1, np.ones((1, 1, 3)))
    with pytest.raises(ValueError, match="width"):
        render_patches(patches, CAMERA, 0, 8)
    with pytest.raises(ValueError, match="background"):
        render_patches(patches, CAMERA, 8, 8, background=(1, 2))
    with pytest.raises(ValueError, match="camera"):
        render_patches(patches, None, 8, 8)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(order=9), "order"),
        (dict(coeffs=np.ones((1, 4, 3))), "coeffs"),
        (dict(polygons=[[[0, 0], [1, 0]]]), r"polygons\[0\]"),
        (dict(v=np.array([[2.0, 0, 0]])), "degenerate"),
        (dict(surface_id=np.array([0.5])), "surface_id"),
    ],
)
def test_patchset_validation_names_the_field(kwargs, word):
    args = dict(origin=np.zeros((1, 3)), u=np.array([[1.0, 0, 0]]), v=np.array([[0, 1.0, 0]]), polygons=[None],
                coeffs=np.ones((1, 1, 3)), order=1, surface_id=np.zeros(1, int))  # fmt: skip
    args.update(kwargs)
    with pytest.raises(ValueError, match=word):
        PatchSet(**args)


def test_camera_matrices_and_rays():
    """float64: look_at maps to the image centre on the -z axis; the corner ray matches the vertical fov."""
    cam = Camera(position=(1.0, 2.0, 3.0), look_at=(4.0, 6.0, 3.0), up=(0, 0, 1), fov=60.0)
    view = cam.view_matrix()
    eye = view @ np.array([4.0, 6.0, 3.0, 1.0])
    np.testing.assert_allclose(eye, [0, 0, -5.0, 1], atol=GEOMETRY)
    clip = cam.projection_matrix(2.0, 0.1, 100.0) @ view @ np.array([4.0, 6.0, 3.0 + 5 * np.tan(np.pi / 6), 1.0])
    np.testing.assert_allclose(clip[:2] / clip[3], [0.0, 1.0], atol=GEOMETRY)  # top of the image at fov / 2
    d = cam.ray_directions(4, 2)
    assert d.shape == (2, 4, 3) and np.allclose(np.linalg.norm(d, axis=-1), 1.0)
    assert d[0, 0, 2] > 0 > d[1, 0, 2]  # row 0 is the top


def test_camera_from_dict_rejects_unknown_and_bad_keys():
    cam = Camera.from_dict({"position": [0, -3, 1], "look_at": [0, 0, 0], "fov": 40})
    assert cam.fov == 40.0 and np.array_equal(cam.up, [0, 0, 1])
    with pytest.raises(ValueError, match="'lookat'"):
        Camera.from_dict({"position": [0, -3, 1], "lookat": [0, 0, 0]})
    with pytest.raises(ValueError, match="look_at"):
        Camera.from_dict({"position": [0, -3, 1]})
    with pytest.raises(ValueError, match="fov"):
        Camera((0, 0, 1), (0, 0, 0), up=(0, 1, 0), fov=180.0)
    with pytest.raises(ValueError, match="up"):
        Camera((0, 0, 1), (0, 0, 0), up=(0, 0, 2))
    with pytest.raises(ValueError, match="position"):
        Camera((0, 0), (0, 0, 0))


def test_png_exposure_gamma_and_roundtrip(tmp_path):
    """Automatic exposure maps the 99th luminance percentile to 0.9 -> sRGB 0.9 = 243/255."""
    img = np.zeros((10, 20, 3))
    img[:, :, :] = np.linspace(0.0, 100.0, 200).reshape(10, 20)[..., None]
    p99 = np.percentile(img[..., 0], 99.0)
    assert auto_exposure(img) == pytest.approx(0.9 / p99, rel=ARITH)
    out = write_png(tmp_path / "x.png", img)
    with Image.open(out) as im:
        back = np.asarray(im)
    assert back.dtype == np.uint8 and back.shape == (10, 20, 3)
    np.testing.assert_array_equal(back, tone_map(img))
    grey = np.full((1, 1, 3), 0.9 / auto_exposure(img))
    assert tone_map(grey, auto_exposure(img))[0, 0, 0] == 243
    assert tone_map(np.full((1, 1, 3), 0.5), exposure=1.0)[0, 0, 0] == round((1.055 * 0.5 ** (1 / 2.4) - 0.055) * 255)
    assert tone_map(np.zeros((2, 2, 3)))[0, 0, 0] == 0
    with pytest.raises(ValueError, match="NaN"):
        write_png(tmp_path / "y.png", np.full((2, 2, 3), np.nan))
    with pytest.raises(ValueError, match=r"\.png"):
        write_png(tmp_path / "y.jpg", img)
    with pytest.raises(ValueError, match="exposure"):
        tone_map(img, exposure=-1.0)


@pytest.mark.parametrize("wireframe", [False, True])
def test_surfaces_30_micrometres_apart_do_not_z_fight(wireframe):
    """A lit floor 30 um above a black 50 m^2 foundation (the Cabin's wood floor and concrete), seen from 5 m
    with the scene 50 m deep: every floor pixel shows the floor (float32 depth; the projective depth of
    earlier versions resolved ~1 mm at 5 m and drew stripes of the foundation)."""
    big = np.array([[-25.0, -25.0, -3e-5]]), np.array([[50.0, 0.0, 0.0]]), np.array([[0.0, 50.0, 0.0]])
    floor = np.array([[-2.0, -2.0, 0.0]]), np.array([[4.0, 0.0, 0.0]]), np.array([[0.0, 4.0, 0.0]])
    coeffs = np.zeros((2, 1, 3))
    coeffs[0, 0], coeffs[1, 0] = [5.0, 5.0, 5.0], [1.0, 2.0, 3.0]
    patches = PatchSet(*(np.concatenate([a, b]) for a, b in zip(big, floor, strict=True)), [None, None], coeffs, 1,
                       np.array([0, 1]))  # fmt: skip
    cam = Camera(position=(0.0, -4.0, 3.0), look_at=(0.0, 0.0, 0.0), fov=40.0)
    img = render_patches(patches, cam, 96, 72, wireframe=wireframe)
    pid, _, _ = trace(PatchSet(*floor, [None], coeffs[1:], 1, np.zeros(1, int)), cam, 96, 72)
    on_floor = interior(pid)
    assert on_floor.sum() > 0.2 * 96 * 72
    assert not np.any(np.all(img[on_floor] == 5.0, axis=-1))  # no foundation pixel shows through
    if wireframe:  # the floor's outline (black) covers some border pixels that interior() keeps
        on_floor &= ~np.all(img == 0.0, axis=-1)
        assert on_floor.sum() > 0.15 * 96 * 72
    np.testing.assert_array_equal(img[on_floor], np.broadcast_to(np.float32([1.0, 2.0, 3.0]), img[on_floor].shape))


def test_wire_lines_stay_unbroken_on_an_oblique_floor():
    """A 16 x 16 grid of patches on a 4 m floor, seen as in Figure 5 (float32 target): every sample of every
    interior grid line, projected into the image, has a wire pixel within one pixel. A fill pushed back by a
    fixed fraction of its depth (less than its depth change across a pixel) broke 1.2 % of them into gaps."""
    n, h = 16, 0.25
    origin = np.array([[i * h, j * h, 0.0] for i in range(n) for j in range(n)])
    patches = PatchSet(origin, np.tile([h, 0.0, 0.0], (n * n, 1)), np.tile([0.0, h, 0.0], (n * n, 1)),
                       [None] * (n * n), np.ones((n * n, 1, 3)), 1, np.zeros(n * n, int))  # fmt: skip
    cam = Camera(position=(6.0, -2.0, 4.0), look_at=(2.0, 2.0, 0.4), fov=45.0)
    W, H = 400, 300
    wire = np.all(render_patches(patches, cam, W, H, wireframe=True) == 0.0, axis=-1)
    clip = cam.projection_matrix(W / H, 0.1, 100.0) @ cam.view_matrix()
    t = np.linspace(0.05, 3.95, 200)
    missed = total = 0
    for k in range(1, n):
        for pts in (np.stack([np.full_like(t, k * h), t, 0 * t], 1), np.stack([t, np.full_like(t, k * h), 0 * t], 1)):
            c = (clip @ np.c_[pts, np.ones(len(t))].T).T
            px = np.round((c[:, 0] / c[:, 3] + 1) / 2 * W - 0.5).astype(int)
            py = np.round((1 - c[:, 1] / c[:, 3]) / 2 * H - 0.5).astype(int)
            for x, y in zip(px, py, strict=True):
                if 1 <= x < W - 1 and 1 <= y < H - 1:
                    total += 1
                    missed += not wire[y - 1 : y + 2, x - 1 : x + 2].any()
    assert total > 5000 and missed == 0, (missed, total)


def test_render_is_radiosity_not_radiance_and_the_png_says_so(tmp_path):
    """float64 solve, float32 render: the centre pixel of a plane under a point light is B (W/m^2), not B / pi;
    the PNG's text chunks name the quantity and the exposure."""
    from wavjax.display.png import QUANTITY
    from wavjax.scenes import open_plane_point

    scene = open_plane_point(intensity=10.0, height=1.0, size=4.0, rho=0.5)
    sol = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-3, dtype="float64", visibility="none"))
    surf = scene.surfaces[0]
    centre = surf.vertices.mean(axis=0)
    cam = {"position": (centre + [0, 0, 3]).tolist(), "look_at": centre.tolist(), "up": [0, 1, 0], "fov": 30.0}
    img = wj.render(sol, cam, 33, 33)
    B = sol.radiosity(centre[None], surf.name)[0]
    np.testing.assert_allclose(img[16, 16], B, rtol=RENDER_CENTRE_PIXEL)
    out = write_png(tmp_path / "b.png", img, exposure=0.5)
    with Image.open(out) as im:
        assert im.text["Quantity"] == QUANTITY and "radiosity B in W/m^2" in QUANTITY
        assert float(im.text["Exposure"]) == 0.5
    with Image.open(write_png(tmp_path / "auto.png", img)) as im:
        assert float(im.text["Exposure"]) == pytest.approx(auto_exposure(img), rel=ARITH)


def test_watertight_triangles_share_t_vertices_and_keep_the_area():
    """A coarse square beside two pieces meeting at a non-dyadic point of its edge: the coarse square's
    triangles get that vertex, welded to the bit, and the triangles still tile each support exactly."""
    from wavjax.display.gl import watertight_triangles

    y = 0.3141592653589793
    rects = [(0.0, 0.0, 1.0, 1.0), (1.0, 0.0, 1.0, y), (1.0, y, 1.0, 1.0 - y)]
    origin = np.array([[x0, y0, 0.0] for x0, y0, _, _ in rects])
    u = np.array([[w, 0.0, 0.0] for _, _, w, _ in rects])
    v = np.array([[0.0, h, 0.0] for _, _, _, h in rects])
    ps = PatchSet(origin, u, v, [None] * 3, np.ones((3, 9, 3)), 3, np.zeros(3, np.int64))
    pid, st, world, src, bary = watertight_triangles(ps)
    tri = world.reshape(-1, 3, 3)
    area = 0.5 * np.abs(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2])
    for p, (_, _, w, h) in enumerate(rects):
        assert np.sum(area[pid[::3] == p]) == pytest.approx(w * h, rel=GEOMETRY)
    t_vertex = np.array([1.0, y, 0.0])
    in_coarse = world[pid == 0]
    assert np.any(np.all(in_coarse == t_vertex, axis=1))  # the very same coordinates as the pieces'
    assert np.any(np.all(world[pid == 1] == t_vertex, axis=1))
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, rtol=0, atol=GEOMETRY)
    # st and world agree: each vertex is its patch's parametrisation at st (to rounding)
    np.testing.assert_allclose(origin[pid] + st[:, :1] * u[pid] + st[:, 1:] * v[pid], world, rtol=0, atol=GEOMETRY)


@pytest.mark.solve
def test_rendered_discontinuity_mesh_has_no_pinholes():
    """float64 DM solve of Figure 2(b), float32 render: no background pixel shows through between patches
    (T-junctions of pieces and regular patches), and no lit pixel is darker than half its neighbours'
    minimum. Two sizes, since a T-junction's hole shows at some resolutions only."""
    import tomllib
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs/scenes/figure2_area.toml"
    cam = tomllib.loads(path.read_text())["camera"]["main"]
    sol = wj.solve(
        wj.load_scene(path),
        wj.SolverConfig(basis="M3", eps=1e-3, min_area=5e-4, discontinuities=True, dtype="float64"),
    )
    assert sol.stats["discontinuities"]["introduced"] > 0
    for w, h in ((400, 300), (1200, 900)):
        img = wj.render(sol, cam, w, h, background=(-1.0, -1.0, -1.0))
        bg = img[..., 0] == -1.0
        surrounded = ~bg[:-2, 1:-1] & ~bg[2:, 1:-1] & ~bg[1:-1, :-2] & ~bg[1:-1, 2:]
        assert not np.any(bg[1:-1, 1:-1] & surrounded), np.argwhere(bg[1:-1, 1:-1] & surrounded) + 1
    img = wj.render(sol, cam, 400, 300)
    lum = img @ np.array([0.2126, 0.7152, 0.0722])
    nb = np.stack([lum[:-2, 1:-1], lum[2:, 1:-1], lum[1:-1, :-2], lum[1:-1, 2:]]).min(axis=0)
    lit = nb > 0.02 * np.percentile(lum, 99)
    assert not np.any(lit & (lum[1:-1, 1:-1] < 0.5 * nb)), np.argwhere(lit & (lum[1:-1, 1:-1] < 0.5 * nb)) + 1
