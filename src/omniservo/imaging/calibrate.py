"""Calibration of a unified (Mei) camera from views of a checkerboard, with ``cv2.omnidir``.

:func:`calibrate` finds the inner corners of a checkerboard in each image
(``cv2.findChessboardCornersSB``, falling back to ``cv2.findChessboardCorners``, then refined by
``cv2.cornerSubPix``), reports the images where it finds none, and hands the corner sets to
:func:`calibrate_from_corners`, a thin wrapper of ``cv2.omnidir.calibrate``. The result is a
:class:`~omniservo.cameras.unified.UnifiedCamera` with the distortion of ``cv2.omnidir``
(``D = (k1, k2, p1, p2)``, the same model and the same ``K`` skew convention,
``u = fx x + s y + cx``), the reprojection errors and which views were used.

:func:`calibration_comments` describes a result for the head of its camera file; writing the
camera to a scenario ``[camera]`` table and importing values calibrated elsewhere are in
:mod:`~omniservo.imaging.camera_file`.

Conventions: ``rows × cols`` counts the board's INNER corners (OpenCV's ``patternSize`` is
``(cols, rows)``); ``square`` is the side of a square in metres; the board's object points
are ``(c · square, r · square, 0)`` for corner ``k = r · cols + c``, in the order OpenCV's
detectors return them. Pixels are continuous image coordinates with pixel centres at integers
(OpenCV's convention, the one of :meth:`UnifiedCamera.project`).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.imaging.board_limits import check_board, check_board_fits
from omniservo.imaging.camera_file import CalibrationError, _count, camera_from_opencv
from omniservo.imaging.image_files import ImageFileError, read_gray_file

Array = NDArray[np.float64]
ImageInput = str | Path | NDArray[Any]

__all__ = [
    "MIN_IMAGE_SIDE",
    "MIN_VIEWS",
    "CalibrationError",
    "CalibrationResult",
    "SkippedView",
    "board_points",
    "calibrate",
    "calibrate_from_corners",
    "calibration_comments",
    "find_corners",
    "read_gray",
]

# Fewest usable views accepted. cv2.omnidir.calibrate runs on one, but the intrinsics (fx, fy,
# cx, cy, ξ, k1, k2, p1, p2) are then barely determined: ξ, the focal lengths and k1 trade off
# against each other unless the board is seen at several distances and tilts (10-20 views are
# the usual advice).
MIN_VIEWS = 3

# Smallest image side (pixels) searched for a board: OpenCV's detectors fail outright on smaller
# images (adaptiveThreshold's block size), and no board of 2 x 2 inner corners fits in them.
MIN_IMAGE_SIDE = 16

# Two corner sets closer than this everywhere (pixels) are the same view given twice.
_SAME_CORNERS_PX = 1e-9


@dataclass(frozen=True)
class SkippedView:
    """A view left out of the calibration: its index in the input, its name and why."""

    index: int
    name: str
    reason: str


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """The outcome of :func:`calibrate` / :func:`calibrate_from_corners`.

    ``camera``: the calibrated camera (its width and height are the images'). ``rms``: root
    mean square reprojection error over every corner of the used views (pixels).
    ``per_view_rms (V,)``: the same per used view (pixels). ``used (V,)``: indices of the used
    views in the input sequence, in the order of the other per-view arrays. ``skipped``: the
    views left out and why. ``rvecs, tvecs (V, 3)``: the board's pose in each used view,
    ``X_c = R(rvec) X_o + t`` (radians; metres when ``square`` is). ``corners``: the detected
    corners ``(N, 2)`` (pixels) of each used view; ``object_points (N, 3)``: the board's
    corners in its own frame (metres). ``names``: a label per input view (file names for
    images read from files).
    """

    camera: UnifiedCamera
    rms: float
    per_view_rms: Array
    used: NDArray[np.int64]
    skipped: tuple[SkippedView, ...]
    rvecs: Array
    tvecs: Array
    corners: tuple[Array, ...]
    object_points: Array
    names: tuple[str, ...] = field(default=())

    @property
    def n_views(self) -> int:
        """Number of views used by the calibration."""
        return int(self.used.size)


# ----------------------------------------------------------------------------- helpers
def _positive(name: str, value: float) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise CalibrationError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


def board_points(rows: int, cols: int, square: float) -> Array:
    """The ``rows × cols`` inner corners of a checkerboard in its own frame: ``(rows·cols, 3)``
    metres, ``(c · square, r · square, 0)`` for corner ``k = r · cols + c``."""
    rows, cols = _count("rows", rows, 2), _count("cols", cols, 2)
    check_board(rows, cols)
    square = _positive("square", square)
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.stack([c.ravel() * square, r.ravel() * square, np.zeros(rows * cols)], -1)


def read_gray(image: ImageInput, name: str | None = None) -> NDArray[np.uint8]:
    """A grayscale ``uint8`` image ``(h, w)`` from a path or an array (gray, BGR or BGRA;
    integer or float arrays are taken as grey levels 0–255, rounded and clipped).

    Raises :class:`CalibrationError` naming the file when it cannot be read: missing, not a
    regular file, over :data:`~omniservo.imaging.image_files.MAX_IMAGE_PIXELS` pixels (known
    from its header, before decoding) or not an image.
    """
    if isinstance(image, (str, Path)):
        try:
            return read_gray_file(image)
        except ImageFileError as exc:
            raise CalibrationError(f"{exc.path}: cannot read the image ({_unreadable(exc)})") from None
    arr = np.asarray(image)
    label = name or "image"
    if arr.size == 0 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (3, 4))):
        raise CalibrationError(f"{label}: expected a 2-D grayscale or 3-channel image, got shape {arr.shape}")
    if arr.dtype != np.uint8 and (arr.dtype.kind not in "uif" or not np.isfinite(arr).all()):
        raise CalibrationError(f"{label}: expected 8-bit image data, got dtype {arr.dtype}")
    if arr.ndim == 3:
        if arr.dtype not in (np.uint8, np.uint16, np.float32):  # the depths cvtColor converts
            arr = arr.astype(np.float32)
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if arr.dtype != np.uint8:
        arr = np.clip(np.rint(arr), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr)


def _unreadable(exc: ImageFileError) -> str:
    return "not a readable image" if exc.reason == "not an image OpenCV can read" else exc.reason


SB_FLAGS = (cv2.CALIB_CB_NORMALIZE_IMAGE, cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE, 0)
"""The ``cv2.findChessboardCornersSB`` flags tried in turn (0: OpenCV's defaults)."""


def find_corners(gray: NDArray[np.uint8], rows: int, cols: int) -> Array | None:
    """The ``rows × cols`` inner checkerboard corners ``(rows·cols, 2)`` (pixels) of a grayscale
    image, in OpenCV's order, or None when the board is not found (always, for an image with a
    side under :data:`MIN_IMAGE_SIDE` pixels). An OpenCV failure on the image raises
    :class:`CalibrationError` with OpenCV's last message line.

    The board is found by ``cv2.findChessboardCornersSB`` (robust to strong distortion) with
    image normalisation, then with an exhaustive search, then with OpenCV's default flags
    (which find some low-contrast, unevenly lit boards the normalised search misses; their
    corners are kept as the detector gives them, sub-pixel already: on such blurred views
    ``cv2.cornerSubPix``'s small window moves them off the board's grid), else by
    ``cv2.findChessboardCorners``; the
    corners are then refined by ``cv2.cornerSubPix`` in a window of a quarter of the smallest
    corner spacing (2 to 8 pixels), which on rendered views halves the error of the sector-based
    detector's corners (median about 0.1 px before, 0.05 px after).
    """
    if gray.ndim != 2 or min(gray.shape) < MIN_IMAGE_SIDE:
        return None
    try:
        return _find_corners(gray, rows, cols)
    except cv2.error as exc:
        raise CalibrationError(f"corner detection failed ({_cv_detail(exc)})") from None


def _cv_detail(exc: cv2.error) -> str:
    """The last line of an OpenCV error, its actual message."""
    text = str(exc).strip()
    return text.splitlines()[-1] if text else "unknown error"


def _find_corners(gray: NDArray[np.uint8], rows: int, cols: int) -> Array | None:
    """:func:`find_corners` without its checks: OpenCV's errors pass through."""
    size = (cols, rows)
    n = rows * cols
    pts = None
    for flags in SB_FLAGS:
        found, pts = cv2.findChessboardCornersSB(gray, size, flags=flags)
        if found and pts is not None and pts.shape[0] == n:
            if flags == 0:  # a low-contrast board: the detector's own sub-pixel corners are kept
                return np.asarray(pts, dtype=np.float64).reshape(n, 2)
            break
        pts = None
    if pts is None:
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        found, pts = cv2.findChessboardCorners(gray, size, flags=flags)
        if not found or pts is None or pts.shape[0] != n:
            return None
    pts = np.ascontiguousarray(pts.reshape(-1, 1, 2), dtype=np.float32)
    grid = pts.reshape(rows, cols, 2).astype(np.float64)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
        np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(),
    )
    half = int(np.clip(round(spacing / 4.0), 2, 8))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    pts = cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), criteria)
    return pts.reshape(n, 2).astype(np.float64)


# ----------------------------------------------------------------------------- calibration
def calibrate_from_corners(
    corners: Sequence[ArrayLike | None],
    rows: int,
    cols: int,
    square: float,
    image_size: tuple[int, int],
    *,
    names: Sequence[str] | None = None,
    fix_skew: bool = True,
    flags: int = 0,
    max_iterations: int = 300,
    tolerance: float = 1e-10,
) -> CalibrationResult:
    """Calibrate a unified camera from detected checkerboard corners with ``cv2.omnidir.calibrate``.

    ``corners``: one entry per view, the ``rows × cols`` inner corners ``(rows·cols, 2)``
    (pixels, in the order of :func:`board_points`), or None for a view where none were found
    (reported as skipped). ``image_size = (width, height)`` in pixels. ``fix_skew`` fixes the
    skew at 0 (``CALIB_FIX_SKEW``; most sensors have none and it is poorly conditioned);
    ``flags`` adds other ``cv2.omnidir.CALIB_*`` flags. The optimisation stops after
    ``max_iterations`` or when the relative change falls below ``tolerance``.

    Views that OpenCV's initialisation rejects are reported as skipped, and so are views whose
    corners equal those of an earlier view (within 1e-9 px: the same view given twice, which
    would count as independent evidence). Raises :class:`CalibrationError` when fewer than
    :data:`MIN_VIEWS` distinct views are usable.
    """
    size = (_count("image_size[0]", image_size[0], 1), _count("image_size[1]", image_size[1], 1))
    check_board_fits(_count("rows", rows, 2), _count("cols", cols, 2), *size, "image_size")
    return _calibrate_views(
        corners,
        {},
        rows,
        cols,
        square,
        image_size,
        names=names,
        fix_skew=fix_skew,
        flags=flags,
        max_iterations=max_iterations,
        tolerance=tolerance,
    )


def _too_few(count: int, total: int, rows: int, cols: int, skipped: Sequence[SkippedView]) -> str:
    """The one-line message of a calibration left with too few views, naming the first skipped one."""
    text = (
        f"too few usable views: {count} of {total} "
        f"(need at least {MIN_VIEWS} distinct views of the {rows} x {cols} checkerboard)"
    )
    if skipped:
        first = min(skipped, key=lambda s: s.index)
        more = f" (and {len(skipped) - 1} more)" if len(skipped) > 1 else ""
        text += f"; skipped {first.name}: {first.reason}{more}"
    return text


def _calibrate_views(
    corners: Sequence[ArrayLike | None],
    reasons: Mapping[int, str],
    rows: int,
    cols: int,
    square: float,
    image_size: tuple[int, int],
    *,
    names: Sequence[str] | None,
    fix_skew: bool,
    flags: int,
    max_iterations: int,
    tolerance: float,
) -> CalibrationResult:
    """:func:`calibrate_from_corners`, with ``reasons``: why a view given as None has no corners
    (default "checkerboard not found")."""
    width, height = (_count("image_size[0]", image_size[0], 1), _count("image_size[1]", image_size[1], 1))
    obj = board_points(rows, cols, square)
    n = obj.shape[0]
    labels = [f"view {i}" for i in range(len(corners))] if names is None else [str(s) for s in names]
    if len(labels) != len(corners):
        raise CalibrationError(f"names: expected {len(corners)} names, got {len(labels)}")
    skipped: list[SkippedView] = []
    views: list[int] = []
    image_points: list[Array] = []
    for i, pts in enumerate(corners):
        if pts is None:
            skipped.append(SkippedView(i, labels[i], reasons.get(i, "checkerboard not found")))
            continue
        arr = np.asarray(pts, dtype=float).reshape(-1, 2) if np.size(pts) == 2 * n else None
        if arr is None:
            raise CalibrationError(
                f"{labels[i]}: expected {rows} x {cols} = {n} corners, shape ({n}, 2), "
                f"got shape {np.shape(pts)}"
            )
        if not np.isfinite(arr).all():
            raise CalibrationError(f"{labels[i]}: the corners are not all finite")
        same = next(
            (
                j
                for j, q in zip(views, image_points, strict=True)
                if np.abs(q - arr).max() <= _SAME_CORNERS_PX
            ),
            None,
        )
        if same is not None:
            skipped.append(SkippedView(i, labels[i], f"the same corners as {labels[same]} (a repeated view)"))
            continue
        views.append(i)
        image_points.append(arr)
    if len(views) < MIN_VIEWS:
        raise CalibrationError(_too_few(len(views), len(corners), rows, cols, skipped))
    all_flags = int(flags) | (cv2.omnidir.CALIB_FIX_SKEW if fix_skew else 0)
    criteria = (
        cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS,
        _count("max_iterations", max_iterations, 1),
        _positive("tolerance", tolerance),
    )
    obj_cv = [obj.reshape(1, n, 3)] * len(views)
    img_cv = [p.reshape(1, n, 2) for p in image_points]
    try:
        # K, xi and D are outputs OpenCV allocates when given None, which its stubs do not allow.
        _, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(  # type: ignore[call-overload]
            obj_cv, img_cv, (width, height), None, None, None, all_flags, criteria
        )
    except cv2.error as exc:
        raise CalibrationError(
            f"cv2.omnidir.calibrate failed on {len(views)} views: {_cv_detail(exc)}"
        ) from None
    kept = [] if idx is None else [int(k) for k in np.asarray(idx).ravel()]
    for k, i in enumerate(views):
        if k not in kept:
            skipped.append(
                SkippedView(i, labels[i], "rejected by the initialisation of cv2.omnidir.calibrate")
            )
    if len(kept) < MIN_VIEWS:
        raise CalibrationError(
            f"too few usable views: cv2.omnidir.calibrate kept {len(kept)} of {len(views)} "
            f"(need at least {MIN_VIEWS})"
        )
    D = np.asarray(D, dtype=float).ravel()
    xi_val = float(np.asarray(xi, dtype=float).ravel()[0])
    K = np.asarray(K, dtype=float)
    if not (np.isfinite(K).all() and np.isfinite(D).all() and math.isfinite(xi_val)):
        raise CalibrationError("cv2.omnidir.calibrate did not converge (non-finite parameters)")
    camera = camera_from_opencv(K, D, xi_val, width, height)
    rv = np.array([np.asarray(r, dtype=float).ravel() for r in rvecs])
    tv = np.array([np.asarray(t, dtype=float).ravel() for t in tvecs])
    per_view = np.empty(len(kept))
    sq_sum = 0.0
    for j, k in enumerate(kept):
        try:
            proj, _ = cv2.omnidir.projectPoints(
                obj.reshape(1, n, 3), rv[j], tv[j], K, xi_val, D.reshape(1, 4)
            )
        except cv2.error as exc:
            raise CalibrationError(f"cv2.omnidir.projectPoints failed: {_cv_detail(exc)}") from None
        e2 = ((proj.reshape(n, 2) - image_points[k]) ** 2).sum(-1)
        per_view[j] = math.sqrt(float(e2.mean()))
        sq_sum += float(e2.sum())
    rms = math.sqrt(sq_sum / (n * len(kept)))
    skipped.sort(key=lambda s: s.index)
    return CalibrationResult(
        camera=camera,
        rms=rms,
        per_view_rms=per_view,
        used=np.array([views[k] for k in kept], dtype=np.int64),
        skipped=tuple(skipped),
        rvecs=rv,
        tvecs=tv,
        corners=tuple(image_points[k] for k in kept),
        object_points=obj,
        names=tuple(labels),
    )


def calibrate(
    images: Sequence[ImageInput],
    rows: int,
    cols: int,
    square: float,
    *,
    names: Sequence[str] | None = None,
    fix_skew: bool = True,
    flags: int = 0,
    max_iterations: int = 300,
    tolerance: float = 1e-10,
) -> CalibrationResult:
    """Calibrate a unified camera from images of a checkerboard with ``rows × cols`` inner corners.

    ``images``: paths or arrays ``(h, w)`` / ``(h, w, 3)``, all of the same size; ``square``:
    the side of a square (metres). The images where the board is not found are reported in
    :attr:`CalibrationResult.skipped` (with omnidirectional images, the board is often too
    distorted or cut by the mirror's rim in some views), and so are, each with its reason, the
    files that exist but are not readable images (empty, truncated, not an image, not a regular
    file, over :data:`~omniservo.imaging.image_files.MAX_IMAGE_PIXELS` pixels), images with
    a side under :data:`MIN_IMAGE_SIDE` pixels, images on which OpenCV's detectors fail, and
    images with the same pixels as an earlier one (the same view given twice is not a second
    view). The other options are those of :func:`calibrate_from_corners`. A path to no file, an
    array that is not an image, images of different sizes or fewer than :data:`MIN_VIEWS`
    distinct usable views raise :class:`CalibrationError`, and so does a board too large to
    appear in the images (:mod:`~omniservo.imaging.board_limits`), before any search.
    """
    rows, cols = _count("rows", rows, 2), _count("cols", cols, 2)
    check_board(rows, cols)
    _positive("square", square)
    if len(images) == 0:
        raise CalibrationError("images: no image given")
    if names is None:
        labels = [str(im) if isinstance(im, (str, Path)) else f"image {i}" for i, im in enumerate(images)]
    else:
        labels = [str(s) for s in names]
        if len(labels) != len(images):
            raise CalibrationError(f"names: expected {len(images)} names, got {len(labels)}")
    size: tuple[int, int] | None = None
    found: list[Array | None] = []
    reasons: dict[int, str] = {}
    digests: dict[bytes, int] = {}
    for i, (image, label) in enumerate(zip(images, labels, strict=True)):
        found.append(None)
        if isinstance(image, (str, Path)) and Path(image).exists():
            try:
                gray = read_gray_file(image)
            except ImageFileError as exc:
                reasons[i] = f"cannot read the image ({_unreadable(exc)})"
                continue
        else:
            gray = read_gray(image, label)  # a missing file or a non-image array is an input error
        h, w = gray.shape
        if min(h, w) < MIN_IMAGE_SIDE:
            reasons[i] = f"image {w}x{h} too small (need at least {MIN_IMAGE_SIDE} px on each side)"
            continue
        if size is None:
            check_board_fits(rows, cols, w, h, label)  # before any corner search or allocation
            size = (w, h)
        elif size != (w, h):
            raise CalibrationError(
                f"{label}: image size {w}x{h} differs from the first image's {size[0]}x{size[1]}"
            )
        digest = hashlib.sha256(gray.tobytes()).digest()  # same size: the pixels decide
        if digest in digests:
            reasons[i] = f"the same pixels as {labels[digests[digest]]} (a repeated view)"
            continue
        digests[digest] = i
        try:
            found[i] = find_corners(gray, rows, cols)
        except CalibrationError as exc:
            reasons[i] = str(exc)
    return _calibrate_views(
        found,
        reasons,
        rows,
        cols,
        square,
        size or (1, 1),
        names=labels,
        fix_skew=fix_skew,
        flags=flags,
        max_iterations=max_iterations,
        tolerance=tolerance,
    )


def calibration_comments(result: CalibrationResult) -> list[str]:
    """Comment lines describing a calibration, for the head of its TOML file."""
    lines = [
        "Unified camera (Mei model, cv2.omnidir distortion) calibrated by omniservo calibrate.",
        f"RMS reprojection error {result.rms:.4f} px over {result.n_views} views.",
    ]
    lines += [f"skipped {s.name}: {s.reason}" for s in result.skipped]
    return lines
