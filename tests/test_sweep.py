"""Sweeps (wavjax.studies.sweep): config validation, rows against an independent solve, resuming, plots, the CLI.

Solves run in the config's dtype (float32 default); the error figures are compared with the same formula
recomputed here in float64 from an independent solve (bitwise-equal solves give equal errors to 1e-12).
"""

import csv
from pathlib import Path

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.reference.exact import exact_direct_radiosity
from wavjax.studies.sweep import COLUMNS, main, numeric_params, parse_spec, read_rows, run_sweep, summarize

ARITH = tol("float64", "arith")


CONFIG = """
generator = "open_plane_point"

[solver]
min_area = 1e-2

[sweep]
param = "eps"
values = [0.1, 0.03]
bases = ["M1", "M2"]
discontinuities = [false, true]
receivers = ["plane"]
points = 8
reference = "exact"
out_dir = "out"
"""


@pytest.fixture
def config(tmp_path) -> Path:
    p = tmp_path / "sweep.toml"
    p.write_text(CONFIG)
    return p


def test_numeric_params():
    params = numeric_params()
    assert params["eps"] is float and params["min_area"] is float and params["samples"] is int
    for key in ("basis", "discontinuities", "visibility", "dtype", "progress"):
        assert key not in params


@pytest.mark.parametrize(
    "patch, message",
    [
        ({"colour": 1}, "unknown key\\(s\\) 'colour'"),
        ({"param": "basis"}, "param: 'basis' is not a numeric solver setting"),
        ({"param": "discontinuities"}, "param: 'discontinuities' is not a numeric"),
        ({"values": []}, "values: give a non-empty list"),
        ({"values": [0.1, -1.0]}, "eps: must be a positive finite number"),
        ({"values": ["a"]}, "'a' is not a finite number"),
        ({"param": "samples", "values": [2.5]}, "2.5 is not an integer"),
        ({"bases": ["M9"]}, "bases: a non-empty list"),
        ({"discontinuities": ["yes"]}, "discontinuities: a non-empty list of true/false"),
        ({"receivers": []}, "receivers: give a non-empty list"),
        ({"points": 1}, "points: an integer >= 2"),
        ({"reference": "mitsuba"}, "reference: 'exact' or 'converged'"),
        ({"converged": {"eps": 1e-4}}, "converged: given, but reference is 'exact'"),
        ({"reference": "converged", "converged": {"epsilon": 1e-4}}, "unknown key\\(s\\) 'epsilon'"),
    ],
)
def test_parse_spec_names_the_bad_key(tmp_path, patch, message):
    d = {"param": "eps", "values": [0.1], "receivers": ["plane"], "out_dir": "x", **patch}
    with pytest.raises(ValueError, match=message):
        parse_spec(d, tmp_path)


def test_unknown_receiver_is_named(config):
    config.write_text(CONFIG.replace('receivers = ["plane"]', 'receivers = ["wall"]'))
    with pytest.raises(ValueError, match="no surface named 'wall'"):
        run_sweep(config, progress=False, plot=False)


def test_sweep_rows_resume_and_plots(config):
    res = run_sweep(config, progress=False)
    rows = res.rows
    assert res.ran + res.skipped == 8 and res.reused == 0
    assert len(rows) == 8 and set(rows[0]) == set(COLUMNS)
    ok = [r for r in rows if r["status"] == "ok"]
    assert {(r["basis"], r["discontinuities"]) for r in ok} >= {("M1", "False"), ("M2", "False")}
    for r in rows:
        if r["status"] == "skipped":
            assert r["discontinuities"] == "True" and "unavailable" in r["note"]
    # one row against an independent solve of the same settings (float32 solve, errors in float64)
    row = next(r for r in ok if r["basis"] == "M2" and r["discontinuities"] == "False" and float(r["value"]) == 0.03)
    rc_scene = wj.load_scene(config)
    sol = wj.solve(rc_scene, wj.SolverConfig(basis="M2", eps=0.03, min_area=1e-2))
    pts = sol.surface_points("plane", 8)
    B, R = sol.radiosity(pts, "plane"), exact_direct_radiosity(rc_scene, "plane", pts)
    assert int(row["patches"]) == sol.stats["patches"] and int(row["links"]) == sol.stats["links"]
    assert float(row["l2_error"]) == pytest.approx(np.linalg.norm(B - R) / np.linalg.norm(R), rel=ARITH)
    assert float(row["max_error"]) == pytest.approx(np.max(np.abs(B - R)) / np.max(np.abs(R)), rel=ARITH)
    assert float(row["solve_seconds"]) >= 0 and float(row["memory_bytes"]) > 0
    for p in res.plots:
        assert p.exists() and p.stat().st_size > 1000
    # resume: nothing is re-run
    again = run_sweep(config, progress=False, plot=False)
    assert again.ran == 0 and again.reused == len(ok)
    # drop one finished row: exactly that one runs again
    path = res.csv
    first = ("M1", "False", 0.1)
    kept = [r for r in read_rows(path) if (r["basis"], r["discontinuities"], float(r["value"])) != first]
    assert len(kept) == len(rows) - 1
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows(kept)
    third = run_sweep(config, progress=False, plot=False)
    assert third.ran == 1 and third.reused == len(ok) - 1


def test_cli_overrides(config, tmp_path, capsys):
    out = tmp_path / "cli"
    assert (
        main(
            [
                str(config),
                "--param",
                "min_area",
                "--values",
                "0.05",
                "--bases",
                "M1",
                "--no-discontinuities",
                "--out",
                str(out),
                "--quiet",
                "--no-plot",
            ]
        )
        == 0
    )
    rows = read_rows(out / "sweep.csv")
    assert len(rows) == 1 and rows[0]["param"] == "min_area" and float(rows[0]["value"]) == 0.05
    assert "1 run, 0 reused" in capsys.readouterr().out
    with pytest.raises(ValueError, match="min_area: must be a positive"):
        main([str(config), "--param", "min_area", "--values", "-1", "--out", str(out), "--quiet"])


def test_summarize_best_per_budget():
    def row(m, d, t, e):
        return dict(basis=m, discontinuities=d, status="ok", solve_seconds=str(t), l2_error=str(e), value="1")

    rows = [row("M1", "False", 0.1, 0.5), row("M3", "False", 0.5, 0.1), row("M3", "True", 5.0, 0.01)]
    assert summarize(rows, budgets=[0.2, 1.0, 10.0]) == [
        (0.2, "M1", 0.5),
        (1.0, "M3", 0.1),
        (10.0, "M3 + disc.", 0.01),
    ]


def test_rows_of_other_code_are_run_again(config, monkeypatch):
    # float32 solves: the rows' digest includes the wavjax sources' hash; under another hash nothing is reused.
    from wavjax.studies import sweep

    first = run_sweep(config, progress=False, plot=False)
    assert run_sweep(config, progress=False, plot=False).ran == 0  # same code: every row reused
    monkeypatch.setattr(sweep, "code_digest", lambda: "0123456789abcdef")
    again = run_sweep(config, progress=False, plot=False)
    assert again.reused == 0 and again.ran == first.ran


@pytest.mark.slow
def test_fan_out_over_workers_equals_serial_and_resumes(tmp_path):
    """float32 solves: two worker processes give the rows of a serial sweep; a dropped row alone runs again."""
    text = CONFIG.replace('bases = ["M1", "M2"]', 'bases = ["M1"]').replace("[false, true]", "[false]")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "sweep.toml").write_text(text)
    (tmp_path / "b" / "sweep.toml").write_text(text)
    par = run_sweep(tmp_path / "a" / "sweep.toml", progress=False, plot=False, workers=2)
    ser = run_sweep(tmp_path / "b" / "sweep.toml", progress=False, plot=False)
    assert par.ran == ser.ran == 2
    key = lambda r: float(r["value"])  # noqa: E731
    for p, s in zip(sorted(par.rows, key=key), sorted(ser.rows, key=key), strict=True):
        for col in ("digest", "value", "basis", "status", "patches", "links", "l2_error", "max_error"):
            assert p[col] == s[col], col
    kept = [r for r in read_rows(par.csv) if float(r["value"]) != 0.1]
    with par.csv.open("w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows(kept)
    again = run_sweep(tmp_path / "a" / "sweep.toml", progress=False, plot=False, workers=2)
    assert again.ran == 1 and again.reused == 1
    with pytest.raises(ValueError, match="workers"):
        run_sweep(tmp_path / "a" / "sweep.toml", progress=False, plot=False, workers=0)
