"""The step API for a real robot: one image (or one set of pixels) in, one twist out.

``Servo`` binds a scenario's camera and scheme to a reference and keeps the one piece of
state a real loop has, the tracker of the target across frames::

    servo = Servo.from_scenario("benhimane-parabolic-images", reference_image=ref)
    for frame in camera_frames():
        out = servo.step(frame)          # or servo.step(pixels (K, 2), NaN where unseen)
        robot.send(out.twist_ee)         # end-effector twist, when eMc was given
        if out.state != "running":
            break

Depth: a real loop does not know the current ranges, so the interaction matrices use the
ranges of the target at the *desired* pose, computed from the scenario's geometry (schemes
without depth, such as the homography, ignore them). The reference is, in order of
preference: ``reference_pixels``, the points measured in ``reference_image``, or the
scenario's target projected at its desired pose.

A rig scenario (``[camera] model = "rig"``) takes a dict of one measurement per camera,
``servo.step({0: pixels_0, 1: image_1})``, and returns the rig's twist (:mod:`omniservo.servo_rig`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError, ScenarioError
from omniservo.geometry import camera_points, is_rigid, twist_transform
from omniservo.observation import FeatureSet, Observation
from omniservo.scenarios.build import (
    build_camera,
    build_pattern,
    build_scheme,
    build_single_camera,
    desired_matrix,
    target_points,
)
from omniservo.scenarios.camera_schema import GeneralisedCameraCfg, RigCameraCfg
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import Scenario
from omniservo.schemes import Step
from omniservo.servo_rig import (
    RigMeasurements,
    capped,
    looks_like_image,
    scenario_tracker,
    usable_pixels,
)
from omniservo.sim.stop import classify, stop_message
from omniservo.status import StopReason

if TYPE_CHECKING:
    from omniservo.imaging.track import Tracker

Array = NDArray[np.float64]
State = Literal["running", "converged", "features_lost", "degenerate", "diverged", "joint_limit"]
_STATES: dict[StopReason, State] = {
    StopReason.FEATURES_LOST: "features_lost",
    StopReason.DEGENERATE: "degenerate",
    StopReason.NON_FINITE: "diverged",
    StopReason.DIVERGED: "diverged",
    StopReason.CONVERGED: "converged",
    StopReason.JOINT_LIMIT: "joint_limit",
}


@dataclass(frozen=True)
class ServoOutput:
    """One step: ``twist (6,)`` sensor twist ``[v, ω]`` (m/s, rad/s; in the camera frame, or for
    a rig in the rig frame; zero unless ``state == "running"``), ``twist_ee (6,)`` the same
    motion as an end-effector twist (end-effector frame; None without ``eMc``), ``error_norm``
    ‖e‖ (NaN when features are lost: the error is not defined), ``state``, a one-line
    ``message``, and the measured ``pixels (K, 2)`` with their mask ``visible (K,)`` — for a
    rig, its ``F`` features ``(F, 2)``, camera-major (:attr:`Servo.features` names them). With
    a robot (``Servo(..., robot=True)``) ``joint_velocities (m,)`` (rad/s or m/s; zero unless
    running) are the command to send."""

    twist: Array
    twist_ee: Array | None
    error_norm: float
    state: State
    message: str
    pixels: Array
    visible: NDArray[np.bool_]
    joint_velocities: Array | None = None


class Servo:
    """A scenario's scheme driven by measurements, one step per frame (module docstring).

    The reference (the desired features) is ``reference_pixels (K, 2)`` when given, else the
    points measured in ``reference_image``, else — the default — the scenario's target
    projected by its camera at the scenario's desired pose (``[desired]``).

    ``eMc (4, 4)``: the camera's pose in the end-effector frame (hand-eye calibration); with
    it, :attr:`ServoOutput.twist_ee` is ``eVc · twist``. ``tracker_options`` override the
    tracker's settings (:class:`omniservo.imaging.track.Tracker`; ``redetect_every`` defaults
    to the scenario's ``[imaging]`` value). ``robot=True`` drives the scenario's ``[robot]`` in
    joint space: :meth:`step` then takes the measured joints ``q`` and returns the joint
    velocities of the robot plant (:mod:`omniservo.robots.plant`: its laws, secondary tasks and
    joint-limit policy over one period ``[simulation] dt``).

    A rig scenario takes, wherever a single camera takes pixels or an image, a dict with one
    entry per camera of the rig, keyed by ``0 … C−1`` or the cameras' names: pixels
    ``(K_k, 2)`` of the target points camera ``k`` measures at the desired pose (in the order
    of their indices, or ``(N, 2)`` for every target point) or its image (each camera with a
    size tracks its own). The twist is the rig's (rig frame), ``eMc`` the rig's pose in the
    end-effector frame, :attr:`features` the rig's (point, camera) pairs and
    :attr:`reference_pixels` a dict of the same form (:mod:`omniservo.servo_rig`).
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        reference_pixels: ArrayLike | Mapping[object, ArrayLike] | None = None,
        reference_image: ArrayLike | Mapping[object, ArrayLike] | None = None,
        eMc: ArrayLike | None = None,
        tracker_options: dict[str, object] | None = None,
        robot: bool = False,
    ) -> None:
        if not isinstance(scenario, Scenario):
            raise OmniservoError(
                f"scenario: expected a Scenario (or Servo.from_scenario with a built-in name or a TOML "
                f"path), got {type(scenario).__name__}"
            )
        if isinstance(scenario.camera, GeneralisedCameraCfg):
            raise ScenarioError(
                f"{scenario.name}: Servo drives cameras that form images (one central camera or a rig), "
                "not a generalised camera: it measures lines, not pixels"
            )
        if reference_pixels is not None and reference_image is not None:
            raise OmniservoError("reference: give reference_pixels or reference_image, not both")
        self.scenario = scenario
        self._rig: RigMeasurements | None = None
        # a UnifiedCamera, or a CameraRig for a rig (Any: the single-camera consumers, such as
        # imaging.replay's FrameServo, name the UnifiedCamera the track command's servo has)
        self.camera: Any
        self._central: UnifiedCamera | None = None
        is_rig = isinstance(scenario.camera, RigCameraCfg)
        if is_rig:
            self.camera = build_camera(scenario.camera)
        else:
            try:
                self.camera = self._central = build_single_camera(scenario.camera, "Servo")
            except ValueError as exc:
                raise ScenarioError(f"{scenario.name}: {exc}") from None
        self.scheme = build_scheme(scenario, self.camera)
        if scenario.control.smooth_start > 0 and not robot:  # a robot smooths its joint command
            from omniservo.smoothing import SmoothStart

            self.scheme = SmoothStart(self.scheme, scenario.control.smooth_start, scenario.simulation.dt)
        self.points_w = target_points(scenario.target)
        wMcd = desired_matrix(scenario)
        self.target = build_pattern(scenario.target.pattern) if scenario.target.pattern is not None else None
        self.tracker: Tracker | None = None
        self.reference_pixels: Any  # (K, 2) pixels, or a rig's {camera: (K_k, 2)}
        if is_rig:
            self._rig = RigMeasurements(scenario, self.camera, self.points_w, wMcd, tracker_options)
            self.rho = self._rig.rho
            ref_obs, self.reference_pixels = self._rig.reference(reference_pixels, reference_image)
        else:
            ref_obs = self._central_reference(wMcd, reference_pixels, reference_image, tracker_options)
        self.reference = self.scheme.reference(ref_obs)
        self.eVc = None if eMc is None else twist_transform(_rigid("eMc", eMc))
        self.plant = None
        if robot:
            if scenario.robot is None:
                raise ScenarioError(f"{scenario.name}: robot=True needs a [robot] table in the scenario")
            from omniservo.robots.run import prepare

            _, self.plant, _ = prepare(scenario)
        self._e0 = np.full(1, np.nan)
        self._first = True
        self._k = 0  # steps since the start (or the last reset)
        # point IBVS from pixels: one compiled step (sim.fused.points), the scheme's own otherwise
        self._fused = None
        if self.plant is None and self._rig is None and scenario.control.smooth_start == 0:
            from omniservo.scenarios.build import build_settings
            from omniservo.sim.fused import bind_fused
            from omniservo.sim.plant import FreeFlyer

            self._fused = bind_fused(
                self.camera, self.scheme, FreeFlyer(), self.reference, self.points_w, None,
                build_settings(scenario),
            )  # fmt: skip

    @property
    def features(self) -> FeatureSet:
        """The features, in the order of :attr:`ServoOutput.pixels`: for a rig the (point,
        camera) pairs it measures at the desired pose, camera-major; for one camera its target
        points."""
        if self._rig is not None:
            return self._rig.features
        return FeatureSet.points(self.points_w.shape[0])

    def _central_camera(self) -> UnifiedCamera:
        assert self._central is not None, "a rig servo has no single camera"
        return self._central

    def _central_reference(
        self,
        wMcd: Array,
        reference_pixels: object,
        reference_image: object,
        tracker_options: dict[str, object] | None,
    ) -> Observation:
        """The reference observation of a single camera (and its tracker)."""
        camera = self._central_camera()
        K = self.points_w.shape[0]
        self.rho = np.linalg.norm(camera_points(wMcd[None], self.points_w)[0], axis=-1)
        if self.target is not None and camera.width is not None and camera.height is not None:
            self.tracker = scenario_tracker(self.scenario, camera, self.target, tracker_options)
        elif tracker_options:
            raise OmniservoError(
                "tracker_options: this scenario has no tracker (it needs a [target] pattern and the "
                "camera's width and height)"
            )
        if reference_pixels is not None:
            ref = self._pixels(reference_pixels, "reference_pixels")
        elif reference_image is not None:
            ref = self._detect_reference(reference_image)
        else:
            ref = camera.project(camera_points(wMcd[None], self.points_w))[0]
        usable = self._usable(ref)
        if not usable.all():
            raise OmniservoError(
                f"reference: target points {capped(~usable)} have no reference pixel "
                "the camera can lift (missing, or outside the image or the valid region)"
            )
        self.reference_pixels = ref
        return self._observation(ref, np.ones(K, dtype=bool))

    @classmethod
    def from_scenario(cls, scenario: Scenario | str | Path, **kw: object) -> Servo:
        """A servo from a :class:`Scenario` or a built-in name / TOML path (keywords as ``Servo``)."""
        if not isinstance(scenario, (Scenario, str, Path)):
            raise OmniservoError(
                "scenario: expected a Scenario, a built-in name or a TOML path, "
                f"got {type(scenario).__name__}"
            )
        sc = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
        return cls(sc, **kw)  # type: ignore[arg-type]

    def _usable(self, pixels: Array) -> NDArray[np.bool_]:
        """Pixels ``(K, 2)`` that are finite, inside the image and liftable by the camera."""
        return usable_pixels(self._central_camera(), pixels)

    def _pixels(self, value: object, name: str) -> Array:
        """``value`` as pixels ``(K, 2)`` float, or a clear error."""
        K = self.points_w.shape[0]
        if isinstance(value, Mapping):
            raise OmniservoError(
                f"{name}: this servo drives one central camera: give pixels ({K}, 2)"
                + (" or an image" if name == "step" else "")
                + ", not a dict of cameras (that is for a rig scenario)"
            )
        try:
            px = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise OmniservoError(f"{name}: expected pixels ({K}, 2) as numbers") from None
        if px.shape != (K, 2):
            raise OmniservoError(f"{name}: expected pixels of shape ({K}, 2), got shape {px.shape}")
        return px

    def _detect_reference(self, image: object) -> Array:
        if isinstance(image, Mapping):
            raise OmniservoError(
                "reference_image: this servo drives one central camera: give its image, not a dict of "
                "cameras (that is for a rig scenario)"
            )
        if self.tracker is None or self.target is None:
            raise ScenarioError(
                f"{self.scenario.name}: a reference image needs a [target] pattern and the camera's "
                "width and height"
            )
        from omniservo.imaging.detect import detect

        det = detect(image, self._central_camera(), self.target)  # type: ignore[arg-type]
        if not det.found.all():
            raise OmniservoError(f"reference image: points {capped(~det.found)} not found ({det.message})")
        return det.pixels

    def _observation(self, pixels: Array, visible: NDArray[np.bool_]) -> Observation:
        if self._rig is not None:
            return self._rig.observation(pixels, visible)
        from omniservo.imaging.loop import observation_from_pixels

        return observation_from_pixels(self._central_camera(), pixels, visible, self.rho)

    def step(
        self, measurement: ArrayLike | Mapping[object, ArrayLike], q: ArrayLike | None = None
    ) -> ServoOutput:
        """One step from an image (``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` BGR or ``(H, W, 4)``
        BGRA, ``uint8``, measured by the tracker) or from pixels ``(K, 2)`` (any numbers; NaN
        where a point is not seen); for a rig, from a dict of one such measurement per camera
        (``{0: pixels (K_0, 2) or image, 1: …}``, see :class:`Servo`).

        With a robot, ``q (n,)`` are the measured joint positions (rad or m), required, within
        the model's joint limits (else an error naming the joint).

        Images of another dtype (e.g. float images in ``[0, 1]`` or ``[0, 255]``) are refused
        rather than rescaled: their range cannot be told from the values of one frame, and a
        wrong guess would darken or saturate the image without a word. Convert them first,
        e.g. ``(np.clip(img, 0, 1) * 255).round().astype(np.uint8)``.
        """
        joints = self._joints(q)
        if self._rig is not None:
            pixels, visible, message = self._rig.measure(measurement, "step")
        else:
            got = self._measure(measurement, fused=joints is None)
            if isinstance(got, ServoOutput):
                return got
            pixels, visible, message = got
        zero = np.zeros(6)
        k = self._k
        self._k += 1
        sim = self.scenario.simulation
        if not visible.all():
            hidden = (
                self._rig.names(visible) if self._rig is not None else f"target points {capped(~visible)}"
            )
            clause = f"{hidden} not measured" + (f" ({message})" if message else "")
            text = stop_message(StopReason.FEATURES_LOST, k, detail=clause)
            return self._out(zero, float("nan"), "features_lost", text, pixels, visible)
        obs = self._observation(pixels, visible)
        trial_aware = getattr(self.scheme, "step_trials", None)
        step = (
            self.scheme.step(obs, self.reference)
            if trial_aware is None
            else trial_aware(obs, self.reference, np.zeros(1, dtype=np.int64), k)
        )
        en, code = classify(
            visible[None], step.degenerate, step.error, step.twist, self._e0, sim.diverge_ratio,
            sim.stop_error, self._first,
        )  # fmt: skip
        self._first = False
        e, reason = float(en[0]), StopReason(int(code[0]))
        if reason is StopReason.RUNNING and joints is not None:
            return self._robot_out(step, joints, e, message, pixels, visible, k)
        if reason is StopReason.RUNNING:
            return self._out(step.twist[0], e, "running", message, pixels, visible)
        detail = step.why if isinstance(step.why, str) else step.why[0]
        text = stop_message(
            reason, k, detail=detail, stop_error=sim.stop_error, diverge_ratio=sim.diverge_ratio
        )
        return self._out(zero, e, _STATES[reason], text, pixels, visible)

    def _measure(
        self, measurement: object, fused: bool
    ) -> tuple[Array, NDArray[np.bool_], str] | ServoOutput:
        """A single camera's pixels ``(K, 2)``, mask ``(K,)`` and note from an image or pixels
        — or, from pixels the compiled step decides (``fused``), the whole step's output."""
        data = np.asarray(measurement) if isinstance(measurement, np.ndarray) else None
        message = ""
        K = self.points_w.shape[0]
        if data is not None and data.size == 0:
            raise OmniservoError(
                f"step: got an empty array of shape {data.shape}; give an image or pixels ({K}, 2)"
            )
        if data is not None and data.shape != (K, 2) and looks_like_image(data, self._central_camera()):
            if data.dtype != np.uint8:
                raise OmniservoError(
                    f"step: an array of shape {data.shape} looks like an image but has dtype {data.dtype}; "
                    "images must be uint8 (0-255): convert it first, or give pixels "
                    f"({K}, 2)"
                )
            if data.ndim == 3 and data.shape[2] not in (1, 3, 4):
                raise OmniservoError(
                    f"step: an image needs 1 (gray), 3 (BGR) or 4 (BGRA) channels, got shape {data.shape}"
                )
            if self.tracker is None:
                raise OmniservoError(
                    "step: tracking images needs a [target] pattern and the camera's width and height; "
                    f"give pixels ({self.points_w.shape[0]}, 2) instead"
                )
            meas = self.tracker.update(data)
            pixels, visible, message = meas.pixels, meas.visible, meas.message
        else:
            pixels = self._pixels(measurement, "step")
            fast = self._fused_step(pixels) if self._fused is not None and fused else None
            if fast is not None:
                return fast
            visible = self._usable(pixels)
        return pixels, visible, message

    def _fused_step(self, pixels: Array) -> ServoOutput | None:
        """:meth:`step` from pixels in one compiled call (the same twist, error and stop as the
        scheme's step), or None where the scheme's own step must decide: a point not usable, or
        a system (an estimate) only the per-operation solver judges."""
        f = self._fused
        assert f is not None
        done, en, code, detail, visible, twist = f.step(pixels, self._e0, self._first)
        if not done:
            return None
        k = self._k
        self._k += 1
        self._first = False
        reason = StopReason(code)
        if reason is StopReason.RUNNING:
            return self._out(twist, en, "running", "", pixels, visible)
        sim = self.scenario.simulation
        text = stop_message(
            reason,
            k,
            detail=f.degenerate_why(detail),
            stop_error=sim.stop_error,
            diverge_ratio=sim.diverge_ratio,
        )
        return self._out(np.zeros(6), en, _STATES[reason], text, pixels, visible)

    def _out(
        self,
        twist: Array,
        e: float,
        state: State,
        message: str,
        pixels: Array,
        visible: NDArray[np.bool_],
        dq: Array | None = None,
    ) -> ServoOutput:
        ee = None if self.eVc is None else self.eVc @ twist
        if dq is None and self.plant is not None:
            dq = np.zeros(self.plant.robot.velocity_dof)
        return ServoOutput(twist, ee, e, state, message, pixels, visible, dq)

    def _joints(self, q: ArrayLike | None) -> Array | None:
        """The measured joints ``(n,)`` of a robot servo (checked), or None without a robot."""
        if self.plant is None:
            if q is not None:
                raise OmniservoError("step: q is for a robot servo (Servo(..., robot=True))")
            return None
        n = self.plant.robot.dof
        try:
            joints = np.asarray(q, dtype=float) if q is not None else None
        except (TypeError, ValueError):
            joints = None
        if joints is None or joints.shape != (n,) or not np.isfinite(joints).all():
            raise OmniservoError(f"step: a robot servo needs the measured joints q, {n} finite numbers")
        from omniservo.robots.scenario import check_within_limits

        check_within_limits(joints[None], self.plant.robot, "step: q")  # e.g. degrees given as radians
        return joints

    def _robot_out(
        self, step: Step, q: Array, e: float, message: str, pixels: Array, visible: NDArray[np.bool_], k: int
    ) -> ServoOutput:
        """The joint velocities of a running step, or a joint-limit stop."""
        plant = self.plant
        assert plant is not None
        dt = self.scenario.simulation.dt
        dq = plant.joint_velocities(q[None], step, np.zeros(1, dtype=np.int64), dt)
        plant.record.tick()  # the time since the start, for a smooth start
        if not np.isfinite(dq).all():
            detail = "the joint-velocity problem has no finite solution (the QP failed)"
            text = stop_message(StopReason.DEGENERATE, k, detail=detail)
            return self._out(np.zeros(6), e, "degenerate", text, pixels, visible)
        if plant.limits == "stop":
            crossed = plant.crossings(plant.robot.integrate(q[None], dq, dt), dq)
            if crossed:
                text = stop_message(StopReason.JOINT_LIMIT, k, detail=crossed[0][1])
                return self._out(np.zeros(6), e, "joint_limit", text, pixels, visible)
        _, J = plant.sensor_jacobian(q[None])
        return self._out(J[0] @ dq[0], e, "running", message, pixels, visible, dq[0])

    def reset(self) -> None:
        """Forget the tracks (e.g. after the target was out of view): the next image is detected
        afresh; the divergence test restarts from the next error."""
        if self.tracker is not None:
            self.tracker.reset()
        if self._rig is not None:
            self._rig.reset()
        if self.plant is not None:
            self.plant.record.reset(1)  # the large projector's initial error, too
        self._first = True
        self._k = 0


def _rigid(name: str, value: ArrayLike) -> Array:
    """``value`` as a 4×4 rigid transform, or a clear error."""
    M = np.asarray(value, dtype=float)
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise OmniservoError(f"{name}: expected a finite 4×4 homogeneous transform, got shape {M.shape}")
    if not is_rigid(M):
        raise OmniservoError(
            f"{name}: not a rigid transform (rotation block not a rotation, or last row not 0 0 0 1)"
        )
    return M
