"""Mesh loader: trimesh round trips, coplanar merging, colours, emission and errors.

Geometry is float64; colours stored by trimesh as bytes are compared with k/255
to 1e-8 (the OBJ writer prints 8 decimals), colours read from text to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import trimesh
from conftest import tol
from trimesh.visual import TextureVisuals
from trimesh.visual.material import PBRMaterial, SimpleMaterial

from wavjax.io.mesh import load_mesh

ARITH = tol("float64", "arith")
COLOUR_8BIT = tol("float64", "colour_8bit")
COLOUR_BYTE_GRID = tol("float64", "colour_byte_grid")
EXACT = tol("float64", "exact")
FLOAT32_FIELD = tol("float64", "float32_field")
GEOMETRY = tol("float64", "geometry")


def _outward(surfaces, centre):
    return all(s.normal @ (s.vertices.mean(axis=0) - centre) > 0 for s in surfaces)


def _boxes_scene():
    big = trimesh.creation.box((2.0, 2.0, 2.0))
    small = trimesh.creation.box((1.0, 1.0, 1.0))
    small.apply_translation((3.0, 0.0, 0.0))
    big.visual = TextureVisuals(material=SimpleMaterial(name="red", diffuse=[0.6, 0.2, 0.1, 1.0]))
    small.visual = TextureVisuals(material=SimpleMaterial(name="blue", diffuse=[0.1, 0.2, 0.7, 1.0]))
    return trimesh.Scene({"big": big, "small": small})


def test_obj_round_trip_merges_box_faces_into_quads(tmp_path):
    path = tmp_path / "boxes.obj"
    _boxes_scene().export(path)
    surfaces = load_mesh(path)
    assert len(surfaces) == 12  # 2 boxes x 6 quads, from 24 triangles
    assert all(len(s.vertices) == 4 for s in surfaces)
    by = {n: [s for s in surfaces if s.name.startswith(n + ".")] for n in ("red", "blue")}
    assert len(by["red"]) == len(by["blue"]) == 6
    assert sum(s.area for s in by["red"]) == pytest.approx(24.0, rel=GEOMETRY)
    assert sum(s.area for s in by["blue"]) == pytest.approx(6.0, rel=GEOMETRY)
    assert _outward(by["red"], np.zeros(3)) and _outward(by["blue"], np.array([3.0, 0, 0]))
    # trimesh keeps material colours as bytes: k / 255 is what the file holds.
    for s in by["red"]:
        np.testing.assert_allclose(s.reflectance, np.round(np.array([0.6, 0.2, 0.1]) * 255) / 255, atol=COLOUR_8BIT)
    for s in by["blue"]:
        np.testing.assert_allclose(s.reflectance, np.round(np.array([0.1, 0.2, 0.7]) * 255) / 255, atol=COLOUR_8BIT)
    assert len({s.name for s in surfaces}) == 12
    unmerged = load_mesh(path, merge_coplanar=False)
    assert len(unmerged) == 24 and all(len(s.vertices) == 3 for s in unmerged)
    scaled = load_mesh(path, scale=0.5)
    assert sum(s.area for s in scaled) == pytest.approx(0.25 * 30.0, rel=GEOMETRY)


def test_coplanar_group_with_a_hole_becomes_simple_pieces(tmp_path):
    # A 3 x 3 grid of unit squares in the plane z = 1 with the centre square missing.
    xs = np.arange(4.0)
    verts = np.array([[x, y, 1.0] for y in xs for x in xs])
    faces = []
    for j in range(3):
        for i in range(3):
            if (i, j) == (1, 1):
                continue
            a, b, c, d = 4 * j + i, 4 * j + i + 1, 4 * (j + 1) + i + 1, 4 * (j + 1) + i
            faces += [[a, b, c], [a, c, d]]
    path = tmp_path / "frame.stl"
    trimesh.Trimesh(verts, faces, process=False).export(path)
    surfaces = load_mesh(path)
    assert len(surfaces) == 4  # cut across the hole: left, below, above, right
    assert sum(s.area for s in surfaces) == pytest.approx(8.0, rel=GEOMETRY)
    union = shapely.union_all([shapely.Polygon(s.vertices[:, :2]) for s in surfaces])
    assert union.area == pytest.approx(8.0, rel=GEOMETRY) and len(union.interiors) == 1
    for s in surfaces:
        np.testing.assert_allclose(s.normal, [0, 0, 1], atol=GEOMETRY)
        np.testing.assert_allclose(s.vertices[:, 2], 1.0, atol=GEOMETRY)
        np.testing.assert_allclose(s.reflectance, 0.5, atol=EXACT)  # STL has no colours: default grey


def test_ply_face_colours_keep_coplanar_faces_apart(tmp_path):
    verts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]]
    faces = [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]]
    mesh = trimesh.Trimesh(verts, faces, process=False)
    colours = np.array([[200, 100, 50, 255], [200, 100, 50, 255], [10, 20, 30, 255], [10, 20, 30, 255]], np.uint8)
    mesh.visual.face_colors = colours
    path = tmp_path / "two.ply"
    mesh.export(path)
    surfaces = load_mesh(path)
    assert len(surfaces) == 2 and all(len(s.vertices) == 4 for s in surfaces)
    got = sorted(tuple(np.round(s.reflectance * 255).astype(int)) for s in surfaces)
    assert got == [(10, 20, 30), (200, 100, 50)]
    for s in surfaces:
        np.testing.assert_allclose(s.reflectance * 255, np.round(s.reflectance * 255), atol=COLOUR_BYTE_GRID)


def test_glb_emissive_material_is_an_area_light(tmp_path):
    lamp = trimesh.creation.box((1.0, 1.0, 0.1))
    lamp.visual = TextureVisuals(
        material=PBRMaterial(name="lamp", baseColorFactor=[0.3, 0.3, 0.3, 1.0], emissiveFactor=[1.0, 0.5, 0.25])
    )
    floor = trimesh.Trimesh([[-2, -2, -1], [2, -2, -1], [2, 2, -1], [-2, 2, -1]], [[0, 1, 2], [0, 2, 3]])
    path = tmp_path / "lamp.glb"
    trimesh.Scene({"lamp": lamp, "floor": floor}).export(path)
    surfaces = load_mesh(path)
    lamps = [s for s in surfaces if s.name.startswith("lamp.")]
    floors = [s for s in surfaces if s.name.startswith("floor.")]
    assert len(lamps) == 6 and len(floors) == 1
    for s in lamps:
        np.testing.assert_allclose(s.emission, [1.0, 0.5, 0.25], rtol=FLOAT32_FIELD)
        np.testing.assert_allclose(s.reflectance, np.round(0.3 * 255) / 255, atol=ARITH)
    assert floors[0].area == pytest.approx(16.0, rel=GEOMETRY) and not floors[0].is_emitter
    np.testing.assert_allclose(floors[0].reflectance, 0.5, atol=EXACT)


OBJ = """mtllib lamp.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
usemtl floor
f 1 2 3
f 1 3 4
usemtl light
f 5 8 7
f 5 7 6
"""
MTL = """newmtl floor
Kd 0.25 0.5 0.75
newmtl light
Kd 0.1 0.1 0.1
Ke 3.5 2.25 1.125
"""


def test_obj_ke_and_kd_read_exactly(tmp_path):
    (tmp_path / "lamp.obj").write_text(OBJ)
    (tmp_path / "lamp.mtl").write_text(MTL)
    surfaces = {s.name.split(".")[0]: s for s in load_mesh(tmp_path / "lamp.obj")}
    assert sorted(surfaces) == ["floor", "light"]
    np.testing.assert_allclose(surfaces["floor"].reflectance, [0.25, 0.5, 0.75], atol=ARITH)
    np.testing.assert_array_equal(surfaces["floor"].emission, 0.0)
    np.testing.assert_allclose(surfaces["light"].emission, [3.5, 2.25, 1.125], atol=ARITH)
    np.testing.assert_allclose(surfaces["light"].normal, [0, 0, -1], atol=GEOMETRY)  # faces down, as wound
    assert surfaces["floor"].area == pytest.approx(1.0, rel=GEOMETRY)


def test_white_material_is_an_error_naming_it(tmp_path):
    (tmp_path / "lamp.obj").write_text(OBJ)
    (tmp_path / "lamp.mtl").write_text(MTL.replace("Kd 0.25 0.5 0.75", "Kd 1 1 1"))
    with pytest.raises(ValueError, match=r"lamp.obj: .*material 'floor'.*reflectance"):
        load_mesh(tmp_path / "lamp.obj")


def test_degenerate_triangles_are_reported(tmp_path):
    verts = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 0, 0], [3, 0, 0]]
    faces = [[0, 1, 2], [1, 3, 4]]  # the second triangle is a line
    path = tmp_path / "deg.ply"
    trimesh.Trimesh(verts, faces, process=False).export(path)
    with pytest.warns(UserWarning, match=r"deg.ply: .*1 degenerate .*faces \[1\]"):
        surfaces = load_mesh(path)
    assert len(surfaces) == 1 and surfaces[0].area == pytest.approx(0.5, rel=GEOMETRY)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="not found: .*missing.obj"):
        load_mesh(tmp_path / "missing.obj")
    (tmp_path / "scene.xyz").write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"scene.xyz: unsupported mesh format '.xyz'"):
        load_mesh(tmp_path / "scene.xyz")
    (tmp_path / "lamp.obj").write_text(OBJ)
    with pytest.raises(ValueError, match="scale"):
        load_mesh(tmp_path / "lamp.obj", scale=-1.0)
