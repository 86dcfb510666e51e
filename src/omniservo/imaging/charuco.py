"""ChArUco boards: the target (a chessboard with markers in its white squares) and its detection
through any central camera.

**Board.** :func:`charuco_board` builds OpenCV's ``cv2.aruco.CharucoBoard`` of ``rows × cols``
*squares* (OpenCV's count for ChArUco boards; the chessboard has ``(rows − 1) × (cols − 1)``
inner corners) and draws its texture with ``CharucoBoard.generateImage``. OpenCV's board
frame has its origin at the board's top-left outer corner, x along the columns and y along the
rows of the printed image; the target frame ``o`` of :mod:`omniservo.imaging.targets` is the
same frame moved to the board's centre, so a corner's ``(x, y)`` in ``o`` is OpenCV's minus
``(cols · square / 2, rows · square / 2)``. The feature points are the chessboard's inner
corners, labelled by OpenCV's ChArUco corner ids (row-major from the ``(−x, −y)`` corner:
``r · (cols − 1) + c``). OpenCV ≥ 4.6 draws even row counts differently from older releases
and from some third-party generators (``CharucoBoard.setLegacyPattern``); the boards here are
the current pattern.

**Detection** (:func:`detect_charuco`). ``cv2.aruco.CharucoDetector`` finds the markers and
interpolates the chessboard corners between them. A camera whose image maps straight lines
to straight lines (:func:`omniservo.imaging.views.is_rectilinear`) is searched directly; the
others are searched in rectified views (:mod:`omniservo.imaging.views`): towards the expected
rays when given, else the raw image, else a set of views covering the field of view, then a
view covering the whole board predicted from what was found. Corners found in a view are
carried back to the raw image (:meth:`~omniservo.imaging.views.VirtualView.to_source`); where a
corner is found in several views, the one nearest its view's centre is kept. Every corner is a
chessboard saddle and is refined as one (:func:`refine_charuco_corners`), on the raw image
resampled on the board's plane, in a window that leaves the markers out. It is written here
rather than reusing :func:`omniservo.imaging.refine.refine_saddles` as checkerboards do: that
window (a third of a square) takes in the markers' edges, which on rendered boards moved the
corners by 0.2–0.5 px (median), against 0.01–0.02 px here.

Pixels follow OpenCV's convention (pixel centres at integer coordinates), the one of
:meth:`UnifiedCamera.project`.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import unit
from omniservo.imaging.gray import TrackError, as_gray
from omniservo.imaging.targets import (
    PlanarTarget,
    TargetError,
    _count,
    _pose,
    _positive,
    aruco_dictionary,
)
from omniservo.imaging.views import (
    VirtualView,
    inside_image,
    is_rectilinear,
    predict_rays,
    scan_directions,
    view_basis,
    view_towards,
    virtual_view,
)

Array = NDArray[np.float64]

DEFAULT_DICTIONARY = "aruco_5x5_100"
"""The marker dictionary of a ChArUco board when none is named (OpenCV's ``DICT_5X5_100``)."""


# ----------------------------------------------------------------------------- the board
def _opencv_board(
    rows: int, cols: int, square: float, marker: float, dictionary: str
) -> cv2.aruco.CharucoBoard:
    return cv2.aruco.CharucoBoard((cols, rows), square, marker, aruco_dictionary(dictionary))


def charuco_board(
    rows: int,
    cols: int,
    square: float,
    marker: float,
    dictionary: str = DEFAULT_DICTIONARY,
    wMo: ArrayLike | None = None,
    margin: float | None = None,
    px_per_square: int | None = None,
) -> PlanarTarget:
    """A ChArUco board of ``rows × cols`` squares of ``square`` metres, with markers of
    ``marker`` metres (their black border included) from OpenCV's ``dictionary`` in the white
    squares (module docstring: frame, corner ids).

    The feature points are the ``(rows − 1) · (cols − 1)`` inner chessboard corners,
    ``corners_o (K, 3)`` metres in frame ``o`` (``z = 0``), ``ids (K,)`` OpenCV's ChArUco corner
    ids; ``pattern = (rows, cols)`` (squares); ``feature_size`` is the white gap between a
    marker and its square's side, ``(square − marker) / 2``, the largest saddle neighbourhood
    free of marker edges. ``margin``: the white border (metres, default one square, rounded to
    whole texels); ``px_per_square``: texels per square (default: at least 8 per marker module
    and at least 64), so the corners lie exactly on texel boundaries.
    """
    rows, cols = _count("rows", rows, 2), _count("cols", cols, 2)
    if rows * cols < 6:
        raise TargetError(f"rows, cols: a ChArUco board needs at least 2x3 squares, got {rows}x{cols}")
    square = _positive("square", square)
    marker = _positive("marker", marker)
    if not marker < square:
        raise TargetError(
            f"marker: the marker side must be smaller than the square side {square:g}, got {marker!r}"
        )
    dic = aruco_dictionary(dictionary)
    n_markers = (rows * cols) // 2
    available = int(dic.bytesList.shape[0])
    if n_markers > available:
        raise TargetError(
            f"dictionary: {dictionary!r} has {available} markers, "
            f"a {rows}x{cols} ChArUco board needs {n_markers}"
        )
    modules = int(dic.markerSize) + 2
    if px_per_square is None:
        px = max(64, math.ceil(8 * modules * square / marker))
    else:
        px = _count("px_per_square", px_per_square, 8)
    if (square - marker) / 2 * px / square < 1.0:
        raise TargetError(
            f"marker: the gap between a marker and its square's side is under one texel "
            f"at {px} texels per square"
        )
    texel = square / px
    margin_px = px if margin is None else round(_positive("margin", margin) / texel)
    board = _opencv_board(rows, cols, square, marker, dictionary)
    inner = board.generateImage((cols * px, rows * px), marginSize=0, borderBits=1)
    texture = cast(  # cv2's stubs drop the dtype, which copyMakeBorder keeps
        NDArray[np.uint8],
        cv2.copyMakeBorder(inner, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255),
    )
    h, w = texture.shape
    # OpenCV's corner r · (cols − 1) + c is at ((c + 1) · square, (r + 1) · square) from the
    # board's top-left corner (getChessboardCorners, in float32: recomputed here in float64)
    r, c = np.meshgrid(np.arange(1, rows), np.arange(1, cols), indexing="ij")
    xy = np.stack([(c.ravel() - 0.5 * cols) * square, (r.ravel() - 0.5 * rows) * square], -1)
    return PlanarTarget(
        texture=np.ascontiguousarray(texture),
        wMo=_pose(wMo),
        size=(w * texel, h * texel),
        corners_o=np.concatenate([xy, np.zeros((xy.shape[0], 1))], -1),
        ids=np.arange(xy.shape[0], dtype=np.int64),
        kind="charuco",
        dictionary=dictionary.lower(),
        pattern=(rows, cols),
        feature_size=0.5 * (square - marker),
    )


def charuco_geometry(target: PlanarTarget) -> tuple[int, int, float, float]:
    """``(rows, cols, square, marker)`` of a ChArUco target (squares, metres), recovered from
    its corners and its ``feature_size``."""
    if target.kind != "charuco" or target.pattern is None:
        raise TargetError(f"target: expected a ChArUco board, got a {target.kind} target")
    rows, cols = target.pattern
    # corners 0 and 1 are neighbours: along a row, or (one corner per row) along the column
    square = float(np.linalg.norm(target.corners_o[1] - target.corners_o[0]))
    return rows, cols, square, square - 2.0 * target.feature_size


# ----------------------------------------------------------------------------- refinement
SADDLE_ITERATIONS = 3
"""Re-samplings of the plane around each corner in :func:`refine_charuco_corners`."""
MAX_ARM_PX = 20
"""The longest arm (raw pixels) of the cross-shaped window of :func:`refine_charuco_corners`."""


def _gnomonic_homography(
    camera: UnifiedCamera, target: PlanarTarget, pixels: Array, ids: NDArray[np.int64]
) -> tuple[Array, Array, Array, Array] | None:
    """The plane's homography ``H (3, 3)`` from ``(x, y)`` in frame ``o`` (metres) to a gnomonic
    view of the rays (centre ``d``, basis ``e1, e2``), least squares over the measured corners;
    None when a ray is more than about 87° from the view's centre or the fit fails."""
    rays = camera.lift(pixels)
    if not np.isfinite(rays).all():
        return None
    d = unit(rays.mean(0))
    e1, e2 = view_basis(d)
    cz = rays @ d
    if not (cz > 0.05).all():
        return None
    g = np.stack([rays @ e1, rays @ e2], -1) / cz[:, None]
    H, _ = cv2.findHomography(target.corners_o[ids, :2], g, 0)
    if H is None or not np.isfinite(H).all():
        return None
    return np.asarray(H, dtype=float), d, e1, e2


def refine_charuco_corners(
    image: NDArray[np.uint8], camera: UnifiedCamera, target: PlanarTarget, pixels: ArrayLike, ids: ArrayLike
) -> Array:
    """Sub-pixel ChArUco corners: ``pixels (N, 2)`` (raw image, N ≥ 4) of the corners ``ids
    (N,)`` of ``target``, refined as chessboard saddles; returns ``(N, 2)``.

    A saddle ``q`` is where every image gradient ``g_i`` of its neighbourhood is orthogonal to
    ``q − p_i``: ``(Σ w_i g_i g_iᵀ) q = Σ w_i g_i g_iᵀ p_i`` (Förstner and Gülch 1987, the
    principle of ``cv2.cornerSubPix`` and :func:`omniservo.imaging.refine.refine_saddles`).
    Two things differ from ``refine_saddles``, which on a ChArUco board is biased by tenths
    of a pixel: the neighbourhood is resampled from the raw image on the board's plane (the
    plane's homography in a gnomonic view of the lifted rays, exact for a central camera, so
    the chessboard's lines are straight and orthogonal there whatever the lens), one sample
    per raw pixel; and the weights keep only the cross-shaped band along the two chessboard
    lines through the corner, narrower than the white gap between a marker and its square's
    side (``target.feature_size``), so that no marker edge enters. A corner keeps its input
    where the board is too small in the image for a band of one pixel, where the fit is
    singular or moves it by more than the arm of the window.
    """
    uv = np.array(pixels, dtype=float).reshape(-1, 2)
    idx = np.asarray(ids, dtype=np.int64).ravel()
    if uv.shape[0] < 4:
        return uv
    fit = _gnomonic_homography(camera, target, uv, idx)
    if fit is None:
        return uv
    H, d, e1, e2 = fit

    def to_raw(xy: Array) -> Array:
        h = np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], -1) @ H.T
        with np.errstate(divide="ignore", invalid="ignore"):
            gx, gy = h[..., :1] / h[..., 2:], h[..., 1:2] / h[..., 2:]
        return camera.project(d + gx * e1 + gy * e2)

    xy = target.corners_o[idx, :2]
    eps = 1e-4 * float(np.linalg.norm(target.corners_o[1] - target.corners_o[0]))
    du = np.linalg.norm(to_raw(xy + [eps, 0.0]) - to_raw(xy), axis=-1) / eps
    dv = np.linalg.norm(to_raw(xy + [0.0, eps]) - to_raw(xy), axis=-1) / eps
    scale = np.sqrt(du * dv)
    scale = scale[np.isfinite(scale)]
    if not scale.size:
        return uv
    ppm = float(np.median(scale))  # raw pixels per metre on the plane near the corners
    square = float(np.linalg.norm(target.corners_o[1] - target.corners_o[0]))
    band = target.feature_size * ppm - 2.0  # half-width of the band (samples): the blur of a marker's
    # edge and the gradient's stencil reach about two samples from it
    arm = int(min(MAX_ARM_PX, 0.45 * square * ppm))
    if band < 1.0 or arm < 3:
        return uv
    o = np.arange(-arm, arm + 1, dtype=float)
    ox, oy = np.meshgrid(o, o)
    w0 = ((np.abs(ox) <= band) | (np.abs(oy) <= band)) * np.exp(-(ox**2 + oy**2) / (0.5 * arm**2))
    w0[0, :] = w0[-1, :] = w0[:, 0] = w0[:, -1] = 0.0  # np.gradient is one-sided there
    step = 1.0 / ppm
    est = xy.copy()
    ok = np.ones(idx.size, dtype=bool)
    h_img, w_img = image.shape
    for _ in range(SADDLE_ITERATIONS):
        m = to_raw(est[:, None, None, :] + step * np.stack([ox, oy], -1)[None])  # (N, P, P, 2)
        inside = np.isfinite(m).all(-1) & (m[..., 0] >= 0) & (m[..., 0] <= w_img - 1)
        inside &= (m[..., 1] >= 0) & (m[..., 1] <= h_img - 1)
        flat = np.where(inside[..., None], m, -1.0).astype(np.float32).reshape(-1, 2 * arm + 1, 2)
        patch = cv2.remap(
            image, np.ascontiguousarray(flat[..., 0]), np.ascontiguousarray(flat[..., 1]), cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).astype(float).reshape(m.shape[:3])  # fmt: skip
        gy, gx = np.gradient(patch, axis=(1, 2))
        w = w0[None] * inside
        a, b, c = (w * gx * gx).sum((1, 2)), (w * gx * gy).sum((1, 2)), (w * gy * gy).sum((1, 2))
        rx = (w * (gx * gx * ox + gx * gy * oy)).sum((1, 2))
        ry = (w * (gx * gy * ox + gy * gy * oy)).sum((1, 2))
        det = a * c - b * b
        good = det > 1e-9 * np.maximum(a * c, 1e-300)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.stack([(c * rx - b * ry) / det, (a * ry - b * rx) / det], -1)
        good &= np.isfinite(q).all(-1)
        est = np.where(good[:, None], est + step * np.nan_to_num(q), est)
        ok &= good
    out = to_raw(est)
    moved = np.linalg.norm(out - uv, axis=-1)
    keep = ok & np.isfinite(out).all(-1) & (moved < arm)
    return np.where(keep[:, None], out, uv)


# ----------------------------------------------------------------------------- detection
@lru_cache(maxsize=8)
def _detector(
    rows: int, cols: int, square: float, marker: float, dictionary: str
) -> cv2.aruco.CharucoDetector:
    board = _opencv_board(rows, cols, square, marker, dictionary)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # the corners are refined on the raw image
    return cv2.aruco.CharucoDetector(board, cv2.aruco.CharucoParameters(), params)


def _find_corners(image: NDArray[np.uint8], target: PlanarTarget) -> dict[int, Array]:
    """ChArUco corner id → its pixel ``(2,)`` in ``image``, for the ids of ``target``."""
    rows, cols, square, marker = charuco_geometry(target)
    det = _detector(rows, cols, round(square, 12), round(marker, 12), target.dictionary or DEFAULT_DICTIONARY)
    corners, ids, _, _ = det.detectBoard(image)
    if ids is None or corners is None or len(ids) == 0:
        return {}
    pts = np.asarray(corners, dtype=float).reshape(-1, 2)
    return {
        int(i): p for i, p in zip(np.asarray(ids).ravel(), pts, strict=True) if 0 <= int(i) < target.n_points
    }


def detect_charuco(
    image: ArrayLike,
    camera: UnifiedCamera,
    target: PlanarTarget,
    *,
    views: list[VirtualView] | None = None,
    expected: ArrayLike | None = None,
    scan: bool = True,
    refine: bool = True,
) -> tuple[Array, NDArray[np.bool_], int, bool]:
    """The ChArUco corners of ``target`` in the raw ``image`` of ``camera`` (module docstring).

    ``image``: ``(height, width)`` uint8 (colour is converted); ``views``: rectified views to
    search first (as :func:`omniservo.imaging.detect.detect` builds them); ``expected``: rays
    or points ``(M, 3)`` in the camera frame where the board is expected, which add a view
    towards them; ``scan``: search views covering the field of view when neither finds the
    board; ``refine``: saddle refinement (:func:`refine_charuco_corners`). Returns the raw-image ``pixels (K,
    2)`` of the target's K corners (NaN where not found), the mask ``found (K,)`` (corners
    measured inside the image), the number of rectified views searched and whether the raw
    image was searched — the convention of :mod:`omniservo.imaging.detect`.
    """
    if target.kind != "charuco":
        raise TrackError(f"target: expected a ChArUco board, got a {target.kind} target")
    img = as_gray(image, camera)
    straight = is_rectilinear(camera)
    todo: list[VirtualView] = [] if straight else list(views or [])
    if not straight and expected is not None:
        exp = np.asarray(expected, dtype=float).reshape(-1, 3)
        exp = exp[np.isfinite(exp).all(-1) & (np.linalg.norm(exp, axis=-1) > 0)]
        if exp.shape[0]:
            todo.append(view_towards(camera, unit(exp)))
    points: dict[int, Array] = {}
    centred: dict[int, float] = {}  # distance from its view's centre, as a fraction of the side
    used = 0

    def search(view: VirtualView) -> None:
        nonlocal used
        used += 1
        side = view.pinhole.width or 1
        found = _find_corners(view.rectify(img), target)
        if not found:
            return
        order = sorted(found)
        uv = np.stack([found[i] for i in order])
        raw_uv, vis = view.to_source(uv)
        off = np.linalg.norm(uv - view.pinhole.cx, axis=-1) / side
        for k, i in enumerate(order):
            if vis[k] and (i not in points or off[k] < centred[i]):
                points[i], centred[i] = raw_uv[k], float(off[k])

    for view in todo:
        search(view)
    raw = len(points) < target.n_points
    if raw:
        for i, p in _find_corners(img, target).items():
            if i not in points:
                points[i], centred[i] = p, 1.0
    if not straight and len(points) < target.n_points:
        if not points and scan and not todo:
            for d in scan_directions(camera):
                search(virtual_view(camera, d))
                if len(points) == target.n_points:
                    break
        if points and len(points) < target.n_points:
            # A view towards the whole board, predicted from the corners found so far, sees
            # the corners the raw image (bent squares) or the scanning views (cut) missed.
            pixels = np.full((target.n_points, 2), np.nan)
            for i, p in points.items():
                pixels[i] = p
            pred = predict_rays(camera, target, pixels, np.isfinite(pixels).all(-1))
            if pred is not None and np.isfinite(pred).all(-1).any():
                centred = dict.fromkeys(centred, 1.0)  # the whole-board view wins
                search(view_towards(camera, pred[np.isfinite(pred).all(-1)]))
    pixels = np.full((target.n_points, 2), np.nan)
    found = np.zeros(target.n_points, dtype=bool)
    for i, p in points.items():
        pixels[i], found[i] = p, True
    found &= inside_image(camera, pixels, margin=0.0)
    if refine and int(found.sum()) >= 4:
        pixels[found] = refine_charuco_corners(img, camera, target, pixels[found], target.ids[found])
        found &= inside_image(camera, pixels, margin=0.0)
    pixels[~found] = np.nan
    return pixels, found, used, raw
