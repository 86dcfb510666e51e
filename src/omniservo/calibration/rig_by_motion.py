"""Calibrating a rig of cameras that share no view, by robot motion: one hand-eye calibration
per camera against the flange, the results written as a scenario's rig.

Comport et al. 2011 (Sec. IV-B) could not calibrate their non-overlapping stereo rig
extrinsically — no point is seen by both cameras — so each camera was calibrated against the
robot: the robot made planned motions, each camera measured its own target after every motion,
and a hand-eye calibration (Tsai and Lenz 1989, their ref. [22]) gave each camera's pose on the
gripper. Here camera ``k`` gives, per view ``i``, the flange pose ``bMe_i`` and its target's pose
``cMo_ki``; :func:`~omniservo.calibration.hand_eye.calibrate_hand_eye` (eye-in-hand, ``AX = XB``
then a refinement on the angular ray residuals) gives ``eMc_k``.

**The rig frame is the flange frame** ``e``. Each camera's pose is then exactly what its own
calibration estimates, ``rMc_k = eMc_k``, independent of the other cameras' errors; the rig
frame is the frame the robot is commanded in (a rig scenario on an arm mounts it with the
identity), and a desired rig pose is a desired flange pose, which the robot's kinematics know.
Camera 0's frame as the rig frame would make camera 0 exact by definition and give camera 1
the composition ``eMc₀⁻¹ eMc₁`` of both calibrations' errors, and a servo task in that frame
would still need ``eMc₀`` to reach the robot.

The rig is written as the ``[camera]`` table of a scenario (``model = "rig"``, one
``[[camera.cameras]]`` per camera: its intrinsics as the camera file gave them, ``t`` (m) and
``thetau`` (rad) in the rig frame), which a scenario file takes as it is.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import tomli_w
from numpy.typing import ArrayLike, NDArray
from pydantic import ValidationError

from omniservo.atomic import atomic_write_text
from omniservo.calibration.hand_eye import DEFAULT_METHOD, HandEyeError, HandEyeResult, calibrate_hand_eye
from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.geometry import compose, inverse, matrix_to_pose, rotation_angle
from omniservo.imaging.camera_file import camera_table
from omniservo.scenarios.build import build_camera
from omniservo.scenarios.camera_schema import RigCameraCfg

Array = NDArray[np.float64]


class RigCalibrationError(OmniservoError, ValueError):
    """A rig cannot be calibrated or its file read or written (the message names the camera or
    the file)."""


@dataclass(frozen=True)
class CameraViews:
    """What one camera of the rig measured: ``camera`` its intrinsics; per view ``i`` of ``N``,
    the flange pose ``bMe (N, 4, 4)`` (robot base → flange, metres) and its target's pose in the
    camera ``cMo (N, 4, 4)``; optionally the measured unit rays ``rays (N, K, 3)`` (camera frame,
    NaN where a point was not seen) of the target's ``points (K, 3)`` (target frame, metres),
    for the refinement on angular residuals; ``name`` for messages and the file's comments."""

    camera: UnifiedCamera
    bMe: Array
    cMo: Array
    rays: Array | None = None
    points: Array | None = None
    name: str = ""


@dataclass(frozen=True)
class RigCalibration:
    """The calibrated rig: ``rig`` with the camera poses ``rMc_k = eMc_k`` in the flange frame
    (metres), ``results`` the hand-eye result of each camera (per-view residuals, ``AX = XB``
    consistency, warnings), ``names`` the cameras' names."""

    rig: CameraRig
    results: tuple[HandEyeResult, ...]
    names: tuple[str, ...]

    def summary(self, k: int) -> str:
        """One line on camera ``k``'s calibration: views, RMS residuals, ``AX = XB`` consistency."""
        r = self.results[k]
        rms_deg = _nan_rms(r.view_rms_deg)
        rms_px = _nan_rms(r.view_rms_px)
        line = f"camera {k} ({self.names[k]}): {r.view_rotation_deg.size} views, method {r.method}"
        if math.isfinite(rms_deg):
            line += f", RMS ray residual {rms_deg:.3g}°"
        if math.isfinite(rms_px):
            line += f" ({rms_px:.3g} px)"
        if r.pair_rotation_deg.size:
            line += (
                f", AX = XB median {float(np.median(r.pair_rotation_deg)):.3g}° / "
                f"{1e3 * float(np.median(r.pair_translation_m)):.3g} mm"
            )
        return line


def _nan_rms(values: Array) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if v.size else math.nan


def calibrate_rig(views: Sequence[CameraViews], *, method: str = DEFAULT_METHOD) -> RigCalibration:
    """Calibrate every camera of a rig against the flange from its own views (module docstring):
    ``rMc_k = eMc_k`` by :func:`~omniservo.calibration.hand_eye.calibrate_hand_eye` (eye-in-hand,
    OpenCV's ``method`` then, when rays are given, the refinement on the angular residuals).
    Each camera has its own views and target; the cameras may have been moved through different
    flange poses. Raises :class:`RigCalibrationError` naming the camera whose views cannot give a
    pose."""
    if len(views) == 0:
        raise RigCalibrationError("cameras: a rig needs at least one camera's views")
    names = tuple(v.name or str(k) for k, v in enumerate(views))
    results = []
    for k, v in enumerate(views):
        if not isinstance(v, CameraViews):
            raise RigCalibrationError(f"camera {k}: expected CameraViews, got {type(v).__name__}")
        try:
            results.append(
                calibrate_hand_eye(
                    v.bMe,
                    v.cMo,
                    mode="eye_in_hand",
                    method=method,
                    rays=v.rays,
                    points=v.points,
                    camera=v.camera,
                )
            )
        except HandEyeError as exc:
            raise RigCalibrationError(f"camera {k} ({names[k]}): {exc}") from None
    rMc = np.stack([r.X for r in results])
    try:
        rig = CameraRig(tuple(v.camera for v in views), rMc)
    except ValueError as exc:
        raise RigCalibrationError(f"rig: {exc}") from None
    return RigCalibration(rig, tuple(results), names)


def camera_errors(estimated: CameraRig, true_rMc: ArrayLike) -> tuple[Array, Array]:
    """Per camera, the error of an estimated rig against the true poses ``true_rMc (K, 4, 4)``:
    the distance between the estimated and true camera centres (metres) and the angle of
    ``rR̂cᵀ rRc`` (degrees), both ``(K,)``."""
    T = np.asarray(true_rMc, dtype=float)
    if T.shape != estimated.rMc.shape:
        raise ValueError(f"true_rMc: expected shape {estimated.rMc.shape}, got {T.shape}")
    D = compose(inverse(estimated.rMc), T)
    return (
        np.linalg.norm(estimated.rMc[:, :3, 3] - T[:, :3, 3], axis=-1),
        np.degrees(rotation_angle(D[:, :3, :3])),
    )


# ----------------------------------------------------------------------------- the rig file
def rig_table(rig: CameraRig) -> dict[str, Any]:
    """The ``[camera]`` table of a scenario for ``rig``: ``model = "rig"`` and per camera its
    :func:`~omniservo.imaging.camera_file.camera_table` with its pose in the rig frame, ``t``
    (m) and ``thetau`` (rad, ``‖θu‖ ≤ π``), at full float precision."""
    cameras = []
    for camera, pose in zip(rig.cameras, matrix_to_pose(rig.rMc), strict=True):
        table = camera_table(camera)
        table["t"] = [float(x) for x in pose[:3]]
        table["thetau"] = [float(x) for x in pose[3:]]
        cameras.append(table)
    return {"model": "rig", "cameras": cameras}


def rig_toml(rig: CameraRig, comments: Sequence[str] = ()) -> str:
    """The TOML text of :func:`rig_table` as ``[camera]`` and ``[[camera.cameras]]`` tables,
    after ``# comment`` lines (one line each)."""
    head = "".join("# " + " ".join(str(line).split()) + "\n" for line in comments)
    return head + tomli_w.dumps({"camera": rig_table(rig)})


def calibration_comments(calibration: RigCalibration) -> list[str]:
    """The comment lines of a written rig: the frame, then one line per camera."""
    lines = [
        "Rig calibrated by robot motion (one eye-in-hand calibration per camera).",
        "Rig frame: the robot's flange; each camera's t (m) and thetau (rad) is its eMc.",
    ]
    return lines + [calibration.summary(k) for k in range(len(calibration.names))]


def write_rig_toml(path: str | Path, calibration: RigCalibration) -> Path:
    """Write the calibrated rig's ``[camera]`` table to ``path`` atomically; returns the path."""
    path = Path(path)
    try:
        atomic_write_text(path, rig_toml(calibration.rig, calibration_comments(calibration)))
    except OSError as exc:
        raise RigCalibrationError(f"{path}: cannot write the file ({exc.strerror or exc})") from None
    return path


def read_rig_toml(path: str | Path) -> CameraRig:
    """The rig of a file holding a ``[camera]`` table with ``model = "rig"`` (as
    :func:`write_rig_toml` writes, or a scenario file), validated as a scenario's camera."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise RigCalibrationError(f"{path}: cannot read the file ({exc.__class__.__name__})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RigCalibrationError(f"{path}: not valid TOML ({exc})") from None
    table = data.get("camera")
    if not isinstance(table, dict) or table.get("model") != "rig":
        raise RigCalibrationError(f'{path}: camera: expected a [camera] table with model = "rig"')
    try:
        cfg = RigCameraCfg.model_validate(table)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = list(err["loc"])
        # a camera's model is the union's tag: "cameras.0.unified.t" names the key "cameras.0.t"
        parts = [
            p for i, p in enumerate(loc) if not (i > 0 and isinstance(loc[i - 1], int) and isinstance(p, str))
        ]
        key = ".".join(str(p) for p in parts)
        raise RigCalibrationError(f"{path}: camera.{key}: {err['msg']}") from None
    try:
        return cast(CameraRig, build_camera(cfg))  # a rig table builds a rig
    except ValueError as exc:
        raise RigCalibrationError(f"{path}: camera.{exc}") from None
