"""Padded batch sizes: kernels see a few static shapes, padded lanes carry ``valid = 0`` and contribute zero."""

from __future__ import annotations

import numpy as np

__all__ = ["SMALL_ROWS", "bucket", "buckets", "fine_bucket", "link_rows", "row_pieces"]

# The power kernels' smallest padded batch: with powers of four, 256 rows or one block (two shapes).
SMALL_ROWS = 256


def bucket(n: int, minimum: int = 16) -> int:
    """Padded batch size: the next power of two (so a run compiles each kernel a few times)."""
    return max(minimum, 1 << max(0, int(n - 1).bit_length()))


def buckets(n: np.ndarray, minimum: int = 16) -> np.ndarray:
    """``bucket`` of every entry of an integer array: i[len(n)]."""
    n = np.asarray(n, np.int64)
    bits = np.where(n > 0, np.ceil(np.log2(np.maximum(n, 1))), 1).astype(np.int64)  # int(n - 1).bit_length()
    width = np.left_shift(1, bits)
    return np.maximum(minimum, width)


def fine_bucket(n: int, steps: int, quantum: int, minimum: int = 16) -> int:
    """Padded rows of a large batch: ``bucket(n)``'s upper half cut into ``steps`` equal steps (4: 1.25, 1.5,
    1.75 and 2 times the power of two below n), each a multiple of ``quantum`` (a step is never below it;
    batches up to 2 * steps * quantum rows get coarser steps, the smallest ``bucket(n)`` itself). Padding is
    under 1 / steps of n, at ``steps`` shapes per octave. steps 0: ``bucket(n)``."""
    n, steps, quantum = int(n), int(steps), int(quantum)
    if n < 0 or steps < 0 or quantum < 1:
        raise ValueError(
            f"fine_bucket: need n >= 0, steps >= 0, quantum >= 1; got n {n}, steps {steps}, quantum {quantum}"
        )
    b = bucket(n, minimum)
    if steps == 0:
        return b
    q = max(b // (2 * steps), quantum)
    return max(minimum, min(b, -(-n // q) * q))


def row_pieces(n: int, minimum: int = 16, waste: float = 0.125) -> list[int]:
    """n rows split into pieces, each padded to ``bucket(piece, minimum)`` rows: halves of the bucket while
    padding the rest would add more than ``waste`` of it (so n = 600 is 512 + 64 + 16 + 8 rows, not 1024),
    so a batch pads to at most about 1 + waste times its rows in the same power-of-two shapes."""
    n = int(n)
    if n < 0:
        raise ValueError(f"row_pieces: n must be >= 0, got {n}")
    out = []
    while n > 0:
        b = bucket(n, minimum)
        if b == minimum or b - n <= waste * n:
            out.append(n)
            break
        out.append(b // 2)
        n -= b // 2
    return out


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
