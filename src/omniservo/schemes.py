"""Servoing schemes: a feature bound to a law.

A scheme takes an :class:`~omniservo.observation.Observation` and the reference built
from the desired pose, and returns one :class:`Step`: the twist, the error and the trials
whose geometry is degenerate. The plant (simulator or robot) applies the twist.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from omniservo.control import HomographyLaw, PseudoInverseLaw, saturate
from omniservo.estimation.homography import OK, estimate_homography, ransac_homography_batch
from omniservo.features import invariants as inv
from omniservo.features.homography import task_function
from omniservo.features.points import ImagePoints, RigImagePoints, RigSpherePoints, SpherePoints
from omniservo.features.rays import PluckerRays, ray_bias
from omniservo.linalg import lstsq
from omniservo.observation import Observation, RayObservation

Array = NDArray[np.float64]
DepthPolicy = Literal["true", "desired"] | float


def ranges(depth: DepthPolicy, rho: Array, rho_star: Array) -> Array:
    """The ranges ``(B, N)`` (metres) an interaction matrix uses under a depth policy: the
    true current ones ``rho``, the desired ones ``rho_star: (1, N)``, or one constant."""
    if depth == "true":
        return rho
    if depth == "desired":
        return np.broadcast_to(rho_star, rho.shape)
    return np.full_like(rho, float(depth))


@dataclass(frozen=True)
class Step:
    """One iteration's output for ``B`` trials.

    ``twist (B, 6)`` camera twist (m/s, rad/s, camera frame); ``error (B, M)`` the task error;
    ``degenerate (B,)`` trials whose twist is not to be trusted, for the reason ``why`` (one
    sentence for all, or one per trial).
    """

    twist: Array
    error: Array
    degenerate: NDArray[np.bool_]
    why: str | list[str] = ""


class Scheme(Protocol):
    """What the simulator needs of a scheme."""

    name: str

    def reference(self, obs: Observation) -> Any:
        """Everything the scheme keeps from the desired pose's observation (batch of one)."""

    def step(self, obs: Observation, ref: Any) -> Step:
        """The twist for the current observation."""


@dataclass(frozen=True)
class _Reference:
    s: Array  # (1, M)
    rho: Array  # (1, N)
    L: Array | None  # (1, M, 6)


@dataclass(frozen=True)
class FeatureScheme:
    """A feature with the pseudo-inverse law ``v = −λ L̂⁺ (s − s*)``.

    ``depth`` chooses the ranges in ``L(s, ·)``: the true current ones (simulation),
    the desired ones, or one constant range in metres for every point.
    """

    name: str
    feature: ImagePoints | SpherePoints | RigImagePoints | RigSpherePoints
    law: PseudoInverseLaw
    depth: DepthPolicy = "true"

    def reference(self, obs: Observation) -> _Reference:
        s = self.feature.value(obs)
        rho = obs.rho if isinstance(self.depth, str) else np.full_like(obs.rho, float(self.depth))
        L = self.feature.interaction(obs, rho) if self.law.needs_desired else None
        return _Reference(s, rho, L)

    def step(self, obs: Observation, ref: _Reference) -> Step:
        e = self.feature.value(obs) - ref.s
        L_cur = None
        if self.law.needs_current:
            L_cur = self.feature.interaction(obs, ranges(self.depth, obs.rho, ref.rho))
        L_des = None if ref.L is None else np.broadcast_to(ref.L, (e.shape[0],) + ref.L.shape[1:])
        twist, full_rank = self.law.twist(e, L_cur, L_des)
        return Step(twist, e, ~full_rank, "the interaction matrix is rank-deficient (singular configuration)")


@dataclass(frozen=True)
class _HomographyReference:
    rays: Array  # (N, 3) reference rays Xs*
    control: Array  # (3,) control point Xs*


@dataclass(frozen=True)
class HomographyScheme:
    """Benhimane–Malis servoing: H estimated from the current and reference rays, the task
    function of eq. (11), the law of eq. (16). No depth, no plane normal, no decomposition.

    ``control_point`` is ``"mean"`` (the normalised mean of the reference rays, a direction
    inside the target) or the index of one target point. With ``ransac`` the homography is
    estimated robustly per trial (threshold in radians on the sphere).
    """

    law: HomographyLaw
    control_point: str | int = "mean"
    ransac: bool = False
    ransac_threshold: float = 0.5 * np.pi / 180.0
    ransac_confidence: float = 0.999
    refine: bool = True
    ransac_seed: int = 0  # the same for every trial, so a trial's result does not depend on its batch
    name: str = "homography"

    def reference(self, obs: Observation) -> _HomographyReference:
        rays = obs.rays[0]
        if self.control_point == "mean":
            c = rays.mean(axis=0)
            control = c / np.linalg.norm(c)
        else:
            control = rays[int(self.control_point)]
        return _HomographyReference(rays, control)

    def step(self, obs: Observation, ref: _HomographyReference) -> Step:
        if self.ransac:
            fit = ransac_homography_batch(
                obs.rays,
                ref.rays,
                threshold=self.ransac_threshold,
                confidence=self.ransac_confidence,
                mask=obs.visible,
                seeds=np.full(obs.rays.shape[0], self.ransac_seed),
            )
            H, status, message = fit.H, fit.status, fit.message
        else:
            est = estimate_homography(obs.rays, ref.rays, mask=obs.visible, refine=self.refine)
            H, status, message = est.H, est.status, est.message
        bad = status != OK
        # sentences only for the trials that stop: no per-trial Python work on the usual path
        why: str | list[str] = [message(b) if bad[b] else "" for b in range(len(bad))] if bad.any() else ""
        e = task_function(H, ref.control)
        return Step(self.law.twist(e), e, bad, why)


_TRANSLATION_DEGENERATE = (
    "the translation invariants are undefined or their interaction matrix is rank-deficient"
)


@dataclass(frozen=True)
class _InvariantsReference:
    features: Array  # (1, M) s_t*
    weights: Array | None  # (1, M) for weighted_inv_d
    rotation: Any  # VirtualPointReference
    rho: Array  # (1, N)


@dataclass(frozen=True)
class InvariantsScheme:
    """Tahri et al. 2013: translation from rotation invariants, rotation from the rotation
    vector of N points on the sphere, with the decoupled law of eq. (53–54).

    ``v = −λ L_v⁺ (s_t − s_t*)`` with ``L_v`` the translational block of the invariants'
    interaction matrix (their rotational block is zero), and ``ω = ζ_nv v − λ θu``: since
    ``d(θu)/dt = L_ω (ω − ζ_nv v)`` and ``L_ω θu = θu``, this gives ``d(θu)/dt = −λ θu``
    exactly (the sign of eq. 54 as printed does not match eq. 29/53; see
    :mod:`omniservo.features.invariants`). ``dof`` zeroes the uncontrolled components;
    ``depth`` picks the ranges in ``L_v`` and ``ζ_nv``.
    """

    camera: Any
    gain: Any
    translation_feature: str = "weighted_inv_d"
    rotation: str = "n_points"
    depth: DepthPolicy = "true"
    dof: tuple[bool, bool, bool, bool, bool, bool] = (True,) * 6
    rcond: float = 1e-6
    max_linear: float | None = None
    max_angular: float | None = None
    name: str = "invariants"

    def reference(self, obs: Observation) -> _InvariantsReference:
        kind = self.translation_feature
        weights = inv.pair_weights(self.camera, obs.pixels) if kind == "weighted_inv_d" else None
        s_t = inv.translation_features(kind, obs.rays, weights=weights)
        if self.rotation == "two_points":
            rot = inv.two_point_reference(obs.rays[0])
        else:
            rot = inv.virtual_point_reference(obs.rays[0])
        return _InvariantsReference(s_t, weights, rot, obs.rho)

    def step(self, obs: Observation, ref: _InvariantsReference) -> Step:
        kind = self.translation_feature
        rho = ranges(self.depth, obs.rho, ref.rho)
        e_t = inv.translation_features(kind, obs.rays, weights=ref.weights) - ref.features
        L_v = inv.translation_interaction(kind, obs.rays, rho, weights=ref.weights)[..., :3]
        valid_t = inv.translation_valid(kind, obs.rays, rho, weights=ref.weights).all(axis=-1)
        rv = inv.rotation_vector(obs.rays, ref.rotation)
        e = np.concatenate([e_t, rv.thetau], axis=-1)
        lam = self.gain.for_error(e)
        sel_v = np.asarray(self.dof[:3], dtype=bool)
        twist = np.zeros(e.shape[:-1] + (6,))
        full_rank = np.ones(e.shape[0], dtype=bool)
        if sel_v.any():
            x, rank, _ = lstsq(L_v, e_t, self.rcond, columns=None if sel_v.all() else sel_v)
            twist[:, :3] = -lam * x
            full_rank = rank == int(sel_v.sum())
        if any(self.dof[3:]):
            zeta_v = inv.rotation_vector_zeta_v(obs.rays, rho, ref.rotation)
            w = np.einsum("bij,bj->bi", zeta_v, twist[:, :3]) - lam * rv.thetau
            twist[:, 3:] = np.where(np.asarray(self.dof[3:], dtype=bool), w, 0.0)
        bad = ~(full_rank & valid_t & inv.is_valid(rv.status))
        why = (
            [
                ""
                if not bad[b]
                else (
                    inv.status_message(int(rv.status[b]))
                    if not inv.is_valid(rv.status[b])
                    else _TRANSLATION_DEGENERATE
                )
                for b in range(e.shape[0])
            ]
            if bad.any()
            else ""
        )
        return Step(saturate(twist, self.max_linear, self.max_angular), e, bad, why)


MIN_DEPTH = 1e-9  # metres
_AT_ANCHOR = (
    "a target point lies at its line's reference point (range along the line ≈ 0): "
    "its interaction matrix is unbounded"
)


@dataclass(frozen=True)
class _PluckerReference:
    s: Array  # (1, M)
    depth: Array  # (1, F)
    anchors: Array  # (1, F, 3)
    L: Array | None  # (1, M, 6)


@dataclass(frozen=True)
class PluckerScheme:
    """Comport et al. 2011: the viewing lines themselves as the task, ``e = 𝓛 − 𝓛*`` (eq. 12),
    with the pseudo-inverse law ``v = −L̂⁺ (λ e + B)`` (eq. 10, 29) on the rig's twist.

    ``depth`` picks the ranges in ``L``: ``‖P − Pᶜ‖`` (known centre) or the signed
    ``(P − P⊥)·q̂`` (generalised). ``bias = "estimated"`` (generalised parametrisation only)
    compensates the drift of the lines' nearest points with ``Ṗ⊥ ≈ −λ (P⊥ − P⊥*)``: the rate
    at which ``P⊥`` moves when the error decreases at rate λ. Eq. 23 prints
    ``Ṗ⊥ ≈ P⊥ − P⊥*``, without the gain and with the opposite sign, which makes ‖e‖ deviate
    from the imposed decrease; ``"none"`` drops ``B``.
    """

    law: PseudoInverseLaw
    feature: PluckerRays = field(default_factory=PluckerRays)
    depth: DepthPolicy = "true"
    bias: Literal["none", "estimated"] = "none"
    name: str = "plucker"

    def reference(self, obs: RayObservation) -> _PluckerReference:  # type: ignore[override]
        depth = self.feature.depth(obs)
        if not isinstance(self.depth, str):  # a constant range (any number)
            depth = np.full_like(depth, float(self.depth))
        L = self.feature.interaction(obs, depth) if self.law.needs_desired else None
        return _PluckerReference(self.feature.value(obs), depth, self.feature.anchors(obs).copy(), L)

    def step(self, obs: RayObservation, ref: _PluckerReference) -> Step:  # type: ignore[override]
        e = self.feature.value(obs) - ref.s
        depth = ranges(self.depth, self.feature.depth(obs), ref.depth)
        at_anchor = np.abs(depth) < MIN_DEPTH  # P at P⊥: the line's rate is unbounded
        if at_anchor.any():
            depth = np.where(at_anchor, 1.0, depth)
        L_cur = self.feature.interaction(obs, depth) if self.law.needs_current else None
        L_des = None if ref.L is None else np.broadcast_to(ref.L, (e.shape[0],) + ref.L.shape[1:])
        B = None
        if self.bias == "estimated" and self.feature.parametrisation == "generalised":
            anchors = self.feature.anchors(obs)
            rate = -np.asarray(self.law.gain.for_error(e)).reshape(-1, 1, 1) * (anchors - ref.anchors)
            B = ray_bias(obs.directions, anchors, depth, rate, self.feature.components)
        twist, full_rank = self.law.twist(e, L_cur, L_des, B)
        n = obs.directions.shape[1]
        why: str | list[str] = (
            f"the stacked interaction matrix of the {n} viewing rays has rank < {sum(self.law.dof)}: "
            "these rays cannot control the rig's motion (too few rays, or degenerate ones such as points "
            "on a stereo baseline; with the generalised parametrisation a moment alone constrains one DOF)"
        )
        bad = ~full_rank
        if at_anchor.any():
            near = at_anchor.any(axis=-1)
            why = [_AT_ANCHOR if near[b] else why for b in range(e.shape[0])]  # type: ignore[misc]
            bad |= near
        return Step(twist, e, bad, why)
