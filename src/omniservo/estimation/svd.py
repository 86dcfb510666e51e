"""A compiled, batched right SVD: the singular values and right singular vectors of many small
matrices at once.

The homography DLT takes the null vector of a ``2N × 9`` system (or 9 × 9, zero-padded, for
N = 4) per trial. NumPy's batched LAPACK SVD costs ~30 µs per small matrix, which would dominate
a batch of 10⁴ trials; here each matrix is reduced by a Householder QR, then orthogonalised by a
one-sided Jacobi SVD, one compiled loop over the batch. The Jacobi method gives the small
singular values to high relative accuracy, which the rank and conditioning tests of the DLT
rely on.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def _svd_one(A, k, M, W, V, s, Vout):  # pragma: no cover - compiled
    """Singular values (descending) and right singular vectors of ``A[k]: (m, n)``.

    Householder QR reduces ``A[k]`` to ``R: (n, n)`` (zero rows below ``m`` when ``m < n``); a
    one-sided Jacobi SVD then orthogonalises the columns of ``R``: ``R V = U Σ``.
    Scratch: ``M: (m, n)``, ``W, V: (n, n)``.
    """
    m, n = A.shape[1], A.shape[2]
    M[:, :] = A[k]
    for j in range(min(m, n)):
        x0 = M[j, j]
        tail = 0.0
        for i in range(j + 1, m):
            tail += M[i, j] * M[i, j]
        nrm = math.sqrt(x0 * x0 + tail)
        if nrm == 0.0:
            continue
        alpha = -nrm if x0 > 0.0 else nrm
        v0 = x0 - alpha
        vv = v0 * v0 + tail
        if vv == 0.0:
            continue
        for c in range(j + 1, n):
            dot = v0 * M[j, c]
            for i in range(j + 1, m):
                dot += M[i, j] * M[i, c]
            f = 2.0 * dot / vv
            M[j, c] -= f * v0
            for i in range(j + 1, m):
                M[i, c] -= f * M[i, j]
        M[j, j] = alpha
    # W[p] is column p of R (rows of W are contiguous); V[p] the matching column of V.
    for i in range(n):
        for c in range(n):
            W[c, i] = M[i, c] if (i < m and c >= i) else 0.0
            V[c, i] = 1.0 if i == c else 0.0
    for _sweep in range(40):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                a = 0.0
                b = 0.0
                g = 0.0
                for i in range(n):
                    a += W[p, i] * W[p, i]
                    b += W[q, i] * W[q, i]
                    g += W[p, i] * W[q, i]
                if not abs(g) > 1e-15 * math.sqrt(a * b):
                    continue
                zeta = (b - a) / (2.0 * g)
                if not abs(zeta) < 1e150:  # rotation angle below 1e-150 (or g subnormal): done
                    continue
                rotated = True
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.hypot(1.0, zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for i in range(n):
                    wp, wq = W[p, i], W[q, i]
                    W[p, i] = c * wp - sn * wq
                    W[q, i] = sn * wp + c * wq
                    vp, vq = V[p, i], V[q, i]
                    V[p, i] = c * vp - sn * vq
                    V[q, i] = sn * vp + c * vq
        if not rotated:
            break
    for j in range(n):
        a = 0.0
        for i in range(n):
            a += W[j, i] * W[j, i]
        s[k, j] = math.sqrt(a)
    for j in range(n):  # selection sort, descending, carrying the columns of V
        best = j
        for q in range(j + 1, n):
            if s[k, q] > s[k, best]:
                best = q
        if best != j:
            s[k, j], s[k, best] = s[k, best], s[k, j]
            for i in range(n):
                V[j, i], V[best, i] = V[best, i], V[j, i]
    for j in range(n):
        for i in range(n):
            Vout[k, i, j] = V[j, i]


@batch_kernel
def _svd_kernel(A, s, Vout, nchunks):  # pragma: no cover - compiled
    """Per entry ``k``: ``s[k]`` (descending) and ``Vout[k]`` (columns) of ``A[k]``."""
    m, n = A.shape[1], A.shape[2]
    for chunk in numba.prange(nchunks):
        M = np.empty((m, n))
        W = np.empty((n, n))
        V = np.empty((n, n))
        for k in chunk_range(chunk, nchunks, A.shape[0]):
            _svd_one(A, k, M, W, V, s, Vout)


def right_svd(A: Array) -> tuple[Array, Array]:
    """Singular values ``(B, n)`` (descending) and right singular vectors ``(B, n, n)`` (columns)
    of ``A: (B, m, n)``; ``A`` must be finite."""
    A = np.ascontiguousarray(A, dtype=float)
    nb, _, n = A.shape
    s = np.empty((nb, n))
    V = np.empty((nb, n, n))
    if nb:
        _svd_kernel(A, s, V)
    return s, V
