"""Faults around ``omniservo run``, in subprocesses on a small scenario: kill -9 and SIGTERM at
seeded random moments (start-up, simulation, writing), two runs into one folder at once, output
folders that cannot be written, and inputs too big to hold in memory.

The output folder is a transaction: after any fault it holds the complete earlier run, byte for
byte, or a complete new run — never a mix, never nothing.
"""

from __future__ import annotations

import json
import os
import random
import re
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fuzzing import message_problem, nonfinite_in, run_folder_problem

SCENARIO = "ibvs-perspective"
EARLIER = ["--set", "simulation.iterations=30"]
LATER = ["--set", "simulation.iterations=40"]  # a different run: its files differ from the earlier's
SLOW = ["--set", "simulation.iterations=150000", "--set", "simulation.stop_error=0"]  # runs for seconds
KILLS = 50
TERMS = 12
SEED = 16
STARTUP = 1.6
"""Seconds until the command's signal handlers are in place (the imports; measured: 1.5 s)."""


def _command(out: Path, *args: str) -> list[str]:
    return [
        sys.executable,
        "-c",
        "from omniservo.cli import main; main()",
        "run",
        SCENARIO,
        "--out",
        str(out),
        *args,
    ]


def _run(out: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(_command(out, *args), capture_output=True, text=True, timeout=timeout)


def _files(folder: Path) -> dict[str, bytes]:
    """The visible files of ``folder`` and their bytes (hidden names are staging or lock files)."""
    return {
        p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".")
    }


def folder_state(folder: Path, earlier: dict[str, bytes]) -> str:
    """``"earlier"`` (the earlier run intact), ``"new"`` (a complete other run) or what is wrong."""
    if not folder.is_dir():
        return "folder gone"
    now = _files(folder)
    if not now:
        return "empty folder"
    if now == earlier:
        return "earlier"
    if all(now.get(n) == b for n, b in earlier.items()):
        return f"earlier run plus stray files {sorted(set(now) - set(earlier))}"
    problem = run_folder_problem(folder)
    if problem:
        return f"neither run: {problem}"
    if now["result.json"] == earlier.get("result.json"):
        return "mixed: the earlier result.json with other files"
    kept = sorted(n for n, b in now.items() if earlier.get(n) == b)
    if kept:
        return f"mixed: new result.json with the earlier {kept}"
    summary = json.loads(now["result.json"])
    rows = len(now["trajectory.csv"].decode().splitlines()) - 1
    if rows != summary.get("iterations"):
        return f"mixed: trajectory.csv has {rows} rows, result.json says {summary.get('iterations')}"
    bad = nonfinite_in(folder)
    return f"new run with non-finite numbers: {bad}" if bad else "new"


@pytest.fixture(scope="module")
def earlier_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, bytes], float, float]:
    """A complete earlier run (with figures) and the durations of a later run with and without them."""
    ref = tmp_path_factory.mktemp("reference")
    t0 = time.perf_counter()
    r = _run(ref / "plots", *LATER)
    with_plots = time.perf_counter() - t0
    assert r.returncode in (0, 3), r.stderr
    t0 = time.perf_counter()
    r = _run(ref / "bare", *LATER, "--no-plots")
    bare = time.perf_counter() - t0
    assert r.returncode in (0, 3), r.stderr
    r = _run(ref / "earlier", *EARLIER)
    assert r.returncode in (0, 3), r.stderr
    return ref / "earlier", _files(ref / "earlier"), with_plots, bare


def _interrupted(
    tmp: Path, earlier: tuple[Path, dict[str, bytes], float, float], sig: int, runs: int, seed: int
) -> list[str]:
    """``runs`` later runs into a copy of the earlier run, each sent ``sig`` at a random moment;
    returns the problems found (empty when every folder state was acceptable)."""
    import shutil

    source, files, with_plots, bare = earlier
    rng = random.Random(seed)
    folder = tmp / "run"
    shutil.copytree(source, folder)
    problems: list[str] = []
    tally: dict[str, int] = {}
    for i in range(runs):
        plots = rng.random() < 1 / 3
        # kill -9 anywhere from start-up on; SIGTERM once the command runs (before, Python's default
        # action ends the process while it is still importing, before it has touched anything)
        start = STARTUP if sig == signal.SIGTERM else 0.0
        delay = rng.uniform(start, (with_plots if plots else bare) * 1.05)
        args = [*LATER] + ([] if plots else ["--no-plots"])
        proc = subprocess.Popen(
            _command(folder, *args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        state = folder_state(folder, files)
        tally[state] = tally.get(state, 0) + 1
        kind = "plots" if plots else "no plots"
        where = f"run {i} ({kind}, signal after {delay:.2f} s, exit {proc.returncode})"
        if state not in ("earlier", "new"):
            problems.append(f"{where}: {state}")
        # -SIGTERM: Python's default action ended the process before the command installed its
        # handler (still importing; nothing touched, the folder state above is checked all the same)
        if sig == signal.SIGTERM and proc.returncode not in (0, 3, -signal.SIGTERM):
            said = err.strip().splitlines()
            if not said or not re.search(r"kept|unchanged|left|earlier|previous|restored|intact", err, re.I):
                problems.append(f"{where}: stderr does not say what was kept: {err.strip()[:200]!r}")
            elif "Traceback" in err:
                problems.append(f"{where}: traceback on stderr")
        if state == "new":  # start again from the earlier run, so that every kill can destroy it
            shutil.rmtree(folder)
            shutil.copytree(source, folder)
    # a later complete run cleans what the killed ones left: no hidden temporary files, no staging folders
    r = _run(folder, *LATER, "--no-plots")
    if r.returncode not in (0, 3):
        problems.append(f"final run: exit {r.returncode}: {r.stderr.strip()[:200]}")
    hidden = sorted(p.name for p in folder.iterdir() if p.name.startswith(".") and "lock" not in p.name)
    if hidden:
        problems.append(f"temporary files left behind after a complete run: {hidden[:5]}")
    beside = sorted(p.name for p in folder.parent.iterdir() if p.name != folder.name)
    if beside and not re.search(r"stale|staging|left over|removed", r.stderr, re.I):
        problems.append(f"staging folders of dead runs neither cleaned nor reported: {beside[:5]}")
    print(f"folder states after signal {sig}: {tally}")
    return problems


@pytest.mark.slow
def test_kill_9_never_destroys_the_earlier_run(
    tmp_path: Path, earlier_run: tuple[Path, dict[str, bytes], float, float]
) -> None:
    problems = _interrupted(tmp_path, earlier_run, signal.SIGKILL, KILLS, SEED)
    assert not problems, f"{len(problems)} of {KILLS} kills:\n" + "\n".join(problems)


@pytest.mark.slow
def test_sigterm_keeps_the_earlier_run_and_says_so(
    tmp_path: Path, earlier_run: tuple[Path, dict[str, bytes], float, float]
) -> None:
    problems = _interrupted(tmp_path, earlier_run, signal.SIGTERM, TERMS, SEED + 1)
    assert not problems, f"{len(problems)} problems in {TERMS} SIGTERMs:\n" + "\n".join(problems)


@pytest.mark.slow
@pytest.mark.parametrize("plots", [False, True], ids=["no-plots", "plots"])
def test_concurrent_runs_into_one_folder_never_mix(tmp_path: Path, plots: bool) -> None:
    """Two runs started together into one folder: one is refused (exit 2, one line) or the folder
    ends as exactly one of them."""
    extra = [] if plots else ["--no-plots"]
    refs = {}
    for label, args in (("a", [*EARLIER, *SLOW]), ("b", LATER)):
        r = _run(tmp_path / f"ref-{label}", *args, *extra)
        assert r.returncode in (0, 3), r.stderr
        refs[label] = _files(tmp_path / f"ref-{label}")
    folder = tmp_path / "shared"
    # b starts while a is running (a holds the folder's lock), so the two really overlap
    procs = {
        "a": subprocess.Popen(
            _command(folder, *EARLIER, *SLOW, *extra),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    }
    deadline = time.monotonic() + 60
    while not (folder / ".omniservo.lock").exists() and procs["a"].poll() is None:
        assert time.monotonic() < deadline, "run a never took the folder's lock"
        time.sleep(0.02)
    procs["b"] = subprocess.Popen(
        _command(folder, *LATER, *extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    done = {label: (p.communicate(timeout=120), p.returncode) for label, p in procs.items()}
    codes = {label: code for label, (_, code) in done.items()}
    refused = [label for label, code in codes.items() if code == 2]
    for label in refused:
        err = done[label][0][1]
        problem = message_problem(err, [str(folder), folder.name])
        assert problem is None, f"refusal of run {label}: {problem}: {err!r}"
    assert all(c in (0, 2, 3) for c in codes.values()), done
    assert len(refused) < 2, f"both runs refused: {done}"
    now = _files(folder)
    which = sorted(
        (n, now.get(n) == refs["a"].get(n), now.get(n) == refs["b"].get(n)) for n in set(now) | set(refs["a"])
    )
    assert now in (refs["a"], refs["b"]), (
        f"exit codes {codes}; the folder matches neither run (file, a, b): {which}"
    )
    if not refused:
        winner = "a" if now == refs["a"] else "b"
        loser = "b" if winner == "a" else "a"
        err = done[loser][0][1]
        assert err.strip(), f"run {loser} was overwritten by run {winner} without a word (exit codes {codes})"


def _unwritable_cases(tmp: Path) -> list[tuple[str, Path]]:
    blocker = tmp / "a-file"
    blocker.write_text("not a folder\n")
    cases = [
        ("out is a file", blocker),
        ("out's parent is a file", blocker / "out"),
        ("in /proc", Path("/proc/omniservo-out")),
    ]
    if os.geteuid() != 0:
        ro = tmp / "read-only"
        ro.mkdir()
        (ro / "result.json").write_text("{}\n")
        ro.chmod(0o555)
        cases.append(("read-only folder holding files", ro))
    return cases


def test_unwritable_output_folder_is_one_line(tmp_path: Path) -> None:
    for label, out in _unwritable_cases(tmp_path):
        r = _run(out, *EARLIER, "--no-plots")
        assert r.returncode == 2, f"{label}: exit {r.returncode}: {r.stderr[-400:]}"
        assert "Traceback" not in r.stderr, f"{label}: {r.stderr[-400:]}"
        problem = message_problem(r.stderr, [str(out), out.name])
        assert problem is None, f"{label}: {problem}: {r.stderr!r}"


def _limited(megabytes: int) -> None:
    limit = megabytes << 20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


TOO_BIG = [
    ("tahri-rotation", "target.random = { count = 20000, outer_radius = 0.3, centre = [0.0, 0.0, 1.0] }"),
    (
        "tahri-translation-12",
        "target.random = { count = 2000, outer_radius = 0.3, centre = [0.0, 0.0, 1.0] }",
    ),
    (
        "ibvs-sphere-parabolic",
        "target.random = { count = 1000000, outer_radius = 0.3, centre = [0.0, 0.0, 1.0] }",
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize(("builtin", "target"), TOO_BIG, ids=[b for b, _ in TOO_BIG])
def test_too_many_points_is_refused_or_quick(tmp_path: Path, builtin: str, target: str) -> None:
    """Finding 6: a target too big for the scheme is refused before memory is committed (exit 2, a
    message naming the limit) or runs within 20 s and 3 GB."""
    import tomllib

    import tomli_w

    from omniservo.scenarios.loader import read_raw

    raw, _ = read_raw(builtin)
    raw["target"] = tomllib.loads(target)["target"]
    raw.setdefault("simulation", {})["iterations"] = 2
    path = tmp_path / "big.toml"
    path.write_text(tomli_w.dumps(raw))
    cmd = [
        sys.executable,
        "-c",
        "from omniservo.cli import main; main()",
        "run",
        str(path),
        "--out",
        str(tmp_path / "o"),
        "--no-plots",
        "-q",
    ]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=20, preexec_fn=lambda: _limited(3072))
    except subprocess.TimeoutExpired:
        pytest.fail(f"{builtin} with {target}: still running after 20 s")
    elapsed = time.perf_counter() - t0
    assert r.returncode in (0, 2, 3), f"exit {r.returncode} after {elapsed:.1f} s: {r.stderr[-300:]}"
    if r.returncode == 2:
        problem = message_problem(r.stderr, ["count", "points", "target"])
        assert problem is None, f"{problem}: {r.stderr!r}"
        assert re.search(r"\d", r.stderr) and re.search(
            r"limit|at most|maximum|exceed|too many|less than or equal|<=|≤|up to", r.stderr, re.I
        ), f"the refusal does not state the limit: {r.stderr!r}"


def test_a_signal_inside_a_garbage_collector_callback_prints_no_traceback() -> None:
    """A SIGTERM that lands while the garbage collector runs a weak-reference callback raises
    :class:`Terminated` where Python cannot pass it on: the interpreter would print "Exception
    ignored in …" with a traceback (the command still stops at its next check, which reads the
    recorded signal). The command's unraisable hook drops exactly that exception and hands
    every other one to the hook it replaced."""
    import types

    from omniservo.cli._app import Terminated, _unraisable

    seen: list[object] = []
    hook = _unraisable(seen.append)
    ours = types.SimpleNamespace(exc_value=Terminated(signal.SIGTERM), object=None)
    other = types.SimpleNamespace(exc_value=ValueError("a real problem"), object=None)
    hook(ours)
    assert seen == []
    hook(other)
    assert seen == [other]
