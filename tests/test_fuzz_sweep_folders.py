"""Damaged and contended sweep folders.

- **Damaged folders**: 1–3 drawn mutations of a finished sweep's folder (``sweep.json`` keys
  deleted, retyped or cut, its bytes cut or replaced; chunk files cut, emptied, overwritten in
  the middle, replaced by another chunk or by junk, deleted; the ledger cut, emptied, deleted or
  edited). Then ``load_sweep``, ``omniservo atlas`` and a resume each either give the
  undamaged sweep's rows exactly, or refuse in one line naming a file of the folder; a resume
  refused for a damaged state file succeeds with ``--force``; after the resume the folder
  loads back as the undamaged sweep, row for row.
- **Concurrent sweeps**: while a sweep holds its folder (at a drawn chunk), a second one into
  the same folder — same or other seed, trials or chunk size, ``--force`` or not, through
  the command line or the Python API — is refused in one line, changes nothing in the folder,
  and the first ends with its own results. Two command-line sweeps started at once: one runs,
  the other is refused, and the folder holds the one that ran.

Counts: ``OMNISERVO_FUZZ_SURVEY=FILE`` (see :mod:`tests.fuzzing`).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from omniservo import load_sweep
from omniservo.errors import OmniservoError
from omniservo.sweeps.driver import execute
from omniservo.sweeps.plan import make_plan
from tests.fuzzing import FUZZ, Verdict, conclude, message_problem, run_cli, short
from tests.sweeps.conftest import SCENARIO, SWEEP, assert_same_rows

ROOT = Path(__file__).resolve().parents[1]
SMALL = [*SWEEP, "sweep.trials=12", "sweep.chunk=4", "simulation.iterations=40"]
"""3 chunks of 4 trials."""
LEDGER = "chunks.jsonl"
VALUES = [None, "x", "", -1, 0, 2, 1.5, True, [], {}, [1], {"a": 1}, "0" * 64, 10**30]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    folder = tmp_path_factory.mktemp("reference") / "sweep"
    execute(make_plan(SCENARIO, SMALL), folder, workers=0)
    return folder, load_sweep(folder)


# ------------------------------------------------------------------------------ the mutations
def _state_mutation(data: st.DataObject, path: Path) -> str:
    op = data.draw(st.sampled_from(["delete", "retype", "retype", "nested", "cut", "junk"]), label="state op")
    if op == "cut":
        raw = path.read_bytes()
        n = data.draw(st.integers(0, len(raw) - 1), label="cut at")
        path.write_bytes(raw[:n])
        return f"sweep.json cut at {n}"
    if op == "junk":
        junk = data.draw(st.sampled_from([b"", b"{}", b"[]", b"null", b"\xff\xfe", b'{"format": 1}']))
        path.write_bytes(junk)
        return f"sweep.json = {junk!r}"
    try:
        state = json.loads(path.read_text())
    except ValueError:  # already cut or replaced by an earlier mutation
        state = None
    if not isinstance(state, dict) or not state:
        return "sweep.json: no key left to change"
    keys = sorted(state)
    key = data.draw(st.sampled_from(keys), label="key")
    if op == "delete":
        del state[key]
        done = f"delete {key}"
    elif op == "retype":
        state[key] = data.draw(st.sampled_from(VALUES), label="value")
        done = f"{key} = {short(state[key], 40)}"
    else:
        inner = data.draw(st.sampled_from(["variants", "scenario"]))
        node = state.get(inner)
        node = node[0] if isinstance(node, list) and node else node
        if not isinstance(node, dict) or not node:
            return f"sweep.json: {inner} is no longer a table"
        sub = data.draw(st.sampled_from(sorted(node)), label="subkey")
        node[sub] = data.draw(st.sampled_from(VALUES), label="value")
        done = f"{inner}.{sub} = {short(node[sub], 40)}"
    path.write_text(json.dumps(state))
    return done


def _file_mutation(data: st.DataObject, path: Path, siblings: list[Path]) -> str:
    if not path.exists():
        return f"{path.name} absent"
    raw = path.read_bytes()
    op = data.draw(st.sampled_from(["cut", "empty", "flip", "copy", "junk", "delete"]), label="file op")
    if op == "cut":
        n = data.draw(st.integers(0, max(len(raw) - 1, 0)), label="cut at")
        path.write_bytes(raw[:n])
        return f"{path.name} cut at {n}"
    if op == "empty":
        path.write_bytes(b"")
        return f"{path.name} emptied"
    if op == "flip":
        at = data.draw(st.integers(0, max(len(raw) - 1, 0)), label="offset")
        width = data.draw(st.integers(1, 32), label="width")
        damaged = bytearray(raw)
        for i in range(at, min(at + width, len(raw))):
            damaged[i] ^= 0xA5
        path.write_bytes(bytes(damaged))
        return f"{path.name} bytes {at}+{width} flipped"
    if op == "copy":
        other = data.draw(st.sampled_from(siblings), label="copied")
        if other.exists() and other != path:
            shutil.copyfile(other, path)
        return f"{path.name} = copy of {other.name}"
    if op == "junk":
        path.write_bytes(b"PAR1" + b"\x00" * 40 + b"PAR1")
        return f"{path.name} = junk"
    path.unlink()
    return f"{path.name} deleted"


def damage(data: st.DataObject, out: Path) -> list[str]:
    """Apply 1–3 drawn mutations to the sweep folder ``out``; their descriptions."""
    chunks = sorted((out / "results").glob("chunk-*.parquet"))
    done: list[str] = []
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        where = data.draw(st.sampled_from(["state", "chunk", "chunk", "ledger"]), label="where")
        if where == "state" and (out / "sweep.json").exists():
            done.append(_state_mutation(data, out / "sweep.json"))
        elif where == "chunk":
            done.append(_file_mutation(data, data.draw(st.sampled_from(chunks)), chunks))
        elif where == "ledger":
            done.append(_file_mutation(data, out / LEDGER, [out / LEDGER]))
    return done


# ------------------------------------------------------------------------------ the probes
def _refusal(exc: BaseException, out: Path) -> str | None:
    """Why ``exc`` is not a proper refusal of a damaged folder, or None."""
    if not isinstance(exc, OmniservoError):
        return f"{type(exc).__name__}: {short(str(exc), 160)}"
    return message_problem(str(exc), [str(out)])


def _probe(out: Path, reference: Any, tmp: Path) -> str | None:
    """The first problem of ``load_sweep``, ``atlas`` and a resume on the damaged ``out``."""
    try:
        table = load_sweep(out)
    except Exception as exc:
        if (problem := _refusal(exc, out)) is not None:
            return f"load_sweep: {problem}"
    else:
        try:
            assert_same_rows(table, reference)
        except AssertionError as exc:
            return f"load_sweep returned other rows: {short(str(exc), 120)}"
    r = run_cli(["atlas", str(out), "--out", str(tmp / "atlas")])
    if r.exception is not None:
        return f"atlas: {type(r.exception).__name__} at {r.where}: {short(str(r.exception), 120)}"
    if r.exit_code not in (0, 2):
        return f"atlas: exit {r.exit_code}"
    if r.exit_code == 2 and (problem := message_problem(r.stderr or r.stdout, [str(out)])) is not None:
        return f"atlas: {problem}"
    plan = make_plan(SCENARIO, SMALL)
    try:
        execute(plan, out, workers=0)
    except Exception as exc:
        if (problem := _refusal(exc, out)) is not None:
            return f"resume: {problem}"
        try:
            execute(plan, out, workers=0, force=True)
        except Exception as forced:
            return f"resume --force: {type(forced).__name__}: {short(str(forced), 120)}"
    try:
        assert_same_rows(load_sweep(out), reference)
    except Exception as exc:
        return f"after the resume: {type(exc).__name__}: {short(str(exc), 120)}"
    return None


@FUZZ
@given(data=st.data())
def test_damaged_sweep_folders(data: st.DataObject, reference: tuple[Path, Any]) -> None:
    with tempfile.TemporaryDirectory(prefix="omniservo-fuzz-sweep-") as tmp:
        out = Path(tmp) / "sweep"
        shutil.copytree(reference[0], out)
        mutations = damage(data, out)
        problem = _probe(out, reference[1], Path(tmp))
        example = {"mutations": mutations}
        verdict = Verdict("damaged folder: " + ("bad" if problem else "handled"), problem is not None)
        verdict.detail, verdict.example = problem or "", example
        conclude("sweep-folders", verdict)


# ------------------------------------------------------------------------------ concurrency
def _snapshot(out: Path) -> dict[str, tuple[int, int]]:
    """Every file of ``out`` (but the lock's own) with its size and modification time."""
    return {
        str(p.relative_to(out)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(out.rglob("*"))
        if p.is_file() and not p.name.startswith(".omniservo")
    }


@FUZZ
@given(
    at=st.integers(0, 3),
    seed=st.sampled_from([7, 8]),
    trials=st.sampled_from([12, 16]),
    chunk=st.sampled_from([4, 3]),
    force=st.booleans(),
    cli=st.booleans(),
)
def test_concurrent_sweeps(at: int, seed: int, trials: int, chunk: int, force: bool, cli: bool) -> None:
    second = [*SMALL, f"sweep.seed={seed}", f"sweep.trials={trials}", f"sweep.chunk={chunk}"]
    problems: list[str] = []
    calls = [0]
    with tempfile.TemporaryDirectory(prefix="omniservo-fuzz-race-") as tmp:
        out = Path(tmp) / "sweep"

        def progress(*_: int) -> None:  # inside the first sweep, with the folder held
            calls[0] += 1
            if calls[0] != at + 1:
                return
            before = _snapshot(out)
            if cli:
                args = ["sweep", SCENARIO, "--out", str(out), "--workers", "0", "-q"]
                r = run_cli(args + [a for s in second for a in ("--set", s)] + (["--force"] if force else []))
                if r.exception is not None or r.exit_code != 2:
                    problems.append(f"second sweep: exit {r.exit_code} {r.exception!r}")
                elif (problem := message_problem(r.stderr or r.stdout, [str(out)])) is not None:
                    problems.append(f"second sweep: {problem}")
            else:
                try:
                    execute(make_plan(SCENARIO, second), out, workers=0, force=force)
                    problems.append("second sweep ran")
                except OmniservoError as exc:
                    if (problem := message_problem(str(exc), [str(out)])) is not None:
                        problems.append(f"second sweep: {problem}")
            if _snapshot(out) != before:
                problems.append("the refused sweep changed the folder")

        plan = make_plan(SCENARIO, SMALL)
        try:
            execute(plan, out, workers=0, progress=progress)
            state = json.loads((out / "sweep.json").read_text())
            if state["fingerprint"] != plan.fingerprint or load_sweep(out).num_rows != 12:
                problems.append("the first sweep's results are not in the folder")
        except Exception as exc:
            problems.append(f"first sweep: {type(exc).__name__}: {short(str(exc), 120)}")
    example = {"at": at, "seed": seed, "trials": trials, "chunk": chunk, "force": force, "cli": cli}
    verdict = Verdict("concurrent sweep: " + ("bad" if problems else "handled"), bool(problems))
    verdict.detail, verdict.example = "; ".join(problems), example
    conclude("sweep-folders", verdict)


def test_two_sweep_commands_started_together(tmp_path: Path) -> None:
    out = tmp_path / "D"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    base = [sys.executable, "-m", "omniservo", "sweep", SCENARIO, "--out", str(out), "--workers", "0", "-q"]
    many = [*SMALL, "sweep.trials=200", "sweep.chunk=10"]
    procs = [
        subprocess.Popen(
            base + [a for s in [*many, f"sweep.seed={seed}"] for a in ("--set", s)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (7, 8)
    ]
    ends = [p.communicate(timeout=600) for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 2], (codes, ends)
    winner, loser = (0, 1) if codes[0] == 0 else (1, 0)
    lines = [ln for ln in ends[loser][1].splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and str(out) in lines[0], ends[loser]
    assert "another omniservo run" in lines[0] or "holds another sweep" in lines[0]
    state = json.loads((out / "sweep.json").read_text())
    assert state["seed"] == (7, 8)[winner]
    assert load_sweep(out).num_rows == 200
