"""Checks of numeric input shared by the scene model, the references and the discontinuity geometry.

One place for "numbers of this shape, all finite", so that every entry point names the culprit the same way.
"""

from __future__ import annotations

import numpy as np

__all__ = ["finite_array"]


def finite_array(
    value, what: str, shape: tuple, *, min_rows: int = 0, rows: str = "rows", error: type = ValueError
) -> np.ndarray:
    """``value`` as a float64 array of ``shape``, every entry finite; otherwise ``error`` naming ``what``.

    shape: ints for fixed sizes, names (e.g. ``("N", 3)``) for any size; min_rows: the least size of the
    first axis (``rows`` names its items in the message, e.g. "vertices").
    """
    text = "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{what} must be numbers of shape {text}") from exc
    if arr.ndim != len(shape) or any(isinstance(s, int) and a != s for a, s in zip(arr.shape, shape, strict=True)):
        raise error(f"{what} must have shape {text}, got {arr.shape}")
    if arr.ndim and arr.shape[0] < min_rows:
        raise error(f"{what} needs at least {min_rows} {rows}, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        if arr.ndim == 2:
            bad = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
            raise error(f"{what} contains NaN or inf (row {bad}: {arr[bad].tolist()})")
        raise error(f"{what} contains NaN or inf: {arr.tolist()}")
    return arr
