"""Sweeps of a ``[robot]`` scenario: joint configurations drawn around ``robot.q0`` (a pure
function of the seed and the trial, inside the joint limits, every point in view), pose
columns that are their forward kinematics, the built-in joint-limit study end to end with its
atlas, and the refusals of camera-pose keys on a robot and of joint offsets without one."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pin = pytest.importorskip("pinocchio")

from omniservo.cli import app  # noqa: E402
from omniservo.errors import ScenarioError  # noqa: E402
from omniservo.geometry import matrix_to_pose, rotation_angle  # noqa: E402
from omniservo.robots.models import load_arm  # noqa: E402
from omniservo.scenarios.build import build_camera, desired_matrix, target_points  # noqa: E402
from omniservo.scenarios.loader import load_scenario  # noqa: E402
from omniservo.sweeps.api import sweep  # noqa: E402
from omniservo.sweeps.atlas import load_results, write_atlas  # noqa: E402
from omniservo.sweeps.joint_sampling import initial_joint_poses  # noqa: E402
from omniservo.sweeps.plan import make_plan  # noqa: E402
from omniservo.sweeps.task import POSE_COLUMNS  # noqa: E402

STUDY = "study-panda-limits"
SHORT = ["simulation.iterations=40"]


def _cli(*args: str) -> tuple[int, list[str]]:
    """Exit code and non-empty output lines of the command."""
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, [line for line in result.output.splitlines() if line.strip()]


def _forward(q: np.ndarray) -> np.ndarray:
    """The Panda's tool frame ``(B, 4, 4)`` for joints ``q: (B, 7)``, from Pinocchio itself (the
    study's robot has no base or mount: the camera is the tool frame)."""
    arm = load_arm("panda")
    data = arm.model.createData()
    out = np.empty((len(q), 4, 4))
    for b, row in enumerate(q):
        pin.framesForwardKinematics(arm.model, data, row)
        out[b] = data.oMf[arm.effector_id].homogeneous
    return out


def test_the_draws_are_a_function_of_the_seed_and_the_trial() -> None:
    sc = load_scenario(STUDY)
    whole = initial_joint_poses(sc, np.arange(12))
    parts = [initial_joint_poses(sc, np.arange(a, b)) for a, b in ((0, 5), (5, 6), (6, 12))]
    backwards = initial_joint_poses(sc, np.arange(12)[::-1])
    assert whole.joints is not None and backwards.joints is not None
    np.testing.assert_array_equal(
        np.concatenate([p.joints for p in parts if p.joints is not None]), whole.joints
    )
    np.testing.assert_array_equal(backwards.joints[::-1], whole.joints)
    np.testing.assert_array_equal(np.concatenate([p.rejected for p in parts]), whole.rejected)
    other = initial_joint_poses(load_scenario(STUDY, ["sweep.seed=1"]), np.arange(12))
    assert other.joints is not None and not np.allclose(other.joints, whole.joints)
    q0 = np.radians(sc.robot.q0_deg)  # type: ignore[union-attr, arg-type]
    assert np.abs(whole.joints - q0).max() <= np.radians(45.0)
    assert np.abs(whole.joints - q0).max() > np.radians(30.0)  # the offsets span the range


def test_every_start_is_within_the_limits_and_sees_every_point() -> None:
    sc = load_scenario(STUDY)
    init = initial_joint_poses(sc, np.arange(200))
    arm = load_arm("panda")
    assert init.joints is not None
    assert ((init.joints >= arm.lower) & (init.joints <= arm.upper)).all()
    assert init.rejected.sum() > 0  # ±45° leaves the limits or the view often: redrawn
    camera, points = build_camera(sc.camera), target_points(sc.target)
    features = camera.features(desired_matrix(sc), points)
    assert camera.observe(_forward(init.joints), points, features).visible.all()


def test_the_pose_columns_are_the_forward_kinematics_of_the_starting_joints(tmp_path: Path) -> None:
    table = sweep(STUDY, tmp_path / "out", trials=6, chunk=3, overrides=SHORT, workers=0)
    assert table.num_rows == 18
    names = table.column("variant_name").to_pylist()
    assert sorted(names) == sorted(["stop", "avoid", "qp"] * 6)
    q = np.stack([table.column(f"q0_{j}").to_numpy() for j in range(1, 8)], axis=1)
    wMc = _forward(q)
    pose = np.stack([table.column(c).to_numpy() for c in POSE_COLUMNS], axis=1)
    np.testing.assert_allclose(pose, matrix_to_pose(wMc), rtol=0, atol=1e-12)
    wMd = desired_matrix(load_scenario(STUDY))
    np.testing.assert_allclose(
        table.column("initial_translation_m").to_numpy(),
        np.linalg.norm(wMc[:, :3, 3] - wMd[:3, 3], axis=1),
        rtol=0,
        atol=1e-12,
    )
    angle = np.degrees(rotation_angle(np.swapaxes(wMc[:, :3, :3], 1, 2) @ wMd[:3, :3]))
    np.testing.assert_allclose(table.column("initial_rotation_deg").to_numpy(), angle, rtol=0, atol=1e-9)
    # every variant starts from the same joints as trial i of one draw
    trial = table.column("trial").to_numpy()
    alone = initial_joint_poses(load_scenario(STUDY), trial)
    assert alone.joints is not None
    np.testing.assert_array_equal(q, alone.joints)


def test_the_study_runs_end_to_end_with_its_atlas(tmp_path: Path) -> None:
    out = tmp_path / "study"
    sweep(STUDY, out, trials=6, chunk=6, overrides=SHORT, workers=0)
    code, lines = _cli("atlas", str(out), "--out", str(tmp_path / "atlas"))
    assert code == 0, lines
    names = {p.name for p in (tmp_path / "atlas").iterdir()}
    assert {"share-vs-rotation.png", "failures.png", "summary.csv", "atlas.html"} <= names
    with (tmp_path / "atlas" / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["variant"] for r in rows] == ["stop", "avoid", "qp"]
    assert all(int(r["trials"]) == 6 for r in rows)


def test_a_stop_trial_that_meets_a_limit_is_classified_joint_limit(tmp_path: Path) -> None:
    # q0 drives joint 2 into its lower limit within a few iterations: near it, "stop" stops there
    out = tmp_path / "near"
    overrides = ["sweep.joint_offset_deg=1", "simulation.iterations=60"]
    table = sweep(
        STUDY, out, trials=4, variants=['stop=robot.joint_limits="stop"'], overrides=overrides, workers=0
    )
    reasons = table.column("stop_reason").to_pylist()
    assert "joint_limit" in reasons, reasons
    res, state = load_results(out)
    assert res.classes is not None
    hit = np.asarray(reasons) == "joint_limit"
    assert (res.classes[hit] == "joint_limit").all()
    rows, _ = write_atlas(tmp_path / "atlas", res, state)
    assert int(rows[0]["class_joint_limit"]) == int(hit.sum())  # type: ignore[call-overload]


def test_the_fingerprint_covers_the_joint_offset() -> None:
    a = make_plan(STUDY, ["sweep.trials=4"])
    b = make_plan(STUDY, ["sweep.trials=4", "sweep.joint_offset_deg=30"])
    assert a.fingerprint != b.fingerprint


@pytest.mark.parametrize(
    ("scenario", "sets", "key"),
    [
        (STUDY, ["sweep.rotation_deg=[0, 10]"], "rotation_deg: joint_offset_deg draws"),
        (
            "robot-panda-joint-limits",
            ["sweep.trials=4", "sweep.translation_m=[0, 0.1]"],
            "sweep.translation_m",
        ),
        (
            "robot-panda-joint-limits",
            ["sweep.grid={translation_m=[0.1], rotation_deg=[5], per_cell=2}"],
            "sweep.grid",
        ),
        ("ibvs-perspective", ["sweep.trials=4", "sweep.joint_offset_deg=10"], "sweep.joint_offset_deg"),
        (STUDY, ["sweep.require_visible=false"], "sweep.require_visible"),
        (
            "robot-unicycle-omni",
            ["sweep.trials=4", "sweep.joint_offset_deg=10", "sweep.require_visible=true"],
            "sweep.joint_offset_deg",
        ),
    ],
)
def test_a_sampler_that_does_not_fit_the_scenario_is_one_line_naming_the_key(
    tmp_path: Path, scenario: str, sets: list[str], key: str
) -> None:
    with pytest.raises(ScenarioError, match=re.escape(key)):
        make_plan(scenario, sets)
    args = ["sweep", scenario, "--out", str(tmp_path / "out"), "--workers", "0", "-q"]
    for item in sets:
        args += ["--set", item]
    code, lines = _cli(*args)
    assert code == 2 and len(lines) == 1 and key in lines[0], lines
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("variant", "key"),
    [
        ("robot.q0_deg=[0, -45, 0, -135, 0, 90, 45]", "robot.q0_deg"),
        ('robot.model="ur5"', "robot.model"),
        ("robot.mount={t=[0, 0, 0.01]}", "robot.mount"),
    ],
)
def test_a_variant_may_not_change_the_starts(tmp_path: Path, variant: str, key: str) -> None:
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.") + " is shared by every variant"):
        make_plan(STUDY, ["sweep.trials=4"], variants=[variant])
    out = tmp_path / "out"
    code, lines = _cli("sweep", STUDY, "--out", str(out), "--workers", "0", "-q", "--variant", variant)
    assert code == 2 and len(lines) == 1 and f"{key} is shared" in lines[0], lines
    assert not out.exists()
