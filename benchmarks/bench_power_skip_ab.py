"""Exact power onto masked supports, before/after in one process: the oracle's power checks on every unoccluded
area link and ``polygon_power.node_link_power`` padding every row to the batch's largest rule ("before", the
earlier code, kept here as ``_node_link_power_padded``) and the supports' rules made one node at a time,
against skipping the checks on links the oracle refines on a side fixed whatever they say (``Oracle.decided``,
"skip"), rows grouped by their own rule sizes ("skip+groups") and the rules of a batch's new nodes made
together (``polygon_power._node_rules``, "all": the code as it is), interleaved.

Per scene and variant: median CPU s of the solve less compilation over ``--repeat`` runs after a warm-up
solve, patches, links, visibility counts, and the largest difference of the hierarchy's B (relative to its
largest) and of the meshes between the two. Prints, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_power_skip_ab.py [--scenes fig5_area,fig5_point,figure2,cube]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's wavjax, not an installed copy

import wavjax as wj  # noqa: E402
from wavjax import oracle, polygon_power  # noqa: E402

# (scene file, eps, min_area, dtype): Figure 5's settings, and bench_dm_visibility.py's for figure2 and cube
SCENES = {
    "fig5_area": ("cube_rgb_area", 2e-3, 5e-4, "float32"),
    "fig5_point": ("cube_rgb_point", 2e-3, 5e-4, "float32"),
    "figure2": ("figure2_area", 1e-3, 2e-3, "float32"),
    "cube": ("cube_rgb_area", 1e-3, 2e-3, "float32"),
}
DECIDED = oracle.Oracle.decided
NODE_LINK_POWER = polygon_power.node_link_power
NODE_RULES = polygon_power._node_rules
VARIANTS = ("before", "skip", "skip+groups", "all")


def _check_all(self, *args, **kw):
    return None


def _one_at_a_time(h, idx, q):
    """No batch: ``node_rule`` makes each node's rule alone."""


def _node_link_power_padded(h, supports, r_idx, e_idx, U_e, e_rule, q: int, e_cut=None):
    """The earlier ``node_link_power``: every row padded to the batch's largest rule and edge count."""
    r_idx, e_idx = np.asarray(r_idx, np.int64), np.asarray(e_idx, np.int64)
    cut = np.zeros(len(r_idx), bool) if e_cut is None else np.asarray(e_cut, bool)
    L = len(r_idx)
    out = np.zeros((L, np.shape(U_e)[2]))
    if L == 0:
        return out
    rs, rw = polygon_power.rules(h, r_idx, "node", q)
    es, ew = e_rule
    re, rok = supports.gather(r_idx)
    ee, eok = supports.gather(e_idx)
    step = max(1, polygon_power.MAX_WORK // (max(rs.shape[1], re.shape[1]) * max(es.shape[1], 8)))
    for a in range(0, L, step):
        c = slice(a, a + step)
        out[c] = polygon_power.link_power(
            h.geom(r_idx[c]), re[c], rok[c], rs[c], rw[c], h.geom(e_idx[c]), ee[c], eok[c], es[c], ew[c], U_e[c], h.k,
            cut[c],
        )  # fmt: skip
    return out


def _solve(scene, cfg, variant: str):
    oracle.Oracle.decided = _check_all if variant == "before" else DECIDED
    grouped = variant in ("skip+groups", "all")
    polygon_power.node_link_power = NODE_LINK_POWER if grouped else _node_link_power_padded
    polygon_power._node_rules = NODE_RULES if variant == "all" else _one_at_a_time
    try:
        cpu0 = time.process_time()
        sol = wj.solve(scene, cfg)
        return sol, time.process_time() - cpu0 - sol.stats["compile_seconds"]
    finally:
        oracle.Oracle.decided = DECIDED
        polygon_power.node_link_power = NODE_LINK_POWER
        polygon_power._node_rules = NODE_RULES


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="fig5_area,fig5_point,figure2,cube")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--dm", default="no,yes")
    args = ap.parse_args()
    cols = "| scene | DM | variant | patches | links | queried | known | CPU s (median) | max dB / max B | same mesh |"
    print(cols)
    print("|" + "---|" * (cols.count("|") - 1))
    for name in args.scenes.split(","):
        file, eps, min_area, dtype = SCENES[name]
        scene = wj.load_scene(ROOT / f"configs/scenes/{file}.toml")
        for dm in args.dm.split(","):
            cfg = wj.SolverConfig(
                basis="M3", eps=eps, min_area=min_area, dtype=dtype, visibility="ray", discontinuities=dm == "yes"
            )
            _solve(scene, cfg, VARIANTS[-1])  # compilation
            times, sols = {v: [] for v in VARIANTS}, {}
            for _ in range(args.repeat):
                for v in VARIANTS:
                    sols[v], t = _solve(scene, cfg, v)
                    times[v].append(t)
            h0 = sols["before"].hierarchy
            for v in VARIANTS:
                h1, st = sols[v].hierarchy, sols[v].stats
                same = h0.size == h1.size and all(
                    np.array_equal(getattr(h0, f)[: h0.size], getattr(h1, f)[: h1.size]) for f in ("origin", "u", "v")
                )
                dB = np.abs(h0.B[: h0.size] - h1.B[: h1.size]).max() / np.abs(h0.B[: h0.size]).max() if same else np.nan
                vis = st.get("visibility", {})
                print(
                    f"| {name} | {dm} | {v} | {st['patches']} | {st['links']} "
                    f"| {vis.get('queried_points', '')} | {vis.get('known_points', '')} "
                    f"| {np.median(times[v]):.2f} | {dB:.2g} | {same} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
