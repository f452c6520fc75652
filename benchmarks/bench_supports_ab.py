"""Per-node support geometry before/after in one process: another checkout's ``supports.py`` (``SupportEdges``,
the emitters' quarter masks one link at a time) and ``refine.split_nodes`` (masked nodes split one by one)
against this one's batched versions, interleaved, on the Cornell box (MGF, galerkin) and the area-light scenes
of bench_dm_ab.py (shooting, with and without discontinuity meshing).

Per scene and variant: median CPU s of the solve less compilation over ``--repeat`` runs after a warm-up round,
visibility counts, leaves, whether old and new meshes and B are the same to the bit, and a cProfile of one more
solve split into the parts that the change touches. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_supports_ab.py --old <checkout> [--scenes cornell,figure2,cube]
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
import wavjax.refine as refine_mod  # noqa: E402
import wavjax.solver as solver_mod  # noqa: E402
from wavjax.quadrature import mask_weights_boxes  # noqa: E402
from wavjax.runtime import enable_compilation_cache  # noqa: E402

FIELDS = ("origin", "u", "v", "m_q", "m_t", "moment", "B")
QUARTERS = ((0, 0.5, 0, 0.5), (0.5, 1, 0, 0.5), (0, 0.5, 0.5, 1), (0.5, 1, 0.5, 1))
# (label, function names whose cumulative time the part is): the rows overlap where one calls another
PARTS = (
    ("supports: SupportEdges._ensure", ("_ensure",)),
    ("supports: emitter quarter masks", ("fine_masks",)),
    ("regular splits (refine.split_nodes / galerkin _split)", ("split_nodes", "_split")),
    ("  of which masked-node splits", ("split_regular", "split_regular_many")),
    ("DM known sides", ("known_sides",)),
    ("DM splits (driver.splits)", ("splits",)),
    ("exact power of masked links (polygon_power.node_link_power)", ("node_link_power",)),
    ("visibility (Solver._visibility)", ("_visibility",)),
)


def _load(checkout: Path, rel: str, name: str):
    path = checkout / rel
    if not path.is_file():
        raise ValueError(f"--old: no {path}")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # relative imports resolve in this checkout's wavjax
    return mod


def _variants(checkout: Path):
    old_sup = _load(checkout, "wavjax/supports.py", "wavjax.supports_old")
    old_ref = _load(checkout, "wavjax/refine.py", "wavjax.refine_old")

    class OldSupportEdges(old_sup.SupportEdges):
        """The old per-node supports, and the old solver's emitter masks: one cached call per masked link."""

        def __init__(self, h):
            super().__init__(h)
            self._cache = {}

        def fine_masks(self, idx):
            idx = np.asarray(idx, np.int64)
            out = np.ones((len(idx), 4 * self.h.Q))
            for li in np.nonzero(~self.is_full(idx))[0]:
                out[li] = self._fine_mask_old(int(idx[li]))
            return out

        def _fine_mask_old(self, i):
            m = self._cache.get(i)
            if m is None:
                sup = self.h.support[i]
                if self.fitted([i])[0]:
                    m = np.concatenate([old_sup.fitted_weights(sup, self.h.q, box) for box in QUARTERS])
                else:
                    m = mask_weights_boxes(sup, QUARTERS, self.h.q)
                self._cache[i] = m
            return m

    new = (solver_mod.SupportEdges, refine_mod.split_nodes)
    return {"old": (OldSupportEdges, old_ref.split_nodes), "new": new}


def _use(variant):
    solver_mod.SupportEdges, refine_mod.split_nodes = variant


def _config(name, dm):
    if name == "cornell":
        scene = wj.load_scene(ROOT / "configs/scenes/cornell_box.mgf")
        return scene, wj.SolverConfig(basis="M3", eps=3e-2, min_area=1e-2, dtype="float32", method="galerkin")
    path = {"figure2": "configs/scenes/figure2_area.toml", "cube": "configs/scenes/cube_rgb_area.toml"}[name]
    cfg = wj.SolverConfig(basis="M3", eps=1e-3, min_area=2e-3, dtype="float32", discontinuities=dm, visibility="ray")
    return wj.load_scene(ROOT / path), cfg


def _parts(prof: cProfile.Profile) -> dict[str, float]:
    """Cumulative s per part: the largest entry of its names (an override and the method it calls overlap)."""
    st = pstats.Stats(prof).stats
    out = {label: max([v[3] for k, v in st.items() if k[2] in names] + [0.0]) for label, names in PARTS}
    out["total"] = max(v[3] for k, v in st.items() if k[2] == "solve" and k[0].endswith("solver.py"))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", type=Path, required=True, help="checkout whose supports.py and refine.py are 'old'")
    ap.add_argument("--scenes", default="cornell,figure2,cube")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args()
    enable_compilation_cache()
    variants = _variants(args.old)
    for name in args.scenes.split(","):
        if name not in ("cornell", "figure2", "cube"):
            raise ValueError(f"--scenes: unknown scene {name!r} (cornell, figure2, cube)")
        cases = [("galerkin", False)] if name == "cornell" else [("regular", False), ("DM", True)]
        for label, dm in cases:
            scene, cfg = _config(name, dm)
            cpu, sols = {v: [] for v in variants}, {}
            for it in range(args.repeat + 1):
                for vname, var in variants.items():
                    _use(var)
                    c0 = time.process_time()
                    sol = wj.solve(scene, cfg)
                    if it:
                        cpu[vname].append(time.process_time() - c0 - sol.stats["compile_seconds"])
                    sols[vname] = sol
            ho, hn = sols["old"].hierarchy, sols["new"].hierarchy
            same = ho.size == hn.size and all(
                np.array_equal(getattr(ho, f)[: ho.size], getattr(hn, f)[: hn.size]) for f in FIELDS
            )
            for vname in variants:
                st = sols[vname].stats
                v = st["visibility"]
                print(
                    f"| {name} {label} | {vname} | {v['points']} | {v['culled_points']} | {v.get('known_points', 0)} | "
                    f"{v['queried_points']} | {v['rays']} | {st['leaves']} | {np.median(cpu[vname]):.2f} |",
                    flush=True,
                )
            print(f"{name} {label}: old and new meshes and B {'the same to the bit' if same else 'DIFFER'}")
            if args.no_profile:
                continue
            prof = {}
            for vname, var in variants.items():
                _use(var)
                pr = cProfile.Profile()
                pr.enable()
                wj.solve(scene, cfg)
                pr.disable()
                prof[vname] = _parts(pr)
            for part in prof["old"]:
                o, n = prof["old"][part], prof["new"][part]
                print(
                    f"  {part:62s} old {o:7.2f} s ({o / prof['old']['total']:5.1%})  "
                    f"new {n:7.2f} s ({n / prof['new']['total']:5.1%})"
                )
            print(flush=True)
        _use(variants["new"])


if __name__ == "__main__":
    main()
