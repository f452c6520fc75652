"""Office room standing in for Room 523: structure, closure, lights, determinism (float64 numpy)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

from wavjax.scene import SceneError
from wavjax.scenes.office import office_room

GEOMETRY = tol("float64", "geometry")
WALL_CONTACT = tol("float64", "wall_contact")


W, D, H = 6.0, 4.5, 2.8


@pytest.fixture(scope="module")
def area_scene():
    return office_room(seed=0, lights="area")


@pytest.fixture(scope="module")
def point_scene():
    return office_room(seed=0, lights="point")


def test_counts_and_lights(area_scene, point_scene):
    # Regression numbers of the default layout; hundreds of polygons either way.
    assert len(point_scene.surfaces) == 707 and len(point_scene.point_lights) == 4
    assert len(area_scene.surfaces) == 711 and area_scene.point_lights == []
    panels = [s for s in area_scene.surfaces if s.is_emitter]
    assert [s.name for s in panels] == [f"light{k}" for k in range(4)]
    for s in panels:
        np.testing.assert_allclose(s.normal, [0, 0, -1], atol=GEOMETRY)
        assert s.area == pytest.approx(0.36, rel=GEOMETRY)
        np.testing.assert_allclose(s.emission, 35.0, rtol=0)
        np.testing.assert_allclose(s.vertices[:, 2], H - 0.01, atol=GEOMETRY)
    for p in point_scene.point_lights:
        assert 0 < p.position[0] < W and 0 < p.position[1] < D and p.position[2] == pytest.approx(H - 0.3)
        np.testing.assert_allclose(p.intensity, 4.0, rtol=0)
    assert not any(s.is_emitter for s in point_scene.surfaces)


def test_closed_room_faces_inward_and_contains_everything(area_scene):
    s = {x.name: x for x in area_scene.surfaces}
    assert s["floor_bottom"].area == pytest.approx(W * D, rel=GEOMETRY)
    np.testing.assert_allclose(s["floor_bottom"].normal, [0, 0, 1], atol=GEOMETRY)
    np.testing.assert_allclose(s["ceiling_top"].normal, [0, 0, -1], atol=GEOMETRY)
    centre = np.array([W, D, H]) / 2
    room = [x for n, x in s.items() if n.startswith(("wall_", "floor_", "ceiling_"))]
    assert len(room) == 6
    assert sum(x.area for x in room) == pytest.approx(2 * (W * D + W * H + D * H), rel=GEOMETRY)
    for x in room:
        assert x.normal @ (centre - x.vertices.mean(axis=0)) > 0
    pts = np.concatenate([x.vertices for x in area_scene.surfaces])
    assert pts.min() >= 0.0 and np.all(pts.max(axis=0) <= [W, D, H])
    # No furniture face lies in a wall, floor or ceiling plane (no coincident, z-fighting faces).
    for x in area_scene.surfaces:
        if x.name.startswith(("wall_", "floor_", "ceiling_")):
            continue
        for axis, bound in ((0, 0.0), (0, W), (1, 0.0), (1, D), (2, 0.0), (2, H)):
            assert not np.allclose(x.vertices[:, axis], bound, atol=WALL_CONTACT), x.name


def test_furniture_is_there(area_scene):
    names = [x.name for x in area_scene.surfaces]
    for prefix in ("door_", "ws0_desk_top_", "ws3_screen_", "chair2_seat_", "shelfA_book", "meeting_top_"):
        assert any(n.startswith(prefix) for n in names), prefix
    books = {n.rsplit("_", 1)[0] for n in names if "_book" in n}
    assert len(books) >= 40  # many small occluders on the shelves


def test_seed_changes_details_not_structure():
    a, b, c = office_room(seed=1), office_room(seed=1), office_room(seed=2)
    assert [s.name for s in a.surfaces] == [s.name for s in b.surfaces]
    for x, y in zip(a.surfaces, b.surfaces, strict=True):
        np.testing.assert_array_equal(x.vertices, y.vertices)
        np.testing.assert_array_equal(x.reflectance, y.reflectance)
    assert {s.name for s in a.surfaces if not s.name.startswith("shelf")} == {
        s.name for s in c.surfaces if not s.name.startswith("shelf")
    }
    va = np.concatenate([s.vertices for s in a.surfaces if s.name.startswith("chair")])
    vc = np.concatenate([s.vertices for s in c.surfaces if s.name.startswith("chair")])
    assert not np.allclose(va, vc)


def test_options_and_errors():
    assert len(office_room(books=0).surfaces) < len(office_room(books=10).surfaces)
    big = office_room(size=(8.0, 6.0, 3.0), lights="point")
    assert max(p.position[2] for p in big.point_lights) == pytest.approx(2.7)
    with pytest.raises(SceneError, match="lights"):
        office_room(lights="spot")
    with pytest.raises(SceneError, match="size"):
        office_room(size=(3.0, 3.0, 2.0))
    with pytest.raises(SceneError, match="books"):
        office_room(books=-1)
