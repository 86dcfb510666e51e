"""A sweep's trial i is ``simulate(scenario, initial=<its pose>, trial_ids=[i])`` run alone,
noise included, however the sweep ran (in this process or on Dask workers)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from omniservo import load_scenario, load_sweep, simulate, sweep
from omniservo.sweeps.plan import make_plan
from tests.sweeps.conftest import SCENARIO, SWEEP, VARIANTS, assert_same_rows


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    base = tmp_path_factory.mktemp("equivalence")
    local = sweep(SCENARIO, base / "local", overrides=SWEEP, variants=VARIANTS, workers=0)
    dask = sweep(SCENARIO, base / "dask", overrides=SWEEP, variants=VARIANTS, workers=1)
    return {"local": local, "dask": dask, "folder": base / "dask"}


def test_each_trial_equals_its_run_alone(results: dict[str, Any]) -> None:
    table = results["dask"]
    rows = table.to_pylist()
    assert len(rows) == 2 * 40
    assert [r["variant"] for r in rows] == ["base"] * 40 + ["control.gain=1.2"] * 40
    assert [r["trial"] for r in rows] == list(range(40)) * 2
    checked = 0
    for variant in VARIANTS:
        sc = load_scenario(SCENARIO, [*SWEEP, *([variant] if variant else [])])
        label = variant or "base"
        for r in [r for r in rows if r["variant"] == label][::7]:
            pose = [r[k] for k in ("tx", "ty", "tz", "tux", "tuy", "tuz")]
            alone = simulate(sc, [pose], trial_ids=[r["trial"]], record="final")
            assert str(alone.stop_reason[0]) == r["stop_reason"]
            assert int(alone.iterations[0]) == r["iterations"]
            final = [r[f"final_{k}"] for k in ("tx", "ty", "tz", "tux", "tuy", "tuz")]
            np.testing.assert_allclose(alone.final_pose[0], final, rtol=0, atol=1e-12)
            np.testing.assert_allclose(
                alone.final_translation_error_m[0], r["final_translation_error_m"], atol=1e-12
            )
            checked += 1
    assert checked >= 12
    # the noise matters: the same poses without noise end elsewhere
    sc = load_scenario(SCENARIO, [*SWEEP, "simulation.noise_px=0"])
    r = rows[0]
    quiet = simulate(
        sc, [[r[k] for k in ("tx", "ty", "tz", "tux", "tuy", "tuz")]], trial_ids=[0], record="final"
    )
    assert (
        np.abs(quiet.final_pose[0] - [r[f"final_{k}"] for k in ("tx", "ty", "tz", "tux", "tuy", "tuz")]).max()
        > 1e-9
    )


def test_in_process_and_dask_sweeps_agree_row_for_row(results: dict[str, Any]) -> None:
    assert_same_rows(results["local"], results["dask"])


def test_the_sweep_is_recorded_and_loads_back(results: dict[str, Any]) -> None:
    import json

    folder = results["folder"]
    assert isinstance(folder, Path)
    state = json.loads((folder / "sweep.json").read_text())
    plan = make_plan(SCENARIO, SWEEP, VARIANTS)
    assert state["fingerprint"] == plan.fingerprint
    assert state["complete"] and state["chunks"] == 5
    ledger = (folder / "chunks.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["chunk"] for line in ledger[1:]) == list(range(5))
    assert (
        state["seed"] == 7
        and state["version"]
        and [v["label"] for v in state["variants"]] == ["base", "control.gain=1.2"]
    )
    assert state["scenario"]["sweep"]["trials"] == 40
    assert sorted(p.name for p in (folder / "results").iterdir()) == [
        f"chunk-{c:06d}.parquet" for c in range(5)
    ]
    assert_same_rows(load_sweep(folder), results["dask"])


def test_every_variant_starts_from_the_same_poses(results: dict[str, Any]) -> None:
    table = results["local"]
    pose = np.stack([table.column(k).to_numpy() for k in ("tx", "ty", "tz", "tux", "tuy", "tuz")], 1)
    np.testing.assert_array_equal(pose[:40], pose[40:])
