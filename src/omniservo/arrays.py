"""Argument checking for arrays: a named argument turned into a float array of an expected
shape, or one clear error naming it — never NumPy's own reshape or broadcast message."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def shape_text(shape: tuple[int | None, ...], batch: bool) -> str:
    """``(..., N, 3)``-style text of an expected shape (``None``: any size)."""
    parts = ["..."] if batch else []
    parts += ["N" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ")"


def float_array(
    name: str,
    value: Any,
    shape: tuple[int | None, ...],
    *,
    batch: bool = False,
    finite: bool = True,
    nonempty: bool = True,
) -> Array:
    """``value`` as a float array whose trailing dimensions are ``shape`` (``None``: any size),
    with any leading dimensions when ``batch``; raises ``ValueError`` naming ``name`` and the
    expected and given shapes (or the non-numeric, non-finite or empty value)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers of shape {shape_text(shape, batch)}") from None
    ok_rank = a.ndim >= len(shape) if batch else a.ndim == len(shape)
    tail = a.shape[a.ndim - len(shape) :] if ok_rank else ()
    if not ok_rank or any(s is not None and t != s for s, t in zip(shape, tail, strict=True)):
        raise ValueError(f"{name}: expected shape {shape_text(shape, batch)}, got {a.shape}")
    if nonempty and a.size == 0:
        raise ValueError(f"{name}: expected a non-empty array of shape {shape_text(shape, batch)}")
    if finite and not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite numbers")
    return a


def as_points(name: str, value: ArrayLike, dim: int) -> Array:
    """``value`` as a float array ``(..., N, dim)`` (a single point ``(dim,)`` too), or a
    :class:`ValueError` naming the argument, the expected shape and the shape given.

    The argument check of the camera's public methods (``dim`` = 3 for camera-frame
    points, 2 for pixels and normalised points).
    """
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim and value.shape[-1] == dim:
        return value  # the common case, checked at no cost
    expected = f"{name}: expected real numbers of shape (..., N, {dim})"
    try:
        raw = np.asarray(value)
    except ValueError:  # nested sequences of different lengths
        raise ValueError(f"{expected}, got a ragged {type(value).__name__}") from None
    if raw.dtype.kind not in "biufO":
        raise ValueError(f"{expected}, got an array of dtype {raw.dtype}")
    try:
        arr = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{expected}, got objects that are not numbers") from None
    if arr.ndim == 0 or arr.shape[-1] != dim:
        raise ValueError(f"{expected}, got shape {arr.shape}")
    return arr
