"""What a plant needs of a robot: its joints, their limits, forward kinematics and the
effector-frame Jacobian ``ᵉJₑ`` (an arm from its URDF, :class:`~omniservo.robots.models.Arm`,
or a wheeled base, :class:`~omniservo.robots.unicycle.Unicycle`)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


class Robot(Protocol):
    """A robot with ``n`` configuration coordinates and ``m`` commanded velocities.

    ``lower``, ``upper (n,)`` position limits (±inf where there are none); ``velocity (m,)``
    the velocity limits of the commanded velocities."""

    @property
    def name(self) -> str:
        """The robot's name."""
        ...

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The ``n`` configuration coordinates' names."""
        ...

    @property
    def lower(self) -> Array:
        """Lower position limits ``(n,)``."""
        ...

    @property
    def upper(self) -> Array:
        """Upper position limits ``(n,)``."""
        ...

    @property
    def velocity(self) -> Array:
        """Velocity limits ``(m,)``."""
        ...

    @property
    def dof(self) -> int:
        """``n``, the configuration's size."""
        ...

    @property
    def velocity_dof(self) -> int:
        """``m``, the number of commanded velocities (columns of ``ᵉJₑ``)."""
        ...

    def forward(self, q: ArrayLike) -> Array:
        """``bMe: (B, 4, 4)`` for configurations ``q: (B, n)``."""
        ...

    def forward_and_jacobian(self, q: ArrayLike) -> tuple[Array, Array]:
        """``bMe: (B, 4, 4)`` and ``ᵉJₑ: (B, 6, m)`` (effector frame)."""
        ...

    def integrate(self, q: Array, dq: Array, dt: float) -> Array:
        """The configurations ``(B, n)`` after holding the velocities ``dq: (B, m)`` for ``dt``."""
        ...

    def link_points(self, q: ArrayLike) -> Array:
        """Points ``(B, P, 3)`` (base frame, m) drawn as the robot's stick figure."""
        ...
