"""Continuous sequencing: any scheme whose first command is zero (``[control] smooth_start``).

:class:`SmoothStart` wraps a scheme and subtracts ``e^(−μt)`` times each trial's first twist
from every twist it computes (:func:`omniservo.control.smooth_start`, ViSP's
``computeControlLaw(t)``), so the command starts from zero and joins the law's own command as
the correction fades. It keeps each trial's first twist by its index in the batch: the servo
loop hands it the running trials' batch indices and the iteration (``step_trials``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.control import smooth_start
from omniservo.observation import Observation
from omniservo.schemes import Scheme, Step

Array = NDArray[np.float64]


@dataclass(eq=False)
class SmoothStart:
    """``scheme`` with its twist smoothed at the start: ``mu`` (1/s), the loop's period ``dt``
    (s). Mutable: it keeps the first twist ``(6,)`` of each trial it has seen."""

    scheme: Scheme
    mu: float
    dt: float
    initial: Array = field(default_factory=lambda: np.zeros((0, 6)))

    @property
    def name(self) -> str:
        """The wrapped scheme's name."""
        return self.scheme.name

    def reference(self, obs: Observation) -> Any:
        """The wrapped scheme's reference; a new run forgets the first twists."""
        self.initial = np.zeros((0, 6))
        return self.scheme.reference(obs)

    def step(self, obs: Observation, ref: Any) -> Step:
        """One step of trials ``0…B−1`` at their first iteration (no smoothing history)."""
        return self.step_trials(obs, ref, np.arange(obs.rays.shape[0]), 0)

    def step_trials(self, obs: Observation, ref: Any, trials: NDArray[np.int64], k: int) -> Step:
        """The wrapped step for the trials of batch indices ``trials: (B,)`` (``0…`` the batch
        size) at iteration ``k``, its twist smoothed."""
        out = self.scheme.step(obs, ref)
        need = int(trials.max()) + 1 if trials.size else 0
        if need > self.initial.shape[0]:
            grown = np.full((need, 6), np.nan)
            grown[: self.initial.shape[0]] = self.initial
            self.initial = grown
        first = np.isnan(self.initial[trials, 0])
        if first.any():
            self.initial[trials[first]] = np.where(np.isfinite(out.twist[first]), out.twist[first], 0.0)
        twist = smooth_start(out.twist, self.initial[trials], self.mu, k * self.dt)
        return out._replace(twist=twist)
