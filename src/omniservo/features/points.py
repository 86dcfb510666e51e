"""Point features: normalised image-plane points and points on the unit sphere.

Both are functions of the viewing rays and of the points' ranges ``ρ = ‖X‖`` (metres, camera
frame), so one code path serves every camera that lifts to rays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.observation import Observation, RayObservation

Array = NDArray[np.float64]


@batch_kernel
def _image_points_kernel(
    m: Array, s: Array, rho: Array, xi: float, L: Array, nchunks: int
) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, m.shape[0]):
            x, y = m[k, 0], m[k, 1]
            sx, sy, sz = s[k, 0], s[k, 1], s[k, 2]
            r = rho[k]
            X, Y, Z = r * sx, r * sy, r * sz
            # dm/dX = (e_i − m_i ∇den)/den with den = Z + ξρ = ρ(s_z + ξ), ∇den = ξ s + e_z
            inv = 1.0 / (r * (sz + xi))
            gx, gy, gz = xi * sx, xi * sy, xi * sz + 1.0
            for row in range(2):
                mi = x if row == 0 else y
                j0 = ((1.0 if row == 0 else 0.0) - mi * gx) * inv
                j1 = ((1.0 if row == 1 else 0.0) - mi * gy) * inv
                j2 = -mi * gz * inv
                # L = dm/dX · [−I, [X]×]; a row j times [X]× is j × X
                L[k, row, 0], L[k, row, 1], L[k, row, 2] = -j0, -j1, -j2
                L[k, row, 3] = j1 * Z - j2 * Y
                L[k, row, 4] = j2 * X - j0 * Z
                L[k, row, 5] = j0 * Y - j1 * X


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
    rho = np.broadcast_to(np.asarray(rho, dtype=float), m.shape[:-1])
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


@batch_kernel
def _sphere_points_kernel(s: Array, rho: Array, L: Array, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, s.shape[0]):
            ir = 1.0 / rho[k]
            sx, sy, sz = s[k, 0], s[k, 1], s[k, 2]
            for i in range(3):
                si = s[k, i]
                L[k, i, 0] = (si * sx - (1.0 if i == 0 else 0.0)) * ir
                L[k, i, 1] = (si * sy - (1.0 if i == 1 else 0.0)) * ir
                L[k, i, 2] = (si * sz - (1.0 if i == 2 else 0.0)) * ir
            L[k, 0, 3], L[k, 0, 4], L[k, 0, 5] = 0.0, -sz, sy
            L[k, 1, 3], L[k, 1, 4], L[k, 1, 5] = sz, 0.0, -sx
            L[k, 2, 3], L[k, 2, 4], L[k, 2, 5] = -sy, sx, 0.0


def sphere_points_interaction(s: ArrayLike, rho: ArrayLike) -> Array:
    """Interaction matrix ``(..., 3N, 6)`` of points on the unit sphere ``s: (..., N, 3)``.

    Tahri eq. (74) with the range ``rho: (..., N)`` (metres):
    ``L = [(−I + s sᵀ)/ρ, [s]×]``. Rows are ordered x₀, y₀, z₀, x₁, ….
    """
    s = np.asarray(s, dtype=float)
    rho = np.broadcast_to(np.asarray(rho, dtype=float), s.shape[:-1])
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


def _rig_interaction(
    rig: CameraRig, obs: RayObservation, per_camera: Callable[..., Array], rows: int
) -> Array:
    """Stack per-camera point interaction matrices carried to the rig frame.

    Camera ``k``'s rows ``L_c`` (``rows`` per feature) act on its own twist; with the rig's
    twist ``x_r`` that is ``x_c = cVr x_r``, so its rows in the rig frame are ``L_c · cVr``.
    """
    cam_of = np.asarray(obs.camera_index)
    if cam_of.size and not 0 <= cam_of.min() <= cam_of.max() < len(rig.cameras):
        raise ValueError("camera_index: the observation's features name cameras the rig does not have")
    B, F = obs.m.shape[:2]
    L = np.empty((B, F, rows, 6))
    for k, camera in enumerate(rig.cameras):
        sel = np.flatnonzero(cam_of == k)
        if sel.size == 0:
            continue
        Lk = per_camera(camera, sel).reshape(B, sel.size, rows, 6)
        L[:, sel] = Lk @ rig.cVr[k]
    return L.reshape(B, F * rows, 6)


@dataclass(frozen=True)
class RigImagePoints:
    """Classical multi-camera IBVS: every camera's normalised image points, stacked, each
    camera's interaction matrix carried to the rig frame by its twist transform."""

    rig: CameraRig
    name: str = "rig image points"

    def value(self, obs: Observation) -> Array:
        """``s: (B, 2F)``: the features' normalised points, each in its own camera."""
        return obs.m.reshape(obs.m.shape[0], -1)

    def interaction(self, obs: RayObservation, rho: Array) -> Array:
        """``L: (B, 2F, 6)`` acting on the rig twist; ``rho: (B, F)`` ranges in each camera (m)."""
        return _rig_interaction(
            self.rig,
            obs,
            lambda cam, sel: image_points_interaction(cam, obs.m[:, sel], rho[:, sel], obs.rays[:, sel]),
            2,
        )


@dataclass(frozen=True)
class RigSpherePoints:
    """Multi-camera sphere-point IBVS: each camera's unit rays in its own frame, stacked, with
    the interaction matrices carried to the rig frame."""

    rig: CameraRig
    name: str = "rig sphere points"

    def value(self, obs: Observation) -> Array:
        """``s: (B, 3F)``: the features' unit rays, each in its own camera frame."""
        return obs.rays.reshape(obs.rays.shape[0], -1)

    def interaction(self, obs: RayObservation, rho: Array) -> Array:
        """``L: (B, 3F, 6)`` acting on the rig twist; ``rho: (B, F)`` ranges in each camera (m)."""
        return _rig_interaction(
            self.rig, obs, lambda cam, sel: sphere_points_interaction(obs.rays[:, sel], rho[:, sel]), 3
        )
