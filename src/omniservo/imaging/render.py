"""Rendering planar textured targets through any central camera, by ray casting.

**Pixel convention.** Pixel ``(u, v)`` of an image (column u, row v) is centred on the
continuous image coordinates ``(u, v)``, integers, and covers ``[u − 1/2, u + 1/2) × [v − 1/2,
v + 1/2)``: the convention of OpenCV's detectors, ``cv2.remap`` and ``cv2.cornerSubPix``, and
the one in which :meth:`UnifiedCamera.project` gives continuous pixel coordinates. A corner
detected at ``(u, v)`` in a rendered image is therefore directly comparable with
``camera.project`` of the corner's 3-D position.

**Method.** Each image pixel is sampled ``s × s`` times (``s = supersample``) and its value
is the mean of its samples. The samples form a rotated grid: sample ``(a, b)`` of pixel
``(u, v)`` is at ``(u + gx − gy/s, v + gy + gx/s)`` with ``gx = (b + 1/2)/s − 1/2``,
``gy = (a + 1/2)/s − 1/2`` (for s = 2 the classic pattern ``(±1/8, ±3/8)``, ``(±3/8, ∓1/8)``).
All ``s²`` samples have distinct columns and distinct rows, so an edge along the pixel grid
is resolved in ``s²`` steps rather than s, and the pattern is symmetric about the pixel
centre, so the average does not shift edges. The samples are stored as an ``(s·h, s·w)``
image whose ``s × s`` blocks are the pixels, averaged by ``cv2.resize`` with ``INTER_AREA``
by the exact factor s. Each sample position is lifted once by the camera model to a
unit viewing ray (camera frame, ``camera.lift_measured``) and the bundle is cached per
``(camera, s)``. For a target, the intersection of a ray ``d`` (camera frame) with the plane
``z_o = 0`` is a projective function of d: with ``oMc = (R, c)`` and ``d_o = R d``, the hit
``c + t d_o`` has ``t = −c_z / d_{o,z}`` and texture coordinates ``(col, row, 1) ∝ G d`` for
a 3 × 3 matrix ``G = A · P(c) · R`` (``P`` the ray–plane intersection in homogeneous form,
``A`` the plane-to-texture map of :mod:`omniservo.imaging.targets`). ``G`` is scaled so that
its third row gives ``1/t``: ``t > 0`` (the plane in front of the camera) is the sign test,
and ``t`` is the distance along the unit ray, used to keep the nearest of several targets.
A compiled loop evaluates ``G d`` for every sample into a float32 coordinate map and
``cv2.remap`` samples the texture bilinearly (the fast path: SIMD, no Python per pixel).

**Antialiasing.** Besides supersampling, the texture level is chosen per target and frame
from a texture pyramid (``cv2.pyrDown``; level l has ``col_l = col_0 / 2^l``, pixel centres
preserved) so that the median footprint of a sample on the target is at most two texels.
Both filters are symmetric, so edges and corners stay where the geometry puts them. A
target's outline is sharp at the sample level (a sample inside the extent takes the nearest
border texel, one outside does not see the target), so it too lies exactly where it should,
antialiased by the supersampling only.

**Validity.** Samples whose pixel has no viewing ray in the model (outside a mirror's rim or
a fisheye's image circle: ``liftable`` false) are black (0), whatever the background; rays
that hit no target take the ``background`` value.

Sensor effects, applied in this order: Gaussian blur (``blur_sigma`` pixels), additive
Gaussian noise (``noise_std`` grey levels, seeded), rounding and clipping to ``uint8``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.imaging.targets import PlanarTarget

Array = NDArray[np.float64]
_OUTSIDE = np.float32(-1.0e5)  # a texture coordinate far outside any texture: the border value
_FOOTPRINT_STEP = 32  # samples between the probes of the texture footprint
_MAX_FOOTPRINT = 2.0  # texels per sample tolerated before moving one pyramid level down


class RenderError(OmniservoError, ValueError):
    """A view cannot be rendered: no image size, bad options."""


# ----------------------------------------------------------------------------- compiled maps
@numba.njit(cache=True, fastmath=True, nogil=True, error_model="numpy")
def _map_one(rx, ry, rz, g, tw, th, mx, my):  # pragma: no cover - compiled
    """Texture coordinates ``(mx, my) (N,)`` of rays ``(rx, ry, rz) (N,)`` through
    ``G = g (3, 3)`` for a texture of ``tw × th`` texels. Rays that miss the texture's extent
    ``[−1/2, tw − 1/2] × [−1/2, th − 1/2]`` (or hit the plane behind the camera, or are zero)
    get a coordinate far outside it; hits are clamped to the outermost texel centres, so the
    target's outline is a sharp edge at its true place rather than a bilinear ramp into the
    border. Two planar outputs: interleaved stores defeat the loop's vectorisation."""
    g00, g01, g02 = g[0, 0], g[0, 1], g[0, 2]
    g10, g11, g12 = g[1, 0], g[1, 1], g[1, 2]
    g20, g21, g22 = g[2, 0], g[2, 1], g[2, 2]
    one = np.float32(1.0)
    half = np.float32(0.5)
    zero = np.float32(0.0)
    cmax, rmax = np.float32(tw - 1), np.float32(th - 1)
    for k in range(rx.shape[0]):
        x, y, z = rx[k], ry[k], rz[k]
        w = g20 * x + g21 * y + g22 * z
        iw = one / w
        c = (g00 * x + g01 * y + g02 * z) * iw
        r = (g10 * x + g11 * y + g12 * z) * iw
        hit = (w > zero) & (c >= -half) & (c <= cmax + half) & (r >= -half) & (r <= rmax + half)
        mx[k] = min(max(c, zero), cmax) if hit else _OUTSIDE
        my[k] = min(max(r, zero), rmax) if hit else _OUTSIDE


@numba.njit(cache=True, fastmath=True, nogil=True, error_model="numpy")
def _map_nearest(rx, ry, rz, gs, extents, out, hit):  # pragma: no cover - compiled
    """For each ray the nearest target it hits inside its extent: ``out (T, N, 2)`` holds its
    texture coordinates (clamped as in :func:`_map_one`) in that target's slot (the others get
    an outside coordinate) and
    ``hit (N,)`` is 1 where some target was hit. ``gs (T, 3, 3)``, ``extents (T, 2)`` the
    texture sizes ``(w, h)`` of the levels used."""
    nt = gs.shape[0]
    half = np.float32(0.5)
    for k in range(rx.shape[0]):
        x, y, z = rx[k], ry[k], rz[k]
        best = -1
        best_w = np.float32(0.0)  # w = 1/t: the nearest hit has the largest w
        bc = np.float32(0.0)
        br = np.float32(0.0)
        for i in range(nt):
            out[i, k, 0] = _OUTSIDE
            out[i, k, 1] = _OUTSIDE
            w = gs[i, 2, 0] * x + gs[i, 2, 1] * y + gs[i, 2, 2] * z
            if not w > best_w:
                continue
            iw = np.float32(1.0) / w
            c = (gs[i, 0, 0] * x + gs[i, 0, 1] * y + gs[i, 0, 2] * z) * iw
            r = (gs[i, 1, 0] * x + gs[i, 1, 1] * y + gs[i, 1, 2] * z) * iw
            if -half <= c <= extents[i, 0] - half and -half <= r <= extents[i, 1] - half:
                best, best_w = i, w
                bc = min(max(c, np.float32(0.0)), extents[i, 0] - np.float32(1.0))
                br = min(max(r, np.float32(0.0)), extents[i, 1] - np.float32(1.0))
        if best >= 0:
            out[best, k, 0] = bc
            out[best, k, 1] = br
            hit[k] = np.float32(1.0)
        else:
            hit[k] = np.float32(0.0)


# ----------------------------------------------------------------------------- ray bundle
@dataclass(frozen=True, eq=False)
class RayBundle:
    """The viewing rays of every sample of a camera's image, computed once.

    ``rays (3, Hs·Ws) float32``: planar x, y, z of unit rays in the camera frame (zero where
    the sample's pixel does not lift); ``Hs = s·height``, ``Ws = s·width``. ``dead
    (height, width) float32``: the fraction of each pixel's samples without a ray.
    ``probes (3, M, 3) float64``: rays at a sparse grid of image positions and 1/s pixel to
    their right and below, to measure texture footprints.
    """

    camera: UnifiedCamera
    supersample: int
    rays: NDArray[np.float32]
    dead: NDArray[np.float32]
    any_dead: bool
    probes: Array

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(height, width)`` of the camera's image, pixels."""
        return _image_shape(self.camera)

    @property
    def shape(self) -> tuple[int, int]:
        """``(Hs, Ws)``, the sample grid."""
        h, w = self.image_shape
        return h * self.supersample, w * self.supersample


def _sample_offsets(s: int) -> tuple[Array, Array]:
    """Offsets ``(dx, dy)``, each ``(s, s)`` indexed by ``(a, b)``, of the rotated-grid samples
    from their pixel's centre (module docstring), in pixels."""
    g = (np.arange(s) + 0.5) / s - 0.5
    gy, gx = np.meshgrid(g, g, indexing="ij")
    return gx - gy / s, gy + gx / s


def _image_shape(camera: UnifiedCamera) -> tuple[int, int]:
    """``(height, width)`` of the image of a camera that can be rendered; raises
    :class:`RenderError` for any other (not a :class:`UnifiedCamera`, or without a size)."""
    own = getattr(camera, "cameras", None)  # a central camera is the one camera of its sensor
    if own is None or len(own) != 1 or own[0] is not camera:
        raise RenderError(f"camera: expected a UnifiedCamera, got {type(camera).__name__}")
    if camera.width is None or camera.height is None:
        raise RenderError("camera: rendering needs the image size (width and height in pixels)")
    return camera.height, camera.width


@lru_cache(maxsize=4)
def ray_bundle(camera: UnifiedCamera, supersample: int = 2) -> RayBundle:
    """The cached :class:`RayBundle` of ``camera`` with ``supersample × supersample`` samples
    per pixel (a small least-recently-used cache keyed by the camera, a frozen dataclass)."""
    H, W = _image_shape(camera)
    if not isinstance(supersample, int) or isinstance(supersample, bool) or not 1 <= supersample <= 8:
        raise RenderError(f"supersample: expected an integer in 1..8, got {supersample!r}")
    s = supersample
    dx, dy = _sample_offsets(s)
    # Sample (i, j) of the (s·H, s·W) grid: pixel (i // s, j // s), offset (i % s, j % s).
    us = np.arange(W * s) // s
    ax, bx = np.arange(H * s) % s, np.arange(W * s) % s
    rays = np.empty((3, H * s, W * s), dtype=np.float32)
    ok_all = np.empty((H * s, W * s), dtype=np.bool_)
    for r0 in range(0, H * s, 256):  # in row blocks: float64 temporaries stay small
        rows = np.arange(r0, min(H * s, r0 + 256))
        uv = np.empty((rows.size, us.size, 2))
        uv[..., 0] = us[None, :] + dx[ax[rows][:, None], bx[None, :]]
        uv[..., 1] = (rows // s)[:, None] + dy[ax[rows][:, None], bx[None, :]]
        _, Xs, ok = camera.lift_measured(uv)
        ok &= np.isfinite(Xs).all(-1)
        Xs = np.where(ok[..., None], Xs, 0.0)
        rays[:, r0 : r0 + rows.size] = np.moveaxis(Xs, -1, 0)
        ok_all[r0 : r0 + rows.size] = ok
    dead = 1.0 - ok_all.reshape(H, s, W, s).mean(axis=(1, 3), dtype=np.float32)
    # Footprint probes: rays at a sparse grid of positions and 1/s pixel to the right and below.
    step = _FOOTPRINT_STEP / s
    pv, pu = np.meshgrid(np.arange(0.0, H - 1, step), np.arange(0.0, W - 1, step), indexing="ij")
    base = np.stack([pu.ravel(), pv.ravel()], -1)
    probes = np.stack([camera.lift(base + off) for off in ([0.0, 0.0], [1.0 / s, 0.0], [0.0, 1.0 / s])])
    keep = np.isfinite(probes).all(-1).all(0)
    return RayBundle(
        camera=camera,
        supersample=s,
        rays=np.ascontiguousarray(rays.reshape(3, -1)),
        dead=np.ascontiguousarray(dead, dtype=np.float32),
        any_dead=bool(dead.max() > 0.0),
        probes=np.ascontiguousarray(probes[:, keep]),
    )


# ----------------------------------------------------------------------------- per target
def _plane_matrix(target: PlanarTarget, cMw: Array, level: int) -> Array | None:
    """``G (3, 3)``: rays (camera frame) → homogeneous texture coordinates of pyramid ``level``,
    third row = 1/t; None when the camera centre lies in the target's plane."""
    oMc = np.linalg.inv(cMw @ target.wMo)
    R, c = oMc[:3, :3], oMc[:3, 3]
    cz = c[2]
    if abs(cz) < 1e-12:
        return None
    # Scaled by 1/c_z²: rows [1, 0, −c_x/c_z], [0, 1, −c_y/c_z], [0, 0, −1/c_z] act on d_o.
    P = np.array([[1.0, 0.0, -c[0] / cz], [0.0, 1.0, -c[1] / cz], [0.0, 0.0, -1.0 / cz]])
    sx, sy = target.texels_per_metre
    W, H = target.size
    f = 0.5**level
    A = np.array(
        [[f * sx, 0.0, f * (sx * 0.5 * W - 0.5)], [0.0, f * sy, f * (sy * 0.5 * H - 0.5)], [0.0, 0.0, 1.0]]
    )
    # The w row must not be scaled by A's last row (it is 1), so 1/t is preserved.
    return A @ P @ R


def _level(target: PlanarTarget, G0: Array, probes: Array) -> int:
    """Pyramid level whose median sample footprint on the target is ≤ ``_MAX_FOOTPRINT`` texels."""
    levels = len(target.levels)
    if levels == 1 or probes.shape[1] == 0:
        return 0
    h = probes @ G0.T  # (3, M, 3): homogeneous texture coordinates at level 0
    w = h[..., 2]
    front = (w > 0).all(0)
    cr = h[:, front, :2] / w[:, front, None]
    th, tw = target.texture.shape
    c0 = cr[0]
    inside = (c0[:, 0] >= -0.5) & (c0[:, 0] <= tw - 0.5) & (c0[:, 1] >= -0.5) & (c0[:, 1] <= th - 0.5)
    if inside.sum() < 4:
        return 0
    d = cr[1:, inside] - c0[inside]  # (2, M', 2): steps of one sample along u and v
    footprint = float(np.median(np.sqrt((d * d).sum(-1)).max(0)))
    if not footprint > _MAX_FOOTPRINT:
        return 0
    return int(min(levels - 1, math.floor(math.log2(footprint / _MAX_FOOTPRINT)) + 1))


# ----------------------------------------------------------------------------- rendering
class Renderer:
    """Renders views of planar targets through one camera (module docstring: conventions).

    ``Renderer(camera, supersample=2)`` holds the camera's cached :class:`RayBundle` and the
    scratch buffers of its sample grid, so successive frames allocate nothing large. Not
    thread-safe (the buffers are shared between calls).
    """

    def __init__(self, camera: UnifiedCamera, supersample: int = 2) -> None:
        self.bundle = ray_bundle(camera, supersample)
        self.camera = camera
        self.supersample = supersample
        n = self.bundle.rays.shape[1]
        self._mx = np.empty(n, dtype=np.float32)
        self._my = np.empty(n, dtype=np.float32)
        self._maps: NDArray[np.float32] | None = None
        self._hit: NDArray[np.float32] | None = None

    def render(
        self,
        wMc: ArrayLike,
        targets: PlanarTarget | Sequence[PlanarTarget],
        *,
        noise_std: float = 0.0,
        blur_sigma: float = 0.0,
        seed: int | None = None,
        background: int = 0,
    ) -> NDArray[np.uint8]:
        """The grayscale image ``(height, width) uint8`` of ``targets`` seen from ``wMc (4, 4)``.

        ``noise_std`` (grey levels) and ``blur_sigma`` (pixels) are ≥ 0; ``seed`` seeds the
        noise (``numpy.random.default_rng``); ``background`` (0–255) is the value of rays
        that hit no target.
        """
        wMc = np.asarray(wMc, dtype=float)
        if wMc.shape != (4, 4) or not np.isfinite(wMc).all():
            raise RenderError(f"wMc: expected a finite 4x4 camera pose, got shape {wMc.shape}")
        if isinstance(targets, PlanarTarget):
            targets = [targets]
        for name, value in (("noise_std", noise_std), ("blur_sigma", blur_sigma)):
            if not (math.isfinite(value) and value >= 0):
                raise RenderError(f"{name}: expected a finite value >= 0, got {value!r}")
        if not 0 <= int(background) <= 255:
            raise RenderError(f"background: expected a grey level in 0..255, got {background!r}")
        bg = int(background)
        cMw = np.linalg.inv(wMc)
        b = self.bundle
        Hs, Ws = b.shape
        rx, ry, rz = b.rays[0], b.rays[1], b.rays[2]
        # Per target: its pyramid level and ray-to-texture matrix.
        jobs = []
        for t in targets:
            G0 = _plane_matrix(t, cMw, 0)
            if G0 is None:
                continue
            lvl = _level(t, G0, b.probes)
            G = _plane_matrix(t, cMw, lvl)
            if G is not None:  # None exactly when G0 is: the test does not depend on the level
                jobs.append((t.levels[lvl], G))
        if not jobs:
            samples = None
        elif len(jobs) == 1:
            tex, G = jobs[0]
            _map_one(rx, ry, rz, G.astype(np.float32), tex.shape[1], tex.shape[0], self._mx, self._my)
            samples = cv2.remap(
                tex,
                self._mx.reshape(Hs, Ws),
                self._my.reshape(Hs, Ws),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=bg,
            )
        else:
            nt = len(jobs)
            if self._maps is None or self._maps.shape[0] != nt:
                self._maps = np.empty((nt, rx.shape[0], 2), dtype=np.float32)
            if self._hit is None:
                self._hit = np.empty(rx.shape[0], dtype=np.float32)
            gs = np.stack([G for _, G in jobs]).astype(np.float32)
            ext = np.array([[tex.shape[1], tex.shape[0]] for tex, _ in jobs], dtype=np.float32)
            _map_nearest(rx, ry, rz, gs, ext, self._maps, self._hit)
            acc = np.float32(bg) * (1.0 - self._hit.reshape(Hs, Ws))
            for i, (tex, _) in enumerate(jobs):
                acc += cv2.remap(
                    tex,
                    self._maps[i].reshape(Hs, Ws, 2),
                    None,
                    cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE,
                ).astype(np.float32) * (self._maps[i, :, 0] != _OUTSIDE).reshape(Hs, Ws)
            samples = acc
        return self._finish(samples, bg, noise_std, blur_sigma, seed)

    def _finish(
        self, samples: NDArray | None, bg: int, noise_std: float, blur_sigma: float, seed: int | None
    ) -> NDArray[np.uint8]:
        b, s = self.bundle, self.supersample
        shape = b.image_shape
        if samples is None:
            img: NDArray = np.full(shape, bg, dtype=np.float32 if (b.any_dead and bg) else np.uint8)
        elif s == 1:
            img = samples
        else:
            img = cv2.resize(samples, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
        plain = noise_std == 0.0 and blur_sigma == 0.0
        if plain and img.dtype == np.uint8 and not (b.any_dead and bg):
            return img
        img = img.astype(np.float32)
        if b.any_dead and bg:
            img -= np.float32(bg) * b.dead  # samples without a ray count as black
        if blur_sigma > 0.0:
            img = cv2.GaussianBlur(img, (0, 0), blur_sigma, borderType=cv2.BORDER_REPLICATE)
        if noise_std > 0.0:
            img += np.random.default_rng(seed).normal(0.0, noise_std, shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render(
    camera: UnifiedCamera,
    wMc: ArrayLike,
    targets: PlanarTarget | Sequence[PlanarTarget],
    *,
    supersample: int = 2,
    noise_std: float = 0.0,
    blur_sigma: float = 0.0,
    seed: int | None = None,
    background: int = 0,
) -> NDArray[np.uint8]:
    """The grayscale image ``(camera.height, camera.width) uint8`` of planar ``targets`` seen by
    ``camera`` at pose ``wMc (4, 4)`` (camera frame → world), see :meth:`Renderer.render`.

    The camera's ray bundle is cached (:func:`ray_bundle`); for a sequence of frames a
    :class:`Renderer` also reuses its buffers. For a rig of cameras ``(camera_i, cMr_i)``, call
    this per camera with ``wMc_i = wMr · inverse(cMr_i)``.
    """
    return _renderer(camera, supersample).render(
        wMc, targets, noise_std=noise_std, blur_sigma=blur_sigma, seed=seed, background=background
    )


def render_rig(
    rig: CameraRig, wMr: ArrayLike, targets: PlanarTarget | Sequence[PlanarTarget], **options: Any
) -> list[NDArray[np.uint8]]:
    """The image of every camera of ``rig`` at the rig pose ``wMr (4, 4)``: camera ``k`` is at
    ``wMr · rMc[k]``; ``options`` as :func:`render`."""
    wMr = np.asarray(wMr, dtype=float)
    return [render(cam, wMr @ rMc, targets, **options) for cam, rMc in zip(rig.cameras, rig.rMc, strict=True)]


@lru_cache(maxsize=2)
def _renderer(camera: UnifiedCamera, supersample: int) -> Renderer:
    return Renderer(camera, supersample)
