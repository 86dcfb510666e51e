"""A batch study: 1,000 random starts around the goal in one lock-step batch, and a plot of
the final error against the initial displacement.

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
from omniservo.scenarios.build import desired_matrix


def main(out: Path, small: bool = False) -> omniservo.sim.outcomes.Outcomes:
    B = 40 if small else 1000
    sc = omniservo.load_scenario(
        "ibvs-perspective", ["simulation.iterations=1000", "simulation.stop_error=1e-5"]
    )
    rng = np.random.default_rng(0)
    # starts in the desired frame: up to 0.1 m and 10 degrees away, then in the world frame
    offsets = np.concatenate([rng.uniform(-0.1, 0.1, (B, 3)), np.radians(rng.uniform(-10, 10, (B, 3)))], 1)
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
    print(f"{outcomes.converged.mean():.1%} of {B} trials converged")
    return outcomes


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/batch-study"))
