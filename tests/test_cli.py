"""The command line: outputs of a run, exit codes, list and show."""

import csv
import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.outputs import TRAJECTORY_COLUMNS

runner = CliRunner()


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_run_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = runner.invoke(app, ["run", "ibvs-sphere-parabolic", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "converged" in r.stdout
    for name in (
        "trajectory.csv",
        "result.json",
        "image.png",
        "error.png",
        "twist.png",
        "pose_error.png",
        "path3d.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob(".*")), "temporary files left behind"
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert tuple(header[: len(TRAJECTORY_COLUMNS)]) == TRAJECTORY_COLUMNS
    data = json.loads((out / "result.json").read_text())
    for key in (
        "converged",
        "stop_reason",
        "iterations",
        "final_translation_error_m",
        "final_rotation_error_deg",
        "scheme",
        "settings",
    ):
        assert key in data
    rows = _rows(out / "trajectory.csv")
    assert len(rows) == data["iterations"]
    assert [int(r["k"]) for r in rows] == list(range(len(rows)))
    np.testing.assert_allclose(float(rows[1]["time"]), 0.04)
    assert float(rows[-1]["error_norm"]) < 1e-6 < float(rows[-2]["error_norm"])
    assert data["final_translation_error_m"] < 1e-4


def test_early_stop_still_writes_outputs(tmp_path: Path) -> None:
    """Noise pushes a point out of a tight image at iteration 250: features_lost, rows kept."""
    out = tmp_path / "lost"
    r = runner.invoke(
        app,
        [
            "run",
            "ibvs-perspective",
            "--set",
            "camera.height=348",
            "--set",
            "simulation.noise_px=1.0",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 3
    data = json.loads((out / "result.json").read_text())
    assert data["stop_reason"] == "features_lost" and data["converged"] is False
    assert "left the camera's view" in data["message"]
    rows = _rows(out / "trajectory.csv")
    assert len(rows) == data["iterations"] > 100
    assert (out / "image.png").exists()


def test_degenerate_run_writes_outputs(tmp_path: Path) -> None:
    out = tmp_path / "deg"
    r = runner.invoke(
        app,
        [
            "run",
            "ibvs-perspective",
            "--no-plots",
            "--out",
            str(out),
            "--set",
            "target.points=[[-0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]",
        ],
    )
    assert r.exit_code == 3
    data = json.loads((out / "result.json").read_text())
    assert data["stop_reason"] == "degenerate" and data["iterations"] == 0
    assert (out / "trajectory.csv").read_text().startswith("k,time,")


def test_list_and_show() -> None:
    r = runner.invoke(app, ["list"])
    assert r.exit_code == 0 and "ibvs-perspective" in r.stdout and "ibvs-sphere-parabolic" in r.stdout
    r = runner.invoke(app, ["show", "ibvs-perspective", "--set", "control.gain=0.25"])
    assert r.exit_code == 0 and "gain = 0.25" in r.stdout


def test_desired_pose_must_see_the_target(tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["run", "ibvs-perspective", "--set", "desired.t=[0.0, 0.0, 0.5]", "--out", str(tmp_path / "x")]
    )
    assert r.exit_code == 2 and "desired pose" in r.stderr and "not visible" in r.stderr


def test_compare_writes_a_table_and_a_figure(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    r = runner.invoke(
        app,
        [
            "compare",
            "tahri-rotation",
            "tahri-rotation-points",
            "--set",
            "simulation.noise_px=0",
            "--set",
            "simulation.iterations=60",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    rows = _rows(out / "compare.csv")
    assert [row["scenario"] for row in rows] == ["tahri-rotation", "tahri-rotation-points"]
    inv, pts = rows
    assert float(inv["v0_norm"]) < 1e-12 < 1e-2 < float(pts["v0_norm"])
    assert (out / "compare.png").stat().st_size > 0


def test_compare_variants_and_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "var"
    r = runner.invoke(
        app,
        [
            "compare",
            "tahri-translation-12",
            "--set",
            "simulation.iterations=3",
            "--variant",
            'invariants.translation_feature="d"',
            "--variant",
            'invariants.translation_feature="inv_d",control.gain=0.2',
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    rows = _rows(out / "compare.csv")
    assert len(rows) == 2 and "inv_d" in rows[1]["label"]
    r = runner.invoke(
        app,
        [
            "compare",
            "tahri-translation-12",
            "--variant",
            "invariants.translation_feature=nope",
            "--out",
            str(tmp_path / "bad"),
        ],
    )
    assert r.exit_code == 2 and "invariants.translation_feature" in r.stderr
