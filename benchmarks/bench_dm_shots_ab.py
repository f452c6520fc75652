"""Per-shot CPU of the Cabin living room's DM shooting solve with another checkout's events.py and this one's
(``--old``), or with one of this driver's shortcut flags off and on (``--flag``, e.g. PREDICT_STOP).

One process, the two variants one after the other (``--order``), each a whole solve of bench_dm_shots.py's setting
(M3, eps 0.02, min_area 0.01, float32, ray, point lights, shoot_tol 1e-3, ``--max-shots``): the driver's
``shadow_regions`` / ``ShadowRegions`` are swapped to the other module, its memos emptied. Prints per shot: the
shooter, CPU s of each variant and their ratio, unshot power, patches, links and DM counters of both; then
whether the leaf parallelograms and coefficients came out the same. The first variant loads the kernels from the
persistent cache, so run both orders. With ``--flag NAME`` the "old" variant runs with ``driver.NAME = False``, the
"new" one with True (this checkout's events.py in both); as the meshes may differ, the radiosity of the two is
compared at ``--points`` seeded random points per surface (max |dB| / max B, and where). Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_shots_ab.py --old <checkout> --max-shots 4 --order old,new
    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_dm_shots_ab.py --flag PREDICT_STOP --max-shots 4 --order old,new
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import wavjax as wj  # noqa: E402
import wavjax.discontinuity.driver as drv  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402
from wavjax.discontinuity import events as new  # noqa: E402
from wavjax.geometry import surface_parallelogram  # noqa: E402


def _solve(mod, scene, cfg, rows, flag=None, value=None):
    for name in ("_PLANES_CACHE", "_GROUPS_CACHE", "_PIECES_CACHE", "_CLIPPED_CACHE"):
        getattr(mod, name, {}).clear()
    drv.shadow_regions, drv.ShadowRegions = mod.shadow_regions, mod.ShadowRegions
    before = getattr(drv, flag) if flag else None
    if flag:
        setattr(drv, flag, value)
    shoot = solver_mod.Solver._shoot

    def timed(self, shooter, is_light):
        cpu = time.process_time()
        out = shoot(self, shooter, is_light)
        cpu = time.process_time() - cpu
        unshot = float(np.max(self.unshot_powers().sum(axis=0) + self.light_unshot.sum(axis=0))) / self.P_ref
        who = self.scene.point_lights[shooter].name if is_light else self.scene.surfaces[shooter].name
        c = self.c
        n_pred = getattr(getattr(self, "dm", None), "n_stop_predicted", 0)
        rows.append((who, cpu, unshot, self.h.size, c.links, c.disc_computed, c.disc_introduced, n_pred))
        return out

    solver_mod.Solver._shoot = timed
    try:
        return wj.solve(scene, cfg)
    finally:
        solver_mod.Solver._shoot = shoot
        drv.shadow_regions, drv.ShadowRegions = new.shadow_regions, new.ShadowRegions
        if flag:
            setattr(drv, flag, before)


def _compare_random(a, b, n: int):
    """Radiosity of two solutions at n seeded random points of every surface: (points, max |dB| / max B, the
    surface holding it, relative L2 of dB)."""
    rng = np.random.default_rng(0)
    Ba, Bb, owner = [], [], []
    for i, surf in enumerate(a.scene.surfaces):
        st = rng.uniform(0.005, 0.995, (n, 2))
        x = surface_parallelogram(surf)[0].point(st[:, 0], st[:, 1])
        Ba.append(a.radiosity(x, i, clamp=True))
        Bb.append(b.radiosity(x, i, clamp=True))
        owner += [i] * n
    Ba, Bb = np.concatenate(Ba), np.concatenate(Bb)
    d = np.abs(Ba - Bb).max(axis=1) if Ba.ndim == 2 else np.abs(Ba - Bb)
    top = max(float(np.abs(Ba).max()), 1e-300)
    worst = a.scene.surfaces[owner[int(np.argmax(d))]].name
    return len(d), float(d.max()) / top, worst, float(np.linalg.norm(Ba - Bb) / max(np.linalg.norm(Ba), 1e-300))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default=None, help="root of the other checkout (its wavjax/discontinuity/events.py)")
    ap.add_argument("--flag", default=None, help="a driver flag to turn off (old) and on (new) instead of --old")
    ap.add_argument("--points", type=int, default=200, help="random points per surface for the B comparison")
    ap.add_argument("--max-shots", type=int, default=4)
    ap.add_argument("--order", default="old,new")
    ap.add_argument("--jax-cache", default=None, help="persistent compilation cache folder")
    args = ap.parse_args()
    if args.jax_cache:
        from wavjax.runtime import enable_compilation_cache

        enable_compilation_cache(args.jax_cache)
    if (args.old is None) == (args.flag is None):
        ap.error("give one of --old and --flag")
    if args.flag and not isinstance(getattr(drv, args.flag, None), bool):
        ap.error(f"--flag {args.flag}: not a boolean flag of wavjax.discontinuity.driver")
    old = new
    if args.old:
        spec = importlib.util.spec_from_file_location("old_events", Path(args.old) / "wavjax/discontinuity/events.py")
        old = importlib.util.module_from_spec(spec)
        sys.modules["old_events"] = old  # dataclasses look their module up
        spec.loader.exec_module(old)
    scene = wj.load_scene(ROOT / "configs/scenes/cabin_living_point.toml")
    cfg = wj.SolverConfig(
        basis="M3", eps=0.02, min_area=0.01, visibility="ray", discontinuities=True,
        max_shots=args.max_shots, shoot_tol=1e-3,
    )  # fmt: skip
    rows, sols = {}, {}
    for tag in args.order.split(","):
        rows[tag] = []
        sols[tag] = _solve(old if tag == "old" else new, scene, cfg, rows[tag], args.flag, tag == "new")
        print(f"{tag}: {len(rows[tag])} shots, CPU s {sum(r[1] for r in rows[tag]):.1f}", flush=True)
    print("shot | shooter | old CPU s | new CPU s | new / old | unshot old, new | patches | links | DM old | DM new"
          " | predicted stops old, new")  # fmt: skip
    for i, (a, b) in enumerate(zip(rows["old"], rows["new"], strict=True)):
        print(
            f"{i + 1} | {a[0]} | {a[1]:.1f} | {b[1]:.1f} | {b[1] / a[1]:.2f} | {a[2]:.4f}, {b[2]:.4f} | "
            f"{a[3]}, {b[3]} | {a[4]}, {b[4]} | {a[5]}/{a[6]} | {b[5]}/{b[6]} | {a[7]}, {b[7]}"
        )
    pa, pb = sols["old"].patch_arrays(), sols["new"].patch_arrays()
    same = len(pa["polygons"]) == len(pb["polygons"]) and all(
        np.array_equal(pa[k], pb[k]) for k in ("origin", "u", "v", "surface_id")
    )
    print(f"leaf entries {len(pa['polygons'])}, {len(pb['polygons'])}; same leaf parallelograms: {same}")
    if same:
        print(f"max |coefficient difference| {np.abs(pa['coeffs'] - pb['coeffs']).max():.3g}")
    n, rel, where, l2 = _compare_random(sols["old"], sols["new"], args.points)
    print(f"B at {n} random points: max |dB| / max B {rel:.3g} (on {where}), relative L2 {l2:.3g}")


if __name__ == "__main__":
    main()
