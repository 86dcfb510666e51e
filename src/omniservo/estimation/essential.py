"""The essential matrix between two sets of viewing rays, and the homography of a virtual plane.

Conventions (DESIGN §4, as :mod:`omniservo.estimation.homography`): ``cMc* = (R, t)``,
``X = R X* + t``; unit rays ``Xs = X/‖X‖`` (current) and ``Xs* = X*/‖X*‖`` (reference). Then
``Xsᵀ E Xs* = 0`` with ``E = [t]× R`` (the epipolar constraint written on the sphere: nothing
divides by a z coordinate, the rays may point anywhere).

**Eight-point algorithm on rays.** Each pair gives the row ``Xsᵢ ⊗ Xs*ᵢ`` of an ``N × 9``
system in the row-major ``vec(E)``. *Normalisation*: each ray set is whitened by the inverse
square root of its second moment ``M = (1/N) Σ Xsᵢ Xsᵢᵀ`` (the spherical counterpart of
Hartley's centring and scaling: for rays in a small cap, as a perspective camera sees them,
``M`` is nearly rank one and the unnormalised system is poorly conditioned; for rays all over
the sphere ``M ≈ I/3`` and the whitening is a mere scale). With ``x' = T x``, ``x*' = T* x*`` the
constraint is ``x'ᵀ E' x*' = 0`` and ``E = Tᵀ E' T*``. The null vector comes from the compiled
per-trial SVD (:func:`~omniservo.estimation.svd.right_svd`). The *essential constraint* is then
enforced on the denormalised matrix: ``E = U diag(1, 1, 0) Vᵀ`` from its SVD (the nearest
essential matrix in the Frobenius norm, scaled to ‖E‖_F = √2, i.e. ``E = ±[t̂]× R`` with
``‖t̂‖ = 1``).

**Degenerate case.** Where the system's null space is not one-dimensional (``σ₈ ≤ RANK_TOL·σ₁``)
the essential matrix is not determined: the points are coplanar (a plane seen from two views
leaves a three-dimensional family), fewer than 8 distinct pairs carry information, or the
camera only rotated (``t = 0``: every ``[a]× R`` fits). The last case still has a homography
for every plane, ``H = R``: where the rays fit one rotation (orthogonal Procrustes, RMS angle
below :data:`ROTATION_TOL`) the virtual-plane homography is that rotation; otherwise the status
is ``PLANAR_OR_DEGENERATE``, with H the identity.

**Virtual plane** (Benhimane–Malis Sec. II-C, after Malis–Chaumette's scheme for unknown
objects). The three chosen points define the plane ``n*ᵀ X* = 1`` of the reference frame and
``H = R + t n*ᵀ`` (eq. 10), found without decomposing E into a pose: with the left null vector
``t̂`` of E (``t̂ᵀ E = 0``, so ``t̂ ∥ t``), ``A = −[t̂]× E = ±(R − t̂ t̂ᵀ R)`` is a homography
compatible with E, and every other one is ``A + t̂ vᵀ``. Each of the three points gives
``[Xsᵢ]× (A + t̂ vᵀ) Xs*ᵢ = 0``, one scalar equation ``(Xs*ᵢᵀ v) ‖cᵢ‖² = −cᵢᵀ [Xsᵢ]× A Xs*ᵢ``
with ``cᵢ = Xsᵢ × t̂`` (both sides are parallel vectors by the epipolar constraint): a 3 × 3
system whose matrix has the reference rays as rows, invertible exactly when the three reference
rays are not on one great circle. The result is then scaled to middle singular value 1 and its
sign chosen so that the three points' depth ratios ``Xsᵢᵀ H Xs*ᵢ`` are positive
(:func:`~omniservo.estimation.homography.normalize_homography`): noise-free, it is ``R + t n*ᵀ``
of the plane through the three points, to round-off.

Status codes (:class:`EssentialStatus`, one per trial): ``OK``; ``TOO_FEW_PAIRS`` (< 8 usable
pairs); ``PLANAR_OR_DEGENERATE``; ``AT_EPIPOLE`` (a virtual-plane point lies on the baseline,
``‖cᵢ‖ ≤ EPIPOLE_TOL``: its equation is void); ``NEGATIVE_DET`` (``det H ≤ 0``: the current
camera has crossed the virtual plane); ``PLANE_THROUGH_CENTRE`` (the three reference rays lie on
one great circle, :data:`GREAT_CIRCLE_TOL`: the 3 × 3 system is singular). H is the identity but
for ``NEGATIVE_DET`` and pure rotations.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.estimation.homography import normalize_homography, prepare_rays, transfer_angles
from omniservo.estimation.svd import right_svd
from omniservo.geometry import skew

Array = NDArray[np.float64]

MIN_PAIRS = 8
"""Ray pairs the linear eight-point algorithm needs."""
RANK_TOL = 1e-10
"""The eight-point system is rank-deficient where ``σ₈ ≤ RANK_TOL · σ₁`` (normalised system)."""
ROTATION_TOL = 1e-8
"""Largest RMS angle (rad) of the Procrustes fit for rank-deficient data to count as a pure
rotation (numerical exactness: a noisy near-rotation is estimated as an essential matrix)."""
EPIPOLE_TOL = 1e-9
"""A virtual-plane point lies on the baseline where ``‖Xsᵢ × t̂‖`` is at most this."""
GREAT_CIRCLE_TOL = 1e-6
"""Three reference rays lie on one great circle where ``|det [r₁ r₂ r₃]|`` is at most this (the
threshold the scenario loader applies to ``virtual_points``)."""


class EssentialStatus(IntEnum):
    """Why an essential-matrix or virtual-plane estimate failed (one code per trial)."""

    OK = 0
    TOO_FEW_PAIRS = 1
    PLANAR_OR_DEGENERATE = 2
    AT_EPIPOLE = 3
    NEGATIVE_DET = 4
    PLANE_THROUGH_CENTRE = 5


_MESSAGES = {
    EssentialStatus.OK: "The virtual-plane homography was estimated.",
    EssentialStatus.TOO_FEW_PAIRS: "Fewer than 8 usable point pairs: the essential matrix needs at least 8.",
    EssentialStatus.PLANAR_OR_DEGENERATE: (
        "The essential matrix is not determined: the points are coplanar (use plane = 'planar') "
        "or too few of them are distinct, and the views are not related by a pure rotation."
    ),
    EssentialStatus.AT_EPIPOLE: (
        "A virtual-plane point lies on the baseline between the two camera centres: "
        "the plane through the three points is not determined."
    ),
    EssentialStatus.NEGATIVE_DET: (
        "det(H) ≤ 0: the camera has crossed the virtual plane (the two views see opposite sides)."
    ),
    EssentialStatus.PLANE_THROUGH_CENTRE: (
        "The three virtual-plane points lie on one great circle of the reference sphere: their plane "
        "passes through the reference camera centre, which sees it edge-on."
    ),
}


def essential_message(code: int | np.integer) -> str:
    """The sentence of an :class:`EssentialStatus` code."""
    return _MESSAGES[EssentialStatus(int(code))]


@dataclass(frozen=True)
class EssentialEstimate:
    """Result of :func:`estimate_essential` for ``B`` trials (flattened batch).

    ``E (B, 3, 3)`` with singular values (1, 1, 0) (zero where not determined), ``t_dir (B, 3)``
    the unit left null vector of E (``∥ t``, sign arbitrary), ``status (B,)``
    (:class:`EssentialStatus`), ``rotation (B,)``: True where the data fit a pure rotation, whose
    matrix is ``R (B, 3, 3)`` (identity elsewhere).
    """

    E: Array
    t_dir: Array
    status: NDArray[np.int8]
    rotation: NDArray[np.bool_]
    R: Array


def _whitening(x: Array, w: Array) -> Array:
    """``T = M^(−1/2)`` ``(B, 3, 3)`` of the weighted second moment of ``x: (B, N, 3)``; the
    identity where ``M`` is singular (a rank-deficient set is caught by the rank test)."""
    M = np.einsum("bn,bni,bnj->bij", w, x, x) / np.maximum(w.sum(1), 1.0)[:, None, None]
    lam, Q = np.linalg.eigh(M)
    ok = lam[:, 0] > 1e-12 * np.maximum(lam[:, 2], 1e-300)
    inv_sqrt = 1.0 / np.sqrt(np.where(ok[:, None], lam, 1.0))
    T = np.einsum("bik,bk,bjk->bij", Q, inv_sqrt, Q)
    return np.where(ok[:, None, None], T, np.eye(3))


def _procrustes(x: Array, xr: Array, w: Array) -> tuple[Array, Array]:
    """The rotation ``R (B, 3, 3)`` best mapping ``xr`` onto ``x`` (Kabsch) and its RMS angle ``(B,)``."""
    C = np.einsum("bn,bni,bnj->bij", w, x, xr)
    U, _, Vt = np.linalg.svd(C)
    D = np.ones((x.shape[0], 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    D[:, 2] = np.where(D[:, 2] == 0.0, 1.0, D[:, 2])
    R = np.einsum("bij,bj,bjk->bik", U, D, Vt)
    th = np.where(w > 0, transfer_angles(R, x, xr), 0.0)
    rms = np.sqrt(np.einsum("bn,bn->b", w, th * th) / np.maximum(w.sum(1), 1.0))
    return R, rms


def _eight_point(x: Array, xr: Array, used: NDArray[np.bool_]) -> EssentialEstimate:
    """:func:`estimate_essential` on prepared rays ``(B, N, 3)`` and mask ``(B, N)``."""
    nb, n = used.shape
    w = used.astype(float)
    status = np.zeros(nb, dtype=np.int8)
    status[used.sum(1) < MIN_PAIRS] = EssentialStatus.TOO_FEW_PAIRS
    E = np.zeros((nb, 3, 3))
    t_dir = np.zeros((nb, 3))
    R = np.broadcast_to(np.eye(3), (nb, 3, 3)).copy()
    rotation = np.zeros(nb, dtype=bool)
    run = np.flatnonzero(status == EssentialStatus.OK)
    if run.size == 0:
        return EssentialEstimate(E, t_dir, status, rotation, R)
    xs, xrs, ws = x[run], xr[run], w[run]
    T, Tr = _whitening(xs, ws), _whitening(xrs, ws)
    xn = np.einsum("bij,bnj->bni", T, xs)
    xrn = np.einsum("bij,bnj->bni", Tr, xrs)
    A = (xn[..., :, None] * xrn[..., None, :]).reshape(run.size, n, 9) * ws[..., None]
    if n < 9:
        A = np.concatenate([A, np.zeros((run.size, 9 - n, 9))], axis=1)
    s, V = right_svd(A)
    En = V[:, :, 8].reshape(run.size, 3, 3)
    Ed = np.swapaxes(T, -1, -2) @ En @ Tr
    U, _, Vt = np.linalg.svd(Ed)
    Ee = U[:, :, :2] @ Vt[:, :2, :]
    degenerate = ~(s[:, 7] > RANK_TOL * s[:, 0])
    Rp, rms = _procrustes(xs, xrs, ws)
    rot = degenerate & (rms <= ROTATION_TOL)
    status[run[degenerate & ~rot]] = EssentialStatus.PLANAR_OR_DEGENERATE
    good = ~degenerate
    E[run[good]] = Ee[good]
    t_dir[run[good]] = U[good, :, 2]
    rotation[run[rot]] = True
    R[run[rot]] = Rp[rot]
    return EssentialEstimate(E, t_dir, status, rotation, R)


def estimate_essential(Xs: ArrayLike, Xs_ref: ArrayLike, mask: ArrayLike | None = None) -> EssentialEstimate:
    """Essential matrix ``E`` with ``Xsᵢᵀ E Xs*ᵢ = 0`` per trial, by the normalised linear
    eight-point algorithm on the sphere (module docstring).

    ``Xs: (..., N, 3)`` current rays, ``Xs_ref: (..., N, 3)`` or ``(N, 3)`` reference rays (any
    non-zero length), ``mask: (..., N)`` usable pairs. The result is flattened to ``B`` trials.
    """
    x, xr, used, _ = prepare_rays(Xs, Xs_ref, mask)
    return _eight_point(x, xr, used)


@dataclass(frozen=True)
class VirtualPlaneEstimate:
    """Result of :func:`virtual_plane_homography` for a batch ``(...)`` of trials.

    ``H (..., 3, 3)``: ``R + t n*ᵀ`` of the plane through the three points (middle singular value
    1), the identity where not determined; ``status (...)``: :class:`EssentialStatus` codes;
    ``rotation (...)``: the views were related by a pure rotation (``H = R``).
    """

    H: Array
    status: NDArray[np.int8]
    rotation: NDArray[np.bool_]

    def message(self, b: int | tuple[int, ...] | None = None) -> str:
        """A sentence for trial ``b``'s status."""
        return essential_message(int(self.status[()] if b is None else self.status[b]))


def virtual_plane_homography(
    Xs: ArrayLike, Xs_ref: ArrayLike, points: tuple[int, int, int], mask: ArrayLike | None = None
) -> VirtualPlaneEstimate:
    """The homography ``H = R + t n*ᵀ`` (Benhimane–Malis eq. 10) of the virtual plane through
    the target points ``points = (i, j, k)``, from ≥ 8 ray pairs, per trial.

    ``Xs: (..., N, 3)`` current rays, ``Xs_ref: (..., N, 3)`` or ``(N, 3)`` reference rays,
    ``mask: (..., N)`` usable pairs (the three plane points must be usable: a hidden one makes
    the trial ``TOO_FEW_PAIRS``). No 3D model and no pose decomposition: the essential matrix,
    then the three points' equations (module docstring). Batches broadcast.
    """
    x, xr, used, batch = prepare_rays(Xs, Xs_ref, mask)
    idx = np.asarray(points, dtype=np.int64)
    n = used.shape[1]
    if idx.shape != (3,) or len(set(idx.tolist())) != 3 or idx.min() < 0 or idx.max() >= n:
        raise ValueError(f"points: expected 3 distinct point indices < {n}, got {list(points)}")
    est = _eight_point(x, xr, used)
    status = est.status.copy()
    status[~used[:, idx].all(1) & (status == EssentialStatus.OK)] = EssentialStatus.TOO_FEW_PAIRS
    nb = used.shape[0]
    H = np.broadcast_to(np.eye(3), (nb, 3, 3)).copy()
    H[est.rotation] = est.R[est.rotation]
    run = np.flatnonzero((status == EssentialStatus.OK) & ~est.rotation)
    if run.size:
        td = est.t_dir[run]
        A = -skew(td) @ est.E[run]
        xp, xrp = x[run][:, idx], xr[run][:, idx]  # (b, 3, 3)
        c = np.cross(xp, td[:, None, :])
        d = np.cross(xp, np.einsum("bij,bnj->bni", A, xrp))
        cc = np.sum(c * c, axis=-1)
        edge_on = np.abs(np.linalg.det(xrp)) <= GREAT_CIRCLE_TOL
        at_epipole = (np.sqrt(cc) <= EPIPOLE_TOL).any(1) | edge_on
        rhs = -np.sum(c * d, axis=-1) / np.where(cc > 0, cc, 1.0)
        M = np.where(at_epipole[:, None, None], np.eye(3), xrp)
        v = np.linalg.solve(M, np.where(at_epipole[:, None], 0.0, rhs)[..., None])[..., 0]
        Hr = A + td[:, :, None] * v[:, None, :]
        Hr = normalize_homography(Hr, xp, xrp)
        Hr = np.where(at_epipole[:, None, None], np.eye(3), Hr)
        H[run] = Hr
        status[run[at_epipole]] = EssentialStatus.AT_EPIPOLE
        status[run[edge_on]] = EssentialStatus.PLANE_THROUGH_CENTRE
        neg = ~at_epipole & (np.linalg.det(Hr) <= 0.0)
        status[run[neg]] = EssentialStatus.NEGATIVE_DET
    return VirtualPlaneEstimate(H.reshape(batch + (3, 3)), status.reshape(batch), est.rotation.reshape(batch))


def rays_on_great_circle(rays: ArrayLike, tol: float = GREAT_CIRCLE_TOL) -> bool:
    """Whether three unit rays ``(3, 3)`` lie (within ``tol``, the sine of an angle) on one great
    circle, i.e. ``|det [r₁ r₂ r₃]| ≤ tol``: their points are collinear with the camera centre's
    plane through them, and no virtual plane through them is seen from that centre."""
    r = np.asarray(rays, dtype=float)
    r = r / np.linalg.norm(r, axis=-1, keepdims=True)
    return bool(abs(np.linalg.det(r)) <= tol)
