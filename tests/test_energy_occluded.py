"""The energy check on shots with occluders (wavjax.energy_occluded) and the visibility weights that made a
closed room with a box on its floor lose power (wavjax.visibility.unshot_weights).

Every test states its dtype. References: Lambert's contour formula (closed form) for the Monte Carlo
estimator, the closure of a closed room (every ray from a shooter hits some surface) for the shots.
"""

import warnings

import numpy as np
import pytest
from conftest import break_transport

import wavjax as wj
from wavjax import energy, energy_occluded, leaf_light
from wavjax import solver as solver_mod
from wavjax.quadrature import gauss_square
from wavjax.scene import Scene
from wavjax.scenes import box_faces
from wavjax.visibility import unshot_weights


def _room_with_box(E=10.0):
    """1 m closed room (inward faces, rho 0.5), the whole ceiling emits, a 0.4 x 0.4 x 0.3 box (no bottom)
    stands on the floor: every shot has an occluder."""
    faces = []
    for f in box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3):
        em = (E,) * 3 if f.name == "top" else (0, 0, 0)
        faces.append(wj.Surface(vertices=f.vertices, reflectance=f.reflectance, emission=em, name=f.name))
    faces += box_faces((0.3, 0.3, 0), (0.7, 0.7, 0.3), False, "box_", (0.5,) * 3, skip=("bottom",))
    return Scene(faces, name="room_box")


def _solve_recording(scene, cfg):
    """Solve, keeping each shot's (P_shot, delivered, reference) as the audit saw them."""
    shots = []
    solver = solver_mod.Solver(scene, cfg)
    add = solver.audit.add

    def record(P_shot, arrived, ref):
        shots.append((np.array(P_shot), np.array(arrived), ref))
        add(P_shot, arrived, ref)

    solver.audit.add = record
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sol = solver.run()
    return sol, shots, caught


def test_closest_hits_float64():
    """Ray-triangle first hits against hand-made cases: nearest of two, misses, t_min, both sides."""
    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], float)
    o = np.array([[0.2, 0.2, 0.0], [0.2, 0.2, 1.5], [0.9, 0.9, 0.0], [0.2, 0.2, 3.0], [0.2, 0.2, 1.0]])
    d = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0], [0, 0, 1.0]])
    j, t = energy_occluded.closest_hits(o, d, tris, 1e-9)
    np.testing.assert_array_equal(j, [0, 1, -1, 1, 1])  # the last starts on triangle 0: t_min skips it
    np.testing.assert_allclose(t[[0, 1, 3, 4]], [1.0, 0.5, 1.0, 1.0], rtol=0, atol=1e-12)


def test_mc_reference_matches_lambert_in_an_empty_box_float64():
    """Unoccluded closed box, ceiling shot: the Monte Carlo power into each wall agrees with Lambert's formula
    within 4 of its own standard errors, and its total is the shot's power exactly (every ray hits)."""
    box = box_faces((0, 0, 0), (1, 1, 1), inward=True, prefix="", reflectance=(0.5,) * 3)
    em = lambda f: (10.0,) * 3 if f.name == "top" else (0,) * 3  # noqa: E731
    faces = [wj.Surface(vertices=f.vertices, reflectance=f.reflectance, emission=em(f)) for f in box]
    scene = Scene(faces)
    s = solver_mod.Solver(scene, wj.SolverConfig(basis="M1", dtype="float64"))
    top = [i for i, f in enumerate(scene.surfaces) if (f.normal @ [0, 0, -1.0]) > 0.5][0]
    receivers = [i for i in range(len(faces)) if i != top]
    ref = energy_occluded.shot_reference(s, top, False, receivers, seed=3)
    P = 10.0 * 1.0
    assert ref.hit_fraction == 1.0
    np.testing.assert_allclose(ref.expected, P, rtol=1e-12)
    st, w = gauss_square(8)
    y = np.c_[st, np.ones(len(st))]  # the ceiling, z = 1, facing down
    for r in receivers:
        F = np.sum(w * energy.lambert_form_factor(y, scene.surfaces[top].normal, scene.surfaces[r].vertices))
        se = np.sqrt(ref.var_surface[r, 0])
        assert 0 < se < 0.01 * P
        assert abs(ref.per_surface[r, 0] - P * F) <= 4 * se, (r, ref.per_surface[r, 0], P * F, se)


def test_check_catches_a_perturbed_occluded_transport_float64(monkeypatch):
    """A shot with occluders (the box) is checked by Monte Carlo: its transport perturbed by 5 % is seen, the
    bookkeeping still balances, the energy error is ~5 % and the check warns."""
    cfg = wj.SolverConfig(basis="M3", eps=2e-2, min_area=1e-2, dtype="float64", max_shots=1)
    sol, shots, _ = _solve_recording(_room_with_box(), cfg)
    assert isinstance(shots[0][2], energy_occluded.MCReference)  # occluded: the Monte Carlo reference
    base = abs(sol.stats["energy_error"][0])
    break_transport(monkeypatch)
    sol, _, caught = _solve_recording(_room_with_box(), cfg)
    st = sol.stats
    em = np.max(st["emitted_power"])
    assert np.max(np.abs(st["balance_residual"])) < 1e-9 * em  # the identity cannot see it
    assert st["energy_checked"] == 1.0 and st["energy_check"]["mc_checked_shots"] == 1
    assert st["energy_check"]["mc_stderr"][0] < 1e-6  # closed, uniform emitter: every ray carries the same power
    assert st["energy_error"][0] > 0.05 - base - 1e-3
    assert any(issubclass(w.category, energy.EnergyWarning) for w in caught)


@pytest.mark.parametrize("weights", ["unshot", "area", "area_grid_v"])
def test_closed_room_with_box_wall_shots_deliver_float64(weights, monkeypatch):
    """Closed room with a box on the floor, M3, ray visibility: the wall shots (their unshot light is dark
    under and behind the box) deliver what the Monte Carlo reference expects within 0.5 % of their power
    (measured +0.17 / -0.15 / -0.16 %; the reference's standard error is 4e-10 here, all rays hit a front
    face). "area": the grid's visibility samples area-weighted instead of unshot-weighted: the same figures,
    because on the partly occluded links from inner emitter nodes V comes from rays to the node's leaves
    weighted by their light (``leaf_light.visible_leaf_light``), not from the grid. "area_grid_v": area
    weights and the grid's V there (times the leaves' rho: the code before the leaf-sampled V): the shots
    lose 2.1-2.2 %, the loss the bound is there to catch. (With the unshot-weighted grid V they delivered
    within 0.07-0.08 %.)"""
    if weights != "unshot":
        monkeypatch.setattr(
            unshot_weights, "sample_weights", lambda s, e, st, mask: np.stack([mask(int(i)) for i in e])
        )
    if weights == "area_grid_v":
        monkeypatch.setattr(
            leaf_light,
            "visible_leaf_light",
            lambda h, e_idx, x, xv, n_r, n_e, V, blocked, **kw: V * leaf_light.leaf_ratio(h, e_idx, x, n_r, n_e),
        )
    cfg = wj.SolverConfig(basis="M3", eps=2e-2, min_area=1e-2, dtype="float64", max_shots=4)
    sol, shots, _ = _solve_recording(_room_with_box(), cfg)
    assert all(isinstance(r, energy_occluded.MCReference) for _, _, r in shots)
    err = [(d[0] - r.expected[0]) / P[0] for P, d, r in shots[1:]]  # the ceiling's first shot is uniform
    assert all(np.sqrt(r.var[0]) < 1e-6 * P[0] for P, _, r in shots)
    if weights == "area_grid_v":
        assert np.min(err) < -1e-2, err  # the loss the unshot weights, or the leaf-sampled V, remove
    else:
        assert np.max(np.abs(err)) < 5e-3, err
        assert abs(sol.stats["energy_error"][0]) < 5e-3


def test_leaf_values_and_sample_weights_float64():
    """U at points of an inner node comes from the leaf containing each point; the weights are U x mask,
    clipped at zero, and the area weights (mask) where the node's samples carry no light."""
    corners = [[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]]
    quad = wj.Surface(vertices=corners, reflectance=(0.5,) * 3, emission=(1.0,) * 3)
    scene = Scene([quad])
    s = solver_mod.Solver(scene, wj.SolverConfig(basis="M1", dtype="float64"))
    h = s.h
    root = int(h.roots[0])
    kids = h.split_regular(root)
    U_kid = np.array([1.0, 2.0, 3.0, -4.0])
    h.U[kids, 0, :] = (U_kid * np.sqrt(h.area[kids]))[:, None]  # constant radiosity U_kid on each child
    centres = h.origin[kids] + 0.5 * h.u[kids] + 0.5 * h.v[kids]
    got = unshot_weights.leaf_values(h, np.full(4, root), centres)
    np.testing.assert_allclose(got[:, 0], U_kid, rtol=1e-12)
    st = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])
    p = h.origin[root] + st[:, :1] * h.u[root] + st[:, 1:] * h.v[root]
    expect = unshot_weights.leaf_values(h, np.full(4, root), p)[:, 0].clip(0) * 3  # channels summed
    w = unshot_weights.sample_weights(s, np.array([root, root]), st, lambda e: np.ones(len(st)))
    np.testing.assert_allclose(w, np.stack([expect, expect]), rtol=1e-12)
    assert np.all(w >= 0) and np.any(w == 0)
    h.U[kids] = 0.0
    w0 = unshot_weights.sample_weights(s, np.array([root]), st, lambda e: np.full(len(st), 0.5))
    np.testing.assert_array_equal(w0, np.full((1, 4), 0.5))
