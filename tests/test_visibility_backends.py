"""Visibility backends: `gl` and `ray` give the same solution (float32 kernels, Figure 2 area light), and every
registered backend answers lit and umbra points (float64 solver)."""

import os

import numpy as np
import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

from conftest import tol  # noqa: E402

import wavjax as wj  # noqa: E402
from wavjax.scenes import figure2_area, furnace_box  # noqa: E402
from wavjax.scenes.primitives import rectangle  # noqa: E402
from wavjax.solver import Solver  # noqa: E402
from wavjax.visibility import backends  # noqa: E402


def _floor_values(visibility: str):
    scene = figure2_area()
    sol = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-2, visibility=visibility))
    pts = sol.surface_points("floor", 48)
    return sol, sol.radiosity(pts, "floor")


@pytest.mark.solve
def test_gl_and_ray_solutions_agree_within_2_percent():
    pytest.importorskip("OpenGL")
    sol_ray, b_ray = _floor_values("ray")
    sol_gl, b_gl = _floor_values("gl")
    rel = np.sqrt(np.sum((b_gl - b_ray) ** 2) / np.sum(b_ray**2))
    assert rel <= 0.02, rel
    assert sol_gl.stats["visibility"]["backend"] == "gl"
    assert sol_gl.stats["visibility"]["queried_points"] > 0


@pytest.mark.solve
def test_convex_room_makes_no_visibility_query_and_none_backend_is_identical():
    scene = furnace_box(rho=0.5)
    a = wj.solve(scene, wj.SolverConfig(basis="M2", visibility="ray", dtype="float64"))
    b = wj.solve(scene, wj.SolverConfig(basis="M2", visibility="none", dtype="float64"))
    assert a.stats["visibility"]["queried_points"] == 0
    assert a.stats["visibility"]["rays"] == 0
    assert a.stats["visibility"]["pairs_with_occluders"] == 0
    pts = a.surface_points(0, 10)
    np.testing.assert_array_equal(a.radiosity(pts, 0), b.radiosity(pts, 0))


# Floor z = 0 (4 x 4), a 1 x 1 plate at z = 1 over its centre, a 0.5 x 0.5 light facing down at z = 2 and a point
# light at (2, 2, 2). Rays from x to a light point cross z = 1 at their midpoint, so the umbra of the area light is
# [1.25, 2.75]^2 and a point with a coordinate outside [0.75, 3.25] sees all of it (point light: shadow [1, 3]^2).
_UMBRA = np.array([[2.0, 2.0, 0.0], [1.5, 2.5, 0.0], [2.7, 1.3, 0.0]])
_LIT = np.array([[0.3, 0.3, 0.0], [3.6, 2.0, 0.0], [0.5, 3.5, 0.0], [2.0, 3.9, 0.0]])


def _plate_scene() -> wj.Scene:
    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    plate = rectangle((2, 2, 1), (0.5, 0, 0), (0, 0.5, 0), reflectance=(0.5,) * 3, name="plate")
    light = rectangle((2, 2, 2), (0, 0.25, 0), (0.25, 0, 0), reflectance=(0, 0, 0), emission=(10,) * 3, name="light")
    return wj.Scene([floor, plate, light], [wj.PointLight((2, 2, 2), (5, 5, 5), name="bulb")], name="plate")


@pytest.mark.parametrize("name", backends.names())
def test_every_registered_backend_lit_and_umbra_float64(name):
    """Each registered backend through its protocol (``fill``): V = 1 where the whole emitter is seen, V = 0 in the
    umbra, for the area light and the point light; a backend that makes no queries leaves V = 1 everywhere."""
    scene = _plate_scene()
    cfg = wj.SolverConfig(basis="M2", visibility=name, dtype="float64")
    try:
        s = Solver(scene, cfg)
    except ImportError as e:  # a backend whose library is missing here (OpenGL for "gl")
        pytest.skip(f"visibility backend {name!r}: {e}")
    b = backends.get_backend(name)
    assert s.vis is b
    x = np.concatenate([_UMBRA, _LIT])[None]  # one link, f[1, P, 3]
    P = x.shape[1]
    want = np.concatenate([np.zeros(len(_UMBRA)), np.ones(len(_LIT))]) if b.queries else np.ones(P)
    r_idx = s.h.roots[[0]]
    need = np.array([0])
    plate = np.nonzero(s.tri_owner == 1)[0]
    for e_idx, light_pos in ((s.h.roots[[2]], None), (None, scene.point_lights[0].position)):
        if b.queries:
            V = np.ones((1, P))
            b.fill(s, V, x, e_idx, r_idx, need, [plate], np.array([len(plate)]), light_pos)
        else:  # the solver asks nothing of it: its own quadrature and testing points on the floor stay lit
            assert b.fill is None
            shooter = 2 if light_pos is None else 0
            V = s._visibility(e_idx, r_idx, shooter, light_pos=light_pos)
            want = np.ones(V.shape[1])
        assert V.dtype == np.float64
        np.testing.assert_allclose(V[0], want, rtol=0, atol=tol("float64", "backend_lit_umbra"))
