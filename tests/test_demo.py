"""The first run a user makes: configs/demo.toml and `python -m wavjax solve --render` (float32 solves)."""

import json
from pathlib import Path

import numpy as np

from wavjax.cli import main
from wavjax.display.exr import read_exr
from wavjax.io.config import load_config

ROOT = Path(__file__).parent.parent


def test_demo_config_is_figure5_with_discontinuities():
    """The demo is the paper's Figure 5 scene, M3 with discontinuity meshing, and asks for a cheap reference."""
    rc = load_config(ROOT / "configs" / "demo.toml")
    assert rc.solver.basis == "M3" and rc.solver.discontinuities and rc.solver.visibility == "ray"
    colours = sorted(tuple(np.sign(p.intensity).astype(int)) for p in rc.scene.point_lights)
    assert colours == [(0, 0, 1), (0, 1, 0), (1, 0, 0)]  # one red, one green, one blue point light
    assert {"floor", "cube_top"} <= {s.name for s in rc.scene.surfaces}
    assert rc.output["reference"] == "direct" and "main" in rc.cameras


def test_solve_render_writes_linear_exr_and_error(tmp_path):
    """`solve --render`: the EXR holds the linear float render bit for bit (float32), summary.json the error."""
    cfg = tmp_path / "run.toml"
    cfg.write_text(
        'generator = "figure2_point"\n[solver]\nbasis = "M3"\neps = 1e-2\nmin_area = 1e-3\ndiscontinuities = true\n'
        '[output]\nwidth = 48\nheight = 32\nreference = "direct"\nsurfaces = ["floor"]\nresolution = 16\n'
        "[camera.main]\nposition = [2.0, -3.0, 4.0]\nlook_at = [2.0, 2.0, 0.0]\n"
    )
    out = tmp_path / "run"
    assert main(["solve", str(cfg), "--out", str(out), "--render", "--quiet"]) == 0
    img = np.load(out / "render.npy")
    assert img.dtype == np.float32 and img.shape == (32, 48, 3)
    exr = read_exr(out / "render.exr")
    np.testing.assert_array_equal(exr, img)  # no exposure, no gamma, no clamping
    assert img.max() > 1.0  # radiosity in W/m^2: the lit floor is above the [0, 1] of a PNG
    assert (out / "render.png").stat().st_size > 0 and (out / "COMPLETE.json").exists()
    err = json.loads((out / "summary.json").read_text())["error"]
    # figure2_point's floor gets direct light only, so this is the solution's whole error (test_compare)
    assert err["surfaces"] == ["floor"] and 0 < err["l2_error"] < 0.1
    assert err["reference"].startswith("exact direct light")
