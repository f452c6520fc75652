"""Scene model validation (wavjax.scene): every bad input raises ValueError naming the culprit.

No numerics beyond float64 geometry checks (areas, normals) against exact values.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

from wavjax.scene import PointLight, Scene, SceneError, Surface

SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]


def lit(*surfaces, lights=None):
    """A scene with the given surfaces plus a point light (so that it has light)."""
    return Scene(list(surfaces), lights if lights is not None else [PointLight((0.5, 0.5, 1.0), 1.0, name="lamp")])


# --------------------------------------------------------------------------- good input


def test_surface_normal_area_and_defaults_float64():
    s = Surface(SQUARE, name="floor")
    assert np.allclose(s.normal, [0, 0, 1], rtol=0, atol=tol("float64", "geometry"))
    assert s.area == pytest.approx(1.0, rel=tol("float64", "geometry"))
    assert s.reflectance.tolist() == [0.5, 0.5, 0.5]
    assert s.emission.tolist() == [0.0, 0.0, 0.0]
    # clockwise seen from +z: the front faces -z
    assert np.allclose(Surface(SQUARE[::-1]).normal, [0, 0, -1], atol=tol("float64", "geometry"))


def test_scalar_rgb_broadcasts_and_names_are_numbered():
    sc = Scene([Surface(SQUARE, reflectance=0.25, emission=2.0), Surface(np.array(SQUARE) + [0, 0, 1.0])])
    assert sc.surfaces[0].reflectance.tolist() == [0.25] * 3
    assert sc.surfaces[0].emission.tolist() == [2.0] * 3
    assert [s.name for s in sc.surfaces] == ["surface0", "surface1"]
    assert sc.surface_index("surface1") == 1


def test_triangle_and_nonconvex_polygon_are_accepted_float64():
    tri = Surface([[0, 0, 0], [2, 0, 0], [0, 1, 0]], name="tri")
    assert tri.area == pytest.approx(1.0, rel=tol("float64", "geometry"))
    ell = Surface([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], name="ell")
    assert ell.area == pytest.approx(3.0, rel=tol("float64", "geometry"))


# --------------------------------------------------------------------------- bad surfaces


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(vertices=[[0, 0, 0], [1, 0, 0], [1, 1, 0.1], [0, 1, 0]]), ["'bad'", "not planar"]),
        (dict(vertices=[[0, 0, 0], [1, 0, 0]]), ["'bad'", "at least 3 vertices"]),
        (dict(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0]]), ["'bad'", "area"]),
        (dict(vertices=[[0, 0, 0], [1, 0, 0], [1, 1e-11, 0]]), ["'bad'", "tiny area"]),
        (dict(vertices=[[0, 0, 0]] * 3), ["'bad'", "zero area"]),
        (dict(vertices=[[0, 0, 0], [3, 0, 0], [0, 1, 0], [1, 2, 0]]), ["'bad'", "self-intersecting"]),
        (dict(vertices=SQUARE, reflectance=1.0), ["'bad'", "reflectance", "[0, 1)"]),
        (dict(vertices=SQUARE, reflectance=(0.5, -0.1, 0.5)), ["'bad'", "reflectance"]),
        (dict(vertices=SQUARE, reflectance=(0.5, 0.5)), ["'bad'", "reflectance", "shape"]),
        (dict(vertices=SQUARE, emission=(-1.0, 0, 0)), ["'bad'", "emission", ">= 0"]),
        (dict(vertices=SQUARE, emission=(np.nan, 0, 0)), ["'bad'", "emission", "NaN"]),
        (dict(vertices=SQUARE, emission=(np.inf, 0, 0)), ["'bad'", "emission", "inf"]),
        (dict(vertices=SQUARE, reflectance=(np.nan, 0.5, 0.5)), ["'bad'", "reflectance", "NaN"]),
        (dict(vertices=[[0, 0, 0], [1, 0, np.nan], [1, 1, 0]]), ["'bad'", "NaN"]),
        (dict(vertices=[[0, 0, 0], [1, 0, np.inf], [1, 1, 0]]), ["'bad'", "inf"]),
        (dict(vertices=[[0, 0], [1, 0], [1, 1]]), ["'bad'", "shape"]),
        (dict(vertices="abc"), ["'bad'", "polygon", "numbers"]),
        (dict(vertices=SQUARE, emission="bright"), ["'bad'", "emission"]),
    ],
)
def test_bad_surface_raises_naming_it(kwargs, words):
    with pytest.raises(ValueError) as info:
        Surface(name="bad", **kwargs)
    assert isinstance(info.value, SceneError)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(position=(0, 0, 1), intensity=-1.0), ["'lamp'", "intensity", ">= 0"]),
        (dict(position=(0, 0, 1), intensity=(1, 1, np.nan)), ["'lamp'", "intensity", "NaN"]),
        (dict(position=(0, 0, 1), intensity=(1, np.inf, 1)), ["'lamp'", "intensity", "inf"]),
        (dict(position=(0, np.nan, 1), intensity=1.0), ["'lamp'", "position", "NaN"]),
        (dict(position=(0, np.inf, 1), intensity=1.0), ["'lamp'", "position", "inf"]),
        (dict(position=(0, 1), intensity=1.0), ["'lamp'", "position", "3"]),
        (dict(position=(0, 0, 1), intensity=(1, 1)), ["'lamp'", "intensity", "shape"]),
    ],
)
def test_bad_point_light_raises_naming_it(kwargs, words):
    with pytest.raises(ValueError) as info:
        PointLight(name="lamp", **kwargs)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_duplicate_names_rejected():
    a = Surface(SQUARE, name="wall")
    b = Surface(np.array(SQUARE) + [0, 0, 1.0], name="wall")
    with pytest.raises(ValueError, match="duplicate name 'wall'"):
        lit(a, b)
    with pytest.raises(ValueError, match="duplicate name 'wall'"):
        lit(a, lights=[PointLight((0, 0, 1), 1.0, name="wall")])
    with pytest.raises(ValueError, match="duplicate name 'lamp'"):
        lit(a, lights=[PointLight((0, 0, 1), 1.0, name="lamp"), PointLight((0, 0, 2), 1.0, name="lamp")])


def test_scene_level_errors():
    with pytest.raises(ValueError, match="no surfaces"):
        Scene([], [PointLight((0, 0, 1), 1.0)])
    with pytest.raises(ValueError, match="no light"):
        Scene([Surface(SQUARE)])
    with pytest.raises(ValueError, match=r"surfaces\[1\].*not a Surface"):
        lit(Surface(SQUARE), "floor")
    with pytest.raises(ValueError, match=r"point_lights\[0\].*not a PointLight"):
        Scene([Surface(SQUARE)], [(0, 0, 1)])
    sc = lit(Surface(SQUARE, name="floor"))
    with pytest.raises(ValueError, match="no surface named 'ceiling'"):
        sc.surface_index("ceiling")
    with pytest.raises(ValueError, match="out of range"):
        sc.surface_index(3)
    with pytest.raises(ValueError, match="scale factor"):
        sc.scaled(-1.0)


def test_scaled_scene_keeps_radiosity_units_float64():
    sc = lit(Surface(SQUARE, name="floor"))
    big = sc.scaled(2.0)
    assert big.surfaces[0].area == pytest.approx(4.0, rel=tol("float64", "geometry"))
    # irradiance I / r^2 is unchanged when r doubles and I quadruples
    assert big.point_lights[0].intensity[0] == pytest.approx(4.0, rel=tol("float64", "geometry"))
