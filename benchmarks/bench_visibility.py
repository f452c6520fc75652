"""Visibility backends: exact (backprojection + Lambert) against ray sampling.

Part 1, queries: visible fractions of a square light from floor points through C candidate
triangles, float64, the exact kernel (points/s and point x occluder pairs/s) against the ray
backend's kernel-weighted fractions at 16, 256 and 4096 samples, each with its error against
the exact value (mean and max |V - V_exact| over the points): "at equal error" reads off the row.

Part 2, solves: relative L2 error of the floor's radiosity (64 x 64 points) against
``exact_direct_radiosity`` over an eps sweep, M3, float64, for ``exact`` and ``ray`` (64 samples),
with and without discontinuity meshing, on figure2_area, figure2_point and a unit cube under three
coloured area lights whose cube faces are black (rho = 0: the floor's light is then direct only,
so the exact direct light is the reference). Each setting is solved twice, the second time with
every kernel compiled; its solve seconds, the first solve's compile seconds, the seconds spent in
the exact backend's kernel calls (``vis s``, packing and read-back included) and the memory
(hierarchy bytes), the weighted points (``wpts``: points of emitters with non-constant unshot radiosity)
and the process CPU seconds of the second solve (``cpu s``; on a shared machine closer to what an idle
one's wall time would be) are printed, then the first setting of each method that reaches 1 %, 0.5 %,
0.1 % and 0.01 %, and the memory of M3 + DM over that of M3 at each error reached by both. ``--dm events``
(or ``all``: off, on and events) adds M3 + DM with the EV / VE event lines inside penumbrae
(``SolverConfig.dm_event_lines``), labelled ``+DM+EV``.
Prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_visibility.py [--part queries|solves|all] [--scenes ...] [--eps ...]
        [--backends exact,ray] [--dm both|off|on|events|all]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import wavjax as wj  # noqa: E402
from wavjax.reference.exact import exact_direct_radiosity  # noqa: E402
from wavjax.scene import Scene  # noqa: E402
from wavjax.scenes import box_faces, figure2_area, figure2_point, rectangle  # noqa: E402
from wavjax.visibility import exact as ex  # noqa: E402
from wavjax.visibility import ray  # noqa: E402

EMIT = np.array([[1.75, 1.75, 2.0], [0.0, 0.5, 0.0], [0.5, 0.0, 0.0]])  # u x v = -z: faces the floor
UP = np.array([0.0, 0.0, 1.0])


def _median_seconds(fn, *args, reps=5):
    """Median wall seconds of fn(*args) after one warm-up call, and its result."""
    out = fn(*args)  # compile / warm up
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn(*args)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _occluders(rng, C):
    """C random triangles between the floor and the light, over the light's footprint."""
    c = np.c_[rng.uniform(1.5, 2.5, (C, 2)), rng.uniform(0.4, 1.6, C)]
    return c[:, None, :] + rng.uniform(-0.25, 0.25, (C, 3, 3))


def bench_queries(n_points=2048):
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(1.0, 3.0, (n_points, 2)), np.zeros(n_points)]
    nrm = np.broadcast_to(UP, (n_points, 3))
    print(f"Part 1: {n_points} floor points, float64, median of 5 (compile excluded)")
    print(f"{'C':>3s} {'backend':>12s} {'points/s':>10s} {'pairs/s':>10s} {'mean err':>9s} {'max err':>9s}")
    for C in (2, 8, 32):
        tris = _occluders(rng, C)
        em = np.repeat(EMIT[None], n_points, 0)
        t, V = _median_seconds(lambda em, tris: ex.area_fraction(pts, em, tris, normals=nrm), em, tris)
        print(f"{C:3d} {'exact':>12s} {n_points / t:10.0f} {n_points * C / t:10.0f} {'~1e-12':>9s} {'':>9s}")
        Cp = max(8, 1 << (C - 1).bit_length())
        tp = np.zeros((n_points, Cp, 9))
        tp[:, :C] = tris.reshape(C, 9)
        tv = np.broadcast_to(np.arange(Cp) < C, (n_points, Cp))
        for s in (16, 256, 4096):
            st = ray.emitter_samples(s)
            y = EMIT[0] + st[:, :1] * EMIT[1] + st[:, 1:] * EMIT[2]
            yy = np.repeat(y[None], n_points, 0)
            w = np.ones((n_points, len(st)))
            t, Vr = _median_seconds(ray.link_fractions, pts[:, None, :], yy, w, tp, tv, nrm, -nrm, reps=3)
            err = np.abs(Vr[:, 0] - V)
            print(
                f"{C:3d} {'ray ' + str(len(st)):>12s} {n_points / t:10.0f} {n_points * C / t:10.0f} "
                f"{err.mean():9.2e} {err.max():9.2e}"
            )


def cube_black(emission=100.0, light_size=0.3) -> Scene:
    """The cube of [HA04] Figure 5 under its three coloured area lights, cube faces black (rho = 0)."""
    surfaces = [rectangle((2.0, 2.0, 0.0), (2.0, 0, 0), (0, 2.0, 0), reflectance=(0.6,) * 3, name="floor")]
    surfaces += box_faces(
        (1.5, 1.5, 0.0), (2.5, 2.5, 1.0), inward=False, prefix="cube_", reflectance=(0.0,) * 3, skip=("bottom",)
    )
    h = 0.5 * light_size
    angles = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    for a, rgb, name in zip(angles, np.eye(3), ("red", "green", "blue"), strict=True):
        pos = (2 + 1.2 * np.cos(a), 2 + 1.2 * np.sin(a), 3.0)
        surfaces.append(rectangle(pos, (0, h, 0), (h, 0, 0), reflectance=(0, 0, 0), emission=rgb * emission, name=name))
    return Scene(surfaces, name="cube_black_area")


_DM_SUFFIX = {False: "", True: "+DM", "events": "+DM+EV"}  # "events": DM with EV / VE event lines
SCENES = {"figure2_area": figure2_area, "figure2_point": figure2_point, "cube_area": cube_black}
TARGETS = (1e-2, 5e-3, 1e-3, 1e-4)


def bench_solves(scenes, eps_list, min_area, samples, time_limit, backends=("exact", "ray"), dms=(False, True)):
    print(f"\nPart 2: M3, float64, min_area {min_area:g}, ray samples {samples}; second solve of each setting")
    for name in scenes:
        scene = SCENES[name]()
        pts = None
        ref = None
        reached = {}
        print(f"\n{name}")
        head = f"{'method':>14s} {'eps':>8s} {'solve s':>8s} {'compile':>8s} {'vis s':>7s} {'patches':>8s} {'KB':>8s}"
        print(head + f" {'L2 err':>9s} {'wpts':>6s} {'cpu s':>7s}")
        for vis in backends:
            for dm in dms:
                label = vis + _DM_SUFFIX[dm]
                for eps in eps_list:
                    cfg = wj.SolverConfig(
                        basis="M3", eps=eps, min_area=min_area, visibility=vis, samples=samples,
                        discontinuities=bool(dm), dtype="float64", dm_event_lines=dm == "events",
                    )  # fmt: skip
                    compile_s = wj.solve(scene, cfg).stats["compile_seconds"]
                    cpu0 = time.process_time()
                    sol = wj.solve(scene, cfg)
                    cpu_s = time.process_time() - cpu0  # on a shared machine closer to an idle one's wall time
                    if pts is None:
                        pts = sol.surface_points("floor", n=64)
                        ref = exact_direct_radiosity(scene, "floor", pts)
                    B = sol.radiosity(pts, "floor")
                    err = float(np.linalg.norm(B - ref) / np.linalg.norm(ref))
                    s = sol.stats
                    kb = s["memory_bytes"] / 1024
                    vis_s = s["visibility"].get("exact_kernel_seconds", float("nan"))
                    wpts = s["visibility"].get("exact_weighted_points", 0)  # points of non-constant emitters
                    print(
                        f"{label:>14s} {eps:8.1e} {s['solve_seconds']:8.2f} {compile_s:8.2f} {vis_s:7.2f} "
                        f"{s['patches']:8d} {kb:8.1f} {err:9.2e} {wpts:6d} {cpu_s:7.2f}",
                        flush=True,
                    )
                    for tgt in TARGETS:
                        if err <= tgt and (label, tgt) not in reached:
                            reached[(label, tgt)] = (s["solve_seconds"], kb, eps)
                    if s["solve_seconds"] > time_limit:
                        break  # smaller eps would only take longer
        print(f"\n{name}: first setting of the sweep reaching each error (solve seconds, KB, eps)")
        labels = [v + _DM_SUFFIX[dm] for v in backends for dm in dms]
        for label in labels:
            cells = []
            for tgt in TARGETS:
                r = reached.get((label, tgt))
                got = "never" if r is None else f"{r[0]:.2f} s, {r[1]:.0f} KB (eps {r[2]:.0e})"
                cells.append(f"{tgt:.2%}: {got}")
            print(f"{label:>9s}  " + " | ".join(cells))
        for vis in backends:
            for suffix in ("+DM", "+DM+EV"):
                ratios = []
                for tgt in TARGETS:
                    a, b = reached.get((vis, tgt)), reached.get((vis + suffix, tgt))
                    if a is not None and b is not None:
                        ratios.append(f"{tgt:.2%}: {b[1] / a[1]:.2f}")
                if ratios:
                    what = suffix.replace("+", " + ")
                    print(f"{vis:>9s}  memory of M3{what} / M3 at equal error: " + " | ".join(ratios))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="all", choices=("queries", "solves", "all"))
    ap.add_argument("--scenes", default="figure2_area,figure2_point,cube_area")
    ap.add_argument("--eps", default="1e-2,3e-3,1e-3,3e-4,1e-4,3e-5,1e-5,3e-6")
    ap.add_argument("--backends", default="exact,ray")
    ap.add_argument("--dm", default="both", choices=("both", "off", "on", "events", "all"))
    ap.add_argument("--min-area", type=float, default=1e-5)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--time-limit", type=float, default=120.0, help="stop a sweep after a solve this slow (s)")
    args = ap.parse_args()
    if args.part in ("queries", "all"):
        bench_queries()
    if args.part in ("solves", "all"):
        eps = [float(e) for e in args.eps.split(",")]
        dms = {
            "both": (False, True), "off": (False,), "on": (True,), "events": ("events",), "all": (False, True, "events")
        }[args.dm]  # fmt: skip
        backends = tuple(args.backends.split(","))
        bench_solves(args.scenes.split(","), eps, args.min_area, args.samples, args.time_limit, backends, dms)


if __name__ == "__main__":
    main()
