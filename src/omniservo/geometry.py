"""Rigid-body geometry, batch-first.

Every function accepts leading batch dimensions ``...`` and broadcasts over them.
Conventions (DESIGN §4): ``aMb`` is the 4×4 transform taking coordinates in frame ``b``
to frame ``a``; a *pose vector* is ``[tx, ty, tz, θux, θuy, θuz]`` (metres, radians);
a *twist* is ``[vx, vy, vz, ωx, ωy, ωz]`` (m/s, rad/s) in the moving frame.

The SO(3)/SE(3) maps use closed forms with Taylor expansions below a small angle, so they
are exact to round-off and free of NaN at θ = 0; the logarithm switches to the symmetric
part of R near θ = π, where the antisymmetric part vanishes. ``exp_se3`` and ``log_so3`` run
once per trial and iteration in the simulator, so their loops are compiled (Numba).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range

Array = NDArray[np.float64]

_SMALL = 1e-4  # below this angle the Taylor series (to θ⁴) is exact in float64


def skew(v: ArrayLike) -> Array:
    """Cross-product matrix ``[v]×`` of ``v: (..., 3)`` → ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def vex(S: ArrayLike) -> Array:
    """Inverse of :func:`skew`: ``(..., 3, 3)`` → ``(..., 3)``, using the antisymmetric part."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], -1
    )


def exp_so3(thetau: ArrayLike) -> Array:
    """Rotation matrix of the rotation vector θu: ``(..., 3)`` → ``(..., 3, 3)`` (Rodrigues)."""
    w = np.asarray(thetau, dtype=float)
    tw = np.zeros(w.shape[:-1] + (6,))
    tw[..., 3:] = w
    return exp_se3(tw)[..., :3, :3]


@numba.njit(cache=True)
def _coefficients(th2: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``sin θ/θ``, ``(1 − cos θ)/θ²``, ``(θ − sin θ)/θ³`` from θ², Taylor below ``_SMALL``."""
    if th2 < _SMALL * _SMALL:
        return (
            1.0 - th2 / 6.0 + th2 * th2 / 120.0,
            0.5 - th2 / 24.0 + th2 * th2 / 720.0,
            1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0,
        )
    th = math.sqrt(th2)
    sn = math.sin(th)
    return sn / th, (1.0 - math.cos(th)) / th2, (th - sn) / (th2 * th)


@numba.njit(cache=True, inline="always")
def log_so3_one(R: Array, out: Array, col: int) -> None:  # pragma: no cover - compiled
    """θu of ``R[:3, :3]`` into ``out[col:col + 3]`` (compiled helper of :func:`log_so3`)."""
    sx = 0.5 * (R[2, 1] - R[1, 2])
    sy = 0.5 * (R[0, 2] - R[2, 0])
    sz = 0.5 * (R[1, 0] - R[0, 1])
    s = math.sqrt(sx * sx + sy * sy + sz * sz)
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = math.atan2(s, c)
    if c >= -0.99:  # θ/sin θ is well conditioned: θu = θ/sin θ · vex(R)
        a = _coefficients(th * th)[0]
        out[col + 0] = sx / a
        out[col + 1] = sy / a
        out[col + 2] = sz / a
        return
    # Near π: (R + Rᵀ)/2 − cos θ I = (1 − cos θ) u uᵀ; take its largest column.
    best = 0
    for i in range(1, 3):
        if R[i, i] > R[best, best]:
            best = i
    omc = 1.0 - c
    col0 = (0.5 * (R[0, best] + R[best, 0]) - (c if best == 0 else 0.0)) / omc
    col1 = (0.5 * (R[1, best] + R[best, 1]) - (c if best == 1 else 0.0)) / omc
    col2 = (0.5 * (R[2, best] + R[best, 2]) - (c if best == 2 else 0.0)) / omc
    dd = col0 if best == 0 else (col1 if best == 1 else col2)
    norm = math.sqrt(max(dd, 1e-300))
    u0, u1, u2 = col0 / norm, col1 / norm, col2 / norm
    sign = -1.0 if u0 * sx + u1 * sy + u2 * sz < 0.0 else 1.0
    out[col + 0] = sign * th * u0
    out[col + 1] = sign * th * u1
    out[col + 2] = sign * th * u2


@batch_kernel
def _log_so3_kernel(R: Array, out: Array, col: int, nchunks: int) -> None:  # pragma: no cover - compiled
    """θu of ``R[k, :3, :3]`` into ``out[k, col:col + 3]`` (``R`` may be ``(M, 3|4, 3|4)``)."""
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, R.shape[0]):
            log_so3_one(R[k], out[k], col)


def log_so3(R: ArrayLike) -> Array:
    """Rotation vector θu of ``R: (..., 3, 3)`` → ``(..., 3)`` with θ ∈ [0, π].

    θ = atan2(‖vex(R)‖, (tr R − 1)/2). Where cos θ ≥ −0.99, ``θu = θ/sin θ · vex(R)``;
    closer to π the axis comes from the symmetric part ``(R + Rᵀ)/2 − cos θ I = (1 − cos θ)
    u uᵀ`` (its largest column), with the sign of ``vex(R)``.
    """
    R = np.asarray(R, dtype=float)
    flat = np.ascontiguousarray(R.reshape(-1, 3, 3))
    out = np.empty((flat.shape[0], 3))
    _log_so3_kernel(flat, out, 0)
    return out.reshape(R.shape[:-2] + (3,))


@numba.njit(cache=True, inline="always")
def _exp_se3_into(tw: Array, scale: float, E: Array) -> None:  # pragma: no cover - compiled
    """``E[:3, :4] = exp(scale · tw)`` for one twist ``tw: (6,)``."""
    vx, vy, vz = tw[0] * scale, tw[1] * scale, tw[2] * scale
    wx, wy, wz = tw[3] * scale, tw[4] * scale, tw[5] * scale
    th2 = wx * wx + wy * wy + wz * wz
    a, b, c = _coefficients(th2)
    # [w]×² = w wᵀ − θ² I
    xx, yy, zz, xy, xz, yz = wx * wx - th2, wy * wy - th2, wz * wz - th2, wx * wy, wx * wz, wy * wz
    E[0, 0] = 1.0 + b * xx
    E[0, 1] = -a * wz + b * xy
    E[0, 2] = a * wy + b * xz
    E[1, 0] = a * wz + b * xy
    E[1, 1] = 1.0 + b * yy
    E[1, 2] = -a * wx + b * yz
    E[2, 0] = -a * wy + b * xz
    E[2, 1] = a * wx + b * yz
    E[2, 2] = 1.0 + b * zz
    E[0, 3] = (1.0 + c * xx) * vx + (-b * wz + c * xy) * vy + (b * wy + c * xz) * vz
    E[1, 3] = (b * wz + c * xy) * vx + (1.0 + c * yy) * vy + (-b * wx + c * yz) * vz
    E[2, 3] = (-b * wy + c * xz) * vx + (b * wx + c * yz) * vy + (1.0 + c * zz) * vz


@batch_kernel
def _exp_se3_kernel(tw: Array, out: Array, nchunks: int) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, tw.shape[0]):
            _exp_se3_into(tw[k], 1.0, out[k])
            out[k, 3, 0] = out[k, 3, 1] = out[k, 3, 2] = 0.0
            out[k, 3, 3] = 1.0


@numba.njit(cache=True, inline="always")
def integrate_one(T: Array, tw: Array, dt: float, E: Array, out: Array) -> None:  # pragma: no cover
    """``out = T · exp_se3(tw · dt)`` for one pose ``T: (4, 4)`` and twist ``tw: (6,)``, with the
    scratch ``E: (3, 4)`` (compiled helper; ``out`` must not be ``T``)."""
    _exp_se3_into(tw, dt, E)
    for i in range(3):
        a0, a1, a2 = T[i, 0], T[i, 1], T[i, 2]
        for j in range(4):
            out[i, j] = a0 * E[0, j] + a1 * E[1, j] + a2 * E[2, j]
        out[i, 3] += T[i, 3]
    out[3, 0] = out[3, 1] = out[3, 2] = 0.0
    out[3, 3] = 1.0


@batch_kernel
def _integrate_kernel(
    T: Array, tw: Array, dt: float, out: Array, nchunks: int
) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        E = np.empty((3, 4))
        for k in chunk_range(chunk, nchunks, T.shape[0]):
            integrate_one(T[k], tw[k], dt, E, out[k])


def integrate(wMc: ArrayLike, twist: ArrayLike, dt: float) -> Array:
    """Pose after moving for ``dt`` seconds with a constant twist: ``wMc · exp_se3(twist · dt)``.

    ``wMc: (B, 4, 4)``, ``twist: (B, 6)`` in the moving frame (m/s, rad/s) → ``(B, 4, 4)``;
    the exact integration of ViSP's ``vpSimulatorCamera``.
    """
    T = np.ascontiguousarray(wMc, dtype=float)
    tw = np.ascontiguousarray(twist, dtype=float)
    out = np.empty_like(T)
    _integrate_kernel(T, tw, float(dt), out)
    return out


def exp_se3(twist: ArrayLike) -> Array:
    """Exact exponential of the twist ``[v, ω]: (..., 6)`` → ``(..., 4, 4)``.

    ``R = I + sin θ/θ [ω]× + (1 − cos θ)/θ² [ω]×²`` and ``t = V v`` with
    ``V = I + (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×²`` — the same map as ViSP's
    ``vpExponentialMap::direct``.
    """
    twist = np.asarray(twist, dtype=float)
    flat = np.ascontiguousarray(twist.reshape(-1, 6))
    out = np.empty((flat.shape[0], 4, 4))
    _exp_se3_kernel(flat, out)
    return out.reshape(twist.shape[:-1] + (4, 4))


def so3_jacobian_inverse(thetau: ArrayLike, side: str = "left") -> Array:
    """Inverse of the left (or right) Jacobian of SO(3) at ``thetau: (..., 3)`` → ``(..., 3, 3)``.

    ``J_l⁻¹ = I − ½[θu]× + k [θu]×²`` and ``J_r⁻¹ = I + ½[θu]× + k [θu]×²`` with
    ``k = (1 − (θ/2) cot(θ/2))/θ²``, from its series below 0.1 rad where the closed form
    cancels (the next term is below 1e-16 relative there). ``J_l⁻¹`` is the ``V⁻¹`` of
    :func:`log_se3`; ``J_r⁻¹`` maps a body angular velocity to ``d(θu)/dt``.
    """
    thetau = np.asarray(thetau, dtype=float)
    theta = np.linalg.norm(thetau, axis=-1)
    small = theta < 0.1
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    k = np.where(
        small,
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0 + t2**3 / 1209600.0,
        (1.0 - t * np.sin(t) / (2.0 * (1.0 - np.cos(t)))) / (t * t),
    )
    W = skew(thetau)
    half = -0.5 if side == "left" else 0.5
    return np.eye(3) + half * W + k[..., None, None] * (W @ W)


def log_se3(T: ArrayLike) -> Array:
    """Twist ``[v, ω]: (..., 6)`` whose exponential is ``T: (..., 4, 4)`` (θ ∈ [0, π]):
    ``ω = log_so3(R)``, ``v = J_l⁻¹(ω) t``."""
    T = np.asarray(T, dtype=float)
    w = log_so3(T[..., :3, :3])
    v = np.einsum("...ij,...j->...i", so3_jacobian_inverse(w, "left"), T[..., :3, 3])
    return np.concatenate([v, w], axis=-1)


def pose_to_matrix(pose: ArrayLike) -> Array:
    """Homogeneous matrix of the pose vector ``[t, θu]: (..., 6)`` → ``(..., 4, 4)``."""
    pose = np.asarray(pose, dtype=float)
    T = np.zeros(pose.shape[:-1] + (4, 4))
    T[..., :3, :3] = exp_so3(pose[..., 3:])
    T[..., :3, 3] = pose[..., :3]
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: ArrayLike) -> Array:
    """Pose vector ``[t, θu]: (..., 6)`` of rigid transforms ``T: (..., 4, 4)`` (or their top
    rows ``(..., 3, 4)``)."""
    T = np.asarray(T, dtype=float)
    flat = np.ascontiguousarray(T).reshape((-1,) + T.shape[-2:])
    out = np.empty((flat.shape[0], 6))
    out[:, :3] = flat[:, :3, 3]
    _log_so3_kernel(flat, out, 3)
    return out.reshape(T.shape[:-2] + (6,))


def inverse(T: ArrayLike) -> Array:
    """Inverse of the rigid transform ``aMb: (..., 4, 4)`` → ``bMa``."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


@batch_kernel
def _compose_kernel(A: Array, B: Array, out: Array, nchunks: int) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, A.shape[0]):
            for i in range(3):
                a0, a1, a2 = A[k, i, 0], A[k, i, 1], A[k, i, 2]
                for j in range(4):
                    out[k, i, j] = a0 * B[k, 0, j] + a1 * B[k, 1, j] + a2 * B[k, 2, j]
                out[k, i, 3] += A[k, i, 3]
            out[k, 3, 0] = out[k, 3, 1] = out[k, 3, 2] = 0.0
            out[k, 3, 3] = 1.0


def compose(aMb: ArrayLike, bMc: ArrayLike) -> Array:
    """``aMc = aMb · bMc`` for rigid transforms ``(..., 4, 4)`` (broadcasting)."""
    aMb = np.asarray(aMb, dtype=float)
    bMc = np.asarray(bMc, dtype=float)
    shape = np.broadcast_shapes(aMb.shape, bMc.shape)
    A = np.ascontiguousarray(np.broadcast_to(aMb, shape)).reshape(-1, 4, 4)
    B = np.ascontiguousarray(np.broadcast_to(bMc, shape)).reshape(-1, 4, 4)
    out = np.empty_like(A)
    _compose_kernel(A, B, out)
    return out.reshape(shape)


def transform_points(aMb: ArrayLike, X_b: ArrayLike) -> Array:
    """Coordinates in frame ``a`` of points ``X_b: (..., N, 3)`` given in frame ``b``.

    ``aMb`` is ``(..., 4, 4)``; the result is ``(..., N, 3)``.
    """
    aMb = np.asarray(aMb, dtype=float)
    X_b = np.asarray(X_b, dtype=float)
    R = aMb[..., :3, :3]
    t = aMb[..., :3, 3]
    return X_b @ np.swapaxes(R, -1, -2) + t[..., None, :]


def twist_transform(aMb: ArrayLike) -> Array:
    """Velocity twist transform ``aVb: (..., 6, 6)`` carrying a twist in ``b`` to frame ``a``.

    ``aVb = [[R, [t]× R], [0, R]]`` for ``aMb = (R, t)``.
    """
    aMb = np.asarray(aMb, dtype=float)
    R = aMb[..., :3, :3]
    tR = skew(aMb[..., :3, 3]) @ R
    V = np.zeros(aMb.shape[:-2] + (6, 6))
    V[..., :3, :3] = R
    V[..., :3, 3:] = tR
    V[..., 3:, 3:] = R
    return V


def rotation_angle(R: ArrayLike) -> Array:
    """Angle θ ∈ [0, π] (radians) of rotation matrices ``(..., 3, 3)`` → ``(...)``."""
    R = np.asarray(R, dtype=float)
    s = np.linalg.norm(vex(R), axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def plucker_lines(origins: ArrayLike, directions: ArrayLike) -> tuple[Array, Array]:
    """Plücker coordinates ``(q̂, q′)``, each ``(..., F, 3)``, of lines given by a point
    ``origins (..., F, 3)`` (metres, any frame) and a direction ``directions (..., F, 3)`` (any
    length): the lines a calibrated non-central sensor measures, one per pixel (Comport eq. 5, 15;
    moment order ``q′ = q̂ × P``).
    Raises ``ValueError`` on a zero or non-finite direction."""
    d = np.asarray(directions, dtype=float)
    if not np.isfinite(d).all() or np.abs(d).max(initial=0.0) > 1e150:  # ‖d‖² would overflow
        raise ValueError("directions: expected finite vectors of length below 1e150")
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if not np.all(n > 0):
        raise ValueError("directions: expected non-zero vectors")
    q = d / n
    return q, np.cross(q, np.asarray(origins, dtype=float))


RIGID_TOL = 1e-6
"""How far a rotation block may be from orthonormal (absolute, per entry of ``RᵀR − I``) and still
count as a rotation: loose enough for matrices printed to six digits by a calibration tool."""


def is_rigid(M: ArrayLike, atol: float = RIGID_TOL) -> NDArray[np.bool_]:
    """Which of the transforms ``M: (..., 4, 4)`` are rigid → ``(...)``: finite, a rotation block
    ``R`` with ``RᵀR = I`` to ``atol`` and ``det R > 0``, and the last row ``0 0 0 1``."""
    M = np.asarray(M, dtype=float)
    if M.shape[-2:] != (4, 4):
        return np.zeros(M.shape[:-2], dtype=bool)
    R = M[..., :3, :3]
    finite = np.isfinite(M).all(axis=(-2, -1))
    safe = np.where(finite[..., None, None], R, np.eye(3))
    ortho = np.all(np.abs(np.swapaxes(safe, -1, -2) @ safe - np.eye(3)) <= atol, axis=(-2, -1))
    last = np.all(np.abs(M[..., 3, :] - [0.0, 0.0, 0.0, 1.0]) <= atol, axis=-1)
    return finite & ortho & (np.linalg.det(safe) > 0.0) & last


def unit(v: ArrayLike) -> Array:
    """``v/‖v‖`` along the last axis of ``v: (..., n)``; a zero or non-finite-norm vector gives zero."""
    v = np.asarray(v, dtype=float)
    nrm = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = (nrm > 0.0) & np.isfinite(nrm)
    return np.where(ok, v / np.where(ok, nrm, 1.0), 0.0)


def tangent_basis(n: ArrayLike) -> tuple[Array, Array]:
    """Unit ``e₁, e₂: (..., 3)`` completing the unit ``n: (..., 3)`` to a direct orthonormal basis
    ``(e₁, e₂, n)``.

    Duff et al.'s branch-free construction (JCGT 2017): with ``s = 1`` for ``z ≥ 0`` (−0.0
    included) and ``−1`` otherwise, ``a = −1/(s + z)``, ``b = x y a``:
    ``e₁ = (1 + s x² a, s b, −s x)``, ``e₂ = (b, s + y² a, −y)``. Defined on the whole sphere; the
    denominator has magnitude ≥ 1, so it is finite for ``n = 0`` too.
    """
    n = np.asarray(n, dtype=float)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    s = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + z)
    b = x * y * a
    e1 = np.stack([1.0 + s * x * x * a, s * b, -s * x], axis=-1)
    e2 = np.stack([b, s + y * y * a, -y], axis=-1)
    return e1, e2


@numba.njit(cache=True, inline="always")
def to_frame_one(
    M: Array, b: int, x: float, y: float, z: float
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``Rᵀ (p − t)`` for ``M[b] = (R, t)``: the point ``p = (x, y, z)`` of the outer frame in the
    frame ``M[b]`` places there (compiled helper)."""
    dx, dy, dz = x - M[b, 0, 3], y - M[b, 1, 3], z - M[b, 2, 3]
    return (
        M[b, 0, 0] * dx + M[b, 1, 0] * dy + M[b, 2, 0] * dz,
        M[b, 0, 1] * dx + M[b, 1, 1] * dy + M[b, 2, 1] * dz,
        M[b, 0, 2] * dx + M[b, 1, 2] * dy + M[b, 2, 2] * dz,
    )


@numba.njit(cache=True, inline="always")
def in_frame_one(wMc: Array, b: int, P: Array, n: int) -> tuple[float, float, float]:  # pragma: no cover
    """``wRcᵀ (X_w − wtc)``: world point ``P[n]`` in the frame (camera, rig) of pose ``wMc[b]``
    (compiled helper)."""
    return to_frame_one(wMc, b, P[n, 0], P[n, 1], P[n, 2])


@batch_kernel
def _frame_points_kernel(wMc: Array, P: Array, out: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, wMc.shape[0]):
            for n in range(P.shape[0]):
                out[b, n, 0], out[b, n, 1], out[b, n, 2] = in_frame_one(wMc, b, P, n)


def camera_points(wMc: ArrayLike, points_w: ArrayLike) -> Array:
    """World points ``points_w: (N, 3)`` in the frames of the poses ``wMc: (B, 4, 4)`` → ``(B, N, 3)``:
    ``X_c = wRcᵀ (X_w − wtc)`` (metres; one compiled pass)."""
    wMc = np.ascontiguousarray(wMc, dtype=float)
    P = np.ascontiguousarray(points_w, dtype=float)
    out = np.empty((wMc.shape[0], P.shape[0], 3))
    _frame_points_kernel(wMc, P, out)
    return out
