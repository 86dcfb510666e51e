"""Robot runs that stop at iteration 0 (no recorded row of joints): the figures are still
written, the stick figure is the robot at its initial joints, and the exit is 3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.scenarios.loader import read_raw

pytest.importorskip("pinocchio")

ROBOT_BUILTINS = [
    "robot-panda-fisheye-homography",
    "robot-panda-joint-limits",
    "robot-panda-rig-plucker",
    "robot-unicycle-omni",
    "robot-ur5-eye-to-hand-parabolic",
]


def _coincident(name: str) -> str:
    """A ``--set`` putting every target point of ``name`` on its first one (a degenerate task)."""
    raw, _ = read_raw(name)
    points = raw["target"]["points"]
    return "target.points=" + json.dumps([points[0]] * len(points))


@pytest.mark.parametrize("name", ROBOT_BUILTINS)
def test_stop_at_iteration_zero_writes_the_figures(name: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", name, "--out", str(out), "-q", "--set", _coincident(name)])
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    summary = json.loads((out / "result.json").read_text())
    assert summary["iterations"] == 0, summary
    assert r.exit_code == 3, r.output
    for figure in ("path3d.png", "error.png", "twist.png"):
        assert (out / figure).is_file(), figure


def test_stick_figure_of_a_trial_stopped_at_start_is_the_initial_robot() -> None:
    from omniservo.robots.outputs import stick_figures
    from omniservo.runner import simulate
    from omniservo.scenarios.loader import load_scenario

    name = "robot-panda-joint-limits"
    r = simulate(load_scenario(name, [_coincident(name)]))
    assert int(r.iterations[0]) == 0 and r.stop_reason[0] == "degenerate"
    plant = r.plant
    q0 = np.radians(np.asarray(read_raw(name)[0]["robot"]["q0_deg"], dtype=float))
    expected = plant.robot.link_points(q0[None])[0] @ plant.wMb[:3, :3].T + plant.wMb[:3, 3]
    start, end = stick_figures(r)
    np.testing.assert_allclose(start, expected, atol=1e-12)
    np.testing.assert_allclose(end, expected, atol=1e-12)
