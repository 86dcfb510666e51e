"""``omniservo calibrate-hand-eye`` end to end on files written in tmp_path: rendered images of
the simulated Panda, the pose table (flange poses or joint positions), the camera file."""

from __future__ import annotations

import csv
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from omniservo.calibration.files import matrix_quaternions, quaternion_poses
from omniservo.cli import app
from omniservo.geometry import pose_to_matrix
from omniservo.imaging.camera_file import write_camera_toml
from tests.calibration.conftest import dataset
from tests.calibration.test_hand_eye import errors, translations_only

runner = CliRunner()
BOARD = "checkerboard:6x9:0.03"


def write_inputs(folder: Path, camera: str, mode: str, joints: bool = False) -> tuple[Path, Path]:
    """The images, the pose table and the camera file of a simulated data set in ``folder``."""
    ds = dataset(camera, mode)
    (folder / "images").mkdir(parents=True)
    names = []
    for i, image in enumerate(ds.images):
        name = f"images/view_{i:02d}.png"
        assert cv2.imwrite(str(folder / name), image)
        names.append(name)
    table = folder / ("joints.csv" if joints else "poses.csv")
    with table.open("w", newline="") as fh:
        w = csv.writer(fh)
        if joints:
            w.writerow(["image", *(f"q{k}" for k in range(ds.q.shape[1]))])
            rows = ds.q
        else:
            w.writerow(["image", "x", "y", "z", "qx", "qy", "qz", "qw"])
            rows = matrix_quaternions(ds.bMe)
        for name, row in zip(names, rows, strict=True):
            w.writerow([name, *(f"{v:.17g}" for v in row)])
    cam = write_camera_toml(folder / "camera.toml", ds.camera, ["test camera"])
    return table, cam


def run_cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "omniservo", "calibrate-hand-eye", *map(str, args)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("camera", "mode"), [("fisheye", "eye_in_hand"), ("paracatadioptric", "eye_to_hand")]
)
def test_the_command_calibrates_from_images_and_writes_every_output(
    tmp_path: Path, camera: str, mode: str
) -> None:
    table, cam = write_inputs(tmp_path / "in", camera, mode)
    out = tmp_path / "out"
    extra = ["--eye-to-hand"] if mode == "eye_to_hand" else []
    done = run_cli(table, "--camera", cam, "--board", BOARD, "--out", out, *extra)
    assert done.returncode == 0, done.stderr
    name, target = ("eMc", "bMo") if mode == "eye_in_hand" else ("bMc", "eMo")
    ds = dataset(camera, mode)
    X = np.loadtxt(out / f"{name}.txt")
    rot, tr = errors(X, ds.X_true)
    assert rot <= 0.1 and tr <= 1e-3, (rot, tr)
    summary = tomllib.loads((out / "hand_eye.toml").read_text())
    assert summary["mode"] == mode and summary["views_used"] == summary["views"] == ds.bMe.shape[0]
    np.testing.assert_allclose(np.array(summary[name]["matrix"]), X, atol=1e-12)
    np.testing.assert_allclose(pose_to_matrix(summary[name]["t"] + summary[name]["thetau"]), X, atol=1e-12)
    assert errors(np.array(summary[target]["matrix"]), ds.target_true)[1] < 2e-3
    with (out / "views.csv").open() as fh:
        views = list(csv.DictReader(fh))
    assert len(views) == ds.bMe.shape[0] and all(v["used"] == "1" for v in views)
    assert all(float(v["rms_px"]) < 0.5 for v in views)  # noise-free images: detection error only
    with (out / "pairs.csv").open() as fh:
        pairs = list(csv.DictReader(fh))
    assert len(pairs) == ds.bMe.shape[0] - 1 and max(float(p["rotation_deg"]) for p in pairs) < 1.0
    assert (out / "residuals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "warnings.txt").read_text() == ""
    assert "hand_eye.toml" in done.stdout and done.stdout.startswith(f"{name} (HORAUD+rays")


def test_joint_positions_with_robot_give_the_same_solution(tmp_path: Path) -> None:
    table, cam = write_inputs(tmp_path / "in", "fisheye", "eye_in_hand", joints=True)
    a = runner.invoke(app, ["calibrate-hand-eye", str(table), "--camera", str(cam), "--board", BOARD,
                            "--robot", "panda", "--out", str(tmp_path / "joints")])  # fmt: skip
    assert a.exit_code == 0, a.output
    poses, _ = write_inputs(tmp_path / "in2", "fisheye", "eye_in_hand")
    b = runner.invoke(app, ["calibrate-hand-eye", str(poses), "--camera", str(cam), "--board", BOARD,
                            "--method", "tsai", "--out", str(tmp_path / "poses")])  # fmt: skip
    assert b.exit_code == 0, b.output
    Xa, Xb = np.loadtxt(tmp_path / "joints" / "eMc.txt"), np.loadtxt(tmp_path / "poses" / "eMc.txt")
    np.testing.assert_allclose(Xa, Xb, atol=1e-8)  # refined on the same rays: the method does not matter
    assert errors(Xa, dataset("fisheye", "eye_in_hand").X_true)[0] <= 0.1


def bad_table(tmp_path: Path, rows: list[str]) -> Path:
    table = tmp_path / "poses.csv"
    table.write_text("\n".join(["image,x,y,z,qx,qy,qz,qw", *rows]) + "\n")
    (tmp_path / "camera.toml").write_text("[camera]\nmodel = 'unified'\nfx = 500.0\nfy = 500.0\ncx = 320.0\n"
                                          "cy = 240.0\nxi = 1.0\nwidth = 640\nheight = 480\n")  # fmt: skip
    return table


@pytest.mark.parametrize(
    ("row", "expected"),
    [
        ("a.png,0.1,0.2,0.3,0,abc,0,1", "row 3, column qy: expected a finite number, got 'abc'"),
        ("a.png,0.1,0.2,0.3,0,0,0,2", "row 3, column qw: the quaternion (qx, qy, qz, qw) has norm 2"),
        ("a.png,0.1,0.2,0.3,0,0,1", "row 3: expected 8 columns, got 7"),
        ("missing.png,0.1,0.2,0.3,0,0,0,1", "row 3, column image:"),
    ],
)
def test_a_bad_table_is_one_line_naming_file_row_and_column(tmp_path: Path, row: str, expected: str) -> None:
    (tmp_path / "a.png").write_bytes(cv2.imencode(".png", np.zeros((480, 640), np.uint8))[1].tobytes())
    table = bad_table(tmp_path, ["a.png,0,0,0.5,1,0,0,0", row])
    args = [table, "--camera", tmp_path / "camera.toml", "--board", BOARD, "--out", tmp_path / "out"]
    if "abc" in row:  # one case in a process of its own, the others in this one
        done = run_cli(*args)
        code, stderr = done.returncode, done.stderr
    else:
        result = runner.invoke(app, ["calibrate-hand-eye", *map(str, args)])
        code, stderr = result.exit_code, result.stderr
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and str(table) in lines[0] and expected in lines[0], stderr
    assert not (tmp_path / "out" / "hand_eye.toml").exists()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--board", "checkerboard:6by9:0.03"], "--board: expected checkerboard:ROWSxCOLS:SQUARE"),
        (["--board", "checkerboard:6x9:-1"], "--board: square: expected a positive length"),
        (["--board", BOARD, "--robot", "puma"], "robot.model: unknown model 'puma'"),
        (["--board", BOARD, "--method", "shah"], "method: expected one of"),
    ],
)
def test_bad_options_are_refused(tmp_path: Path, args: list[str], expected: str) -> None:
    table, cam = write_inputs(tmp_path / "in", "paracatadioptric", "eye_in_hand")
    result = runner.invoke(app, ["calibrate-hand-eye", str(table), "--camera", str(cam), *args,
                                 "--out", str(tmp_path / "out")])  # fmt: skip
    assert result.exit_code == 2
    assert expected in result.output


def test_degenerate_motions_are_refused_by_the_command(tmp_path: Path) -> None:
    table, cam = write_inputs(tmp_path / "in", "paracatadioptric", "eye_in_hand")
    rows = list(csv.reader(table.read_text().splitlines()))
    q = matrix_quaternions(translations_only(len(rows) - 1))
    text = "\n".join(
        [
            ",".join(rows[0]),
            *(",".join([r[0], *(f"{x:.17g}" for x in v)]) for r, v in zip(rows[1:], q, strict=True)),
        ]
    )
    table.write_text(text + "\n")
    result = runner.invoke(app, ["calibrate-hand-eye", str(table), "--camera", str(cam), "--board", BOARD,
                                 "--out", str(tmp_path / "out")])  # fmt: skip
    assert result.exit_code == 2 and "pure translations" in result.output


@settings(max_examples=50, deadline=None)
@given(pose=st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6))
def test_quaternion_rows_round_trip(pose: list[float]) -> None:
    M = pose_to_matrix(np.array([pose]))
    np.testing.assert_allclose(quaternion_poses(matrix_quaternions(M)), M, atol=1e-12)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[camera]\nfx = 500.0\nfy = 500.0\ncx = 320.0\n", "camera.cy: missing"),
        (
            "[camera]\nfx = 500.0\nfy = 500.0\ncx = 320.0\ncy = 240.0\nfocal = 3\n",
            "camera.focal: unknown key",
        ),
        ("[camera]\nfx = -5.0\nfy = 500.0\ncx = 320.0\ncy = 240.0\n", "camera.fx, fy: expected positive"),
        (
            "[camera]\nfx = 500.0\nfy = 500.0\ncx = 320.0\ncy = 240.0\nwidth = 64.5\n",
            "camera.width: expected",
        ),
        ("[camera]\nmodel = 'rig'\nfx = 500.0\n", "camera.model: expected 'unified' or 'perspective'"),
        ("fx = 500.0\n", "no [camera] table"),
        ("[camera\n", "not a TOML file"),
    ],
)
def test_a_bad_camera_file_is_named(tmp_path: Path, text: str, expected: str) -> None:
    from omniservo.calibration.files import HandEyeInputError, read_camera

    path = tmp_path / "cam.toml"
    path.write_text(text)
    with pytest.raises(HandEyeInputError) as err:
        read_camera(path)
    assert str(err.value).startswith(f"{path}: ") and expected in str(err.value)
    assert "\n" not in str(err.value)


def test_the_camera_file_of_calibrate_is_read_back(tmp_path: Path) -> None:
    from omniservo.calibration.files import read_camera
    from omniservo.cameras.unified import UnifiedCamera

    cam = UnifiedCamera(401.5, 399.0, 320.25, 239.75, xi=0.97, k1=-0.2, k2=0.03, p1=1e-4, p2=-3e-4,
                        width=640, height=480)  # fmt: skip
    assert read_camera(write_camera_toml(tmp_path / "c.toml", cam)) == cam


def test_a_joint_table_needs_one_column_per_joint(tmp_path: Path) -> None:
    from omniservo.calibration.files import HandEyeInputError, read_pose_table

    path = tmp_path / "joints.csv"
    path.write_text("image,q0,q1\na.png,0.1,0.2\n")
    with pytest.raises(
        HandEyeInputError, match=r"row 1: expected the header image and 7 joint columns, got 3"
    ):
        read_pose_table(path, joints=7)
    path.write_text("# recorded on the cell\nimage,q0,q1\n\na.png,0.1,0.2\n")
    table = read_pose_table(path, joints=2)
    assert (
        table.lines == (4,)
        and table.images == (tmp_path / "a.png",)
        and table.values.tolist() == [[0.1, 0.2]]
    )


def test_a_view_without_the_board_is_left_out_and_listed(tmp_path: Path) -> None:
    table, cam = write_inputs(tmp_path / "in", "paracatadioptric", "eye_in_hand")
    assert cv2.imwrite(str(tmp_path / "in" / "images" / "view_05.png"), np.full((480, 640), 90, np.uint8))
    result = runner.invoke(app, ["calibrate-hand-eye", str(table), "--camera", str(cam), "--board", BOARD,
                                 "--out", str(tmp_path / "out")])  # fmt: skip
    assert result.exit_code == 0, result.output
    with (tmp_path / "out" / "views.csv").open() as fh:
        views = list(csv.DictReader(fh))
    assert [v["view"] for v in views if v["used"] == "0"] == ["5"]
    assert "target not found" in views[5]["message"]
    notes = (tmp_path / "out" / "warnings.txt").read_text()
    assert "1 of 20 views without a target pose were left out (first: view_05.png" in notes
    assert "warning: 1 of 20 views" in result.stderr
    X = np.loadtxt(tmp_path / "out" / "eMc.txt")
    rot, tr = errors(X, dataset("paracatadioptric", "eye_in_hand").X_true)
    assert rot <= 0.1 and tr <= 1e-3
