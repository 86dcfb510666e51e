"""Servoing a rig through a calibrated model of it: the true rig forms the images, the law reads
them through the model (a calibration error, or any model mismatch of the extrinsics and
intrinsics).

A real loop never knows its rig: it knows the camera poses ``rMc`` and intrinsics that
calibration gave it. In simulation that is two rigs:

- the **true** rig, at the simulated pose, projects the target into pixels (with the
  scenario's pixel noise): the measurement;
- the **model** rig lifts those pixels with its own intrinsics and carries the rays into the
  rig frame with its own ``rMc`` — the viewing lines ``(q̂, q′ = q̂ × P̂ᶜ)`` the law sees
  (Comport et al. 2011, eq. 14–15, with the calibrated ``P̂ᶜ`` and ``rR̂c``), and its
  interaction matrices (eq. 19–21) use the same model lines;
- the **desired features** are the model's prediction at the desired pose: the target
  projected by the model rig (the paper's robot experiment computes its desired image positions
  from a desired robot pose and the model, Sec. IV-B).

The loop then stops where the measured lines, read through the model, match the model's
desired lines in the least-squares sense of the law (``L̂⁺ e = 0``): away from the desired pose
by what the calibration error makes of it. To first order that pose error is
``δx = −L⁺ (s_meas(x*) − s*)`` (:func:`first_order_pose_error`), ``s_meas(x*)`` the true lines
at the desired pose read through the model.

The ranges a simulated interaction matrix uses (``depth = "true"``) stay the true ones from
the true cameras: the ranges are the simulation's privilege with or without a model error.
Noise on the Plücker lines themselves (``noise_direction``, ``noise_moment``) perturbs lines
the model never forms and is refused; pixel noise is the measurement noise here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError, ScenarioError, SetupError
from omniservo.geometry import compose, exp_se3, inverse, matrix_to_pose, rotation_angle
from omniservo.noise import Noise
from omniservo.observation import FeatureSet, Observation
from omniservo.scenarios.build import (
    build_camera,
    build_scheme,
    build_settings,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.schema import Scenario
from omniservo.schemes import Scheme, Step
from omniservo.sim.simulator import SimResult, run

Array = NDArray[np.float64]


class RigModelError(OmniservoError, ValueError):
    """A rig model cannot stand for a rig (another number of cameras, line noise asked for)."""


@dataclass(frozen=True, eq=False)
class ModelledRig:
    """A :class:`~omniservo.cameras.sensor.Sensor`: the ``true`` rig measures pixels, the law
    sees them through the ``model`` rig (module docstring).

    ``cameras`` and ``rMc`` are the model's (what a feature built from this sensor, such as
    :class:`~omniservo.features.points.RigPoints`, knows of the rig); the features are the
    model's at the desired pose.
    """

    true: CameraRig
    model: CameraRig

    def __post_init__(self) -> None:
        if len(self.true.cameras) != len(self.model.cameras):
            raise RigModelError(
                f"model: expected {len(self.true.cameras)} cameras (one per camera of the rig), "
                f"got {len(self.model.cameras)}"
            )

    @property
    def cameras(self) -> tuple[UnifiedCamera, ...]:
        """The model's cameras."""
        return self.model.cameras

    @property
    def rMc(self) -> Array:
        """The model's camera poses in the rig frame ``(K, 4, 4)`` (metres)."""
        return self.model.rMc

    def features(self, wMs: ArrayLike, points_w: ArrayLike) -> FeatureSet:
        """The model's (point, camera) pairs at ``wMs: (4, 4)``
        (:meth:`CameraRig.features <omniservo.cameras.rig.CameraRig.features>`)."""
        return self.model.features(wMs, points_w)

    def observe(
        self,
        wMs: ArrayLike,
        points_w: ArrayLike,
        features: FeatureSet | None = None,
        noise: Noise | None = None,
        trials: NDArray[np.int64] | None = None,
        k: int = 0,
    ) -> Observation:
        """The true rig's pixels at ``wMs: (B, 4, 4)`` (with ``noise`` for ``trials`` at
        iteration ``k``), lifted by the model cameras and carried to the rig frame by the
        model's ``rMc``: rays, lines and points ``(B, F, ·)`` of the model; ``rho (B, F)`` the
        true ranges (metres). A feature is visible when the true camera sees it and its pixel
        lifts in the model camera."""
        if noise is not None and (noise.direction > 0 or noise.moment > 0):
            raise RigModelError(
                "simulation.noise_direction/noise_moment: a rig read through a model is measured "
                "in pixels; use noise_px"
            )
        obs = self.true.observe(wMs, points_w, features, noise, trials, k)
        return self.read(obs)

    def read(self, obs: Observation) -> Observation:
        """The observation ``obs`` of the true rig re-read through the model: its pixels
        ``(B, F, 2)`` lifted by the model cameras, the lines formed with the model's
        ``rMc``."""
        cam = np.asarray(obs.camera_index)
        m = np.empty_like(obs.m)
        rays = np.empty_like(obs.rays)
        ok = np.ones(obs.visible.shape, dtype=bool)
        for k, camera in enumerate(self.model.cameras):
            sel = np.flatnonzero(cam == k)
            if sel.size:
                m[:, sel], rays[:, sel], ok[:, sel] = camera.lift_measured(obs.pixels[:, sel])
        R = self.model.rMc[cam, :3, :3]  # (F, 3, 3)
        centres = np.ascontiguousarray(self.model.rMc[cam, :3, 3])
        q = np.einsum("fij,bfj->bfi", R, rays)
        moments = np.cross(q, centres)
        points = centres + obs.rho[..., None] * q
        return Observation(
            obs.pixels, m, rays, obs.rho, obs.visible & ok, q, moments, centres, points,
            obs.camera_index, obs.point_index, obs.margin,
        )  # fmt: skip


@dataclass(frozen=True)
class ModelReference:
    """A :class:`~omniservo.schemes.Scheme` whose desired features are fixed in advance (the
    model's prediction at the desired pose), whatever the loop measures there."""

    scheme: Scheme
    fixed: Any

    @property
    def name(self) -> str:
        """The wrapped scheme's name."""
        return self.scheme.name

    def reference(self, obs: Observation) -> Any:
        """The fixed reference (``obs``, the loop's measurement at the desired pose, is not used)."""
        return self.fixed

    def step(self, obs: Observation, ref: Any) -> Step:
        """The wrapped scheme's step."""
        return self.scheme.step(obs, ref)


@dataclass(frozen=True)
class ModelRun:
    """The parts of a run of ``scenario`` through a rig model: the sensor, the scheme with the
    model's desired features, the target ``points_w (N, 3)``, ``wMsd (4, 4)`` the desired rig
    pose and ``start (1, 4, 4)`` the initial one (world frame, metres)."""

    sensor: ModelledRig
    scheme: ModelReference
    points_w: Array
    wMsd: Array
    start: Array


def scenario_rig(scenario: Scenario) -> CameraRig:
    """The true rig of a ``[camera] model = "rig"`` scenario; :class:`RigModelError` for
    another camera."""
    if scenario.camera.model != "rig":
        raise RigModelError(f"{scenario.name}: a rig model needs a [camera] model = 'rig' scenario")
    return cast(CameraRig, build_camera(scenario.camera))  # the schema's rig table builds a rig


def model_run(scenario: Scenario, model: CameraRig) -> ModelRun:
    """The run of a free-flying rig ``scenario`` (``[camera] model = "rig"``) whose law uses
    ``model`` for the rig (module docstring). Raises :class:`RigModelError` for another camera
    or a robot scenario, or when the model rig does not see the target at the desired pose."""
    true = scenario_rig(scenario)
    if scenario.robot is not None or scenario.initial is None:
        raise RigModelError(f"{scenario.name}: a rig model runs a free-flying rig (no [robot])")
    sensor = ModelledRig(true, model)
    scheme = build_scheme(scenario, model)  # a rig's point features take its extrinsics: the model's
    points = target_points(scenario.target)
    wMsd = desired_matrix(scenario)
    try:
        features = model.features(wMsd, points)
    except SetupError as exc:
        raise RigModelError(f"{scenario.name}: model rig: {exc}") from None
    predicted = model.observe(wMsd[None], points, features)
    if not predicted.visible.all():
        raise RigModelError(
            f"{scenario.name}: model rig: {features.names(predicted.visible[0])} not visible "
            "at the desired pose"
        )
    return ModelRun(sensor, ModelReference(scheme, scheme.reference(predicted)), points, wMsd,
                    initial_matrix(scenario)[None])  # fmt: skip


def simulate_with_model(scenario: Scenario, model: CameraRig) -> SimResult:
    """Run a free-flying rig ``scenario`` with the true rig of its ``[camera]`` table forming
    the images and the law using the rig ``model`` (e.g. a calibrated rig,
    :mod:`omniservo.calibration.rig_by_motion`). The result's final errors are those of the
    true rig frame to the desired pose (metres, degrees). ``[control] smooth_start`` applies as
    in a plain run. The per-operation loop runs (no fused loop reads a rig through a model)."""
    parts = model_run(scenario, model)
    settings = build_settings(scenario)
    settings = type(settings)(
        settings.dt, settings.iterations, settings.stop_error, settings.diverge_ratio,
        settings.swapped_matches, settings.noise, settings.window, fused=False,
    )  # fmt: skip
    scheme: Scheme = parts.scheme
    if scenario.control.smooth_start > 0:
        from omniservo.smoothing import SmoothStart

        scheme = SmoothStart(scheme, scenario.control.smooth_start, scenario.simulation.dt)
    try:
        return run(parts.sensor, scheme, parts.points_w, parts.wMsd, parts.start, settings)
    except SetupError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None


def first_order_pose_error(scenario: Scenario, model: CameraRig) -> Array:
    """The first-order prediction of the final rig pose error ``δx = −L⁺ (s_meas(x*) − s*)``
    (module docstring) as a pose vector ``[t (m), θu (rad)] (6,)`` of ``wMs*⁻¹ wMs``: ``L`` the
    interaction matrix at the desired pose through the model, ``s_meas(x*)`` the true rig's
    noise-free lines there read through the model, ``s*`` the model's prediction. Valid for a
    calibration error small enough that the law's fixed point stays in the linear region."""
    parts = model_run(scenario, model)
    features = parts.sensor.features(parts.wMsd, parts.points_w)
    measured = parts.sensor.observe(parts.wMsd[None], parts.points_w, features)
    step = parts.scheme.step(measured, parts.scheme.fixed)
    if step.task is None:
        raise RigModelError(f"{scenario.name}: the scheme {parts.scheme.name!r} exposes no task Jacobian")
    L = np.asarray(step.task.jacobian)[0]
    e = np.asarray(step.error)[0]
    dx = -np.linalg.lstsq(L, e, rcond=None)[0]  # the rig twist (rig frame) that cancels e, per second
    return np.asarray(matrix_to_pose(exp_se3(dx)), dtype=float)


def pose_error(wMsd: ArrayLike, wMs: ArrayLike) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``wMsd⁻¹ wMs`` for two ``(4, 4)`` poses."""
    d = compose(inverse(np.asarray(wMsd, dtype=float)), np.asarray(wMs, dtype=float))
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(rotation_angle(d[:3, :3])))


def pose_error_sensitivity(scenario: Scenario, rig: CameraRig | None = None, step: float = 1e-6) -> Array:
    """``S (6, 6K)``: the first-order final pose error (:func:`first_order_pose_error`, ``[t (m),
    θu (rad)]``) per unit error of each camera's pose, by central differences of ``step``:
    column ``6k + j`` for the model ``rMc_k · exp(step · e_j)`` (``j < 3``: the camera's
    centre moved in its own frame, metres; ``j ≥ 3``: its rotation, radians). ``rig``: the rig
    about which to linearise (default the scenario's). The final error is linear in the
    calibration errors to first order, so ``S`` bounds it (:func:`first_order_bound`)."""
    base = scenario_rig(scenario) if rig is None else rig
    K = len(base.cameras)
    S = np.empty((6, 6 * K))
    for col in range(6 * K):
        d = np.zeros((K, 6))
        d[col // 6, col % 6] = step
        plus = CameraRig(base.cameras, compose(base.rMc, exp_se3(d)))
        minus = CameraRig(base.cameras, compose(base.rMc, exp_se3(-d)))
        S[:, col] = (first_order_pose_error(scenario, plus) - first_order_pose_error(scenario, minus)) / (
            2 * step
        )
    return S


def first_order_bound(
    S: ArrayLike, position_error_m: ArrayLike, rotation_error_rad: ArrayLike
) -> tuple[float, float]:
    """Bounds on the final translation (m) and rotation (rad) errors of a run through a model
    whose camera ``k`` is off by ``position_error_m[k]`` (centre) and ``rotation_error_rad[k]``,
    from the sensitivity ``S (6, 6K)`` (:func:`pose_error_sensitivity`):
    ``Σ_k ‖S_tp,k‖ δp_k + ‖S_tθ,k‖ δθ_k`` and the same for the rotation rows (‖·‖ the spectral
    norm of each 3 × 3 block) — first order, whatever the directions of the errors."""
    S = np.asarray(S, dtype=float)
    p = np.asarray(position_error_m, dtype=float)
    r = np.asarray(rotation_error_rad, dtype=float)
    K = S.shape[1] // 6
    if p.shape != (K,) or r.shape != (K,):
        raise ValueError(f"position_error_m, rotation_error_rad: expected {K} values each")
    bounds = []
    for rows in (slice(0, 3), slice(3, 6)):
        total = 0.0
        for k in range(K):
            total += np.linalg.norm(S[rows, 6 * k : 6 * k + 3], 2) * p[k]
            total += np.linalg.norm(S[rows, 6 * k + 3 : 6 * k + 6], 2) * r[k]
        bounds.append(float(total))
    return bounds[0], bounds[1]
