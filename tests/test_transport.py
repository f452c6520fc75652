"""Tests of wavjax.transport (frozen transport, differentiable radiosity). All float64.

References: the solution the frozen system was built from (``solution.radiosity``),
the solver's own link kernel, exact linearity, the transpose by the dot-product
identity, and centred finite differences (``jax.test_util.check_grads`` with its
float64 tolerances, at points where every source and rho is strictly inside its
valid range). Solves are small (eps 1e-2, min_area 1e-2 or 2e-2) so that the
file runs in under a minute.
"""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from jax.test_util import check_grads

import wavjax as wj
from wavjax import scenes
from wavjax.kernels import N_TEST, point_link_kernel
from wavjax.transport import FrozenTransport, Probe, freeze, point_vectors

ARITH = tol("float64", "arith")


# float64 tolerances of this file (relative unless stated)
TOL = {k: tol("float64", f"frozen_{k}") for k in ("reproduce", "replay", "kernel", "linear", "transpose", "fd")}


@cache
def _frozen(name: str) -> FrozenTransport:
    scene = {
        "cube_area": lambda: scenes.cube_rgb("area"),
        "cube_point": lambda: scenes.cube_rgb("point"),
        "figure2_area": scenes.figure2_area,
    }[name]()
    min_area = 1e-2 if name == "figure2_area" else 2e-2
    cfg = wj.SolverConfig(eps=1e-2, min_area=min_area, record_links=True, dtype="float64", shoot_tol=1e-7)
    return freeze(wj.solve(scene, cfg))


def _scene_args(fr: FrozenTransport):
    sc = fr.scene
    E = np.stack([s.emission for s in sc.surfaces])
    I = np.stack([p.intensity for p in sc.point_lights]) if sc.point_lights else np.zeros((0, 3))
    rho = np.stack([s.reflectance for s in sc.surfaces])
    return E, I, rho


def _probe(fr: FrozenTransport, surface="floor", n=4) -> Probe:
    return fr.locate(fr.solution.surface_points(surface, n), surface)


@pytest.mark.parametrize("name", ["cube_area", "cube_point", "figure2_area"])
def test_reproduces_solution(name):
    """float64: with the scene's own E, I, rho the frozen B equals solution.radiosity to 1e-3 on every surface."""
    fr = _frozen(name)
    sol = fr.solution
    for s in fr.scene.surfaces:
        pts = sol.surface_points(s.name, 12)
        ref = sol.radiosity(pts, s.name)
        got = np.asarray(fr.radiosity(pts, s.name))
        scale = np.abs(ref).max()
        if scale == 0:
            assert np.abs(got).max() == 0, s.name
            continue
        assert np.abs(got - ref).max() <= TOL["reproduce"] * scale, s.name


@pytest.mark.parametrize("name", ["cube_area", "cube_point"])
def test_replay_with_recorded_visibility_is_the_solve(name):
    """float64: shooting replayed with the recomputed blocks and recorded V_q gives the solver's coefficients."""
    fr = _frozen(name)
    _, B = fr.replay()
    ref = fr.solution.hierarchy.B[fr.leaves]
    assert np.abs(np.asarray(B) - ref).max() <= TOL["replay"] * np.abs(ref).max()


def test_power_links_replay_and_survive_save(tmp_path):
    """float64, M1 furnace (rho 0.9, eps 3e-2, 5 shots): links nothing occludes deliver the exact power of
    their emitter leaf (FINE) or of the leaves under their emitter node (LEAF); the recorded power links
    make the replay reproduce the solve, and a saved and loaded solution freezes to the same system."""
    from wavjax import exact_power
    from wavjax.solution import Solution

    cfg = wj.SolverConfig(basis="M1", eps=3e-2, max_shots=5, record_links=True, dtype="float64")
    sol = wj.solve(scenes.furnace_box(rho=0.9), cfg)
    rules = np.concatenate([sl.power_rule for sl in sol.links])
    assert {exact_power.FINE, exact_power.LEAF} <= set(rules.tolist())
    assert all(sl.exact.any() for sl in sol.links)
    fr = freeze(sol)
    _, B = fr.replay()
    ref = sol.hierarchy.B[fr.leaves]
    assert np.abs(np.asarray(B) - ref).max() <= TOL["replay"] * np.abs(ref).max()
    sol.save(tmp_path / "furnace")
    loaded = Solution.load(tmp_path / "furnace")
    for a, b in zip(sol.links, loaded.links, strict=True):
        for f in ("exact", "power_emitter", "power_receiver", "power_rule"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(np.asarray(freeze(loaded).K), np.asarray(fr.K))


def test_point_vectors_are_the_point_kernel_without_rho(rng, x64):
    """float64: rho * point_vectors * I equals point_link_kernel's delivered coefficients, also with V < 1."""
    L, k, q = 7, 3, 3
    o = rng.uniform(-1, 1, (L, 3))
    u = rng.uniform(0.2, 1, (L, 3)) * [1, 0, 0]
    v = rng.uniform(0.2, 1, (L, 3)) * [0, 1, 0]
    rec = np.stack([o, u, v], axis=1)
    light = rng.uniform(-1, 1, (L, 3)) + [0, 0, 2]
    I = rng.uniform(1, 5, (L, 3))
    rho = rng.uniform(0.1, 0.9, (L, 3))
    V_q = rng.uniform(0, 1, (L, q * q))
    V_t = np.ones((L, N_TEST * N_TEST))
    valid = np.arange(L) < L - 1  # last lane padded
    dR, _, _ = point_link_kernel(rec, light, I, rho, np.ones((L, q * q)), V_t, V_q, V_t, valid, k=k, q=q)
    vec = np.asarray(point_vectors(rec, light, V_q, valid, k=k, q=q))
    got = rho[:, None, :] * vec[:, :, None] * I[:, None, :]
    assert np.abs(got - np.asarray(dR)).max() <= TOL["kernel"] * np.abs(np.asarray(dR)).max()
    assert np.all(vec[-1] == 0.0)


def test_transpose_is_exact(rng):
    """float64: the hand-written adjoint satisfies <A x, y> = <x, A^T y>."""
    fr = _frozen("cube_area")
    _, _, rho = _scene_args(fr)
    rho = jnp.asarray(rho)
    x = jnp.asarray(rng.normal(size=(fr.NL, fr.n2, 3)))
    y = jnp.asarray(rng.normal(size=(fr.NL, fr.n2, 3)))
    op = fr.op
    lhs = float(jnp.vdot(op._transport(x, rho), y))
    rhs = float(jnp.vdot(x, op._transport_T(y, rho)))
    assert abs(lhs - rhs) <= TOL["transpose"] * abs(lhs)


def test_linear_in_emission_and_intensity(rng):
    """float64: B(a s1 + b s2) = a B(s1) + b B(s2) for sources s = (E, I), to 1e-10."""
    fr = _frozen("cube_point")
    E, I, _ = _scene_args(fr)
    probe = _probe(fr)
    E1, E2 = rng.uniform(0, 3, E.shape), rng.uniform(0, 3, E.shape)
    I1, I2 = rng.uniform(0, 9, I.shape), rng.uniform(0, 9, I.shape)
    a, b = 0.7, 2.3
    B = lambda E, I: np.asarray(fr.radiosity(probe, emission=E, intensity=I))  # noqa: E731
    lhs = B(a * E1 + b * E2, a * I1 + b * I2)
    rhs = a * B(E1, I1) + b * B(E2, I2)
    assert np.abs(lhs - rhs).max() <= TOL["linear"] * np.abs(rhs).max()


def test_check_grads_emission_intensity_reflectance():
    """float64: forward and reverse derivatives in E, I and rho together match centred differences
    (check_grads, order 1, its float64 tolerances), at a point inside the valid ranges."""
    fr = _frozen("cube_point")
    E, I, rho = _scene_args(fr)
    probe = _probe(fr, n=3)
    # every surface emits and every light shines in every channel, rho in (0, 1): differences stay valid
    args = (jnp.asarray(E) + 1.0, jnp.asarray(I) + 1.0, jnp.asarray(rho) + 0.05)
    f = lambda E, I, r: fr.radiosity(probe, emission=E, intensity=I, reflectance=r)  # noqa: E731
    check_grads(f, args, order=1, modes=("fwd", "rev"))


def test_gradient_is_the_difference_of_two_solves():
    """float64: d(mean B on the floor)/dE_light equals (f(E + h e) - f(E)) / h of two full frozen solves."""
    fr = _frozen("cube_area")
    E, _, _ = _scene_args(fr)
    E = jnp.asarray(E)
    light = fr.scene.surface_index("green")
    f = jax.jit(lambda E: fr.mean_radiosity(fr.coefficients(emission=E), "floor")[1])
    g = np.asarray(jax.grad(f)(E))
    h = 10.0  # linear in E: any step is exact up to the solve's tolerance
    e = jnp.zeros_like(E).at[light, 1].set(1.0)
    fd = (float(f(E + h * e)) - float(f(E))) / h
    assert g[light, 1] > 0
    assert abs(g[light, 1] - fd) <= TOL["fd"] * abs(fd)
    # green light, red channel: nothing (channels do not mix)
    assert g[light, 0] == 0.0


def test_gradients_finite_with_padded_lanes():
    """float64: link arrays are padded (zero blocks), and gradients in E, I and rho are finite."""
    fr = _frozen("cube_point")
    assert len(fr.K) > fr.n_area_links and len(fr.v) > fr.n_point_links
    assert np.all(np.asarray(fr.K)[fr.n_area_links :] == 0)
    assert np.all(np.asarray(fr.v)[fr.n_point_links :] == 0)
    E, I, rho = (jnp.asarray(a) for a in _scene_args(fr))
    probe = _probe(fr)
    f = lambda E, I, r: jnp.sum(fr.radiosity(probe, emission=E, intensity=I, reflectance=r))  # noqa: E731
    grads = jax.grad(f, argnums=(0, 1, 2))(E, I, rho)
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))
    assert np.abs(np.asarray(grads[2])).max() > 0


def test_jit_vmap_jvp():
    """float64: vmap over emissions equals the individual solves; jvp equals the solve of the tangent."""
    fr = _frozen("cube_area")
    E, _, _ = _scene_args(fr)
    probe = _probe(fr)
    Es = jnp.stack([jnp.asarray(E) * s for s in (0.5, 1.0, 2.0)])
    f = jax.jit(lambda E: fr.radiosity(probe, emission=E))
    batched = np.asarray(jax.vmap(f)(Es))
    for i in range(3):
        np.testing.assert_allclose(batched[i], np.asarray(f(Es[i])), rtol=TOL["linear"], atol=0)
    _, tangent = jax.jvp(f, (jnp.asarray(E),), (jnp.asarray(E),))
    np.testing.assert_allclose(np.asarray(tangent), np.asarray(f(jnp.asarray(E))), rtol=TOL["linear"], atol=0)


def test_gradient_memory_does_not_grow_with_iterations():
    """float64: the compiled gradient's temporaries are the same for 10 and 10,000 allowed iterations."""
    fr = _frozen("cube_area")
    E, _, _ = _scene_args(fr)
    probe = _probe(fr)
    sizes = []
    for it in (10, 10_000):
        fr.max_iter = it
        g = jax.jit(jax.grad(lambda E: jnp.sum(fr.radiosity(probe, emission=E))))
        sizes.append(g.lower(jnp.asarray(E)).compile().memory_analysis().temp_size_in_bytes)
    fr.max_iter = 10_000
    assert sizes[0] == sizes[1]


def test_mean_radiosity_and_power():
    """float64: mean radiosity of a light is its emission; leaf powers of a light sum to E * area."""
    fr = _frozen("figure2_area")
    X = fr.coefficients()
    light = fr.scene.surface_index("light")
    E = fr.scene.surfaces[light].emission
    np.testing.assert_allclose(np.asarray(fr.mean_radiosity(X, "light")), E, rtol=ARITH)
    P = np.asarray(fr.power(X))[np.asarray(fr.leaf_surface) == light].sum(axis=0)
    np.testing.assert_allclose(P, E * fr.scene.surfaces[light].area, rtol=ARITH)


def test_memory_is_reported():
    """The stored bytes are itemised and dominated by the blocks (M3: 81 floats per area link)."""
    fr = _frozen("cube_area")
    mem = fr.memory()
    assert fr.nbytes == sum(mem.values())
    assert mem["K"] == len(fr.K) * 81 * 8


def test_bad_arguments():
    """Wrong shapes, rho >= 1, NaN, negative sources and traced points raise ValueError naming the argument."""
    fr = _frozen("cube_point")
    E, I, rho = _scene_args(fr)
    probe = _probe(fr)
    cases = [
        (dict(emission=E[:-1]), "emission"),
        (dict(intensity=np.zeros((2, 3))), "intensity"),
        (dict(reflectance=rho[:, :2]), "reflectance"),
        (dict(reflectance=np.where(np.arange(len(rho))[:, None] == 0, 1.0, rho)), "reflectance"),
        (dict(emission=np.where(np.arange(len(E))[:, None] == 1, np.nan, E)), "emission"),
        (dict(intensity=-I), "intensity"),
    ]
    for kw, name in cases:
        with pytest.raises(ValueError, match=name):
            fr.radiosity(probe, **kw)
    with pytest.raises(ValueError, match="points"):
        jax.jit(lambda p: fr.radiosity(p, "floor"))(jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match="record_links"):
        freeze(wj.solve(scenes.figure2_point(), wj.SolverConfig(eps=0.1, min_area=0.5)))
    with pytest.raises(ValueError, match="solution"):
        freeze("not a solution")
