"""Export of a solution as a mesh with baked vertex colours: round trips through trimesh (float32 solve)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from conftest import tol

import wavjax as wj
from wavjax.display.png import srgb_encode
from wavjax.io.export import DEFAULT_GRID, _square_grid, _triangle_grid, bake, export_solution
from wavjax.scenes import figure2_point, open_plane_point

EXPORT_VERTEX_VALUE = tol("float64", "export_vertex_value")
PLY_POSITION = tol("float64", "ply_position")
PLY_VALUE = tol("float64", "ply_value")
SHARED_VERTEX_SPREAD = tol("float64", "shared_vertex_spread")


@pytest.fixture(scope="module")
def plane_m3():
    return wj.solve(open_plane_point(), wj.SolverConfig(basis="M3", eps=0.01, min_area=0.05, visibility="none"))


@pytest.fixture(scope="module")
def shadow_m1():
    return wj.solve(figure2_point(), wj.SolverConfig(basis="M1", eps=0.01, min_area=0.01, visibility="ray"))


def _glb_json(path) -> dict:
    data = path.read_bytes()
    n = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20 : 20 + n])


def _only_mesh(path) -> trimesh.Trimesh:
    scene = trimesh.load(path, process=False)
    (mesh,) = scene.geometry.values()
    return mesh


def test_grids_cover_their_cells():
    for n in (1, 2, 4):
        st, tri = _square_grid(n)
        assert st.shape == ((n + 1) ** 2, 2) and tri.shape == (2 * n * n, 3)
        a, b, c = st[tri[:, 0]], st[tri[:, 1]], st[tri[:, 2]]
        cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
        assert np.all(cross > 0) and np.isclose(cross.sum() / 2, 1.0)  # counter-clockwise, tiling the square
        w, tri = _triangle_grid(n)
        assert w.shape == ((n + 1) * (n + 2) // 2, 3) and tri.shape == (n * n, 3)
        assert np.allclose(w.sum(axis=1), 1.0)
        corner = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        xy = w @ corner
        a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
        cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
        assert np.all(cross > 0) and np.isclose(cross.sum() / 2, 0.5)


def test_bake_samples_the_polynomials_exactly(plane_m3):
    b = bake(plane_m3)
    n = DEFAULT_GRID[3]
    P = len(plane_m3.patch_arrays()["origin"])
    assert len(b["vertices"]) == P * (n + 1) ** 2 and len(b["faces"]) == P * 2 * n * n
    # every vertex value is its own patch's radiosity there: look it up from a point nudged 1e-6 of the way to
    # the patch centre (a vertex on a patch edge is also on the neighbour, whose polynomial differs slightly)
    pa = plane_m3.patch_arrays()
    centre = pa["origin"] + 0.5 * (pa["u"] + pa["v"])
    inside = b["vertices"] + 1e-6 * (centre[b["patch"]] - b["vertices"])
    ref = plane_m3.radiosity(inside, "plane")
    assert np.allclose(b["B"], ref, rtol=EXPORT_VERTEX_VALUE, atol=EXPORT_VERTEX_VALUE * np.abs(ref).max())


@pytest.mark.parametrize("suffix", [".glb", ".ply"])
def test_round_trip(plane_m3, tmp_path, suffix):
    exposure = 2.0
    path = export_solution(plane_m3, tmp_path / f"plane{suffix}", exposure=exposure)
    b = bake(plane_m3)
    display = np.clip(b["B"] * exposure, 0.0, 1.0)
    if suffix == ".glb":
        mesh = _only_mesh(path)
        colours = mesh.visual.vertex_attributes["color"]
        linear = mesh.vertex_attributes["_RADIOSITY"]
        want = np.round(display * 255)  # glTF COLOR_0 is linear
        xyz = mesh.vertices @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T  # back from y up
        tree = _glb_json(path)
        assert tree["asset"]["extras"]["exposure"] == exposure
        assert "KHR_materials_unlit" in tree["materials"][0]["extensions"]
        assert all(p["material"] == 0 for m in tree["meshes"] for p in m["primitives"])
    else:
        mesh = trimesh.load(path, process=False)
        colours = mesh.visual.vertex_colors
        raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
        linear = np.stack([raw[f"radiosity_{c}"] for c in "rgb"], axis=1)
        want = np.round(srgb_encode(display) * 255)
        xyz = mesh.vertices
        assert b"comment wavjax" in path.read_bytes()[:2000]
    assert len(mesh.vertices) == len(b["vertices"]) and len(mesh.faces) == len(b["faces"])
    assert np.allclose(xyz, b["vertices"], atol=PLY_POSITION)
    assert np.array_equal(np.asarray(colours)[:, :3], want.astype(np.uint8))
    assert np.all(np.asarray(colours)[:, 3] == 255)
    assert np.allclose(linear, b["B"], rtol=PLY_VALUE, atol=PLY_VALUE)


def test_m1_gouraud_and_masked_supports(shadow_m1, tmp_path):
    b = bake(shadow_m1)
    assert DEFAULT_GRID[1] == 1
    flat = bake(shadow_m1, gouraud=False)
    assert len(b["vertices"]) == len(flat["vertices"])
    # without the post-process every patch is one constant; with it, vertices that coincide agree
    for p in np.unique(flat["patch"])[:20]:
        vals = flat["B"][flat["patch"] == p]
        assert np.allclose(vals, vals[0])
    key = np.round(b["vertices"] / 1e-6).astype(np.int64)
    same_surface = b["surface"]
    _, inv = np.unique(np.concatenate([key, same_surface[:, None]], axis=1), axis=0, return_inverse=True)
    spread = np.zeros((inv.max() + 1, 3))
    lo = np.full_like(spread, np.inf)
    hi = np.full_like(spread, -np.inf)
    np.minimum.at(lo, inv, b["B"])
    np.maximum.at(hi, inv, b["B"])
    spread = hi - lo
    assert np.all(spread <= SHARED_VERTEX_SPREAD * max(1.0, np.abs(b["B"]).max()))
    path = export_solution(shadow_m1, tmp_path / "m1.ply")
    mesh = trimesh.load(path, process=False)
    assert len(mesh.vertices) == len(b["vertices"])
    with pytest.raises(ValueError, match="M1 only"):
        bake(wj.solve(open_plane_point(), wj.SolverConfig(basis="M2", eps=0.05, visibility="none")), gouraud=True)


def test_errors(plane_m3, tmp_path):
    with pytest.raises(ValueError, match=r"\.glb or \.ply"):
        export_solution(plane_m3, tmp_path / "x.obj")
    with pytest.raises(ValueError, match="exposure"):
        export_solution(plane_m3, tmp_path / "x.glb", exposure=-1.0)
    with pytest.raises(ValueError, match="grid"):
        export_solution(plane_m3, tmp_path / "x.glb", grid=0)


def test_cli_export(plane_m3, tmp_path):
    from wavjax.cli import main

    plane_m3.save(tmp_path / "solution")
    out = tmp_path / "scene.glb"
    assert main(["export", str(tmp_path), "--out", str(out)]) == 0
    mesh = _only_mesh(out)
    assert len(mesh.vertices) == len(bake(plane_m3)["vertices"])
    assert _glb_json(out)["asset"]["extras"]["exposure"] > 0
