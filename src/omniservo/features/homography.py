"""Benhimane–Malis task function built from a homography on the sphere, and its analysis.

With ``cMc* = (R, t)`` and the target plane ``n*ᵀ X* = 1``, the homography between the
spheres is ``H = R + t n*ᵀ`` (eq. 10). The task function (eq. 11)

    e_ν = (H − I) Xs*,      [e_ω]× = H − Hᵀ

needs only ``H`` (estimated from the two images) and one reference ray ``Xs*`` (the control
point); it is zero if and only if the camera is at the reference pose (Theorem 1).

Sign convention. The paper writes the motion of ``cMc*`` as ``ṫ = ν + [ω]× t``,
``Ṙ = [ω]× R``: its ``(ν, ω)`` is *minus* the camera twist ``(v, ω)`` of this library
(DESIGN §4, ``ṫ = −v − [ω]× t``, ``Ṙ = −[ω]× R``). Hence the interaction matrix here is
``−L`` of eq. (14) and the law of eq. (16) reads ``v = +λ_ν e_ν``, ``ω = +λ_ω e_ω``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.geometry import log_so3, skew, vex

Array = NDArray[np.float64]


def task_function(H: ArrayLike, Xs_star: ArrayLike) -> Array:
    """``e = [e_ν; e_ω]: (..., 6)`` of eq. (11) from ``H: (..., 3, 3)`` and the control point
    ``Xs_star: (..., 3)`` (a unit ray of the reference sphere)."""
    H = np.asarray(H, dtype=float)
    Xs_star = np.asarray(Xs_star, dtype=float)
    e_nu = np.einsum("...ij,...j->...i", H, Xs_star) - Xs_star
    e_omega = vex(H - np.swapaxes(H, -1, -2))
    return np.concatenate([e_nu, e_omega], axis=-1)


def task_from_pose(R: ArrayLike, t: ArrayLike, n_star: ArrayLike, Xs_star: ArrayLike) -> Array:
    """Eq. (12): ``e_ν = (t + (R − I) X*)/ρ*``, ``e_ω = 2 sin θ u + [n*]× t``, with
    ``X* = Xs*/(n*ᵀ Xs*)`` the control point on the plane. Shapes ``(..., 3, 3)``, ``(..., 3)``."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    n_star = np.asarray(n_star, dtype=float)
    Xs_star = np.asarray(Xs_star, dtype=float)
    rho_star = 1.0 / np.sum(n_star * Xs_star, axis=-1)
    X_star = rho_star[..., None] * Xs_star
    RX = np.einsum("...ij,...j->...i", R, X_star)
    e_nu = (t + RX - X_star) / rho_star[..., None]
    e_omega = 2.0 * vex(R) + np.cross(n_star, t)  # vex(R) = sin θ u
    return np.concatenate([e_nu, e_omega], axis=-1)


def L_omega(R: ArrayLike) -> Array:
    """Eq. (15): ``L_ω = I − (sin θ/2)[u]× − sin²(θ/2)(2I + [u]×²)``, ``(..., 3, 3)``."""
    thetau = log_so3(R)
    theta = np.linalg.norm(thetau, axis=-1)
    safe = np.where(theta > 0, theta, 1.0)
    U = skew(thetau / safe[..., None])
    s = np.sin(theta)[..., None, None]
    h = (np.sin(theta / 2.0) ** 2)[..., None, None]
    return np.eye(3) - 0.5 * s * U - h * (2.0 * np.eye(3) + U @ U)


def interaction_matrix(R: ArrayLike, t: ArrayLike, n_star: ArrayLike, Xs_star: ArrayLike) -> Array:
    """``L: (..., 6, 6)`` with ``ė = L [v; ω]`` for the camera twist of DESIGN §4.

    This is minus eq. (14) (see the module docstring):
    ``L = −[[I/ρ*, −[e_ν + Xs*]×], [[n*]×, −[n*]×[t]× + 2 L_ω]]`` with ``ρ* = 1/(n*ᵀ Xs*)``.
    It needs the 3D quantities (R, t, n*) and serves the stability analysis only; the law
    does not use it.
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    n_star = np.asarray(n_star, dtype=float)
    Xs_star = np.asarray(Xs_star, dtype=float)
    rho_star = 1.0 / np.sum(n_star * Xs_star, axis=-1)
    e_nu = task_from_pose(R, t, n_star, Xs_star)[..., :3]
    Nx = skew(n_star)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1], n_star.shape[:-1], Xs_star.shape[:-1])
    L = np.zeros(shape + (6, 6))
    L[..., :3, :3] = np.eye(3) / rho_star[..., None, None]
    L[..., :3, 3:] = -skew(e_nu + Xs_star)
    L[..., 3:, :3] = Nx
    L[..., 3:, 3:] = -Nx @ skew(t) + 2.0 * L_omega(R)
    return -L


def linearised_matrix(n_star: ArrayLike, Xs_star: ArrayLike, lambda_v: float, lambda_w: float) -> Array:
    """``L₀: (..., 6, 6)`` of the closed loop ``ė = −L₀ e`` at the goal (proof of Theorem 2):
    ``L₀ = [[λ_ν/ρ* I, −λ_ω [Xs*]×], [λ_ν [n*]×, 2 λ_ω I]]``."""
    n_star = np.asarray(n_star, dtype=float)
    Xs_star = np.asarray(Xs_star, dtype=float)
    rho_star = 1.0 / np.sum(n_star * Xs_star, axis=-1)
    L0 = np.zeros(np.broadcast_shapes(n_star.shape, Xs_star.shape)[:-1] + (6, 6))
    L0[..., :3, :3] = (lambda_v / rho_star)[..., None, None] * np.eye(3)
    L0[..., :3, 3:] = -lambda_w * skew(Xs_star)
    L0[..., 3:, :3] = lambda_v * skew(n_star)
    L0[..., 3:, 3:] = 2.0 * lambda_w * np.eye(3)
    return L0


def linearised_eigenvalues(rho_star: ArrayLike, lambda_v: float, lambda_w: float) -> Array:
    """Closed-form eigenvalues ``(..., 6)`` of :func:`linearised_matrix`, ascending.

    With ``a = λ_ν/ρ*`` and ``b = 2λ_ω`` they are ``a``, ``b`` and, twice each,
    ``(a + b ± √(a² + b²))/2`` — all positive. (The paper's list ``2λ, 4ρ*,
    2ρ* + λ ± √(λ² + 4ρ*²)`` with ``λ = λ_ν/λ_ω`` is this set multiplied by ``2ρ*/λ_ω``: its
    common factor ``λ_ω/(2ρ*)`` is missing.) Derivation: for an eigenvector ``[p; q]``,
    ``λ_ν λ_ω [n*]×[Xs*]× q = (a − μ)(μ − b) q``, and ``[n*]×[Xs*]× = Xs* n*ᵀ − (n*ᵀXs*) I``
    has eigenvalues ``0`` and ``−1/ρ*`` (twice), since ``n*ᵀ Xs* = 1/ρ*``.
    """
    rho_star = np.asarray(rho_star, dtype=float)
    a = lambda_v / rho_star
    b = np.full_like(a, 2.0 * lambda_w)
    root = np.sqrt(a * a + b * b)
    hi, lo = 0.5 * (a + b + root), 0.5 * (a + b - root)
    return np.sort(np.stack([a, b, hi, hi, lo, lo], axis=-1), axis=-1)
