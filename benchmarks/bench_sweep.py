"""Overhead, scaling and memory of ``omniservo sweep`` against outcome-only ``simulate``.

The study is 4-point IBVS (``ibvs-perspective``) from poses within 0.2 m and 40° of the
desired one, every feature visible at the start, in chunks of the default 1000 trials.

On a shared machine the load changes from one minute to the next, so the sweep and its
baseline are measured in alternation, a few chunks at a time, on one running cluster:

- baseline: the same chunks' poses sampled and ``simulate(sc, poses, trial_ids=ids,
  record="final")`` run in this process, chunk by chunk;
- sweep: ``execute`` of those chunks (sampling, simulation, Arrow rows, Parquet files,
  ``sweep.json``) on a ``LocalCluster`` of 1 (then 2) worker processes, started once as
  ``omniservo sweep`` starts it;
- fixed cost: starting the cluster and the first chunk on a fresh worker (imports and
  compiled kernels loaded from the cache), paid once per sweep;
- memory: the peak resident set of each worker process (psutil), after every round, while
  the trials it has run grow.

    python benchmarks/bench_sweep.py                          # 1 and 2 workers, 4 rounds
    python benchmarks/bench_sweep.py --workers 1 --rounds 8 --chunks 4
    python benchmarks/bench_sweep.py --workers 1 --rounds 0 --memory 60000   # RSS over a long sweep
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
from omniservo.sweeps.driver import _client, execute
from omniservo.sweeps.plan import make_plan
from omniservo.sweeps.sampling import initial_poses

STUDY = [
    "sweep.translation_m=[0.0, 0.2]",
    "sweep.rotation_deg=[0.0, 40.0]",
    "sweep.require_visible=true",
]


def study(seed: int, trials: int, chunk: int) -> list[str]:
    return [*STUDY, f"sweep.seed={seed}", f"sweep.trials={trials}", f"sweep.chunk={chunk}"]


def baseline(seed: int, trials: int, chunk: int) -> float:
    """Seconds to sample and simulate the trials in this process, chunk by chunk."""
    sc = load_scenario("ibvs-perspective", study(seed, trials, chunk))
    start = time.perf_counter()
    for lo in range(0, trials, chunk):
        ids = np.arange(lo, min(lo + chunk, trials))
        simulate(sc, initial_poses(sc, ids).poses, trial_ids=ids, record="final")
    return time.perf_counter() - start


def worker_rss_mb() -> list[float]:
    """Resident set (MB) of this process's child processes, largest first."""
    out = []
    for child in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.Error):
            out.append(child.memory_info().rss / 2**20)
    return sorted(out, reverse=True)


def measure(workers: int, rounds: int, chunks: int, chunk: int) -> dict[str, object]:
    trials = chunks * chunk
    start = time.perf_counter()
    with _client(None, workers) as client, tempfile.TemporaryDirectory() as tmp:
        address = client.scheduler.address
        warm = make_plan("ibvs-perspective", study(0, workers * chunk, chunk))
        execute(warm, Path(tmp) / "warm", scheduler=address)  # every worker's first chunk
        fixed = time.perf_counter() - start
        rows = []
        for r in range(rounds):
            seed = 100 + r
            base = baseline(seed, trials, chunk)
            plan = make_plan("ibvs-perspective", study(seed, trials, chunk))
            t0 = time.perf_counter()
            execute(plan, Path(tmp) / f"round-{r}", scheduler=address)
            swept = time.perf_counter() - t0
            rss = worker_rss_mb()[:workers]
            rows.append(
                {
                    "baseline_trials_per_s": trials / base,
                    "sweep_trials_per_s": trials / swept,
                    "ratio": base / swept,
                    "worker_rss_mb": rss,
                    "trials_per_worker_so_far": (r + 1) * trials / workers,
                }
            )
            print(f"workers {workers} round {r}: {json.dumps(rows[-1])}", file=sys.stderr)
    ratios = [float(row["ratio"]) for row in rows]  # type: ignore[arg-type]
    base_rate = statistics.median(float(row["baseline_trials_per_s"]) for row in rows)  # type: ignore[arg-type]
    sweep_rate = statistics.median(float(row["sweep_trials_per_s"]) for row in rows)  # type: ignore[arg-type]
    projected = {
        str(n): (n / base_rate) / (n / sweep_rate + fixed) for n in (10_000, 100_000, 1_000_000)
    }  # ratio of a whole sweep of n trials, the fixed cost included
    return {
        "workers": workers,
        "fixed_cost_s": fixed,
        "median_ratio": statistics.median(ratios),
        "min_ratio": min(ratios),
        "max_ratio": max(ratios),
        "projected_ratio_with_fixed_cost": projected,
        "peak_worker_rss_mb": max(max(row["worker_rss_mb"]) for row in rows),  # type: ignore[type-var, arg-type]
        "rounds": rows,
    }


def memory(trials: int, chunk: int) -> dict[str, object]:
    """One sweep of ``trials`` on one worker: the worker's resident set after every chunk."""
    plan = make_plan("ibvs-perspective", study(7, trials, chunk))
    samples: list[tuple[int, float]] = []

    def progress(done: int, total: int, converged: int, rows: int) -> None:
        rss = worker_rss_mb()
        if done and rss:
            samples.append((done, rss[0]))

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        execute(plan, Path(tmp) / "sweep", workers=1, progress=progress)
        wall = time.perf_counter() - start
    first, last = samples[0], samples[-1]
    slope = (last[1] - samples[len(samples) // 2][1]) / max(last[0] - samples[len(samples) // 2][0], 1)
    return {
        "trials": trials,
        "wall_s": wall,
        "rss_mb_after_first_chunk": first[1],
        "rss_mb_at_end": last[1],
        "peak_rss_mb": max(v for _, v in samples),
        "growth_mb_per_1000_trials_second_half": 1000 * slope,
        "samples": samples[:: max(len(samples) // 20, 1)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--chunk", type=int, default=1000)
    ap.add_argument("--chunks", type=int, default=2, help="Chunks per round (per worker count).")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument(
        "--memory", type=int, default=0, help="Also one sweep of this many trials, RSS per chunk."
    )
    ap.add_argument("--json", type=Path, default=None, help="Write the results here.")
    args = ap.parse_args()
    baseline(0, args.chunk, args.chunk)  # compile (or load) the kernels
    results = {"cpus": os.cpu_count(), "chunk": args.chunk}
    for w in args.workers if args.rounds > 0 else []:
        results[f"workers_{w}"] = measure(w, args.rounds, args.chunks * w, args.chunk)
    if args.memory:
        results["memory"] = memory(args.memory, args.chunk)
    text = json.dumps(results, indent=1)
    print(text)
    if args.json is not None:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
