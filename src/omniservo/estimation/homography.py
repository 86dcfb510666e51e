"""Homography between two sets of viewing rays: normalised DLT, refinement, RANSAC.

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
``eₖᵀ H Xs*ᵢ = 0`` for an orthonormal basis ``(e₁, e₂)`` of the tangent plane at ``Xsᵢ``, the
rows ``eₖ ⊗ Xs*ᵢ`` of a ``2N × 9`` system. Its Gram matrix ``Σᵢ P(Xsᵢ) ⊗ Xs*ᵢ Xs*ᵢᵀ`` is the
one of the three cross-product rows ``[Xsᵢ]× (I ⊗ Xs*ᵢᵀ)``, so it is the same least-squares
problem with a third fewer rows and no choice of "which two rows" (the planar-camera choice
fails where a coordinate of the ray vanishes). Each point's block has both singular values
equal to 1: on the sphere every point already has the same weight.

*Normalisation.* Hartley's normalisation translates the image points to their centroid and
scales them. On the sphere the "translation" is a rotation, and a rotation of either ray set is
an orthogonal change of the unknowns (``H ↦ Q H Q*ᵀ``): it leaves the singular values of the
system — hence its conditioning — unchanged and brings nothing. What does matter is the
anisotropy of a *concentrated* ray set: rays within a small cap of angular radius α look like
planar points of spread α around a dominant axis, and the DLT conditioning degrades like 1/α².
Each set is therefore *whitened*: with its second-moment matrix ``S = (1/N) Σ x xᵀ = L Lᵀ``
(Cholesky), the rays become ``x' = L⁻¹x/‖L⁻¹x‖`` (second moment ∝ I), the DLT is solved for
``H' = L⁻¹ H L*``, and ``H = L H' L*⁻¹``. For rays spread over the sphere ``S ≈ I/3`` and this
is nearly the identity; for a cap it is Hartley's scaling, without a centroid to choose (which
would be undefined for rays all around the sphere). ``S`` gets a ridge of
:data:`WHITEN_RIDGE` so the stretch is bounded (≤ 1/√ridge).

The null vector comes from the SVD of the ``2N × 9`` system (or 9 × 9, zero-padded, for N = 4),
taken per trial by a compiled Householder QR followed by a one-sided Jacobi SVD: NumPy's batched
LAPACK SVD costs ~30 µs per small matrix, which would dominate a batch of 10⁴ trials, and
the Jacobi method gives the small singular values to high relative accuracy.

**Refinement** (``refine=True``): Levenberg–Marquardt on the chordal residual
``Xsᵢ − normalize(H Xs*ᵢ)`` (``‖·‖ = 2 sin(θᵢ/2)`` for the angle θᵢ between the measured and
the predicted ray, the angular error to third order), with the scale of H fixed by a gauge row,
steps accepted only where they lower the cost. The reported residual is the exact RMS angle
``θᵢ = atan2(‖Xsᵢ × H Xs*ᵢ‖, Xsᵢᵀ H Xs*ᵢ)``.

**Status codes** (``int8``, per trial), checked in this order:

- :data:`OK` (0).
- :data:`TOO_FEW_POINTS` (1): fewer than 4 usable points. A point is usable where the mask is
  true and both rays are finite and non-zero (inputs are renormalised to unit length).
- :data:`COLLINEAR` (2): all usable points but at most one lie on one great circle (their rays
  are coplanar through the sphere centre, within :data:`COLLINEAR_TOL` radians), in the current
  or in the reference set. H is then not determined (a one-parameter family fits).
- :data:`ILL_CONDITIONED` (3): the DLT null space is not one-dimensional: ``σ₈ ≤ RANK_TOL σ₁``
  (numerically rank-deficient, e.g. repeated points), or ``σ₉/σ₈ > CONDITION_MAX`` (the best and
  the second-best solutions fit about as well — the noise is as large as the geometric
  information; e.g. a near-degenerate layout with noise, or unrelated ray sets).
- :data:`NEGATIVE_DET` (4): ``det H ≤ 0`` after normalisation: the camera crossed the plane.
- :data:`NO_CONSENSUS` (5, RANSAC only): fewer than 4 inliers.

H is the identity for ``TOO_FEW_POINTS``, ``COLLINEAR``, ``ILL_CONDITIONED`` and
``NO_CONSENSUS`` (never NaN, never an exception for degenerate geometry); for ``NEGATIVE_DET`` it
is the estimate itself (a valid homography of a camera behind the plane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.linalg import lstsq

Array = NDArray[np.float64]

OK = 0
TOO_FEW_POINTS = 1
COLLINEAR = 2
ILL_CONDITIONED = 3
NEGATIVE_DET = 4
NO_CONSENSUS = 5

MIN_POINTS = 4
COLLINEAR_TOL = 1e-9
"""Largest sine of the angle between a ray and a great circle for the ray to count as on it:
numerical exactness (round-off on unit vectors is ~1e-16); nearly degenerate layouts with
noise are caught by :data:`CONDITION_MAX` instead."""
RANK_TOL = 1e-10
"""The DLT system is rank-deficient (null space ≥ 2-D) where ``σ₈ ≤ RANK_TOL · σ₁``."""
CONDITION_MAX = 0.5
"""``ILL_CONDITIONED`` where ``σ₉/σ₈`` exceeds this: the null vector is then determined to no
better than ~σ₉/(σ₈ − σ₉) ≳ 1 rad (Wedin's bound), i.e. not at all."""
WHITEN_RIDGE = 1e-6
"""Ridge added to the rays' second-moment matrix (trace 1) before whitening."""

_MESSAGES = {
    OK: "The homography was estimated.",
    TOO_FEW_POINTS: "Fewer than 4 usable point pairs: a homography needs at least 4.",
    COLLINEAR: (
        "The points are degenerate: all but at most one of them lie on one great circle of the "
        "sphere (coplanar rays through its centre), so the homography is not determined."
    ),
    ILL_CONDITIONED: (
        "The homography is ill-conditioned: the two smallest singular values of the DLT system "
        "are too close, so its solution is not unique."
    ),
    NEGATIVE_DET: ("det(H) ≤ 0: the camera has crossed the target plane (the two views see opposite sides)."),
    NO_CONSENSUS: "RANSAC found no consensus: fewer than 4 points agree with any homography.",
}


def status_message(status: int) -> str:
    """A sentence explaining a status code."""
    return _MESSAGES.get(int(status), f"Unknown status code {int(status)}.")


# ----------------------------------------------------------------------------- compiled SVD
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
    for i in range(n):
        for c in range(n):
            W[i, c] = M[i, c] if (i < m and c >= i) else 0.0
            V[i, c] = 1.0 if i == c else 0.0
    for _sweep in range(40):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                a = 0.0
                b = 0.0
                g = 0.0
                for i in range(n):
                    a += W[i, p] * W[i, p]
                    b += W[i, q] * W[i, q]
                    g += W[i, p] * W[i, q]
                if not abs(g) > 1e-15 * math.sqrt(a * b):
                    continue
                rotated = True
                zeta = (b - a) / (2.0 * g)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.hypot(1.0, zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for i in range(n):
                    wp, wq = W[i, p], W[i, q]
                    W[i, p] = c * wp - sn * wq
                    W[i, q] = sn * wp + c * wq
                    vp, vq = V[i, p], V[i, q]
                    V[i, p] = c * vp - sn * vq
                    V[i, q] = sn * vp + c * vq
        if not rotated:
            break
    for j in range(n):
        a = 0.0
        for i in range(n):
            a += W[i, j] * W[i, j]
        s[k, j] = math.sqrt(a)
    for j in range(n):  # selection sort, descending, carrying the columns of V
        best = j
        for q in range(j + 1, n):
            if s[k, q] > s[k, best]:
                best = q
        if best != j:
            s[k, j], s[k, best] = s[k, best], s[k, j]
            for i in range(n):
                V[i, j], V[i, best] = V[i, best], V[i, j]
    Vout[k, :, :] = V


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


def _right_svd(A: Array) -> tuple[Array, Array]:
    """Singular values ``(B, n)`` (descending) and right singular vectors ``(B, n, n)`` (columns)
    of ``A: (B, m, n)``; ``A`` must be finite."""
    A = np.ascontiguousarray(A, dtype=float)
    nb, _, n = A.shape
    s = np.empty((nb, n))
    V = np.empty((nb, n, n))
    if nb:
        _svd_kernel(A, s, V)
    return s, V


# ----------------------------------------------------------------------------- helpers
def _unit(v: Array) -> Array:
    """``v/‖v‖`` along the last axis; zero (or non-finite-norm) vectors give zero."""
    nrm = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = (nrm > 0.0) & np.isfinite(nrm)
    return np.where(ok, v / np.where(ok, nrm, 1.0), 0.0)


def _tangent_basis(x: Array) -> tuple[Array, Array]:
    """Orthonormal ``e₁, e₂: (..., 3)`` completing unit ``x: (..., 3)`` to a right-handed basis.

    Branch-free (Duff et al. 2017): with ``s = sign(z)``, ``a = −1/(s + z)``, ``b = x y a``:
    ``e₁ = (1 + s x² a, s b, −s x)``, ``e₂ = (b, s + y² a, −y)``; defined on the whole sphere.
    """
    px, py, pz = x[..., 0], x[..., 1], x[..., 2]
    s = np.copysign(1.0, pz)
    a = -1.0 / (s + pz)
    b = px * py * a
    e1 = np.stack([1.0 + s * px * px * a, s * b, -s * px], axis=-1)
    e2 = np.stack([b, s + py * py * a, -py], axis=-1)
    return e1, e2


def _angles(H: Array, x: Array, xr: Array) -> Array:
    """Angles (rad) between ``x: (..., N, 3)`` and ``H xr`` for ``H: (..., 3, 3)`` → ``(..., N)``."""
    y = xr @ np.swapaxes(H, -1, -2)
    return np.arctan2(np.linalg.norm(np.cross(x, y), axis=-1), np.sum(x * y, axis=-1))


def _prepare(
    Xs: ArrayLike, Xs_ref: ArrayLike, mask: ArrayLike | None
) -> tuple[Array, Array, NDArray[np.bool_], tuple[int, ...]]:
    """Broadcast, flatten to ``(B, N, 3)``, renormalise; unusable points are zeroed."""
    Xs = np.asarray(Xs, dtype=float)
    Xs_ref = np.asarray(Xs_ref, dtype=float)
    if Xs.ndim < 2 or Xs.shape[-1] != 3 or Xs_ref.ndim < 2 or Xs_ref.shape[-1] != 3:
        raise ValueError(f"rays must be (..., N, 3), got {Xs.shape} and {Xs_ref.shape}")
    shape = np.broadcast_shapes(Xs.shape, Xs_ref.shape)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        shape = np.broadcast_shapes(shape, mask.shape + (3,))
    batch, n = shape[:-2], shape[-2]
    x = np.broadcast_to(Xs, shape).reshape(-1, n, 3)
    xr = np.broadcast_to(Xs_ref, shape).reshape(-1, n, 3)
    used = np.isfinite(x).all(-1) & np.isfinite(xr).all(-1)
    if mask is not None:
        used &= np.broadcast_to(mask, shape[:-1]).reshape(-1, n)
    x, xr = _unit(np.where(used[..., None], x, 0.0)), _unit(np.where(used[..., None], xr, 0.0))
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


def _whitening(x: Array, w: Array) -> tuple[Array, Array]:
    """Cholesky factor ``L`` of the rays' second moment (+ridge) and ``L⁻¹``, both ``(B, 3, 3)``."""
    cnt = np.maximum(w.sum(1), 1.0)
    S = np.einsum("bn,bni,bnj->bij", w, x, x) / cnt[:, None, None]
    tr = np.trace(S, axis1=1, axis2=2)
    S = S + (WHITEN_RIDGE * np.where(tr > 0, tr, 1.0))[:, None, None] * np.eye(3)
    a = np.sqrt(S[:, 0, 0])
    b = S[:, 1, 0] / a
    d = S[:, 2, 0] / a
    c = np.sqrt(S[:, 1, 1] - b * b)
    e = (S[:, 2, 1] - b * d) / c
    f = np.sqrt(S[:, 2, 2] - d * d - e * e)
    z = np.zeros_like(a)
    L = np.stack([np.stack([a, z, z], -1), np.stack([b, c, z], -1), np.stack([d, e, f], -1)], -2)
    Li = np.stack(
        [
            np.stack([1.0 / a, z, z], -1),
            np.stack([-b / (a * c), 1.0 / c, z], -1),
            np.stack([(b * e - c * d) / (a * c * f), -e / (c * f), 1.0 / f], -1),
        ],
        -2,
    )
    return L, Li


def _dlt(x: Array, xr: Array, used: NDArray[np.bool_]) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Whitened DLT: ``H (B, 3, 3)`` (unnormalised), ``condition (B,)`` and the ill-conditioned
    flags ``(B,)``. ``x, xr: (B, N, 3)`` unit (zero where unused)."""
    nb, n = used.shape
    w = used.astype(float)
    L, Li = _whitening(x, w)
    _, Lri = _whitening(xr, w)
    xw = _unit(x @ np.swapaxes(Li, 1, 2))
    xrw = _unit(xr @ np.swapaxes(Lri, 1, 2))
    e1, e2 = _tangent_basis(xw)
    rows = np.stack([e1, e2], axis=2)[..., :, None] * xrw[:, :, None, None, :]  # (B, N, 2, 3, 3)
    A = (rows * w[:, :, None, None, None]).reshape(nb, 2 * n, 9)
    if 2 * n < 9:
        A = np.concatenate([A, np.zeros((nb, 9 - 2 * n, 9))], axis=1)
    s, V = _right_svd(A)
    Hw = V[:, :, 8].reshape(nb, 3, 3)
    H = L @ Hw @ Lri
    s1, s8, s9 = s[:, 0], s[:, 7], s[:, 8]
    rank_def = ~(s8 > RANK_TOL * s1)
    condition = np.where(rank_def, 1.0, s9 / np.where(rank_def, 1.0, s8))
    return H, condition, rank_def | (condition > CONDITION_MAX)


def _chordal_cost(H: Array, x: Array, xr: Array, w: Array) -> Array:
    r = x - _unit(xr @ np.swapaxes(H, 1, 2))
    return np.einsum("bn,bni,bni->b", w, r, r)


def _refine(H: Array, x: Array, xr: Array, w: Array, iterations: int) -> Array:
    """Levenberg–Marquardt on ``Σ wᵢ ‖xᵢ − normalize(H xrᵢ)‖²`` (batched, per-trial damping)."""
    nb, n = w.shape
    eye = np.eye(3)
    H = H / np.linalg.norm(H, axis=(1, 2), keepdims=True)
    cost = _chordal_cost(H, x, xr, w)
    mu = np.full(nb, 1e-3)
    for _ in range(iterations):
        y = xr @ np.swapaxes(H, 1, 2)
        ny = np.maximum(np.linalg.norm(y, axis=-1), 1e-300)
        yh = y / ny[..., None]
        r = (x - yh) * w[..., None]
        P = (eye - yh[..., :, None] * yh[..., None, :]) * (w / ny)[..., None, None]
        J = (-P[..., :, :, None] * xr[:, :, None, None, :]).reshape(nb, 3 * n, 9)
        scale = np.maximum(np.einsum("bij,bij->b", J, J) / 9.0, 1e-300)
        h = H.reshape(nb, 9)
        gauge = (np.sqrt(scale)[:, None] * h)[:, None, :]  # ‖h‖ = 1
        damp = np.sqrt(mu * scale)[:, None, None] * np.eye(9)
        A = np.concatenate([J, gauge, damp], axis=1)
        rhs = np.concatenate([-r.reshape(nb, 3 * n), np.zeros((nb, 10))], axis=1)
        delta = lstsq(A, rhs)[0]
        Hn = (h + np.where(np.isfinite(delta), delta, 0.0)).reshape(nb, 3, 3)
        Hn = Hn / np.linalg.norm(Hn, axis=(1, 2), keepdims=True)
        cn = _chordal_cost(Hn, x, xr, w)
        better = cn < cost
        H = np.where(better[:, None, None], Hn, H)
        cost = np.where(better, cn, cost)
        mu = np.clip(np.where(better, mu * 0.1, mu * 10.0), 1e-12, 1e8)
    return H


# ----------------------------------------------------------------------------- public API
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
    s, _ = _right_svd(np.where(finite[:, None, None], flat, 0.0))
    s1, s2 = s[:, 0], s[:, 1]
    div = np.where(s2 > 1e-12 * s1, s2, np.where(s1 > 0, s1, 1.0))
    div = np.where(finite, div, 1.0)
    out = flat / div[:, None, None]
    det = np.linalg.det(out)
    sign = np.where(det < 0, -1.0, 1.0)
    if Xs is not None and Xs_ref is not None:
        Xs, Xs_ref = np.asarray(Xs, dtype=float), np.asarray(Xs_ref, dtype=float)
        n = np.broadcast_shapes(Xs.shape, Xs_ref.shape)[-2]
        x = np.broadcast_to(Xs, batch + (n, 3)).reshape(-1, n, 3)
        xr = np.broadcast_to(Xs_ref, batch + (n, 3)).reshape(-1, n, 3)
        dots = np.einsum("bni,bij,bnj->b", x, out, xr)
        sign = np.where(dots > 0, 1.0, np.where(dots < 0, -1.0, sign))
    return (out * sign[:, None, None]).reshape(H.shape)


@dataclass(frozen=True)
class HomographyEstimate:
    """Result of :func:`estimate_homography` for a batch ``(...)`` of trials.

    ``H (..., 3, 3)``: normalised estimate (identity where no estimate); ``status (...)``: int8
    code; ``residual (...)``: RMS angle (rad) between ``Xs`` and ``H Xs*`` over the used points
    (0 where there are none); ``condition (...)``: ``σ₉/σ₈`` of the (whitened) DLT system in
    [0, 1] — 0 for an exact fit, 1 where the system is rank-deficient or there are too few
    points; ``n_used (...)``: number of usable points.
    """

    H: Array
    status: NDArray[np.int8]
    residual: Array
    condition: Array
    n_used: NDArray[np.int64]

    def message(self, b: int | tuple[int, ...] | None = None) -> str:
        """A sentence for trial ``b``'s status (``b`` indexes the batch; ``None`` if unbatched)."""
        code = self.status[()] if b is None else self.status[b]
        return status_message(int(code))


def estimate_homography(
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    mask: ArrayLike | None = None,
    refine: bool = True,
    *,
    iterations: int = 5,
) -> HomographyEstimate:
    """Homography ``H`` with ``Xs ∝ H Xs*`` per trial, by whitened DLT and refinement.

    ``Xs: (..., N, 3)`` current rays, ``Xs_ref: (..., N, 3)`` or ``(N, 3)`` reference rays
    (unit, or any non-zero length: they are renormalised), ``mask: (..., N)`` usable points
    (non-finite or zero rays are dropped as well). ``refine`` runs ``iterations`` LM steps on the
    chordal residual. Batches broadcast; no Python loop over trials or points. The status
    codes, thresholds and method are described in the module docstring.
    """
    x, xr, used, batch = _prepare(Xs, Xs_ref, mask)
    nb = x.shape[0]
    n_used = used.sum(1)
    status = np.zeros(nb, dtype=np.int8)
    status[n_used < MIN_POINTS] = TOO_FEW_POINTS
    cand = np.flatnonzero(status == OK)
    if cand.size:
        degen = _on_one_great_circle(x[cand], used[cand]) | _on_one_great_circle(xr[cand], used[cand])
        status[cand[degen]] = COLLINEAR
    H = np.broadcast_to(np.eye(3), (nb, 3, 3)).copy()
    condition = np.ones(nb)
    run = np.flatnonzero(status == OK)
    if run.size:
        xs, xrs, us = x[run], xr[run], used[run]
        Hd, cond, ill = _dlt(xs, xrs, us)
        condition[run] = cond
        status[run[ill]] = ILL_CONDITIONED
        keep = ~ill
        Hk = Hd[keep]
        xk, xrk, wk = xs[keep], xrs[keep], us[keep].astype(float)
        Hk = normalize_homography(Hk, xk, xrk)
        if refine and Hk.shape[0]:
            Hk = normalize_homography(_refine(Hk, xk, xrk, wk, iterations), xk, xrk)
        good = run[keep]
        H[good] = Hk
        status[good[np.linalg.det(Hk) <= 0.0]] = NEGATIVE_DET
    w = used.astype(float)
    th = np.where(used, _angles(H, x, xr), 0.0)
    residual = np.sqrt(np.einsum("bn,bn->b", w, th * th) / np.maximum(n_used, 1))
    return HomographyEstimate(
        H=H.reshape(batch + (3, 3)),
        status=status.reshape(batch),
        residual=residual.reshape(batch),
        condition=condition.reshape(batch),
        n_used=n_used.reshape(batch),
    )


# ----------------------------------------------------------------------------- RANSAC
@dataclass(frozen=True)
class RansacResult:
    """Result of :func:`ransac_homography` (or, with a leading batch axis on every field, of
    :func:`ransac_homography_batch`).

    ``H (3, 3)`` normalised (identity unless ``status`` is OK or NEGATIVE_DET), ``inliers (N,)``,
    ``status`` (codes of the module, plus :data:`NO_CONSENSUS`), ``trials_run`` (minimal samples
    drawn, degenerate ones included), ``residual`` (RMS angle in rad over the inliers).
    """

    H: Array
    inliers: NDArray[np.bool_]
    status: int | NDArray[np.int8]
    trials_run: int | NDArray[np.int64]
    residual: float | Array

    def message(self, b: int | None = None) -> str:
        """A sentence for the status (of trial ``b`` for a batched result)."""
        code = self.status if b is None else np.asarray(self.status)[b]
        return status_message(int(code))


_SAMPLE = MIN_POINTS
_EVAL_BLOCK = 1 << 18  # hypotheses × points evaluated at once


def _sample_subsets(rng: np.random.Generator, n: int, k: int) -> NDArray[np.int64]:
    """``k`` uniform 4-subsets of ``range(n)`` (Floyd's algorithm, vectorised over samples)."""
    out = np.empty((k, _SAMPLE), dtype=np.int64)
    for col, j in enumerate(range(n - _SAMPLE, n)):
        t = rng.integers(0, j + 1, size=k)
        taken = (out[:, :col] == t[:, None]).any(axis=1)
        out[:, col] = np.where(taken, j, t)
    return out


def _trials_needed(ratio: float, confidence: float) -> float:
    """Samples needed to draw one all-inlier sample with probability ``confidence``."""
    p = ratio**_SAMPLE
    if p >= 1.0:
        return 1.0
    if p <= 0.0:
        return math.inf
    return math.log1p(-confidence) / math.log1p(-p)


def ransac_homography(
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    threshold: float = 2e-3,
    confidence: float = 0.999,
    max_trials: int = 2000,
    seed: int = 0,
    mask: ArrayLike | None = None,
) -> RansacResult:
    """Robust homography from ``Xs, Xs_ref: (N, 3)`` rays with outliers.

    Minimal samples of 4 points (uniform, ``numpy.random.default_rng(seed)``), drawn in growing
    batches; each batch is solved at once by :func:`estimate_homography` without refinement,
    degenerate samples (any status but OK/NEGATIVE_DET) are skipped, and so are hypotheses for
    which one of their own 4 points has ``Xsᵀ H Xs* ≤ 0`` (its ray would be behind). Every
    hypothesis is scored on all points at once (MSAC: ``Σ min(θᵢ², threshold²)``, θᵢ the angle
    between ``Xsᵢ`` and ``H Xs*ᵢ``, so a point with ``Xsᵢᵀ H Xs*ᵢ ≤ 0`` is an outlier); inliers have
    ``θᵢ < threshold`` (radians). Sampling stops after ``log(1 − confidence)/log(1 − w⁴)``
    samples for the best inlier ratio ``w`` so far, or ``max_trials``. The best hypothesis's
    inliers are refit (DLT + refinement), the inliers recomputed once with that fit, and, if
    they changed, refit again: the returned H is the fit to the returned inliers.
    """
    x, xr, used, _ = _prepare(np.asarray(Xs, dtype=float)[None], np.asarray(Xs_ref, dtype=float)[None], mask)
    x, xr, used = x[0], xr[0], used[0]
    n_all = used.shape[0]
    idx = np.flatnonzero(used)
    n = idx.size
    eye = np.eye(3)
    none = np.zeros(n_all, dtype=bool)
    if n < MIN_POINTS:
        return RansacResult(eye, none, TOO_FEW_POINTS, 0, 0.0)
    xu, xru = x[idx], xr[idx]
    rng = np.random.default_rng(seed)
    thr2 = float(threshold) ** 2
    best_cost, best_count, best_inl = math.inf, 0, None
    trials, needed, batch = 0, math.inf, 32
    while trials < min(needed, max_trials):
        k = int(min(batch, max_trials - trials, max(needed - trials, 1)))
        batch = min(2 * batch, 1024)
        samples = _sample_subsets(rng, n, k)
        trials += k
        est = estimate_homography(xu[samples], xru[samples], refine=False)
        ok = (est.status == OK) | (est.status == NEGATIVE_DET)
        Hs, sm = est.H[ok], samples[ok]
        if Hs.shape[0]:
            own = np.einsum("kni,kij,knj->kn", xu[sm], Hs, xru[sm])
            Hs = Hs[(own > 0.0).all(axis=1)]
        step = max(1, _EVAL_BLOCK // n)
        for s0 in range(0, Hs.shape[0], step):
            th = _angles(Hs[s0 : s0 + step], xu, xru)  # (K, n)
            cost = np.minimum(th * th, thr2).sum(axis=1)
            j = int(np.argmin(cost))
            if cost[j] < best_cost:
                best_cost, best_inl = float(cost[j]), th[j] < threshold
                best_count = int(best_inl.sum())
        if best_count:
            needed = _trials_needed(best_count / n, confidence)
    if best_inl is None or best_count < MIN_POINTS:
        # No usable sample: say why when the whole set is degenerate.
        whole = int(estimate_homography(xu, xru, refine=False).status)
        why = whole if whole in (COLLINEAR, ILL_CONDITIONED) else NO_CONSENSUS
        return RansacResult(eye, none, why, trials, 0.0)

    def fit(inl: NDArray[np.bool_]) -> tuple[HomographyEstimate, NDArray[np.bool_]]:
        e = estimate_homography(xu, xru, mask=inl, refine=True)
        return e, _angles(e.H, xu, xru) < threshold

    est, inl = fit(best_inl)
    if est.status in (OK, NEGATIVE_DET) and inl.sum() >= MIN_POINTS and not np.array_equal(inl, best_inl):
        est2, _ = fit(inl)
        if est2.status in (OK, NEGATIVE_DET):
            est = est2
    status = int(est.status)
    if status in (OK, NEGATIVE_DET) and inl.sum() < MIN_POINTS:
        status = NO_CONSENSUS
    if status not in (OK, NEGATIVE_DET):
        return RansacResult(eye, none, status, trials, 0.0)
    th = _angles(est.H, xu, xru)[inl]
    inliers = none.copy()
    inliers[idx[inl]] = True
    return RansacResult(est.H, inliers, status, trials, float(np.sqrt(np.mean(th * th))))


def ransac_homography_batch(
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    threshold: float = 2e-3,
    confidence: float = 0.999,
    max_trials: int = 2000,
    seed: int = 0,
    mask: ArrayLike | None = None,
) -> RansacResult:
    """:func:`ransac_homography` for each trial of ``Xs: (B, N, 3)`` (``Xs_ref: (B, N, 3)`` or
    ``(N, 3)``, ``mask: (B, N)``), trial ``b`` seeded with ``seed + b``.

    A plain loop over trials: each trial stops after its own number of samples, so lock-step
    vectorisation over trials would waste the work of the early finishers; within a trial the
    hypotheses are vectorised. Every field of the result gets a leading ``B`` axis.
    """
    Xs = np.asarray(Xs, dtype=float)
    nb, n = Xs.shape[0], Xs.shape[1]
    Xr = np.broadcast_to(np.asarray(Xs_ref, dtype=float), Xs.shape)
    M = None if mask is None else np.broadcast_to(np.asarray(mask, dtype=bool), (nb, n))
    fits = [
        ransac_homography(
            Xs[b], Xr[b], threshold, confidence, max_trials, seed + b, None if M is None else M[b]
        )
        for b in range(nb)
    ]
    return RansacResult(
        H=np.stack([f.H for f in fits]) if fits else np.zeros((0, 3, 3)),
        inliers=np.stack([f.inliers for f in fits]) if fits else np.zeros((0, n), dtype=bool),
        status=np.array([f.status for f in fits], dtype=np.int8),
        trials_run=np.array([f.trials_run for f in fits], dtype=np.int64),
        residual=np.array([f.residual for f in fits], dtype=float),
    )
