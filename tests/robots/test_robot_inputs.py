"""Bad robot inputs through the Python API: one-line errors saying what was expected, never a
raw NumPy error, an empty result or a command from impossible joints."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omniservo.errors import OmniservoError, ScenarioError
from omniservo.geometry import camera_points
from omniservo.runner import simulate
from omniservo.scenarios.build import target_points
from omniservo.scenarios.loader import load_scenario
from omniservo.servo import Servo
from tests.fuzzing import FUZZ

pytest.importorskip("pinocchio")
NAME = "robot-panda-joint-limits"


@pytest.mark.parametrize(
    ("initial", "expected"),
    [
        (["a"] * 7, r"got \['a', 'a'"),
        ([["0.1"] * 6 + ["x"]], r"got \[\['0.1'"),
        ([[0.0] * 7, [0.0] * 6], r"got \[\[0.0"),
        (np.zeros((0, 7)), r"B ≥ 1, got shape \(0, 7\)"),
        (np.zeros((1, 6)), r"got shape \(1, 6\)"),
        (np.full((1, 7), np.nan), r"got shape \(1, 7\) with non-finite values"),
        (object(), r"got <object object"),
    ],
)
def test_bad_initial_joints_are_one_line_errors(initial: object, expected: str) -> None:
    with pytest.raises(
        ScenarioError, match=rf"^{NAME}: initial: expected a (finite )?\(B, 7\) array of joint"
    ) as e:
        simulate(NAME, initial)
    assert "\n" not in str(e.value)
    assert re.search(expected, str(e.value)), str(e.value)


def test_initial_joints_outside_the_limits_are_named() -> None:
    q = np.zeros((2, 7))
    q[1, 3] = 1.0  # panda_joint4 lies in [-3.07, -0.07]
    q[0, 3] = -1.0
    with pytest.raises(
        ScenarioError, match=r"initial: joint panda_joint4 = 1 is outside its limits .* \(row 1\)"
    ):
        simulate(NAME, q)


def _servo_and_pixels() -> tuple[Servo, np.ndarray, np.ndarray]:
    sc = load_scenario(NAME)
    servo = Servo.from_scenario(sc, robot=True)
    q0 = simulate(load_scenario(NAME, ["simulation.iterations=1"])).joints[0, 0]
    T = servo.plant.sensor_pose(servo.plant.start(q0[None]))
    return servo, servo.camera.project(camera_points(T, target_points(sc.target)))[0], q0


def test_robot_servo_refuses_joints_outside_the_model_limits() -> None:
    servo, pixels, q0 = _servo_and_pixels()
    assert servo.step(pixels, q0).state == "running"  # the same pixels from valid joints run
    robot = servo.plant.robot
    with pytest.raises(
        OmniservoError,
        match=r"^step: q: joint panda_joint1 = 10 is outside its limits \[-2\.8973, 2\.8973\]$",
    ):
        servo.step(pixels, np.full(7, 10.0))
    assert np.isclose(robot.upper[0], 2.8973)  # the model's own limit, as the message says


@FUZZ
@given(j=st.integers(0, 6), beyond=st.floats(1e-6, 1e3), upper=st.booleans())
def test_robot_servo_refuses_any_joint_past_a_limit(j: int, beyond: float, upper: bool) -> None:
    servo, pixels, q0 = _SERVO
    robot = servo.plant.robot
    q = q0.copy()
    q[j] = robot.upper[j] + beyond if upper else robot.lower[j] - beyond
    with pytest.raises(
        OmniservoError, match=rf"^step: q: joint {robot.joint_names[j]} = .* is outside its limits"
    ):
        servo.step(pixels, q)


_SERVO = _servo_and_pixels()
