"""Independent NumPy references of the control laws and of the free-camera plant.

Twists ``[v, ω]: (B, 6)`` in the current sensor frame (m/s, rad/s). Written from the papers
and ViSP's definitions, not from :mod:`omniservo.control`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from tests.reference.features import skew

Array = NDArray[np.float64]


def constant_gain(lam: float) -> object:
    """A gain ``λ(e) = λ``."""
    return lambda e: np.full(e.shape[0], float(lam))


def adaptive_gain(lambda0: float, lambda_inf: float, slope0: float) -> object:
    """ViSP's ``vpAdaptiveGain``: ``λ(x) = (λ₀ − λ∞) exp(−λ′₀ x/(λ₀ − λ∞)) + λ∞`` at ``x = ‖e‖∞``."""
    a = lambda0 - lambda_inf
    return lambda e: a * np.exp(-slope0 * np.max(np.abs(e), -1) / a) + lambda_inf


def saturate(twist: Array, max_linear: float | None, max_angular: float | None) -> Array:
    """ViSP's ``vpRobot::saturateVelocities``: divide the whole twist by the largest
    ``|component|/limit`` when it exceeds 1."""
    ratio = np.ones(twist.shape[0])
    if max_linear is not None:
        ratio = np.maximum(ratio, np.abs(twist[:, :3]).max(-1) / max_linear)
    if max_angular is not None:
        ratio = np.maximum(ratio, np.abs(twist[:, 3:]).max(-1) / max_angular)
    return twist / ratio[:, None]


def pseudo_inverse_law(
    e: Array,
    L_current: Array | None,
    L_desired: Array | None = None,
    interaction: str = "current",
    gain: object = None,
    dof: tuple[bool, ...] = (True,) * 6,
    bias: Array | None = None,
) -> Array:
    """``v = −λ L̂⁺ e`` (Chaumette–Hutchinson 2006; Comport eq. 10 with the drift of eq. 29,
    ``v = −L̂⁺(λ e + B)``) with ``L̂`` = current, desired or their mean (Malis), over the
    controlled columns ``dof`` (the others give zero)."""
    L = {"current": L_current, "desired": L_desired}.get(interaction)
    if interaction == "mean":
        L = 0.5 * (L_current + L_desired)
    lam = (gain or constant_gain(0.5))(e)[:, None]  # type: ignore[operator]
    rhs = lam * e if bias is None else lam * e + bias
    sel = np.flatnonzero(dof)
    twist = np.zeros((e.shape[0], 6))
    twist[:, sel] = -np.einsum("bij,bj->bi", np.linalg.pinv(L[:, :, sel]), rhs)
    return twist


def homography_law(e: Array, lambda_v: float, lambda_w: float) -> Array:
    """Benhimane–Malis eq. 16 in the library's twist sign: ``v = λ_ν e_ν``, ``ω = λ_ω e_ω``."""
    return np.concatenate([lambda_v * e[:, :3], lambda_w * e[:, 3:]], -1)


def decoupled_law(e_t: Array, L_t: Array, tu: Array, L_tu: Array, gain: object) -> Array:
    """Tahri's decoupled law (eq. 53–54): ``v = −λ L_v⁺ e_t`` from the translation invariants'
    ``L_t: (B, M, 6)``, then the ω that makes ``d(θu)/dt = L_θv v + L_θω ω = −λ θu`` exactly
    from θu's ``L_tu: (B, 3, 6)``. The gain sees the whole error ``(e_t, θu)``."""
    lam = gain(np.concatenate([e_t, tu], -1))[:, None]  # type: ignore[operator]
    v = -lam * np.einsum("bij,bj->bi", np.linalg.pinv(L_t[:, :, :3]), e_t)
    rhs = -lam * tu - np.einsum("bij,bj->bi", L_tu[:, :, :3], v)
    w = np.linalg.solve(L_tu[:, :, 3:], rhs[..., None])[..., 0]
    return np.concatenate([v, w], -1)


def twist_matrix(twist: Array) -> Array:
    """``[[ω]×, v], [0, 0]]: (B, 4, 4)``, the se(3) element of a twist."""
    T = np.zeros(twist.shape[:-1] + (4, 4))
    T[..., :3, :3] = skew(twist[..., 3:])
    T[..., :3, 3] = twist[..., :3]
    return T


def move(wMc: Array, twist: Array, dt: float) -> Array:
    """The free camera of DESIGN §4: ``wMc · exp(twist · dt)`` (matrix exponential, SciPy)."""
    return np.stack([M @ expm(T) for M, T in zip(wMc, twist_matrix(twist * dt), strict=True)])
