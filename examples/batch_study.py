"""A batch study: 1,000 random starts around the goal in one lock-step batch, and a plot of
the final error against the initial displacement.

The starts are drawn among the poses from which the camera sees every target point: a start
that does not see the target has nothing to servo on (it would stop at iteration 0,
``features_lost``), so it says nothing of the convergence of the law. The draws left out are
counted and reported apart.

Usage: ``python3 examples/batch_study.py [OUT_DIR]``; writes ``batch.png`` and prints the
convergence rate. ``record="final"`` keeps only each trial's outcome (O(B) memory).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import omniservo
from omniservo.geometry import compose, matrix_to_pose, pose_to_matrix
from omniservo.scenarios.build import desired_matrix, target_points
from omniservo.scenarios.schema import Scenario


def visible_starts(sc: Scenario, B: int, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """``B`` start offsets ``(B, 6)`` in the desired frame (``[t (m), θu (rad)]``, up to 0.1 m
    and 10 degrees on each axis) from which the camera sees every target point, and the number
    of draws it took."""
    sensor, points, wMd = omniservo.build_sensor(sc), target_points(sc.target), desired_matrix(sc)
    features = sensor.features(wMd, points)
    kept, drawn, have = [], 0, 0
    while have < B:
        t = rng.uniform(-0.1, 0.1, (B, 3))
        offsets = np.concatenate([t, np.radians(rng.uniform(-10, 10, (B, 3)))], 1)
        wMc = compose(wMd[None], pose_to_matrix(offsets))
        take = np.flatnonzero(sensor.observe(wMc, points, features).visible.all(axis=1))[: B - have]
        drawn += int(take[-1]) + 1 if have + take.size == B else B  # the draws looked at
        kept.append(offsets[take])
        have += take.size
    return np.concatenate(kept), drawn


def main(out: Path, small: bool = False) -> omniservo.sim.outcomes.Outcomes:
    B = 40 if small else 1000
    sc = omniservo.load_scenario(
        "ibvs-perspective", ["simulation.iterations=1000", "simulation.stop_error=1e-5"]
    )
    offsets, drawn = visible_starts(sc, B, np.random.default_rng(0))
    initial = matrix_to_pose(compose(desired_matrix(sc)[None], pose_to_matrix(offsets)))
    outcomes = omniservo.simulate(sc, initial, record="final")
    distance = np.linalg.norm(offsets[:, :3], axis=1)
    fig, ax = plt.subplots(figsize=(6.0, 4.0), constrained_layout=True)
    for reason in np.unique(outcomes.stop_reason):
        mine = outcomes.stop_reason == reason
        error = np.maximum(outcomes.final_translation_error_m[mine], 1e-12)
        ax.semilogy(distance[mine], error, ".", label=f"{reason} ({mine.sum()})")
    ax.set_xlabel("initial translation from the goal (m)")
    ax.set_ylabel("final translation error (m)")
    ax.legend(fontsize=8)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "batch.png", dpi=100)
    plt.close(fig)
    print(
        f"{outcomes.converged.mean():.1%} of {B} trials converged; their starts see every target "
        f"point ({drawn - B} of {drawn} random starts did not and were left out)"
    )
    return outcomes


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/batch-study"))
