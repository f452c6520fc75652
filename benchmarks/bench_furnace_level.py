"""Closed furnace (``scenes.furnace_box``), galerkin float64, per-leaf power links against LEVEL rows where
``exact_power.level_ok`` holds (the default): escaped / emitted power (test_galerkin's bound: |escaped| <= 1e-4),
the power the LEVEL rows move (``stats["galerkin"]["level_change"]``), max relative error of B against E / (1 - rho)
at 7 x 7 points per face, energy balance, passes, power links. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_furnace_level.py --rho 0.99,0.999 [--eps 1e-4] [--min-area 1e-3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wavjax as wj
from wavjax import exact_power
from wavjax.reference.exact import furnace_radiosity
from wavjax.scenes import furnace_box


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rho", default="0.99,0.999")
    ap.add_argument("--eps", type=float, default=1e-4)
    ap.add_argument("--min-area", type=float, default=1e-3)
    ap.add_argument("--variants", default="per_leaf,level")
    args = ap.parse_args()
    wj.enable_x64()
    wj.enable_compilation_cache()
    for rho in (float(x) for x in args.rho.split(",")):
        for v in args.variants.split(","):
            if v not in ("per_leaf", "level"):
                raise ValueError(f"--variants: unknown variant {v!r} (per_leaf, level)")
            exact_power.LEVEL_ROWS = v == "level"
            cfg = wj.SolverConfig(method="galerkin", dtype="float64", eps=args.eps, min_area=args.min_area)
            t, c = time.perf_counter(), time.process_time()
            sol = wj.solve(furnace_box(rho=rho), cfg)
            t, c = time.perf_counter() - t, time.process_time() - c
            ref = furnace_radiosity(1.0, rho)
            err = max(np.max(np.abs(sol.radiosity(sol.surface_points(i, 7), i) / ref - 1)) for i in range(6))
            s, g = sol.stats, sol.stats["galerkin"]
            em = np.asarray(s["emitted_power"])
            esc = np.asarray(s["escaped_power"]) / em
            moved = np.asarray(g["level_change"]) / em
            bal = np.abs(np.asarray(s["balance_residual"])) / em
            n_pow = sum(len(sl.power_emitter) for sl in sol.links if sl.power_emitter is not None)
            print(
                f"rho {rho} {v:8s} escaped/emitted {esc.max():+.3e} LEVEL moved {moved.max():.2e} max |B/ref - 1| "
                f"{err:.2e} balance {bal.max():.1e} passes {s['passes']} patches {s['patches']} links {s['links']} "
                f"power links {n_pow} (LEVEL {g['level_links']}) wall {t:.1f} s cpu {c:.1f} s "
                f"compile {s['compile_seconds']:.1f} s",
                flush=True,
            )
    exact_power.LEVEL_ROWS = True


if __name__ == "__main__":
    main()
