"""Clusters that fail a sweep: a listener at ``--scheduler`` that never answers or answers with
garbage (on 127.0.0.1, stopped by the test), and a real cluster whose every worker dies
mid-sweep. Each is one line naming ``--scheduler`` within a bounded time, never a hang."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

import omniservo
from omniservo.cli import app
from omniservo.sweeps import driver
from omniservo.sweeps.driver import CONNECT_TIMEOUT_S, SchedulerError, execute
from omniservo.sweeps.plan import make_plan
from tests.sweeps.conftest import SCENARIO, SWEEP, VARIANTS
from tests.sweeps.test_scheduler import ROOT, cluster  # noqa: F401 — the fixture

SRC = str(Path(omniservo.__file__).resolve().parents[1])  # the sources under test
GARBAGE = b"\x00\x00\x00\x00\x00\x00\x00\x05" + b"\xff" * 56  # a frame count no message has


class _Listener:
    """A TCP listener on 127.0.0.1 that accepts every connection and then either says nothing
    (``garbage = None``) or sends ``garbage`` over and over, until :meth:`stop`."""

    def __init__(self, garbage: bytes | None) -> None:
        self.garbage = garbage
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.done = threading.Event()
        self.conns: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        deadline = time.monotonic() + 120  # stops by itself even if the test does not
        while not self.done.is_set() and time.monotonic() < deadline:
            try:
                conn, _ = self.sock.accept()
                self.conns.append(conn)
            except OSError:
                pass
            for conn in self.conns:
                if self.garbage is not None:
                    try:
                        conn.setblocking(False)
                        conn.send(self.garbage)
                    except OSError:
                        pass

    def stop(self) -> None:
        self.done.set()
        self.thread.join(5)
        for conn in self.conns:
            conn.close()
        self.sock.close()


@pytest.fixture(params=[None, GARBAGE], ids=["silent", "garbage"])
def listener(request: pytest.FixtureRequest) -> Iterator[_Listener]:
    import distributed  # noqa: F401 — imported before the clock starts

    lst = _Listener(request.param)
    try:
        yield lst
    finally:
        lst.stop()


class _HangError(Exception):
    pass


@contextlib.contextmanager
def _alarm(seconds: float) -> Iterator[None]:
    """Interrupt a call of the main thread that takes longer than ``seconds`` (a hang)."""

    def ring(signum: int, frame: object) -> None:
        raise _HangError

    previous = signal.signal(signal.SIGALRM, ring)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _args(out: Path, *extra: str) -> list[str]:
    args = ["sweep", SCENARIO, "--out", str(out), *extra]
    for item in [*SWEEP, "sweep.trials=4"]:
        args += ["--set", item]
    return args


def test_a_listener_that_is_no_scheduler_is_a_one_line_error_within_seconds(
    listener: _Listener, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    start = time.monotonic()
    with _alarm(3 * CONNECT_TIMEOUT_S + 30):
        result = CliRunner().invoke(app, _args(out, "--scheduler", listener.address))
    assert not isinstance(result.exception, _HangError), f"no answer after {time.monotonic() - start:.0f} s"
    assert time.monotonic() - start < 2 * CONNECT_TIMEOUT_S + 5
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: --scheduler " + listener.address), lines
    assert "no Dask scheduler answered within 5 s" in lines[0], lines
    assert not out.exists()


def test_sigint_while_waiting_for_a_silent_listener_is_one_line(tmp_path: Path) -> None:
    lst = _Listener(None)
    script = (
        "import sys, omniservo.cli, distributed\n"
        "print('ready', flush=True)\n"
        f"sys.argv = ['omniservo', *{_args(tmp_path / 'out', '--scheduler', lst.address)!r}]\n"
        "omniservo.cli.main()\n"
    )
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=ROOT
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline() == b"ready\n"
        deadline = time.monotonic() + 60
        while len(lst.conns) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)  # the address checked, then a Dask connection waiting for an answer
        assert len(lst.conns) >= 2, lst.conns
        time.sleep(3.0)  # within the 5 s the answer may take
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        lst.stop()
    lines = [line for line in err.decode().splitlines() if line.strip()]
    assert proc.returncode == 130, lines
    assert len(lines) == 1 and lines[0].startswith("interrupted by SIGINT"), lines


def test_every_worker_killed_mid_sweep_is_a_one_line_error(
    cluster: tuple[str, list[subprocess.Popen[bytes]]],  # noqa: F811 — the fixture
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    address, procs = cluster
    host, port = address[len("tcp://") :].split(":")
    deadline = time.monotonic() + 120  # a scheduler starting on a loaded machine
    while True:
        try:
            socket.create_connection((host, int(port)), timeout=1).close()
            break
        except OSError:
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.5)
    monkeypatch.setattr(driver, "WORKER_TIMEOUT_S", 3.0)
    plan = make_plan(SCENARIO, [*SWEEP, "sweep.trials=400", "sweep.chunk=10"], VARIANTS)
    killed: list[float] = []

    def progress(done: int, total: int, converged: int, rows: int) -> None:
        if done >= 10 and not killed:
            for p in procs[1:]:
                p.send_signal(signal.SIGKILL)
            killed.append(time.monotonic())

    outcome: list[BaseException | None] = []

    def go() -> None:
        try:
            execute(plan, tmp_path / "out", scheduler=address, progress=progress)
            outcome.append(None)
        except BaseException as exc:
            outcome.append(exc)

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    thread.join(240)
    assert killed, f"no chunk finished ({outcome})"
    assert outcome, f"still waiting {time.monotonic() - killed[0]:.0f} s after every worker was killed"
    exc = outcome[0]
    assert isinstance(exc, SchedulerError), exc
    message = str(exc)
    assert "\n" not in message and message.startswith(f"--scheduler {address}: every worker left"), message
    assert "within 3 s" in message and f"dask worker {address}" in message, message
    assert time.monotonic() - killed[0] < 3.0 + 2 * CONNECT_TIMEOUT_S + 10
    assert list((tmp_path / "out" / "results").glob("chunk-*.parquet"))  # the chunks done are kept
