"""One output-path policy for every file a command writes: planted commit journals, a lock that
is a link, ``--rerun FILE.rrd`` and ``atlas --out`` are checked before any work, and no link is
ever written through; every figure a run makes is committed, in every format."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.output_names import ATLAS_OUTPUTS, FIGURE_FORMATS, RECORDING, RUN_OUTPUTS
from omniservo.rundir import JOURNAL, LOCK_NAME, STAGING_PREFIX, RunFolder

runner = CliRunner()
QUICK = ["--set", "simulation.iterations=5", "--no-plots", "-q"]


def _tree(root: Path) -> dict[str, bytes | str]:
    """Every entry under ``root`` (links not followed): a file's bytes, a link's target, ``dir``."""
    out: dict[str, bytes | str] = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.is_symlink():
            out[rel] = "-> " + os.readlink(path)
        elif path.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = path.read_bytes()
    return out


def _error_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    assert len(lines[0]) <= 300
    return lines[0]


def _run(out: Path, *extra: str) -> object:
    return runner.invoke(app, ["run", "ibvs-perspective", "--out", str(out), *QUICK, *extra])


# ----------------------------------------------------------------------------- planted journals
def _plant(target: Path, journal: str | None, staged: dict[str, str] | None = None) -> Path:
    stage = target / f"{STAGING_PREFIX}999999-deadbeef"
    stage.mkdir(parents=True)
    for name, content in (staged or {}).items():
        (stage / name).write_text(content)
    if journal is not None:
        (stage / JOURNAL).write_text(journal)
    return stage


def _journal(owned: list[str], outputs: list[str] | None = None, marker: str = "result.json") -> str:
    return json.dumps({"outputs": outputs or [], "owned": owned, "marker": marker})


VICTIM = "@VICTIM@"  # replaced by the absolute path of the folder outside the target

JOURNALS = {
    "parent folder": _journal(["../V"]),
    "absolute path": _journal([VICTIM]),
    "path inside V": _journal(["../V/thesis.tex"]),
    "sub-path": _journal(["sub/x"]),
    "dot": _journal(["."]),
    "empty name": _journal([""]),
    "outputs outside": _journal(["result.json"], ["../V"]),
    "absolute marker": _journal(["result.json"], marker=VICTIM),
    "another file of the folder": _journal(["notes.txt", "result.json"]),
    "not json": "{bad",
    "not an object": "[1, 2]",
    "names not strings": json.dumps({"outputs": [], "owned": [1], "marker": "result.json"}),
    "missing key": json.dumps({"outputs": [], "owned": ["result.json"]}),
    "binary": "\udcff",
}


@pytest.mark.parametrize("case", list(JOURNALS))
def test_a_planted_journal_is_refused_and_nothing_is_touched(case: str, tmp_path: Path) -> None:
    victim = tmp_path / "V"
    victim.mkdir()
    (victim / "thesis.tex").write_text("years of work")
    target = tmp_path / "T"
    target.mkdir()
    (target / "notes.txt").write_text("mine")
    text = JOURNALS[case].replace(VICTIM, str(victim).replace("\\", "\\\\"))
    stage = target / f"{STAGING_PREFIX}999999-deadbeef"
    stage.mkdir()
    (stage / JOURNAL).write_bytes(text.encode("utf-8", "surrogateescape"))
    before = _tree(tmp_path)
    r = _run(target, "--force")
    assert r.exit_code == 2, r.output
    line = _error_line(r.stderr)
    assert f"{stage / JOURNAL}: not a commit journal omniservo writes" in line
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert _tree(tmp_path) == before


def test_a_journal_that_is_a_link_is_not_followed(tmp_path: Path) -> None:
    elsewhere = tmp_path / "j.json"
    elsewhere.write_text(_journal(list(RUN_OUTPUTS)))
    target = tmp_path / "T"
    stage = _plant(target, None)
    (stage / JOURNAL).symlink_to(elsewhere)
    before = _tree(tmp_path)
    r = _run(target)
    assert r.exit_code == 2 and "a symbolic link" in _error_line(r.stderr)
    assert _tree(tmp_path) == before


def test_a_staged_link_is_not_moved_in_and_an_owned_folder_is_not_emptied(tmp_path: Path) -> None:
    secret = tmp_path / "secret"
    secret.write_text("not a result")
    target = tmp_path / "T"
    journal = _journal(list(RUN_OUTPUTS), ["trajectory.csv", "result.json"])
    stage = _plant(target, journal, {"result.json": "{}"})
    (stage / "trajectory.csv").symlink_to(secret)
    notes: list[str] = []
    with RunFolder(target, RUN_OUTPUTS, "result.json", notify=notes.append):
        assert any("finished the commit of the run of pid 999999" in n for n in notes)
        assert _tree(target) == {LOCK_NAME: f"{os.getpid()}\n".encode(), "result.json": b"{}"} | {
            p.name: "dir" for p in target.glob(f"{STAGING_PREFIX}{os.getpid()}-*")
        }
    assert secret.read_text() == "not a result"
    # a folder in the place of an owned file is refused, not emptied
    folder = tmp_path / "T2" / "trajectory.csv"
    folder.mkdir(parents=True)
    (folder / "data.txt").write_text("kept")
    _plant(tmp_path / "T2", _journal(list(RUN_OUTPUTS)))
    r = _run(tmp_path / "T2")
    assert r.exit_code == 2 and "is a folder, not an output file" in _error_line(r.stderr)
    assert (folder / "data.txt").read_text() == "kept"


# ----------------------------------------------------------------------------- the lock
@pytest.mark.parametrize("kind", ["symlink", "hard link", "dangling symlink"])
def test_the_lock_is_never_written_through_a_link(kind: str, tmp_path: Path) -> None:
    victim = tmp_path / "V"
    victim.write_text("precious\n")
    target = tmp_path / "T"
    target.mkdir()
    lock = target / LOCK_NAME
    if kind == "symlink":
        lock.symlink_to(victim)
    elif kind == "hard link":
        os.link(victim, lock)
    else:
        lock.symlink_to(tmp_path / "created-through-the-link")
    r = _run(target)
    assert r.exit_code == 2, r.output
    assert f"{lock}: " in _error_line(r.stderr) and "remove it" in r.stderr
    assert victim.read_text() == "precious\n"
    assert not (tmp_path / "created-through-the-link").exists()
    assert not (target / "result.json").exists()


def test_a_fifo_as_lock_is_refused_without_hanging(tmp_path: Path) -> None:
    target = tmp_path / "T"
    target.mkdir()
    os.mkfifo(target / LOCK_NAME)
    r = _run(target)
    assert r.exit_code == 2 and "not a regular file" in _error_line(r.stderr)


# ----------------------------------------------------------------------------- --rerun FILE.rrd
def _no_run_written(*folders: Path) -> None:
    for folder in folders:
        assert not folder.exists(), sorted(p.name for p in folder.iterdir())


def test_rerun_refuses_an_existing_file_unless_forced(tmp_path: Path) -> None:
    rrd = tmp_path / "keep.rrd"
    rrd.write_bytes(b"precious")
    r = _run(tmp_path / "out", "--rerun", str(rrd))
    assert r.exit_code == 2 and f"--rerun: {rrd}: exists; pass --force" in _error_line(r.stderr)
    assert rrd.read_bytes() == b"precious"
    _no_run_written(tmp_path / "out")
    folder = tmp_path / "folder.rrd"
    folder.mkdir()
    r = _run(tmp_path / "out", "--rerun", str(folder), "--force")
    assert r.exit_code == 2 and "--rerun" in _error_line(r.stderr) and folder.is_dir()


@pytest.mark.parametrize("where", ["missing folder", "proc", "sys", "dev", "root", "under a file"])
def test_rerun_refuses_an_impossible_place_before_any_work(where: str, tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    rrd = {
        "missing folder": tmp_path / "nodir" / "x.rrd",
        "proc": Path("/proc/x.rrd"),
        "sys": Path("/sys/x.rrd"),
        "dev": Path("/dev/x.rrd"),
        "root": Path("/omniservo-test-x.rrd"),
        "under a file": tmp_path / "file" / "x.rrd",
    }[where]
    existed = rrd.exists()
    try:
        r = _run(tmp_path / "out", "--rerun", str(rrd))
        assert r.exit_code == 2, r.output
        assert f"--rerun: {rrd}: " in _error_line(r.stderr)
        assert r.exception is None or isinstance(r.exception, SystemExit)
        assert rrd.exists() == existed
        _no_run_written(tmp_path / "out")
    finally:
        if not existed and where in ("root", "dev"):
            rrd.unlink(missing_ok=True)


def test_rerun_into_another_output_folder_is_refused(tmp_path: Path) -> None:
    other = tmp_path / "other"
    assert _run(other).exit_code == 3
    before = _tree(other)
    r = _run(tmp_path / "out", "--rerun", str(other / "x.rrd"))
    assert r.exit_code == 2 and "is the output folder of an omniservo command" in _error_line(r.stderr)
    assert _tree(other) == before
    _no_run_written(tmp_path / "out")


def test_rerun_in_the_run_folder_is_one_of_its_outputs(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    out = tmp_path / "out"
    r = _run(out, "--rerun", str(out / "mine.rrd"))
    assert r.exit_code == 2 and f"is named {RECORDING}" in _error_line(r.stderr)
    _no_run_written(out)
    r = _run(out, "--rerun", str(out / RECORDING))
    assert r.exit_code == 3, r.output
    assert sorted(p.name for p in out.iterdir()) == [RECORDING, "result.json", "trajectory.csv"]
    assert (out / RECORDING).read_bytes()[:4] == b"RRF2"
    # the next run there is not refused, and replaces the recording with its own outputs
    r = _run(out)
    assert r.exit_code == 3, r.output
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "trajectory.csv"]


def test_rerun_replaces_an_existing_file_with_force(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    rrd = tmp_path / "keep.rrd"
    rrd.write_bytes(b"old")
    r = _run(tmp_path / "out", "--rerun", str(rrd), "--force")
    assert r.exit_code == 3, r.output
    assert rrd.read_bytes()[:4] == b"RRF2"


def test_a_recording_that_fails_keeps_the_run_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from omniservo.errors import OmniservoError

    def full_disk(path: Path, *_: object) -> Path:
        raise OmniservoError(f"{path}: cannot write the recording (No space left on device)")

    monkeypatch.setattr("omniservo.viewer.record_run", full_disk)
    out = tmp_path / "out"
    r = _run(out, "--rerun", str(tmp_path / "x.rrd"))
    assert r.exit_code == 2
    line = _error_line(r.stderr)
    assert "No space left" in line and f"the new outputs are complete and kept in {out}" in line
    assert sorted(p.name for p in out.iterdir()) == ["result.json", "trajectory.csv"]
    assert json.loads((out / "result.json").read_text())["complete"] is True


# ----------------------------------------------------------------------------- atlas --out
@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "S"
    args = ["sweep", "ibvs-perspective", "--out", str(out), "--workers", "0", "-q"]
    for item in ("sweep.trials=8", "sweep.chunk=8", "sweep.translation_m=[0.0, 0.2]",
                 "sweep.rotation_deg=[0.0, 40.0]", "simulation.iterations=30"):  # fmt: skip
        args += ["--set", item]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    return out


def test_atlas_refuses_a_folder_of_other_files_unless_forced(sweep_folder: Path, tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "summary.csv").write_text("my own table")
    (mine / "notes.txt").write_text("notes")
    r = runner.invoke(app, ["atlas", str(sweep_folder), "--out", str(mine)])
    assert r.exit_code == 2 and "notes.txt" in _error_line(r.stderr) and "--force" in r.stderr
    assert _tree(mine) == {"notes.txt": b"notes", "summary.csv": b"my own table"}
    r = runner.invoke(app, ["atlas", str(sweep_folder), "--out", str(mine), "--force"])
    assert r.exit_code == 0, r.output
    assert (mine / "notes.txt").read_bytes() == b"notes"
    assert (mine / "summary.csv").read_text().startswith("variant,")
    for name in ("/", "/proc/atlas"):
        r = runner.invoke(app, ["atlas", str(sweep_folder), "--out", name, "--force"])
        assert r.exit_code == 2 and "refusing" in _error_line(r.stderr)


def test_atlas_into_a_run_folder_does_not_break_later_runs(sweep_folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert _run(out).exit_code == 3
    r = runner.invoke(app, ["atlas", str(sweep_folder), "--out", str(out)])
    assert r.exit_code == 0, r.output
    atlas = {p.name for p in out.iterdir()} - {"result.json", "trajectory.csv"}
    assert atlas and atlas <= set(ATLAS_OUTPUTS)
    assert _run(out).exit_code == 3
    # and the atlas, rewritten, replaces only its own files
    r = runner.invoke(app, ["atlas", str(sweep_folder), "--out", str(out)])
    assert r.exit_code == 0 and {p.name for p in out.iterdir()} == atlas | {"result.json", "trajectory.csv"}


def test_every_atlas_figure_is_an_atlas_output() -> None:
    from omniservo.sweeps.atlas import FIGURES

    assert set(FIGURES) <= set(ATLAS_OUTPUTS)


# ----------------------------------------------------------------------------- figures of a run
KINDS = {
    "ibvs-perspective": ["image", "error", "twist", "pose_error", "path3d"],
    "comport-three-camera-rig": ["image", "error", "ray_error", "twist", "pose_error", "path3d"],
    "comport-generalised-sphere": ["error", "ray_error", "twist", "pose_error", "path3d"],
    "robot-ur5-eye-to-hand-parabolic": ["image", "error", "twist", "pose_error", "joints", "path3d"],
}
"""The figures of each kind of run: a central camera, a rig, a ray camera, a robot."""


@pytest.mark.parametrize("fmt", FIGURE_FORMATS)
@pytest.mark.parametrize("kind", list(KINDS))
def test_every_figure_of_a_run_is_one_of_its_outputs(kind: str, fmt: str) -> None:
    assert [f"{n}.{fmt}" for n in KINDS[kind] if f"{n}.{fmt}" not in RUN_OUTPUTS] == []


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_figure_a_run_makes_is_committed_as_svg(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import omniservo.plots

    made: list[str] = []
    write_figures = omniservo.plots.write_figures

    def spy(*args: object, **kwargs: object) -> list[Path]:
        paths = write_figures(*args, **kwargs)  # type: ignore[arg-type]
        made.extend(p.name for p in paths)
        return paths

    monkeypatch.setattr("omniservo.plots.write_figures", spy)
    out = tmp_path / "out"
    r = runner.invoke(
        app, ["run", kind, "--out", str(out), "--format", "svg", "-q", "--set", "simulation.iterations=5"]
    )
    assert r.exit_code in (0, 3), r.output
    expected = sorted(f"{n}.svg" for n in KINDS[kind])
    assert sorted(made) == expected
    assert sorted(p.name for p in out.iterdir() if p.suffix == ".svg") == expected
