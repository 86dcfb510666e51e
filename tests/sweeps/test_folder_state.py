"""A sweep folder as state: locked against a second sweep, ``sweep.json`` validated by its
schema and fingerprint, every chunk verified against the checksum in the ledger (a damaged
one named and computed again), one appended line per finished chunk, and messages that say
what differs and what can be done."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from omniservo import load_sweep, sweep
from omniservo.cli import app
from omniservo.errors import OmniservoError
from omniservo.sweeps import dataset, driver
from omniservo.sweeps.driver import execute
from omniservo.sweeps.plan import make_plan
from omniservo.sweeps.state import StateError
from tests.sweeps.conftest import SCENARIO, SWEEP, assert_same_rows

LEDGER = "chunks.jsonl"
SMALL = [*SWEEP, "sweep.trials=16", "sweep.chunk=4", "simulation.iterations=60"]
"""4 chunks of 4 trials (seed 7)."""


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    """A finished sweep folder (never modified: tests work on copies) and its table."""
    folder = tmp_path_factory.mktemp("finished") / "sweep"
    execute(make_plan(SCENARIO, SMALL), folder, workers=0)
    return folder, load_sweep(folder)


def _copy(finished: tuple[Path, Any], tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(finished[0], out)
    return out


def _one_line(result: Any) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    return lines[0]


# ---------------------------------------------------------------------------------- the lock
def test_a_second_sweep_into_a_running_sweeps_folder_is_refused_even_forced(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the lock is taken before any cluster starts: a refused sweep never reaches Dask
    monkeypatch.setattr(driver, "_client", lambda *_: pytest.fail("started a cluster"))
    out = tmp_path / "D"
    mine = make_plan(SCENARIO, [*SMALL, "sweep.seed=7"])
    other = make_plan(SCENARIO, [*SMALL, "sweep.seed=8"])
    refusals: list[str] = []

    def progress(*_: int) -> None:  # runs while the first sweep holds the folder
        if refusals:
            return
        for plan, force in ((other, False), (other, True), (mine, False)):
            with pytest.raises(StateError, match=r"another omniservo run .* is writing into this") as exc:
                execute(plan, out, workers=1, force=force)
            refusals.append(str(exc.value))
        result = CliRunner().invoke(
            app,
            ["sweep", SCENARIO, "--out", str(out), "--workers", "2", "-q", "--force"]
            + [a for s in [*SMALL, "sweep.seed=8"] for a in ("--set", s)],
        )
        assert result.exit_code == 2
        refusals.append(_one_line(result))

    execute(mine, out, workers=0, progress=progress)
    assert len(refusals) == 4 and all("\n" not in r for r in refusals)
    assert "rerun" not in refusals[-1] and "chunks kept" not in refusals[-1]
    state = json.loads((out / "sweep.json").read_text())
    assert state["fingerprint"] == mine.fingerprint and state["seed"] == 7
    assert load_sweep(out).num_rows == 16
    assert not (out / ".omniservo.lock").exists()  # released at the end


# ---------------------------------------------------------------------------------- sweep.json
@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.pop("chunks"), r"sweep\.json: chunks: field required"),
        (lambda s: s.pop("variants"), r"sweep\.json: variants: field required"),
        (lambda s: s.update(chunks="4"), r"sweep\.json: chunks: input should be a valid integer"),
        (lambda s: s.update(chunks=2), r"sweep\.json: chunks: 2 does not follow from trials = 16"),
        (lambda s: s.update(chunks=-1), r"sweep\.json: chunks: input should be greater than or equal to 1"),
        (lambda s: s.update(complete="yes"), r"sweep\.json: complete: input should be a valid boolean"),
        (lambda s: s.update(variants=[{"label": 3}]), r"sweep\.json: variants\.0\.label: input should be"),
        (lambda s: s.update(fingerprint="abc"), r"sweep\.json: fingerprint: string should match"),
        (lambda s: s.update(seed=8), r"sweep\.json: fingerprint: does not match the recorded scenario"),
        (lambda s: s["scenario"].pop("sweep"), r"sweep\.json: fingerprint: does not match"),
        (lambda s: s.update(name="other"), r"sweep\.json: name: 'other' is not the recorded scenario's"),
        (lambda s: s.update(extra=1), r"sweep\.json: extra: extra inputs are not permitted"),
        (lambda s: s.update(format="omniservo-sweep/1"), r"written by an earlier omniservo"),
    ],
)
def test_a_damaged_state_file_is_one_line_naming_the_key(
    finished: tuple[Path, Any], tmp_path: Path, edit: Any, message: str
) -> None:
    out = _copy(finished, tmp_path)
    state = json.loads((out / "sweep.json").read_text())
    edit(state)
    (out / "sweep.json").write_text(json.dumps(state))
    with pytest.raises(StateError, match=message) as exc:
        load_sweep(out)
    assert "\n" not in str(exc.value)
    line = _one_line(CliRunner().invoke(app, ["atlas", str(out)]))
    assert line.startswith("error:") and "sweep.json" in line
    with pytest.raises(StateError, match=message):  # resuming refuses it too (--force starts over)
        execute(make_plan(SCENARIO, SMALL), out, workers=0)


# ---------------------------------------------------------------------------------- chunks
def _corrupt_page(path: Path) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 3
    data[middle : middle + 16] = b"\xff" * 16  # inside a data page, far from the footer
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (_corrupt_page, "differ from the checksum recorded"),
        (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "cut short or altered"),
        (lambda p: p.write_bytes(b""), "0 bytes where"),
        (lambda p: shutil.copyfile(p.with_name("chunk-000001.parquet"), p), "holds chunk 1 of this sweep"),
    ],
)
def test_a_damaged_chunk_is_named_on_load_and_computed_again_on_resume(
    finished: tuple[Path, Any], tmp_path: Path, damage: Any, reason: str
) -> None:
    out = _copy(finished, tmp_path)
    chunk = out / "results" / "chunk-000002.parquet"
    damage(chunk)
    with pytest.raises(dataset.IncompleteError, match=rf"chunk-000002\.parquet: damaged, .*{reason}") as exc:
        load_sweep(out)
    assert "written by another sweep" not in str(exc.value) and "partial=True" in str(exc.value)
    line = _one_line(CliRunner().invoke(app, ["atlas", str(out)]))
    assert "chunk-000002.parquet" in line and "--partial" in line and "partial=True" not in line
    assert load_sweep(out, partial=True).num_rows == 12  # the three intact chunks
    notes: list[str] = []
    run = execute(make_plan(SCENARIO, SMALL), out, workers=0, notify=notes.append)
    assert run.computed == (2,) and run.reused == (0, 1, 3)
    assert any("chunk-000002.parquet: damaged" in n and "computing it again" in n for n in notes)
    assert_same_rows(load_sweep(out), finished[1])


def test_a_chunk_of_another_sweep_is_named_as_such(finished: tuple[Path, Any], tmp_path: Path) -> None:
    out = _copy(finished, tmp_path)
    other = make_plan(SCENARIO, [*SMALL, "sweep.seed=99"])
    dataset.write_chunk(out, 1, finished[1].slice(0, 4), other.fingerprint)
    with pytest.raises(dataset.IncompleteError, match=r"chunk-000001\.parquet: damaged, written by another"):
        load_sweep(out)


def test_a_missing_or_cut_ledger_costs_only_the_chunks_it_does_not_record(
    finished: tuple[Path, Any], tmp_path: Path
) -> None:
    out = _copy(finished, tmp_path)
    lines = (out / LEDGER).read_text().splitlines(keepends=True)
    assert len(lines) == 5  # the header and one line per chunk
    (out / LEDGER).write_text("".join(lines[:3]) + lines[3][:20])  # a crash in the middle of a line
    with pytest.raises(dataset.IncompleteError, match=r"chunk-000002\.parquet: damaged, not recorded"):
        load_sweep(out)
    run = execute(make_plan(SCENARIO, SMALL), out, workers=0)
    assert run.computed == (2, 3)
    assert_same_rows(load_sweep(out), finished[1])
    (out / LEDGER).unlink()
    assert execute(make_plan(SCENARIO, SMALL), out, workers=0).computed == (0, 1, 2, 3)


# ---------------------------------------------------------------------------------- O(1) writes
def test_a_finished_chunk_appends_one_line_and_never_rewrites_the_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    writes: list[bool] = []
    real = driver.write_state

    def counted(*args: Any, **kwargs: Any) -> None:
        writes.append(True)
        real(*args, **kwargs)

    monkeypatch.setattr(driver, "write_state", counted)
    sizes: list[int] = []
    out = tmp_path / "D"
    plan = make_plan(SCENARIO, [*SMALL, "sweep.chunk=2"])  # 8 chunks
    execute(plan, out, workers=0, progress=lambda *_: sizes.append(_size(out / LEDGER)))
    assert len(writes) == 2  # at the start and once complete, whatever the number of chunks
    steps = [b - a for a, b in itertools.pairwise(sizes)]
    assert len(steps) == 8 and max(steps) < 120  # one short line per chunk
    assert json.loads((out / "sweep.json").read_text())["complete"] is True


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


# ---------------------------------------------------------------------------------- messages
def test_a_changed_seed_names_both_seeds_and_a_complete_sweep_is_not_resumed(
    finished: tuple[Path, Any], tmp_path: Path
) -> None:
    out = _copy(finished, tmp_path)
    with pytest.raises(StateError) as exc:
        execute(make_plan(SCENARIO, [*SMALL, "sweep.seed=8"]), out, workers=0)
    text = str(exc.value)
    assert "the seed differs: 7 there, 8 now" in text and "complete" in text
    assert "resume" not in text and "ibvs-perspective" not in text
    with pytest.raises(StateError, match=r"the scenario differs at control\.gain: 0\.5 there, 0\.9 now"):
        execute(make_plan(SCENARIO, [*SMALL, "control.gain=0.9"]), out, workers=0)


def test_a_failure_a_resume_cannot_fix_does_not_advise_resuming(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []

    def failing(plan: Any, c: int) -> Any:
        calls.append(c)
        if c == 1:
            raise OmniservoError("ibvs-perspective: sweep: trial 5 found no visible pose in 3 draws")
        return real(plan, c)

    real = driver.run_chunk
    monkeypatch.setattr(driver, "run_chunk", failing)
    out = tmp_path / "D"
    args = ["sweep", SCENARIO, "--out", str(out), "--workers", "0", "-q"]
    result = CliRunner().invoke(app, args + [a for s in SMALL for a in ("--set", s)])
    assert result.exit_code == 2
    line = _one_line(result)
    assert "trial 5 found no visible pose" in line and f"1 of 4 chunks kept in {out}" in line
    advice = line.replace(str(out), "D")  # the test's folder name holds "resume"
    assert "rerun" not in advice and "resume" not in advice
    refused = CliRunner().invoke(app, args + [a for s in [*SMALL, "sweep.seed=8"] for a in ("--set", s)])
    assert refused.exit_code == 2 and "kept" not in _one_line(refused)  # nothing of its own was written


def test_unfinished_sweep_messages_name_the_option_of_their_interface(
    finished: tuple[Path, Any], tmp_path: Path
) -> None:
    out = _copy(finished, tmp_path)
    (out / "results" / "chunk-000003.parquet").unlink()
    with pytest.raises(dataset.IncompleteError, match=r"unfinished \(3 of 4 chunks\).*partial=True"):
        load_sweep(out)
    line = _one_line(CliRunner().invoke(app, ["atlas", str(out)]))
    assert "unfinished (3 of 4 chunks)" in line and "--partial" in line and "partial=True" not in line


# ---------------------------------------------------------------------------------- API misuse
@pytest.mark.parametrize("folder", [None, 123, b"runs/sweep", ""])
def test_load_sweep_refuses_a_folder_that_is_no_path(folder: Any) -> None:
    with pytest.raises(TypeError, match=r"^folder: expected a folder path \(str or pathlib\.Path\), got "):
        load_sweep(folder)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"progress": 5}, r"^progress: expected a function progress\(done, total, converged, rows\)"),
        ({"variants": "abc"}, r"^variants: expected a list of strings, got 'abc'$"),
        ({"variants": ["", 3]}, r"^variants: expected a list of strings"),
        ({"overrides": "control.gain=1"}, r"^overrides: expected a list of strings"),
        ({"out": 7}, r"^out: expected a folder path"),
    ],
)
def test_sweep_refuses_misused_arguments_before_running(
    kwargs: dict[str, Any], message: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(driver, "run_chunk", lambda *_: pytest.fail("ran a chunk"))
    with pytest.raises(TypeError, match=message):
        sweep(SCENARIO, overrides=kwargs.pop("overrides", SMALL), workers=0, **kwargs)
