"""[control] smooth_start: the first command is zero and every later one is the law's minus
e^(−μt) times the first (ViSP's computeControlLaw(t)), on the free-flying camera and in a
robot's joint space."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omniservo.geometry import pose_to_matrix
from omniservo.runner import simulate
from omniservo.scenarios.build import build_camera, build_scheme, desired_matrix, target_points
from omniservo.scenarios.loader import load_scenario

MU = 4.0


def _law_twist(sc, pose):
    """The unsmoothed scheme's twist at a recorded pose vector (an independent evaluation)."""
    camera = build_camera(sc.camera)
    scheme = build_scheme(sc, camera)
    points = target_points(sc.target)
    wMcd = desired_matrix(sc)
    features = camera.features(wMcd, points)
    ref = scheme.reference(camera.observe(wMcd[None], points, features))
    return scheme.step(camera.observe(pose_to_matrix(pose)[None], points, features), ref).twist[0]


@pytest.mark.parametrize(
    "name",
    ["ibvs-perspective", "benhimane-parabolic", "tahri-fisheye-general", "comport-nonoverlapping-stereo"],
)
def test_free_flyer_command_starts_from_zero(name: str) -> None:
    noise_free = ["simulation.noise_px=0.0", "simulation.stop_error=1e-7"] if name.startswith("tahri") else []
    sc = load_scenario(name, [f"control.smooth_start={MU}", *noise_free])
    r = simulate(sc)
    assert r.stop_reason[0] == "converged", r.messages[0]
    np.testing.assert_allclose(r.twists[0, 0], 0.0, atol=1e-15)
    v0 = _law_twist(sc, r.poses[0, 0])
    for k in (1, 5, 20):
        expected = _law_twist(sc, r.poses[0, k]) - math.exp(-MU * k * sc.simulation.dt) * v0
        np.testing.assert_allclose(r.twists[0, k], expected, atol=1e-12)


def test_batch_rows_keep_their_own_first_twist() -> None:
    sc = load_scenario("ibvs-perspective", [f"control.smooth_start={MU}", "simulation.iterations=40"])
    base = simulate(sc).poses[0, 0]
    starts = np.stack([base, base + [0.05, 0, 0, 0, 0, 0.1], base + [0, -0.04, 0.02, 0.05, 0, 0]])
    batch = simulate(sc, starts)
    for b in range(3):
        alone = simulate(sc, starts[b : b + 1])
        n = int(alone.iterations[0])
        np.testing.assert_allclose(batch.twists[b, :n], alone.twists[0, :n], atol=1e-12)


def test_robot_joint_velocities_start_from_zero() -> None:
    pytest.importorskip("pinocchio")
    sc = load_scenario("robot-panda-fisheye-homography", [f"control.smooth_start={MU}"])
    r = simulate(sc)
    assert r.stop_reason[0] == "converged", r.messages[0]
    np.testing.assert_allclose(r.joint_velocities[0, 0], 0.0, atol=1e-15)
    plain = simulate(load_scenario("robot-panda-fisheye-homography", ["simulation.iterations=2"]))
    assert np.abs(plain.joint_velocities[0, 0]).max() > 1e-2  # the law alone does not start at zero


def test_noise_stream_ids_do_not_size_the_smoothing_state() -> None:
    sc = load_scenario("ibvs-perspective", [f"control.smooth_start={MU}", "simulation.iterations=5"])
    far = simulate(sc, trial_ids=[2**62])
    near = simulate(sc)
    np.testing.assert_array_equal(far.twists, near.twists)  # no noise: the stream does not matter
