"""A unified camera's parameters in files: OpenCV ``cv2.omnidir`` values in, scenario tables out.

:func:`camera_from_opencv` turns ``cv2.omnidir`` values (``K``, ``D = (k1, k2, p1, p2)``, ``xi``)
into a :class:`~omniservo.cameras.unified.UnifiedCamera`, and :func:`camera_from_opencv_file`
reads them from an OpenCV ``FileStorage`` file (YAML, XML or JSON). :func:`camera_table`,
:func:`camera_toml` and :func:`write_camera_toml` give the ``[camera]`` table of a scenario file
(``model = "unified"``). Bad values and unreadable files raise :class:`CalibrationError`, the
error of :mod:`~omniservo.imaging.calibrate` too, naming the file and the node.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tomli_w
from numpy.typing import ArrayLike, NDArray

from omniservo.atomic import atomic_write_text
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError


class CalibrationError(OmniservoError, ValueError):
    """A calibration cannot be done (unreadable images, bad options, too few usable views), or a
    camera's values are invalid or cannot be read or written."""


def _count(name: str, value: int, minimum: int) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        raise CalibrationError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


# ----------------------------------------------------------------------------- OpenCV import
def camera_from_opencv(
    K: ArrayLike, D: ArrayLike, xi: ArrayLike | float, width: int, height: int
) -> UnifiedCamera:
    """The :class:`UnifiedCamera` of ``cv2.omnidir`` values.

    ``K (3, 3)``: ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (pixels; ``s`` is the skew, the
    library's ``skew``); ``D``: ``(k1, k2, p1, p2)`` in any shape of 4 values; ``xi``: a number
    or an array of one; ``width, height``: the image size (pixels).
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise CalibrationError(f"K: expected a finite 3x3 camera matrix, got shape {K.shape}")
    if not np.isfinite(K).all():
        bad = [f"K[{i}][{j}]" for i, j in zip(*np.nonzero(~np.isfinite(K)), strict=True)]
        raise CalibrationError(f"K: expected a finite 3x3 camera matrix, got non-finite {', '.join(bad)}")
    if K[1, 0] != 0.0 or K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
        raise CalibrationError("K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    D = np.asarray(D, dtype=float).ravel()
    if D.size != 4:
        raise CalibrationError(f"D: expected the 4 coefficients (k1, k2, p1, p2), got {D.size} values")
    xi_arr = np.asarray(xi, dtype=float).ravel()
    if xi_arr.size != 1:
        raise CalibrationError(f"xi: expected one value, got {xi_arr.size}")
    _check_ranges(K, D, float(xi_arr[0]))
    try:
        return UnifiedCamera(
            float(K[0, 0]),
            float(K[1, 1]),
            float(K[0, 2]),
            float(K[1, 2]),
            xi=float(xi_arr[0]),
            skew=float(K[0, 1]),
            width=_count("width", width, 1),
            height=_count("height", height, 1),
            k1=float(D[0]),
            k2=float(D[1]),
            p1=float(D[2]),
            p2=float(D[3]),
        )
    except ValueError as exc:
        if isinstance(exc, CalibrationError):
            raise
        raise CalibrationError(f"not a valid unified camera: {exc}") from None


# where each key of a [camera] table comes from in cv2.omnidir's K and D
_FROM_K = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2), "skew": (0, 1)}
_FROM_D = {"k1": 0, "k2": 1, "p1": 2, "p2": 3}


def _check_ranges(K: NDArray[np.float64], D: NDArray[np.float64], xi: float) -> None:
    """Refuse values a scenario file may not hold (the scenario schema's own ranges, e.g.
    ``fx ≤ 1e8`` px, ``|k1| ≤ 1e3``), naming the entry of ``K``, ``D`` or ``xi``: an imported
    table must load."""
    from pydantic import ValidationError

    from omniservo.scenarios.camera_schema import UnifiedCameraCfg

    values = {key: float(K[ij]) for key, ij in _FROM_K.items()}
    values |= {key: float(D[i]) for key, i in _FROM_D.items()}
    values["xi"] = xi
    labels = {key: f"K[{i}][{j}] ({key})" for key, (i, j) in _FROM_K.items()}
    labels |= {key: f"D[{i}] ({key})" for key, i in _FROM_D.items()}
    try:
        UnifiedCameraCfg.model_validate({"model": "unified", **values})
    except ValidationError as exc:
        err = exc.errors()[0]
        key = str(err["loc"][0])
        msg = str(err["msg"]).removeprefix("Value error, ")
        raise CalibrationError(
            f"{labels.get(key, key)}: {msg[0].lower()}{msg[1:]}, got {values[key]:g}"
        ) from None


# ----------------------------------------------------------------------------- FileStorage files
_NODE_NAMES = {
    "K": ("K", "camera_matrix", "cameraMatrix"),
    "D": ("D", "distortion_coefficients", "dist_coeffs", "distCoeffs"),
    "xi": ("xi", "Xi"),
}


def camera_from_opencv_file(path: str | Path) -> UnifiedCamera:
    """The camera of an OpenCV ``FileStorage`` file (YAML, XML or JSON) holding ``K`` (or
    ``camera_matrix``), ``D`` (or ``distortion_coefficients``), ``xi`` and the image size as
    ``image_width``/``image_height`` or ``image_size``, as written after ``cv2.omnidir``
    calibrations. Errors name the file and the missing or bad node."""
    p = Path(path)
    expected = "expected an OpenCV FileStorage file (YAML, XML or JSON)"
    if p.is_dir():
        raise CalibrationError(f"{p}: is a folder; {expected}")
    if p.exists() and not p.is_file():  # a device or a pipe: OpenCV would read it without end
        raise CalibrationError(f"{p}: not a regular file; {expected}")
    if not p.is_file():
        raise CalibrationError(f"{p}: no such file")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):  # OpenCV's parser errors surface as either
        raise CalibrationError(f"{p}: not an OpenCV FileStorage file (YAML, XML or JSON)") from None
    if not fs.isOpened():
        raise CalibrationError(f"{p}: not an OpenCV FileStorage file (YAML, XML or JSON)")
    try:
        values, width, height = _read_nodes(fs, p)
    except cv2.error as exc:
        raise CalibrationError(f"{p}: unreadable node ({str(exc).splitlines()[-1].strip()})") from None
    finally:
        fs.release()
    try:
        return camera_from_opencv(values["K"], values["D"], values["xi"], width, height)
    except CalibrationError as exc:
        raise CalibrationError(f"{p}: {exc}") from None


def _read_nodes(fs: cv2.FileStorage, p: Path) -> tuple[dict[str, Any], int, int]:
    """``K``, ``D``, ``xi`` and the image size of an open FileStorage (errors name the node)."""

    def node(key: str) -> Any:
        for name in _NODE_NAMES.get(key, (key,)):
            n = fs.getNode(name)
            if not n.empty():
                return n
        return None

    def whole(n: Any, name: str) -> int:
        v = n.real() if n.isReal() or n.isInt() else math.nan
        if not (math.isfinite(v) and v == int(v) and v > 0):
            raise CalibrationError(f"{p}: {name}: expected a positive whole number of pixels")
        return int(v)

    values: dict[str, Any] = {}
    for key in ("K", "D", "xi"):
        n = node(key)
        if n is None:
            raise CalibrationError(f"{p}: {key}: missing (expected one of {', '.join(_NODE_NAMES[key])})")
        values[key] = n.real() if n.isReal() or n.isInt() else (n.mat() if n.isMap() else None)
        if values[key] is None:
            raise CalibrationError(f"{p}: {key}: expected {'a number' if key == 'xi' else 'a matrix'}")
    size = node("image_size")
    if size is not None:
        if size.isMap() and size.mat() is not None:
            wh = np.asarray(size.mat(), dtype=float).ravel()
        elif size.isSeq() and size.size() >= 2:
            wh = np.array([size.at(0).real(), size.at(1).real()])
        else:
            raise CalibrationError(f"{p}: image_size: expected [width, height]")
        if wh.size < 2 or not all(math.isfinite(v) and v == int(v) and v > 0 for v in wh[:2]):
            raise CalibrationError(f"{p}: image_size: expected two positive whole numbers of pixels")
        return values, int(wh[0]), int(wh[1])
    w, h = node("image_width"), node("image_height")
    if w is None or h is None:
        raise CalibrationError(f"{p}: image size: missing (image_width and image_height, or image_size)")
    return values, whole(w, "image_width"), whole(h, "image_height")


# ----------------------------------------------------------------------------- scenario table
def camera_table(camera: UnifiedCamera) -> dict[str, Any]:
    """The ``[camera]`` table of a scenario file for ``camera`` (``model = "unified"``).

    Keys ``model, fx, fy, cx, cy, skew, xi, k1, k2, p1, p2`` and, when the camera has them,
    ``width, height`` and ``max_angle_deg`` (pixels, dimensionless, degrees).
    """
    table: dict[str, Any] = {"model": "unified"}
    for key in ("fx", "fy", "cx", "cy", "skew", "xi", "k1", "k2", "p1", "p2"):
        table[key] = float(getattr(camera, key))
    for key in ("width", "height"):
        value = getattr(camera, key)
        if value is not None:
            table[key] = int(value)
    if camera.max_angle_deg is not None:
        table["max_angle_deg"] = float(camera.max_angle_deg)
    return table


def camera_toml(camera: UnifiedCamera, comments: Sequence[str] = ()) -> str:
    """The TOML text of a ``[camera]`` table (:func:`camera_table`), after ``# comment`` lines."""
    head = "".join("# " + " ".join(str(line).splitlines()) + "\n" for line in comments)  # one line each
    return head + tomli_w.dumps({"camera": camera_table(camera)})


def write_camera_toml(path: str | Path, camera: UnifiedCamera, comments: Sequence[str] = ()) -> Path:
    """Write the ``[camera]`` table of ``camera`` to ``path`` atomically; returns the path."""
    path = Path(path)
    try:
        atomic_write_text(path, camera_toml(camera, comments))
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write the file ({exc.strerror or exc})") from None
    return path
