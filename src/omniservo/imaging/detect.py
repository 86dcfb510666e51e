"""Detecting a target's feature points in one image: ArUco markers and checkerboards.

Every result is indexed by the target's K feature points (``target.ids``): ``pixels (K, 2)``
with NaN where a point was not measured, and a boolean mask ``(K,)``. Pixels follow OpenCV's
convention (pixel centres at integer coordinates), the one of :meth:`UnifiedCamera.project`,
so measured pixels compare directly with projections.

Markers are found by ``cv2.aruco.ArucoDetector``, checkerboards by
``cv2.findChessboardCorners`` (``cv2.findChessboardCornersSB`` as the fallback). A camera
whose image maps straight lines to straight lines is searched directly; the others are
searched in rectified views (:mod:`omniservo.imaging.views`). A view looks towards the
expected position of the target when one is given (``expected`` rays, e.g. the last tracked
points), otherwise the raw image is searched first and, failing that, a set of views covering
the camera's field of view. The corners found are refined in the raw image
(:mod:`omniservo.imaging.refine`). A target the raw image of a non-pinhole camera shows whole,
every marker refined, is as accurate as through a view (the refinement fits the sides on the
sphere, whatever the image's distortion): it is not searched again; one the raw image shows
only in part is searched again in the view rectified towards what was found.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import unit
from omniservo.imaging.charuco import detect_charuco
from omniservo.imaging.gray import TrackError, as_gray
from omniservo.imaging.refine import refine_quads, refine_saddles
from omniservo.imaging.targets import PlanarTarget, aruco_dictionary
from omniservo.imaging.views import (
    VirtualView,
    inside_image,
    is_rectilinear,
    predict_rays,
    scan_directions,
    view_towards,
    virtual_view,
)

Array = NDArray[np.float64]
Status = Literal["ok", "lost"]


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Detection:
    """Result of :func:`detect`.

    ``pixels (K, 2)``: raw-image pixels of the target's K feature points (NaN where not found);
    ``ids (K,)``: the target's labels; ``found (K,)``: mask of measured points; ``status``:
    ``"ok"`` with at least ``min_points`` points, else ``"lost"``; ``message``: one sentence;
    ``views``: the number of rectified views searched.
    """

    pixels: Array
    ids: NDArray[np.int64]
    found: NDArray[np.bool_]
    status: Status
    message: str
    views: int = 0

    @property
    def n_found(self) -> int:
        """Number of measured points."""
        return int(self.found.sum())


# ----------------------------------------------------------------------------- markers
@lru_cache(maxsize=8)
def _aruco_detector(dictionary: str) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # refined on the raw image below
    return cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)


def _find_tags(image: NDArray[np.uint8], dictionary: str, wanted: set[int]) -> dict[int, Array]:
    """Marker id → its four corners ``(4, 2)`` (OpenCV's order) in ``image``, for the ``wanted``
    ids found exactly once."""
    corners, ids, _ = _aruco_detector(dictionary).detectMarkers(image)
    if ids is None:
        return {}
    ids = ids.ravel()
    out: dict[int, Array] = {}
    for c, i in zip(corners, ids, strict=True):
        i = int(i)
        if i in wanted and int((ids == i).sum()) == 1:
            out[i] = np.asarray(c, dtype=float).reshape(4, 2)
    return out


def tag_geometry(target: PlanarTarget) -> tuple[NDArray[np.int64], int]:
    """The marker ids of a tag target (one per 4 corners, in order) and its modules per side."""
    tags = target.ids[::4] // 4
    return tags, int(aruco_dictionary(target.dictionary or "").markerSize) + 2


# ----------------------------------------------------------------------------- checkerboards
def _find_board(image: NDArray[np.uint8], rows: int, cols: int) -> Array | None:
    """Inner corners ``(rows·cols, 2)`` in the target's order (module docstring of targets), or
    None: found by OpenCV, then reordered by the colours of the squares."""
    found, c = cv2.findChessboardCorners(
        image, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        found, c = cv2.findChessboardCornersSB(image, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found or c is None:
        return None
    grid = np.asarray(c, dtype=float).reshape(rows, cols, 2)
    return _orient_board(image, grid)


def _orient_board(image: NDArray[np.uint8], grid: Array) -> Array | None:
    """Re-index the detected ``grid (rows, cols, 2)`` so that ``grid[r, c]`` is the board corner
    (r, c): among the grid's symmetries, the one whose cell colours match the board's (the
    cell between corners (r, c) and (r+1, c+1) is black where r + c is even); ties, which only
    a 180°-symmetric board has, go to a non-mirrored image, then to OpenCV's order."""
    rows, cols, _ = grid.shape
    cands = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    if rows == cols:
        cands += [np.swapaxes(g, 0, 1) for g in cands]
    parity = (np.add.outer(np.arange(rows - 1), np.arange(cols - 1)) % 2 == 0).ravel()
    img = image.astype(np.float32)
    scores, fronts = [], []
    for g in cands:
        centres = 0.25 * (g[:-1, :-1] + g[1:, :-1] + g[:-1, 1:] + g[1:, 1:]).reshape(-1, 2)
        val = cv2.remap(
            img,
            centres[:, :1].astype(np.float32),
            centres[:, 1:].astype(np.float32),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).ravel()
        scores.append(float(val[~parity].mean() - val[parity].mean()))
        du, dv = g[0, 1] - g[0, 0], g[1, 0] - g[0, 0]
        fronts.append(du[0] * dv[1] - du[1] * dv[0] > 0)
    best = max(scores)
    if not best > 0:
        return None
    tied = [k for k, sc in enumerate(scores) if sc >= best - 0.1 * abs(best)]
    front = [k for k in tied if fronts[k]]
    k = (front or tied)[0]
    return cands[k].reshape(-1, 2)


# ----------------------------------------------------------------------------- detection
def detect(
    image: ArrayLike,
    camera: UnifiedCamera,
    target: PlanarTarget,
    *,
    expected: ArrayLike | None = None,
    scan: bool = True,
    refine: bool = True,
    min_points: int = 4,
) -> Detection:
    """Detect ``target``'s feature points in the raw ``image`` of ``camera``.

    ``image``: ``(height, width)`` uint8 (colour is converted); ``expected``: optional rays or
    points ``(M, 3)`` in the camera frame where the target is expected (e.g. the last tracked
    points lifted, or ``target.corners_in(wMc)`` of a predicted pose) — the rectified search
    starts there; ``scan``: search views covering the whole field of view when nothing else
    finds the target (a target found only in part, or not refined, in the raw image of a
    non-pinhole camera is measured again in the view rectified towards it); ``refine``:
    sub-pixel refinement
    (:mod:`omniservo.imaging.refine`). Returns a :class:`Detection` over the target's K
    points; status ``"lost"`` below ``min_points``.
    """
    img = as_gray(image, camera)
    if target.kind == "image":
        raise TrackError(
            "target: an image target has no detectable features (use a tag grid or a checkerboard)"
        )
    straight = is_rectilinear(camera)
    views: list[VirtualView] = []
    if not straight and expected is not None:
        exp = np.asarray(expected, dtype=float).reshape(-1, 3)
        exp = exp[np.isfinite(exp).all(-1) & (np.linalg.norm(exp, axis=-1) > 0)]
        if exp.shape[0]:
            views.append(view_towards(camera, unit(exp)))
    if target.kind == "charuco":
        pixels, found, n_views, raw = detect_charuco(
            img, camera, target, views=views, scan=scan, refine=refine
        )
        settled = refine  # refined on the raw image resampled onto the board's plane
    else:
        find = _detect_tags if target.kind == "tags" else _detect_board
        pixels, found, n_views, raw, settled = find(img, camera, target, straight, views, scan, refine)
    found &= inside_image(camera, np.where(found[:, None], pixels, np.nan), margin=0.0)
    pixels = np.where(found[:, None], pixels, np.nan)
    n = int(found.sum())
    if n and raw and not n_views and not straight and expected is None and not (settled and found.all()):
        # The raw image of a non-pinhole camera may miss markers its distortion bends, and its
        # detector's corners are off by tenths of a pixel there: unless every point was found
        # and refined in the raw image (then as accurate as through a view), the target is
        # measured again in the view rectified towards what was found.
        again = detect(
            img, camera, target, expected=camera.lift(pixels[found]), scan=False, refine=refine,
            min_points=min_points,
        )  # fmt: skip
        if again.n_found >= n:
            return again
    places = (["the raw image"] if raw else []) + (
        [f"{n_views} rectified view{'s' if n_views > 1 else ''}"] if n_views else []
    )
    where = " and ".join(places)
    if n >= min_points:
        msg = f"detected {n}/{target.n_points} points in {where}"
        status: Status = "ok"
    elif n == 0:
        msg = f"target not found: no {_what(target)} detected in {where}"
        status = "lost"
    else:
        msg = f"target lost: only {n}/{target.n_points} points detected in {where} (fewer than {min_points})"
        status = "lost"
    return Detection(pixels, target.ids.copy(), found, status, msg, n_views)


def _what(target: PlanarTarget) -> str:
    if target.kind == "charuco":
        return f"{target.pattern} ChArUco board"
    return f"marker of {target.dictionary}" if target.kind == "tags" else f"{target.pattern} checkerboard"


def _detect_tags(
    img: NDArray[np.uint8],
    camera: UnifiedCamera,
    target: PlanarTarget,
    straight: bool,
    views: list[VirtualView],
    scan: bool,
    refine: bool,
) -> tuple[Array, NDArray[np.bool_], int, bool, bool]:
    """Marker corners ``(K, 2)``, found mask ``(K,)``, views searched, raw image searched, and
    whether every marker found was refined."""
    tags, modules = tag_geometry(target)
    wanted = {int(t) for t in tags}
    dictionary = target.dictionary or ""
    quads: dict[int, Array] = {}
    centred: dict[int, float] = {}  # distance of the tag from its view's centre (fraction of the side)
    used = 0

    def search(view: VirtualView) -> None:
        nonlocal used
        used += 1
        found = _find_tags(view.rectify(img), dictionary, wanted)
        size = view.pinhole.width or 1
        for i, q in found.items():
            off = float(np.linalg.norm(q.mean(0) - view.pinhole.cx)) / size
            raw, vis = view.to_source(q)
            if vis.all() and (i not in quads or off < centred[i]):
                quads[i], centred[i] = raw, off

    for view in views:
        search(view)
    raw = len(quads) < len(wanted)
    if raw:
        for i, q in _find_tags(img, dictionary, wanted).items():
            if i not in quads:
                quads[i], centred[i] = q, 1.0
    index = {int(t): k for k, t in enumerate(tags)}

    def towards_whole_target() -> None:
        """Search a view covering the whole target, predicted from the markers found so far."""
        pixels = np.full((target.n_points, 2), np.nan)
        for i, q in quads.items():
            pixels[4 * index[i] : 4 * index[i] + 4] = q
        pred = predict_rays(camera, target, pixels, np.isfinite(pixels).all(-1))
        if pred is not None:
            pred = pred[np.isfinite(pred).all(-1)]
            if pred.shape[0]:
                search(view_towards(camera, pred))

    if not straight and len(quads) < len(wanted):
        if quads and not views:
            towards_whole_target()
        elif not quads and scan:
            for d in scan_directions(camera):
                search(virtual_view(camera, d))
                if len(quads) == len(wanted):
                    break
            if quads and len(quads) < len(wanted):
                towards_whole_target()
    pixels = np.full((target.n_points, 2), np.nan)
    found = np.zeros(target.n_points, dtype=bool)
    if not quads:
        return pixels, found, used, raw, False
    order = sorted(quads)
    Q = np.stack([quads[i] for i in order])
    settled = False
    if refine:
        Q, ok = refine_quads(img, camera, Q, modules)
        settled = bool(ok.all())
    for i, q in zip(order, Q, strict=True):
        k = index[i]
        pixels[4 * k : 4 * k + 4] = q
        found[4 * k : 4 * k + 4] = True
    return pixels, found, used, raw, settled


def _detect_board(
    img: NDArray[np.uint8],
    camera: UnifiedCamera,
    target: PlanarTarget,
    straight: bool,
    views: list[VirtualView],
    scan: bool,
    refine: bool,
) -> tuple[Array, NDArray[np.bool_], int, bool, bool]:
    """Board corners ``(K, 2)``, found mask ``(K,)``, views searched, raw image searched, and
    whether the corners were refined."""
    rows, cols = target.pattern or (0, 0)
    corners: Array | None = None
    used, raw = 0, False
    candidates: list[VirtualView | None] = [*views, None]
    for view in candidates:
        if view is None:
            raw = True
            corners = _find_board(img, rows, cols)
        else:
            used += 1
            c = _find_board(view.rectify(img), rows, cols)
            if c is not None:
                mapped, vis = view.to_source(c)
                corners = mapped if vis.all() else None
        if corners is not None:
            break
    if corners is None and not straight and scan and not views:
        for d in scan_directions(camera):
            view = virtual_view(camera, d)
            used += 1
            c = _find_board(view.rectify(img), rows, cols)
            if c is not None:
                mapped, vis = view.to_source(c)
                if vis.all():
                    corners = mapped
                    break
    pixels = np.full((target.n_points, 2), np.nan)
    found = np.zeros(target.n_points, dtype=bool)
    if corners is None:
        return pixels, found, used, raw, False
    if refine:
        corners = refine_saddles(img, corners)
    return corners, np.ones(target.n_points, dtype=bool), used, raw, refine
