"""Outcome-only batches (``record="final"``): the same outcomes as full records, trial by trial,
for every scheme and camera kind, noise and swapped matches included; path statistics equal
to what the full records say; memory independent of the number of iterations."""

from __future__ import annotations

import numpy as np
import pytest

import omniservo
from omniservo.geometry import matrix_to_pose, pose_to_matrix, rotation_angle
from omniservo.scenarios.build import initial_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.sim.outcomes import OUTCOME_COLUMNS, Outcomes

# (built-in, overrides): every scheme, central cameras, rigs and the ray camera, with noise and
# swapped matches; iterations kept short so a few hundred trials stay cheap
CASES = {
    "points-perspective": ("ibvs-perspective", ["simulation.noise_px=0.3", "simulation.iterations=120"]),
    "sphere-parabolic": ("ibvs-sphere-parabolic", ["simulation.swapped_matches=[[0, 1]]"]),
    "homography-noisy-swapped": ("benhimane-parabolic-noisy", ["simulation.iterations=80"]),
    "invariants": ("tahri-rotation", ["simulation.iterations=60"]),
    "rig-plucker": (
        "comport-nonoverlapping-stereo",
        ["simulation.noise_px=0.2", "simulation.iterations=100"],
    ),
    "rig-points": ("comport-nonoverlapping-stereo", ['scheme="ibvs-points"', "simulation.iterations=100"]),
    "ray-camera": ("comport-generalised-sphere", ["simulation.iterations=40"]),
}
TRIALS = {"ray-camera": 60, "homography-noisy-swapped": 150}


def _starts(sc: object, n: int, seed: int) -> np.ndarray:
    """``n`` initial poses around the scenario's own: some converge, some do not."""
    rng = np.random.default_rng(seed)
    base = matrix_to_pose(initial_matrix(sc))
    scale = np.array([0.15, 0.15, 0.15, 0.35, 0.35, 0.35])
    out = base + rng.normal(size=(n, 6)) * scale
    out[0] = base
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_final_equals_full_trial_by_trial(case: str) -> None:
    name, overrides = CASES[case]
    sc = load_scenario(name, overrides)
    initial = _starts(sc, TRIALS.get(case, 250), seed=len(case))
    ids = np.arange(initial.shape[0]) + 11
    full = omniservo.simulate(sc, initial, trial_ids=ids)
    final = omniservo.simulate(sc, initial, trial_ids=ids, record="final")
    assert isinstance(final, Outcomes)
    assert final.stop_reason.tolist() == full.stop_reason.tolist()
    np.testing.assert_array_equal(final.iterations, full.iterations)
    np.testing.assert_allclose(final.final_pose, full.final_pose, rtol=0, atol=1e-12)
    assert final.messages == full.messages
    a, b = final.columns(), full.outcomes.columns()
    for key in OUTCOME_COLUMNS:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _path_from_records(full: omniservo.SimResult, b: int) -> tuple[float, float]:
    n = int(full.iterations[b])
    poses = np.concatenate([full.poses[b, :n], full.final_pose[b : b + 1]])
    T = pose_to_matrix(poses)
    length = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=-1).sum()
    rel = np.swapaxes(T[:-1, :3, :3], -1, -2) @ T[1:, :3, :3]
    return float(length), float(np.degrees(rotation_angle(rel)).sum())


@pytest.mark.parametrize("case", ["points-perspective", "rig-plucker", "invariants"])
def test_path_statistics_match_the_records(case: str) -> None:
    name, overrides = CASES[case]
    sc = load_scenario(name, overrides)
    initial = _starts(sc, 40, seed=3)
    full = omniservo.simulate(sc, initial, trial_ids=np.arange(40))
    o = full.outcomes
    for b in range(40):
        n = int(full.iterations[b])
        if n == 0:
            continue
        en = full.error_norm[b, :n]
        assert o.initial_error_norm[b] == en[0]
        assert o.final_error_norm[b] == en[-1]
        assert o.max_error_ratio[b] == pytest.approx(np.max(en / en[0]), rel=1e-15)
        window = en[-o.window :]
        assert o.window_error_mean[b] == pytest.approx(window.mean(), rel=1e-12)
        assert o.window_error_max[b] == window.max()
        lin = np.linalg.norm(full.twists[b, :n, :3], axis=-1).max()
        ang = np.linalg.norm(full.twists[b, :n, 3:], axis=-1).max()
        assert o.peak_linear_speed[b] == lin
        assert o.peak_angular_speed[b] == ang
        length, turn = _path_from_records(full, b)
        assert o.path_length_m[b] == pytest.approx(length, rel=1e-9, abs=1e-15)
        assert o.path_rotation_deg[b] == pytest.approx(turn, rel=1e-9, abs=1e-12)
        lost = full.stop_reason[b] == "features_lost"
        assert (o.lost_iteration[b] >= 0) == lost
        if lost:
            assert o.lost_iteration[b] == n  # the iteration that saw the loss is not recorded
        assert 0 < o.min_range_m[b] < np.inf


def test_min_range_is_the_closest_approach() -> None:
    """A camera that only approaches the target: its smallest range is reached at the end, and
    equals the distance of the nearest point from the final pose."""
    sc = load_scenario("ibvs-perspective", ["simulation.iterations=400"])
    r = omniservo.simulate(sc)
    from omniservo.geometry import transform_points
    from omniservo.scenarios.build import target_points

    pts = target_points(sc.target)
    n = int(r.iterations[0])
    ranges = []
    for pose in r.poses[0, :n]:
        cMw = np.linalg.inv(pose_to_matrix(pose))
        ranges.append(np.linalg.norm(transform_points(cMw, pts), axis=-1).min())
    assert r.outcomes.min_range_m[0] == pytest.approx(min(ranges), rel=1e-12)


def test_outcome_memory_does_not_grow_with_iterations() -> None:
    sc = load_scenario("ibvs-perspective", ["simulation.stop_error=0"])
    init = _starts(sc, 8, seed=1)
    sizes = []
    for k in (20, 200):
        sc_k = load_scenario("ibvs-perspective", ["simulation.stop_error=0", f"simulation.iterations={k}"])
        out = omniservo.simulate(sc_k, init, record="final")
        assert int(out.iterations.max()) == k
        sizes.append(sum(np.asarray(v).nbytes for v in vars(out).values() if isinstance(v, np.ndarray)))
    assert sizes[0] == sizes[1]
    assert sc.simulation.iterations  # the scenario itself is untouched


def test_record_is_checked() -> None:
    with pytest.raises(omniservo.ScenarioError, match="record"):
        omniservo.simulate("ibvs-perspective", record="some")  # type: ignore[call-overload]


def test_trial_of_outcomes() -> None:
    sc = load_scenario("ibvs-perspective", ["simulation.iterations=30"])
    out = omniservo.simulate(sc, _starts(sc, 3, seed=2), record="final")
    one = out.trial(1)
    assert len(one) == 1
    assert one.messages == [out.messages[1]]
    np.testing.assert_array_equal(one.final_pose[0], out.final_pose[1])
    np.testing.assert_array_equal(one.desired_pose, out.desired_pose)


@pytest.mark.parametrize(
    "name",
    [
        "ibvs-sphere-parabolic",
        "benhimane-parabolic",
        "tahri-fisheye-general",
        "comport-nonoverlapping-stereo",
    ],
)
def test_min_edge_margin_is_the_closest_approach_to_the_image_edge(name: str) -> None:
    """The outcome's ``min_edge_margin_px`` against the margins recomputed from the recorded
    poses (``omniservo.cameras.edge.edge_margin`` of every visible feature in its own camera),
    for the fused loops (points, homography, Plücker on a rig) and the per-operation one
    (invariants), from random starts; a record's trials and the outcome-only batch agree."""
    from omniservo.cameras.edge import edge_margin
    from omniservo.scenarios.build import build_camera, target_points

    sc = load_scenario(name, ["simulation.iterations=150"])
    sensor = build_camera(sc.camera)
    pts = target_points(sc.target)
    rng = np.random.default_rng(3)
    initial = matrix_to_pose(initial_matrix(sc)) + rng.normal(size=(12, 6)) * np.array([0.04] * 3 + [0.1] * 3)
    full = omniservo.simulate(sc, initial)
    final = omniservo.simulate(sc, initial, record="final")
    assert isinstance(final, Outcomes)
    np.testing.assert_array_equal(final.min_edge_margin_px, full.outcomes.min_edge_margin_px)
    features = sensor.features(pose_to_matrix(full.desired_pose), pts)
    cams, fpt = features.camera_index, features.point_index
    checked = 0
    for b in range(initial.shape[0]):
        n = int(full.iterations[b])
        best = np.inf
        for pose in full.poses[b, :n]:
            wMs = pose_to_matrix(pose)
            for k, camera in enumerate(sensor.cameras):
                sel = fpt[cams == k]
                cMw = np.linalg.inv(wMs @ sensor.rMc[k])
                X = pts[sel] @ cMw[:3, :3].T + cMw[:3, 3]
                margin = edge_margin(camera, X)
                seen = camera.visible(X)
                if seen.any():
                    best = min(best, float(margin[seen].min()))
        got = final.min_edge_margin_px[b]
        if n == 0:
            assert np.isnan(got)
            continue
        assert got == pytest.approx(best, rel=1e-9, abs=1e-9), (b, final.messages[b])
        assert 0.0 <= got < 2000.0
        checked += 1
    assert checked >= 10
