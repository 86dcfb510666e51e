"""The plant contract: what carries the sensor and executes the scheme's command.

The simulator keeps a batch of plant *states* (one row per running trial), asks the plant where
the sensor is in each (``sensor_pose``), hands it the scheme's :class:`~omniservo.schemes.Step`
and lets it move over one period (``apply``). It never looks inside a state, so a plant that
moves joints (a robot arm, a wheeled base) replaces the free-flying camera without any change
to the loop: its state is its joint vector, its ``sensor_pose`` the forward kinematics composed
with the camera's mount, and its ``apply`` maps the command into joint velocities — from the
twist for twist-producing laws, or from the task error and Jacobian the step carries
(:class:`~omniservo.schemes.Task`) for pseudo-inverse laws, e.g. ``q̇ = −λ (L̂ ᶜVₑ ᵉJₑ)⁺ e``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from omniservo.geometry import integrate

if TYPE_CHECKING:
    from omniservo.schemes import Step

Array = NDArray[np.float64]


class Plant(Protocol):
    """A batch of bodies carrying a sensor, driven one period at a time.

    A state is an array whose first axis is the trial (``(B, 4, 4)`` poses, ``(B, n)`` joint
    positions, …): the loop selects rows of it and nothing else.
    """

    def sensor_pose(self, state: Array) -> Array:
        """The sensor's world pose ``wMs: (B, 4, 4)`` in each state (metres)."""
        ...

    def apply(self, state: Array, step: Step, dt: float) -> Array:
        """The states ``(B, …)`` after executing ``step`` (its command held for ``dt`` seconds).

        Rows must be independent: the loop applies a step to every trial that took it, also to
        those it stops at this iteration (whose commands may be non-finite), and drops their
        rows afterwards."""
        ...


@dataclass(frozen=True)
class FreeFlyer:
    """The sensor itself as a free-flying body: the state is its world pose ``wMs: (B, 4, 4)``,
    moved exactly by the commanded twist, ``wMs ← wMs · exp(v · dt)`` (ViSP's
    ``vpSimulatorCamera``)."""

    def sensor_pose(self, state: Array) -> Array:
        """The state is the pose."""
        return state

    def apply(self, state: Array, step: Step, dt: float) -> Array:
        """``wMs · exp(twist · dt)`` per trial (twist in the sensor frame, m/s and rad/s)."""
        return integrate(state, step.twist, dt)
