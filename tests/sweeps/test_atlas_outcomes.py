"""The atlas's failure classes on starts whose outcome is known from the theory of image-point
IBVS (Chaumette, 1998): a local minimum (the law's fixed point ``L̂⁺e = 0`` with ``e ≠ 0``,
checked at the reached pose with the interaction matrix computed here by hand) is ``stalled``,
and the 180° rotation about the optical axis of four coplanar points — the camera retreat — is
``retreated``. The classes are read through the atlas's own path (an outcome table as a sweep
stores it → :class:`Results` → ``summary.csv`` rows)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

import omniservo
from omniservo.geometry import exp_so3, matrix_to_pose, pose_to_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import Scenario
from omniservo.sim.outcomes import Outcomes
from omniservo.sweeps.summary import Results, summary_rows
from omniservo.sweeps.taxonomy import POSE_TOLERANCE_DEG

# A generic quadrilateral on the plane z = 0 (not a square: a centred square has no finite
# local minimum near the half-turn, its ‖e‖ only falls towards infinity) and the desired camera
# 0.75 m in front of it, facing it; an image large enough that no point leaves it, so that the
# loop's own stops (features lost) do not hide how the law ends.
QUAD = [[0.198, -0.226, 0.0], [-0.103, -0.128, 0.0], [0.204, 0.05, 0.0], [-0.188, -0.059, 0.0]]
DESIRED_T = [-0.046, 0.099, -0.75]
WIDE = ["camera.cx=5000.0", "camera.cy=5000.0", "camera.width=10000", "camera.height=10000"]


def _scenario(points: list[list[float]], desired_t: list[float], iterations: int) -> Scenario:
    return load_scenario(
        "ibvs-perspective",
        [
            f"target.points={json.dumps(points)}",
            f"desired.t={json.dumps(desired_t)}",
            f"simulation.iterations={iterations}",
            *WIDE,
        ],
    )


def _interaction(cMo: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised image points ``(N, 2)``, depths ``(N,)`` and the classical interaction matrix
    ``(2N, 6)`` of perspective points (rows x, y per point) at the pose ``cMo``."""
    X = points @ cMo[:3, :3].T + cMo[:3, 3]
    x, y, Z = X[:, 0] / X[:, 2], X[:, 1] / X[:, 2], X[:, 2]
    L = np.zeros((2 * len(Z), 6))
    L[0::2] = np.column_stack([-1 / Z, 0 * Z, x / Z, x * y, -(1 + x * x), y])
    L[1::2] = np.column_stack([0 * Z, -1 / Z, y / Z, 1 + y * y, -x * y, -x])
    return np.column_stack([x, y]), Z, L


def _table(o: Outcomes, initial: np.ndarray, translation_m: np.ndarray, rotation_deg: np.ndarray) -> pa.Table:
    """The outcomes as the rows a sweep stores (one variant)."""
    cols: dict[str, object] = {"variant": ["base"] * len(o), "variant_name": ["ibvs-points (base)"] * len(o)}
    for j, name in enumerate(("tx", "ty", "tz", "tux", "tuy", "tuz")):
        cols[name] = initial[:, j]
    cols["initial_translation_m"] = translation_m
    cols["initial_rotation_deg"] = rotation_deg
    cols["rejected_draws"] = np.zeros(len(o), dtype=np.int64)
    for name, value in o.columns().items():
        cols[name] = value.tolist() if value.dtype.kind in "OU" else value
    return pa.table(cols)


def _classes(o: Outcomes, initial: np.ndarray, wMcd: np.ndarray) -> tuple[np.ndarray, dict[str, object]]:
    dM = np.linalg.inv(wMcd)[None] @ pose_to_matrix(initial)
    d = np.linalg.norm(dM[:, :3, 3], axis=-1)
    angle = np.degrees(np.arccos(np.clip((np.trace(dM[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    res = Results.from_table(_table(o, initial, d, angle), ["base"], {"base": "ibvs-points (base)"}, wMcd)
    assert res.classes is not None
    return res.classes, summary_rows(res)[0]


def test_a_local_minimum_of_ibvs_is_stalled() -> None:
    """Search: starts turned 150–180° about the optical axis, small tilts and offsets. Some end
    at a pose where the law's command vanishes, ‖L̂⁺e‖ ≈ 0, while ‖e‖ does not: a local
    minimum. The atlas names exactly those trials ``stalled``."""
    sc = _scenario(QUAD, DESIRED_T, 2000)
    wMcd = np.eye(4)
    wMcd[:3, 3] = DESIRED_T
    rng = np.random.default_rng(2)
    B = 40
    rv = np.column_stack(
        [rng.normal(0, np.radians(5), (B, 2)), np.radians(rng.uniform(150, 180, B)) * rng.choice([-1, 1], B)]
    )
    dM = np.tile(np.eye(4), (B, 1, 1))
    dM[:, :3, :3] = exp_so3(rv)
    dM[:, :3, 3] = rng.normal(0, 0.03, (B, 3))
    initial = matrix_to_pose(wMcd[None] @ dM)
    o = omniservo.simulate(sc, initial, record="final")
    assert isinstance(o, Outcomes)
    classes, row = _classes(o, initial, wMcd)

    points = np.asarray(QUAD)
    s_star, _, _ = _interaction(np.linalg.inv(wMcd), points)
    fixed = np.zeros(B, dtype=bool)
    for b in range(B):
        cMo = np.linalg.inv(pose_to_matrix(o.final_pose[b]))
        s, Z, L = _interaction(cMo, points)
        e = (s - s_star).ravel()
        command = np.linalg.pinv(L) @ e
        assert (Z > 0).all()
        fixed[b] = np.linalg.norm(e) > 1e-2 and np.linalg.norm(command) < 1e-6 * np.linalg.norm(e)
        if classes[b] == "stalled":
            # the reached pose: e ≠ 0 (tens of pixels at 800 px), far from the goal, L̂⁺e = 0
            assert np.linalg.norm(e) > 1e-2, b
            assert np.linalg.norm(command) < 1e-6 * np.linalg.norm(e), (b, np.linalg.norm(command))
            assert o.final_rotation_error_deg[b] > 10 * POSE_TOLERANCE_DEG
            # the simulator's ‖e‖ is this e (same features, same order)
            assert abs(np.linalg.norm(e) - o.final_error_norm[b]) < 1e-9
    assert fixed.sum() >= 3, "the search found no local minimum"
    np.testing.assert_array_equal(classes == "stalled", fixed)
    assert row["class_stalled"] == fixed.sum()
    assert row["converged"] + sum(int(v) for k, v in row.items() if k.startswith("class_")) == B  # type: ignore[call-overload]


def test_half_turn_about_the_optical_axis_is_a_camera_retreat() -> None:
    """The square of ``ibvs-perspective`` seen from 0.75 m, the start turned 180° about the
    optical axis: the law commands a pure backward translation (Chaumette, 1998), the camera
    moves back along its optical axis without turning, ‖e‖ falls ever more slowly towards
    ‖s*‖ (its limit at infinite range), and the iterations run out: ``retreated``."""
    sc = load_scenario("ibvs-perspective", ["simulation.iterations=1000"])
    wMcd = np.eye(4)
    wMcd[2, 3] = -0.75
    start = wMcd.copy()
    start[:3, :3] = exp_so3(np.array([0.0, 0.0, np.pi]))
    initial = matrix_to_pose(start[None])
    full = omniservo.simulate(sc, initial, record="full")
    o = full.outcomes
    n = int(o.iterations[0])
    z = full.poses[0, :n, 2]
    assert o.stop_reason[0] == "max_iterations" and n == 1000
    assert (np.diff(z) < 0).all(), "the camera moves back at every iteration"
    np.testing.assert_allclose(full.poses[0, :n, :2], 0.0, atol=1e-6)  # along the optical axis
    np.testing.assert_allclose(np.abs(full.poses[0, :n, 5]), np.pi, atol=1e-6)  # it never turns
    err = full.error_norm[0, :n]
    assert (np.diff(err) < 0).all() and err[-1] > 0.5 * err[0], "‖e‖ still falls, far from 0"
    assert o.final_translation_error_m[0] > 30.0  # 1 m/s (the saturation) for 40 s
    classes, row = _classes(o, initial, wMcd)
    assert classes.tolist() == ["retreated"]
    assert row["class_retreated"] == 1 and row["class_stalled"] == 0 and row["class_still_decreasing"] == 0


def test_classes_hand_worked() -> None:
    """One row per class, each on the right side of exactly the thresholds that define it."""
    from omniservo.sweeps.taxonomy import RETREAT_RATIO, STALL_DECREASE, classify

    reason = ["converged", "features_lost", "degenerate", "diverged", "joint_limit"] + ["max_iterations"] * 5
    first = np.array([1e-6, np.nan, np.nan, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    last = first * np.array([1, 1, 1, 2, 1, 1 - 2 * STALL_DECREASE, 1 - STALL_DECREASE / 2, 1.0, 1.0, 1.0])
    t_err = np.array([0, 0, 0, 0, 0, 0.5, 0.5, 0.5, 0.001, 0.0])
    r_err = np.array([0, 0, 0, 0, 0, 30, 30, 0.0, 0.5, 0.0])
    d0 = np.full(10, 0.2)
    near = np.full(10, 0.5)
    near[9] = np.nan  # no ranges: never a retreat
    t_err[9] = 100.0
    r_err[9] = 10.0
    got = classify(np.array(reason), last, first, t_err, r_err, d0, near).tolist()
    assert got == [
        "converged", "features_lost", "degenerate", "diverged", "joint_limit",
        "still_decreasing", "stalled", "stalled", "near_goal", "stalled",
    ]  # fmt: skip
    # within the pose tolerances a trial is near the goal even while ‖e‖ falls (a noise floor
    # makes the window's last value lower than its first about half the time)
    falling_near = [np.array(["max_iterations"]), np.array([1 - 2 * STALL_DECREASE]), np.array([1.0])]
    assert classify(*falling_near, np.array([0.009]), np.array([0.9]), d0[:1], near[:1]).tolist() == [
        "near_goal"
    ]
    assert classify(*falling_near, np.array([0.011]), np.array([0.9]), d0[:1], near[:1]).tolist() == [
        "still_decreasing"
    ]
    # past RETREAT_RATIO × (distance + range) the same stalled row is a retreat, whatever ‖e‖ does
    t_far = np.array([RETREAT_RATIO * 0.7 * 1.01])
    one = [np.array(["max_iterations"]), np.array([1.0]), np.array([1.0]), t_far, np.array([0.0])]
    assert classify(*one, np.array([0.2]), np.array([0.5])).tolist() == ["retreated"]
    t_in = np.array([RETREAT_RATIO * 0.7 * 0.99])
    assert classify(*one[:3], t_in, one[4], np.array([0.2]), np.array([0.5])).tolist() == ["stalled"]
