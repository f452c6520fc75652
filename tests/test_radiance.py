"""Radiance loader: primitives, generators, xform, materials, errors, and the Cabin.

All loader arithmetic is float64 numpy; exact references are compared to 1e-9
(relative or absolute as stated), closed-form tessellation areas to 1e-12.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import shapely
from conftest import tol

from wavjax.io.radiance import load_radiance, simple_pieces, xform_matrix
from wavjax.scene import Surface

EXACT = tol("float64", "exact")
GEOMETRY = tol("float64", "geometry")
IMPORT_GEOMETRY = tol("float64", "import_geometry")
LAMP_POWER_MATCH = tol("float64", "lamp_power_match")
MATERIAL_COLOUR = tol("float64", "material_colour")
QUOTED_EXTENT = tol("float64", "quoted_extent")
RADIOMETRY = tol("float64", "radiometry")
TRANSFORM = tol("float64", "transform")
TRANSFORM_CHAIN = tol("float64", "transform_chain")


CABIN = Path(__file__).resolve().parents[1] / "configs" / "scenes" / "radiance-cabin"
FT = 0.3048

MATS = """
void plastic grey
0
0
5 .5 .4 .3 .1 0
"""


def _load(tmp_path: Path, text: str, name: str = "scene.rad", **kw):
    path = tmp_path / name
    path.write_text(text)
    return load_radiance([path], **kw)


def _by_name(result):
    return {s.name: s for s in result.surfaces}


def _closure(surfaces) -> np.ndarray:
    """Sum of area-weighted normals: zero for a closed (or symmetric open) surface."""
    return np.sum([s.area * s.normal for s in surfaces], axis=0)


# --------------------------------------------------------------------------- polygons and materials


def test_polygon_plastic_reflectance_area_normal(tmp_path):
    res = _load(tmp_path, MATS + "grey polygon floor\n0\n0\n12\n0 0 0  2 0 0  2 3 0  0 3 0\n")
    (s,) = res.surfaces
    assert s.name == "grey.floor"
    assert s.area == pytest.approx(6.0, abs=GEOMETRY)
    np.testing.assert_allclose(s.normal, [0, 0, 1], atol=GEOMETRY)
    np.testing.assert_allclose(s.reflectance, np.array([0.5, 0.4, 0.3]) * 0.9, rtol=0, atol=MATERIAL_COLOUR)
    np.testing.assert_array_equal(s.emission, 0.0)
    assert res.skipped == []


def test_scale_multiplies_lengths(tmp_path):
    res = _load(tmp_path, MATS + "grey polygon floor\n0\n0\n12\n0 0 0  2 0 0  2 3 0  0 3 0\n", scale=FT)
    assert res.surfaces[0].area == pytest.approx(6.0 * FT**2, rel=GEOMETRY)


@pytest.mark.parametrize(
    "definition, rho",
    [
        ("void metal m\n0\n0\n5 .68 .27 .002 .95 0\n", [0.68 * 0.05, 0.27 * 0.05, 0.002 * 0.05]),
        ("void plastic2 m\n4 1 0 0 .\n0\n6 .6 .5 .4 .2 .1 .1\n", [0.48, 0.4, 0.32]),
        ("void plastic m\n0\n0\n5 .9 .9 .9 0 0\n", [0.9, 0.9, 0.9]),
    ],
)
def test_diffuse_materials(tmp_path, definition, rho):
    res = _load(tmp_path, definition + "m polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n")
    np.testing.assert_allclose(res.surfaces[0].reflectance, rho, rtol=0, atol=MATERIAL_COLOUR)


@pytest.mark.parametrize(
    "definition, radiance",
    [
        ("void light m\n0\n0\n3 10 20 30\n", [10, 20, 30]),
        ("void glow m\n0\n0\n4 1 2 3 0\n", [1, 2, 3]),
        ("void illum m\n0\n0\n3 4 5 6\n", [4, 5, 6]),
        ("void spotlight m\n0\n0\n7 60 60 60 30 0 0 -1\n", [60, 60, 60]),
    ],
)
def test_light_materials_emit_pi_radiance(tmp_path, definition, radiance):
    res = _load(tmp_path, definition + "m polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n")
    s = res.surfaces[0]
    np.testing.assert_allclose(s.emission, math.pi * np.array(radiance, float), rtol=RADIOMETRY)
    np.testing.assert_array_equal(s.reflectance, 0.0)
    assert ("spotlight" in definition) == any("spotlight" in w for w in res.skipped)


def test_alias_and_patterns_resolve_to_base_material(tmp_path):
    text = (
        MATS
        + "void alias grey2\n\tgrey\n"
        + "void brightfunc dirt\n4 dirt dirt.cal -s 2\n0\n1 .15\n"
        + "dirt colorpict pict\n7 r g b p.pic p.cal u v\n0\n0\n"
        + "pict plastic patterned\n0\n0\n5 .2 .3 .4 0 0\n"
        + "pict alias photo\n\tgrey\n"
        + "grey2 polygon a\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "patterned polygon b\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "photo polygon c\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "photo polygon d\n0\n0\n9\n0 0 1 1 0 1 0 1 1\n"
    )
    res = _load(tmp_path, text)
    s = _by_name(res)
    np.testing.assert_allclose(s["grey2.a"].reflectance, [0.45, 0.36, 0.27], atol=MATERIAL_COLOUR)
    np.testing.assert_allclose(s["patterned.b"].reflectance, [0.2, 0.3, 0.4], atol=MATERIAL_COLOUR)
    np.testing.assert_allclose(s["photo.c"].reflectance, [0.45, 0.36, 0.27], atol=MATERIAL_COLOUR)
    # One warning per pattern used, naming file, line and the pattern.
    assert len(res.skipped) == 1
    assert "scene.rad:16" in res.skipped[0] and "'pict'" in res.skipped[0]


def test_surface_modified_by_a_texture_uses_the_material_below_it(tmp_path):
    # Radiance walks a surface's modifier chain through patterns and textures down to a material.
    text = (
        MATS
        + "grey texfunc bumps\n4 dx dy dz bump.cal\n0\n0\n"
        + "bumps brightfunc dirt\n2 dirt dirt.cal\n0\n0\n"
        + "dirt polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "dirt polygon q\n0\n0\n9\n0 0 1 1 0 1 0 1 1\n"
        + "void texfunc loose\n4 dx dy dz bump.cal\n0\n0\n"
        + "loose polygon r\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
    )
    res = _load(tmp_path, text)
    s = _by_name(res)
    assert sorted(s) == ["dirt.p", "dirt.q"]
    np.testing.assert_allclose(s["dirt.p"].reflectance, [0.45, 0.36, 0.27], atol=MATERIAL_COLOUR)
    # One warning per pattern in the chain, and the surface whose chain ends in 'void' is listed.
    assert len(res.skipped) == 4
    assert "scene.rad:14" in res.skipped[0] and "'dirt'" in res.skipped[0]
    assert "scene.rad:14" in res.skipped[1] and "'bumps'" in res.skipped[1]
    assert "scene.rad:28" in res.skipped[3] and "'void'" in res.skipped[3]


def test_transparent_surfaces_left_out_and_listed(tmp_path):
    text = (
        "void glass g\n0\n0\n3 .9 .9 .9\nvoid trans t\n0\n0\n7 .5 .5 .5 0 0 .5 0\n"
        "void dielectric d\n0\n0\n5 .9 .9 .9 1.5 0\n"
        + MATS
        + "g polygon pane\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "t polygon curtain\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "d sphere ball\n0\n0\n4 0 0 0 1\n"
        + "grey polygon wall\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
    )
    res = _load(tmp_path, text)
    assert [s.name for s in res.surfaces] == ["grey.wall"]
    assert len(res.skipped) == 3
    assert all("left out" in w for w in res.skipped)
    assert "scene.rad:18" in res.skipped[0] and "'pane'" in res.skipped[0]


def test_mirror_becomes_grey_with_warning(tmp_path):
    res = _load(tmp_path, "void mirror m\n0\n0\n3 .8 .7 .6\nm polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n")
    np.testing.assert_allclose(res.surfaces[0].reflectance, [0.7, 0.7, 0.7], atol=MATERIAL_COLOUR)
    assert len(res.skipped) == 1 and "mirror" in res.skipped[0] and "scene.rad:1" in res.skipped[0]


def test_reflectance_one_is_an_error_naming_the_material(tmp_path):
    with pytest.raises(ValueError, match=r"scene.rad:1: material 'white'.*< 1"):
        _load(tmp_path, "void plastic white\n0\n0\n5 1 1 1 0 0\nwhite polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n")


def test_unsupported_material_and_primitive_are_listed(tmp_path):
    text = (
        MATS
        + "void BRTDfunc odd\n10 0 0 0 0 0 0 0 0 0 .\n0\n9 0 0 0 0 0 0 0 0 0\n"
        + "odd polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
        + "grey source sun\n0\n0\n4 0 0 1 0.5\n"
    )
    res = _load(tmp_path, text)
    assert res.surfaces == []
    assert any("'BRTDfunc'" in w and "scene.rad:6" in w for w in res.skipped)
    assert any("'odd'" in w and "scene.rad:10" in w for w in res.skipped)
    assert any("'source'" in w and "scene.rad:15" in w for w in res.skipped)
    with pytest.raises(ValueError, match="BRTDfunc"):
        _load(tmp_path, text, strict=True)


def test_surface_names_are_unique(tmp_path):
    text = MATS + 2 * "grey polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n" + "grey polygon p#2\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n"
    names = [s.name for s in _load(tmp_path, text).surfaces]
    assert len(names) == len(set(names)) == 3
    assert names[:2] == ["grey.p", "grey.p#2"]


def test_degenerate_polygons_are_listed_not_dropped(tmp_path):
    text = (
        MATS
        + "grey polygon line\n0\n0\n9\n0 0 0 1 0 0 2 0 0\n"
        + "grey polygon bent\n0\n0\n12\n0 0 0 1 0 0 1 1 0 0 1 1\n"
        + "grey polygon bowtie\n0\n0\n12\n0 0 0 3 2 0 3 0 0 0 1 0\n"
    )
    res = _load(tmp_path, text)
    assert res.surfaces == []
    assert len(res.skipped) == 3
    assert "scene.rad:6" in res.skipped[0] and "'grey.line'" in res.skipped[0]
    assert "scene.rad:11" in res.skipped[1] and "not planar" in res.skipped[1]
    assert "scene.rad:16" in res.skipped[2] and "self-intersecting" in res.skipped[2]
    with pytest.raises(ValueError, match="scene.rad:6"):
        _load(tmp_path, text, strict=True)


def test_seamed_polygon_becomes_simple_pieces(tmp_path):
    # A 4 x 3 wall with a 1 x 1 window cut by a seam, as Radiance files (and genprism) write it.
    ring = "0 0 0  1 0 0  1 0 2  2 0 2  2 0 1  1 0 1  1 0 0  4 0 0  4 0 3  0 0 3"
    res = _load(tmp_path, MATS + f"grey polygon wall\n0\n0\n30\n{ring}\n")
    assert res.skipped == []
    assert len(res.surfaces) == 4  # left, below and above the window, right
    assert sum(s.area for s in res.surfaces) == pytest.approx(11.0, rel=GEOMETRY)
    for s in res.surfaces:
        np.testing.assert_allclose(s.normal, [0, -1, 0], atol=GEOMETRY)
        assert shapely.Polygon(s.polygon2d).is_valid


def test_simple_pieces_of_polygon_with_two_holes():
    outer = [(0, 0), (10, 0), (10, 5), (0, 5)]
    holes = [[(1, 1), (3, 1), (3, 3), (1, 3)], [(5, 2), (8, 2), (8, 4), (5, 4)]]
    poly = shapely.Polygon(outer, holes)
    pieces = simple_pieces(poly)
    assert sum(shapely.Polygon(p).area for p in pieces) == pytest.approx(50 - 4 - 6, rel=GEOMETRY)
    assert all(shapely.LinearRing(p).is_simple and shapely.Polygon(p).exterior.is_ccw for p in pieces)
    assert shapely.union_all([shapely.Polygon(p) for p in pieces]).symmetric_difference(poly).area < GEOMETRY


# --------------------------------------------------------------------------- curved primitives


def _inscribed_area(n, r):
    return 0.5 * n * r * r * math.sin(2 * math.pi / n)


def test_ring_disk_and_annulus(tmp_path):
    n = 12
    text = MATS + "grey ring disk\n0\n0\n8\n1 2 3  0 0 -2  0 1.5\n" + "grey ring annulus\n0\n0\n8\n0 0 0  1 1 0  2 1\n"
    res = _load(tmp_path, text, segments=n)
    s = _by_name(res)
    disk = s["grey.disk"]
    assert len(disk.vertices) == n
    np.testing.assert_allclose(disk.normal, [0, 0, -1], atol=GEOMETRY)
    np.testing.assert_allclose(np.linalg.norm(disk.vertices - [1, 2, 3], axis=1), 1.5, rtol=GEOMETRY)
    assert disk.area == pytest.approx(_inscribed_area(n, 1.5), rel=GEOMETRY)
    ann = [x for k, x in s.items() if k.startswith("grey.annulus")]
    assert len(ann) == n
    for a in ann:
        np.testing.assert_allclose(a.normal, np.array([1, 1, 0]) / math.sqrt(2), atol=GEOMETRY)
    assert sum(a.area for a in ann) == pytest.approx(_inscribed_area(n, 2) - _inscribed_area(n, 1), rel=GEOMETRY)


@pytest.mark.parametrize("ptype, sign", [("cylinder", 1), ("tube", -1)])
def test_cylinder_and_tube_orientation_and_area(tmp_path, ptype, sign):
    n, r, length = 10, 0.5, 3.0
    res = _load(tmp_path, MATS + f"grey {ptype} c\n0\n0\n7\n1 1 0  1 1 3  {r}\n", segments=n)
    assert len(res.surfaces) == n
    for s in res.surfaces:
        radial = s.vertices.mean(axis=0) - [1, 1, 0]
        radial[2] = 0
        assert sign * (s.normal @ radial) > 0
        assert abs(s.normal[2]) < GEOMETRY
    assert sum(s.area for s in res.surfaces) == pytest.approx(n * 2 * r * math.sin(math.pi / n) * length, rel=GEOMETRY)
    np.testing.assert_allclose(_closure(res.surfaces), 0, atol=GEOMETRY)


@pytest.mark.parametrize("ptype, sign", [("cone", 1), ("cup", -1)])
def test_cone_and_cup(tmp_path, ptype, sign):
    n, r0, r1, length = 8, 1.0, 0.25, 2.0
    res = _load(tmp_path, MATS + f"grey {ptype} c\n0\n0\n8\n0 0 0  0 0 {length}  {r0} {r1}\n", segments=n)
    assert len(res.surfaces) == n
    slant = math.hypot(length, (r0 - r1) * math.cos(math.pi / n))
    area = n * (r0 + r1) * math.sin(math.pi / n) * slant
    assert sum(s.area for s in res.surfaces) == pytest.approx(area, rel=GEOMETRY)
    for s in res.surfaces:
        c = s.vertices.mean(axis=0)
        assert sign * (s.normal @ [c[0], c[1], 0]) > 0
        assert sign * s.normal[2] > 0  # a cone narrowing upwards faces up on the outside
    # A pointed cone is made of triangles.
    res = _load(tmp_path, MATS + "grey cone tip\n0\n0\n8\n0 0 0  0 0 1  1 0\n", segments=n)
    assert [len(s.vertices) for s in res.surfaces] == [3] * n


@pytest.mark.parametrize("ptype, sign", [("sphere", 1), ("bubble", -1)])
def test_sphere_and_bubble(tmp_path, ptype, sign):
    n, r, c = 12, 0.7, np.array([1.0, -2.0, 3.0])
    res = _load(tmp_path, MATS + f"grey {ptype} ball\n0\n0\n4\n1 -2 3 {r}\n", segments=n)
    assert len(res.surfaces) == n * (n // 2)
    assert sorted({len(s.vertices) for s in res.surfaces}) == [3, 4]
    assert sum(len(s.vertices) == 3 for s in res.surfaces) == 2 * n
    for s in res.surfaces:
        np.testing.assert_allclose(np.linalg.norm(s.vertices - c, axis=1), r, rtol=GEOMETRY)
        assert sign * (s.normal @ (s.vertices.mean(axis=0) - c)) > 0
    np.testing.assert_allclose(_closure(res.surfaces), 0, atol=GEOMETRY)
    area = sum(s.area for s in res.surfaces)
    assert 0.9 * 4 * math.pi * r * r < area < 4 * math.pi * r * r


# --------------------------------------------------------------------------- generators


def test_genbox_faces_outward_and_inward(tmp_path):
    res = _load(tmp_path, MATS + "!genbox grey b 1 2 3\n!genbox grey i 1 2 3 -i\n")
    s = _by_name(res)
    box = [v for k, v in s.items() if k.startswith("grey.b.")]
    faces = ("1540", "4620", "2310", "3267", "5137", "6457")
    assert sorted(x.name for x in box) == sorted(f"grey.b.{f}" for f in faces)
    centre = np.array([0.5, 1.0, 1.5])
    for f in box:
        assert f.normal @ (f.vertices.mean(axis=0) - centre) > 0
        np.testing.assert_allclose(np.abs(f.normal).max(), 1.0, atol=GEOMETRY)
    assert sum(f.area for f in box) == pytest.approx(2 * (2 + 3 + 6), rel=GEOMETRY)
    np.testing.assert_allclose(s["grey.i.1540"].normal, -s["grey.b.1540"].normal, atol=GEOMETRY)
    np.testing.assert_allclose(s["grey.b.1540"].normal, [0, -1, 0], atol=GEOMETRY)


def test_genbox_rounding_ignored_with_warning_and_unknown_option(tmp_path):
    res = _load(tmp_path, MATS + "!genbox grey b 1 1 1 -r .1\n")
    assert len(res.surfaces) == 6 and len(res.skipped) == 1
    assert "scene.rad:6" in res.skipped[0] and "'-r'" in res.skipped[0]
    res = _load(tmp_path, MATS + "!genbox grey b 1 1 1 -q\n")
    assert res.surfaces == [] and "scene.rad:6" in res.skipped[0] and "'-q'" in res.skipped[0]
    with pytest.raises(ValueError, match=r"scene.rad:6.*'-q'"):
        _load(tmp_path, MATS + "!genbox grey b 1 1 1 -q\n", strict=True)


def test_genprism_orientation_ends_and_complete(tmp_path):
    # Counter-clockwise triangle extruded downwards: every face points out of the solid.
    res = _load(tmp_path, MATS + "!genprism grey p 3  0 0  2 0  0 2 -l 0 0 -1\n")
    s = _by_name(res)
    assert sorted(s) == ["grey.p.1", "grey.p.2", "grey.p.3", "grey.p.b", "grey.p.t"]
    centre = np.array([2 / 3, 2 / 3, -0.5])
    for f in s.values():
        assert f.normal @ (f.vertices.mean(axis=0) - centre) > 0
    np.testing.assert_allclose(_closure(s.values()), 0, atol=GEOMETRY)
    assert sum(f.area for f in s.values()) == pytest.approx(2 * 2 + 2 + 2 + math.sqrt(8), rel=GEOMETRY)
    res = _load(tmp_path, MATS + "!genprism grey p 3  0 0  2 0  0 2 -l 0 0 -1 -e\n")
    assert sorted(x.name for x in res.surfaces) == ["grey.p.1", "grey.p.2", "grey.p.3"]
    res = _load(tmp_path, MATS + "!genprism grey p 4  0 0  2 0  0 2  0 0 -l 0 0 -1 -c -e\n")
    assert len(res.surfaces) == 3  # -c: the last vertex repeats the first, no closing side


def test_genprism_with_seamed_hole_is_a_closed_solid(tmp_path):
    # Square 4 x 4 with a 2 x 2 hole joined by a seam along y = 1: a frame.
    verts = "0 0  4 0  4 4  0 4  0 1  1 1  1 3  3 3  3 1  0 1"
    res = _load(tmp_path, MATS + f"!genprism grey f 10  {verts} -l 0 0 .5\n")
    assert res.skipped == []
    ends = [x for x in res.surfaces if x.name.startswith(("grey.f.b", "grey.f.t"))]
    sides = [x for x in res.surfaces if not x.name.startswith(("grey.f.b", "grey.f.t"))]
    assert sum(x.area for x in ends) == pytest.approx(2 * 12.0, rel=GEOMETRY)
    assert len(sides) == 8  # 4 outer + 4 hole sides, none along the seam
    assert sum(x.area for x in sides) == pytest.approx(0.5 * (16 + 8), rel=GEOMETRY)
    np.testing.assert_allclose(_closure(res.surfaces), 0, atol=GEOMETRY)
    # Counter-clockwise and extruded upwards: Radiance's rule makes every face point into the solid.
    centroid_inside = np.array([0.5, 2.0, 0.25])
    left_outer = [x for x in sides if np.allclose(x.vertices[:, 0], 0)]
    assert len(left_outer) == 1 and left_outer[0].normal @ (centroid_inside - left_outer[0].vertices[0]) > 0


# --------------------------------------------------------------------------- xform


def _rz(deg):
    a = math.radians(deg)
    m = np.eye(4)
    m[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return m


def _rx(deg):
    a = math.radians(deg)
    m = np.eye(4)
    m[1:3, 1:3] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return m


def _ry(deg):
    a = math.radians(deg)
    m = np.eye(4)
    m[0, 0] = m[2, 2] = math.cos(a)
    m[0, 2], m[2, 0] = math.sin(a), -math.sin(a)
    return m


def _t(x, y, z):
    m = np.eye(4)
    m[:3, 3] = [x, y, z]
    return m


def _s(k):
    m = np.eye(4)
    m[:3, :3] *= k
    return m


def test_xform_matrix_composition_against_hand_computed():
    m, sca = xform_matrix("-t 1 2 3 -rz 90 -s 2")
    np.testing.assert_allclose(m, _s(2) @ _rz(90) @ _t(1, 2, 3), atol=TRANSFORM)
    assert sca == 2.0
    # The matrix maps (1, 0, 0) -> translate (2, 2, 3) -> rotate (-2, 2, 3) -> scale (-4, 4, 6).
    np.testing.assert_allclose(m @ [1, 0, 0, 1], [-4, 4, 6, 1], atol=TRANSFORM_CHAIN)
    m, _ = xform_matrix("-rx 30 -ry -45 -t 0 0 -.5")
    np.testing.assert_allclose(m, _t(0, 0, -0.5) @ _ry(-45) @ _rx(30), atol=TRANSFORM)
    np.testing.assert_allclose(_rx(90) @ [0, 1, 0, 1], [0, 0, 1, 1], atol=TRANSFORM)  # right-handed
    m, sca = xform_matrix("-s .5 -mx -t 1 0 0")
    np.testing.assert_allclose(m, _t(1, 0, 0) @ np.diag([-1.0, 1, 1, 1]) @ _s(0.5), atol=TRANSFORM)
    assert sca == -0.5
    # -i N repeats the transforms after it N times; the ones before apply once, first.
    m, _ = xform_matrix("-t 5 -.5 0 -i 3 -t 2 0 0 -rz 90")
    g = _rz(90) @ _t(2, 0, 0)
    np.testing.assert_allclose(m, g @ g @ g @ _t(5, -0.5, 0), atol=TRANSFORM_CHAIN)
    m, _ = xform_matrix("-i 0 -rz 90")
    np.testing.assert_allclose(m, np.eye(4), atol=EXACT)


def test_xform_matrix_errors():
    with pytest.raises(ValueError, match="'x'"):
        xform_matrix("-t 1 x 3")
    with pytest.raises(ValueError, match="'-q'"):
        xform_matrix("-t 1 2 3 -q")


UNIT = """void plastic m
0
0
5 .5 .5 .5 0 0
m polygon sq
0
0
12
0 0 0  1 0 0  1 1 0  0 1 0
"""


def test_xform_of_file_names_modifier_arrays(tmp_path):
    (tmp_path / "unit.rad").write_text(UNIT)
    text = MATS + "!xform -n w -m grey -t 5 0 0 -a 3 -t 2 0 0 -a 2 -t 0 10 0 unit.rad\n"
    res = _load(tmp_path, text)
    s = _by_name(res)
    assert sorted(s) == sorted(f"grey.w.{i}.{j}.sq" for i in range(3) for j in range(2))
    for i in range(3):
        for j in range(2):
            f = s[f"grey.w.{i}.{j}.sq"]
            np.testing.assert_allclose(f.vertices[0], [5 + 2 * i, 10 * j, 0], atol=GEOMETRY)
            np.testing.assert_allclose(f.reflectance, [0.45, 0.36, 0.27], atol=MATERIAL_COLOUR)  # -m grey
    # Without -n, arrays name their copies a0, a1, ...
    res = _load(tmp_path, "!xform -a 2 -t 0 0 1 unit.rad\n")
    assert sorted(x.name for x in res.surfaces) == ["m.a0.sq", "m.a1.sq"]


def test_xform_pipe_mirror_and_invert(tmp_path):
    text = MATS + "!genbox grey b 1 2 3 | xform -t 1 1 1 -rz 90\n"
    s = _by_name(_load(tmp_path, text))
    f = s["grey.b.1540"]  # the y = 0 face (normal -y) turned by 90 degrees about z faces +x
    np.testing.assert_allclose(f.normal, [1, 0, 0], atol=GEOMETRY)
    m, _ = xform_matrix("-t 1 1 1 -rz 90")
    np.testing.assert_allclose(f.vertices[0], (m @ [1, 0, 0, 1])[:3], atol=GEOMETRY)
    # A mirror keeps every face pointing out of the mirrored box.
    res = _load(tmp_path, MATS + "!genbox grey b 1 2 3 | xform -mx -t 4 0 0\n")
    centre = np.array([3.5, 1.0, 1.5])
    for f in res.surfaces:
        assert f.normal @ (f.vertices.mean(axis=0) - centre) > 0
    # -I turns everything inside out: polygons reversed, spheres become bubbles.
    text = MATS + "!genbox grey b 1 1 1 | xform -I\n"
    for f in _load(tmp_path, text).surfaces:
        assert f.normal @ (f.vertices.mean(axis=0) - 0.5) < 0
    (tmp_path / "ball.rad").write_text(MATS + "grey sphere ball\n0\n0\n4 0 0 0 1\n")
    res = _load(tmp_path, "!xform -I -s 2 ball.rad\n", segments=6)
    for f in res.surfaces:
        assert f.normal @ f.vertices.mean(axis=0) < 0
        np.testing.assert_allclose(np.linalg.norm(f.vertices, axis=1), 2.0, rtol=GEOMETRY)


def test_nested_files_resolve_against_their_own_folder(tmp_path):
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "unit.rad").write_text(UNIT)
    (sub / "group.rad").write_text("!xform -n g -t 0 0 1 unit.rad\n")
    res = _load(tmp_path, "!xform -n top -t 1 0 0 sub/group.rad\n")
    (f,) = res.surfaces
    assert f.name == "m.top.g.sq"
    np.testing.assert_allclose(f.vertices[0], [1, 0, 1], atol=GEOMETRY)


# --------------------------------------------------------------------------- errors


def test_missing_files_named(tmp_path):
    with pytest.raises(ValueError, match="nowhere.rad"):
        load_radiance([tmp_path / "nowhere.rad"])
    with pytest.raises(ValueError, match=r"scene.rad:1.*gone.rad"):
        _load(tmp_path, "!xform -t 0 0 1 gone.rad\n")


def test_bad_numbers_name_file_line_word(tmp_path):
    with pytest.raises(ValueError, match=r"scene.rad:5: plastic 'grey': bad number '\.4x'"):
        _load(tmp_path, "void plastic grey\n0\n0\n5 .5\n.4x .3 .1 0\n")
    with pytest.raises(ValueError, match=r"scene.rad:2: .*'five'"):
        _load(tmp_path, "void plastic grey\n0 0 five .5 .4 .3 .1 0\n")
    with pytest.raises(ValueError, match=r"scene.rad:6: xform '-t': bad number 'y'"):
        _load(tmp_path, MATS + "!genbox grey b 1 1 1 | xform -t 1 y 0\n")
    with pytest.raises(ValueError, match=r"scene.rad:6: genbox size: bad number 'one'"):
        _load(tmp_path, MATS + "!genbox grey b one 1 1\n")


def test_unknown_options_commands_and_modifiers(tmp_path):
    res = _load(tmp_path, MATS + "\n!genbox grey b 1 1 1 | xform -q 1\n!genrev grey r 't' 't' 8\n")
    assert res.surfaces == []
    assert "scene.rad:7" in res.skipped[0] and "'-q'" in res.skipped[0]
    assert "scene.rad:8" in res.skipped[1] and "'!genrev'" in res.skipped[1]
    with pytest.raises(ValueError, match=r"scene.rad:1: polygon 'p': undefined modifier 'paint'"):
        _load(tmp_path, "paint polygon p\n0\n0\n9\n0 0 0 1 0 0 0 1 0\n")
    with pytest.raises(ValueError, match="end of file"):
        _load(tmp_path, "void plastic grey\n0\n0\n5 .5 .4\n")


def test_bad_arguments():
    with pytest.raises(ValueError, match="segments"):
        load_radiance([CABIN / "testmats"], segments=2)
    with pytest.raises(ValueError, match="scale"):
        load_radiance([CABIN / "testmats"], scale=0.0)


# --------------------------------------------------------------------------- the Cabin

LIVING_ROOM = ["testmats", "cabin", "lights.off", "lvfurn.rad"]


@pytest.fixture(scope="module")
def cabin():
    return load_radiance([CABIN / f for f in LIVING_ROOM], segments=12, scale=FT)


def test_cabin_living_room_loads(cabin):
    res = cabin
    names = [s.name for s in res.surfaces]
    assert len(names) == len(set(names))
    # Regression numbers recorded from this loader (float64), and independent sanity bounds.
    assert len(res.surfaces) == 2619
    assert sum(s.area for s in res.surfaces) == pytest.approx(637.4068205572933, rel=IMPORT_GEOMETRY)
    s = {x.name: x for x in res.surfaces}
    assert s["wood_floor.floor"].area == pytest.approx(27 * 18 * FT**2, rel=GEOMETRY)
    np.testing.assert_allclose(s["wood_floor.floor"].normal, [0, 0, 1], atol=GEOMETRY)
    # The south wall's inner face (27 x 8 ft with windows of 6 x 4 and 8 x 4 ft) is cut into simple pieces.
    inner = [x for n, x in s.items() if n.startswith("wood_panel.south_wall.t")]
    assert len(inner) > 1
    assert sum(x.area for x in inner) == pytest.approx((27 * 8 - 24 - 32) * FT**2, rel=IMPORT_GEOMETRY)
    for x in inner:
        np.testing.assert_allclose(x.normal, [0, 1, 0], atol=IMPORT_GEOMETRY)  # facing into the room
    # Only rounding, genrev/genworm, the mirror material and the picture pattern are reported.
    assert len(res.skipped) == 26
    assert all(("'-r'" in w) or ("'!genrev'" in w) or ("'!genworm'" in w) or ("mirror" in w) or ("pattern" in w)
               for w in res.skipped)  # fmt: skip
    assert not any("self-intersecting" in w or "planar" in w for w in res.skipped)
    assert all("radiance-cabin/" in w and ":" in w for w in res.skipped)
    # Lights are off: nothing emits; everything is inside the cabin's footprint (with eaves and porch).
    assert not any(x.is_emitter for x in res.surfaces)
    pts = np.concatenate([x.vertices for x in res.surfaces]) / FT
    assert pts.min(axis=0) == pytest.approx([-1.0, -1.5, -3.3], abs=QUOTED_EXTENT)
    assert pts.max(axis=0) == pytest.approx([28.25, 21.5, 20.16662], abs=QUOTED_EXTENT)


def _distance(point: np.ndarray, surface) -> float:
    """Euclidean distance from a point to a planar polygon (float64)."""
    centre, e1, e2 = surface.frame
    d = point - centre
    xy = shapely.Point(d @ e1, d @ e2)
    poly = shapely.Polygon(surface.polygon2d)
    return math.hypot(d @ surface.normal, 0.0 if poly.covers(xy) else poly.exterior.distance(xy))


def test_cabin_scene_configs_match_the_geometry(cabin):
    folder = CABIN.parent
    point = tomllib.loads((folder / "cabin_living_point.toml").read_text())
    area = tomllib.loads((folder / "cabin_living_area.toml").read_text())
    for cfg in (point, area):
        assert [Path(p).name for p in cfg["radiance"]] == LIVING_ROOM
        assert all((folder / p).is_file() for p in cfg["radiance"])
        assert cfg["scale"] == FT and cfg["segments"] == 12
        assert len(cfg["camera"]) >= 2
    lights = {p["name"]: np.array(p["position"]) for p in point["point_light"]}
    assert sorted(lights) == ["blue", "green", "red"]
    for p in point["point_light"]:
        assert np.count_nonzero(p["intensity"]) == 1
    # Each light hangs in free air: at least 0.3 m from every surface of the living room.
    for name, pos in lights.items():
        assert min(_distance(pos, s) for s in cabin.surfaces) > 0.3, name
    for spec in area["surface"]:
        panel = Surface(spec["vertices"], spec["reflectance"], spec["emission"], spec["name"])
        np.testing.assert_allclose(panel.normal, [0, 0, -1], atol=GEOMETRY)
        assert panel.area == pytest.approx(0.04, rel=IMPORT_GEOMETRY)
        np.testing.assert_allclose(panel.vertices.mean(axis=0), lights[spec["name"]], atol=IMPORT_GEOMETRY)
        # Same irradiance straight below as the point light: E A / pi = I.
        assert max(spec["emission"]) * panel.area / math.pi == pytest.approx(10.0, rel=LAMP_POWER_MATCH)
