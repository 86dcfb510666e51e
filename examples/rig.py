"""A camera rig: two cameras looking in opposite directions, servoed with Plücker rays and
with the classical per-camera baseline, from the same start.

Usage: ``python3 examples/rig.py [OUT_DIR]``; writes ``rig.png`` (‖e‖ of both schemes) and
prints both outcomes. ``omniservo.build_sensor`` gives the rig object (its cameras, their
mounts ``rMc``, its features at the desired pose).
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import omniservo
from omniservo.scenarios.build import desired_matrix, target_points


def main(out: Path, small: bool = False) -> dict[str, omniservo.SimResult]:
    common = [f"simulation.iterations={150 if small else 2000}"]
    results = {}
    for scheme in ("plucker", "ibvs-points"):
        sc = omniservo.load_scenario("comport-nonoverlapping-stereo", [*common, f'scheme="{scheme}"'])
        results[scheme] = omniservo.simulate(sc)
    rig = omniservo.build_sensor(sc)
    features = rig.features(desired_matrix(sc), target_points(sc.target))
    for k in range(len(rig.cameras)):
        print(f"camera {k} at {np.round(rig.rMc[k, :3, 3], 3)} measures points "
              f"{features.point_index[features.camera_index == k].tolist()}")  # fmt: skip
    fig, ax = plt.subplots(figsize=(6.0, 3.6), constrained_layout=True)
    for scheme, r in results.items():
        n = int(r.iterations[0])
        ax.semilogy(r.time[:n], r.error_norm[0, :n], label=f"{scheme}: {r.stop_reason[0]}")
        print(f"{scheme}: {r.stop_reason[0]} in {n} iterations, {r.final_translation_error_m[0]:.2e} m")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("‖e‖")
    ax.legend(fontsize=8)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "rig.png", dpi=100)
    plt.close(fig)
    return results


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/rig"))
