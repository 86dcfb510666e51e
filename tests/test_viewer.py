"""The Rerun recording of a run: read back, its entities and its frames match the run."""

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.cli import app

rerun_chunk = pytest.importorskip("rerun.chunk")
runner = CliRunner()


def _read(path: Path) -> tuple[dict[str, set[int]], set[str], dict[str, list[float]]]:
    """Per entity: the iterations it has data at; the static entities; the scalar series."""
    frames: dict[str, set[int]] = defaultdict(set)
    static: set[str] = set()
    scalars: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for chunk in rerun_chunk.RrdReader(path).stream():
        entity = str(chunk.entity_path)
        batch = chunk.to_record_batch()
        if chunk.is_static:
            static.add(entity)
            continue
        ks = batch.column("iteration").to_pylist()
        frames[entity].update(ks)
        if "Scalars:scalars" in batch.schema.names:
            values = batch.column("Scalars:scalars").to_pylist()
            scalars[entity] += [(k, v[0]) for k, v in zip(ks, values, strict=True)]
    series = {e: [v for _, v in sorted(kv)] for e, kv in scalars.items()}
    return frames, static, series


@pytest.mark.parametrize(("name", "cameras"), [("ibvs-perspective", 1), ("comport-three-camera-rig", 3)])
def test_the_recording_holds_every_frame_of_the_run(tmp_path: Path, name: str, cameras: int) -> None:
    rrd = tmp_path / "run.rrd"
    out = tmp_path / "out"
    r = runner.invoke(app, ["run", name, "--no-plots", "-q", "--out", str(out), "--rerun", str(rrd)])
    assert r.exit_code == 0, r.output
    n = json.loads((out / "result.json").read_text())["iterations"]
    frames, static, series = _read(rrd)
    every = set(range(n))
    for entity in ("/world/sensor", "/world/rays", "/plots/error_norm", "/plots/twist/vx", "/plots/twist/wz",
                   "/plots/pose_error/tx", "/plots/pose_error/rotation_deg"):  # fmt: skip
        assert frames[entity] == every, entity
    for i in range(cameras):
        assert frames[f"/image/camera_{i}/current"] == every
        assert f"/image/camera_{i}/desired" in static and f"/world/sensor/camera_{i}" in static
    assert {"/world/target", "/world/desired", "/world/path"} <= static
    rows = (out / "trajectory.csv").read_text().splitlines()[1:]
    error_norm = [float(row.split(",")[14]) for row in rows]
    np.testing.assert_allclose(series["/plots/error_norm"], error_norm, rtol=1e-12)
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_bad_recording_path_is_bad_input(tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["run", "ibvs-perspective", "--rerun", str(tmp_path / "x.txt"), "--out", str(tmp_path / "o")]
    )
    assert r.exit_code == 2 and "--rerun" in r.stderr
