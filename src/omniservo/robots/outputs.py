"""A robot run's own outputs: ``joints.csv`` (``k, time, q0…q{n−1}, dq0…dq{m−1}``, rad and
rad/s or m and m/s) and ``joints.png`` (each joint between its limits, each velocity against
its limit), and the stick figure of the robot drawn into ``path3d.png``."""

from __future__ import annotations

import csv
import io
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.robots.run import RobotResult

Array = NDArray[np.float64]


def joints_csv(result: RobotResult, b: int = 0) -> str:
    """The CSV text of trial ``b``'s joints, one row per row of ``trajectory.csv``."""
    assert result.joints is not None and result.joint_velocities is not None
    n = int(result.iterations[b])
    q, dq = result.joints[b, :n], result.joint_velocities[b, :n]
    cols = ["k", "time"] + [f"q{i}" for i in range(q.shape[1])] + [f"dq{i}" for i in range(dq.shape[1])]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for k in range(n):
        w.writerow(
            [k, repr(k * result.dt), *(repr(float(v)) for v in q[k]), *(repr(float(v)) for v in dq[k])]
        )
    return buf.getvalue()


def joints_figure(result: RobotResult, b: int = 0) -> Any:
    """Each joint's position between its limits (top) and each commanded velocity as a fraction
    of its limit (bottom), over time."""
    import matplotlib.pyplot as plt

    assert result.joints is not None and result.joint_velocities is not None
    robot = result.robot
    n = int(result.iterations[b])
    t = result.time[:n]
    q, dq = result.joints[b, :n], result.joint_velocities[b, :n]
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True, constrained_layout=True)
    lo, hi = robot.lower, robot.upper
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    for i in range(q.shape[1]):
        if np.isfinite(lo[i]) and np.isfinite(hi[i]):
            axes[0].plot(t, (q[:, i] - lo[i]) / span[i], label=robot.joint_names[i], lw=1.2)
        else:
            axes[0].plot(t, q[:, i], label=f"{robot.joint_names[i]} (unbounded)", lw=1.2)
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].set_ylabel("(q − q_min)/(q_max − q_min)")
    axes[0].legend(loc="best", fontsize=7, ncol=2)
    axes[0].set_title(f"Joints between their limits ({result.stop_reason[b]})")
    for i in range(dq.shape[1]):
        axes[1].plot(t, dq[:, i] / robot.velocity[i], lw=1.2)
    axes[1].axhline(1.0, color="k", lw=0.8)
    axes[1].axhline(-1.0, color="k", lw=0.8)
    axes[1].set_ylabel("q̇ / q̇_max")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig


def stick_figures(result: RobotResult, b: int = 0) -> list[Array]:
    """The robot's stick figure ``(P, 3)`` (world frame, m) at the start and at the end of trial
    ``b``: its base, its joints' origins and its effector (twice the initial configuration for
    a trial stopped at iteration 0, which has no recorded row)."""
    assert result.joints is not None
    plant = result.plant
    n = int(result.iterations[b])
    if n == 0 and result.start_joints is not None:
        q = np.repeat(result.start_joints[b : b + 1], 2, axis=0)
    else:
        q = result.joints[b, [0, max(n - 1, 0)]]
    pts = plant.robot.link_points(q)  # (2, P, 3), base frame
    wMb = plant.wMb
    world = pts @ wMb[:3, :3].T + wMb[:3, 3]
    if plant.eye_to_hand:  # the simulator's world is the target's frame at each instant
        from omniservo.geometry import inverse

        oMw = inverse(plant.wMb @ plant.robot.forward(q) @ plant.mount)
        world = np.einsum("bij,bpj->bpi", oMw[:, :3, :3], world) + oMw[:, None, :3, 3]
    return [world[0], world[1]]
