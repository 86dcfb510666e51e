"""A generic non-central ray camera: viewing lines given directly, no image.

The sensor of Comport et al. 2011, Sec. III-B.4 and Fig. 3: a set of projection centres
``Pᶜ`` fixed in the sensor (rig) frame, each the origin of the viewing lines towards some of
the world points. Point ``i`` is seen through centre ``point_centres[i]`` along the line
``q̂ = (P − Pᶜ)/‖P − Pᶜ‖`` with moment ``q′ = q̂ × Pᶜ`` (eq. 13–15). There are no pixels: the
measurement is the line itself, and noise is added to ``q̂`` and ``q′`` directly (Fig. 4).
Every point is visible except one that coincides with its centre (no direction).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.cameras.rig import observe_lines, plucker_one
from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import in_frame_one
from omniservo.noise import Noise
from omniservo.observation import FeatureSet, Observation

Array = NDArray[np.float64]

#: Points closer than this to their projection centre (metres) have no direction.
MIN_RANGE = 1e-9


@batch_kernel
def _rays_observe_kernel(
    wMr: Array,
    P: Array,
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
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, wMr.shape[0]):
            for j in range(fpt.shape[0]):
                xr, yr, zr = in_frame_one(wMr, b, P, fpt[j])
                pts[b, j, 0], pts[b, j, 1], pts[b, j, 2] = xr, yr, zr
                qx, qy, qz = xr - C[j, 0], yr - C[j, 1], zr - C[j, 2]
                r = np.sqrt(qx * qx + qy * qy + qz * qz)
                rho[b, j] = r
                vis[b, j] = r > MIN_RANGE
                uv[b, j, 0] = uv[b, j, 1] = m[b, j, 0] = m[b, j, 1] = margin[b, j] = np.nan
                plucker_one(qx, qy, qz, C, j, noise, b, sig_dir, sig_mom, dirs, moms)
                rays[b, j, 0], rays[b, j, 1], rays[b, j, 2] = dirs[b, j, 0], dirs[b, j, 1], dirs[b, j, 2]


@dataclass(frozen=True, eq=False)
class GeneralisedCamera:
    """Projection centres ``centres: (M, 3)`` (metres, sensor frame); world point ``i`` is seen
    through centre ``i mod M``."""

    centres: Array = field(repr=False)

    def __post_init__(self) -> None:
        C = np.array(self.centres, dtype=float)
        if C.ndim != 2 or C.shape[1] != 3 or C.shape[0] == 0 or not np.isfinite(C).all():
            raise ValueError(f"centres: expected a finite (M, 3) array with M ≥ 1, got shape {C.shape}")
        C.setflags(write=False)
        object.__setattr__(self, "centres", C)

    @classmethod
    def on_sphere(cls, count: int, radius: float, seed: int = 0) -> GeneralisedCamera:
        """``count`` centres drawn uniformly on the sphere of ``radius`` (metres) around the
        sensor origin (Fig. 3: one "baseline" parameter, the sphere's radius)."""
        if count < 1 or not radius > 0:
            raise ValueError(f"on_sphere: expected count ≥ 1 and radius > 0, got {count}, {radius}")
        d = np.random.default_rng(seed).normal(size=(count, 3))
        return cls(radius * d / np.linalg.norm(d, axis=1, keepdims=True))

    @property
    def cameras(self) -> tuple[UnifiedCamera, ...]:
        """No sub-camera has an image."""
        return ()

    @property
    def rMc(self) -> Array:
        """No sub-camera has an image: ``(0, 4, 4)``."""
        return np.zeros((0, 4, 4))

    def features(self, wMr: ArrayLike, points_w: ArrayLike) -> FeatureSet:
        """One feature per world point ``points_w: (N, 3)``: point ``i`` through centre ``i mod M``
        (every line is measured, so the pose ``wMr`` does not matter; it is taken for the
        interface shared with :class:`~omniservo.cameras.rig.CameraRig`)."""
        n = np.asarray(points_w).shape[0]
        idx = np.arange(n, dtype=np.int64)
        return FeatureSet(idx % self.centres.shape[0], idx, "rays", "through centre")

    def observe(
        self,
        wMs: ArrayLike,
        points_w: ArrayLike,
        features: FeatureSet | None = None,
        noise: Noise | None = None,
        trials: NDArray[np.int64] | None = None,
        k: int = 0,
    ) -> Observation:
        """Observe the features from sensor poses ``wMs: (B, 4, 4)`` (default features: every
        point); see :meth:`omniservo.cameras.rig.CameraRig.observe` for the noise (the pixel
        noise is unused: there are no pixels)."""
        if features is None:
            features = self.features(np.eye(4), points_w)
        return observe_lines(
            _rays_observe_kernel, (), self.centres, wMs, points_w, features, noise, trials, k,
        )  # fmt: skip
