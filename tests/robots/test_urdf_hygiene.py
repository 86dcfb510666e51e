"""URDF files that cannot drive a run: one line naming the key and the problem, and nothing
else on the process's stdout or stderr (urdfdom prints its parse errors to the descriptors
themselves), and limits beyond the stated ranges refused before they overflow."""

from __future__ import annotations

from pathlib import Path

import pytest
import tomli_w
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.errors import OmniservoError
from omniservo.robots.models import load_urdf
from omniservo.scenarios.loader import read_raw

pytest.importorskip("pinocchio")

NO_LIMITS = (
    '<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
    '<parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint></robot>'
)


def _arm(lower: str, upper: str, velocity: str) -> str:
    return (
        '<robot name="x"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
        '<parent link="a"/><child link="b"/><axis xyz="0 0 1"/>'
        f'<limit lower="{lower}" upper="{upper}" velocity="{velocity}" effort="1"/></joint></robot>'
    )


def test_malformed_urdf_is_one_line_and_nothing_else(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(NO_LIMITS)
    data, _ = read_raw("robot-panda-joint-limits")
    del data["robot"]["model"]
    data["robot"].update(urdf=str(urdf), end_effector="b")
    scenario = tmp_path / "s.toml"
    scenario.write_text(tomli_w.dumps(data), encoding="utf-8")
    capfd.readouterr()
    r = CliRunner().invoke(app, ["run", str(scenario), "--out", str(tmp_path / "o"), "-q"])
    native = capfd.readouterr()
    assert r.exit_code == 2, r.output
    line = " ".join(r.output.split())
    assert line.startswith(f"error: {scenario}: robot.urdf: cannot read the URDF {urdf}: "), line
    assert line.endswith("Joint [j] is of type REVOLUTE but it does not specify limits"), line
    assert native.out == "" and native.err == "", (native.out, native.err)


@pytest.mark.parametrize(
    ("limits", "expected"),
    [
        (("-1e308", "1e308", "2"), r"joint 'j' a position limit beyond ±1e\+06 \(rad or m\)"),
        (("-1", "1e7", "2"), r"joint 'j' a position limit beyond ±1e\+06 \(rad or m\)"),
        (("-1", "1", "1e308"), r"joint 'j' a velocity limit beyond ±1e\+06 \(rad or m per s\)"),
    ],
)
def test_urdf_limits_beyond_the_stated_ranges_are_refused(
    limits: tuple[str, str, str], expected: str, tmp_path: Path
) -> None:
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(_arm(*limits))
    with pytest.raises(OmniservoError, match=rf"^robot\.urdf: the URDF arm\.urdf gives {expected}$"):
        load_urdf(urdf, "b")


def test_urdf_limits_within_the_ranges_load(tmp_path: Path) -> None:
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(_arm("-1e6", "1e6", "1e6"))
    arm = load_urdf(urdf, "b")
    assert (arm.lower[0], arm.upper[0], arm.velocity[0]) == (-1e6, 1e6, 1e6)
