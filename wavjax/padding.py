"""Padded batch sizes: kernels see a few static shapes, padded lanes carry ``valid = 0`` and contribute zero."""

from __future__ import annotations

__all__ = ["SMALL_ROWS", "bucket", "link_rows"]

# The power kernels' smallest padded batch: with powers of four, 256 rows or one block (two shapes).
SMALL_ROWS = 256


def bucket(n: int, minimum: int = 16) -> int:
    """Padded batch size: the next power of two (so a run compiles each kernel a few times)."""
    return max(minimum, 1 << max(0, int(n - 1).bit_length()))


def link_rows(n: int, block: int, minimum: int = 16) -> int:
    """Padded rows of a kernel batch of n links split into blocks of ``block`` rows (``wavjax.sharding``): the
    next power of four from ``minimum``, at most one block, then whole blocks. Powers of four, not two: half
    the compiled shapes (a compilation costs more than many padded calls) for at most 4x padding."""
    if n > block:
        return -(-int(n) // block) * block
    rows = max(1, int(minimum))
    while rows < n:
        rows *= 4
    return min(rows, block)
