"""The atlas: Wilson intervals against hand-worked values, binned shares against counts, and
the ``sweep`` / ``atlas`` commands end to end."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.output_names import ATLAS_FIGURES
from omniservo.sweeps.stats import wilson
from omniservo.sweeps.summary import Results, by_rotation, edges, share_map, summary_rows
from tests.sweeps.conftest import SCENARIO, SWEEP


def test_wilson_interval_hand_worked_values() -> None:
    # k = 5, n = 10: centre (5 + z²/2)/(10 + z²) = 0.5, half-width z √(2.5 + z²/4)/(10 + z²)
    lo, hi = wilson(5, 10)
    z = 1.959963984540054
    half = z * np.sqrt(2.5 + z * z / 4) / (10 + z * z)
    assert lo == pytest.approx(0.5 - half, abs=1e-15) and hi == pytest.approx(0.5 + half, abs=1e-15)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=5e-5)
    lo, hi = wilson(0, 10)  # never empty at k = 0: (0, z²/(n + z²))
    assert lo == 0.0 and hi == pytest.approx(z * z / (10 + z * z), abs=1e-15)
    lo, hi = wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(10 / (10 + z * z), abs=1e-15)
    lo, hi = wilson(np.array([0, 3]), np.array([0, 4]))
    assert np.isnan(lo[0]) and np.isnan(hi[0]) and 0 < lo[1] < 0.75 < hi[1] < 1


def test_wilson_covers_the_true_share_about_95_percent_of_the_time() -> None:
    rng = np.random.default_rng(1)
    n, p = 80, 0.3
    k = rng.binomial(n, p, size=20_000)
    lo, hi = wilson(k, n)
    coverage = np.mean((lo <= p) & (p <= hi))
    assert 0.93 < coverage < 0.97


def _results() -> Results:
    rot = np.array([5.0, 5.0, 15.0, 15.0, 15.0, 25.0, 5.0, 25.0])
    tr = np.array([0.1, 0.3, 0.1, 0.3, 0.3, 0.1, 0.1, 0.3])
    conv = np.array([1, 1, 1, 0, 0, 0, 1, 1], bool)
    labels = ["a", "b"]
    return Results(
        labels,
        np.array(["a"] * 6 + ["b"] * 2),
        tr,
        rot,
        conv,
        np.where(conv, "converged", "features_lost"),
        np.arange(8, dtype=np.int64),
        np.zeros(8, dtype=np.int64),
    )


def test_binned_shares_are_the_counts() -> None:
    res = _results()
    r_edges = edges(res.rotation_deg, [5.0, 15.0, 25.0])
    t_edges = edges(res.translation_m, [0.1, 0.3])
    np.testing.assert_allclose(r_edges, [0, 10, 20, 30])
    np.testing.assert_allclose(t_edges, [0.0, 0.2, 0.4])
    share, count = share_map(res, "a", t_edges, r_edges)
    np.testing.assert_array_equal(count, [[1, 1, 1], [1, 2, 0]])
    np.testing.assert_array_equal(share[0], [1, 1, 0])
    assert share[1, 0] == 1 and share[1, 1] == 0 and np.isnan(share[1, 2])
    n, s, lo, hi = by_rotation(res, "a", r_edges)
    np.testing.assert_array_equal(n, [2, 3, 1])
    np.testing.assert_allclose(s, [1, 1 / 3, 0])
    assert (lo <= s).all() and (s <= hi).all()
    rows = summary_rows(res)
    assert [(r["variant"], r["trials"], r["converged"]) for r in rows] == [("a", 6, 3), ("b", 2, 2)]
    assert rows[0]["stop_features_lost"] == 3 and rows[1]["median_iterations_converged"] == 6.5


def test_sweep_and_atlas_commands(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "sweep"
    args = [
        "sweep",
        SCENARIO,
        "--out",
        str(out),
        "--workers",
        "0",
        "--variant",
        "",
        "--variant",
        "control.gain=1.5",
    ]
    grid = "sweep.grid={translation_m=[0.05, 0.15], rotation_deg=[5, 20], per_cell=4}"
    for item in [
        s for s in SWEEP if not s.startswith(("sweep.trials", "sweep.translation", "sweep.rotation"))
    ]:
        args += ["--set", item]
    args += ["--set", grid]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "control.gain=1.5" in result.output and "computed 2 chunks" in result.output
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and "computed 0 chunks, reused 2" in again.output
    result = runner.invoke(app, ["atlas", str(out), "--out", str(tmp_path / "atlas")])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in (tmp_path / "atlas").iterdir())
    assert names == sorted([*(f"{n}.png" for n in ATLAS_FIGURES), "atlas.html", "summary.csv"])
    with (tmp_path / "atlas" / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["variant"] for r in rows] == ["ibvs-points (base)", "control.gain=1.5"]
    assert [r["overrides"] for r in rows] == ["base", "control.gain=1.5"]
    assert all(int(r["trials"]) == 16 for r in rows)
    for r in rows:
        k, n = int(r["converged"]), int(r["trials"])
        lo, hi = wilson(k, n)
        assert float(r["ci95_low"]) == pytest.approx(float(lo)) and float(r["ci95_high"]) == pytest.approx(
            float(hi)
        )
        assert sum(int(r[f]) for f in r if f.startswith("stop_")) == n
