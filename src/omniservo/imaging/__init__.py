"""Images: planar textured targets, rendering through any camera model, detection and tracking.

- :mod:`~omniservo.imaging.targets`: :class:`PlanarTarget` (texture, pose, known feature points)
  and its constructors :func:`checkerboard`, :func:`aruco_grid`, :func:`image_target`;
- :mod:`~omniservo.imaging.render`: :func:`render` / :class:`Renderer`, ray casting through the
  camera's lifted rays (pixel centres at integer coordinates, as OpenCV and ``project``);
- :mod:`~omniservo.imaging.track`: :func:`detect` (markers, checkerboards; rectified views for
  non-pinhole cameras; sub-pixel refinement on the sphere) and :class:`Tracker` (KLT frame to
  frame, refinement, outlier test, re-detection), returning :class:`Measurement`.
"""

from omniservo.imaging.render import Renderer, RenderError, render, render_rig
from omniservo.imaging.targets import (
    PlanarTarget,
    TargetError,
    aruco_grid,
    checkerboard,
    image_target,
    plane_pose,
)
from omniservo.imaging.track import Detection, Measurement, Tracker, TrackError, detect

__all__ = [
    "Detection",
    "Measurement",
    "PlanarTarget",
    "RenderError",
    "Renderer",
    "TargetError",
    "TrackError",
    "Tracker",
    "aruco_grid",
    "checkerboard",
    "detect",
    "image_target",
    "plane_pose",
    "render",
    "render_rig",
]
