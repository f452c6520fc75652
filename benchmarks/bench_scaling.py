"""Scaling with scene size: k closed rooms side by side (k = 1, 2, 4, 8, 16), direct light and full global
illumination, M3 at a fixed eps: solve time and peak memory against input polygons, fitted exponents.

Rooms: ``small`` (a closed 2 m box with a box on the floor and a ceiling lamp, 12 polygons) or
``office`` (wavjax's office room, about 710 polygons, four ceiling panels). Each room is shifted by
its width plus 10 cm, so no light passes between rooms, but every pair of surfaces that face each
other across rooms is still a candidate pair: without clustering the first links grow like the
square of the polygon count. Runs: ``direct`` (shooting, each emitter shoots once), ``shooting`` and
``galerkin`` (full global illumination to shoot_tol / until no link is refined; first links between
clusters, ``wavjax.clustering``), ``galerkin_nc`` (the same without clustering). Each run is a
separate process (peak RSS is per process); the solve is repeated in it so that ``solve s`` excludes
compilation. ``--cache DIR`` turns JAX's persistent compilation cache on in every run (a folder of your
own, e.g. under /tmp): the runs for larger k then load most kernels that k = 1 compiled, which saves
minutes of wall time on a loaded machine and changes no solve-s figure (those are second solves). Prints
figures, asserts nothing. Galerkin rows also print the solve's split: ``oracle`` (the refinement passes, visibility
included) and ``linear`` (operator builds and linear solves), seconds of the second solve, and a line per run with
each solved pass's GMRES restarts, stop reason (``transport.GMRES_STOPS``), Arnoldi steps (one matvec each) and
operator build + linear solve seconds.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_scaling.py [--room small] [--ks 1,2,4,8,16] [--runs galerkin]
        [--cache /tmp/$USER/jax_cache] [--profile /tmp/$USER/prof]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's wavjax, not an installed copy
import wavjax as wj  # noqa: E402
from wavjax.scenes import box_faces, rectangle  # noqa: E402


def small_room(prefix: str = "") -> list:
    faces = box_faces((0, 0, 0), (2, 2, 2), inward=True, prefix=prefix, reflectance=(0.6, 0.5, 0.4))
    faces += box_faces(
        (0.7, 0.7, 0), (1.3, 1.3, 0.6), inward=False, prefix=f"{prefix}cube_", reflectance=(0.5,) * 3, skip=("bottom",)
    )
    lamp = rectangle(
        (1, 1, 1.99), (0.25, 0, 0), (0, -0.25, 0), reflectance=(0, 0, 0), emission=(50,) * 3, name=f"{prefix}lamp"
    )
    return faces + [lamp]


def rooms(kind: str, k: int) -> wj.Scene:
    if kind == "small":
        one, width = small_room(), 2.0
    else:
        from wavjax.scenes.office import office_room

        one, width = list(office_room().surfaces), 6.0
    out = []
    for i in range(k):
        shift = np.array([i * (width + 0.1), 0.0, 0.0])
        out += [
            wj.Surface(s.vertices + shift, s.reflectance, s.emission, name=f"r{i}_{s.name}") for s in one
        ]  # fmt: skip
    return wj.Scene(out, name=f"{kind}_x{k}")


def one(kind: str, k: int, run: str, eps: float, min_area: float, oracle_area: str = "reach", cache=None,
        profile=None) -> dict:  # fmt: skip
    if cache:
        wj.enable_compilation_cache(cache)
    scene = rooms(kind, k)
    n_emit = sum(s.is_emitter for s in scene.surfaces)
    method = "galerkin" if run.startswith("galerkin") else "shooting"
    cfg = wj.SolverConfig(
        method=method,
        eps=eps,
        min_area=min_area,
        max_shots=n_emit if run == "direct" else 100_000,
        clustering=run != "galerkin_nc",
        oracle_area=oracle_area,
    )
    t0 = time.perf_counter()
    first = wj.solve(scene, cfg).stats
    t1 = time.perf_counter()
    if profile:  # cProfile of the second (timed) solve, to profile/<room>_<run>_k<k>.pstats
        import cProfile

        Path(profile).mkdir(parents=True, exist_ok=True)
        prof = cProfile.Profile()
        s = prof.runcall(wj.solve, scene, cfg).stats
        prof.dump_stats(str(Path(profile) / f"{kind}_{run}_k{k}.pstats"))
    else:
        s = wj.solve(scene, cfg).stats
    return dict(
        polygons=len(scene.surfaces),
        first_seconds=t1 - t0,
        compile_seconds=first["compile_seconds"],
        solve_seconds=s["seconds"],
        patches=s["patches"],
        links=s["links"],
        links_per_room=s["links"] / k,
        blocked=((s.get("galerkin") or {}).get("clustering") or {}).get("blocked", 0),
        # galerkin's split of the solve: oracle passes (visibility included) and operator builds + linear solves
        oracle_seconds=(s.get("galerkin") or {}).get("oracle_seconds", float("nan")),
        linear_seconds=(s.get("galerkin") or {}).get("solve_seconds", float("nan")),
        # per solved pass: GMRES restarts, why it stopped, Arnoldi steps (matvecs), [operator build s, solve s]
        passes={
            key: (s.get("galerkin") or {}).get(key, [])
            for key in ("restarts", "gmres_stops", "gmres_steps", "linear_split")
        },
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    )


def _secs(x: float) -> str:
    """Seconds in an 8-wide column, '-' where the run has no such part (shooting rows have no galerkin split)."""
    return f"{x:8.1f}" if np.isfinite(x) else f"{'-':>8s}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--room", default="small", choices=("small", "office"))
    ap.add_argument("--ks", default="1,2,4,8,16")
    ap.add_argument("--runs", default="direct,shooting,galerkin")
    ap.add_argument("--eps", type=float, default=1e-2)
    ap.add_argument("--min-area", type=float, default=1e-2)
    ap.add_argument("--oracle-area", default="reach", choices=("reach", "scene"), help="SolverConfig.oracle_area")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per run before it is reported as not done")
    ap.add_argument("--cache", default=None, help="JAX persistent compilation cache folder for every run")
    ap.add_argument("--profile", default=None, help="folder: cProfile each run's second solve into a .pstats file")
    ap.add_argument("--one", nargs=2, metavar=("K", "RUN"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        r = one(args.room, int(args.one[0]), args.one[1], args.eps, args.min_area, args.oracle_area, args.cache,
                args.profile)  # fmt: skip
        print(json.dumps(r))
        return
    print(f"room {args.room}, M3, eps {args.eps:g}, min_area {args.min_area:g}, float32, oracle {args.oracle_area}")
    head = ("run", "k", "polys", "solve s", "compile", "patches", "links", "RSS MB", "blocked", "links/room", "oracle",
            "linear")  # fmt: skip
    widths = ("11", ">3", ">6", ">8", ">8", ">8", ">9", ">7", ">8", ">10", ">8", ">8")
    print(" ".join(f"{h:{w}s}" for h, w in zip(head, widths, strict=True)))
    for run in args.runs.split(","):
        rows = []
        for k in (int(x) for x in args.ks.split(",")):
            cmd = [sys.executable, __file__, "--room", args.room, "--eps", str(args.eps), "--min-area",
                   str(args.min_area), "--oracle-area", args.oracle_area, "--one", str(k), run]  # fmt: skip
            cmd += ["--cache", args.cache] if args.cache else []
            cmd += ["--profile", args.profile] if args.profile else []
            try:
                out = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout, check=True)
            except subprocess.TimeoutExpired:
                print(f"{run:11s} {k:3d}  not done in {args.timeout:.0f} s", flush=True)
                break
            except subprocess.CalledProcessError as err:
                print(f"{run:11s} {k:3d}  failed: {err.stderr.strip().splitlines()[-1]}", flush=True)
                break
            r = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(r)
            print(
                f"{run:11s} {k:3d} {r['polygons']:6d} {r['solve_seconds']:8.2f} {r['compile_seconds']:8.2f} "
                f"{r['patches']:8d} {r['links']:9d} {r['peak_rss_mb']:7.0f} {r['blocked']:8d} "
                f"{r['links_per_room']:10.0f} {_secs(r['oracle_seconds'])} {_secs(r['linear_seconds'])}",
                flush=True,
            )
            ps = r.get("passes") or {}
            if ps.get("restarts"):  # galerkin: each solved pass's linear solve
                split = " ".join(f"{b:.1f}+{x:.1f}" for b, x in ps["linear_split"])
                print(f"{'':15s} passes: GMRES restarts {ps['restarts']}, stops {ps['gmres_stops']}, Arnoldi steps "
                      f"{ps['gmres_steps']}, build+solve s {split}", flush=True)  # fmt: skip
        if len(rows) >= 2:
            n = np.log([r["polygons"] for r in rows])
            e_t = np.polyfit(n, np.log([r["solve_seconds"] for r in rows]), 1)[0]
            e_m = np.polyfit(n, np.log([r["peak_rss_mb"] for r in rows]), 1)[0]
            print(f"  {run}: fitted exponent, time {e_t:.2f}, peak RSS {e_m:.2f} (goal <= 1.2)")


if __name__ == "__main__":
    main()
