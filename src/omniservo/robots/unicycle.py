"""A wheeled base with unicycle kinematics (ViSP's simulated Pioneer): forward speed ``v``
(m/s) along its x axis and turn rate ``ω`` (rad/s) about its z axis.

The configuration is ``q = (x, y, θ)`` (m, m, rad) of the base frame e in the floor frame b
(``bMe = (Rz(θ), (x, y, 0))``); the commanded velocities are ``(v, ω)``, so the Jacobian from
them to the base's twist in its own frame is the constant 6×2 matrix ``ᵉJₑ`` with a 1 in the
rows of ``vx`` and ``ωz`` (ViSP's ``vpUnicycle`` / ``vpSimulatorPioneer``). A period holds
``(v, ω)`` constant: the base moves exactly along the arc ``exp([v, 0, 0, 0, 0, ω] dt)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

EJE = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
"""``ᵉJₑ`` of the unicycle: ``[vx, vy, vz, ωx, ωy, ωz] = ᵉJₑ (v, ω)``."""


@dataclass(frozen=True, eq=False)
class Unicycle:
    """A unicycle base with speed limits ``max_speed`` (m/s) and ``max_turn`` (rad/s)."""

    max_speed: float = 1.0
    max_turn: float = 1.0
    name: str = "unicycle"
    joint_names: tuple[str, ...] = ("x", "y", "theta")
    lower: Array = field(default_factory=lambda: np.full(3, -np.inf))
    upper: Array = field(default_factory=lambda: np.full(3, np.inf))

    @property
    def velocity(self) -> Array:
        """The limits of ``(v, ω)``."""
        return np.array([self.max_speed, self.max_turn])

    @property
    def dof(self) -> int:
        """3: ``(x, y, θ)``."""
        return 3

    @property
    def velocity_dof(self) -> int:
        """2: ``(v, ω)``."""
        return 2

    def forward(self, q: ArrayLike) -> Array:
        """``bMe: (B, 4, 4)`` for ``q = (x, y, θ): (B, 3)``."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        M = np.zeros((q.shape[0], 4, 4))
        M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1] = c, -s, s, c
        M[:, 2, 2] = M[:, 3, 3] = 1.0
        M[:, 0, 3], M[:, 1, 3] = q[:, 0], q[:, 1]
        return M

    def forward_and_jacobian(self, q: ArrayLike) -> tuple[Array, Array]:
        """``bMe: (B, 4, 4)`` and the constant ``ᵉJₑ: (B, 6, 2)``."""
        M = self.forward(q)
        return M, np.broadcast_to(EJE, (M.shape[0], 6, 2)).copy()

    def integrate(self, q: Array, dq: Array, dt: float) -> Array:
        """``(x, y, θ)`` after the arc of ``dq = (v, ω): (B, 2)`` held for ``dt`` (exact)."""
        v, w = dq[:, 0], dq[:, 1]
        th0 = q[:, 2]
        th1 = th0 + w * dt
        small = np.abs(w * dt) < 1e-9
        ws = np.where(small, 1.0, w)
        # sin/cos differences over ω, with the straight line (and its first correction) when ω ≈ 0
        dx = np.where(small, v * dt * np.cos(th0 + 0.5 * w * dt), v / ws * (np.sin(th1) - np.sin(th0)))
        dy = np.where(small, v * dt * np.sin(th0 + 0.5 * w * dt), -v / ws * (np.cos(th1) - np.cos(th0)))
        return np.stack([q[:, 0] + dx, q[:, 1] + dy, th1], axis=1)

    def link_points(self, q: ArrayLike) -> Array:
        """The base's origin and a point 0.3 m ahead of it ``(B, 2, 3)`` (floor frame, m)."""
        M = self.forward(q)
        ahead = M[:, :3, 3] + 0.3 * M[:, :3, 0]
        return np.stack([M[:, :3, 3], ahead], axis=1)
