"""Exact power of unoccluded whole-to-whole area links (wavjax.exact_power). All float64.

References: the independent energy check (wavjax.energy: what each shooter sends into its receivers by
Lambert's contour formula, none of the kernels' code) and, for the frozen blocks, the solver's own
corrected coefficients (linearity in the emitter's coefficients).
"""

from __future__ import annotations

import warnings

import numpy as np

import wavjax as wj
from wavjax import exact_power
from wavjax.scene import PointLight, Scene
from wavjax.scenes.primitives import box_faces


def _box_solve(max_shots: int):
    faces = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    scene = Scene(faces, [PointLight((0.5, 0.5, 0.5), (1.0,) * 3)])
    cfg = wj.SolverConfig(basis="M3", dtype="float64", eps=1e-2, min_area=1e-2, max_shots=max_shots)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wj.solve(scene, cfg)


def test_closed_box_wall_shots_deliver_their_power_float64(x64):
    # measured (M3, eps 1e-2, min_area 1e-2, 4 shots): wall shots 1.0010-1.0011 of their power, escaped
    # -2.9e-4 of the emitted, energy_error +2.9e-4; with the quadrature's constant term 0.9895-0.9912, +2.6e-3
    sol = _box_solve(4)
    for row in sol.history[1:]:
        ratio = np.asarray(row["delivered"]) / np.asarray(row["shot_power"])
        assert np.all(np.abs(ratio - 1) < 2e-3), ratio
    emitted = np.max(sol.stats["emitted_power"])
    assert np.max(np.abs(sol.stats["escaped_power"])) / emitted < 1e-3
    assert sol.stats["energy_checked"] == 1.0
    assert np.max(np.abs(sol.stats["energy_error"])) < 1e-3


def test_frozen_blocks_deliver_the_solvers_power(x64, rng):
    """correct_blocks' row 0 applied to random emitter coefficients gives correct()'s constant coefficient."""
    sol = _box_solve(1)
    h = sol.hierarchy
    leaves = h.leaves()
    floor, ceiling = (leaves[h.surface[leaves] == i][:6] for i in (0, 1))
    e = np.repeat(floor, len(ceiling))
    r = np.tile(ceiling, len(floor))
    e, r = np.concatenate([e, floor[:3]]), np.concatenate([r, leaves[h.surface[leaves] == 2][:3]])  # + adjacent
    n2 = h.n2
    k = int(round(np.sqrt(n2)))
    V_q = np.ones((len(r), 9))
    V_q[-1, 0] = 0.5  # occluded at one node: left as the quadrature computed it
    assert exact_power.eligible(h, e, r, V_q).tolist() == [True] * (len(r) - 1) + [False]
    K0 = rng.normal(size=(len(r), n2, n2))
    K = exact_power.correct_blocks(h, e, r, V_q, K0, k, 3)
    np.testing.assert_array_equal(K[:, 1:], K0[:, 1:])
    np.testing.assert_array_equal(K[-1], K0[-1])
    assert np.all(K[:-1, 0] != K0[:-1, 0])
    saved = h.U.copy()
    ue = np.unique(e)
    h.U[ue] = rng.normal(size=(len(ue), n2, 3))
    try:
        U = h.U[e]
        dH0 = np.einsum("lab,lbc->lac", K0, U)
        _, dH = exact_power.correct(h, e, r, dH0, V_q, np.full((len(r), 3), 0.5), k, 3)
    finally:
        h.U[:] = saved
    np.testing.assert_allclose(np.einsum("lab,lbc->lac", K, U), dH, rtol=1e-10, atol=1e-12)
