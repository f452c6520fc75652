"""An energy check independent of the solver's bookkeeping.

The bookkeeping identity (``stats["balance_residual"]``: emitted = absorbed + unshot + escaped) holds by
construction, because ``escaped`` is what a shot did not deliver; it cannot detect created or lost power.
This module checks the transport itself, per shot:

- arrived: the power that reached the receivers, the integral of the received irradiance over every
  receiver, from the irradiance coefficients each node received and the nodes' exact support moments;
- expected: what the shooter sends into the solid angle the receivers cover, computed here from the
  geometry alone (float64 numpy, none of the kernels' code): for a point light I times the solid angle of
  each receiver polygon, for a surface the integral over the shooter of its unshot radiosity times the
  exact point-to-polygon form factor (Lambert's contour formula) to each receiver polygon, clipped by the
  shooter's plane. Exact when nothing lies between the shooter and its receivers (or visibility is off);
  shots with occluders get a Monte Carlo reference by ray casting (``energy_occluded``; its standard error
  is reported as ``energy_check["mc_stderr"]``). In a closed scene the form factors from each point sum to one.

``energy_error`` (per channel, relative to the emitted power) = (arrived - expected) / emitted over the
checked shots; a warning is raised above ``ENERGY_TOL``, and a closed scene whose bookkeeping lets more
than ``ESCAPE_TOL`` of the emitted power escape warns too.
"""

from __future__ import annotations

import warnings

import numpy as np

from . import energy_occluded, power_kernel
from .basis import legendre_2d
from .quadrature import gauss_square, mask_weights

__all__ = [
    "ENERGY_TOL",
    "ESCAPE_TOL",
    "EnergyWarning",
    "EnergyAudit",
    "polygon_solid_angle",
    "lambert_form_factor",
    "clip_polygon",
    "received_power",
    "point_link_power",
    "area_link_power",
    "nearest_st",
    "lambert_edges",
]

ENERGY_TOL = 1e-2  # |arrived - expected| / emitted above which a solve warns
ESCAPE_TOL = 1e-3  # |escaped| / emitted above which a closed scene warns
CLOSED_TOL = 1e-6  # a shot whose receivers' form factors sum to 1 within this is a shot inside a closed scene
REFERENCE_ORDER = 4  # Gauss points per axis on each shooter leaf for the expected power
MAX_REFERENCE_WORK = 20_000_000  # nodes x polygon edges per shot; beyond it the shot is left unchecked


class EnergyWarning(UserWarning):
    """The independent energy check found created or lost power."""


# -- geometry ---------------------------------------------------------------------------------------------------
def polygon_solid_angle(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Solid angle of the planar polygon poly f[V,3] (or f[N,V,3]) seen from points p f[N,3]: f[N] (>= 0).

    A fan of signed triangles (Van Oosterom & Strackee): exact for any simple polygon, convex or not.
    """
    p = np.asarray(p, np.float64)
    poly = np.broadcast_to(np.asarray(poly, np.float64), (len(p),) + np.shape(poly)[-2:])
    r = poly - p[:, None, :]
    a = r[:, :1]
    b, c = r[:, 1:-1], r[:, 2:]
    na, nb, nc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = np.einsum("nvc,nvc->nv", np.broadcast_to(a, b.shape), np.cross(b, c))
    den = na * nb * nc + np.einsum("nvc,nvc->nv", np.broadcast_to(a, b.shape), b) * nc
    den = den + np.einsum("nvc,nvc->nv", np.broadcast_to(a, c.shape), c) * nb + np.einsum("nvc,nvc->nv", b, c) * na
    return np.abs(np.sum(2.0 * np.arctan2(num, den), axis=1))


def lambert_form_factor(y: np.ndarray, n: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Form factor from the differential area at y f[N,3] with normal n f[3] to the polygon poly f[V,3]: f[N].

    Lambert's contour formula, F = -1/(2 pi) sum_i theta_i (r_i x r_i+1).n / |r_i x r_i+1|, valid for a
    polygon entirely in front of y's tangent plane (clip it first, ``clip_polygon``) whose front faces y.
    """
    r = np.asarray(poly, np.float64)[None] - np.asarray(y, np.float64)[:, None, :]  # f[N, V, 3]
    a, b = r, np.roll(r, -1, axis=1)
    k = np.cross(a, b)
    kn = np.linalg.norm(k, axis=-1)
    theta = np.arctan2(kn, np.einsum("nvc,nvc->nv", a, b))
    good = kn > 1e-300
    g = np.where(good, (k @ np.asarray(n, np.float64)) / np.where(good, kn, 1.0), 0.0)
    return np.abs(-np.sum(theta * g, axis=1) / (2.0 * np.pi))


def clip_polygon(poly: np.ndarray, c: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The part of the convex or simple polygon poly f[V,3] on the side (x - c).n >= 0 (Sutherland-Hodgman)."""
    poly = np.asarray(poly, np.float64)
    d = (poly - c) @ n
    out = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if d[i] >= 0:
            out.append(poly[i])
        if (d[i] >= 0) != (d[j] >= 0):
            out.append(poly[i] + (poly[j] - poly[i]) * (d[i] / (d[i] - d[j])))
    return np.array(out).reshape(-1, 3)


# -- what the solution holds ------------------------------------------------------------------------------------
def received_power(h, H_in: np.ndarray, n_surfaces: int) -> np.ndarray:
    """Power received by each surface, from the irradiance coefficients every node received and the nodes'
    exact support moments (no push-pull needed: the integral over a node's support is additive): f[S, 3]."""
    idx = np.arange(h.size)
    out = np.zeros((n_surfaces, 3))
    if h.size:
        if len(H_in) < h.size:  # nodes made after the last delivery received nothing
            H_in = np.concatenate([H_in, np.zeros((h.size - len(H_in),) + H_in.shape[1:])])
        np.add.at(out, h.surface[idx], h.power(idx, H_in[: h.size]))
    return out


# -- exact link powers (for the oracle's power check) ----------------------------------------------------------
def point_link_power(light: np.ndarray, I: np.ndarray, geom: np.ndarray) -> np.ndarray:
    """Power a point light (position light f[3], intensity I f[3]) sends into each parallelogram
    geom f[L,3,3] (origin, u, v) from its front side: f[L, 3]."""
    o, u, v = geom[:, 0], geom[:, 1], geom[:, 2]
    poly = np.stack([o, o + u, o + u + v, o + v], axis=1)
    front = np.einsum("lc,lc->l", light[None] - o, np.cross(u, v)) > 0
    om = polygon_solid_angle(np.broadcast_to(light, o.shape), poly)
    return np.where(front, om, 0.0)[:, None] * np.asarray(I)[None]


def lambert_edges(x, a, b, n):
    """Form factor from points x f[L,N,3] with normals n f[L,3] to the polygons bounded by the directed edges
    a -> b f[L,E,3] (zero-length edges add nothing; holes and several rings are edges too): f[L,N].

    Written per component on f[L, N] arrays (a stacked length-3 axis is several times slower in numpy)."""
    F = 0.0
    for j in range(a.shape[1]):
        ra = [a[:, j, None, c] - x[..., c] for c in range(3)]
        rb = [b[:, j, None, c] - x[..., c] for c in range(3)]
        k = (ra[1] * rb[2] - ra[2] * rb[1], ra[2] * rb[0] - ra[0] * rb[2], ra[0] * rb[1] - ra[1] * rb[0])
        kn = np.sqrt(k[0] * k[0] + k[1] * k[1] + k[2] * k[2])
        theta = np.arctan2(kn, ra[0] * rb[0] + ra[1] * rb[1] + ra[2] * rb[2])
        kdn = k[0] * n[:, 0, None] + k[1] * n[:, 1, None] + k[2] * n[:, 2, None]
        F = F + theta * np.where(kn > 1e-300, kdn / np.where(kn > 1e-300, kn, 1.0), 0.0)
    return np.abs(F) / (2 * np.pi)


def _lambert_rows(x, corners, n):
    """Form factor from points x f[L,N,3] with normals n f[L,3] to polygons corners f[L,V,3]: f[L,N]."""
    return lambert_edges(x, corners, np.roll(corners, -1, axis=1), n)


def nearest_st(x, o, u, v):
    """(s, t) of the point of each parallelogram (o, u, v f[L,3]) nearest to x f[L,N,3], clamped: f[L,N,2]."""
    d = x - o[:, None]
    uu, uv, vv = (np.einsum("lc,lc->l", a, b)[:, None] for a, b in ((u, u), (u, v), (v, v)))
    du, dv = np.einsum("lnc,lc->ln", d, u), np.einsum("lnc,lc->ln", d, v)
    det = uu * vv - uv * uv
    return np.clip(np.stack([(vv * du - uv * dv) / det, (uu * dv - uv * du) / det], axis=-1), 0.0, 1.0)


def _u_at(st, U, U_kids, k, size):
    """Unshot radiosity at emitter points st f[L,N,2] from the node's coefficients U f[L,n2,3], or from its
    four regular children's U_kids f[L,4,n2,3] (the distribution the node's own U averages): f[L,N,3]."""
    L, N = st.shape[:2]
    if U_kids is None:
        Ls = legendre_2d(k, st[..., 0].ravel(), st[..., 1].ravel()).reshape(L, N, k * k)
        return np.einsum("lna,lac->lnc", Ls, U) / size[:, None, None]
    quad = (st[..., 0] >= 0.5).astype(np.int64) + 2 * (st[..., 1] >= 0.5)
    loc = np.clip(2.0 * st - np.stack([quad % 2, quad // 2], axis=-1) * 1.0, 0.0, 1.0)
    Ls = legendre_2d(k, loc[..., 0].ravel(), loc[..., 1].ravel()).reshape(L, N, k * k)
    Uq = np.take_along_axis(U_kids, quad[:, :, None, None], axis=1)  # f[L, N, n2, 3]
    return np.einsum("lna,lnac->lnc", Ls, Uq) / (0.5 * size[:, None, None])


def area_link_power(r_geom, e_geom, U_e, m_fine, k: int, st_f, w_f, U_kids=None) -> np.ndarray:
    """Power an emitter patch with unshot coefficients U_e f[L,n2,3] sends into each receiver parallelogram,
    unoccluded: f[L, 3], NaN where Lambert's formula does not apply directly (the receiver is not entirely
    in front of the emitter's plane, or the emitter not entirely in front of the receiver's plane).

    The emitter integral uses its fine nodes st_f (weights w_f, masks m_fine f[L,F]); the integrand,
    U(y) F(y -> receiver), is bounded (F <= 1) even for patches that touch. With U_kids (f[L,4,n2,3], the
    regular children's coefficients) U is the finer distribution that the node's own U averages: hierarchical
    transport from a coarse emitter is not conservative, and the difference says where to split it.
    """
    return power_kernel.link_power(r_geom, e_geom, U_e, m_fine, k, st_f, w_f, U_kids)


def _area_link_power_numpy(r_geom, e_geom, U_e, m_fine, k: int, st_f, w_f, U_kids=None) -> np.ndarray:
    """``area_link_power`` in numpy on the host: the kernels' reference (and their fallback without x64)."""
    L = len(r_geom)
    if L == 0:
        return np.zeros((0, 3))
    ro, ru, rv = (np.asarray(r_geom[:, i], np.float64) for i in range(3))
    eo, eu, ev = (np.asarray(e_geom[:, i], np.float64) for i in range(3))
    rn, en = np.cross(ru, rv), np.cross(eu, ev)
    A_e = np.linalg.norm(en, axis=1)
    rn = rn / np.linalg.norm(rn, axis=1, keepdims=True)
    en = en / A_e[:, None]
    rc = np.stack([ro, ro + ru, ro + ru + rv, ro + rv], axis=1)  # f[L, 4, 3]
    ec = np.stack([eo, eo + eu, eo + eu + ev, eo + ev], axis=1)
    size = np.sqrt(A_e)[:, None]
    r_front = np.all(np.einsum("lvc,lc->lv", rc - eo[:, None], en) >= -1e-9 * size, axis=1)
    e_front = np.all(np.einsum("lvc,lc->lv", ec - ro[:, None], rn) >= -1e-9 * size, axis=1)
    A_r = np.linalg.norm(np.cross(ru, rv), axis=1)
    pts = lambda o, u, v: o[:, None] + st_f[None, :, 0, None] * u[:, None] + st_f[None, :, 1, None] * v[:, None]  # noqa: E731
    y = pts(eo, eu, ev)  # f[L, F, 3]
    u_y = _u_at(np.broadcast_to(st_f, (L,) + st_f.shape), U_e, U_kids, k, size[:, 0])  # unshot radiosity
    # integrate over the smaller patch, where the integrand is smooth: over the emitter U(y) F(y -> r) ...
    F = _lambert_rows(y, rc, en)
    F = np.where(np.einsum("lfc,lc->lf", y - ro[:, None], rn) > 0, F, 0.0)  # a node in r's plane sends nothing
    P = np.einsum("f,lf,lf,lfc->lc", w_f, m_fine, F, u_y) * A_e[:, None]
    # ... or over the receiver: U(y*) F(x -> e) + int_e (U - U(y*)) G, y* the emitter point nearest to x
    big = (A_e > A_r) & np.all(m_fine >= 1.0, axis=1)
    if big.any():
        b = np.nonzero(big)[0]
        x = pts(ro[b], ru[b], rv[b])
        Fx = _lambert_rows(x, ec[b], rn[b])
        Fx = np.where(np.einsum("lfc,lc->lf", x - eo[b][:, None], en[b]) > 0, Fx, 0.0)
        sn = nearest_st(x, eo[b], eu[b], ev[b])
        u_s = _u_at(sn, U_e[b], None if U_kids is None else U_kids[b], k, size[b, 0])  # U(y*) f[L, X, 3]
        dxy = y[b][:, None, :, :] - x[:, :, None, :]  # f[L, X, Y, 3]
        r2 = np.einsum("lxyc,lxyc->lxy", dxy, dxy)
        cx = np.maximum(np.einsum("lxyc,lc->lxy", dxy, rn[b]), 0.0)
        cy = np.maximum(-np.einsum("lxyc,lc->lxy", dxy, en[b]), 0.0)
        G = np.where(r2 > 0, cx * cy / (np.pi * np.where(r2 > 0, r2, 1.0) ** 2), 0.0)
        du = u_y[b][:, :, None, :] - u_s[:, None, :, :]  # U(y) - U(y*) f[L, Y, X, 3]
        rem = np.einsum("y,lxy,lyxc->lxc", w_f, G, du) * A_e[b, None, None]
        P[b] = np.einsum("x,lxc->lc", w_f, Fx[..., None] * u_s + rem) * A_r[b, None]
    return np.where((r_front & e_front)[:, None], P, np.nan)


# -- per-shot audit ---------------------------------------------------------------------------------------------
class EnergyAudit:
    """Per-shot arrived and expected power; see the module docstring."""

    def __init__(self, emitted: np.ndarray):
        self.emitted = np.asarray(emitted, np.float64)
        self.shot = np.zeros(3)  # power shot, all shots
        self.shot_checked = np.zeros(3)
        self.arrived_checked = np.zeros(3)  # arrived power of the checked shots, from the links' coefficients
        self.arrived_unchecked = np.zeros(3)
        self.expected = np.zeros(3)
        self.checked = 0
        self.unchecked = 0
        self.closed_shots = 0  # checked shots whose receivers cover the shooter's whole hemisphere (sphere)
        self.mc_checked = 0  # occluded shots checked against the Monte Carlo reference (energy_occluded)
        self.mc_var = np.zeros(3)  # the variance of their expected power
        self.mc_rays = 0
        self.last = None  # the last shot's reference (exact tuple or energy_occluded.MCReference)

    def reference(self, solver, shooter: int, is_light: bool, receivers) -> tuple[np.ndarray, float] | None:
        """Expected power of this shot f[3] and the fraction of its power the receivers cover, or None
        where none exists (too much work). Shots with occluders between the shooter and a receiver get the
        Monte Carlo reference of ``energy_occluded`` (an ``MCReference``)."""
        self.last = None
        scene = solver.scene
        if solver.cfg.visibility != "none" and _occluded(solver, shooter, is_light, receivers):
            self.last = energy_occluded.shot_reference(
                solver, shooter, is_light, receivers, seed=self.checked + self.unchecked
            )
            return self.last
        polys = [scene.surfaces[r].vertices for r in receivers]
        if is_light:
            light = scene.point_lights[shooter]
            P = solver.light_unshot[shooter]
            om = sum(
                float(polygon_solid_angle(light.position[None], p)[0])
                for p, r in zip(polys, receivers, strict=True)
                if (light.position - scene.surfaces[r].vertices[0]) @ scene.surfaces[r].normal > 0
            )
            frac = om / (4 * np.pi)
            self.last = (P * frac, frac)
            return self.last
        h = solver.h
        surf = scene.surfaces[shooter]
        nodes = np.concatenate(h.descendants_by_level(h.roots[[shooter]]))
        leaves = nodes[h.n_children[nodes] == 0]
        if len(leaves) * REFERENCE_ORDER**2 * sum(len(p) for p in polys) > MAX_REFERENCE_WORK:
            return None
        st, w = gauss_square(REFERENCE_ORDER)
        m = np.ones((len(leaves), len(st)))
        for i in np.nonzero([h.support[int(n)] is not None for n in leaves])[0]:
            m[i] = mask_weights(h.support[int(leaves[i])], (0.0, 1.0, 0.0, 1.0), REFERENCE_ORDER)
        y = h.origin[leaves, None] + st[None, :, 0, None] * h.u[leaves, None] + st[None, :, 1, None] * h.v[leaves, None]
        y = y.reshape(-1, 3)
        Lq = legendre_2d(h.k, st[:, 0], st[:, 1])
        u_y = np.einsum("qa,nac->nqc", Lq, h.U[leaves]) / np.sqrt(h.area[leaves])[:, None, None]
        wA = (w[None] * m * h.area[leaves][:, None]).reshape(-1)
        Fsum = np.zeros(len(y))
        c, n = surf.vertices[0], surf.normal
        for p, r in zip(polys, receivers, strict=True):
            clipped = clip_polygon(p, c, n)
            if len(clipped) < 3:
                continue
            rs = scene.surfaces[r]
            front = (y - rs.vertices[0]) @ rs.normal > 0
            Fsum += np.where(front, lambert_form_factor(y, n, clipped), 0.0)
        wu = wA[:, None] * u_y.reshape(-1, 3)
        tot = wu.sum(axis=0)
        # the shot's power times the U-weighted mean form factor sum: a closed scene gives exactly P_shot
        P_shot = h.power(leaves, h.U).sum(axis=0)
        ratio = np.where(np.abs(tot) > 0, (wu * Fsum[:, None]).sum(axis=0) / np.where(np.abs(tot) > 0, tot, 1.0), 0.0)
        frac = float(np.sum(wA * Fsum) / max(np.sum(wA), 1e-300))
        self.last = (P_shot * ratio, frac)
        return self.last

    def add(self, P_shot, arrived, ref) -> None:
        self.shot += P_shot
        if ref is None:
            self.unchecked += 1
            self.arrived_unchecked += arrived
            return
        if isinstance(ref, energy_occluded.MCReference):
            self.mc_checked += 1
            self.mc_var += ref.var
            self.mc_rays += ref.rays
            expected, frac = ref.expected, ref.hit_fraction
        else:
            expected, frac = ref
        self.checked += 1
        self.shot_checked += P_shot
        self.arrived_checked += arrived
        self.expected += expected
        self.closed_shots += int(frac >= 1.0 - CLOSED_TOL)

    def stats(self, arrived_stored: np.ndarray, escaped: np.ndarray) -> dict:
        """The energy stats; warns (EnergyWarning) above ENERGY_TOL, or a closed scene above ESCAPE_TOL."""
        em = np.where(self.emitted > 0, self.emitted, 1.0)
        # arrived from the coefficients stored on the nodes, less what the unchecked shots brought
        arrived = arrived_stored - self.arrived_unchecked
        err = (arrived - self.expected) / em
        closed = self.checked > 0 and self.unchecked == 0 and self.closed_shots == self.checked
        out = {
            "energy_error": err.tolist(),
            "energy_checked": float(np.max(self.shot_checked / np.where(self.shot > 0, self.shot, 1.0))),
            "energy_check": {
                "arrived": arrived.tolist(),
                "expected": self.expected.tolist(),
                "checked_shots": self.checked,
                "unchecked_shots": self.unchecked,
                "closed": bool(closed),
                "stored_vs_links": ((arrived_stored - self.arrived_checked - self.arrived_unchecked) / em).tolist(),
                "mc_checked_shots": self.mc_checked,
                "mc_rays": self.mc_rays,
                "mc_stderr": (np.sqrt(self.mc_var) / em).tolist(),
            },
        }
        worst = float(np.max(np.abs(err)))
        if worst > ENERGY_TOL:
            warnings.warn(
                f"energy check: the receivers got {worst:.2%} of the emitted power more or less than the "
                f"shooters sent them (arrived {np.round(arrived, 6).tolist()} W, expected "
                f"{np.round(self.expected, 6).tolist()} W, Monte Carlo standard error "
                f"{float(np.max(np.sqrt(self.mc_var) / em)):.1e} of the emitted power); "
                "refine (smaller eps or min_area)",
                EnergyWarning,
                stacklevel=5,
            )
        esc = float(np.max(np.abs(np.asarray(escaped) / em)))
        if closed and esc > ESCAPE_TOL:
            warnings.warn(
                f"energy check: in this closed scene {esc:.2%} of the emitted power escaped the bookkeeping "
                f"(escaped {np.round(escaped, 6).tolist()} W)",
                EnergyWarning,
                stacklevel=5,
            )
        return out


def _occluded(solver, shooter: int, is_light: bool, receivers) -> bool:
    scene = solver.scene
    for r in receivers:
        rv = scene.surfaces[r].vertices
        if is_light:
            p = scene.point_lights[shooter].position[None]
            cand = solver._pair_candidates(("light", shooter, int(r)), p, rv, [r])
        else:
            cand = solver._pair_candidates((shooter, int(r)), scene.surfaces[shooter].vertices, rv, [shooter, r])
        if len(cand):
            return True
    return False
