"""Fused loops: a whole servo run per trial in compiled code, for the sensor, scheme and plant
combinations that have one.

The per-operation loop (:func:`omniservo.sim.simulator.run`) pays Python's overhead on every
operation of every iteration (about 25 batch calls); a fused loop pays it once per run, or once
per chunk of :data:`FUSED_CHUNK` iterations when a full record grows or a progress callback
waits. Where its compiled solve cannot certify a least-squares system, a trial pauses and
Python solves that system with the per-operation function (:func:`~omniservo.linalg.lstsq`,
whose SVD the kernels do not reimplement), then the trial resumes. A fused loop is built from
the same compiled helpers as the per-operation functions (``project_one``, ``lift_one``,
``normal_solve_one``, ``classify_one``, …), one kernel source per scheme, and gives the same
results to round-off. :func:`bind_fused` returns None wherever no fused loop applies, and the
per-operation loop runs.

Fused today, on one central camera carried by the free-flying plant, with pixel noise and
swapped matches: point-feature IBVS (normalised image points or points on the sphere, the
pseudo-inverse law with any gain, interaction choice, depth policy, DOF selection and
saturation; :mod:`omniservo.sim.fused.points`) and Benhimane–Malis homography servoing (the
planar homography without RANSAC; :mod:`omniservo.sim.fused.homography`); and on a camera
rig, Plücker-ray servoing referred to the known centres (:mod:`omniservo.sim.fused.plucker`).
The parts every scheme shares are in :mod:`omniservo.sim.fused.central`.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from omniservo.sim.plant import FreeFlyer

Array = NDArray[np.float64]
__all__ = ["FUSED_CHUNK", "PENDING", "Fused", "bind_fused", "fused_loop_applies"]

PENDING = 100
"""A fused loop's code for a trial paused on a system for the per-operation solve."""

FUSED_CHUNK = 64
"""Iterations per compiled call when a record grows or a progress callback is called."""


class Fused(Protocol):
    """A run bound for a fused loop."""

    @property
    def rows(self) -> int:
        """The error's length ``M``."""
        ...

    def degenerate_why(self, detail: int) -> str:
        """The sentence of a degenerate stop whose kernel reported ``detail``."""
        ...

    def step(
        self, pixels: Array, e0: Array, first: bool
    ) -> tuple[bool, float, int, int, NDArray[np.bool_], Array]:
        """One step of the step API from measured pixels, compiled (or not done)."""
        ...

    def buffers(self, B: int) -> tuple[Any, ...]:
        """The per-run work arrays of ``B`` trials (the pending systems and their solutions)."""
        ...

    def solve(self, work: tuple[Any, ...], rows: NDArray[np.int64]) -> None:
        """Solve the pending systems of trials ``rows`` with the per-operation function."""
        ...

    def run(
        self,
        T: Array,
        ids: NDArray[np.uint64],
        state: tuple[Any, ...],
        k1: int,
        rec: tuple[Array, Array, Array, Array] | None,
        record_errors: bool,
    ) -> None:
        """Each running trial from its next iteration up to ``k1``, in place."""
        ...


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
    from omniservo.sim.fused import homography, plucker, points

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
    from omniservo.sim.fused import homography, plucker, points

    return any(loop.applies(sensor, scheme) for loop in (points, homography, plucker))
