"""The oracle's power checks by the JAX kernels (wavjax.power_kernel) against the numpy einsums they replaced.

``numpy`` patches ``energy.area_link_power`` back to the host version (``energy._area_link_power_numpy``);
``kernel`` is the library as it is. Each case is solved with numpy first (which also compiles the solver's
own kernels), then with the kernels (``--repeat`` times; the first of these compiles the power kernels, its
compile seconds are printed apart). Every solve's seconds are less its compile seconds (JAX's own events,
``stats["compile_seconds"]``); kernel figures are the medians of the runs after the first (of the first
with --repeat 1). Prints, per case: solve seconds, seconds inside area_link_power,
their ratios, calls and links checked, the largest difference of the radiosity at sample points (absolute
and relative to the largest B) and whether the patch and link counts agree. Cases (float64 unless --dtype):

- ``cornell``: the closed Cornell-like box of bench_galerkin.py, galerkin, M3, eps 1e-2, min_area 1e-3
- ``furnace``: the M1 furnace at rho 0.9 of wavjax.studies.stability.stiff, shooting to shoot_tol 1e-4
- ``room``: configs/experiments/errtime_closed_room.toml's scene and solver, M3 eps 3e-2, shooting

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_power_checks.py [--cases cornell,furnace,room]
    [--repeat 2] [--profile kernel]   # cProfile of one more solve per case, top functions by own time
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax
sys.path.insert(0, str(ROOT / "benchmarks"))
import wavjax as wj  # noqa: E402
from wavjax import energy  # noqa: E402

_clock = {"s": 0.0, "calls": 0, "links": 0}


def _timed(fn):
    def run(r_geom, *a, **kw):
        t0 = time.perf_counter()
        try:
            return fn(r_geom, *a, **kw)
        finally:
            _clock["s"] += time.perf_counter() - t0
            _clock["calls"] += 1
            _clock["links"] += len(r_geom)

    return run


_IMPL = {"kernel": energy.area_link_power, "numpy": energy._area_link_power_numpy}


@contextlib.contextmanager
def implementation(name: str):
    saved = energy.area_link_power
    energy.area_link_power = _timed(_IMPL[name])
    _clock.update(s=0.0, calls=0, links=0)
    try:
        yield
    finally:
        energy.area_link_power = saved


def case(name: str, dtype: str):
    """(scene, config, surface names to sample) of a case."""
    if name == "cornell":
        from bench_galerkin import closed_cornell

        scene = closed_cornell()
        cfg = wj.SolverConfig(method="galerkin", basis="M3", eps=1e-2, min_area=1e-3, dtype=dtype)
        return scene, cfg, [s.name for s in scene.surfaces if not s.is_emitter]
    if name == "furnace":
        from wavjax.scenes import furnace_box

        scene = furnace_box(rho=0.9, emission=1.0)
        cfg = wj.SolverConfig(basis="M1", eps=1e-2, min_area=1e-2, dtype=dtype, max_shots=600, shoot_tol=1e-4)
        return scene, cfg, [s.name for s in scene.surfaces]
    if name == "room":
        from wavjax.io.config import load_config

        rc = load_config(ROOT / "configs/experiments/errtime_closed_room.toml")
        cfg = rc.solver.replace(basis="M3", eps=3e-2, dtype=dtype, progress=False)
        return rc.scene, cfg, ["floor", "room_west", "box_top", "box_east"]
    raise ValueError(f"--cases: unknown case {name!r} (cornell, furnace, room)")


def values(sol, names) -> np.ndarray:
    return np.concatenate([sol.radiosity(sol.surface_points(s, 4), s) for s in names])


def run(scene, cfg, names, impl):
    with implementation(impl):
        t0 = time.perf_counter()
        sol = wj.solve(scene, cfg)
        wall = time.perf_counter() - t0
        clock = dict(_clock)
    counts = (sol.stats["patches"], sol.stats["links"])
    out = dict(wall=wall, compile=sol.stats["compile_seconds"], B=values(sol, names), counts=counts)
    return out | dict(power=clock["s"], calls=clock["calls"], links=clock["links"])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="cornell,furnace,room")
    ap.add_argument("--repeat", type=int, default=2, help="kernel solves per case (the first compiles)")
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--profile", default="", help="'kernel' or 'numpy': cProfile one more solve per case")
    args = ap.parse_args()
    wj.enable_x64()
    print(
        f"{'case':8s} {'numpy s':>8s} {'kernel s':>8s} {'ratio':>6s} {'checks np':>9s} {'checks k':>8s} "
        f"{'ratio':>6s} {'compile':>7s} {'calls':>6s} {'links':>9s} {'max|dB|':>9s} {'rel':>8s} counts"
    )
    for name in args.cases.split(","):
        scene, cfg, names = case(name, args.dtype)
        ref = run(scene, cfg, names, "numpy")
        ks = [run(scene, cfg, names, "kernel") for _ in range(max(1, args.repeat))]
        first, warm = ks[0], ks[1:] or ks
        # every solve's seconds less what it spent compiling (the numpy one compiles the solver's kernels,
        # the first kernel one the power kernels; inside area_link_power only the latter)
        wall = float(np.median([k["wall"] - k["compile"] for k in warm]))
        power = float(np.median([k["power"] - (k["compile"] if k is first else 0.0) for k in warm]))
        ref_wall = ref["wall"] - ref["compile"]
        k = warm[-1]
        dB = float(np.max(np.abs(k["B"] - ref["B"])))
        rel = dB / max(float(np.max(np.abs(ref["B"]))), 1e-300)
        print(
            f"{name:8s} {ref_wall:8.2f} {wall:8.2f} {ref_wall / wall:6.2f} {ref['power']:9.2f} {power:8.2f} "
            f"{ref['power'] / max(power, 1e-9):6.1f} {first['compile']:7.2f} {k['calls']:6d} "
            f"{k['links']:9d} {dB:9.2e} {rel:8.1e} {'equal' if k['counts'] == ref['counts'] else 'DIFFER'} "
            f"{k['counts']}",
            flush=True,
        )
        if args.profile:
            pr = cProfile.Profile()
            with implementation(args.profile):
                pr.enable()
                wj.solve(scene, cfg)
                pr.disable()
            pstats.Stats(pr).sort_stats("tottime").print_stats(12)
            pstats.Stats(pr).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    main()
