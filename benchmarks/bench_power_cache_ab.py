"""Galerkin solve with and without the power rows kept between passes (``oracle.CACHE_ROWS``: the oracle's
power checks of whole-parallelogram pairs by ``exact_power.area_rows``; ``BlockCache.reuse_oracle``: the
operator's new power rows taken from the oracle's checks), in one process, interleaved: median solve
seconds (wall and process CPU), seconds in the oracle's power checks (``Oracle.power_error``) and in the
operator builds, the checked pairs per pass that were new, and whether the two give the same mesh and B.
Compilation is out: one warm-up solve per variant first. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_power_cache_ab.py \\
        [--scene configs/scenes/cornell_box.mgf] [--basis M3] [--eps 3e-2] [--min-area 1e-3] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wavjax as wj
from wavjax import oracle, transport
from wavjax.galerkin import GalerkinSolver


def _timed(cls, name, acc):
    fn = getattr(cls, name)

    def wrapper(self, *a, **kw):
        t0 = time.perf_counter()
        try:
            return fn(self, *a, **kw)
        finally:
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - t0

    setattr(cls, name, wrapper)
    return fn


def _run(scene, cfg, cached: bool):
    oracle.CACHE_ROWS = cached
    solver = GalerkinSolver(scene, cfg)
    solver.block_cache.reuse_oracle = cached
    acc: dict = {}
    passes: list = []
    orig_new_pass = oracle.Oracle.new_pass

    def new_pass(self):  # per pass: the area rows asked for and not found (new pairs)
        c = getattr(self.h, "_area_rows", None)
        passes.append((0, 0) if c is None else (c.hits, c.misses))
        orig_new_pass(self)

    saved = [
        (oracle.Oracle, "power_error", _timed(oracle.Oracle, "power_error", acc)),
        (transport.FrozenTransport, "__init__", _timed(transport.FrozenTransport, "__init__", acc)),
    ]
    oracle.Oracle.new_pass = new_pass
    c0 = time.process_time()
    try:
        sol = solver.run()
    finally:
        for cls, name, fn in saved:
            setattr(cls, name, fn)
        oracle.Oracle.new_pass = orig_new_pass
        oracle.CACHE_ROWS = True
    cpu = time.process_time() - c0
    c = getattr(solver.h, "_area_rows", None)
    passes.append((0, 0) if c is None else (c.hits, c.misses))
    per = np.diff(np.array(passes), axis=0) if len(passes) > 1 else np.zeros((0, 2))  # one row per pass
    new = [f"{int(m)}/{int(h + m)}" for h, m in per]
    return sol, acc.get("power_error", 0.0), acc.get("__init__", 0.0), cpu, new, solver.block_cache.oracle_rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="configs/scenes/cornell_box.mgf")
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--eps", type=float, default=3e-2)
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    wj.enable_compilation_cache()  # compilation is not measured here; a rerun need not repeat it
    if args.dtype == "float64":
        wj.enable_x64()
    scene = wj.load_scene(args.scene)
    cfg = wj.SolverConfig(method="galerkin", basis=args.basis, eps=args.eps, min_area=args.min_area, dtype=args.dtype)
    for cached in (False, True):  # warm-up: compile both variants' kernel shapes
        _run(scene, cfg, cached)
    rows = {False: [], True: []}
    sols, news = {}, {}
    for _ in range(args.repeat):
        for cached in (False, True):
            sol, checks, build, cpu, new, from_oracle = _run(scene, cfg, cached)
            rows[cached].append((sol.stats["solve_seconds"], checks, build, cpu, from_oracle))
            sols[cached], news[cached] = sol, new
    a, b = sols[False], sols[True]
    same_mesh = a.stats["patches"] == b.stats["patches"] and a.stats["links"] == b.stats["links"]
    B0, B1 = a.hierarchy.B[: a.hierarchy.size], b.hierarchy.B[: b.hierarchy.size]
    diff = float(np.max(np.abs(B0 - B1)) / np.max(np.abs(B0))) if same_mesh else float("nan")
    print(
        f"{scene.name} {args.basis} eps {args.eps:g} min_area {args.min_area:g} {args.dtype}: "
        f"off {a.stats['patches']} patches, {a.stats['links']} links, {a.stats['passes']} passes; "
        f"on {b.stats['patches']} patches, {b.stats['links']} links, {b.stats['passes']} passes"
    )
    for cached in (False, True):
        r = np.array(rows[cached])
        med = np.median(r, axis=0)
        runs = ", ".join(f"{x:.2f}" for x in r[:, 0])
        print(
            f"  cache {'on ' if cached else 'off'}: solve {med[0]:.2f} s (runs {runs}), process CPU {med[3]:.1f} s, "
            f"power checks {med[1]:.2f} s, operator builds {med[2]:.2f} s"
            + (f", new area rows per pass (new/asked) {' '.join(news[True])}, power rows from the oracle "
               f"{int(med[4])}" if cached else "")
        )  # fmt: skip
    off, on = (np.median(np.array(rows[c])[:, 0]) for c in (False, True))
    c_off, c_on = (np.median(np.array(rows[c])[:, 3]) for c in (False, True))
    print(
        f"  solve ratio off / on: wall {off / on:.2f}x, CPU {c_off / c_on:.2f}x; same mesh: {same_mesh}; "
        f"max |B_on - B_off| / max |B|: {diff:.2e}"
    )


if __name__ == "__main__":
    main()
