"""Initial joint configurations of a ``[robot]`` sweep, drawn around ``robot.q0`` from the
counter-based stream of :mod:`omniservo.sweeps.sampling`.

Draw ``a`` of trial ``i`` is a pure function of ``(seed, i, a)``: ``q = q0 + δ`` with each
``δⱼ`` uniform in ``[−A, A]`` (``A = joint_offset_deg``, in radians), one uniform per joint. A
draw that leaves a joint's position limits, or (``require_visible``) from whose camera pose
some target feature is out of view, is drawn again (``a = 1, 2, …``) and counted in the
trial's rejected draws. The camera pose of a start is the forward kinematics of its joints,
``wMc = wMb · bMe(q) · eMc`` (eye-in-hand; eye-to-hand: ``oMc``, the camera in the target's
frame, the simulator's world); its distance and angle from the desired pose fill the same
columns as a free camera's draws.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from omniservo.errors import ScenarioError
from omniservo.geometry import inverse, matrix_to_pose, rotation_angle
from omniservo.robots.models import Arm, RobotError
from omniservo.robots.robot import Robot
from omniservo.robots.scenario import build_plant, build_robot, initial_joints
from omniservo.scenarios.build import desired_matrix
from omniservo.scenarios.schema import Scenario
from omniservo.scenarios.sweep_schema import SweepCfg
from omniservo.sweeps.sampling import InitialPoses, Visibility, initial_poses, uniforms, visibility

Array = NDArray[np.float64]


def joint_offsets(cfg: SweepCfg, trials: NDArray[np.int64], draw: NDArray[np.int64], dof: int) -> Array:
    """Draw ``draw: (B,)`` of trials ``trials: (B,)``: the joint offsets ``δ: (B, dof)`` (rad),
    each uniform in ``[−A, A]`` with ``A = cfg.joint_offset_deg``."""
    assert cfg.joint_offset_deg is not None  # a robot sweep's table (checked on loading)
    u = uniforms(cfg.seed, trials, draw, dof)
    return np.radians(cfg.joint_offset_deg) * (2.0 * u - 1.0)


def _revolute_only(robot: Robot) -> None:
    """Refuse (:class:`RobotError`) a robot whose configuration is not all revolute joints: the
    offsets are angles."""
    if not isinstance(robot, Arm):
        raise RobotError(
            f"sweep.joint_offset_deg: offsets revolute joints (degrees); a {robot.name}'s configuration "
            "is not one"
        )
    for j in range(1, robot.model.njoints):
        kind = str(robot.model.joints[j].shortname())
        if not kind.startswith("JointModelR"):
            raise RobotError(
                f"sweep.joint_offset_deg: offsets revolute joints (degrees); joint "
                f"{robot.joint_names[j - 1]} is {kind.removeprefix('JointModel')}"
            )


def sample_joints(
    cfg: SweepCfg,
    q0: Array,
    lower: Array,
    upper: Array,
    trials: NDArray[np.int64],
    camera_pose: Callable[[Array], Array],
    wMsd: Array,
    visible: Visibility | None = None,
) -> InitialPoses:
    """The starts of trials ``trials: (B,)`` around ``q0: (n,)`` (rad) within ``[lower, upper]
    (n,)``: ``joints (B, n)`` (rad), their camera poses ``camera_pose(q: (B, n)) → (B, 4, 4)``
    as pose vectors, their distance (m) and angle (deg) from the desired pose ``wMsd: (4, 4)``,
    and the draws refused before each one (outside the limits, or failing ``visible``).
    Raises :class:`ScenarioError` naming the first trial with no acceptable draw in
    ``cfg.max_draws``."""
    trials = np.asarray(trials, dtype=np.int64)
    B, n = len(trials), len(q0)
    draw = np.zeros(B, dtype=np.int64)
    Q = np.empty((B, n))
    wMs = np.empty((B, 4, 4))
    todo = np.arange(B)
    while todo.size:
        Q[todo] = q0 + joint_offsets(cfg, trials[todo], draw[todo], n)
        inside = ((Q[todo] >= lower) & (Q[todo] <= upper)).all(axis=1)
        ok = np.zeros(todo.size, dtype=bool)
        if inside.any():
            wMs[todo[inside]] = camera_pose(Q[todo[inside]])
            ok[inside] = True if visible is None else visible(wMs[todo[inside]])
        todo = todo[~ok]
        draw[todo] += 1
        if (draw[todo] >= cfg.max_draws).any():
            first = int(trials[todo[draw[todo] >= cfg.max_draws][0]])
            raise ScenarioError(
                f"sweep.joint_offset_deg: trial {first} found no joints within the joint limits"
                + (" with every feature visible" if visible is not None else "")
                + f" in {cfg.max_draws} draws (sweep.max_draws); narrow sweep.joint_offset_deg or "
                "move robot.q0"
            )
    dM = inverse(wMsd)[None] @ wMs
    return InitialPoses(
        matrix_to_pose(wMs),
        np.linalg.norm(dM[:, :3, 3], axis=1),
        np.degrees(rotation_angle(dM[:, :3, :3])),
        draw,
        joints=Q,
    )


def joint_robot(scenario: Scenario) -> tuple[Robot, Array]:
    """The robot of a ``[robot]`` sweep and its ``q0: (n,)`` (rad), or :class:`ScenarioError`
    naming the key: no ``joint_offset_deg``, a bad ``q0``, joints that are not all revolute."""
    cfg, rcfg = scenario.sweep, scenario.robot
    if cfg is None or rcfg is None or cfg.joint_offset_deg is None:
        raise ScenarioError(f"{scenario.name}: sweep: needs a [robot] and sweep.joint_offset_deg")
    try:
        robot = build_robot(rcfg)
        q0 = initial_joints(rcfg, robot)
        _revolute_only(robot)
    except RobotError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None
    return robot, q0


def initial_joint_poses(scenario: Scenario, trials: NDArray[np.int64]) -> InitialPoses:
    """The starts of trials ``trials: (B,)`` of a ``[robot]`` scenario's ``[sweep]`` table
    (``joints`` set), :class:`ScenarioError` naming the key for a robot it cannot draw."""
    robot, q0 = joint_robot(scenario)
    cfg, rcfg = scenario.sweep, scenario.robot
    assert cfg is not None and rcfg is not None  # checked by joint_robot
    plant = build_plant(rcfg, robot, history=False)

    def camera_pose(q: Array) -> Array:
        return plant.sensor_from_effector(plant.wMb @ robot.forward(q))

    check = visibility(scenario) if cfg.require_visible else None
    try:
        wMsd = desired_matrix(scenario)
        return sample_joints(cfg, q0, robot.lower, robot.upper, trials, camera_pose, wMsd, check)
    except ScenarioError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None


def starts(scenario: Scenario, trials: NDArray[np.int64]) -> InitialPoses:
    """The starts of trials ``trials: (B,)`` of a sweep: joint configurations around ``q0`` for a
    ``[robot]`` (:func:`initial_joint_poses`), camera poses otherwise
    (:func:`omniservo.sweeps.sampling.initial_poses`)."""
    if scenario.robot is not None:
        return initial_joint_poses(scenario, trials)
    return initial_poses(scenario, trials)
