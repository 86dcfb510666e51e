"""Homography between two sets of viewing rays: DLT on the sphere and its refinement.

Conventions (DESIGN §4): with ``cMc* = (R, t)`` (``X = R X* + t``) and the target plane
``n*ᵀ X* = 1`` (‖n*‖ = 1/d*), ``H = R + t n*ᵀ`` and ``(ρ/ρ*) Xs = H Xs*`` for the unit rays
``Xs = X/‖X‖`` (current camera) and ``Xs* = X*/‖X*‖`` (reference camera). The rays may point
anywhere on the sphere (an omnidirectional camera sees behind its z = 0 plane), so nothing here
divides by a z coordinate: every equation is written on the sphere.

**Scale and sign.** An estimate is scaled so that its middle singular value is 1, which holds
for every ``R + t n*ᵀ``: with ``u = Rᵀt``, ``HᵀH = I + u n*ᵀ + n* uᵀ + ‖t‖² n* n*ᵀ`` is the identity
on the normal of span(u, n*), and on that plane ``HᵀH − I`` has determinant
``−(‖u‖²‖n*‖² − (uᵀn*)²) ≤ 0``, so its other two eigenvalues bracket 1. The sign makes
``Σᵢ Xsᵢᵀ H Xs*ᵢ > 0`` (the ratio ρ/ρ* is positive). ``det H = 1 + n*ᵀ Rᵀ t`` is then positive
exactly when both camera centres are on the same side of the plane.

**DLT.** Each pair gives ``P(Xsᵢ) H Xs*ᵢ = 0`` with ``P(x) = I − x xᵀ``: two equations
``eₖᵀ H Xs*ᵢ = 0`` for the orthonormal basis ``(e₁, e₂)`` of the tangent plane at ``Xsᵢ``
(:func:`~omniservo.geometry.tangent_basis`, the same for z = +0.0 and −0.0), the
rows ``eₖ ⊗ Xs*ᵢ`` of a ``2N × 9`` system. Its Gram matrix ``Σᵢ P(Xsᵢ) ⊗ Xs*ᵢ Xs*ᵢᵀ`` is the
one of the three cross-product rows ``[Xsᵢ]× (I ⊗ Xs*ᵢᵀ)``, so it is the same least-squares
problem with a third fewer rows and no choice of "which two rows" (the planar-camera choice
fails where a coordinate of the ray vanishes). Each point's block has both singular values
equal to 1: on the sphere every point already has the same weight.

*Normalisation: none, on purpose.* Hartley's normalisation of planar points translates them to
their centroid and scales them, so that the algebraic error is not dominated by the homogeneous
coordinate. On the sphere (i) the "translation" is a rotation of each ray set, an orthogonal
change of the unknowns (``H ↦ Q H Q*ᵀ``) that leaves the singular values of the system, hence
its conditioning and its solution, unchanged; (ii) the rays are already of unit length, and the
algebraic residual of a point is exactly ``‖H Xs*ᵢ‖ sin θᵢ = (ρᵢ/ρ*ᵢ) sin θᵢ`` — the angular error
θᵢ weighted by the ratio of depths, i.e. already close to the geometric error. An anisotropic
scaling (whitening each set's second moment, the spherical analogue of Hartley's scaling, tried
for this module) does lower σ₉/σ₈ for rays in a small cap, but it distorts that weighting: on
20 noisy points in caps of 3°–80° radius it made the DLT estimate and its angular residual
worse in every case (e.g. 3° cap: median max-abs error of H 2.7e-2 vs 1.9e-2). So the DLT works
on the unit rays as given.

The null vector comes from the SVD of the ``2N × 9`` system (or 9 × 9, zero-padded, for N = 4),
taken per trial by the compiled :func:`~omniservo.estimation.svd.right_svd`.

**Refinement** (``refine=True``): Levenberg–Marquardt on the chordal residual
``Xsᵢ − normalize(H Xs*ᵢ)`` (``‖·‖ = 2 sin(θᵢ/2) = θᵢ + O(θᵢ³)`` for the angle θᵢ between the
measured and the predicted ray; unlike a tangent-plane residual it tells a ray from its
antipode), with the scale of H fixed by a gauge row,
steps accepted only where they lower the cost. The reported residual is the exact RMS angle
``θᵢ = atan2(‖Xsᵢ × H Xs*ᵢ‖, Xsᵢᵀ H Xs*ᵢ)``.

**Status** (:class:`~omniservo.status.Status`: at most one bit per trial, in an ``int8`` word),
checked in this order:

- ``OK`` (0).
- ``TOO_FEW_PAIRS``: fewer than 4 usable points. A point is usable where the mask is true and
  both rays are finite and non-zero (inputs are renormalised to unit length).
- ``COLLINEAR``: all usable points but at most one lie on one great circle (their rays are
  coplanar through the sphere centre, within :data:`COLLINEAR_TOL` radians), in the current or
  in the reference set. H is then not determined (a one-parameter family fits).
- ``ILL_CONDITIONED``: the DLT null space is not one-dimensional: ``σ₈ ≤ RANK_TOL σ₁``
  (numerically rank-deficient, e.g. repeated points), or ``σ₉/σ₈ > CONDITION_MAX`` (the best and
  the second-best solutions fit about as well — the noise is as large as the geometric
  information; e.g. a near-degenerate layout with noise, or unrelated ray sets).
- ``NEGATIVE_DET``: ``det H ≤ 0`` after normalisation: the camera crossed the plane.
- ``NO_CONSENSUS`` (RANSAC only, :mod:`omniservo.estimation.ransac`): fewer than 4 inliers.

H is the identity for ``TOO_FEW_PAIRS``, ``COLLINEAR``, ``ILL_CONDITIONED`` and
``NO_CONSENSUS`` (never NaN, never an exception for degenerate geometry); for ``NEGATIVE_DET`` it
is the estimate itself (a valid homography of a camera behind the plane), but the status is in
:data:`~omniservo.status.INVALID`: the task function of a camera across the plane is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.estimation.svd import right_svd
from omniservo.geometry import tangent_basis, unit
from omniservo.status import Status, status_message

Array = NDArray[np.float64]

MIN_POINTS = 4
"""Point pairs a homography needs (and the size of a RANSAC sample)."""
COLLINEAR_TOL = 1e-9
"""Largest sine of the angle between a ray and a great circle for the ray to count as on it:
numerical exactness (round-off on unit vectors is ~1e-16); nearly degenerate layouts with
noise are caught by :data:`CONDITION_MAX` instead."""
RANK_TOL = 1e-10
"""The DLT system is rank-deficient (null space ≥ 2-D) where ``σ₈ ≤ RANK_TOL · σ₁``."""
CONDITION_MAX = 0.5
"""``ILL_CONDITIONED`` where ``σ₉/σ₈`` exceeds this: the perturbation bound ~σ₉/(σ₈ − σ₉) on
the angle of the null vector (Wedin) then exceeds 1, i.e. the data do not single out one H.
Noisy good data sit far below (N = 5–50 rays, 1e-3 rad noise: ~1e-2)."""

OK_MESSAGE = "The homography was estimated."
"""The sentence of :func:`~omniservo.status.status_message` for a zero status word."""


def transfer_angles(H: Array, x: Array, xr: Array) -> Array:
    """Angles (rad) between ``x: (..., N, 3)`` and ``H xr`` for ``H: (..., 3, 3)`` → ``(..., N)``."""
    y = xr @ np.swapaxes(H, -1, -2)
    return np.arctan2(np.linalg.norm(np.cross(x, y), axis=-1), np.sum(x * y, axis=-1))


def prepare_rays(
    Xs: ArrayLike, Xs_ref: ArrayLike, mask: ArrayLike | None
) -> tuple[Array, Array, NDArray[np.bool_], tuple[int, ...]]:
    """``Xs, Xs_ref: (..., N, 3)`` and ``mask: (..., N)`` broadcast and flattened to unit rays
    ``(B, N, 3)`` (unusable points zeroed), the usable-point mask ``(B, N)`` and the batch shape."""
    Xs = np.asarray(Xs, dtype=float)
    Xs_ref = np.asarray(Xs_ref, dtype=float)
    if Xs.ndim < 2 or Xs.shape[-1] != 3 or Xs_ref.ndim < 2 or Xs_ref.shape[-1] != 3:
        raise ValueError(f"rays must be (..., N, 3), got {Xs.shape} and {Xs_ref.shape}")
    shape = np.broadcast_shapes(Xs.shape, Xs_ref.shape)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        shape = np.broadcast_shapes(shape, mask.shape + (3,))
    batch, n = shape[:-2], shape[-2]
    nb = math.prod(batch)
    x = np.broadcast_to(Xs, shape).reshape(nb, n, 3)
    xr = np.broadcast_to(Xs_ref, shape).reshape(nb, n, 3)
    used = np.isfinite(x).all(-1) & np.isfinite(xr).all(-1)
    if mask is not None:
        used &= np.broadcast_to(mask, shape[:-1]).reshape(nb, n)
    x, xr = unit(np.where(used[..., None], x, 0.0)), unit(np.where(used[..., None], xr, 0.0))
    used &= (np.abs(x).sum(-1) > 0.0) & (np.abs(xr).sum(-1) > 0.0)
    x, xr = np.where(used[..., None], x, 0.0), np.where(used[..., None], xr, 0.0)
    return x, xr, used, batch


def _on_one_great_circle(x: Array, used: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``(B,)``: do all used rays of ``x: (B, N, 3)`` but at most one lie on one great circle?

    Such a circle holds at least 3 of the first 4 used rays, hence two of them that are not
    parallel: its normal is one of the 6 cross products of pairs among those 4 (pairs closer
    than 1e-6 rad are skipped). Needs ≥ 4 used rays per entry.
    """
    if x.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    first = np.argsort(~used, axis=1, kind="stable")[:, :MIN_POINTS]
    p = np.take_along_axis(x, first[..., None], axis=1)  # (B, 4, 3)
    ia, ib = np.triu_indices(MIN_POINTS, 1)
    m = np.cross(p[:, ia], p[:, ib])  # (B, 6, 3)
    mn = np.linalg.norm(m, axis=-1)
    valid = mn > 1e-6
    m = m / np.where(valid, mn, 1.0)[..., None]
    on = (np.abs(np.einsum("bcj,bnj->bcn", m, x)) <= COLLINEAR_TOL) & used[:, None, :]
    off = used.sum(1)[:, None] - on.sum(-1)
    return (valid & (off <= 1)).any(axis=1)


def _dlt(x: Array, xr: Array, used: NDArray[np.bool_]) -> tuple[Array, Array, NDArray[np.bool_]]:
    """DLT: ``H (B, 3, 3)`` (‖H‖_F = 1), ``condition (B,)`` and the ill-conditioned flags ``(B,)``.
    ``x, xr: (B, N, 3)`` unit (zero where unused)."""
    nb, n = used.shape
    w = used.astype(float)
    e1, e2 = tangent_basis(x)
    rows = np.stack([e1, e2], axis=2)[..., :, None] * xr[:, :, None, None, :]  # (B, N, 2, 3, 3)
    A = (rows * w[:, :, None, None, None]).reshape(nb, 2 * n, 9)
    if 2 * n < 9:
        A = np.concatenate([A, np.zeros((nb, 9 - 2 * n, 9))], axis=1)
    s, V = right_svd(A)
    H = V[:, :, 8].reshape(nb, 3, 3)
    s1, s8, s9 = s[:, 0], s[:, 7], s[:, 8]
    rank_def = ~(s8 > RANK_TOL * s1)
    condition = np.where(rank_def, 1.0, s9 / np.where(rank_def, 1.0, s8))
    return H, condition, rank_def | (condition > CONDITION_MAX)


@numba.njit(cache=True, inline="always")
def _cost_one(h, x, xr, w, k):  # pragma: no cover - compiled
    """``Σᵢ wᵢ ‖xᵢ − normalize(H xrᵢ)‖²`` for trial ``k``, ``h: (9,)`` row-major."""
    cost = 0.0
    for i in range(x.shape[1]):
        if w[k, i] == 0.0:
            continue
        a0, a1, a2 = xr[k, i, 0], xr[k, i, 1], xr[k, i, 2]
        y0 = h[0] * a0 + h[1] * a1 + h[2] * a2
        y1 = h[3] * a0 + h[4] * a1 + h[5] * a2
        y2 = h[6] * a0 + h[7] * a1 + h[8] * a2
        ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        inv = 1.0 / ny if ny > 0.0 else 0.0
        r0, r1, r2 = x[k, i, 0] - y0 * inv, x[k, i, 1] - y1 * inv, x[k, i, 2] - y2 * inv
        cost += w[k, i] * (r0 * r0 + r1 * r1 + r2 * r2)
    return cost


@numba.njit(cache=True, inline="always")
def _cholesky(C, n):  # pragma: no cover - compiled
    """In-place lower Cholesky factor of ``C[:n, :n]`` (lower triangle read); False if not PD."""
    for j in range(n):
        dj = C[j, j]
        for q in range(j):
            dj -= C[j, q] * C[j, q]
        if not dj > 0.0:
            return False
        dj = math.sqrt(dj)
        C[j, j] = dj
        for i in range(j + 1, n):
            v = C[i, j]
            for q in range(j):
                v -= C[i, q] * C[j, q]
            C[i, j] = v / dj
    return True


@numba.njit(cache=True, inline="always")
def _cholesky_solve(C, z, n):  # pragma: no cover - compiled
    """Solve ``L Lᵀ y = z`` in place (``z[:n]`` the right-hand side on entry, ``y`` on exit) with
    the lower factor ``L = C[:n, :n]`` of :func:`_cholesky`: forward, then back substitution."""
    for i in range(n):
        v = z[i]
        for q in range(i):
            v -= C[i, q] * z[q]
        z[i] = v / C[i, i]
    for i in range(n - 1, -1, -1):
        v = z[i]
        for q in range(i + 1, n):
            v -= C[q, i] * z[q]
        z[i] = v / C[i, i]


@numba.njit(cache=True, inline="always")
def _lm_one(h, x, xr, w, k, iterations, tol, mu, G, C, g, hn, z, P):  # pragma: no cover - compiled
    """Levenberg–Marquardt on the chordal cost for trial ``k`` from ``h: (9,)`` (row-major H,
    ‖h‖ = 1), in place; scratch ``G, C: (9, 9)``, ``g, hn, z: (9,)``, ``P: (3, 3)``.

    With ``ŷ = y/‖y‖``, ``y = H xr``, ``P = I − ŷŷᵀ``: the residual ``x − ŷ`` has the Jacobian
    ``−(P/‖y‖) ⊗ xrᵀ`` in the row-major ``vec(H)``, so ``JᵀJ = Σ (P/‖y‖²) ⊗ xr xrᵀ`` and
    ``Jᵀr = −Σ (P x/‖y‖) ⊗ xr``. The normal equations get the gauge term ``s h hᵀ`` (no step
    along the scale of H) and the damping ``μ s I``, ``s = tr(JᵀJ)/9``; a step is kept only
    where it lowers the cost, μ ÷ 10 if so, × 10 if not (from ``mu``; 1e-3 here). At most
    ``iterations`` steps; with ``tol > 0`` it stops early once a step is shorter than ``tol``
    (a stationary point: the remaining steps would move h by round-off only).
    """
    n = x.shape[1]
    cost = _cost_one(h, x, xr, w, k)
    for _it in range(iterations):
        G[:, :] = 0.0  # JᵀJ, lower triangle
        g[:] = 0.0
        for i in range(n):
            wi = w[k, i]
            if wi == 0.0:
                continue
            a0, a1, a2 = xr[k, i, 0], xr[k, i, 1], xr[k, i, 2]
            y0 = h[0] * a0 + h[1] * a1 + h[2] * a2
            y1 = h[3] * a0 + h[4] * a1 + h[5] * a2
            y2 = h[6] * a0 + h[7] * a1 + h[8] * a2
            ny2 = y0 * y0 + y1 * y1 + y2 * y2
            if not ny2 > 0.0:
                continue
            ny = math.sqrt(ny2)
            y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
            d = y0 * x[k, i, 0] + y1 * x[k, i, 1] + y2 * x[k, i, 2]
            px = (x[k, i, 0] - d * y0, x[k, i, 1] - d * y1, x[k, i, 2] - d * y2)
            yy = (y0, y1, y2)
            aa = (a0, a1, a2)
            for b in range(3):
                for c in range(3):
                    P[b, c] = ((1.0 if b == c else 0.0) - yy[b] * yy[c]) * wi / ny2
            for b in range(3):
                gb = -wi * px[b] / ny
                for l in range(3):
                    g[3 * b + l] += gb * aa[l]
                    for c in range(b + 1):  # the lower triangle, all the Cholesky reads
                        pbc = P[b, c] * aa[l]
                        for m in range(3 if c < b else l + 1):
                            G[3 * b + l, 3 * c + m] += pbc * aa[m]
        s = 0.0
        for j in range(9):
            s += G[j, j]
        s /= 9.0
        if not s > 0.0:
            break
        for i in range(9):  # Cholesky of G + s h hᵀ + μ s I (lower triangle)
            for j in range(i + 1):
                C[i, j] = G[i, j] + s * h[i] * h[j] + (mu * s if i == j else 0.0)
        ok = _cholesky(C, 9)
        step = 0.0
        if ok:
            for i in range(9):
                z[i] = -g[i]
            _cholesky_solve(C, z, 9)  # C Cᵀ δ = −g (δ stored in z)
            nrm = 0.0
            for j in range(9):
                hn[j] = h[j] + z[j]
                nrm += hn[j] * hn[j]
                step += z[j] * z[j]
            nrm = math.sqrt(nrm)
            ok = nrm > 0.0 and np.isfinite(nrm)
        if ok:
            for j in range(9):
                hn[j] /= nrm
            cn = _cost_one(hn, x, xr, w, k)
            ok = cn < cost
        if ok:
            h[:] = hn
            cost = cn
            mu = max(mu * 0.1, 1e-12)
        else:
            mu = min(mu * 10.0, 1e8)
        if tol > 0.0 and math.sqrt(step) < tol:
            break


@batch_kernel
def _lm_kernel(H, x, xr, w, iterations, out, nchunks):  # pragma: no cover - compiled
    """:func:`_lm_one` per trial; ``out[k]`` is the refined H (‖H‖_F = 1)."""
    for chunk in numba.prange(nchunks):
        G = np.empty((9, 9))
        C = np.empty((9, 9))
        g = np.empty(9)
        h = np.empty(9)
        hn = np.empty(9)
        z = np.empty(9)
        P = np.empty((3, 3))
        for k in chunk_range(chunk, nchunks, H.shape[0]):
            nrm = 0.0
            for j in range(9):
                h[j] = H[k, j // 3, j % 3]
                nrm += h[j] * h[j]
            nrm = math.sqrt(nrm)
            if not (nrm > 0.0 and np.isfinite(nrm)):
                out[k] = H[k]
                continue
            for j in range(9):
                h[j] /= nrm
            _lm_one(h, x, xr, w, k, iterations, 0.0, 1e-3, G, C, g, hn, z, P)
            for j in range(9):
                out[k, j // 3, j % 3] = h[j]


def _refine(H: Array, x: Array, xr: Array, w: Array, iterations: int) -> Array:
    """Refined ``H (B, 3, 3)`` (‖H‖_F = 1) from :func:`_lm_kernel`."""
    out = np.empty_like(H)
    if H.shape[0]:
        _lm_kernel(
            np.ascontiguousarray(H),
            np.ascontiguousarray(x),
            np.ascontiguousarray(xr),
            np.ascontiguousarray(w),
            int(iterations),
            out,
        )
    return out


def normalize_homography(H: ArrayLike, Xs: ArrayLike | None = None, Xs_ref: ArrayLike | None = None) -> Array:
    """Scale ``H: (..., 3, 3)`` to middle singular value 1 and fix its sign.

    The sign makes ``Σᵢ Xsᵢᵀ H Xs*ᵢ > 0`` when the rays ``Xs, Xs_ref: (..., N, 3)`` are given
    (zero rows contribute nothing), else ``det H > 0``; where that sum is 0 the determinant
    decides. A matrix whose middle singular value is below 1e-12 of the largest (no homography
    of a plane: rank ≤ 1) is divided by the largest instead; the zero matrix is returned as is.
    """
    H = np.asarray(H, dtype=float)
    batch = H.shape[:-2]
    flat = H.reshape(-1, 3, 3)
    finite = np.isfinite(flat).all(axis=(1, 2))
    s, _ = right_svd(np.where(finite[:, None, None], flat, 0.0))
    s1, s2 = s[:, 0], s[:, 1]
    div = np.where(s2 > 1e-12 * s1, s2, np.where(s1 > 0, s1, 1.0))
    div = np.where(finite, div, 1.0)
    out = flat / div[:, None, None]
    det = np.linalg.det(out)
    sign = np.where(det < 0, -1.0, 1.0)
    if Xs is not None and Xs_ref is not None:
        Xs, Xs_ref = np.asarray(Xs, dtype=float), np.asarray(Xs_ref, dtype=float)
        n = np.broadcast_shapes(Xs.shape, Xs_ref.shape)[-2]
        x = np.broadcast_to(Xs, batch + (n, 3)).reshape(flat.shape[0], n, 3)
        xr = np.broadcast_to(Xs_ref, batch + (n, 3)).reshape(flat.shape[0], n, 3)
        dots = np.einsum("bni,bij,bnj->b", x, out, xr)
        sign = np.where(dots > 0, 1.0, np.where(dots < 0, -1.0, sign))
    return (out * sign[:, None, None]).reshape(H.shape)


@dataclass(frozen=True)
class HomographyEstimate:
    """Result of :func:`estimate_homography` for a batch ``(...)`` of trials.

    ``H (..., 3, 3)``: normalised estimate (identity where no estimate); ``status (...)``: the
    :class:`~omniservo.status.Status` word (int8); ``residual (...)``: RMS angle (rad) between
    ``Xs`` and ``H Xs*`` over the used points (0 where there are none); ``condition (...)``:
    ``σ₉/σ₈`` of the DLT system in [0, 1] — 0 for an exact fit, 1 where the system is
    rank-deficient or there are too few points; ``n_used (...)``: number of usable points.
    """

    H: Array
    status: NDArray[np.int8]
    residual: Array
    condition: Array
    n_used: NDArray[np.int64]

    def message(self, b: int | tuple[int, ...] | None = None) -> str:
        """A sentence for trial ``b``'s status (``b`` indexes the batch; ``None`` if unbatched)."""
        code = self.status[()] if b is None else self.status[b]
        return status_message(code, OK_MESSAGE)


def estimate_homography(
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    mask: ArrayLike | None = None,
    refine: bool = True,
    *,
    iterations: int = 5,
) -> HomographyEstimate:
    """Homography ``H`` with ``Xs ∝ H Xs*`` per trial, by DLT on the sphere and refinement.

    ``Xs: (..., N, 3)`` current rays, ``Xs_ref: (..., N, 3)`` or ``(N, 3)`` reference rays
    (unit, or any non-zero length: they are renormalised), ``mask: (..., N)`` usable points
    (non-finite or zero rays are dropped as well). ``refine`` runs ``iterations`` LM steps on the
    chordal residual. Batches broadcast; no Python loop over trials or points. The status
    bits, thresholds and method are described in the module docstring.
    """
    x, xr, used, batch = prepare_rays(Xs, Xs_ref, mask)
    nb = x.shape[0]
    n_used = used.sum(1)
    status = np.zeros(nb, dtype=np.int8)
    status[n_used < MIN_POINTS] = Status.TOO_FEW_PAIRS
    cand = np.flatnonzero(status == Status.OK)
    if cand.size:
        degen = _on_one_great_circle(x[cand], used[cand]) | _on_one_great_circle(xr[cand], used[cand])
        status[cand[degen]] = Status.COLLINEAR
    H = np.broadcast_to(np.eye(3), (nb, 3, 3)).copy()
    condition = np.ones(nb)
    run = np.flatnonzero(status == Status.OK)
    if run.size:
        xs, xrs, us = x[run], xr[run], used[run]
        Hd, cond, ill = _dlt(xs, xrs, us)
        condition[run] = cond
        status[run[ill]] = Status.ILL_CONDITIONED
        keep = ~ill
        Hk = Hd[keep]
        xk, xrk, wk = xs[keep], xrs[keep], us[keep].astype(float)
        Hk = normalize_homography(Hk, xk, xrk)
        if refine and Hk.shape[0]:
            Hk = normalize_homography(_refine(Hk, xk, xrk, wk, iterations), xk, xrk)
        good = run[keep]
        H[good] = Hk
        status[good[np.linalg.det(Hk) <= 0.0]] = Status.NEGATIVE_DET
    w = used.astype(float)
    th = np.where(used, transfer_angles(H, x, xr), 0.0)
    residual = np.sqrt(np.einsum("bn,bn->b", w, th * th) / np.maximum(n_used, 1))
    return HomographyEstimate(
        H=H.reshape(batch + (3, 3)),
        status=status.reshape(batch),
        residual=residual.reshape(batch),
        condition=condition.reshape(batch),
        n_used=n_used.reshape(batch),
    )
