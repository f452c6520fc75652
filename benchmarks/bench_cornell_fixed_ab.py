"""Galerkin solve of the Cornell MGF box with some host-side functions taken from an older checkout ("old") or
from this tree ("new"), in one process, interleaved: median wall and process-CPU seconds of warm solves, and
whether the two give the same patches, links and B (to the bit). The old functions' code runs with this tree's
module globals (the same jitted kernels, no second compilation). Compilation is out: one warm-up solve per
variant first. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cornell_fixed_ab.py --old <checkout> \\
        [--eps 0.1] [--min-area 1e-3] [--repeat 3]

``--functions`` lists module.function names swapped (default: the array-operation fixed-cost changes).
"""

from __future__ import annotations

import argparse
import cProfile
import importlib
import importlib.util
import pstats
import sys
import time
import types
from pathlib import Path

import numpy as np

import wavjax as wj

DEFAULT = (
    "exact_power.in_front,exact_power._pair_rows,polygon_power.clipped_rules,polygon_power_kernel._lambert,"
    "polygon_power_kernel._remainder,power_kernel._link_power,power_kernel._padded"
)


def _old_functions(checkout: Path, names: list[str]) -> dict:
    """{(module, qualified name): (new function, old code as a function on the new module's globals)}."""
    out = {}
    for name in names:
        mod_name, _, qual = name.partition(".")
        new_mod = importlib.import_module(f"wavjax.{mod_name}")
        path = checkout / "wavjax" / f"{mod_name}.py"
        if not path.exists():
            raise ValueError(f"--old: no {path}")
        spec = importlib.util.spec_from_file_location(f"wavjax._old_{mod_name}", path)
        old_mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = old_mod
        spec.loader.exec_module(old_mod)
        owner_new, owner_old = new_mod, old_mod
        parts = qual.split(".")
        for p in parts[:-1]:
            owner_new, owner_old = getattr(owner_new, p), getattr(owner_old, p)
        f_new, f_old = getattr(owner_new, parts[-1]), getattr(owner_old, parts[-1])
        f_old = types.FunctionType(
            f_old.__code__, new_mod.__dict__, f_old.__name__, f_old.__defaults__, f_old.__closure__
        )
        out[name] = (owner_new, parts[-1], f_new, f_old)
    return out


def _use(funcs: dict, variant: str) -> None:
    for owner, attr, f_new, f_old in funcs.values():
        setattr(owner, attr, f_old if variant == "old" else f_new)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose functions are 'old'")
    ap.add_argument("--scene", default="configs/scenes/cornell_box.mgf")
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--eps", type=float, default=0.1)
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--functions", default=DEFAULT)
    ap.add_argument(
        "--profile", action="store_true", help="then a cProfile of one more warm solve per variant: the split"
    )
    args = ap.parse_args()
    wj.enable_compilation_cache()
    funcs = _old_functions(args.old, [f for f in args.functions.split(",") if f])
    scene = wj.load_scene(args.scene)
    cfg = wj.SolverConfig(method="galerkin", basis=args.basis, eps=args.eps, min_area=args.min_area)
    times = {"old": [], "new": []}
    sols = {}
    for variant in ("old", "new"):  # warm-up: compilation out
        _use(funcs, variant)
        wj.solve(scene, cfg)
    for i in range(args.repeat):
        for variant in ("old", "new") if i % 2 == 0 else ("new", "old"):
            _use(funcs, variant)
            c0, t0 = time.process_time(), time.perf_counter()
            sol = wj.solve(scene, cfg)
            times[variant].append((time.perf_counter() - t0, time.process_time() - c0))
            sols[variant] = sol
    _use(funcs, "new")
    ho, hn = sols["old"].hierarchy, sols["new"].hierarchy
    same = ho.size == hn.size and np.array_equal(ho.B[: ho.size], hn.B[: hn.size])
    so, sn = sols["old"].stats, sols["new"].stats
    print(f"{scene.name} {args.basis} eps {args.eps:g} min_area {args.min_area:g}: functions {args.functions}")
    for v in ("old", "new"):
        w = [t[0] for t in times[v]]
        c = [t[1] for t in times[v]]
        print(
            f"  {v}: wall median {np.median(w):.3f} s ({', '.join(f'{x:.2f}' for x in w)}), process CPU median "
            f"{np.median(c):.3f} s; patches {sols[v].stats['patches']}, links {sols[v].stats['links']}"
        )
    wo, wn = np.median([t[0] for t in times["old"]]), np.median([t[0] for t in times["new"]])
    co, cn = np.median([t[1] for t in times["old"]]), np.median([t[1] for t in times["new"]])
    print(f"  new / old: wall {wn / wo:.3f}, CPU {cn / co:.3f}")
    print(
        f"  old and new: patches {so['patches']} / {sn['patches']}, links {so['links']} / {sn['links']}, "
        f"B {'the same to the bit' if same else 'DIFFERS'}"
    )

    if args.profile:
        splits = {}
        for variant in ("old", "new"):
            _use(funcs, variant)
            pr = cProfile.Profile()
            pr.enable()
            wj.solve(scene, cfg)
            pr.disable()
            splits[variant] = _split(pstats.Stats(pr))
        _use(funcs, "new")
        print(f"  {'part (cProfile cumulative s of one warm solve)':70s} {'old':>7s} {'new':>7s}")
        for part in splits["old"]:
            print(f"  {part:70s} {splits['old'][part]:7.3f} {splits['new'][part]:7.3f}")


# (file suffix, function name) -> part of the split; rows overlap where one part calls another
PARTS = {
    "whole solve": ("wavjax/solver.py", "solve"),
    "refine passes (GalerkinSolver._refine)": ("wavjax/galerkin.py", "_refine"),
    "  oracle power checks (Oracle.power_error)": ("wavjax/oracle.py", "power_error"),
    "    polygon rows of new pairs (exact_power._pair_rows)": ("wavjax/exact_power.py", "_pair_rows"),
    "    whole-parallelogram rows of new pairs (exact_power._area_rows)": ("wavjax/exact_power.py", "_area_rows"),
    "    rule_for / in_front": ("wavjax/exact_power.py", "rule_for"),
    "  area batches (Solver._area_batch: kernels, masks, visibility)": ("wavjax/solver.py", "_area_batch"),
    "    visibility (GalerkinSolver._visibility)": ("wavjax/galerkin.py", "_visibility"),
    "  regular splits (GalerkinSolver._split)": ("wavjax/galerkin.py", "_split"),
    "  supports of new nodes (SupportEdges._ensure)": ("wavjax/supports.py", "_ensure"),
    "solve passes (GalerkinSolver._solve_links)": ("wavjax/galerkin.py", "_solve_links"),
    "  operator builds (FrozenTransport.__init__)": ("wavjax/transport.py", "__init__"),
    "    new power rows (BlockCache.frozen_power)": ("wavjax/transport.py", "frozen_power"),
    "  linear solve + residual (FrozenTransport.solve_residual)": ("wavjax/transport.py", "solve_residual"),
    "kernel calls, host dispatch to results (sharding.call, all)": ("wavjax/sharding.py", "call"),
    "  polygon Lambert kernels (polygon_power_kernel._lambert)": ("wavjax/polygon_power_kernel.py", "_lambert"),
    "  polygon remainder kernels (polygon_power_kernel._remainder)": ("wavjax/polygon_power_kernel.py", "_remainder"),
    "clipped rules (polygon_power.clipped_rules)": ("wavjax/polygon_power.py", "clipped_rules"),
}


def _split(st: pstats.Stats) -> dict:
    out = {}
    for part, (suffix, name) in PARTS.items():
        out[part] = sum(
            ct for (fn, _, fname), (_, _, _, ct, _) in st.stats.items() if fn.endswith(suffix) and fname == name
        )
    return out


if __name__ == "__main__":
    main()
