"""Exact power onto masked supports before/after in one process: another checkout's ``polygon_power.py`` and
``exact_power.py`` against this one's, interleaved, on the cube under area lights with discontinuity meshing
and the MGF Cornell box (Galerkin).

Per scene and variant: median CPU s of the solve less compilation over ``--repeat`` runs after a warm-up
round, the CPU s spent in ``exact_power.pair_power`` (and ``power_rows``) within it, and the largest relative
difference of B between the variants. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_polygon_power_ab.py --old /work/main [--scenes cube,cornell]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.exact_power as new_ep  # noqa: E402
from wavjax import galerkin, oracle, solver, transport  # noqa: E402
from wavjax.runtime import enable_compilation_cache  # noqa: E402

USERS = (oracle, galerkin, transport, solver)  # modules that call exact_power


def _load(name: str, path: Path, source: str):
    spec = importlib.util.spec_from_loader(name, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "wavjax"
    sys.modules[name] = mod
    exec(compile(source, str(path), "exec"), mod.__dict__)  # relative imports resolve in this checkout's wavjax
    return mod


def _old(checkout: Path):
    """The other checkout's exact_power, calling its own polygon_power."""
    src = {}
    for f in ("polygon_power", "exact_power"):
        path = checkout / f"wavjax/{f}.py"
        if not path.is_file():
            raise ValueError(f"--old: no {path}")
        src[f] = path.read_text()
    _load("wavjax._old_polygon_power", checkout / "wavjax/polygon_power.py", src["polygon_power"])
    ep = src["exact_power"].replace(
        "from . import energy, polygon_power, refine",
        "from . import energy, refine\nfrom . import _old_polygon_power as polygon_power",
    )
    return _load("wavjax._old_exact_power", checkout / "wavjax/exact_power.py", ep)


def _use(ep):
    for m in USERS:
        m.exact_power = ep


def _config(name):
    if name == "cornell":
        scene = wj.load_scene(ROOT / "configs/scenes/cornell_box.mgf")
        return scene, wj.SolverConfig(basis="M3", eps=3e-2, min_area=1e-2, dtype="float32", method="galerkin")
    cfg = wj.SolverConfig(basis="M3", eps=EPS, min_area=2e-3, dtype="float32", discontinuities=True, visibility="ray")
    return wj.load_scene(ROOT / "configs/scenes/cube_rgb_area.toml"), cfg


def _timed(ep):
    """Wrap ep.pair_power / ep.power_rows to add their CPU s to a counter: (restore, counter)."""
    spent = [0.0]
    saved = {f: getattr(ep, f) for f in ("pair_power", "power_rows")}

    def wrap(fn):
        def inner(*a, **k):
            c0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                spent[0] += time.process_time() - c0

        return inner

    for f, fn in saved.items():
        setattr(ep, f, wrap(fn))
    return lambda: [setattr(ep, f, fn) for f, fn in saved.items()], spent


EPS = 1e-3


def main():
    global EPS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose polygon_power / exact_power are 'old'")
    ap.add_argument("--scenes", default="cube,cornell")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cube-eps", type=float, default=1e-3)
    args = ap.parse_args()
    EPS = args.cube_eps
    enable_compilation_cache()
    variants = {"old": _old(args.old), "new": new_ep}
    print(f"cube: M3 DM eps {EPS:g} min_area 2e-3 ray; cornell: M3 galerkin eps 3e-2 min_area 1e-2; float32")
    print(f"median of {args.repeat} after a warm-up, CPU s less compilation")
    print("| scene | variant | CPU s | in pair_power + power_rows | leaves |")
    print("|---|---|---|---|---|")
    for name in args.scenes.split(","):
        if name not in ("cube", "cornell"):
            raise ValueError(f"--scenes: unknown scene {name!r} (cube, cornell)")
        scene, cfg = _config(name)
        cpu, part, sols = {v: [] for v in variants}, {v: [] for v in variants}, {}
        for it in range(args.repeat + 1):
            for vname, ep in variants.items():
                _use(ep)
                restore, spent = _timed(ep)
                c0 = time.process_time()
                sol = wj.solve(scene, cfg)
                t = time.process_time() - c0 - sol.stats["compile_seconds"]
                restore()
                if it:
                    cpu[vname].append(t)
                    part[vname].append(spent[0])
                sols[vname] = sol
        _use(new_ep)
        for vname in variants:
            print(
                f"| {name} | {vname} | {np.median(cpu[vname]):.2f} | {np.median(part[vname]):.2f} | "
                f"{sols[vname].stats['leaves']} |",
                flush=True,
            )
        bo, bn = (np.asarray(sols[v].hierarchy.B[: sols[v].hierarchy.size], np.float64) for v in variants)
        if bo.shape == bn.shape:
            rel = float(np.max(np.abs(bn - bo)) / max(float(np.max(np.abs(bo))), 1e-300))
            print(f"\n{name}: B old vs new: max |diff| / max |B| = {rel:.2e}\n")
        else:
            print(f"\n{name}: meshes differ ({bo.shape} vs {bn.shape})\n")


if __name__ == "__main__":
    main()
