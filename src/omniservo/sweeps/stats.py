"""Binomial confidence intervals for converged shares."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Z95 = 1.959963984540054
"""The two-sided 95 % quantile of the standard normal."""


def wilson(
    successes: ArrayLike, trials: ArrayLike, z: float = Z95
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Wilson score interval ``(low, high)`` of a binomial share, ``(...)`` arrays like the
    inputs (counts ``k ≤ n``; NaN where ``n = 0``): centre ``(k + z²/2)/(n + z²)``, half-width
    ``z √(k(n − k)/n + z²/4)/(n + z²)`` (Wilson 1927; unlike the normal approximation it stays
    in [0, 1] and is not empty at k = 0 or k = n)."""
    k = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    z2 = z * z
    with np.errstate(invalid="ignore", divide="ignore"):
        centre = (k + z2 / 2.0) / (n + z2)
        half = z * np.sqrt(np.maximum(k * (n - k) / np.where(n > 0, n, 1.0), 0.0) + z2 / 4.0) / (n + z2)
    low = np.where(n > 0, np.clip(centre - half, 0.0, 1.0), np.nan)
    high = np.where(n > 0, np.clip(centre + half, 0.0, 1.0), np.nan)
    return low, high
