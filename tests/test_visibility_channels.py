"""One visible fraction per colour channel in whole solves (exact visibility), float64.

A floor, figure2's turned occluder and a reflecting wall beside it, lit by two area lights: with a red
and a blue light the wall's unshot radiosity has channels of different shape, so its links to the floor
(shadowed by the occluder) take one V per channel (``exact.CHANNEL_V``); with two white lights the
channels are equal and the solve is bit for bit the one with a single V. The per-channel V itself is
checked against brute force in tests/test_visibility_weighted.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import wavjax as wj
from wavjax.scene import Scene
from wavjax.scenes import figure2_area, rectangle
from wavjax.visibility import exact as ex


def _scene(colour: bool) -> Scene:
    base = figure2_area()
    wall = rectangle((3.2, 2.0, 0.9), (0.0, 0.0, 0.9), (0.0, 1.0, 0.0), reflectance=(0.8,) * 3, name="wall")
    a = (40.0, 10.0, 10.0) if colour else (25.0,) * 3
    b = (5.0, 5.0, 60.0) if colour else (25.0,) * 3
    surf = [s for s in base.surfaces if s.name != "light"]
    la = rectangle((2, 2, 2.0), (0, 0.25, 0), (0.25, 0, 0), reflectance=(0, 0, 0), emission=a, name="light")
    lb = rectangle((2.7, 3.0, 2.0), (0, 0.2, 0), (0.2, 0, 0), reflectance=(0, 0, 0), emission=b, name="light2")
    return Scene(surf + [wall, la, lb], name="two_lights")


def _solve(scene, channel_v, monkeypatch):
    monkeypatch.setattr(ex, "CHANNEL_V", channel_v)
    cfg = wj.SolverConfig(basis="M3", eps=1e-2, min_area=1e-3, visibility="exact", dtype="float64")
    sol = wj.solve(scene, cfg)
    pts = sol.surface_points("floor", n=24)
    return sol, sol.radiosity(pts, "floor")


@pytest.mark.slow
def test_coloured_shooter_takes_one_v_per_channel(x64, monkeypatch):
    """float64: a red and a blue light make the wall's channels differ: its shadowed links to the floor get
    one V per channel (counted), and the floor's radiosity moves from the single-V solve, by less than the
    wall's indirect light can (1 % of the largest floor radiosity; measured 0.17-0.24 %). Both solves have
    the same small negative lobes of M3 at this eps (-2.5 % of the maximum): not a property to test."""
    scene = _scene(True)
    sol1, B1 = _solve(scene, False, monkeypatch)
    solc, Bc = _solve(scene, True, monkeypatch)
    assert sol1.stats["visibility"]["exact_channel_points"] == 0
    assert solc.stats["visibility"]["exact_channel_points"] > 0
    assert np.isfinite(Bc).all()
    assert not np.array_equal(Bc, B1)
    assert np.max(np.abs(Bc - B1)) <= 1e-2 * np.max(np.abs(B1))


@pytest.mark.slow
def test_grey_scene_is_unchanged_bit_for_bit(x64, monkeypatch):
    """float64: two white lights: equal channels everywhere, no per-channel V, the same solve bit for bit."""
    scene = _scene(False)
    sol1, B1 = _solve(scene, False, monkeypatch)
    solc, Bc = _solve(scene, True, monkeypatch)
    assert solc.stats["visibility"]["exact_channel_points"] == 0
    assert solc.stats["visibility"]["exact_weighted_points"] > 0  # the weighted (single V) path did run
    assert solc.stats["patches"] == sol1.stats["patches"]
    np.testing.assert_array_equal(Bc, B1)
