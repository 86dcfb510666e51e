"""Independent NumPy references of every servo feature: its value ``s`` and interaction matrix ``L``.

Written from the papers and the library's conventions (DESIGN §4, ``docs/errata.md``), not from
the library's feature code. Batch-first: points ``(B, N, 3)`` in the sensor frame (metres) give
``s: (B, M)`` and ``L: (B, M, 6)`` on the sensor twist ``[v, ω]`` (m/s, rad/s, sensor frame). A
point fixed in the world moves in the sensor frame as ``Ṗ = −v − ω × P``.

Where a feature is a smooth function of the unit rays only (Tahri's invariants and rotation
vector), ``L`` is obtained by the chain rule ``L = Σ_p ∂f/∂s_p · L_p`` with ``L_p`` the sphere
point's matrix and ``∂f/∂s_p`` by the complex step (exact to round-off, no subtraction), so no
closed-form row of the paper is trusted: only the feature's definition.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]
I3 = np.eye(3)
STEP = 1e-30  # complex step


def skew(a: Array) -> Array:
    """``[a]×: (..., 3, 3)`` of ``a: (..., 3)``."""
    z = np.zeros_like(a[..., 0])
    return np.stack(
        [
            np.stack([z, -a[..., 2], a[..., 1]], -1),
            np.stack([a[..., 2], z, -a[..., 0]], -1),
            np.stack([-a[..., 1], a[..., 0], z], -1),
        ],
        -2,
    )


def vex(A: Array) -> Array:
    """The vector ``a`` of a skew matrix ``A = [a]×: (..., 3, 3)``, from its lower entries."""
    return np.stack([A[..., 2, 1], A[..., 0, 2], A[..., 1, 0]], -1)


def norm(x: Array) -> Array:
    """Euclidean norm over the last axis, analytic (valid for complex steps)."""
    return np.sqrt(np.sum(x * x, axis=-1))


def motion(P: Array) -> Array:
    """``∂Ṗ/∂[v, ω] = [−I, [P]×]: (..., 3, 6)`` of a world-fixed point ``P`` (sensor frame)."""
    return np.concatenate([np.broadcast_to(-I3, P.shape + (3,)), skew(P)], -1)


def stack_rows(L: Array) -> Array:
    """``(B, N, k, 6)`` → ``(B, N·k, 6)``, rows ordered point by point."""
    return L.reshape(L.shape[0], -1, 6)


# --------------------------------------------------------------------------- points
def image_points(X: Array, xi: float) -> tuple[Array, Array]:
    """Normalised points of the unified model (Tahri eq. 1; Mei), ``m = (X, Y)/(Z + ξρ)``.

    ``s = (x₀, y₀, x₁, …): (B, 2N)``; ``L = ∂m/∂X · [−I, [X]×]: (B, 2N, 6)``, with the derivative
    of the projection written out: for ``den = Z + ξρ``, ``∂den/∂X = ξ X/ρ + e_z``.
    """
    rho = norm(X)
    den = X[..., 2] + xi * rho
    m = X[..., :2] / den[..., None]
    dden = xi * X / rho[..., None] + np.array([0.0, 0.0, 1.0])
    J = I3[:2] / den[..., None, None] - m[..., :, None] * dden[..., None, :] / den[..., None, None]
    return m.reshape(m.shape[0], -1), stack_rows(J @ motion(X))


def image_points_classic(X: Array) -> Array:
    """Chaumette–Hutchinson's perspective matrix (ξ = 0), ``(B, 2N, 6)``:
    ``[[−1/Z, 0, x/Z, xy, −(1 + x²), y], [0, −1/Z, y/Z, 1 + y², −xy, −x]]``."""
    Z = X[..., 2]
    x, y = X[..., 0] / Z, X[..., 1] / Z
    o = np.zeros_like(Z)
    rx = np.stack([-1 / Z, o, x / Z, x * y, -(1 + x * x), y], -1)
    ry = np.stack([o, -1 / Z, y / Z, 1 + y * y, -x * y, -x], -1)
    return stack_rows(np.stack([rx, ry], -2))


def sphere_rows(s: Array, rho: Array) -> Array:
    """``L_s = [(s sᵀ − I)/ρ, [s]×]: (..., 3, 6)`` of unit rays ``s`` at ranges ``rho``
    (Tahri eq. 74 as corrected in ``docs/errata.md``)."""
    ssT = s[..., :, None] * s[..., None, :]
    return np.concatenate([(ssT - I3) / rho[..., None, None], skew(s)], -1)


def sphere_points(X: Array) -> tuple[Array, Array]:
    """Points on the unit sphere ``s = X/ρ: (B, 3N)`` and ``L: (B, 3N, 6)`` (Tahri eq. 74, corrected)."""
    rho = norm(X)
    s = X / rho[..., None]
    return s.reshape(s.shape[0], -1), stack_rows(sphere_rows(s, rho))


def twist_transform(aMb: Array) -> Array:
    """``aVb = [[R, [t]×R], [0, R]]: (..., 6, 6)`` carrying a twist from frame b to frame a."""
    R, t = aMb[..., :3, :3], aMb[..., :3, 3]
    V = np.zeros(aMb.shape[:-2] + (6, 6))
    V[..., :3, :3] = V[..., 3:, 3:] = R
    V[..., :3, 3:] = skew(t) @ R
    return V


def rig_points(P: Array, rMc: Array, cam_of: Array, kind: str, xi: Array) -> tuple[Array, Array]:
    """Multi-camera IBVS: each point ``P: (B, F, 3)`` (rig frame) in its camera ``cam_of: (F,)``
    (``rMc: (K, 4, 4)``, ``xi: (K,)``) as a normalised point (``kind="image"``) or a unit ray,
    and its rows on the rig twist, ``L_c · cVr`` (``v_c = cVr v_r``): ``(B, 2F or 3F)``,
    ``(B, 2F or 3F, 6)``."""
    cMr = np.linalg.inv(rMc)[cam_of]  # (F, 4, 4)
    X = np.einsum("fij,bfj->bfi", cMr[:, :3, :3], P) + cMr[:, :3, 3]
    rows = 2 if kind == "image" else 3
    s, L = [], []
    for f in range(P.shape[1]):
        one = (
            image_points(X[:, f : f + 1], float(xi[cam_of[f]]))
            if kind == "image"
            else sphere_points(X[:, f : f + 1])
        )
        s.append(one[0])
        L.append(one[1] @ twist_transform(cMr[f]))
    return np.concatenate(s, -1), np.concatenate(L, -2).reshape(P.shape[0], rows * P.shape[1], 6)


# --------------------------------------------------------------------------- chain rule on rays
def ray_gradient(f: Callable[[Array], Array], S: Array) -> Array:
    """``∂f/∂S: (B, M, N, 3)`` of a function ``f: (B, N, 3) → (B, M)`` analytic in the rays,
    by the complex step ``Im f(S + i h e_k)/h``."""
    B, N, _ = S.shape
    cols = []
    for k in range(3 * N):
        dS = np.zeros((B, N, 3), dtype=complex)
        dS.reshape(B, -1)[:, k] = 1j * STEP
        cols.append(f(S + dS).imag / STEP)
    return np.stack(cols, -1).reshape(B, -1, N, 3)


def chain(f: Callable[[Array], Array], S: Array, rho: Array) -> Array:
    """``L = Σ_p ∂f/∂s_p L_{s_p}: (B, M, 6)`` of a function of the rays ``S: (B, N, 3)``."""
    return np.einsum("bmnk,bnkj->bmj", ray_gradient(f, S), sphere_rows(S, rho))


# --------------------------------------------------------------------------- Tahri's invariants
def pairs(n: int) -> tuple[Array, Array]:
    """Pairs ``i < j``, lexicographic (the library's order)."""
    return np.triu_indices(n, 1)


def triangles(n: int) -> Array:
    """Triangles ``i < j < k``, lexicographic, ``(M, 3)``."""
    return np.array([(i, j, k) for i in range(n) for j in range(i + 1, n) for k in range(j + 1, n)])


def invariant_values(kind: str, S: Array, weights: Array | None = None) -> Array:
    """Tahri's rotation invariants ``(B, M)`` of rays ``S: (B, N, 3)`` (Sec. 3.2): ``cos_alpha``
    = sᵢ·sⱼ (eq. 38), ``d`` = ‖sᵢ − sⱼ‖ (eq. 37), ``inv_d`` = 1/d, ``weighted_inv_d`` = wᵢⱼ/d
    (eq. 52), ``area`` = 1/√Δ with Δ the planar triangle's area (eq. 36)."""
    if kind == "area":
        t = triangles(S.shape[1])
        a, b, c = S[:, t[:, 0]], S[:, t[:, 1]], S[:, t[:, 2]]
        return 1.0 / np.sqrt(0.5 * norm(np.cross(b - a, c - a)))
    i, j = pairs(S.shape[1])
    if kind == "cos_alpha":
        return np.sum(S[:, i] * S[:, j], -1)
    d = norm(S[:, i] - S[:, j])
    out = {"d": d, "inv_d": 1.0 / d}.get(kind)
    if out is not None:
        return out
    assert kind == "weighted_inv_d" and weights is not None
    return weights / d


def invariants(kind: str, X: Array, weights: Array | None = None) -> tuple[Array, Array]:
    """``s: (B, M)`` and ``L: (B, M, 6)`` of :func:`invariant_values` at points ``X: (B, N, 3)``;
    the weights of ``weighted_inv_d`` are constants of the desired pose (eq. 52)."""
    rho = norm(X)
    S = X / rho[..., None]
    f = lambda R: invariant_values(kind, R, weights)  # noqa: E731
    return f(S), chain(f, S, rho)


def lift(uv: Array, K: Array, xi: float) -> Array:
    """Unit rays ``(…, N, 3)`` of pixels (DESIGN §4, Tahri eq. 2); analytic, so complex steps pass."""
    m = (uv - K[:2, 2]) @ np.linalg.inv(K[:2, :2]).T
    r2 = np.sum(m * m, -1)
    g = (xi + np.sqrt(1 + (1 - xi * xi) * r2)) / (1 + r2)
    return np.concatenate([g[..., None] * m, (g - xi)[..., None]], -1)


def pair_weights(uv_star: Array, K: Array, xi: float) -> Array:
    """``wᵢⱼ = 1/‖∂(1/d*ᵢⱼ)/∂(p*ᵢ, p*ⱼ)‖: (B, M)`` (Tahri eq. 46–52) from desired pixels
    ``(B, N, 2)``: the derivative of 1/d* with respect to the four pixel coordinates."""
    B, N, _ = uv_star.shape
    i, j = pairs(N)
    grads = []
    for k in range(2 * N):
        du = np.zeros((B, N, 2), dtype=complex)
        du.reshape(B, -1)[:, k] = 1j * STEP
        S = lift(uv_star + du, K, xi)
        grads.append((1.0 / norm(S[:, i] - S[:, j])).imag / STEP)
    G = np.stack(grads, -1)  # (B, M, 2N), zero outside the pair's own pixels
    return 1.0 / np.sqrt(np.sum(G * G, -1))


# --------------------------------------------------------------------------- rotation vector
def virtual_coefficients(S_star: Array, rule: str = "tangent") -> tuple[Array, Array]:
    """Coefficients ``a1, a2: (N,)`` of the virtual points from desired rays ``(N, 3)``
    (Tahri eq. 20–23): ``a1ᵢ = 1/‖Σ s*ᵢ‖``; ``P*_v2`` the unit major axis of the rays' spread
    projected ⟂ ``P*_v1`` (``rule="tangent"``: of the rays projected onto that plane;
    ``"covariance"``: the rays' 3×3 covariance, its axis then projected); ``a2`` the least-norm
    coefficients with ``Σ a2ᵢ (v*₂·s*ᵢ) = 1`` and ``Σ a2ᵢ (v*₃·s*ᵢ) = 0`` (``B₂₃⁺ e₁``; the ``C``
    of eq. 22 adds a multiple of ``a1``, which the Gram–Schmidt of eq. 14 removes)."""
    total = S_star.sum(0)
    v1 = total / np.linalg.norm(total)
    T = S_star - (S_star @ v1)[:, None] * v1 if rule == "tangent" else S_star - S_star.mean(0)
    _, V = np.linalg.eigh(T.T @ T)
    v2 = V[:, 2] - (V[:, 2] @ v1) * v1
    v2 /= np.linalg.norm(v2)
    v3 = np.cross(v1, v2)
    B23 = np.stack([S_star @ v2, S_star @ v3])
    a2 = np.linalg.pinv(B23)[:, 0]
    return np.full(len(S_star), 1.0 / np.linalg.norm(total)), a2


def basis(S: Array, a1: Array, a2: Array) -> Array:
    """``R_n = [v_n1, v_n2, v_n3]: (B, 3, 3)`` of the virtual points ``P_vk = Σ a_kᵢ sᵢ`` by
    Gram–Schmidt (eq. 12–15); analytic."""
    P1, P2 = np.einsum("n,bnk->bk", a1, S), np.einsum("n,bnk->bk", a2, S)
    v1 = P1 / norm(P1)[..., None]
    w = P2 - np.sum(P2 * v1, -1)[..., None] * v1
    v2 = w / norm(w)[..., None]
    return np.stack([v1, v2, np.cross(v1, v2)], -1)


def log_rotation(R: Array) -> Array:
    """θu of rotation matrices ``(B, 3, 3)``, analytic (for complex steps; θ away from 0 and π)."""
    c = (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0
    theta = np.arccos(c)
    return (theta / (2.0 * np.sin(theta)))[..., None] * vex(R - np.swapaxes(R, -1, -2))


def two_point_coefficients(n: int, i: int = 0, j: int = 1) -> tuple[Array, Array]:
    """The two-point basis of Sec. 3.1.2 (eq. 8–10) as virtual points: ``a1 = e_i``, ``a2 = e_j``."""
    a1, a2 = np.zeros(n), np.zeros(n)
    a1[i], a2[j] = 1.0, 1.0
    return a1, a2


def rotation_vector(
    X: Array, S_star: Array, coefficients: tuple[Array, Array] | None = None
) -> tuple[Array, Array]:
    """θu of ``R = R*_n R_nᵀ`` (eq. 16, the library's ``c*Rc``): ``s: (B, 3)``, ``L: (B, 3, 6)``
    at current points ``X: (B, N, 3)``, desired rays ``S_star: (N, 3)``, with the virtual points'
    ``coefficients`` (default :func:`virtual_coefficients`)."""
    a1, a2 = virtual_coefficients(S_star) if coefficients is None else coefficients
    Rn_star = basis(S_star[None], a1, a2)[0]
    rho = norm(X)
    S = X / rho[..., None]
    f = lambda R: log_rotation(Rn_star @ np.swapaxes(basis(R, a1, a2), -1, -2))  # noqa: E731
    return f(S), chain(f, S, rho)


def thetau(R: Array) -> Array:
    """θu ``(B, 3)`` of rotation matrices (SciPy's log, for values near 0 as well)."""
    return Rotation.from_matrix(R).as_rotvec()


def right_jacobian_inverse(tu: Array) -> Array:
    """``J_r⁻¹(θu) = I + ½[θu]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [θu]×²: (B, 3, 3)``:
    ``d(θu)/dt`` for ``Ṙ = R [ω]×`` (Malis–Chaumette–Boudet 1999 eq. 14)."""
    th = np.linalg.norm(tu, axis=-1)
    small = th < 1e-4
    t = np.where(small, 1.0, th)
    k = np.where(small, 1.0 / 12.0 + th**2 / 720.0, 1 / t**2 - (1 + np.cos(t)) / (2 * t * np.sin(t)))
    U = skew(tu)
    return I3 + 0.5 * U + k[..., None, None] * U @ U


# --------------------------------------------------------------------------- homography task
def homography_task(R: Array, t: Array, n_star: Array, Xs_star: Array) -> tuple[Array, Array]:
    """Benhimane–Malis' task ``e = (e_ν, e_ω): (B, 6)`` (eq. 11) from ``cMc* = (R, t)`` and the
    plane ``n*ᵀX* = 1``: ``H = R + t n*ᵀ`` (eq. 10), ``e_ν = (H − I) Xs*``, ``[e_ω]× = H − Hᵀ``;
    and ``L: (B, 6, 6)`` on the camera twist, derived from ``Ṙ = −[ω]×R``, ``ṫ = −v − [ω]×t``:
    ``Ḣ = −[ω]×H − v n*ᵀ``, hence ``ė_ν = −v (n*ᵀXs*) + [H Xs*]× ω`` and, with
    ``[ω]×H + Hᵀ[ω]× = [(tr H · I − H) ω]×``, ``ė_ω = −[n*]× v + (H − tr H · I) ω``
    (the sign of ``L`` is minus eq. 14's, see ``docs/errata.md``)."""
    H = R + t[..., :, None] * n_star[..., None, :]
    HX = np.einsum("...ij,...j->...i", H, Xs_star)
    e = np.concatenate([HX - Xs_star, vex(H - np.swapaxes(H, -1, -2))], -1)
    L = np.zeros(H.shape[:-2] + (6, 6))
    L[..., :3, :3] = -np.sum(n_star * Xs_star, -1)[..., None, None] * I3
    L[..., :3, 3:] = skew(HX)
    L[..., 3:, :3] = -skew(np.broadcast_to(n_star, t.shape))
    L[..., 3:, 3:] = H - np.trace(H, axis1=-2, axis2=-1)[..., None, None] * I3
    return e, L


# --------------------------------------------------------------------------- Plücker rays
def plucker(
    P: Array, C: Array, anchors: Array | None = None, ranges: Array | None = None
) -> tuple[Array, Array]:
    """Comport's lines ``s = (q̂₀ … q̂_F−1, q′₀ … q′_F−1): (B, 6F)`` of rig-frame points
    ``P: (B, F, 3)`` seen from centres ``C: (F, 3)``, ``q̂ = (P − C)/‖P − C‖``, ``q′ = q̂ × C``
    (eq. 3, 15 in the ``q × P`` order of the errata), and the model ``L: (B, 6F, 6)`` with the
    anchor ``A`` (default ``C``, else e.g. ``P⊥``) as the line's rig-fixed point and the signed
    range ``ρ = (P − A)·q̂`` (or model ``ranges (B, F)``): the rate of the direction to the model
    point ``P̂ = A + ρ q̂``, ``L_q = π [−I, [P̂]×]/ρ`` (π = I − q̂q̂ᵀ; eq. 16–19), and
    ``L_q′ = −[A]× L_q`` (eq. 21)."""
    D = P - C
    q = D / norm(D)[..., None]
    qm = np.cross(q, np.broadcast_to(C, q.shape))
    A = np.broadcast_to(C, q.shape) if anchors is None else anchors
    rho = np.sum((P - A) * q, -1) if ranges is None else ranges
    pi = I3 - q[..., :, None] * q[..., None, :]
    Lq = pi @ motion(A + rho[..., None] * q) / rho[..., None, None]
    Lm = -skew(A) @ Lq
    s = np.concatenate([q.reshape(len(q), -1), qm.reshape(len(q), -1)], -1)
    return s, np.concatenate([stack_rows(Lq), stack_rows(Lm)], -2)


def closest_point(s: Array) -> Array:
    """``P⊥ = q′ × q̂: (B, F, 3)`` of stacked lines ``s: (B, 6F)`` (eq. 22 corrected)."""
    B, M = s.shape
    q, qm = s[:, : M // 2].reshape(B, -1, 3), s[:, M // 2 :].reshape(B, -1, 3)
    return np.cross(qm, q)


def plucker_bias(P: Array, s: Array, anchor_rate: Array, ranges: Array | None = None) -> Array:
    """Eq. 29 with the errata's moment term, ``(B, 6F)``: the drift of the lines when their
    reference ``A = P⊥`` moves at ``Ȧ``: ``B_q = −π Ȧ/ρ⊥``, ``B_q′ = [q̂]× Ȧ − [A]× B_q``."""
    B, M = s.shape
    q = s[:, : M // 2].reshape(B, -1, 3)
    A = closest_point(s)
    rho = np.sum((P - A) * q, -1) if ranges is None else ranges
    Bq = -(anchor_rate - q * np.sum(q * anchor_rate, -1)[..., None]) / rho[..., None]
    Bm = np.cross(q, anchor_rate) - np.cross(A, Bq)
    return np.concatenate([Bq.reshape(B, -1), Bm.reshape(B, -1)], -1)


def select_components(x: Array, components: str, axis: int) -> Array:
    """Keep the direction half, the moment half or both along ``axis`` of a stacked line quantity."""
    half = x.shape[axis] // 2
    idx = {"both": slice(None), "direction": slice(0, half), "moment": slice(half, None)}[components]
    return x[(slice(None),) * (axis % x.ndim) + (idx,)]


# --------------------------------------------------------------------------- pose features
def pbvs(cdMc: Array) -> tuple[Array, Array]:
    """PBVS features ``s = [c*tc, θu(c*Rc)]: (B, 6)`` and ``L = [[c*Rc, 0], [0, J_r⁻¹]]``
    (``d(c*tc)/dt = c*Rc v``, ``d(c*Rc)/dt = c*Rc [ω]×``; docs/baselines.md)."""
    R, t = cdMc[:, :3, :3], cdMc[:, :3, 3]
    tu = thetau(R)
    L = np.zeros((len(R), 6, 6))
    L[:, :3, :3] = R
    L[:, 3:, 3:] = right_jacobian_inverse(tu)
    return np.concatenate([t, tu], -1), L


def two_half_d(X: Array, rho_star: Array, cdRc: Array) -> tuple[Array, Array]:
    """2½D features of one point ``X: (B, 3)`` (Malis et al. 1999, on the sphere):
    ``s = [Xs, log(ρ/ρ*), θu(c*Rc)]: (B, 7)``, ``L = [[(XsXsᵀ − I)/ρ, [Xs]×], [−Xsᵀ/ρ, 0],
    [0, J_r⁻¹]]: (B, 7, 6)`` (``ρ̇ = Xsᵀ Ẋ = −Xsᵀ v``)."""
    rho = norm(X)
    xs = X / rho[:, None]
    tu = thetau(cdRc)
    L = np.zeros((len(X), 7, 6))
    L[:, :3] = sphere_rows(xs, rho)
    L[:, 3, :3] = -xs / rho[:, None]
    L[:, 4:, 3:] = right_jacobian_inverse(tu)
    return np.concatenate([xs, np.log(rho / rho_star)[:, None], tu], -1), L
