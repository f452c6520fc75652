"""Discontinuity splits before/after in one process: another checkout's ``discontinuity/driver.py`` against this
one's, alternating (old, new, then new, old, ...), with the process CPU of the whole solve, of the splits
(``DiscontinuityDriver.splits``) and of the shadow regions they and the known sides compute (``shadow_regions``,
wrapped in both drivers' namespaces), and the regions computed and splits introduced. The first round compiles
(its figures are printed, not to be compared). Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_split_ab.py --old /work/main [--scene cabin_detail]
        [--rounds 3] [--jax-cache DIR]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.discontinuity.driver as new  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402

SCENES = {"figure2": "configs/scenes/figure2_area.toml", "cube": "configs/scenes/cube_rgb_area.toml"}


def _scene(name: str):
    """The scene and its extra settings; ``cabin_detail``: the Figure 7 crop (3 shots), as bench_dm_ab.py."""
    if name == "cabin_detail":
        from paper_repro.common import crop_scene, load_experiment

        exp = load_experiment("figure7")
        crop = exp.get("crop")
        scene = crop_scene(wj.load_scene(ROOT / "configs/scenes/cabin_living_area.toml"), crop["lo"], crop["hi"])
        return scene, {"max_shots": int(exp.get("max_shots"))}
    if name not in SCENES:
        raise ValueError(f"--scene: unknown scene {name!r} ({', '.join(SCENES)}, cabin_detail)")
    return wj.load_scene(ROOT / SCENES[name]), {}


def _old_driver(checkout: Path):
    path = checkout / "wavjax/discontinuity/driver.py"
    if not path.is_file():
        raise ValueError(f"--old: no {path}")
    spec = importlib.util.spec_from_file_location("wavjax.discontinuity.driver_old", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # relative imports resolve in this checkout's wavjax.discontinuity
    return mod


def _timed(spent: dict, label: str, fn):
    def wrapper(*args, **kwargs):
        t0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[label] += time.process_time() - t0

    return wrapper


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose discontinuity driver is 'old'")
    ap.add_argument("--scene", default="cabin_detail")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of (old, new); the first compiles")
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    old = _old_driver(args.old)
    spent: dict = defaultdict(float)
    for mod in (old, new):
        mod.shadow_regions = _timed(spent, "regions", mod.shadow_regions)
        mod.DiscontinuityDriver.splits = _timed(spent, "splits", mod.DiscontinuityDriver.splits)
    scene, extra = _scene(args.scene)
    cfg = wj.SolverConfig(
        basis="M3", dtype="float32", discontinuities=True, visibility="ray", eps=args.eps, min_area=2e-3, **extra
    )
    print(f"{args.scene}: M3, eps {args.eps:g}, min_area 2e-3, float32, ray; process CPU s; round 0 compiles")
    print("| round | variant | solve | splits | shadow regions | regions computed | splits introduced | load |")
    print("|---|---|---|---|---|---|---|---|")
    variants = (("old DM", old), ("new DM", new))
    for it in range(args.rounds):
        for name, mod in variants if it % 2 == 0 else variants[::-1]:
            solver_mod.DiscontinuityDriver = mod.DiscontinuityDriver
            spent.clear()
            t0 = time.process_time()
            sol = wj.solve(scene, cfg)
            total = time.process_time() - t0
            d = sol.stats["discontinuities"]
            print(
                f"| {it} | {name} | {total:.2f} | {spent['splits']:.2f} | {spent['regions']:.2f} | {d['computed']} | "
                f"{d['introduced']} | {os.getloadavg()[0]:.1f} |",
                flush=True,
            )
    solver_mod.DiscontinuityDriver = new.DiscontinuityDriver


if __name__ == "__main__":
    main()
