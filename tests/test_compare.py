"""wavjax.compare: the Mitsuba 3 scene has wavjax's physics (skipped when Mitsuba is not installed).

Mitsuba traces in float32; the references are numpy float64 (exact direct light, the furnace's closed form)
or a float32 wavjax solve. "Within noise" means within 5 standard errors of Mitsuba's per-point mean
(each value is an average of spp independent samples), plus float32 rounding where the estimate is
deterministic (a point light's next-event estimate has no variance).
"""

import importlib.util
import os

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.compare import (
    direct_light_error,
    mitsuba_radiosity,
    run_compare,
    speed_table,
    speed_table_markdown,
    to_mitsuba_dict,
)
from wavjax.reference.converged import exact_reference, relative_l2, sample_points
from wavjax.scenes import box_faces, figure2_area, figure2_point, furnace_box

MITSUBA_FLOAT32 = tol("float32", "mitsuba_float32")
SAME_ERROR_TWICE = tol("float32", "same_error_twice")
SAME_ERROR_TWICE_ABS = tol("float32", "same_error_twice_abs")


# CI sets WAVJAX_REQUIRE_REFERENCE=1 (.ci/run): there a missing Mitsuba fails these tests instead of skipping them
needs_mitsuba = pytest.mark.skipif(
    importlib.util.find_spec("mitsuba") is None and os.environ.get("WAVJAX_REQUIRE_REFERENCE") != "1",
    reason="Mitsuba 3 not installed (pip install 'wavjax[reference]')",
)

F32 = 1e-5  # float32 rounding of Mitsuba's estimate, relative to the largest value
Z = 5.0  # standard errors allowed per point


def _within_noise(B, R, sigma):
    """Per point and channel |B - R| <= Z sigma + F32 max R."""
    allowed = Z * sigma + F32 * float(np.max(np.abs(R)))
    return np.abs(B - R) <= allowed


@needs_mitsuba
def test_point_light_direct_matches_exact():
    """Figure 2(a), float64 exact direct light on the floor: a point light is sampled deterministically."""
    scene = figure2_point()
    ref = exact_reference(scene, ["floor"], 16)
    est = mitsuba_radiosity(scene, ref.points, 2)
    B, R = est.stacked(), ref.stacked()
    assert np.all(est.stacked_stderr() <= F32 * R.max())  # nothing random on the floor but the sample position
    assert np.max(np.abs(B - R)) <= F32 * R.max()
    assert R.max() > 0 and np.any(R == 0)  # lit and shadowed points both tested


@needs_mitsuba
def test_area_light_direct_matches_exact():
    """Figure 2(b), float64 exact direct light (penumbra included) within Mitsuba's noise at 4096 spp."""
    scene = figure2_area()
    ref = exact_reference(scene, ["floor"], 10)
    est = mitsuba_radiosity(scene, ref.points, 4096, seed=3)
    B, R, s = est.stacked(), ref.stacked(), est.stacked_stderr()
    assert np.all(_within_noise(B, R, s))
    noise = float(np.linalg.norm(s) / np.linalg.norm(R))
    assert 0 < noise < 0.02
    assert relative_l2(B, R) <= 2.0 * noise + F32  # the error is the noise, not a bias
    partial = (R > 0.05 * R.max()) & (R < 0.95 * R.max())
    assert partial.sum() >= 6  # some points lie in the penumbra


@needs_mitsuba
def test_furnace_closed_form():
    """Closed box, rho 0.5, E 1 on every face: B = E / (1 - rho) = 2 everywhere (all bounces, float64 form)."""
    scene = furnace_box(rho=0.5, emission=1.0)
    pts = sample_points(scene, [s.name for s in scene.surfaces[:3]], 4)
    est = mitsuba_radiosity(scene, pts, 512, seed=1)
    B, s = est.stacked(), est.stacked_stderr()
    assert np.all(_within_noise(B, 2.0, s))
    mean_sigma = float(np.sqrt(np.sum(s**2))) / s.size
    assert abs(float(B.mean()) - 2.0) <= Z * mean_sigma


def _closed_room():
    """A 1.5 m closed room, inward faces, the whole ceiling a light (rho 0), coloured walls: no occluder."""
    faces = box_faces((0, 0, 0), (1.5, 1.5, 1.2), inward=True, prefix="", reflectance=(0.6, 0.5, 0.4))
    out = []
    for f in faces:
        top = f.name == "top"
        rho = (0.0, 0.0, 0.0) if top else (0.4, 0.4, 0.4) if f.name == "bottom" else f.reflectance
        out.append(wj.Surface(f.vertices, rho, (10.0, 10.0, 10.0) if top else (0.0, 0.0, 0.0), f.name))
    return wj.Scene(out, name="closed_room")


@needs_mitsuba
def test_closed_room_global_illumination_matches_wavjax():
    """Full global illumination (float32 wavjax M3 solve, shot to 0.1 % unshot) within Mitsuba's noise.

    Per receiver the mean over its points must agree within 5 standard errors of Mitsuba's mean plus 1 %
    (wavjax's discretisation at eps 1e-2; measured 0.1-0.45 % at these settings).
    """
    scene = _closed_room()
    recv = ["bottom", "west", "top"]
    pts = sample_points(scene, recv, 4)
    est = mitsuba_radiosity(scene, pts, 2048, seed=2)
    sol = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-2, min_area=2e-2, shoot_tol=1e-3))
    for name in recv:
        W, M, s = sol.radiosity(pts[name], name), est.values[name], est.stderr[name]
        mean_sigma = np.sqrt(np.sum(s**2, axis=0)) / len(s)
        assert np.all(np.abs(M.mean(axis=0) - W.mean(axis=0)) <= Z * mean_sigma + 0.01 * W.mean(axis=0)), name
        assert np.all(np.abs(M - W) <= Z * s + 0.03 * W.max()), name
    # what makes it global illumination: interreflection is 24-42 % of B on floor and wall here, so a solve that
    # missed a bounce would miss the 1 % above by far (Mitsuba's direct light alone: paths of length 2)
    direct = mitsuba_radiosity(scene, {n: pts[n] for n in ("bottom", "west")}, 256, seed=5, max_depth=2)
    for name, D in direct.values.items():
        assert np.all(D.mean(axis=0) < 0.8 * sol.radiosity(pts[name], name).mean(axis=0)), name


@needs_mitsuba
def test_one_sided_surfaces_and_units():
    """A floor turned upside down is black from the front and blocks the light; E becomes radiance E / pi."""
    up = wj.Surface([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], (0.5, 0.5, 0.5), name="floor")
    down = wj.Surface([[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]], (0.5, 0.5, 0.5), name="floor")
    light = [wj.PointLight((0.5, 0.5, 1.0), (4.0, 4.0, 4.0), name="lamp")]
    pts = {"floor": np.array([[0.5, 0.5, 0.0], [0.2, 0.7, 0.0]])}
    lit = mitsuba_radiosity(wj.Scene([up], light), pts, 1).values["floor"]
    expected = 0.5 * 4.0 * 1.0 / np.linalg.norm(pts["floor"] - [0.5, 0.5, 1.0], axis=1) ** 3
    np.testing.assert_allclose(lit[:, 0], expected, rtol=F32)
    # the upside-down floor's front faces away from the lamp: black (and the lamp cannot reach its back side)
    assert np.all(mitsuba_radiosity(wj.Scene([down], light), pts, 1).values["floor"] == 0.0)

    panel = wj.Surface([[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]], (0, 0, 0), (3.0, 6.0, 9.0), name="panel")
    scene = wj.Scene([up, panel])
    d = to_mitsuba_dict(scene)
    assert d["surface_1"].emitter() is not None and d["surface_0"].emitter() is None
    # the panel's own radiosity, seen from below: its emission E (the floor is black on the panel's side)
    B = mitsuba_radiosity(scene, {"panel": np.array([[0.5, 0.5, 1.0]])}, 4).values["panel"]
    np.testing.assert_allclose(B[0], [3.0, 6.0, 9.0], rtol=MITSUBA_FLOAT32)


@needs_mitsuba
def test_bad_input_named():
    scene = figure2_point()
    pts = {"floor": np.array([[1.0, 1.0, 0.0]])}
    with pytest.raises(ValueError, match="spp"):
        mitsuba_radiosity(scene, pts, 0)
    with pytest.raises(ValueError, match="off the surface"):
        mitsuba_radiosity(scene, {"floor": np.array([[1.0, 1.0, 0.5]])}, 1)
    with pytest.raises(ValueError, match="no surface named"):
        mitsuba_radiosity(scene, {"ceiling": np.array([[1.0, 1.0, 0.0]])}, 1)
    with pytest.raises(ValueError, match="variant"):
        mitsuba_radiosity(scene, pts, 1, variant="cuda_ad_rgb")
    with pytest.raises(ValueError, match="max_depth"):
        mitsuba_radiosity(scene, pts, 1, max_depth=0)


@needs_mitsuba
def test_compare_cli_writes_both_curves(tmp_path):
    """The compare run: wavjax and Mitsuba rows against one reference, a CSV, a plot and the speed table."""
    cfg = tmp_path / "cmp.toml"
    cfg.write_text(
        'generator = "figure2_point"\n[solver]\nmin_area = 1e-3\n'
        '[sweep]\nvalues = [1e-2]\nreceivers = ["floor"]\npoints = 6\nreference = "exact"\nout_dir = "out"\n'
    )
    res = run_compare(cfg, spp=[2], methods=["M2"], progress=False)
    assert [r["renderer"] for r in res.rows] == ["wavjax", "mitsuba"]
    assert res.csv.exists() and res.plot.exists() and res.plot.stat().st_size > 1000
    mitsuba = res.rows[1]
    assert float(mitsuba["l2_error"]) <= MITSUBA_FLOAT32  # a point light: Mitsuba is exact up to float32
    table = speed_table(res.rows, levels=[1e-3])
    assert table[0]["faster"] == "mitsuba" and table[0]["wavjax"] is None
    with pytest.raises(ValueError, match="methods"):
        run_compare(cfg, spp=[2], methods=["M4"], progress=False)


def test_direct_light_error_is_the_full_error_without_interreflection():
    """Figure 2(a): the floor gets only direct light, so the direct-light error is the solution's error (float32)."""
    scene = figure2_point()
    sol = wj.solve(scene, wj.SolverConfig(basis="M3", eps=1e-2, min_area=1e-3))
    e = direct_light_error(sol, ["floor"], 12)
    ref = exact_reference(scene, ["floor"], 12)
    full = relative_l2(sol.radiosity(ref.points["floor"], "floor"), ref.stacked())
    assert e["l2_error"] == pytest.approx(full, rel=SAME_ERROR_TWICE, abs=SAME_ERROR_TWICE_ABS)
    assert 0 < e["l2_error"] < 0.6 and 0 < e["max_error"] <= 1.0 + 1e-6


def test_solve_output_reference_must_be_direct(tmp_path, capsys):
    """`[output] reference` other than "direct" is refused by name, before any solve."""
    from wavjax.cli import main

    cfg = tmp_path / "run.toml"
    cfg.write_text('generator = "figure2_point"\n[output]\nreference = "mitsuba"\n')
    assert main(["solve", str(cfg), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "reference" in capsys.readouterr().err


def test_speed_table_markdown_says_who_is_faster():
    """Per level: the fastest run at or below it of each renderer, the winner and the ratio (times are rows' own)."""
    rows = [
        dict(renderer="wavjax", method="M3", setting="eps=0.01", seconds=2.0, l2_error=0.05),
        dict(renderer="wavjax", method="M3+dm", setting="eps=0.001", seconds=4.0, l2_error=0.008),
        dict(renderer="mitsuba", method="llvm_ad_rgb", setting="spp=64", seconds=0.5, l2_error=0.04),
        dict(renderer="mitsuba", method="llvm_ad_rgb", setting="spp=4096", seconds=30.0, l2_error=0.02),
    ]
    lines = speed_table_markdown({"s (exact)": rows}, levels=[0.1, 0.03, 0.01, 0.001]).splitlines()[2:]
    assert lines[0] == "| s (exact) | 10 % | 2 s (M3 eps=0.01) | 0.5 s (spp=64) | **mitsuba**, 4.0x |"
    assert lines[1] == "| s (exact) | 3 % | 4 s (M3+dm eps=0.001) | 30 s (spp=4096) | **wavjax**, 7.5x |"
    assert lines[2] == "| s (exact) | 1 % | 4 s (M3+dm eps=0.001) | not reached | **wavjax** (only one) |"
    assert lines[3] == "| s (exact) | 0.1 % | not reached | not reached | - |"
