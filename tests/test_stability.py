"""Numerical stability (wavjax.studies.stability): the fast cases in float32 and float64, what the solver leaves out
(visibility queries), and a property test on random valid scenes (finite values, energy balance).

Tolerances: energy balance residual / emitted below 1e-9 in float64 and 1e-4 in float32. The solver
accumulates energy on the host in float64; float32 enters through each link's incident power and delivered
coefficients, rounded separately (measured up to 1.8e-5 on a random scene with an occluder 0.125 above the floor).
"""

import math

import numpy as np
import pytest
from conftest import tol
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import wavjax as wj
from wavjax import scenes
from wavjax.scenes import rectangle
from wavjax.studies import stability
from wavjax.studies.stability import balance_rel, markdown, run_case

BALANCE = {d: tol(d, "study_balance") for d in ("float32", "float64")}


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_scale_keeps_radiosity(dtype):
    rows = run_case("scale", dtype)
    assert len(rows) == 4
    for r in rows:
        assert r.finite and r.status == "ok", r
        assert r.balance_rel < BALANCE[dtype]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_grazing_and_degenerate_are_finite_or_clear_errors(dtype):
    rows = run_case("grazing", dtype) + run_case("degenerate", dtype)
    for r in rows:
        assert r.finite, r
        if r.status.startswith("error"):
            assert "too_thin" in r.status  # the only expected clear error names the surface
        elif r.setting.startswith("nearly parallel"):
            # measured 4.0e-9 in both dtypes: the masked quadrature weights of a 1e-4 rad wedge (host float64)
            # and the coefficient power disagree at that level; not a precision effect
            assert r.balance_rel < tol(dtype, "wedge_balance"), r
        else:
            assert r.balance_rel < BALANCE[dtype], r
    in_plane, coplanar = rows[0], rows[1]
    assert in_plane.status == "ok" and in_plane.error == 0.0  # exactly zero, both dtypes
    assert coplanar.status == "ok" and coplanar.error == 0.0
    assert "|" in markdown(rows)


def test_stiff_furnace_converges_both_dtypes():
    for dtype in ("float32", "float64"):
        (r,) = run_case("stiff", dtype, rhos=(0.9,), max_shots=600)
        assert r.finite and r.balance_rel < BALANCE[dtype], r
        # shot to convergence (stopped early, the unshot power would make B low by rho x its fraction); the
        # 1.4e-3 of the emitted power the box still loses shows as B 0.13 % low (figures/stability.md)
        assert r.status != "stopped (max_shots)" and r.error < tol(dtype, "stiff_furnace_m1"), r


def test_perpendicular_contact_matches_closed_form(monkeypatch):
    # float64: mean floor radiosity against rho E F (Howell C-14), pointwise against Lambert's formula. Only
    # this row is asserted: the case's two box settings (most of its time) are not solved here.
    skipped = []
    monkeypatch.setattr(stability, "_exact_case", lambda case, setting, *a, **kw: skipped.append(setting))
    rows = [r for r in run_case("contact", "float64") if r is not None]
    assert len(skipped) == 2 and all(s.startswith("box") for s in skipped), skipped
    perp = next(r for r in rows if r.setting.startswith("perpendicular"))
    assert (
        perp.status == "ok"
        and perp.error < tol("float64", "contact_closed_form")
        and perp.balance_rel < BALANCE["float64"]
    )


def test_unknown_case_and_dtype():
    with pytest.raises(ValueError, match="stability case 'wobble' unknown"):
        run_case("wobble", "float64")
    with pytest.raises(ValueError, match="dtype must be one of"):
        run_case("scale", "float16")


# -- what a scene does not need is left out -------------------------------------------------------------------


def test_single_plane_and_convex_room_make_no_visibility_query():
    for scene in (scenes.open_plane_point(), scenes.furnace_box(rho=0.5)):
        sol = wj.solve(scene, wj.SolverConfig(basis="M2", eps=1e-2, min_area=1e-2, max_shots=30))
        vis = sol.stats["visibility"]
        assert vis["queried_points"] == 0 and vis["rays"] == 0, (scene.name, vis)
        assert vis["pairs_with_occluders"] == 0


def test_culled_pairs_make_no_queries():
    # the occluder hangs above the light, facing down: it can never be between the light and the floor
    floor = rectangle((2, 2, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="floor")
    high = rectangle((2, 2, 3), (0, 0.5, 0), (0.5, 0, 0), reflectance=(0.5,) * 3, name="high")
    scene = wj.Scene([floor, high], [wj.PointLight((2, 2, 2), (10,) * 3, name="light")])
    sol = wj.solve(scene, wj.SolverConfig(basis="M2", eps=1e-3, min_area=1e-3))
    vis = sol.stats["visibility"]
    assert vis["points"] > 0 and vis["queried_points"] == 0 and vis["rays"] == 0
    assert vis["pairs_with_occluders"] == 0 and vis["pairs_without_occluders"] >= 2


def test_visibility_none_and_ray_identical_without_occluders():
    # float32 and float64: two facing rectangles, one emitting; nothing can occlude, so V = 1 either way
    lo = rectangle((0, 0, 0), (1, 0, 0), (0, 1, 0), reflectance=(0.5,) * 3, name="lo")
    hi = rectangle((0, 0, 1), (0, 1, 0), (1, 0, 0), reflectance=(0.3,) * 3, emission=(2,) * 3, name="hi")
    scene = wj.Scene([lo, hi])
    for dtype in ("float32", "float64"):
        cfg = wj.SolverConfig(basis="M3", eps=1e-3, min_area=1e-3, dtype=dtype)
        a, b = wj.solve(scene, cfg), wj.solve(scene, cfg.replace(visibility="none"))
        pts = a.surface_points("lo", 16)
        np.testing.assert_array_equal(a.radiosity(pts, "lo"), b.radiosity(pts, "lo"))
        assert a.stats["patches"] == b.stats["patches"] and a.stats["visibility"]["rays"] == 0


# -- property test ------------------------------------------------------------------------------------------------


@st.composite
def random_scene(draw):
    size = draw(st.floats(0.5, 5.0))
    rho = draw(st.floats(0.0, 0.95))
    floor = rectangle((0, 0, 0), (size / 2, 0, 0), (0, size / 2, 0), reflectance=(rho,) * 3, name="floor")
    surfaces = [floor]
    h = draw(st.floats(0.2, 3.0))
    x, y = draw(st.floats(-size, size)), draw(st.floats(-size, size))
    lights = []
    if draw(st.booleans()):
        lights.append(wj.PointLight((x, y, h), (draw(st.floats(0.1, 100.0)),) * 3, name="light"))
    else:
        a = draw(st.floats(0.05, 1.0))
        surfaces.append(
            rectangle(
                (x, y, h),
                (0, a, 0),
                (a, 0, 0),
                reflectance=(0,) * 3,
                emission=(draw(st.floats(0.1, 50)),) * 3,
                name="panel",
            )
        )
    if draw(st.booleans()):  # an occluder between, facing up or down, turned
        t = draw(st.floats(0.0, math.pi))
        b = draw(st.floats(0.05, 1.0))
        u, v = (b * math.cos(t), b * math.sin(t), 0), (-b * math.sin(t), b * math.cos(t), 0)
        if draw(st.booleans()):
            u, v = v, u
        surfaces.append(
            rectangle(
                (x * 0.5, y * 0.5, h * draw(st.floats(0.2, 0.8))),
                u,
                v,
                reflectance=(draw(st.floats(0, 0.9)),) * 3,
                name="occluder",
            )
        )
    return wj.Scene(surfaces, lights)


# Property test bound: the per-dtype balance of every solve (BALANCE). Hypothesis once found the float64
# counter-example pinned below (negative unshot power clamped in the stats, since fixed).


@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scene=random_scene(), basis=st.sampled_from(["M1", "M2", "M3"]), dtype=st.sampled_from(["float32", "float64"]))
def test_random_scenes_finite_and_balanced(scene, basis, dtype):
    sol = wj.solve(scene, wj.SolverConfig(basis=basis, eps=3e-2, min_area=1e-3, dtype=dtype))
    for s in scene.surfaces:
        B = sol.radiosity(sol.surface_points(s.name, 6), s.name)
        assert np.all(np.isfinite(B))  # (M2/M3 may undershoot below 0 near shadow edges: not asserted)
    assert balance_rel(sol.stats) < BALANCE[dtype]


def test_balance_regression_occluder_near_floor():
    # float64. Found by the property test: a down-facing occluder 0.125 above half of a floor, a point light at
    # its edge. M2's floor polynomial dips below zero in the shadow and shoots negative power to the
    # occluder; the stats clamped that negative unshot power to zero, leaving a residual of 1.2e-5.
    floor = rectangle((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0), reflectance=(0.5,) * 3, name="floor")
    occ = wj.Surface([[-0.5, 0, 0.125], [-0.5, 1, 0.125], [0.5, 1, 0.125], [0.5, 0, 0.125]], name="occluder")
    scene = wj.Scene([floor, occ], [wj.PointLight((0, 1, 0.5), (1, 1, 1), name="light")])
    sol = wj.solve(scene, wj.SolverConfig(basis="M2", eps=3e-2, min_area=1e-3, dtype="float64"))
    assert balance_rel(sol.stats) < BALANCE["float64"]
