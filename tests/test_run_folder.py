"""Output folders as transactions: safe names, guarded targets, locks, interruptions, messages."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.atomic import OutputError
from omniservo.cli import app
from omniservo.output_names import RUN_OUTPUTS
from omniservo.rundir import (
    JOURNAL,
    LOCK_NAME,
    NAME_LIMIT,
    STAGING_PREFIX,
    RunFolder,
    check_target,
    safe_folder_name,
)
from omniservo.scenarios.loader import load_scenario, to_toml

runner = CliRunner()
QUICK = ["--set", "simulation.iterations=5", "--no-plots", "-q"]
# a run that lasts until it is stopped: a tiny gain never converges within 10 million iterations
ENDLESS = ["--set", "simulation.iterations=10000000", "--set", "control.gain=1e-6", "--no-plots", "-q"]


def _scenario_named(path: Path, name: str) -> Path:
    text = to_toml(load_scenario("ibvs-perspective"))
    lines = [
        f"name = {json.dumps(name)}" if line.startswith("name = ") else line for line in text.splitlines()
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _earlier_run(out: Path) -> dict[str, bytes]:
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK])
    assert r.exit_code == 3, r.output
    snap = _snapshot(out)
    assert set(snap) == {"trajectory.csv", "result.json"}
    assert json.loads(snap["result.json"])["complete"] is True
    return snap


def _one_error_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert len(lines[0]) <= 300, len(lines[0])
    return lines[0]


def _start_endless(out: Path) -> subprocess.Popen[str]:
    """An ``omniservo run`` in a subprocess, returned once it holds the folder's lock."""
    proc = subprocess.Popen(
        [sys.executable, "-c", "from omniservo.cli import main; main()", "run", "ibvs-perspective"]
        + ["--out", str(out), *ENDLESS],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not list(out.glob(f"{STAGING_PREFIX}*")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run never started"
        time.sleep(0.05)
    time.sleep(0.3)  # well inside the simulation
    return proc


# ----------------------------------------------------------------------------- names are not paths
def test_safe_folder_name() -> None:
    assert safe_folder_name("ibvs-perspective") == "ibvs-perspective"
    assert safe_folder_name("../../escaped/x") == "escaped-x"
    assert safe_folder_name("/etc/passwd") == "etc-passwd"
    assert safe_folder_name(".hidden") == "hidden"
    assert safe_folder_name("a[/]b c") == "a-b-c"
    assert safe_folder_name("..") == safe_folder_name("") == safe_folder_name("/// ") == "scenario"
    assert len(safe_folder_name("x" * 10_000)) == NAME_LIMIT


def test_a_relative_name_cannot_leave_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    toml = _scenario_named(work / "trav.toml", "../../escaped/x")
    r = runner.invoke(app, ["run", str(toml), *QUICK])
    assert r.exit_code == 3, r.output
    assert not (tmp_path / "a" / "escaped").exists() and not (tmp_path / "escaped").exists()
    assert (work / "runs" / "escaped-x" / "result.json").is_file()


def test_an_absolute_name_cannot_touch_another_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "image.png").write_bytes(b"precious")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    toml = _scenario_named(work / "abs.toml", str(victim))
    r = runner.invoke(app, ["run", str(toml), *QUICK])
    assert r.exit_code == 3, r.output
    assert _snapshot(victim) == {"image.png": b"precious"}
    assert (work / "runs" / safe_folder_name(str(victim)) / "result.json").is_file()


@pytest.mark.parametrize("where", ["root", "home"])
def test_out_refuses_the_root_and_the_home_folder(
    where: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    target = "/" if where == "root" else str(tmp_path)
    for extra in ([], ["--force"]):
        r = runner.invoke(app, ["run", "ibvs-perspective", "--out", target, *QUICK, *extra])
        assert r.exit_code == 2, r.output
        line = _one_error_line(r.stderr)
        assert f"error: {target}: refusing" in line
    assert not (Path("/") / "result.json").exists() and not (tmp_path / "result.json").exists()


def test_out_refuses_a_folder_of_other_files_unless_forced(tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK])
    assert r.exit_code == 2
    assert "notes.txt" in _one_error_line(r.stderr) and "--force" in r.stderr
    assert _snapshot(out) == {"notes.txt": b"keep me"}
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), "--force", *QUICK])
    assert r.exit_code == 3, r.output
    assert set(_snapshot(out)) == {"notes.txt", "trajectory.csv", "result.json"}
    # the folder of an earlier run is omniservo's: no --force needed to replace it
    assert (
        runner.invoke(app, ["run", "ibvs-perspective", "--out", str(tmp_path / "r"), *QUICK]).exit_code == 3
    )
    assert (
        runner.invoke(app, ["run", "ibvs-perspective", "--out", str(tmp_path / "r"), *QUICK]).exit_code == 3
    )


# ----------------------------------------------------------------------------- earlier runs survive
def test_a_bad_input_found_after_validation_keeps_the_earlier_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    before = _earlier_run(out)
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), "--set", "camera.width=1", *QUICK])
    assert r.exit_code == 2
    assert "not visible" in _one_error_line(r.stderr)
    assert _snapshot(out) == before
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "trajectory.csv"]
    # and a run that fails before writing anything leaves no folder behind
    r = runner.invoke(
        app, ["run", "ibvs-perspective", "--out", str(tmp_path / "new"), "--set", "camera.width=1"]
    )
    assert r.exit_code == 2 and not (tmp_path / "new").exists()


def test_a_write_error_half_way_keeps_partial_results_apart(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "run"
    before = _earlier_run(out)

    def full_disk(folder: Path, *_: object) -> list[Path]:
        raise OutputError(f"{folder / 'image.png'}: cannot write (No space left on device)")

    monkeypatch.setattr("omniservo.plots.write_figures", full_disk)
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), "--set", "simulation.iterations=5"])
    assert r.exit_code == 2
    line = _one_error_line(r.stderr)
    assert "No space left" in line and f"partial results kept in {out / 'partial'}" in line
    assert "previous complete run" in line
    assert _snapshot(out) == before
    partial = json.loads((out / "partial" / "result.json").read_text())
    assert partial["complete"] is False and partial["iterations"] == 5
    assert (out / "partial" / "trajectory.csv").is_file()
    # the next complete run replaces both
    monkeypatch.undo()
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK])
    assert r.exit_code == 3 and not (out / "partial").exists()


def test_sigterm_mid_run_keeps_the_earlier_run_and_says_so(tmp_path: Path) -> None:
    out = tmp_path / "run"
    before = _earlier_run(out)
    proc = _start_endless(out)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 143, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted by SIGTERM: ")
    assert f"the previous complete run in {out} is untouched" in lines[0]
    assert _snapshot(out) == before
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "trajectory.csv"]


def test_kill_9_mid_run_keeps_the_earlier_run_and_the_next_run_cleans_up(tmp_path: Path) -> None:
    out = tmp_path / "run"
    before = _earlier_run(out)
    proc = _start_endless(out)
    proc.kill()
    proc.communicate(timeout=30)
    assert _snapshot(out) == {**before, LOCK_NAME: f"{proc.pid}\n".encode()}
    assert len(list(out.glob(f"{STAGING_PREFIX}*"))) == 1
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK])
    assert r.exit_code == 3, r.output
    assert f"took over the lock left by pid {proc.pid}" in r.stderr
    assert f"removed the staging folder of dead run pid {proc.pid}" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "trajectory.csv"]


def test_a_concurrent_run_into_the_same_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _start_endless(out)
    try:
        r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK])
        assert r.exit_code == 2
        line = _one_error_line(r.stderr)
        assert line == f"error: {out}: another omniservo run (pid {proc.pid}) is writing into this folder"
        # another folder is free
        assert (
            runner.invoke(app, ["run", "ibvs-perspective", "--out", str(tmp_path / "b"), *QUICK]).exit_code
            == 3
        )
    finally:
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "interrupted by SIGINT: no complete run in" in stderr
    assert not out.exists()  # the first run created the folder and kept nothing


def test_leftovers_of_interrupted_runs_are_cleaned(tmp_path: Path) -> None:
    out = tmp_path / "run"
    before = _earlier_run(out)
    (out / ".path3d.png.izcac89j").write_bytes(b"half a figure")
    (out / ".video.mp4.abcd_123.mp4").write_bytes(b"half a video")
    stale = out / f"{STAGING_PREFIX}999999999-0a1b2c3d"
    stale.mkdir()
    (stale / "trajectory.csv").write_text("k\n")
    r = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK])
    assert r.exit_code == 3, r.output
    assert "removed 2 temporary file(s)" in r.stderr and "dead run pid 999999999" in r.stderr
    assert _snapshot(out).keys() == before.keys()
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "trajectory.csv"]


def test_a_commit_cut_short_is_finished_by_the_next_run(tmp_path: Path) -> None:
    """kill -9 between the renames of a commit: the journal lets the next opening finish it."""
    out = tmp_path / "run"
    _earlier_run(out)
    (out / "image.png").write_bytes(b"old figure, not in the new run")
    stage = out / f"{STAGING_PREFIX}999999999-feedbeef"
    stage.mkdir()
    (stage / "result.json").write_text('{"new": true}')
    (out / "trajectory.csv").write_text("new trajectory")  # already moved in before the kill
    journal = {
        "outputs": ["trajectory.csv", "result.json"],
        "owned": list(RUN_OUTPUTS),
        "marker": "result.json",
    }
    (stage / JOURNAL).write_text(json.dumps(journal))
    notes: list[str] = []
    with RunFolder(out, RUN_OUTPUTS, "result.json", notify=notes.append) as folder:
        assert folder.had_complete
    assert any("finished the commit of the run of pid 999999999" in n for n in notes)
    assert _snapshot(out) == {"result.json": b'{"new": true}', "trajectory.csv": b"new trajectory"}


def test_check_target_rejects_files(tmp_path: Path) -> None:
    file = tmp_path / "f"
    file.write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        check_target(file)
    assert check_target(tmp_path / "new") == tmp_path / "new"


# ----------------------------------------------------------------------------- unwritable folders
@pytest.mark.parametrize("command", ["run", "track", "compare"])
def test_an_unwritable_output_folder_is_one_line_exit_2(command: str, tmp_path: Path) -> None:
    """As root a chmod-ed folder stays writable, so the unwritable folder is a path under a file
    (the same OSError path as a read-only disk); a read-only folder is also tried when not root."""
    file = tmp_path / "a_file"
    file.write_text("x")
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0.png"), np.zeros((48, 64), np.uint8))
    args = {
        "run": ["run", "ibvs-perspective", *QUICK],
        "track": ["track", str(frames), "--scenario", "ibvs-perspective-images", "-q"],
        "compare": ["compare", "tahri-translation-12", "--set", "simulation.iterations=3"],
    }[command]
    targets = [file, file / "sub"]
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        targets.append(ro)
    for target in targets:
        r = runner.invoke(app, [*args, "--out", str(target)])
        assert r.exit_code == 2, (target, r.output)
        assert str(target) in _one_error_line(r.stderr)
        assert r.exception is None or isinstance(r.exception, SystemExit)


def test_compare_keeps_the_earlier_table_on_bad_input(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    base = ["compare", "tahri-translation-12", "--set", "simulation.iterations=3", "--out", str(out)]
    assert runner.invoke(app, base).exit_code == 0
    before = _snapshot(out)
    assert set(before) == {"compare.csv", "compare.png"}
    r = runner.invoke(app, [*base, "--variant", "invariants.translation_feature=nope"])
    assert r.exit_code == 2 and "invariants.translation_feature" in _one_error_line(r.stderr)
    assert _snapshot(out) == before


# ----------------------------------------------------------------------------- terminal output
def test_markup_in_user_strings_does_not_break_the_output(tmp_path: Path) -> None:
    toml = _scenario_named(tmp_path / "m.toml", "a[/]b [bold]")
    r = runner.invoke(
        app, ["run", str(toml), "--out", str(tmp_path / "x[/]y"), "--set", "simulation.iterations=5"]
    )
    assert r.exit_code == 3, r.output
    assert "a[/]b [bold]" in r.stdout and (tmp_path / "x[/]y" / "result.json").is_file()
    r = runner.invoke(
        app, ["run", "ibvs-perspective", "--set", "control.gain=[/]", "--out", str(tmp_path / "g")]
    )
    assert r.exit_code == 2 and "[/]" in _one_error_line(r.stderr)
    r = runner.invoke(app, ["show", str(tmp_path / "no[/]such.toml")])
    assert r.exit_code == 2 and "no[/]such.toml" in _one_error_line(r.stderr)


def test_a_huge_value_gives_a_capped_one_line_error(tmp_path: Path) -> None:
    huge = "x" * 500_000
    r = runner.invoke(
        app, ["run", "ibvs-perspective", "--set", f"control.gain={huge}", "--out", str(tmp_path)]
    )
    assert r.exit_code == 2
    line = _one_error_line(r.stderr)
    assert "control.gain" in line
    r = runner.invoke(app, ["show", "x/" * 1500 + "[/].toml"])  # a message echoing a 3 kB path
    assert r.exit_code == 2 and "no such file" in _one_error_line(r.stderr)
    name = 'name="multi\nline\r\nname\x1b[31m"'
    r = runner.invoke(app, ["run", "ibvs-perspective", "--set", name, "--out", str(tmp_path / "n"), *QUICK])
    assert r.exit_code in (2, 3)
    assert "\x1b" not in r.stderr


def test_one_line_folds_escapes_and_caps() -> None:
    from omniservo.cli import MESSAGE_LIMIT, one_line

    assert one_line("a\n  b\r\n\tc") == "a b c"
    assert one_line("red \x1b[31m") == "red \\x1b[31m"
    long = one_line("y" * 500_000)
    assert len(long) == MESSAGE_LIMIT and long.endswith("…")
