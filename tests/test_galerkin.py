"""Tests of wavjax.galerkin (stored-link refine / solve / re-refine). All float64.

References: the furnace's closed form B = E / (1 - rho) (reference.exact.furnace_radiosity), the
progressive shooting solve of the same scene at the same eps (the two modes share the oracle and the
kernels), the energy balance, and centred finite differences through ``wj.freeze``.
"""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import wavjax as wj
from wavjax.config import ConfigError
from wavjax.convergence import ConvergenceWarning
from wavjax.galerkin import GalerkinSolver
from wavjax.reference.converged import relative_l2
from wavjax.reference.exact import furnace_radiosity
from wavjax.scenes import box_faces, figure2_point, furnace_box, rectangle

TOL = {
    "furnace": 1e-2,  # max relative error of B over every surface vs E / (1 - rho) (the 1 %)
    "modes_exact": 1e-10,  # direct light only (no interreflection between links): both modes identical
    "modes": 3e-2,  # relative L2 per surface between the modes, 3 eps at eps = 1e-2 (the oracle's tolerance)
    "balance": 1e-8,  # emitted - absorbed - escaped, relative to emitted (solved to a 1e-11 residual)
    "freeze": 1e-8,  # frozen B at the scene's values vs the galerkin solution (the same operator)
    "fd": 1e-7,
    # |power delivered per unit radiosity / area - 1| of every leaf of a closed box: the links integrated over the
    # receiver (power_kernel.RECEIVER_SIDE) are accurate to ~1e-8 of their power, not exact (measured 1.3e-8 at
    # eps 1e-4; two emitter rules per leaf give 1.3e-5)
    "row_sums": 1e-7,
    "row_sums_emitter_side": 1e-13,  # every link over the emitter, one rule: sum_R F(y -> R) = 1 at every node y
}


def _closed_room() -> wj.Scene:
    """A closed 2 m box (inward faces), a box on the floor, a square lamp just under the ceiling."""
    faces = box_faces((0, 0, 0), (2, 2, 2), inward=True, prefix="", reflectance=(0.6, 0.5, 0.4))
    faces += box_faces(
        (0.7, 0.7, 0), (1.3, 1.3, 0.6), inward=False, prefix="cube_", reflectance=(0.5,) * 3, skip=("bottom",)
    )
    faces.append(
        rectangle((1, 1, 1.99), (0.25, 0, 0), (0, -0.25, 0), reflectance=(0, 0, 0), emission=(50,) * 3, name="lamp")
    )
    return wj.Scene(faces, name="closed_room")


@cache
def _pair(name: str):
    scene = {"figure2_point": figure2_point, "closed_room": _closed_room}[name]()
    out = {}
    for method in ("shooting", "galerkin"):
        cfg = wj.SolverConfig(
            method=method, dtype="float64", eps=1e-2, min_area=1e-2, shoot_tol=1e-5, record_links=True
        )
        out[method] = wj.solve(scene, cfg)
    return scene, out


def test_method_is_validated():
    with pytest.raises(ConfigError, match="method"):
        wj.SolverConfig(method="radiosity")
    assert wj.SolverConfig().method == "shooting"
    with pytest.raises(ConfigError, match="linear"):
        GalerkinSolver(figure2_point(), wj.SolverConfig(method="galerkin"), linear="lu")


@pytest.mark.parametrize("rho", [0.5, 0.99, 0.999])
def test_furnace_krylov_float64(rho):
    # eps 1e-4: a closed box multiplies a per-bounce transport error by 1 / (1 - rho) = 1000 at rho 0.999
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-4, min_area=1e-3)
    sol = wj.solve(furnace_box(rho=rho), cfg)
    ref = furnace_radiosity(1.0, rho)
    for i in range(6):
        B = sol.radiosity(sol.surface_points(i, 7), i)
        assert np.max(np.abs(B / ref - 1.0)) < TOL["furnace"], (rho, i)
    s = sol.stats
    assert s["converged"] and s["method"] == "galerkin" and s["galerkin"]["linear_solver"] == "gmres"
    emitted = np.asarray(s["emitted_power"])
    assert np.all(np.abs(np.asarray(s["balance_residual"])) <= TOL["balance"] * emitted)
    # a closed box loses and creates (almost) nothing: per-leaf power rows sum to one within TOL["row_sums"], the
    # LEVEL rows move at most exact_power.LEVEL_SHARE * eps = 1e-4 of the emitted power
    assert np.all(np.abs(np.asarray(s["escaped_power"])) <= 1e-4 * emitted)


@pytest.mark.parametrize("level", [False, True])
def test_furnace_power_rows_sum_to_one_float64(level, monkeypatch):
    """Every leaf of a closed box sends all its power somewhere: the frozen operator's columns (power delivered
    to every receiver per unit radiosity of one leaf, rho = 1) sum to the leaf's area. Reference: the exact
    identity sum over the receivers of F(y -> R) = 1 at every point y of a closed box."""
    from wavjax import exact_power, power_kernel

    monkeypatch.setattr(exact_power, "LEVEL_ROWS", level)
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-4, min_area=1e-3)
    solver = GalerkinSolver(furnace_box(rho=0.5), cfg)
    solver.run()
    fr, h = solver.frozen, solver.h
    op, n = fr.op, len(fr.leaves)
    power = jnp.broadcast_to(fr.leaf_power[:, :, None], (fr.NL, fr.n2, 3))  # P(X) = sum_a leaf_power[l, a] X[l, a]
    Z = np.asarray(op._transport_T(power, jnp.ones((6, 3), fr.dtype)))[:n, 0, 0]
    sums = Z / np.sqrt(h.area[fr.leaves])  # power delivered per unit radiosity of each leaf, over its area
    A = h.area[fr.leaves]
    if not level:
        assert np.max(np.abs(sums - 1)) < TOL["row_sums"]
    # a LEVEL row is exact for the emitter's function at its own level: unit radiosity on every surface
    surf = h.surface[fr.leaves]
    per_surface = np.bincount(surf, A * sums) / np.bincount(surf, A)
    assert np.max(np.abs(per_surface - 1)) < TOL["row_sums"]
    if not level:  # the same power links, every one integrated over the emitter by one rule: sums exact
        exact, src, rec, rule, _ = exact_power.gather(solver.links)
        assert exact.all()  # nothing occludes: every area link delivers its power links' power
        monkeypatch.setattr(power_kernel, "RECEIVER_SIDE", False)
        rows = exact_power.power_rows(h, src, rec, rule, h.k, h.q)
        p = rows[:, 0] * np.sqrt(h.area[src] * h.area[rec])
        u, inv = np.unique(src, return_inverse=True)
        assert np.max(np.abs(np.bincount(inv.ravel(), p) / h.area[u] - 1)) < TOL["row_sums_emitter_side"]


@pytest.mark.slow  # a closed room solved in both modes (or three linear solvers compiled)
def test_jacobi_and_bicgstab_agree_with_gmres_float64():
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-2, min_area=1e-2)
    sols = {lin: GalerkinSolver(furnace_box(rho=0.9), cfg, linear=lin).run() for lin in ("gmres", "bicgstab", "jacobi")}
    pts = sols["gmres"].surface_points(0, 5)
    B = {lin: s.radiosity(pts, 0) for lin, s in sols.items()}
    assert np.max(np.abs(B["bicgstab"] / B["gmres"] - 1)) < 1e-8
    assert np.max(np.abs(B["jacobi"] / B["gmres"] - 1)) < 1e-8


def test_modes_agree_figure2_point_float64():
    scene, sol = _pair("figure2_point")
    for i, srf in enumerate(scene.surfaces):
        pts = sol["shooting"].surface_points(i, 8)
        a, b = sol["shooting"].radiosity(pts, i), sol["galerkin"].radiosity(pts, i)
        assert relative_l2(b, a) < TOL["modes_exact"], srf.name


@pytest.mark.slow  # a closed room solved in both modes (or three linear solvers compiled)
def test_modes_agree_closed_room_float64():
    scene, sol = _pair("closed_room")
    for i, srf in enumerate(scene.surfaces):
        if srf.is_emitter:
            continue
        pts = sol["shooting"].surface_points(i, 8)
        a, b = sol["shooting"].radiosity(pts, i), sol["galerkin"].radiosity(pts, i)
        assert relative_l2(b, a) < TOL["modes"], srf.name
    for method in ("shooting", "galerkin"):  # energy balance reported in both modes
        s = sol[method].stats
        emitted = np.asarray(s["emitted_power"])
        assert np.all(np.abs(np.asarray(s["balance_residual"])) <= TOL["balance"] * emitted), method
    g = sol["galerkin"].stats
    assert g["converged"] and g["passes"] >= 2 and g["unshot_power"] == [0.0, 0.0, 0.0]
    assert g["stored_links"] == g["links"] > 0 and g["link_bytes"] > 0


@pytest.mark.slow  # a closed room solved in both modes (or three linear solvers compiled)
def test_freeze_galerkin_solution_float64():
    scene, sol = _pair("closed_room")
    gal = sol["galerkin"]
    fr = wj.freeze(gal)  # no record_links needed: a galerkin solve stores its links
    assert fr.linear == "gmres"
    pts = gal.surface_points("bottom", 6)
    probe = fr.locate(pts, "bottom")
    B = np.asarray(fr.radiosity(probe))
    ref = gal.radiosity(pts, "bottom")
    assert np.max(np.abs(B - ref)) < TOL["freeze"] * np.max(np.abs(ref))
    E0 = jnp.asarray(np.stack([s.emission for s in scene.surfaces]))
    rho0 = jnp.asarray(np.stack([s.reflectance for s in scene.surfaces]))
    lamp, floor = scene.surface_index("lamp"), scene.surface_index("bottom")

    def f(e, r_floor):  # lamp emission and floor reflectance, both strictly inside their valid ranges
        return jnp.sum(fr.radiosity(probe, emission=E0.at[lamp].set(e), reflectance=rho0.at[floor].set(r_floor)))

    check_grads(f, (jnp.asarray([50.0, 40.0, 30.0]), jnp.asarray([0.6, 0.5, 0.4])), order=1, modes=("rev", "fwd"))
    # linear in E (the lamp is the only emitter): the gradient dotted with e is the sum itself
    e, r = jnp.asarray([50.0] * 3), rho0[floor]
    g = np.asarray(jax.grad(f)(e, r))
    assert abs(float(g @ np.asarray(e)) - float(f(e, r))) < TOL["fd"] * float(f(e, r))


def test_freeze_refuses_galerkin_solution_without_links():
    _, sol = _pair("figure2_point")
    gal = sol["galerkin"]
    empty = wj.Solution(gal.scene, gal.config, gal.hierarchy, gal.stats, links=[])
    with pytest.raises(ValueError, match="no stored links"):
        wj.freeze(empty)


def test_split_full_matches_split_regular_float64():
    from wavjax.galerkin import _split_full
    from wavjax.hierarchy import Hierarchy

    scene = furnace_box(rho=0.5)
    a, b = Hierarchy(scene, 3, 3), Hierarchy(scene, 3, 3)
    for h in (a, b):
        h.B[: h.size] = np.random.default_rng(1).normal(size=(h.size, 9, 3))
        h.U[: h.size] = 2 * h.B[: h.size]
    nodes = np.array([0, 2, 5])
    for i in nodes:
        a.split_regular(int(i))
    _split_full(b, nodes)
    assert a.size == b.size and b.support[-1] is None and len(b.support) == b.size
    for name in a._array_names():
        x, y = getattr(a, name)[: a.size], getattr(b, name)[: b.size]
        assert np.allclose(x, y, rtol=1e-14, atol=1e-14), name


def test_patch_budget_stops_unconverged_float64():
    cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=1e-4, min_area=1e-3, max_patches=40)
    with pytest.warns(ConvergenceWarning, match="max_patches"):
        sol = wj.solve(furnace_box(rho=0.5), cfg)
    s = sol.stats
    assert not s["converged"] and s["stop_reason"] == "max_patches" and s["unrefined_links"] > 0
    assert s["patches"] <= 40 + 4


def test_idle_links_skip_the_recheck_float64(monkeypatch):
    """float64, closed room with a box (M1): links that see nothing of their emitter (V = 0 at every quadrature
    and testing point) are not re-checked by the later oracle passes (``galerkin.SKIP_IDLE``), and skipping them
    changes nothing: the same passes, patches, links and refinement, B to 1e-12 of the largest (the operator
    drops these links anyway; only the order of the stored links differs) and the same energy balance."""
    from wavjax import galerkin

    cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype="float64", eps=5e-2, min_area=5e-2)
    out = {}
    for skip in (False, True):
        monkeypatch.setattr(galerkin, "SKIP_IDLE", skip)
        out[skip] = wj.solve(_closed_room(), cfg)
    a, b = out[False], out[True]
    assert a.stats["galerkin"]["idle_links"] == 0 and b.stats["galerkin"]["idle_links"] > 0
    for key in ("passes", "patches", "links", "converged"):
        assert a.stats[key] == b.stats[key], key
    n = a.hierarchy.size
    Ba, Bb = a.hierarchy.B[:n], b.hierarchy.B[:n]
    assert np.max(np.abs(Ba - Bb)) <= 1e-12 * np.max(np.abs(Ba))
    np.testing.assert_allclose(b.stats["balance_residual"], a.stats["balance_residual"], atol=1e-12 * 50 * 0.25)
