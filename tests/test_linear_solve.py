"""The galerkin linear solve (``transport.restarted_gmres``, ``FrozenTransport.solve_residual``): cold and
warm-started GMRES against a dense solve of the same stored-link system (float64), and the stop at the
rounding floor (float32 system, float64 reference)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import tol
from test_galerkin import _closed_room

import wavjax as wj
from wavjax import transport
from wavjax.galerkin import LINEAR_OK, GalerkinSolver
from wavjax.padding import bucket, fine_bucket
from wavjax.transport import GMRES_STOPS, FrozenTransport, restarted_gmres


def _dense(fr):
    """M = I - rho T of the frozen system as a dense float64 matrix on the real leaves' coefficients, and b."""
    E, I, rho = fr._args(None, None, None)
    op = fr.op
    n = len(fr.leaves)
    shape = (fr.NL, fr.n2, 3)
    m = n * fr.n2 * 3

    def matvec(v):
        x = jnp.zeros(shape, v.dtype).at[:n].set(v.reshape(n, fr.n2, 3))
        return (x - op._transport(x, rho))[:n].reshape(-1)

    M = np.asarray(jax.vmap(matvec, out_axes=1)(jnp.eye(m, dtype=jnp.float64)))
    b = np.asarray(op._source(E, I, rho))[:n].reshape(-1)
    return M, b


def test_warm_started_gmres_equals_dense_solve_float64():
    """float64: a galerkin solve's stored links (closed room with a box, M1, two or more passes); GMRES
    from b, from a perturbed solution (a warm start) and from the exact solution all give the dense
    solve's coefficients to 1e-9 of the largest; the exact start needs no restart, a warm start fewer
    (restarts of 3 iterations); every pass's restarts are in the stats and every pass after the first
    starts from the last one's B."""
    cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype="float64", eps=5e-2, min_area=5e-2)
    solver = GalerkinSolver(_closed_room(), cfg)
    sol = solver.run()
    g = sol.stats["galerkin"]
    # the cold first pass restarts; a later pass warm-started from a B already within tolerance of its system may not
    # (exact_power.DETAIL_CHECK's last pass: refined links that move B by less than the tolerance)
    assert len(g["restarts"]) >= 2 and g["restarts"][0] >= 1, g["restarts"]
    assert len(g["gmres_stops"]) == len(g["restarts"]) and set(g["gmres_stops"]) <= set(GMRES_STOPS), g["gmres_stops"]
    fr = solver.frozen
    assert fr.x0 is not None and fr.x0.shape == (fr.NL, fr.n2, 3)  # the last pass was warm-started
    M, b = _dense(fr)
    n = len(fr.leaves)
    ref = np.linalg.solve(M, b).reshape(n, fr.n2, 3)
    scale = np.max(np.abs(ref))
    rng = np.random.default_rng(7)
    exact = np.zeros((fr.NL, fr.n2, 3))
    exact[:n] = ref
    runs = {}
    for name, x0 in (("cold", None), ("warm", exact * (1 + 1e-3 * rng.normal(size=exact.shape))), ("exact", exact)):
        fr.x0 = x0
        X, res, _ = fr.solve_residual()
        runs[name] = fr.restarts
        assert fr.gmres_stop == "tolerance", (name, fr.gmres_stop)
        assert np.max(np.abs(np.asarray(X)[:n] - ref)) <= tol("float64", "gmres_dense") * scale, name
        assert np.all(np.asarray(X)[n:] == 0.0), name  # padded leaf rows stay zero
        assert res <= 1e-10, (name, res)
    assert runs["exact"] == 0 and runs["warm"] <= runs["cold"], runs
    # one restart of 30 reaches 1e-11 here: with restarts of 3 the warm start's saving shows in the count
    Mj, bj = jnp.asarray(M), jnp.asarray(b)
    solve = jax.jit(lambda x0: restarted_gmres(lambda x: Mj @ x, bj, x0, 1e-11, 500, restart=3))
    counts = {}
    for name, x0 in (("cold", bj), ("warm", jnp.asarray(exact[:n].reshape(-1) * (1 + 1e-3 * rng.normal(size=len(b)))))):
        x, counts[name], stop, _ = solve(x0)
        assert GMRES_STOPS[int(stop)] == "tolerance", name
        assert np.max(np.abs(np.asarray(x).reshape(ref.shape) - ref)) <= tol("float64", "gmres_dense") * scale, name
    assert int(counts["warm"]) < int(counts["cold"]) < 500, counts
    fr.x0 = np.zeros((fr.NL + 1, fr.n2, 3))
    with pytest.raises(ValueError, match="x0"):
        fr.solve_residual()


def test_restarted_gmres_stops_at_the_rounding_floor_float32():
    """float32 system with a tolerance float32 cannot reach (1e-12): the solve stops after a few restarts
    (a restart that does not lower the true residual ends it) instead of running all 200, and its result
    is the float64 dense solution to 1e-5; from the exact solution it stops at once."""
    rng = np.random.default_rng(3)
    m = 400
    R = rng.normal(size=(m, m))
    A64 = np.eye(m) - 0.9 * R / np.linalg.norm(R, 2)  # nonsymmetric, well conditioned (like I - rho T)
    b64 = rng.normal(size=m)
    ref = np.linalg.solve(A64, b64)
    A, b = jnp.asarray(A64, jnp.float32), jnp.asarray(b64, jnp.float32)
    solve = jax.jit(lambda b, x0: restarted_gmres(lambda x: A @ x, b, x0, 1e-12, 200))
    x, restarts, stop, _ = solve(b, b)
    assert x.dtype == jnp.float32
    assert GMRES_STOPS[int(stop)] == "no_gain", GMRES_STOPS[int(stop)]  # 1e-12 is far outside the slow-gain band
    assert 1 <= int(restarts) <= 10, int(restarts)
    assert np.max(np.abs(np.asarray(x, np.float64) - ref)) <= tol("float32", "gmres_floor") * np.max(np.abs(ref))
    assert np.linalg.norm(b64 - A64 @ np.asarray(x, np.float64)) < 1e-5 * np.linalg.norm(b64)
    _, again, _, _ = solve(b, x)  # the best iterate is a fixed point of the stop: one restart that does not improve it
    assert int(again) == 1, int(again)


def test_restarted_gmres_stops_on_a_nan_operator_float64():
    """float64: an operator that returns NaN ends the solve at once (0 restarts, x0 returned); the caller's
    residual check then sees the NaN (galerkin raises FloatingPointError on it)."""
    b = jnp.ones(5, jnp.float64)
    x, restarts, stop, steps = restarted_gmres(lambda x: x * jnp.nan, b, b, 1e-10, 50)
    assert int(restarts) == 0 and int(steps) == 0 and np.array_equal(np.asarray(x), np.ones(5))
    assert GMRES_STOPS[int(stop)] == "max_restarts"  # the loop never ran: NaN > atol is False


def test_restarted_gmres_counts_arnoldi_steps_float64():
    """float64: A with three distinct eigenvalues (diagonal, each repeated) has a Krylov space of dimension 3,
    so GMRES(30) solves it exactly in one restart of 3 Arnoldi steps (the 4th basis vector is zero: the
    breakdown is the solution, not a NaN), to 1e-12 of the dense solve; with restarts of 2 it needs more
    restarts and counts 2 steps each."""
    rng = np.random.default_rng(5)
    d = np.repeat([1.0, 2.0, 3.0], 20)
    b64 = rng.normal(size=len(d))
    A, b = jnp.asarray(np.diag(d)), jnp.asarray(b64)
    x, restarts, stop, steps = restarted_gmres(lambda x: A @ x, b, jnp.zeros_like(b), 1e-10, 50)
    assert GMRES_STOPS[int(stop)] == "tolerance" and int(restarts) == 1 and int(steps) == 3, (int(restarts), int(steps))
    assert np.max(np.abs(np.asarray(x) - b64 / d)) <= 1e-12 * np.max(np.abs(b64 / d))
    x2, restarts2, stop2, steps2 = restarted_gmres(lambda x: A @ x, b, jnp.zeros_like(b), 1e-10, 50, restart=2)
    assert GMRES_STOPS[int(stop2)] == "tolerance" and int(restarts2) >= 2 and int(steps2) == 2 * int(restarts2)
    assert np.max(np.abs(np.asarray(x2) - b64 / d)) <= 1e-9 * np.max(np.abs(b64 / d))


def _skew_system(m: int, a: float, c: float):
    """A = a I + c S with S block-diagonal [[0, 1], [-1, 0]] (S^T = -S, S^2 = -I): GMRES(1) lowers the
    residual by exactly the factor c / sqrt(a^2 + c^2) each restart (|A r|^2 = (a^2 + c^2) |r|^2, r . A r =
    a |r|^2), whatever r is."""
    S = np.kron(np.eye(m // 2), np.array([[0.0, 1.0], [-1.0, 0.0]]))
    return a * np.eye(m) + c * S


@pytest.mark.parametrize("c", [3.0, 0.5])
def test_restarted_gmres_slow_gain_stop_float64(c):
    """float64, GMRES(1) on a I + c S (a rate known in closed form, ``_skew_system``): with c = 3 each
    restart gains 5.1 % (< MIN_GAIN 10 %), so the solve stops on "slow_gain" at the first restart whose
    residual is within GAIN_BAND x tol (not earlier: far above the tolerance slow restarts go on), with
    the residual and the error against the dense solve that this predicts; min_gain 0 runs on to the
    tolerance. With c = 0.5 (gain 55 %) the stop never fires and the solve ends on "tolerance"."""
    m, tol = 64, 1e-4
    A64 = _skew_system(m, 1.0, c)
    rng = np.random.default_rng(11)
    b64 = rng.normal(size=m)
    ref = np.linalg.solve(A64, b64)
    A, b = jnp.asarray(A64), jnp.asarray(b64)
    rate = c / np.hypot(1.0, c)

    def run(g):
        return jax.jit(lambda: restarted_gmres(lambda x: A @ x, b, jnp.zeros(m), tol, 1000, restart=1, min_gain=g))()

    x, restarts, stop, steps = (np.asarray(v) for v in run(0.1))
    assert int(steps) == int(restarts)  # GMRES(1): one Arnoldi step a restart
    r = np.linalg.norm(b64 - A64 @ x) / np.linalg.norm(b64)
    if c > 1:
        n = int(np.ceil(np.log(transport.GAIN_BAND * tol) / np.log(rate)))  # first restart inside the band
        assert GMRES_STOPS[int(stop)] == "slow_gain" and int(restarts) == n, (GMRES_STOPS[int(stop)], int(restarts), n)
        assert r == pytest.approx(rate**n, rel=1e-9) and tol < r <= transport.GAIN_BAND * tol, r
        # |x - x*| <= |A^-1| |r| = |r| / sqrt(a^2 + c^2) (A / sqrt(a^2 + c^2) is orthogonal)
        err = np.linalg.norm(x - ref)
        assert err == pytest.approx(r * np.linalg.norm(b64) / np.hypot(1.0, c), rel=1e-9), err
        x0, restarts0, stop0, _ = (np.asarray(v) for v in run(0.0))  # the stop off: on to the tolerance
        n0 = int(np.ceil(np.log(tol) / np.log(rate)))
        assert GMRES_STOPS[int(stop0)] == "tolerance" and int(restarts0) == n0, (int(restarts0), n0)
    else:
        assert GMRES_STOPS[int(stop)] == "tolerance" and r <= tol, (GMRES_STOPS[int(stop)], r)
        assert int(restarts) == int(np.ceil(np.log(tol) / np.log(rate)))
    for bad, kw in (("min_gain", {"min_gain": 1.0}), ("band", {"band": 0.5}), ("inner", {"inner": 0.0})):
        with pytest.raises(ValueError, match=bad):
            restarted_gmres(lambda x: A @ x, b, b, tol, 10, **kw)


def test_fine_bucket_bounds():
    """``padding.fine_bucket``: at least n, at most ``bucket(n)``, a multiple of the quantum, padding under
    n / steps once a step is above the quantum, at most ``steps`` shapes per octave; bad input raises."""
    q = 2048
    sizes = {}
    for n in list(range(0, 5000, 7)) + list(range(5000, 3_000_000, 997)):
        r = fine_bucket(n, 4, q)
        assert max(n, 16) <= r <= bucket(n), n
        if bucket(n) > q:
            assert r % q == 0, (n, r)
        if n > 4 * q:
            assert r - n < n / 4, (n, r)
        sizes.setdefault(bucket(n), set()).add(r)
        assert fine_bucket(n, 0, q) == bucket(n)
    assert max(len(v) for v in sizes.values()) == 4
    assert fine_bucket(350_526, 4, q) == 393_216 and fine_bucket(702_756, 4, q) == 786_432  # office passes
    for bad in ((-1, 4, q), (10, -1, q), (10, 4, 0)):
        with pytest.raises(ValueError, match="fine_bucket"):
            fine_bucket(*bad)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_fine_link_rows_equal_power_of_two_rows(dtype, monkeypatch):
    """float64 / float32: the same galerkin solution (closed room, M1) frozen with its area-link rows padded to
    powers of two and to quarter steps (``transport.LINK_STEPS``; steps of 16 rows here so that the small room
    pads differently): fewer rows, the same blocks, the matvec and its transpose equal to a few ulp, and the
    solves (GMRES, from b and warm) and the gradient in E equal within the solve's tolerance."""
    cfg = wj.SolverConfig(method="galerkin", basis="M1", dtype=dtype, eps=5e-2, min_area=5e-2)
    sol = GalerkinSolver(_closed_room(), cfg).run()
    monkeypatch.setattr(transport, "LINK_QUANTUM", 16)
    frs = {}
    for steps in (0, 4):
        monkeypatch.setattr(transport, "LINK_STEPS", steps)
        frs[steps] = FrozenTransport(sol)
    a, b = frs[0], frs[4]
    L, Lp = a.n_area_links, a.n_power_links  # block links and power rows, each padded apart
    assert (b.n_area_links, b.n_power_links) == (L, Lp) and (len(a.K), len(a.Kp)) == (bucket(L), bucket(Lp))
    assert L <= len(b.K) <= len(a.K) and Lp <= len(b.Kp) <= len(a.Kp)
    assert len(b.K) + len(b.Kp) < len(a.K) + len(a.Kp), (L, Lp, len(b.K), len(b.Kp), len(a.K), len(a.Kp))
    for f, m in (("K", L), ("rec", L), ("emi", L), ("Kp", Lp), ("rec_p", Lp), ("emi_p", Lp)):
        assert np.array_equal(np.asarray(getattr(a, f))[:m], np.asarray(getattr(b, f))[:m]), f
    E, I, rho = a._args(None, None, None)
    x = jnp.asarray(np.random.default_rng(5).normal(size=(a.NL, a.n2, 3)), a.dtype)
    for f in ("_transport", "_transport_T"):
        ya, yb = (np.asarray(getattr(fr.op, f)(x, rho)) for fr in (a, b))
        assert np.max(np.abs(ya - yb)) <= tol(dtype, "link_layout") * np.max(np.abs(ya)), f
    solve_tol = tol(dtype, "gmres_dense" if dtype == "float64" else "gmres_floor")
    warm = np.asarray(a.coefficients()) * 0.999  # the differentiable solve's result, perturbed
    for x0 in (None, warm):
        Xs = []
        for fr in (a, b):
            fr.x0 = x0
            X, res, _ = fr.solve_residual()
            assert res <= LINEAR_OK[dtype], res
            Xs.append(np.asarray(X))
        assert np.max(np.abs(Xs[0] - Xs[1])) <= solve_tol * np.max(np.abs(Xs[0]))
    grads = [np.asarray(jax.grad(lambda e, fr=fr: jnp.sum(fr.coefficients(emission=e)))(E)) for fr in (a, b)]
    assert np.abs(grads[0]).max() > 0
    assert np.max(np.abs(grads[0] - grads[1])) <= solve_tol * np.max(np.abs(grads[0]))


def _as_blocks(fr):
    """The frozen operator's arrays with its power rows stored as 9 x 9-style blocks (row 0 only) among the
    block links, sorted by receiver, and no power rows: the layout before ``Kp`` (the dense-block path)."""
    L, Lp, n2 = fr.n_area_links, fr.n_power_links, fr.n2
    Kp = np.asarray(fr.Kp)[:Lp]
    K = np.concatenate([np.asarray(fr.K)[:L], np.zeros((Lp, n2, n2), Kp.dtype)])
    K[L:, 0] = Kp
    rec = np.concatenate([np.asarray(fr.rec)[:L], np.asarray(fr.rec_p)[:Lp]])
    emi = np.concatenate([np.asarray(fr.emi)[:L], np.asarray(fr.emi_p)[:Lp]])
    o = np.argsort(rec, kind="stable")
    n = transport.link_bucket(L + Lp)
    arrs = dict(fr._arrays())
    arrs.update(
        K=jnp.asarray(np.concatenate([K[o], np.zeros((n - L - Lp, n2, n2), K.dtype)])),
        rec=jnp.asarray(np.concatenate([rec[o], np.zeros(n - L - Lp, rec.dtype)])),
        emi=jnp.asarray(np.concatenate([emi[o], np.zeros(n - L - Lp, emi.dtype)])),
        Kp=jnp.zeros_like(fr.Kp[:16]),
        rec_p=jnp.zeros(16, jnp.int32),
        emi_p=jnp.zeros(16, jnp.int32),
        emi_p_sort=jnp.arange(16, dtype=jnp.int32),
    )
    arrs["emi_sort"] = jnp.asarray(np.argsort(np.asarray(arrs["emi"]), kind="stable"), jnp.int32)
    return transport.Operator(fr._static, arrs)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_power_rows_equal_dense_blocks(dtype):
    """float64 / float32: a galerkin solution with power links (closed room, M2: 4 x 4 blocks) frozen with
    its power links as single rows Kp f[Lp, n2]; the matvec and its transpose equal those of the same links
    stored as blocks with one nonzero row (the layout before; brute force over the same arrays) to a few ulp
    (``link_layout``: 1e-14 / 1e-6 relative max), and not without the rows; Kp takes n2 numbers a power
    link, not n2^2; zero blocks are not stored; the GMRES solution solves the dense-block system too."""
    cfg = wj.SolverConfig(method="galerkin", basis="M2", dtype=dtype, eps=5e-2, min_area=5e-2)
    sol = GalerkinSolver(_closed_room(), cfg).run()
    fr = FrozenTransport(sol)
    L, Lp = fr.n_area_links, fr.n_power_links
    assert Lp > 0 and L > 0, (L, Lp)
    assert np.asarray(fr.Kp).shape == (transport.link_bucket(Lp), fr.n2)
    assert np.all(np.asarray(fr.Kp)[Lp:] == 0) and np.all(np.asarray(fr.K)[L:] == 0)
    # zero blocks (links that deliver nothing) are not stored: every stored block is nonzero, and with the
    # dropped ones they are the solution's area links
    assert np.all(np.any(np.asarray(fr.K)[:L] != 0, axis=(1, 2)))
    assert np.all(np.any(np.asarray(fr.Kp)[:Lp] != 0, axis=1))
    pe = [sol.links[i].power_emitter for i in fr._area_shot_ids]
    n_power = sum(0 if p is None else len(p) for p in pe)
    n_links = sum(len(sol.links[i].receiver) for i in fr._area_shot_ids)
    assert L + Lp + fr.n_zero_links == n_links + n_power, (L, Lp, fr.n_zero_links, n_links, n_power)
    assert np.all(np.diff(np.asarray(fr.rec_p)) >= 0)  # sorted scatter, padded rows included
    assert fr.memory()["Kp"] == len(fr.Kp) * fr.n2 * np.dtype(fr._np_dtype).itemsize
    dense = _as_blocks(fr)
    E, I, rho = fr._args(None, None, None)
    x = jnp.asarray(np.random.default_rng(9).normal(size=(fr.NL, fr.n2, 3)), fr.dtype)
    for f in ("_transport", "_transport_T"):
        ya, yb = np.asarray(getattr(fr.op, f)(x, rho)), np.asarray(getattr(dense, f)(x, rho))
        assert np.max(np.abs(ya - yb)) <= tol(dtype, "link_layout") * np.max(np.abs(yb)), f
    # the power rows carry light: without them the matvec differs by far more than rounding
    bare = dict(fr._arrays(), Kp=jnp.zeros_like(fr.Kp))
    y0 = np.asarray(transport.Operator(fr._static, bare)._transport(x, rho))
    yb = np.asarray(dense._transport(x, rho))
    assert np.max(np.abs(y0 - yb)) > 1e3 * tol(dtype, "link_layout") * np.max(np.abs(yb))
    X, res, _ = fr.solve_residual()
    assert res <= LINEAR_OK[dtype] and fr.gmres_stop in ("tolerance", "no_gain", "slow_gain"), (res, fr.gmres_stop)
    r = np.asarray(fr.op._source(E, I, rho)) - (np.asarray(X) - np.asarray(dense._transport(X, rho)))
    assert np.max(np.abs(r)) <= 10 * res * np.max(np.abs(np.asarray(fr.op._source(E, I, rho)))), "dense residual"
