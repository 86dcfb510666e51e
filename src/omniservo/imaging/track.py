"""Tracking a target's feature points frame by frame: :class:`Tracker` and its :class:`Measurement`.

Pyramidal Lucas–Kanade between consecutive frames (``cv2.calcOpticalFlowPyrLK``, on the
region around the points) with a forward–backward check — the pyramid only as deep as the
last frame's motion needs (a fast camera moves the points by a few pixels a frame, and every
level costs as much as the image's own), all levels again whenever that loses or over-moves a
point — then the same refinement as after a
detection (:mod:`omniservo.imaging.refine`, for the markers whose four corners are tracked:
KLT alone drifts by about a pixel in 20 frames of rotating markers, the refinement holds the
corners at a few hundredths), an outlier test against the known plane, and re-detection
(:func:`omniservo.imaging.detect.detect`) when too few points remain, every N frames, or while
points are missing.

The outlier test runs every frame, so it uses OpenCV's compiled RANSAC
(``cv2.findHomography``, ~0.1 ms) rather than the batch-oriented
:func:`omniservo.estimation.homography.ransac_homography` (a few ms for one small set): the
lifted rays are projected centrally onto the plane tangent to the sphere at their mean
direction — a gnomonic view, in which the target plane still maps by a homography whatever
the camera model — and fitted against the target's plane coordinates.

Results are indexed by the target's K feature points (``target.ids``); pixels follow OpenCV's
convention (pixel centres at integer coordinates), the one of :meth:`UnifiedCamera.project`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.imaging.detect import Status, TrackError, as_gray, detect, tag_geometry
from omniservo.imaging.refine import refine_quads, refine_saddles
from omniservo.imaging.targets import PlanarTarget
from omniservo.imaging.views import gnomonic, inside_image, median, predict_rays, radians_per_pixel

Array = NDArray[np.float64]

__all__ = ["Measurement", "TrackError", "Tracker"]


@dataclass(frozen=True)
class Measurement:
    """One frame's measurement by :class:`Tracker`, indexed by the target's K feature points.

    ``pixels (K, 2)`` raw-image pixels and ``rays (K, 3)`` unit viewing rays (camera frame,
    ``camera.lift``), NaN where not visible; ``ids (K,)`` the target's labels; ``visible (K,)``
    the mask of measured points; ``status`` ``"ok"`` or ``"lost"``; ``message`` one sentence;
    ``redetected``: whether this frame ran a detection; ``frame``: 0-based frame index.
    """

    pixels: Array
    rays: Array
    ids: NDArray[np.int64]
    visible: NDArray[np.bool_]
    status: Status
    message: str
    redetected: bool
    frame: int

    @property
    def n_visible(self) -> int:
        """Number of measured points."""
        return int(self.visible.sum())


class Tracker:
    """Frame-by-frame measurement of a target's feature points (module docstring).

    ``Tracker(camera, target)`` then ``tracker.update(image) -> Measurement`` per frame, in
    order. Options: ``redetect_every`` (frames; 0: only when needed), ``min_fraction`` (re-detect
    when fewer than this fraction of the points measured at the last detection are still
    tracked), ``recover_every`` (frames; while some of the target's points are not tracked, try
    a detection this often to pick them up again, e.g. as the target re-enters the view; 0:
    never), ``min_points`` (below: status ``"lost"``), ``window`` (KLT window side, pixels),
    ``levels`` (pyramid levels above the image, at most: fewer while the points move little),
    ``fb_threshold`` (forward–backward error, pixels), ``outlier_px`` (RANSAC threshold,
    pixels; 0 disables the check), ``refine`` (sub-pixel refinement after KLT).
    """

    def __init__(
        self,
        camera: UnifiedCamera,
        target: PlanarTarget,
        *,
        redetect_every: int = 0,
        min_fraction: float = 0.5,
        recover_every: int = 10,
        min_points: int = 4,
        window: int = 21,
        levels: int = 3,
        fb_threshold: float = 0.5,
        outlier_px: float = 2.0,
        refine: bool = True,
    ) -> None:
        if camera.width is None or camera.height is None:
            raise TrackError("camera: tracking needs the image size (width and height in pixels)")
        if target.kind == "image":
            raise TrackError(
                "target: an image target has no detectable features (use a tag grid or a checkerboard)"
            )
        if not (isinstance(redetect_every, int) and redetect_every >= 0):
            raise TrackError(f"redetect_every: expected an integer >= 0, got {redetect_every!r}")
        if not (isinstance(recover_every, int) and recover_every >= 0):
            raise TrackError(f"recover_every: expected an integer >= 0, got {recover_every!r}")
        if not 0.0 <= min_fraction <= 1.0:
            raise TrackError(f"min_fraction: expected a value in [0, 1], got {min_fraction!r}")
        if not (isinstance(min_points, int) and min_points >= 1):
            raise TrackError(f"min_points: expected an integer >= 1, got {min_points!r}")
        if not (isinstance(window, int) and window >= 5):
            raise TrackError(f"window: expected an integer >= 5, got {window!r}")
        self.camera = camera
        self.target = target
        self.redetect_every = redetect_every
        self.min_fraction = float(min_fraction)
        self.recover_every = recover_every
        self.min_points = min_points
        self.window = window
        self.levels = int(levels)
        self.fb_threshold = float(fb_threshold)
        self.outlier_px = float(outlier_px)
        self.refine = refine
        self._plane_xy = self._plane_coordinates(target)
        self._tags = target.kind == "tags"
        if self._tags:
            self._modules = tag_geometry(target)[1]
        self.reset()

    @staticmethod
    def _plane_coordinates(target: PlanarTarget) -> Array:
        """The target's points ``(K, 2)`` in its plane, scaled by half its larger side."""
        return np.ascontiguousarray(target.corners_o[:, :2] / (0.5 * max(target.size)))

    def reset(self) -> None:
        """Forget the tracks: the next :meth:`update` detects from scratch."""
        K = self.target.n_points
        self._frame = -1
        self._prev: NDArray[np.uint8] | None = None
        self._pts = np.full((K, 2), np.nan)
        self._vis = np.zeros(K, dtype=bool)
        self._since = 0
        self._ref_count = 0
        self._last_seen: tuple[Array, NDArray[np.bool_], Array] | None = None
        self._motion: float | None = None  # largest miss of the last frame's guess, pixels
        self._flow = np.full((K, 2), np.nan)  # each point's motion over the last tracked frame, pixels

    @property
    def frame(self) -> int:
        """Index of the last processed frame (−1 before the first)."""
        return self._frame

    def initialize(
        self, image: ArrayLike, pixels: ArrayLike, visible: ArrayLike | None = None
    ) -> Measurement:
        """Start tracking from given pixels ``(K, 2)`` of the target's points in ``image``
        (``visible (K,)``: which of them are valid; default: the finite ones), instead of a
        detection; counts as a frame."""
        img = as_gray(image, self.camera)
        pts = np.array(pixels, dtype=float).reshape(self.target.n_points, 2)
        vis = np.isfinite(pts).all(-1) if visible is None else np.asarray(visible, dtype=bool).copy()
        vis &= inside_image(self.camera, np.where(vis[:, None], pts, np.nan), margin=0.0)
        self._frame += 1
        self._prev = img
        return self._commit(pts, vis, "initialised", redetected=False, detection=True)

    def update(self, image: ArrayLike) -> Measurement:
        """Measure the target in the next frame ``image (height, width) uint8``.

        Tracks the points of the previous frame; detects (with the tracked points, or the
        last known ones, as the expected position) on the first frame, after the target was
        lost, when fewer than ``min_fraction`` of the points of the last detection remain,
        every ``redetect_every`` frames, and every ``recover_every`` frames while points are
        missing. Detected points replace tracked ones; tracked points the detector missed are
        kept if they agree with the others.
        """
        img = as_gray(image, self.camera)
        self._frame += 1
        K = self.target.n_points
        pts, vis = np.full_like(self._pts, np.nan), np.zeros_like(self._vis)
        notes: list[str] = []
        need = True
        if self._prev is not None and self._vis.any():
            pts, vis, lost_fb = self._klt(self._prev, img)
            if self.refine and vis.any():
                pts, vis = self._refine(img, pts, vis)
            vis, rejected = self._consistent(pts, vis)
            n = int(vis.sum())
            notes.append(f"tracked {n}/{K} points (KLT)")
            if lost_fb:
                notes.append(f"{lost_fb} lost")
            if rejected:
                notes.append(f"{rejected} rejected as outliers")
            self._since += 1
            need = (
                n < max(self.min_points, math.ceil(self.min_fraction * self._ref_count))
                or (self.redetect_every > 0 and self._since >= self.redetect_every)
                or (self.recover_every > 0 and n < K and self._since >= self.recover_every)
            )
        self._prev = img
        if not need:
            return self._commit(pts, vis, ", ".join(notes), redetected=False)
        expected = predict_rays(self.camera, self.target, pts, vis) if vis.any() else self._last_rays()
        det = detect(img, self.camera, self.target, expected=expected, min_points=self.min_points)
        merged = np.where(det.found[:, None], det.pixels, pts)
        mvis, rejected = self._consistent(merged, det.found | vis)
        if det.n_found > 0 and int(mvis.sum()) >= self.min_points:
            text = det.message + (f", {rejected} rejected as outliers" if rejected else "")
            kept = int((mvis & ~det.found).sum())
            if kept:
                text += f", {kept} kept from tracking"
            return self._commit(merged, mvis, text, redetected=True, detection=True)
        if int(vis.sum()) >= self.min_points:
            text = ", ".join([*notes, "re-detection failed: " + det.message])
            return self._commit(pts, vis, text, redetected=True, detection=True)
        return self._commit(pts, np.zeros_like(vis), det.message, redetected=True, detection=True)

    # ------------------------------------------------------------------ steps
    def _klt(self, prev: NDArray[np.uint8], img: NDArray[np.uint8]) -> tuple[Array, NDArray[np.bool_], int]:
        """Forward–backward pyramidal KLT of the visible points, on the region around them.

        Each point's search starts at its position plus its motion over the last tracked frame
        (constant image velocity; its position after a detection). The pyramid is as deep as
        the last frame's miss of that guess needs (:meth:`_pyramid_levels`); when that shallower
        pyramid loses a point or finds one farther from its guess than it can follow, the frame
        is tracked again with all ``levels``."""
        idx = np.flatnonzero(self._vis)
        p0 = self._pts[idx]
        flow = self._flow[idx]
        guess = p0 + np.where(np.isfinite(flow), flow, 0.0)  # constant image velocity
        levels = self._pyramid_levels()
        p1, good, moved = self._lucas_kanade(prev, img, p0, levels, guess)
        if levels < self.levels and not (good.all() and moved <= self._follows(levels)):
            p1, good, moved = self._lucas_kanade(prev, img, p0, self.levels, guess)
        self._motion = moved if good.any() else None
        self._flow = np.full_like(self._flow, np.nan)
        self._flow[idx[good]] = p1[good] - p0[good]
        good &= inside_image(self.camera, np.where(good[:, None], p1, np.nan))
        pts = np.full_like(self._pts, np.nan)
        vis = np.zeros_like(self._vis)
        pts[idx[good]] = p1[good]
        vis[idx[good]] = True
        return pts, vis, int((~good).sum())

    def _follows(self, levels: int) -> float:
        """The motion (pixels per frame) a pyramid of ``levels`` levels above the image is
        trusted to follow: a quarter of the window at its coarsest level."""
        return 0.25 * self.window * 2.0**levels

    def _pyramid_levels(self) -> int:
        """Pyramid levels for this frame: the fewest that follow 1.5 times the last frame's
        largest miss of its guess plus a pixel (room for the motion to change between frames;
        a larger change is caught by :meth:`_klt`), at most ``levels``; all of them after a
        detection, when the motion is unknown."""
        if self._motion is None:
            return self.levels
        need = 1.5 * self._motion + 1.0
        levels = 0
        while levels < self.levels and self._follows(levels) < need:
            levels += 1
        return levels

    def _lucas_kanade(
        self, prev: NDArray[np.uint8], img: NDArray[np.uint8], p0: Array, levels: int, guess: Array
    ) -> tuple[Array, NDArray[np.bool_], float]:
        """Points ``p0 (N, 2)`` of ``prev`` tracked into ``img`` with ``levels`` pyramid levels,
        forward (each search starting at ``guess (N, 2)``) then backward: ``p1 (N, 2)``, the mask
        ``(N,)`` of the points tracked both ways within ``fb_threshold`` of their start, and the
        largest distance of those from their guess (pixels).

        The backward pass has to follow the motion the forward pass measured, no more: it runs
        on the fewest levels that follow it, and again on ``levels`` if that loses a point."""
        margin = self.window * (1 + levels)
        h, w = img.shape
        both = np.concatenate([p0, guess])
        x0, y0 = (max(0, int(v) - margin) for v in both.min(0))
        x1, y1 = (int(v) + margin for v in both.max(0))
        x1, y1 = min(w, x1), min(h, y1)
        origin = np.array([x0, y0], dtype=float)
        a, b = prev[y0:y1, x0:x1], img[y0:y1, x0:x1]
        q0 = (p0 - origin).astype(np.float32).reshape(-1, 1, 2)
        win = (self.window, self.window)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        g1 = (guess - origin).astype(np.float32).reshape(-1, 1, 2)
        q1, st1, _ = cv2.calcOpticalFlowPyrLK(
            a, b, q0, g1, winSize=win, maxLevel=levels, criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW
        )
        p1 = q1.reshape(-1, 2).astype(float) + origin
        ahead = st1.ravel() == 1
        step = float(np.linalg.norm(p1[ahead] - p0[ahead], axis=-1).max()) if ahead.any() else math.inf
        back = 0
        while back < levels and self._follows(back) < step:
            back += 1
        while True:
            q0b, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, q1, None, winSize=win, maxLevel=back, criteria=crit)
            fb = np.linalg.norm(q0b.reshape(-1, 2) - q0.reshape(-1, 2), axis=-1)
            good = ahead & (st2.ravel() == 1) & (fb < self.fb_threshold)
            if back == levels or good.all():
                break
            back = levels
        moved = float(np.linalg.norm(p1[good] - guess[good], axis=-1).max()) if good.any() else math.inf
        return p1, good, moved

    def _refine(
        self, img: NDArray[np.uint8], pts: Array, vis: NDArray[np.bool_]
    ) -> tuple[Array, NDArray[np.bool_]]:
        if self._tags:
            whole = vis.reshape(-1, 4).all(-1)
            if whole.any():
                R, _ = refine_quads(img, self.camera, pts.reshape(-1, 4, 2)[whole], self._modules, passes=1)
                pts = pts.copy()
                pts.reshape(-1, 4, 2)[whole] = R
        elif int(vis.sum()) >= 2:
            pts = pts.copy()
            pts[vis] = refine_saddles(img, pts[vis])
        vis = vis & inside_image(self.camera, np.where(vis[:, None], pts, np.nan), margin=0.0)
        return pts, vis

    def _consistent(self, pts: Array, vis: NDArray[np.bool_]) -> tuple[NDArray[np.bool_], int]:
        """Drop points off the plane's homography; ``(mask, number rejected)``.

        The rays are projected centrally onto the plane tangent to the sphere at their mean
        direction (a gnomonic view, which keeps the plane-to-image relation a homography), and
        ``cv2.findHomography`` (RANSAC) fits them against the target's plane coordinates, the
        threshold converted from pixels to that plane through the camera's local resolution.
        """
        if self.outlier_px <= 0 or int(vis.sum()) < 5:
            return vis, 0
        idx = np.flatnonzero(vis)
        _, g, cz = gnomonic(self.camera.lift(pts[idx]))
        front = cz > 0.2
        if int(front.sum()) < 5:
            return vis, 0
        thr = self.outlier_px * radians_per_pixel(self.camera, pts[idx]) / median(cz[front]) ** 2
        _, inl = cv2.findHomography(
            self._plane_xy[idx[front]], g[front], cv2.RANSAC, thr, maxIters=500, confidence=0.995
        )
        if inl is None:
            return vis, 0
        bad = idx[front][inl.ravel() == 0]
        out = vis.copy()
        out[bad] = False
        return out, int(bad.size)

    def _last_rays(self) -> Array | None:
        """Rays ``(M, 3)`` towards where the target was last seen: the whole target predicted
        from the last frame that measured points (:func:`predict_rays`), or, if it cannot be
        predicted, the rays measured then; None before any measurement. Computed when a
        detection needs it, not on every frame."""
        if self._last_seen is None:
            return None
        pts, vis, rays = self._last_seen
        pred = predict_rays(self.camera, self.target, pts, vis)
        return rays[vis] if pred is None else pred[np.isfinite(pred).all(-1)]

    def _commit(
        self, pts: Array, vis: NDArray[np.bool_], message: str, redetected: bool, detection: bool = False
    ) -> Measurement:
        """Store the frame's points as the tracks and build its :class:`Measurement`;
        ``detection``: a detection was attempted (restarts the re-detection counters)."""
        n = int(vis.sum())
        status: Status = "ok" if n >= self.min_points else "lost"
        if status == "lost":
            vis = np.zeros_like(vis)
        pts = np.where(vis[:, None], pts, np.nan)
        if detection:
            self._since = 0
            self._ref_count = int(vis.sum())
            self._motion = None
            self._flow = np.full_like(self._flow, np.nan)
        self._pts, self._vis = pts, vis
        rays = np.full((self.target.n_points, 3), np.nan)
        if vis.any():
            rays[vis] = self.camera.lift(pts[vis])
            self._last_seen = (pts, vis, rays)
        if status == "lost" and not message.startswith("target"):
            message = "target lost: " + message
        return Measurement(pts, rays, self.target.ids.copy(), vis, status, message, redetected, self._frame)
