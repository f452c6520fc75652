"""Another checkout's ``polygon_power_kernel.py`` (``--old``, e.g. main) against this one's, with the regular solve,
interleaved in one process on the area-light scenes [HA04 4.3]: DM CPU against the regular solve's (issue 19).

Per scene and variant (regular, DM old kernels, DM new kernels): median process CPU s of the solve less compilation
over ``--repeat`` rounds after a warm-up round, DM / regular, patches, links, and whether the two DM meshes are the
same (with the largest |dB| / max B between them). ``polygon_power`` calls ``polygon_power_kernel.basis_power``
through its module attribute, which the old variant swaps. Scenes: figure2, cube, fig5_area (bench_dm_visibility.py's
settings and Figure 5's, as bench_polygon_kernel_ab.py). Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_kernel_ab.py --old /work/main --scenes figure2,cube,fig5_area
        [--repeat 2] [--jax-cache DIR]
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
from wavjax import polygon_power, polygon_power_kernel  # noqa: E402

SCENES = {  # (scene file, eps, min_area, dtype)
    "figure2": ("figure2_area", 1e-3, 2e-3, "float32"),
    "cube": ("cube_rgb_area", 1e-3, 2e-3, "float32"),
    "fig5_area": ("cube_rgb_area", 2e-3, 5e-4, "float32"),
}
VARIANTS = ("regular", "DM old", "DM new")


def _old_module(checkout: Path):
    path = checkout / "wavjax/polygon_power_kernel.py"
    if not path.is_file():
        raise ValueError(f"--old: no {path}")
    spec = importlib.util.spec_from_file_location("wavjax.polygon_power_kernel_old", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # relative imports resolve in this checkout's wavjax
    return mod


def _solve(scene, eps, min_area, dtype, variant, old):
    cfg = wj.SolverConfig(
        basis="M3", eps=eps, min_area=min_area, dtype=dtype, visibility="ray", discontinuities=variant != "regular"
    )
    polygon_power.polygon_power_kernel = old if variant == "DM old" else polygon_power_kernel
    try:
        c0 = time.process_time()
        sol = wj.solve(scene, cfg)
        return sol, time.process_time() - c0 - sol.stats["compile_seconds"]
    finally:
        polygon_power.polygon_power_kernel = polygon_power_kernel


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose polygon_power_kernel.py is 'DM old'")
    ap.add_argument("--scenes", default="figure2,cube")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    old = _old_module(args.old)
    cols = "| scene | variant | patches | links | CPU s (median) | x regular |"
    print(cols)
    print("|" + "---|" * (cols.count("|") - 1), flush=True)
    for name in args.scenes.split(","):
        if name not in SCENES:
            raise ValueError(f"--scenes: unknown scene {name!r} ({', '.join(SCENES)})")
        file, eps, min_area, dtype = SCENES[name]
        scene = wj.load_scene(ROOT / f"configs/scenes/{file}.toml")
        times, sols = {v: [] for v in VARIANTS}, {}
        for it in range(args.repeat + 1):
            for v in VARIANTS:
                sols[v], t = _solve(scene, eps, min_area, dtype, v, old)
                if it:
                    times[v].append(t)
        reg = np.median(times["regular"])
        for v in VARIANTS:
            st, med = sols[v].stats, np.median(times[v])
            print(f"| {name} | {v} | {st['patches']} | {st['links']} | {med:.2f} | {med / reg:.2f} |", flush=True)
        h0, h1 = sols["DM old"].hierarchy, sols["DM new"].hierarchy
        same = h0.size == h1.size and all(
            np.array_equal(getattr(h0, f)[: h0.size], getattr(h1, f)[: h1.size]) for f in ("origin", "u", "v")
        )
        dB = np.abs(h0.B[: h0.size] - h1.B[: h1.size]).max() / np.abs(h0.B[: h0.size]).max() if same else np.nan
        print(f"{name}: DM old and DM new meshes {'the same' if same else 'differ'}, max |dB| / max B {dB:.2g}\n")


if __name__ == "__main__":
    main()
