"""The unified camera model's compiled parts: one point projected (Tahri eq. 1, then the
distortion and ``K``), one pixel lifted onto the sphere (eq. 2), ``dm/dX`` at one point, and the
batch kernels :class:`~omniservo.cameras.unified.UnifiedCamera` runs over every point, trial and
iteration of a simulation (projection, lifting, the Jacobian, the observation with pixel
noise). Each helper reads the camera's parameter vector (:mod:`omniservo.cameras.params`); the
fused loops (:mod:`omniservo.sim.fused`) and the rig's kernels inline the same helpers.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.cameras.distortion import distort_one, undistort_one
from omniservo.cameras.edge import edge_margin_one
from omniservo.cameras.params import (
    COSMAX,
    CX,
    CY,
    DIST,
    FX,
    FY,
    HEIGHT,
    K1,
    K2,
    MINZ,
    P1,
    P2,
    RDIST,
    RMAX,
    SKEW,
    WIDTH,
    XI,
)
from omniservo.geometry import in_frame_one

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def in_image_one(u: float, v: float, prm: Array) -> bool:
    """Whether pixel ``(u, v)`` lies in ``[0, width) × [0, height)``, an unbounded side (``inf``)
    accepting any finite value (compiled helper)."""  # pragma: no cover
    inside_u = (0.0 <= u < prm[WIDTH]) if prm[WIDTH] < math.inf else math.isfinite(u)
    inside_v = (0.0 <= v < prm[HEIGHT]) if prm[HEIGHT] < math.inf else math.isfinite(v)
    return inside_u and inside_v


@numba.njit(cache=True, inline="always")
def project_one(x: float, y: float, z: float, prm: Array) -> tuple[float, float, float, float, bool, bool]:
    """One point through the model: ``(mx, my, u, v, valid, visible)`` (compiled helper; values
    first, flags last, as :func:`lift_one`).

    ``valid``: inside the one-to-one region, the field-of-view cone and (with distortion) the
    distortion's one-to-one disc; ``visible``: also inside the image. Invalid points give NaN
    coordinates. ``(mx, my)`` is the undistorted normalised point.
    """  # pragma: no cover - compiled
    rho = math.sqrt(x * x + y * y + z * z)
    if not (rho > 0.0 and z > prm[MINZ] * rho and z >= prm[COSMAX] * rho):
        return np.nan, np.nan, np.nan, np.nan, False, False
    den = z + prm[XI] * rho
    mx, my = x / den, y / den
    if prm[DIST] != 0.0:
        if not mx * mx + my * my < prm[RDIST] * prm[RDIST]:
            return np.nan, np.nan, np.nan, np.nan, False, False
        xd, yd, _, _, _ = distort_one(mx, my, prm[K1], prm[K2], prm[P1], prm[P2])
        u = prm[FX] * xd + prm[SKEW] * yd + prm[CX]
        v = prm[FY] * yd + prm[CY]
        return mx, my, u, v, True, in_image_one(u, v, prm)
    u = prm[FX] * mx + prm[SKEW] * my + prm[CX]
    v = prm[FY] * my + prm[CY]
    return mx, my, u, v, True, in_image_one(u, v, prm)


@numba.njit(cache=True, inline="always")
def lift_one(u: float, v: float, prm: Array) -> tuple[float, float, float, float, float, bool]:
    """One pixel onto the sphere: ``(mx, my, Xs_x, Xs_y, Xs_z, liftable)`` (compiled helper).

    ``(mx, my)`` is the undistorted normalised point (NaN, with NaN rays, where the
    undistortion does not converge).
    """  # pragma: no cover - compiled
    xi = prm[XI]
    y = (v - prm[CY]) / prm[FY]
    x = (u - prm[CX] - prm[SKEW] * y) / prm[FX]
    if prm[DIST] != 0.0:
        x, y, converged = undistort_one(x, y, prm[K1], prm[K2], prm[P1], prm[P2], prm[RDIST])
        if not converged:
            return np.nan, np.nan, np.nan, np.nan, np.nan, False
    r2 = x * x + y * y
    disc = 1.0 + (1.0 - xi * xi) * r2
    ok = math.sqrt(r2) < prm[RMAX]  # False for NaN
    if not disc >= 0.0:
        return x, y, np.nan, np.nan, np.nan, False
    gamma = (xi + math.sqrt(disc)) / (1.0 + r2)
    return x, y, gamma * x, gamma * y, gamma - xi, ok


@batch_kernel
def project_kernel(
    X: Array, prm: Array, m: Array, uv: Array, vis: Array, nchunks: int
) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, X.shape[0]):
            m[k, 0], m[k, 1], uv[k, 0], uv[k, 1], _, vis[k] = project_one(X[k, 0], X[k, 1], X[k, 2], prm)


@batch_kernel
def lift_kernel(
    uv: Array, prm: Array, m: Array, Xs: Array, ok: Array, nchunks: int
) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, uv.shape[0]):
            m[k, 0], m[k, 1], Xs[k, 0], Xs[k, 1], Xs[k, 2], ok[k] = lift_one(uv[k, 0], uv[k, 1], prm)


@numba.njit(cache=True, inline="always")
def normalized_jacobian_one(
    mx: float, my: float, sx: float, sy: float, sz: float, rho: float, xi: float
) -> tuple[float, float, float, float, float, float]:  # pragma: no cover - compiled
    """``dm/dX`` (2 × 3, row-major) of the unified projection at ``X = ρ s`` (``s`` unit, ``ρ``
    metres) whose normalised point is ``m`` (compiled helper): with ``den = Z + ξρ = ρ(s_z + ξ)``
    and ``∇den = ξ s + e_z``, row ``i`` is ``(e_i − m_i ∇den)/den`` (Tahri eq. 1)."""
    inv = 1.0 / (rho * (sz + xi))
    gx, gy, gz = xi * sx, xi * sy, xi * sz + 1.0
    return (
        (1.0 - mx * gx) * inv,
        (0.0 - mx * gy) * inv,
        -mx * gz * inv,
        (0.0 - my * gx) * inv,
        (1.0 - my * gy) * inv,
        -my * gz * inv,
    )


@batch_kernel
def normalized_jacobian_kernel(X: Array, xi: float, J: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, X.shape[0]):
            x, y, z = X[k, 0], X[k, 1], X[k, 2]
            rho = np.sqrt(x * x + y * y + z * z)
            den = z + xi * rho
            J[k, 0, 0], J[k, 0, 1], J[k, 0, 2], J[k, 1, 0], J[k, 1, 1], J[k, 1, 2] = normalized_jacobian_one(
                x / den, y / den, x / rho, y / rho, z / rho, rho, xi
            )


@batch_kernel
def observe_kernel(
    wMc: Array,
    P: Array,
    prm: Array,
    noise: Array,
    uv: Array,
    m: Array,
    rays: Array,
    rho: Array,
    vis: Array,
    margin: Array,
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    noisy = noise.shape[0] > 0
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, wMc.shape[0]):
            for n in range(P.shape[0]):
                x, y, z = in_frame_one(wMc, b, P, n)
                rho[b, n] = np.sqrt(x * x + y * y + z * z)
                tx, ty, u, v, _, seen = project_one(x, y, z, prm)
                margin[b, n] = edge_margin_one(tx, ty, u, v, prm) if seen else np.nan
                if noisy:
                    u += noise[b, n, 0]
                    v += noise[b, n, 1]
                    seen = seen and in_image_one(u, v, prm)
                uv[b, n, 0], uv[b, n, 1] = u, v
                m[b, n, 0], m[b, n, 1], rays[b, n, 0], rays[b, n, 1], rays[b, n, 2], ok = lift_one(u, v, prm)
                vis[b, n] = seen and ok
