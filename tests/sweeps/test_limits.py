"""What the ``[sweep]`` table accepts runs, or is refused before the folder is touched: the
number of chunks, a chunk above one batch's working-memory budget, a robot scenario given
camera-pose ranges."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo import runner, simulate
from omniservo.cli import app
from omniservo.errors import ScenarioError
from omniservo.scenarios.loader import load_scenario
from omniservo.sweeps.plan import make_plan

BASE = ["sweep.rotation_deg=[0, 20]", "simulation.iterations=50"]
MAX_CHUNKS = 1_000_000  # the documented limit


def _cli(*args: str) -> tuple[int, list[str], float]:
    """Exit code, non-empty output lines and wall time (s) of the command."""
    start = time.monotonic()
    result = CliRunner().invoke(app, list(args))
    lines = [line for line in result.output.splitlines() if line.strip()]
    return result.exit_code, lines, time.monotonic() - start


def _sweep_args(out: Path, *extra: str) -> list[str]:
    args = ["sweep", "ibvs-perspective", "--out", str(out), "--workers", "0", "--quiet", *extra]
    for item in BASE:
        args += ["--set", item]
    return args


def test_more_chunks_than_the_limit_are_refused_naming_the_chunk(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"sweep\.chunk: 1000000000 trials in chunks of 1 make"):
        make_plan("ibvs-perspective", BASE, trials=10**9, chunk=1)
    least = 10**9 // MAX_CHUNKS
    assert make_plan("ibvs-perspective", BASE, trials=10**9, chunk=least).chunks == MAX_CHUNKS
    with pytest.raises(ScenarioError, match=rf"use --chunk {least} or more"):
        make_plan("ibvs-perspective", BASE, trials=10**9, chunk=least - 1)
    out = tmp_path / "out"
    code, lines, seconds = _cli(*_sweep_args(out, "--trials", "1000000000", "--chunk", "1"))
    assert code == 2 and len(lines) == 1 and "sweep.chunk" in lines[0], lines
    assert seconds < 60 and not out.exists()


def _most(scenario: str, overrides: list[str]) -> int:
    """The largest chunk the plan admits, read from its refusal of a chunk of 10⁶."""
    with pytest.raises(ScenarioError, match=r"sweep\.chunk: a chunk runs 1000000 trials") as exc:
        make_plan(scenario, overrides, trials=10**6, chunk=10**6)
    found = re.search(r"use --chunk (\d+) or less", str(exc.value))
    assert found is not None, str(exc.value)
    return int(found.group(1))


class _ReachedError(Exception):
    pass


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("ibvs-perspective", BASE),  # a fused loop
        ("tahri-rotation", [*BASE, "sweep.trials=1"]),  # the per-operation loop
    ],
)
def test_the_largest_chunk_is_the_largest_batch_simulate_runs(
    scenario: str, overrides: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    most = _most(scenario, overrides)
    assert make_plan(scenario, overrides, trials=most + 5, chunk=most).chunk == most
    with pytest.raises(ScenarioError, match=rf"a chunk runs {most + 1} trials"):
        make_plan(scenario, overrides, trials=most + 5, chunk=most + 1)
    sc = load_scenario(scenario)
    poses = np.tile([0.0, 0.0, -0.1, 0.0, 0.0, 0.0], (most + 1, 1))
    split: list[int] = []

    def in_chunks(scenario: object, init: np.ndarray, size: int, *args: object) -> None:
        split.append(size)
        raise _ReachedError

    def reached(*args: object, **kwargs: object) -> None:
        raise _ReachedError

    monkeypatch.setattr(runner, "_in_chunks", in_chunks)
    with pytest.raises(_ReachedError):  # one more than a pass admits: run in chunks of `most`
        simulate(sc, poses, record="final")
    assert split == [most]
    monkeypatch.setattr(runner, "run", reached)  # past the batch checks: the loop would start
    with pytest.raises(_ReachedError):
        simulate(sc, poses[:most], record="final")
    assert split == [most]  # in one pass


@pytest.mark.parametrize("chunk", ["300000", "1000000"])
def test_a_chunk_above_the_budget_is_refused_before_the_folder(tmp_path: Path, chunk: str) -> None:
    out = tmp_path / "out"
    code, lines, _ = _cli(*_sweep_args(out, "--trials", chunk, "--chunk", chunk))
    assert code == 2 and len(lines) == 1, lines
    expected = rf"sweep\.chunk: a chunk runs {chunk} trials .* use --chunk \d+ or less"
    assert re.search(expected, lines[0]), lines
    assert not out.exists()


def test_a_sweep_folder_is_untouched_by_a_rerun_with_a_chunk_above_the_budget(tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, lines, _ = _cli(*_sweep_args(out, "--trials", "4", "--chunk", "2"))
    assert code == 0, lines
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    code, lines, _ = _cli(*_sweep_args(out, "--trials", "300000", "--chunk", "300000"))
    assert code == 2 and len(lines) == 1 and "sweep.chunk" in lines[0], lines
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_robot_scenario_given_camera_pose_ranges_is_refused_before_the_folder(tmp_path: Path) -> None:
    overrides = ["sweep.trials=2", "sweep.rotation_deg=[0, 5]"]
    with pytest.raises(
        ScenarioError, match=r"robot-panda-fisheye-homography.*sweep\.rotation_deg: a \[robot\] sweep"
    ):
        make_plan("robot-panda-fisheye-homography", overrides)
    out = tmp_path / "out"
    args = ["sweep", "robot-panda-fisheye-homography", "--out", str(out), "--workers", "0", "-q"]
    for item in overrides:
        args += ["--set", item]
    code, lines, _ = _cli(*args)
    assert code == 2 and len(lines) == 1, lines
    assert "sweep.rotation_deg: a [robot] sweep draws joint configurations" in lines[0], lines
    assert "sweep.joint_offset_deg" in lines[0], lines
    assert not out.exists()
