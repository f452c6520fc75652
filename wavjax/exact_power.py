"""Exact power for unoccluded area links between whole parallelograms.

The area kernel integrates the received irradiance by the receiver's q x q Gauss rule; where the emitter is
adjacent to the receiver (the walls of a closed room) that irradiance has a logarithmic edge, so the
constant coefficient, hence the power the link delivers, comes out 0.2-1 % low and the rest is booked as
escaped. For a link that nothing occludes (every quadrature node sees the whole emitter) between a whole
emitter parallelogram and a whole receiver parallelogram, the power is known exactly
(``energy.area_link_power``: Lambert's point-to-polygon form factor integrated over the emitter, or over the
receiver with the singular part subtracted), linear in the emitter's coefficients; the link's constant
coefficient is set to deliver it, as the point-light kernel's constant term already is. The higher
coefficients (the shape of the light) keep the quadrature's values.

The shooting solver applies it to each accepted batch (``correct``), the frozen transport (and with it the
Galerkin solve) to its blocks (``correct_blocks``), with the same criterion, so a replay reproduces the solve.
"""

from __future__ import annotations

import numpy as np

from . import energy
from .quadrature import fine_square

__all__ = ["eligible", "correct", "correct_blocks"]


def eligible(h, e_idx, r_idx, V_q) -> np.ndarray:
    """b[L]: whole emitter and receiver parallelograms and every receiver quadrature node fully visible."""
    e_idx, r_idx = np.asarray(e_idx, np.int64), np.asarray(r_idx, np.int64)
    whole = lambda idx: np.fromiter((h.support[int(i)] is None for i in idx), bool, len(idx))  # noqa: E731
    if len(r_idx) == 0:
        return np.zeros(0, bool)
    return np.all(np.asarray(V_q) >= 1.0, axis=1) & whole(e_idx) & whole(r_idx)


def _exact(h, e_idx, r_idx, U, k: int, q: int) -> np.ndarray:
    """Exact unoccluded power f[L, 3] from emitter coefficients U f[L, n2, 3] (NaN where not applicable)."""
    st_f, w_f = fine_square(q)
    m_fine = np.ones((len(e_idx), len(st_f)))
    return energy.area_link_power(h.geom(r_idx), h.geom(e_idx), U, m_fine, k, st_f, w_f)


def _scale(h, r_idx) -> np.ndarray:
    """Power per unit constant coefficient of each (whole) receiver: sqrt(A_r) * moment_0."""
    return np.sqrt(h.area[r_idx]) * h.moment[r_idx, 0]


def correct(h, e_idx, r_idx, dH, V_q, rho_r, k: int, q: int, known=None) -> tuple[np.ndarray, np.ndarray]:
    """(dR, dH) of a batch of area links, the constant coefficient of the eligible ones set to deliver the
    exact power. dH f[L, n2, 3] irradiance coefficients, V_q f[L, Q], rho_r f[L, 3] receiver reflectances;
    ``known``: (mask b[L], exact f[mask.sum(), 3]) already computed for some links (the oracle's check)."""
    dH = np.array(dH, np.float64)
    sel = eligible(h, e_idx, r_idx, V_q)
    ex = np.full((len(r_idx), 3), np.nan)
    todo = sel.copy()
    if known is not None:
        kmask, kex = known
        ex[kmask] = kex
        todo &= ~kmask
    if todo.any():
        ex[todo] = _exact(h, e_idx[todo], r_idx[todo], h.U[e_idx[todo]], k, q)
    s = _scale(h, r_idx)
    fix = sel & np.isfinite(ex).all(axis=1) & (s > 0)
    dH[fix, 0, :] = ex[fix] / s[fix, None]
    return rho_r[:, None, :] * dH, dH


def correct_blocks(h, e_idx, r_idx, V_q, K, k: int, q: int) -> np.ndarray:
    """Frozen-transport blocks K f[L, n2, n2] (rho-free, K[l, a, b] from emitter basis b to receiver basis
    a) with row 0 of the eligible links replaced by the exact power per unit emitter coefficient."""
    K = np.array(K)
    sel = np.nonzero(eligible(h, e_idx, r_idx, V_q))[0]
    if len(sel) == 0:
        return K
    n2 = k * k
    e, r = e_idx[sel], r_idx[sel]
    rows = np.full((len(sel), n2), np.nan)
    for b0 in range(0, n2, 3):  # three emitter basis functions per call, one per colour channel
        U = np.zeros((len(sel), n2, 3))
        for c in range(3):
            if b0 + c < n2:
                U[:, b0 + c, c] = 1.0
        P = _exact(h, e, r, U, k, q)
        for c in range(3):
            if b0 + c < n2:
                rows[:, b0 + c] = P[:, c]
    s = _scale(h, r)
    fix = np.isfinite(rows).all(axis=1) & (s > 0)
    K[sel[fix], 0, :] = rows[fix] / s[fix, None]
    return K
