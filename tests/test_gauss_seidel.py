"""Gauss-Seidel sweeps of the galerkin solve (wavjax.galerkin._gauss_seidel). All float64.

References: the furnace's closed form B = E / (1 - rho), the GMRES solve of the same stored links, and
one-group sweeps (which are Jacobi sweeps) for the sweep count.
"""

from __future__ import annotations

import numpy as np
from conftest import tol

import wavjax as wj
from wavjax.galerkin import GalerkinSolver, _gauss_seidel
from wavjax.reference.exact import furnace_radiosity
from wavjax.scenes import furnace_box

TOL = {k: tol("float64", f"gauss_seidel_{k}") for k in ("furnace", "same")}


def test_gauss_seidel_furnace_float64():
    rho = 0.9
    cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype="float64", eps=1e-3, min_area=1e-2)
    solver = GalerkinSolver(furnace_box(rho=rho), cfg, linear="gauss_seidel")
    sol = solver.run()
    ref = furnace_radiosity(1.0, rho)
    for i in range(6):
        B = sol.radiosity(sol.surface_points(i, 5), i)
        assert np.max(np.abs(B / ref - 1.0)) < TOL["furnace"], i
    s = sol.stats
    assert s["converged"] and s["galerkin"]["linear_solver"] == "gauss_seidel" and s["galerkin"]["sweeps"] > 0
    # the same stored links solved by GMRES, and by one-group sweeps (Jacobi): same answer, more sweeps
    fr = solver.frozen
    fr.linear = "gmres"
    X_gmres = np.asarray(fr.coefficients())
    args = fr._args(None, None, None)
    X_gs, n_gs = _gauss_seidel(fr._static, fr._arrays(), *args, float(fr.tol), fr.max_iter)
    X_j, n_j = _gauss_seidel(fr._static, fr._arrays(), *args, float(fr.tol), fr.max_iter, 1)
    scale = np.max(np.abs(X_gmres))
    assert np.max(np.abs(np.asarray(X_gs) - X_gmres)) <= TOL["same"] * scale
    assert np.max(np.abs(np.asarray(X_j) - X_gmres)) <= TOL["same"] * scale
    assert int(n_gs) < int(n_j), (int(n_gs), int(n_j))


def test_gauss_seidel_name_is_validated():
    import pytest

    from wavjax.config import ConfigError

    with pytest.raises(ConfigError, match="gauss_seidel"):
        GalerkinSolver(furnace_box(rho=0.5), wj.SolverConfig(method="galerkin"), linear="sor")
