"""Servoing a rig through a model of it (omniservo.calibration.rig_model): the true rig forms the
images, the law reads them through the model."""

from __future__ import annotations

import numpy as np
import pytest

from omniservo import load_scenario, simulate
from omniservo.calibration.rig_model import (
    ModelledRig,
    RigModelError,
    first_order_pose_error,
    pose_error,
    simulate_with_model,
)
from omniservo.cameras.rig import CameraRig
from omniservo.geometry import compose, inverse, matrix_to_pose, pose_to_matrix
from omniservo.noise import Noise
from omniservo.scenarios.build import build_camera, desired_matrix, target_points

STEREO = "comport-nonoverlapping-stereo"


def _true_rig(scenario) -> CameraRig:  # type: ignore[no-untyped-def]
    rig = build_camera(scenario.camera)
    assert isinstance(rig, CameraRig)
    return rig


@pytest.mark.parametrize("scheme", ["plucker", "ibvs-points"])
def test_the_true_rig_as_model_is_the_plain_run(scheme: str) -> None:
    scenario = load_scenario(STEREO, [f"scheme={scheme!r}".replace("'", '"')])
    plain = simulate(scenario)
    through = simulate_with_model(scenario, _true_rig(scenario))
    assert through.stop_reason[0] == plain.stop_reason[0] == "converged"
    assert through.iterations[0] == plain.iterations[0]
    np.testing.assert_allclose(through.poses, plain.poses, atol=1e-10)


def test_a_model_moved_rigidly_as_a_whole_stops_at_the_desired_pose_times_that_motion() -> None:
    # Every camera of the model displaced by the same D in the rig frame (model rMc = D · rMc):
    # the true cameras match the model's desired ones exactly where wMr = wMr* · D, so the
    # run converges there (a hand-worked truth, not a linearisation).
    scenario = load_scenario(STEREO)
    true = _true_rig(scenario)
    D = pose_to_matrix([0.004, -0.003, 0.002, 0.002, -0.003, 0.004])
    model = CameraRig(true.cameras, compose(D[None], true.rMc))
    result = simulate_with_model(scenario, model)
    assert result.stop_reason[0] == "converged"
    final = pose_to_matrix(result.final_pose[0])
    np.testing.assert_allclose(final, desired_matrix(scenario) @ D, atol=1e-8)


def test_the_final_pose_error_is_the_first_order_prediction() -> None:
    scenario = load_scenario(STEREO)
    true = _true_rig(scenario)
    rng = np.random.default_rng(3)
    delta = np.concatenate([rng.normal(0, 1e-3, (2, 3)), rng.normal(0, np.radians(0.05), (2, 3))], axis=1)
    model = CameraRig(true.cameras, true.rMc @ pose_to_matrix(delta))
    result = simulate_with_model(scenario, model)
    # the two cameras disagree: no pose matches every line, the law settles at L⁺e = 0
    assert result.stop_reason[0] == "max_iterations"
    predicted = first_order_pose_error(scenario, model)
    wMsd = desired_matrix(scenario)
    got = np.asarray(matrix_to_pose(inverse(wMsd) @ pose_to_matrix(result.final_pose[0])))
    assert np.linalg.norm(got[:3]) > 5e-4  # a real error, not a converged run
    np.testing.assert_allclose(got, predicted, atol=0.01 * np.abs(predicted).max())
    t_m, r_deg = pose_error(wMsd, pose_to_matrix(result.final_pose[0]))
    assert t_m == pytest.approx(result.final_translation_error_m[0], rel=1e-9)
    assert r_deg == pytest.approx(result.final_rotation_error_deg[0], rel=1e-6)


def test_the_model_reads_the_true_pixels_with_its_own_extrinsics() -> None:
    scenario = load_scenario(STEREO)
    true = _true_rig(scenario)
    model = CameraRig(
        true.cameras, true.rMc @ pose_to_matrix([[0.01, 0, 0, 0, 0.1, 0], [0, 0.02, 0, 0.1, 0, 0]])
    )
    sensor = ModelledRig(true, model)
    P = target_points(scenario.target)
    wMr = pose_to_matrix([0.02, -0.01, 0.03, 0.05, 0.02, 0.1])[None]
    features = sensor.features(desired_matrix(scenario), P)
    obs = sensor.observe(wMr, P, features)
    ref = true.observe(wMr, P, features)
    np.testing.assert_array_equal(obs.pixels, ref.pixels)
    cam = features.camera_index
    # each line: the true ray carried by the model's rotation, through the model's centre
    q = np.einsum("fij,fj->fi", model.rMc[cam, :3, :3], ref.rays[0])
    np.testing.assert_allclose(obs.directions[0], q, atol=1e-12)
    np.testing.assert_allclose(obs.centres, model.rMc[cam, :3, 3], atol=1e-15)
    np.testing.assert_allclose(obs.moments[0], np.cross(q, model.rMc[cam, :3, 3]), atol=1e-12)


def test_line_noise_and_another_camera_count_are_refused() -> None:
    scenario = load_scenario(STEREO)
    true = _true_rig(scenario)
    with pytest.raises(RigModelError, match="expected 2 cameras"):
        ModelledRig(true, CameraRig(true.cameras[:1], true.rMc[:1]))
    sensor = ModelledRig(true, true)
    P = target_points(scenario.target)
    features = sensor.features(desired_matrix(scenario), P)
    with pytest.raises(RigModelError, match="noise_px"):
        sensor.observe(desired_matrix(scenario)[None], P, features, Noise(direction=0.01), np.array([0]))
    with pytest.raises(RigModelError, match="model = 'rig'"):
        simulate_with_model(load_scenario("ibvs-perspective"), true)


def test_a_smooth_start_applies_through_the_model_as_in_a_plain_run() -> None:
    scenario = load_scenario(STEREO, ["control.smooth_start=2.0"])
    plain = simulate(scenario)
    through = simulate_with_model(scenario, _true_rig(scenario))
    assert np.abs(plain.twists[0, 0]).max() < 1e-12  # the command starts from zero
    np.testing.assert_allclose(through.poses, plain.poses, atol=1e-10)
