"""The oracle's area scale (SolverConfig.oracle_area): what an emitter's first links reach (numpy float64)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax.config import ConfigError
from wavjax.galerkin import GalerkinSolver
from wavjax.scenes import rectangle


def _two_rooms_apart():
    """A lamp over a floor, and the same pair 5 m higher: the lower lamp reaches its floor only (the upper
    pair lies behind it), the upper lamp both floors."""
    out = []
    for i in range(2):
        z = 5.0 * i
        out.append(rectangle((0, 0, z), (1, 0, 0), (0, 1, 0), reflectance=(0.5,) * 3, name=f"floor{i}"))
        out.append(
            rectangle(
                (0, 0, z + 1), (0.25, 0, 0), (0, -0.25, 0), reflectance=(0, 0, 0), emission=(1,) * 3,
                name=f"lamp{i}",
            )
        )  # fmt: skip
    return wj.Scene(out, name="two_apart")


def test_oracle_area_is_validated():
    with pytest.raises(ConfigError, match="oracle_area"):
        wj.SolverConfig(oracle_area="room")


@pytest.mark.parametrize("clustering", [False, True])
def test_reach_is_own_area_plus_first_link_receivers_float64(clustering):
    sc = _two_rooms_apart()
    areas = np.array([s.area for s in sc.surfaces])
    cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype="float64", clustering=clustering, oracle_area="reach")
    solver = GalerkinSolver(sc, cfg)
    area, _ = solver._initial_links()
    es, rs = solver.h.surface[area.e], solver.h.surface[area.r]
    expect = areas + np.bincount(es, weights=areas[rs], minlength=len(areas))
    np.testing.assert_allclose(solver.reach[:4], np.maximum(expect, 1e-300), rtol=tol("float64", "few_ulps"))
    # the lower lamp reaches its own floor only: the upper pair does not enlarge its scale
    np.testing.assert_allclose(solver.reach[1], areas[1] + areas[0], rtol=tol("float64", "few_ulps"))
    scene_cfg = cfg.replace(oracle_area="scene")
    solver = GalerkinSolver(sc, scene_cfg)
    solver._initial_links()
    np.testing.assert_allclose(solver.reach, areas.sum(), rtol=tol("float64", "few_ulps"))
