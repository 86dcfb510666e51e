"""The input files of ``omniservo calibrate-hand-eye``: the table of flange poses (or joint
positions) per view, the camera file and the board specification.

**Pose table** (CSV, a header line, then one row per view): ``image,x,y,z,qx,qy,qz,qw`` — the
image file (relative to the CSV's folder, or absolute), the flange pose ``bMe``: translation
in metres and the unit quaternion of its rotation, scalar last (ROS's order). With a robot
(``--robot panda``): ``image`` then one column per joint (any names), the joint positions in
radians (or metres), turned into ``bMe`` by the robot's forward kinematics. Blank lines and
lines starting with ``#`` are skipped. Every problem raises :class:`HandEyeInputError` naming
the file, the row (the file's line number) and the column.

**Camera file**: the ``[camera]`` table written by ``omniservo calibrate`` or
``import-camera`` (TOML, ``model = "unified"`` or ``"perspective"``), or an OpenCV
``FileStorage`` file of ``cv2.omnidir`` values (YAML, XML or JSON).

**Board**: ``checkerboard:ROWSxCOLS:SQUARE`` (inner corners, square side in metres),
``aruco:ROWSxCOLS:TAG:SPACING[:DICTIONARY]`` (marker side and gap in metres, OpenCV's
dictionary name, default ``apriltag_36h11``) or ``charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY]``
(a ChArUco board of ROWS × COLS *squares*, OpenCV's count, square and marker sides in metres,
default dictionary ``aruco_5x5_100``; :func:`omniservo.imaging.charuco.charuco_board`).
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from omniservo.calibration.hand_eye import HandEyeError
from omniservo.cameras.unified import UnifiedCamera
from omniservo.imaging.targets import PlanarTarget

Array = NDArray[np.float64]

POSE_COLUMNS = ("image", "x", "y", "z", "qx", "qy", "qz", "qw")
"""The header of a pose table."""
QUATERNION_TOL = 1e-3
"""How far from 1 a quaternion's norm may be (it is then normalised)."""
CAMERA_KEYS = frozenset(
    {
        "model",
        "fx",
        "fy",
        "cx",
        "cy",
        "skew",
        "xi",
        "k1",
        "k2",
        "p1",
        "p2",
        "width",
        "height",
        "max_angle_deg",
    }
)


class HandEyeInputError(HandEyeError):
    """An input file of the hand-eye command is unreadable or invalid (exit code 2)."""


@dataclass(frozen=True)
class PoseTable:
    """The rows of a pose table: ``images`` (paths, resolved against the table's folder),
    ``values (N, C)`` the numbers of each row (a pose or the joint positions), ``columns`` the
    header after ``image``, ``lines (N,)`` each row's line number in the file."""

    path: Path
    images: tuple[Path, ...]
    values: Array
    columns: tuple[str, ...]
    lines: tuple[int, ...]


def read_pose_table(path: str | Path, joints: int | None = None) -> PoseTable:
    """Read a pose table (module docstring) at ``path``: poses ``x, y, z, qx, qy, qz, qw``, or
    ``joints`` joint positions per row when given."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise HandEyeInputError(f"{p}: cannot read the pose table ({reason})") from None
    rows = [
        (k + 1, r)
        for k, r in enumerate(csv.reader(text.splitlines()))
        if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")
    ]
    if not rows:
        raise HandEyeInputError(f"{p}: empty pose table (expected a header {','.join(POSE_COLUMNS)})")
    line0, header = rows[0]
    header = [c.strip() for c in header]
    if joints is None and header != list(POSE_COLUMNS):
        raise HandEyeInputError(
            f"{p}: row {line0}: expected the header {','.join(POSE_COLUMNS)}, got {','.join(header)[:120]}"
        )
    if joints is not None and (len(header) != joints + 1 or header[0] != "image"):
        raise HandEyeInputError(
            f"{p}: row {line0}: expected the header image and {joints} joint columns, got "
            f"{len(header)} columns ({','.join(header)[:120]})"
        )
    images: list[Path] = []
    values: list[list[float]] = []
    lines: list[int] = []
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise HandEyeInputError(f"{p}: row {line}: expected {len(header)} columns, got {len(row)}")
        name = row[0].strip()
        if not name:
            raise HandEyeInputError(f"{p}: row {line}, column image: empty image file name")
        nums = []
        for col, cell in zip(header[1:], row[1:], strict=True):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise HandEyeInputError(
                    f"{p}: row {line}, column {col}: expected a finite number, got {cell!r}"
                )
            nums.append(v)
        if joints is None:
            norm = math.sqrt(sum(v * v for v in nums[3:]))
            if abs(norm - 1.0) > QUATERNION_TOL:
                raise HandEyeInputError(
                    f"{p}: row {line}, column qw: the quaternion (qx, qy, qz, qw) has norm {norm:.6g}, "
                    "expected a unit quaternion"
                )
        image = Path(name)
        images.append(image if image.is_absolute() else p.parent / image)
        values.append(nums)
        lines.append(line)
    if not values:
        raise HandEyeInputError(f"{p}: no views after the header")
    return PoseTable(p, tuple(images), np.asarray(values, dtype=float), tuple(header[1:]), tuple(lines))


def quaternion_poses(values: Array) -> Array:
    """``bMe (N, 4, 4)`` from rows ``x, y, z, qx, qy, qz, qw`` ``(N, 7)`` (metres; the
    quaternion is normalised)."""
    t, q = values[:, :3], values[:, 3:7] / np.linalg.norm(values[:, 3:7], axis=-1, keepdims=True)
    x, y, z, w = q.T
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    M = np.broadcast_to(np.eye(4), (values.shape[0], 4, 4)).copy()
    M[:, :3, :3], M[:, :3, 3] = R, t
    return M


def matrix_quaternions(M: Array) -> Array:
    """Rows ``x, y, z, qx, qy, qz, qw`` ``(N, 7)`` of rigid transforms ``M (N, 4, 4)`` (the
    inverse of :func:`quaternion_poses`, ``qw ≥ 0``)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(M[:, :3, :3]).as_quat()
    q = np.where(q[:, 3:] < 0, -q, q)
    return np.concatenate([M[:, :3, 3], q], -1)


def read_camera(path: str | Path) -> UnifiedCamera:
    """The camera of a ``[camera]`` TOML table or of an OpenCV ``FileStorage`` file at ``path``."""
    p = Path(path)
    if p.suffix.lower() != ".toml":
        from omniservo.imaging.camera_file import CalibrationError, camera_from_opencv_file

        try:
            return camera_from_opencv_file(p)
        except CalibrationError as exc:
            raise HandEyeInputError(str(exc)) from None
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise HandEyeInputError(f"{p}: cannot read the camera file ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise HandEyeInputError(f"{p}: not a TOML file ({exc})") from None
    table = data.get("camera")
    if not isinstance(table, dict):
        raise HandEyeInputError(
            f"{p}: no [camera] table (write one with omniservo calibrate or import-camera)"
        )
    unknown = sorted(set(table) - CAMERA_KEYS)
    if unknown:
        raise HandEyeInputError(
            f"{p}: camera.{unknown[0]}: unknown key (expected {', '.join(sorted(CAMERA_KEYS))})"
        )
    model = table.get("model", "unified")
    if model not in ("unified", "perspective"):
        raise HandEyeInputError(f"{p}: camera.model: expected 'unified' or 'perspective', got {model!r}")
    for key in ("fx", "fy", "cx", "cy"):
        if key not in table:
            raise HandEyeInputError(f"{p}: camera.{key}: missing")
    values = {k: v for k, v in table.items() if k != "model"}
    for key, v in values.items():
        numeric = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not numeric or (key in ("width", "height") and not isinstance(v, int)):
            raise HandEyeInputError(f"{p}: camera.{key}: expected a number, got {v!r}")
    if model == "perspective" and values.get("xi", 0.0) != 0.0:
        raise HandEyeInputError(f"{p}: camera.xi: a perspective camera has xi = 0")
    try:
        return UnifiedCamera(**values)
    except (TypeError, ValueError) as exc:
        raise HandEyeInputError(f"{p}: camera.{exc}") from None


def _size(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise HandEyeInputError(
            f"--board: {what}: expected a positive length in metres, got {text!r} in {spec!r}"
        )
    return v


def parse_board(spec: str) -> PlanarTarget:
    """The target of a board specification (module docstring), e.g. ``checkerboard:6x9:0.03``
    or ``charuco:5x7:0.04:0.03``."""
    from omniservo.imaging.charuco import DEFAULT_DICTIONARY, charuco_board
    from omniservo.imaging.targets import TargetError, aruco_grid, checkerboard

    parts = spec.strip().split(":")
    kind = parts[0].lower()
    forms = (
        "checkerboard:ROWSxCOLS:SQUARE, aruco:ROWSxCOLS:TAG:SPACING[:DICTIONARY] "
        "or charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY]"
    )
    counts = parts[1].lower().split("x") if len(parts) > 1 else []
    if (
        kind not in ("checkerboard", "aruco", "charuco")
        or len(counts) != 2
        or not all(c.isdigit() for c in counts)
    ):
        raise HandEyeInputError(f"--board: expected {forms}, got {spec!r}")
    rows, cols = int(counts[0]), int(counts[1])
    try:
        if kind == "checkerboard":
            if len(parts) != 3:
                raise HandEyeInputError(f"--board: expected checkerboard:ROWSxCOLS:SQUARE, got {spec!r}")
            return checkerboard(rows, cols, _size(parts[2], "square", spec))
        if kind == "charuco":
            if len(parts) not in (4, 5):
                raise HandEyeInputError(
                    "--board: expected charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY] (squares, metres), "
                    f"got {spec!r}"
                )
            square, marker = _size(parts[2], "square", spec), _size(parts[3], "marker", spec)
            return charuco_board(
                rows, cols, square, marker, dictionary=parts[4] if len(parts) == 5 else DEFAULT_DICTIONARY
            )
        if len(parts) not in (4, 5):
            raise HandEyeInputError(
                f"--board: expected aruco:ROWSxCOLS:TAG:SPACING[:DICTIONARY], got {spec!r}"
            )
        tag, gap = _size(parts[2], "tag", spec), _size(parts[3], "spacing", spec)
        return aruco_grid(rows, cols, tag, gap, dictionary=parts[4] if len(parts) == 5 else "apriltag_36h11")
    except TargetError as exc:
        raise HandEyeInputError(f"--board: {exc}") from None
