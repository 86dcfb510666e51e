"""Reproducible Gaussian pixel noise, counter-based.

The noise of trial ``b`` at iteration ``k`` is a pure function of ``(seed, b, k)``: a sweep's
trial 1234 rerun alone sees exactly the noise it saw in the batch, whatever the batch size
and whichever trials already stopped. Uniforms come from the SplitMix64 finaliser applied to
a counter (vectorised in NumPy's wrapping uint64 arithmetic), normals from Box–Muller.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(z: NDArray[np.uint64]) -> NDArray[np.uint64]:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def gaussian(seed: int, trials: NDArray[np.int64], k: int, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Standard normal samples ``(B, *shape)`` for trial ids ``trials: (B,)`` at iteration ``k``."""
    with np.errstate(over="ignore"):
        key = _mix(np.uint64(seed) * _GOLDEN + np.asarray(trials, dtype=np.uint64) + np.uint64(1))
        key = _mix(key ^ (np.uint64(k + 1) * _M1))
        count = int(np.prod(shape))
        half = (count + 1) // 2
        ctr = np.arange(2 * half, dtype=np.uint64) * _GOLDEN
        bits = _mix(key[:, None] + ctr[None, :])
    u = ((bits >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)
    u1, u2 = u[:, :half], u[:, half:]
    r = np.sqrt(-2.0 * np.log(u1))
    z = np.concatenate([r * np.cos(2.0 * np.pi * u2), r * np.sin(2.0 * np.pi * u2)], axis=1)
    return z[:, :count].reshape((len(key),) + tuple(shape))
