"""Discontinuity meshing before/after in one process: another checkout's ``discontinuity/driver.py`` against
this one's, interleaved with the regular solve, on the area-light scenes of bench_dm_visibility.py.

Per scene and variant (regular, old DM, new DM): median process CPU s of the solve over ``--repeat`` warm runs
after ``--warmup`` rounds (the variants interleaved, so that load changes hit them alike), measured around
``wj.solve`` alone and not corrected: a warm solve should compile nothing, and the compile column says what it
did compile (JAX's own events, wall seconds: summed over the timed runs of that variant, and apart, the first
round's), so a timed run that compiled shows it instead of being silently corrected by a wall-clock figure.
Also visibility counts, leaves, and whether the old and new DM meshes and B are the same to the bit. Prints,
asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_ab.py --old /work/main [--scenes figure2,cube] [--repeat 3]

The Cabin living room (all 2,619 polygons, Figure 12's settings: eps 0.02, min_area 0.01, the three lights' shots):
``--scenes cabin_point`` / ``cabin_area``; ``cabin_detail``: the Figure 7 crop (area lights) at ``--eps``;
``--variants "old DM,new DM"`` leaves the regular solve out, ``--warmup 0``
times the first round (kernels from the persistent compilation cache, ``--jax-cache``).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.discontinuity.driver as new  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402

SCENES = {
    "figure2": "configs/scenes/figure2_area.toml",
    "cube": "configs/scenes/cube_rgb_area.toml",
    "cabin_point": "configs/scenes/cabin_living_point.toml",
    "cabin_area": "configs/scenes/cabin_living_area.toml",
    "cabin_detail": "configs/scenes/cabin_living_area.toml",  # cropped to Figure 7's box (_scene)
}
# per scene: solver settings other than bench's eps / min_area (the Cabin: configs/paper/figure12.toml's)
SETTINGS = {
    "cabin_point": dict(eps=0.02, min_area=0.01, max_shots=3),
    "cabin_area": dict(eps=0.02, min_area=0.01, max_shots=3),
}


def _scene(name: str):
    """The scene of --scenes name; ``cabin_detail``: the Figure 7 crop (406 polygons, three area lights, its
    max_shots), as bench_dm_visibility.py solves it, at this script's eps / min_area."""
    scene = wj.load_scene(ROOT / SCENES[name])
    if name == "cabin_detail":
        from paper_repro.common import crop_scene, load_experiment

        exp = load_experiment("figure7")
        crop = exp.get("crop")
        SETTINGS["cabin_detail"] = dict(max_shots=int(exp.get("max_shots")))
        scene = crop_scene(scene, crop["lo"], crop["hi"])
    return scene


FIELDS = ("origin", "u", "v", "m_q", "m_t", "moment", "B")


def _old_driver(checkout: Path):
    path = checkout / "wavjax/discontinuity/driver.py"
    if not path.is_file():
        raise ValueError(f"--old: no {path}")
    spec = importlib.util.spec_from_file_location("wavjax.discontinuity.driver_old", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # relative imports resolve in this checkout's wavjax.discontinuity
    return mod.DiscontinuityDriver


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose discontinuity driver is 'old'")
    ap.add_argument("--scenes", default="figure2,cube")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--eps", type=float, default=1e-3)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--variants", default="regular,old DM,new DM")
    ap.add_argument("--warmup", type=int, default=1, help="untimed rounds first (0: time the first)")
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    every = {"regular": new.DiscontinuityDriver, "old DM": _old_driver(args.old), "new DM": new.DiscontinuityDriver}
    drivers = {v: every[v] for v in args.variants.split(",")}
    print(
        f"M3, eps {args.eps:g}, min_area 2e-3 (Cabin: {SETTINGS['cabin_point']}), {args.dtype}, ray visibility; "
        f"median of {args.repeat} after {args.warmup} warm-up round(s), interleaved; CPU s: process CPU around "
        f"the solve, nothing subtracted; compile s: JAX's compile events (wall)"
    )
    print(
        "| scene | variant | points | culled | known | queried | rays | leaves | DM splits (regions computed) | "
        "CPU s (warm) | compile s, timed runs | compile s, first round |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenes.split(","):
        if name not in SCENES:
            raise ValueError(f"--scenes: unknown scene {name!r} ({', '.join(SCENES)})")
        scene = _scene(name)
        cpu, sols = {v: [] for v in drivers}, {}
        comp_first, comp_timed = dict.fromkeys(drivers, 0.0), dict.fromkeys(drivers, 0.0)
        for it in range(args.repeat + args.warmup):
            for variant, drv in drivers.items():
                solver_mod.DiscontinuityDriver = drv
                kw = dict(eps=args.eps, min_area=2e-3) | SETTINGS.get(name, {})
                cfg = wj.SolverConfig(
                    basis="M3", dtype=args.dtype, discontinuities=variant != "regular", visibility="ray", **kw
                )
                c0 = time.process_time()
                sol = wj.solve(scene, cfg)
                c1 = time.process_time()
                if it == 0:
                    comp_first[variant] = sol.stats["compile_seconds"]
                if it >= args.warmup:
                    cpu[variant].append(c1 - c0)  # raw process CPU of this solve, nothing subtracted
                    comp_timed[variant] += sol.stats["compile_seconds"]
                sols[variant] = sol
        solver_mod.DiscontinuityDriver = new.DiscontinuityDriver
        for variant in drivers:
            st = sols[variant].stats
            v, d = st["visibility"], st["discontinuities"]
            print(
                f"| {name} | {variant} | {v['points']} | {v['culled_points']} | {v.get('known_points', 0)} | "
                f"{v['queried_points']} | {v['rays']} | {st['leaves']} | {d['introduced']} ({d['computed']}) | "
                f"{np.median(cpu[variant]):.2f} | {comp_timed[variant]:.2f} | {comp_first[variant]:.2f} |",
                flush=True,
            )
        if "old DM" not in sols or "new DM" not in sols:
            continue
        ho, hn = sols["old DM"].hierarchy, sols["new DM"].hierarchy
        same = ho.size == hn.size and all(
            np.array_equal(getattr(ho, f)[: ho.size], getattr(hn, f)[: hn.size]) for f in FIELDS
        )
        print(f"\n{name}: old and new DM meshes and B {'the same to the bit' if same else 'differ'}")
        if not same:  # how far: the radiosity at the same points of every surface
            pts, dB = _compare_points(sols["old DM"], sols["new DM"])
            print(f"{name}: patches {ho.size} / {hn.size}; max |dB| / max B at {pts} points: {dB:.3g}")
        print()


def _compare_points(a, b, n: int = 5):
    """Radiosity of two solutions at n x n points of every surface (``surface_points``): (points, max |dB| /
    max B)."""
    Ba, Bb = [], []
    for i in range(len(a.scene.surfaces)):
        x = a.surface_points(i, n)
        if len(x):
            Ba.append(a.radiosity(x, i, clamp=True))
            Bb.append(b.radiosity(x, i, clamp=True))
    Ba, Bb = np.concatenate(Ba), np.concatenate(Bb)
    return len(Ba), float(np.max(np.abs(Ba - Bb)) / max(float(np.max(np.abs(Ba))), 1e-300))


if __name__ == "__main__":
    main()
