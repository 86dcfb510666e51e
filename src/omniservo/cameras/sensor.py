"""The sensor contract: what the servo loop needs of anything that measures the target.

A central camera (:class:`~omniservo.cameras.unified.UnifiedCamera`), a camera rig
(:class:`~omniservo.cameras.rig.CameraRig`), a non-central ray camera
(:class:`~omniservo.cameras.generalised.GeneralisedCamera`) and the image-based sensor
(:class:`~omniservo.imaging.loop.ImagingSensor`) all implement :class:`Sensor`; the simulator,
the figures and the step API use nothing else of them. The *sensor frame* ``s`` is the frame the
loop controls: the camera's own frame for a central camera, the rig frame for a rig.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.noise import Noise
from omniservo.observation import FeatureSet, Observation

Array = NDArray[np.float64]


class Sensor(Protocol):
    """Anything that measures a target from a batch of poses.

    ``cameras`` are the sub-cameras that form images (one for a central camera; none for a ray
    camera without pixels) and ``rMc (len(cameras), 4, 4)`` their poses in the sensor frame
    (metres); figures and point features stacked over several cameras use them.
    """

    @property
    def cameras(self) -> tuple[UnifiedCamera, ...]: ...

    @property
    def rMc(self) -> Array: ...

    def features(self, wMs: ArrayLike, points_w: ArrayLike) -> FeatureSet:
        """The features this sensor measures of the world points ``points_w: (N, 3)`` (metres)
        when placed at ``wMs: (4, 4)`` — in a run, the desired pose: the (point, sub-camera)
        pairs visible there."""
        ...

    def observe(
        self,
        wMs: ArrayLike,
        points_w: ArrayLike,
        features: FeatureSet | None = None,
        noise: Noise | None = None,
        trials: NDArray[np.int64] | None = None,
        k: int = 0,
    ) -> Observation:
        """Measure ``features`` (default: every point the sensor can name without a pose) of
        ``points_w: (N, 3)`` (world, metres) from sensor poses ``wMs: (B, 4, 4)``.

        ``noise`` is drawn for trials ``trials: (B,)`` at iteration ``k`` (counter-based, see
        :mod:`omniservo.noise`); ``trials=None`` asks for a noise-free measurement (the
        reference, at the desired pose).
        """
        ...
