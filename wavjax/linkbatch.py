"""One kernel call's rows of links: padding to a few compiled shapes, the valid mask, sharded dispatch.

A batch of ``size`` links is padded with zero rows to ``rows = padding.link_rows(size)`` (powers of four
from 16 to a block, then whole blocks), so a few compiled shapes serve every batch of a solve; padded rows
are masked out by ``valid`` (or zero weights) and contribute exactly zero. ``call`` runs a jitted kernel
over the batch through ``wavjax.sharding`` (blocks of rows dealt over every device, the same result on
any device count) and returns its outputs for the real rows.

    b = LinkBatch(len(sel), np.float32)
    dR, err, P = b.call(point_link_kernel, b.pad(geom), ..., b.valid, ..., k=3, q=4)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import sharding
from .padding import link_rows

__all__ = ["LinkBatch", "LinkResult"]


class LinkResult(NamedTuple):
    """What the link kernels return for a batch of L links (float64, host side).

    dR f[L, n2, 3] radiosity coefficients delivered (rho * dH); dH the irradiance coefficients; err_r, err_e
    f[L] the kernel's receiver / emitter error (irradiance, not yet in the oracle's units); P_inc f[L, 3]
    power incident by quadrature; V f[L, P] visible fractions at the receiver's quadrature nodes, testing
    points (and a point light's foot); m_fine f[L, F] the emitter's fine quadrature mask (None for lights).
    """

    dR: np.ndarray
    dH: np.ndarray
    err_r: np.ndarray
    err_e: np.ndarray
    P_inc: np.ndarray
    V: np.ndarray
    m_fine: np.ndarray | None


class LinkBatch:
    """``size`` real rows padded to ``rows``; arrays handed to the kernel are in ``dtype``."""

    def __init__(self, size: int, dtype, minimum: int = 16):
        self.size = int(size)
        self.rows = link_rows(self.size, sharding.BLOCK, minimum)
        self.dtype = dtype

    @property
    def valid(self) -> np.ndarray:
        """bool[rows]: True on the real rows."""
        return np.arange(self.rows) < self.size

    def pad(self, a) -> np.ndarray:
        """a[size, ...] as dtype, padded with zero rows to rows."""
        a = np.asarray(a)
        if len(a) != self.size:
            raise ValueError(f"LinkBatch.pad: expected {self.size} rows, got {len(a)}")
        out = np.zeros((self.rows,) + a.shape[1:], dtype=self.dtype)
        out[: self.size] = a
        return out

    def pad_optional(self, a):
        """``pad`` where the kernel's optional argument is given, None passed through."""
        return None if a is None else self.pad(a)

    def call(self, kernel, *args, **static) -> tuple[np.ndarray, ...]:
        """The kernel's outputs on the real rows, as float64 numpy arrays (host-side bookkeeping is float64)."""
        res = sharding.call(kernel, *args, **static)
        return tuple(np.asarray(r, np.float64)[: self.size] for r in res)
