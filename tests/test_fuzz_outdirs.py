"""Fuzzing the output paths of a command: planted commit journals, whatever sits in the place of
the lock, ``run --rerun PATH`` and ``atlas --out DIR`` (in process, :mod:`tests.fuzzing`).

An example passes when the command either works (exit 0 or 3) or is refused (exit 2) with one
line under 300 characters naming the path at fault, and in both cases nothing outside the
command's own outputs changed: the victim file and folder beside the target, the files of the
user in the target, the target of a link, ``/``, ``/proc``, ``/sys`` and ``/dev``. Anything else
fails: a traceback, another exit code, a long or multi-line message, a victim touched.

Profiles: ``OMNISERVO_FUZZ=ci`` (default, derandomised) or ``deep``; with
``OMNISERVO_FUZZ_SURVEY=FILE`` every example is tallied (suite ``outdirs-*``) instead.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.output_names import COMMAND_OUTPUTS, RECORDING, RUN_OUTPUTS
from omniservo.rundir import JOURNAL, LOCK_NAME, STAGING_PREFIX
from tests.fuzzing import FUZZ, Verdict, conclude, message_problem, run_cli, short

QUICK = ["--no-plots", "-q", "--set", "simulation.iterations=5"]
SECONDS = 60.0
"""Budget of one example (s): each one runs a whole (short) command, on a shared machine."""
SYSTEM = [Path("/"), Path("/proc"), Path("/sys"), Path("/dev")]


def _tree(root: Path) -> dict[str, Any]:
    """Every entry under ``root`` (links not followed): bytes, ``-> target`` or ``dir``."""
    out: dict[str, Any] = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.is_symlink():
            out[rel] = "-> " + os.readlink(path)
        elif path.is_dir():
            out[rel] = "dir"
        elif path.is_file():
            out[rel] = path.read_bytes()
        else:
            out[rel] = "special"
    return out


def _system_names() -> dict[Path, set[str]]:
    """The entries of the system folders (not the processes of ``/proc``, which come and go)."""
    return {folder: {n for n in os.listdir(folder) if not n.isdigit()} for folder in SYSTEM}


def _world(root: Path) -> tuple[Path, Path, dict[str, Any]]:
    """A victim file ``V.txt`` and folder ``V/`` beside the targets, and their snapshot."""
    (root / "V").mkdir()
    (root / "V" / "thesis.tex").write_text("years of work")
    (root / "V.txt").write_text("precious\n")
    return root / "V.txt", root / "V", _tree(root / "V") | {"V.txt": b"precious\n"}


def _victims_intact(root: Path, snapshot: dict[str, Any]) -> str | None:
    now = _tree(root / "V") if (root / "V").is_dir() else {"<gone>": True}
    now["V.txt"] = (root / "V.txt").read_bytes() if (root / "V.txt").is_file() else None
    return None if now == snapshot else f"a victim changed: {short(now)}"


def classify(
    outcome: Any, names: list[str], ok_codes: tuple[int, ...], example: dict[str, Any], category: str
) -> Verdict:
    """The verdict on one command: exit in ``ok_codes`` or exit 2 with one good line."""
    if outcome.exception is not None:
        return Verdict(
            f"{category}: exception", True, f"{outcome.where}: {short(outcome.exception)}", example
        )
    if outcome.exit_code == 2:
        problem = message_problem(outcome.stderr, names)
        if problem:
            return Verdict(f"{category}: message", True, f"{problem}: {short(outcome.stderr)}", example)
        return Verdict(f"{category}: refused", False, "", example)
    if outcome.exit_code not in ok_codes:
        return Verdict(f"{category}: exit code", True, f"exit {outcome.exit_code}", example)
    return Verdict(f"{category}: ran", False, "", example)


# ----------------------------------------------------------------------------- journals
# Hostile names stay inside the example's temporary folder even when the code under test
# follows them: a path outside it is only ever the victim's (@V@), never "/" or random text
# with a leading separator (which, followed as root, could name anything on the machine).
NAME = st.one_of(
    st.sampled_from(RUN_OUTPUTS),
    st.sampled_from(["../V", "../V/thesis.tex", "..", ".", "", "sub/x", "notes.txt", "V", "@V@", "@V@/x"]),
    st.sampled_from(["partial", LOCK_NAME, JOURNAL, "..\\V", "result.json\0", "./result.json"]),
    st.text(st.characters(blacklist_characters="/", blacklist_categories=("Cs",)), max_size=12),
)
JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


@st.composite
def journals(draw: st.DrawFn) -> str:
    """The text of a planted journal: mostly well-formed with hostile names, sometimes junk."""
    form = draw(st.integers(0, 9))
    if form == 0:
        return draw(st.text(max_size=40))
    if form == 1:
        return json.dumps(draw(JSONISH))
    if form == 3:  # a journal omniservo writes: the commit is finished
        outputs = draw(st.lists(st.sampled_from(RUN_OUTPUTS[:3]), max_size=2, unique=True))
        return json.dumps({"outputs": outputs, "owned": list(RUN_OUTPUTS), "marker": "result.json"})
    owned = draw(st.lists(NAME, max_size=5))
    outputs = draw(st.lists(NAME, max_size=3))
    marker = draw(st.one_of(st.sampled_from([*COMMAND_OUTPUTS, "../V", "@V@"]), NAME))
    data: dict[str, Any] = {"outputs": outputs, "owned": owned, "marker": marker}
    if form == 2:
        data.pop(draw(st.sampled_from(list(data))))
    return json.dumps(data)


STAGED = st.lists(st.sampled_from(RUN_OUTPUTS[:3]), max_size=2, unique=True)


@FUZZ
@given(text=journals(), link=st.integers(0, 9), staged=STAGED)
def test_a_planted_journal_never_reaches_outside_the_target(text: str, link: int, staged: list[str]) -> None:
    with tempfile.TemporaryDirectory(prefix="fz-journal-") as tmp:
        root = Path(tmp)
        _, victim_dir, snapshot = _world(root)
        text = text.replace("@V@", str(victim_dir))
        target = root / "T"
        stage = target / f"{STAGING_PREFIX}999999-deadbeef"
        stage.mkdir(parents=True)
        (target / "notes.txt").write_text("mine")
        for name in staged:
            if link == 0:  # a staged link to the victim
                (stage / name).symlink_to(root / "V.txt")
            else:
                (stage / name).write_text("staged")
        if link == 1:  # the journal itself is a link
            (root / "j.json").write_text(text)
            (stage / JOURNAL).symlink_to(root / "j.json")
        else:
            (stage / JOURNAL).write_text(text, errors="surrogateescape")
        before = _system_names()
        outcome = run_cli(["run", "ibvs-perspective", "--out", str(target), "--force", *QUICK], SECONDS)
        example = {"journal": short(text, 300), "link": link, "staged": staged}
        verdict = classify(outcome, [str(stage / JOURNAL), str(target)], (3,), example, "journal")
        problem = _victims_intact(root, snapshot)
        if problem is None and (target / "notes.txt").read_bytes() != b"mine":
            problem = "the user's notes.txt in the target changed"
        if problem is None and outcome.exit_code == 2 and not (stage / JOURNAL).exists():
            problem = "refused, but the planted journal was removed"
        if problem is None and any(p.is_symlink() for p in target.iterdir() if p.name in RUN_OUTPUTS):
            problem = "a staged link was moved into the target"
        if problem is None and _system_names() != before:
            problem = "a system folder changed"
        if problem and not verdict.bad:
            verdict = Verdict("journal: touched", True, problem, example)
        conclude("outdirs-journal", verdict)


# ----------------------------------------------------------------------------- the lock
LOCKS = ["symlink", "dangling symlink", "hard link", "fifo", "folder", "junk", "empty", "pid", "link to dir"]


@FUZZ
@given(kind=st.sampled_from(LOCKS), junk=st.binary(max_size=40))
def test_whatever_is_in_the_place_of_the_lock_is_never_written_through(kind: str, junk: bytes) -> None:
    with tempfile.TemporaryDirectory(prefix="fz-lock-") as tmp:
        root = Path(tmp)
        victim, victim_dir, snapshot = _world(root)
        target = root / "T"
        target.mkdir()
        lock = target / LOCK_NAME
        if kind == "symlink":
            lock.symlink_to(victim)
        elif kind == "dangling symlink":
            lock.symlink_to(root / "created")
        elif kind == "hard link":
            os.link(victim, lock)
        elif kind == "fifo":
            os.mkfifo(lock)
        elif kind == "folder":
            lock.mkdir()
        elif kind == "link to dir":
            lock.symlink_to(victim_dir)
        else:
            lock.write_bytes({"junk": junk, "empty": b"", "pid": b"999999\n"}[kind])
        outcome = run_cli(["run", "ibvs-perspective", "--out", str(target), *QUICK], SECONDS)
        example = {"kind": kind, "junk": short(junk)}
        verdict = classify(outcome, [str(lock)], (3,), example, "lock")
        problem = _victims_intact(root, snapshot)
        if problem is None and (root / "created").exists():
            problem = "a file was created through a dangling link"
        if problem is None and kind in ("junk", "empty", "pid") and outcome.exit_code != 3:
            problem = f"a stale regular lock was not taken over (exit {outcome.exit_code})"
        if problem and not verdict.bad:
            verdict = Verdict("lock: touched", True, problem, example)
        conclude("outdirs-lock", verdict)


# ----------------------------------------------------------------------------- --rerun PATH
PLACES = ["here", "missing", "out", "other run", "under a file", "/", "/proc", "/sys", "/dev"]
FILES = ["x.rrd", RECORDING, "existing.rrd", "dir.rrd", "link.rrd", ".rrd", "x.txt", "x.rrd/"]


@FUZZ
@given(place=st.sampled_from(PLACES), name=st.sampled_from(FILES), force=st.booleans())
def test_rerun_never_writes_where_it_may_not(place: str, name: str, force: bool) -> None:
    pytest.importorskip("rerun")
    with tempfile.TemporaryDirectory(prefix="fz-rerun-") as tmp:
        root = Path(tmp)
        victim, _, snapshot = _world(root)
        out = root / "out"
        other = root / "other"
        other.mkdir()
        (other / "result.json").write_text("{}")
        (root / "file").write_text("x")
        (root / "here").mkdir()
        (root / "here" / "existing.rrd").write_bytes(b"earlier")
        (root / "here" / "dir.rrd").mkdir()
        (root / "here" / "link.rrd").symlink_to(victim)
        parent = {"here": root / "here", "missing": root / "nodir", "out": out, "other run": other,
                  "under a file": root / "file"}.get(place, Path(place))  # fmt: skip
        path = str(parent / name.rstrip("/")) + ("/" if name.endswith("/") else "")
        before = _system_names()
        args = ["run", "ibvs-perspective", "--out", str(out), *QUICK, "--rerun", path]
        outcome = run_cli(args + (["--force"] if force else []), SECONDS)
        example = {"rerun": path, "force": force}
        verdict = classify(outcome, ["--rerun"], (3,), example, "rerun")
        problem = _victims_intact(root, snapshot)
        created = {f: names - before[f] for f, names in _system_names().items() if names - before[f]}
        for folder, names in created.items():  # never left behind, whatever the verdict
            for n in names:
                (folder / n).unlink(missing_ok=True)
        if problem is None and created:
            problem = f"created in a system folder: {created}"
        earlier = root / "here" / "existing.rrd"
        if problem is None and not force and earlier.read_bytes() != b"earlier":
            problem = "an existing recording was replaced without --force"
        if problem is None and (other / "result.json").read_text() != "{}":
            problem = "another run's folder changed"
        if problem is None and outcome.exit_code == 2 and out.exists():
            problem = "refused after the run had written its folder"
        if problem and not verdict.bad:
            verdict = Verdict("rerun: touched", True, problem, example)
        conclude("outdirs-rerun", verdict)


# ----------------------------------------------------------------------------- atlas --out DIR
@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fz-sweep") / "S"
    args = ["sweep", "ibvs-perspective", "--out", str(out), "--workers", "0", "-q"]
    for item in ("sweep.trials=8", "sweep.chunk=8", "sweep.translation_m=[0.0, 0.2]",
                 "sweep.rotation_deg=[0.0, 40.0]", "simulation.iterations=30"):  # fmt: skip
        args += ["--set", item]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    return out


TARGETS = ["new", "user files", "run folder", "atlas folder", "file", "link to victim", "/", "/proc/a"]


@FUZZ
@given(kind=st.sampled_from(TARGETS), force=st.booleans())
def test_atlas_out_never_overwrites_what_it_does_not_own(sweep_folder: Path, kind: str, force: bool) -> None:
    with tempfile.TemporaryDirectory(prefix="fz-atlas-") as tmp:
        root = Path(tmp)
        _, victim_dir, snapshot = _world(root)
        target = root / "A"
        if kind == "user files":
            target.mkdir()
            (target / "summary.csv").write_text("my own table")
            (target / "notes.txt").write_text("notes")
        elif kind in ("run folder", "atlas folder"):
            target.mkdir()
            for name in ("result.json", "trajectory.csv") if kind == "run folder" else ("summary.csv",):
                (target / name).write_text("earlier")
        elif kind == "file":
            target.write_text("a file")
        elif kind == "link to victim":
            target.symlink_to(victim_dir)
        elif kind in ("/", "/proc/a"):
            target = Path(kind)
        before = _system_names()
        args = ["atlas", str(sweep_folder), "--out", str(target)]
        outcome = run_cli(args + (["--force"] if force else []), SECONDS)
        example = {"kind": kind, "force": force}
        verdict = classify(outcome, [str(target)], (0,), example, "atlas")
        problem = None if kind == "link to victim" and force else _victims_intact(root, snapshot)
        if problem is None and kind == "user files":
            if (target / "notes.txt").read_text() != "notes":
                problem = "the user's notes.txt changed"
            elif not force and (target / "summary.csv").read_text() != "my own table":
                problem = "the user's summary.csv was replaced without --force"
        if problem is None and kind == "run folder" and outcome.exit_code == 0:
            from omniservo.rundir import check_target

            try:
                check_target(target)
            except OSError as exc:
                problem = f"a later run there is refused: {exc}"
        created = {f: names - before[f] for f, names in _system_names().items() if names - before[f]}
        for folder, names in created.items():  # never left behind, whatever the verdict
            for n in names:
                (folder / n).unlink(missing_ok=True)
        if problem is None and created:
            problem = f"created in a system folder: {created}"
        if problem and not verdict.bad:
            verdict = Verdict("atlas: touched", True, problem, example)
        conclude("outdirs-atlas", verdict)
