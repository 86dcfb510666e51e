"""The virtual points of Tahri et al. 2013 (Sec. 3.1.2–3.1.4, eq. 12, 20–23): the coefficients
``a1``, ``a2`` computed once from the desired rays ``s*: (..., N, 3)`` (unit, desired camera
frame), and the desired basis ``R*_n`` they give. The rotation vector built on them, θu, ζ_nv and
its interaction matrix, is in :mod:`omniservo.features.rotation_vector`.

**Principal axis and degeneracies.** ``rule="tangent"`` (default) takes the major axis of the
rays' spread *about the centroid direction*: the 2×2 second moment of the rays projected onto
the plane ⟂ v*_n1 (those projections have zero mean, so it is their covariance). The major
eigenvector is ⟂ v*_n1 by construction, which makes eq. (23) exact and B₂₃B₂₃ᵀ diagonal.
``rule="covariance"`` is the literal reading of Sec. 3.1.4: the major eigenvector of the
rays' 3×3 covariance, projected onto the plane ⟂ v*_n1; it fails when that axis points along the
centroid (e.g. rays on a wide great-circle arc), which the tangent rule never does. Under a pure
rotation both give the exact θu (Lemma 1 holds for *any* fixed coefficients); they differ only
in which basis is attached to the rays, hence slightly in θu away from pure rotations.

The sign of the axis does not matter: flipping it flips ``a2``, so ``v_n2`` and ``v_n3`` flip in
both bases and ``R = R*_n D D R_nᵀ`` (D = diag(1, −1, −1)) and ζ_nv are unchanged. The sign is
still fixed deterministically: the first reference point whose ``|component|`` along the axis is
within ``TIE_TOL`` of the largest is on its positive side.


The reference's status bits (``NO_CENTROID``, ``COINCIDENT``, ``ISOTROPIC``,
``AXIS_ALONG_CENTROID``, and ``TOO_FEW_POINTS``, ``NON_FINITE`` of the desired rays) are those
of :mod:`omniservo.features.rotation_vector`'s status word; this side runs once per reference,
in NumPy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.geometry import tangent_basis
from omniservo.status import Status, is_valid

Array = NDArray[np.float64]
StatusWord = NDArray[np.int16]
"""A :class:`~omniservo.status.Status` word per trial, ``(...)``."""
AxisRule = Literal["tangent", "covariance"]

CENTROID_TOL = 1e-6
"""``NO_CENTROID`` where the mean resultant length ‖Σ s*ᵢ‖/N is at most this."""
SPREAD_TOL = 1e-12
"""``COINCIDENT`` where the larger principal moment of the desired rays projected onto the plane
⟂ the centroid direction is at most this (an RMS spread of 1e-6 rad along the major axis)."""
ISOTROPY_TOL = 1e-6
"""``ISOTROPIC`` where the two tangent (or the two largest covariance) moments differ by at most
this fraction of the larger one."""
AXIS_TOL = 1e-6
"""``AXIS_ALONG_CENTROID`` where the major covariance axis has a component ⟂ v*_n1 of at most this."""
TIE_TOL = 1e-6
"""Entries within this fraction of the largest count as tied (fallback point, sign of the axis)."""
BASIS_TOL = 1e-10
"""``CURRENT_DEGENERATE`` where ``‖P_v1‖ ≤ BASIS_TOL Σ|a1ᵢ|`` or ``‖P_v2 ⟂ v_n1‖ ≤ BASIS_TOL Σ|a2ᵢ|``."""


# ----------------------------------------------------------------------------- small helpers
def as_rays(s: ArrayLike, name: str = "s") -> Array:
    s = np.asarray(s, dtype=float)
    if s.ndim < 2 or s.shape[-1] != 3:
        raise ValueError(f"{name}: expected rays of shape (..., N, 3), got {s.shape}")
    return s


def _clean(s: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Rays with non-finite sets zeroed, and the per-set finiteness ``(...)``."""
    finite = np.asarray(np.isfinite(s).all(axis=(-2, -1)))
    return np.where(finite[..., None, None], s, 0.0), finite


def _safe(x: Array, ok: NDArray[np.bool_]) -> Array:
    return np.where(ok, x, 1.0)


def _dot(a: Array, b: Array) -> Array:
    return np.sum(a * b, axis=-1)


def _first_near_max(x: Array) -> NDArray[np.intp]:
    """Index ``(..., 1)`` of the first entry within ``TIE_TOL`` (relative) of the maximum of ``x: (..., N)``.

    Ties are common by design (a symmetric target), so "first on ties" must not depend on
    round-off: a plain argmax would pick whichever tied entry noise makes largest.
    """
    top = x.max(axis=-1, keepdims=True)
    return np.argmax(x >= top - TIE_TOL * np.abs(top), axis=-1)[..., None]


def _pinv2_first_column(g11: Array, g12: Array, g22: Array, rtol: float = 1e-12) -> tuple[Array, Array]:
    """First column of the pseudo-inverse of the symmetric PSD 2×2 ``[[g11, g12], [g12, g22]]``."""
    half = 0.5 * (g11 - g22)
    r = np.hypot(half, g12)
    mean = 0.5 * (g11 + g22)
    lam = (mean + r, mean - r)
    phi = 0.5 * np.arctan2(g12, half)
    vecs = ((np.cos(phi), np.sin(phi)), (-np.sin(phi), np.cos(phi)))
    out0 = np.zeros_like(g11)
    out1 = np.zeros_like(g11)
    for lk, (c0, c1) in zip(lam, vecs, strict=True):
        keep = lk > rtol * lam[0]
        inv = np.where(keep, 1.0 / _safe(lk, keep), 0.0)
        out0 = out0 + inv * c0 * c0
        out1 = out1 + inv * c1 * c0
    return out0, out1


# ----------------------------------------------------------------------------- reference
@dataclass(frozen=True)
class VirtualPointReference:
    """The virtual-point coefficients and the desired basis, computed once from the desired rays.

    ``a1, a2: (..., N)`` are the coefficients of eq. (12) (dimensionless), ``basis: (..., 3, 3)``
    is ``R*_n = [v*_n1, v*_n2, v*_n3]`` (desired camera frame, columns) and ``status: (...)`` the
    reference's status bits. Invalid references have zero coefficients and an identity basis.
    """

    a1: Array
    a2: Array
    basis: Array
    status: StatusWord

    @property
    def n_points(self) -> int:
        """Number of points N."""
        return int(self.a1.shape[-1])


def _finish_reference(S: Array, a1: Array, a2: Array, status: StatusWord) -> VirtualPointReference:
    bad = ~is_valid(status)
    a1 = np.where(bad[..., None], 0.0, a1)
    a2 = np.where(bad[..., None], 0.0, a2)
    basis = basis_of(S, a1, a2, None)[0]  # the same code as the current basis
    basis = np.where(bad[..., None, None], np.eye(3), basis)
    return VirtualPointReference(a1, a2, basis, status)


def virtual_point_reference(s_star: ArrayLike, rule: AxisRule = "tangent") -> VirtualPointReference:
    """Coefficients ``a1, a2`` of the virtual points from the desired rays ``s_star: (..., N, 3)``.

    ``P*_v1 = Σ s*ᵢ/‖Σ s*ᵢ‖`` (eq. 20, ``a1ᵢ = 1/‖Σ s*ᵢ‖``). ``P*_v2`` is the unit vector ⟂ v*_n1
    along the major principal axis (``rule``, see the module docstring), and ``a2`` the first
    column of ``C B₂₃⁺`` (eq. 22–23) with ``B = [v*_n1 v*_n2 v*_n3]ᵀ S*`` and ``C = I − 𝟙 b₁ᵀ/‖Σ s*ᵢ‖``
    (the column index of eq. 22's ``c_lm`` must be m for eq. 21 to hold), so that
    ``Σ a2ᵢ s*ᵢ = P*_v2`` exactly. (C only removes the part of ``P*_v2`` along ``P*_v1``: it changes
    ``a2`` by a multiple of ``a1``, which eq. 14 removes anyway, and leaves ζ_nv unchanged too.)
    Degeneracies set the status bits of the module docstring.
    """
    if rule not in ("tangent", "covariance"):
        raise ValueError(f"rule: expected 'tangent' or 'covariance', got {rule!r}")
    S, finite = _clean(as_rays(s_star, "s_star"))
    N = S.shape[-2]
    Nf = float(max(N, 1))
    status = np.where(finite, Status.OK, Status.NON_FINITE).astype(np.int16)
    if N < 3:
        status |= Status.TOO_FEW_POINTS

    total = S.sum(axis=-2)
    norm = np.linalg.norm(total, axis=-1)
    has_centroid = norm > CENTROID_TOL * Nf
    status |= np.where(has_centroid, Status.OK, Status.NO_CENTROID).astype(np.int16)
    v1 = np.where(has_centroid[..., None], total / _safe(norm, has_centroid)[..., None], [0.0, 0.0, 1.0])

    # Spread about the centroid direction: tangent coordinates of every ray.
    e, f = tangent_basis(v1)
    pe = _dot(S, e[..., None, :])
    pf = _dot(S, f[..., None, :])
    m11, m22, m12 = (pe * pe).sum(-1) / Nf, (pf * pf).sum(-1) / Nf, (pe * pf).sum(-1) / Nf
    half = 0.5 * (m11 - m22)
    r = np.hypot(half, m12)
    lam1 = 0.5 * (m11 + m22) + r
    spread = lam1 > SPREAD_TOL
    status |= np.where(spread | ~has_centroid, Status.OK, Status.COINCIDENT).astype(np.int16)
    if rule == "tangent":
        phi = 0.5 * np.arctan2(m12, half)
        axis = np.cos(phi)[..., None] * e + np.sin(phi)[..., None] * f
        isotropic = 2.0 * r <= ISOTROPY_TOL * lam1
        along = np.zeros_like(isotropic)
    else:
        D = S - S.sum(axis=-2, keepdims=True) / Nf
        w, V = np.linalg.eigh(np.swapaxes(D, -1, -2) @ D / Nf)
        major = V[..., :, 2]
        proj = major - _dot(major, v1)[..., None] * v1
        pn = np.linalg.norm(proj, axis=-1)
        axis = proj / _safe(pn, pn > 0.0)[..., None]
        isotropic = w[..., 2] - w[..., 1] <= ISOTROPY_TOL * w[..., 2]
        along = (pn <= AXIS_TOL) & ~isotropic
    usable = has_centroid & spread
    status |= np.where(isotropic & usable, Status.ISOTROPIC, Status.OK).astype(np.int16)
    status |= np.where(along & usable, Status.AXIS_ALONG_CENTROID, Status.OK).astype(np.int16)

    # Fallback axis: towards the ray farthest from the centroid direction (first on ties).
    t2 = pe * pe + pf * pf
    if N > 0:
        k = _first_near_max(t2)
        ke, kf = np.take_along_axis(pe, k, -1)[..., 0], np.take_along_axis(pf, k, -1)[..., 0]
        kn = np.hypot(ke, kf)
        fallback = (ke[..., None] * e + kf[..., None] * f) / _safe(kn, kn > 0.0)[..., None]
        axis = np.where((isotropic | along)[..., None], fallback, axis)

    # Deterministic sign (θu does not depend on it): the largest |b2ᵢ| is positive.
    b2 = _dot(S, axis[..., None, :])
    if N > 0:
        big = np.take_along_axis(b2, _first_near_max(np.abs(b2)), -1)[..., 0]
        sgn = np.where(big < 0.0, -1.0, 1.0)
        axis = sgn[..., None] * axis
        b2 = sgn[..., None] * b2
    v3 = np.cross(v1, axis)
    b1 = _dot(S, v1[..., None, :])
    b3 = _dot(S, v3[..., None, :])
    g0, g1 = _pinv2_first_column((b2 * b2).sum(-1), (b2 * b3).sum(-1), (b3 * b3).sum(-1))
    q = b2 * g0[..., None] + b3 * g1[..., None]  # B₂₃⁺ e₁
    a2 = q - (b1 * q).sum(-1, keepdims=True) / _safe(norm, has_centroid)[..., None]
    a1 = np.broadcast_to((1.0 / _safe(norm, has_centroid))[..., None], a2.shape)
    # A non-finite set reports only that (its zeroed rays would also look degenerate).
    status = np.where(
        finite, status, Status.NON_FINITE | (Status.TOO_FEW_POINTS if N < 3 else Status.OK)
    ).astype(np.int16)
    return _finish_reference(S, a1, a2, status)


def two_point_reference(s_star: ArrayLike, i: int = 0, j: int = 1) -> VirtualPointReference:
    """The two-point basis of Sec. 3.1.2 (eq. 8–10) as virtual points: ``a1 = e_i``, ``a2 = e_j``.

    ``v1 = sᵢ``, ``v2`` the unit part of ``sⱼ`` ⟂ ``sᵢ``, ``v3 = v1 × v2``. Status: N < 2 →
    ``TOO_FEW_POINTS``; the two desired rays parallel or antipodal → ``COINCIDENT``.
    """
    S, finite = _clean(as_rays(s_star, "s_star"))
    N = S.shape[-2]
    status = np.where(finite, Status.OK, Status.NON_FINITE).astype(np.int16)
    a1 = np.zeros(S.shape[:-1])
    a2 = np.zeros(S.shape[:-1])
    if N < 2:
        return _finish_reference(S, a1, a2, status | Status.TOO_FEW_POINTS)
    if not (0 <= i < N and 0 <= j < N) or i == j:
        raise ValueError(f"i, j: expected two distinct point indices in [0, {N}), got {i}, {j}")
    a1[..., i] = 1.0
    a2[..., j] = 1.0
    out = basis_of(S, a1, a2, None)[1]
    ok = (out[..., 0] > 0.5) & (out[..., 1] > BASIS_TOL)
    status |= np.where(ok | ~finite, Status.OK, Status.COINCIDENT).astype(np.int16)
    return _finish_reference(S, a1, a2, status)


def as_reference(reference: ArrayLike | VirtualPointReference, rule: AxisRule) -> VirtualPointReference:
    if isinstance(reference, VirtualPointReference):
        return reference
    return virtual_point_reference(reference, rule)


# ----------------------------------------------------------------------------- the basis
@batch_kernel
def _basis_kernel(
    s: Array,
    a1: Array,
    a2: Array,
    rho: Array,
    with_zeta: bool,
    R: Array,
    out: Array,
    zeta: Array,
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    """Per trial: the basis of eq. (12)–(15) into ``R``, ``(n1, n2, finite, usable ranges)`` into
    ``out`` and, if ``with_zeta``, ζ_nv into ``zeta`` (derived in
    :mod:`omniservo.features.rotation_vector`)."""
    N = s.shape[1]
    for chunk in numba.prange(nchunks):
        M1 = np.empty((3, 3))
        for b in chunk_range(chunk, nchunks, s.shape[0]):
            finite = True
            p1x = p1y = p1z = p2x = p2y = p2z = 0.0
            for n in range(N):
                x, y, z = s[b, n, 0], s[b, n, 1], s[b, n, 2]
                if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                    finite = False
                    break
                p1x += a1[b, n] * x
                p1y += a1[b, n] * y
                p1z += a1[b, n] * z
                p2x += a2[b, n] * x
                p2y += a2[b, n] * y
                p2z += a2[b, n] * z
            if not finite:
                p1x = p1y = p1z = p2x = p2y = p2z = 0.0
            n1 = math.sqrt(p1x * p1x + p1y * p1y + p1z * p1z)
            i1 = 1.0 / n1 if n1 > 0.0 else 1.0
            v1x, v1y, v1z = p1x * i1, p1y * i1, p1z * i1
            c = p2x * v1x + p2y * v1y + p2z * v1z
            wx, wy, wz = p2x - c * v1x, p2y - c * v1y, p2z - c * v1z
            r = wx * v1x + wy * v1y + wz * v1z  # second Gram–Schmidt pass
            wx, wy, wz = wx - r * v1x, wy - r * v1y, wz - r * v1z
            n2 = math.sqrt(wx * wx + wy * wy + wz * wz)
            i2 = 1.0 / n2 if n2 > 0.0 else 1.0
            v2x, v2y, v2z = wx * i2, wy * i2, wz * i2
            v3x, v3y, v3z = v1y * v2z - v1z * v2y, v1z * v2x - v1x * v2z, v1x * v2y - v1y * v2x
            R[b, 0, 0], R[b, 1, 0], R[b, 2, 0] = v1x, v1y, v1z
            R[b, 0, 1], R[b, 1, 1], R[b, 2, 1] = v2x, v2y, v2z
            R[b, 0, 2], R[b, 1, 2], R[b, 2, 2] = v3x, v3y, v3z
            out[b, 0], out[b, 1], out[b, 2], out[b, 3] = n1, n2, 1.0 if finite else 0.0, 0.0
            for i in range(3):
                for j in range(3):
                    zeta[b, i, j] = 0.0
            if not (with_zeta and finite and n1 > 0.0 and n2 > 0.0):
                continue
            # M1 = Σ a1ᵢ (sᵢsᵢᵀ − I)/ρᵢ and q2 = v3ᵀ M2 = Σ a2ᵢ ((v3·sᵢ) sᵢ − v3)/ρᵢ.
            for i in range(3):
                for j in range(3):
                    M1[i, j] = 0.0
            q2x = q2y = q2z = 0.0
            usable = True
            for n in range(N):
                rn = rho[b, n]
                if not (math.isfinite(rn) and rn > 0.0):
                    usable = False
                    break
                w1, w2 = a1[b, n] / rn, a2[b, n] / rn
                x, y, z = s[b, n, 0], s[b, n, 1], s[b, n, 2]
                M1[0, 0] += w1 * (x * x - 1.0)
                M1[1, 1] += w1 * (y * y - 1.0)
                M1[2, 2] += w1 * (z * z - 1.0)
                M1[0, 1] += w1 * x * y
                M1[0, 2] += w1 * x * z
                M1[1, 2] += w1 * y * z
                proj = w2 * (v3x * x + v3y * y + v3z * z)
                q2x += proj * x - w2 * v3x
                q2y += proj * y - w2 * v3y
                q2z += proj * z - w2 * v3z
            if not usable:
                continue
            out[b, 3] = 1.0
            M1[1, 0], M1[2, 0], M1[2, 1] = M1[0, 1], M1[0, 2], M1[1, 2]
            k = 1.0 / (n1 * n2)
            for j in range(3):
                q1 = v3x * M1[0, j] + v3y * M1[1, j] + v3z * M1[2, j]  # (v3ᵀ M1)_j
                q2 = q2x if j == 0 else (q2y if j == 1 else q2z)
                row = (n1 * q2 - c * q1) * k
                # ζ_nv = [v1]× M1 / n1 + v1 (row)ᵀ
                zeta[b, 0, j] = (-v1z * M1[1, j] + v1y * M1[2, j]) * i1 + v1x * row
                zeta[b, 1, j] = (v1z * M1[0, j] - v1x * M1[2, j]) * i1 + v1y * row
                zeta[b, 2, j] = (-v1y * M1[0, j] + v1x * M1[1, j]) * i1 + v1z * row


def basis_of(s: Array, a1: Array, a2: Array, rho: Array | None) -> tuple[Array, Array, Array]:
    """The virtual-point basis of rays ``s: (..., N, 3)`` with coefficients ``a1``, ``a2`` ``(..., N)``
    (eq. 12–15; the same code for the desired and the current rays), over broadcast leading axes:
    ``R_n (..., 3, 3)``, ``(‖P_v1‖, ‖P_v2 ⟂ v_n1‖, …) (..., 4)`` and, with ranges ``rho (..., N)``,
    ``ζ_nv (..., 3, 3)`` (eq. 73; zero without)."""
    N = s.shape[-2]
    shapes = [s.shape[:-2], a1.shape[:-1], a2.shape[:-1]]
    if rho is not None:
        shapes.append(rho.shape[:-1])
    batch = np.broadcast_shapes(*shapes)

    B = math.prod(batch)

    def flat(x: Array, tail: tuple[int, ...]) -> Array:
        return np.ascontiguousarray(np.broadcast_to(x, batch + tail), dtype=float).reshape((B, *tail))

    S = flat(s, (N, 3))
    R, out, zeta = np.empty((B, 3, 3)), np.empty((B, 4)), np.empty((B, 3, 3))
    rho_flat = flat(rho, (N,)) if rho is not None else np.ones((B, N))
    _basis_kernel(S, flat(a1, (N,)), flat(a2, (N,)), rho_flat, rho is not None, R, out, zeta)
    return R.reshape(batch + (3, 3)), out.reshape(batch + (4,)), zeta.reshape(batch + (3, 3))
