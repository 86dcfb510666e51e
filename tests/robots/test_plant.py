"""The robot plant: commanded joint velocities produce the commanded sensor twist (eye-in-hand,
eye-to-hand, a rig's mount), its sensor Jacobian against finite differences of its sensor pose,
and the joint-limit policies."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.control import Task
from omniservo.geometry import inverse, log_se3, pose_to_matrix
from omniservo.robots.models import load_arm
from omniservo.robots.plant import RobotPlant
from omniservo.robots.unicycle import Unicycle
from omniservo.schemes import Step

pytest.importorskip("pinocchio")

READY = np.radians([0, -45, 0, -135, 0, 90, 45])


def _plants():
    panda, ur5 = load_arm("panda"), load_arm("ur5")
    eMc = pose_to_matrix([0.02, -0.05, 0.04, 0.1, -0.2, 0.3])
    wMb = pose_to_matrix([0.1, 0.2, 0.3, 0.0, 0.0, 0.4])
    rig_mount = pose_to_matrix([0.0, 0.0, 0.1, 0.0, np.pi / 2, 0.0])  # eMr of a rig frame
    return {
        "eye-in-hand": (RobotPlant(panda, wMb, eMc, limits="none"), READY),
        "rig-mount": (RobotPlant(panda, np.eye(4), rig_mount, limits="none"), READY + 0.1),
        "eye-to-hand": (
            RobotPlant(
                ur5,
                wMb,
                pose_to_matrix([0.0, 0.0, 0.05, 0.0, 0.0, 0.0]),
                eye_to_hand=True,
                wMc=pose_to_matrix([0.5, 0.0, 1.2, np.pi, 0.0, 0.0]),
                limits="none",
            ),
            np.array([0.3, -1.2, 1.4, -1.8, -1.5, 0.2]),
        ),
    }


def _fd_twist(plant: RobotPlant, q: np.ndarray, dq: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """The sensor's body twist from finite differences of its pose along q̇."""
    s0 = plant.start(q[None])
    T = plant.sensor_pose(s0)[0]
    robot = plant.robot
    plus = plant.sensor_pose(plant.start(robot.integrate(q[None], dq[None], h)))[0]
    minus = plant.sensor_pose(plant.start(robot.integrate(q[None], dq[None], -h)))[0]
    return (log_se3(inverse(T) @ plus) - log_se3(inverse(T) @ minus)) / (2 * h)


@pytest.mark.parametrize("kind", ["eye-in-hand", "rig-mount", "eye-to-hand"])
def test_sensor_jacobian_matches_finite_differences(kind: str) -> None:
    plant, q = _plants()[kind]
    rng = np.random.default_rng(4)
    _, J = plant.sensor_jacobian(q[None])
    for _ in range(3):
        dq = rng.normal(size=q.size)
        np.testing.assert_allclose(J[0] @ dq, _fd_twist(plant, q, dq), atol=1e-7)


@pytest.mark.parametrize("kind", ["eye-in-hand", "rig-mount", "eye-to-hand"])
def test_commanded_twist_is_produced(kind: str) -> None:
    plant, q = _plants()[kind]
    rng = np.random.default_rng(5)
    v = 0.05 * rng.normal(size=(1, 6))
    step = Step(v, np.zeros((1, 6)), np.zeros(1, dtype=bool))
    dq = plant.joint_velocities(q[None], step, np.zeros(1, dtype=np.int64), 0.04)
    _, J = plant.sensor_jacobian(q[None])
    np.testing.assert_allclose(J[0] @ dq[0], v[0], atol=1e-10)
    np.testing.assert_allclose(_fd_twist(plant, q, dq[0]), v[0], atol=1e-7)


@pytest.mark.parametrize("kind", ["eye-in-hand", "eye-to-hand"])
def test_pseudo_inverse_task_is_solved_in_joint_space(kind: str) -> None:
    """q̇ = −λ (L̂ ᶜVₑ ᵉJₑ)⁺ e makes ė = L̂ J q̇ = −λ e for a full-rank 6-row task."""
    plant, q = _plants()[kind]
    plant.start(q[None])
    rng = np.random.default_rng(6)
    L = rng.normal(size=(1, 8, 6))
    e = 0.01 * (L @ rng.normal(size=6))  # a feasible error: in the range of L
    task = Task(e, L, 0.7, None, (True,) * 6)
    step = Step(np.zeros((1, 6)), e, np.zeros(1, dtype=bool), "", task)
    dq = plant.joint_velocities(q[None], step, np.zeros(1, dtype=np.int64), 0.04)
    _, J = plant.sensor_jacobian(q[None])
    np.testing.assert_allclose(L[0] @ J[0] @ dq[0], -0.7 * e[0], atol=1e-10)


def test_posture_moves_in_the_null_space_only() -> None:
    from omniservo.robots.plant import Posture

    panda = load_arm("panda")
    free = RobotPlant(panda, np.eye(4), np.eye(4), limits="none")
    rest = RobotPlant(panda, np.eye(4), np.eye(4), limits="none", posture=Posture(READY + 0.3, 1.0))
    v = np.array([[0.01, -0.02, 0.01, 0.05, 0.0, -0.03]])
    step = Step(v, np.zeros((1, 6)), np.zeros(1, dtype=bool))
    ids = np.zeros(1, dtype=np.int64)
    a = free.joint_velocities(READY[None], step, ids, 0.04)
    b = rest.joint_velocities(READY[None], step, ids, 0.04)
    _, J = free.sensor_jacobian(READY[None])
    assert np.linalg.norm(b - a) > 1e-3  # the posture acts
    np.testing.assert_allclose(J[0] @ b[0], v[0], atol=1e-10)  # without changing the twist


def test_stop_policy_stops_before_the_limit() -> None:
    panda = load_arm("panda")
    plant = RobotPlant(panda, np.eye(4), np.eye(4), limits="stop")
    q = READY.copy()
    q[6] = panda.upper[6] - 1e-3
    state = plant.start(q[None])
    _, J = plant.sensor_jacobian(q[None])
    # the twist of joint 7 alone, positive: it would cross its upper limit within the period
    v = J[0] @ np.eye(7)[6] * 0.5
    moved = plant.apply(state, Step(v[None], np.zeros((1, 6)), np.zeros(1, dtype=bool)), 0.04)
    assert np.isnan(moved[0, :7]).all() and moved[0, 7] == 0
    assert plant.record.stops[0] == (0, "joint panda_joint7 would pass its upper limit 2.897")


def test_qp_keeps_the_margin_and_velocity_limits() -> None:
    panda = load_arm("panda")
    plant = RobotPlant(panda, np.eye(4), np.eye(4), limits="qp", margin=0.01)
    q = READY.copy()
    q[6] = panda.upper[6] - 0.02
    _, J = plant.sensor_jacobian(q[None])
    v = J[0] @ np.eye(7)[6] * 5.0  # far beyond the limits on joint 7
    dq = plant.joint_velocities(
        q[None], Step(v[None], np.zeros((1, 6)), np.zeros(1, dtype=bool)), np.zeros(1, dtype=np.int64), 0.04
    )
    after = q + dq[0] * 0.04
    assert (after <= panda.upper - 0.01 + 1e-12).all() and (after >= panda.lower + 0.01 - 1e-12).all()
    assert (np.abs(dq[0]) <= panda.velocity + 1e-12).all()


def test_unicycle_plant_twist() -> None:
    plant = RobotPlant(Unicycle(), np.eye(4), pose_to_matrix([0.1, 0.0, 0.3, 0.0, 0.0, 0.0]), limits="none")
    q = np.array([0.2, -0.1, 0.4])
    _, J = plant.sensor_jacobian(q[None])
    dq = np.array([0.3, -0.2])
    np.testing.assert_allclose(J[0] @ dq, _fd_twist(plant, q, dq), atol=1e-7)


_pose = st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6)


@settings(max_examples=25, deadline=None)
@given(mount=_pose, base=_pose, fixed=_pose, seed=st.integers(0, 2**31 - 1), eye_to_hand=st.booleans())
def test_commanded_twist_over_random_mounts(mount, base, fixed, seed, eye_to_hand) -> None:
    """For any mount, base and fixed camera, ``J = ±ᶜVₑ ᵉJₑ`` is the derivative of the sensor
    pose (finite differences) and ``q̇ = J⁺ v`` produces ``v`` to 1e-10 on the 7-joint Panda."""
    panda = load_arm("panda")
    rng = np.random.default_rng(seed)
    q = np.clip(READY + rng.uniform(-0.5, 0.5, 7), panda.lower + 0.05, panda.upper - 0.05)
    plant = RobotPlant(
        panda, pose_to_matrix(base), pose_to_matrix(mount), eye_to_hand=eye_to_hand,
        wMc=pose_to_matrix(np.add(fixed, [0.3, 0.0, 1.0, np.pi, 0.0, 0.0])) if eye_to_hand else None,
        limits="none",
    )  # fmt: skip
    _, J = plant.sensor_jacobian(q[None])
    assume(np.linalg.svd(J[0], compute_uv=False)[-1] > 1e-3)  # away from singular configurations
    v = 0.02 * rng.normal(size=(1, 6))
    dq = plant.joint_velocities(
        q[None], Step(v, np.zeros((1, 6)), np.zeros(1, dtype=bool)), np.zeros(1, dtype=np.int64), 0.04
    )
    np.testing.assert_allclose(J[0] @ dq[0], v[0], atol=1e-10)
    np.testing.assert_allclose(_fd_twist(plant, q, dq[0]), v[0], atol=1e-7)
