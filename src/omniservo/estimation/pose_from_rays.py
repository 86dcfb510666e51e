"""Camera pose from unit viewing rays of a known 3D target (a PnP for rays anywhere on the sphere).

Given the target points ``P: (N, 3)`` in the object frame (metres) and their unit rays
``Xs: (B, N, 3)`` in the camera frame, find ``cMo = (R, t)`` with ``Xsᵢ ∝ R Pᵢ + t``, ``ρᵢ > 0``.
Nothing divides by a z coordinate: the rays may point anywhere, including behind the camera's
z = 0 plane (an omnidirectional camera or a fisheye beyond 90°).

**Initial estimate.**

- *Non-coplanar target, ≥ 6 usable points*: linear DLT on rays. Each point gives
  ``[Xsᵢ]× [R | t] (Pᵢ, 1) = 0``, three rows (rank two) of a ``3N × 12`` system in the
  row-major ``[R | t]``; the points are first centred and scaled to unit RMS distance (Hartley's
  normalisation of the 3D side; the rays are unit already). The null vector ``κ [s R | R c + t]``
  gives R by the polar factor of its left 3 × 3 block (its sign by ``det > 0``, which also makes
  the depths positive) and κ by the mean of that block's singular values.
- *Coplanar target, ≥ 4 usable points*: the homography from the target plane's coordinates
  ``(qᵢ, 1)`` to the rays (:func:`~omniservo.estimation.homography.estimate_homography`, DLT on
  the sphere with refinement), ``H ∝ [r₁ r₂ t′]``: ``r₁, r₂`` its first columns over their mean
  norm, ``r₃ = r₁ × r₂``, the nearest rotation.
- *4–5 non-coplanar points* are refused (``TOO_FEW_POINTS``): no linear estimate exists, and
  Gauss–Newton from a best-fit plane was measured to end in a wrong pose in 26 of 50 random
  5-point trials, some of them fitting the rays to round-off.

**Refinement**: Levenberg–Marquardt on SE(3), minimising the chordal (angular) residuals
``ŷᵢ − Xsᵢ`` with ``ŷᵢ = Yᵢ/‖Yᵢ‖``, ``Yᵢ = R Pᵢ + t``. With the left increment
``cMo ← exp(δ) cMo``, ``δ = (δv, δω)``: ``∂Yᵢ/∂δ = [I, −[Yᵢ]×]`` and
``∂ŷᵢ/∂Yᵢ = (I − ŷᵢŷᵢᵀ)/‖Yᵢ‖``. A step is kept only where it lowers the cost.

**Status** (:class:`PoseStatus`, one per trial): ``OK``; ``TOO_FEW_POINTS`` (< 4 usable, or
< 6 for a non-coplanar target);
``DEGENERATE_TARGET`` (the usable points are collinear, or the planar initialisation's
homography is degenerate); ``ILL_CONDITIONED`` (the Gauss–Newton matrix at the solution has
``σ_min ≤ 1e-10 σ_max``: the pose is not locally determined); ``NO_FIT`` (RMS angle of the
residuals above ``max_residual``: a wrong local minimum or inconsistent data). Where the status
is not OK the pose is the identity.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.estimation.homography import estimate_homography
from omniservo.estimation.svd import right_svd
from omniservo.geometry import exp_se3, skew, unit
from omniservo.status import Status, is_valid

Array = NDArray[np.float64]

MIN_POINTS = 4
"""The fewest points a pose is estimated from."""
MIN_DLT_POINTS = 6
"""Non-coplanar points the 3D DLT needs (12 unknowns, two equations a point)."""
PLANAR_TOL = 1e-9
"""The target is coplanar where its centred points' smallest singular value is at most this
times the largest."""
COLLINEAR_TOL = 1e-9
"""The target is collinear where the middle singular value is at most this times the largest."""
STEP_TOL = 1e-12
"""The refinement stops when every trial's step is below this (rad; metres over the points' scale)."""
MAX_RESIDUAL = 1e-2
"""Default largest RMS angle (rad) of a fit counted as a pose."""


class PoseStatus(IntEnum):
    """Why a pose estimate is not to be used (one code per trial)."""

    OK = 0
    TOO_FEW_POINTS = 1
    DEGENERATE_TARGET = 2
    ILL_CONDITIONED = 3
    NO_FIT = 4


_MESSAGES = {
    PoseStatus.OK: "The pose was estimated.",
    PoseStatus.TOO_FEW_POINTS: (
        "Too few usable points: the pose from rays needs at least 4 coplanar or 6 non-coplanar points"
    ),
    PoseStatus.DEGENERATE_TARGET: (
        "The usable target points are degenerate for a pose estimate (collinear, or their plane's "
        "homography is not determined)"
    ),
    PoseStatus.ILL_CONDITIONED: "The rays do not determine the pose locally (singular Gauss–Newton matrix)",
    PoseStatus.NO_FIT: "The pose estimate does not fit the rays (a wrong local minimum or inconsistent data)",
}


@dataclass(frozen=True)
class PoseEstimate:
    """Result of :func:`pose_from_rays` for ``B`` trials: ``cMo (B, 4, 4)``, ``status (B,)``
    (:class:`PoseStatus`), ``residual (B,)`` RMS angle (rad) over the usable points."""

    cMo: Array
    status: NDArray[np.int8]
    residual: Array

    def message(self, b: int) -> str:
        """A sentence for trial ``b``'s status."""
        return _MESSAGES[PoseStatus(int(self.status[b]))] + "."


def _nearest_rotation(M: Array) -> Array:
    """The rotations ``(B, 3, 3)`` nearest to ``M: (B, 3, 3)`` (polar factor, det +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.ones((M.shape[0], 3))
    D[:, 2] = np.where(np.linalg.det(U @ Vt) < 0, -1.0, 1.0)
    return np.einsum("bij,bj,bjk->bik", U, D, Vt)


def _dlt(x: Array, P: Array, w: Array) -> Array:
    """``cMo (B, 4, 4)`` from the 3D DLT on rays ``x: (B, N, 3)``, points ``P: (B, N, 3)``,
    weights ``w: (B, N)`` (module docstring)."""
    B, n = w.shape
    c = np.einsum("bn,bni->bi", w, P) / w.sum(1)[:, None]
    scale = np.sqrt(np.einsum("bn,bn->b", w, np.sum((P - c[:, None]) ** 2, -1)) / w.sum(1))
    Pn = (P - c[:, None]) / scale[:, None, None]
    Ph = np.concatenate([Pn, np.ones((B, n, 1))], axis=-1)
    rows = np.einsum("bnka,bnc->bnkac", skew(x), Ph).reshape(B, 3 * n, 12)
    rows = rows * np.repeat(w, 3, axis=1)[..., None]
    _, V = right_svd(rows)
    M = V[:, :, 11].reshape(B, 3, 4)
    A = M[:, :, :3]
    M = M * np.where(np.linalg.det(A) < 0, -1.0, 1.0)[:, None, None]
    R = _nearest_rotation(M[:, :, :3])
    kappa = np.linalg.svd(M[:, :, :3], compute_uv=False).mean(1) / scale
    T = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
    T[:, :3, :3] = R
    T[:, :3, 3] = M[:, :, 3] / kappa[:, None] - np.einsum("bij,bj->bi", R, c)
    return T


def _planar(x: Array, P: Array, w: Array) -> tuple[Array, NDArray[np.bool_]]:
    """``cMo (B, 4, 4)`` from the homography of the (best-fit) target plane and the trials whose
    homography failed ``(B,)``."""
    B, n = w.shape
    c = np.einsum("bn,bni->bi", w, P) / w.sum(1)[:, None]
    D = (P - c[:, None]) * w[..., None]
    _, _, Vt = np.linalg.svd(D)
    E = np.swapaxes(Vt, -1, -2)  # columns e1, e2 (in-plane), e3 (normal)
    E = E * np.where(np.linalg.det(E) < 0, -1.0, 1.0)[:, None, None]
    q = np.einsum("bni,bik->bnk", P - c[:, None], E[:, :, :2])
    plane_rays = unit(np.concatenate([q, np.ones((B, n, 1))], axis=-1))
    est = estimate_homography(x, plane_rays, mask=w > 0)
    H = est.H
    kappa = 0.5 * (np.linalg.norm(H[:, :, 0], axis=-1) + np.linalg.norm(H[:, :, 1], axis=-1))
    kappa = np.where(kappa > 0, kappa, 1.0)
    r1, r2 = H[:, :, 0] / kappa[:, None], H[:, :, 1] / kappa[:, None]
    Rp = _nearest_rotation(np.stack([r1, r2, np.cross(r1, r2)], axis=-1))
    R = Rp @ np.swapaxes(E, -1, -2)
    T = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
    T[:, :3, :3] = R
    T[:, :3, 3] = H[:, :, 2] / kappa[:, None] - np.einsum("bij,bj->bi", R, c)
    # det H < 0 only says which side of the plane the camera is on: the plane's frame is arbitrary
    return T, ~is_valid(est.status & ~Status.NEGATIVE_DET)


def _residuals(T: Array, x: Array, P: Array, w: Array) -> tuple[Array, Array, Array]:
    """Chordal residuals ``(B, N, 3)``, the cost ``(B,)`` and the points ``Y (B, N, 3)``."""
    Y = np.einsum("bij,bnj->bni", T[:, :3, :3], P) + T[:, None, :3, 3]
    r = (unit(Y) - x) * w[..., None]
    return r, np.sum(r * r, axis=(1, 2)), Y


def _refine(T: Array, x: Array, P: Array, w: Array, iterations: int) -> tuple[Array, Array]:
    """Levenberg–Marquardt on SE(3) (module docstring): the refined poses and their Gauss–Newton
    matrices ``(B, 6, 6)``."""
    B = T.shape[0]
    mu = np.full(B, 1e-6)
    r, cost, Y = _residuals(T, x, P, w)
    scale = np.maximum(1.0, np.abs(Y).max(axis=(1, 2)))
    G = np.zeros((B, 6, 6))
    for _ in range(iterations):
        ny = np.linalg.norm(Y, axis=-1)
        ny = np.where(ny > 0, ny, 1.0)
        yh = Y / ny[..., None]
        Pr = (np.eye(3) - yh[..., :, None] * yh[..., None, :]) / ny[..., None, None]
        J = np.concatenate([Pr, -Pr @ skew(Y)], axis=-1) * w[..., None, None]  # (B, N, 3, 6)
        G = np.einsum("bnki,bnkj->bij", J, J)
        g = np.einsum("bnki,bnk->bi", J, r)
        s = np.trace(G, axis1=1, axis2=2) / 6.0
        s = np.where(s > 0, s, 1.0)
        A = G + (mu * s)[:, None, None] * np.eye(6)
        delta = -np.linalg.solve(A, g[..., None])[..., 0]
        Tn = exp_se3(delta) @ T
        rn, cn, Yn = _residuals(Tn, x, P, w)
        better = np.isfinite(cn) & (cn < cost)
        T = np.where(better[:, None, None], Tn, T)
        r = np.where(better[:, None, None], rn, r)
        Y = np.where(better[:, None, None], Yn, Y)
        cost = np.where(better, cn, cost)
        mu = np.where(better, np.maximum(mu * 0.1, 1e-12), np.minimum(mu * 10.0, 1e8))
        # converged where a step, kept or not, is below 1e-12 (rad, and m relative to the depths)
        if (np.abs(delta) <= STEP_TOL * scale[:, None]).all():
            break
    return T, G


def pose_from_rays(
    Xs: ArrayLike,
    points: ArrayLike,
    mask: ArrayLike | None = None,
    *,
    iterations: int = 30,
    max_residual: float = MAX_RESIDUAL,
) -> PoseEstimate:
    """``cMo`` per trial from the unit rays ``Xs: (B, N, 3)`` (camera frame) of the target points
    ``points: (N, 3)`` (object frame, metres); ``mask: (B, N)`` usable points. Method and status
    codes in the module docstring; ``max_residual`` in radians (RMS angle)."""
    x = unit(np.asarray(Xs, dtype=float))
    if x.ndim != 3 or x.shape[-1] != 3:
        raise ValueError(f"Xs: expected rays (B, N, 3), got shape {x.shape}")
    B, n = x.shape[:2]
    P0 = np.asarray(points, dtype=float)
    if P0.shape != (n, 3):
        raise ValueError(f"points: expected ({n}, 3) target points, got shape {P0.shape}")
    used = np.isfinite(x).all(-1) & (np.abs(x).sum(-1) > 0)
    if mask is not None:
        used &= np.broadcast_to(np.asarray(mask, dtype=bool), (B, n))
    x = np.where(used[..., None], x, 0.0)
    w = used.astype(float)
    P = np.broadcast_to(P0, (B, n, 3))
    status = np.zeros(B, dtype=np.int8)
    count = used.sum(1)
    status[count < MIN_POINTS] = PoseStatus.TOO_FEW_POINTS
    run = np.flatnonzero(status == PoseStatus.OK)
    cMo = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
    residual = np.zeros(B)
    if run.size == 0:
        return PoseEstimate(cMo, status, residual)
    xr, Pr, wr = x[run], P[run], w[run]
    c = np.einsum("bn,bni->bi", wr, Pr) / wr.sum(1)[:, None]
    sv = np.linalg.svd((Pr - c[:, None]) * wr[..., None], compute_uv=False)
    collinear = ~(sv[:, 1] > COLLINEAR_TOL * sv[:, 0])
    planar = ~(sv[:, 2] > PLANAR_TOL * sv[:, 0])
    too_few = ~planar & (count[run] < MIN_DLT_POINTS)
    T = np.broadcast_to(np.eye(4), (run.size, 4, 4)).copy()
    failed = collinear.copy()
    dlt = ~planar & ~collinear & ~too_few
    if dlt.any():
        T[dlt] = _dlt(xr[dlt], Pr[dlt], wr[dlt])
    hom = planar & ~collinear
    if hom.any():
        T[hom], bad = _planar(xr[hom], Pr[hom], wr[hom])
        failed[np.flatnonzero(hom)[bad]] = True
    finite = np.isfinite(T).all(axis=(1, 2))
    T[~finite] = np.eye(4)
    T, G = _refine(T, xr, Pr, wr, iterations)
    _, _, Y = _residuals(T, xr, Pr, wr)
    yh = unit(Y)
    ang = np.arctan2(np.linalg.norm(np.cross(yh, xr), axis=-1), np.sum(yh * xr, axis=-1))
    rms = np.sqrt(np.einsum("bn,bn->b", wr, ang * ang) / wr.sum(1))
    sg = np.linalg.svd(G, compute_uv=False)
    ill = ~(sg[:, 5] > 1e-10 * sg[:, 0])
    code = np.zeros(run.size, dtype=np.int8)
    code[~(rms <= max_residual)] = PoseStatus.NO_FIT
    code[ill] = PoseStatus.ILL_CONDITIONED
    code[failed] = PoseStatus.DEGENERATE_TARGET
    code[too_few] = PoseStatus.TOO_FEW_POINTS
    status[run] = code
    good = code == PoseStatus.OK
    cMo[run[good]] = T[good]
    residual[run] = np.where(np.isfinite(rms), rms, 0.0)
    return PoseEstimate(cMo, status, residual)
