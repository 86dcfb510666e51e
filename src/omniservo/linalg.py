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


_N = 6  # the kernel's column count, a compile-time constant: fixed loop bounds unroll


@numba.njit(cache=True, inline="always")
def normal_solve_one(A, b, use, nused, rcond, G, C, Ci, g, y, x):  # pragma: no cover - compiled
    """One system ``A: (m, 6)``, ``b: (m,)``: ``AᵀA x = Aᵀb`` restricted to the columns
    ``use: (6,)`` (``nused`` of them) by Cholesky, into ``x: (6,)``, with the scratch ``G``, ``C``,
    ``Ci`` ``(6, 6)`` and ``g``, ``y`` ``(6,)`` (compiled helper). Returns the certified lower bound
    ``1/(‖C⁻¹‖_F ‖A‖_F)`` of σ_min/σ_max (0 where the factorisation fails) and the rank: the
    number of used columns where that bound exceeds ``max(rcond, FAST_MIN_RATIO)``, −1 where an
    SVD must decide (``x`` is then not written)."""
    # unused columns become identity rows of G: the solve leaves them at 0
    for i in range(_N):
        g[i] = 0.0
        for j in range(i + 1):
            G[i, j] = 0.0
    bf = 0.0
    for r in range(A.shape[0]):
        br = b[r]
        bf += br * br
        for i in range(_N):
            ari = A[r, i]
            g[i] += ari * br
            for j in range(i + 1):
                G[i, j] += ari * A[r, j]
    af = 0.0
    for i in range(_N):
        if use[i]:
            af += G[i, i]
            continue
        g[i] = 0.0
        for j in range(_N):
            G[max(i, j), min(i, j)] = 0.0
        G[i, i] = 1.0
    ok = af > 0.0 and np.isfinite(af) and np.isfinite(bf)
    if ok:
        for j in range(_N):
            d = G[j, j]
            for q in range(j):
                d -= C[j, q] * C[j, q]
            if not d > 1e-15 * af:
                ok = False
                break
            cjj = np.sqrt(d)
            C[j, j] = cjj
            inv = 1.0 / cjj
            Ci[j, j] = inv
            for i in range(j + 1, _N):
                s = G[i, j]
                for q in range(j):
                    s -= C[i, q] * C[j, q]
                C[i, j] = s * inv
    if not ok:
        return 0.0, -1
    cf = 0.0  # ‖C⁻¹‖_F² over the used block (the unused one is the identity)
    for i in range(_N):
        if use[i]:
            cf += Ci[i, i] * Ci[i, i]
        for j in range(i):
            s = 0.0
            for q in range(j, i):
                s += C[i, q] * Ci[q, j]
            Ci[i, j] = -s * Ci[i, i]
            cf += Ci[i, j] * Ci[i, j]
    bound = 1.0 / np.sqrt(cf * af)
    rank = nused if bound > max(rcond, FAST_MIN_RATIO) else -1
    for i in range(_N):  # x = C⁻ᵀ C⁻¹ g
        s = 0.0
        for q in range(i + 1):
            s += Ci[i, q] * g[q]
        y[i] = s
    for i in range(_N):
        s = 0.0
        for q in range(i, _N):
            s += Ci[q, i] * y[q]
        x[i] = s
    return bound, rank


@batch_kernel
def _normal_equations(A, b, use, rcond, x, bound, rank, nchunks):  # pragma: no cover
    """Per entry ``k``: :func:`normal_solve_one` of ``A[k]``, ``b[k]`` into ``x[k]``, its bound
    and rank."""
    nused = 0
    for i in range(_N):
        nused += use[i]
    for chunk in numba.prange(nchunks):
        G = np.empty((_N, _N))
        C = np.empty((_N, _N))
        Ci = np.empty((_N, _N))
        g = np.empty(_N)
        y = np.empty(_N)
        for k in chunk_range(chunk, nchunks, A.shape[0]):
            bound[k], rank[k] = normal_solve_one(A[k], b[k], use, nused, rcond, G, C, Ci, g, y, x[k])


def _svd_solve(A: Array, b: Array, rcond: float) -> tuple[Array, NDArray[np.int64], Array]:
    """Thresholded pseudo-inverse solutions by SVD, ``A: (K, m, n)``, ``b: (K, m)``; non-finite
    systems give NaN and rank 0."""
    finite: NDArray[np.bool_] = np.asarray(np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=1))
    U, s, Vt = np.linalg.svd(np.where(finite[:, None, None], A, 0.0), full_matrices=False)
    smax = s[:, 0]
    keep = s > rcond * smax[:, None]
    inv_s = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    xs = np.einsum("bji,bj->bi", Vt, inv_s * np.einsum("bji,bj->bi", U, np.where(finite[:, None], b, 0.0)))
    x = np.where(finite[:, None], xs, np.nan)
    rank = np.where(finite, keep.sum(axis=1), 0)
    ratio = np.where(finite & (smax > 0), s[:, -1] / np.where(smax > 0, smax, 1.0), 0.0)
    return x, rank, ratio


def equilibrated_rank(A: Array, rcond: float = 1e-6) -> tuple[NDArray[np.int64], Array]:
    """Numerical rank and σ_min/σ_max ``(K,)`` of ``D_r A D_c`` for ``A: (K, m, n)``, where
    ``D_r`` scales every non-zero row and then ``D_c`` every non-zero column to unit norm.

    The rank of ``A`` does not change under non-singular diagonal scalings, but a relative
    threshold on its singular values does: one row 10⁶ times longer than the others (a Plücker
    ray whose point lies near its line's reference point, a feature in other units) puts
    σ_max at that row's scale, and the directions the other rows constrain fall under
    ``rcond · σ_max`` although they are well determined. After equilibration no row or
    column carries a scale, so the threshold judges the geometry only (row equilibration is
    within a factor √m of the best-conditioned row scaling, van der Sluis 1969).
    """
    A = np.asarray(A, dtype=float)
    rows = np.linalg.norm(A, axis=-1, keepdims=True)
    As = A / np.where(rows > 0, rows, 1.0)
    cols = np.linalg.norm(As, axis=-2, keepdims=True)
    As = As / np.where(cols > 0, cols, 1.0)
    s = np.linalg.svd(As, compute_uv=False)
    smax = s[:, 0]
    rank = (s > rcond * smax[:, None]).sum(axis=1) * (smax > 0)
    ratio = np.where(smax > 0, s[:, -1] / np.where(smax > 0, smax, 1.0), 0.0)
    return rank.astype(np.int64), ratio


def lstsq(
    A: Array,
    b: Array,
    rcond: float = 1e-6,
    columns: NDArray[np.bool_] | None = None,
    equilibrate: bool = False,
) -> tuple[Array, NDArray[np.int64], Array]:
    """Minimum-norm least-squares solutions ``x = A⁺ b`` for ``A: (..., m, n)``, ``b: (..., m)``.

    ``A⁺`` is the Moore–Penrose pseudo-inverse with the singular values below
    ``rcond · σ_max`` treated as zero (ViSP's and NumPy's convention). ``columns: (n,)``
    restricts the system to some columns of ``A`` (the others get 0 in ``x``). Returns
    ``(x: (..., n), rank: (...), sigma_ratio: (...))``: the numerical rank (of the used
    columns) and σ_min/σ_max (exact where an SVD was taken, otherwise a certified lower bound).

    Systems with up to six columns go through the normal equations ``AᵀA x = Aᵀb`` when the
    certified bound ``σ_min/σ_max ≥ 1/(‖C⁻¹‖_F ‖A‖_F)`` (``AᵀA = C Cᵀ``) exceeds both
    ``rcond`` and :data:`FAST_MIN_RATIO`: then the thresholded pseudo-inverse is the plain
    left inverse and the two agree to ``κ² ε`` (below ~1e-10 relative). All others
    (ill-conditioned, rank-deficient, non-finite ``A`` or ``b``, more columns) take an exact
    SVD, in one batched call.

    With ``equilibrate``, a system found rank-deficient this way is judged again on its
    row- and column-equilibrated matrix (:func:`equilibrated_rank`); where that one has full
    rank, ``x`` is the plain least-squares solution (no singular value dropped, a relative
    error of ``κ ε``) and ``rank``/``sigma_ratio`` are the equilibrated ones. Systems of full
    rank under ``rcond`` are untouched.
    """
    A = np.ascontiguousarray(A, dtype=float)
    batch = A.shape[:-2]
    m, n = A.shape[-2:]
    use = np.ones(n, dtype=bool) if columns is None else np.asarray(columns, dtype=bool)
    Af = A.reshape(-1, m, n)
    b = np.asarray(b, dtype=float)
    if b.shape[:-1] != batch:
        b = np.broadcast_to(b, batch + (m,))
    bf = np.ascontiguousarray(b).reshape(-1, m)
    nb = Af.shape[0]
    x = np.zeros((nb, n))
    if n <= _N:
        A6 = Af if n == _N else np.concatenate([Af, np.zeros((nb, m, _N - n))], axis=2)
        use6 = np.zeros(_N, dtype=np.int64)
        use6[:n] = use
        x6, ratio, rank = np.empty((nb, _N)), np.empty(nb), np.empty(nb, dtype=np.int64)
        _normal_equations(A6, bf, use6, rcond, x6, ratio, rank)
        x = x6 if n == _N else np.ascontiguousarray(x6[:, :n])
        slow = np.flatnonzero(rank < 0) if nb and rank.min() < 0 else None
    else:
        ratio, rank = np.zeros(nb), np.zeros(nb, dtype=np.int64)
        slow = np.arange(nb)
    if slow is not None and slow.size:
        cols = np.flatnonzero(use)
        xs, rank[slow], ratio[slow] = _svd_solve(Af[slow][:, :, cols], bf[slow], rcond)
        x[slow] = 0.0
        x[np.ix_(slow, cols)] = xs
    if equilibrate and nb:
        cols = np.flatnonzero(use)
        low = np.flatnonzero(rank < cols.size)  # usually none: no extra pass over the batch
        if low.size:
            low = low[np.isfinite(Af[low]).all(axis=(1, 2)) & np.isfinite(bf[low]).all(axis=1)]
        if low.size:
            r_eq, ratio_eq = equilibrated_rank(Af[low][:, :, cols], rcond)
            full = low[r_eq == cols.size]
            if full.size:
                xs, _, _ = _svd_solve(Af[full][:, :, cols], bf[full], 0.0)
                x[full] = 0.0
                x[np.ix_(full, cols)] = xs
                rank[full] = cols.size
                ratio[full] = ratio_eq[r_eq == cols.size]
    return x.reshape(batch + (n,)), rank.reshape(batch), ratio.reshape(batch)
