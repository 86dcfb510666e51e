"""Every row of the speed targets in one run, as ratios against ViSP's ``ibvs4`` measured in the
same run (rounds alternate ViSP and omniservo, so both see the same machine load).

    python benchmarks/bench_targets.py                        # all rows, 3 rounds
    python benchmarks/bench_targets.py --rounds 5 --json benchmarks/results-targets.json
    python benchmarks/bench_targets.py --base HEAD~3          # full-record A/B against a commit
    python benchmarks/bench_targets.py --no-memory            # skip the 100,000-trial memory run

Rows (per round, medians reported):

- outcome-only batches (``record="final"``, noise off) of 2,000 and 20,000 trials of each
  built-in scheme: microseconds per trial-iteration, and ViSP's per-iteration time over it
  (the speed-up; target ≥ 30× for 4-point IBVS, ≥ 10× sphere IBVS / invariants / Plücker,
  ≥ 5× homography);
- one iteration of a single run (``simulate`` of one trial: a 1,100-iteration run less a
  100-iteration one, over the iterations between, so the set-up cancels; long enough that a
  fused run's microsecond iterations stand above the set-up's jitter) and one
  ``Servo.step(pixels)``, in microseconds and over ViSP's per-iteration time (targets: ≤ 3×
  ViSP for 4-point IBVS, ≤ 50 µs for every scheme);
- full-record batches (``record="full"``) of 20,000 4-point IBVS trials, this tree against
  ``--base`` (a commit, checked out into a temporary folder), in subprocesses alternating;
- memory: the peak resident size (``ru_maxrss``) of a subprocess running an outcome-only batch
  of 100,000 trials × 1,000 iterations of 4-point IBVS (target < 1 GB).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench_ibvs import find_visp, visp_us_per_iter  # the same ViSP binary and timing

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SCENARIO_IBVS4 = ROOT / "tests" / "data" / "visp_ibvs4.toml"

# (row name, scenario, speed-up target of the outcome-only batch of 20,000)
SCHEMES = (
    ("4-point IBVS", str(SCENARIO_IBVS4), 30.0),
    ("sphere IBVS", "ibvs-sphere-parabolic", 10.0),
    ("homography", "benhimane-parabolic", 5.0),
    ("invariants", "tahri-rotation", 10.0),
    ("Plücker", "comport-nonoverlapping-stereo", 10.0),
)
SINGLE_LIMIT_US = 50.0
SINGLE_SPAN = (100, 1100)  # iterations of the two single runs whose difference is timed
IBVS4_SINGLE_RATIO = 3.0
MEMORY_LIMIT_MB = 1024.0


def perturbed(base: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return base + np.c_[rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(-0.05, 0.05, (n, 3))]


class Row:
    """One scheme's scenarios, initial poses and servo, prepared (and compiled) once."""

    def __init__(self, name: str, scenario: str, target: float, iterations: int, batches: list[int]) -> None:
        from omniservo import load_scenario, simulate

        self.name, self.target = name, target
        quiet = ["simulation.noise_px=0"] if not scenario.endswith(".toml") else []
        self.batch_sc = load_scenario(scenario, [f"simulation.iterations={iterations}", *quiet])
        self.single_sc = load_scenario(scenario, ["simulation.iterations=100", *quiet])
        self.single_scs = [
            load_scenario(scenario, [f"simulation.iterations={k}", "simulation.stop_error=0", *quiet])
            for k in SINGLE_SPAN
        ]
        self.base = simulate(self.single_sc).poses[0, 0]
        self.initial = {b: perturbed(self.base, b) for b in batches}
        simulate(self.batch_sc, self.initial[batches[0]][:10], record="final")  # compile, warm up
        self.servo, self.pixels, self.servo_error = self._servo(scenario)

    def _servo(self, scenario: str) -> tuple[Any, Any, str]:
        from omniservo import Servo
        from omniservo.errors import OmniservoError
        from omniservo.geometry import camera_points, pose_to_matrix

        try:
            servo = Servo.from_scenario(self.single_sc)
        except OmniservoError as exc:  # e.g. a camera rig: the step API takes one camera
            return None, None, str(exc)
        wMc = pose_to_matrix(self.base)
        pixels = servo.camera.project(camera_points(wMc[None], servo.points_w))[0]
        servo.step(pixels)
        return servo, pixels, ""

    def batch_us(self, b: int) -> float:
        from omniservo import simulate

        t0 = time.perf_counter()
        out = simulate(self.batch_sc, self.initial[b], record="final")
        return (time.perf_counter() - t0) / float(out.iterations.sum()) * 1e6

    def single_us(self, runs: int) -> float:
        """One iteration of a single run: the time of a 1,100-iteration run less that of a
        100-iteration one, over the iterations between (the set-up cancels)."""
        from omniservo import simulate

        spans = []
        for _ in range(runs):
            t = []
            n = []
            for sc in self.single_scs:
                t0 = time.perf_counter()
                n.append(int(simulate(sc).iterations[0]))
                t.append(time.perf_counter() - t0)
            if n[1] > n[0]:
                spans.append((t[1] - t[0]) / (n[1] - n[0]) * 1e6)
        return statistics.median(spans) if spans else float("nan")

    def servo_us(self, steps: int) -> float:
        if self.servo is None:
            return float("nan")
        t0 = time.perf_counter()
        for _ in range(steps):
            self.servo.step(self.pixels)
        return (time.perf_counter() - t0) / steps * 1e6


_FULL_CHILD = """
import sys, time, numpy as np
from omniservo import load_scenario, simulate
sc = load_scenario(sys.argv[1], ["simulation.iterations=50"])
base = simulate(sc).poses[0, 0]
rng = np.random.default_rng(0)
n = int(sys.argv[2])
init = base + np.c_[rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(-0.05, 0.05, (n, 3))]
simulate(sc, init[:10])
simulate(sc, init[:5000])  # the threaded build too: no compilation in the timed run
t0 = time.perf_counter()
r = simulate(sc, init, record_errors=False)
print((time.perf_counter() - t0) / float(r.iterations.sum()) * 1e6)
"""

_MEMORY_CHILD = """
import resource, sys, time, numpy as np
from omniservo import load_scenario, simulate
sc = load_scenario(sys.argv[1], ["simulation.iterations=" + sys.argv[3]])
base = simulate(sc).poses[0, 0]
rng = np.random.default_rng(0)
n = int(sys.argv[2])
init = base + np.c_[rng.uniform(-0.02, 0.02, (n, 3)), rng.uniform(-0.05, 0.05, (n, 3))]
t0 = time.perf_counter()
out = simulate(sc, init, record="final")
dt = time.perf_counter() - t0
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, dt, int(out.iterations.sum()))
"""


def child(src: Path, code: str, *args: str) -> list[float]:
    env = dict(os.environ, PYTHONPATH=str(src))
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env)
    if res.returncode:
        raise RuntimeError(res.stderr[-2000:])
    return [float(v) for v in res.stdout.split()]


def base_tree(commit: str, into: Path) -> Path:
    """The ``src`` folder of ``commit``, exported into ``into``."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit, "src"], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into / "src"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} logical CPUs, load average {load:.1f} at the start"


def _no_nan(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _no_nan(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_no_nan(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--visp", help="path of ViSP's ibvs4 binary (default: find or build it)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batches", default="2000,20000", help="batch sizes, comma-separated")
    ap.add_argument("--iterations", type=int, default=50, help="iterations of the batches")
    ap.add_argument(
        "--single-runs", type=int, default=3, help="single-run pairs (50, 150 iterations) per round"
    )
    ap.add_argument("--servo-steps", type=int, default=200)
    ap.add_argument("--visp-reps", type=int, default=300)
    ap.add_argument("--base", help="commit to compare full-record batches against (default: none)")
    ap.add_argument("--memory", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--memory-trials", type=int, default=100_000)
    ap.add_argument("--memory-iterations", type=int, default=1000)
    ap.add_argument("--json", type=Path, help="also write the measurements here")
    args = ap.parse_args()
    batches = [int(b) for b in args.batches.split(",")]

    visp = find_visp(args.visp)
    if visp is None:
        print("ViSP binary not found: apt-get install -y libvisp-dev, then rerun (ratios are NaN)")
    rows = [Row(n, s, t, args.iterations, batches) for n, s, t in SCHEMES]
    rounds: list[dict[str, float]] = []
    for i in range(args.rounds):
        m: dict[str, float] = {"visp_us": visp_us_per_iter(visp, args.visp_reps) if visp else float("nan")}
        for row in rows:
            for b in batches:
                m[f"{row.name}|batch{b}"] = row.batch_us(b)
            m[f"{row.name}|single"] = row.single_us(args.single_runs)
            m[f"{row.name}|servo"] = row.servo_us(args.servo_steps)
        m["visp_us_after"] = visp_us_per_iter(visp, args.visp_reps) if visp else float("nan")
        rounds.append(m)
        print(
            f"round {i + 1}/{args.rounds}: ViSP {m['visp_us']:.2f} / {m['visp_us_after']:.2f} us/iter",
            flush=True,
        )

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rounds)

    def med_ratio(key: str, invert: bool) -> float:
        vals = [(r[key] / r["visp_us"]) if invert else (r["visp_us"] / r[key]) for r in rounds]
        return statistics.median(vals)

    summary: dict[str, Any] = {
        "machine": machine(),
        "visp_binary": str(visp) if visp else None,
        "visp_us_per_iteration": med("visp_us"),
        "batch_iterations": args.iterations,
        "rounds": rounds,
        "rows": [],
    }
    print(f"\nmachine: {summary['machine']}")
    print(
        f"ViSP ibvs4: {summary['visp_us_per_iteration']:.2f} us per iteration "
        f"(median of {args.rounds} rounds)\n"
    )
    head = "| scheme | " + " | ".join(f"batch {b:,} (µs, ×ViSP)" for b in batches)
    print(head + " | target | single run (µs, /ViSP) | Servo.step (µs) |")
    print("|" + "---|" * (len(batches) + 4))
    for row in rows:
        entry: dict[str, Any] = {
            "scheme": row.name,
            "scenario": row.batch_sc.name,
            "target_speedup": row.target,
        }
        cells = []
        for b in batches:
            us, sp = med(f"{row.name}|batch{b}"), med_ratio(f"{row.name}|batch{b}", False)
            entry[f"batch{b}_us"], entry[f"batch{b}_speedup"] = us, sp
            cells.append(f"{us:.3f} ({sp:.1f}×)")
        single, servo = med(f"{row.name}|single"), med(f"{row.name}|servo")
        entry.update(single_us=single, single_over_visp=med_ratio(f"{row.name}|single", True), servo_us=servo)
        big = entry[f"batch{batches[-1]}_speedup"]
        entry["batch_target_met"] = bool(big >= row.target)
        limit = (
            min(SINGLE_LIMIT_US, IBVS4_SINGLE_RATIO * med("visp_us"))
            if row.name == "4-point IBVS"
            else SINGLE_LIMIT_US
        )
        entry["single_target_us"] = limit
        entry["single_target_met"] = bool(single <= limit)
        entry["servo_target_met"] = bool(servo <= limit) if np.isfinite(servo) else None
        servo_cell = f"{servo:.1f}" if np.isfinite(servo) else "n/a (camera rig)"
        print(
            f"| {row.name} | "
            + " | ".join(cells)
            + f" | ≥ {row.target:g}× {'met' if entry['batch_target_met'] else 'MISSED'} | "
            f"{single:.1f} ({entry['single_over_visp']:.1f}×) | {servo_cell} |"
        )
        summary["rows"].append(entry)

    with tempfile.TemporaryDirectory() as tmp:
        here_src = ROOT / "src"
        if args.base:
            base_src = base_tree(args.base, Path(tmp))
            full = {"current": [], "base": []}
            for _ in range(args.rounds + 1):  # the first round fills the kernel caches: dropped
                full["current"] += child(here_src, _FULL_CHILD, str(SCENARIO_IBVS4), str(batches[-1]))
                full["base"] += child(base_src, _FULL_CHILD, str(SCENARIO_IBVS4), str(batches[-1]))
            full["current"], full["base"] = full["current"][1:], full["base"][1:]
            cur, old = statistics.median(full["current"]), statistics.median(full["base"])
            summary["full_record"] = {
                "base": args.base,
                "current_us": cur,
                "base_us": old,
                "ratio": cur / old,
            }
            print(
                f"\nfull-record batch of {batches[-1]:,} (4-point IBVS): {cur:.3f} us/trial-iter here, "
                f"{old:.3f} at {args.base} (ratio {cur / old:.2f}; target ≤ 1)"
            )
        if args.memory:
            rss, seconds, work = child(
                here_src,
                _MEMORY_CHILD,
                str(SCENARIO_IBVS4),
                str(args.memory_trials),
                str(args.memory_iterations),
            )
            summary["memory"] = {
                "trials": args.memory_trials,
                "iterations": args.memory_iterations,
                "max_rss_mb": rss,
                "seconds": seconds,
                "trial_iterations": work,
                "target_met": bool(rss < MEMORY_LIMIT_MB),
            }
            print(
                f"\nmemory: outcome-only batch of {args.memory_trials:,} × "
                f"{args.memory_iterations:,} iterations "
                f"(4-point IBVS): max RSS {rss:.0f} MB (target < {MEMORY_LIMIT_MB:.0f} MB), {seconds:.0f} s"
            )
    if args.json:  # NaN (a row not measured, e.g. Servo.step of a rig) as null: strict JSON
        args.json.write_text(json.dumps(_no_nan(summary), indent=2, allow_nan=False) + "\n")


if __name__ == "__main__":
    main()
