"""Tests of wavjax.inverse (sensitivities and inverse lighting on a frozen transport). All float64.

The scene is [HA04] Figure 2 with its area light (direct light only, so a solve takes a
second): the target is the frozen system's own radiosity, so the fit must recover the
emission to the optimiser's precision, and a sensitivity is exactly the target per unit
emission (B is linear and homogeneous in the sources).
"""

from __future__ import annotations

from functools import cache

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol

import wavjax as wj
from wavjax import scenes
from wavjax.inverse import (
    fit_lighting,
    light_values,
    lights,
    merge_probes,
    region_probe,
    relative_errors,
    scene_with,
    sensitivities,
    sensitivity_maps,
    sources,
    target_function,
)

TOL = {k: tol("float64", f"inverse_{k}") for k in ("homogeneous", "homogeneous_abs", "fit")}


@cache
def _frozen():
    cfg = wj.SolverConfig(eps=1e-2, min_area=1e-2, record_links=True, dtype="float64", shoot_tol=1e-7)
    return wj.freeze(wj.solve(scenes.figure2_area(), cfg))


def test_lights_and_sources():
    """Lights are the emitting surfaces then the point lights; sources() scatters the rows back."""
    fr = _frozen()
    ls = lights(fr.scene)
    assert [(l.name, l.kind) for l in ls] == [("light", "surface")]
    E, I = sources(fr, jnp.asarray([[1.0, 2.0, 3.0]]))
    assert I.shape == (0, 3)
    np.testing.assert_array_equal(np.asarray(E)[fr.scene.surface_index("light")], [1.0, 2.0, 3.0])
    assert np.all(np.asarray(E)[[fr.scene.surface_index("floor"), fr.scene.surface_index("occluder")]] == 0)
    with pytest.raises(ValueError, match="unknown light"):
        light_values(fr, {"nope": [1, 1, 1]})
    with pytest.raises(ValueError, match="light"):
        light_values(fr, {"light": [1, -1, 1]})


def test_sensitivity_is_target_per_unit_emission():
    """float64: T(S) = J S with J = d T / d S (one adjoint solve per channel); channels do not mix."""
    fr = _frozen()
    probe = region_probe(fr, "floor", 16, box=[[0.0, 0.0, -0.01], [2.0, 2.0, 0.01]])
    S = light_values(fr, None)
    J = sensitivities(fr, probe)
    T = np.asarray(target_function(fr, probe)(jnp.asarray(S)))
    np.testing.assert_allclose(np.einsum("cld,ld->c", J, S), T, rtol=TOL["homogeneous"], atol=0)
    off = J[0, 0, 1:]
    assert np.all(off == 0.0) and J[0, 0, 0] > 0


def test_sensitivity_map_is_radiosity_per_unit_emission():
    """float64: dB(x)/dE equals B(x) / E at the grid points (B is homogeneous in the one light)."""
    fr = _frozen()
    maps = sensitivity_maps(fr, "floor", 8)
    pts, keep = fr.surface_grid("floor", 8)
    B = np.asarray(fr.radiosity(pts, "floor"))
    E = fr.scene.surfaces[fr.scene.surface_index("light")].emission
    np.testing.assert_allclose(
        maps[0].reshape(-1, 3)[keep], B / E, rtol=TOL["homogeneous"], atol=TOL["homogeneous_abs"]
    )


def test_fit_recovers_emission_and_reflectance():
    """float64: L-BFGS-B recovers the light's emission, then also the floor's rho, from an exact target."""
    fr = _frozen()
    probe = merge_probes([region_probe(fr, s, 10) for s in ("floor", "occluder")])
    S_true = np.array([[30.0, 45.0, 20.0]])
    rho = np.stack([s.reflectance for s in fr.scene.surfaces])
    rho[fr.scene.surface_index("floor")] = [0.2, 0.6, 0.8]
    E, I = sources(fr, S_true)
    target = fr.evaluate(fr.coefficients(emission=E, intensity=I, reflectance=rho), probe)
    fit = fit_lighting(fr, probe, target, S0=np.full((1, 3), 10.0), reflectance_surface="floor", rho0=0.5)
    assert relative_errors(fit.emission, S_true).max() <= TOL["fit"]
    np.testing.assert_allclose(fit.reflectance, [0.2, 0.6, 0.8], rtol=TOL["fit"])
    assert fit.loss[-1] < fit.loss[0] and len(fit.loss) == fit.iterations + 1


def test_bad_inputs():
    """Bad initial guesses, targets and boxes raise ValueError naming them."""
    fr = _frozen()
    probe = region_probe(fr, "floor", 4)
    target = np.zeros((len(probe.leaf), 3))
    with pytest.raises(ValueError, match="S0"):
        fit_lighting(fr, probe, target + 1, S0=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="target"):
        fit_lighting(fr, probe, target[:-1], S0=np.ones((1, 3)))
    with pytest.raises(ValueError, match="box"):
        region_probe(fr, "floor", 4, box=[[10, 10, 10], [11, 11, 11]])


def test_scene_with_changes_only_lights_and_reflectance():
    """scene_with keeps geometry and names and sets the given light rows and reflectances."""
    sc = scenes.cube_rgb("point")
    S = np.arange(9.0).reshape(3, 3)
    rho = np.full((len(sc.surfaces), 3), 0.25)
    new = scene_with(sc, S, rho)
    assert [s.name for s in new.surfaces] == [s.name for s in sc.surfaces]
    np.testing.assert_array_equal(np.stack([p.intensity for p in new.point_lights]), S)
    np.testing.assert_array_equal(np.stack([s.reflectance for s in new.surfaces]), rho)
    np.testing.assert_array_equal(new.surfaces[0].vertices, sc.surfaces[0].vertices)
