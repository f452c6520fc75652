"""Visibility work and CPU time with and without discontinuity meshing on area-light scenes [HA04 4.3].

With discontinuity meshing a piece wholly in the umbra or wholly lit needs no visibility query: the
solver records which side of the shooter's shadow each piece lies on and answers V = 0 / V = 1 there
(``stats["visibility"]["known_points"]``). Per scene and method: visibility points asked, points
answered by shaft culling, by a known side, and queried (ray or GL); rays cast; process CPU seconds of
the solve, measured around ``wj.solve`` alone and nothing subtracted (median of ``--repeat`` runs after a
warm-up run, the runs with and without DM interleaved); the compile seconds (JAX's own events, wall) of the
timed runs, which a warm solve should not have, and of the first run; leaves. Prints a markdown table,
asserts nothing.

    .venv/bin/python benchmarks/bench_dm_visibility.py [--eps 1e-3] [--repeat 3] [--scenes figure2,cube,cabin]
        [--jax-cache DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax and paper_repro, not an installed copy

import wavjax as wj  # noqa: E402


def _scenes(names):
    out = {}
    for name in names:
        if name == "figure2":
            out[name] = (wj.load_scene(ROOT / "configs/scenes/figure2_area.toml"), {})
        elif name == "cube":
            out[name] = (wj.load_scene(ROOT / "configs/scenes/cube_rgb_area.toml"), {})
        elif name == "cabin":  # the Figure 7 detail: the crop box and direct light only, as that figure solves it
            from paper_repro.common import crop_scene, load_experiment

            exp = load_experiment("figure7")
            crop = exp.get("crop")
            scene = crop_scene(wj.load_scene(ROOT / "configs/scenes/cabin_living_area.toml"), crop["lo"], crop["hi"])
            out[name] = (scene, {"max_shots": int(exp.get("max_shots"))})
        else:
            raise ValueError(f"--scenes: unknown scene {name!r} (figure2, cube, cabin)")
    return out


def _run(scene, cfg):
    cpu0 = time.process_time()
    sol = wj.solve(scene, cfg)
    return sol.stats, time.process_time() - cpu0  # raw process CPU: compile time is reported apart


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--min-area", type=float, default=2e-3)
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenes", default="figure2,cube,cabin")
    ap.add_argument("--no-warmup", action="store_true", help="time the first solve (its compile time included)")
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    print(f"{args.basis}, eps {args.eps:g}, min_area {args.min_area:g}, {args.dtype}, ray visibility, ")
    warm = "" if args.no_warmup else " after a warm-up run"
    print(f"CPU s: median of {args.repeat} runs{warm}, with and without DM interleaved, process CPU around the solve")
    print("compile s: JAX's compile events (wall), summed over the timed runs / of the first run\n")
    cols = (
        "| scene | DM | points | culled | known | queried | rays | leaves | DM splits | CPU s | "
        "compile s, timed | compile s, first |"
    )
    print(cols)
    print("|" + "---|" * (cols.count("|") - 1))
    for name, (scene, extra) in _scenes(args.scenes.split(",")).items():
        cfgs = {
            dm: wj.SolverConfig(
                basis=args.basis,
                eps=args.eps,
                min_area=args.min_area,
                dtype=args.dtype,
                discontinuities=dm,
                visibility="ray",
                **extra,
            )
            for dm in (False, True)
        }
        runs = {dm: [] for dm in cfgs}
        first = {}
        for it in range(args.repeat + (0 if args.no_warmup else 1)):
            for dm, cfg in cfgs.items():  # interleaved, so that load changes hit both alike
                stats, cpu = _run(scene, cfg)
                first.setdefault(dm, stats["compile_seconds"])
                if it > 0 or args.no_warmup:
                    runs[dm].append((stats, cpu))
        for dm in cfgs:
            stats = runs[dm][-1][0]
            cpu = float(np.median([c for _, c in runs[dm]]))
            comp = sum(st["compile_seconds"] for st, _ in runs[dm])
            v, d = stats["visibility"], stats["discontinuities"]
            print(
                f"| {name} | {'yes' if dm else 'no'} | {v['points']} | {v['culled_points']} | "
                f"{v.get('known_points', 0)} | {v['queried_points']} | {v['rays']} | {stats['leaves']} | "
                f"{d['introduced']} | {cpu:.2f} | {comp:.2f} | {first[dm]:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
