"""A signal while a sweep's local cluster starts: one line, exit 128 + the signal, the cluster
closed (no traceback from Dask's exit hook on half-started workers)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import omniservo

SRC = str(Path(omniservo.__file__).resolve().parents[1])  # the sources under test

DURING_START = """
import os, signal, sys, threading
import distributed
import omniservo.cli

real = distributed.LocalCluster

def starting(*args, **kwargs):
    # the signal arrives while the worker processes start (that takes seconds)
    threading.Timer(0.5, os.kill, (os.getpid(), signal.{name})).start()
    return real(*args, **kwargs)

if __name__ == "__main__":  # not in the spawned worker processes, which import this file
    distributed.LocalCluster = starting
    sys.argv = ["omniservo", "sweep", "ibvs-perspective", "--out", sys.argv[1], "--trials", "4",
                "--set", "sweep.rotation_deg=[0, 5]", "--workers", "1", "--quiet"]
    omniservo.cli.main()
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_the_local_cluster_starts_is_one_line(tmp_path: Path, signum: int) -> None:
    name = signal.Signals(signum).name
    script = tmp_path / "during_start.py"
    script.write_text(DURING_START.replace("{name}", name))
    env = {**os.environ, "PYTHONPATH": SRC}
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, str(script), str(out)], capture_output=True, text=True, env=env, timeout=300
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 128 + signum, (proc.returncode, lines)
    assert lines == [f"interrupted by {name}: nothing was written"], lines
    assert not out.exists()
