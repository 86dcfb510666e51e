"""Simulating a scenario whose sensor (or target) rides on a robot: the robot plant in the
servo loop, and the joints of every trial beside the sensor's poses (:class:`RobotResult`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.errors import ScenarioError, SetupError
from omniservo.robots.models import RobotError
from omniservo.robots.plant import RobotPlant
from omniservo.robots.robot import Robot
from omniservo.robots.scenario import build_plant, build_robot, check_within_limits, initial_joints
from omniservo.scenarios import limits
from omniservo.scenarios.build import (
    build_camera,
    build_scheme,
    build_settings,
    desired_matrix,
    target_points,
)
from omniservo.scenarios.schema import Scenario
from omniservo.sim.simulator import SimResult, run
from omniservo.sim.stop import stop_message
from omniservo.status import StopReason

Array = NDArray[np.float64]

HISTORY_TRIALS = 64
"""Batches up to this size keep every trial's joints by default."""


@dataclass(frozen=True)
class RobotResult(SimResult):
    """A :class:`SimResult` with the robot's joints.

    ``joints (B, K, n)`` positions (rad or m) and ``joint_velocities (B, K, m)`` (rad/s or
    m/s) at the start of each recorded iteration, NaN past each trial's end (None when the
    batch was too large to keep them); ``start_joints (B, n)`` each trial's initial joints
    (also for a trial stopped at iteration 0, which has no recorded row); ``robot`` and
    ``plant`` as run."""

    joints: Array | None = None
    start_joints: Array | None = None
    joint_velocities: Array | None = None
    robot: Any = None
    plant: Any = None


def prepare(scenario: Scenario, initial_q: ArrayLike | None = None) -> tuple[Robot, RobotPlant, Array]:
    """The robot, its plant and the initial states ``(B, n + 1)`` of a robot scenario, after the
    checks (:class:`ScenarioError` naming the scenario and the key): the model, ``q0``, the
    target in view."""
    try:
        return check(scenario, initial_q)
    except RobotError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None


def check(scenario: Scenario, initial_q: ArrayLike | None = None) -> tuple[Robot, RobotPlant, Array]:
    """:func:`prepare` raising :class:`RobotError` (the key and the problem, no file name)."""
    cfg = scenario.robot
    assert cfg is not None
    robot = build_robot(cfg)
    q0 = initial_joints(cfg, robot)
    if initial_q is None:
        Q0 = q0[None]
    else:
        Q0 = joint_rows(initial_q, robot.dof)
        check_within_limits(Q0, robot, "initial")
    plant = build_plant(cfg, robot, Q0.shape[0] <= HISTORY_TRIALS, scenario.control.smooth_start)
    start = plant.start(Q0)
    camera = build_camera(scenario.camera)
    points = target_points(scenario.target)
    wMsd = desired_matrix(scenario)
    visible = camera.observe(plant.sensor_pose(start), points, camera.features(wMsd, points)).visible
    if not visible.all():
        b = int(np.flatnonzero(~visible.all(axis=1))[0])
        lost = np.flatnonzero(~visible[b]).tolist()
        key = "robot.mount" if cfg.configuration == "eye-in-hand" else "robot.target_mount"
        raise RobotError(
            f"robot.q0: features {lost[:10]} are out of view at q0"
            + (f" (trial {b})" if Q0.shape[0] > 1 else "")
            + f"; check robot.q0, {key} and robot.base"
        )
    return robot, plant, start


def joint_rows(initial_q: ArrayLike, dof: int | None = None) -> Array:
    """``initial_q`` as joint configurations ``(B, n)`` (rad or m; one row ``(n,)`` is a batch
    of one) with ``B ≥ 1`` finite rows of ``dof`` values (any ``n`` when ``dof`` is None), or a
    :class:`RobotError` saying what was expected."""
    what = "(B, n)" if dof is None else f"(B, {dof})"
    try:
        Q0 = np.atleast_2d(np.asarray(initial_q, dtype=float))
    except (TypeError, ValueError):
        raise RobotError(
            f"initial: expected a {what} array of joint positions (rad or m), got {limits.quote(initial_q)}"
        ) from None
    if (
        Q0.ndim != 2
        or Q0.shape[0] == 0
        or (dof is not None and Q0.shape[1] != dof)
        or not np.isfinite(Q0).all()
    ):
        raise RobotError(
            f"initial: expected a finite {what} array of joint positions (rad or m), B ≥ 1, "
            f"got shape {Q0.shape}" + ("" if np.isfinite(Q0).all() else " with non-finite values")
        )
    return Q0


def check_robot(scenario: Scenario, label: str) -> None:
    """The checks of :func:`prepare` at load time, as :class:`ScenarioError` naming ``label``."""
    try:
        check(scenario)
    except RobotError as exc:
        raise ScenarioError(f"{label}: {exc}") from None


def simulate_robot(
    scenario: Scenario,
    initial_q: ArrayLike | None = None,
    *,
    record_errors: bool = True,
    trial_ids: NDArray[np.int64] | None = None,
    progress: Any = None,
) -> RobotResult:
    """Run a robot scenario from its ``q0`` (or from the joint configurations ``initial_q:
    (B, n)``). A trial stopped by a joint limit reports ``stop_reason = "joint_limit"``, naming
    the joint."""
    robot, plant, start = prepare(scenario, initial_q)
    camera = build_camera(scenario.camera)
    scheme = build_scheme(scenario, camera)
    try:
        result = run(
            camera, scheme, target_points(scenario.target), desired_matrix(scenario), start,
            build_settings(scenario), record_errors, trial_ids, progress, plant=plant,
        )  # fmt: skip
    except SetupError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None
    reason = result.stop_reason.astype(object)
    messages = list(result.messages)
    # the plant's own stops reach the loop as non-finite states ("diverged" at that iteration)
    for why, stops in (
        (StopReason.JOINT_LIMIT, plant.record.stops),
        (StopReason.DEGENERATE, plant.record.failures),
    ):
        for b, (k, text) in stops.items():
            if reason[b] == "diverged" and int(result.iterations[b]) == k + 1:
                reason[b] = why.label
                messages[b] = stop_message(why, k, detail=text)
    joints = velocities = None
    if plant.record.history:
        B, K = result.poses.shape[:2]
        joints = np.full((B, K, robot.dof), np.nan)
        velocities = np.full((B, K, robot.velocity_dof), np.nan)
        for b in range(B):
            q, dq = plant.record.trial(b, robot.dof, robot.velocity_dof)
            n = int(result.iterations[b])
            joints[b, :n], velocities[b, :n] = q[:n], dq[:n]
    fields = {f.name: getattr(result, f.name) for f in dataclasses.fields(SimResult)}
    outcomes = dataclasses.replace(result.outcomes, stop_reason=reason.astype(str), messages=messages)
    fields["outcomes"] = outcomes
    return RobotResult(
        **fields,
        joints=joints,
        joint_velocities=velocities,
        start_joints=plant.joints(start).copy(),
        robot=robot,
        plant=plant,
    )
