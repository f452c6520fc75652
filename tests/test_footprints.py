"""Contact footprints (wavjax.footprints): detection, the supports that leave them out, and the power booked."""

import numpy as np
import pytest
import shapely

import wavjax as wj
from wavjax.config import ConfigError
from wavjax.convergence import ConvergenceWarning
from wavjax.footprints import find_footprints
from wavjax.hierarchy import Hierarchy
from wavjax.scene import Scene, SceneError
from wavjax.scenes import cornell_box
from wavjax.scenes.primitives import box_faces

LO, HI = (0.3, 0.35, 0.0), (0.65, 0.7, 0.4)  # the block's corners: footprint 0.35 x 0.35 on the floor


def _room(emit="room_top", block=True, skip=("bottom",), lo=LO, hi=HI, extra=()):
    room = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="room_", reflectance=(0.5,) * 3)
    room = [wj.Surface(s.vertices, s.reflectance, (1.0,) * 3 if s.name == emit else 0.0, s.name) for s in room]
    faces = box_faces(lo, hi, inward=False, prefix="block_", reflectance=(0.5,) * 3, skip=skip) if block else []
    return Scene(room + faces + list(extra), name="block_room")


def _rotated_block(corner, size=0.2, height=0.3, skip_bottom=True):
    """A block turned by 45 degrees about z whose west corner is ``corner``: its edge there is vertical."""
    c = np.asarray(corner, float)
    d = size / np.sqrt(2)
    ring = np.array([c, c + (d, -d, 0), c + (2 * d, 0, 0), c + (d, d, 0)])  # counter-clockwise from above
    up = np.array([0, 0, height])
    faces = [wj.Surface(ring + up, 0.5, 0.0, "rot_top")]
    for i in range(4):
        a, b = ring[i], ring[(i + 1) % 4]
        faces.append(wj.Surface(np.array([a, b, b + up, a + up]), 0.5, 0.0, f"rot_side{i}"))
    if not skip_bottom:
        faces.append(wj.Surface(ring[::-1], 0.5, 0.0, "rot_bottom"))
    return faces


def test_block_on_floor_is_found_with_its_area():
    """float64 geometry: the floor loses the block's footprint, 0.35 x 0.35, and nothing else is cut."""
    sc = _room()
    fp = find_footprints(sc)
    assert len(fp.cuts) == 1
    cut = fp.cuts[0]
    assert sc.surfaces[cut.surface].name == "room_bottom"
    assert set(cut.faces) == {"block_top", "block_south", "block_north", "block_west", "block_east"}
    assert cut.area == pytest.approx(0.35 * 0.35, rel=1e-12)
    assert fp.visible_area(sc)[cut.surface] == pytest.approx(1 - 0.35**2, rel=1e-12)
    st = fp.stats(sc)
    assert st["count"] == 1 and st["area"] == pytest.approx(0.1225, rel=1e-12) and st["skipped"] == 0


def test_cornell_blocks_cut_the_floor_triangles():
    """float64: both blocks of the triangle Cornell box are found, each cutting its top face's area from the
    floor triangle it stands on; the quad box loses the same area from its floor."""
    for triangles in (True, False):
        sc = cornell_box(triangles)
        fp = find_footprints(sc)
        names = {sc.surfaces[c.surface].name for c in fp.cuts}
        assert names == ({"floor_a", "floor_b"} if triangles else {"floor"})
        by = {s.name: s for s in sc.surfaces}
        top = sum(by[n].area for n in by if n.startswith(("short_top", "tall_top")))
        assert sum(c.area for c in fp.cuts) == pytest.approx(top, rel=1e-9)


def test_touching_along_an_edge_cuts_nothing_there():
    """float64: a bottomless block turned 45 degrees, one vertical edge against the west wall, cuts its
    footprint from the floor and nothing from the wall; a closed block in the same place cuts nothing."""
    sc = _room(block=False, extra=_rotated_block((0.0, 0.5, 0.0)))
    fp = find_footprints(sc)
    assert [sc.surfaces[c.surface].name for c in fp.cuts] == ["room_bottom"]
    assert fp.cuts[0].area == pytest.approx(0.2 * 0.2, rel=1e-9)
    closed = _room(block=False, extra=_rotated_block((0.0, 0.5, 0.0), skip_bottom=False))
    assert find_footprints(closed).cuts == ()


def test_open_closed_inward_and_floating_shapes_cut_nothing():
    """float64: a tube (no top, no bottom: open edges off the floor), a closed block, a bottomless block
    floating above the floor, and a bottomless box facing inward (a room of its own on the floor) cut nothing."""
    assert find_footprints(_room(skip=("bottom", "top"))).cuts == ()
    assert find_footprints(_room(skip=())).cuts == ()
    assert find_footprints(_room(lo=(0.3, 0.35, 0.1))).cuts == ()
    inward = box_faces(LO, HI, inward=True, prefix="cell_", reflectance=(0.5,) * 3, skip=("bottom",))
    assert find_footprints(_room(block=False, extra=inward)).cuts == ()


def test_degenerate_input_raises_naming_the_culprit():
    """A floor tile wholly under the block would keep no support: SceneError naming it; a bad tolerance and a
    non-scene: ValueError naming them."""
    tile = wj.Surface(np.array([[0.4, 0.45, 0], [0.5, 0.45, 0], [0.5, 0.55, 0], [0.4, 0.55, 0]]), 0.5, 0.0, "tile")
    with pytest.raises(SceneError, match="'tile'"):
        find_footprints(_room(extra=[tile]))
    with pytest.raises(SceneError, match="'tile'"):
        Hierarchy(_room(extra=[tile]), 1, 2, footprints=True)
    Hierarchy(_room(extra=[tile]), 1, 2)  # without footprints it stays whole
    for bad in (0.0, -1e-6, float("nan"), 0.5, True, "1e-6"):
        with pytest.raises(ValueError, match="rtol"):
            find_footprints(_room(), rtol=bad)
    with pytest.raises(ValueError, match="Scene"):
        find_footprints([1, 2, 3])
    with pytest.raises(ConfigError, match="footprints"):
        wj.SolverConfig(footprints="yes")


def test_supports_and_emitted_power_leave_the_footprint_out():
    """float64: the floor's root support is the unit square less the footprint (a hole); an emitting floor's
    power is E x its visible area; without footprints (the default) the floor stays whole."""
    sc = _room(emit="room_bottom")
    i = [s.name for s in sc.surfaces].index("room_bottom")
    h = Hierarchy(sc, 2, 3, footprints=True)
    sup = h.support[int(h.roots[i])]
    assert isinstance(sup, shapely.Polygon) and len(sup.interiors) == 1
    assert sup.area == pytest.approx(1 - 0.35**2, rel=1e-12)
    assert h.power(h.roots[[i]], h.B)[0] == pytest.approx(np.full(3, 1 - 0.35**2), rel=1e-12)
    h0 = Hierarchy(sc, 2, 3)
    assert h0.support[int(h0.roots[i])] is None
    assert h0.power(h0.roots[[i]], h0.B)[0] == pytest.approx(np.ones(3), rel=1e-12)


@pytest.mark.slow
def test_floor_shot_around_a_block_is_delivered():
    """float64, M1, ray visibility, one shot from the floor of a closed room with a bottomless block on it:
    the shot is the visible floor's power, and it is delivered within 1.5 % (measured -0.72 %: over-delivery;
    without footprints 22 % escapes into the block). The Monte Carlo reference (rays from the visible floor)
    agrees within the same bound. The bound is not 0.1 %: the same room with its floor tiled around the
    block (no masked support) delivers within 0.13 %, so the rest is the transport from a support with a hole."""
    cfg = wj.SolverConfig(basis="M1", dtype="float64", eps=0.03, min_area=4e-3, max_shots=1, footprints=True)
    with pytest.warns(ConvergenceWarning, match="max_shots"):
        st = wj.solve(_room(emit="room_bottom"), cfg).stats
    assert st["emitted_power"] == pytest.approx([1 - 0.35**2] * 3, rel=1e-12)
    assert st["footprints"]["count"] == 1 and st["footprints"]["area"] == pytest.approx(0.1225, rel=1e-12)
    lost = np.array(st["escaped_power"]) / np.array(st["emitted_power"])
    assert np.all(np.abs(lost) < 0.015), lost
    assert np.all(np.abs(st["energy_error"]) < 0.015), st["energy_error"]
