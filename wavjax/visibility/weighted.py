"""Exact emitter-weighted visible fractions: V_w(x) = int_vis f G / int_E f G for a polynomial f over E.

The transport multiplies the unoccluded irradiance of an emitter's unshot radiosity U by V(x); with a
constant U the plain visible form-factor ratio is exact, with M2/M3 it is not: V must weigh the emitter
by U. Here the area integral int_P f G dA over a planar polygon P (G = cos_x cos_y / r^2, clamped by
clipping P to the front of x's tangent plane) is reduced to P's boundary. In P's plane, about the foot
of x (height h > 0), f(foot + rho w) = sum_d g_d(theta) rho^d, and the radial integral

    Phi(R, theta) = int_0^R rho f G drho = sum_d g_d h^d [a(theta) H_{d+2}(R/h) - (n.m) H_{d+1}(R/h)],
    H_k(T) = int_0^T u^k / (1 + u^2)^2 du,   a(theta) = n . (e1 cos theta + e2 sin theta),

is closed form (atan, log1p; a power series for T < 1/8 where the closed forms cancel). Then
int_P f G = sum over boundary pieces (counter-clockwise) of int Phi(rho(theta), theta) dtheta, which
Gauss-Legendre integrates along each piece (in sigma, see ``piece_terms``); Phi(0, .) = 0, so pieces
through the foot add 0.

f is given as monomial coefficients C[i, j] of u^i v^j in the plane frame (u, v) about the frame
origin (``legendre_monomials`` converts a node's Legendre coefficients). Numpy reference:
``weighted_integral`` (a polygon, holes allowed), ``visible_weighted_integral`` (the visible part from
``reference.exact.visible_light_region``); the jitted kernel's version is in ``exact``.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..basis import legendre

__all__ = [
    "radial_moments",
    "legendre_monomials",
    "legendre_monomials_many",
    "shift_monomials",
    "weighted_integral",
    "visible_weighted_integral",
    "GL_NODES",
    "GL_PARTS",
    "SERIES_T",
]

GL_NODES = 12  # Gauss-Legendre nodes per sub-interval of a boundary piece
GL_PARTS = 4  # equal sub-intervals in sigma per piece
SERIES_T = 0.125  # below this R/h the power series of H_k (the closed forms lose digits to cancellation)
_SERIES_TERMS = 10  # (m + 1) T^(2m) < 1e-17 relative at T = 1/8


def radial_moments(T, kmax: int, xp=np):
    """H_k(T) = int_0^T u^k / (1 + u^2)^2 du for k = 0..kmax: list of arrays shaped like T (T >= 0)."""
    T = xp.asarray(T)
    small = T < SERIES_T
    Ts = xp.where(small, T, 0.0)
    Tl = xp.where(small, 1.0, T)
    q = 1.0 + Tl * Tl
    at = xp.arctan(Tl)
    J = [at, 0.5 * xp.log1p(Tl * Tl)]  # J_k = int u^k / (1 + u^2)
    for k in range(2, kmax - 1):
        J.append(Tl ** (k - 1) / (k - 1) - J[k - 2])
    H = [0.5 * (Tl / q + at), 0.5 * Tl * Tl / q]
    for k in range(2, kmax + 1):
        H.append(J[k - 2] - H[k - 2])
    T2 = Ts * Ts
    out = []
    for k in range(kmax + 1):
        s = xp.zeros_like(Ts)
        p = Ts ** (k + 1)
        for m in range(_SERIES_TERMS):
            s = s + ((-1) ** m * (m + 1) / (k + 2 * m + 1)) * p
            p = p * T2
        out.append(xp.where(small, s, H[k]))
    return out


def _pmul(a, b):
    """Product of bivariate polynomials a f[N, ra, ca], b f[N, rb, cb] (coefficient grids, batched over N)."""
    N = a.shape[0]
    out = np.zeros((N, a.shape[1] + b.shape[1] - 1, a.shape[2] + b.shape[2] - 1))
    for i in range(a.shape[1]):  # the grid's fixed size (at most D + 1 = 5), not the batch
        for j in range(a.shape[2]):
            out[:, i : i + b.shape[1], j : j + b.shape[2]] += a[:, i, j, None, None] * b
    return out


def _fit(C, D: int):
    out = np.zeros((C.shape[0], D + 1, D + 1))
    n0, n1 = min(C.shape[1], D + 1), min(C.shape[2], D + 1)
    out[:, :n0, :n1] = C[:, :n0, :n1]
    return out


def legendre_monomials(k: int, coef, origin, u, v, c, e1, e2):
    """Monomial coefficients f[D+1, D+1] (D = 2(k-1)) of f(y) = sum_ab coef[a*k+b] L_a(s) L_b(t) / sqrt(A)
    (y = origin + s u + t v) as a polynomial in (U, V) = ((y - c).e1, (y - c).e2), the frame coordinates."""
    one = lambda a: np.asarray(a, np.float64)[None]  # noqa: E731
    return legendre_monomials_many(k, one(coef), one(origin), one(u), one(v), one(c), one(e1), one(e2))[0]


def legendre_monomials_many(k: int, coef, origin, u, v, c, e1, e2):
    """``legendre_monomials`` of N nodes at once: coef f[N, k*k], origin, u, v (the node parallelograms)
    and c, e1, e2 (their plane frames) f[N, 3] -> f[N, D+1, D+1]. Array work over N; the loops run over
    the polynomial degrees only."""
    D = 2 * (k - 1)
    coef = np.asarray(coef, np.float64).reshape(-1, k, k)
    N = len(coef)
    dot = lambda a, b: np.einsum("ni,ni->n", a, b)  # noqa: E731
    Mst = np.stack([np.stack([dot(u, e1), dot(v, e1)], -1), np.stack([dot(u, e2), dot(v, e2)], -1)], 1)
    inv = np.linalg.inv(Mst)  # f[N, 2, 2]
    d0 = np.stack([dot(origin - c, e1), dot(origin - c, e2)], -1)
    # s = s0 + s_U U + s_V V (and t), from U = d0 + Mst (s, t)
    zero = np.zeros(N)

    def affine(row):
        return np.stack(
            [np.stack([-np.einsum("ni,ni->n", row, d0), row[:, 1]], -1), np.stack([row[:, 0], zero], -1)], 1
        )

    s_aff, t_aff = affine(inv[:, 0]), affine(inv[:, 1])
    # 1D Legendre in power basis: solve on k nodes (exact for degree < k)
    xs = np.linspace(0.0, 1.0, k) if k > 1 else np.zeros(1)
    P1 = np.linalg.solve(np.vander(xs, k, increasing=True), legendre(k, xs))  # [power, a]

    def compose(aff, a):
        out = np.zeros((N, 1, 1))
        powk = np.ones((N, 1, 1))
        for p in range(k):
            out = _fit(out, D) + _fit(P1[p, a] * powk, D)
            powk = _pmul(powk, aff)
        return out

    area = np.linalg.norm(np.cross(u, v), axis=1)
    C = np.zeros((N, D + 1, D + 1))
    Ls = [compose(s_aff, a) for a in range(k)]
    Lt = [compose(t_aff, b) for b in range(k)]
    for a in range(k):
        for b in range(k):
            C += coef[:, a, b, None, None] * _fit(_pmul(Ls[a], Lt[b]), D)
    return C / np.sqrt(area)[:, None, None]


def shift_monomials(C, fu, fv, xp=np):
    """Coefficients about (fu, fv): f(fu + U, fv + V) = sum B[i, j] U^i V^j (C f[D+1, D+1] static size;
    fu, fv arrays, the result a nested list B[i][j] of arrays)."""
    from math import comb

    D = C.shape[0] - 1 if hasattr(C, "shape") else len(C) - 1
    pu = [xp.ones_like(fu)]
    pv = [xp.ones_like(fv)]
    for _ in range(D):
        pu.append(pu[-1] * fu)
        pv.append(pv[-1] * fv)
    B = [[xp.zeros_like(fu) for _ in range(D + 1)] for _ in range(D + 1)]
    for i in range(D + 1):
        for j in range(D + 1 - i):
            c = C[..., i, j] if hasattr(C, "shape") else C[i][j]
            for a in range(i + 1):
                for b in range(j + 1):
                    B[a][b] = B[a][b] + comb(i, a) * comb(j, b) * c * pu[i - a] * pv[j - b]
    return B


def _gauss(n: int):
    return np.polynomial.legendre.leggauss(n)


def piece_terms(P0, P1, h, Nt, nm, B, xp=np, nodes: int = GL_NODES, parts: int = GL_PARTS):
    """int Phi(rho(theta), theta) dtheta along straight pieces P0 -> P1 (foot-relative, component tuples of
    arrays broadcasting together): arrays. Nt = (n.e1, n.e2), nm = n.m; B from ``shift_monomials``.

    Parametrised by sigma, s = d sinh(sigma) along the piece's line from the foot's perpendicular at
    distance d: rho = d cosh(sigma), dtheta = dsigma / cosh(sigma), and the integrand is analytic in the
    strip |Im sigma| < pi/2 whatever d is (in theta its poles near +-pi/2 close in as d -> 0), so
    Gauss-Legendre on ``parts`` equal sub-intervals converges geometrically; the sigma range grows only
    like log(length / d). A piece on a line through the foot adds 0 (Phi(0, .) = 0)."""
    D = len(B) - 1
    Dx, Dy = P1[0] - P0[0], P1[1] - P0[1]
    L2 = Dx * Dx + Dy * Dy
    Ls = xp.sqrt(xp.where(L2 > 0, L2, 1.0))
    tx, ty = Dx / Ls, Dy / Ls
    dsg = P0[0] * ty - P0[1] * tx  # signed distance of the line: cross(P0, t)
    s0 = P0[0] * tx + P0[1] * ty
    s1 = s0 + Ls
    ad = xp.abs(dsg)
    live = (L2 > 0) & (ad > 1e-15 * (Ls + xp.abs(s0) + xp.abs(s1)))
    ads = xp.where(live, ad, 1.0)
    nx, ny = P0[0] - s0 * tx, P0[1] - s0 * ty  # the foot's perpendicular on the line
    nx, ny = nx / ads, ny / ads
    sg0, sg1 = xp.arcsinh(s0 / ads), xp.arcsinh(s1 / ads)
    orient = xp.where(nx * ty - ny * tx > 0, 1.0, -1.0)  # dtheta / dsigma sign
    xi, wi = _gauss(nodes)
    hs = xp.where(h > 0, h, 1.0)
    total = xp.zeros_like(sg0)
    width = (sg1 - sg0) / parts
    for part in range(parts):
        for xj, wj in zip(xi, wi, strict=True):
            sg = sg0 + width * (part + 0.5 * (xj + 1.0))
            ch = xp.cosh(sg)
            th = xp.tanh(sg)
            cw, sw = nx / ch + th * tx, ny / ch + th * ty
            rho = ads * ch
            Hk = radial_moments(rho / hs, D + 2, xp)
            a = Nt[0] * cw + Nt[1] * sw
            cpow = [xp.ones_like(cw)]
            spow = [xp.ones_like(sw)]
            for _ in range(D):
                cpow.append(cpow[-1] * cw)
                spow.append(spow[-1] * sw)
            phi = xp.zeros_like(sg)
            hd = xp.ones_like(hs)
            for d in range(D + 1):
                g = sum(B[i][d - i] * cpow[i] * spow[d - i] for i in range(d + 1))
                phi = phi + g * hd * (a * Hk[d + 2] - nm * Hk[d + 1])
                hd = hd * hs
            total = total + wj * phi / ch
    return xp.where(live, orient * 0.5 * width * total, 0.0)


def _frame(polygon):
    poly = np.asarray(polygon, np.float64)
    nn = sum(np.cross(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly)))
    m = nn / np.linalg.norm(nn)
    from ..scene import plane_frame

    e1, e2 = plane_frame(m)
    c = poly.mean(axis=0)
    return c, e1, e2, m


def _clip_front(geom, x, n, c, e1, e2):
    """The part of a plane region (shapely, frame coordinates) strictly in front of x's tangent plane."""
    if geom.is_empty:
        return geom
    Nt = np.array([n @ e1, n @ e2])
    off = n @ (x - c)
    if np.linalg.norm(Nt) == 0.0:  # tangent plane parallel to the emitter's: all or nothing
        return geom if -off > 0 else shapely.Polygon()
    # half-plane Nt . p > off, as a big polygon around the region
    b = geom.bounds
    R = 4.0 * (abs(b[0]) + abs(b[1]) + abs(b[2]) + abs(b[3]) + abs(off) / np.linalg.norm(Nt) + 1.0)
    t = np.array([-Nt[1], Nt[0]]) / np.linalg.norm(Nt)
    p0 = Nt * off / (Nt @ Nt)
    nu = Nt / np.linalg.norm(Nt)
    half = shapely.Polygon([p0 - R * t, p0 + R * t, p0 + R * t + R * nu, p0 - R * t + R * nu])
    return geom.intersection(half)


def _rings(geom):
    out = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        poly = shapely.geometry.polygon.orient(poly, sign=1.0)
        out.append(np.asarray(poly.exterior.coords)[:-1])
        out += [np.asarray(r.coords)[:-1] for r in poly.interiors]  # clockwise: subtracts
    return out


def _region_integral(x, n, geom, C, frame) -> float:
    c, e1, e2, m = frame
    h = float(m @ (x - c))
    if h <= 0:
        return 0.0
    geom = _clip_front(geom, x, n, c, e1, e2)
    foot = np.array([(x - c) @ e1, (x - c) @ e2])
    B = shift_monomials(np.asarray(C, np.float64), np.array(foot[0]), np.array(foot[1]))
    Nt = (float(n @ e1), float(n @ e2))
    total = 0.0
    for ring in _rings(geom):
        A = ring - foot
        Bq = np.roll(A, -1, axis=0)
        total += float(np.sum(piece_terms((A[:, 0], A[:, 1]), (Bq[:, 0], Bq[:, 1]), h, Nt, float(n @ m), B)))
    return total


def weighted_integral(x, n, polygon, C) -> float:
    """int over the planar polygon f[k, 3] (front: counter-clockwise side) of f(y) cos_x cos_y / r^2 dA,
    f given by monomials C in the frame (c = vertex mean, ``scene.plane_frame`` of the normal)."""
    frame = _frame(polygon)
    c, e1, e2, _ = frame
    poly2 = np.stack([(polygon - c) @ e1, (polygon - c) @ e2], axis=1)
    return _region_integral(np.asarray(x, np.float64), np.asarray(n, np.float64), shapely.Polygon(poly2), C, frame)


def visible_weighted_integral(x, n, polygon, occluders, C) -> float:
    """The same over the part of the polygon visible from x through occluders (list of f[k, 3] polygons)."""
    from ..reference import exact as ref

    frame = _frame(polygon)
    c, e1, e2, _ = frame
    x = np.asarray(x, np.float64)
    geom = shapely.Polygon()
    for ext, holes in ref.visible_light_region(x, polygon, occluders):
        to2 = lambda p: np.stack([(p - c) @ e1, (p - c) @ e2], axis=1)  # noqa: E731
        geom = geom.union(shapely.Polygon(to2(ext), [to2(hh) for hh in holes]))
    return _region_integral(x, np.asarray(n, np.float64), geom, C, frame)
