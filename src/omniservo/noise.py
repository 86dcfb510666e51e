"""Measurement noise: a small model object and its reproducible, counter-based Gaussian stream.

The noise of trial ``b`` at iteration ``k`` is a pure function of ``(seed, b, k)``: a sweep's
trial 1234 rerun alone sees exactly the noise it saw in the batch, whatever the batch size
and whichever trials already stopped. Uniforms come from the SplitMix64 finaliser applied to
a counter (vectorised in NumPy's wrapping uint64 arithmetic), normals from Box–Muller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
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


@numba.njit(cache=True, inline="always")
def _mix_one(z: np.uint64) -> np.uint64:  # pragma: no cover - compiled
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True, inline="always")
def normals_one(
    seed: np.uint64, trial: np.uint64, k: int, u: NDArray[np.float64], out: NDArray[np.float64]
) -> None:
    """:func:`gaussian` for one trial (compiled helper): ``out: (count,)`` standard normals of
    trial ``trial`` at iteration ``k``, in the order of ``gaussian(…)[b].ravel()``; ``u`` is
    scratch of at least ``count + 1`` entries."""  # pragma: no cover - compiled
    count = out.shape[0]
    half = (count + 1) // 2
    key = _mix_one(seed * _GOLDEN + trial + np.uint64(1))
    key = _mix_one(key ^ (np.uint64(k + 1) * _M1))
    for c in range(2 * half):
        bits = _mix_one(key + np.uint64(c) * _GOLDEN)
        u[c] = (float(bits >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)
    for i in range(half):
        r = math.sqrt(-2.0 * math.log(u[i]))
        a = 2.0 * math.pi * u[half + i]
        out[i] = r * math.cos(a)
        if half + i < count:
            out[half + i] = r * math.sin(a)


@dataclass(frozen=True)
class Noise:
    """Gaussian measurement noise, one σ per kind of measurement, all from one ``seed``.

    ``pixel`` (σ in pixels) is added to every measured pixel; ``direction`` (σ, unitless) to the
    unit direction of a measured line, which is then renormalised; ``moment`` (σ in metres) to
    its moment (Comport Fig. 4: the two halves of a Plücker line measured independently). A
    sensor applies the kinds it measures and ignores the others (a central camera has no lines,
    a ray camera no pixels).
    """

    pixel: float = 0.0
    direction: float = 0.0
    moment: float = 0.0
    seed: int = 0

    @property
    def on_lines(self) -> bool:
        """Whether any noise reaches a measured line (pixels lift to it, or it is noisy itself)."""
        return self.pixel > 0.0 or self.direction > 0.0 or self.moment > 0.0

    def normals(self, trials: NDArray[np.int64], k: int, shape: tuple[int, ...]) -> NDArray[np.float64]:
        """Standard normals ``(B, *shape)`` for trials ``trials: (B,)`` at iteration ``k``
        (:func:`gaussian` of this model's seed)."""
        return gaussian(self.seed, trials, k, shape)
