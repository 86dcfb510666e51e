"""Lens distortion of the normalised plane: OpenCV's ``cv2.omnidir`` (Mei's) radial–tangential model.

With ``D = (k1, k2, p1, p2)`` (dimensionless), an undistorted normalised point ``m = (x, y)``
maps to the distorted one ``m_d = (x_d, y_d)``, with ``r² = x² + y²``,

    x_d = x (1 + k1 r² + k2 r⁴) + 2 p1 x y + p2 (r² + 2x²)
    y_d = y (1 + k1 r² + k2 r⁴) + p1 (r² + 2y²) + 2 p2 x y

The polynomial is written once, in :func:`distort_one`, which also gives its Jacobian
``dm_d/dm``. Everything else is built on it: the batch distortion and Jacobian, the inverse
map (a damped Newton iteration, :func:`undistort_one`) and the *fold*: a polynomial
distortion stops being one-to-one where ``det(dm_d/dm)`` first vanishes, and
:func:`fold_radius` is the radius of the centred disc on which it stays positive.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar

from omniservo._batch import batch_kernel, chunk_range

Array = NDArray[np.float64]
Coefficients = tuple[float, float, float, float]
"""``(k1, k2, p1, p2)``, OpenCV's ``D`` of ``cv2.omnidir``."""

# Newton undistortion: at most this many steps; converged once a step is below this fraction
# of (1 + |x| + |y|). The iteration is quadratic, so the next iterate would be exact to round-off.
_NEWTON_STEPS = 50
_NEWTON_TOL = 1e-12

# Nodes on a circle at which det(dm_d/dm) is sampled to recover its coefficients along a
# direction: more than its degree (8 in r), so the discrete Fourier transform is exact.
_FOLD_NODES = 16
_FOLD_DEGREE = 8
# Newton steps refining each fold, each accepted only if it moves the root by at most this
# fraction (the eigenvalues are already close; a larger step means a near-double root).
_POLISH_STEPS = 2
_POLISH_MAX = 1e-6


@numba.njit(cache=True, inline="always")
def distort_one(
    x: float, y: float, k1: float, k2: float, p1: float, p2: float
) -> tuple[float, float, float, float, float]:  # pragma: no cover - compiled
    """The distortion and its Jacobian at ``m = (x, y)``: ``(x_d, y_d, ∂x_d/∂x, ∂x_d/∂y, ∂y_d/∂y)``
    (the Jacobian is symmetric, ``∂y_d/∂x = ∂x_d/∂y``) (compiled helper).

    The one implementation of the polynomial. It is also evaluated at complex ``(x, y)``
    (its analytic continuation) by the fold analysis; callers that need only ``m_d`` discard
    the Jacobian, which the compiler then drops.
    """
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * k2)
    dradial = 2.0 * (k1 + 2.0 * k2 * r2)  # (∂radial/∂x, ∂radial/∂y) = dradial · (x, y)
    xy2 = 2.0 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2
    cross = dradial * x * y + 2.0 * (p1 * x + p2 * y)
    jxx = radial + dradial * x * x + 2.0 * p1 * y + 6.0 * p2 * x
    jyy = radial + dradial * y * y + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, jxx, cross, jyy


@numba.njit(cache=True, inline="always")
def undistort_one(
    xd: float, yd: float, k1: float, k2: float, p1: float, p2: float, radius: float
) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """The normalised point ``(x, y, converged)`` whose distortion is ``(xd, yd)`` (compiled helper).

    Damped Newton's method inside the distortion's one-to-one disc ``‖m‖ < radius`` (the
    :func:`fold_radius`), from ``(xd, yd)`` pulled into the disc: each step is halved until the
    iterate stays in the disc and the residual does not grow. Converged once a full Newton
    step is below :data:`_NEWTON_TOL` · (1 + |x| + |y|). Otherwise (a non-finite input, no
    preimage in the disc, :data:`_NEWTON_STEPS` steps spent) the result is NaN, not converged.
    """
    if not (math.isfinite(xd) and math.isfinite(yd)):
        return np.nan, np.nan, False
    R2 = radius * radius
    x, y = xd, yd
    r2 = x * x + y * y
    if not r2 < R2:
        shrink = 0.5 * radius / math.sqrt(r2)
        x, y = x * shrink, y * shrink
    fx, fy, a, b, d = distort_one(x, y, k1, k2, p1, p2)
    ex, ey = fx - xd, fy - yd
    res = ex * ex + ey * ey
    for _ in range(_NEWTON_STEPS):
        det = a * d - b * b
        if not det > 0.0:
            return np.nan, np.nan, False
        dx = (d * ex - b * ey) / det
        dy = (a * ey - b * ex) / det
        if abs(dx) + abs(dy) <= _NEWTON_TOL * (1.0 + abs(x) + abs(y)):
            x, y = x - dx, y - dy
            if x * x + y * y < R2:
                return x, y, True
            return np.nan, np.nan, False
        t = 1.0
        accepted = False
        for _half in range(40):
            nx, ny = x - t * dx, y - t * dy
            if nx * nx + ny * ny < R2:
                fx, fy, a, b, d = distort_one(nx, ny, k1, k2, p1, p2)
                nex, ney = fx - xd, fy - yd
                new_res = nex * nex + ney * ney
                if new_res <= res:
                    x, y, ex, ey, res = nx, ny, nex, ney, new_res
                    accepted = True
                    break
            t *= 0.5
        if not accepted:
            return np.nan, np.nan, False
    return np.nan, np.nan, False


@batch_kernel
def _distort_kernel(m: Array, D: Array, md: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, m.shape[0]):
            md[k, 0], md[k, 1], _, _, _ = distort_one(m[k, 0], m[k, 1], D[0], D[1], D[2], D[3])


@batch_kernel
def _jacobian_kernel(m: Array, D: Array, J: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, m.shape[0]):
            _, _, J[k, 0, 0], J[k, 0, 1], J[k, 1, 1] = distort_one(m[k, 0], m[k, 1], D[0], D[1], D[2], D[3])
            J[k, 1, 0] = J[k, 0, 1]


@batch_kernel
def _undistort_kernel(md: Array, D: Array, radius: float, m: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, md.shape[0]):
            m[k, 0], m[k, 1], _ = undistort_one(md[k, 0], md[k, 1], D[0], D[1], D[2], D[3], radius)


def distort_points(m: ArrayLike, D: Coefficients) -> Array:
    """Distorted normalised points ``m_d: (..., 2)`` of undistorted ones ``m: (..., 2)``."""
    m = np.asarray(m, dtype=float)
    flat = np.ascontiguousarray(m.reshape(-1, 2))
    out = np.empty_like(flat)
    _distort_kernel(flat, np.asarray(D, dtype=float), out)
    return out.reshape(m.shape)


def distortion_jacobian(m: ArrayLike, D: Coefficients) -> Array:
    """``dm_d/dm: (..., 2, 2)`` of the distortion at undistorted normalised points ``m: (..., 2)``."""
    m = np.asarray(m, dtype=float)
    flat = np.ascontiguousarray(m.reshape(-1, 2))
    out = np.empty((flat.shape[0], 2, 2))
    _jacobian_kernel(flat, np.asarray(D, dtype=float), out)
    return out.reshape(m.shape[:-1] + (2, 2))


def undistort_points(m_d: ArrayLike, D: Coefficients, radius: float) -> Array:
    """Undistorted normalised points ``m: (..., 2)`` of distorted ones ``m_d: (..., 2)``.

    :func:`undistort_one` for each point, inside the disc ``‖m‖ < radius`` (the
    :func:`fold_radius` of ``D``); NaN where it does not converge.
    """
    m_d = np.asarray(m_d, dtype=float)
    flat = np.ascontiguousarray(m_d.reshape(-1, 2))
    out = np.empty_like(flat)
    _undistort_kernel(flat, np.asarray(D, dtype=float), float(radius), out)
    return out.reshape(m_d.shape)


@numba.njit(cache=True)
def _det_along(
    k1: float, k2: float, p1: float, p2: float, phi: Array, r: NDArray[np.complex128]
) -> NDArray[np.complex128]:  # pragma: no cover - compiled
    """``det(dm_d/dm)`` at ``m = r[k, j] (cos φ_k, sin φ_k)`` for directions ``phi: (p,)`` (radians)
    and complex radii ``r: (p, n)``: ``(p, n)`` complex values (real for real radii)."""
    out = np.empty(r.shape, dtype=np.complex128)
    for k in range(r.shape[0]):
        c, s = math.cos(phi[k]), math.sin(phi[k])
        for j in range(r.shape[1]):
            _, _, a, b, d = distort_one(r[k, j] * c, r[k, j] * s, k1, k2, p1, p2)
            out[k, j] = a * d - b * b
    return out


def _fold_along(k1: float, k2: float, p1: float, p2: float, phi: Array) -> Array:
    """The smallest ``r > 0`` where ``det(dm_d/dm)`` vanishes at ``m = r (cos φ, sin φ)``, for
    each direction ``phi: (p,)`` (radians); ``inf`` where it never does.

    Along a direction the Jacobian's entries are polynomials in r, and its determinant one of
    degree ≤ 8, equal to 1 at 0. Its coefficients are recovered from :func:`distort_one` by
    Cauchy's formula: the discrete Fourier transform of its values on a circle of the complex
    r-plane, of radius ρ, the scale at which the distortion becomes of order one (so that the
    coefficients of ``q(t) = det`` at ``r = ρ t`` are of comparable size). The roots are the
    eigenvalues of the companion matrices; the smallest positive one is then refined by
    Newton steps on the determinant evaluated directly.

    The model is homogeneous: the distortion with ``D`` at ``ρ m`` is ``ρ`` times the one with
    ``(k1 ρ², k2 ρ⁴, p1 ρ, p2 ρ)`` at ``m``, with the same Jacobian. The determinant is therefore
    evaluated in ``t`` with these rescaled coefficients (all of order at most one), which keeps
    every intermediate finite whatever the size of ``D`` (e.g. ``p2 = −1e308``).
    """
    phi = np.ascontiguousarray(phi, dtype=float)
    n = phi.shape[0]
    # ρ: where the distortion's terms reach order one; at most 1e100
    rho = 1.0 / max(abs(k1) ** 0.5, abs(k2) ** 0.25, abs(p1), abs(p2), 1e-100)
    k1, k2, p1, p2 = k1 * rho * rho, k2 * rho * rho * rho * rho, p1 * rho, p2 * rho  # |·| ≤ 1
    nodes = np.exp(2j * math.pi * np.arange(_FOLD_NODES) / _FOLD_NODES)
    values = _det_along(k1, k2, p1, p2, phi, np.ascontiguousarray(np.broadcast_to(nodes, (n, _FOLD_NODES))))
    det = (np.fft.fft(values, axis=1)[:, : _FOLD_DEGREE + 1] / _FOLD_NODES).real  # ascending powers of t
    t = np.full(n, math.inf)
    scale = np.abs(det).max(axis=1)
    for k in range(n):
        coef = det[k]
        nz = np.flatnonzero(np.abs(coef) > 1e-14 * scale[k])
        deg = int(nz[-1]) if nz.size else 0
        if deg == 0:
            continue
        companion = np.zeros((deg, deg))
        companion[1:, :-1] = np.eye(deg - 1)
        companion[:, -1] = -coef[:deg] / coef[deg]
        roots = np.linalg.eigvals(companion)
        real = roots.real[(np.abs(roots.imag) <= 1e-9 * np.abs(roots)) & (roots.real > 0.0)]
        if real.size:
            t[k] = real.min()
    found = np.flatnonzero(np.isfinite(t))
    slope = det[found, 1:] * np.arange(1, _FOLD_DEGREE + 1)  # dq/dt
    for _ in range(_POLISH_STEPS):
        tk = t[found]
        q = _det_along(k1, k2, p1, p2, phi[found], tk[:, None].astype(np.complex128))[:, 0].real
        step = q / np.polynomial.polynomial.polyval(tk, slope.T, tensor=False)
        t[found] = np.where(np.abs(step) <= _POLISH_MAX * tk, tk - step, tk)
    return rho * t


def fold_radius(D: Coefficients) -> float:
    """Radius of the largest centred disc of the normalised plane on which ``det(dm_d/dm) > 0``
    (``inf``: the whole plane, e.g. without distortion).

    Radial distortion alone is rotationally symmetric: one direction decides, and the radius
    is the first positive root of ``1 + 3 k1 r² + 5 k2 r⁴``. With tangential terms the fold
    radius depends on the direction: its minimum over 360 directions is refined by a bounded
    scalar minimisation around the best one.
    """
    k1, k2, p1, p2 = (float(c) for c in D)
    if p1 == 0.0 and p2 == 0.0:
        return float(_fold_along(k1, k2, 0.0, 0.0, np.zeros(1))[0])
    phis = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    radii = _fold_along(k1, k2, p1, p2, phis)
    best = int(np.argmin(radii))
    if not math.isfinite(radii[best]):
        return math.inf
    step = phis[1] - phis[0]
    # Directions without a fold (radius inf) may lie in the bracket: a finite stand-in above the
    # best radius keeps the minimiser's arithmetic finite (inf − inf) without moving the minimum.
    cap = 4.0 * float(radii[best])
    found = minimize_scalar(
        lambda phi: min(float(_fold_along(k1, k2, p1, p2, np.array([phi]))[0]), cap),
        bounds=(phis[best] - step, phis[best] + step),
        method="bounded",
        options={"xatol": 1e-10},
    )
    return float(min(radii[best], found.fun))
