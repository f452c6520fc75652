"""The Cabin living room's shots in a new process: per-shot CPU, and JAX's tracing, lowering and compiling per kernel.

One ``wj.solve`` of bench_dm_shots.py's setting (the Cabin living room, 2,619 polygons, three point lights, M3,
eps 0.02, min_area 0.01, float32, ray visibility, DM) up to ``--max-shots`` shots (default 4: the lights, then
the first surface shot). Per shot: process CPU and wall seconds, patches, links, leaf rays; then JAX's trace /
lower / compile events of that shot (count, wall s, process CPU s; compile includes reading the persistent
cache), and the kernels that cost the most. With ``--executables DIR`` (``runtime.enable_executable_cache``) the
kernels lowered by an earlier process are read back: run it twice, the second run is the one to read. ``--save``
writes the leaves' parallelograms and coefficients; ``--compare`` checks a run against such a file (same leaves,
max |coefficient difference|). Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cabin_first_shot.py --jax-cache ~/.cache/wavjax/jax
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cabin_first_shot.py --jax-cache ~/.cache/wavjax/jax \
        --executables /tmp/$USER/exe      # twice
"""

from __future__ import annotations

import argparse
import collections
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import jax.monitoring  # noqa: E402

import wavjax as wj  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402
from wavjax.runtime import enable_compilation_cache, enable_executable_cache, executable_cache  # noqa: E402

EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile",
}
KEYS = ("origin", "u", "v", "surface_id")


class Events:
    """Count, wall s and process CPU s of JAX's compile events, per shot and (kind, function name)."""

    def __init__(self):
        self.shot = 0
        self.open: dict = {}
        self.rows = collections.defaultdict(lambda: collections.defaultdict(lambda: [0, 0.0, 0.0]))
        jax.monitoring.register_scalar_listener(self._start)
        jax.monitoring.register_event_duration_secs_listener(self._end)

    def _start(self, event, value, **kw):
        if event in EVENTS:
            self.open.setdefault((event, kw.get("fun_name")), []).append(time.process_time())

    def _end(self, event, seconds, **kw):
        if event in EVENTS:
            started = self.open.get((event, kw.get("fun_name")))
            name = re.sub(r"^jit\(?_?", "", str(kw.get("fun_name"))).rstrip(")").lstrip("_")  # one name per kernel
            r = self.rows[self.shot][(EVENTS[event], name)]
            r[0] += 1
            r[1] += seconds
            r[2] += time.process_time() - started.pop() if started else 0.0

    def report(self, shot: int, top: int) -> None:
        rows = self.rows[shot]
        tot = {k: [sum(r[i] for (kk, _), r in rows.items() if kk == k) for i in range(3)] for k in EVENTS.values()}
        print("  JAX: " + ", ".join(f"{k} {t[0]} events, wall {t[1]:.1f} s, CPU {t[2]:.1f} s" for k, t in tot.items()))
        names = {n for (_, n) in rows}
        cost = {n: sum(rows[(k, n)][2] for k in EVENTS.values() if (k, n) in rows) for n in names}
        for n in sorted(names, key=lambda n: -cost[n])[:top]:
            part = ", ".join(
                f"{k} {rows[(k, n)][0]} / {rows[(k, n)][2]:.2f} s" for k in EVENTS.values() if (k, n) in rows
            )
            print(f"    {n:32s} {part}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-shots", type=int, default=4)
    ap.add_argument("--eps", type=float, default=0.02)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    ap.add_argument("--executables", default=None, help="executable cache folder (runtime.enable_executable_cache)")
    ap.add_argument("--top", type=int, default=8, help="kernels listed per shot")
    ap.add_argument("--save", default=None, help="write the leaves and coefficients to this .npz")
    ap.add_argument("--compare", default=None, help="compare the leaves and coefficients with this .npz")
    args = ap.parse_args()
    if args.jax_cache:
        enable_compilation_cache(args.jax_cache)
    if args.executables:
        print(f"executable cache: {enable_executable_cache(args.executables)}")
    ev = Events()
    scene = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
    cfg = wj.SolverConfig(
        basis="M3", eps=args.eps, min_area=0.01, visibility="ray", discontinuities=True, max_shots=args.max_shots,
        shoot_tol=1e-3,
    )  # fmt: skip
    shoot = solver_mod.Solver._shoot

    def timed(self, shooter, is_light):
        ev.shot += 1
        cpu, wall = time.process_time(), time.perf_counter()
        res = shoot(self, shooter, is_light)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        who = self.scene.point_lights[shooter].name if is_light else self.scene.surfaces[shooter].name
        print(f"shot {ev.shot} {who}: CPU {cpu:.1f} s, wall {wall:.1f} s, patches {self.h.size}, links "
              f"{self.c.links}, leaf rays {self.c.vis_rays}", flush=True)  # fmt: skip
        ev.report(ev.shot, args.top)
        return res

    solver_mod.Solver._shoot = timed
    cpu = time.process_time()
    try:
        sol = wj.solve(scene, cfg)
    finally:
        solver_mod.Solver._shoot = shoot
    print(f"solve: CPU {time.process_time() - cpu:.1f} s (before the first shot: see shot 0's events below)")
    ev.report(0, args.top)
    c = executable_cache()
    if c is not None:
        print(f"executable cache: {c.loaded} kernels read back, {c.exported} lowered and written")
    pa = sol.patch_arrays()
    if args.save:
        np.savez(args.save, **{k: np.asarray(pa[k]) for k in KEYS + ("coeffs",)})
    if args.compare:
        ref = np.load(args.compare)
        same = all(ref[k].shape == pa[k].shape and np.array_equal(ref[k], pa[k]) for k in KEYS)
        print(f"same leaf parallelograms as {args.compare}: {same}")
        if same:
            print(f"max |coefficient difference| {np.abs(ref['coeffs'] - pa['coeffs']).max():.3g}")


if __name__ == "__main__":
    main()
