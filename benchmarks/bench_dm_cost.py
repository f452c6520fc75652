"""Where discontinuity meshing's extra CPU goes on the area-light scenes [HA04 4.3], without a profiler's distortion.

Per scene, warm solves with and without DM interleaved (``--repeat`` rounds after a compiling one): the process
CPU of the whole solve and of its parts, each measured by wrapping the part's function with
``time.process_time`` (nested parts are included in their callers: the polygon power rows are inside the
oracle's checks, the known sides inside visibility). The parts: the oracle's errors (``Oracle.errors``, with
the exact power checks), the exact power rows of masked supports (``exact_power._pair_rows``: discontinuity
pieces and their children are masked supports), visibility (``Solver._visibility``, outermost calls), DM's
known sides (``DiscontinuityDriver.known_sides``), DM's splits (``DiscontinuityDriver.splits``: two-oracle test,
regions, ``split_patch``, special push-pull, ``Hierarchy.split_pieces``) and the children's links
(``refine.child_links``: regular splits of pieces included). Medians over the rounds; prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_cost.py [--scenes figure2,cube,cabin] [--repeat 3]
        [--jax-cache DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.discontinuity.driver as driver  # noqa: E402
import wavjax.exact_power as exact_power  # noqa: E402
import wavjax.oracle as oracle  # noqa: E402
import wavjax.refine as refine  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402

SCENES = {"figure2": "configs/scenes/figure2_area.toml", "cube": "configs/scenes/cube_rgb_area.toml"}


def _scene(name):
    """The scene and its extra solver settings; ``cabin``: the Figure 7 detail (crop, 3 shots), as
    bench_dm_visibility.py solves it."""
    if name == "cabin":
        from paper_repro.common import crop_scene, load_experiment

        exp = load_experiment("figure7")
        crop = exp.get("crop")
        scene = crop_scene(wj.load_scene(ROOT / "configs/scenes/cabin_living_area.toml"), crop["lo"], crop["hi"])
        return scene, {"max_shots": int(exp.get("max_shots"))}
    if name not in SCENES:
        raise ValueError(f"--scenes: unknown scene {name!r} ({', '.join(SCENES)}, cabin)")
    return wj.load_scene(ROOT / SCENES[name]), {}


PARTS = (
    ("oracle errors", oracle.Oracle, "errors"),
    ("  polygon power rows", exact_power, "_pair_rows"),
    ("visibility", solver_mod.Solver, "_visibility"),
    ("  DM known sides", driver.DiscontinuityDriver, "known_sides"),
    ("DM splits", driver.DiscontinuityDriver, "splits"),
    ("DM shadow regions (in known sides and splits)", driver, "shadow_regions"),
    ("children's links", refine, "child_links"),
)


def _timed(spent: dict, label: str, fn, outermost: bool):
    """fn wrapped to add its process CPU to spent[label] (only its outermost call where ``outermost``)."""
    depth = [0]

    def wrapper(*args, **kwargs):
        if outermost and depth[0]:
            return fn(*args, **kwargs)
        depth[0] += 1
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            depth[0] -= 1
            spent[label] += time.process_time() - t0

    return wrapper


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="figure2,cube")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--min-area", type=float, default=2e-3)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    spent: dict = defaultdict(float)
    for label, owner, name in PARTS:
        setattr(owner, name, _timed(spent, label, getattr(owner, name), outermost=name == "_visibility"))
    print(
        f"M3, eps {args.eps:g}, min_area {args.min_area:g}, float32, ray visibility; process CPU s of warm solves, "
        f"median of {args.repeat} after a compiling round, with and without DM interleaved\n"
    )
    for name in args.scenes.split(","):
        scene, extra = _scene(name)
        runs = {False: [], True: []}
        counts = {}
        for it in range(args.repeat + 1):
            for dm in (False, True):
                cfg = wj.SolverConfig(
                    basis="M3", dtype="float32", discontinuities=dm, visibility="ray", eps=args.eps,
                    min_area=args.min_area, **extra,
                )  # fmt: skip
                spent.clear()
                t0 = time.process_time()
                sol = wj.solve(scene, cfg)
                total = time.process_time() - t0
                if it:
                    runs[dm].append({"solve": total} | dict(spent))
                counts[dm] = (sol.stats["patches"], sol.stats["leaves"], sol.stats["links"])
        labels = ["solve"] + [label for label, _, _ in PARTS]
        print(f"{name}: patches / leaves / links: regular {counts[False]}, DM {counts[True]}")
        print("| part | regular CPU s | DM CPU s | DM - regular |")
        print("|---|---|---|---|")
        for label in labels:
            a, b = (float(np.median([r.get(label, 0.0) for r in runs[dm]])) for dm in (False, True))
            print(f"| {label} | {a:.3f} | {b:.3f} | {b - a:+.3f} |", flush=True)
        print()


if __name__ == "__main__":
    main()
