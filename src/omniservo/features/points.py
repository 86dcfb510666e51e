"""Point features: normalised image-plane points and points on the unit sphere.

Both are functions of the viewing rays and of the points' ranges ``ρ = ‖X‖`` (metres, camera
frame), so one code path serves every camera that lifts to rays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.cameras.projection import normalized_jacobian_one
from omniservo.cameras.sensor import Sensor
from omniservo.cameras.unified import UnifiedCamera
from omniservo.features.feature import Evaluated
from omniservo.geometry import inverse, twist_transform
from omniservo.observation import Observation

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def image_point_rows_one(
    x: float, y: float, sx: float, sy: float, sz: float, r: float, xi: float, L: Array, row: int
) -> None:  # pragma: no cover - compiled
    """The two rows ``L[row:row + 2]`` of the normalised point ``(x, y)`` with unit ray ``s`` and
    range ``r`` (metres) (compiled helper of :func:`image_points_interaction`)."""
    X, Y, Z = r * sx, r * sy, r * sz
    a0, a1, a2, b0, b1, b2 = normalized_jacobian_one(x, y, sx, sy, sz, r, xi)
    # L = dm/dX · [−I, [X]×]; a row j times [X]× is j × X
    L[row, 0], L[row, 1], L[row, 2] = -a0, -a1, -a2
    L[row, 3], L[row, 4], L[row, 5] = a1 * Z - a2 * Y, a2 * X - a0 * Z, a0 * Y - a1 * X
    L[row + 1, 0], L[row + 1, 1], L[row + 1, 2] = -b0, -b1, -b2
    L[row + 1, 3], L[row + 1, 4], L[row + 1, 5] = b1 * Z - b2 * Y, b2 * X - b0 * Z, b0 * Y - b1 * X


@batch_kernel
def _image_points_kernel(
    m: Array, s: Array, rho: Array, xi: float, L: Array, nchunks: int
) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, m.shape[0]):
            image_point_rows_one(m[k, 0], m[k, 1], s[k, 0], s[k, 1], s[k, 2], rho[k], xi, L[k], 0)


def image_points_interaction(
    camera: UnifiedCamera, m: ArrayLike, rho: ArrayLike, rays: ArrayLike | None = None
) -> Array:
    """Interaction matrix ``(..., 2N, 6)`` of normalised image points ``m: (..., N, 2)``.

    ``rho: (..., N)`` is each point's range ‖X‖ (metres); ``rays: (..., N, 3)`` are the unit
    rays of ``m`` (computed with the camera's lift when not given). The 3D point is
    ``X = ρ · ray`` and ``L = dm/dX · [−I, [X]×]`` (the chain rule through the unified
    projection, Tahri eq. 1); for a perspective camera (ξ = 0) this is the classical
    ``[[−1/Z, 0, x/Z, xy, −(1 + x²), y], [0, −1/Z, y/Z, 1 + y², −xy, −x]]``.
    Rows are ordered x₀, y₀, x₁, y₁, … (ViSP's order).
    """
    m = np.asarray(m, dtype=float)
    s = camera.lift_normalized(m) if rays is None else np.asarray(rays, dtype=float)
    rho = np.asarray(rho, dtype=float)
    if rho.shape != m.shape[:-1]:
        rho = np.broadcast_to(rho, m.shape[:-1])
    flat_m = np.ascontiguousarray(m.reshape(-1, 2))
    L = np.empty((flat_m.shape[0], 2, 6))
    _image_points_kernel(
        flat_m,
        np.ascontiguousarray(s.reshape(-1, 3)),
        np.ascontiguousarray(rho.reshape(-1)),
        float(camera.xi),
        L,
    )
    return L.reshape(m.shape[:-2] + (2 * m.shape[-2], 6))


@numba.njit(cache=True, inline="always")
def sphere_point_rows_one(
    sx: float, sy: float, sz: float, rho: float, L: Array, row: int
) -> None:  # pragma: no cover
    """The three rows ``L[row:row + 3]`` of the unit ray ``s`` at range ``rho`` (metres) (compiled
    helper of :func:`sphere_points_interaction`)."""
    ir = 1.0 / rho
    for i in range(3):
        si = sx if i == 0 else (sy if i == 1 else sz)
        L[row + i, 0] = (si * sx - (1.0 if i == 0 else 0.0)) * ir
        L[row + i, 1] = (si * sy - (1.0 if i == 1 else 0.0)) * ir
        L[row + i, 2] = (si * sz - (1.0 if i == 2 else 0.0)) * ir
    L[row, 3], L[row, 4], L[row, 5] = 0.0, -sz, sy
    L[row + 1, 3], L[row + 1, 4], L[row + 1, 5] = sz, 0.0, -sx
    L[row + 2, 3], L[row + 2, 4], L[row + 2, 5] = -sy, sx, 0.0


@batch_kernel
def _sphere_points_kernel(s: Array, rho: Array, L: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, s.shape[0]):
            sphere_point_rows_one(s[k, 0], s[k, 1], s[k, 2], rho[k], L[k], 0)


def sphere_points_interaction(s: ArrayLike, rho: ArrayLike) -> Array:
    """Interaction matrix ``(..., 3N, 6)`` of points on the unit sphere ``s: (..., N, 3)``.

    Tahri eq. (74) with the range ``rho: (..., N)`` (metres):
    ``L = [(−I + s sᵀ)/ρ, [s]×]``. Rows are ordered x₀, y₀, z₀, x₁, ….
    """
    s = np.asarray(s, dtype=float)
    rho = np.asarray(rho, dtype=float)
    if rho.shape != s.shape[:-1]:
        rho = np.broadcast_to(rho, s.shape[:-1])
    flat = np.ascontiguousarray(s.reshape(-1, 3))
    L = np.empty((flat.shape[0], 3, 6))
    _sphere_points_kernel(flat, np.ascontiguousarray(rho.reshape(-1)), L)
    return L.reshape(s.shape[:-2] + (3 * s.shape[-2], 6))


@dataclass(frozen=True)
class ImagePoints:
    """Normalised image-plane points ``s = (x₀, y₀, x₁, …)``: the classical IBVS feature."""

    camera: UnifiedCamera
    name: str = "image points"

    def value(self, obs: Observation) -> Array:
        """``s: (B, 2N)`` from the observation's normalised points."""
        return obs.m.reshape(obs.m.shape[0], -1)

    def interaction(self, obs: Observation, rho: Array) -> Array:
        """``L: (B, 2N, 6)`` at the observed points with ranges ``rho: (B, N)`` (metres)."""
        return image_points_interaction(self.camera, obs.m, rho, obs.rays)

    def evaluate(self, obs: Observation, rho: Array | None) -> Evaluated:
        """``s``, and with ranges ``rho: (B, N)`` (metres) ``L`` (one pass). ``L`` of a point is
        defined wherever the point is visible (its range is then positive): no validity mask."""
        return Evaluated(self.value(obs), None if rho is None else self.interaction(obs, rho))


@dataclass(frozen=True)
class SpherePoints:
    """Points on the unit sphere ``s = (Xs₀, Xs₁, …)``, any central camera (Tahri eq. 74)."""

    name: str = "sphere points"

    def value(self, obs: Observation) -> Array:
        """``s: (B, 3N)`` from the observation's unit rays."""
        return obs.rays.reshape(obs.rays.shape[0], -1)

    def interaction(self, obs: Observation, rho: Array) -> Array:
        """``L: (B, 3N, 6)`` at the observed rays with ranges ``rho: (B, N)`` (metres)."""
        return sphere_points_interaction(obs.rays, rho)

    def evaluate(self, obs: Observation, rho: Array | None) -> Evaluated:
        """``s``, and with ranges ``rho: (B, N)`` (metres) ``L`` (one pass). ``L`` of a point is
        defined wherever the point is visible (its range is then positive): no validity mask."""
        return Evaluated(self.value(obs), None if rho is None else self.interaction(obs, rho))


@dataclass(frozen=True, eq=False)
class RigPoints:
    """Classical multi-camera IBVS: every camera's point features — normalised image points
    (``kind = "image"``) or unit rays (``"sphere"``), each in its own camera frame — stacked, with
    each camera's interaction matrix carried to the sensor (rig) frame by its twist transform.

    ``cameras`` are the sub-cameras and ``cVs (K, 6, 6)`` the twist transforms from the sensor
    frame to each (``cVs = twist_transform(sMc⁻¹)``); :meth:`of` takes both from a sensor.
    Camera ``k``'s rows ``L_c`` act on its own twist; with the sensor's twist ``v_s`` that is
    ``v_c = cVs v_s``, so its rows on the sensor twist are ``L_c · cVs``.
    """

    kind: Literal["image", "sphere"]
    cameras: tuple[UnifiedCamera, ...]
    cVs: Array

    @classmethod
    def of(cls, sensor: Sensor, kind: Literal["image", "sphere"]) -> RigPoints:
        """The point features of every sub-camera of ``sensor`` (a rig)."""
        return cls(kind, tuple(sensor.cameras), twist_transform(inverse(sensor.rMc)))

    @property
    def name(self) -> str:
        """``"rig image points"`` or ``"rig sphere points"``."""
        return f"rig {self.kind} points"

    def value(self, obs: Observation) -> Array:
        """``s: (B, 2F)`` normalised points or ``(B, 3F)`` unit rays, each in its own camera."""
        x = obs.m if self.kind == "image" else obs.rays
        return x.reshape(x.shape[0], -1)

    def interaction(self, obs: Observation, rho: Array) -> Array:
        """``L: (B, 2F or 3F, 6)`` acting on the sensor twist; ``rho: (B, F)`` ranges in each
        camera (metres)."""
        cam_of = np.asarray(obs.camera_index)
        if cam_of.size and not 0 <= cam_of.min() <= cam_of.max() < len(self.cameras):
            raise ValueError("camera_index: the observation's features name cameras the rig does not have")
        rows = 2 if self.kind == "image" else 3
        B, F = obs.m.shape[:2]
        L = np.empty((B, F, rows, 6))
        for k, camera in enumerate(self.cameras):
            sel = np.flatnonzero(cam_of == k)
            if sel.size == 0:
                continue
            if self.kind == "image":
                Lk = image_points_interaction(camera, obs.m[:, sel], rho[:, sel], obs.rays[:, sel])
            else:
                Lk = sphere_points_interaction(obs.rays[:, sel], rho[:, sel])
            L[:, sel] = Lk.reshape(B, sel.size, rows, 6) @ self.cVs[k]
        return L.reshape(B, F * rows, 6)

    def evaluate(self, obs: Observation, rho: Array | None) -> Evaluated:
        """``s``, and with ranges ``rho: (B, N)`` (metres) ``L`` (one pass). ``L`` of a point is
        defined wherever the point is visible (its range is then positive): no validity mask."""
        return Evaluated(self.value(obs), None if rho is None else self.interaction(obs, rho))
