"""paper_repro: config validation, the equal-time choice, and one tiny figure end to end (float32 solves)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from conftest import tol

ROOT = Path(__file__).resolve().parent.parent
# An editable install made before paper_repro/__init__.py existed maps paper_repro to a namespace package;
# the repository root first on the path finds the real package.
sys.path.insert(0, str(ROOT))

from paper_repro import SCRIPTS, cache, common  # noqa: E402

ARITH = tol("float64", "arith")


SCENE = (ROOT / "configs" / "scenes" / "figure2_point.toml").as_posix()


def _config(tmp_path: Path, experiment: str, solver: str = "eps = 0.05\nmin_area = 0.05") -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(f'scene = "{SCENE}"\n\n[solver]\nbasis = "M3"\n{solver}\n\n[experiment]\n{experiment}\n')
    return p


def test_every_script_has_a_valid_config():
    for name in SCRIPTS:
        keys = common.check_config(name)  # keys, methods, scene files, cameras: no geometry loaded
        assert keys.get("script_budget_s"), f"{name}: no script_budget_s"
        assert keys.get("methods"), f"{name}: no methods"
    exp = common.load_experiment("figure2")  # a small one, loaded for real
    assert [label for label, *_ in exp.scenes()] == ["point", "area"]


def test_bad_configs_name_the_key(tmp_path):
    with pytest.raises(ValueError, match="'colour'"):
        common.load_experiment(_config(tmp_path, 'methods = ["M3"]\ncolour = 1'))
    with pytest.raises(ValueError, match="'M9'"):
        common.load_experiment(_config(tmp_path, 'methods = ["M9"]'))
    with pytest.raises(ValueError, match="coarse"):
        common.load_experiment(_config(tmp_path, 'methods = ["M1"]\neps_list = [0.01, 0.1]\nbudget_s = 1.0'))
    with pytest.raises(ValueError, match="needs 'min_areas'"):
        common.load_experiment(_config(tmp_path, 'methods = ["M1"]'), required=("methods", "min_areas"))
    with pytest.raises(ValueError, match="nonsense"):
        common.load_experiment(_config(tmp_path, 'methods = ["M1"]\nsolver_overrides = { tiny = { nonsense = 1 } }'))


def test_parse_method():
    assert common.parse_method("M3+dm") == ("M3", True)
    assert common.parse_method("M1") == ("M1", False)
    with pytest.raises(ValueError, match="M2-dm"):
        common.parse_method("M2-dm")


def _run(eps, seconds, ok=True):
    return common.Run("M3", eps, 0.01, object() if ok else None, {"solve_seconds": seconds})


def test_equal_time_pick():
    runs = [_run(0.1, 1.0), _run(0.05, 3.0), _run(0.02, 9.0)]
    best = common.pick_equal_time(runs, budget_s=5.0)
    assert best.eps == 0.05 and not best.stats["over_budget"]  # closest to the budget from below
    best = common.pick_equal_time([_run(0.1, 7.0), _run(0.05, 9.0)], budget_s=5.0)
    assert best.eps == 0.1 and best.stats["over_budget"]  # nothing fits: the fastest, flagged
    failed = _run(0.1, 0.0, ok=False)
    assert common.pick_equal_time([failed], 5.0) is failed


def test_tiny_figure_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "CACHE", tmp_path / "cache")
    cfg = _config(
        tmp_path,
        'title = "tiny"\nmethods = ["M1", "M3"]\neps_list = [0.2, 0.05]\nbudget_s = 60.0\n'
        'panels = ["shaded", "wireframe"]\nwidth = 64\nheight = 48\nscript_budget_s = 60',
    )
    res = common.compare_figure("tiny", cfg, tmp_path / "out")
    assert res["png"].stat().st_size < common.MAX_PNG_BYTES
    rows = res["rows"]
    assert [r["method"] for r in rows] == ["M1", "M3"]
    assert all(r["eps"] == 0.05 and r["patches"] > 0 for r in rows)  # both fit: the finer eps is chosen
    md = res["md"].read_text()
    assert "Equal computation time" in md and "tiny.png" in md and "Every solve tried" in md
    assert (tmp_path / "out" / "tiny_trials.csv").read_text().count("\n") == 5  # header + 2 methods x 2 eps
    # a second run is served from the cache and picks the same runs
    again = common.compare_figure("tiny", cfg, tmp_path / "out")
    assert [r["patches"] for r in again["rows"]] == [r["patches"] for r in rows]
    mem = common.memory_figure("tiny", cfg, tmp_path / "out")
    assert "memory" in mem["md"].read_text() and mem["png"].exists()


@pytest.mark.slow
def test_fan_out_over_workers_equals_serial_and_resumes(tmp_path, monkeypatch):
    """float32 solves: the methods' searches in two worker processes give the serial figure's rows; the solves
    land in the cache under their keys, so a second fan-out solves nothing and one lost entry is solved again."""
    from paper_repro import search

    cfg = _config(tmp_path, 'title = "tiny"\nmethods = ["M1", "M2"]\npanels = ["shaded"]\nwidth = 64\nheight = 48')
    monkeypatch.setattr(cache, "CACHE", tmp_path / "par")
    monkeypatch.setattr(search, "WORKERS", [2])
    par = common.compare_figure("tiny", cfg, tmp_path / "out_par")["rows"]
    files = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "par").iterdir()}
    assert len([f for f in files if f.endswith(".npz")]) == 2
    monkeypatch.setattr(cache, "CACHE", tmp_path / "ser")
    monkeypatch.setattr(search, "WORKERS", [1])
    ser = common.compare_figure("tiny", cfg, tmp_path / "out_ser")["rows"]
    keys = ("method", "eps", "patches", "leaves", "links")
    assert [[r[k] for k in keys] for r in par] == [[r[k] for k in keys] for r in ser]
    monkeypatch.setattr(cache, "CACHE", tmp_path / "par")
    monkeypatch.setattr(search, "WORKERS", [2])
    lost = sorted(f for f in files if f.endswith(".npz"))[0]
    (tmp_path / "par" / lost).unlink()
    again = common.compare_figure("tiny", cfg, tmp_path / "out_par")["rows"]
    assert [[r[k] for k in keys] for r in again] == [[r[k] for k in keys] for r in par]
    now = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "par").iterdir()}
    assert set(now) == set(files)
    assert [f for f in files if now[f] != files[f]] == [f for f in files if f.startswith(lost[: -len(".npz")])]
    with pytest.raises(ValueError, match="workers"):
        search.run_methods(common.load_experiment(cfg), None, workers=0)


def test_error_points_config_and_direct_light_check(tmp_path):
    with pytest.raises(ValueError, match="error_points must be a positive integer"):
        common.load_experiment(_config(tmp_path, 'methods = ["M3"]\nerror_points = 0'))
    from paper_repro.accuracy import check_direct_only
    from wavjax.scenes import cube_rgb

    scene = cube_rgb(lights="area")  # three emitting squares, no point light
    check_direct_only(scene, 3, "here")
    with pytest.raises(ValueError, match="here: error_points .* max_shots = the number of lights \\(3"):
        check_direct_only(scene, 9, "here")


def test_sample_points_uniform_by_area_inside_the_box():
    # float64: points of the Figure 2 scene's receivers (floor 4 x 4 m, occluder 1 x 1 m) kept inside a box that
    # holds half the floor; every point lies on its surface (exact_direct_radiosity checks that and would raise)
    # and the counts follow the areas (Poisson: 4 sigma).
    import numpy as np

    from paper_repro.accuracy import sample_points
    from wavjax.reference.exact import exact_direct_radiosity
    from wavjax.scenes import figure2_point

    scene = figure2_point()
    box = {"lo": [-1.0, -1.0, -0.5], "hi": [2.0, 5.0, 0.5]}  # x <= 2: half of the floor, not the occluder (z = 1)
    pts = sample_points(scene, 20000, box)
    areas = {s.name: s.area for s in scene.surfaces}
    assert set(pts) == {"floor"}
    x = pts["floor"]
    assert np.all((x >= box["lo"]) & (x <= box["hi"]))
    expect = 20000 * areas["floor"] / sum(areas.values()) / 2
    assert abs(len(x) - expect) < 4 * np.sqrt(expect)
    assert np.isfinite(exact_direct_radiosity(scene, "floor", x)).all()


def test_direct_reference_l2_error_metric(tmp_path):
    # float64: the metric against solutions that return the exact values times (1 + d) on every point: error |d|;
    # the reference is cached and read back unchanged.
    import numpy as np

    from paper_repro.accuracy import direct_reference
    from wavjax.scenes import figure2_point

    scene = figure2_point()
    ref = direct_reference(scene, 300, None, tmp_path)
    again = direct_reference(scene, 300, None, tmp_path)
    assert len(list(tmp_path.glob("direct_reference_*.npz"))) == 1
    assert all(np.array_equal(ref.exact[k], again.exact[k]) for k in ref.exact)

    class Scaled:
        def __init__(self, d):
            self.d = d

        def radiosity(self, x, name):
            i = next(i for i, p in enumerate(ref.points[name]) if np.array_equal(p, x[0]))
            return ref.exact[name][i : i + len(x)] * (1 + self.d)

    assert ref.l2_error(Scaled(0.0)) == 0.0
    assert abs(ref.l2_error(Scaled(-0.1)) - 0.1) < ARITH


def test_figure_with_error_points_reports_l2_against_exact(tmp_path, monkeypatch):
    # float32 solves of the Figure 2 point-light scene (one light, max_shots = 1: direct light only): every row
    # carries l2_error against the exact direct light, and the finer eps is the more accurate.
    monkeypatch.setattr(cache, "CACHE", tmp_path / "cache")
    cfg = _config(
        tmp_path,
        'title = "tiny"\nmethods = ["M3"]\neps_list = [0.2, 0.005]\nbudget_s = 60.0\nmax_shots = 1\n'
        "error_points = 600\nscript_budget_s = 60",
        solver='eps = 0.05\nmin_area = 0.002\ndtype = "float32"',
    )
    res = common.compare_figure("tiny", cfg, tmp_path / "out")
    assert "l2_error: relative L2 error of the radiosity against the exact direct light" in res["md"].read_text()
    trials = (tmp_path / "out" / "tiny_trials.csv").read_text().splitlines()
    head = trials[0].split(",")
    errs = {float(r.split(",")[head.index("eps")]): float(r.split(",")[head.index("l2_error")]) for r in trials[1:]}
    assert set(errs) == {0.2, 0.005}
    assert 0 < errs[0.005] < errs[0.2] < 1
