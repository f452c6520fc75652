"""Where the leaves and the error of an area-light solve lie: umbra, penumbra or lit, with and without DM.

Exact visibility, M3, float64, min_area 1e-5, over an eps list: the floor's relative L2 error (64 x 64 points)
against ``exact_direct_radiosity``, patches, memory (hierarchy bytes, special push/pull matrices apart), and per
shadow class the floor leaves, their real area and their share of the squared error. A leaf's class comes
from the exact visible fraction of every light at 5 x 5 points of its real support: umbra where no light is
seen at any, lit where every light is wholly seen at all, penumbra otherwise. Prints figures, asserts nothing.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_dm_shadow_classes.py figure2_area 1e-4,3e-5 plain,dm
"""

from __future__ import annotations

import sys

import jax
import numpy as np
import shapely

jax.config.update("jax_enable_x64", True)

from bench_visibility import SCENES  # noqa: E402

import wavjax as wj  # noqa: E402
from wavjax.reference.exact import exact_direct_radiosity, point_polygon_form_factor, visible_form_factor  # noqa: E402
from wavjax.runtime import enable_compilation_cache  # noqa: E402

UP = np.array([0.0, 0.0, 1.0])
G5 = np.linspace(0.02, 0.98, 5)
ST = np.stack(np.meshgrid(G5, G5), -1).reshape(-1, 2)


def visible_fractions(scene, x: np.ndarray) -> np.ndarray:
    """Exact visible fraction of every light from floor points x f[N, 3]: f[N, lights]."""
    lights = [s for s in scene.surfaces if np.any(np.asarray(s.emission) > 0)]
    occ = [s.vertices for s in scene.surfaces if not np.any(np.asarray(s.emission) > 0) and s.name != "floor"]
    out = []
    for light in lights:
        ff0 = point_polygon_form_factor(x, UP, light.vertices)
        ff = visible_form_factor(x, UP, light.vertices, occ)
        out.append(np.where(ff0 > 0, ff / np.where(ff0 > 0, ff0, 1.0), 1.0))
    return np.stack(out, 1)


def classes(scene, sol) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Floor leaves, their class and their real area."""
    h = sol.hierarchy
    floor = scene.surface_index("floor")
    leaves = [int(n) for n in h.leaves() if h.surface[n] == floor and not h.empty[n]]
    X = np.concatenate([h.par(n).point(ST[:, 0], ST[:, 1]) for n in leaves])
    V = visible_fractions(scene, X).reshape(len(leaves), len(ST), -1)
    cls = []
    for i, n in enumerate(leaves):
        sup = h.support[n]
        inside = np.ones(len(ST), bool) if sup is None else shapely.intersects_xy(shapely.buffer(sup, 1e-9), *ST.T)
        v = V[i][inside] if inside.any() else V[i]
        cls.append("umbra" if np.all(v.max(1) < 1e-12) else "lit" if np.all(v.min(1) > 1 - 1e-12) else "penumbra")
    area = np.array([h.area[n] * (1.0 if h.support[n] is None else h.support[n].area) for n in leaves])
    return leaves, np.array(cls), area


def main():
    enable_compilation_cache()
    name, eps_list = sys.argv[1], [float(e) for e in sys.argv[2].split(",")]
    modes = sys.argv[3].split(",") if len(sys.argv) > 3 else ["plain", "dm"]
    scene = SCENES[name]()
    pts = ref = None
    for mode in modes:
        for eps in eps_list:
            cfg = wj.SolverConfig(
                basis="M3", eps=eps, min_area=1e-5, visibility="exact", discontinuities=mode == "dm", dtype="float64"
            )
            sol = wj.solve(scene, cfg)
            if pts is None:
                pts = sol.surface_points("floor", n=64)
                ref = exact_direct_radiosity(scene, "floor", pts)
            B = sol.radiosity(pts, "floor")
            err = np.linalg.norm(B - ref) / np.linalg.norm(ref)
            leaves, cls, area = classes(scene, sol)
            node, _ = sol.locate(pts, "floor")
            of = dict(zip(leaves, cls, strict=True))
            pcls = np.array([of.get(int(n), "?") for n in node])
            se = np.sum((B - ref) ** 2, 1)
            s, h = sol.stats, sol.hierarchy
            line = (
                f"{mode:5s} eps {eps:.0e} err {err:.3%} patches {s['patches']} KB {s['memory_bytes'] / 1024:.0f} "
                f"special KB {h.special_bytes / 1024:.0f} floor leaves {len(leaves)}"
            )
            for c in ("umbra", "penumbra", "lit"):
                m = cls == c
                line += f" | {c}: {m.sum()} leaves, {area[m].sum():.2f} m2, {se[pcls == c].sum() / se.sum():.0%} err^2"
            print(line, flush=True)


if __name__ == "__main__":
    main()
