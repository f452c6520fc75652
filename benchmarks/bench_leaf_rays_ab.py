"""The leaves' ray visibility of a Cabin surface shot (``ray.link_hits`` from ``Solver._leaf_blocked``), whole
links against tiled samples, in one process.

Runs bench_dm_shots.py's setting (the Cabin living room, M3, eps 0.02, min_area 0.01, float32, ray, DM, point
lights) up to and including its first surface shot with ``ray.TILE_SAMPLES = 0`` (the whole-link test, the samples
padded to a power of two as before), recording every ``link_hits`` call of that shot (or ``--load`` a recording
made by ``--save``). Then replays the recorded calls ``--rounds`` times, the variants interleaved call by call
(order alternating per round): ``tile=0`` as recorded, and each ``--tiles`` value with the samples as the tiled
solver passes them (the padding copies dropped). Prints CPU s per variant per round, the ratio to tile 0, the
segments tested and how many answers differ from the recording (0 expected: the same answers). Prints, asserts
nothing. With ``--whole ORDER`` (e.g. ``0,16``) it instead solves ``--max-shots`` shots of that setting once per
tile value in that order, in one process, printing each shot's CPU s and whether the two solutions' leaves and
coefficients are the same.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_leaf_rays_ab.py --tiles 16,32 --rounds 2 --jax-cache DIR
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_leaf_rays_ab.py --whole 0,16 --max-shots 4 --jax-cache DIR
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402
from wavjax.visibility import ray  # noqa: E402


class _Done(Exception):
    pass


def record(eps: float) -> list[dict]:
    """The link_hits calls of the Cabin's first surface shot, with ray.TILE_SAMPLES = 0."""
    scene = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
    cfg = wj.SolverConfig(
        basis="M3", eps=eps, min_area=0.01, visibility="ray", discontinuities=True, max_shots=4, shoot_tol=1e-3
    )
    calls, state = [], {"on": False, "S": 0}
    hits, blocked, shoot = solver_mod.link_hits, solver_mod.Solver._leaf_blocked, solver_mod.Solver._shoot

    def rec_hits(x, y, tris, tv, ny=None, nx=None):
        out = hits(x, y, tris, tv, ny, nx)
        if state["on"]:
            calls.append(dict(x=x, y=y, tris=tris, tv=tv, ny=ny, nx=nx, S=state["S"], out=out))
        return out

    def rec_blocked(self, e_idx, r_idx, xv, c):
        state["S"] = c.shape[-2]  # the real samples; the rest of a recorded call's are padding copies
        return blocked(self, e_idx, r_idx, xv, c)

    def timed(self, shooter, is_light):
        state["on"] = not is_light
        cpu = time.process_time()
        out = shoot(self, shooter, is_light)
        who = self.scene.point_lights[shooter].name if is_light else self.scene.surfaces[shooter].name
        print(f"shot {who}: CPU s {time.process_time() - cpu:.1f}", flush=True)
        if not is_light:
            raise _Done
        return out

    before = ray.TILE_SAMPLES
    ray.TILE_SAMPLES = 0
    solver_mod.link_hits, solver_mod.Solver._leaf_blocked, solver_mod.Solver._shoot = rec_hits, rec_blocked, timed
    try:
        wj.solve(scene, cfg)
    except _Done:
        pass
    finally:
        solver_mod.link_hits, solver_mod.Solver._leaf_blocked, solver_mod.Solver._shoot = hits, blocked, shoot
        ray.TILE_SAMPLES = before
    return calls


def whole(order: list[str], eps: float, max_shots: int) -> None:
    """Whole solves, one per tile value in ``order``: per-shot CPU s, then the solutions compared."""
    scene = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
    cfg = wj.SolverConfig(
        basis="M3", eps=eps, min_area=0.01, visibility="ray", discontinuities=True, max_shots=max_shots,
        shoot_tol=1e-3,
    )  # fmt: skip
    shoot, before, before_planes = solver_mod.Solver._shoot, ray.TILE_SAMPLES, ray.TILE_PLANES
    rows, sols = {}, {}
    for t in order:
        rows[t] = []

        def timed(self, shooter, is_light, rows=rows[t]):
            cpu = time.process_time()
            out = shoot(self, shooter, is_light)
            who = self.scene.point_lights[shooter].name if is_light else self.scene.surfaces[shooter].name
            rows.append((who, time.process_time() - cpu, self.h.size, self.c.links, self.c.vis_rays))
            return out

        solver_mod.Solver._shoot, ray.TILE_SAMPLES, ray.TILE_PLANES = timed, int(t.rstrip("b")), not t.endswith("b")
        try:
            sols[t] = wj.solve(scene, cfg)
        finally:
            solver_mod.Solver._shoot, ray.TILE_SAMPLES, ray.TILE_PLANES = shoot, before, before_planes
        print(f"tile {t}: " + ", ".join(f"{r[0]} {r[1]:.1f} s" for r in rows[t]), flush=True)
    a, b = order[0], order[-1]
    print(f"shot | shooter | tile {a} CPU s | tile {b} CPU s | ratio | patches | links | leaf rays")
    for i, (ra, rb) in enumerate(zip(rows[a], rows[b], strict=True)):
        print(f"{i + 1} | {ra[0]} | {ra[1]:.1f} | {rb[1]:.1f} | {rb[1] / ra[1]:.3f} | {ra[2]}, {rb[2]} | "
              f"{ra[3]}, {rb[3]} | {ra[4]}, {rb[4]}")  # fmt: skip
    pa, pb = sols[a].patch_arrays(), sols[b].patch_arrays()
    same = len(pa["polygons"]) == len(pb["polygons"]) and all(
        np.array_equal(pa[k], pb[k]) for k in ("origin", "u", "v", "surface_id")
    )
    print(f"same leaf parallelograms: {same}")
    if same:
        print(f"max |coefficient difference| {np.abs(pa['coeffs'] - pb['coeffs']).max():.3g}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiles", default="16", help="comma-separated tile sizes to compare with 0 ('16b': boxes only)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--eps", type=float, default=0.02)
    ap.add_argument("--whole", default=None, help="tile values to solve with, in order (e.g. 0,16 or 16b,16)")
    ap.add_argument("--max-shots", type=int, default=4)
    ap.add_argument("--stride", type=int, default=1, help="replay every n-th recorded call only")
    ap.add_argument("--calls", default=None, help="replay these recorded calls only (comma-separated indices)")
    ap.add_argument("--save", default=None, help="pickle the recorded calls here")
    ap.add_argument("--load", default=None, help="replay calls recorded by --save instead of solving")
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    if args.whole:
        whole(args.whole.split(","), args.eps, args.max_shots)
        return
    if args.load:
        with open(args.load, "rb") as f:
            calls = pickle.load(f)
    else:
        calls = record(args.eps)
        if args.save:
            with open(args.save, "wb") as f:
                pickle.dump(calls, f, protocol=4)
    calls = [calls[int(i)] for i in args.calls.split(",")] if args.calls else calls[:: args.stride]
    tiles = ["0"] + [t for t in args.tiles.split(",") if t != "0"]  # "16": tiles of 16, "16b": boxes only
    seg = sum(int(np.prod(c["out"].shape[:2])) * c["S"] for c in calls)
    print(f"{len(calls)} link_hits calls, {seg:,} segments of real samples")
    cpu = {t: [] for t in tiles}
    differ = dict.fromkeys(tiles, 0)
    for r in range(args.rounds):
        tot = dict.fromkeys(tiles, 0.0)
        for c in calls:
            for t in tiles if r % 2 == 0 else tiles[::-1]:
                n, planes = int(t.rstrip("b")), not t.endswith("b")
                y = c["y"] if n == 0 or not ray.link_tiled(c["S"], c["tris"].shape[1], n) else c["y"][:, : c["S"]]
                a = time.process_time()
                got = ray.link_hits(c["x"], y, c["tris"], c["tv"], c["ny"], c["nx"], tile=n, planes=planes)
                tot[t] += time.process_time() - a
                if r == 0:
                    differ[t] += int(np.sum(got[:, :, : c["S"]] != c["out"][:, :, : c["S"]]))
        for t in tiles:
            cpu[t].append(tot[t])
        print(f"round {r}: " + ", ".join(f"tile {t} {tot[t]:.2f} s" for t in tiles), flush=True)
    for t in tiles:
        ratio = [a / b for a, b in zip(cpu[t], cpu["0"], strict=True)]
        print(f"tile {t}: CPU s {[round(v, 2) for v in cpu[t]]}, / tile 0 {[round(v, 3) for v in ratio]}, "
              f"answers differing from the recording {differ[t]}")  # fmt: skip


if __name__ == "__main__":
    main()
