"""Which fused loop, if any, runs a given sensor, scheme and plant
(:mod:`omniservo.sim.fused`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.sim.fused import homography, plucker, points
from omniservo.sim.fused.contract import Fused
from omniservo.sim.plant import FreeFlyer

Array = NDArray[np.float64]


def bind_fused(
    sensor: Any,
    scheme: Any,
    plant: Any,
    ref: Any,
    points_w: Array,
    order: NDArray[np.int64] | None,
    settings: Any,
    features: Any = None,
) -> Fused | None:
    """The fused loop of this run (``features``: the sensor's
    :class:`~omniservo.observation.FeatureSet`, which a rig's loop needs), or None where none
    applies (the per-operation loop runs)."""
    if type(plant) is not FreeFlyer:
        return None
    if points.applies(sensor, scheme):
        return points.bind(sensor, scheme, ref, points_w, order, settings)
    if homography.applies(sensor, scheme):
        return homography.bind(sensor, scheme, ref, points_w, order, settings)
    if plucker.applies(sensor, scheme):
        return plucker.bind(sensor, scheme, ref, points_w, order, settings, features)
    return None


def fused_loop_applies(sensor: Any, scheme: Any, plant: Any = None) -> bool:
    """Whether a run of ``scheme`` on ``sensor`` carried by ``plant`` (default: the free flyer)
    takes a fused loop."""
    if plant is not None and type(plant) is not FreeFlyer:
        return False
    return any(loop.applies(sensor, scheme) for loop in (points, homography, plucker))
