"""Least squares for stacks of small systems, vectorised over a leading batch axis.

Visual servoing solves one small system ``L x = e`` (``L`` is ``m × 6``) per trial and per
iteration. NumPy's batched LAPACK calls pay a fixed cost per matrix (an 8×6 SVD costs tens
of microseconds), and a NumPy-only Cholesky over the batch costs ~100 array operations,
which dominates a single run. The normal-equation solve is therefore one compiled loop
(Numba, the standard JIT compiler for NumPy code), cached on disk after its first use.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range

Array = NDArray[np.float64]

# The normal equations lose κ² ε: they are used only where σ_min/σ_max is certified above
# this (κ < 1000, so a relative error below ~1e-10); the rest take the SVD.
FAST_MIN_RATIO = 1e-3


@batch_kernel
def _normal_equations(A, b, rcond, x, bound, rank, nchunks):  # pragma: no cover
    """Per entry: Cholesky of ``AᵀA``, the solution of ``AᵀA x = Aᵀb`` and the certified
    lower bound ``1/(‖C⁻¹‖_F ‖A‖_F)`` of σ_min/σ_max (0 where the factorisation fails);
    ``rank`` is ``n`` where that bound exceeds ``rcond``, −1 where an SVD must decide."""
    n = A.shape[2]
    for chunk in numba.prange(nchunks):
        G = np.empty((n, n))
        C = np.empty((n, n))
        Ci = np.empty((n, n))
        g = np.empty(n)
        y = np.empty(n)
        for k in chunk_range(chunk, nchunks, A.shape[0]):
            _solve_one(A, b, rcond, x, bound, rank, k, G, C, Ci, g, y)


@numba.njit(cache=True, inline="always")
def _solve_one(A, b, rcond, x, bound, rank, k, G, C, Ci, g, y):  # pragma: no cover
    """Entry ``k`` of :func:`_normal_equations`, with scratch arrays ``G, C, Ci: (n, n)``, ``g, y: (n,)``."""
    m, n = A.shape[1], A.shape[2]
    # Row-outer accumulation: the 27 sums are independent, so they pipeline.
    G[:, :] = 0.0
    g[:] = 0.0
    for r in range(m):
        br = b[k, r]
        for i in range(n):
            ari = A[k, r, i]
            g[i] += ari * br
            for j in range(i + 1):
                G[i, j] += ari * A[k, r, j]
    a_f2 = 0.0
    for i in range(n):
        a_f2 += G[i, i]
    b_f2 = 0.0
    for r in range(m):
        b_f2 += b[k, r] * b[k, r]
    ok = a_f2 > 0.0 and np.isfinite(a_f2) and np.isfinite(b_f2)
    for j in range(n):
        if not ok:
            break
        d = G[j, j]
        for q in range(j):
            d -= C[j, q] * C[j, q]
        if not d > 1e-15 * a_f2:
            ok = False
            break
        cjj = np.sqrt(d)
        C[j, j] = cjj
        Ci[j, j] = 1.0 / cjj
        for i in range(j + 1, n):
            s = G[i, j]
            for q in range(j):
                s -= C[i, q] * C[j, q]
            C[i, j] = s * Ci[j, j]
    if not ok:
        bound[k] = 0.0
        rank[k] = -1
        return
    ci_f2 = 0.0
    for i in range(n):
        ci_f2 += Ci[i, i] * Ci[i, i]
        for j in range(i):
            s = 0.0
            for q in range(j, i):
                s += C[i, q] * Ci[q, j]
            Ci[i, j] = -s * Ci[i, i]
            ci_f2 += Ci[i, j] * Ci[i, j]
    bound[k] = 1.0 / np.sqrt(ci_f2 * a_f2)
    rank[k] = n if bound[k] > max(rcond, FAST_MIN_RATIO) else -1
    for i in range(n):  # C y = g
        s = g[i]
        for q in range(i):
            s -= C[i, q] * y[q]
        y[i] = s * Ci[i, i]
    for i in range(n - 1, -1, -1):  # Cᵀ x = y
        s = y[i]
        for q in range(i + 1, n):
            s -= C[q, i] * x[k, q]
        x[k, i] = s * Ci[i, i]


def lstsq(A: Array, b: Array, rcond: float = 1e-6) -> tuple[Array, Array, Array]:
    """Minimum-norm least-squares solutions ``x = A⁺ b`` for ``A: (..., m, n)``, ``b: (..., m)``.

    ``A⁺`` is the Moore–Penrose pseudo-inverse with the singular values below
    ``rcond · σ_max`` treated as zero (ViSP's and NumPy's convention). Returns
    ``(x: (..., n), rank: (...), sigma_ratio: (...))``: the numerical rank and σ_min/σ_max
    (exact where an SVD was taken, otherwise a certified lower bound).

    Systems go through the normal equations ``AᵀA x = Aᵀb`` when the certified bound
    ``σ_min/σ_max ≥ 1/(‖C⁻¹‖_F ‖A‖_F)`` (``AᵀA = C Cᵀ``) exceeds both ``rcond`` and
    :data:`FAST_MIN_RATIO`: then the thresholded pseudo-inverse is the plain left inverse and
    the two agree to ``κ² ε`` (below ~1e-10 relative). All others (ill-conditioned,
    rank-deficient, non-finite ``A`` or ``b``) take an exact SVD, in one batched call.
    """
    A = np.ascontiguousarray(A, dtype=float)
    batch = A.shape[:-2]
    m, n = A.shape[-2:]
    Af = A.reshape(-1, m, n)
    b = np.asarray(b, dtype=float)
    if b.shape[:-1] != batch:
        b = np.broadcast_to(b, batch + (m,))
    bf = np.ascontiguousarray(b).reshape(-1, m)
    nb = Af.shape[0]
    x, ratio, rank = np.empty((nb, n)), np.empty(nb), np.empty(nb, dtype=np.int64)
    _normal_equations(Af, bf, rcond, x, ratio, rank)
    if nb and rank.min() < 0:
        slow = np.flatnonzero(rank < 0)
        As, bs = Af[slow], bf[slow]
        finite = np.isfinite(As).all(axis=(1, 2)) & np.isfinite(bs).all(axis=1)
        U, s, Vt = np.linalg.svd(np.where(finite[:, None, None], As, 0.0), full_matrices=False)
        smax = s[:, 0]
        keep = s > rcond * smax[:, None]
        inv_s = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
        bs = np.where(finite[:, None], bs, 0.0)
        xs = np.einsum("bji,bj->bi", Vt, inv_s * np.einsum("bji,bj->bi", U, bs))
        x[slow] = np.where(finite[:, None], xs, np.nan)
        rank[slow] = np.where(finite, keep.sum(axis=1), 0)
        ratio[slow] = np.where(finite & (smax > 0), s[:, -1] / np.where(smax > 0, smax, 1.0), 0.0)
    return x.reshape(batch + (n,)), rank.reshape(batch), ratio.reshape(batch)
