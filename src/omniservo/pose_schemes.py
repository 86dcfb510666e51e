"""The schemes that decompose what they measure into a pose: 2½D servoing and PBVS.

These are the baselines Benhimane–Malis argue against (their Sec. I): where
:class:`~omniservo.schemes.HomographyScheme` feeds H itself to the law, these recover the rotation
(and, for PBVS, the metric translation) from H or from a known 3D target first. Both use the
pseudo-inverse law ``v = −λ L̂⁺ (s − s*)`` (:class:`~omniservo.control.PseudoInverseLaw`) with the
features of :mod:`omniservo.features.pose`.

The *known* quantities of the desired pose that these schemes assume — the plane's normal (to
choose among the decompositions) and its distance (PBVS's metric scale), the desired range of
the 2½D point when the depth is not measured — are taken from the desired observation's
geometry unless given; the reference pose of PBVS from a 3D target is estimated from the
desired rays like every current one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from omniservo.control import PseudoInverseLaw
from omniservo.errors import SetupError
from omniservo.estimation.decompose import DecompositionStatus, decompose_homography
from omniservo.estimation.plane_homography import PlaneHomography, plane_of_points
from omniservo.estimation.pose_from_rays import MAX_RESIDUAL, PoseStatus, pose_from_rays
from omniservo.features.pose import pose_feature, two_half_d_feature
from omniservo.geometry import inverse, log_so3
from omniservo.observation import Observation
from omniservo.schemes import DepthPolicy, Step

Array = NDArray[np.float64]

_RANK_DEFICIENT = "the interaction matrix is rank-deficient (singular configuration)"


@dataclass(frozen=True)
class _PlaneReference:
    rays: Array  # (N, 3) reference rays Xs*
    rho: Array  # (N,) desired ranges (m)
    normal: Array  # (3,) unit normal of the plane, desired frame
    distance: float  # d* (m)
    on_plane: NDArray[np.bool_]  # (N,)


def _plane_reference(
    obs: Observation,
    source: PlaneHomography,
    normal: tuple[float, float, float] | None,
    distance: float | None,
) -> _PlaneReference:
    """The reference rays and the desired plane (normal, distance) of a homography-based scheme."""
    on = source.on_plane(obs.rays.shape[1])
    N_fit, d_fit = plane_of_points(obs.sensor_points()[0][on])
    N = N_fit if normal is None else np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    return _PlaneReference(obs.rays[0], obs.rho[0], N, d_fit if distance is None else float(distance), on)


def _decomposed(
    obs: Observation, source: PlaneHomography, ref: _PlaneReference
) -> tuple[Array, Array, Array, NDArray[np.bool_], str | list[str]]:
    """H estimated and decomposed: ``R = cRc* (B, 3, 3)``, ``t/d* (B, 3)``, ``N (B, 3)``, the
    trials not to be used and why."""
    H, bad, why = source.estimate(obs.rays, ref.rays, obs.visible)
    H = np.where(bad[:, None, None], np.eye(3), H)
    dec = decompose_homography(H, obs.rays, ref.rays, obs.visible & ref.on_plane, ref.normal)
    failed = (dec.status != DecompositionStatus.OK) & ~bad
    if failed.any():
        why = [
            dec.message(b) if failed[b] else (why if isinstance(why, str) else why[b])
            for b in range(len(bad))
        ]
    return dec.R, dec.t_scaled, dec.normal, bad | failed, why


def _merge(
    bad: NDArray[np.bool_], why: str | list[str], full_rank: NDArray[np.bool_]
) -> tuple[NDArray[np.bool_], str | list[str]]:
    """Degenerate trials and their reasons: an estimation failure, else a rank deficiency."""
    if not bad.any():
        return ~full_rank, _RANK_DEFICIENT
    assert isinstance(why, list)
    return bad | ~full_rank, [why[b] if bad[b] else _RANK_DEFICIENT for b in range(len(bad))]


@dataclass(frozen=True)
class _TwoHalfDReference:
    plane: _PlaneReference
    s: Array  # (1, 7)
    L: Array  # (1, 7, 6)


@dataclass(frozen=True)
class TwoHalfDScheme:
    """2½D visual servoing (Malis–Chaumette–Boudet 1999) on the sphere: θu of ``c*Rc`` from the
    decomposition of H (:mod:`omniservo.estimation.decompose`), the ray of target point
    ``point`` and the log of its depth ratio ``ρ/ρ* = ‖R Xs* + (t/d*) Nᵀ Xs*‖`` (from the same
    decomposition: the point must lie on the plane), with ``v = −λ L̂⁺ (s − s*)``.

    ``depth`` picks the range in ``L``: the true one, or ``(ρ/ρ*) ρ*`` with the desired range
    (``"desired"``) or a constant ``ρ*`` (metres). ``normal`` is the desired plane normal that
    chooses the decomposition (default: the desired geometry's).
    """

    law: PseudoInverseLaw
    source: PlaneHomography = field(default_factory=PlaneHomography)
    point: int = 0
    depth: DepthPolicy = "true"
    normal: tuple[float, float, float] | None = None
    name: str = "2.5d"

    def reference(self, obs: Observation) -> _TwoHalfDReference:
        plane = _plane_reference(obs, self.source, self.normal, None)
        if not plane.on_plane[self.point]:
            raise SetupError(f"2.5d: point {self.point} is not one of the virtual-plane points")
        p = self.point
        rho = plane.rho[p] if isinstance(self.depth, str) else float(self.depth)
        s, L = two_half_d_feature(plane.rays[p][None], np.zeros(1), np.array([rho]), np.zeros((1, 3)))
        return _TwoHalfDReference(plane, s, L)

    def step(self, obs: Observation, ref: _TwoHalfDReference) -> Step:
        R, t_s, N, bad, why = _decomposed(obs, self.source, ref.plane)
        p = self.point
        xr = ref.plane.rays[p]
        ratio = np.linalg.norm(R @ xr + t_s * (N @ xr)[:, None], axis=-1)
        ratio = np.where(bad | ~(ratio > 0), 1.0, ratio)
        if self.depth == "true":
            rho = obs.rho[:, p]
        else:
            rho = ratio * (ref.plane.rho[p] if self.depth == "desired" else float(self.depth))
        thetau = log_so3(np.swapaxes(R, -1, -2))
        s, L = two_half_d_feature(obs.rays[:, p], np.log(ratio), rho, thetau)
        e = s - ref.s
        out = self.law.solve(e, L, np.broadcast_to(ref.L, L.shape))
        degenerate, reasons = _merge(bad, why, out.full_rank)
        return Step(out.twist, e, degenerate, reasons, out.task)


@dataclass(frozen=True)
class _PBVSReference:
    plane: _PlaneReference | None
    cdMo: Array | None  # (4, 4)


_L_DESIRED = pose_feature(np.eye(4)[None])[1]


@dataclass(frozen=True)
class PBVSScheme:
    """Position-based servoing with ViSP's features ``[c*tc, θu(c*Rc)]``
    (:func:`~omniservo.features.pose.pose_feature`) and ``v = −λ L̂⁺ s``.

    The pose ``c*Mc`` comes from ``pose = "homography"``: the decomposition of H with the metric
    translation ``t = (t/d*) d*`` from the known distance ``d*`` of the plane (default: the
    desired geometry's), or ``pose = "pnp"``: the pose of the known target ``model: (N, 3)``
    (object frame, metres) estimated from the rays at the desired and the current pose
    (:func:`~omniservo.estimation.pose_from_rays.pose_from_rays`), ``c*Mc = c*Mo · cMo⁻¹``.
    """

    law: PseudoInverseLaw
    pose: Literal["homography", "pnp"] = "homography"
    source: PlaneHomography = field(default_factory=PlaneHomography)
    model: Array | None = None
    normal: tuple[float, float, float] | None = None
    distance: float | None = None
    max_residual: float = MAX_RESIDUAL
    name: str = "pbvs"

    def reference(self, obs: Observation) -> _PBVSReference:
        if self.pose == "homography":
            return _PBVSReference(_plane_reference(obs, self.source, self.normal, self.distance), None)
        if self.model is None:
            raise SetupError("pbvs: pose = 'pnp' needs the target's 3D model")
        est = pose_from_rays(obs.rays, self.model, obs.visible, max_residual=self.max_residual)
        if est.status[0] != PoseStatus.OK:
            raise SetupError(
                "pbvs.pose = 'pnp': the target's pose cannot be estimated from its rays at the desired "
                f"pose (check camera, target and desired): {est.message(0)}"
            )
        return _PBVSReference(None, est.cMo[0])

    def step(self, obs: Observation, ref: _PBVSReference) -> Step:
        if ref.plane is not None:
            R, t_s, _, bad, why = _decomposed(obs, self.source, ref.plane)
            cMcd = np.broadcast_to(np.eye(4), R.shape[:-2] + (4, 4)).copy()
            cMcd[:, :3, :3] = R
            cMcd[:, :3, 3] = t_s * ref.plane.distance
            cdMc = inverse(cMcd)
        else:
            assert ref.cdMo is not None and self.model is not None
            est = pose_from_rays(obs.rays, self.model, obs.visible, max_residual=self.max_residual)
            bad = est.status != PoseStatus.OK
            why = [est.message(b) if bad[b] else "" for b in range(len(bad))] if bad.any() else ""
            cdMc = ref.cdMo @ inverse(est.cMo)
        s, L = pose_feature(cdMc)
        out = self.law.solve(s, L, np.broadcast_to(_L_DESIRED, L.shape))
        degenerate, reasons = _merge(bad, why, out.full_rank)
        return Step(out.twist, s, degenerate, reasons, out.task)
