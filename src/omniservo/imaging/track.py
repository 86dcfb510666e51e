"""Measuring a target's feature points in images: detection, sub-pixel refinement, tracking.

Pixels follow OpenCV's convention (pixel centres at integer coordinates), the one of
:meth:`UnifiedCamera.project`, so measured pixels compare directly with projections. Every
result is indexed by the target's K feature points (``target.ids``): ``pixels (K, 2)`` with
NaN where a point was not measured, and a boolean mask ``(K,)``.

**Detection** (:func:`detect`). Markers are found by ``cv2.aruco.ArucoDetector``,
checkerboards by ``cv2.findChessboardCorners`` (``cv2.findChessboardCornersSB`` as the
fallback). A camera whose image maps straight lines to straight lines (checked once per
camera through its rays: ``camera.lift`` of a pixel row lies in one plane) is searched
directly. Otherwise (mirrors, fisheyes, lens distortion) the detectors, which expect straight
edges, search *rectified views*: virtual pinhole cameras rotated towards a direction, whose
image is resampled from the raw one (per virtual pixel: ray → ``camera.project`` → raw pixel,
``cv2.remap``). The view looks towards the expected position of the target when one is
given (``expected`` rays, e.g. the last tracked points), otherwise the raw image is searched
first and, failing that, a set of views covering the camera's field of view. The corners found
in a view are carried back to the raw image (virtual pixel → ray → ``camera.project``).

**Refinement** (in the raw image, any central camera). A marker's side is a straight segment
in space, so its image lies on a great circle of the viewing sphere. For each side, edge
points are measured on intensity profiles across the side's predicted image, reaching half a
module into the black border and the white surround (the edge is where the profile's
integral puts it, in a window re-centred on it: unbiased for any symmetric blur and any
sub-pixel phase); they are lifted to rays (``camera.lift``), a plane through the centre is
fitted to them, and each corner is the intersection ray of its two sides' planes, projected
back (``camera.project``). Two passes after a detection, one per tracked frame. Checkerboard
corners are saddle points, located without bias by ``cv2.cornerSubPix``.

**Tracking** (:class:`Tracker`). Pyramidal Lucas–Kanade between consecutive frames
(``cv2.calcOpticalFlowPyrLK``, on the region around the points) with a forward–backward
check, then the same refinement as after a detection (for the markers whose four corners are
tracked: KLT alone drifts by about a pixel in 20 frames of rotating markers, the refinement
holds the corners at a few hundredths), an outlier test against the known plane, and
re-detection when too few points remain, every N frames, or while points are missing.

The outlier test runs every frame, so it uses OpenCV's compiled RANSAC
(``cv2.findHomography``, ~0.1 ms) rather than the batch-oriented
:func:`omniservo.estimation.homography.ransac_homography` (a few ms for one small set): the
lifted rays are projected centrally onto the plane tangent to the sphere at their mean
direction — a gnomonic view, in which the target plane still maps by a homography whatever
the camera model — and fitted against the target's plane coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.imaging.targets import PlanarTarget, aruco_dictionary

Array = NDArray[np.float64]
Status = Literal["ok", "lost"]
_OUTSIDE = np.float32(-1.0e5)
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)


class TrackError(OmniservoError, ValueError):
    """An image or an option cannot be used for measuring (wrong size, unsupported target)."""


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


# ----------------------------------------------------------------------------- helpers
def as_gray(image: ArrayLike, camera: UnifiedCamera | None = None) -> NDArray[np.uint8]:
    """``image`` as a contiguous ``uint8 (h, w)`` array: 3- or 4-channel images (BGR, BGRA) are
    converted, other dtypes are rejected; with a sized ``camera``, the size must match."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise TrackError(f"image: expected 8-bit pixels (uint8), got {img.dtype}")
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim != 2 or min(img.shape) == 0:
        raise TrackError(f"image: expected a non-empty grayscale or colour image, got shape {img.shape}")
    sized = camera is not None and camera.width is not None and camera.height is not None
    if sized and img.shape != (camera.height, camera.width):
        raise TrackError(
            f"image: expected {camera.height}x{camera.width} pixels (rows x columns) for this camera, "
            f"got {img.shape[0]}x{img.shape[1]}"
        )
    return np.ascontiguousarray(img)


def _unit(v: Array) -> Array:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendiculars(d: Array) -> tuple[Array, Array]:
    """Unit vectors ``(e1, e2)`` completing unit ``d (3,)`` to a right-handed frame."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(a - d * (a @ d))
    return e1, np.cross(d, e1)


def _pixels_per_radian(camera: UnifiedCamera, d: Array) -> float:
    """The camera's local resolution (pixels per radian, geometric mean of two directions)
    around the unit ray ``d (3,)``; ``fx`` where the model cannot tell."""
    e1, e2 = _perpendiculars(d)
    eps = 1e-4
    uv = camera.project(np.stack([d, _unit(d + eps * e1), _unit(d + eps * e2)]))
    s = np.linalg.norm(uv[1:] - uv[0], axis=-1) / eps
    value = float(np.sqrt(s[0] * s[1]))
    return value if math.isfinite(value) and value > 0 else float(camera.fx)


def _radians_per_pixel(camera: UnifiedCamera, pixels: Array) -> float:
    """Median angle (rad) between the rays of ``pixels (N, 2)`` and of their neighbours one
    pixel to the right and below."""
    r0 = camera.lift(pixels)
    du = np.linalg.norm(camera.lift(pixels + [1.0, 0.0]) - r0, axis=-1)
    dv = np.linalg.norm(camera.lift(pixels + [0.0, 1.0]) - r0, axis=-1)
    step = np.sqrt(du * dv)
    step = step[np.isfinite(step)]
    value = float(np.median(step)) if step.size else math.nan
    return value if math.isfinite(value) and value > 0 else 1.0 / float(camera.fx)


def _inside(camera: UnifiedCamera, pixels: Array, margin: float = 1.0) -> NDArray[np.bool_]:
    """Mask ``(N,)`` of finite pixels at least ``margin`` pixels inside the image that lift."""
    ok = np.isfinite(pixels).all(-1)
    if camera.width is not None and camera.height is not None:
        ok &= (pixels[:, 0] >= margin) & (pixels[:, 0] <= camera.width - 1 - margin)
        ok &= (pixels[:, 1] >= margin) & (pixels[:, 1] <= camera.height - 1 - margin)
    out = np.zeros(pixels.shape[0], dtype=bool)
    if ok.any():
        out[ok] = camera.liftable(pixels[ok])
    return out


@lru_cache(maxsize=16)
def is_rectilinear(camera: UnifiedCamera) -> bool:
    """Whether ``camera`` maps straight lines to straight lines (a pinhole camera, no
    distortion): the rays of pixel rows and columns, sampled across the image, each lie in a
    plane through the centre to 1e-9 rad."""
    w = camera.width or int(2 * camera.cx + 1)
    h = camera.height or int(2 * camera.cy + 1)
    t = np.linspace(0.05, 0.95, 9)
    lines = []
    for f in (0.1, 0.5, 0.9):
        lines.append(np.stack([t * (w - 1), np.full_like(t, f * (h - 1))], -1))
        lines.append(np.stack([np.full_like(t, f * (w - 1)), t * (h - 1)], -1))
    for px in lines:
        _, rays, ok = camera.lift_measured(px)
        if not ok.all():
            return False
        normal = np.linalg.svd(rays)[2][-1]
        if np.abs(rays @ normal).max() > 1e-9:
            return False
    return True


# ----------------------------------------------------------------------------- rectified views
@dataclass(frozen=True, eq=False)
class VirtualView:
    """A virtual pinhole camera sharing the real camera's centre, rotated by ``cRv (3, 3)``
    (virtual frame → camera frame), with intrinsics ``pinhole``; ``map_x, map_y (h, w)
    float32`` give, for each virtual pixel, the raw pixel it samples (far outside where the
    ray is not visible in the raw image)."""

    source: UnifiedCamera
    pinhole: UnifiedCamera
    cRv: Array
    map_x: NDArray[np.float32]
    map_y: NDArray[np.float32]

    def rectify(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The view's image ``(h, w) uint8`` resampled bilinearly from the raw ``image``."""
        return cv2.remap(
            image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )

    def to_source(self, uv: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Raw pixels ``(..., 2)`` and their visibility ``(...)`` of virtual pixels ``uv (..., 2)``."""
        rays = self.pinhole.lift(uv) @ self.cRv.T
        return self.source.project_visible(rays)


def virtual_view(
    camera: UnifiedCamera,
    direction: ArrayLike,
    fov_deg: float = 90.0,
    magnification: float = 1.0,
    max_size: int = 1000,
) -> VirtualView:
    """A square rectified view looking along ``direction (3,)`` (camera frame) with a full
    field of view ``fov_deg``; its focal length is ``magnification`` times the raw camera's
    resolution (pixels per radian) along that direction, reduced if the side would exceed
    ``max_size`` pixels. Cached per camera, with the direction rounded to 0.01 (about 0.6°)
    and the field of view rounded up to a multiple of 5°, so that the views a tracker asks
    for frame after frame are built once."""
    d = _unit(np.asarray(direction, dtype=float))
    key = tuple(float(x) for x in np.round(d, 2))
    fov = 5.0 * math.ceil(float(fov_deg) / 5.0 - 1e-9)
    return _virtual_view(camera, key, fov, round(float(magnification), 1), int(max_size))


@lru_cache(maxsize=24)
def _virtual_view(
    camera: UnifiedCamera, direction: tuple[float, ...], fov_deg: float, magnification: float, max_size: int
) -> VirtualView:
    d = _unit(np.asarray(direction))
    e1, e2 = _perpendiculars(d)
    cRv = np.stack([e1, e2, d], axis=1)
    half = math.tan(math.radians(min(max(fov_deg, 10.0), 150.0)) / 2)
    f = magnification * _pixels_per_radian(camera, d)
    size = math.ceil(2 * f * half)
    if size > max_size:
        size = max_size
        f = size / (2 * half)
    c = (size - 1) / 2
    pinhole = UnifiedCamera.perspective(f, f, c, c, width=size, height=size)
    g = (np.arange(size) - c) / f
    rays = np.empty((size, size, 3))
    rays[..., 0] = g[None, :]
    rays[..., 1] = g[:, None]
    rays[..., 2] = 1.0
    uv, vis = camera.project_visible(rays @ cRv.T)
    uv = np.where(vis[..., None], uv, _OUTSIDE).astype(np.float32)
    return VirtualView(
        camera, pinhole, cRv, np.ascontiguousarray(uv[..., 0]), np.ascontiguousarray(uv[..., 1])
    )


@lru_cache(maxsize=8)
def scan_directions(camera: UnifiedCamera, fov_deg: float = 90.0) -> tuple[tuple[float, float, float], ...]:
    """View directions (unit, camera frame) whose cones of half-angle ``0.4 · fov_deg`` cover
    every ray the camera sees (sampled on a 16-pixel grid), chosen greedily."""
    w = camera.width or int(2 * camera.cx + 1)
    h = camera.height or int(2 * camera.cy + 1)
    u, v = np.meshgrid(np.arange(0, w, 16.0), np.arange(0, h, 16.0))
    _, rays, ok = camera.lift_measured(np.stack([u.ravel(), v.ravel()], -1))
    rays = rays[ok]
    n = 400
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + 5**0.5) * k
    cand = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], -1)
    cos_cover = math.cos(math.radians(0.4 * fov_deg))
    covers = (rays @ cand.T) >= cos_cover  # (M, n)
    left = np.ones(rays.shape[0], dtype=bool)
    chosen: list[tuple[float, float, float]] = []
    while left.any() and len(chosen) < 40:
        gain = covers[left].sum(0)
        j = int(np.argmax(gain))
        if gain[j] == 0:
            break
        chosen.append(tuple(float(x) for x in cand[j]))
        left &= ~covers[:, j]
    return tuple(chosen)  # in the greedy order: each view covers the most of what is left


def _view_towards(camera: UnifiedCamera, rays: Array) -> VirtualView:
    """A rectified view centred on the mean of unit ``rays (N, 3)``, wide enough for all, and
    magnified (up to 2×) to at least 600 pixels across, which helps the detectors on small
    targets."""
    centre = _unit(rays.mean(0))
    spread = math.degrees(float(np.arccos(np.clip(rays @ centre, -1.0, 1.0)).max()))
    fov = min(max(2.0 * (spread + 12.0), 40.0), 140.0)
    size = 2.0 * _pixels_per_radian(camera, centre) * math.tan(math.radians(fov) / 2)
    magnification = min(2.0, max(1.0, 600.0 / size))
    return virtual_view(camera, centre, fov, magnification=round(magnification, 1))


def predict_rays(
    camera: UnifiedCamera, target: PlanarTarget, pixels: ArrayLike, mask: ArrayLike
) -> Array | None:
    """Rays ``(K, 3)`` (camera frame) towards all of the target's points, predicted from the
    measured ``pixels (K, 2)`` where ``mask (K,)`` (at least 4, not collinear) through the
    plane's homography, fitted in a gnomonic view of the measured rays (least squares); NaN
    rows for points predicted more than 90° from that view's centre; None if it cannot fit."""
    mask = np.asarray(mask, dtype=bool)
    if int(mask.sum()) < 4:
        return None
    rays = camera.lift(np.asarray(pixels, dtype=float)[mask])
    if not np.isfinite(rays).all():
        return None
    centre = _unit(rays.mean(0))
    e1, e2 = _perpendiculars(centre)
    cz = rays @ centre
    if not (cz > 0.05).all():
        return None
    g = np.stack([rays @ e1, rays @ e2], -1) / cz[:, None]
    xy = target.corners_o[:, :2] / (0.5 * max(target.size))
    H, _ = cv2.findHomography(xy[mask], g, 0)
    if H is None or not np.isfinite(H).all():
        return None
    h = np.concatenate([xy, np.ones((xy.shape[0], 1))], 1) @ H.T
    h *= np.sign(np.median(h[mask, 2]))
    out = np.full((xy.shape[0], 3), np.nan)
    front = h[:, 2] > 1e-9
    gx, gy = h[front, 0] / h[front, 2], h[front, 1] / h[front, 2]
    out[front] = _unit(centre + gx[:, None] * e1 + gy[:, None] * e2)
    return out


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


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _edge_offsets(img, p, n, reach, P, min_contrast):  # pragma: no cover - compiled
    """Sub-pixel edge offsets along profiles across dark-to-light edges.

    ``img (h, w) uint8``; profile k runs from ``p[k] (2,)`` (pixels) along the unit normal
    ``n[k]`` (dark → light), sampled bilinearly at ``P`` points over a window
    ``[c − r, c + r]``, ``r = reach[k]``, re-centred on the current estimate ``c`` (start 0).
    With the window normalised by its end levels (dark 0, light 1) the edge is at
    ``e = c + r − ∫ f`` (trapezoid rule): exact for a step under any symmetric blur and for the
    box average over pixels whatever the edge's sub-pixel phase (the 50 % crossing of the
    interpolated profile is off by up to 0.08 px on sharp edges), once the window is centred
    on the edge, hence the iterations. Returns ``delta (N,)`` and ``valid (N,)`` (inside the
    image, contrast at least ``min_contrast`` grey levels, the window crossing its mid level,
    converged within ``|e| < r``).
    """
    N = p.shape[0]
    h, w = img.shape
    delta = np.zeros(N)
    valid = np.zeros(N, dtype=np.bool_)
    f = np.empty(P)
    for k in range(N):
        r = reach[k]
        step = 2.0 * r / (P - 1)
        c = 0.0
        ok = False
        for _ in range(5):
            ok = False
            inside = True
            for j in range(P):
                t = c - r + j * step
                x = p[k, 0] + t * n[k, 0]
                y = p[k, 1] + t * n[k, 1]
                if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
                    inside = False
                    break
                x0 = min(int(x), w - 2)
                y0 = min(int(y), h - 2)
                fx = x - x0
                fy = y - y0
                top = img[y0, x0] * (1.0 - fx) + img[y0, x0 + 1] * fx
                bot = img[y0 + 1, x0] * (1.0 - fx) + img[y0 + 1, x0 + 1] * fx
                f[j] = top * (1.0 - fy) + bot * fy
            if not inside:
                break
            lo = (f[0] + f[1]) / 2.0
            hi = (f[P - 1] + f[P - 2]) / 2.0
            if not hi - lo >= min_contrast:
                break
            mid = 0.5 * (lo + hi)
            crosses = False
            area = 0.0
            for j in range(P - 1):
                if f[j] < mid <= f[j + 1]:
                    crosses = True
                area += 0.5 * (f[j] + f[j + 1] - 2.0 * lo) * step
            e = c + r - area / (hi - lo)
            if not (crosses and abs(e) < r):
                break
            ok = True
            moved = abs(e - c)
            c = e
            if moved < 1e-3:
                break
        if ok:
            delta[k] = c
            valid[k] = True
    return delta, valid


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _plane_normals(rays, valid):  # pragma: no cover - compiled
    """Unit normals ``(M, 3)`` of the planes through the origin that best fit the valid rays
    ``rays (M, S, 3)`` (``valid (M, S)``): least squares, then once more without the rays
    farther than 3 robust σ. The normal is the smallest eigenvector of ``C = Σ r rᵀ``, taken
    as the largest column of ``adj(C)`` and sharpened by one product with ``adj(C)`` (for rays
    near a plane ``adj(C) ≈ λ₂λ₃ n nᵀ``). Zero normal where fewer than 3 rays are valid."""
    M, S = valid.shape
    out = np.zeros((M, 3))
    res = np.empty(S)
    use = np.empty(S, dtype=np.bool_)
    for m in range(M):
        for s in range(S):
            use[s] = valid[m, s]
        for _ in range(2):
            c = np.zeros((3, 3))
            cnt = 0
            for s in range(S):
                if use[s]:
                    cnt += 1
                    for i in range(3):
                        for j in range(3):
                            c[i, j] += rays[m, s, i] * rays[m, s, j]
            if cnt < 3:
                break
            a = np.empty((3, 3))  # adjugate columns: cross products of the rows
            for col in range(3):
                r1 = c[(col + 1) % 3]
                r2 = c[(col + 2) % 3]
                a[0, col] = r1[1] * r2[2] - r1[2] * r2[1]
                a[1, col] = r1[2] * r2[0] - r1[0] * r2[2]
                a[2, col] = r1[0] * r2[1] - r1[1] * r2[0]
            best, bn = 0, -1.0
            for col in range(3):
                nn = a[0, col] ** 2 + a[1, col] ** 2 + a[2, col] ** 2
                if nn > bn:
                    best, bn = col, nn
            v = a[:, best].copy()
            v = a @ v
            nv = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
            if not nv > 0.0:
                break
            v /= nv
            out[m] = v
            k = 0
            for s in range(S):
                if valid[m, s]:
                    res[k] = abs(rays[m, s, 0] * v[0] + rays[m, s, 1] * v[1] + rays[m, s, 2] * v[2])
                    k += 1
            med = np.median(res[:k])
            for s in range(S):
                r = abs(rays[m, s, 0] * v[0] + rays[m, s, 1] * v[1] + rays[m, s, 2] * v[2])
                use[s] = valid[m, s] and r <= 3.0 * 1.4826 * med + 1e-12
    return out


def refine_quads(
    image: NDArray[np.uint8], camera: UnifiedCamera, quads: ArrayLike, modules: int, passes: int = 2
) -> tuple[Array, NDArray[np.bool_]]:
    """Sub-pixel corners of dark quadrilaterals on a light surround (marker borders).

    ``quads (T, 4, 2)``: approximate raw pixels of each marker's corners in order around it;
    ``modules``: modules (bit cells) across a marker, its one-module black border included,
    which sets how far each side's profiles reach: half a module of that side, so that they
    stay inside the border and the white surround. Returns the refined ``(T, 4, 2)`` and a
    mask ``(T,)`` of the markers whose refinement succeeded (the others keep their input).
    Method: module docstring.
    """
    Q = np.array(quads, dtype=float)
    T = Q.shape[0]
    ok_all = np.zeros(T, dtype=bool)
    if T == 0:
        return Q, ok_all
    S = 16
    for _ in range(passes):
        rays = camera.lift(Q)  # (T, 4, 3)
        a, b = rays, np.roll(rays, -1, axis=1)
        chord = np.linalg.norm(np.roll(Q, -1, axis=1) - Q, axis=-1)  # (T, 4) pixels
        reach = np.clip(0.5 * chord / modules, 1.0, 4.0)  # (T, 4)
        reach_s = np.repeat(reach.ravel(), S)
        s0 = np.minimum(1.5 / np.maximum(chord, 1e-9), 0.25)
        s = s0[..., None] + (1.0 - 2.0 * s0[..., None]) * np.linspace(0.0, 1.0, S)  # (T, 4, S)
        # Points of the side's great circle (linear interpolation of the end rays is on it).
        arc = (
            np.stack([s - 0.01, s, s + 0.01], -1)[..., None] * (b - a)[:, :, None, None, :]
            + a[:, :, None, None, :]
        )
        puv = camera.project(arc)  # (T, 4, S, 3, 2)
        p = puv[..., 1, :]
        tng = puv[..., 2, :] - puv[..., 0, :]
        n = np.stack([tng[..., 1], -tng[..., 0]], -1)
        with np.errstate(invalid="ignore", divide="ignore"):  # degenerate sides: NaN, masked below
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
        n *= np.sign(((p - Q.mean(1)[:, None, None, :]) * n).sum(-1, keepdims=True))  # outward, to the white
        flat_p = np.ascontiguousarray(np.nan_to_num(p, nan=-1e9).reshape(-1, 2))
        flat_n = np.ascontiguousarray(np.nan_to_num(n, nan=0.0).reshape(-1, 2))
        delta, valid = _edge_offsets(image, flat_p, flat_n, reach_s, 21, 20.0)
        edge = flat_p + delta[:, None] * flat_n
        er = camera.lift(edge).reshape(T * 4, S, 3)
        valid = valid.reshape(T * 4, S) & np.isfinite(er).all(-1)
        normals = _plane_normals(np.nan_to_num(er), valid).reshape(T, 4, 3)
        corner = np.cross(np.roll(normals, 1, axis=1), normals)  # corner k: sides k−1 and k
        corner *= np.sign((corner * rays).sum(-1, keepdims=True))
        newQ = camera.project(corner)
        enough = (valid.reshape(T, 4, S).sum(-1) >= 5).all(-1)
        moved = np.linalg.norm(newQ - Q, axis=-1).max(-1)
        good = enough & np.isfinite(newQ).all((-1, -2)) & (moved < np.maximum(2.0, reach.max(-1)))
        Q = np.where(good[:, None, None], newQ, Q)
        ok_all = good
    return Q, ok_all


def _tag_geometry(target: PlanarTarget) -> tuple[NDArray[np.int64], int]:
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


def _board_subpix(image: NDArray[np.uint8], corners: Array) -> Array:
    """Saddle-point refinement (``cv2.cornerSubPix``) of checkerboard corners ``(N, 2)`` (any
    subset of a board's corners, N ≥ 2) with a window of about a third of the square size,
    taken as the median distance from each corner to its nearest neighbour; corners that would
    move by more than the window keep their input."""
    d = np.linalg.norm(corners[:, None, :] - corners[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    half = int(np.clip(round(0.3 * float(np.median(d.min(1)))), 2, 10))
    pts = corners.astype(np.float32).reshape(-1, 1, 2).copy()
    out = cv2.cornerSubPix(image, pts, (half, half), (-1, -1), _SUBPIX).reshape(-1, 2).astype(float)
    moved = np.linalg.norm(out - corners, axis=-1)
    return np.where((moved < half)[:, None], out, corners)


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
    finds the target (a target found only in the raw image of a non-pinhole camera is measured
    again in the view rectified towards it); ``refine``: sub-pixel refinement (module
    docstring). Returns a
    :class:`Detection` over the target's K points; status ``"lost"`` below ``min_points``.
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
            views.append(_view_towards(camera, _unit(exp)))
    if target.kind == "tags":
        pixels, found, n_views, raw = _detect_tags(img, camera, target, straight, views, scan, refine)
    else:
        pixels, found, n_views, raw = _detect_board(img, camera, target, straight, views, scan, refine)
    found &= _inside(camera, np.where(found[:, None], pixels, np.nan), margin=0.0)
    pixels = np.where(found[:, None], pixels, np.nan)
    n = int(found.sum())
    if n and raw and not n_views and not straight and expected is None:
        # The raw image of a non-pinhole camera locates the target but is off by tenths of a
        # pixel there; the view rectified towards what it found is accurate to hundredths.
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
    return f"marker of {target.dictionary}" if target.kind == "tags" else f"{target.pattern} checkerboard"


def _detect_tags(
    img: NDArray[np.uint8],
    camera: UnifiedCamera,
    target: PlanarTarget,
    straight: bool,
    views: list[VirtualView],
    scan: bool,
    refine: bool,
) -> tuple[Array, NDArray[np.bool_], int, bool]:
    """Marker corners ``(K, 2)``, found mask ``(K,)``, views searched, raw image searched."""
    tags, modules = _tag_geometry(target)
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
                search(_view_towards(camera, pred))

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
        return pixels, found, used, raw
    order = sorted(quads)
    Q = np.stack([quads[i] for i in order])
    if refine:
        Q, _ = refine_quads(img, camera, Q, modules)
    for i, q in zip(order, Q, strict=True):
        k = index[i]
        pixels[4 * k : 4 * k + 4] = q
        found[4 * k : 4 * k + 4] = True
    return pixels, found, used, raw


def _detect_board(
    img: NDArray[np.uint8],
    camera: UnifiedCamera,
    target: PlanarTarget,
    straight: bool,
    views: list[VirtualView],
    scan: bool,
    refine: bool,
) -> tuple[Array, NDArray[np.bool_], int, bool]:
    """Board corners ``(K, 2)``, found mask ``(K,)``, views searched, raw image searched."""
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
        return pixels, found, used, raw
    if refine:
        corners = _board_subpix(img, corners)
    return corners, np.ones(target.n_points, dtype=bool), used, raw


# ----------------------------------------------------------------------------- tracking
class Tracker:
    """Frame-by-frame measurement of a target's feature points (module docstring).

    ``Tracker(camera, target)`` then ``tracker.update(image) -> Measurement`` per frame, in
    order. Options: ``redetect_every`` (frames; 0: only when needed), ``min_fraction`` (re-detect
    when fewer than this fraction of the points measured at the last detection are still
    tracked), ``recover_every`` (frames; while some of the target's points are not tracked, try
    a detection this often to pick them up again, e.g. as the target re-enters the view; 0:
    never), ``min_points`` (below: status ``"lost"``), ``window`` (KLT window side, pixels),
    ``levels`` (pyramid levels above the image), ``fb_threshold`` (forward–backward error,
    pixels), ``outlier_px`` (RANSAC threshold, pixels; 0 disables the check), ``refine``
    (sub-pixel refinement after KLT).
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
            self._modules = _tag_geometry(target)[1]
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
        self._last_rays: Array | None = None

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
        vis &= _inside(self.camera, np.where(vis[:, None], pts, np.nan), margin=0.0)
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
        expected = predict_rays(self.camera, self.target, pts, vis) if vis.any() else self._last_rays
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
        """Forward–backward pyramidal KLT of the visible points, on the region around them."""
        idx = np.flatnonzero(self._vis)
        p0 = self._pts[idx]
        margin = self.window * (1 + self.levels)
        h, w = img.shape
        x0, y0 = (max(0, int(v) - margin) for v in p0.min(0))
        x1, y1 = (int(v) + margin for v in p0.max(0))
        x1, y1 = min(w, x1), min(h, y1)
        origin = np.array([x0, y0], dtype=float)
        a, b = prev[y0:y1, x0:x1], img[y0:y1, x0:x1]
        q0 = (p0 - origin).astype(np.float32).reshape(-1, 1, 2)
        win = (self.window, self.window)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        q1, st1, _ = cv2.calcOpticalFlowPyrLK(
            a, b, q0, None, winSize=win, maxLevel=self.levels, criteria=crit
        )
        q0b, st2, _ = cv2.calcOpticalFlowPyrLK(
            b, a, q1, None, winSize=win, maxLevel=self.levels, criteria=crit
        )
        p1 = q1.reshape(-1, 2).astype(float) + origin
        fb = np.linalg.norm(q0b.reshape(-1, 2) - q0.reshape(-1, 2), axis=-1)
        good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < self.fb_threshold)
        good &= _inside(self.camera, np.where(good[:, None], p1, np.nan))
        pts = np.full_like(self._pts, np.nan)
        vis = np.zeros_like(self._vis)
        pts[idx[good]] = p1[good]
        vis[idx[good]] = True
        return pts, vis, int((~good).sum())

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
            pts[vis] = _board_subpix(img, pts[vis])
        vis = vis & _inside(self.camera, np.where(vis[:, None], pts, np.nan), margin=0.0)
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
        rays = self.camera.lift(pts[idx])
        centre = _unit(rays.mean(0))
        e1, e2 = _perpendiculars(centre)
        cz = rays @ centre
        front = cz > 0.2
        if int(front.sum()) < 5:
            return vis, 0
        g = np.stack([rays[front] @ e1, rays[front] @ e2], -1) / cz[front, None]
        thr = self.outlier_px * _radians_per_pixel(self.camera, pts[idx]) / float(np.median(cz[front])) ** 2
        _, inl = cv2.findHomography(
            self._plane_xy[idx[front]], g, cv2.RANSAC, thr, maxIters=500, confidence=0.995
        )
        if inl is None:
            return vis, 0
        bad = idx[front][inl.ravel() == 0]
        out = vis.copy()
        out[bad] = False
        return out, int(bad.size)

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
        self._pts, self._vis = pts, vis
        rays = np.full((self.target.n_points, 3), np.nan)
        if vis.any():
            rays[vis] = self.camera.lift(pts[vis])
            pred = predict_rays(self.camera, self.target, pts, vis)
            self._last_rays = rays[vis] if pred is None else pred[np.isfinite(pred).all(-1)]
        if status == "lost" and not message.startswith("target"):
            message = "target lost: " + message
        return Measurement(pts, rays, self.target.ids.copy(), vis, status, message, redetected, self._frame)
