"""Where a closed scene's power goes, shot by shot and per receiver surface, against the independent check.

    PYTHONPATH=$PWD python experiments/occluded_energy.py [config.toml] [--vis ray|exact|gl] [--eps 3e-2]
        [--min-area 4e-3] [--basis M3] [--max-shots N] [--area-weights]

Prints each shot's escaped power and, for shots checked by the Monte Carlo reference
(wavjax.energy_occluded), the receivers whose arrived power differs most from it (with its standard error),
then the totals per surface. ``--area-weights`` restores area-weighted ray visibility samples (to compare).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import wavjax as wj
from wavjax import energy
from wavjax import solver as solver_mod
from wavjax.io.config import load_scene_config
from wavjax.visibility import unshot_weights


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/experiments/errtime_closed_room.toml")
    ap.add_argument("--vis", default="ray")
    ap.add_argument("--eps", type=float, default=3e-2)
    ap.add_argument("--min-area", type=float, default=4e-3)
    ap.add_argument("--basis", default="M3")
    ap.add_argument("--max-shots", type=int, default=100_000)
    ap.add_argument("--shoot-tol", type=float, default=1e-2)
    ap.add_argument("--area-weights", action="store_true")
    a = ap.parse_args(argv)
    scene, _, _ = load_scene_config(a.config, allowed_extra={"solver", "sweep", "experiment"})
    if a.area_weights:
        unshot_weights.sample_weights = lambda s, e, st, mask: np.stack([mask(int(i)) for i in e])
    names = [s.name for s in scene.surfaces]
    cfg = wj.SolverConfig(
        basis=a.basis, eps=a.eps, min_area=a.min_area, shoot_tol=a.shoot_tol, visibility=a.vis, max_shots=a.max_shots
    )
    solver = solver_mod.Solver(scene, cfg)
    rows = []
    shoot = solver._shoot

    def recording(shooter, is_light):
        before = energy.received_power(solver.h, solver.H_in, len(names))
        P, d = shoot(shooter, is_light)
        after = energy.received_power(solver.h, solver.H_in, len(names))
        rows.append((shooter, is_light, P.copy(), d.copy(), after - before, solver.audit.last))
        return P, d

    solver._shoot = recording
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = solver.run()
    st = sol.stats
    E = float(np.max(st["emitted_power"]))
    print(
        f"{a.config}: {a.basis} eps {a.eps:g} min_area {a.min_area:g} vis {a.vis}: {len(rows)} shots, "
        f"{st['patches']} patches, {time.perf_counter() - t0:.1f} s"
    )
    print(
        f"escaped {st['escaped_power'][0] / E:+.3%} of the emitted power; energy_error {st['energy_error'][0]:+.3%}; "
        f"check {st['energy_check']}"
    )
    per_err = np.zeros(len(names))
    for i, (sh, light, P, d, per, ref) in enumerate(rows):
        name = "point light" if light else names[sh]
        esc = (P - d)[0]
        line = f"shot {i:3d} {name:12s} P {P[0]:.4g} escaped {esc / P[0]:+.3%} of it ({esc / E:+.3%} of emitted)"
        if hasattr(ref, "per_surface"):
            diff = per[:, 0] - ref.per_surface[:, 0]
            per_err += diff
            line += f", expected escape {(P[0] - ref.expected[0]) / P[0]:+.3%}"
            print(line)
            se = np.sqrt(ref.var_surface[:, 0])
            for r in np.argsort(-np.abs(diff))[:3]:
                print(
                    f"      {names[r]:12s} arrived {per[r, 0]:.4g} expected {ref.per_surface[r, 0]:.4g} "
                    f"({diff[r] / P[0]:+.3%} of the shot, standard error {se[r] / P[0]:.2%})"
                )
        else:
            print(line + ("" if ref is None else ", exact reference"))
    print("arrived - expected per surface, over the Monte Carlo-checked shots (of the emitted power):")
    for r in np.argsort(-np.abs(per_err)):
        print(f"  {names[r]:12s} {per_err[r] / E:+.3%}")


if __name__ == "__main__":
    main()
