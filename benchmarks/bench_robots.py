"""Per trial-iteration cost of the robot plant (a Panda, eye-in-hand) against the free-flying
camera, in one batch of trials, and the time per problem of each installed QP solver.

Run: ``nice python3 benchmarks/bench_robots.py [--trials 2000] [--iterations 20]``. Times are
reported as ratios against the free-flying camera measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--iterations", type=int, default=20)
    args = parser.parse_args()

    from omniservo.robots.run import prepare
    from omniservo.runner import simulate
    from omniservo.scenarios.build import (
        build_camera,
        build_scheme,
        build_settings,
        desired_matrix,
        target_points,
    )
    from omniservo.scenarios.loader import load_scenario
    from omniservo.sim.simulator import run

    B, K = args.trials, args.iterations
    over = [f"simulation.iterations={K}", "simulation.stop_error=0.0"]
    sc = load_scenario("robot-panda-fisheye-homography", over)
    robot, plant, start = prepare(sc)
    rng = np.random.default_rng(0)
    q0 = start[0, :-1] + rng.uniform(-0.01, 0.01, size=(B, robot.dof))
    _, plant, start = prepare(sc, q0)
    camera = build_camera(sc.camera)
    scheme = build_scheme(sc, camera)
    points, wMsd, settings = target_points(sc.target), desired_matrix(sc), build_settings(sc)
    poses = plant.sensor_pose(start)
    simulate(sc, q0[:2])  # compile the kernels first

    t = time.perf_counter()
    run(camera, scheme, points, wMsd, poses, settings, False)
    free = (time.perf_counter() - t) / (B * K)
    t = time.perf_counter()
    run(camera, scheme, points, wMsd, start, settings, False, plant=plant)
    arm = (time.perf_counter() - t) / (B * K)
    print(f"batch of {B}, {K} iterations, homography scheme, fisheye camera")
    print(f"free-flying camera: {free * 1e6:.2f} µs per trial-iteration")
    print(f"Panda plant:        {arm * 1e6:.2f} µs per trial-iteration ({arm / free:.1f}× the free flyer)")

    import qpsolvers

    A = rng.normal(size=(8, 7))
    H, g = A.T @ A + 1e-4 * np.eye(7), A.T @ rng.normal(size=8)
    lb, ub = -0.1 * np.ones(7), 0.1 * np.ones(7)
    times = {}
    for solver in qpsolvers.available_solvers:
        try:
            qpsolvers.solve_qp(H, g, lb=lb, ub=ub, solver=solver)
        except Exception:  # a back end that cannot take dense problems is left out
            continue
        t = time.perf_counter()
        for _ in range(300):
            qpsolvers.solve_qp(H, g, lb=lb, ub=ub, solver=solver)
        times[solver] = (time.perf_counter() - t) / 300
    fastest = min(times.values())
    for solver, dt in sorted(times.items(), key=lambda kv: kv[1]):
        print(f"QP {solver:10s} {dt * 1e6:8.1f} µs per 7-joint problem ({dt / fastest:.1f}×)")


if __name__ == "__main__":
    main()
