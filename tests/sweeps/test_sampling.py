"""The initial-pose sampler: counter-based, within its ranges, uniform directions, grids,
redraws for visibility."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.errors import ScenarioError
from omniservo.geometry import inverse, pose_to_matrix, rotation_angle
from omniservo.scenarios.build import build_camera, desired_matrix, target_points
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.sweep_schema import SweepCfg
from omniservo.sweeps.sampling import displacements, initial_poses, sample, uniforms

WMSD = pose_to_matrix(np.array([0.3, -0.2, 1.5, 0.2, -0.1, 0.4]))


def _relative(poses: np.ndarray) -> np.ndarray:
    """``c*Mc₀ (B, 4, 4)`` of pose vectors around :data:`WMSD`."""
    return inverse(WMSD)[None] @ pose_to_matrix(poses)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**63 - 1),
    t=st.tuples(st.floats(0, 2), st.floats(0, 2)).map(sorted),
    r=st.tuples(st.floats(0, 180), st.floats(0, 180)).map(sorted),
)
def test_distances_and_angles_are_those_of_the_relative_pose(
    seed: int, t: list[float], r: list[float]
) -> None:
    cfg = SweepCfg(trials=64, seed=seed, translation_m=list(t), rotation_deg=list(r))
    out = sample(cfg, WMSD, np.arange(64))
    rel = _relative(out.poses)
    np.testing.assert_allclose(np.linalg.norm(rel[:, :3, 3], axis=1), out.translation_m, atol=1e-9)
    np.testing.assert_allclose(np.degrees(rotation_angle(rel[:, :3, :3])), out.rotation_deg, atol=1e-6)
    assert (out.translation_m >= t[0] - 1e-12).all() and (out.translation_m <= t[1] + 1e-12).all()
    assert (out.rotation_deg >= r[0] - 1e-12).all() and (out.rotation_deg <= r[1] + 1e-12).all()
    assert (out.rejected == 0).all()


def test_trial_i_is_the_same_pose_however_chunked() -> None:
    cfg = SweepCfg(trials=1000, seed=3, translation_m=[0.1, 0.5], rotation_deg=[0, 90])
    whole = sample(cfg, WMSD, np.arange(1000)).poses
    parts = np.concatenate(
        [sample(cfg, WMSD, np.arange(lo, min(lo + 137, 1000))).poses for lo in range(0, 1000, 137)]
    )
    np.testing.assert_array_equal(parts, whole)
    order = np.random.default_rng(0).permutation(1000)
    np.testing.assert_array_equal(sample(cfg, WMSD, order).poses, whole[order])
    other = sample(
        SweepCfg(trials=1000, seed=4, translation_m=[0.1, 0.5], rotation_deg=[0, 90]), WMSD, np.arange(1000)
    )
    assert not np.allclose(other.poses, whole)


def test_uniforms_are_uniform_and_independent_of_the_draw() -> None:
    u = uniforms(11, np.arange(200_000), np.zeros(200_000, dtype=np.int64), 2)
    assert (u > 0).all() and (u < 1).all()
    counts = np.histogram(u[:, 0], bins=20, range=(0, 1))[0]
    expected = 200_000 / 20
    assert np.abs(counts - expected).max() < 5 * np.sqrt(expected)  # 5 σ of a binomial count
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 5 / np.sqrt(200_000)
    redraw = uniforms(11, np.arange(200_000), np.ones(200_000, dtype=np.int64), 2)
    assert abs(np.corrcoef(u[:, 0], redraw[:, 0])[0, 1]) < 5 / np.sqrt(200_000)


def test_directions_and_axes_are_uniform_on_the_sphere() -> None:
    n = 100_000
    cfg = SweepCfg(trials=n, seed=5, translation_m=[1.0, 1.0], rotation_deg=[90.0, 90.0])
    dM, d, a = displacements(cfg, np.arange(n), np.zeros(n, dtype=np.int64))
    directions = dM[:, :3, 3]
    np.testing.assert_allclose(d, 1.0)
    np.testing.assert_allclose(a, 90.0)
    # uniform on the sphere: mean 0 and second moment I/3 (σ of each estimate ~ 1/√n)
    assert np.abs(directions.mean(axis=0)).max() < 5 / np.sqrt(3 * n)
    np.testing.assert_allclose(directions.T @ directions / n, np.eye(3) / 3, atol=5 * np.sqrt(2 / 15 / n))
    # the rotation axis: the rotation matrix's skew part is sin θ · [axis]×; θ = 90°
    R = dM[:, :3, :3]
    axes = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1) / 2
    np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0, atol=1e-12)
    assert np.abs(axes.mean(axis=0)).max() < 5 / np.sqrt(3 * n)


def test_grid_cells_hold_per_cell_trials_at_their_values() -> None:
    cfg = SweepCfg.model_validate(
        {"grid": {"translation_m": [0.1, 0.4], "rotation_deg": [0.0, 30.0, 60.0], "per_cell": 5}}
    )
    assert cfg.count == 30
    out = sample(cfg, WMSD, np.arange(30))
    cells = list(zip(out.translation_m.round(12), out.rotation_deg.round(12), strict=True))
    expected = [(t, r) for t in (0.1, 0.4) for r in (0.0, 30.0, 60.0) for _ in range(5)]
    assert cells == expected
    rel = _relative(out.poses)
    np.testing.assert_allclose(np.linalg.norm(rel[:, :3, 3], axis=1), [c[0] for c in expected], atol=1e-12)
    np.testing.assert_allclose(
        np.degrees(rotation_angle(rel[:, :3, :3])), [c[1] for c in expected], atol=1e-6
    )
    assert len({tuple(p) for p in out.poses[:5].round(9)}) == 5  # each trial its own direction and axis


def test_require_visible_redraws_and_counts_the_rejected_draws() -> None:
    sc = load_scenario(
        "ibvs-perspective",
        [
            "sweep.trials=300",
            "sweep.translation_m=[0, 0.4]",
            "sweep.rotation_deg=[0, 60]",
            "sweep.require_visible=true",
        ],
    )
    trials = np.arange(300)
    out = initial_poses(sc, trials)
    sensor = build_camera(sc.camera)
    points = target_points(sc.target)
    features = sensor.features(desired_matrix(sc), points)
    assert sensor.observe(pose_to_matrix(out.poses), points, features).visible.all()
    assert out.rejected.sum() > 0 and (out.rejected == 0).any()
    # trial i's accepted pose is its draw number rejected[i], and every earlier draw was not visible
    assert sc.sweep is not None
    for i in np.flatnonzero(out.rejected)[:10]:
        draws = np.arange(out.rejected[i] + 1)
        dM, _, _ = displacements(sc.sweep, np.full(draws.size, i), draws)
        wMs = desired_matrix(sc)[None] @ dM
        seen = sensor.observe(wMs, points, features).visible.all(axis=1)
        assert not seen[:-1].any() and seen[-1]
        np.testing.assert_allclose(pose_to_matrix(out.poses[i]), wMs[-1], atol=1e-12)


def test_a_pose_never_visible_is_reported_in_one_line() -> None:
    sc = load_scenario(
        "ibvs-perspective",
        [
            "sweep.trials=5",
            "sweep.rotation_deg=[179, 180]",
            "sweep.require_visible=true",
            "sweep.max_draws=20",
        ],
    )
    with pytest.raises(
        ScenarioError, match=r"sweep.require_visible: trial \d+ found no pose .* in 20 draws"
    ) as exc:
        initial_poses(sc, np.arange(5))
    assert "\n" not in str(exc.value)
