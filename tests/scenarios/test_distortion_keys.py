"""The ``k1, k2, p1, p2`` keys of a ``[camera]`` table: built into the camera, validated."""

from pathlib import Path

import numpy as np
import pytest

from omniservo import ScenarioError, load_scenario
from omniservo.cameras.unified import UnifiedCamera
from omniservo.scenarios.build import build_camera

SCENARIO = """
name = "distorted"
scheme = "ibvs-sphere"
[camera]
model = "{model}"
fx = 410.0
fy = 405.0
cx = 321.0
cy = 239.0
skew = 0.5
{xi}
width = 640
height = 480
{distortion}
[target]
points = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]
[desired]
t = [0.0, 0.0, -0.75]
[initial]
t = [0.02, 0.01, -0.8]
"""

DISTORTION = "k1 = -0.21\nk2 = 0.04\np1 = 0.0012\np2 = -0.0007"


def _write(tmp_path: Path, model: str, distortion: str) -> Path:
    xi = "xi = 0.95" if model == "unified" else ""
    path = tmp_path / f"{model}.toml"
    path.write_text(SCENARIO.format(model=model, xi=xi, distortion=distortion), encoding="utf-8")
    return path


@pytest.mark.parametrize(("model", "xi"), [("unified", 0.95), ("perspective", 0.0)])
def test_distortion_keys_build_the_camera(tmp_path: Path, model: str, xi: float) -> None:
    cam = build_camera(load_scenario(_write(tmp_path, model, DISTORTION)).camera)
    expected = UnifiedCamera(
        410.0,
        405.0,
        321.0,
        239.0,
        xi=xi,
        skew=0.5,
        width=640,
        height=480,
        k1=-0.21,
        k2=0.04,
        p1=0.0012,
        p2=-0.0007,
    )
    assert cam == expected
    assert cam.distortion == (-0.21, 0.04, 0.0012, -0.0007)
    X = np.array([[0.3, -0.2, 1.0]])
    np.testing.assert_array_equal(cam.project(X), expected.project(X))


def test_distortion_keys_default_to_zero(tmp_path: Path) -> None:
    cam = build_camera(load_scenario(_write(tmp_path, "unified", "")).camera)
    assert cam.distortion == (0.0, 0.0, 0.0, 0.0) and not cam.has_distortion


def test_integer_coefficients_are_numbers(tmp_path: Path) -> None:
    cam = build_camera(load_scenario(_write(tmp_path, "unified", "k1 = 0\nk2 = 1")).camera)
    assert cam.distortion == (0.0, 1.0, 0.0, 0.0)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", '"0.1"'])
def test_non_finite_or_non_numeric_k1_is_rejected_naming_the_key(tmp_path: Path, value: str) -> None:
    path = _write(tmp_path, "unified", f"k1 = {value}")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "camera.k1" in message and str(path) in message
    assert len(message.splitlines()) == 1


def test_distortion_override_from_the_command_line_keys(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, "unified", ""), ["camera.p2=0.003"])
    assert build_camera(sc.camera).p2 == 0.003
    with pytest.raises(ScenarioError, match=r"camera\.p1"):
        load_scenario(_write(tmp_path, "unified", ""), ["camera.p1=nan"])
