"""Target poses ``cMo`` from the views of a calibration target, through any central camera.

Per view the target's feature points are detected (:func:`omniservo.imaging.detect.detect`:
checkerboards, ArUco/AprilTag grids), the pixels are lifted to unit viewing rays by the camera
model (``camera.lift_measured``) and ``cMo`` is estimated from the rays
(:func:`omniservo.estimation.pose_from_rays.pose_from_rays`: homography on the sphere for the
planar target, then Levenberg–Marquardt on the angular residuals), so a fisheye beyond 90° or
a catadioptric camera is handled like a pinhole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.calibration.hand_eye import HandEyeError
from omniservo.cameras.unified import UnifiedCamera
from omniservo.estimation.pose_from_rays import pose_from_rays
from omniservo.imaging.targets import PlanarTarget

Array = NDArray[np.float64]

MIN_VIEW_POINTS = 6
"""The fewest detected points a view's pose is estimated from."""


@dataclass(frozen=True)
class TargetViews:
    """Target poses of ``N`` views of a target with ``K`` feature points.

    ``cMo (N, 4, 4)``: target pose in the camera (metres; the identity where ``ok`` is false);
    ``pixels (N, K, 2)``: the measured pixels (NaN where unseen); ``rays (N, K, 3)``: their unit
    rays in the camera frame (NaN where unseen or not liftable); ``ok (N,)``: views with a pose;
    ``messages (N,)``: one sentence per view (what was detected, or why there is no pose);
    ``residual_deg (N,)``: RMS angle of the pose fit per view.
    """

    cMo: Array
    pixels: Array
    rays: Array
    ok: NDArray[np.bool_]
    messages: tuple[str, ...]
    residual_deg: Array


def poses_from_pixels(
    camera: UnifiedCamera, points: ArrayLike, pixels: ArrayLike, notes: Sequence[str] | None = None
) -> TargetViews:
    """Lift measured ``pixels (N, K, 2)`` (NaN where unseen) of the target ``points (K, 3)``
    (frame o, metres) with ``camera`` and estimate each view's ``cMo`` from the rays.

    ``notes (N,)``: the detection sentence of each view, kept in the messages."""
    uv = np.asarray(pixels, dtype=float)
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.isfinite(P).all():
        raise HandEyeError(f"points: expected finite target points (K, 3), got shape {P.shape}")
    if uv.ndim != 3 or uv.shape[1:] != (P.shape[0], 2):
        raise HandEyeError(
            f"pixels: expected (N, {P.shape[0]}, 2) pixels of the target's points, got shape {uv.shape}"
        )
    seen = np.isfinite(uv).all(-1)
    _, rays, liftable = camera.lift_measured(np.where(seen[..., None], uv, 0.0))
    usable = seen & liftable
    rays = np.where(usable[..., None], rays, np.nan)
    est = pose_from_rays(np.where(usable[..., None], rays, 0.0), P, usable)
    ok = (est.status == 0) & (usable.sum(1) >= MIN_VIEW_POINTS)
    messages = []
    for b in range(uv.shape[0]):
        head = f"{notes[b]}; " if notes is not None else ""
        if usable[b].sum() < MIN_VIEW_POINTS:
            messages.append(f"{head}no pose: fewer than {MIN_VIEW_POINTS} usable points")
        elif not ok[b]:
            messages.append(f"{head}no pose: {est.message(b)}")
        else:
            messages.append(f"{head}pose fitted to {np.degrees(est.residual[b]):.3g}° RMS")
    cMo = np.where(ok[:, None, None], est.cMo, np.eye(4))
    return TargetViews(cMo, np.where(usable[..., None], uv, np.nan), rays, ok, tuple(messages),
                       np.degrees(est.residual))  # fmt: skip


def detect_views(images: Sequence[ArrayLike], camera: UnifiedCamera, target: PlanarTarget) -> TargetViews:
    """Detect ``target`` in each of ``images`` (raw images of ``camera``, ``(height, width)``
    uint8 or colour) and estimate the target poses (:func:`poses_from_pixels`)."""
    from omniservo.imaging.detect import detect

    pixels = np.full((len(images), target.n_points, 2), np.nan)
    notes = []
    for b, image in enumerate(images):
        det = detect(image, camera, target, min_points=MIN_VIEW_POINTS)
        pixels[b] = det.pixels
        notes.append(det.message)
    return poses_from_pixels(camera, target.corners_o, pixels, notes)
