"""Tahri et al. 2013, Sec. 4.0.1–4.0.2: how noise reaches the velocities and the feature errors.

For each translation feature and each direction of the translation-only built-ins (the
perspective ones of Sec. 4.0.1 and the fisheye ones of Sec. 4.0.2), ``--seeds`` trials run
from the same start with independent 1 px noise streams (one batch). Per trial:

- velocity noise: the std of each translational velocity component over the last 100 of the
  300 iterations, combined as their RMS (m/s) — the paper's "sensitivity to noise";
- error-noise non-uniformity (Fig. 6): the std of each of the 10 entries of the translation
  feature error (5 points: 10 pairs, or 10 triangles for s_Δ) over the same iterations, and
  the ratio of the largest to the smallest of them (1 = uniform).

Reported: mean and standard error over the trials, and each feature's velocity noise relative
to s_w's. ``python benchmarks/fidelity_tahri.py [--seeds 20] [--json out.json]`` prints the
Markdown tables of ``docs/papers/tahri.md``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from omniservo import load_scenario, simulate
from omniservo.geometry import matrix_to_pose
from omniservo.scenarios.build import initial_matrix

FEATURES = {"cos_alpha": "cos α", "d": "d", "inv_d": "1/d", "weighted_inv_d": "s_w", "area": "s_Δ"}
RUNS = {
    "perspective": ("tahri-translation-12", "tahri-translation-21"),
    "fisheye": ("tahri-fisheye-translation-12", "tahri-fisheye-translation-21"),
}
LAST = 100


def measure(name: str, feature: str, seeds: int) -> dict[str, float]:
    """Velocity noise and error non-uniformity of one built-in and feature over ``seeds`` trials."""
    sc = load_scenario(name, [f'invariants.translation_feature="{feature}"'])
    start = np.repeat(matrix_to_pose(initial_matrix(sc))[None], seeds, axis=0)
    r = simulate(sc, start, record_errors=True, trial_ids=np.arange(seeds))
    k = int(r.iterations.min())
    v = r.twists[:, k - LAST : k, :3]
    v_noise = np.sqrt((v.std(axis=1) ** 2).mean(axis=1))  # (seeds,)
    assert r.errors is not None
    e_std = r.errors[:, k - LAST : k, :-3].std(axis=1)  # (seeds, M): the translation entries (θu last)
    spread = e_std.max(axis=1) / e_std.min(axis=1)
    sem = lambda a: float(a.std(ddof=1) / np.sqrt(a.size))  # noqa: E731
    return {
        "velocity_noise": float(v_noise.mean()),
        "velocity_noise_sem": sem(v_noise),
        "error_spread": float(spread.mean()),
        "error_spread_sem": sem(spread),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out: dict[str, dict[str, dict[str, float]]] = {}
    for camera, names in RUNS.items():
        for name in names:
            feats = (
                FEATURES if camera == "perspective" else {k: v for k, v in FEATURES.items() if k != "area"}
            )
            out[name] = {f: measure(name, f, args.seeds) for f in feats}
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"seeds": args.seeds, "last": LAST, "results": out}, fh, indent=1)
    for camera, (n12, n21) in RUNS.items():
        what = f"RMS of the component stds, mean ± s.e. of {args.seeds} seeds"
        print(f"\n{camera}: velocity noise (m/s, {what})\n")
        print("| feature | 1→2 | ÷ s_w | 2→1 | ÷ s_w |")
        print("|---|---|---|---|---|")
        for f, label in FEATURES.items():
            if f not in out[n12]:
                continue
            a, b = out[n12][f], out[n21][f]
            ra = a["velocity_noise"] / out[n12]["weighted_inv_d"]["velocity_noise"]
            rb = b["velocity_noise"] / out[n21]["weighted_inv_d"]["velocity_noise"]
            print(
                f"| {label} | {a['velocity_noise']:.3e} ± {a['velocity_noise_sem']:.1e} | {ra:.2f} "
                f"| {b['velocity_noise']:.3e} ± {b['velocity_noise_sem']:.1e} | {rb:.2f} |"
            )
        print(f"\n{camera}: error-noise spread (largest / smallest entry std, mean ± s.e.)\n")
        print("| feature | entries | 1→2 | 2→1 |")
        print("|---|---|---|---|")
        for f, label in FEATURES.items():
            if f not in out[n12]:
                continue
            a, b = out[n12][f], out[n21][f]
            print(
                f"| {label} | 10 | {a['error_spread']:.2f} ± {a['error_spread_sem']:.2f} "
                f"| {b['error_spread']:.2f} ± {b['error_spread_sem']:.2f} |"
            )


if __name__ == "__main__":
    main()
