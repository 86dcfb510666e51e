"""The batch loop: per-trial stop decisions, exact integration, batch = single runs."""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from omniservo import load_scenario, simulate
from omniservo.cameras import UnifiedCamera
from omniservo.geometry import exp_se3, pose_to_matrix
from omniservo.observation import Observation
from omniservo.schemes import Step
from omniservo.sim import SimSettings, run

CAM = UnifiedCamera(500.0, 500.0, 320.0, 240.0, xi=1.0)
POINTS = np.array([[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.2, 0.2, 1.0], [-0.2, 0.2, 1.0]])


def _stacked(B: int) -> np.ndarray:
    """B camera poses one behind the other: trial b sits at z = −0.1 b."""
    wMc0 = np.repeat(np.eye(4)[None], B, axis=0)
    wMc0[:, 2, 3] = -0.1 * np.arange(B)
    return wMc0


@dataclass
class ScriptedScheme:
    """A test double: per-trial errors, twists and degeneracies follow a script.

    Trials are recognised by their range to the first point (see :func:`_stacked`).
    """

    error_at: Callable[[int], np.ndarray]  # k -> (B, M)
    twist: np.ndarray  # (B, 6)
    degenerate_at: dict[int, int] = field(default_factory=dict)  # trial -> k
    name: str = "scripted"
    calls: int = 0

    def reference(self, obs: Observation) -> None:
        return None

    def step(self, obs: Observation, ref: None) -> Step:
        k = self.calls
        self.calls += 1
        B = self.twist.shape[0]
        table = np.linalg.norm(POINTS[0] + np.c_[np.zeros((B, 2)), 0.1 * np.arange(B)], axis=1)
        rows = np.argmin(np.abs(obs.rho[:, :1] - table[None, :]), axis=1)
        bad = np.array([self.degenerate_at.get(int(r), -1) == k for r in rows])
        return Step(self.twist[rows], self.error_at(k)[rows], bad, "scripted reason")


def test_each_trial_stops_for_its_own_reason() -> None:
    B = 5

    def error_at(k: int) -> np.ndarray:
        e = np.ones((B, 2))
        e[0] *= 0.5**k  # ‖e‖ = √2·2⁻ᵏ < 1e-3 first at k = 11: converged
        e[2] *= 2.0**k  # past 100× its initial value first at k = 7: diverged
        if k == 4:
            e[4] = np.nan  # non-finite at k = 4: diverged
        return e

    scheme = ScriptedScheme(error_at, np.zeros((B, 6)), {3: 6})
    settings = SimSettings(dt=0.1, iterations=20, stop_error=1e-3, diverge_ratio=100.0)
    r = run(CAM, scheme, POINTS, np.eye(4), _stacked(B), settings)
    assert list(r.stop_reason) == ["converged", "max_iterations", "diverged", "degenerate", "diverged"]
    # converged and diverged-by-growth rows are recorded; degenerate and non-finite ones are not
    assert list(r.iterations) == [12, 20, 8, 6, 4]
    assert r.converged.tolist() == [True, False, False, False, False]
    assert r.poses.shape == (B, 20, 6) and r.twists.shape == (B, 20, 6)
    assert np.isfinite(r.error_norm[0, :12]).all() and np.isnan(r.error_norm[0, 12:]).all()
    assert np.isnan(r.error_norm[3, 6:]).all() and np.isfinite(r.error_norm[3, :6]).all()
    assert "iteration 6" in r.messages[3] and "scripted reason" in r.messages[3]
    assert "20 iterations" in r.messages[1]


def test_integration_is_the_exact_exponential() -> None:
    """A constant twist for K periods moves the camera by exp(K·dt·twist)."""
    twist = np.array([[0.1, -0.2, 0.05, 0.3, -0.1, 0.2]])
    scheme = ScriptedScheme(lambda k: np.ones((1, 2)), twist)
    K, dt = 7, 0.05
    r = run(CAM, scheme, POINTS, np.eye(4), _stacked(1), SimSettings(dt=dt, iterations=K, stop_error=0.0))
    expected = exp_se3(twist[0] * dt * K)
    np.testing.assert_allclose(pose_to_matrix(r.final_pose[0]), expected, atol=1e-13)
    for k in range(K):  # row k holds the pose at the start of iteration k
        np.testing.assert_allclose(pose_to_matrix(r.poses[0, k]), exp_se3(twist[0] * dt * k), atol=1e-13)


def _random_initial(B: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.array([0.0, 0.0, -0.75, 0.0, 0.0, 0.0])
    return base + np.c_[rng.uniform(-0.08, 0.08, (B, 3)), rng.uniform(-0.25, 0.25, (B, 3))]


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_batch_equals_single_runs_trial_by_trial(noise: float) -> None:
    sc = load_scenario(
        "ibvs-perspective",
        [f"simulation.noise_px={noise}", "simulation.iterations=400", "simulation.stop_error=1e-4"],
    )
    init = _random_initial(6, 1)
    batch = simulate(sc, init)
    assert batch.poses.shape[0] == 6 and batch.converged.shape == (6,)
    for b in range(6):
        single = simulate(sc, init[b : b + 1], trial_ids=[b])
        n = single.iterations[0]
        assert n == batch.iterations[b] and single.stop_reason[0] == batch.stop_reason[b]
        np.testing.assert_allclose(single.poses[0], batch.poses[b, :n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(single.twists[0], batch.twists[b, :n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(single.error_norm[0], batch.error_norm[b, :n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(single.final_pose[0], batch.final_pose[b], rtol=0, atol=1e-12)
        alone = batch.trial(b)
        assert alone.poses.shape == single.poses.shape and alone.stop_reason[0] == single.stop_reason[0]
        np.testing.assert_allclose(alone.twists, single.twists, rtol=0, atol=1e-12)


def test_noise_is_seeded_and_reaches_the_twist() -> None:
    sc = load_scenario(
        "ibvs-perspective", ["simulation.noise_px=1.0", "simulation.iterations=30", "simulation.stop_error=0"]
    )
    r1, r2 = simulate(sc), simulate(sc)
    np.testing.assert_array_equal(r1.twists, r2.twists)
    clean = simulate(
        load_scenario("ibvs-perspective", ["simulation.iterations=30", "simulation.stop_error=0"])
    )
    assert not np.allclose(r1.twists, clean.twists)
    other = simulate(
        load_scenario(
            "ibvs-perspective",
            [
                "simulation.noise_px=1.0",
                "simulation.iterations=30",
                "simulation.stop_error=0",
                "simulation.seed=5",
            ],
        )
    )
    assert not np.allclose(r1.twists, other.twists)


def test_features_lost_keeps_the_rows_before() -> None:
    """The camera flies away with a scripted twist until the target leaves the image."""
    cam = UnifiedCamera(500.0, 500.0, 320.0, 240.0, width=640, height=480)
    twist = np.array([[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]])
    scheme = ScriptedScheme(lambda k: np.ones((1, 2)), twist)
    r = run(cam, scheme, POINTS, np.eye(4), _stacked(1), SimSettings(dt=0.1, iterations=100, stop_error=0.0))
    assert r.stop_reason[0] == "features_lost"
    k = int(r.iterations[0])
    assert 0 < k < 100
    assert np.isfinite(r.poses[0, :k]).all()
    # the final pose is where the points were lost: x = 0.05 k
    np.testing.assert_allclose(r.final_pose[0, 0], 0.05 * k, atol=1e-12)
    assert "left the camera's view" in r.messages[0]


def test_collinear_points_are_degenerate() -> None:
    sc = load_scenario(
        "ibvs-perspective", ["target.points=[[-0.1, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]"]
    )
    r = simulate(sc)
    assert r.stop_reason[0] == "degenerate"
    assert r.iterations[0] == 0
    assert "rank-deficient" in r.messages[0]


@pytest.mark.parametrize("name", ["ibvs-perspective", "ibvs-sphere-parabolic"])
def test_builtin_scenarios_converge(name: str) -> None:
    r = simulate(name)
    assert r.converged[0], r.messages[0]
    assert r.final_translation_error_m[0] < 1e-4
    assert r.final_rotation_error_deg[0] < 1e-2
    # the error decreases overall (exponential decrease of the classical law, to first order)
    en = r.error_norm[0, : r.iterations[0]]
    assert en[-1] < 1e-5 * en[0]
