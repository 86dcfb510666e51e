"""A scenario's ``[robot]`` table turned into a robot, its initial joints and its plant, with
the checks that make a bad table a one-line error naming the key."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.geometry import pose_to_matrix
from omniservo.robots.models import RobotError, load_arm, load_urdf
from omniservo.robots.plant import Posture, RobotPlant
from omniservo.robots.record import JointRecord
from omniservo.robots.robot import Robot
from omniservo.robots.unicycle import Unicycle
from omniservo.scenarios.build import pose_vector
from omniservo.scenarios.schema import PoseCfg, RobotCfg

Array = NDArray[np.float64]

_LIMIT_TOL = 1e-9  # a q0 this close outside a limit counts as on it


def build_robot(cfg: RobotCfg) -> Robot:
    """The robot of a ``[robot]`` table (:class:`RobotError` naming the key)."""
    if cfg.model == "unicycle":
        if cfg.end_effector is not None:
            raise RobotError("robot.end_effector: a unicycle's effector is its base frame; remove the key")
        if cfg.posture is not None:
            raise RobotError("robot.posture: a unicycle has no redundant joints to hold a posture with")
        if cfg.joint_limits in ("avoid", "qp"):
            raise RobotError(
                f"robot.joint_limits: {cfg.joint_limits!r} needs joint position limits; a unicycle has none"
            )
        return Unicycle(cfg.max_speed, cfg.max_turn)
    if cfg.model is not None:
        return load_arm(cfg.model, cfg.end_effector)
    assert cfg.urdf is not None
    if cfg.end_effector is None:
        raise RobotError("robot.end_effector: required with a urdf (the frame the camera or target is on)")
    return load_urdf(cfg.urdf, cfg.end_effector)


def _joint_vector(values: list[float], degrees: bool, robot: Robot, key: str) -> Array:
    q = np.radians(values) if degrees else np.asarray(values, dtype=float)
    if q.shape != (robot.dof,):
        names = ", ".join(robot.joint_names)
        raise RobotError(f"{key}: expected {robot.dof} values ({names}), got {q.size}")
    return q


def initial_joints(cfg: RobotCfg, robot: Robot) -> Array:
    """``q0: (n,)`` (rad or m) of the table, checked for length and limits."""
    key = "robot.q0_deg" if cfg.q0_deg is not None else "robot.q0"
    values = cfg.q0_deg if cfg.q0_deg is not None else cfg.q0
    assert values is not None
    q0 = _joint_vector(values, cfg.q0_deg is not None, robot, key)
    check_within_limits(q0[None], robot, key)
    return q0


def check_within_limits(q: ArrayLike, robot: Robot, key: str) -> None:
    """Every row of ``q: (B, n)`` within the limits, or a :class:`RobotError` naming a joint."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = (q < robot.lower - _LIMIT_TOL) | (q > robot.upper + _LIMIT_TOL)
    if out.any():
        b, j = (int(v[0]) for v in np.nonzero(out))
        raise RobotError(
            f"{key}: joint {robot.joint_names[j]} = {q[b, j]:.6g} is outside its limits "
            f"[{robot.lower[j]:.6g}, {robot.upper[j]:.6g}]" + (f" (row {b})" if q.shape[0] > 1 else "")
        )


def _matrix(cfg: PoseCfg | None) -> Array:
    return np.eye(4) if cfg is None else pose_to_matrix(pose_vector(cfg))


def build_plant(cfg: RobotCfg, robot: Robot, history: bool = True, smooth: float = 0.0) -> RobotPlant:
    """The plant of a ``[robot]`` table for ``robot``; ``history`` records every trial's joints;
    ``smooth`` the ``[control] smooth_start`` μ (1/s)."""
    posture = None
    if cfg.posture is not None:
        p = cfg.posture
        values = p.q_deg if p.q_deg is not None else p.q
        assert values is not None
        key = "robot.posture.q_deg" if p.q_deg is not None else "robot.posture.q"
        rest = _joint_vector(values, p.q_deg is not None, robot, key)
        check_within_limits(rest[None], robot, key)
        posture = Posture(rest, p.gain)
    eye_to_hand = cfg.configuration == "eye-to-hand"
    mount = _matrix(cfg.target_mount if eye_to_hand else cfg.mount)
    return RobotPlant(
        robot,
        _matrix(cfg.base),
        mount,
        eye_to_hand=eye_to_hand,
        wMc=_matrix(cfg.camera_pose) if eye_to_hand else None,
        limits=cfg.joint_limits,
        posture=posture,
        margin=cfg.limit_margin,
        smooth_start=smooth,
        record=JointRecord(history=history),
    )
