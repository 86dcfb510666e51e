"""The homography of :func:`~omniservo.estimation.homography.estimate_homography` in one compiled
pass per trial, for the servo loop: the same DLT on the sphere, the same normalisation and the
same refinement routine, without the batched SVD of the ``2N × 9`` system. H is the
homography ``R + t n*ᵀ`` of Benhimane–Malis eq. (10) between the reference and current rays.

*Exact fits only.* The pass handles the trials whose rays an H fits to ``σ₉ ≤ 10⁻⁶ √tr G``
(noise-free simulation, the servo loop's usual case). On noisy rays the reference's five
damped refinement steps stop before convergence, and their result moves by up to ~10⁻⁸ when
the starting vector moves by round-off; no other DLT can reproduce it to 10⁻¹², so those
trials are handed to the reference estimator and get its exact result.

*DLT by inverse iteration.* The DLT's null vector is the eigenvector of the smallest eigenvalue
of the Gram matrix ``G = AᵀA = Σᵢ P(Xsᵢ) ⊗ Xs*ᵢ Xs*ᵢᵀ`` (``P(x) = I − x xᵀ``, row-major
``vec(H)``; see :mod:`omniservo.estimation.homography`). Here ``G (9 × 9)`` is accumulated
directly from the rays and its null vector found by inverse iteration on ``G + εI`` (one
Cholesky factorisation, a few triangular solves), instead of a Jacobi SVD of ``A``. The vector
(accurate to ~ε‖G‖/σ₈², forming G squares the condition) seeds the reference's refinement
routine run with its damping at the floor — Gauss–Newton steps, quadratically convergent on an
exact fit — until a step is shorter than :data:`STEP_TOL`. The result agrees with the
reference estimator to ~10⁻¹² relative (both reach the exact H); the final scaling to middle
singular value 1 uses the closed-form eigenvalues of ``HᵀH``.

*Conditioning without the SVD.* The reference estimator flags ``ILL_CONDITIONED`` where
``σ₉/σ₈ > CONDITION_MAX`` or ``σ₈ ≤ RANK_TOL σ₁``. For the unit vector ``h`` found, the
Rayleigh quotient bounds ``σ₉² ≤ hᵀGh``, and by the interlacing theorem the smallest eigenvalue
``μ`` of ``G`` restricted to ``h⊥`` bounds ``σ₈² ≥ μ``. The kernel proves ``μ > τ`` for
``τ = max(hᵀGh / (0.8 CONDITION_MAX)², 10⁻¹² tr G)`` by a Cholesky factorisation of
``G − τI + (τ + tr G) h hᵀ`` (positive definite only if ``μ > τ``); since ``σ₁² ≤ tr G``, both
tests of the reference estimator then pass with a margin. Every trial the kernel cannot
certify — fewer than 4 usable points, rays near one great circle (a looser test than
:data:`~omniservo.estimation.homography.COLLINEAR_TOL`), the bound not proved, inverse
iteration not converged, ``det H`` near 0, noisy rays — is handed to the reference estimator, whose status
and H it then returns: the statuses are exactly the reference's.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.estimation.homography import (
    CONDITION_MAX,
    MIN_POINTS,
    _cholesky,
    _cholesky_solve,
    _lm_one,
    estimate_homography,
)
from omniservo.status import Status

Array = NDArray[np.float64]
__all__ = ["STEP_TOL", "estimate_homography_fast"]

STEP_TOL = 1e-9
"""The refinement stops once a step of the unit-norm ``vec(H)`` is shorter than this: the next
Gauss–Newton step on an exact fit would be ~κ·10⁻¹⁸, round-off."""
_CERTIFY = 0.8 * CONDITION_MAX  # σ₉/σ₈ the kernel certifies (a margin under the threshold)
_RANK_FLOOR = 1e-12  # σ₈² ≥ 1e-12 tr G: far above the reference's RANK_TOL² and above round-off
_LOOSE_COLLINEAR = 1e-7  # the great-circle test, loosened: a superset of the reference's
_EXACT_FIT = 1e-6  # σ₉/√tr G up to which the refinement converges within its steps
_NEGATIVE = int(Status.NEGATIVE_DET)


@numba.njit(cache=True, inline="always")
def _near_great_circle(x, n):  # pragma: no cover - compiled
    """Could the first ``n`` rays of ``x: (1, N, 3)`` (all used) fail the reference's
    great-circle test? A superset of :func:`~omniservo.estimation.homography._on_one_great_circle`:
    its normals from pairs of the first 4 rays, with looser tolerances."""
    for a in range(MIN_POINTS - 1):
        for b in range(a + 1, MIN_POINTS):
            m0 = x[0, a, 1] * x[0, b, 2] - x[0, a, 2] * x[0, b, 1]
            m1 = x[0, a, 2] * x[0, b, 0] - x[0, a, 0] * x[0, b, 2]
            m2 = x[0, a, 0] * x[0, b, 1] - x[0, a, 1] * x[0, b, 0]
            mn = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
            if not mn > 0.5e-6:
                continue
            off = 0
            for i in range(n):
                d = (m0 * x[0, i, 0] + m1 * x[0, i, 1] + m2 * x[0, i, 2]) / mn
                if not abs(d) <= _LOOSE_COLLINEAR:
                    off += 1
            if off <= 1:
                return True
    return False


@numba.njit(cache=True, inline="always")
def _rayleigh(G, h):  # pragma: no cover - compiled
    """``hᵀ G h`` for the symmetric ``G: (9, 9)`` given by its lower triangle, ``h: (9,)``."""
    r = 0.0
    for i in range(9):
        off = 0.0
        for j in range(i):
            off += G[i, j] * h[j]
        r += h[i] * (G[i, i] * h[i] + 2.0 * off)
    return r


@numba.njit(cache=True, inline="always")
def _fix_sign(h, x, xr, n):  # pragma: no cover - compiled
    """The sign of :func:`~omniservo.estimation.homography.normalize_homography` applied to
    ``h: (9,)`` in place (``Σᵢ xᵢᵀ H xrᵢ > 0``, else ``det H > 0``); returns ``det H`` after."""
    det = (
        h[0] * (h[4] * h[8] - h[5] * h[7])
        - h[1] * (h[3] * h[8] - h[5] * h[6])
        + h[2] * (h[3] * h[7] - h[4] * h[6])
    )
    sign = -1.0 if det < 0.0 else 1.0
    dots = 0.0
    for i in range(n):
        for a in range(3):
            ya = h[3 * a] * xr[0, i, 0] + h[3 * a + 1] * xr[0, i, 1] + h[3 * a + 2] * xr[0, i, 2]
            dots += x[0, i, a] * ya
    if dots > 0.0:
        sign = 1.0
    elif dots < 0.0:
        sign = -1.0
    for j in range(9):
        h[j] *= sign
    return det * sign


@numba.njit(cache=True, inline="always")
def _middle_singular_value(h):  # pragma: no cover - compiled
    """The middle singular value of ``H`` (``h: (9,)``, row-major): the square root of the middle
    eigenvalue of ``HᵀH``, in closed form (the trigonometric solution of its characteristic
    cubic); NaN where the eigenvalues are not well separated from 0 (the caller then falls back)."""
    a00 = h[0] * h[0] + h[3] * h[3] + h[6] * h[6]
    a11 = h[1] * h[1] + h[4] * h[4] + h[7] * h[7]
    a22 = h[2] * h[2] + h[5] * h[5] + h[8] * h[8]
    a01 = h[0] * h[1] + h[3] * h[4] + h[6] * h[7]
    a02 = h[0] * h[2] + h[3] * h[5] + h[6] * h[8]
    a12 = h[1] * h[2] + h[4] * h[5] + h[7] * h[8]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    if not p > 1e-300:
        return math.sqrt(q)
    b00, b11, b22 = (a00 - q) / p, (a11 - q) / p, (a22 - q) / p
    b01, b02, b12 = a01 / p, a02 / p, a12 / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
    phi = math.acos(min(1.0, max(-1.0, r))) / 3.0
    e1 = q + 2.0 * p * math.cos(phi)
    e3 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    e2 = 3.0 * q - e1 - e3
    if not e2 > 1e-12 * e1:
        return math.nan
    return math.sqrt(e2)


@numba.njit(cache=True, inline="always")
def fast_one(X, Xr, mask, iterations, x, xr, w, G, C, g, h, hn, z, P, H):  # pragma: no cover - compiled
    """One trial: the rays ``X: (N, 3)``, ``mask: (N,)`` against ``Xr: (N, 3)``, with the scratch
    ``x``, ``xr`` ``(1, N, 3)``, ``w (1, N)``, ``G``, ``C`` ``(9, 9)``, ``g``, ``h``, ``hn``, ``z``
    ``(9,)`` and ``P (3, 3)`` (compiled helper). Returns ``(certified, status)``: where certified,
    ``H: (3, 3)`` is written and ``status`` is OK or NEGATIVE_DET; elsewhere the reference
    estimator must decide."""
    n_all = X.shape[0]
    n = 0  # the used rays, unit, packed at the front
    for i in range(n_all):
        if not mask[i]:
            continue
        a0, a1, a2 = X[i, 0], X[i, 1], X[i, 2]
        b0, b1, b2 = Xr[i, 0], Xr[i, 1], Xr[i, 2]
        na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        nb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if not (na > 0.0 and nb > 0.0 and np.isfinite(na) and np.isfinite(nb)):
            continue
        x[0, n, 0], x[0, n, 1], x[0, n, 2] = a0 / na, a1 / na, a2 / na
        xr[0, n, 0], xr[0, n, 1], xr[0, n, 2] = b0 / nb, b1 / nb, b2 / nb
        n += 1
    for i in range(n, n_all):
        w[0, i] = 0.0
        for c in range(3):
            x[0, i, c] = 0.0
            xr[0, i, c] = 0.0
    for i in range(n):
        w[0, i] = 1.0
    if n < MIN_POINTS or _near_great_circle(x, n) or _near_great_circle(xr, n):
        return False, 0
    # G = Σ P(x) ⊗ xr xrᵀ, row-major vec(H): G[3a+b, 3c+d] = P[a,c] xr_b xr_d (lower
    # triangle: all the Cholesky factorisations and the Rayleigh quotient read)
    G[:, :] = 0.0
    for i in range(n):
        for a in range(3):
            for c in range(a + 1):
                pac = (1.0 if a == c else 0.0) - x[0, i, a] * x[0, i, c]
                for b in range(3):
                    pb = pac * xr[0, i, b]
                    for d in range(3 if c < a else b + 1):
                        G[3 * a + b, 3 * c + d] += pb * xr[0, i, d]
    tr = 0.0
    for j in range(9):
        tr += G[j, j]
    eps = 1e-14 * tr
    for i in range(9):
        for j in range(i + 1):
            C[i, j] = G[i, j] + (eps if i == j else 0.0)
    if not _cholesky(C, 9):
        return False, 0
    for j in range(9):  # seed: the identity, tilted off any special direction
        h[j] = (1.0 if j % 4 == 0 else 0.0) + 0.01 * (j + 1)
    converged = False
    for _it in range(12):
        for j in range(9):  # (G + εI) z = h by the two triangular solves
            z[j] = h[j]
        _cholesky_solve(C, z, 9)
        nz = 0.0
        dot = 0.0
        for j in range(9):
            nz += z[j] * z[j]
            dot += z[j] * h[j]
        nz = math.sqrt(nz)
        if not (nz > 0.0 and np.isfinite(nz)):
            break
        sgn = 1.0 if dot >= 0.0 else -1.0
        change = 0.0
        for j in range(9):
            v = sgn * z[j] / nz
            change += (v - h[j]) * (v - h[j])
            h[j] = v
        if _it == 1:  # h is near the null vector already: are the rays a near-exact fit?
            r = _rayleigh(G, h)
            if r > 4.0 * _EXACT_FIT * _EXACT_FIT * tr:
                break
        if _it > 0 and change < 1e-26:
            converged = True
            break
    if not converged:
        return False, 0
    r = _rayleigh(G, h)  # ≥ σ₉²
    if r > _EXACT_FIT * _EXACT_FIT * tr:
        return False, 0  # noisy rays: the reference's five steps end mid-way, let it decide
    tau = max(r / (_CERTIFY * _CERTIFY), _RANK_FLOOR * tr)
    for i in range(9):
        for j in range(i + 1):
            C[i, j] = G[i, j] + (tau + tr) * h[i] * h[j] - (tau if i == j else 0.0)
    if not _cholesky(C, 9):
        return False, 0
    _fix_sign(h, x, xr, n)  # the reference's normalisation, up to the scale
    _lm_one(h, x, xr, w, 0, iterations, STEP_TOL, 1e-12, G, C, g, hn, z, P)
    s2 = _middle_singular_value(h)
    if not (s2 > 0.0 and np.isfinite(s2)):
        return False, 0
    for j in range(9):
        h[j] /= s2
    det = _fix_sign(h, x, xr, n)
    if not abs(det) > 1e-9:
        return False, 0
    for j in range(9):
        H[j // 3, j % 3] = h[j]
    return True, _NEGATIVE if det <= 0.0 else 0


@numba.njit(cache=True, inline="always")
def fast_scratch(n):  # pragma: no cover - compiled
    """The scratch arrays of :func:`fast_one` for ``n`` rays: ``(x, xr, w, G, C, g, h, hn, z, P)``."""
    return (
        np.empty((1, n, 3)), np.empty((1, n, 3)), np.ones((1, n)), np.empty((9, 9)), np.empty((9, 9)),
        np.empty(9), np.empty(9), np.empty(9), np.empty(9), np.empty((3, 3)),
    )  # fmt: skip


@batch_kernel
def _fast_kernel(X, Xr, mask, iterations, H, status, fallback, nchunks):  # pragma: no cover - compiled
    """Per trial ``k`` of ``X: (B, N, 3)``, ``mask: (B, N)`` against ``Xr: (N, 3)``: ``H[k]``,
    ``status[k]`` (OK or NEGATIVE_DET) or ``fallback[k]`` (not certified; H, status unset)."""
    for chunk in numba.prange(nchunks):
        x, xr, w, G, C, g, h, hn, z, P = fast_scratch(X.shape[1])
        for k in chunk_range(chunk, nchunks, X.shape[0]):
            ok, code = fast_one(X[k], Xr, mask[k], iterations, x, xr, w, G, C, g, h, hn, z, P, H[k])
            fallback[k] = not ok
            if ok:
                status[k] = code


def estimate_homography_fast(
    Xs: ArrayLike, Xs_ref: ArrayLike, mask: ArrayLike | None = None, *, iterations: int = 5
) -> tuple[Array, NDArray[np.int8], NDArray[np.bool_]]:
    """``H: (B, 3, 3)`` and its status word ``(B,)`` as
    :func:`~omniservo.estimation.homography.estimate_homography` (``refine=True``) gives them
    for the current rays ``Xs: (B, N, 3)`` against the reference rays ``Xs_ref: (N, 3)`` (one
    set for the batch; any non-zero length) and the usable points ``mask: (B, N)``; the third
    output marks the trials the compiled pass could not certify and the reference estimator
    solved (see the module docstring). ``iterations``: at most this many refinement steps."""
    X = np.ascontiguousarray(Xs, dtype=float)
    Xr = np.ascontiguousarray(Xs_ref, dtype=float)
    if X.ndim != 3 or X.shape[-1] != 3 or Xr.shape != X.shape[1:]:
        raise ValueError(f"rays must be (B, N, 3) and (N, 3), got {X.shape} and {Xr.shape}")
    nb, n = X.shape[:2]
    m = np.ones((nb, n), dtype=bool) if mask is None else np.ascontiguousarray(mask, dtype=bool)
    H = np.empty((nb, 3, 3))
    status = np.zeros(nb, dtype=np.int8)
    fallback = np.ones(nb, dtype=bool)
    if nb:
        _fast_kernel(X, Xr, m, int(iterations), H, status, fallback)
    rows = np.flatnonzero(fallback)
    if rows.size:
        est = estimate_homography(X[rows], Xr, mask=m[rows], refine=True, iterations=iterations)
        H[rows], status[rows] = est.H, est.status
    return H, status, fallback
