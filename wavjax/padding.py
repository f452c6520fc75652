"""Padded batch sizes: kernels see a few static shapes, padded lanes carry ``valid = 0`` and contribute zero."""

from __future__ import annotations

__all__ = ["SMALL_ROWS", "bucket", "link_rows"]

# The small padded link batch: a kernel's compilation costs seconds (more than a thousand calls of it on
# SMALL_ROWS links), so link batches get two shapes below a block, not one per power of two.
SMALL_ROWS = 256


def bucket(n: int, minimum: int = 16) -> int:
    """Padded batch size: the next power of two (so a run compiles each kernel a few times)."""
    return max(minimum, 1 << max(0, int(n - 1).bit_length()))


def link_rows(n: int, block: int) -> int:
    """Padded rows of a kernel batch of n links split into blocks of ``block`` rows (``wavjax.sharding``):
    min(SMALL_ROWS, block), one block, or whole blocks, so every call compiles one of two block shapes."""
    small = min(SMALL_ROWS, block)
    if n <= small:
        return small
    return -(-int(n) // block) * block
