"""Built-in scenarios (and variants over laws, depths, features and noise) give the outcomes
pinned in ``tests/data/pinned_outcomes.json`` — recorded before the core was restructured — to
1e-12: refactoring the sensor, plant and scheme boundaries must not change a single result."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import omniservo
from omniservo.scenarios.loader import load_scenario

CASES = json.loads((Path(__file__).parent / "data" / "pinned_outcomes.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(CASES))
def test_outcomes_unchanged(key: str) -> None:
    case = CASES[key]
    sc = load_scenario(case["name"], case["overrides"])
    r = omniservo.simulate(sc)
    single = case["single"]
    assert r.stop_reason[0] == single["stop_reason"]
    assert r.iterations[0] == single["iterations"]
    np.testing.assert_allclose(r.final_pose[0], single["final_pose"], rtol=0, atol=1e-12)
    last = r.error_norm[0, r.iterations[0] - 1]
    assert last == pytest.approx(single["error_norm_last"], rel=1e-9, abs=1e-14)
    if "batch" not in case:  # the loops through rendered images run one trial
        return
    rb = omniservo.simulate(sc, np.array(case["batch_initial"]), trial_ids=_ids(case))
    assert rb.stop_reason.tolist() == case["batch"]["stop_reason"]
    assert rb.iterations.tolist() == case["batch"]["iterations"]
    np.testing.assert_allclose(rb.final_pose, case["batch"]["final_pose"], rtol=0, atol=1e-12)


def _ids(case: dict) -> np.ndarray:
    """The noise streams the batch was recorded with (built-ins: 100…, variants: 7…)."""
    n = len(case["batch_initial"])
    return np.arange(n) + (100 if not case["overrides"] else 7)
