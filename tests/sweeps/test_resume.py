"""Resuming: a sweep killed with SIGKILL and rerun computes only the missing chunks and ends
with the dataset of an uninterrupted sweep; other sweeps' folders are refused; nothing
half-written is read back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omniservo import load_sweep
from omniservo.errors import OmniservoError
from omniservo.sweeps import dataset
from omniservo.sweeps.driver import execute
from omniservo.sweeps.ledger import LEDGER
from omniservo.sweeps.plan import make_plan
from omniservo.sweeps.state import StateError
from tests.sweeps.conftest import SCENARIO, SWEEP, VARIANTS, assert_same_rows

ROOT = Path(__file__).resolve().parents[2]
LONG = [*SWEEP, "sweep.trials=400", "sweep.chunk=10"]


def _cli(out: Path, *extra: str) -> list[str]:
    args = [
        sys.executable,
        "-c",
        "from omniservo.cli import main; main()",
        "sweep",
        SCENARIO,
        "--out",
        str(out),
    ]
    for item in LONG:
        args += ["--set", item]
    for v in VARIANTS:
        args += ["--variant", v]
    return [*args, "--workers", "0", "-q", *extra]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_sigkill_then_rerun_computes_only_the_missing_chunks(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cli(out), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    results = out / "results"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if results.is_dir() and len(list(results.glob("chunk-*.parquet"))) >= 3:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the sweep ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    before = {p.name: p.stat().st_mtime_ns for p in results.glob("chunk-*.parquet")}
    assert 3 <= len(before) < 40
    with pytest.raises(OmniservoError, match="unfinished"):
        load_sweep(out)
    partial = load_sweep(out, partial=True)
    assert partial.num_rows == 2 * 10 * len(before)

    plan = make_plan(SCENARIO, LONG, VARIANTS)
    run = execute(plan, out, workers=0)
    assert set(run.reused) == {int(name[6:12]) for name in before}
    assert sorted(run.computed + run.reused) == list(range(40))
    after = {p.name: p.stat().st_mtime_ns for p in results.glob("chunk-*.parquet")}
    assert all(after[name] == t for name, t in before.items())  # finished chunks untouched
    assert not list(results.glob(".chunk-*"))  # no temporary file left
    state = json.loads((out / "sweep.json").read_text())
    assert state["complete"]
    ledger = [json.loads(line) for line in (out / LEDGER).read_text().splitlines()[1:]]
    assert sorted(r["chunk"] for r in ledger) == list(range(40))

    reference = tmp_path / "whole"
    execute(plan, reference, workers=0)
    assert_same_rows(load_sweep(out), load_sweep(reference))

    # the same command again computes nothing
    again = subprocess.run(_cli(out), env=_env(), capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert {p.name: p.stat().st_mtime_ns for p in results.glob("chunk-*.parquet")} == after


def test_another_sweep_in_the_folder_is_refused_unless_forced(tmp_path: Path) -> None:
    small = [*SWEEP, "sweep.trials=8"]
    plan = make_plan(SCENARIO, small)
    execute(plan, tmp_path, workers=0)
    kept = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "results").iterdir()}
    changed = make_plan(SCENARIO, [*small, "control.gain=0.9"])
    with pytest.raises(StateError, match=r"holds another sweep \(the scenario differs") as exc:
        execute(changed, tmp_path, workers=0)
    assert "\n" not in str(exc.value)
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "results").iterdir()} == kept
    with pytest.raises(StateError, match=r"holds another sweep \(the chunk size differs"):
        execute(make_plan(SCENARIO, small, chunk=3), tmp_path, workers=0)
    run = execute(changed, tmp_path, workers=0, force=True)
    assert run.reused == () and run.computed == (0,)
    assert json.loads((tmp_path / "sweep.json").read_text())["fingerprint"] == changed.fingerprint


def test_a_folder_that_is_no_sweep_is_refused(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    plan = make_plan(SCENARIO, [*SWEEP, "sweep.trials=8"])
    with pytest.raises(StateError, match="not empty and not a sweep folder"):
        execute(plan, tmp_path, workers=0)
    (tmp_path / "sweep.json").write_text('{"format": "something else"}')
    with pytest.raises(StateError, match="not an omniservo sweep state file"):
        execute(plan, tmp_path, workers=0)
    assert not (tmp_path / "results").exists()


def test_nothing_half_written_is_read_back(tmp_path: Path) -> None:
    plan = make_plan(SCENARIO, [*SWEEP, "sweep.trials=16"])
    execute(plan, tmp_path, workers=0)
    results = tmp_path / "results"
    whole = load_sweep(tmp_path)
    # an interrupted write leaves a hidden temporary: never read, removed on the next run
    (results / ".chunk-000001.parquet.abc123").write_bytes(b"PAR1 half a file")
    assert_same_rows(load_sweep(tmp_path), whole)
    execute(plan, tmp_path, workers=0)
    assert not list(results.glob(".chunk-*"))
    # a chunk file that is not this sweep's complete chunk is refused, not read
    (results / "chunk-000001.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(dataset.DatasetError, match=r"chunk-000001\.parquet: damaged, 15 bytes where"):
        load_sweep(tmp_path)
    other = make_plan(SCENARIO, [*SWEEP, "sweep.trials=16", "sweep.seed=99"])
    dataset.write_chunk(tmp_path, 1, whole.slice(0, 8), other.fingerprint)
    with pytest.raises(dataset.DatasetError, match="written by another sweep"):
        load_sweep(tmp_path)


def test_ctrl_c_keeps_the_finished_chunks_and_says_so(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(_cli(out), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = out / "results"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if results.is_dir() and len(list(results.glob("chunk-*.parquet"))) >= 2:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted by SIGINT: ") and "chunks kept in" in lines[0]
    kept = {p.name: p.stat().st_mtime_ns for p in results.glob("chunk-*.parquet")}
    run = execute(make_plan(SCENARIO, LONG, VARIANTS), out, workers=0)
    assert len(run.reused) == len(kept) and len(run.computed) == 40 - len(kept)
    assert all(
        p.stat().st_mtime_ns == kept[p.name] for p in results.glob("chunk-*.parquet") if p.name in kept
    )
