"""The visibility backends by name: what ``SolverConfig(visibility=...)`` accepts and the solver calls.

A backend answers, for the links that have candidate occluders, the visible fraction V at each
receiver point (quadrature nodes and testing points): the kernel-weighted fraction of the emitter
seen from the point, or 0/1 for a point light. The solver computes the points and the per-link
candidate lists (shaft culling) and hands them over, so a new backend is one module that calls
``register`` (the built-in ones are registered below; their modules load on first use).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..padding import bucket, buckets, row_pieces
from .candidates import LinkCandidates

__all__ = ["VisibilityBackend", "register", "get_backend", "names"]


def _nothing(solver) -> None:
    return None


def _no_stats(solver) -> dict:
    return {}


@dataclass(frozen=True)
class VisibilityBackend:
    """name; ``queries``: False for a backend that never occludes (V = 1, no culling work);
    ``fill(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos)`` writes V[need]
    (x f[L, P, 3] receiver points; per_link a ``visibility.candidates.LinkCandidates``: per_link[li] the
    candidate triangle indices of link li into solver.tris, ``padded`` / ``union`` for many links at once;
    the built-in fills also take a list of index arrays; counts i[L]; light_pos f[3] or None for area
    emitters e_idx); ``prepare(solver)`` runs once per solve and may set state on it; ``stats(solver)`` adds
    keys to stats["visibility"].
    ``per_channel``: fill also takes ``channels=True`` and then returns one V per colour channel f[L, P, 3]
    (None where no link needs it; the rows it does not fill are V repeated); other backends return None."""

    name: str
    queries: bool
    fill: Callable | None = None
    prepare: Callable = field(default=_nothing)
    stats: Callable = field(default=_no_stats)
    description: str = ""
    per_channel: bool = False


_REGISTRY: dict[str, VisibilityBackend] = {}


def register(backend: VisibilityBackend) -> VisibilityBackend:
    if not isinstance(backend, VisibilityBackend):
        raise ValueError(f"register: expected a VisibilityBackend, got {type(backend).__name__}")
    if backend.queries and backend.fill is None:
        raise ValueError(f"visibility backend {backend.name!r} answers queries but has no fill function")
    _REGISTRY[backend.name] = backend
    return backend


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def get_backend(name: str) -> VisibilityBackend:
    """The registered backend of that name; ValueError naming the known ones otherwise."""
    b = _REGISTRY.get(name)
    if b is None:
        raise ValueError(f"visibility: must be one of {', '.join(map(repr, names()))}, got {name!r}")
    return b


# --------------------------------------------------------------------------- the built-in backends


def _ray_fill(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos) -> None:
    per_link = LinkCandidates.of(per_link)
    # links grouped by candidate count (powers of two): one link with 1000 candidates must not pad
    # every other link of the batch to 1000 (in the Cabin, batches were 1.6 % real triangle tests)
    # and each width's links in pieces of power-of-two rows (``row_pieces``): 600 links are kernel calls of
    # 512 + 64 + 32 rows, not one of 1024 (padded rows were 30 % of the office's triangle tests)
    width = buckets(counts[need], 8)
    for C in np.unique(width):
        links = need[width == C]
        at = np.cumsum([0] + row_pieces(len(links), 8))
        for a, b in zip(at[:-1].tolist(), at[1:].tolist(), strict=True):  # a few pieces per width
            _ray_width(solver, V, x, e_idx, r_idx, links[a:b], per_link, counts, int(C), light_pos)


def _ray_width(solver, V, x, e_idx, r_idx, need, per_link, counts, C: int, light_pos) -> None:
    """V[need] = visible fractions by the ray backend, the links' candidates padded to C."""
    from . import ray, unshot_weights

    h = solver.h
    P = x.shape[1]
    rsurf = h.surface[r_idx]
    Ln = bucket(len(need), 8)
    idx, tv = per_link.padded(need, C, rows=Ln)
    tris = np.where(tv[..., None], solver.tris[idx].reshape(Ln, C, 9), 0.0)
    xx = np.zeros((Ln, P, 3))
    xx[: len(need)] = x[need]
    if light_pos is None:
        st = solver._sample_st(e_idx[need])  # per node: a support with holes has its own (support_samples)
        e = e_idx[need]
        y = h.origin[e, None] + st[..., :1] * h.u[e, None] + st[..., 1:] * h.v[e, None]
        w = unshot_weights.sample_weights(solver, e, st, solver._sample_mask)
    else:
        y = np.broadcast_to(light_pos, (len(need), 1, 3))
        w = np.ones((len(need), 1))
    yy = np.zeros((Ln,) + y.shape[1:])
    yy[: len(need)] = y
    ww = np.zeros((Ln, w.shape[1]))
    ww[: len(need)] = w
    solver.c.vis_rays += len(need) * P * y.shape[1]
    nx = np.zeros((Ln, 3))
    ny = np.zeros((Ln, 3))
    if light_pos is None:  # kernel-weighted samples; a point light has one sample, nothing to weight
        nx[: len(need)] = solver.normals[rsurf[need]]
        ny[: len(need)] = solver.normals[h.surface[e_idx[need]]]
    frac = ray.link_fractions(xx, yy, ww, tris, tv, nx, ny)
    V[need] = frac[: len(need)]


def _gl_prepare(solver) -> None:
    from . import gl

    solver.gl = gl


def _gl_fill(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos) -> None:
    """One GL call per group of links sharing an occluder set (the union of their candidates):
    each call costs about 0.5 ms of fixed PyOpenGL overhead, so per-link calls would dominate."""
    per_link = LinkCandidates.of(per_link)
    h = solver.h
    P = x.shape[1]
    rsurf = h.surface[r_idx[need]]
    for r in np.unique(rsurf):  # one call per receiver surface
        links = need[rsurf == r]
        occ = solver.tris[per_link.union(links)]
        pts = x[links].reshape(-1, 3)
        if light_pos is None:
            em = np.repeat(h.geom(e_idx[links]), P, axis=0)
            nrm = np.repeat(solver.normals[h.surface[r_idx[links]]], P, axis=0)
            frac = solver.gl.area_fraction(pts, em, occ, samples=solver.cfg.samples, normals=nrm)
        else:
            frac = solver.gl.point_fraction(pts, light_pos, occ)
        V[links] = frac.reshape(len(links), P)
        solver.c.vis_rays += len(pts)


def _exact_prepare(solver) -> None:
    from . import exact

    solver.vis_state = exact.SolverState()


def _exact_fill(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos, channels: bool = False):
    from . import exact

    return exact.solver_fill(solver, V, x, e_idx, r_idx, need, per_link, counts, light_pos, channels)


def _exact_stats(solver) -> dict:
    return solver.vis_state.stats()


register(VisibilityBackend("ray", True, _ray_fill, description="JAX ray casting, stratified kernel-weighted samples"))
register(VisibilityBackend("gl", True, _gl_fill, _gl_prepare, description="OSMesa occlusion fraction"))
register(VisibilityBackend("none", False, description="no occlusion (V = 1)"))
register(
    VisibilityBackend(
        "exact",
        True,
        _exact_fill,
        _exact_prepare,
        _exact_stats,
        description="backprojection: visible part of polygonal emitters, Lambert's formula",
        per_channel=True,
    )
)
