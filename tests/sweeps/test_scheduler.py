"""A sweep on an existing cluster: a real ``dask scheduler`` and two ``dask worker``
processes on localhost; one worker is killed mid-sweep and the dataset still comes out
complete and equal to a sweep run in one process. An unreachable scheduler is a one-line
error within seconds."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from omniservo import load_sweep
from omniservo.cli import app
from omniservo.sweeps.driver import CONNECT_TIMEOUT_S, execute
from omniservo.sweeps.plan import make_plan
from tests.sweeps.conftest import SCENARIO, SWEEP, VARIANTS, assert_same_rows

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _dask(*args: str) -> list[str]:
    """The ``dask`` command of this interpreter's environment."""
    exe = BIN / "dask"
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "dask", *args]


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[tuple[str, list[subprocess.Popen[bytes]]]]:
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    env["NUMBA_NUM_THREADS"] = "1"
    env["DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED"] = "False"
    log = (tmp_path / "cluster.log").open("wb")
    procs = [
        subprocess.Popen(
            _dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"),
            env=env, stdout=log, stderr=log,
        )
    ]  # fmt: skip
    for _ in range(2):
        procs.append(
            subprocess.Popen(
                _dask("worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard"),
                env=env, stdout=log, stderr=log, cwd=tmp_path,
            )
        )  # fmt: skip
    try:
        yield address, procs
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        log.close()


def test_a_worker_killed_mid_sweep_costs_only_its_chunk(
    cluster: tuple[str, list[subprocess.Popen[bytes]]], tmp_path: Path
) -> None:
    address, procs = cluster
    overrides = [*SWEEP, "sweep.trials=120", "sweep.chunk=10"]
    plan = make_plan(SCENARIO, overrides, VARIANTS)
    killed: list[int] = []

    def progress(done: int, total: int, converged: int, rows: int) -> None:
        if done >= 20 and not killed:  # two chunks in: the workers are busy with others
            procs[1].send_signal(signal.SIGKILL)
            killed.append(done)

    run = execute(plan, tmp_path / "out", scheduler=address, progress=progress)
    assert killed and killed[0] < 120
    assert procs[1].wait(timeout=10) == -signal.SIGKILL and procs[2].poll() is None
    assert sorted(run.computed) == list(range(12))
    reference = tmp_path / "reference"
    execute(plan, reference, workers=0)
    assert_same_rows(load_sweep(tmp_path / "out"), load_sweep(reference))


def test_an_unreachable_scheduler_is_a_one_line_error_within_seconds(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{_free_port()}"
    args = ["sweep", SCENARIO, "--out", str(tmp_path / "out"), "--scheduler", address]
    for item in [*SWEEP, "sweep.trials=4"]:
        args += ["--set", item]
    start = time.monotonic()
    result = CliRunner().invoke(app, args)
    assert time.monotonic() - start < 3 * CONNECT_TIMEOUT_S
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "no Dask scheduler answered" in lines[0] and address in lines[0], result.output
