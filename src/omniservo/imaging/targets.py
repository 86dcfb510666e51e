"""Planar textured targets: checkerboards, grids of ArUco/AprilTag markers, images.

**Frame and texture convention.** A target is the plane ``z = 0`` of its frame ``o``. Its
texture, a grayscale ``uint8`` image of ``h`` rows and ``w`` columns, covers the rectangle
``x ∈ [−W/2, W/2]``, ``y ∈ [−H/2, H/2]`` (metres; ``size = (W, H)``): texture column 0 is at
``x = −W/2``, row 0 at ``y = −H/2``. In continuous texture coordinates with pixel centres at
integers (OpenCV's convention, the one of ``cv2.remap``)::

    col = (x + W/2) · w/W − 1/2,        row = (y + H/2) · h/H − 1/2,

so texel ``(row i, col j)`` is the square centred on ``x = −W/2 + (j + 1/2) W/w``,
``y = −H/2 + (i + 1/2) H/h``, and the texture's outer edge is at ``col = −1/2`` and
``col = w − 1/2``. The texture reads as printed when seen from the ``z < 0`` side, by a
camera whose axes are those of ``o`` (x right, y down, looking along +z), as in ViSP's
``cMo`` convention; it is a two-sided sheet, seen mirrored from ``z > 0``.

**Feature points.** Each target carries the points a detector finds on it, ``corners_o
(K, 3)`` in frame ``o`` (metres, ``z = 0``), with integer labels ``ids (K,)``:

- tag grids: the four outer corners of each marker's black square in OpenCV's order
  (top-left, top-right, bottom-right, bottom-left of the marker image, i.e. ``(−, −)``,
  ``(+, −)``, ``(+, +)``, ``(−, +)`` in ``(x, y)``), labelled ``tag_id · 4 + corner_index``;
- checkerboards: the ``rows × cols`` inner corners, row-major from the ``(−x, −y)`` corner
  (OpenCV's order for ``patternSize = (cols, rows)``), labelled ``r · cols + c``;
- images: the texture's four corners, labelled 0–3 in the tags' order.

Every length of a generated texture is a whole number of texels, so the feature points are
exactly at texel boundaries (spacing and margin are rounded to whole texels; the rounded
values are the ones used for the corners and the size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Literal, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.errors import OmniservoError
from omniservo.geometry import is_rigid, transform_points
from omniservo.imaging.image_files import ImageFileError, read_gray_file

Array = NDArray[np.float64]
TargetKind = Literal["tags", "checkerboard", "image", "charuco"]


class TargetError(OmniservoError, ValueError):
    """A target cannot be built: bad dimensions, an unknown dictionary, an unreadable image."""


def _dictionary_table() -> dict[str, int]:
    """Dictionary names accepted by :func:`aruco_grid` → OpenCV's predefined dictionary ids.

    ``DICT_4X4_50`` is ``"aruco_4x4_50"``, ``DICT_APRILTAG_36h11`` is ``"apriltag_36h11"``,
    ``DICT_ARUCO_ORIGINAL`` is ``"aruco_original"``, ``DICT_ARUCO_MIP_36h12`` is
    ``"aruco_mip_36h12"``.
    """
    table: dict[str, int] = {}
    for attr in dir(cv2.aruco):
        if not attr.startswith("DICT_"):
            continue
        name = attr[5:].lower()
        if name[0].isdigit():
            name = "aruco_" + name
        table[name] = int(getattr(cv2.aruco, attr))
    return table


DICTIONARIES: dict[str, int] = _dictionary_table()


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined marker dictionary called ``name`` (see :data:`DICTIONARIES`)."""
    key = name.lower()
    if key not in DICTIONARIES:
        known = ", ".join(sorted(DICTIONARIES))
        raise TargetError(f"dictionary: unknown marker dictionary {name!r} (known: {known})")
    return cv2.aruco.getPredefinedDictionary(DICTIONARIES[key])


def _pose(wMo: ArrayLike | None) -> Array:
    if wMo is None:
        return np.eye(4)
    T = np.array(wMo, dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise TargetError(f"wMo: expected a finite 4x4 homogeneous transform, got shape {T.shape}")
    if not is_rigid(T):
        raise TargetError("wMo: the rotation block is not a rotation matrix")
    return T


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise TargetError(f"{name}: expected a positive finite number, got {value!r}")
    return float(value)


def _count(name: str, value: int, minimum: int = 1) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < minimum:
        raise TargetError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return int(value)


@dataclass(frozen=True, eq=False)
class PlanarTarget:
    """A textured plane with known feature points (module docstring: frames and conventions).

    ``texture (h, w) uint8``; ``wMo (4, 4)`` the target frame in the world; ``size (W, H)``
    metres; ``corners_o (K, 3)`` metres in frame ``o``; ``ids (K,) int64``. ``kind`` tells the
    detector what to look for; ``dictionary`` names the marker dictionary of a tag grid;
    ``pattern = (rows, cols)`` counts a checkerboard's inner corners; ``feature_size`` is the
    smallest detail of the pattern next to a corner (a marker module, a checker square, the
    whole image), in metres, which sizes the sub-pixel refinement windows.

    Equality and hashing are by identity (the texture is an array).
    """

    texture: NDArray[np.uint8]
    wMo: Array
    size: tuple[float, float]
    corners_o: Array
    ids: NDArray[np.int64]
    kind: TargetKind
    dictionary: str | None = None
    pattern: tuple[int, int] | None = None
    feature_size: float = field(default=0.0)

    def __post_init__(self) -> None:
        tex = self.texture
        if not (
            isinstance(tex, np.ndarray) and tex.dtype == np.uint8 and tex.ndim == 2 and min(tex.shape) > 0
        ):
            raise TargetError("texture: expected a non-empty 2-D uint8 (grayscale) array")
        if self.corners_o.ndim != 2 or self.corners_o.shape[1] != 3:
            raise TargetError(f"corners_o: expected shape (K, 3), got {self.corners_o.shape}")
        if self.ids.shape != (self.corners_o.shape[0],):
            raise TargetError(f"ids: expected shape ({self.corners_o.shape[0]},), got {self.ids.shape}")
        if np.unique(self.ids).size != self.ids.size:
            raise TargetError("ids: the feature labels must be distinct")

    @property
    def n_points(self) -> int:
        """K, the number of feature points."""
        return int(self.ids.shape[0])

    @cached_property
    def texels_per_metre(self) -> tuple[float, float]:
        """``(w/W, h/H)``: texture resolution along x and y (texels per metre)."""
        h, w = self.texture.shape
        return w / self.size[0], h / self.size[1]

    @cached_property
    def levels(self) -> tuple[NDArray[np.uint8], ...]:
        """The texture pyramid: level 0 is :attr:`texture`, level l + 1 is ``cv2.pyrDown`` of
        level l (texel ``j`` of level l + 1 is centred on texel ``2j`` of level l, so continuous
        coordinates scale as ``col_l = col_0 / 2^l``), down to a side of 8 texels."""
        out = [self.texture]
        while min(out[-1].shape) >= 16:
            out.append(cast(NDArray[np.uint8], cv2.pyrDown(out[-1])))  # stubs drop the (kept) dtype
        return tuple(out)

    def corners_w(self) -> Array:
        """Feature points in the world frame, ``(K, 3)`` metres."""
        return transform_points(self.wMo, self.corners_o)

    def corners_in(self, wMc: ArrayLike) -> Array:
        """Feature points in the frame of a camera at ``wMc (4, 4)``: ``(K, 3)`` metres."""
        cMw = np.linalg.inv(np.asarray(wMc, dtype=float))
        return transform_points(cMw @ self.wMo, self.corners_o)

    def plane_to_texture(self, xy: ArrayLike) -> Array:
        """Continuous texture coordinates ``(..., 2)`` as ``(col, row)`` of plane points
        ``xy (..., 2)`` (metres, frame ``o``); pixel centres at integers."""
        xy = np.asarray(xy, dtype=float)
        sx, sy = self.texels_per_metre
        col = (xy[..., 0] + 0.5 * self.size[0]) * sx - 0.5
        row = (xy[..., 1] + 0.5 * self.size[1]) * sy - 0.5
        return np.stack([col, row], -1)

    def texture_to_plane(self, colrow: ArrayLike) -> Array:
        """Plane points ``(..., 2)`` (metres, frame ``o``) of texture coordinates ``(col, row)``."""
        colrow = np.asarray(colrow, dtype=float)
        sx, sy = self.texels_per_metre
        x = (colrow[..., 0] + 0.5) / sx - 0.5 * self.size[0]
        y = (colrow[..., 1] + 0.5) / sy - 0.5 * self.size[1]
        return np.stack([x, y], -1)

    def with_pose(self, wMo: ArrayLike) -> PlanarTarget:
        """The same target placed at another pose ``wMo (4, 4)`` (the texture is shared)."""
        return PlanarTarget(
            self.texture,
            _pose(wMo),
            self.size,
            self.corners_o,
            self.ids,
            self.kind,
            self.dictionary,
            self.pattern,
            self.feature_size,
        )


# ----------------------------------------------------------------------------- constructors
def checkerboard(
    rows: int,
    cols: int,
    square: float,
    wMo: ArrayLike | None = None,
    margin: float | None = None,
    px_per_square: int = 64,
) -> PlanarTarget:
    """A checkerboard with ``rows × cols`` inner corners (OpenCV's count) of ``square`` metres.

    ``(rows + 1) × (cols + 1)`` squares, the one at the ``(−x, −y)`` corner black, inside a
    white ``margin`` (metres, default one square; rounded to whole texels); ``px_per_square``
    texels per square. With ``rows + cols`` odd the board has no 180° symmetry, so the
    detector can order the corners without ambiguity (e.g. 6 × 9, 5 × 8).
    """
    rows, cols = _count("rows", rows, 2), _count("cols", cols, 2)
    square = _positive("square", square)
    px = _count("px_per_square", px_per_square, 4)
    texel = square / px
    margin_px = px if margin is None else round(_positive("margin", margin) / texel)
    nr, nc = rows + 1, cols + 1
    cells = (np.add.outer(np.arange(nr), np.arange(nc)) % 2).astype(np.uint8) * 255
    board = np.kron(cells, np.ones((px, px), dtype=np.uint8))
    texture = cast(  # cv2's stubs drop the dtype, which copyMakeBorder keeps
        NDArray[np.uint8],
        cv2.copyMakeBorder(board, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255),
    )
    h, w = texture.shape
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    x = (c.ravel() - 0.5 * (cols - 1)) * square
    y = (r.ravel() - 0.5 * (rows - 1)) * square
    corners = np.stack([x, y, np.zeros_like(x)], -1)
    return PlanarTarget(
        texture=texture,
        wMo=_pose(wMo),
        size=(w * texel, h * texel),
        corners_o=corners,
        ids=np.arange(rows * cols, dtype=np.int64),
        kind="checkerboard",
        pattern=(rows, cols),
        feature_size=square,
    )


def aruco_grid(
    rows: int,
    cols: int,
    tag_size: float,
    spacing: float,
    dictionary: str = "apriltag_36h11",
    wMo: ArrayLike | None = None,
    px_per_module: int = 24,
    margin: float | None = None,
    first_id: int = 0,
) -> PlanarTarget:
    """A ``rows × cols`` grid of markers from OpenCV's predefined ``dictionary``.

    ``tag_size`` is the side (metres) of each marker's black square (its border included),
    ``spacing`` the white gap between neighbouring markers (at least one module, the bit
    cell ``tag_size / (marker bits + 2)``), ``margin`` the white border around
    the grid (default: ``spacing``, at least one marker module, which the detector needs).
    Marker ids are ``first_id, first_id + 1, …`` row-major from the ``(−x, −y)`` corner. The
    markers are drawn by ``cv2.aruco.generateImageMarker`` with ``px_per_module`` texels per
    module (bit cell); spacing and margin are rounded to whole texels.
    """
    rows, cols = _count("rows", rows), _count("cols", cols)
    tag_size = _positive("tag_size", tag_size)
    if not (isinstance(spacing, (int, float)) and math.isfinite(spacing) and spacing >= 0):
        raise TargetError(f"spacing: expected a finite number >= 0, got {spacing!r}")
    ppm = _count("px_per_module", px_per_module, 1)
    first_id = _count("first_id", first_id, 0)
    dic = aruco_dictionary(dictionary)
    n_tags = rows * cols
    available = int(dic.bytesList.shape[0])
    if first_id + n_tags > available:
        raise TargetError(
            f"dictionary: {dictionary!r} has {available} markers, the grid needs ids "
            f"{first_id}..{first_id + n_tags - 1}"
        )
    modules = int(dic.markerSize) + 2
    tag_px = modules * ppm
    texel = tag_size / tag_px
    gap_px = round(spacing / texel)
    if gap_px < ppm and rows * cols > 1:
        raise TargetError(
            f"spacing: the white gap between markers must be at least one module ({tag_size / modules:g} m) "
            f"for them to be detected and refined, got {spacing!r}"
        )
    margin_px = max(round((spacing if margin is None else _positive("margin", margin)) / texel), ppm)
    h = 2 * margin_px + rows * tag_px + (rows - 1) * gap_px
    w = 2 * margin_px + cols * tag_px + (cols - 1) * gap_px
    texture = np.full((h, w), 255, dtype=np.uint8)
    # Corner offsets of one tag in texels from its top-left, OpenCV's order: TL, TR, BR, BL.
    square = np.array([[0, 0], [tag_px, 0], [tag_px, tag_px], [0, tag_px]], dtype=float)
    corners: list[Array] = []
    ids: list[int] = []
    for k in range(n_tags):
        r, c = divmod(k, cols)
        top = margin_px + r * (tag_px + gap_px)
        left = margin_px + c * (tag_px + gap_px)
        tag_id = first_id + k
        texture[top : top + tag_px, left : left + tag_px] = cv2.aruco.generateImageMarker(
            dic, tag_id, tag_px, borderBits=1
        )
        # A texel boundary at texel index n lies at the continuous coordinate n − 1/2.
        colrow = square + np.array([left, top], dtype=float) - 0.5
        corners.append(colrow)
        ids.extend(tag_id * 4 + np.arange(4))
    colrow = np.concatenate(corners)
    size = (w * texel, h * texel)
    x = (colrow[:, 0] + 0.5) * texel - 0.5 * size[0]
    y = (colrow[:, 1] + 0.5) * texel - 0.5 * size[1]
    return PlanarTarget(
        texture=texture,
        wMo=_pose(wMo),
        size=size,
        corners_o=np.stack([x, y, np.zeros_like(x)], -1),
        ids=np.asarray(ids, dtype=np.int64),
        kind="tags",
        dictionary=dictionary.lower(),
        feature_size=tag_size / modules,
    )


def image_target(path: str | Path, wMo: ArrayLike | None, size: tuple[float, float]) -> PlanarTarget:
    """A planar target textured with the image file at ``path`` (read as grayscale).

    ``size = (W, H)`` metres; the feature points are the image's four corners. The texture's
    aspect ratio is the file's; ``size`` may stretch it. A path that is not a regular file, or
    an image over :data:`~omniservo.imaging.image_files.MAX_IMAGE_PIXELS` pixels, is refused
    before decoding (:func:`~omniservo.imaging.image_files.read_gray_file`).
    """
    path = Path(path)
    try:
        texture = read_gray_file(path)
    except ImageFileError as exc:
        raise TargetError(f"{path}: cannot read the image file ({exc.reason})") from None
    if len(size) != 2:
        raise TargetError(f"size: expected (width_m, height_m), got {size!r}")
    W, H = _positive("size[0]", size[0]), _positive("size[1]", size[1])
    x = np.array([-W, W, W, -W]) / 2
    y = np.array([-H, -H, H, H]) / 2
    return PlanarTarget(
        texture=np.ascontiguousarray(texture),
        wMo=_pose(wMo),
        size=(W, H),
        corners_o=np.stack([x, y, np.zeros(4)], -1),
        ids=np.arange(4, dtype=np.int64),
        kind="image",
        feature_size=min(W, H),
    )


def plane_pose(origin_w: ArrayLike, normal_w: ArrayLike, x_axis_w: ArrayLike) -> Array:
    """``wMo (4, 4)`` of a target centred at ``origin_w`` whose printed side faces ``normal_w``.

    The printed side is seen from the ``z < 0`` side of ``o``, so ``z_o = −normal``; ``x_axis_w``
    (the texture's column direction) is projected onto the plane; ``y_o = z_o × x_o``.
    """
    n = np.asarray(normal_w, dtype=float)
    z = -n / np.linalg.norm(n)
    x = np.asarray(x_axis_w, dtype=float)
    x = x - z * (x @ z)
    nx = np.linalg.norm(x)
    if not nx > 1e-9:
        raise TargetError("x_axis_w: must not be parallel to the plane normal")
    x /= nx
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, np.cross(z, x), z
    T[:3, 3] = np.asarray(origin_w, dtype=float)
    return T
