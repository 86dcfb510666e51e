"""Tahri–Araujo–Chaumette's rotation vector on the sphere: θu from N points.

The rotation feature of Tahri et al. 2013 — the current virtual-point basis, θu, its status
word, ζ_nv and its interaction matrix; the desired side (the virtual points' coefficients and
the desired basis) is in :mod:`omniservo.features.virtual_points`, re-exported here.

Every function works on unit viewing rays ``s: (..., N, 3)`` (camera frame, any central camera)
and, for the interaction matrix, the ranges ``rho: (..., N)`` (metres, ρ = ‖X‖). Leading batch
axes broadcast; float64 throughout. Nothing here raises or returns NaN for degenerate geometry:
the rotation vector comes with a status word (:class:`~omniservo.status.Status`) and whatever is
not valid is returned as zeros. The translation invariants of the same paper are in
:mod:`omniservo.features.invariants`.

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

Status word (``int16``, bits of :class:`~omniservo.status.Status`,
:func:`~omniservo.status.status_message`); θu, ζ_nv and the interaction matrix are zero wherever
a bit of :data:`~omniservo.status.INVALID` is set:

- ``TOO_FEW_POINTS``: N < 3 (N < 2 for the two-point feature).
- ``NON_FINITE``: a NaN or infinite ray (current or desired).
- ``NO_CENTROID``: ``‖Σ s*ᵢ‖ ≤ CENTROID_TOL · N`` — the rays balance out (e.g. ±x, ±y, ±z),
  v*_n1 is undefined.
- ``COINCIDENT``: the desired rays do not spread about their centroid direction (the larger
  principal tangent moment is at most ``SPREAD_TOL``, an RMS spread of 1e-6 rad: all points
  coincide, so there is no second axis); for the two-point feature, the two desired rays are
  parallel or antipodal.
- ``CURRENT_DEGENERATE``: the current virtual points collapse (``‖P_v1‖`` or the part of
  ``P_v2`` ⟂ v_n1 falls to round-off, ``BASIS_TOL`` relative to ``Σ|a_kᵢ|``), e.g. all current
  rays coincide.

Two more bits are warnings (:data:`~omniservo.status.WARNINGS`) — θu stays valid and exact under
pure rotations:

- ``ISOTROPIC``: the two principal moments are equal to ``ISOTROPY_TOL`` (relative): the
  major axis is undefined (a square seen head-on). ``P*_v2`` falls back to the direction, ⟂
  v*_n1, of the desired ray farthest from the centroid direction (the first one within
  ``TIE_TOL`` of the farthest, so that round-off cannot switch between symmetric rays).
- ``AXIS_ALONG_CENTROID`` (``rule="covariance"`` only): the major covariance axis is within
  ``AXIS_TOL`` (sine) of v*_n1, so its part ⟂ v*_n1 is undefined; same fallback.

Rays on one great circle (coplanar through the centre) are *not* degenerate for the tangent
rule: the projected spread lies on a line, the axis is that line, and ``v_n3`` is the circle's
normal.

The desired side (eigen-analysis, coefficients; :mod:`omniservo.features.virtual_points`) runs
once per reference in NumPy. The per-view work — the current basis and ζ_nv
(:func:`~omniservo.features.virtual_points.basis_of`) — runs at each iteration of a simulation
for every trial, so it is one compiled loop (Numba) over the flattened batch, and
:func:`rotation_feature` gives θu, its status and ζ_nv from one evaluation of it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.features.virtual_points import (
    AXIS_TOL,
    BASIS_TOL,
    CENTROID_TOL,
    ISOTROPY_TOL,
    SPREAD_TOL,
    TIE_TOL,
    AxisRule,
    StatusWord,
    VirtualPointReference,
    as_rays,
    as_reference,
    basis_of,
    two_point_reference,
    virtual_point_reference,
)
from omniservo.geometry import log_so3, so3_jacobian_inverse
from omniservo.status import Status, is_valid, status_message

__all__ = [
    "AXIS_TOL",
    "BASIS_TOL",
    "CENTROID_TOL",
    "ISOTROPY_TOL",
    "OK_MESSAGE",
    "SPREAD_TOL",
    "TIE_TOL",
    "AxisRule",
    "RotationFeature",
    "RotationVector",
    "VirtualPointReference",
    "rotation_basis",
    "rotation_feature",
    "rotation_vector",
    "rotation_vector_interaction",
    "rotation_vector_two_points",
    "rotation_vector_zeta_v",
    "thetau_jacobian",
    "two_point_reference",
    "virtual_point_reference",
]

Array = NDArray[np.float64]

OK_MESSAGE = "The rotation vector is valid."
"""The sentence of :func:`~omniservo.status.status_message` for a zero status word."""


# ----------------------------------------------------------------------------- rotation vector
class RotationVector(NamedTuple):
    """``thetau: (..., 3)`` (radians; the θu of ``c*Rc``) and its ``status: (...)`` bits."""

    thetau: Array
    status: StatusWord

    def message(self, b: int | tuple[int, ...] | None = None) -> str:
        """A sentence for trial ``b``'s status (``b`` indexes the batch; ``None`` if unbatched)."""
        return status_message(self.status[()] if b is None else self.status[b], OK_MESSAGE)


class RotationFeature(NamedTuple):
    """What one evaluation of the current basis gives (:func:`rotation_feature`).

    ``thetau: (..., 3)`` (radians, θu of ``c*Rc``, zero where invalid), ``status: (...)`` its
    bits, and ``zeta_v: (..., 3, 3)`` (1/m, ζ_nv of :func:`rotation_vector_zeta_v`; zero where
    invalid or a range is unusable), or None when no ranges were given.
    """

    thetau: Array
    status: StatusWord
    zeta_v: Array | None

    def message(self, b: int | tuple[int, ...] | None = None) -> str:
        """A sentence for trial ``b``'s status (``b`` indexes the batch; ``None`` if unbatched)."""
        return status_message(self.status[()] if b is None else self.status[b], OK_MESSAGE)

    def interaction(self, thetau: ArrayLike | None = None) -> Array:
        """Interaction matrix ``(..., 3, 6)`` of θu, ``L_ω(θu) [−ζ_nv, I]`` (eq. 29, 53), zero
        where invalid; ``thetau`` replaces :attr:`thetau` in ``L_ω`` if given. Needs ``zeta_v``."""
        if self.zeta_v is None:
            raise ValueError("interaction: the feature was evaluated without ranges (rho)")
        J = thetau_jacobian(self.thetau if thetau is None else thetau)
        L = np.concatenate([-(J @ self.zeta_v), np.broadcast_to(J, self.zeta_v.shape)], axis=-1)
        return np.where(is_valid(self.status)[..., None, None], L, 0.0)


class _Current(NamedTuple):
    basis: Array  # (..., 3, 3)
    status: StatusWord  # (...)
    zeta_v: Array | None  # (..., 3, 3), zero where invalid or a range is unusable


def _current(s: ArrayLike, ref: VirtualPointReference, rho: ArrayLike | None = None) -> _Current:
    s = as_rays(s)
    if s.shape[-2] != ref.n_points:
        raise ValueError(f"s: expected {ref.n_points} points like the reference, got {s.shape[-2]}")
    if rho is not None:
        rho = np.asarray(rho, dtype=float)
        if rho.ndim == 0:
            rho = np.full(ref.n_points, float(rho))
    R, out, zeta = basis_of(s, ref.a1, ref.a2, rho)
    n1, n2, finite = out[..., 0], out[..., 1], out[..., 2] > 0.0
    collapsed = (n1 <= BASIS_TOL * np.abs(ref.a1).sum(-1)) | (n2 <= BASIS_TOL * np.abs(ref.a2).sum(-1))
    status = ref.status | np.where(finite, Status.OK, Status.NON_FINITE).astype(np.int16)
    flag = collapsed & finite & is_valid(ref.status)
    status = status | np.where(flag, Status.CURRENT_DEGENERATE, Status.OK).astype(np.int16)
    status = np.broadcast_to(status, R.shape[:-2]).astype(np.int16)
    bad = ~is_valid(status)
    basis = np.where(bad[..., None, None], np.eye(3), R)
    if rho is None:
        return _Current(basis, status, None)
    keep = ~bad & (out[..., 3] > 0.0)
    return _Current(basis, status, np.where(keep[..., None, None], zeta, 0.0))


def rotation_basis(
    s: ArrayLike, reference: ArrayLike | VirtualPointReference, rule: AxisRule = "tangent"
) -> tuple[Array, StatusWord]:
    """The current basis ``R_n = [v_n1, v_n2, v_n3]: (..., 3, 3)`` (current camera frame, eq. 12–15).

    ``s: (..., N, 3)`` are the current rays; ``reference`` a :class:`VirtualPointReference` or the
    desired rays (then built with ``rule``). Returns the basis (identity where invalid) and the
    status bits ``(...)``.
    """
    cur = _current(s, as_reference(reference, rule))
    return cur.basis, cur.status


def rotation_vector(
    s: ArrayLike, reference: ArrayLike | VirtualPointReference, rule: AxisRule = "tangent"
) -> RotationVector:
    """θu of ``R = R*_n R_nᵀ`` (eq. 16): ``(..., 3)`` radians, θ ∈ [0, π], and the status bits.

    ``s: (..., N, 3)`` current rays, ``reference`` the desired rays ``(..., N, 3)`` (the virtual
    points are then built with ``rule``) or a precomputed :func:`virtual_point_reference`. R maps
    current-camera to desired-camera coordinates; for a pure rotation of the camera it equals
    ``c*Rc`` exactly (Lemma 1), so θu is the rotation of the pose vector of ``c*Mc``. Zero where
    the status has an :data:`~omniservo.status.INVALID` bit.
    """
    feature = rotation_feature(s, reference, rule=rule)
    return RotationVector(feature.thetau, feature.status)


def rotation_feature(
    s: ArrayLike,
    reference: ArrayLike | VirtualPointReference,
    rho: ArrayLike | None = None,
    rule: AxisRule = "tangent",
) -> RotationFeature:
    """θu, its status and, with the ranges ``rho: (..., N)`` (metres), ζ_nv, from one evaluation
    of the current basis (the one compiled pass over the batch).

    ``s``, ``reference`` and ``rule`` as in :func:`rotation_vector`; ``thetau`` and ``status`` are
    those of :func:`rotation_vector`, ``zeta_v`` that of :func:`rotation_vector_zeta_v` (None
    without ``rho``), and :meth:`RotationFeature.interaction` that of
    :func:`rotation_vector_interaction`.
    """
    ref = as_reference(reference, rule)
    cur = _current(s, ref, rho)
    thetau = log_so3(ref.basis @ np.swapaxes(cur.basis, -1, -2))
    return RotationFeature(np.where(is_valid(cur.status)[..., None], thetau, 0.0), cur.status, cur.zeta_v)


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
    cur = _current(s, as_reference(reference, rule), rho)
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
    return rotation_feature(s, reference, rho, rule).interaction(thetau)
