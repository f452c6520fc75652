"""Discontinuity meshing before/after in one process: another checkout's ``discontinuity/driver.py`` against
this one's, interleaved with the regular solve, on the area-light scenes of bench_dm_visibility.py.

Per scene and variant (regular, old DM, new DM): median CPU s of the solve less compilation over ``--repeat``
runs after a warm-up round (the three interleaved, so that load changes hit them alike), visibility counts,
leaves, and whether the old and new DM meshes and B are the same to the bit. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_ab.py --old /work/main [--scenes figure2,cube] [--repeat 3]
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

SCENES = {"figure2": "configs/scenes/figure2_area.toml", "cube": "configs/scenes/cube_rgb_area.toml"}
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
    args = ap.parse_args()
    drivers = {"regular": new.DiscontinuityDriver, "old DM": _old_driver(args.old), "new DM": new.DiscontinuityDriver}
    print(f"M3, eps {args.eps:g}, min_area 2e-3, {args.dtype}, ray visibility; median of {args.repeat} after a warm-up")
    print("| scene | variant | points | culled | known | queried | rays | leaves | DM splits | CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.scenes.split(","):
        if name not in SCENES:
            raise ValueError(f"--scenes: unknown scene {name!r} ({', '.join(SCENES)})")
        scene = wj.load_scene(ROOT / SCENES[name])
        cpu, sols = {v: [] for v in drivers}, {}
        for it in range(args.repeat + 1):
            for variant, drv in drivers.items():
                solver_mod.DiscontinuityDriver = drv
                cfg = wj.SolverConfig(
                    basis="M3",
                    eps=args.eps,
                    min_area=2e-3,
                    dtype=args.dtype,
                    discontinuities=variant != "regular",
                    visibility="ray",
                )
                c0 = time.process_time()
                sol = wj.solve(scene, cfg)
                if it:
                    cpu[variant].append(time.process_time() - c0 - sol.stats["compile_seconds"])
                sols[variant] = sol
        solver_mod.DiscontinuityDriver = new.DiscontinuityDriver
        for variant in drivers:
            st = sols[variant].stats
            v, d = st["visibility"], st["discontinuities"]
            print(
                f"| {name} | {variant} | {v['points']} | {v['culled_points']} | {v.get('known_points', 0)} | "
                f"{v['queried_points']} | {v['rays']} | {st['leaves']} | {d['introduced']} | "
                f"{np.median(cpu[variant]):.2f} |",
                flush=True,
            )
        ho, hn = sols["old DM"].hierarchy, sols["new DM"].hierarchy
        same = ho.size == hn.size and all(
            np.array_equal(getattr(ho, f)[: ho.size], getattr(hn, f)[: hn.size]) for f in FIELDS
        )
        print(f"\n{name}: old and new DM meshes and B {'the same to the bit' if same else 'differ'}\n")


if __name__ == "__main__":
    main()
