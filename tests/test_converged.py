"""Converged references (wavjax.reference.converged): sample points, the eps-halving check, the cache, errors.

All solves here run in float64 (the reference always does); tolerances are stated per test.
"""

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax import scenes
from wavjax.reference.converged import (
    NotConvergedError,
    converged_reference,
    exact_reference,
    relative_l2,
    sample_points,
    scene_digest,
)
from wavjax.reference.exact import exact_direct_radiosity

ARITH = tol("float64", "arith")
CONVERGED_REF = tol("float64", "converged_ref")
SPLIT_DIRECT_ABS = tol("float64", "split_direct_abs")


def test_sample_points_match_solution_grid():
    scene = scenes.figure2_area()
    sol = wj.solve(scene, wj.SolverConfig(basis="M1", eps=0.5))
    pts = sample_points(scene, ["floor", "light"], 7)
    np.testing.assert_array_equal(pts["floor"], sol.surface_points("floor", 7))
    np.testing.assert_array_equal(pts["light"], sol.surface_points("light", 7))
    assert pts["floor"].shape == (49, 3)


def test_sample_points_bad_input_names_culprit():
    scene = scenes.figure2_point()
    with pytest.raises(ValueError, match="n \\(sample points per axis\\)"):
        sample_points(scene, ["floor"], 0)
    with pytest.raises(ValueError, match="no surface named 'ceiling'"):
        sample_points(scene, ["ceiling"], 4)
    with pytest.raises(ValueError, match="listed twice"):
        sample_points(scene, ["floor", 0], 4)


def test_scene_digest_changes_with_any_input():
    a = scene_digest(scenes.figure2_point())
    assert a == scene_digest(scenes.figure2_point())
    assert a != scene_digest(scenes.figure2_point(intensity=10.5))
    assert a != scene_digest(scenes.figure2_point(angle=24.0))


def test_exact_reference_is_exact_direct():
    scene = scenes.figure2_point()
    ref = exact_reference(scene, ["floor"], 6)
    np.testing.assert_array_equal(ref.values["floor"], exact_direct_radiosity(scene, "floor", ref.points["floor"]))
    assert ref.kind == "exact" and ref.converged


def test_split_direct_single_plane_is_exact(tmp_path):
    # float64. A single plane under a point light has no indirect light: the reference is the exact direct light
    # to rounding, and halving eps changes nothing.
    scene = scenes.open_plane_point()
    ref = converged_reference(scene, ["plane"], 8, eps=1e-2, min_area=1e-2, cache_dir=tmp_path)
    exact = exact_direct_radiosity(scene, "plane", ref.points["plane"])
    np.testing.assert_allclose(ref.values["plane"], exact, rtol=ARITH, atol=SPLIT_DIRECT_ABS)
    assert ref.converged and ref.change < ARITH


def test_furnace_reference_converges_to_closed_form(tmp_path):
    # float64. Closed box rho = 0.5, E = 1: B = 2 everywhere. Every face emits and reflects, so the direct part
    # cannot be split off (checked), and the reference is the solver's whole answer.
    scene = scenes.furnace_box(rho=0.5, emission=1.0)
    kw = dict(basis="M2", eps=1e-3, min_area=1e-2, shoot_tol=1e-5, tol=1e-2, cache_dir=tmp_path)
    with pytest.raises(ValueError, match="emitting surface 'bottom' reflects"):
        converged_reference(scene, [0, 3], 6, **kw)
    ref = converged_reference(scene, [0, 3], 6, split_direct=False, **kw)
    assert ref.converged and ref.change < CONVERGED_REF
    # shoot_tol 1e-5 leaves at most rho x 1e-5 of the radiosity unshot; the discretisation adds the rest
    assert relative_l2(ref.stacked(), np.full_like(ref.stacked(), 2.0)) < CONVERGED_REF


def test_cache_hit_refresh_and_key(tmp_path):
    scene = scenes.figure2_point()
    kw = dict(eps=3e-2, min_area=1e-2, cache_dir=tmp_path)
    a = converged_reference(scene, ["floor"], 5, **kw)
    assert not a.from_cache and a.path.exists()
    b = converged_reference(scene, ["floor"], 5, **kw)
    assert b.from_cache and b.path == a.path
    np.testing.assert_array_equal(a.values["floor"], b.values["floor"])
    assert b.change == a.change
    c = converged_reference(scene, ["floor"], 5, **kw, refresh=True)
    assert not c.from_cache
    d = converged_reference(scene, ["floor"], 5, **{**kw, "eps": 2e-2})
    assert d.path != a.path
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_not_converged_raises_or_flags(tmp_path):
    # float64. Figure 2(b) from the solver alone at eps = 0.02 and 0.01 (23 and 43 patches in M3): the floor's
    # radiosity changes, and with a tolerance of 1e-12 the check cannot pass.
    scene = scenes.figure2_area()
    kw = dict(eps=0.02, min_area=1e-2, tol=1e-12, split_direct=False, cache_dir=tmp_path)
    with pytest.raises(NotConvergedError, match="not converged: halving eps=0.02"):
        converged_reference(scene, ["floor"], 5, **kw)
    ref = converged_reference(scene, ["floor"], 5, **kw, strict=False)
    assert not ref.converged and ref.change > 1e-12 and ref.from_cache


def test_bad_tolerance(tmp_path):
    with pytest.raises(ValueError, match="tol"):
        converged_reference(scenes.figure2_point(), ["floor"], 4, tol=-1.0, cache_dir=tmp_path)
