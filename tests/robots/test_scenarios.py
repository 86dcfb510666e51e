"""Robot scenarios: the [robot] table's one-line errors (exit 2), the built-ins converging, and
trajectory.csv's camera pose equal to the forward kinematics of joints.csv composed with the
mount at every row."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.geometry import matrix_to_pose, pose_to_matrix
from omniservo.robots.models import load_arm
from omniservo.scenarios.loader import read_raw

pytest.importorskip("pinocchio")
runner = CliRunner()
PANDA = "robot-panda-fisheye-homography"


def _run(args: list[str]) -> tuple[int, str]:
    r = runner.invoke(app, args)
    return r.exit_code, r.output


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("robot.model='nao'", r"robot.model: unknown model 'nao'"),
        ("robot.end_effector='gripper'", r"robot.end_effector: no frame 'gripper'"),
        ("robot.q0_deg=[0, 0, 0]", r"robot.q0_deg: expected 7 values \(panda_joint1"),
        (
            "robot.q0_deg=[0, -45, 0, 10, 0, 90, 45]",
            r"robot.q0_deg: joint panda_joint4 = 0.174533 is outside its limits",
        ),
        (
            "robot.mount.rxyz_deg=[180, 0, 0]",
            r"robot.q0: features \[.*\] are out of view at q0; check robot.q0, robot.mount",
        ),
        ("robot.joint_limits='fast'", r"robot.joint_limits: input should be"),
    ],
)
def test_bad_robot_tables_are_one_line_errors(override: str, expected: str, tmp_path: Path) -> None:
    code, out = _run(["run", PANDA, "--out", str(tmp_path / "o"), "--set", override, "-q"])
    assert code == 2, out
    line = " ".join(out.split())
    import re

    # a schema error in an override is blamed on the override (", --set")
    assert re.match(r"error: robot-panda-fisheye-homography \(built-in\)(, --set)?: robot\.", line), line
    assert re.search(expected, line), line


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        (
            'robot.joint_limits="qp"',
            "robot.joint_limits: 'qp' needs joint position limits; a unicycle has none",
        ),
        ("robot.posture={q=[0, 0, 0]}", "robot.posture: a unicycle has no redundant joints"),
        ('robot.end_effector="tool0"', "robot.end_effector: a unicycle's effector is its base frame"),
    ],
)
def test_bad_unicycle_tables(override: str, expected: str, tmp_path: Path) -> None:
    code, out = _run(["run", "robot-unicycle-omni", "--out", str(tmp_path / "o"), "--set", override, "-q"])
    assert code == 2
    assert " ".join(out.split()).startswith(f"error: robot-unicycle-omni (built-in): {expected}")


def _with_urdf(tmp_path: Path, urdf: str) -> Path:
    import tomli_w

    data, _ = read_raw(PANDA)
    del data["robot"]["model"]
    data["robot"].update(urdf=urdf, end_effector="panda_hand_tcp")
    path = tmp_path / "urdf.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def test_missing_urdf_is_named(tmp_path: Path) -> None:
    path = _with_urdf(tmp_path, "/nowhere/arm.urdf")
    code, out = _run(["run", str(path), "--out", str(tmp_path / "o"), "-q"])
    assert code == 2
    assert " ".join(out.split()) == f"error: {path}: robot.urdf: no URDF file at /nowhere/arm.urdf"


def test_urdf_by_path_runs_like_the_named_arm(tmp_path: Path) -> None:
    from omniservo.robots.models import ARMS, robots_directory
    from omniservo.robots.run import simulate_robot
    from omniservo.scenarios.loader import load_scenario

    path = _with_urdf(tmp_path, str(robots_directory() / ARMS["panda"][0]))
    a = simulate_robot(load_scenario(PANDA, ["simulation.iterations=5"]))
    b = simulate_robot(load_scenario(path, ["simulation.iterations=5"]))
    np.testing.assert_array_equal(a.poses, b.poses)
    assert a.joints is not None and b.joints is not None
    np.testing.assert_array_equal(a.joints, b.joints)


@pytest.mark.slow
def test_panda_fisheye_converges_and_poses_are_fk_of_joints(tmp_path: Path) -> None:
    out = tmp_path / "run"
    code, text = _run(["run", PANDA, "--out", str(out), "-q"])
    assert code == 0, text
    with (out / "trajectory.csv").open() as fh:
        traj = list(csv.DictReader(fh))
    with (out / "joints.csv").open() as fh:
        joints = list(csv.DictReader(fh))
    assert len(traj) == len(joints) > 100
    arm = load_arm("panda")
    q = np.array([[float(r[f"q{i}"]) for i in range(7)] for r in joints])
    pose = np.array([[float(r[c]) for c in ("tx", "ty", "tz", "tux", "tuy", "tuz")] for r in traj])
    wMc = arm.forward(q)  # base at the world origin, camera on the tcp (identity mount)
    np.testing.assert_allclose(pose_to_matrix(pose), wMc, atol=1e-9)
    np.testing.assert_allclose(matrix_to_pose(wMc)[:, :3], pose[:, :3], atol=1e-9)
    assert (out / "joints.png").is_file() and (out / "path3d.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        PANDA,
        "robot-panda-joint-limits",
        "robot-ur5-eye-to-hand-parabolic",
        "robot-panda-rig-plucker",
        "robot-unicycle-omni",
    ],
)
def test_robot_builtins_converge(name: str) -> None:
    from omniservo.geometry import inverse
    from omniservo.runner import simulate

    r = simulate(name)
    assert r.stop_reason[0] == "converged", r.messages[0]
    assert r.final_translation_error_m[0] < 1e-5 and r.final_rotation_error_deg[0] < 1e-3
    plant, n = r.plant, int(r.iterations[0])
    q = r.joints[0, :n]
    assert (q >= plant.robot.lower).all() and (q <= plant.robot.upper).all()
    wMe = plant.wMb @ plant.robot.forward(q)
    expected = inverse(wMe @ plant.mount) @ plant.wMc if plant.eye_to_hand else wMe @ plant.mount
    np.testing.assert_allclose(pose_to_matrix(r.poses[0, :n]), expected, atol=1e-9)


def test_missing_extra_is_exit_2(monkeypatch, tmp_path: Path) -> None:
    from importlib import metadata

    from omniservo.robots import models

    def absent(name: str):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(models.metadata, "distribution", absent)
    code, out = _run(["run", PANDA, "--out", str(tmp_path / "o"), "-q"])
    assert code == 2
    assert " ".join(out.split()) == (
        "error: robot-panda-fisheye-homography (built-in): robot.model: the arms by name need "
        "example-robot-data: "
        "pip install 'omniservo[robots]'"
    )


@pytest.mark.parametrize("key", ["mount", "base"])
def test_robot_rotation_vectors_in_degrees_typed_as_radians_are_refused(key: str) -> None:
    """The ‖θu‖ > π check covers the robot's poses too (and a robot scenario has no [initial])."""
    from omniservo.errors import ScenarioError
    from omniservo.scenarios.loader import load_scenario

    load_scenario("robot-panda-joint-limits")  # loads as it is
    with pytest.raises(ScenarioError, match=rf"robot\.{key}\.thetau: .*thetau_deg"):
        load_scenario("robot-panda-joint-limits", [f"robot.{key}.thetau=[10, -15, 35]"])
