"""The built-in convergence studies load, validate and run (tiny versions), and the numbers
script of docs/convergence.md rewrites a page from a sweep folder."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("distributed")

from omniservo.scenarios.loader import load_scenario
from omniservo.sweeps.api import sweep
from omniservo.sweeps.plan import make_plan

ROOT = Path(__file__).resolve().parents[2]
RIG = "plucker-rig"
CENTRAL = ["image-points", "sphere-points", "homography", "invariants", RIG]

STUDIES = {
    # name: (variant names, translation range, rotation range)
    "study-central-parabolic": (CENTRAL, (0.0, 0.9), (0.0, 180.0)),
    "study-central-noise": (
        [f"{n}-halfpx" for n in CENTRAL]
        + [f"{n}-1px" for n in CENTRAL]
        + [
            "image-points-swapped",
            "sphere-points-swapped",
            "homography-swapped",
            "homography-ransac-swapped",
            "invariants-swapped",
        ],
        (0.0, 0.9),
        (0.0, 180.0),
    ),
    "study-comport-rigs": (["plucker", "image-points"], (0.0, 0.5), (0.0, 180.0)),
    "study-comport-three-camera-rig": (["plucker", "image-points"], (0.0, 0.5), (0.0, 180.0)),
}


def _numbers() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "convergence_numbers", ROOT / "docs" / "convergence_numbers.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass resolves its annotations there
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_a_study_is_continuous_visible_and_names_its_variants(name: str) -> None:
    names, t_range, r_range = STUDIES[name]
    table = load_scenario(name).sweep
    assert table is not None
    assert table.grid is None
    assert table.require_visible is True
    assert tuple(table.translation_m) == t_range
    assert tuple(table.rotation_deg) == r_range
    plan = make_plan(name)
    assert [v.name for v in plan.variants] == names
    assert plan.trials == table.trials


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_a_tiny_version_runs_every_variant_from_the_same_poses(name: str, tmp_path: Path) -> None:
    names, (t_lo, t_hi), (r_lo, r_hi) = STUDIES[name]
    trials = 3
    out = sweep(
        name, tmp_path / "s", trials=trials, chunk=trials, workers=0, overrides=["simulation.iterations=20"]
    )
    assert out.num_rows == trials * len(names)
    got = np.asarray(out.column("variant_name").to_pylist())
    assert sorted(set(got)) == sorted(names)
    t = np.asarray(out.column("initial_translation_m").to_pylist())
    r = np.asarray(out.column("initial_rotation_deg").to_pylist())
    assert np.all((t >= t_lo) & (t <= t_hi + 1e-12)) and np.all((r >= r_lo) & (r <= r_hi + 1e-9))
    poses = np.stack(
        [np.asarray(out.column(c).to_pylist()) for c in ("tx", "ty", "tz", "tux", "tuy", "tuz")], -1
    )
    first = poses[got == names[0]]
    for n in names[1:]:
        np.testing.assert_array_equal(poses[got == n], first)
    assert set(out.column("stop_reason").to_pylist()) <= {
        "converged",
        "max_iterations",
        "features_lost",
        "degenerate",
        "diverged",
    }


def test_the_wilson_interval_of_a_share_is_the_hand_worked_one() -> None:
    nb = _numbers()
    # k = 0 of n = 10: the upper end is z²/(n + z²) = 3.8415/13.8415
    assert nb.share(0, 10) == "0 / 10 | 0.00 % | 0.00–27.75 %"
    # k = n = 4: the lower end is n/(n + z²) = 4/7.8415
    assert nb.share(4, 4) == "4 / 4 | 100.00 % | 51.01–100.00 %"
    # a share below 100 % is never printed as 100.00, one above 0 never as 0.00
    assert nb.share(99_998, 100_000) == "99,998 / 100,000 | 99.998 % | 99.99–99.999 %"
    assert nb.share(1, 100_000).startswith("1 / 100,000 | 0.001 % | 0.0002–")
    assert nb.pct(1.0) == "100.00" and nb.pct(0.0) == "0.00" and nb.pct(0.5) == "50.00"


def test_the_numbers_script_rewrites_the_blocks_of_its_study_only(tmp_path: Path) -> None:
    nb = _numbers()
    runs = tmp_path / "runs"
    table = sweep(
        "study-central-parabolic",
        runs / "study-central-parabolic",
        trials=6,
        chunk=6,
        workers=0,
        overrides=["sweep.rotation_deg=[0.0, 40.0]", "sweep.translation_m=[0.0, 0.2]"],
    )
    page = tmp_path / "convergence.md"
    shutil.copy(ROOT / "docs" / "convergence.md", page)
    before = page.read_text(encoding="utf-8")
    assert nb.main(["--runs", str(runs), "--page", str(page)]) == 2  # the other studies are missing
    assert page.read_text(encoding="utf-8") == before
    assert nb.main(["--runs", str(runs), "--page", str(page), "--skip-missing"]) == 0
    after = page.read_text(encoding="utf-8")
    blocks = {m.group("name"): m.group("body") for m in nb.BLOCK.finditer(after)}
    old = {m.group("name"): m.group("body") for m in nb.BLOCK.finditer(before)}
    assert set(blocks) == set(old)
    names = np.asarray(table.column("variant_name").to_pylist())
    converged = np.asarray(table.column("converged").to_pylist())
    summary = blocks["study-central-parabolic"]
    for n in CENTRAL:
        k = int(converged[names == n].sum())
        assert f"| {n} | {k:,} / 6 |" in summary
    for name, body in blocks.items():
        if not name.startswith("study-central-parabolic"):
            assert body == old[name], name
    # a second run changes nothing: the page is a function of the folders
    assert nb.main(["--runs", str(runs), "--page", str(page), "--skip-missing"]) == 0
    assert page.read_text(encoding="utf-8") == after
