"""Solver settings (``SolverConfig``), validated before anything is traced."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from .basis import BASES, REGISTRY
from .visibility.backends import names as visibility_backends

__all__ = ["SolverConfig", "ConfigError", "DEFAULT_QUAD"]

# Gauss points per axis by basis: enough for the transport of each polynomial order.
DEFAULT_QUAD = {name: b.quad for name, b in REGISTRY.items()}


class ConfigError(ValueError):
    """Invalid solver setting; the message names the key."""


@dataclass(frozen=True)
class SolverConfig:
    basis: str = "M3"  # a name of wavjax.basis.REGISTRY
    eps: float = 1e-2  # oracle threshold: link error (W) relative to the scene's emitted power
    min_area: float = 1e-3  # no patch is refined below this area (scene units^2)
    discontinuities: bool = False  # discontinuity meshing [HA04 3.2]
    visibility: str = "ray"  # "ray" | "gl" | "exact" | "none" (visibility.backends)
    quad_order: int = 0  # Gauss points per axis; 0 = DEFAULT_QUAD[basis]
    samples: int = 16  # emitter samples per visibility query (ray backend)
    shoot_tol: float = 1e-3  # stop when the unshot power is below this fraction of the emitted power
    max_shots: int = 100_000
    max_patches: int = 200_000  # work budget: refinement stops here (about 1 KB per M3 patch; 7x the largest run)
    max_links: int = 10_000_000  # work budget: accepted links over the whole solve
    max_batch: int = 4096  # links per refinement batch (kernel call)
    max_vertices: int = 8  # discontinuity pieces with more vertices are not introduced
    dm_event_lines: bool = False  # DM also splits penumbrae of area lights along their EV / VE event lines
    record_links: bool = False  # keep the accepted links of every shot (for freeze)
    dtype: str = "float32"  # kernel dtype: "float32" | "float64"
    progress: bool = False  # progress bar over shots
    method: str = "shooting"  # "shooting" (HA04, links not stored) | "galerkin" (stored links, linear solve)
    clustering: bool = True  # first links between clusters (galerkin); shots skip surfaces behind cluster walls
    positivity: bool = False  # the oracle also refines links whose received light dips below zero (M2/M3 lobes)
    oracle_area: str = "scene"  # the oracle's area scale: "scene" | "reach" (what the emitter's light reaches)
    footprints: bool = False  # surfaces lose the parts closed off by objects standing on them (wavjax.footprints)

    def __post_init__(self):
        if self.basis not in BASES:
            raise ConfigError(f"basis: must be one of {sorted(BASES)}, got {self.basis!r}")
        if self.visibility not in visibility_backends():
            known = ", ".join(map(repr, visibility_backends()))
            raise ConfigError(f"visibility: must be one of {known}, got {self.visibility!r}")
        if self.method not in ("shooting", "galerkin"):
            raise ConfigError(f"method: must be 'shooting' or 'galerkin', got {self.method!r}")
        if self.oracle_area not in ("reach", "scene"):
            raise ConfigError(f"oracle_area: must be 'reach' or 'scene', got {self.oracle_area!r}")
        if self.dtype not in ("float32", "float64"):
            raise ConfigError(f"dtype: must be 'float32' or 'float64', got {self.dtype!r}")
        for key in ("eps", "min_area", "shoot_tol"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
                raise ConfigError(f"{key}: must be a positive finite number, got {val!r}")
        for key, lo in (("samples", 1), ("max_shots", 1), ("max_batch", 16), ("max_vertices", 3), ("quad_order", 0)):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < lo:
                raise ConfigError(f"{key}: must be an integer >= {lo}, got {val!r}")
        for key in ("max_patches", "max_links"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ConfigError(f"{key}: must be an integer >= 1, got {val!r}")
        if self.quad_order > 8:
            raise ConfigError(f"quad_order: at most 8 Gauss points per axis, got {self.quad_order}")
        for key in (
            "discontinuities",
            "record_links",
            "progress",
            "clustering",
            "positivity",
            "footprints",
            "dm_event_lines",
        ):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"{key}: must be true or false, got {getattr(self, key)!r}")

    @property
    def k(self) -> int:
        return BASES[self.basis]

    @property
    def q(self) -> int:
        return self.quad_order or DEFAULT_QUAD[self.basis]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "solver config") -> SolverConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(
                f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(known))}"
            )
        return cls(**d)

    def replace(self, **kw) -> SolverConfig:
        return SolverConfig.from_dict({**self.to_dict(), **kw})


def _named_keywords(init):
    """SolverConfig's dataclass __init__, with unknown or doubled keywords as a ConfigError naming them
    (the dataclass itself raises TypeError from deep inside)."""

    def __init__(self, *args, **kw):
        names = [f.name for f in fields(SolverConfig)]
        unknown = sorted(set(kw) - set(names))
        if unknown:
            raise ConfigError(
                f"SolverConfig: unknown key(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(names))}"
            )
        if len(args) > len(names):
            raise ConfigError(f"SolverConfig: {len(args)} positional values for {len(names)} keys")
        twice = sorted(set(names[: len(args)]) & set(kw))
        if twice:
            raise ConfigError(f"SolverConfig: {', '.join(map(repr, twice))} given by position and by keyword")
        init(self, *args, **kw)

    __init__.__doc__ = init.__doc__
    return __init__


SolverConfig.__init__ = _named_keywords(SolverConfig.__init__)
