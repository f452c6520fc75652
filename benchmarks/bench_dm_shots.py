"""Per-shot CPU seconds of one shooting solve of the Cabin living room (all 2,619 polygons), with or without DM.

M3, Figure 12's eps 0.02 and min_area 0.01, float32, ray visibility, shoot_tol 1e-3 (full global illumination
unless --max-shots stops it earlier). After every shot: the shooter, the shot's CPU seconds (compilation
included: a first shot compiles), the unshot power as a fraction of the emitted, patches, links, and the DM
counters (shadow_regions computed / splits introduced). Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_shots.py --lights point --dm yes [--max-shots 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lights", choices=("point", "area"), default="point")
    ap.add_argument("--dm", choices=("yes", "no"), default="yes")
    ap.add_argument("--eps", type=float, default=0.02)
    ap.add_argument("--max-shots", type=int, default=100_000)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    scene = wj.load_scene(ROOT / f"configs/scenes/cabin_living_{args.lights}.toml")
    cfg = wj.SolverConfig(
        basis="M3", eps=args.eps, min_area=0.01, visibility="ray", discontinuities=args.dm == "yes",
        max_shots=args.max_shots, shoot_tol=1e-3,
    )  # fmt: skip
    shoot = solver_mod.Solver._shoot
    t0 = time.process_time()

    def timed(self, shooter, is_light):
        c = time.process_time()
        out = shoot(self, shooter, is_light)
        unshot = float(np.max(self.unshot_powers().sum(axis=0) + self.light_unshot.sum(axis=0))) / self.P_ref
        who = self.scene.point_lights[shooter].name if is_light else self.scene.surfaces[shooter].name
        print(
            f"shot {self.shots + 1} {who[:36]:36s} CPU s {time.process_time() - c:8.2f} (total "
            f"{time.process_time() - t0:8.1f}) unshot {unshot:.4f} patches {self.h.size} links {self.c.links} "
            f"DM {self.c.disc_computed}/{self.c.disc_introduced}",
            flush=True,
        )
        return out

    solver_mod.Solver._shoot = timed
    try:
        sol = wj.solve(scene, cfg)
    finally:
        solver_mod.Solver._shoot = shoot
    st = sol.stats
    print(
        f"{st['shots']} shots, stop {st['stop_reason']}, CPU s {time.process_time() - t0:.1f}, patches {st['patches']}"
    )


if __name__ == "__main__":
    main()
