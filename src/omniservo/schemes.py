"""Servoing schemes: a feature bound to a law.

A scheme takes an :class:`~omniservo.observation.Observation` and the reference built from the
desired pose, evaluates its feature once (value, interaction matrix and validity together,
:mod:`omniservo.features.feature`), hands them to its law (:mod:`omniservo.control`) and
returns one :class:`Step`: the twist, the error, the trials whose geometry is degenerate and,
for pseudo-inverse laws, the task solved. The plant (simulator or robot) executes the step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from omniservo.control import DecoupledLaw, HomographyLaw, PseudoInverseLaw, Task
from omniservo.estimation.essential import EssentialStatus, virtual_plane_homography
from omniservo.estimation.homography import OK_MESSAGE, estimate_homography
from omniservo.estimation.homography_fast import estimate_homography_fast
from omniservo.estimation.plane_homography import PlaneHomography
from omniservo.estimation.ransac import ransac_homography_batch
from omniservo.features import invariants as inv
from omniservo.features import rotation_vector as rvec
from omniservo.features.homography import task_function
from omniservo.features.points import ImagePoints, RigPoints, SpherePoints
from omniservo.features.rays import MIN_DEPTH, RANGE_FLOOR, PluckerRays, model_ranges, ray_bias
from omniservo.observation import Observation
from omniservo.status import is_valid, status_message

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


class Step(NamedTuple):
    """One iteration's output for ``B`` trials (a named tuple: built once per iteration).

    ``twist (B, 6)`` sensor twist (m/s, rad/s, sensor frame); ``error (B, M)`` the task error;
    ``degenerate (B,)`` trials whose twist is not to be trusted, for the reason ``why`` (one
    sentence for all, or one per trial); ``task`` what a pseudo-inverse law solved (None for
    laws that produce the twist directly, such as Benhimane–Malis' and Tahri's).
    """

    twist: Array
    error: Array
    degenerate: NDArray[np.bool_]
    why: str | list[str] = ""
    task: Task | None = None


class Scheme(Protocol):
    """What the simulator needs of a scheme."""

    @property
    def name(self) -> str:
        """The scheme's name, as in a scenario's ``scheme``."""
        ...

    def reference(self, obs: Observation) -> Any:
        """Everything the scheme keeps from the desired pose's observation (batch of one)."""

    def step(self, obs: Observation, ref: Any) -> Step:
        """The twist for the current observation."""


_RANK_DEFICIENT = "the interaction matrix is rank-deficient (singular configuration)"
_UNDEFINED = "the feature's interaction matrix is undefined at this observation"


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
    feature: ImagePoints | SpherePoints | RigPoints
    law: PseudoInverseLaw
    depth: DepthPolicy = "true"

    def reference(self, obs: Observation) -> _Reference:
        rho = obs.rho if isinstance(self.depth, str) else np.full_like(obs.rho, float(self.depth))
        ev = self.feature.evaluate(obs, rho if self.law.needs_desired else None)
        return _Reference(ev.s, rho, ev.L)

    def step(self, obs: Observation, ref: _Reference) -> Step:
        ev = self.feature.evaluate(
            obs, ranges(self.depth, obs.rho, ref.rho) if self.law.needs_current else None
        )
        e = ev.s - ref.s
        L_des = None if ref.L is None else np.broadcast_to(ref.L, (e.shape[0],) + ref.L.shape[1:])
        out = self.law.solve(e, ev.L, L_des)
        if ev.valid is None:
            return Step(out.twist, e, ~out.full_rank, _RANK_DEFICIENT, out.task)
        why: str | list[str] = _RANK_DEFICIENT
        if not ev.valid.all():
            why = [_RANK_DEFICIENT if ok else _UNDEFINED for ok in ev.valid]
        return Step(out.twist, e, ~(out.full_rank & ev.valid), why, out.task)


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

    ``plane = "virtual"`` servos a non-planar target on the homography of the virtual plane
    through the target points ``virtual_points`` (Benhimane–Malis Sec. II-C), estimated from the
    essential matrix of all the points (:mod:`omniservo.estimation.essential`); the ``"mean"``
    control point is then the normalised mean of those three points' reference rays (a ray that
    meets the plane in front of the camera).
    """

    law: HomographyLaw
    control_point: str | int = "mean"
    ransac: bool = False
    ransac_threshold: float = 0.5 * np.pi / 180.0
    ransac_confidence: float = 0.999
    refine: bool = True
    ransac_seed: int = 0  # the same for every trial, so a trial's result does not depend on its batch
    name: str = "homography"
    plane: Literal["planar", "virtual"] = "planar"
    virtual_points: tuple[int, int, int] | None = None

    def __post_init__(self) -> None:
        if self.plane == "virtual":  # three distinct points, no RANSAC
            PlaneHomography(self.plane, self.virtual_points, self.ransac)

    def reference(self, obs: Observation) -> _HomographyReference:
        rays = obs.rays[0]
        if self.control_point == "mean":
            chosen = rays
            if self.plane == "virtual" and self.virtual_points is not None:
                chosen = rays[list(self.virtual_points)]
            c = chosen.mean(axis=0)
            control = c / np.linalg.norm(c)
        else:
            control = rays[int(self.control_point)]
        return _HomographyReference(rays, control)

    def step(self, obs: Observation, ref: _HomographyReference) -> Step:
        if self.plane == "virtual":
            assert self.virtual_points is not None
            vp = virtual_plane_homography(obs.rays, ref.rays, self.virtual_points, mask=obs.visible)
            bad_v = vp.status != EssentialStatus.OK
            why_v: str | list[str] = ""
            if bad_v.any():
                why_v = [vp.message(b) if bad_v[b] else "" for b in range(len(bad_v))]
            e_v = task_function(vp.H, ref.control)
            return Step(self.law.twist(e_v), e_v, bad_v, why_v)
        if self.ransac:
            fit = ransac_homography_batch(
                obs.rays,
                ref.rays,
                threshold=self.ransac_threshold,
                confidence=self.ransac_confidence,
                mask=obs.visible,
                seeds=np.full(obs.rays.shape[0], self.ransac_seed),
            )
            H, status = fit.H, fit.status
        elif self.refine and obs.rays.ndim == 3:  # the compiled pass, same estimate (to round-off)
            H, status, _ = estimate_homography_fast(obs.rays, ref.rays, mask=obs.visible)
        else:
            est = estimate_homography(obs.rays, ref.rays, mask=obs.visible, refine=self.refine)
            H, status = est.H, est.status
        codes = np.asarray(status)
        bad = ~is_valid(codes)  # every homography bit is invalidating
        # sentences only for the trials that stop: no per-trial Python work on the usual path
        why: str | list[str] = ""
        if bad.any():
            why = [status_message(codes[b], OK_MESSAGE) if bad[b] else "" for b in range(len(bad))]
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
    vector of N points on the sphere, with the decoupled law of eq. (53–54)
    (:class:`~omniservo.control.DecoupledLaw`, sign corrected; see
    :mod:`omniservo.features.rotation_vector`).

    ``camera`` gives the lift Jacobian the noise weights of ``weighted_inv_d`` need; ``depth``
    picks the ranges in ``L_v`` and ``ζ_nv``. One step evaluates the invariants once (value,
    interaction, validity) and the rotation vector once (θu with ``ζ_nv``).
    """

    camera: Any
    law: DecoupledLaw
    translation_feature: inv.TranslationKind = "weighted_inv_d"
    rotation: Literal["n_points", "two_points"] = "n_points"
    depth: DepthPolicy = "true"
    name: str = "invariants"

    def reference(self, obs: Observation) -> _InvariantsReference:
        kind = self.translation_feature
        weights = inv.pair_weights(self.camera, obs.pixels) if kind == "weighted_inv_d" else None
        s_t = inv.translation_features(kind, obs.rays, weights=weights)
        if self.rotation == "two_points":
            rot = rvec.two_point_reference(obs.rays[0])
        else:
            rot = rvec.virtual_point_reference(obs.rays[0])
        return _InvariantsReference(s_t, weights, rot, obs.rho)

    def step(self, obs: Observation, ref: _InvariantsReference) -> Step:
        rho = ranges(self.depth, obs.rho, ref.rho)
        t = inv.translation_invariants(self.translation_feature, obs.rays, rho, ref.weights)
        e_t, valid_t = t.s - ref.features, t.valid.all(axis=-1)
        r = rvec.rotation_feature(obs.rays, ref.rotation, rho if self.law.controls_rotation else None)
        twist, full_rank = self.law.twist(e_t, t.L[..., :3], r.thetau, r.zeta_v)
        valid_r = is_valid(r.status)
        bad = ~(full_rank & valid_t & valid_r)
        why: str | list[str] = ""
        if bad.any():  # sentences only for the trials that stop
            why = [
                "" if not bad[b] else (r.message(b) if not valid_r[b] else _TRANSLATION_DEGENERATE)
                for b in range(bad.shape[0])
            ]
        return Step(twist, np.concatenate([e_t, r.thetau], axis=-1), bad, why)


_AT_ANCHOR = (
    "a target point lies at its line's reference point (range along the line ≈ 0): "
    "its interaction matrix is unbounded"
)


def plucker_rank_message(n: int, dof: int) -> str:
    """The sentence of a Plücker step whose stacked matrix of ``n`` rays lacks rank ``dof``."""
    return (
        f"the stacked interaction matrix of the {n} viewing rays has rank < {dof}: "
        "these rays cannot control the rig's motion (too few rays, or degenerate ones such as points "
        "on a stereo baseline; with the generalised parametrisation a moment alone constrains one DOF)"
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
    at which ``P⊥`` moves when the error decreases at rate λ (eq. 23 corrected, see
    ``docs/errata.md``); ``"none"`` drops ``B``. ``range_floor`` (generalised only)
    bounds how far a ray whose point nears its ``P⊥`` enters the law
    (:func:`~omniservo.features.rays.model_ranges`; 0 turns it off).
    """

    law: PseudoInverseLaw
    feature: PluckerRays = field(default_factory=PluckerRays)
    depth: DepthPolicy = "true"
    bias: Literal["none", "estimated"] = "none"
    name: str = "plucker"
    range_floor: float = RANGE_FLOOR

    def reference(self, obs: Observation) -> _PluckerReference:
        geo = self.feature.lines(obs)
        depth = geo.depth
        if not isinstance(self.depth, str):  # a constant range (any number)
            depth = np.full_like(depth, float(self.depth))
        ev = self.feature.evaluate(obs, depth if self.law.needs_desired else None, geo.anchors)
        return _PluckerReference(ev.s, depth, geo.anchors.copy(), ev.L)

    def step(self, obs: Observation, ref: _PluckerReference) -> Step:
        geo = self.feature.lines(obs)
        depth = ranges(self.depth, geo.depth, ref.depth)
        if self.feature.parametrisation == "generalised":
            depth = model_ranges(depth, self.range_floor)
        at_anchor = np.abs(depth) < MIN_DEPTH  # P at P⊥: the line's rate is unbounded
        if at_anchor.any():
            depth = np.where(at_anchor, 1.0, depth)
        ev = self.feature.evaluate(obs, depth if self.law.needs_current else None, geo.anchors)
        e = ev.s - ref.s
        L_des = None if ref.L is None else np.broadcast_to(ref.L, (e.shape[0],) + ref.L.shape[1:])
        B = None
        if self.bias == "estimated" and self.feature.parametrisation == "generalised":
            rate = -np.asarray(self.law.gain.for_error(e)).reshape(-1, 1, 1) * (geo.anchors - ref.anchors)
            B = ray_bias(obs.directions, geo.anchors, depth, rate, self.feature.components)
        out = self.law.solve(e, ev.L, L_des, B)
        rank = plucker_rank_message(obs.directions.shape[1], sum(self.law.dof))
        why: str | list[str] = rank
        bad = ~out.full_rank
        if at_anchor.any():
            near: NDArray[np.bool_] = np.asarray(at_anchor.any(axis=-1))
            why = [_AT_ANCHOR if near[b] else rank for b in range(e.shape[0])]
            bad |= near
        return Step(out.twist, e, bad, why, out.task)
