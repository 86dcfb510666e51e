"""Trials stopped at iteration 0 (they ran no iteration): the outcome columns hold what the
columns' documentation says — NaN error statistics, a zero path — in both records and in the
fused loop."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from omniservo.runner import simulate
from omniservo.scenarios.loader import load_scenario
from omniservo.sim.outcomes import OUTCOME_COLUMNS, Outcomes

DOCS = Path(__file__).resolve().parents[2] / "docs" / "sweeps.md"
AWAY = [0.0, 0.0, 0.0, 0.0, math.pi * 0.9, 0.0]  # the camera turned away from the target


def _documented() -> tuple[set[str], set[str]]:
    """The columns docs/sweeps.md says are NaN and 0 for a trial stopped at iteration 0."""
    text = " ".join(DOCS.read_text(encoding="utf-8").split())
    para = re.search(r"A trial stopped at iteration 0 .*?Filter on", text)
    assert para is not None, "docs/sweeps.md: no paragraph on trials stopped at iteration 0"
    nan_part, zero_part = re.search(r"its (.*?) are NaN(.*?) are 0", para.group(0)).groups()  # type: ignore[union-attr]
    return set(re.findall(r"`(\w+)`", nan_part)), set(re.findall(r"`(\w+)`", zero_part))


def _cases() -> list[tuple[str, Outcomes, np.ndarray]]:
    degenerate = load_scenario(
        "ibvs-perspective", ["target.points=[[0.3,0,1],[0.3,0,1],[0.3,0,1],[0.3,0,1]]"]
    )
    plain = load_scenario("ibvs-perspective")
    start = np.asarray(simulate(plain, record="full").poses[0, 0])
    out = []
    for record in ("full", "final"):
        r = simulate(degenerate, record=record)
        out.append((f"degenerate/{record}", r if isinstance(r, Outcomes) else r.outcomes, start))
        lost = simulate(plain, np.array([AWAY]), record=record)
        out.append((f"lost/{record}", lost if isinstance(lost, Outcomes) else lost.outcomes, np.array(AWAY)))
    return out


@pytest.mark.parametrize("index", range(4))
def test_trials_stopped_at_start_hold_the_documented_outcomes(index: int) -> None:
    label, o, start = _cases()[index]
    assert int(o.iterations[0]) == 0, (label, o.messages[0])
    assert o.stop_reason[0] in ("degenerate", "features_lost"), label
    nan_cols, zero_cols = _documented()
    scalar = set(OUTCOME_COLUMNS) - {"converged", "stop_reason", "iterations", "lost_iteration"}
    scalar -= {"final_translation_error_m", "final_rotation_error_deg"}
    assert nan_cols | zero_cols == scalar, "every path statistic is documented"
    for col in nan_cols:
        assert np.isnan(getattr(o, col)[0]), (label, col)
    for col in zero_cols:
        assert getattr(o, col)[0] == 0.0, (label, col)
    np.testing.assert_allclose(o.final_pose[0], start, atol=1e-12)
    assert np.isfinite(o.final_translation_error_m[0]) and np.isfinite(o.final_rotation_error_deg[0])
