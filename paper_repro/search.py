"""Equal computation time [HA04 section 4]: per method, the finest eps whose solve stays within the budget."""

from __future__ import annotations

import contextlib
import os

from . import cache
from .cache import Run, solve
from .config import Experiment

WORKERS = [1]  # worker processes for the methods of one scene (``python -m paper_repro --workers N``)


def equal_time(scene, cfg, method: str, eps_list, budget_s: float) -> tuple[Run, list[Run]]:
    """The run whose solve time is closest to but below ``budget_s`` over ``eps_list`` (coarse to fine), and all
    the runs tried. The search stops at the first eps over the budget; if the coarsest is already over, it is
    returned (its ``stats["over_budget"]`` is True)."""
    tried: list[Run] = []
    for eps in eps_list:
        run = solve(scene, cfg.replace(eps=float(eps)), method)
        tried.append(run)
        if run.solution is None or run.solve_seconds > budget_s:
            break
    return pick_equal_time(tried, budget_s), tried


def pick_equal_time(tried: list[Run], budget_s: float) -> Run:
    """Among runs tried from coarse to fine eps, the finest one at or below the budget (else the fastest one,
    flagged over budget). Solve time grows as eps shrinks, so this is the run closest to the budget from below;
    choosing by eps rather than by the times themselves keeps warm-up noise on small solves from deciding."""
    ok = [r for r in tried if r.solution is not None]
    if not ok:
        return tried[0]
    under = [r for r in ok if r.solve_seconds <= budget_s]
    best = min(under, key=lambda r: r.eps) if under else min(ok, key=lambda r: r.solve_seconds)
    best.stats["over_budget"] = not under
    return best


def _search(scene, cfg, m: str, eps_list, budget_s) -> tuple[Run, list[Run]]:
    if eps_list is not None:
        return equal_time(scene, cfg, m, eps_list, budget_s)
    best = solve(scene, cfg, m)
    return best, [best]


def _worker_search(cache_dir, scene, cfg, m, eps_list, budget_s) -> str:
    """One method's search in a worker process: its solves land in the solve cache, which the parent reads."""
    import wavjax

    cache.CACHE = cache_dir
    wavjax.enable_compilation_cache()
    _search(scene, cfg, m, eps_list, budget_s)
    return m


@contextlib.contextmanager
def _cached_only():
    """Read the cache even under PAPER_REPRO_FRESH: the workers have just solved afresh."""
    old = os.environ.pop("PAPER_REPRO_FRESH", None)
    try:
        yield
    finally:
        if old is not None:
            os.environ["PAPER_REPRO_FRESH"] = old


def _fan_out(scene, cfg, methods, eps_list, budget_s, workers: int) -> None:
    """Every method's search in worker processes (one search per worker at a time, spawned: a forked JAX
    runtime is not safe to reuse). Each solve is cached as soon as it is done, under its key (scene, config,
    wavjax sources), so an interrupted fan-out resumes from what the cache holds."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(methods)), mp_context=ctx) as pool:
        jobs = [pool.submit(_worker_search, cache.CACHE, scene, cfg, m, eps_list, budget_s) for m in methods]
        for j in jobs:
            j.result()


def run_methods(exp: Experiment, scene, cfg=None, workers: int | None = None) -> tuple[list[Run], list[Run]]:
    """Every method of the experiment on ``scene``: equal time when eps_list and budget_s are given, else the
    [solver] eps (or ``cfg``'s). Returns (the chosen runs, every run tried).

    workers > 1 (default ``WORKERS``): the methods' searches run in that many worker processes first, then
    the same searches here read their solves from the cache. CPU seconds (what equal time compares) are each
    worker's own, but workers sharing cores slow each other down: on a machine with fewer free cores than
    workers the equal-time choices can land on a coarser eps."""
    cfg = cfg or exp.solver
    workers = WORKERS[0] if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"paper_repro: workers must be a positive int, got {workers!r}")
    methods = list(exp.get("methods", [cfg.basis]))
    timed = "eps_list" in exp.keys
    eps_list = exp.get("eps_list") if timed else None
    budget_s = float(exp.get("budget_s")) if timed else None
    reuse = contextlib.nullcontext()
    if workers > 1 and len(methods) > 1:
        _fan_out(scene, cfg, methods, eps_list, budget_s, workers)
        reuse = _cached_only()
    chosen, tried = [], []
    with reuse:
        runs = [_search(scene, cfg, m, eps_list, budget_s) for m in methods]
    for best, all_runs in runs:
        failed = [r for r in all_runs if r.error and r is not best]
        if failed:
            best.stats["search_note"] = f"at eps {failed[0].eps:g}: {failed[0].error}"
        chosen.append(best)
        tried += all_runs
    return chosen, tried
