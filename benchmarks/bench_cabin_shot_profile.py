"""cProfile of the Cabin living room's surface shots, with the split issue 12 asks for.

One ``wj.solve`` of bench_dm_shots.py's setting (the Cabin living room, 2,619 polygons, three point lights, M3,
eps 0.02, min_area 0.01, float32, ray visibility, DM) up to ``--max-shots`` shots; each surface shot runs under
its own cProfile (``--timer cpu``: process CPU, the default, robust to the machine's load; ``wall``: cProfile's
own clock), dumped to ``--out``/shotN.prof, and a split is printed per shot: cumulative seconds of the area
batches' kernels, their ray visibility, the leaves' rays, DM geometry, the oracle's exact power checks, shaft
culling, JAX tracing, lowering and compiling / loading from the cache (the last three overlap the others), and
own time by kind (wavjax Python, JAX Python, C / builtins). Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cabin_shot_profile.py --max-shots 5 --jax-cache DIR
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402

PARTS = [  # (label, file suffix, function name): cumulative time of each
    ("area batches' kernels", "wavjax/linkbatch.py", "call"),
    ("area batches' ray visibility", "visibility/backends.py", "_ray_fill"),
    ("leaf rays", "wavjax/solver.py", "_leaf_blocked"),
    ("  of which tiles", "visibility/ray.py", "_tile_hits"),
    ("leaf light (all)", "wavjax/leaf_light.py", "visible_leaf_light"),
    ("DM splits", "discontinuity/driver.py", "splits"),
    ("DM known sides", "discontinuity/driver.py", "known_sides"),
    ("  of which shadow regions", "discontinuity/events.py", "shadow_regions"),
    ("oracle checks", "wavjax/oracle.py", "errors"),
    ("shaft culling: pair candidates", "wavjax/solver.py", "fill_pair_candidates"),
    ("shaft culling: link candidates", "wavjax/solver.py", "link_candidates"),
    ("JAX tracing", "partial_eval.py", "trace_to_jaxpr"),
    ("JAX lowering to HLO", "interpreters/pxla.py", "lower_sharding_computation"),
    ("JAX compile or cache load", "jax/_src/compiler.py", "compile_or_get_cached"),
    ("  of which fresh compiles", "jax/_src/compiler.py", "_compile_and_write_cache"),
]


def split(path: str, total: float) -> None:
    st = pstats.Stats(path).stats
    for label, suffix, name in PARTS:
        ct = sum(v[3] for (f, _, n), v in st.items() if f.endswith(suffix) and n == name)
        print(f"  {label:34s} {ct:8.1f} s {100 * ct / total:5.1f} %")
    own = {"wavjax": 0.0, "jax": 0.0, "C / builtins": 0.0, "other": 0.0}
    for (f, _, _), v in st.items():
        k = "wavjax" if "/wavjax/" in f and "/.venv/" not in f else "jax" if "/jax/" in f else "C / builtins"
        own[k if f == "~" or k != "C / builtins" else "other"] += v[2]
    print("  own time: " + ", ".join(f"{k} {v:.1f} s" for k, v in own.items()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-shots", type=int, default=4, help="shots of the solve (3 lights, then surfaces)")
    ap.add_argument("--eps", type=float, default=0.02)
    ap.add_argument("--timer", choices=("cpu", "wall"), default="cpu")
    ap.add_argument("--out", default="/tmp/cabin_profile", help="folder for shotN.prof")
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    ap.add_argument("--executables", default=None, help="executable cache folder (runtime.enable_executable_cache)")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    if args.executables:
        from wavjax.runtime import enable_executable_cache

        enable_executable_cache(args.executables)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
    cfg = wj.SolverConfig(
        basis="M3", eps=args.eps, min_area=0.01, visibility="ray", discontinuities=True, max_shots=args.max_shots,
        shoot_tol=1e-3,
    )  # fmt: skip
    shoot, k = solver_mod.Solver._shoot, [0]

    def profiled(self, shooter, is_light):
        k[0] += 1
        cpu, wall = time.process_time(), time.perf_counter()
        if is_light:
            res = shoot(self, shooter, is_light)
        else:
            pr = cProfile.Profile(time.process_time) if args.timer == "cpu" else cProfile.Profile()
            pr.enable()
            res = shoot(self, shooter, is_light)
            pr.disable()
            pr.dump_stats(out / f"shot{k[0]}.prof")
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        who = self.scene.point_lights[shooter].name if is_light else self.scene.surfaces[shooter].name
        print(f"shot {k[0]} {who}: CPU {cpu:.1f} s, wall {wall:.1f} s, patches {self.h.size}, links "
              f"{self.c.links}, leaf rays {self.c.vis_rays}", flush=True)  # fmt: skip
        if not is_light:
            split(str(out / f"shot{k[0]}.prof"), cpu if args.timer == "cpu" else wall)
        return res

    solver_mod.Solver._shoot = profiled
    try:
        wj.solve(scene, cfg)
    finally:
        solver_mod.Solver._shoot = shoot


if __name__ == "__main__":
    main()
