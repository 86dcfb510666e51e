"""Rectified views of a central camera: virtual pinhole cameras resampled from its raw image.

The detectors (ArUco, checkerboards) expect straight edges. A camera whose image maps
straight lines to straight lines (:func:`is_rectilinear`, checked once per camera through its
rays: ``camera.lift`` of a pixel row lies in one plane) is searched directly; the others
(mirrors, fisheyes, lens distortion) are searched in *rectified views*: virtual pinhole
cameras sharing the camera's centre, rotated towards a direction, whose image is resampled
from the raw one (per virtual pixel: ray → ``camera.project`` → raw pixel, ``cv2.remap``;
:func:`virtual_view`). Corners found in a view are carried back to the raw image (virtual
pixel → ray → ``camera.project``; :meth:`VirtualView.to_source`).

A view is sized by the camera's local resolution (:func:`pixels_per_radian`) and looks where
the target is expected (:func:`view_towards`; :func:`predict_rays` extends a partial
measurement to the whole target through the plane's homography in a gnomonic view), or is one
of a set covering the field of view (:func:`scan_directions`). The raw-image helpers the
measurement shares with the views live here too: the angular size of a pixel
(:func:`radians_per_pixel`) and which pixels can be measured (:func:`inside_image`).

Pixels follow OpenCV's convention (pixel centres at integer coordinates), the one of
:meth:`UnifiedCamera.project`; rays and directions are in the camera frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.projection import project_one
from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import unit
from omniservo.imaging.targets import PlanarTarget

Array = NDArray[np.float64]
_OUTSIDE = -1.0e5  # map value of a virtual pixel whose ray the raw image does not see


# ----------------------------------------------------------------------------- raw-image geometry
def _unit3(v: Array) -> Array:
    """:func:`omniservo.geometry.unit` of one vector ``v (3,)`` (the same values), without the
    array machinery that costs more than the arithmetic at this size."""
    x, y, z = (float(c) for c in v)
    n = math.sqrt(x * x + y * y + z * z)
    return np.array([x / n, y / n, z / n]) if n > 0.0 and math.isfinite(n) else np.zeros(3)


def median(values: Array) -> float:
    """The median of ``values (N,)``, N ≥ 1 (``np.median``'s value, by a sort: faster on the
    few dozen values of one frame)."""
    v = np.sort(values)
    n = v.shape[0]
    return float(v[n // 2]) if n % 2 else float(0.5 * (v[n // 2 - 1] + v[n // 2]))


def view_basis(d: Array) -> tuple[Array, Array]:
    """Unit ``e1, e2 (3,)`` completing the unit ray ``d (3,)`` to a right-handed frame, by
    projecting the x axis (or y, when ``d`` is close to x) off ``d``.

    This is the basis every rectified view and image-plane fit of the tracker is drawn in: it
    is not :func:`omniservo.geometry.tangent_basis` on purpose, since the orientation of a
    rectified view moves sub-pixel detections, and with them the results of the image loop.
    """
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit3(a - d * (a @ d))
    x, y, z = (float(c) for c in d)
    u, v, w = (float(c) for c in e1)
    return e1, np.array([y * w - z * v, z * u - x * w, x * v - y * u])  # d × e1


def gnomonic(rays: Array) -> tuple[Array, Array, Array]:
    """The central projection of unit ``rays (N, 3)`` onto the plane tangent to the sphere at
    their mean direction: the basis ``B (3, 3)`` (columns ``e1, e2, centre``, :func:`view_basis`),
    the plane coordinates ``g (N, 2)`` (``(r·e1, r·e2) / (r·centre)``, unitless, the rays'
    gnomonic view) and ``cz (N,)`` (``r·centre``, the cosine of each ray's angle to the centre;
    ``g`` is meaningful where it is positive). A plane in space maps to this view by a
    homography, whatever the camera model."""
    centre = _unit3(rays.mean(0))
    e1, e2 = view_basis(centre)
    B = np.stack([e1, e2, centre], axis=1)
    P = rays @ B
    cz = P[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):  # rays at 90° or more: masked by the callers
        g = P[:, :2] / cz[:, None]
    return B, g, cz


def pixels_per_radian(camera: UnifiedCamera, d: Array) -> float:
    """The camera's local resolution (pixels per radian, geometric mean of two directions)
    around the unit ray ``d (3,)``; ``fx`` where the model cannot tell."""
    e1, e2 = view_basis(d)
    eps = 1e-4
    uv = camera.project(np.stack([d, unit(d + eps * e1), unit(d + eps * e2)]))
    s = np.linalg.norm(uv[1:] - uv[0], axis=-1) / eps
    value = float(np.sqrt(s[0] * s[1]))
    return value if math.isfinite(value) and value > 0 else float(camera.fx)


def radians_per_pixel(camera: UnifiedCamera, pixels: Array) -> float:
    """Median angle (rad) between the rays of ``pixels (N, 2)`` and of their neighbours one
    pixel to the right and below."""
    n = pixels.shape[0]
    r = camera.lift(np.concatenate([pixels, pixels + [1.0, 0.0], pixels + [0.0, 1.0]]))
    d = np.linalg.norm(r[n:] - np.concatenate([r[:n], r[:n]]), axis=-1)
    step = np.sqrt(d[:n] * d[n:])
    step = step[np.isfinite(step)]
    value = median(step) if step.size else math.nan
    return value if math.isfinite(value) and value > 0 else 1.0 / float(camera.fx)


def inside_image(camera: UnifiedCamera, pixels: Array, margin: float = 1.0) -> NDArray[np.bool_]:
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
        out = cv2.remap(
            image, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        return cast(NDArray[np.uint8], out)  # cv2's stubs lose the dtype; remap keeps the source's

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
    d = unit(np.asarray(direction, dtype=float))
    key = tuple(float(x) for x in np.round(d, 2))
    fov = 5.0 * math.ceil(float(fov_deg) / 5.0 - 1e-9)
    return _virtual_view(camera, key, fov, round(float(magnification), 1), int(max_size))


@lru_cache(maxsize=24)
def _virtual_view(
    camera: UnifiedCamera, direction: tuple[float, ...], fov_deg: float, magnification: float, max_size: int
) -> VirtualView:
    d = unit(np.asarray(direction))
    e1, e2 = view_basis(d)
    cRv = np.stack([e1, e2, d], axis=1)
    half = math.tan(math.radians(min(max(fov_deg, 10.0), 150.0)) / 2)
    f = magnification * pixels_per_radian(camera, d)
    size = math.ceil(2 * f * half)
    if size > max_size:
        size = max_size
        f = size / (2 * half)
    c = (size - 1) / 2
    pinhole = UnifiedCamera.perspective(f, f, c, c, width=size, height=size)
    map_x = np.empty((size, size), dtype=np.float32)
    map_y = np.empty((size, size), dtype=np.float32)
    _view_maps(camera.params, np.ascontiguousarray(cRv), f, c, map_x, map_y)
    return VirtualView(camera, pinhole, cRv, map_x, map_y)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _view_maps(prm, cRv, f, c, map_x, map_y):  # pragma: no cover - compiled
    """The remap tables ``map_x, map_y (h, w) float32`` of a virtual pinhole (focal ``f``,
    principal point ``(c, c)``, pixels) rotated by ``cRv (3, 3)``: virtual pixel ``(j, i)`` →
    ray ``cRv · ((j − c)/f, (i − c)/f, 1)`` → the camera's pixel (``project_one``, parameters
    ``prm``), or ``_OUTSIDE`` where the camera does not see that ray."""
    h, w = map_x.shape
    for i in range(h):
        gy = (i - c) / f
        for j in range(w):
            gx = (j - c) / f
            x = cRv[0, 0] * gx + cRv[0, 1] * gy + cRv[0, 2]
            y = cRv[1, 0] * gx + cRv[1, 1] * gy + cRv[1, 2]
            z = cRv[2, 0] * gx + cRv[2, 1] * gy + cRv[2, 2]
            _, _, u, v, _, seen = project_one(x, y, z, prm)
            map_x[i, j] = u if seen else _OUTSIDE
            map_y[i, j] = v if seen else _OUTSIDE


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
        dx, dy, dz = (float(c) for c in cand[j])
        chosen.append((dx, dy, dz))
        left &= ~covers[:, j]
    return tuple(chosen)  # in the greedy order: each view covers the most of what is left


def view_towards(camera: UnifiedCamera, rays: Array) -> VirtualView:
    """A rectified view centred on the mean of unit ``rays (N, 3)``, wide enough for all, and
    magnified (up to 2×) to at least 600 pixels across, which helps the detectors on small
    targets."""
    centre = unit(rays.mean(0))
    spread = math.degrees(float(np.arccos(np.clip(rays @ centre, -1.0, 1.0)).max()))
    fov = min(max(2.0 * (spread + 12.0), 40.0), 140.0)
    size = 2.0 * pixels_per_radian(camera, centre) * math.tan(math.radians(fov) / 2)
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
    B, g, cz = gnomonic(rays)
    if not (cz > 0.05).all():
        return None
    centre, e1, e2 = B[:, 2], B[:, 0], B[:, 1]
    xy = target.corners_o[:, :2] / (0.5 * max(target.size))
    H, _ = cv2.findHomography(xy[mask], g, 0)
    if H is None or not np.isfinite(H).all():
        return None
    h = np.concatenate([xy, np.ones((xy.shape[0], 1))], 1) @ H.T
    h *= np.sign(median(h[mask, 2]))
    out = np.full((xy.shape[0], 3), np.nan)
    front = h[:, 2] > 1e-9
    gx, gy = h[front, 0] / h[front, 2], h[front, 1] / h[front, 2]
    out[front] = unit(centre + gx[:, None] * e1 + gy[:, None] * e2)
    return out
