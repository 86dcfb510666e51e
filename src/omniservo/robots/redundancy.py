"""Redundancy: the null-space projectors of a task in joint space and the secondary tasks
projected through them — a rest posture and joint-limit avoidance.

With a main task whose Jacobian in joint space is ``A: (M, n)`` (``L̂ ᶜVₑ ᵉJₑ`` for a feature,
``ᶜVₑ ᵉJₑ`` for a sensor twist), the command ``q̇ = q̇₁ + P q̇₂`` adds a secondary motion ``q̇₂``
without disturbing the main task as far as ``P`` allows:

- the classical projector ``Pₑ = I − A⁺A`` leaves ``ė`` unchanged (Siciliano's gradient
  projection); its range is the null space of ``A``, of dimension ``n − rank A`` (one for a
  6-DOF task on a 7-joint arm);
- the large projection operator of Marey & Chaumette ("New strategies for avoiding robot joint
  limits: application to visual servoing using a large projection operator", IROS 2010)
  ``P‖e‖ = I − (Aᵀe)(Aᵀe)ᵀ / ‖Aᵀe‖²`` only keeps the decrease of ‖e‖: ``d‖e‖/dt`` depends on
  ``q̇`` through ``eᵀA q̇ / ‖e‖`` alone, so its range has dimension ``n − 1``. It is singular
  at ``e = 0``, hence the switch ``P = σ P‖e‖ + (1 − σ) Pₑ`` with a sigmoid ``σ(‖e‖)`` that
  goes from 1 far from convergence to 0 near it (the same paper's switching).

Joint-limit avoidance follows the gradient-projection scheme with activation thresholds (as
ViSP's ``vpServo::secondaryTaskJointLimitAvoidance``, from the same paper): a joint inside
``ρ`` of its range from a limit is in its activation zone; there the secondary task moves it
along ``P Eᵢ`` with the magnitude that cancels ``(1 + λ_tune)`` times the main task's velocity
of that joint towards the limit, weighted by a smooth activation that reaches 1 at ``ρ₁ ρ`` of
the range from the limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def pinv(A: Array, rcond: float = 1e-6) -> Array:
    """``A⁺: (B, n, M)`` of ``A: (B, M, n)``, singular values below ``rcond · σ_max`` zeroed."""
    return np.asarray(np.linalg.pinv(A, rcond=rcond), dtype=np.float64)


def classical_projector(A: Array, A_pinv: Array) -> Array:
    """``Pₑ = I − A⁺A: (B, n, n)`` for ``A: (B, M, n)`` and its pseudo-inverse ``(B, n, M)``."""
    n = A.shape[-1]
    return np.eye(n) - A_pinv @ A


def norm_projector(A: Array, e: Array) -> Array:
    """Marey & Chaumette's ``P‖e‖ = I − (Aᵀe)(Aᵀe)ᵀ/‖Aᵀe‖²: (B, n, n)`` for ``A: (B, M, n)`` and
    ``e: (B, M)``; the identity where ``Aᵀe = 0`` (nothing to preserve)."""
    g = np.einsum("bmn,bm->bn", A, e)
    gg = np.einsum("bn,bn->b", g, g)
    safe = np.where(gg > 0, gg, 1.0)
    P = np.eye(A.shape[-1]) - g[:, :, None] * g[:, None, :] / safe[:, None, None]
    return np.where((gg > 0)[:, None, None], P, np.eye(A.shape[-1]))


def switching(e_norm: Array, e0: Array, e1: Array) -> Array:
    """The weight ``σ: (B,)`` of ``P‖e‖``: ``1/(1 + exp(−12 (‖e‖ − e₀)/(e₁ − e₀) + 6))``, ≈0 below
    ``e₀`` and ≈1 above ``e₁`` (both ``(B,)``, same unit as ``e``)."""
    z = -12.0 * (e_norm - e0) / (e1 - e0) + 6.0
    return 1.0 / (1.0 + np.exp(np.minimum(z, 50.0)))


def large_projector(A: Array, e: Array, A_pinv: Array, e0: Array, e1: Array) -> Array:
    """``σ(‖e‖) P‖e‖ + (1 − σ(‖e‖)) Pₑ: (B, n, n)`` (module docstring)."""
    s = switching(np.linalg.norm(e, axis=-1), e0, e1)[:, None, None]
    return s * norm_projector(A, e) + (1.0 - s) * classical_projector(A, A_pinv)


def posture_task(q: Array, rest: Array, gain: float) -> Array:
    """``q̇₂ = −k (q − q_rest): (B, n)`` (rad/s) towards the rest posture ``rest: (n,)``."""
    return -gain * (q - rest)


@dataclass(frozen=True)
class JointLimitAvoidance:
    """The activation zones: ``rho`` (fraction of each joint's range, from each limit, where the
    task starts acting), ``rho1`` (fraction of ``rho`` from the limit where it acts fully) and
    ``tune`` (``λ_tune``: how much more than the main task's approach it pushes back)."""

    rho: float = 0.1
    rho1: float = 0.3
    tune: float = 0.7

    def __post_init__(self) -> None:
        if not (0.0 < self.rho < 0.5 and 0.0 < self.rho1 < 1.0 and self.tune >= 0.0):
            raise ValueError(
                "avoidance: expected 0 < rho < 0.5, 0 < rho1 < 1, tune ≥ 0, "
                f"got {self.rho}, {self.rho1}, {self.tune}"
            )

    def secondary(self, q: Array, dq1: Array, P: Array, lower: Array, upper: Array) -> Array:
        """The secondary motion already projected, ``P q̇₂: (B, n)`` (rad/s), for joints
        ``q: (B, n)``, the main task's ``q̇₁: (B, n)``, the projector ``P: (B, n, n)`` and the
        limits ``(n,)``. Zero for joints outside their activation zone and for limits at ±inf."""
        rng = upper - lower
        finite = np.isfinite(rng)
        rng = np.where(finite, rng, 1.0)
        lo0, hi0 = lower + self.rho * rng, upper - self.rho * rng
        lo1, hi1 = lower + self.rho1 * self.rho * rng, upper - self.rho1 * self.rho * rng
        out = np.zeros_like(q)
        for i in np.flatnonzero(finite):
            near_hi = q[:, i] > hi0[i]
            near_lo = q[:, i] < lo0[i]
            if not (near_hi.any() or near_lo.any()):
                continue
            # activation in [0, 1]: a sigmoid from the zone's edge (0) to rho1·rho from the limit (1)
            depth = np.where(
                near_hi, (q[:, i] - hi0[i]) / (hi1[i] - hi0[i]), (lo0[i] - q[:, i]) / (lo0[i] - lo1[i])
            )
            act = np.where(
                near_hi | near_lo, 1.0 / (1.0 + np.exp(-12.0 * np.clip(depth, 0.0, 1.5) + 6.0)), 0.0
            )
            towards = np.where(
                near_hi, np.maximum(dq1[:, i], 0.0), np.where(near_lo, np.minimum(dq1[:, i], 0.0), 0.0)
            )
            col = P[:, :, i]  # P Eᵢ
            pii = col[:, i]
            ok = pii > 1e-6
            # the magnitude that makes joint i's velocity −λ_tune · (its approach), scaled by the activation
            c = np.where(ok, -(1.0 + self.tune) * towards / np.where(ok, pii, 1.0), 0.0)
            out += (act * c)[:, None] * col
        return out
