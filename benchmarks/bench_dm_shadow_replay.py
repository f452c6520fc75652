"""shadow_regions of another checkout against this one on the same calls, in one process [HA04 3.3].

Records the ``shadow_regions`` calls of one DM solve per scene (M3, eps 1e-3, min_area 2e-3, float32, ray), then
replays them with ``--old``'s ``wavjax/discontinuity/events.py`` and this checkout's, alternating, each with
empty memos; prints CPU s per replay, the median ratio and whether every region came out the same (WKB).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_shadow_replay.py --old /path/to/main --scenes figure2,cube

``--scenes cabin_surface``: the Cabin living room (2,619 polygons, point lights, bench_dm_shots.py's setting: M3,
eps 0.02, min_area 0.01, float32, ray), its first surface shot only (the calls of the three light shots are not
recorded): a surface shooter is a large area light over hundreds of occluders, the EEE umbra refinement's case.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
import shapely

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_dm_visibility as bench  # noqa: E402

import wavjax as wj  # noqa: E402
import wavjax.discontinuity.driver as drv  # noqa: E402
from wavjax.discontinuity import events as new  # noqa: E402


def _replay(mod, calls):
    for name in ("_PLANES_CACHE", "_GROUPS_CACHE", "_PIECES_CACHE", "_CLIPPED_CACHE"):  # memos start empty
        getattr(mod, name, {}).clear()
    memo, outs = {}, []
    t = time.process_time()
    for args, kw, with_memo in calls:
        try:
            outs.append(mod.shadow_regions(*args, **kw, **({"umbra_memo": memo} if with_memo else {})))
        except (ValueError, shapely.errors.GEOSException) as exc:
            outs.append(repr(exc))
    return time.process_time() - t, outs


def _same(a, b) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    wkb = lambda g: shapely.to_wkb(g)  # noqa: E731
    return (
        all(wkb(getattr(a, f)) == wkb(getattr(b, f)) for f in ("umbra", "penumbra", "domain", "eee_region"))
        and [wkb(x) for x in a.boundaries] == [wkb(x) for x in b.boundaries]
        and (a.n_ev, a.n_ve, a.n_eee, a.umbra_exact) == (b.n_ev, b.n_ve, b.n_eee, b.umbra_exact)
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="root of the other checkout")
    ap.add_argument("--scenes", default="figure2,cube")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    path = Path(args.old) / "wavjax/discontinuity/events.py"
    spec = importlib.util.spec_from_file_location("old_events", path)
    old = importlib.util.module_from_spec(spec)
    sys.modules["old_events"] = old  # dataclasses look their module up
    spec.loader.exec_module(old)
    names = args.scenes.split(",")
    scenes = bench._scenes([n for n in names if n != "cabin_surface"])
    if "cabin_surface" in names:
        cabin = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
        scenes["cabin_surface"] = (cabin, {"eps": 0.02, "min_area": 0.01, "max_shots": 4, "shoot_tol": 1e-3})
    for name, (scene, extra) in scenes.items():
        calls, orig, shoot = [], drv.shadow_regions, wj.solver.Solver._shoot
        surface_only = {"on": name != "cabin_surface"}

        def record(*a, calls=calls, orig=orig, on=surface_only, **k):
            if on["on"]:
                calls.append((a, {key: v for key, v in k.items() if key != "umbra_memo"}, "umbra_memo" in k))
            return orig(*a, **k)

        def shot(self, shooter, is_light, shoot=shoot, on=surface_only, name=name):
            on["on"] = name != "cabin_surface" or not is_light
            return shoot(self, shooter, is_light)

        drv.shadow_regions = record
        wj.solver.Solver._shoot = shot
        cfg = wj.SolverConfig(
            **{"basis": "M3", "eps": 1e-3, "min_area": 2e-3, "dtype": "float32", "discontinuities": True,
               "visibility": "ray", **extra}
        )  # fmt: skip
        try:
            wj.solve(scene, cfg)
        finally:
            drv.shadow_regions = orig
            wj.solver.Solver._shoot = shoot
        times = {"old": [], "new": []}
        outs = {}
        for rep in range(args.repeat):
            order = (("old", old), ("new", new)) if rep % 2 == 0 else (("new", new), ("old", old))
            for tag, mod in order:
                t, out = _replay(mod, calls)
                times[tag].append(t)
                outs.setdefault(tag, out)
        same = all(_same(a, b) for a, b in zip(outs["old"], outs["new"], strict=True))
        ratio = np.median(times["new"]) / np.median(times["old"])
        print(
            f"{name}: {len(calls)} calls, old {np.median(times['old']):.3f} s, new {np.median(times['new']):.3f} s "
            f"(medians of {args.repeat}), ratio {ratio:.2f}, identical regions: {same}",
            flush=True,
        )


if __name__ == "__main__":
    main()
