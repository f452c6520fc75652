"""The shooting solver (wavjax.solver) against analytic and exact references.

- two facing / perpendicular unit squares: received / emitted power of the first shot vs the
  closed-form form factors (float64, 1e-4);
- point light over an open plane: B = rho I h / r^3, M3 relative L2 within point_plane_l2 (float64, eps 1e-4);
- furnace box, rho 0.5 and 0.9: B = E / (1 - rho) within 2 % at the default eps and 0.5 % at
  eps 1e-4, in float32 and float64 (M3);
- Figure 2 area light past the turned occluder vs the exact direct radiosity (float64, no
  discontinuity meshing): relative L2 <= 5 % for M1, M2, M3;
- energy: each shot in a closed scene delivers what it shoots within 1 % at the default eps
  (tighter at eps 1e-4), and every solve balances emitted = absorbed + unshot + escaped.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.reference.exact import (
    exact_direct_radiosity,
    ff_parallel_rectangles,
    ff_perpendicular_rectangles,
    furnace_radiosity,
)
from wavjax.scenes import figure2_area, figure2_point, furnace_box, open_plane_point, rectangle


def assert_balanced(sol, dtype):
    """emitted = absorbed + unshot + escaped, per channel, relative to the emitted power."""
    s = sol.stats
    emitted = np.asarray(s["emitted_power"])
    total = np.asarray(s["absorbed_power"]) + np.asarray(s["unshot_power"]) + np.asarray(s["escaped_power"])
    np.testing.assert_allclose(total, emitted, rtol=tol(dtype, "balance"))
    assert np.all(np.abs(s["balance_residual"]) <= tol(dtype, "balance") * emitted.max())


def all_points(sol, n=12):
    return [(s.name, sol.surface_points(s.name, n=n)) for s in sol.scene.surfaces]


# --------------------------------------------------------------------------- form factors


def two_squares(kind):
    em = {
        "parallel": rectangle((0.5, 0.5, 1.0), (0, 0.5, 0), (0.5, 0, 0), reflectance=0.0, emission=1.0, name="emitter"),
        "perpendicular": rectangle(
            (0, 0.5, 0.5), (0, 0.5, 0), (0, 0, 0.5), reflectance=0.0, emission=1.0, name="emitter"
        ),
    }[kind]
    rec = rectangle((0.5, 0.5, 0.0), (0.5, 0, 0), (0, 0.5, 0), reflectance=0.5, name="receiver")
    return wj.Scene([em, rec])


@pytest.mark.parametrize("basis", ["M1", "M3"])
@pytest.mark.parametrize(
    "kind, ref",
    [("parallel", ff_parallel_rectangles(1, 1, 1)), ("perpendicular", ff_perpendicular_rectangles(1, 1, 1))],
)
def test_unit_squares_form_factor_float64(kind, ref, basis):
    """First shot: delivered / shot power = F (eps 1e-3, min_area 1e-4, no occluders)."""
    sol = wj.solve(two_squares(kind), wj.SolverConfig(basis=basis, eps=1e-3, min_area=1e-4, dtype="float64"))
    first = sol.history[0]
    assert first["shooter"] == "emitter"
    F = first["delivered"][0] / first["shot_power"][0]
    assert F == pytest.approx(ref, rel=tol("float64", "form_factor"))
    assert_balanced(sol, "float64")


# --------------------------------------------------------------------------- point light over a plane


def test_point_light_over_open_plane_M3_float64():
    sc = open_plane_point(intensity=10.0, height=1.0, size=4.0, rho=0.5)
    sol = wj.solve(sc, wj.SolverConfig(basis="M3", eps=1e-4, min_area=1e-4, dtype="float64"))
    pts = sol.surface_points("plane", n=64)
    B = sol.radiosity(pts, "plane")
    r = np.linalg.norm(pts - [0, 0, 1.0], axis=1)
    B_ref = 0.5 * 10.0 * 1.0 / r**3
    for c in range(3):
        err = np.linalg.norm(B[:, c] - B_ref) / np.linalg.norm(B_ref)
        assert err <= tol("float64", "point_plane_l2"), err
    # the exact reference agrees with the closed form (it is what the Figure 2 test relies on)
    np.testing.assert_allclose(
        exact_direct_radiosity(sc, "plane", pts)[:, 0], B_ref, rtol=tol("float64", "exact_direct_point")
    )
    # open scene: what the plane does not absorb escapes; nothing is left unshot beyond shoot_tol
    assert_balanced(sol, "float64")
    assert np.all(np.asarray(sol.stats["escaped_power"]) > 0)


# --------------------------------------------------------------------------- furnace


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("rho", [0.5, pytest.param(0.9, marks=pytest.mark.slow)])
@pytest.mark.parametrize("eps, what", [(1e-2, "furnace_default"), (1e-4, "furnace_tight")])
def test_furnace_M3(rho, dtype, eps, what, furnace_solve):
    sol = furnace_solve(rho, eps, dtype)
    B_ref = furnace_radiosity(1.0, rho)
    for name, pts in all_points(sol):
        B = sol.radiosity(pts, name)
        assert np.all(np.isfinite(B))
        np.testing.assert_allclose(B, B_ref, rtol=tol(dtype, what), err_msg=name)
    assert_balanced(sol, dtype)


# --------------------------------------------------------------------------- direct light with a shadow


@pytest.mark.parametrize("basis", [pytest.param("M1", marks=pytest.mark.slow), "M2", "M3"])
def test_figure2_area_light_vs_exact_direct_float64(basis):
    """No discontinuity meshing; eps 1e-4, min_area 1e-4, 64 visibility samples per emitter patch.

    The floor sees only the light (the occluder's top faces away from it), so the converged
    solution on the floor is the direct radiosity.
    """
    sc = figure2_area()
    cfg = wj.SolverConfig(basis=basis, eps=1e-4, min_area=1e-4, samples=64, dtype="float64", discontinuities=False)
    sol = wj.solve(sc, cfg)
    pts = sol.surface_points("floor", n=64)
    B = sol.radiosity(pts, "floor")
    B_ref = exact_direct_radiosity(sc, "floor", pts)
    err = np.linalg.norm(B - B_ref) / np.linalg.norm(B_ref)
    assert err <= tol("float64", "direct_l2"), err
    assert_balanced(sol, "float64")


# --------------------------------------------------------------------------- energy


def shot_errors(sol):
    return np.array([abs(h["delivered"][0] - h["shot_power"][0]) / h["shot_power"][0] for h in sol.history])


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_closed_scene_shots_deliver_what_they_shoot(dtype, furnace_solve):
    """Furnace (closed, M3): each shot delivers its shot power within 1 % at the default eps, tighter at 1e-4."""
    coarse, fine = furnace_solve(0.5, 1e-2, dtype), furnace_solve(0.5, 1e-4, dtype)
    assert coarse.config == wj.SolverConfig(dtype=dtype) and fine.config == wj.SolverConfig(eps=1e-4, dtype=dtype)
    e_coarse, e_fine = shot_errors(coarse), shot_errors(fine)
    assert len(e_coarse) == coarse.stats["shots"] > 6
    assert e_coarse.max() <= tol("float64", "shot_energy"), e_coarse.max()
    assert e_fine.max() < e_coarse.max()
    for sol in (coarse, fine):
        assert_balanced(sol, dtype)
        # closed: what escapes is only the shots' quadrature error
        esc = np.asarray(sol.stats["escaped_power"])
        assert np.all(np.abs(esc) <= tol("float64", "shot_energy") * np.asarray(sol.stats["emitted_power"]))


def test_absorbed_power_of_a_closed_furnace_float64():
    """At convergence a closed furnace absorbs what it emits: absorbed + unshot = emitted (escaped ~ 0)."""
    sol = wj.solve(furnace_box(rho=0.5), wj.SolverConfig(eps=1e-3, dtype="float64"))
    s = sol.stats
    np.testing.assert_allclose(
        np.asarray(s["absorbed_power"]) + np.asarray(s["unshot_power"]),
        s["emitted_power"],
        rtol=tol("float64", "shot_energy"),
    )


# --------------------------------------------------------------------------- defaults and stats


def test_default_float32_solve_runs_and_reports_stats():
    """wj.solve(scene) with the defaults (M3, float32, ray visibility) on Figure 2 with a point light."""
    sol = wj.solve(figure2_point())
    assert sol.config == wj.SolverConfig() and sol.config.dtype == "float32"
    s = sol.stats
    for key in (
        "patches",
        "links",
        "memory_bytes",
        "seconds",
        "compile_seconds",
        "shots",
        "emitted_power",
        "absorbed_power",
    ):
        assert key in s, key
    assert s["patches"] > 2 and s["links"] > 0 and s["shots"] >= 1 and s["memory_bytes"] > 0
    assert 0 <= s["compile_seconds"] <= s["seconds"]
    assert s["emitted_power"] == pytest.approx([4 * np.pi * 10.0] * 3)
    assert s["visibility"]["rays"] > 0  # the occluder is between the light and the floor
    for name, pts in all_points(sol):
        assert np.all(np.isfinite(sol.radiosity(pts, name)))
    assert_balanced(sol, "float32")
    # under the occluder's centre the floor is in shadow; far from it, lit
    B = sol.radiosity(np.array([[2.0, 2.0, 0.0], [0.2, 0.2, 0.0]]), "floor")
    assert B[0, 0] < tol("float32", "umbra_vs_lit") * B[1, 0]


def test_solve_rejects_wrong_argument_types():
    with pytest.raises(ValueError, match="wavjax.Scene"):
        wj.solve("scene.toml")
    with pytest.raises(ValueError, match="SolverConfig"):
        wj.solve(furnace_box(), {"eps": 1e-2})
