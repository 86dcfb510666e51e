"""The scripts of ``examples/`` run (small sizes, outputs in a temporary folder) and do what
they say."""

import runpy
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import omniservo
from omniservo import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _main(name: str) -> Any:
    return runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name="example")["main"]


def test_every_example_is_tested() -> None:
    tested = {"custom_scenario", "batch_study", "servo_recorded_pixels", "calibration_to_servoing", "rig"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_custom_scenario(tmp_path: Path) -> None:
    result = _main("custom_scenario")(tmp_path, small=True)
    assert result.converged[0] and result.final_translation_error_m[0] < 1e-5
    again = load_scenario(tmp_path / "scenario.toml")  # the written file reads back
    assert again.camera.xi == 1.5


def test_batch_study(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    outcomes = _main("batch_study")(tmp_path, small=True)
    assert len(outcomes) == 40 and outcomes.converged.mean() > 0.5
    # every start sees the target: no trial stops at its first iteration for lack of features
    assert (outcomes.lost_iteration != 0).all() and (outcomes.iterations > 0).all()
    printed = capsys.readouterr().out
    assert f"{outcomes.converged.mean():.1%} of 40 trials converged" in printed
    assert "random starts did not and were left out" in printed
    assert (outcomes.final_translation_error_m[outcomes.converged] < 1e-4).all()
    assert set(outcomes.stop_reason[~outcomes.converged]) <= {"features_lost", "max_iterations"}
    assert (tmp_path / "batch.png").stat().st_size > 0


def test_servo_on_recorded_pixels(tmp_path: Path) -> None:
    twists = _main("servo_recorded_pixels")(tmp_path, small=True)
    assert twists.shape == (60, 6)
    # on the run's own pixels the step API commands the run's twists (exactly without the noise)
    sc = load_scenario("ibvs-perspective", ["simulation.iterations=60", 'control.depth="desired"'])
    run = omniservo.simulate(sc)
    np.testing.assert_allclose(twists, run.twists[0], atol=0.05)
    assert np.loadtxt(tmp_path / "twists.csv", delimiter=",", skiprows=1).shape == (60, 6)
    exact = _main("servo_recorded_pixels")(tmp_path / "exact", small=True, noise_px=0.0)
    np.testing.assert_allclose(exact, run.twists[0], rtol=0, atol=1e-9)


def test_calibration_to_servoing(tmp_path: Path) -> None:
    pytest.importorskip("cv2")
    result = _main("calibration_to_servoing")(tmp_path, small=True)
    camera = tomllib.loads((tmp_path / "camera.toml").read_text(encoding="utf-8"))["camera"]
    assert camera["model"] == "unified" and abs(camera["xi"] - 0.9) < 0.1
    assert result.converged[0]


def test_rig(tmp_path: Path) -> None:
    results = _main("rig")(tmp_path, small=True)
    assert set(results) == {"plucker", "ibvs-points"}
    for r in results.values():
        assert r.error_norm[0, int(r.iterations[0]) - 1] < 1e-2 * r.error_norm[0, 0]
    assert (tmp_path / "rig.png").stat().st_size > 0
