"""The step API with a robot: measured pixels and joints in, joint velocities out — the same
trajectory as the simulated robot, and a joint-limit stop as a state."""

from __future__ import annotations

import numpy as np
import pytest

from omniservo.errors import OmniservoError
from omniservo.geometry import camera_points
from omniservo.runner import simulate
from omniservo.scenarios.build import target_points
from omniservo.scenarios.loader import load_scenario
from omniservo.servo import Servo

pytest.importorskip("pinocchio")


def _loop(name: str, steps: int, overrides: list[str] | None = None):
    sc = load_scenario(name, overrides or [])
    servo = Servo.from_scenario(sc, robot=True)
    plant, points, dt = servo.plant, target_points(sc.target), sc.simulation.dt
    q = simulate(sc).joints[0, 0]
    out, qs = None, [q]
    for _ in range(steps):
        T = plant.sensor_pose(plant.start(q[None]))
        pixels = servo.camera.project(camera_points(T, points))[0]
        out = servo.step(pixels, q)
        if out.state != "running":
            break
        q = plant.robot.integrate(q[None], out.joint_velocities[None], dt)[0]
        qs.append(q)
    return sc, out, np.asarray(qs)


def test_robot_servo_follows_the_simulated_robot() -> None:
    _, out, qs = _loop("robot-panda-fisheye-homography", 60)
    assert out is not None and out.state == "running" and out.joint_velocities.shape == (7,)
    sim = simulate(load_scenario("robot-panda-fisheye-homography", ["simulation.iterations=61"]))
    np.testing.assert_allclose(qs, sim.joints[0, : len(qs)], atol=1e-8)
    # the twist it reports is the camera's under those joint velocities
    _, J = sim.plant.sensor_jacobian(qs[-2][None])
    np.testing.assert_allclose(out.twist, J[0] @ out.joint_velocities, atol=1e-12)


def test_robot_servo_reports_the_joint_limit() -> None:
    name = "robot-panda-fisheye-homography"
    sc = load_scenario(name)
    servo = Servo.from_scenario(sc, robot=True)
    robot, q0 = servo.plant.robot, simulate(sc).joints[0, 0]
    T = servo.plant.sensor_pose(servo.plant.start(q0[None]))
    pixels = servo.camera.project(camera_points(T, target_points(sc.target)))[0]
    dq = servo.step(pixels, q0).joint_velocities
    j = int(np.argmax(np.abs(dq) / robot.velocity))
    q = q0.copy()
    q[j] = (
        robot.upper[j] - 1e-6 if dq[j] > 0 else robot.lower[j] + 1e-6
    )  # the joint it moves most, at a limit
    out = Servo.from_scenario(sc, robot=True).step(pixels, q)
    side = "upper" if dq[j] > 0 else "lower"
    assert out.state == "joint_limit"
    assert out.message.startswith(
        f"joint limit at iteration 0: joint {robot.joint_names[j]} would pass its {side} limit"
    )
    assert (out.joint_velocities == 0).all() and (out.twist == 0).all()


def test_robot_servo_needs_the_joints() -> None:
    servo = Servo.from_scenario("robot-panda-fisheye-homography", robot=True)
    px = servo.reference_pixels
    with pytest.raises(
        OmniservoError, match=r"^step: a robot servo needs the measured joints q, 7 finite numbers$"
    ):
        servo.step(px)
    with pytest.raises(OmniservoError, match=r"robot=True needs a \[robot\] table"):
        Servo.from_scenario("benhimane-parabolic", robot=True)
    with pytest.raises(OmniservoError, match=r"^step: q is for a robot servo"):
        Servo.from_scenario("benhimane-parabolic").step(
            Servo.from_scenario("benhimane-parabolic").reference_pixels, np.zeros(7)
        )
