"""Overhead, scaling and memory of ``omniservo sweep`` against outcome-only ``simulate``.

The study is 4-point IBVS (``ibvs-perspective``) from poses within 0.2 m and 40° of the
desired one, every feature visible at the start, with the default chunk (1000 trials):

- baseline: ``simulate(sc, poses, trial_ids=ids, record="final")`` of the same trials in this
  process, chunk by chunk (the same batches the workers run), after a warm-up;
- sweep: ``execute`` on a ``LocalCluster`` of 1, then 2 worker processes, wall time from the
  call to the last chunk written (cluster start included) and the steady rate (from the
  first chunk written to the last);
- memory: the peak resident set of each worker process (psutil, sampled after every chunk).

Rounds alternate baseline and sweeps so both see the same machine load; ratios are per round.

    python benchmarks/bench_sweep.py                      # 20 000 trials, 1 and 2 workers
    python benchmarks/bench_sweep.py --trials 100000 --workers 1 --rounds 1
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from omniservo import load_scenario, simulate
from omniservo.sweeps.driver import execute
from omniservo.sweeps.plan import make_plan
from omniservo.sweeps.sampling import initial_poses

HERE = Path(__file__).resolve().parent
STUDY = [
    "sweep.translation_m=[0.0, 0.2]",
    "sweep.rotation_deg=[0.0, 40.0]",
    "sweep.require_visible=true",
    "sweep.seed=1",
]


def baseline(trials: int, chunk: int) -> float:
    """Seconds to sample and simulate the trials in this process, chunk by chunk."""
    sc = load_scenario("ibvs-perspective", [*STUDY, f"sweep.trials={trials}", f"sweep.chunk={chunk}"])
    start = time.perf_counter()
    for lo in range(0, trials, chunk):
        ids = np.arange(lo, min(lo + chunk, trials))
        simulate(sc, initial_poses(sc, ids).poses, trial_ids=ids, record="final")
    return time.perf_counter() - start


def swept(trials: int, chunk: int, workers: int) -> dict[str, float]:
    """One sweep on a local cluster: wall time, steady rate, peak worker RSS."""
    plan = make_plan("ibvs-perspective", STUDY, trials=trials, chunk=chunk)
    me = psutil.Process()
    peak: dict[int, int] = {}
    stamps: list[tuple[float, int]] = []

    def progress(done: int, total: int, converged: int, rows: int) -> None:
        stamps.append((time.perf_counter(), done))
        for child in me.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                peak[child.pid] = max(peak.get(child.pid, 0), child.memory_info().rss)

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        execute(plan, Path(tmp) / "sweep", workers=workers, progress=progress)
        wall = time.perf_counter() - start
    (t1, d1), (t2, d2) = stamps[1], stamps[-1]
    rss = sorted(peak.values())[-workers:]  # the workers are the largest children (nannies are small)
    return {
        "wall_s": wall,
        "steady_trials_per_s": (d2 - d1) / (t2 - t1) if t2 > t1 else float("nan"),
        "peak_worker_rss_mb": max(rss) / 2**20 if rss else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=20_000)
    ap.add_argument("--chunk", type=int, default=1000)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="Write the results here.")
    args = ap.parse_args()
    baseline(args.chunk, args.chunk)  # compile (or load) the kernels
    rounds = []
    for r in range(args.rounds):
        base = baseline(args.trials, args.chunk)
        row: dict[str, object] = {"baseline_s": base, "baseline_trials_per_s": args.trials / base}
        for w in args.workers:
            s = swept(args.trials, args.chunk, w)
            row[f"workers_{w}"] = {
                **s,
                "trials_per_s": args.trials / s["wall_s"],
                "ratio_to_baseline": base / s["wall_s"],
                "steady_ratio_to_baseline": s["steady_trials_per_s"] / (args.trials / base),
            }
        rounds.append(row)
        print(f"round {r}: {json.dumps(row, indent=1)}", file=sys.stderr)
    summary: dict[str, object] = {
        "trials": args.trials,
        "chunk": args.chunk,
        "cpus": os.cpu_count(),
        "rounds": rounds,
    }
    for w in args.workers:
        ratios = [float(rd[f"workers_{w}"]["ratio_to_baseline"]) for rd in rounds]  # type: ignore[index]
        steady = [float(rd[f"workers_{w}"]["steady_ratio_to_baseline"]) for rd in rounds]  # type: ignore[index]
        summary[f"workers_{w}_median_ratio"] = statistics.median(ratios)
        summary[f"workers_{w}_median_steady_ratio"] = statistics.median(steady)
    text = json.dumps(summary, indent=1)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
