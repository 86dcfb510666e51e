"""Rig calibration by robot motion (omniservo.calibration.rig_by_motion) on Comport's stereo
set-up (omniservo.calibration.comport_setup): each camera calibrated against the Panda's flange
from its own views, the rig written as a scenario's [camera] table and servoed."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from omniservo import load_scenario, simulate
from omniservo.calibration import comport_setup as setup
from omniservo.calibration.rig_by_motion import (
    CameraViews,
    RigCalibrationError,
    calibrate_rig,
    camera_errors,
    read_rig_toml,
    rig_toml,
    write_rig_toml,
)
from omniservo.calibration.rig_model import first_order_bound, pose_error_sensitivity
from omniservo.cameras.rig import CameraRig
from omniservo.robots.models import load_arm
from omniservo.scenarios.build import build_camera
from omniservo.scenarios.loader import read_raw


@pytest.fixture(scope="module")
def arm():  # type: ignore[no-untyped-def]
    return load_arm("panda")


def test_noise_free_views_recover_every_camera_to_1e_6(arm) -> None:  # type: ignore[no-untyped-def]
    views, true, data = setup.rig_views(0.0, 0, images=False, arm=arm)
    assert [v.bMe.shape[0] for v in views] == [setup.VIEWS, setup.VIEWS]
    # the two cameras never see one board: camera 0's board is outside camera 1's view
    for k, d in enumerate(data):
        other = setup.CEILING_TARGET if k == 0 else setup.TABLE_TARGET
        wMc = d.bMe @ true.rMc[k]
        corners_w = d.target.corners_o @ other[:3, :3].T + other[:3, 3]
        X = np.einsum("nji,nkj->nki", wMc[:, :3, :3], corners_w[None] - wMc[:, None, :3, 3])
        assert not true.cameras[k].visible(X).any()
    calibration = calibrate_rig(views)
    np.testing.assert_allclose(calibration.rig.rMc, true.rMc, atol=1e-6)
    pos, rot = camera_errors(calibration.rig, true.rMc)
    assert pos.max() < 1e-6 and rot.max() < 1e-6


@pytest.mark.parametrize("seed", [0, 1])
def test_rendered_views_with_half_a_pixel_of_noise_within_a_tenth_of_a_degree_and_a_millimetre(
    arm,
    seed: int,  # type: ignore[no-untyped-def]
) -> None:
    views, true, data = setup.rig_views(0.5, seed, images=True, arm=arm)
    assert all(len(d.images) == setup.VIEWS for d in data)  # rendered, then detected
    assert all(v.bMe.shape[0] >= setup.VIEWS - 1 for v in views)  # at most one view without a pose
    calibration = calibrate_rig(views)
    pos, rot = camera_errors(calibration.rig, true.rMc)
    assert pos.max() <= 1e-3, pos
    assert rot.max() <= 0.1, rot
    assert pos.min() > 0  # noise moved the estimate: the test sees a real estimate


def test_the_written_rig_reads_back_and_runs_in_the_built_in(arm, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    views, _, _ = setup.rig_views(0.5, 2, images=False, arm=arm)
    calibration = calibrate_rig(views)
    path = write_rig_toml(tmp_path / "rig.toml", calibration)
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# Rig calibrated by robot motion") and "camera 1 (looking up)" in text
    back = read_rig_toml(path)
    np.testing.assert_allclose(back.rMc, calibration.rig.rMc, atol=1e-15)
    for a, b in zip(back.cameras, calibration.rig.cameras, strict=True):
        np.testing.assert_array_equal(a.params, b.params)
    # the [camera] table pasted into the built-in scenario: a scenario file that loads and runs
    data, _ = read_raw(setup.SCENARIO)
    data["camera"] = tomllib.loads(text)["camera"]
    scenario_file = tmp_path / "scenario.toml"
    scenario_file.write_text(tomli_w.dumps(data), encoding="utf-8")
    scenario = load_scenario(scenario_file)
    result = simulate(scenario)
    assert result.stop_reason[0] == "converged" and result.final_translation_error_m[0] < 1e-6
    plain = simulate(setup.SCENARIO)
    assert result.iterations[0] == pytest.approx(plain.iterations[0], abs=5)


def test_the_final_pose_error_of_the_estimated_rig_is_within_its_first_order_bound(arm) -> None:  # type: ignore[no-untyped-def]
    S = pose_error_sensitivity(load_scenario(setup.SCENARIO))
    rows = [setup.trial(0.5, seed, images=True, arm=arm, sensitivity=S)[0] for seed in (0, 1)]
    for t in rows:
        assert t.stop_reason == "max_iterations"  # settled at L⁺e = 0 with e ≠ 0: no pose fits both
        assert 0 < t.final_translation_mm <= t.bound_translation_mm
        assert 0 < t.final_rotation_deg <= t.bound_rotation_deg
        assert t.final_translation_mm == pytest.approx(t.predicted_translation_mm, rel=1e-2)
        assert t.final_rotation_deg == pytest.approx(t.predicted_rotation_deg, rel=1e-2)
        # the stated bound of docs/rig-calibration.md at 0.5 px: 1 mm and 0.05°
        assert t.final_translation_mm < 1.0 and t.final_rotation_deg < 0.05


def test_the_sensitivity_is_the_average_of_the_two_cameras_demands() -> None:
    # Each camera alone would move the rig by its own error; the law splits the difference:
    # a camera displaced by δ along its x axis moves the final rig by about δ/2.
    S = pose_error_sensitivity(load_scenario(setup.SCENARIO))
    assert S.shape == (6, 12)
    assert S[0, 0] == pytest.approx(0.5, abs=0.03) and S[0, 6] == pytest.approx(-0.5, abs=0.03)
    t, r = first_order_bound(S, [1e-3, 0.0], [0.0, 0.0])
    assert t == pytest.approx(np.linalg.norm(S[:3, :3], 2) * 1e-3)
    assert r == pytest.approx(np.linalg.norm(S[3:, :3], 2) * 1e-3)
    with pytest.raises(ValueError, match="expected 2 values"):
        first_order_bound(S, [1e-3], [0.0])


def test_the_sweep_table_has_one_row_per_noise_level() -> None:
    trials = setup.sweep([0.0, 1.0], 2, images=False)
    table = setup.markdown_table(trials)
    lines = [line for line in table.splitlines() if line.startswith("| ")]
    assert len(lines) == 3 and lines[1].startswith("| 0 | 2 |") and lines[2].startswith("| 1 | 2 |")
    noisy = [t for t in trials if t.noise_px == 1.0]
    exact = [t for t in trials if t.noise_px == 0.0]
    assert max(max(t.position_error_mm) for t in exact) < 1e-6
    assert min(max(t.position_error_mm) for t in noisy) > 1e-3
    assert "first-order prediction" in table


def test_a_camera_whose_motions_cannot_give_a_pose_is_named(arm) -> None:  # type: ignore[no-untyped-def]
    views, _, _ = setup.rig_views(0.0, 0, images=False, arm=arm)
    bad = views[1]
    # the same flange orientation in every view: pure translations
    bMe = bad.bMe.copy()
    bMe[:, :3, :3] = bMe[0, :3, :3]
    with pytest.raises(RigCalibrationError, match=r"camera 1 \(looking up\)"):
        calibrate_rig([views[0], CameraViews(bad.camera, bMe, bad.cMo, name=bad.name)])
    with pytest.raises(RigCalibrationError, match="at least one camera"):
        calibrate_rig([])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[camera]\nmodel = 'perspective'\n", 'model = "rig"'),
        ("[camera\n", "not valid TOML"),
        (
            "[camera]\nmodel = 'rig'\n[[camera.cameras]]\nmodel = 'unified'\nfx = 1.0\nfy = 1.0\n"
            "cx = 0.0\ncy = 0.0\nxi = 0.0\nt = [0.0, 0.0]\n",
            r"camera\.cameras\.0\.t: ",
        ),
    ],
)
def test_a_bad_rig_file_is_refused_naming_the_file_and_the_key(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(RigCalibrationError, match=match) as info:
        read_rig_toml(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_rig_toml_writes_every_camera_at_full_precision() -> None:
    rig = CameraRig.from_poses(
        build_camera(load_scenario(setup.SCENARIO).camera).cameras,
        [[0.1, 0.2, 0.3, 0.1, -0.2, 0.3], [1 / 3, 0.0, -0.1, 0.0, np.pi - 1e-3, 0.0]],
    )
    table = tomllib.loads(rig_toml(rig, ["a comment"]))["camera"]
    assert table["model"] == "rig" and len(table["cameras"]) == 2
    assert table["cameras"][1]["t"][0] == 1 / 3
    assert table["cameras"][1]["model"] == "unified" and table["cameras"][1]["xi"] == 0.0


def test_the_table_goes_between_the_markers_of_the_page() -> None:
    page = f"# T\n\nbefore\n{setup.BEGIN}\nold table\n{setup.END}\nafter\n"
    new = setup.replace_table(page, "| a |\n")
    assert new == f"# T\n\nbefore\n{setup.BEGIN}\n| a |\n{setup.END}\nafter\n"
    assert setup.replace_table(new, "| a |\n") == new  # rerunning the script changes nothing else
    with pytest.raises(ValueError, match="no <!-- comport_setup"):
        setup.replace_table("# no markers\n", "| a |\n")


def test_the_documentation_page_holds_the_sweep_of_every_noise_level() -> None:
    page = (Path(__file__).resolve().parents[2] / "docs" / "rig-calibration.md").read_text(encoding="utf-8")
    block = page[page.index(setup.BEGIN) : page.index(setup.END)]
    rows = [line for line in block.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [row.split(" | ")[0].strip("| ") for row in rows] == [f"{s:g}" for s in setup.NOISES]
    assert all(row.split(" | ")[1] == str(setup.SEEDS) for row in rows)
