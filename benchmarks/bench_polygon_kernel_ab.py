"""The exact power onto masked supports by the jitted tile kernels (``polygon_power_kernel``) against the numpy
reference (``polygon_power.link_power``, ``polygon_power.JIT = False``) and against another checkout's
``polygon_power.py`` (``--old``, e.g. main: its numpy path and its supports' rules), interleaved with the
regular solve in one process, on the area-light scenes.

Per scene and variant (regular, DM old, DM numpy, DM jit): median CPU s of the solve less compilation over
``--repeat`` runs after a warm-up round, compile seconds of the warm-up round, patches, links, queried points,
and whether the other DM meshes are DM jit's (with the largest |dB| / max B between them). Scenes: figure2,
cube, fig5_area. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_polygon_kernel_ab.py --old /work/main --scenes cube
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
from wavjax import polygon_power  # noqa: E402

# (scene file, eps, min_area, dtype): bench_dm_visibility.py's settings, and Figure 5's
SCENES = {
    "figure2": ("figure2_area", 1e-3, 2e-3, "float32"),
    "cube": ("cube_rgb_area", 1e-3, 2e-3, "float32"),
    "fig5_area": ("cube_rgb_area", 2e-3, 5e-4, "float32"),
}
VARIANTS = ("regular", "DM old", "DM numpy", "DM jit")
PATCHED = ("node_link_power", "rules", "node_rule", "clipped_rule", "_node_rules", "_support_rule", "_support_rules")
NEW = {f: getattr(polygon_power, f) for f in PATCHED}


def _old_module(checkout: Path):
    path = checkout / "wavjax/polygon_power.py"
    if not path.is_file():
        raise ValueError(f"--old: no {path}")
    spec = importlib.util.spec_from_file_location("wavjax.polygon_power_old", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # relative imports resolve in this checkout's wavjax
    return mod


def _solve(scene, eps, min_area, dtype, variant, old):
    cfg = wj.SolverConfig(
        basis="M3", eps=eps, min_area=min_area, dtype=dtype, visibility="ray", discontinuities=variant != "regular"
    )
    polygon_power.JIT = variant != "DM numpy"
    if variant == "DM old":  # exact_power calls polygon_power's functions by attribute: the old module's
        for f in PATCHED:
            setattr(polygon_power, f, getattr(old, f))
    try:
        c0 = time.process_time()
        sol = wj.solve(scene, cfg)
        return sol, time.process_time() - c0 - sol.stats["compile_seconds"]
    finally:
        polygon_power.JIT = True
        for f in PATCHED:
            setattr(polygon_power, f, NEW[f])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose polygon_power.py is 'DM old'")
    ap.add_argument("--scenes", default="figure2,cube")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    old = _old_module(args.old)
    cols = "| scene | variant | patches | links | queried | CPU s (median) | x regular | compile s (warm-up) |"
    print(cols)
    print("|" + "---|" * (cols.count("|") - 1), flush=True)
    for name in args.scenes.split(","):
        if name not in SCENES:
            raise ValueError(f"--scenes: unknown scene {name!r} ({', '.join(SCENES)})")
        file, eps, min_area, dtype = SCENES[name]
        scene = wj.load_scene(ROOT / f"configs/scenes/{file}.toml")
        times, sols, comp = {v: [] for v in VARIANTS}, {}, {}
        for it in range(args.repeat + 1):
            for v in VARIANTS:
                sols[v], t = _solve(scene, eps, min_area, dtype, v, old)
                if it:
                    times[v].append(t)
                else:
                    comp[v] = sols[v].stats["compile_seconds"]
        reg = np.median(times["regular"])
        for v in VARIANTS:
            st = sols[v].stats
            med = np.median(times[v])
            print(
                f"| {name} | {v} | {st['patches']} | {st['links']} | {st['visibility'].get('queried_points', '')} "
                f"| {med:.2f} | {med / reg:.2f} | {comp[v]:.1f} |",
                flush=True,
            )
        for a in ("DM old", "DM numpy"):
            h0, h1 = sols[a].hierarchy, sols["DM jit"].hierarchy
            same = h0.size == h1.size and all(
                np.array_equal(getattr(h0, f)[: h0.size], getattr(h1, f)[: h1.size]) for f in ("origin", "u", "v")
            )
            dB = np.abs(h0.B[: h0.size] - h1.B[: h1.size]).max() / np.abs(h0.B[: h0.size]).max() if same else np.nan
            print(f"{name}: {a} and DM jit meshes {'the same' if same else 'differ'}, max |dB| / max B {dB:.2g}")
        print()


if __name__ == "__main__":
    main()
