"""Outcome-only batches beyond one pass's working-memory budget: run in chunks, timed, with the
process's peak resident memory.

The default case is the generalised camera of Comport et al. with 2,000 points
(``comport-generalised-sphere``), whose working-memory estimate admits 74 trials a pass: 1,000
trials run in 14 chunks. The peak resident set is that of this process (``ru_maxrss``), the
first run's kernel compilation included unless the kernels are cached.

    python benchmarks/bench_chunked_batches.py [--trials 1000] [--iterations 20] [--json F]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

import omniservo
from omniservo.geometry import matrix_to_pose
from omniservo.runner import max_batch
from omniservo.scenarios.build import initial_matrix


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="comport-generalised-sphere")
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--json", type=Path, help="also write the measurements here")
    args = ap.parse_args()
    sc = omniservo.load_scenario(args.scenario, [f"simulation.iterations={args.iterations}"])
    rng = np.random.default_rng(0)
    scale = np.array([0.05] * 3 + [0.05] * 3)
    initial = matrix_to_pose(initial_matrix(sc)) + rng.normal(size=(args.trials, 6)) * scale
    per_pass = max_batch(sc, "final")
    start = time.perf_counter()
    out = omniservo.simulate(sc, initial, record="final")
    wall = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    reasons, counts = np.unique(out.stop_reason, return_counts=True)
    summary = {
        "scenario": args.scenario,
        "trials": args.trials,
        "iterations": args.iterations,
        "trials_per_pass": per_pass,
        "chunks": -(-args.trials // per_pass),
        "wall_s": round(wall, 2),
        "peak_rss_mb": round(peak_mb, 1),
        "stop_reasons": {str(r): int(c) for r, c in zip(reasons, counts, strict=True)},
    }
    json.dump(summary, sys.stdout, indent=1)
    print()
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
