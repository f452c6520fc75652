"""Galerkin solves of the Cornell MGF box with the power links of inner emitters per leaf (``per_leaf``), as LEVEL
rows where ``exact_power.level_ok`` holds (``level``: ``exact_power.LEVEL_ROWS``, the default), as LEVEL rows for
every inner emitter's link (``all_level``: ``LEVEL_SHARE`` 1e30, session 16's opt-in) and LEVEL rows with a late
pass's handful of refined links left unsolved (``skip``: ``galerkin.SKIP_REFINED``) and LEVEL rows with the oracle's
emitter check on the partition of the rows already made (``made``: ``oracle.MADE_PARTITION``, an experiment), in
one process, interleaved, one warm-up each: solve wall and
process-CPU seconds (median), relative L2 error against the converged reference of ``bench_galerkin.py`` (read
from its cache: build it first with that script's ``--ref-only``), patches, links, power links (operator rows
besides the links) and how many are LEVEL, what they change in the delivered power (of the emitted), passes,
GMRES restarts per pass, links refined per pass, escaped power. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cornell_rows_ab.py --eps 0.1,0.05 --repeat 3 \\
        [--variants per_leaf,level,all_level,skip,made] [--skip 0.01] [--profile] [--parts]

Defaults: configs/scenes/cornell_box.mgf, M3, float32, min_area 1e-3, oracle_area "reach" (the goal rows'
setting), reference eps 4e-3 cached under /tmp/power/cornell.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np

import wavjax as wj
from wavjax import exact_power, galerkin, oracle
from wavjax.reference.converged import relative_l2, sample_points

sys.path.insert(0, str(Path(__file__).parent))
import bench_galerkin as bg  # noqa: E402

PROFILED = (
    r"(galerkin|transport|exact_power|oracle|solver|sharding)\.py:[0-9]+\((_refine|power_error|_emitter_power_error|"
    r"__init__|frozen_power|solve_residual|_pair_rows|level_rows|_made_partition|_store_links|_visibility|"
    r"_area_batch|call|_build_area|_solve_links|cached_power_rows)\)"
)


SHARE = exact_power.LEVEL_SHARE

# ``--parts``: exclusive process CPU of these functions (module, qualified name) in one more solve per variant
PARTS = (
    ("wavjax.oracle", "Oracle._emitter_power_error"),
    ("wavjax.oracle", "Oracle.power_error"),
    ("wavjax.exact_power", "_area_rows"),
    ("wavjax.exact_power", "_pair_rows"),
    ("wavjax.transport", "FrozenTransport.__init__"),
    ("wavjax.transport", "FrozenTransport.solve_residual"),
    ("wavjax.galerkin", "GalerkinSolver._visibility"),
    ("wavjax.linkbatch", "LinkBatch.call"),
    ("wavjax.exact_power", "level_rows"),
    ("wavjax.galerkin", "GalerkinSolver._refine"),
)


def _timed_parts() -> dict:
    """Wrap ``PARTS`` to add their exclusive process CPU (callees wrapped too are not counted twice) to the
    returned dict; ``time.process_time`` counts every thread of the process (XLA's too)."""
    import importlib

    acc, stack = {}, []

    def wrap(owner, name, label):
        f = getattr(owner, name)

        def timed(*a, **k):
            t = time.process_time()
            stack.append(0.0)
            try:
                return f(*a, **k)
            finally:
                d = time.process_time() - t
                acc[label] = acc.get(label, 0.0) + d - stack.pop()
                if stack:
                    stack[-1] += d

        setattr(owner, name, timed)

    for mod, qual in PARTS:
        owner = importlib.import_module(mod)
        *path, name = qual.split(".")
        for p in path:
            owner = getattr(owner, p)
        wrap(owner, name, qual)
    return acc


VARIANTS = ("per_leaf", "level", "all_level", "skip", "made")


def _set(variant: str, skip: float) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"--variants: unknown variant {variant!r} ({', '.join(VARIANTS)})")
    exact_power.LEVEL_ROWS = variant != "per_leaf"
    exact_power.LEVEL_SHARE = 1e30 if variant == "all_level" else SHARE
    galerkin.SKIP_REFINED = skip if variant == "skip" else 0.0
    oracle.MADE_PARTITION = variant == "made"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="configs/scenes/cornell_box.mgf")
    ap.add_argument("--eps", default="0.1,0.05")
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--variants", default="per_leaf,level,all_level")
    ap.add_argument("--skip", type=float, default=0.01, help="galerkin.SKIP_REFINED of the skip variant")
    ap.add_argument("--ref-eps", type=float, default=4e-3)
    ap.add_argument("--ref-cache", default="/tmp/power/cornell")
    ap.add_argument("--profile", action="store_true", help="cProfile one more solve per variant at the last eps")
    ap.add_argument("--parts", action="store_true", help="per-part process CPU of one more solve per variant and eps")
    args = ap.parse_args()
    wj.enable_compilation_cache()
    scene = wj.load_scene(args.scene)
    pts = sample_points(scene, [s.name for s in scene.surfaces if not s.is_emitter], 16)
    ref_args = argparse.Namespace(ref_eps=args.ref_eps, n=16, ref_cache=args.ref_cache)
    ref, _, _ = bg._reference(scene, pts, ref_args)
    variants = args.variants.split(",")
    eps_list = [float(e) for e in args.eps.split(",")]
    parts = None  # the wrapped functions' CPU, once --parts has wrapped them
    for eps in eps_list:
        cfg = wj.SolverConfig(
            method="galerkin", basis=args.basis, eps=eps, min_area=args.min_area, dtype="float32", oracle_area="reach"
        )
        for v in variants:  # warm-up: compiles
            _set(v, args.skip)
            t = time.perf_counter()
            s = wj.solve(scene, cfg)
            t = time.perf_counter() - t
            print(f"warm-up {v} eps {eps:g}: {t:.1f} s, compile {s.stats['compile_seconds']:.1f} s")
        runs = {v: [] for v in variants}
        for _ in range(args.repeat):
            for v in variants:
                _set(v, args.skip)
                c0, t0 = time.process_time(), time.perf_counter()
                sol = wj.solve(scene, cfg)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                st, g = sol.stats, sol.stats["galerkin"]
                err = relative_l2(bg._values(sol, pts), ref)
                esc = np.sum(st["escaped_power"]) / np.sum(st["emitted_power"])
                n_pow = sum(len(sl.power_emitter) for sl in sol.links if sl.power_emitter is not None)
                moved = np.sum(g["level_change"]) / np.sum(st["emitted_power"])
                runs[v].append((wall, cpu, err))
                print(
                    f"eps {eps:g} {v:8s} wall {wall:6.2f} cpu {cpu:6.2f} err {err:.3%} patches {st['patches']} "
                    f"links {st['links']} power links {n_pow} (LEVEL {g['level_links']}, moved {moved:.3%}) "
                    f"passes {st['passes']} restarts {g['restarts']} "
                    f"refined/pass {[p['refined'] for p in sol.history]} skipped {g['skipped']} escaped {esc:.3%}",
                    flush=True,
                )
        for v in variants:
            a = np.array(runs[v])
            wall, cpu = np.median(a[:, 0]), np.median(a[:, 1])
            print(f"eps {eps:g} {v}: median wall {wall:.2f} s, cpu {cpu:.2f} s, err {a[0, 2]:.3%}")
        if args.parts:
            acc = _timed_parts() if parts is None else parts
            parts = acc
            for v in variants:
                _set(v, args.skip)
                acc.clear()
                c0 = time.process_time()
                wj.solve(scene, cfg)
                cpu = time.process_time() - c0
                split = ", ".join(f"{k} {t:.2f}" for k, t in sorted(acc.items(), key=lambda x: -x[1]))
                print(f"eps {eps:g} {v} parts (cpu {cpu:.2f} s): {split}, rest {cpu - sum(acc.values()):.2f}")
    if args.profile:
        cfg = cfg.replace(eps=eps_list[-1])
        for v in variants:
            _set(v, args.skip)
            pr = cProfile.Profile()
            pr.enable()
            wj.solve(scene, cfg)
            pr.disable()
            st = pstats.Stats(pr)
            print(f"== profile {v} eps {eps_list[-1]:g}: {st.total_tt:.2f} s")
            st.sort_stats("cumulative").print_stats(PROFILED)


if __name__ == "__main__":
    main()
