"""The Jacobians of the unified camera model (Tahri eq. 1, 47–49): of the normalised projection
and the pixels with respect to a camera-frame point, and of the lifting onto the sphere with
respect to a normalised point and a pixel, distortion included. Pure functions of the points
and the camera's parameters (ξ, the intrinsics, OpenCV's ``(k1, k2, p1, p2)``); shapes follow
the points: ``(..., N, 2, 3)`` for a projection, ``(..., N, 3, 2)`` for a lifting. The methods
of :class:`~omniservo.cameras.unified.UnifiedCamera` call these."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.arrays import as_points
from omniservo.cameras.distortion import distortion_jacobian
from omniservo.cameras.projection import normalized_jacobian_kernel

Array = NDArray[np.float64]
Distortion = tuple[float, float, float, float]
"""``(k1, k2, p1, p2)``; all zero: none."""


def jacobian_normalized(X: ArrayLike, xi: float) -> Array:
    """``dm/dX: (..., N, 2, 3)`` of the normalised projection at ``X: (..., N, 3)`` (metres)."""
    X = as_points("X", X, 3)
    flat = np.ascontiguousarray(X.reshape(-1, 3))
    J = np.empty((flat.shape[0], 2, 3))
    normalized_jacobian_kernel(flat, float(xi), J)
    return J.reshape(X.shape[:-1] + (2, 3))


def jacobian_project(
    X: ArrayLike, xi: float, fx: float, fy: float, skew: float, distortion: Distortion
) -> Array:
    """``d(uv)/dX: (..., N, 2, 3)`` (pixels per metre) at camera-frame points ``X``:
    ``K₂ (dm_d/dm) (dm/dX)`` with ``K₂`` the upper-left 2×2 block of K."""
    X = as_points("X", X, 3)
    Jm = jacobian_normalized(X, xi)
    if any(c != 0.0 for c in distortion):
        den = X[..., 2] + xi * np.linalg.norm(X, axis=-1)
        Jm = distortion_jacobian(X[..., :2] / den[..., None], distortion) @ Jm
    out = np.empty_like(Jm)
    out[..., 0, :] = fx * Jm[..., 0, :] + skew * Jm[..., 1, :]
    out[..., 1, :] = fy * Jm[..., 1, :]
    return out


def jacobian_lift_normalized(m: ArrayLike, xi: float) -> Array:
    """``dXs/dm: (..., N, 3, 2)`` — the non-zero block of Tahri eq. (47)–(48); NaN where ``m``
    has no preimage (outside a fisheye's image circle)."""
    m = as_points("m", m, 2)
    x, y = m[..., 0], m[..., 1]
    r2 = x * x + y * y
    disc = 1.0 + (1.0 - xi**2) * r2
    root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
    gamma = (xi + root) / (1.0 + r2)
    k = ((1.0 - xi**2) / root - 2.0 * gamma) / (1.0 + r2)
    gx, gy = k * x, k * y  # ∂γ/∂x, ∂γ/∂y (eq. 48)
    J = np.empty(m.shape[:-1] + (3, 2))
    J[..., 0, 0] = gamma + x * gx
    J[..., 0, 1] = x * gy
    J[..., 1, 0] = y * gx
    J[..., 1, 1] = gamma + y * gy
    J[..., 2, 0] = gx
    J[..., 2, 1] = gy
    return J


def jacobian_lift(m: ArrayLike, xi: float, K_inv: Array, distortion: Distortion) -> Array:
    """``dXs/d(uv): (..., N, 3, 2)`` (per pixel) at the pixels whose undistorted normalised points
    are ``m: (..., N, 2)`` — Tahri eq. (49): ``J_{Ps/m} K⁻¹``; with distortion
    ``J_{Ps/m} (dm_d/dm)⁻¹ K⁻¹``, NaN where the pixel did not undistort or lies beyond the
    distortion's fold (``det(dm_d/dm) ≤ 0``). ``K_inv (3, 3)``: the inverse intrinsics."""
    m = as_points("m", m, 2)
    Jm = jacobian_lift_normalized(m, xi)
    Kinv = np.asarray(K_inv)[:2, :2]
    if any(c != 0.0 for c in distortion):
        D = distortion_jacobian(m, distortion)
        det = D[..., 0, 0] * D[..., 1, 1] - D[..., 0, 1] * D[..., 1, 0]
        det = np.where(det > 0.0, det, np.nan)[..., None, None]
        D_inv = np.stack(
            [
                np.stack([D[..., 1, 1], -D[..., 0, 1]], -1),
                np.stack([-D[..., 1, 0], D[..., 0, 0]], -1),
            ],
            -2,
        )
        return Jm @ (D_inv / det) @ Kinv
    return Jm @ Kinv
