"""Features of the pose: PBVS's translation and θu, and the 2½D feature of one point and θu.

Twist convention (DESIGN §4): the camera moves by ``wMc ← wMc · exp([v, ω] dt)``, ``v, ω`` in
the current camera frame. ``cMc* = (R, t)`` maps reference coordinates to current ones.

**PBVS** (the features of ViSP's ``vpFeatureTranslation(cdMc)`` and ``vpFeatureThetaU(cdRc)``):
the pose of the current camera in the desired one, ``c*Mc = (c*Rc, c*tc)``,

    s = [c*tc, θu(c*Rc)],   s* = 0,   L = [[c*Rc, 0], [0, L_ω(θu)]]

with ``L_ω = I + (θ/2)[u]× + (1 − sinc θ / sinc²(θ/2)) [u]×²`` (Malis–Chaumette–Boudet 1999
eq. 14; the inverse right Jacobian of SO(3), :func:`~omniservo.geometry.so3_jacobian_inverse`),
since ``d(c*tc)/dt = c*Rc v`` and ``d(c*Rc)/dt = c*Rc [ω]×``. ``L_ω θu = θu``, so the law
``v = −λ L⁻¹ e`` gives ``v = −λ c*Rcᵀ c*tc``, ``ω = −λ θu``: a straight line of the camera
centre in the desired frame.

**2½D** (Malis–Chaumette–Boudet 1999, Sec. 3, written on the sphere for any central camera):
one point's unit ray ``Xs``, the log of its depth ratio ``log(ρ/ρ*)`` and θu of ``c*Rc``,

    s = [Xs, log(ρ/ρ*), θu],   s* = [Xs*, 0, 0],
    L = [[−(I − Xs Xsᵀ)/ρ, [Xs]×], [−Xsᵀ/ρ, 0], [0, L_ω]]

(``Ẋ = −v + [X]× ω`` for a point fixed in the world; ``ρ̇ = −Xsᵀ v``). The ray replaces the
paper's image coordinates ``(x, y)`` (eq. 9), so that the point may be seen anywhere on the
sphere; its three components carry two degrees of freedom and the log ratio the third
(the paper's ``log(Z/Z*)``), so ``L`` is ``7 × 6`` of rank 6.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.geometry import log_so3, skew, so3_jacobian_inverse

Array = NDArray[np.float64]


def pose_feature(cdMc: ArrayLike) -> tuple[Array, Array]:
    """PBVS feature ``s = [c*tc, θu]: (..., 6)`` (m, rad) and ``L: (..., 6, 6)`` of the poses
    ``cdMc: (..., 4, 4)`` of the current camera in the desired frame (module docstring)."""
    M = np.asarray(cdMc, dtype=float)
    R = M[..., :3, :3]
    thetau = log_so3(R)
    L = np.zeros(M.shape[:-2] + (6, 6))
    L[..., :3, :3] = R
    L[..., 3:, 3:] = so3_jacobian_inverse(thetau, "right")
    return np.concatenate([M[..., :3, 3], thetau], axis=-1), L


def two_half_d_feature(
    ray: ArrayLike, log_ratio: ArrayLike, rho: ArrayLike, thetau: ArrayLike
) -> tuple[Array, Array]:
    """2½D feature ``s = [Xs, log(ρ/ρ*), θu]: (..., 7)`` and ``L: (..., 7, 6)`` from the point's
    unit ray ``ray: (..., 3)`` (current camera frame), ``log_ratio: (...)``, its range
    ``rho: (...)`` (metres, > 0; an estimate in a real loop) and ``thetau: (..., 3)`` of
    ``c*Rc`` (rad)."""
    x = np.asarray(ray, dtype=float)
    lr = np.asarray(log_ratio, dtype=float)
    rho = np.asarray(rho, dtype=float)
    tu = np.asarray(thetau, dtype=float)
    inv = (1.0 / rho)[..., None, None]
    P = np.eye(3) - x[..., :, None] * x[..., None, :]
    L = np.zeros(x.shape[:-1] + (7, 6))
    L[..., :3, :3] = -P * inv
    L[..., :3, 3:] = skew(x)
    L[..., 3:4, :3] = -x[..., None, :] * inv
    L[..., 4:, 3:] = so3_jacobian_inverse(tu, "right")
    return np.concatenate([x, lr[..., None], tu], axis=-1), L
