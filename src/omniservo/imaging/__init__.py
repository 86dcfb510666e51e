"""Images: planar textured targets, rendering through any camera model, detection and tracking.

- :mod:`~omniservo.imaging.targets`: :class:`PlanarTarget` (texture, pose, known feature points)
  and its constructors :func:`checkerboard`, :func:`aruco_grid`, :func:`image_target`
  (:func:`~omniservo.imaging.charuco.charuco_board` in :mod:`~omniservo.imaging.charuco`, with its
  detector);
- :mod:`~omniservo.imaging.render`: :func:`render` / :class:`Renderer`, ray casting through the
  camera's lifted rays (pixel centres at integer coordinates, as OpenCV and ``project``);
- :mod:`~omniservo.imaging.views`: rectified views (virtual pinhole cameras resampled from the
  raw image) in which non-pinhole cameras are searched;
- :mod:`~omniservo.imaging.refine`: sub-pixel refinement of marker corners on the sphere and of
  checkerboard corners;
- :mod:`~omniservo.imaging.detect`: :func:`detect` (markers, checkerboards), returning
  :class:`Detection`;
- :mod:`~omniservo.imaging.track`: :class:`Tracker` (KLT frame to frame, refinement, outlier
  test, re-detection), returning :class:`Measurement`;
- :mod:`~omniservo.imaging.replay`: :func:`~omniservo.imaging.replay.replay`, the servo run
  over a recorded video (``omniservo track``).
"""

from omniservo.imaging.detect import Detection, TrackError, detect
from omniservo.imaging.render import Renderer, RenderError, render, render_rig
from omniservo.imaging.targets import (
    PlanarTarget,
    TargetError,
    aruco_grid,
    checkerboard,
    image_target,
    plane_pose,
)
from omniservo.imaging.track import Measurement, Tracker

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
