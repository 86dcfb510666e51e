"""Joint limits in closed loop: the joint-limit built-in (stop stops naming the joint, avoid
and qp converge), and the QP's hard limits over 500 random reachable starts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omniservo.runner import simulate
from omniservo.scenarios.loader import load_scenario

pytest.importorskip("pinocchio")
NAME = "robot-panda-joint-limits"


@pytest.mark.slow
def test_stop_stops_at_the_limit_and_avoid_and_qp_converge() -> None:
    stop = simulate(load_scenario(NAME, ['robot.joint_limits="stop"']))
    assert stop.stop_reason[0] == "joint_limit"
    assert (
        stop.messages[0] == "joint limit at iteration 5: joint panda_joint2 would pass its lower limit -1.763"
    )
    robot = stop.plant.robot
    for mode in ("avoid", "qp"):
        r = simulate(load_scenario(NAME, [f'robot.joint_limits="{mode}"']))
        assert r.stop_reason[0] == "converged", (mode, r.messages[0])
        assert r.final_translation_error_m[0] < 1e-4
        q = r.joints[0, : int(r.iterations[0])]
        assert (q > robot.lower).all() and (q < robot.upper).all()


def _reachable_starts(sc, n: int, seed: int):
    """``n`` random joint configurations within the limits from which the target is in view."""
    from omniservo.robots.run import prepare
    from omniservo.scenarios.build import build_camera, desired_matrix, target_points

    _, plant, start = prepare(sc)
    robot = plant.robot
    camera, points = build_camera(sc.camera), target_points(sc.target)
    features = camera.features(desired_matrix(sc), points)
    rng = np.random.default_rng(seed)
    found = []
    while sum(len(f) for f in found) < n:
        Q = np.clip(start[0, :-1] + rng.uniform(-0.8, 0.8, size=(2000, robot.dof)), robot.lower, robot.upper)
        seen = camera.observe(plant.sensor_pose(plant.start(Q)), points, features).visible.all(axis=1)
        found.append(Q[seen])
    return np.concatenate(found)[:n]


@pytest.mark.slow
def test_qp_never_violates_a_limit_over_500_random_starts() -> None:
    from omniservo.robots.record import JointRecord
    from omniservo.robots.run import prepare
    from omniservo.scenarios.build import (
        build_camera,
        build_scheme,
        build_settings,
        desired_matrix,
        target_points,
    )
    from omniservo.sim.simulator import run

    results = {}
    for mode in ("stop", "qp"):
        sc = load_scenario(NAME, [f'robot.joint_limits="{mode}"', "simulation.iterations=150"])
        Q = _reachable_starts(sc, 500, seed=7)
        _, plant, _ = prepare(sc, Q[:1])
        plant = dataclasses.replace(plant, record=JointRecord(history=True))
        camera = build_camera(sc.camera)
        r = run(
            camera, build_scheme(sc, camera), target_points(sc.target), desired_matrix(sc), plant.start(Q),
            build_settings(sc), False, plant=plant,
        )  # fmt: skip
        results[mode] = (plant, r)
    plant, _ = results["stop"]
    assert len(plant.record.stops) > 10  # these starts do drive joints into their limits
    plant, r = results["qp"]
    robot = plant.robot
    q = np.concatenate([q for _, q, _ in plant.record.steps])
    dq = np.concatenate([dq for _, _, dq in plant.record.steps])
    assert q.shape[0] > 500 * 50
    assert (q >= robot.lower).all() and (q <= robot.upper).all()
    assert (np.abs(dq) <= robot.velocity + 1e-9).all()
    moved = q + dq * sc.simulation.dt  # the state after each period, also the last one
    assert (moved >= robot.lower).all() and (moved <= robot.upper).all()
    assert not (r.stop_reason == "diverged").any()


def test_a_failed_qp_is_a_degenerate_stop(monkeypatch) -> None:
    from omniservo.robots import qp

    calls = {"n": 0}
    solve = qp.solve

    def failing(*args, **kw):
        calls["n"] += 1
        dq, ok = solve(*args, **kw)
        if calls["n"] == 3:  # the solver gives up at iteration 2
            dq[:] = np.nan
            ok[:] = False
        return dq, ok

    monkeypatch.setattr(qp, "solve", failing)
    r = simulate(load_scenario(NAME, ['robot.joint_limits="qp"', "simulation.iterations=10"]))
    assert r.stop_reason[0] == "degenerate"
    assert r.messages[0] == (
        "degenerate geometry at iteration 2: the QP found no joint velocities within the limits"
    )
    assert int(r.iterations[0]) == 3 and np.isfinite(r.final_pose).all()
