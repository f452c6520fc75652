"""Coplanar surfaces are not each other's occluders: thin strips crossing in one plane (float32 and float64).

The Cabin's window frames are 1 cm strips (muntins) that cross in one plane, all facing the room: a triangle
lying in the receiver's plane and facing its way is a coincident surface, not a contact occluder, or each strip
would shade the other over their overlap where the exact shadow (``reference.exact``, the exact backend,
discontinuity meshing's shadow regions) says wholly lit. The reference for each testing point is
``reference.exact.point_visibility`` (a point light: 0 or 1, so ray's sampling error is nil and the answers must
be equal); the underside of a plate lying on the receiver (facing it, gap 0) still blocks (see
tests/test_energy.py).
"""

from __future__ import annotations

import numpy as np
import pytest

import wavjax as wj
from wavjax.reference import exact as ref
from wavjax.scenes.primitives import rectangle
from wavjax.solver import Solver
from wavjax.visibility import culling


def _strips() -> wj.Scene:
    """A 1 cm horizontal and a 1 cm vertical strip crossing in the plane y = 0 (normal -y), beside a wall
    part in the same plane, a post standing in front of the wall (a real occluder) and a point light."""
    h = rectangle((0.5, 0.0, 0.5), (0.5, 0, 0), (0, 0, 0.005), reflectance=(0.5,) * 3, name="h")
    v = rectangle((0.45, 0.0, 0.5), (0.005, 0, 0), (0, 0, 0.5), reflectance=(0.5,) * 3, name="v")
    wall = rectangle((0.5, 0.0, 0.25), (0.5, 0, 0), (0, 0, 0.245), reflectance=(0.5,) * 3, name="wall")
    post = rectangle((0.7, -0.3, 0.5), (0, 0.05, 0), (0, 0, 0.5), reflectance=(0.5,) * 3, name="post")
    for s in (h, v, wall):
        assert np.allclose(s.normal, (0, -1, 0))
    return wj.Scene([h, v, wall, post], [wj.PointLight((0.3, -1.0, 0.8), (10.0,) * 3, name="light")])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("visibility", ["ray", "exact"])
def test_crossing_strips_do_not_shade_each_other(visibility, dtype):
    """Root links of the strips and the wall from the point light: the backend's V at every quadrature node and
    testing point equals the exact segment test against the other surfaces (0 / 1, no sampling error)."""
    scene = _strips()
    s = Solver(scene, wj.SolverConfig(basis="M2", visibility=visibility, dtype=dtype))
    light = scene.point_lights[0].position
    blocked_somewhere = 0
    for i in range(3):  # h, v, wall
        r = s.h.roots[[i]]
        V = s._visibility(None, r, 0, light_pos=light)[0]
        # the solver's own points (testing points a hair inside the patch), reconstructed as _visibility does
        st = np.concatenate([s.st_q, 0.5 + (s.st_t - 0.5) * (1.0 - 2e-4)])
        x = s._points(r, st)[0]
        others = [scene.surfaces[j].vertices for j in range(len(scene.surfaces)) if j != i]
        want = ref.point_visibility(x, light, others)
        np.testing.assert_array_equal(V, want, err_msg=f"{visibility} {dtype}: {scene.surfaces[i].name}")
        blocked_somewhere += int(np.sum(want == 0))
    assert blocked_somewhere > 0  # the post's shadow is seen: the test would catch a backend that lights all


def test_culling_keeps_a_coplanar_face_looking_at_the_receiver_only():
    """shaft_candidates (float64): of two triangles lying on the receiver, the one facing it (a plate's underside)
    is a contact occluder, the one facing the receiver's way (a coincident surface) is not."""
    floor = np.array([[0.0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]])  # normal +z
    up = np.array([[0.5, 0.5, 0], [1.0, 0.5, 0], [0.5, 1.0, 0]])  # counter-clockwise from +z: faces +z
    down = up[::-1].copy()  # faces -z, into the floor
    tris = np.stack([up, down])
    keep = culling.shaft_candidates(np.array([1.0, 1.0, 2.0]), floor, tris, np.array([10, 11]))
    assert keep.tolist() == [11]
