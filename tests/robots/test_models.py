"""Robot models: Pinocchio's forward kinematics and ᵉJₑ against finite differences, limits,
and the one-line errors of a bad model."""

from __future__ import annotations

import sys
from importlib import metadata

import numpy as np
import pytest

from omniservo.geometry import inverse, log_se3
from omniservo.robots import models
from omniservo.robots.models import ARMS, RobotError, load_arm, load_urdf
from omniservo.robots.unicycle import Unicycle

pin = pytest.importorskip("pinocchio")


def _random_q(arm, rng, B):
    lo, hi = np.maximum(arm.lower, -3.0), np.minimum(arm.upper, 3.0)
    return rng.uniform(lo, hi, size=(B, arm.dof))


def _fd_jacobian(forward, q, h=1e-6):
    """Central differences of the effector's body twist: log(M(q)⁻¹ M(q ± h eⱼ)) / 2h."""
    M = forward(q[None])[0]
    cols = []
    for j in range(q.size):
        dq = np.zeros(q.size)
        dq[j] = h
        plus = log_se3(inverse(M) @ forward((q + dq)[None])[0])
        minus = log_se3(inverse(M) @ forward((q - dq)[None])[0])
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("name", sorted(ARMS))
def test_jacobian_matches_finite_differences(name: str) -> None:
    arm = load_arm(name)
    rng = np.random.default_rng(len(name))
    q = _random_q(arm, rng, 6)
    M, J = arm.forward_and_jacobian(q)
    np.testing.assert_allclose(M, arm.forward(q), atol=1e-14)
    for b in range(q.shape[0]):
        np.testing.assert_allclose(J[b], _fd_jacobian(arm.forward, q[b]), atol=2e-8)


@pytest.mark.parametrize("name", sorted(ARMS))
def test_limits_and_integration_agree_with_pinocchio(name: str) -> None:
    arm = load_arm(name)
    assert len(arm.joint_names) == arm.dof == arm.velocity_dof
    assert (arm.lower < arm.upper).all() and (arm.velocity > 0).all()
    rng = np.random.default_rng(1)
    q, v = _random_q(arm, rng, 4), rng.normal(size=(4, arm.dof))
    ours = arm.integrate(q, v, 0.04)
    theirs = np.stack([pin.integrate(arm.model, q[b], v[b] * 0.04) for b in range(4)])
    np.testing.assert_allclose(ours, theirs, atol=1e-15)


def test_panda_fingers_are_locked_and_the_tcp_is_the_default() -> None:
    arm = load_arm("panda")
    assert arm.dof == 7 and arm.effector == "panda_hand_tcp"
    assert all(name.startswith("panda_joint") for name in arm.joint_names)


def test_unicycle_jacobian_and_exact_arc() -> None:
    base = Unicycle()
    rng = np.random.default_rng(2)
    q = rng.uniform(-1, 1, size=(5, 3))
    M, J = base.forward_and_jacobian(q)
    dq = rng.uniform(-1, 1, size=(5, 2))
    # the period's motion is exp(ᵉJₑ (v, ω) dt) of the base frame, exactly
    from omniservo.geometry import exp_se3

    dt = 0.3
    expected = M @ exp_se3(np.einsum("bij,bj->bi", J, dq) * dt)
    np.testing.assert_allclose(base.forward(base.integrate(q, dq, dt)), expected, atol=1e-12)
    straight = base.integrate(q, np.stack([dq[:, 0], np.zeros(5)], 1), dt)
    np.testing.assert_allclose(
        straight[:, :2] - q[:, :2],
        dt * dq[:, :1] * np.stack([np.cos(q[:, 2]), np.sin(q[:, 2])], 1),
        atol=1e-12,
    )


def test_bad_models_are_one_line_errors(tmp_path) -> None:
    with pytest.raises(RobotError, match=r"^robot.model: unknown model 'nao'; expected one of panda"):
        load_arm("nao")
    with pytest.raises(RobotError, match=r"^robot.end_effector: no frame 'gripper' in panda.urdf"):
        load_arm("panda", "gripper")
    with pytest.raises(RobotError, match=r"^robot.urdf: no URDF file at .*missing.urdf"):
        load_urdf(tmp_path / "missing.urdf", "tool0")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name=", encoding="utf-8")
    with pytest.raises(RobotError, match=r"^robot.urdf: cannot read the URDF"):
        load_urdf(bad, "tool0")


def test_missing_extra_names_it(monkeypatch) -> None:
    def absent(name: str):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(models.metadata, "distribution", absent)
    with pytest.raises(
        RobotError,
        match=r"^robot.model: the arms by name need example-robot-data: pip install 'omniservo\[robots\]'$",
    ):
        load_arm("panda")
    monkeypatch.setitem(sys.modules, "pinocchio", None)
    with pytest.raises(
        RobotError, match=r"^robot: the robot models need Pinocchio: pip install 'omniservo\[robots\]'"
    ):
        load_urdf("/nonexistent.urdf", "tool0")
