"""The robot plant: a batch of robots carrying the sensor (eye-in-hand) or the target
(eye-to-hand), driven in joint space (:class:`~omniservo.sim.plant.Plant`).

**State.** ``(B, n + 1)``: each trial's joint positions ``q`` and, in the last column, its
trial index. The simulator only selects rows of a state, so the index travels with the row:
the plant records each trial's joints and velocities (``joints.csv``) and reports which trial
met a joint limit, although the loop compacts its rows as trials stop.

**Sensor pose.** Eye-in-hand: ``wMc = wMb · bMe(q) · eMc``. Eye-to-hand: the camera is fixed
at ``wMc`` and the target rides on the effector at ``eMo``; the simulator's world is then the
*target's* frame, ``oMc = (wMb · bMe(q) · eMo)⁻¹ · wMc``: the target points and the desired
pose are given in that frame, which keeps the loop (fixed points seen from a moving sensor)
unchanged — what the camera sees depends only on its pose relative to the target.

**Sensor Jacobian.** ``ᶜv = J q̇`` with ``J = ᶜVₑ ᵉJₑ`` (eye-in-hand, ``ᶜVₑ`` constant from the
mount) or ``J = −ᶜVₑ(q) ᵉJₑ`` with ``cMe = wMc⁻¹ wMb bMe(q)`` (eye-to-hand: the camera's motion
relative to the target is the opposite of the target's, seen from the camera; ViSP's
``EYETOHAND_L_cVf_fVe_eJe`` with ``f`` the base).

**Laws.** For a pseudo-inverse scheme (the step carries its :class:`~omniservo.control.Task`)
``q̇ = −(L̂ J)⁺ (λe + B)`` (the uncontrolled sensor DOF dropped from ``L̂``), whose null-space
projector is that of ``A = L̂ J``; for a twist-producing law (Benhimane–Malis, Tahri)
``q̇ = J⁺ v`` with the projector of ``J``. Then the secondary tasks and the joint limits
(:mod:`omniservo.robots.redundancy`, :mod:`omniservo.robots.qp`): ``"stop"`` (the trial stops
before a joint would leave its range), ``"avoid"`` (joint-limit avoidance through the large
projection operator), ``"qp"`` (hard limits), ``"none"``. Except under ``"qp"`` the joint
velocities are scaled down together to their limits (direction kept, as ViSP's saturation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from omniservo.control import smooth_start
from omniservo.geometry import inverse, twist_transform
from omniservo.robots import qp
from omniservo.robots.record import JointRecord
from omniservo.robots.redundancy import (
    JointLimitAvoidance,
    classical_projector,
    large_projector,
    pinv,
    posture_task,
)
from omniservo.robots.robot import Robot

if TYPE_CHECKING:
    from omniservo.schemes import Step

Array = NDArray[np.float64]
LimitPolicy = Literal["stop", "avoid", "qp", "none"]


@dataclass(frozen=True)
class Posture:
    """A rest posture ``q (n,)`` (rad or m) reached in the null space with ``gain`` (1/s)."""

    q: Array
    gain: float


@dataclass(frozen=True, eq=False)
class RobotPlant:
    """A robot driving the sensor (module docstring).

    ``wMb (4, 4)`` the robot base in the world; ``mount (4, 4)`` ``eMc`` (eye-in-hand) or
    ``eMo`` (eye-to-hand); ``wMc (4, 4)`` the fixed camera (eye-to-hand only); ``limits`` the
    joint-limit policy; ``margin`` (rad or m) the QP's distance kept from each limit;
    ``switch`` the fractions ``(e₀, e₁)`` of each trial's initial ‖e‖ between which the large
    projector takes over from the classical one; ``smooth_start`` μ (1/s, 0: off) subtracts
    ``e^(−μt)`` times each trial's first rate target from the target (the task's ``−λe − B`` or
    the law's twist: :func:`omniservo.control.smooth_start`), so the first joint velocities are
    zero; ``record`` keeps every trial's joints."""

    robot: Robot
    wMb: Array
    mount: Array
    eye_to_hand: bool = False
    wMc: Array | None = None
    limits: LimitPolicy = "stop"
    posture: Posture | None = None
    avoidance: JointLimitAvoidance = field(default_factory=JointLimitAvoidance)
    margin: float = 0.01
    switch: tuple[float, float] = (0.02, 0.2)
    rcond: float = 1e-6
    smooth_start: float = 0.0
    record: JointRecord = field(default_factory=JointRecord)

    def __post_init__(self) -> None:
        if self.eye_to_hand and self.wMc is None:
            raise ValueError("eye-to-hand: the fixed camera's world pose wMc is needed")

    # ------------------------------------------------------------------ states
    def start(self, q0: Array) -> Array:
        """The initial states ``(B, n + 1)`` of configurations ``q0: (B, n)`` (trial ``b`` is row ``b``)."""
        q0 = np.atleast_2d(np.asarray(q0, dtype=float))
        self.record.reset(q0.shape[0])
        return np.concatenate([q0, np.arange(q0.shape[0], dtype=float)[:, None]], axis=1)

    def joints(self, state: Array) -> Array:
        """``q: (B, n)`` of states ``(B, n + 1)``."""
        return state[:, : self.robot.dof]

    def sensor_from_effector(self, wMe: Array) -> Array:
        """The sensor pose ``(B, 4, 4)`` in the simulator's world for effector poses ``wMe``."""
        if self.eye_to_hand:
            assert self.wMc is not None
            return inverse(wMe @ self.mount) @ self.wMc
        return wMe @ self.mount

    def sensor_pose(self, state: Array) -> Array:
        """``wMc`` (eye-in-hand) or ``oMc`` (eye-to-hand), ``(B, 4, 4)``."""
        return self.sensor_from_effector(self.wMb @ self.robot.forward(self.joints(state)))

    def sensor_jacobian(self, q: Array) -> tuple[Array, Array]:
        """``bMe: (B, 4, 4)`` and ``J: (B, 6, m)``, the sensor twist per unit joint velocity."""
        bMe, eJe = self.robot.forward_and_jacobian(q)
        if self.eye_to_hand:
            assert self.wMc is not None
            cMe = inverse(self.wMc)[None] @ self.wMb @ bMe
            return bMe, -twist_transform(cMe) @ eJe
        return bMe, twist_transform(inverse(self.mount)) @ eJe

    # ------------------------------------------------------------------ control
    def joint_velocities(self, q: Array, step: Step, ids: NDArray[np.int64], dt: float) -> Array:
        """``q̇: (B, m)`` for the step (module docstring); NaN rows where the QP failed."""
        _, J = self.sensor_jacobian(q)
        task = step.task
        if task is not None:
            dof = np.asarray(task.dof, dtype=float)
            A = (task.jacobian * dof) @ J
            lam = np.broadcast_to(np.asarray(task.gain, dtype=float).reshape(-1, 1), (q.shape[0], 1))
            rhs = task.error if task.bias is None else task.error + task.bias / lam
            b = -lam * rhs
            e = task.error
        else:
            A, b, e = J, step.twist, None
        if self.smooth_start > 0:
            b = smooth_start(b, self.record.initial_target(ids, b), self.smooth_start, self.record.k * dt)
        Ap = pinv(A, self.rcond)
        dq1 = np.einsum("bnm,bm->bn", Ap, b)
        n = self.robot.velocity_dof
        prior = np.zeros((q.shape[0], n))
        if self.posture is not None and n == self.robot.dof:
            prior = posture_task(q, self.posture.q, self.posture.gain)
        if self.limits == "qp":
            lb, ub = qp.velocity_bounds(
                q, self.robot.lower, self.robot.upper, self.robot.velocity, dt, self.margin
            )
            return qp.solve(A, b, lb, ub, prior)[0]
        if self.limits == "avoid" and e is not None:
            e0 = self.record.initial_error(ids, np.linalg.norm(e, axis=-1))
            P = large_projector(A, e, Ap, self.switch[0] * e0, self.switch[1] * e0)
        else:
            P = classical_projector(A, Ap)
        dq = dq1 + np.einsum("bij,bj->bi", P, prior)
        if self.limits == "avoid":
            dq = dq + self.avoidance.secondary(q, dq, P, self.robot.lower, self.robot.upper)
        return _saturate(dq, self.robot.velocity)

    def crossings(self, moved: Array, dq: Array) -> list[tuple[int, str]]:
        """The rows of the configurations ``moved: (B, n)`` reached with finite velocities
        ``dq: (B, m)`` that leave a joint's range, each with a sentence naming the first such
        joint and its limit."""
        return _crossing_rows(moved, dq, self.robot)

    def apply(self, state: Array, step: Step, dt: float) -> Array:
        """The states after holding the joint velocities for ``dt``; a row that would leave a
        joint's range under ``"stop"`` becomes NaN (the loop stops it at its last state) and
        the joint is recorded."""
        q = self.joints(state)
        ids = state[:, -1].astype(np.int64)
        dq = self.joint_velocities(q, step, ids, dt)
        if self.limits == "qp":
            for r in np.flatnonzero(
                ~np.isfinite(dq).all(axis=1) & np.isfinite(step.twist).all(axis=1)
            ).tolist():
                self.record.no_solution(int(ids[r]), "the QP found no joint velocities within the limits")
        self.record.write(ids, q, dq)
        moved = self.robot.integrate(q, dq, dt)
        out = np.concatenate([moved, state[:, -1:]], axis=1)
        if self.limits == "stop":
            hit = np.zeros(out.shape[0], dtype=bool)
            for r, text in self.crossings(moved, dq):
                self.record.limit_hit(int(ids[r]), text)
                hit[r] = True
            out[hit, :-1] = np.nan
        self.record.tick()
        return out


def _crossing_rows(moved: Array, dq: Array, robot: Robot) -> list[tuple[int, str]]:
    lo, hi = moved < robot.lower, moved > robot.upper
    hit = (lo | hi).any(axis=1) & np.isfinite(dq).all(axis=1)
    found = []
    for r in np.flatnonzero(hit).tolist():
        j = int(np.flatnonzero(lo[r] | hi[r])[0])
        side, limit = ("lower", robot.lower[j]) if lo[r, j] else ("upper", robot.upper[j])
        found.append((r, f"joint {robot.joint_names[j]} would pass its {side} limit {limit:.4g}"))
    return found


def _saturate(dq: Array, vmax: Array) -> Array:
    """``dq: (B, m)`` divided per row by its largest ``|q̇ᵢ|/q̇max,ᵢ`` above 1 (direction kept)."""
    r = np.max(np.abs(dq) / vmax, axis=1, initial=1.0)
    r = np.where(np.isfinite(r), np.maximum(r, 1.0), 1.0)
    return dq / r[:, None]
