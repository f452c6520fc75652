"""XLA compilations of a first solve: count, seconds and the functions compiled, per scene, each scene in a
fresh process with the persistent compilation cache off (what a new user and the test suite pay).

Scenes: the closed Cornell-like box of bench_galerkin.py (galerkin M3, coarse eps), Figure 2(b) (area
light, shooting M3) and Figure 2(a) with discontinuity meshing (point light, M3 + DM). Per scene: XLA
backend compilations (``jax.monitoring``'s backend-compile spans, one per compiled executable), seconds
spent in trace + lower + compile (their union), the first solve's wall time, the same solve again in the
same process (every kernel compiled: the hot path), and the functions compiled most often with their
argument shapes (``jax_log_compiles``). Prints figures, asserts nothing.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_compile.py [--scenes cornell,fig2b,dm] [--top 12] [--repeat 1]
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

BACKEND = "/jax/core/compile/backend_compile_duration"
SPANS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    BACKEND,
)


def _scene(name: str):
    import wavjax as wj
    from wavjax.scenes import figure2_area, figure2_point

    if name == "cornell":
        sys.path.insert(0, str(Path(__file__).parent))
        from bench_galerkin import closed_cornell

        cfg = wj.SolverConfig(method="galerkin", basis="M3", eps=0.1, min_area=1e-4, dtype="float32")
        return closed_cornell(), cfg
    if name == "fig2b":
        return figure2_area(), wj.SolverConfig(method="shooting", basis="M3", eps=3e-3, min_area=5e-4)
    if name == "dm":
        return figure2_point(), wj.SolverConfig(basis="M3", eps=3e-3, min_area=5e-4, discontinuities=True)
    raise ValueError(f"bench_compile: unknown scene {name!r} (cornell, fig2b, dm)")


def _union(spans) -> float:
    total, end = 0.0, -float("inf")
    for s, e in sorted(spans):
        if e > end:
            total += e - max(s, end)
            end = e
    return total


def child(name: str, top: int, repeat: int) -> dict:
    """One scene in this (fresh) process: compile events of the first solve, then the warm solve(s)."""
    import jax
    import jax.monitoring

    spans, backend = [], []
    shapes: list[tuple[str, str]] = []

    def listen(event, start, end, **kw):
        if event in SPANS:
            spans.append((start, end))
        if event == BACKEND:
            backend.append((kw.get("fun_name", "?"), end - start))

    class Shapes(logging.Handler):
        def emit(self, record):
            if record.msg.startswith("Compiling %s with global shapes"):
                avals = record.args[1]
                shapes.append((str(record.args[0]), ",".join(a.str_short(short_dtypes=True) for a in avals)))

    log = logging.getLogger("jax._src.interpreters.pxla")
    log.addHandler(Shapes())
    log.propagate = False
    log.setLevel(logging.WARNING)
    for quiet in ("jax._src.dispatch", "jax._src.compiler", "jax._src.interpreters.pxla"):
        logging.getLogger(quiet).propagate = False
    jax.config.update("jax_log_compiles", True)
    jax.monitoring.register_event_time_span_listener(listen)

    import wavjax as wj

    scene, cfg = _scene(name)
    t0 = time.perf_counter()
    sol = wj.solve(scene, cfg)
    first = time.perf_counter() - t0
    n_first, compile_s = len(backend), _union(spans)
    by_fun = collections.Counter(f for f, _ in backend)
    secs = collections.defaultdict(float)
    for f, s in backend:
        secs[f] += s
    by_shape = collections.Counter(shapes)
    warm = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        again = wj.solve(scene, cfg)
        warm.append(time.perf_counter() - t0)
    return dict(
        scene=name,
        patches=sol.stats["patches"],
        links=sol.stats.get("links", 0),
        compiles=n_first,
        compile_seconds=compile_s,
        first_seconds=first,
        warm_seconds=warm,
        warm_compiles=len(backend) - n_first,
        same_patches=sol.stats["patches"] == again.stats["patches"],
        top=sorted(((f, c, secs[f]) for f, c in by_fun.items()), key=lambda x: -x[2])[:top],
        shapes={f: sorted({s for g, s in by_shape if g == f}) for f in list(secs)},
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="cornell,fig2b,dm")
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--repeat", type=int, default=1, help="warm solves after the first (same process)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print("RESULT " + json.dumps(child(args.child, args.top, args.repeat)), flush=True)
        return
    env = dict(os.environ, WAVJAX_JAX_CACHE="off")
    print(
        f"{'scene':8s} {'patches':>7s} {'links':>7s} {'compiles':>8s} {'compile s':>9s} {'first s':>8s} {'warm s':>7s}"
    )
    results = []
    for name in args.scenes.split(","):
        cmd = [sys.executable, __file__, "--child", name, "--top", str(args.top), "--repeat", str(args.repeat)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True)
        line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
        if out.returncode or not line:
            print(f"{name}: failed (rc {out.returncode})\n{out.stderr[-3000:]}")
            continue
        r = json.loads(line[0][7:])
        results.append(r)
        warm = min(r["warm_seconds"]) if r["warm_seconds"] else float("nan")
        print(
            f"{name:8s} {r['patches']:7d} {r['links']:7d} {r['compiles']:8d} {r['compile_seconds']:9.1f} "
            f"{r['first_seconds']:8.1f} {warm:7.2f}",
            flush=True,
        )
    for r in results:
        print(f"\n{r['scene']}: compiled functions by backend-compile seconds (count, seconds, shapes)")
        for f, c, s in r["top"]:
            print(f"  {c:4d} {s:7.2f} s  {f}")
            for s in r["shapes"].get(f, [])[:8]:
                print(f"         {s[:140]}")


if __name__ == "__main__":
    main()
