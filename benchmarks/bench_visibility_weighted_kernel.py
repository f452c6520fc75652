"""The weighted exact-visibility pass alone, before/after in one process (float64).

1. The weighted kernel (``exact._vff_flat_w``) with its live free pieces gathered into ``exact.WCAP`` slots
   per point against every piece slot (``wcap=None``, the code before the compaction): ms per weighted
   point, how many points overflowed the slots (status 3, done again uncompacted in a solve), and the
   largest difference of the weighted integrals relative to int_E f G; and three weights at once (one per
   colour channel, ``exact.CHANNEL_V``), ms per point.
2. The emitter monomials of the weighted query rows (``exact.solver_fill``): one ``legendre_monomials``
   per distinct node and a dict look-up per row (before) against ``legendre_monomials_many`` and a
   gather (``exact._row_monomials``, after).
3. Whole figure2_area solves (M3, exact) with the compacted weighted pass and with every slot, interleaved.

Scene: the square light of figure2_area, a bi-quadratic weight (M3), floor points under it, 2 to 12
candidate triangles (figure2's turned occluder and small random triangles), padded to 16 candidates as
the solver pads a link with that many. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_visibility_weighted_kernel.py [--points 2048]
"""

from __future__ import annotations

import argparse
import time
from types import SimpleNamespace

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from wavjax.visibility import exact as ex  # noqa: E402
from wavjax.visibility import weighted as wt  # noqa: E402

LIGHT = np.array([[1.75, 1.75, 2.0], [1.75, 2.25, 2.0], [2.25, 2.25, 2.0], [2.25, 1.75, 2.0]])  # faces -z


def occluders(rng, n_random):
    a = np.radians(25.0)
    u = 0.5 * np.array([np.cos(a), np.sin(a), 0.0])
    v = 0.5 * np.array([-np.sin(a), np.cos(a), 0.0])
    p = np.array([2.0, 2.0, 1.0])
    q = np.array([p - u - v, p + u - v, p + u + v, p - u + v])
    tris = [q[[0, 1, 2]], q[[0, 2, 3]]]
    for _ in range(n_random):
        tris.append(np.r_[rng.uniform(1.6, 2.4, 2), rng.uniform(1.2, 1.8)] + rng.uniform(-0.12, 0.12, (3, 3)))
    return np.array(tris)


def kernel_inputs(rng, N, tris, C=16):
    c, e1, e2, m = wt._frame(LIGHT)
    E = np.zeros((N, 4, 2))
    E[:] = np.stack([(LIGHT - c) @ e1, (LIGHT - c) @ e2], axis=1)
    x = np.c_[rng.uniform(1.2, 2.8, (N, 2)), np.zeros(N)]
    n = np.broadcast_to([0.0, 0.0, 1.0], (N, 3)).copy()
    tp = np.zeros((N, C, 3, 3))
    tp[:, : len(tris)] = tris
    tv = np.broadcast_to(np.arange(C) < len(tris), (N, C)).copy()
    Cw = np.zeros((5, 5))
    Cw[:3, :3] = rng.uniform(-2, 2, (3, 3))
    Cw[0, 0] = 6.0
    frame = np.broadcast_to(np.stack([c, e1, e2, m]), (N, 4, 3)).copy()
    return x, n, frame, E, np.full(N, 4), tp, tv, np.broadcast_to(Cw, (N, 5, 5)).copy()


def run(args, wcap, active=ex.ACTIVE):
    out = ex._vff_flat_w(*args, rtol=ex.RTOL[np.dtype(np.float64)], active=active, wcap=wcap)
    return [np.asarray(o) for o in out]


def bench_kernel(N, reps, caps=(None, ex.WCAP), configs=(0, 4, 10), channels=True):
    rng = np.random.default_rng(3)
    print(f"1. weighted kernel, {N} floor points per call, 16 candidate slots, active {ex.ACTIVE}, median of {reps}")
    print(f"{'tris':>5s} {'wcap':>6s} {'ms/point':>9s} {'overflow':>9s} {'max |dW| / W_free':>18s}")
    for n_random in configs:
        tris = occluders(rng, n_random)
        args = kernel_inputs(rng, N, tris)
        res = {}
        for wcap in caps:
            run(args, wcap)  # compile
        ts = {wcap: [] for wcap in caps}
        for _ in range(reps):  # interleaved
            for wcap in caps:
                t0 = time.perf_counter()
                res[wcap] = run(args, wcap)
                ts[wcap].append(time.perf_counter() - t0)
        ref = res[caps[0]]  # the first listed (None: every slot)
        scale = np.abs(ref[3]) + 1e-300
        for wcap in caps:
            new = res[wcap]
            ok = new[4] == 0  # overflowing points are done again over every slot in a solve
            d = max(np.max(np.abs(new[2] - ref[2])[ok] / scale[ok]), np.max(np.abs(new[3] - ref[3])[ok] / scale[ok]))
            over = int(np.sum(new[4] == 3))
            print(f"{len(tris):5d} {str(wcap):>6s} {1e3 * np.median(ts[wcap]) / N:9.4f} {over:9d} {d:18.2e}")
        if channels:  # one weight per colour channel (the first the same weight): one pass, f[B, 3]
            Cw = args[-1]
            args3 = args[:-1] + (np.stack([Cw, 0.5 * Cw + 1.0, Cw[:, ::-1]], axis=1),)
            run(args3, ex.WCAP)
            t3 = []
            for _ in range(reps):
                t0 = time.perf_counter()
                r3 = run(args3, ex.WCAP)
                t3.append(time.perf_counter() - t0)
            ok = (r3[4] == 0) & (res[ex.WCAP][4] == 0)
            d = np.max(np.abs(r3[2][:, 0] - res[ex.WCAP][2])[ok] / scale[ok])
            print(
                f"{len(tris):5d} {str(ex.WCAP) + ' x3':>6s} {1e3 * np.median(t3) / N:9.4f} {'':>9s} {d:18.2e}"
                "  (3 channels; difference: channel 0 against the single weight)"
            )


def bench_monomials(rows, nodes, reps=5):
    rng = np.random.default_rng(4)
    k = 3
    h = SimpleNamespace(
        origin=rng.normal(size=(nodes, 3)), u=rng.normal(size=(nodes, 3)), v=rng.normal(size=(nodes, 3))
    )
    solver = SimpleNamespace(h=h, k=k)
    e_rows = np.sort(rng.integers(0, nodes, rows))
    coef_n = rng.normal(size=(nodes, k * k))
    coef = coef_n[e_rows]
    fr_n = np.stack([np.stack([np.zeros(3), *np.linalg.qr(rng.normal(size=(3, 3)))[0].T]) for _ in range(nodes)])
    frames = fr_n[e_rows]

    def before():
        Cw = {}
        for q in range(rows):
            e = int(e_rows[q])
            if e not in Cw:
                c, e1, e2, _ = frames[q]
                Cw[e] = wt.legendre_monomials(k, coef[q], h.origin[e], h.u[e], h.v[e], c, e1, e2)
        return np.stack([Cw[int(e_rows[q])] for q in range(rows)])

    def after():
        return ex._row_monomials(solver, e_rows, coef, frames)

    ts = {before: [], after: []}
    for _ in range(reps):
        for f in (before, after):
            t0 = time.perf_counter()
            out = f()
            ts[f].append(time.perf_counter() - t0)
            ts.setdefault(f.__name__, out)
    diff = np.max(np.abs(ts["before"] - ts["after"])) / np.max(np.abs(ts["before"]))
    print(f"\n2. emitter monomials, {rows} weighted rows of {nodes} distinct nodes, k = {k}, median of {reps}")
    for f in (before, after):
        print(f"{f.__name__:>7s} {1e3 * np.median(ts[f]):8.2f} ms  {1e6 * np.median(ts[f]) / rows:7.2f} us/row")
    print(f"max relative difference {diff:.1e}")


def bench_solve(eps, reps):
    """figure2_area (its occluder's reflection reaches the floor: weighted points), M3, exact, min_area 1e-5:
    the compacted weighted pass against every slot (WCAP None) in one process, interleaved, after a
    compiling solve of each."""
    import wavjax as wj
    from wavjax.scenes import figure2_area

    sc = figure2_area()
    cfg = wj.SolverConfig(basis="M3", eps=eps, min_area=1e-5, visibility="exact", dtype="float64")
    caps = (None, ex.WCAP)
    out = {c: [] for c in caps}
    for rep in range(reps + 1):
        for cap in caps:
            ex.WCAP = cap
            cpu0 = time.process_time()
            sol = wj.solve(sc, cfg)
            sol.stats["cpu_seconds"] = time.process_time() - cpu0
            if rep:
                out[cap].append(sol)
    ex.WCAP = caps[-1]
    pts = out[None][0].surface_points("floor", n=64)
    B0 = out[None][0].radiosity(pts, "floor")
    print(f"\n3. figure2_area, M3, exact, eps {eps:g}, min_area 1e-5: solves after a compiling one, interleaved")
    head = f"{'wcap':>6s} {'solve s':>8s} {'cpu s':>7s} {'vis s':>7s} {'weighted pts':>12s} {'patches':>8s}"
    print(head + f" {'max |dB| / max B':>17s}")
    for cap in caps:
        for sol in out[cap]:
            v = sol.stats["visibility"]
            dB = np.max(np.abs(sol.radiosity(pts, "floor") - B0)) / np.max(np.abs(B0))
            print(
                f"{str(cap):>6s} {sol.stats['solve_seconds']:8.2f} {sol.stats['cpu_seconds']:7.2f} "
                f"{v['exact_kernel_seconds']:7.2f} "
                f"{v['exact_weighted_points']:12d} {sol.stats['patches']:8d} {dB:17.2e}"
            )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--part", default="all", choices=("kernel", "monomials", "solve", "all"))
    ap.add_argument("--eps", type=float, default=1e-5, help="the solve part's eps")
    ap.add_argument("--wcaps", default=f"None,{ex.WCAP}", help="slot counts to compare (None: every slot, first)")
    ap.add_argument("--tris", default="2,6,12", help="candidate triangles per point (2 + random ones)")
    a = ap.parse_args()
    if a.part in ("monomials", "all"):
        bench_monomials(4096, 300)
    if a.part in ("kernel", "all"):
        caps = tuple(None if c == "None" else int(c) for c in a.wcaps.split(","))
        bench_kernel(a.points, a.reps, caps, tuple(int(t) - 2 for t in a.tris.split(",")))
    if a.part in ("solve", "all"):
        bench_solve(a.eps, a.reps)


if __name__ == "__main__":
    main()
