"""What a sensor measures of the target at a batch of poses, and which features it measures.

One :class:`Observation` type serves every sensor — a central camera, a rig, a non-central ray
camera, the image-based sensor — and always carries what any law needs: per feature its pixel,
normalised point, unit ray and range in the sub-camera that saw it, its visibility, and the
viewing line in the sensor frame in Plücker coordinates. A :class:`FeatureSet` says which
(point, sub-camera) pairs are the features, and how to name them in a message.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.arrays import float_array
from omniservo.geometry import plucker_lines

Array = NDArray[np.float64]
Index = NDArray[np.int64]
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


@dataclass(frozen=True)
class FeatureSet:
    """The features of a sensor: feature ``j`` is target point ``point_index[j]`` seen by
    sub-camera ``camera_index[j]`` (both ``(F,)``).

    ``kind`` names the features in messages: ``"target points"`` or ``"pattern points"`` (listed
    by point), or ``"rays"`` (listed as ``point i <unit> k``); ``loss`` is the clause saying
    what happened to features a trial no longer sees.
    """

    camera_index: Index
    point_index: Index
    kind: str = "target points"
    unit: str = "in camera"
    loss: str = "left the camera's view"

    @classmethod
    def points(cls, n: int, kind: str = "target points", loss: str = "left the camera's view") -> FeatureSet:
        """Every one of ``n`` points, seen by the one camera ``0``."""
        return cls(np.zeros(n, dtype=np.int64), np.arange(n, dtype=np.int64), kind, loss=loss)

    @property
    def count(self) -> int:
        """The number of features ``F``."""
        return int(self.point_index.size)

    def label(self, j: int) -> str:
        """A readable name of ray feature ``j``."""
        return f"point {int(self.point_index[j])} {self.unit} {int(self.camera_index[j])}"

    def names(self, visible: NDArray[np.bool_]) -> str:
        """The features one trial does not see (``visible: (F,)``), named for a message."""
        hidden = np.flatnonzero(~np.asarray(visible)).tolist()
        if self.kind == "rays":
            return "rays of " + ", ".join(self.label(j) for j in hidden)
        return f"{self.kind} {hidden}"

    def lost(self, visible: NDArray[np.bool_]) -> str:
        """What happened to the features one trial no longer sees (a clause)."""
        return f"{self.names(visible)} {self.loss}"


class Observation(NamedTuple):
    """Measurements of ``F`` features by ``B`` sensors (a named tuple: built once per iteration).

    Per feature, in the sub-camera that saw it: ``pixels (B, F, 2)`` (NaN for a sensor without
    an image), normalised points ``m (B, F, 2)`` and unit rays ``rays (B, F, 3)`` from the
    (possibly noisy) measurement, the true range ``rho (B, F)`` = ‖X − camera centre‖ in metres
    (simulation only; a real loop substitutes estimates) and ``visible (B, F)``.

    In the sensor frame: the viewing lines as Plücker coordinates (Comport eq. 5, 14–15), unit
    directions ``directions (B, F, 3)`` and moments ``moments (B, F, 3)`` = ``q̂ × Pᶜ`` (metres),
    as measured; ``centres (F, 3)``, the sensor-fixed point ``Pᶜ`` each line passes through
    (metres); and the true points ``points (B, F, 3)`` (simulation only). For a central camera
    the sensor frame is the camera frame: ``directions`` are the rays, the moments and centres
    zero, and ``points`` None — :meth:`sensor_points` derives them, ``ρ · ray``, when a feature
    needs them (the batch loop then does not write them every iteration).

    ``camera_index (F,)`` and ``point_index (F,)`` say which sub-camera and target point each
    feature is (see :class:`FeatureSet`). ``margin (B, F)``: the pixels between each feature's
    true projection and the edge of its camera's image (:mod:`omniservo.cameras.edge`; ``inf``
    for an unbounded image, NaN where unseen or without an image; simulation only, None when
    not measured).
    """

    pixels: Array
    m: Array
    rays: Array
    rho: Array
    visible: NDArray[np.bool_]
    directions: Array
    moments: Array
    centres: Array
    points: Array | None
    camera_index: Index
    point_index: Index
    margin: Array | None = None

    @classmethod
    def central(
        cls,
        pixels: Array,
        m: Array,
        rays: Array,
        rho: Array,
        visible: NDArray[np.bool_],
        margin: Array | None = None,
    ) -> Observation:
        """The observation of one central camera, ``F`` features = its points in order:
        ``directions`` are the ``rays``, moments and centres zero, ``points`` None
        (:meth:`sensor_points` derives them)."""
        B, F = rho.shape
        centres, cams, index = _central_indices(F)
        # zero moments: a fresh small array, or one read-only zero broadcast for big batches
        # (no megabytes allocated each iteration)
        moments = np.zeros((B, F, 3)) if B * F < 4096 else np.broadcast_to(_ZERO3, (B, F, 3))
        return Observation(pixels, m, rays, rho, visible, rays, moments, centres, None, cams, index, margin)

    @classmethod
    def from_lines(
        cls, origins: ArrayLike, directions: ArrayLike, depth: ArrayLike | None = None
    ) -> Observation:
        """A one-trial observation of measured lines: a point ``origins (F, 3)`` and a direction
        ``directions (F, 3)`` per line (metres, sensor frame), e.g. from a generalised sensor's
        calibration table. ``depth (F,)``: estimated ranges from the origins (metres; default
        1), used as ``rho`` and to place ``points`` (the interaction matrices need them)."""
        O = float_array("origins", origins, (None, 3))
        d = float_array("directions", directions, (None, 3))
        if O.shape != d.shape:
            raise ValueError(f"directions: expected one per origin, {O.shape}, got {d.shape}")
        q, moment = plucker_lines(O, d)
        F = q.shape[0]
        rho = np.ones(F)
        if depth is not None:
            rho = float_array("depth", depth, (None,))
            if rho.shape != (F,) or not (rho > 0).all():
                raise ValueError(f"depth: expected {F} positive ranges (metres), got shape {rho.shape}")
        nan2 = np.full((1, F, 2), np.nan)
        return Observation(
            nan2, nan2, q[None], np.array(rho, dtype=float)[None], np.ones((1, F), dtype=bool),
            q[None], moment[None], O, (O + rho[:, None] * q)[None],
            np.zeros(F, dtype=np.int64), np.arange(F, dtype=np.int64),
        )  # fmt: skip

    def sensor_points(self) -> Array:
        """The true points ``(B, F, 3)`` in the sensor frame (metres; simulation only): ``points``,
        or for a central camera ``ρ · ray``."""
        return self.rho[..., None] * self.rays if self.points is None else self.points

    def take(self, order: Index) -> Observation:
        """The observation with its features reordered: feature ``j`` becomes ``order[j]``."""
        return Observation(
            self.pixels[:, order],
            self.m[:, order],
            self.rays[:, order],
            self.rho[:, order],
            self.visible[:, order],
            self.directions[:, order],
            self.moments[:, order],
            self.centres[order],
            None if self.points is None else self.points[:, order],
            self.camera_index[order],
            self.point_index[order],
            None if self.margin is None else self.margin[:, order],
        )


@lru_cache(maxsize=64)
def _central_indices(F: int) -> tuple[Array, Index, Index]:
    """Read-only centres ``(F, 3)`` (zero), camera indices (zero) and point indices ``0…F−1`` of a
    central camera's ``F`` features, shared by every observation of that size."""
    out = (np.zeros((F, 3)), np.zeros(F, dtype=np.int64), np.arange(F, dtype=np.int64))
    for a in out:
        a.setflags(write=False)
    return out
