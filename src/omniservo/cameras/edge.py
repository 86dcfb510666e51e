"""How close a projected point is to the edge of a camera's valid image: the image border and
the boundary of the valid region (a mirror's rim, a fisheye's image circle, the fold of a
lens distortion).

The margin of a point with undistorted normalised coordinates ``m`` and pixel ``p`` is the
smaller of

- its distance to the image border, ``min(u, width − u, v, height − v)`` (pixels; a side
  without a bound does not count);
- its distance to the valid region's boundary along its radial line: the pixel of the boundary
  point ``m · R/‖m‖`` (``R`` = :attr:`~omniservo.cameras.unified.UnifiedCamera.valid_radius`,
  the circle :meth:`~omniservo.cameras.unified.UnifiedCamera.border` draws), less ``p``. For a
  camera with ``fx = fy``, no skew and no distortion the boundary is a circle about the
  principal point and this is the exact distance to it, ``fx (R − ‖m‖)``; otherwise it is the
  distance along the point's radial line (an upper bound of the nearest distance, close to it
  for the near-circular rims of real mirrors and lenses).

``inf`` for a camera unbounded both ways (a perspective camera without an image size). The
simulator keeps each trial's smallest margin over its visible features and iterations
(:attr:`omniservo.sim.outcomes.Outcomes.min_edge_margin_px`): how close the path came to losing
a feature at the edge of the view, the quantity the decoupled laws of the papers argue about.
"""

from __future__ import annotations

import math
from typing import Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.arrays import as_points
from omniservo.cameras.distortion import distort_one
from omniservo.cameras.params import CX, CY, DIST, FX, FY, HEIGHT, K1, K2, P1, P2, RMAX, SKEW, WIDTH

Array = NDArray[np.float64]
__all__ = ["edge_margin"]


class _Camera(Protocol):
    """What :func:`edge_margin` reads of a camera (a
    :class:`~omniservo.cameras.unified.UnifiedCamera`)."""

    @property
    def params(self) -> Array: ...

    def project_normalized(self, X: ArrayLike) -> Array: ...

    def project_visible(self, X: ArrayLike) -> tuple[Array, NDArray[np.bool_]]: ...


@numba.njit(cache=True, inline="always")
def edge_margin_one(mx: float, my: float, u: float, v: float, prm: Array) -> float:
    """The margin (pixels) of the point with undistorted normalised coordinates ``(mx, my)`` and
    pixel ``(u, v)`` to the image border and the valid region's boundary of the camera with
    kernel parameters ``prm`` (see the module; compiled helper)."""  # pragma: no cover - compiled
    d = math.inf
    if prm[WIDTH] < math.inf:
        d = min(d, u, prm[WIDTH] - u)
    if prm[HEIGHT] < math.inf:
        d = min(d, v, prm[HEIGHT] - v)
    R = prm[RMAX]
    if not math.isfinite(R):
        return d
    r = math.sqrt(mx * mx + my * my)
    if prm[DIST] == 0.0 and prm[SKEW] == 0.0 and prm[FX] == prm[FY]:
        return min(d, prm[FX] * (R - r))  # a circle about the principal point
    ex, ey = (mx / r, my / r) if r > 0.0 else (1.0, 0.0)
    bx, by = R * ex, R * ey
    if prm[DIST] != 0.0:
        bx, by, _, _, _ = distort_one(bx, by, prm[K1], prm[K2], prm[P1], prm[P2])
    bu = prm[FX] * bx + prm[SKEW] * by + prm[CX]
    bv = prm[FY] * by + prm[CY]
    return min(d, math.sqrt((bu - u) * (bu - u) + (bv - v) * (bv - v)))


@batch_kernel
def _edge_margin_kernel(
    m: Array, uv: Array, prm: Array, out: Array, nchunks: int
) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, m.shape[0]):
            out[k] = edge_margin_one(m[k, 0], m[k, 1], uv[k, 0], uv[k, 1], prm)


def edge_margin(camera: _Camera, X: ArrayLike) -> Array:
    """The margin (pixels) of camera-frame points ``X: (..., 3)`` (metres) to ``camera``'s image
    border and valid-region boundary, ``(...)``: NaN for a point the camera does not see,
    ``inf`` where neither bounds the image (see the module)."""
    pts = as_points("X", X, 3)
    m = np.ascontiguousarray(camera.project_normalized(pts).reshape(-1, 2))
    uv, seen = camera.project_visible(pts)
    out = np.empty(m.shape[0])
    _edge_margin_kernel(m, np.ascontiguousarray(uv.reshape(-1, 2)), camera.params, out)
    return np.where(seen.reshape(-1), out, np.nan).reshape(pts.shape[:-1])
