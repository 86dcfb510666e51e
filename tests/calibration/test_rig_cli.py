"""``omniservo calibrate-rig`` end to end on files written in a temporary folder: rendered
images of each camera's board, the pose tables, the camera files; the rig file it writes runs
in the built-in scenario."""

from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from omniservo import load_scenario, simulate
from omniservo.calibration import comport_setup as setup
from omniservo.calibration.files import matrix_quaternions
from omniservo.calibration.rig_by_motion import camera_errors, read_rig_toml
from omniservo.cli import app
from omniservo.imaging.camera_file import write_camera_toml
from omniservo.robots.models import load_arm
from omniservo.scenarios.loader import read_raw

BOARD = "checkerboard:5x8:0.025"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Per camera a folder with its images, poses.csv and camera.toml; and the true rig."""
    root = tmp_path_factory.mktemp("rig")
    _, true, data = setup.rig_views(0.0, 5, images=True, arm=load_arm("panda"))
    for k, d in enumerate(data):
        folder = root / f"cam{k}"
        folder.mkdir()
        rows = [["image", "x", "y", "z", "qx", "qy", "qz", "qw"]]
        for i, (image, pose) in enumerate(zip(d.images, matrix_quaternions(d.bMe), strict=True)):
            cv2.imwrite(str(folder / f"view{i:02d}.png"), image)
            rows.append([f"view{i:02d}.png", *(f"{v:.17g}" for v in pose)])
        with (folder / "poses.csv").open("w", newline="") as fh:
            csv.writer(fh).writerows(rows)
        write_camera_toml(folder / "camera.toml", d.camera)
    return root, true


def _args(root: Path, out: Path) -> list[str]:
    return [
        "calibrate-rig", str(root / "cam0" / "poses.csv"), str(root / "cam1" / "poses.csv"),
        "--camera", str(root / "cam0" / "camera.toml"), "--camera", str(root / "cam1" / "camera.toml"),
        "--board", BOARD, "--out", str(out),
    ]  # fmt: skip


def test_calibrate_rig_writes_a_rig_that_runs_in_the_scenario(recorded, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    root, true = recorded
    out = tmp_path / "out"
    res = CliRunner().invoke(app, _args(root, out))
    assert res.exit_code == 0, res.output
    assert "camera 1: eMc t = [" in res.output
    rig = read_rig_toml(out / "rig.toml")
    pos, rot = camera_errors(rig, true.rMc)
    assert pos.max() < 1e-3 and rot.max() < 0.1  # detected corners, no added noise
    with (out / "cameras.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["camera"] for r in rows] == ["0", "1"]
    assert all(int(r["views_used"]) == setup.VIEWS and float(r["rms_px"]) < 0.2 for r in rows)
    pose = np.array([[float(r[c]) for c in ("tx", "ty", "tz")] for r in rows])
    np.testing.assert_allclose(pose, rig.rMc[:, :3, 3], atol=1e-12)
    for k in range(2):
        assert (out / f"camera-{k}" / "hand_eye.toml").is_file()
        assert (out / f"camera-{k}" / "views.csv").is_file()
    data, _ = read_raw(setup.SCENARIO)
    data["camera"] = tomllib.loads((out / "rig.toml").read_text(encoding="utf-8"))["camera"]
    (tmp_path / "scenario.toml").write_text(tomli_w.dumps(data), encoding="utf-8")
    result = simulate(load_scenario(tmp_path / "scenario.toml"))
    assert result.converged[0]


def test_calibrate_rig_refuses_mismatched_inputs_in_one_line(recorded, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    root, _ = recorded
    args = _args(root, tmp_path / "out")
    i = args.index("--camera")
    one_camera = args[:i] + args[i + 2 :]
    res = CliRunner().invoke(app, one_camera)
    assert res.exit_code == 2
    assert "--camera: expected one camera file per pose table (2), got 1" in res.output
    res = CliRunner().invoke(app, [*args, "--board", BOARD, "--board", BOARD])
    assert res.exit_code == 2 and "--board: expected one board for every camera" in res.output
    bad = tmp_path / "bad.csv"
    bad.write_text("image,x,y,z,qx,qy,qz,qw\nview00.png,0,0,0,0,0,0,oops\n", encoding="utf-8")
    args[2] = str(bad)
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2
    assert f"{bad}: row 2, column qw" in " ".join(res.output.split())
    assert not (tmp_path / "out" / "rig.toml").exists()
