"""``python -m paper_repro all|NAME [NAME ...] [--config PATH] [--out DIR] [--fresh]``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

from paper_repro import SCRIPTS


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m paper_repro", description="Reproduce the figures of [HA04]")
    p.add_argument("names", nargs="+", help=f"'all' or any of: {', '.join(SCRIPTS)}")
    p.add_argument("--config", help="config file (only with a single NAME; default configs/paper/NAME.toml)")
    p.add_argument("--out", help="output folder (default figures/paper)")
    p.add_argument("--fresh", action="store_true", help="ignore the solve cache (runs/paper_cache)")
    p.add_argument("--workers", type=int, default=1, help="worker processes for the methods of a scene (default 1)")
    args = p.parse_args(argv)
    names = list(SCRIPTS) if args.names == ["all"] else args.names
    unknown = [n for n in names if n not in SCRIPTS]
    if unknown:
        p.error(f"unknown figure(s) {', '.join(unknown)}; known: {', '.join(SCRIPTS)}")
    if args.config and len(names) != 1:
        p.error("--config needs exactly one NAME")
    if args.workers < 1:
        p.error(f"--workers: must be a positive int, got {args.workers}")
    from paper_repro import search

    search.WORKERS[0] = args.workers
    if args.fresh:
        os.environ["PAPER_REPRO_FRESH"] = "1"
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import wavjax

    wavjax.enable_compilation_cache()
    t0 = time.perf_counter()
    for name in names:
        mod = importlib.import_module(f"paper_repro.{name}")
        try:
            res = mod.main(args.config, Path(args.out) if args.out else None)
        except ValueError as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        print(f"{name}: {res['seconds']:.0f} s -> {res['png']}, {res['csv']}, {res['md']}", flush=True)
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
