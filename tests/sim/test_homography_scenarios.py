"""Homography-based servoing end to end: the paper's scenarios, other cameras and planes,
noise, a random sweep in one batch, and degenerate input."""

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from omniservo import load_scenario, simulate
from omniservo.estimation.homography import estimate_homography
from omniservo.features.homography import linearised_eigenvalues, task_function
from omniservo.geometry import inverse, pose_to_matrix
from omniservo.scenarios import Scenario
from omniservo.scenarios.build import build_camera, desired_matrix, initial_matrix
from omniservo.scenarios.loader import read_raw, validate


def variant(base: str, mutate: Callable[[dict[str, Any]], None]) -> Scenario:
    """A built-in scenario with its raw tables edited, then validated like a file."""
    data, label = read_raw(base)
    mutate(data)
    return validate(data, label)


@pytest.mark.parametrize("name", ["benhimane-parabolic", "benhimane-hyperbolic"])
def test_paper_scenarios_converge(name: str) -> None:
    r = simulate(name)
    assert r.converged[0], r.messages[0]
    assert r.final_translation_error_m[0] < 1e-4  # 0.1 mm
    assert r.final_rotation_error_deg[0] < 1e-2
    # Near the goal ė = −L₀ e (Theorem 2): ‖e‖ decays as the slowest mode of L₀, by
    # (1 − μ_min dt) per period, with ρ* the control point's distance to the plane y = −1.
    sc = load_scenario(name)
    ref = build_camera(sc.camera).observe(desired_matrix(sc)[None], np.asarray(sc.target.points))
    Xs = ref.rays[0].mean(axis=0)
    Xs /= np.linalg.norm(Xs)
    rho_star = 1.0 / (np.array([0.0, -1.0, 0.0]) @ Xs)
    mu_min = linearised_eigenvalues(rho_star, 1.0, 1.0)[0]
    en = r.error_norm[0, : r.iterations[0]]
    slope = np.polyfit(np.arange(60), np.log(en[-60:]), 1)[0]
    assert slope == pytest.approx(np.log(1 - mu_min * sc.simulation.dt), rel=0.02)


def test_noisy_scenario_with_swapped_matches_converges_to_a_floor() -> None:
    """0.5 px noise and two swapped matches (2 outliers in 7): RANSAC keeps the run on the
    plane's homography; without it the outliers spoil H and the run does not get there."""
    r = simulate("benhimane-parabolic-noisy")
    assert r.stop_reason[0] == "max_iterations"
    assert r.final_translation_error_m[0] < 5e-3
    assert r.final_rotation_error_deg[0] < 0.2
    plain = simulate(load_scenario("benhimane-parabolic-noisy", ["homography.ransac=false"]))
    assert plain.final_translation_error_m[0] > 0.05


def test_estimated_H_gives_the_true_task_function() -> None:
    """On noise-free points e from the estimated H equals e from R + t n*ᵀ."""
    sc = load_scenario("benhimane-hyperbolic")
    cam = build_camera(sc.camera)
    P = np.asarray(sc.target.points)
    wMcd, wMc = desired_matrix(sc), initial_matrix(sc)
    ref, cur = cam.observe(wMcd[None], P), cam.observe(wMc[None], P)
    est = estimate_homography(cur.rays, ref.rays[0])
    cMcd = inverse(wMc) @ wMcd
    n_star = np.array([0.0, -1.0, 0.0])  # the wall y = -1 m of the desired frame
    H_true = cMcd[:3, :3] + np.outer(cMcd[:3, 3], n_star)
    Xs = ref.rays[0].mean(axis=0)
    Xs /= np.linalg.norm(Xs)
    np.testing.assert_allclose(task_function(est.H[0], Xs), task_function(H_true, Xs), atol=1e-9)


def _elliptic(d: dict[str, Any]) -> None:
    d["camera"] = dict(
        model="mirror", mirror="elliptic", p=0.02, d=0.2, f=1000.0, cx=400.0, cy=400.0, width=800, height=800
    )


def _fisheye(d: dict[str, Any]) -> None:
    d["camera"] = dict(model="unified", xi=1.5, fx=600.0, fy=600.0, cx=400.0, cy=400.0, width=800, height=800)


def _tilted_plane(d: dict[str, Any]) -> None:
    # the plane z = 1.1 + 0.75 x + 1.0 y (tilted by ~51° from the desired optical axis)
    pts = [[-0.4, -0.3], [0.4, -0.3], [0.4, 0.3], [-0.4, 0.3], [0.1, 0.05]]
    d["target"]["points"] = [[x, y, 1.1 + 0.75 * x + 1.0 * y] for x, y in pts]


def _large_rotation(d: dict[str, Any]) -> None:
    d["initial"]["thetau"] = [0.2, -0.4, 1.2]  # 74°


def _unequal_gains(d: dict[str, Any]) -> None:
    # slowest mode of L₀ ≈ 0.18/s here (instead of 0.31/s): stop earlier
    d["homography"].update(lambda_v=0.5, lambda_w=2.0)
    d["simulation"].update(stop_error=1e-6, iterations=3000)


def _noise(d: dict[str, Any]) -> None:
    d["simulation"].update(noise_px=0.3, stop_error=0.0, iterations=1200)


VARIANTS = {
    f.__name__.strip("_"): f
    for f in (_elliptic, _fisheye, _tilted_plane, _large_rotation, _unequal_gains, _noise)
}


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_other_cameras_planes_rotations_and_noise_converge(name: str) -> None:
    r = simulate(variant("benhimane-parabolic", VARIANTS[name]))
    if name == "noise":  # a noise floor instead of convergence
        assert r.stop_reason[0] == "max_iterations"
        assert r.final_translation_error_m[0] < 5e-3 and r.final_rotation_error_deg[0] < 0.5
    else:
        assert r.converged[0], r.messages[0]
        assert r.final_translation_error_m[0] < 1e-4 and r.final_rotation_error_deg[0] < 1e-2


@pytest.mark.slow
def test_random_initial_poses_in_one_batch() -> None:
    """300 random starts up to 0.8 m and 60° from the goal that see the whole target,
    hyperbolic mirror, one batch."""
    sc = load_scenario("benhimane-hyperbolic", ["simulation.stop_error=1e-6"])
    cam, P = build_camera(sc.camera), np.asarray(sc.target.points)
    rng = np.random.default_rng(7)
    n = 1000
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    thetau = axis * rng.uniform(0, np.radians(60), (n, 1))
    t = rng.uniform(-0.8, 0.8, (n, 3))
    t[:, 1] = rng.uniform(-0.5, 0.8, n)  # stay in front of the wall y = -1
    initial = np.c_[t, thetau]
    sees = cam.observe(pose_to_matrix(initial), P).visible.all(axis=1)
    initial = initial[sees][:300]
    assert len(initial) == 300
    r = simulate(sc, initial)
    share = r.converged.mean()
    reasons = dict(zip(*np.unique(r.stop_reason, return_counts=True), strict=True))
    print(f"converged share over {len(initial)} random starts: {share:.3f}; stop reasons: {reasons}")
    assert share > 0.95
    assert (r.final_translation_error_m[r.converged] < 1e-4).all()


def test_negative_determinant_stops_as_degenerate() -> None:
    """A camera behind the wall sees the points from the other side: det(H) < 0."""
    r = simulate(
        load_scenario(
            "benhimane-parabolic", ["initial.t=[0.0, -1.6, -0.5]", "initial.thetau=[0.0, 0.0, 0.0]"]
        )
    )
    assert r.stop_reason[0] == "degenerate", r.messages[0]
    assert "det" in r.messages[0].lower()


def test_collinear_target_stops_as_degenerate() -> None:
    pts = "[[-0.4, 0.0, 1.0], [-0.1, 0.0, 1.0], [0.2, 0.0, 1.0], [0.5, 0.0, 1.0], [0.6, 0.0, 1.0]]"
    r = simulate(load_scenario("benhimane-parabolic", [f"target.points={pts}"]))
    assert r.stop_reason[0] == "degenerate"
    assert r.iterations[0] == 0
