"""Videos of a run: frames with the current and desired points drawn, written atomically.

MP4 (``mp4v``) through OpenCV; where OpenCV cannot open an MP4 writer, an animated GIF
through Pillow (matplotlib's dependency) instead, whose frames are kept in memory until the
end (about H·W·3 bytes each). ``frames.avi`` keeps the raw rendered
frames losslessly (FFV1) for re-measuring them later (``omniservo track``). Frames are
streamed to a temporary file next to the destination and renamed into place by
:meth:`VideoRecorder.close`, so a run that stops half-way still leaves a complete video of
what it rendered, and never a truncated file under the final name (a temporary file is
removed if finishing fails).
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from omniservo.atomic import atomic_write, atomic_write_text, temporary_beside
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.imaging.image_files import ImageFileError, file_problem, read_gray_file, too_large
from omniservo.native_output import native_output_captured

Array = NDArray[np.float64]
Frame = tuple[int, NDArray[np.uint8] | None, str]
"""One frame of :func:`iter_frames`: 0-based index, grey image (None: unreadable), message."""
_CURRENT = (60, 200, 60)  # BGR
_LOST = (40, 40, 230)
_DESIRED = (230, 120, 30)


class VideoError(OmniservoError, OSError):
    """A video cannot be written."""


def _u8(image: Any) -> NDArray[np.uint8]:
    """An image OpenCV returned, typed as the 8-bit array it is: reading, decoding and colour
    conversion keep 8-bit depth, which OpenCV's stubs cannot express."""
    return cast(NDArray[np.uint8], image)


def annotate(
    image: NDArray[np.uint8],
    pixels: Array,
    visible: NDArray[np.bool_],
    desired: Array,
    camera: UnifiedCamera | None = None,
    text: str = "",
) -> NDArray[np.uint8]:
    """A colour copy ``(H, W, 3) uint8`` of a grey frame with the measured points ``pixels
    (K, 2)`` (green circles where ``visible (K,)``), the desired points ``desired (K, 2)``
    (blue crosses), the camera's valid-region border (grey) and a caption."""
    out = _u8(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)) if image.ndim == 2 else image.copy()
    scale = 16  # fixed-point drawing: sub-pixel positions
    if camera is not None:
        border = camera.border()
        if border is not None:
            pts = np.rint(border[np.isfinite(border).all(-1)] * scale).astype(np.int32)
            cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, (128, 128, 128), 1, cv2.LINE_AA, 4)
    for p in desired[np.isfinite(desired).all(-1)]:
        cv2.drawMarker(out, (int(np.rint(p[0])), int(np.rint(p[1]))), _DESIRED, cv2.MARKER_CROSS, 12, 2)
    for p, seen in zip(pixels, visible, strict=True):
        if not np.isfinite(p).all():
            continue
        c = tuple(int(v) for v in np.rint(p * scale))
        cv2.circle(out, c, 5 * scale, _CURRENT if seen else _LOST, 2, cv2.LINE_AA, 4)
    if text:
        cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class VideoRecorder:
    """Stream frames ``(H, W, 3)`` or ``(H, W)`` uint8 to ``path`` at ``fps``.

    ``codec="mp4v"`` (default; GIF fallback) or ``"FFV1"`` (lossless AVI). Use as a context
    manager or call :meth:`close`; the file appears under its name only when closed.
    """

    def __init__(self, path: str | Path, fps: float = 25.0, codec: str = "mp4v") -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.codec = codec
        self._writer: cv2.VideoWriter | None = None
        self._gif: list[NDArray[np.uint8]] | None = None
        self._tmp: Path | None = None
        self._size: tuple[int, int] = (0, 0)
        self.written: Path | None = None

    def _open(self, frame: NDArray[np.uint8]) -> None:
        self._tmp = temporary_beside(self.path, self.path.suffix)
        h, w = frame.shape[:2]
        self._size = (h, w)
        writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter.fourcc(*self.codec), self.fps, (w, h), True)
        if writer.isOpened():
            self._writer = writer
            return
        writer.release()
        self._tmp.unlink(missing_ok=True)
        if self.codec != "mp4v":
            raise VideoError(f"{self.path}: OpenCV cannot write {self.codec} video here")
        self.path = self.path.with_suffix(".gif")
        self._gif = []  # held in memory (Pillow writes a GIF at once): about H·W·3 bytes a frame

    def write(self, frame: NDArray[np.uint8]) -> None:
        """Append one frame (grey frames are converted to colour); every frame must have the
        size of the first."""
        if frame.ndim == 2:
            frame = _u8(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
        if self._writer is None and self._gif is None:
            self._open(frame)
        elif frame.shape[:2] != self._size:
            h, w = frame.shape[:2]
            raise VideoError(f"{self.path}: a {w}x{h} frame in a {self._size[1]}x{self._size[0]} video")
        if self._writer is not None:
            self._writer.write(frame)
        else:
            assert self._gif is not None
            self._gif.append(_u8(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)))

    def close(self) -> Path | None:
        """Finish the file and move it into place; the path written (None: no frame). A
        temporary file is removed if finishing fails."""
        try:
            if self._writer is not None:
                self._writer.release()
                self._writer = None
                assert self._tmp is not None
                os.replace(self._tmp, self.path)
                self.written = self.path
            elif self._gif:
                from PIL import Image

                images = [Image.fromarray(f) for f in self._gif]
                self._gif = None
                self._tmp = temporary_beside(self.path, ".gif")
                images[0].save(
                    self._tmp, save_all=True, append_images=images[1:], duration=1000.0 / self.fps, loop=0
                )
                os.replace(self._tmp, self.path)
                self.written = self.path
        except OSError as exc:
            raise VideoError(f"{self.path}: cannot write the video ({exc.strerror or exc})") from None
        finally:
            if self._tmp is not None and self.written is None:
                self._tmp.unlink(missing_ok=True)
        return self.written

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _natural(path: Path) -> list[object]:
    """Sort key putting ``frame2.png`` before ``frame10.png``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def iter_frames(path: str | Path) -> Iterator[Frame]:
    """The frames of a video file, or of the images of a directory in natural name order, as
    ``(index, grey image or None, message)``; an unreadable image (not a regular file, too
    large, not an image) yields None and says why. Raises :class:`VideoError` naming the path
    when it cannot be opened at all, without opening what is not a regular file (a FIFO would
    block the reader beyond the reach of any signal) and refusing frames of more than
    :data:`~omniservo.imaging.image_files.MAX_IMAGE_PIXELS` pixels."""
    p = Path(path)
    if not p.exists():
        raise VideoError(f"{p}: no such file or directory")
    if p.is_dir():
        files = sorted((f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES), key=_natural)
        if not files:
            raise VideoError(f"{p}: no images ({', '.join(IMAGE_SUFFIXES)}) in this directory")
        for i, f in enumerate(files):
            try:
                yield i, read_gray_file(f), f.name
            except ImageFileError as exc:
                yield i, None, f"{f.name}: {exc.reason}"
        return
    problem = file_problem(p)  # before OpenCV opens it: a FIFO would block it beyond any signal
    if problem is not None:
        raise VideoError(f"{p}: {problem}")
    with native_output_captured() as printed:  # FFmpeg prints its demuxer's complaints itself
        cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        why = printed.lines()[-1].split("] ", 1)[-1] if printed.lines() else ""
        raise VideoError(f"{p}: not a video OpenCV can read" + (f" ({why[:120]})" if why else ""))
    width, height = (int(cap.get(k)) for k in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT))
    if (problem := too_large(width, height)) is not None:
        cap.release()
        raise VideoError(f"{p}: {problem}")
    i = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                if i == 0:
                    raise VideoError(f"{p}: not a video OpenCV can read (no frame could be decoded)")
                return
            yield i, _u8(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame), f"frame {i}"
            i += 1
    finally:
        cap.release()


class RunVideo:
    """The frame sink of a run from images: ``video.mp4`` (annotated, unless ``annotated`` is
    False), ``reference.png`` (the view at the desired pose) and, with ``raw``, ``frames.avi``
    (the rendered frames, lossless) in ``out``."""

    def __init__(
        self,
        out: str | Path,
        camera: UnifiedCamera,
        fps: float = 25.0,
        raw: bool = False,
        annotated: bool = True,
    ) -> None:
        self.camera = camera
        self.out = Path(out)
        self.extra: list[Path] = []
        self.annotated = VideoRecorder(self.out / "video.mp4", fps) if annotated else None
        self.raw = VideoRecorder(self.out / "frames.avi", fps, codec="FFV1") if raw else None

    def reference(self, image: NDArray[np.uint8]) -> None:
        """Keep the reference image (the view at the desired pose) as ``reference.png``."""
        ok, png = cv2.imencode(".png", image)
        if ok:
            atomic_write(self.out / "reference.png", lambda fh: fh.write(png.tobytes()))
            self.extra.append(self.out / "reference.png")

    def reference_failed(
        self, image: NDArray[np.uint8], pixels: Array, found: NDArray[np.bool_], truth: Array, note: str
    ) -> None:
        """Keep what a failed reference detection leaves to inspect: ``reference.png``, the
        image annotated with the detected ``pixels (K, 2)`` where ``found (K,)`` (green) and
        the true projections ``truth (K, 2)`` (blue crosses) as ``reference_detections.png``,
        and one row per point (``point, found, u, v, u_true, v_true``, pixels, empty where
        undefined) as ``reference_detections.csv``."""
        self.reference(image)
        caption = f"reference: {int(found.sum())}/{found.size} points detected"
        drawn = annotate(image, pixels, found, truth, self.camera, caption)
        font = cv2.FONT_HERSHEY_SIMPLEX
        cv2.putText(drawn, note[:100], (8, 40), font, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        ok, png = cv2.imencode(".png", drawn)
        if ok:
            atomic_write(self.out / "reference_detections.png", lambda fh: fh.write(png.tobytes()))
            self.extra.append(self.out / "reference_detections.png")
        text = io.StringIO()
        table = csv.writer(text, lineterminator="\n")
        table.writerow(["point", "found", "u", "v", "u_true", "v_true"])
        for k in range(found.size):
            values = (*pixels[k], *truth[k])
            table.writerow([k, int(found[k]), *(repr(float(v)) if np.isfinite(v) else "" for v in values)])
        atomic_write_text(self.out / "reference_detections.csv", text.getvalue())
        self.extra.append(self.out / "reference_detections.csv")

    def __call__(self, k: int, image: NDArray[np.uint8], measurement: Any, desired: Array) -> None:
        if self.annotated is not None:
            caption = f"k = {k}: {measurement.n_visible}/{len(measurement.visible)} points"
            if measurement.redetected:
                caption += " (detected)"
            self.annotated.write(
                annotate(image, measurement.pixels, measurement.visible, desired, self.camera, caption)
            )
        if self.raw is not None:
            self.raw.write(image)

    def close(self) -> list[Path]:
        """Finish the videos; the paths written."""
        written = [r.close() for r in (self.annotated, self.raw) if r is not None]
        return self.extra + [p for p in written if p is not None]
