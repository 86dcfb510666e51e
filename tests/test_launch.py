"""A signal while the ``omniservo`` command is still importing the package is one line and exit
128 + the signal, as once the command runs; importing the package as a library leaves the
signal handlers alone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import omniservo
from omniservo._launch import launched_as_command

SRC = str(Path(omniservo.__file__).resolve().parents[1])  # the sources under test
PY = sys.executable


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        ([PY, "-m", "omniservo", "sweep", "x"], True),
        ([PY, "-X", "importtime", "-u", "-m", "omniservo"], True),
        ([PY, "/venv/bin/omniservo", "run", "ibvs-perspective"], True),
        ([PY, "-m", "pytest", "tests"], False),
        ([PY, "-c", "import omniservo", "-m", "omniservo"], False),
        ([PY, "/venv/bin/dask", "worker", "tcp://127.0.0.1:8786"], False),
        ([PY, "-c", "from multiprocessing.spawn import spawn_main", "--multiprocessing-fork"], False),
        ([PY, "script.py", "omniservo"], False),
        ([PY], False),
    ],
)
def test_the_command_is_told_from_other_programs(argv: list[str], expected: bool) -> None:
    assert launched_as_command(argv) is expected


SLOW_IMPORT = """
import importlib.abc, sys, time

class Slow(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "omniservo.cameras":  # well inside the package's import
            print("importing", flush=True)
            time.sleep(60)
        return None

sys.meta_path.insert(0, Slow())
from omniservo.cli import main
main()
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_during_the_command_s_imports_is_one_line(tmp_path: Path, signum: int) -> None:
    script = tmp_path / "omniservo"  # named as the console script
    script.write_text(SLOW_IMPORT)
    env = {**os.environ, "PYTHONPATH": SRC}
    args = [PY, str(script), "sweep", "ibvs-perspective", "--out", str(tmp_path / "out"), "--trials", "4"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == b"importing\n"
        start = time.monotonic()
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert time.monotonic() - start < 10
    lines = [line for line in err.decode().splitlines() if line.strip()]
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, (proc.returncode, lines)
    assert lines == [f"interrupted by {name}: nothing was written; any earlier outputs are unchanged"]
    assert not (tmp_path / "out").exists()


def test_importing_the_package_leaves_the_signal_handlers_alone() -> None:
    code = (
        "import signal, omniservo; print(signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, "
        "signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    )
    env = {**os.environ, "PYTHONPATH": SRC}
    out = subprocess.run([PY, "-c", code], capture_output=True, text=True, env=env, timeout=300, check=True)
    assert out.stdout.split() == ["True", "True"], out.stdout
