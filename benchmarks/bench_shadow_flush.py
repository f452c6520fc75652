"""Shadow pieces flush with a straight cut (``driver.SHADOW_FLUSH``) against the smallest parallelograms, per scene.

Exact visibility, M3, float64, min_area 1e-5 (bench_visibility's solve settings) on figure2_area, figure2_point and
cube_area (bench_visibility's scenes). Per eps: M3 without DM (``--variants`` may leave it out), M3 + DM with
``SHADOW_FLUSH`` False and True, one after the other in one process (the order alternates between eps, so that a
load change hits both alike): patches, KB (``Hierarchy.memory_bytes``; special push-pull KB apart), relative L2 of
the floor (64 x 64 points) against ``exact_direct_radiosity``, process CPU s around ``wj.solve`` and the compile
s JAX reports for it; ``outline``: the bytes of the supports' vertices the nodes keep (16 per vertex, not in
``memory_bytes``: ``Hierarchy.memory_breakdown``), ``empty``: the empty nodes' share of KB; ``KB rec``: nodes +
outlines + one cut direction per split, what the hierarchy holds if the special matrices are recomputed from the
outlines (``DiscontinuityDriver.special_from_outlines``) instead of stored. Variants with ``EVflush``: EV / VE event
lines with pieces on parallelograms flush with their cut (``driver.EVENT_WHOLE`` False). Then the memory of each
variant at the other's errors (log-log interpolation between its rows, extrapolated past the ends), in both
accountings. Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_shadow_flush.py --scenes figure2_area,figure2_point \
        --eps 1e-3,1e-4,3e-5,1e-5 --jax-cache ~/.cache/wavjax/jax
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_visibility import SCENES  # noqa: E402

import wavjax as wj  # noqa: E402
from wavjax.discontinuity import driver as dm_driver  # noqa: E402
from wavjax.reference.exact import exact_direct_radiosity  # noqa: E402

# label: (DM, SHADOW_FLUSH, dm_event_lines with overhanging flush event pieces, ``driver.EVENT_WHOLE`` False)
VARIANTS = {
    "M3": (False, False, False),
    "M3+DM": (True, False, False),
    "M3+DMflush": (True, True, False),
    "M3+DM+EVflush": (True, False, True),
    "M3+DMflush+EVflush": (True, True, True),
}


def memory_at(rows, err):
    """KB a variant needs for relative L2 ``err``: piecewise linear in log-log between its rows (extrapolated)."""
    e = sorted(rows, key=lambda r: -r[1])
    if len(e) < 2:
        return float("nan")
    le, lm = np.log([r[1] for r in e]), np.log([r[0] for r in e])
    i = int(np.clip(np.searchsorted(-le, -np.log(err)), 1, len(le) - 1))
    t = (np.log(err) - le[i - 1]) / (le[i] - le[i - 1])
    return float(np.exp(lm[i - 1] + t * (lm[i] - lm[i - 1])))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="figure2_area,figure2_point,cube_area")
    ap.add_argument("--eps", default="1e-3,1e-4,3e-5,1e-5")
    ap.add_argument("--variants", default="M3,M3+DM,M3+DMflush")
    ap.add_argument("--min-area", type=float, default=1e-5)
    ap.add_argument("--jax-cache", default=None)
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    labels = args.variants.split(",")
    for name in args.scenes.split(","):
        scene = SCENES[name]()
        pts = ref = None
        rows: dict[str, list] = {v: [] for v in labels}
        rows_out: dict[str, list] = {v: [] for v in labels}
        print(f"\n{name}: M3, exact, float64, min_area {args.min_area:g}", flush=True)
        head = f"{'variant':>18s} {'eps':>8s} {'patches':>8s} {'KB':>8s} {'special':>8s} {'outline':>8s} {'empty':>8s}"
        print(head + f" {'KB rec':>8s} {'L2':>9s} {'cpu s':>7s} {'comp s':>7s}")
        for n, eps in enumerate(float(e) for e in args.eps.split(",")):
            for label in labels if n % 2 == 0 else labels[::-1]:
                dm, flush, ev = VARIANTS[label]
                cfg = wj.SolverConfig(
                    basis="M3", eps=eps, min_area=args.min_area, visibility="exact", discontinuities=dm,
                    dtype="float64", dm_event_lines=ev,
                )  # fmt: skip
                dm_driver.SHADOW_FLUSH, dm_driver.EVENT_WHOLE = flush, not ev
                try:
                    t0 = time.process_time()
                    sol = wj.solve(scene, cfg)
                    cpu = time.process_time() - t0
                finally:
                    dm_driver.SHADOW_FLUSH, dm_driver.EVENT_WHOLE = False, True
                if pts is None:
                    pts = sol.surface_points("floor", n=64)
                    ref = exact_direct_radiosity(scene, "floor", pts)
                err = float(np.linalg.norm(sol.radiosity(pts, "floor") - ref) / np.linalg.norm(ref))
                s = sol.stats
                kb = s["memory_bytes"] / 1024
                mem = sol.hierarchy.memory_breakdown()
                # matrices recomputed from outlines (special_from_outlines): nodes + outlines + a cut direction
                # (2 floats, counted for every split: an upper bound) instead of nodes + special
                kb_out = (mem["nodes"] + mem["outlines"] + 16 * mem["n_special_splits"]) / 1024
                rows[label].append((kb, err, eps))
                rows_out[label].append((kb_out, err, eps))
                special = s["discontinuities"]["special_bytes"] / 1024
                print(
                    f"{label:>18s} {eps:8.1e} {s['patches']:8d} {kb:8.1f} {special:8.1f} {mem['outlines'] / 1024:8.1f} "
                    f"{mem['empty_nodes'] / 1024:8.1f} {kb_out:8.1f} {err:9.3e} {cpu:7.2f} {s['compile_seconds']:7.2f}",
                    flush=True,
                )
        for what, rr in (("stored", rows), ("recomputed special (KB rec)", rows_out)):
            for a in labels:
                for b in labels:
                    if a == b or len(rr[b]) < 2:
                        continue
                    r = [f"{err:.3e}: {memory_at(rr[b], err) / kb:.2f}" for kb, err, _ in rr[a]]
                    print(f"{name} [{what}]: memory of {b} / {a} at {a}'s errors: " + " | ".join(r))


if __name__ == "__main__":
    main()
