"""Galerkin's first-link visibility queries of the office room, this checkout against another, in one process.

The office room (711 polygons) in galerkin mode with clustering (eps 0.1, min_area 0.1): its 103,156 first links
go through ``Solver.query_visibility`` in galerkin's batches of ``max_batch`` links, as pass 1 of a full-GI solve
does, the pair cache filled first (``fill_pair_candidates``) so the shaft test is not in the times. Two parts,
each this checkout's code interleaved with ``--old DIR``'s (another checkout's wavjax/solver.py and
wavjax/visibility/backends.py, loaded beside this one), CPU seconds per pass over all batches:
1. candidates only: the backend replaced by one that records the per-link candidates it is handed (the pair
   lookups and the per-link box test), compared entry for entry;
2. with the ray backend (``--ray-rounds`` rounds, the first one compiling any new kernel shape): V compared
   entry for entry.
``--shaft``: also main's and this checkout's ``culling.ShaftBatch`` on every first-link surface pair
(wavjax/visibility/culling.py of ``--old``), outputs compared. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_office_visibility.py --old /work/main --shaft
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
from wavjax.galerkin import GalerkinSolver  # noqa: E402
from wavjax.scenes.office import office_room  # noqa: E402
from wavjax.solver import Solver  # noqa: E402
from wavjax.visibility import culling  # noqa: E402
from wavjax.visibility.candidates import LinkCandidates  # noqa: E402


def load(name: str, path: Path):
    """Another checkout's module file, as a module of this package (its relative imports resolve here)."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


class Capture:
    """A backend that records the candidates a query hands it (no rays)."""

    queries, per_channel = True, False

    def __init__(self):
        self.got = []

    def fill(self, solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos, channels=False):
        c = LinkCandidates.of(per_link)
        self.got.append((np.asarray(need).copy(), c.flat.copy(), c.start.copy(), c.counts.copy()))


def order(rnd: int):
    return ("old", "new") if rnd % 2 == 0 else ("new", "old")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="another checkout's root (its wavjax/solver.py, backends.py)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of the candidates-only part")
    ap.add_argument("--ray-rounds", type=int, default=2, help="rounds with the ray backend (0: none)")
    ap.add_argument("--batches", type=int, default=0, help="only the first N batches (0: all)")
    ap.add_argument("--shaft", action="store_true", help="also old against new culling.ShaftBatch")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/wavjax/jax"), help="JAX compilation cache")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    wj.enable_compilation_cache(args.cache)
    old_root = Path(args.old) / "wavjax"
    old_solver = load("wavjax._solver_old", old_root / "solver.py")
    old_back = load("wavjax.visibility._backends_old", old_root / "visibility" / "backends.py")
    qv = {"old": old_solver.Solver.query_visibility, "new": Solver.query_visibility}
    scene = office_room()
    sol = GalerkinSolver(scene, wj.SolverConfig(method="galerkin", eps=0.1, min_area=0.1, clustering=True))
    area, _ = sol._initial_links()
    es, rs = sol.h.surface[area.e], sol.h.surface[area.r]
    if args.shaft:
        old_cull = load("wavjax.visibility._culling_old", old_root / "visibility" / "culling.py")
        n = len(scene.surfaces)
        u = np.unique(es * n + rs)
        a, b = u // n, u % n
        nv = np.array([len(x.vertices) for x in scene.surfaces])
        mods, t, res = {"old": old_cull, "new": culling}, {"old": [], "new": []}, {}
        for rnd in range(args.rounds):
            for k in order(rnd):
                c = time.process_time()
                res[k] = mods[k].ShaftBatch(sol.vert_pad, nv, sol.tris, sol.tri_owner).candidates(a, b)
                t[k].append(time.process_time() - c)
        same = all(np.array_equal(x, y) for x, y in zip(res["old"][:3], res["new"][:3], strict=True))
        same &= res["old"][3] == res["new"][3]
        ratio = np.median(t["new"]) / np.median(t["old"])
        print(f"ShaftBatch, {len(a)} pairs: old {', '.join(f'{x:.1f}' for x in t['old'])}, new "
              f"{', '.join(f'{x:.1f}' for x in t['new'])} CPU s; new/old {ratio:.3f}; "
              f"identical (flat, start, counts, fallbacks): {same}", flush=True)  # fmt: skip
    c = time.process_time()
    sol.fill_pair_candidates(es, rs)
    print(f"links {len(area)}, pair cache filled in {time.process_time() - c:.1f} CPU s", flush=True)
    B = sol.cfg.max_batch
    batches = [slice(i, i + B) for i in range(0, len(area), B)]
    batches = batches[: args.batches] if args.batches else batches
    real = sol.vis
    t, res = {"old": [], "new": []}, {}
    for rnd in range(args.rounds):
        for k in order(rnd):
            sol.vis = cap = Capture()
            c = time.process_time()
            for b in batches:
                qv[k](sol, area.e[b], area.r[b], es[b])
            t[k].append(time.process_time() - c)
            res[k] = cap.got
    sol.vis = real
    differ = sum(
        not all(np.array_equal(x, y) for x, y in zip(p, q, strict=True))
        for p, q in zip(res["old"], res["new"], strict=True)
    )
    ratio = np.median(t["new"]) / np.median(t["old"])
    print(f"candidates only, {len(batches)} batches: old {', '.join(f'{x:.2f}' for x in t['old'])}, new "
          f"{', '.join(f'{x:.2f}' for x in t['new'])} CPU s; new/old {ratio:.3f}; "
          f"batches differing {differ}, entries {sum(len(x[1]) for x in res['new'])}", flush=True)  # fmt: skip
    vis = {"old": old_back.get_backend("ray"), "new": real}
    for rnd in range(args.ray_rounds):
        tv, ndiff = {"old": 0.0, "new": 0.0}, 0
        for i, b in enumerate(batches):
            V = {}
            for k in order(i + rnd):  # interleaved batch by batch
                sol.vis = vis[k]
                c = time.process_time()
                V[k] = qv[k](sol, area.e[b], area.r[b], es[b])
                tv[k] += time.process_time() - c
            ndiff += int(np.sum(V["old"] != V["new"]))
        sol.vis = real
        print(f"with rays, round {rnd}: old {tv['old']:.1f}, new {tv['new']:.1f} CPU s, new/old "
              f"{tv['new'] / tv['old']:.3f}; V entries differing {ndiff}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
