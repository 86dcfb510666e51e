"""Replaying a recorded video through a servo: the twist it would command at every frame.

:func:`replay` feeds the frames of a video file or of a directory of images (:func:`open_frames`)
to a servo one by one, as a real loop would, and writes in the output folder:

- ``twists.csv``: one row per frame, the columns of :data:`TWIST_COLUMNS`: the frame index,
  its stamp (seconds, exact to the nanosecond: a bag message's ``header.stamp``; empty for
  videos and images), the servo's state (``running``, ``converged``, ``features_lost``, … or
  ``unreadable`` for a frame that cannot be decoded, ``bad_frame`` for one the servo rejects,
  e.g. of another size), the camera twist (m/s, rad/s, camera frame; zero unless running), ‖e‖ (empty where
  undefined), the number of points measured and a one-line message;
- ``track.mp4``: one annotated frame per row (a black frame naming the problem where the
  frame could not be used).

Both are written atomically, and also when the replay is interrupted (they then hold the
frames processed so far). The servo is anything with the few members :class:`FrameServo`
names (:class:`omniservo.servo.Servo` has them), so this module needs nothing above the
imaging layer.
"""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.atomic import atomic_write_text
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.imaging.image_files import read_gray_file
from omniservo.imaging.video import Frame, VideoRecorder, annotate, iter_frames
from omniservo.ros_types import Stamp

Array = NDArray[np.float64]
StampedFrame = tuple[int, NDArray[np.uint8] | None, str, Stamp]
"""A frame with its time (:data:`omniservo.imaging.bags.StampedFrame`)."""
TwistSink = Callable[[int, Stamp, Array], None]
"""Told ``(frame index, stamp, twist (6,))`` of every frame (the twist of its row)."""

TWIST_COLUMNS = (
    "frame",
    "stamp",
    "state",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "error_norm",
    "points_measured",
    "message",
)
"""The header of ``twists.csv``."""

_MEASURED = ("running", "converged")  # the states of a frame in which the target was measured


class ServoStep(Protocol):
    """What :func:`replay` reads of one step's result (:class:`omniservo.servo.ServoOutput`)."""

    @property
    def twist(self) -> Array:
        """Camera twist ``(6,)`` (m/s, rad/s, camera frame)."""

    @property
    def error_norm(self) -> float:
        """‖e‖ (NaN where undefined)."""

    @property
    def state(self) -> str:
        """``running``, ``converged``, ``features_lost``, …"""

    @property
    def message(self) -> str:
        """One line about the step."""

    @property
    def pixels(self) -> Array:
        """Measured pixels ``(K, 2)``, NaN where not seen."""

    @property
    def visible(self) -> NDArray[np.bool_]:
        """Mask ``(K,)`` of the measured points."""


class FrameServo(Protocol):
    """What :func:`replay` needs of a servo (:class:`omniservo.servo.Servo`)."""

    @property
    def camera(self) -> UnifiedCamera:
        """The camera whose frames are replayed (its size sizes the placeholder frames)."""

    @property
    def reference_pixels(self) -> Array:
        """The desired pixels ``(K, 2)``, drawn on every frame."""

    def step(self, measurement: ArrayLike) -> ServoStep:
        """Measure one frame and return the step (raises :class:`OmniservoError` for a frame
        it cannot use)."""


@dataclass(frozen=True)
class ReplaySummary:
    """The outcome of :func:`replay`: ``frames`` read, ``states`` (state → number of frames,
    in the order first seen) and the files ``written``."""

    frames: int
    states: dict[str, int]
    written: list[Path]

    @property
    def measured(self) -> int:
        """Number of frames in which the target was measured (state running or converged)."""
        return sum(self.states.get(s, 0) for s in _MEASURED)


def read_reference(path: Path) -> NDArray[np.uint8]:
    """The reference image at ``path``, in grey; raises :class:`OmniservoError` naming the
    path when it is missing, not a regular file, too large or not an image OpenCV can read
    (:func:`~omniservo.imaging.image_files.read_gray_file`)."""
    return read_gray_file(path)


def open_frames(path: str | Path) -> Iterator[Frame]:
    """The frames of :func:`~omniservo.imaging.video.iter_frames`, the first one already
    read: a path that cannot be opened raises its :class:`~omniservo.imaging.video.VideoError`
    here, before any output exists."""
    frames = iter_frames(path)
    first = next(frames)
    return itertools.chain([first], frames)


def replay(
    servo: FrameServo,
    frames: Iterable[Frame | StampedFrame],
    out: Path,
    fps: float = 25.0,
    report: Callable[[str], None] | None = None,
    on_twist: TwistSink | None = None,
) -> ReplaySummary:
    """Step ``servo`` through ``frames`` and write ``twists.csv`` and ``track.mp4`` (at ``fps``)
    into ``out`` (module docstring); ``report(line)`` is told about every frame whose state is
    neither running nor converged, ``on_twist(i, stamp, twist)`` about every frame's twist
    (the stamp of a frame without one: its index over ``fps``)."""
    text = io.StringIO()
    table = csv.writer(text, lineterminator="\n")
    table.writerow(TWIST_COLUMNS)
    recorder = VideoRecorder(out / "track.mp4", fps)
    camera = servo.camera
    blank = np.zeros((camera.height or 1, camera.width or 1), np.uint8)
    states: dict[str, int] = {}
    count = 0
    try:
        for frame in frames:
            i, image, what = frame[:3]
            stamp = frame[3] if len(frame) > 3 else None
            count += 1
            step: ServoStep | None = None
            if image is None:
                state, message = "unreadable", what
            else:
                try:
                    step = servo.step(image)
                    state, message = step.state, step.message
                except OmniservoError as exc:  # e.g. a frame of another size
                    state, message = "bad_frame", str(exc)
            if image is None or step is None:
                twist, e, n = np.zeros(6), float("nan"), 0
                empty = np.empty((0, 2))
                recorder.write(annotate(blank, empty, np.empty(0, bool), empty, None, f"frame {i}: {state}"))
            else:
                twist, e, n = step.twist, step.error_norm, int(step.visible.sum())
                caption = f"{what}: {state}, |e| = {e:.3g}"
                recorder.write(
                    annotate(image, step.pixels, step.visible, servo.reference_pixels, camera, caption)
                )
            states[state] = states.get(state, 0) + 1
            if state not in _MEASURED and report is not None:
                report(f"frame {i} ({what}): {state}: {message}")
            norm = "" if not np.isfinite(e) else repr(e)
            when = "" if stamp is None else stamp.text()
            table.writerow([i, when, state, *(repr(float(v)) for v in twist), norm, n, message])
            if on_twist is not None:
                on_twist(i, stamp if stamp is not None else Stamp.from_seconds(i / fps), np.asarray(twist))
    finally:
        written = [p for p in [recorder.close()] if p is not None]
        atomic_write_text(out / "twists.csv", text.getvalue())
        written.append(out / "twists.csv")
    return ReplaySummary(count, states, written)
