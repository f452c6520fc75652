"""The independent energy check for shots with occluders: a Monte Carlo reference of stated standard error.

Where something lies between a shooter and its receivers, Lambert's formula per receiver polygon counts the
occluded parts twice (an occluder and the surface it hides both get the solid angle they share), so
``EnergyAudit`` needs another reference. This one casts rays from the shooter (float64 numpy, none of the
solver's kernels or visibility backends): from a point light uniform directions, from a surface points drawn
in proportion to its unshot radiosity |U| (Gauss points of its leaves, exact rules on masked supports) and
cosine-distributed directions, so the fraction of rays whose first hit is the front of receiver r estimates the
shot's power into r, occlusion included. Its standard error is estimated from the same rays and reported.

In a closed scene every ray hits some front face: with a uniform unshot radiosity every ray then carries the
same weight and the total is exact whatever the occluders; the per-surface split has the binomial error.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .basis import legendre_2d
from .quadrature import gauss_square, triangle_rule, triangulate

__all__ = ["MC_RAYS", "MIN_RAYS", "MAX_MC_WORK", "MCReference", "closest_hits", "shot_reference"]

MC_RAYS = 16_384  # rays per occluded shot
MIN_RAYS = 1_024  # a shot that the work budget leaves fewer rays is left unchecked
MAX_MC_WORK = 4_000_000  # rays x triangles per shot: about 0.1 s of numpy per million on a shared 2-core machine
POINT_ORDER = 4  # Gauss points per axis on each shooter leaf
_CHUNK = 2_000_000  # rays x triangles per numpy pass (bounded temporaries)


class MCReference(NamedTuple):
    """Expected power of a shot f[3], per surface f[S, 3], their variances (same shapes), the fraction of
    rays that hit a front face of a receiver, and the number of rays."""

    expected: np.ndarray
    per_surface: np.ndarray
    var: np.ndarray
    var_surface: np.ndarray
    hit_fraction: float
    rays: int


def closest_hits(o: np.ndarray, d: np.ndarray, tris: np.ndarray, t_min: float) -> tuple[np.ndarray, np.ndarray]:
    """First triangle hit by each ray o + t d (o, d f[R,3]; tris f[T,3,3]) with t > t_min: (index i[R], -1 for
    none; t f[R]). Moeller-Trumbore per component, both sides of every triangle."""
    R = len(o)
    best = np.full(R, np.inf)
    idx = np.full(R, -1, np.int64)
    if R == 0 or len(tris) == 0:
        return idx, best
    v0 = tris[:, 0]
    e1, e2 = tris[:, 1] - v0, tris[:, 2] - v0
    step = max(1, _CHUNK // len(tris))
    for a in range(0, R, step):
        oc, dc = o[a : a + step, :, None], d[a : a + step, :, None]  # f[r, 3, 1] against f[T] rows
        p = (dc[:, 1] * e2[:, 2] - dc[:, 2] * e2[:, 1], dc[:, 2] * e2[:, 0] - dc[:, 0] * e2[:, 2])
        p = p + (dc[:, 0] * e2[:, 1] - dc[:, 1] * e2[:, 0],)
        det = p[0] * e1[:, 0] + p[1] * e1[:, 1] + p[2] * e1[:, 2]
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = tuple(oc[:, c] - v0[:, c] for c in range(3))
        u = (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]) * inv
        q = (s[1] * e1[:, 2] - s[2] * e1[:, 1], s[2] * e1[:, 0] - s[0] * e1[:, 2], s[0] * e1[:, 1] - s[1] * e1[:, 0])
        v = (dc[:, 0] * q[0] + dc[:, 1] * q[1] + dc[:, 2] * q[2]) * inv
        t = (e2[:, 0] * q[0] + e2[:, 1] * q[1] + e2[:, 2] * q[2]) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > t_min)
        t = np.where(hit, t, np.inf)
        j = np.argmin(t, axis=1)
        tj = t[np.arange(len(t)), j]
        best[a : a + step] = tj
        idx[a : a + step] = np.where(np.isfinite(tj), j, -1)
    return idx, best


def _cosine_directions(n: np.ndarray, rng) -> np.ndarray:
    """Cosine-distributed unit directions about the unit normals n f[R,3]: f[R,3]."""
    R = len(n)
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    r1, r2 = rng.random(R), rng.random(R)
    r, phi = np.sqrt(r1), 2 * np.pi * r2
    z = np.sqrt(np.maximum(1.0 - r1, 0.0))
    return (r * np.cos(phi))[:, None] * t1 + (r * np.sin(phi))[:, None] * t2 + z[:, None] * n


def _shooter_points(solver, shooter: int) -> tuple[np.ndarray, np.ndarray]:
    """Points y f[N,3] on the real supports of the shooter's leaves and their unshot power weights w U(y) A
    f[N,3]: Gauss points of whole leaves, a collapsed rule on the exactly triangulated support of masked ones
    (every point inside the support: a node outside it would start its rays off the surface)."""
    h = solver.h
    nodes = np.concatenate(h.descendants_by_level(h.roots[[shooter]]))
    leaves = nodes[h.n_children[nodes] == 0]
    st, w = gauss_square(POINT_ORDER)
    masked = np.array([h.support[int(n)] is not None for n in leaves], bool)
    own = [np.repeat(leaves[~masked], len(w))]
    st_all, w_all = [np.tile(st, (int((~masked).sum()), 1))], [np.tile(w, int((~masked).sum()))]
    for n in leaves[masked]:
        p, pw = triangle_rule(triangulate(h.support[int(n)]), POINT_ORDER)
        own.append(np.full(len(pw), n))
        st_all.append(p)
        w_all.append(pw)
    own, st, w = np.concatenate(own), np.concatenate(st_all), np.concatenate(w_all)
    y = h.origin[own] + st[:, :1] * h.u[own] + st[:, 1:] * h.v[own]
    Lq = legendre_2d(h.k, st[:, 0], st[:, 1])  # f[N, n2]
    u_y = np.einsum("qa,qac->qc", Lq, h.U[own]) / np.sqrt(h.area[own])[:, None]
    return y, (w * h.area[own])[:, None] * u_y


def shot_reference(solver, shooter: int, is_light: bool, receivers, seed: int) -> MCReference | None:
    """Monte Carlo reference of one shot (see the module docstring), or None where the work budget leaves
    fewer than ``MIN_RAYS`` rays. Deterministic for a given seed."""
    scene = solver.scene
    tris, owner = solver.tris, solver.tri_owner
    n_surf = len(scene.surfaces)
    if not is_light:
        keep = owner != shooter  # a planar shooter cannot hit itself
        if solver.cfg.clustering and solver.vis.queries:  # first hits: unblocked surfaces or the walls that block
            seen, walls = solver._unblocked(shooter, blockers=True)
            seen[walls] = True
            keep &= seen[owner]
        tris, owner = tris[keep], owner[keep]
    R = min(MC_RAYS, MAX_MC_WORK // max(len(tris), 1))
    if R < MIN_RAYS:
        return None
    rng = np.random.default_rng(seed)
    if is_light:
        P = np.asarray(solver.light_unshot[shooter], np.float64)
        z = rng.uniform(-1.0, 1.0, R)
        phi = rng.uniform(0.0, 2 * np.pi, R)
        s = np.sqrt(1.0 - z * z)
        d = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
        o = np.broadcast_to(scene.point_lights[shooter].position, (R, 3))
        X = np.broadcast_to(P / R, (R, 3))  # each ray's share of the power, f[R, 3]
    else:
        y, wu = _shooter_points(solver, shooter)
        mag = np.abs(wu).sum(axis=1)
        tot = mag.sum()
        if not tot > 0:
            z3 = np.zeros(3)
            return MCReference(z3, np.zeros((n_surf, 3)), z3, np.zeros((n_surf, 3)), 1.0, 0)
        pick = rng.choice(len(y), size=R, p=mag / tot)
        n = np.broadcast_to(scene.surfaces[shooter].normal, (R, 3))
        d = _cosine_directions(n, rng)
        o = y[pick]
        X = wu[pick] * (tot / mag[pick])[:, None] / R  # importance weights: E[sum X 1[hit r]] = power into r
    scale = max(1.0, float(scene.bounding_radius))
    j, _ = closest_hits(o, d, tris, 1e-9 * scale)
    surf = np.where(j >= 0, owner[np.maximum(j, 0)], -1)
    normals = np.stack([s_.normal for s_ in scene.surfaces])
    front = (surf >= 0) & (np.einsum("rc,rc->r", d, normals[np.maximum(surf, 0)]) < 0)
    front &= np.isin(surf, np.asarray(list(receivers), np.int64))
    per = np.zeros((n_surf, 3))
    per2 = np.zeros((n_surf, 3))
    np.add.at(per, surf[front], X[front])
    np.add.at(per2, surf[front], X[front] ** 2)
    # variance of a sum of R i.i.d. terms x_i: R (E[x^2] - E[x]^2), estimated from the rays
    var_s = np.maximum(per2 - per**2 / R, 0.0) * R / max(R - 1, 1)
    Xf = np.where(front[:, None], X, 0.0)
    tot_e = Xf.sum(axis=0)
    var = np.maximum((Xf**2).sum(axis=0) - tot_e**2 / R, 0.0) * R / max(R - 1, 1)
    return MCReference(tot_e, per, var, var_s, float(front.mean()), R)
