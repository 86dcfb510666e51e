"""Tahri–Araujo–Chaumette features on the sphere: a rotation vector from N points and invariants.

Every function works on unit viewing rays ``s: (..., N, 3)`` (camera frame, any central camera)
and, for the interaction matrices, the ranges ``rho: (..., N)`` (metres, ρ = ‖X‖). Leading batch
axes broadcast; float64 throughout. Nothing here raises or returns NaN for degenerate geometry:
the rotation vector comes with a status word and the translation invariants with a validity
mask, and whatever is not valid is returned as zeros.

Conventions (DESIGN §4). The twist ``[v, ω]`` is the camera's, in the current camera frame, and a
ray moves as ``ṡ = ((s sᵀ − I)/ρ) v + [s]× ω`` (Tahri eq. 74, whose printed form lost the 1/ρ
and the cross-product bracket).

**Rotation vector (Sec. 3.1.3–3.1.5).** Two *virtual points* are fixed linear combinations of
the rays, ``P_v1 = Σ a1ᵢ sᵢ``, ``P_v2 = Σ a2ᵢ sᵢ`` (eq. 12); Gram–Schmidt turns them into the
direct orthonormal basis ``R_n = [v_n1, v_n2, v_n3]`` (eq. 13–15). The coefficients are computed
once, from the desired rays s* (:func:`virtual_point_reference`): ``P*_v1`` is the normalised
centroid of s* (``a1ᵢ = 1/‖Σ s*ᵢ‖``, eq. 20) and ``P*_v2`` the unit vector ⟂ ``P*_v1`` along the
major principal axis of s* (eq. 21–23, ``a2 = C B₂₃⁺ e₁``). Applying the *same* coefficients to
the current rays gives ``R_n``; the desired basis ``R*_n`` is built by the very same code from s*.
The two-point baseline of Sec. 3.1.2 (eq. 8–11) is the same construction with one-hot
coefficients (:func:`two_point_reference`, :func:`rotation_vector_two_points`).

The feature is ``θu = log(R)`` with ``R = R*_n R_nᵀ`` (eq. 16). This R maps current-camera
coordinates to desired-camera coordinates: for a pure rotation of the camera (``X* = c*Rc X``)
every ray obeys ``s* = c*Rc s``, hence ``R*_n = c*Rc R_n`` and ``R = c*Rc`` exactly, whatever
the rays (Lemma 1). So θu is the rotation part of the pose vector of ``c*Mc`` (ViSP's ``cdRc``).

Its time derivative: the basis rotates as ``Ṙ_n = [ζ_n]× R_n`` with the angular velocity
``ζ_n`` of eq. (30), and (eq. 31–33, derived again below) ``ζ_n = ζ_nv v − ω`` — ζ_nω = −I holds
unchanged with this library's twist. Then ``Ṙ = −R [ζ_n]×``, a right-multiplied velocity
``ω − ζ_nv v``, so

    d(θu)/dt = L_ω(θu) (ω − ζ_nv v),   L_ω = I + (θ/2)[u]× + (1 − sinc θ / sinc²(θ/2)) [u]×²,

(:func:`thetau_jacobian`; ``L_ω θu = θu``). The paper's eq. (26)/(29) write the same for
``θu(R_n R*_nᵀ) = −θu``: their ``−L_ω(θ, u)`` is the left Jacobian inverse, ours the right one.

ζ_nv (:func:`rotation_vector_zeta_v`). With ``n1 = ‖P_v1‖``, ``c = P_v2ᵀ v_n1``,
``n2 = ‖P_v2 − c v_n1‖`` and ``M_k = Σᵢ a_kᵢ (sᵢ sᵢᵀ − I)/ρᵢ`` (so ``Ṗ_vk = M_k v + [P_vk]× ω``),
the three components ``ζ_n·v_n3 = v_n2ᵀ v̇_n1``, ``ζ_n·v_n2 = −v_n3ᵀ v̇_n1``,
``ζ_n·v_n1 = v_n3ᵀ v̇_n2`` give (eq. 73)

    ζ_nv = [v_n1]× M_1 / n1 + v_n1 v_n3ᵀ (n1 M_2 − c M_1) / (n1 n2).

This is eq. (85) with two corrections: the matrix factors ``δ13``, ``δ23`` multiply
``v_n1 v_n3ᵀ`` and ``[v_n1]×`` from the right, and δ13 carries ``a2ᵢ n1 − a1ᵢ c``, the opposite
sign of the printed ``a1ᵢ c − a2ᵢ n1`` (eq. 33, 84); with one-hot coefficients it reduces to the
two-point result of eq. (28), and the tests check it against finite differences of real motions.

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
still fixed deterministically: the first reference point whose |component| along the axis is
within ``TIE_TOL`` of the largest is on its positive side.

Status word (``int16`` bit flags, :func:`status_message`); θu, ζ_nv and the interaction matrix
are zero wherever a bit of :data:`INVALID` is set:

- :data:`TOO_FEW_POINTS`: N < 3 (N < 2 for the two-point feature).
- :data:`NON_FINITE`: a NaN or infinite ray (current or desired).
- :data:`NO_CENTROID`: ``‖Σ s*ᵢ‖ ≤ CENTROID_TOL · N`` — the rays balance out (e.g. ±x, ±y, ±z),
  v*_n1 is undefined.
- :data:`COINCIDENT`: the desired rays do not spread about their centroid direction (the larger
  principal tangent moment is at most ``SPREAD_TOL``, an RMS spread of 1e-6 rad: all points
  coincide, so there is no second axis); for the two-point feature, the two desired rays are
  parallel or antipodal.
- :data:`CURRENT_DEGENERATE`: the current virtual points collapse (``‖P_v1‖`` or the part of
  ``P_v2`` ⟂ v_n1 falls to round-off, ``BASIS_TOL`` relative to ``Σ|a_kᵢ|``), e.g. all current
  rays coincide.

Two more bits are warnings — θu stays valid and exact under pure rotations:

- :data:`ISOTROPIC`: the two principal moments are equal to ``ISOTROPY_TOL`` (relative): the
  major axis is undefined (a square seen head-on). ``P*_v2`` falls back to the direction, ⟂
  v*_n1, of the desired ray farthest from the centroid direction (the first one within
  ``TIE_TOL`` of the farthest, so that round-off cannot switch between symmetric rays).
- :data:`AXIS_ALONG_CENTROID` (``rule="covariance"`` only): the major covariance axis is within
  ``AXIS_TOL`` (sine) of v*_n1, so its part ⟂ v*_n1 is undefined; same fallback.

Rays on one great circle (coplanar through the centre) are *not* degenerate for the tangent
rule: the projected spread lies on a line, the axis is that line, and ``v_n3`` is the circle's
normal.

**Translation invariants (Sec. 3.2).** For every pair i < j (:func:`pair_indices`):
``cos_alpha = sᵢᵀ sⱼ``, ``d = ‖sᵢ − sⱼ‖`` (= √(2 − 2 cos α), eq. 37, computed as a chord to keep
its relative precision for close points), ``inv_d = 1/d`` and ``weighted_inv_d = wᵢⱼ/d`` with
``wᵢⱼ = 1/‖J_{s*ᵢⱼ/p*}‖`` (eq. 51–52, :func:`pair_weights`); for every triangle i < j < k
(:func:`triangle_indices`) ``area = 1/√Δ`` with Δ the area of the planar triangle of the three
points on the sphere, ``Δ = ½ ‖(sⱼ − sᵢ) × (s_k − sᵢ)‖`` (eq. 36). Each is a function of the
rays' mutual angles only, so its rotational interaction columns are exactly zero and are
returned as such. Entries whose derivative is undefined (``d ≤ PAIR_TOL`` for the distance
features, ``Δ ≤ AREA_TOL``, an undefined weight, a non-finite ray or a non-positive range) are
invalid (:func:`translation_valid`) and zero.

The desired side (eigen-analysis, coefficients) runs once per reference in NumPy. The per-view
work — the current basis and ζ_nv, and every pair or triangle of every trial — runs at each
iteration of a simulation for every trial, so it is one compiled loop (Numba) over the
flattened batch, like the camera's projection: NumPy temporaries for M = N(N−1)(N−2)/6
triangles per trial made that memory-bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations
from typing import Literal, NamedTuple, Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.geometry import log_so3, so3_jacobian_inverse

Array = NDArray[np.float64]
Status = NDArray[np.int16]
AxisRule = Literal["tangent", "covariance"]
TranslationKind = Literal["cos_alpha", "d", "inv_d", "weighted_inv_d", "area"]
TRANSLATION_KINDS: tuple[TranslationKind, ...] = ("cos_alpha", "d", "inv_d", "weighted_inv_d", "area")

# ----------------------------------------------------------------------------- status bits
OK = 0
TOO_FEW_POINTS = 1
NON_FINITE = 2
NO_CENTROID = 4
COINCIDENT = 8
CURRENT_DEGENERATE = 16
ISOTROPIC = 32
AXIS_ALONG_CENTROID = 64
INVALID = TOO_FEW_POINTS | NON_FINITE | NO_CENTROID | COINCIDENT | CURRENT_DEGENERATE
"""Bits that invalidate the rotation vector (it is then returned as zero)."""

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
PAIR_TOL = 1e-8
"""A pair is invalid for ``d``, ``inv_d`` and ``weighted_inv_d`` where its chord ``d`` is at most this."""
AREA_TOL = 1e-16
"""A triangle is invalid for ``area`` where Δ is at most this (edges of ~1e-8)."""
WEIGHT_TOL = 1e-9
"""A weight is undefined where ``‖J_{s*ᵢⱼ/p*}‖ d³`` is at most this fraction of ``‖J_i‖ + ‖J_j‖``
(the two rays are antipodal: 1/d is then stationary and eq. 51 vanishes)."""

_MESSAGES = {
    TOO_FEW_POINTS: "too few points (the rotation vector needs 3, the two-point one 2)",
    NON_FINITE: "a ray is NaN or infinite",
    NO_CENTROID: "the desired rays sum to (nearly) zero: the centroid direction is undefined",
    COINCIDENT: "the desired rays (nearly) coincide: no second axis can be attached to them",
    CURRENT_DEGENERATE: "the current virtual points collapse: the current basis is undefined",
    ISOTROPIC: "warning: the two principal moments are equal; the fallback axis was used",
    AXIS_ALONG_CENTROID: "warning: the major covariance axis is along the centroid; the fallback was used",
}


def status_message(status: int) -> str:
    """A sentence listing the conditions set in one status word."""
    status = int(status)
    if status == OK:
        return "The rotation vector is valid."
    parts = [msg for bit, msg in _MESSAGES.items() if status & bit]
    unknown = status & ~sum(_MESSAGES)
    if unknown:
        parts.append(f"unknown bits {unknown:#x}")
    return "; ".join(parts).capitalize() + "."


def is_valid(status: ArrayLike) -> NDArray[np.bool_]:
    """Mask ``(...)`` of status words without any :data:`INVALID` bit."""
    return (np.asarray(status) & INVALID) == 0


class LiftingCamera(Protocol):
    """What :func:`pair_weights` needs of a camera (e.g. :class:`~omniservo.cameras.UnifiedCamera`)."""

    def lift(self, uv: ArrayLike) -> Array:
        """Unit rays ``(..., N, 3)`` of pixels ``(..., N, 2)``."""
        ...

    def jacobian_lift(self, uv: ArrayLike) -> Array:
        """``dXs/d(uv): (..., N, 3, 2)`` per pixel."""
        ...


# ----------------------------------------------------------------------------- small helpers
def _rays(s: ArrayLike, name: str = "s") -> Array:
    s = np.asarray(s, dtype=float)
    if s.ndim < 2 or s.shape[-1] != 3:
        raise ValueError(f"{name}: expected rays of shape (..., N, 3), got {s.shape}")
    return s


def _clean(s: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Rays with non-finite sets zeroed, and the per-set finiteness ``(...)``."""
    finite = np.isfinite(s).all(axis=(-2, -1))
    return np.where(finite[..., None, None], s, 0.0), finite


def _safe(x: Array, ok: NDArray[np.bool_]) -> Array:
    return np.where(ok, x, 1.0)


def _dot(a: Array, b: Array) -> Array:
    return np.sum(a * b, axis=-1)


def _tangent_basis(n: Array) -> tuple[Array, Array]:
    """Two unit vectors completing the unit ``n: (..., 3)`` to a direct orthonormal basis.

    Duff et al.'s branch-free construction (JCGT 2017): ``(e, f, n)`` is direct and orthonormal
    for any unit ``n``; its denominator has magnitude ≥ 1, so it is also finite for ``n = 0``.
    """
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    e = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], -1)
    f = np.stack([b, sign + y * y * a, -y], -1)
    return e, f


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
    status: Status

    @property
    def n_points(self) -> int:
        """Number of points N."""
        return int(self.a1.shape[-1])


def _finish_reference(S: Array, a1: Array, a2: Array, status: Status) -> VirtualPointReference:
    bad = (status & INVALID) != 0
    a1 = np.where(bad[..., None], 0.0, a1)
    a2 = np.where(bad[..., None], 0.0, a2)
    basis = _run_current(S, a1, a2, None)[0]  # the same code as the current basis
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
    S, finite = _clean(_rays(s_star, "s_star"))
    N = S.shape[-2]
    Nf = float(max(N, 1))
    status = np.where(finite, OK, NON_FINITE).astype(np.int16)
    if N < 3:
        status |= TOO_FEW_POINTS

    total = S.sum(axis=-2)
    norm = np.linalg.norm(total, axis=-1)
    has_centroid = norm > CENTROID_TOL * Nf
    status |= np.where(has_centroid, OK, NO_CENTROID).astype(np.int16)
    v1 = np.where(has_centroid[..., None], total / _safe(norm, has_centroid)[..., None], [0.0, 0.0, 1.0])

    # Spread about the centroid direction: tangent coordinates of every ray.
    e, f = _tangent_basis(v1)
    pe = _dot(S, e[..., None, :])
    pf = _dot(S, f[..., None, :])
    m11, m22, m12 = (pe * pe).sum(-1) / Nf, (pf * pf).sum(-1) / Nf, (pe * pf).sum(-1) / Nf
    half = 0.5 * (m11 - m22)
    r = np.hypot(half, m12)
    lam1 = 0.5 * (m11 + m22) + r
    spread = lam1 > SPREAD_TOL
    status |= np.where(spread | ~has_centroid, OK, COINCIDENT).astype(np.int16)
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
    status |= np.where(isotropic & usable, ISOTROPIC, OK).astype(np.int16)
    status |= np.where(along & usable, AXIS_ALONG_CENTROID, OK).astype(np.int16)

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
    status = np.where(finite, status, NON_FINITE | (TOO_FEW_POINTS if N < 3 else OK)).astype(np.int16)
    return _finish_reference(S, a1, a2, status)


def two_point_reference(s_star: ArrayLike, i: int = 0, j: int = 1) -> VirtualPointReference:
    """The two-point basis of Sec. 3.1.2 (eq. 8–10) as virtual points: ``a1 = e_i``, ``a2 = e_j``.

    ``v1 = sᵢ``, ``v2`` the unit part of ``sⱼ`` ⟂ ``sᵢ``, ``v3 = v1 × v2``. Status: N < 2 →
    ``TOO_FEW_POINTS``; the two desired rays parallel or antipodal → ``COINCIDENT``.
    """
    S, finite = _clean(_rays(s_star, "s_star"))
    N = S.shape[-2]
    status = np.where(finite, OK, NON_FINITE).astype(np.int16)
    a1 = np.zeros(S.shape[:-1])
    a2 = np.zeros(S.shape[:-1])
    if N < 2:
        return _finish_reference(S, a1, a2, status | TOO_FEW_POINTS)
    if not (0 <= i < N and 0 <= j < N) or i == j:
        raise ValueError(f"i, j: expected two distinct point indices in [0, {N}), got {i}, {j}")
    a1[..., i] = 1.0
    a2[..., j] = 1.0
    out = _run_current(S, a1, a2, None)[1]
    ok = (out[..., 0] > 0.5) & (out[..., 1] > BASIS_TOL)
    status |= np.where(ok | ~finite, OK, COINCIDENT).astype(np.int16)
    return _finish_reference(S, a1, a2, status)


def _as_reference(reference: ArrayLike | VirtualPointReference, rule: AxisRule) -> VirtualPointReference:
    if isinstance(reference, VirtualPointReference):
        return reference
    return virtual_point_reference(reference, rule)


# ----------------------------------------------------------------------------- rotation vector
class RotationVector(NamedTuple):
    """``thetau: (..., 3)`` (radians; the θu of ``c*Rc``) and its ``status: (...)`` bits."""

    thetau: Array
    status: Status


class _Current(NamedTuple):
    basis: Array  # (..., 3, 3)
    status: Status  # (...)
    zeta_v: Array | None  # (..., 3, 3), zero where invalid or a range is unusable


@batch_kernel
def _current_kernel(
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
    ``out`` and, if ``with_zeta``, ζ_nv into ``zeta`` (module docstring)."""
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


def _run_current(s: Array, a1: Array, a2: Array, rho: Array | None) -> tuple[Array, Array, Array]:
    """:func:`_current_kernel` over broadcast leading axes: ``R (..., 3, 3)``, ``out (..., 4)``, ``ζ_nv``."""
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
    _current_kernel(S, flat(a1, (N,)), flat(a2, (N,)), rho_flat, rho is not None, R, out, zeta)
    return R.reshape(batch + (3, 3)), out.reshape(batch + (4,)), zeta.reshape(batch + (3, 3))


def _current(s: ArrayLike, ref: VirtualPointReference, rho: ArrayLike | None = None) -> _Current:
    s = _rays(s)
    if s.shape[-2] != ref.n_points:
        raise ValueError(f"s: expected {ref.n_points} points like the reference, got {s.shape[-2]}")
    if rho is not None:
        rho = np.asarray(rho, dtype=float)
        if rho.ndim == 0:
            rho = np.full(ref.n_points, float(rho))
    R, out, zeta = _run_current(s, ref.a1, ref.a2, rho)
    n1, n2, finite = out[..., 0], out[..., 1], out[..., 2] > 0.0
    collapsed = (n1 <= BASIS_TOL * np.abs(ref.a1).sum(-1)) | (n2 <= BASIS_TOL * np.abs(ref.a2).sum(-1))
    status = ref.status | np.where(finite, OK, NON_FINITE).astype(np.int16)
    flag = collapsed & finite & is_valid(ref.status)
    status = status | np.where(flag, CURRENT_DEGENERATE, OK).astype(np.int16)
    status = np.broadcast_to(status, R.shape[:-2]).astype(np.int16)
    bad = ~is_valid(status)
    basis = np.where(bad[..., None, None], np.eye(3), R)
    if rho is None:
        return _Current(basis, status, None)
    keep = ~bad & (out[..., 3] > 0.0)
    return _Current(basis, status, np.where(keep[..., None, None], zeta, 0.0))


def rotation_basis(
    s: ArrayLike, reference: ArrayLike | VirtualPointReference, rule: AxisRule = "tangent"
) -> tuple[Array, Status]:
    """The current basis ``R_n = [v_n1, v_n2, v_n3]: (..., 3, 3)`` (current camera frame, eq. 12–15).

    ``s: (..., N, 3)`` are the current rays; ``reference`` a :class:`VirtualPointReference` or the
    desired rays (then built with ``rule``). Returns the basis (identity where invalid) and the
    status bits ``(...)``.
    """
    cur = _current(s, _as_reference(reference, rule))
    return cur.basis, cur.status


def rotation_vector(
    s: ArrayLike, reference: ArrayLike | VirtualPointReference, rule: AxisRule = "tangent"
) -> RotationVector:
    """θu of ``R = R*_n R_nᵀ`` (eq. 16): ``(..., 3)`` radians, θ ∈ [0, π], and the status bits.

    ``s: (..., N, 3)`` current rays, ``reference`` the desired rays ``(..., N, 3)`` (the virtual
    points are then built with ``rule``) or a precomputed :func:`virtual_point_reference`. R maps
    current-camera to desired-camera coordinates; for a pure rotation of the camera it equals
    ``c*Rc`` exactly (Lemma 1), so θu is the rotation of the pose vector of ``c*Mc``. Zero where
    the status has an :data:`INVALID` bit.
    """
    ref = _as_reference(reference, rule)
    R_n, status = rotation_basis(s, ref)
    thetau = log_so3(ref.basis @ np.swapaxes(R_n, -1, -2))
    return RotationVector(np.where(is_valid(status)[..., None], thetau, 0.0), status)


def rotation_vector_two_points(s: ArrayLike, s_star: ArrayLike, i: int = 0, j: int = 1) -> RotationVector:
    """The two-point rotation vector of Sec. 3.1.2 (eq. 8–11): θu of ``R*_s R_sᵀ`` from rays i, j.

    Shapes and conventions as :func:`rotation_vector` (θu of ``c*Rc`` under pure rotation).
    """
    return rotation_vector(s, two_point_reference(s_star, i, j))


def rotation_vector_zeta_v(
    s: ArrayLike, rho: ArrayLike, reference: ArrayLike | VirtualPointReference, rule: AxisRule = "tangent"
) -> Array:
    """ζ_nv ``(..., 3, 3)`` (1/m): the basis's angular velocity is ``ζ_n = ζ_nv v − ω`` (eq. 31–33).

    ``ζ_nv = [v_n1]× M₁/n1 + v_n1 v_n3ᵀ (n1 M₂ − c M₁)/(n1 n2)`` with
    ``M_k = Σᵢ a_kᵢ (sᵢ sᵢᵀ − I)/ρᵢ`` — eq. (85) with δ13's sign and the factor order corrected
    (module docstring). ``s: (..., N, 3)`` current rays, ``rho: (..., N)`` their ranges (metres),
    ``reference`` as in :func:`rotation_vector`. Zero where invalid or where a range is not
    positive and finite.
    """
    cur = _current(s, _as_reference(reference, rule), rho)
    assert cur.zeta_v is not None
    return cur.zeta_v


def thetau_jacobian(thetau: ArrayLike) -> Array:
    """``L_ω(θu): (..., 3, 3)`` with ``d(θu)/dt = L_ω w`` when ``Ṙ = R [w]×`` (right-multiplied velocity).

    ``L_ω = I + ½[θu]× + k [θu]×²``, ``k = (1 − (θ/2) cot(θ/2))/θ²`` (its series below 0.1 rad),
    i.e. ``I + (θ/2)[u]× + (1 − sinc θ/sinc²(θ/2))[u]×²`` — minus eq. (26) with u → −u, because
    the paper's θu is the inverse rotation. ``L_ω θu = θu``.
    """
    return so3_jacobian_inverse(thetau, "right")


def rotation_vector_interaction(
    s: ArrayLike,
    rho: ArrayLike,
    reference: ArrayLike | VirtualPointReference,
    rule: AxisRule = "tangent",
    thetau: ArrayLike | None = None,
) -> Array:
    """Interaction matrix ``(..., 3, 6)`` of θu: ``d(θu)/dt = L_ω(θu) [−ζ_nv, I] [v; ω]`` (eq. 29, 53).

    ``s``, ``rho``, ``reference`` as in :func:`rotation_vector_zeta_v`; ``thetau`` (optional) the
    current value, if already computed. At θu = 0 this is ``[−ζ_nv, I]``. Zero where invalid.
    """
    ref = _as_reference(reference, rule)
    cur = _current(s, ref, rho)  # one pass: the basis, the status and ζ_nv
    assert cur.zeta_v is not None
    if thetau is None:
        thetau = log_so3(ref.basis @ np.swapaxes(cur.basis, -1, -2))
    J = thetau_jacobian(thetau)
    L = np.concatenate([-(J @ cur.zeta_v), np.broadcast_to(J, cur.zeta_v.shape)], axis=-1)
    return np.where(is_valid(cur.status)[..., None, None], L, 0.0)


# ----------------------------------------------------------------------------- invariants
@lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    i, j = np.triu_indices(n, 1)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


@lru_cache(maxsize=64)
def _triangles(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    t = np.array(list(combinations(range(n), 3)), dtype=np.intp).reshape(-1, 3)
    out = (t[:, 0].copy(), t[:, 1].copy(), t[:, 2].copy())
    for a in out:
        a.flags.writeable = False
    return out


def pair_indices(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices ``(i, j)`` of the ``M = N(N−1)/2`` pairs i < j, in row-major (lexicographic) order."""
    return _pairs(int(n))


def triangle_indices(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Indices ``(i, j, k)`` of the ``M = N(N−1)(N−2)/6`` triangles i < j < k, lexicographic."""
    return _triangles(int(n))


def feature_count(kind: TranslationKind, n: int) -> int:
    """M, the number of features of ``kind`` for N points."""
    _check_kind(kind)
    return len(triangle_indices(n)[0]) if kind == "area" else len(pair_indices(n)[0])


def _check_kind(kind: str) -> None:
    if kind not in TRANSLATION_KINDS:
        raise ValueError(f"kind: expected one of {', '.join(TRANSLATION_KINDS)}, got {kind!r}")


def pair_weights(camera: LiftingCamera, uv_star: ArrayLike) -> Array:
    """Weights ``wᵢⱼ = 1/‖J_{s*ᵢⱼ/p*}‖: (..., M)`` (pixels) of ``weighted_inv_d`` (eq. 46–52).

    ``uv_star: (..., N, 2)`` are the desired pixels; the rays ``s* = camera.lift(uv*)`` and the
    lift Jacobians ``Jᵢ = camera.jacobian_lift(uv*ᵢ)`` (3×2, per pixel: eq. 47–49, any ξ) give
    the row ``J_{s*ᵢⱼ/p*} = [s*ⱼᵀ Jᵢ, s*ᵢᵀ Jⱼ]/d*³`` (1×4) of eq. (51) — the derivative of 1/d*ᵢⱼ
    with respect to the four pixel coordinates. For a single row the spectral and Frobenius norms
    coincide (its Euclidean norm), so the choice of matrix norm does not arise. The weight is 0
    (and ``weighted_inv_d`` invalid) where a pixel does not lift, ``d* ≤ PAIR_TOL`` or the row
    vanishes (antipodal rays, :data:`WEIGHT_TOL`).
    """
    uv = np.asarray(uv_star, dtype=float)
    if uv.ndim < 2 or uv.shape[-1] != 2:
        raise ValueError(f"uv_star: expected pixels of shape (..., N, 2), got {uv.shape}")
    S = np.asarray(camera.lift(uv), dtype=float)
    J = np.asarray(camera.jacobian_lift(uv), dtype=float)
    ok_pt = np.isfinite(S).all(-1) & np.isfinite(J).all(axis=(-2, -1))
    S = np.where(ok_pt[..., None], S, 0.0)
    J = np.where(ok_pt[..., None, None], J, 0.0)
    i, j = pair_indices(uv.shape[-2])
    si, sj = S[..., i, :], S[..., j, :]
    gi = (sj[..., None, :] @ J[..., i, :, :])[..., 0, :]  # s*ⱼᵀ Jᵢ: (..., M, 2)
    gj = (si[..., None, :] @ J[..., j, :, :])[..., 0, :]
    row = np.sqrt((gi * gi).sum(-1) + (gj * gj).sum(-1))  # ‖J_{s*ᵢⱼ/p*}‖ d*³
    d = np.linalg.norm(si - sj, axis=-1)
    scale = np.linalg.norm(J[..., i, :, :], axis=(-2, -1)) + np.linalg.norm(J[..., j, :, :], axis=(-2, -1))
    ok = ok_pt[..., i] & ok_pt[..., j] & (d > PAIR_TOL) & (row > WEIGHT_TOL * scale)
    return np.where(ok, d**3 / _safe(row, ok), 0.0)


class _Invariants(NamedTuple):
    value: Array  # (..., M)
    L: Array  # (..., M, 6); zero when no ranges were given
    valid: NDArray[np.bool_]  # (..., M)


_KIND_CODE = {"cos_alpha": 0, "d": 1, "inv_d": 2, "weighted_inv_d": 3}


@numba.njit(cache=True, inline="always")
def _finite3(x: float, y: float, z: float) -> bool:  # pragma: no cover - compiled
    return math.isfinite(x) and math.isfinite(y) and math.isfinite(z)


@numba.njit(cache=True, inline="always")
def _usable_range(r: float, use_rho: bool) -> bool:  # pragma: no cover - compiled
    return (not use_rho) or (math.isfinite(r) and r > 0.0)


@batch_kernel
def _pairs_kernel(
    s: Array,
    rho: Array,
    w: Array,
    pi: NDArray[np.intp],
    pj: NDArray[np.intp],
    kind: int,
    use_rho: bool,
    pair_tol: float,
    value: Array,
    L: Array,
    valid: NDArray[np.bool_],
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, s.shape[0]):
            for m in range(pi.shape[0]):
                i, j = pi[m], pj[m]
                ax, ay, az = s[b, i, 0], s[b, i, 1], s[b, i, 2]
                bx, by, bz = s[b, j, 0], s[b, j, 1], s[b, j, 2]
                ri, rj = rho[b, i], rho[b, j]
                value[b, m] = 0.0
                valid[b, m] = False
                for k in range(6):
                    L[b, m, k] = 0.0
                if not (_finite3(ax, ay, az) and _finite3(bx, by, bz)):
                    continue
                if not (_usable_range(ri, use_rho) and _usable_range(rj, use_rho)):
                    continue
                c = ax * bx + ay * by + az * bz
                dx, dy, dz = ax - bx, ay - by, az - bz
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if kind == 0:
                    f, fac = c, 1.0
                elif not d > pair_tol:
                    continue
                elif kind == 1:
                    f, fac = d, -1.0 / d
                elif kind == 2:
                    f, fac = 1.0 / d, 1.0 / (d * d * d)
                else:
                    wt = w[b, m]
                    if not (math.isfinite(wt) and wt > 0.0):
                        continue
                    f, fac = wt / d, wt / (d * d * d)
                value[b, m] = f
                valid[b, m] = True
                # L_c = (c/ρᵢ − 1/ρⱼ) sᵢᵀ + (c/ρⱼ − 1/ρᵢ) sⱼᵀ, scaled by d(f)/d(cos α)
                iri, irj = 1.0 / ri, 1.0 / rj
                gi, gj = fac * (c * iri - irj), fac * (c * irj - iri)
                L[b, m, 0] = gi * ax + gj * bx
                L[b, m, 1] = gi * ay + gj * by
                L[b, m, 2] = gi * az + gj * bz


@numba.njit(cache=True, inline="always")
def _area_vertex(
    px: float,
    py: float,
    pz: float,
    ux: float,
    uy: float,
    uz: float,
    nx: float,
    ny: float,
    nz: float,
    ir: float,
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``((gᵀp) p − g)/ρ_p`` with ``g = ½ u × n̂`` (``u`` the opposite edge, see the docstring)."""
    gx, gy, gz = 0.5 * (uy * nz - uz * ny), 0.5 * (uz * nx - ux * nz), 0.5 * (ux * ny - uy * nx)
    gp = gx * px + gy * py + gz * pz
    return (gp * px - gx) * ir, (gp * py - gy) * ir, (gp * pz - gz) * ir


@batch_kernel
def _triangles_kernel(
    s: Array,
    rho: Array,
    ti: NDArray[np.intp],
    tj: NDArray[np.intp],
    tk: NDArray[np.intp],
    use_rho: bool,
    area_tol: float,
    value: Array,
    L: Array,
    valid: NDArray[np.bool_],
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, s.shape[0]):
            for m in range(ti.shape[0]):
                i, j, k = ti[m], tj[m], tk[m]
                ax, ay, az = s[b, i, 0], s[b, i, 1], s[b, i, 2]
                bx, by, bz = s[b, j, 0], s[b, j, 1], s[b, j, 2]
                cx, cy, cz = s[b, k, 0], s[b, k, 1], s[b, k, 2]
                value[b, m] = 0.0
                valid[b, m] = False
                for q in range(6):
                    L[b, m, q] = 0.0
                if not (_finite3(ax, ay, az) and _finite3(bx, by, bz) and _finite3(cx, cy, cz)):
                    continue
                ri, rj, rk = rho[b, i], rho[b, j], rho[b, k]
                if not (
                    _usable_range(ri, use_rho) and _usable_range(rj, use_rho) and _usable_range(rk, use_rho)
                ):
                    continue
                e1x, e1y, e1z = bx - ax, by - ay, bz - az
                e2x, e2y, e2z = cx - ax, cy - ay, cz - az
                nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
                nn = math.sqrt(nx * nx + ny * ny + nz * nz)
                area = 0.5 * nn
                if not area > area_tol:
                    continue
                value[b, m] = 1.0 / math.sqrt(area)
                valid[b, m] = True
                nx, ny, nz = nx / nn, ny / nn, nz / nn
                fa = _area_vertex(ax, ay, az, bx - cx, by - cy, bz - cz, nx, ny, nz, 1.0 / ri)
                fb = _area_vertex(bx, by, bz, cx - ax, cy - ay, cz - az, nx, ny, nz, 1.0 / rj)
                fc = _area_vertex(cx, cy, cz, ax - bx, ay - by, az - bz, nx, ny, nz, 1.0 / rk)
                fac = -0.5 / (area * math.sqrt(area))
                L[b, m, 0] = fac * (fa[0] + fb[0] + fc[0])
                L[b, m, 1] = fac * (fa[1] + fb[1] + fc[1])
                L[b, m, 2] = fac * (fa[2] + fb[2] + fc[2])


def _weights(camera: LiftingCamera | None, uv_star: ArrayLike | None, weights: ArrayLike | None) -> Array:
    if weights is not None:
        return np.asarray(weights, dtype=float)
    if camera is None or uv_star is None:
        raise ValueError("weighted_inv_d: give `weights`, or `camera` and the desired pixels `uv_star`")
    return pair_weights(camera, uv_star)


def _invariants(
    kind: str,
    s: ArrayLike,
    rho: ArrayLike | None,
    camera: LiftingCamera | None,
    uv_star: ArrayLike | None,
    weights: ArrayLike | None,
) -> _Invariants:
    _check_kind(kind)
    S = _rays(s)
    N = S.shape[-2]
    M = feature_count(kind, N)  # type: ignore[arg-type]
    shapes = [S.shape[:-2]]
    if rho is not None:
        rho = np.asarray(rho, dtype=float)
        rho = np.full(N, float(rho)) if rho.ndim == 0 else rho
        shapes.append(rho.shape[:-1])
    w = None
    if kind == "weighted_inv_d":
        w = _weights(camera, uv_star, weights)
        shapes.append(w.shape[:-1] if w.ndim else ())
    batch = np.broadcast_shapes(*shapes)
    B = math.prod(batch)

    def flat(x: Array, tail: tuple[int, ...]) -> Array:
        return np.ascontiguousarray(np.broadcast_to(x, batch + tail), dtype=float).reshape((B, *tail))

    S_flat = flat(S, (N, 3))
    rho_flat = flat(rho, (N,)) if rho is not None else np.ones((B, N))
    value, L, valid = np.empty((B, M)), np.empty((B, M, 6)), np.empty((B, M), dtype=bool)
    if kind == "area":
        ti, tj, tk = triangle_indices(N)
        _triangles_kernel(S_flat, rho_flat, ti, tj, tk, rho is not None, AREA_TOL, value, L, valid)
    else:
        pi, pj = pair_indices(N)
        w_flat = flat(w, (M,)) if w is not None else np.ones((B, M))
        code = _KIND_CODE[kind]
        _pairs_kernel(S_flat, rho_flat, w_flat, pi, pj, code, rho is not None, PAIR_TOL, value, L, valid)
    return _Invariants(value.reshape(batch + (M,)), L.reshape(batch + (M, 6)), valid.reshape(batch + (M,)))


def translation_features(
    kind: TranslationKind,
    s: ArrayLike,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> Array:
    """Rotation invariants ``(..., M)`` of the rays ``s: (..., N, 3)`` (Sec. 3.2).

    ``kind``: ``cos_alpha`` = sᵢᵀsⱼ, ``d`` = ‖sᵢ − sⱼ‖ (eq. 37), ``inv_d`` = 1/d,
    ``weighted_inv_d`` = wᵢⱼ/d (eq. 52; ``weights`` from :func:`pair_weights`, or ``camera`` and
    the desired pixels ``uv_star`` to compute them) over the pairs of :func:`pair_indices`; and
    ``area`` = 1/√Δ over the triangles of :func:`triangle_indices`, Δ = ½‖(sⱼ − sᵢ) × (s_k − sᵢ)‖
    the area of the planar triangle with the three points on the unit sphere as vertices (eq. 36).
    Dimensionless (``weighted_inv_d``: pixels). Invalid entries (:func:`translation_valid`) are 0.
    """
    return _invariants(kind, s, None, camera, uv_star, weights).value


def translation_valid(
    kind: TranslationKind,
    s: ArrayLike,
    rho: ArrayLike | None = None,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> NDArray[np.bool_]:
    """Mask ``(..., M)`` of the features (and interaction rows, if ``rho`` is given) that are defined.

    Invalid: a non-finite ray; for ``d``, ``inv_d``, ``weighted_inv_d`` a chord ``d ≤ PAIR_TOL``
    (coincident points: 1/d and the derivative of d are undefined); for ``weighted_inv_d`` an
    undefined weight; for ``area`` ``Δ ≤ AREA_TOL`` (two vertices coincide — three distinct points
    of a sphere are never collinear); with ``rho``, a range that is not positive and finite.
    """
    return _invariants(kind, s, rho, camera, uv_star, weights).valid


def translation_interaction(
    kind: TranslationKind,
    s: ArrayLike,
    rho: ArrayLike,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> Array:
    """Interaction matrix ``(..., M, 6)`` of :func:`translation_features` (columns v, ω).

    ``rho: (..., N)`` are the ranges (metres). The ω columns are exactly zero: each invariant is
    a function of the rays' mutual angles, which a rotation of the camera (ṡᵢ = [sᵢ]× ω, the same
    infinitesimal rotation of every ray) leaves unchanged. The v columns, from
    ``ṡᵢ = ((sᵢsᵢᵀ − I)/ρᵢ) v``:

    - ``cos_alpha`` (eq. 39–41): ``L_c = (c/ρᵢ − 1/ρⱼ) sᵢᵀ + (c/ρⱼ − 1/ρᵢ) sⱼᵀ``, c = cos αᵢⱼ;
    - ``d``: ``−L_c/d``; ``inv_d``: ``L_c/d³``; ``weighted_inv_d``: ``wᵢⱼ L_c/d³`` (eq. 52, the
      weight being a constant of the desired pose);
    - ``area`` (derived here). With ``n = (sⱼ − sᵢ) × (s_k − sᵢ) = sᵢ×sⱼ + sⱼ×s_k + s_k×sᵢ`` and
      ``Δ = ½‖n‖``, ``dΔ = ½ n̂ᵀ dn``; the terms of n holding sᵢ are ``sᵢ × (sⱼ − s_k)``, and
      ``n̂ᵀ(dsᵢ × (sⱼ − s_k)) = dsᵢᵀ((sⱼ − s_k) × n̂)``, so ``∂Δ/∂sᵢ = ½ (sⱼ − s_k) × n̂`` and
      cyclically (``½ (s_k − sᵢ) × n̂`` for sⱼ, ``½ (sᵢ − sⱼ) × n̂`` for s_k). Hence
      ``L_Δ = Σ_p ((g_pᵀ s_p) s_p − g_p)ᵀ/ρ_p`` with ``g_p = ∂Δ/∂s_p``, and for ``s_Δ = Δ^(−1/2)``
      ``L = −½ Δ^(−3/2) L_Δ``.

    Invalid rows (:func:`translation_valid` with ``rho``) are zero.
    """
    return _invariants(kind, s, rho, camera, uv_star, weights).L
