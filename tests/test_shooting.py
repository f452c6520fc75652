"""Progressive shooting order and what each solve leaves out (float64)."""

import numpy as np
from conftest import tol

import wavjax as wj
from wavjax.scenes import rectangle

BALANCE = tol("float64", "balance")
DIM_LIGHT_SHARE = tol("float64", "dim_light_share")


def test_every_light_shoots_once_however_dim():
    plane = rectangle((0, 0, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="plane")
    lights = [wj.PointLight((-1, 0, 1), (10,) * 3, name="bright"), wj.PointLight((1, 0, 1), (1e-6,) * 3, name="dim")]
    sol = wj.solve(wj.Scene([plane], lights), wj.SolverConfig(basis="M3", eps=1e-3, dtype="float64"))
    assert "dim" in [h["shooter"] for h in sol.history]
    # the dim light's own contribution is there: compare with the bright light alone
    alone = wj.solve(wj.Scene([plane], lights[:1]), wj.SolverConfig(basis="M3", eps=1e-3, dtype="float64"))
    p = np.array([[1.0, 0.0, 0.0]])
    extra = sol.radiosity(p, "plane") - alone.radiosity(p, "plane")
    np.testing.assert_allclose(extra, 0.5 * 1e-6 * 1.0, rtol=DIM_LIGHT_SHARE)  # rho I h / r^3 right under the dim light


def test_single_plane_makes_no_visibility_work_and_balances():
    plane = rectangle((0, 0, 0), (2, 0, 0), (0, 2, 0), reflectance=(0.5,) * 3, name="plane")
    sol = wj.solve(wj.Scene([plane], [wj.PointLight((0, 0, 1), (1,) * 3)]), wj.SolverConfig(dtype="float64"))
    vis = sol.stats["visibility"]
    assert vis["queried_points"] == 0 and vis["rays"] == 0
    em = np.array(sol.stats["emitted_power"])
    assert np.all(np.abs(sol.stats["balance_residual"]) <= BALANCE * em)
    # what is not delivered to the plane escapes: an open scene
    assert np.all(np.array(sol.stats["escaped_power"]) > 0.5 * em)
