"""What a camera measures of the target at a batch of poses."""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.cameras.unified import UnifiedCamera, in_image_one, lift_one, project_one
from omniservo.geometry import plucker_lines

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Observation:
    """Measurements of ``N`` target points by ``B`` cameras.

    ``pixels (B, N, 2)``, normalised points ``m (B, N, 2)`` and unit rays ``rays (B, N, 3)``
    (camera frame) come from the (possibly noisy) pixels; ``rho (B, N)`` is each point's
    true range ‖X‖ in metres (simulation only) and ``visible (B, N)`` the visibility mask.
    """

    pixels: Array
    m: Array
    rays: Array
    rho: Array
    visible: NDArray[np.bool_]

    def take(self, order: NDArray[np.int64]) -> Observation:
        """The observation with its points reordered: point ``i`` becomes ``order[i]``."""
        return Observation(
            self.pixels[:, order],
            self.m[:, order],
            self.rays[:, order],
            self.rho[:, order],
            self.visible[:, order],
        )


@dataclass(frozen=True)
class RayObservation(Observation):
    """Measurements of ``F`` ray features by ``B`` generalised cameras (rigs, ray cameras).

    Feature ``j`` is target point ``point_index[j]`` seen by sub-camera ``camera_index[j]``.
    Besides the per-camera measurements of :class:`Observation` (``pixels``, ``m`` and
    ``rays`` in that sub-camera's own frame; NaN pixels for a camera without an image), it
    holds the viewing lines in the rig frame as Plücker coordinates (Comport eq. 5, 14–15):
    unit directions ``directions (B, F, 3)`` and moments ``moments (B, F, 3)``,
    ``q′ = q̂ × Pᶜ`` (metres), both as measured (possibly noisy); ``centres (F, 3)``, the
    rig-fixed point ``Pᶜ`` each ray passes through (metres); and, for simulation only, the true
    points ``points (B, F, 3)`` in the rig frame and ``rho (B, F)`` = ‖P − Pᶜ‖.
    """

    directions: Array = field(default_factory=lambda: np.empty((0, 0, 3)))
    moments: Array = field(default_factory=lambda: np.empty((0, 0, 3)))
    centres: Array = field(default_factory=lambda: np.empty((0, 3)))
    points: Array = field(default_factory=lambda: np.empty((0, 0, 3)))
    camera_index: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    point_index: NDArray[np.int64] = field(default_factory=lambda: np.empty(0, dtype=np.int64))

    @classmethod
    def from_lines(cls, origins: Array, directions: Array, depth: Array | None = None) -> RayObservation:
        """A one-trial observation of measured lines: a point ``origins (F, 3)`` and a direction
        ``directions (F, 3)`` per line (metres, rig frame), e.g. from a generalised sensor's
        calibration table. ``depth (F,)``: estimated ranges from the origins (metres; default
        1), used as ``rho`` and to place ``points`` (the interaction matrices need them)."""
        O = np.asarray(origins, dtype=float).reshape(-1, 3)
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        if O.shape != d.shape or not np.isfinite(O).all():
            raise ValueError("origins, directions: expected finite (F, 3) arrays of the same shape")
        q, moment = plucker_lines(O, d)
        F = q.shape[0]
        rho = np.ones(F) if depth is None else np.broadcast_to(np.asarray(depth, dtype=float), (F,))
        nan2 = np.full((1, F, 2), np.nan)
        return cls(
            nan2, nan2, q[None], np.array(rho, dtype=float)[None], np.ones((1, F), dtype=bool),
            q[None], moment[None], O, (O + rho[:, None] * q)[None],
            np.zeros(F, dtype=np.int64), np.arange(F, dtype=np.int64),
        )  # fmt: skip

    def take(self, order: NDArray[np.int64]) -> RayObservation:
        """The observation with its features reordered: feature ``j`` becomes ``order[j]``."""
        return RayObservation(
            self.pixels[:, order],
            self.m[:, order],
            self.rays[:, order],
            self.rho[:, order],
            self.visible[:, order],
            self.directions[:, order],
            self.moments[:, order],
            self.centres[order],
            self.points[:, order],
            self.camera_index[order],
            self.point_index[order],
        )


@numba.njit(cache=True, inline="always")
def to_frame_one(
    M: Array, b: int, x: float, y: float, z: float
) -> tuple[float, float, float]:  # pragma: no cover
    """``Rᵀ (p − t)`` for ``M[b] = (R, t)``: the point ``p = (x, y, z)`` of the outer frame in the
    frame ``M[b]`` places there (compiled helper)."""
    dx, dy, dz = x - M[b, 0, 3], y - M[b, 1, 3], z - M[b, 2, 3]
    return (
        M[b, 0, 0] * dx + M[b, 1, 0] * dy + M[b, 2, 0] * dz,
        M[b, 0, 1] * dx + M[b, 1, 1] * dy + M[b, 2, 1] * dz,
        M[b, 0, 2] * dx + M[b, 1, 2] * dy + M[b, 2, 2] * dz,
    )


@numba.njit(cache=True, inline="always")
def in_frame_one(wMc: Array, b: int, P: Array, n: int) -> tuple[float, float, float]:  # pragma: no cover
    """``wRcᵀ (X_w − wtc)``: world point ``n`` in the frame (camera, rig) of pose ``b`` (compiled helper)."""
    return to_frame_one(wMc, b, P[n, 0], P[n, 1], P[n, 2])


@batch_kernel
def _camera_points_kernel(wMc: Array, P: Array, out: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, wMc.shape[0]):
            for n in range(P.shape[0]):
                out[b, n, 0], out[b, n, 1], out[b, n, 2] = in_frame_one(wMc, b, P, n)


def camera_points(wMc: Array, points_w: Array) -> Array:
    """Target points in the camera frames ``(B, N, 3)`` for poses ``wMc: (B, 4, 4)``, ``points_w: (N, 3)``.

    ``X_c = wRcᵀ (X_w − wtc)`` (metres).
    """
    wMc = np.ascontiguousarray(wMc, dtype=float)
    points_w = np.ascontiguousarray(points_w, dtype=float)
    out = np.empty((wMc.shape[0], points_w.shape[0], 3))
    _camera_points_kernel(wMc, points_w, out)
    return out


@batch_kernel
def _observe_kernel(
    wMc: Array,
    P: Array,
    prm: Array,
    noise: Array,
    uv: Array,
    m: Array,
    rays: Array,
    rho: Array,
    vis: Array,
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    noisy = noise.shape[0] > 0
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, wMc.shape[0]):
            for n in range(P.shape[0]):
                x, y, z = in_frame_one(wMc, b, P, n)
                rho[b, n] = np.sqrt(x * x + y * y + z * z)
                _, _, _, u, v, seen = project_one(x, y, z, prm)
                if noisy:
                    u += noise[b, n, 0]
                    v += noise[b, n, 1]
                    seen = seen and in_image_one(u, v, prm)
                uv[b, n, 0], uv[b, n, 1] = u, v
                m[b, n, 0], m[b, n, 1], rays[b, n, 0], rays[b, n, 1], rays[b, n, 2], ok = lift_one(u, v, prm)
                vis[b, n] = seen and ok


def observe(camera: UnifiedCamera, wMc: Array, points_w: Array, noise: Array | None = None) -> Observation:
    """Observe ``points_w: (N, 3)`` (world, metres) from poses ``wMc: (B, 4, 4)``.

    ``noise (B, N, 2)`` is added to the pixels. A point is visible when its true projection
    is valid and inside the image and, with noise, its measured pixel is still inside the
    image; in every case the measured pixel must lift to the sphere (one compiled pass).
    """
    wMc = np.ascontiguousarray(wMc, dtype=float)
    P = np.ascontiguousarray(points_w, dtype=float)
    B, N = wMc.shape[0], P.shape[0]
    uv, m, rays = np.empty((B, N, 2)), np.empty((B, N, 2)), np.empty((B, N, 3))
    rho, vis = np.empty((B, N)), np.empty((B, N), dtype=bool)
    nz = _NO_NOISE if noise is None else np.ascontiguousarray(noise, dtype=float)
    _observe_kernel(wMc, P, camera.params, nz, uv, m, rays, rho, vis)
    return Observation(uv, m, rays, rho, vis)


_NO_NOISE = np.empty((0, 0, 2))
