"""Speed of the classical 4-point IBVS loop against ViSP's, as ratios measured side by side.

ViSP's loop is ``shared/bench/visp/ibvs4.cpp`` (vpServo + vpSimulatorCamera). Rounds
alternate ViSP and omniservo so both see the same machine load; the ratios are per round,
and the report gives their median and range.

    python benchmarks/bench_ibvs.py                       # builds ViSP's binary if needed
    python benchmarks/bench_ibvs.py --visp /tmp/visp-bench/ibvs4 --rounds 7 --batch 20000
    python benchmarks/bench_ibvs.py --plucker --invariants   # also the ray and invariant schemes

Measures (per round):
- ViSP: microseconds per iteration of one run (``ibvs4 REPS 150``);
- single: microseconds per iteration of one omniservo run of the same scenario;
- batch: microseconds per trial-iteration of a lock-step batch of B perturbed trials.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from omniservo import load_scenario, simulate

HERE = Path(__file__).resolve().parent
SCENARIO = HERE.parent / "tests" / "data" / "visp_ibvs4.toml"
BENCH_DIR = HERE.parent.parent / "shared" / "bench" / "visp"


def find_visp(explicit: str | None) -> Path | None:
    """The ibvs4 binary: given, already built in /tmp/visp-bench, or built now."""
    if explicit:
        return Path(explicit)
    built = Path("/tmp/visp-bench/ibvs4")
    if built.exists():
        return built
    script = BENCH_DIR / "build.sh"
    if script.exists() and shutil.which("pkg-config"):
        res = subprocess.run(["bash", str(script), "/tmp/visp-bench"], capture_output=True, text=True)
        if res.returncode == 0 and built.exists():
            return built
        sys.stderr.write(res.stderr)
    return None


def visp_us_per_iter(binary: Path, reps: int) -> float:
    res = subprocess.run([str(binary), str(reps), "150"], capture_output=True, text=True, check=True)
    match = re.search(r"us_per_iter=([0-9.eE+-]+)", res.stderr)
    if not match:
        raise RuntimeError(f"unexpected ViSP output: {res.stderr!r}")
    return float(match.group(1))


def single_us_per_iter(scenario, runs: int) -> float:
    t0 = time.perf_counter()
    for _ in range(runs):
        r = simulate(scenario)
    elapsed = time.perf_counter() - t0
    return elapsed / (runs * int(r.iterations[0])) * 1e6


def batch_us_per_trial_iter(scenario, initial: np.ndarray) -> float:
    t0 = time.perf_counter()
    r = simulate(scenario, initial, record_errors=False)
    elapsed = time.perf_counter() - t0
    return elapsed / float(r.iterations.sum()) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--visp", help="path of ViSP's ibvs4 binary (default: build it)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--batch", type=int, default=20_000, help="trials in the batch")
    ap.add_argument("--batch-iterations", type=int, default=50)
    ap.add_argument("--single-runs", type=int, default=20)
    ap.add_argument("--visp-reps", type=int, default=300)
    ap.add_argument("--json", type=Path, help="also write the measurements here")
    ap.add_argument(
        "--invariants",
        action="store_true",
        help="also time the invariants scheme (tahri-rotation, N = 5) in the batch",
    )
    ap.add_argument(
        "--plucker",
        action="store_true",
        help="also time the Plücker-ray scheme (comport-nonoverlapping-stereo, 4 rays) in the batch",
    )
    args = ap.parse_args()

    visp = find_visp(args.visp)
    single_sc = load_scenario(SCENARIO)
    batch_sc = load_scenario(SCENARIO, [f"simulation.iterations={args.batch_iterations}"])
    rng = np.random.default_rng(0)
    base = simulate(single_sc).poses[0, 0]
    initial = (
        base + np.c_[rng.uniform(-0.03, 0.03, (args.batch, 3)), rng.uniform(-0.05, 0.05, (args.batch, 3))]
    )
    simulate(batch_sc, initial[:10])  # compile and warm up

    extras = {}  # name -> (scenario, initial poses, target speed-up over ViSP)
    for name, builtin, target, wanted in (
        ("invariants", "tahri-rotation", 3.0, args.invariants),
        ("plucker", "comport-nonoverlapping-stereo", 5.0, args.plucker),
    ):
        if not wanted:
            continue
        sc = load_scenario(
            builtin, [f"simulation.iterations={args.batch_iterations}", "simulation.noise_px=0"]
        )
        start = simulate(sc).poses[0, 0]
        init = (
            start
            + np.c_[rng.uniform(-0.02, 0.02, (args.batch, 3)), rng.uniform(-0.05, 0.05, (args.batch, 3))]
        )
        simulate(sc, init[:10])  # compile and warm up
        extras[name] = (sc, init, target)

    rows = []
    for i in range(args.rounds):
        v = visp_us_per_iter(visp, args.visp_reps) if visp else float("nan")
        s = single_us_per_iter(single_sc, args.single_runs)
        b = batch_us_per_trial_iter(batch_sc, initial)
        row = {"visp_us": v, "single_us": s, "batch_us": b}
        line = (
            f"round {i + 1}: ViSP {v:7.2f} us/iter | single {s:7.2f} us/iter ({s / v:5.2f}x ViSP) | "
            f"batch {b:6.3f} us/trial-iter ({v / b:6.1f}x faster than ViSP)"
        )
        for name, (sc, init, _) in extras.items():
            row[f"{name}_batch_us"] = t = batch_us_per_trial_iter(sc, init)
            line += f" | {name} batch {t:6.3f} us ({v / t:5.1f}x)"
        rows.append(row)
        print(line, flush=True)

    single_ratio = [r["single_us"] / r["visp_us"] for r in rows]
    batch_speedup = [r["visp_us"] / r["batch_us"] for r in rows]
    summary = {
        "visp_binary": str(visp) if visp else None,
        "batch_trials": args.batch,
        "rounds": rows,
        "single_over_visp_median": statistics.median(single_ratio),
        "single_over_visp_range": [min(single_ratio), max(single_ratio)],
        "batch_speedup_over_visp_median": statistics.median(batch_speedup),
        "batch_speedup_over_visp_range": [min(batch_speedup), max(batch_speedup)],
    }
    print(
        f"single run: {summary['single_over_visp_median']:.2f}x ViSP's time per iteration (median; "
        f"range {min(single_ratio):.2f}-{max(single_ratio):.2f}); target <= 10x"
    )
    print(
        f"batch of {args.batch}: {summary['batch_speedup_over_visp_median']:.1f}x faster per trial-iteration "
        f"than ViSP per iteration (median; range {min(batch_speedup):.1f}-{max(batch_speedup):.1f}); "
        f"target >= 20x"
    )
    for name, (sc, _, target) in extras.items():
        speedup = [r["visp_us"] / r[f"{name}_batch_us"] for r in rows]
        summary[f"{name}_batch_speedup_over_visp_median"] = statistics.median(speedup)
        summary[f"{name}_batch_speedup_over_visp_range"] = [min(speedup), max(speedup)]
        print(
            f"{name} scheme ({sc.name}), batch of {args.batch}: {statistics.median(speedup):.1f}x faster "
            f"per trial-iteration than ViSP per iteration (median; range {min(speedup):.1f}-"
            f"{max(speedup):.1f}); target >= {target:g}x"
        )
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    if not visp:
        print("ViSP binary not found: apt-get install -y libvisp-dev, then rerun (ratios are NaN)")


if __name__ == "__main__":
    main()
