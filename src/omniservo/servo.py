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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError, ScenarioError
from omniservo.geometry import twist_transform
from omniservo.observation import Observation, camera_points
from omniservo.scenarios.build import build_camera, build_pattern, build_scheme, desired_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import Scenario

Array = NDArray[np.float64]
State = Literal["running", "converged", "features_lost", "degenerate"]


@dataclass(frozen=True)
class ServoOutput:
    """One step: ``twist (6,)`` camera twist ``[v, ω]`` (m/s, rad/s, camera frame; zero unless
    ``state == "running"``), ``twist_ee (6,)`` the same motion as an end-effector twist
    (end-effector frame; None without ``eMc``), ``error_norm`` ‖e‖, ``state``, a one-line
    ``message``, and the measured ``pixels (K, 2)`` with their mask ``visible (K,)``."""

    twist: Array
    twist_ee: Array | None
    error_norm: float
    state: State
    message: str
    pixels: Array
    visible: NDArray[np.bool_]


class Servo:
    """A scenario's scheme driven by measurements, one step per frame (module docstring).

    ``eMc (4, 4)``: the camera's pose in the end-effector frame (hand-eye calibration); with
    it, :attr:`ServoOutput.twist_ee` is ``eVc · twist``.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        reference_pixels: ArrayLike | None = None,
        reference_image: ArrayLike | None = None,
        eMc: ArrayLike | None = None,
        tracker_options: dict[str, object] | None = None,
    ) -> None:
        camera = build_camera(scenario.camera)
        if not isinstance(camera, UnifiedCamera):
            raise ScenarioError(
                f"{scenario.name}: Servo drives a single central camera, not a {scenario.camera.model}"
            )
        self.scenario, self.camera = scenario, camera
        self.scheme = build_scheme(scenario, camera)
        self.points_w = scenario.target.array()
        K = self.points_w.shape[0]
        wMcd = desired_matrix(scenario)
        self.rho = np.linalg.norm(camera_points(wMcd[None], self.points_w)[0], axis=-1)
        self.target = build_pattern(scenario.target.pattern) if scenario.target.pattern is not None else None
        self.tracker = None
        if self.target is not None and camera.width is not None and camera.height is not None:
            from omniservo.imaging.track import Tracker

            self.tracker = Tracker(camera, self.target, **(tracker_options or {}))  # type: ignore[arg-type]
        if reference_pixels is not None:
            ref = np.asarray(reference_pixels, dtype=float).reshape(K, 2)
        elif reference_image is not None:
            ref = self._detect_reference(reference_image)
        else:
            ref = camera.project(camera_points(wMcd[None], self.points_w))[0]
        if not np.isfinite(ref).all():
            missing = np.flatnonzero(~np.isfinite(ref).all(-1)).tolist()
            raise OmniservoError(f"reference: target points {missing} have no reference pixel")
        self.reference_pixels = ref
        self.reference = self.scheme.reference(self._observation(ref, np.ones(K, dtype=bool)))
        self.eVc = None if eMc is None else twist_transform(np.asarray(eMc, dtype=float))

    @classmethod
    def from_scenario(cls, scenario: Scenario | str, **kw: object) -> Servo:
        """A servo from a :class:`Scenario` or a built-in name / TOML path (keywords as ``Servo``)."""
        sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
        return cls(sc, **kw)  # type: ignore[arg-type]

    def _detect_reference(self, image: ArrayLike) -> Array:
        if self.target is None:
            raise ScenarioError(f"{self.scenario.name}: a reference image needs a [target] pattern to detect")
        from omniservo.imaging.loop import detect_reference
        from omniservo.imaging.track import as_gray

        det = detect_reference(self.camera, self.target, as_gray(image, self.camera))
        if not det.found.all():
            raise OmniservoError(
                f"reference image: points {np.flatnonzero(~det.found).tolist()} not found ({det.message})"
            )
        return det.pixels

    def _observation(self, pixels: Array, visible: NDArray[np.bool_]) -> Observation:
        from omniservo.imaging.loop import observation_from_pixels

        return observation_from_pixels(self.camera, pixels, visible, self.rho)

    def step(self, measurement: ArrayLike) -> ServoOutput:
        """One step from an image ``(H, W)`` or ``(H, W, 3)`` uint8 (measured by the tracker)
        or from pixels ``(K, 2)`` (NaN where a point is not seen)."""
        data = np.asarray(measurement)
        K = self.points_w.shape[0]
        message = ""
        if data.shape == (K, 2) and data.dtype.kind == "f":
            pixels = data.astype(float)
            visible = np.isfinite(pixels).all(-1) & self.camera.liftable(np.nan_to_num(pixels, nan=-1e9))
        else:
            if self.tracker is None:
                raise OmniservoError(
                    f"step: expected pixels of shape ({K}, 2), or an image with a [target] pattern to track"
                )
            meas = self.tracker.update(data)
            pixels, visible, message = meas.pixels, meas.visible, meas.message
        zero = np.zeros(6)
        obs = self._observation(pixels, visible)
        if not visible.all():
            text = f"target points {np.flatnonzero(~visible).tolist()} not measured" + (
                f" ({message})" if message else ""
            )
            return self._out(zero, float("nan"), "features_lost", text, pixels, visible)
        step = self.scheme.step(obs, self.reference)
        e = float(np.linalg.norm(step.error[0]))
        if step.degenerate[0]:
            why = step.why if isinstance(step.why, str) else step.why[0]
            return self._out(zero, e, "degenerate", why, pixels, visible)
        if not np.isfinite(step.twist[0]).all() or not np.isfinite(e):
            return self._out(zero, e, "degenerate", "the twist is not finite", pixels, visible)
        if e < self.scenario.simulation.stop_error:
            return self._out(zero, e, "converged", f"‖e‖ = {e:.3g} < stop_error", pixels, visible)
        return self._out(step.twist[0], e, "running", message, pixels, visible)

    def _out(
        self, twist: Array, e: float, state: State, message: str, pixels: Array, visible: NDArray[np.bool_]
    ) -> ServoOutput:
        ee = None if self.eVc is None else self.eVc @ twist
        return ServoOutput(twist, ee, e, state, message, pixels, visible)

    def reset(self) -> None:
        """Forget the tracks (e.g. after the target was out of view): the next image is detected afresh."""
        if self.tracker is not None:
            self.tracker.reset()
