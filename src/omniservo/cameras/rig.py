"""Camera rigs: several central cameras rigidly mounted on one body, seen as one generalised camera.

Each camera ``k`` has its pose ``rMc[k]`` in the rig frame ``r``. A world point seen by
camera ``k`` gives a viewing line in the rig frame, in Plücker coordinates (Comport et al.
2011, eq. 2–5 and 14–15): the unit direction ``q̂ = rRc · Xs`` (``Xs`` the camera's lifted
ray) and the moment ``q′ = q̂ × Pᶜ``, with ``Pᶜ = rtc`` the camera centre in the rig frame.
This is the paper's "multi-camera system" (Sec. III-B.2), here with any unified-model camera
(perspective, mirror, fisheye) rather than only pinholes.

The features of a rig are the (point, camera) pairs visible at the desired pose
(:meth:`CameraRig.features`): by default a camera measures every target point it sees there,
and only those; ``assigned[k]``, when given, names the target points camera ``k`` measures
instead (each must be visible to it at the desired pose) — for a camera that also sees, near
its border, points meant for another one, and would lose them as soon as the rig moves. The
simulator observes exactly those pairs at every iteration. A rig implements the
:class:`~omniservo.cameras.sensor.Sensor` contract.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.arrays import float_array
from omniservo.cameras.edge import edge_margin_one
from omniservo.cameras.projection import in_image_one, lift_one, project_one
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import SetupError
from omniservo.geometry import (
    compose,
    in_frame_one,
    inverse,
    is_rigid,
    pose_to_matrix,
    to_frame_one,
    twist_transform,
)
from omniservo.noise import Noise
from omniservo.observation import FeatureSet, Observation

Array = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def plucker_one(
    qx: float,
    qy: float,
    qz: float,
    C: Array,
    j: int,
    noise: Array,
    b: int,
    sig_dir: float,
    sig_mom: float,
    dirs: Array,
    moms: Array,
) -> None:  # pragma: no cover - compiled
    """Write the measured Plücker line of feature ``j`` for trial ``b`` from the direction
    ``q`` towards the point: the moment ``q̂ × C`` perturbed by ``sig_mom · n′``, and the unit
    direction perturbed by ``sig_dir · n`` then renormalised (``n, n′`` = standard normals
    ``noise[b, j, 2:5]``, ``[5:8]``). The two halves of the line are measured independently,
    as in Comport Fig. 4: noise on q̂ does not enter q′ (pixel noise, upstream, enters both)."""
    nq = np.sqrt(qx * qx + qy * qy + qz * qz)
    if nq > 0.0:
        qx, qy, qz = qx / nq, qy / nq, qz / nq
    cx, cy, cz = C[j, 0], C[j, 1], C[j, 2]
    mx, my, mz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx
    if noise.shape[0] > 0 and sig_mom > 0.0:
        mx += sig_mom * noise[b, j, 5]
        my += sig_mom * noise[b, j, 6]
        mz += sig_mom * noise[b, j, 7]
    if noise.shape[0] > 0 and sig_dir > 0.0:
        qx += sig_dir * noise[b, j, 2]
        qy += sig_dir * noise[b, j, 3]
        qz += sig_dir * noise[b, j, 4]
        nq = np.sqrt(qx * qx + qy * qy + qz * qz)
        qx, qy, qz = qx / nq, qy / nq, qz / nq
    dirs[b, j, 0], dirs[b, j, 1], dirs[b, j, 2] = qx, qy, qz
    moms[b, j, 0], moms[b, j, 1], moms[b, j, 2] = mx, my, mz


@batch_kernel
def _rig_observe_kernel(
    wMr: Array,
    P: Array,
    rMc: Array,
    prm: Array,
    fcam: NDArray[np.int64],
    fpt: NDArray[np.int64],
    C: Array,
    noise: Array,
    sig_px: float,
    sig_dir: float,
    sig_mom: float,
    uv: Array,
    m: Array,
    rays: Array,
    rho: Array,
    vis: Array,
    dirs: Array,
    moms: Array,
    pts: Array,
    margin: Array,
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    noisy = noise.shape[0] > 0
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, wMr.shape[0]):
            for j in range(fcam.shape[0]):
                k = fcam[j]
                xr, yr, zr = in_frame_one(wMr, b, P, fpt[j])
                pts[b, j, 0], pts[b, j, 1], pts[b, j, 2] = xr, yr, zr
                x, y, z = to_frame_one(rMc, k, xr, yr, zr)  # X_c = rRcᵀ (X_r − rtc)
                rho[b, j] = np.sqrt(x * x + y * y + z * z)
                p = prm[k]
                tx, ty, u, v, _, seen = project_one(x, y, z, p)
                margin[b, j] = edge_margin_one(tx, ty, u, v, p) if seen else np.nan
                if noisy and sig_px > 0.0:
                    u += sig_px * noise[b, j, 0]
                    v += sig_px * noise[b, j, 1]
                    seen = seen and in_image_one(u, v, p)
                uv[b, j, 0], uv[b, j, 1] = u, v
                m[b, j, 0], m[b, j, 1], sx, sy, sz, ok = lift_one(u, v, p)
                rays[b, j, 0], rays[b, j, 1], rays[b, j, 2] = sx, sy, sz
                vis[b, j] = seen and ok
                qx = rMc[k, 0, 0] * sx + rMc[k, 0, 1] * sy + rMc[k, 0, 2] * sz
                qy = rMc[k, 1, 0] * sx + rMc[k, 1, 1] * sy + rMc[k, 1, 2] * sz
                qz = rMc[k, 2, 0] * sx + rMc[k, 2, 1] * sy + rMc[k, 2, 2] * sz
                plucker_one(qx, qy, qz, C, j, noise, b, sig_dir, sig_mom, dirs, moms)


MAX_MOUNT = 1e6
"""Metres: a camera mounted farther than this from its rig's origin is refused."""
NO_NOISE = np.empty((0, 0, 8))  # "no noise" for the observation kernels


@dataclass(frozen=True, eq=False)
class CameraRig:
    """Cameras ``cameras[k]`` at poses ``rMc[k]: (4, 4)`` in the rig frame (metres).

    Use :meth:`from_poses` to give the poses as pose vectors ``[t, θu]``. ``assigned``, when
    given, holds per camera the indices of the target points it measures (``None`` for a
    camera that measures every point it sees at the desired pose; see :meth:`features`).
    """

    cameras: tuple[UnifiedCamera, ...]
    rMc: Array = field(repr=False)
    assigned: tuple[tuple[int, ...] | None, ...] | None = None
    _prm: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if len(self.cameras) == 0:
            raise ValueError("cameras: a rig needs at least one camera")
        for k, cam in enumerate(self.cameras):
            own = getattr(cam, "cameras", None)  # a central camera is the one camera of its sensor
            if own is None or len(own) != 1 or own[0] is not cam:
                raise ValueError(f"cameras[{k}]: expected a UnifiedCamera, got {type(cam).__name__}")
        K = len(self.cameras)
        rMc = float_array("rMc", self.rMc, (None, 4, 4)).copy()
        if rMc.shape[0] != K:
            raise ValueError(f"rMc: expected {K} poses (one per camera), got shape {rMc.shape}")
        if not is_rigid(rMc).all():
            raise ValueError("rMc: the rotation blocks are not rotations (orthonormal, determinant +1)")
        rMc.setflags(write=False)
        object.__setattr__(self, "rMc", rMc)
        if self.assigned is not None:
            if len(self.assigned) != K:
                raise ValueError(f"assigned: expected {K} entries (one per camera), got {len(self.assigned)}")
            for k, idx in enumerate(self.assigned):
                if idx is not None and (len(idx) == 0 or min(idx) < 0 or len(set(idx)) != len(idx)):
                    raise ValueError(f"assigned[{k}]: expected distinct non-negative point indices")
            given = tuple(None if a is None else tuple(int(i) for i in a) for a in self.assigned)
            object.__setattr__(self, "assigned", given)
        prm = np.stack([c.params for c in self.cameras])
        prm.setflags(write=False)
        object.__setattr__(self, "_prm", prm)

    @classmethod
    def from_poses(
        cls,
        cameras: Sequence[UnifiedCamera],
        poses: ArrayLike,
        assigned: Sequence[Sequence[int] | None] | None = None,
    ) -> CameraRig:
        """A rig from pose vectors ``poses: (K, 6)`` ``[t (m), θu (rad)]`` of the cameras in the
        rig frame, and optionally the target points each camera measures (``assigned``)."""
        pv = float_array("poses", poses, (None, 6))
        if np.abs(pv[:, :3]).max() > MAX_MOUNT:
            raise ValueError(f"poses: camera positions beyond {MAX_MOUNT:g} m of the rig origin")
        given = None if assigned is None else tuple(None if a is None else tuple(a) for a in assigned)
        return cls(tuple(cameras), pose_to_matrix(pv), given)

    @cached_property
    def cVr(self) -> Array:
        """Twist transforms ``cVr: (K, 6, 6)`` carrying the rig's twist to each camera's frame."""
        return twist_transform(inverse(self.rMc))

    @property
    def centres(self) -> Array:
        """Camera centres ``Pᶜ`` in the rig frame ``(K, 3)`` (metres)."""
        return self.rMc[:, :3, 3]

    def camera_poses(self, wMr: ArrayLike) -> Array:
        """World poses ``wMc = wMr · rMc`` of every camera: ``(..., K, 4, 4)`` for ``wMr: (..., 4, 4)``."""
        wMr = float_array("wMr", wMr, (4, 4), batch=True)
        return compose(wMr[..., None, :, :], self.rMc)

    def features(self, wMr: ArrayLike, points_w: ArrayLike) -> FeatureSet:
        """Every (point, camera) pair visible from the rig pose ``wMr: (4, 4)``, camera-major;
        for a camera with ``assigned`` points, those points only. An assigned point that is not
        a target point, or that its camera does not see from ``wMr``, raises
        :class:`~omniservo.errors.SetupError` naming it."""
        wMc = self.camera_poses(float_array("wMr", wMr, (4, 4)))
        P = float_array("points_w", points_w, (None, 3))
        cams, pts = [], []
        for k, cam in enumerate(self.cameras):
            X = (P - wMc[k, :3, 3]) @ wMc[k, :3, :3]
            visible = cam.visible(X)
            seen = np.flatnonzero(visible)
            mine = None if self.assigned is None else self.assigned[k]
            if mine is not None:
                wanted = np.array(mine, dtype=np.int64)
                if wanted.max() >= P.shape[0]:
                    raise SetupError(
                        f"camera {k}: assigned point {int(wanted.max())} is not a target point "
                        f"(there are {P.shape[0]})"
                    )
                unseen = wanted[~visible[wanted]]
                if unseen.size:
                    raise SetupError(
                        f"desired pose: camera {k} does not see its assigned points {unseen.tolist()} from it"
                    )
                seen = np.sort(wanted)
            cams.append(np.full(seen.size, k, dtype=np.int64))
            pts.append(seen.astype(np.int64))
        return FeatureSet(np.concatenate(cams), np.concatenate(pts), "rays")

    def observe(
        self,
        wMs: ArrayLike,
        points_w: ArrayLike,
        features: FeatureSet | None = None,
        noise: Noise | None = None,
        trials: NDArray[np.int64] | None = None,
        k: int = 0,
    ) -> Observation:
        """Observe ``features`` from rig poses ``wMs: (B, 4, 4)``; ``points_w: (N, 3)`` world, metres
        (:class:`~omniservo.cameras.sensor.Sensor`; a rig needs its ``features``).

        The noise (for ``trials`` at iteration ``k``) adds ``σ_pixel`` × a standard normal to
        each pixel, ``σ_direction`` × one to each line's direction (then renormalised) and
        ``σ_moment`` (m) × one to its moment, independently. A feature is visible when its
        camera sees the point (valid region, image) and its measured pixel is in the image and
        lifts to the sphere.
        """
        return observe_lines(
            _rig_observe_kernel, (self.rMc, self._prm), self.centres, wMs, points_w, features, noise,
            trials, k,
        )  # fmt: skip


def observe_lines(
    kernel: Any,
    camera_args: tuple[Any, ...],
    centres: Array,
    wMr: ArrayLike,
    points_w: ArrayLike,
    features: FeatureSet | None,
    noise: Noise | None,
    trials: NDArray[np.int64] | None,
    k: int,
) -> Observation:
    """Run an observation ``kernel`` of a generalised camera and wrap its outputs.

    The kernel takes ``(wMr, P, *camera_args, fcam, fpt, C, normals, σ_px, σ_dir, σ_mom,
    uv, m, rays, rho, visible, directions, moments, points, margin)``; ``centres: (M, 3)`` are the
    sub-cameras' centres (metres, rig frame), ``C`` those of the features; ``normals (B, F, 8)``
    are the standard normals of the noise (pixel, direction, moment), drawn only when some
    noise reaches the lines and ``trials`` are given.
    """
    if features is None:
        raise ValueError("features: a generalised camera observes the features of its desired pose")
    wMr = np.ascontiguousarray(float_array("wMs", wMr, (None, 4, 4)))
    P = np.ascontiguousarray(float_array("points_w", points_w, (None, 3)))
    fcam, fpt = features.camera_index, features.point_index
    if fpt.size and fpt.max() >= P.shape[0]:
        raise ValueError(f"points_w: the features name point {int(fpt.max())}, got {P.shape[0]} points")
    C = np.ascontiguousarray(centres[fcam])
    out = _empty_rays(wMr.shape[0], fcam.shape[0])
    z, sigmas = NO_NOISE, (0.0, 0.0, 0.0)
    if noise is not None and trials is not None and noise.on_lines:
        z = np.ascontiguousarray(noise.normals(trials, k, (fcam.shape[0], 8)))
        sigmas = (float(noise.pixel), float(noise.direction), float(noise.moment))
    kernel(wMr, P, *camera_args, fcam, fpt, C, z, *sigmas, *out)
    uv, m, rays, rho, vis, dirs, moms, pts, margin = out
    return Observation(uv, m, rays, rho, vis, dirs, moms, C, pts, fcam, fpt, margin)


def _empty_rays(
    B: int, F: int
) -> tuple[Array, Array, Array, Array, NDArray[np.bool_], Array, Array, Array, Array]:
    """Output buffers of a ray observation: uv, m, rays, rho, visible, directions, moments,
    points, margin."""
    return (
        np.empty((B, F, 2)),
        np.empty((B, F, 2)),
        np.empty((B, F, 3)),
        np.empty((B, F)),
        np.empty((B, F), dtype=bool),
        np.empty((B, F, 3)),
        np.empty((B, F, 3)),
        np.empty((B, F, 3)),
        np.empty((B, F)),
    )
