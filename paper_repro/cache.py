"""Solving a method with the on-disk solve cache (runs/paper_cache/, keyed by scene, config and wavjax sources)."""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .config import ROOT, parse_method

CACHE = ROOT / "runs" / "paper_cache"  # patched by tests: read it as cache.CACHE


# -- solving ----------------------------------------------------------------------------------------------------------
@dataclass
class Run:
    """One solve of one method (or its failure)."""

    method: str
    eps: float
    min_area: float
    solution: object | None
    stats: dict = field(default_factory=dict)
    error: str | None = None  # why the solve could not be made (discontinuity meshing not available, ...)
    cached: bool = False

    @property
    def solve_seconds(self) -> float:
        """The computation time that equal-time compares: CPU seconds of the solve less JIT compilation."""
        return float(self.stats.get("solve_cpu_seconds", self.stats.get("solve_seconds", np.inf)))

    @property
    def dm_splits(self) -> int:
        return int(self.stats.get("discontinuity_splits", 0))


def _source_hash() -> str:
    from wavjax.studies.sweep import code_digest

    return code_digest()


_SOURCE_HASH: str | None = None


def _cache_key(scene, cfg) -> str:
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        _SOURCE_HASH = _source_hash()
    from wavjax.solution import scene_to_dict

    d = cfg.to_dict()
    d.pop("progress", None)
    blob = json.dumps([_SOURCE_HASH, scene_to_dict(scene), d], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def count_dm_splits(solution) -> int:
    """Nodes split along a discontinuity (children using special push-pull matrices, [HA04 3.2.4])."""
    from wavjax.hierarchy import SplitKind

    h = solution.hierarchy
    inner = np.nonzero(h.n_children[: h.size] > 0)[0]
    return int(np.sum(h.kind[h.first_child[inner]] == SplitKind.PIECE))


def solve(scene, cfg, method: str) -> Run:
    """Solve ``scene`` with ``cfg`` set to ``method``; a discontinuity-meshing solve that fails gives a Run with
    ``error`` set instead of an exception."""
    import wavjax as wj
    from wavjax.solution import Solution

    basis, dm = parse_method(method)
    cfg = cfg.replace(basis=basis, discontinuities=dm, progress=False)
    key = _cache_key(scene, cfg)
    npz = CACHE / f"{key}.npz"
    err = CACHE / f"{key}.error"
    fresh = os.environ.get("PAPER_REPRO_FRESH") == "1"
    if err.exists() and not fresh:  # a solve that failed with this very code and config: do not pay for it again
        return Run(method, cfg.eps, cfg.min_area, None, error=err.read_text().strip(), cached=True)
    if npz.exists() and not fresh:
        try:
            sol = Solution.load(CACHE / key)
            return Run(method, cfg.eps, cfg.min_area, sol, dict(sol.stats), cached=True)
        except (ValueError, KeyError, OSError):
            pass  # a stale or partial entry: solve again
    cpu0 = time.process_time()
    try:
        sol = wj.solve(scene, cfg)
    except Exception as exc:  # noqa: BLE001 - one failed discontinuity-meshing method must not end a figure
        if not dm:
            raise
        msg = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}"
        CACHE.mkdir(parents=True, exist_ok=True)
        err.write_text(f"solver failed with discontinuities: {msg}\n")
        return Run(method, cfg.eps, cfg.min_area, None, error=f"solver failed with discontinuities: {msg}")
    sol.stats.setdefault("discontinuity_splits", count_dm_splits(sol))
    # CPU time (all threads of this process) rather than wall time: the machine is shared, and other people's
    # jobs would otherwise decide the equal-time choice. Compilation is left out in proportion to its share of the
    # solve's wall time (the solver times it in wall seconds only).
    cpu = time.process_time() - cpu0
    wall = sol.stats["seconds"]
    sol.stats["cpu_seconds"] = cpu
    sol.stats["solve_cpu_seconds"] = cpu * sol.stats["solve_seconds"] / wall if wall > 0 else cpu
    CACHE.mkdir(parents=True, exist_ok=True)
    sol.save(CACHE / key)
    return Run(method, cfg.eps, cfg.min_area, sol, dict(sol.stats))
