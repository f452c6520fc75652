"""Power links of partly occluded links (``exact_power.visible_fraction``, the oracle's scaled power links).
All float64.

References: the form factor from each receiver quadrature node to the emitter polygon by Lambert's formula on
the polygon's corners (``energy.lambert_form_factor``, independent of the support edges), and the frozen
transport's replay of a shooting solve with an occluder.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax import exact_power, scenes
from wavjax.energy import lambert_form_factor
from wavjax.hierarchy import Hierarchy
from wavjax.quadrature import gauss_square
from wavjax.scene import Scene, Surface
from wavjax.supports import SupportEdges
from wavjax.transport import freeze

ARITH = tol("float64", "arith")
REPLAY = tol("float64", "frozen_replay")


def _pair():
    """A unit square floor (z = 0, up) under a triangle facing down at z = 0.5 (a masked support)."""
    floor = Surface(vertices=np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]), reflectance=(0.5,) * 3)
    tri = np.array([[0.2, 0.1, 0.5], [0.3, 0.9, 0.5], [0.9, 0.4, 0.5]])
    light = Surface(vertices=tri, reflectance=(0.0,) * 3, emission=(1.0,) * 3)
    return Scene([floor, light]), tri


def test_visible_fraction_is_the_form_factor_weighted_mean_of_V_float64(x64, rng):
    """float64: s = sum w V F / sum w F over the receiver's quadrature nodes, F from each node to the
    triangle emitter (Lambert on its corners); V = 1 gives 1, V = 0 gives 0, a constant c gives c."""
    scene, tri = _pair()
    h = Hierarchy(scene, 2, 3)
    sup = SupportEdges(h)
    r, e = h.roots[[0]], h.roots[[1]]
    st_q, w_q = gauss_square(3)  # the hierarchy's receiver rule (the floor is whole: masks are ones)
    x = h.origin[r] + st_q[:, :1] * h.u[r] + st_q[:, 1:] * h.v[r]
    F = lambert_form_factor(x, np.array([0.0, 0, 1]), tri)
    V = rng.uniform(0, 1, (1, len(st_q)))
    want = np.sum(w_q * F * V[0]) / np.sum(w_q * F)
    got = exact_power.visible_fraction(h, sup, r, e, V, st_q, w_q)
    assert abs(got[0] - want) <= ARITH * abs(want)
    for c in (0.0, 0.37, 1.0):
        s = exact_power.visible_fraction(h, sup, r, e, np.full((1, len(st_q)), c), st_q, w_q)
        assert abs(s[0] - c) <= ARITH, (c, s)


@pytest.mark.slow  # a 2-shot solve, a freeze and a save/load: 28 s of CPU, 180 s on a shared machine at load 14
def test_partly_occluded_power_links_replay_and_survive_save_float64(tmp_path):
    """float64, M1, the RGB cube under area lights (ray visibility, 2 shots): partly occluded links get power
    links scaled by their visible fraction (0 < s < 1); the frozen transport's replay reproduces the solve,
    and a saved and loaded solution keeps the scales and freezes to the same blocks."""
    import warnings

    from wavjax.solution import Solution

    cfg = wj.SolverConfig(basis="M1", eps=3e-2, min_area=2e-2, max_shots=2, record_links=True, dtype="float64")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 2 shots: not converged
        sol = wj.solve(scenes.cube_rgb("area"), cfg)
    scale = np.concatenate([sl.power_scale for sl in sol.links])
    assert np.any((scale > 0) & (scale < 0.9)), scale.min()
    assert np.all((scale > 0) & (scale <= 1 + 1e-6)), (scale.min(), scale.max())  # ray fractions are float32
    fr = freeze(sol)
    _, B = fr.replay()
    ref = sol.hierarchy.B[fr.leaves]
    assert np.abs(np.asarray(B) - ref).max() <= REPLAY * np.abs(ref).max()
    sol.save(tmp_path / "cube")
    loaded = Solution.load(tmp_path / "cube")
    for a, b in zip(sol.links, loaded.links, strict=True):
        np.testing.assert_array_equal(a.power_scale, b.power_scale)
    np.testing.assert_array_equal(np.asarray(freeze(loaded).K), np.asarray(fr.K))
