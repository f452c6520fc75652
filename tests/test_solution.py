"""Solutions (wavjax.solution): evaluation on every surface, save/load round trip, errors.

Numeric checks in float64 against the furnace's closed form B = E / (1 - rho)
(M3, default eps: 2 %) and bit-identical radiosity after a round trip.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.hierarchy import SplitKind
from wavjax.reference.exact import furnace_radiosity
from wavjax.scene import PointLight, Scene, Surface
from wavjax.scenes import figure2_point, furnace_box, rectangle

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def furnace_solution(furnace_solve):
    sol = furnace_solve(0.5, 1e-2, "float64")  # shared with test_solver's furnace tests
    assert sol.config == wj.SolverConfig(dtype="float64")
    return sol


@pytest.fixture(scope="module")
def coarse_furnace():
    """A quick M3 furnace solve (a few levels of regular splits) for what needs a solution, not its accuracy."""
    return wj.solve(furnace_box(rho=0.5), wj.SolverConfig(dtype="float64", eps=0.1, min_area=0.05, shoot_tol=1e-2))


@pytest.mark.solve
def test_radiosity_on_points_of_each_surface_float64(furnace_solution):
    sol = furnace_solution
    B_ref = furnace_radiosity(1.0, 0.5)
    for i, s in enumerate(sol.scene.surfaces):
        pts = sol.surface_points(s.name, n=8)
        assert pts.shape == (64, 3)
        for key in (s.name, i):
            B = sol.radiosity(pts, key)
            assert B.shape == (64, 3)
            np.testing.assert_allclose(B, B_ref, rtol=tol("float64", "furnace_default"))
    # corners and edges of a face are located too
    floor = sol.scene.surfaces[0]
    B = sol.radiosity(floor.vertices, floor.name)
    np.testing.assert_allclose(B, B_ref, rtol=tol("float64", "furnace_default"))


def test_save_load_round_trip_float64(coarse_furnace, tmp_path):
    sol = coarse_furnace
    npz = sol.save(tmp_path / "furnace")
    assert npz.exists() and npz.with_suffix(".json").exists()
    back = wj.Solution.load(tmp_path / "furnace")
    assert back.config == sol.config
    assert back.stats["patches"] == sol.stats["patches"] and back.stats["shots"] == sol.stats["shots"]
    assert [s.name for s in back.scene.surfaces] == [s.name for s in sol.scene.surfaces]
    for s in sol.scene.surfaces:
        pts = sol.surface_points(s.name, n=9)
        np.testing.assert_array_equal(back.radiosity(pts, s.name), sol.radiosity(pts, s.name))
    pa, pb = sol.patch_arrays(), back.patch_arrays()
    np.testing.assert_array_equal(pa["coeffs"], pb["coeffs"])
    assert back.hierarchy.memory_bytes() == sol.hierarchy.memory_bytes()


def test_saved_file_records_the_split_kinds_float64(coarse_furnace, tmp_path):
    sol = coarse_furnace
    back = wj.Solution.load(sol.save(tmp_path / "kinds"))
    assert json.loads((tmp_path / "kinds.json").read_text())["version"] == wj.solution.FORMAT_VERSION == 3
    h = sol.hierarchy
    np.testing.assert_array_equal(back.hierarchy.kind[: h.size], h.kind[: h.size])
    assert set(h.kind[: h.size].tolist()) == {SplitKind.ROOT, SplitKind.REGULAR}


def _v2_scene() -> Scene:
    """A floor, a triangle (a polygonal support: masked quarters), a point light and a small area lamp."""
    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    tri = Surface(
        name="triangle",
        vertices=[[1.4, 1.5, 1.0], [2.7, 1.8, 1.0], [1.9, 2.7, 1.0]],
        reflectance=(0.6, 0.5, 0.4),
        emission=(0, 0, 0),
    )
    lamp = rectangle(
        (1.0, 3.0, 2.5), (0, 0.15, 0), (0.15, 0, 0), reflectance=(0, 0, 0), emission=(30.0,) * 3, name="lamp"
    )
    return Scene([floor, tri, lamp], [PointLight((2.0, 2.0, 2.0), (8.0,) * 3, name="bulb")], name="v2_fixture")


def test_format_2_file_loads_with_its_split_kinds_float64():
    """tests/data/solution_v2.* was written by the format 2 writer (split kinds implied by the matrix indices:
    0-3 regular pushes, 4-7 regular pulls, later ones special) from ``_v2_scene``; loading derives the kinds."""
    assert json.loads((DATA / "solution_v2.json").read_text())["version"] == 2
    sol = wj.Solution.load(DATA / "solution_v2")
    h = sol.hierarchy
    kind, n = h.kind[: h.size], h.size
    assert set(kind.tolist()) == set(SplitKind)
    np.testing.assert_array_equal(kind == SplitKind.ROOT, h.parent[:n] < 0)
    np.testing.assert_array_equal(kind == SplitKind.PIECE, h.push_idx[:n] >= 8)
    # masked quarters only on the triangle (the one polygonal input), and only under a masked parent
    masked = np.nonzero(kind == SplitKind.MASKED)[0]
    assert set(h.surface[masked].tolist()) == {1}
    assert all(h.support_kind(int(p)) == "masked" for p in h.parent[masked])
    assert np.all(h.pull_idx[:n][kind == SplitKind.REGULAR] < 8)
    # the bulb shot first, then the floor, the lamp, the triangle and the floor again (format 2: bulb = -1)
    shots = [(sl.shooter_kind, sl.shooter) for sl in sol.links]
    assert shots == [("light", 0), ("surface", 0), ("surface", 2), ("surface", 1), ("surface", 0)]
    assert np.all(sol.links[0].emitter == -1) and np.all(sol.links[1].emitter >= 0)


def test_format_2_file_saved_again_as_format_3_float64(tmp_path):
    """A converted format 2 solution written as format 3 loads back with the same kinds, links and arrays."""
    old = wj.Solution.load(DATA / "solution_v2")
    back = wj.Solution.load(old.save(tmp_path / "v3"))
    assert json.loads((tmp_path / "v3.json").read_text())["version"] == 3
    ho, hb = old.hierarchy, back.hierarchy
    for name in ho._array_names():
        np.testing.assert_array_equal(getattr(hb, name)[: hb.size], getattr(ho, name)[: ho.size], err_msg=name)
    assert len(back.links) == len(old.links)
    for a, b in zip(old.links, back.links, strict=True):
        assert (a.shooter_kind, a.shooter) == (b.shooter_kind, b.shooter)
        for f in ("emitter", "receiver", "V_q"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_shot_links_name_their_shooter_explicitly():
    e = np.zeros(0, np.int64)
    assert wj.solution.ShotLinks(2, e, e, np.zeros((0, 9))).shooter_kind == "surface"
    assert wj.solution.ShotLinks(0, e, e, np.zeros((0, 9)), shooter_kind="light").is_light
    with pytest.raises(ValueError, match="shooter must be an index >= 0"):
        wj.solution.ShotLinks(-1, e, e, np.zeros((0, 9)), shooter_kind="light")
    with pytest.raises(ValueError, match="shooter_kind must be one of"):
        wj.solution.ShotLinks(0, e, e, np.zeros((0, 9)), shooter_kind="lamp")


def test_round_trip_with_point_light_and_masked_surfaces_float32(tmp_path):
    """figure2_point (float32 default solve, turned occluder) keeps point lights and the stats through save/load."""
    sol = wj.solve(figure2_point(), wj.SolverConfig(eps=5e-2))
    back = wj.Solution.load(sol.save(tmp_path / "fig2"))
    assert [p.name for p in back.scene.point_lights] == ["light"]
    np.testing.assert_array_equal(back.scene.surfaces[1].vertices, sol.scene.surfaces[1].vertices)
    pts = sol.surface_points("floor", n=16)
    np.testing.assert_array_equal(back.radiosity(pts, "floor"), sol.radiosity(pts, "floor"))
    assert back.stats["shots"] == sol.stats["shots"]


def test_bad_queries_raise(coarse_furnace, tmp_path):
    sol = coarse_furnace
    with pytest.raises(ValueError, match="no surface named 'roof'"):
        sol.radiosity(np.zeros((1, 3)), "roof")
    with pytest.raises(ValueError, match="shape"):
        sol.radiosity(np.zeros((3,)), 0)
    with pytest.raises(ValueError, match="NaN or inf"):
        sol.radiosity(np.full((1, 3), np.nan), 0)
    with pytest.raises(ValueError, match="does not exist"):
        wj.Solution.load(tmp_path / "nothing")


def test_patch_arrays_describe_the_leaves(coarse_furnace):
    pa = coarse_furnace.patch_arrays()
    h = coarse_furnace.hierarchy
    n = len(pa["origin"])
    assert n == len(h.leaves()) and pa["order"] == 3
    assert pa["coeffs"].shape == (n, 9, 3) and len(pa["polygons"]) == n
    assert set(pa["surface_id"].tolist()) == set(range(6))
