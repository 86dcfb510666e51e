"""Outcome-only batches beyond one pass's working-memory budget run in chunks: the same
outcomes, trial by trial and bit for bit, as one pass over the whole batch (computed here under
the real budget, then again with the budget lowered so that the batch must be split)."""

from __future__ import annotations

import numpy as np
import pytest

import omniservo
from omniservo.geometry import matrix_to_pose
from omniservo.runner import max_batch
from omniservo.scenarios import limits
from omniservo.scenarios.build import initial_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.sim.outcomes import Outcomes

# a fused loop with pixel noise (each trial its own stream), the per-operation loop, a rig
CASES = {
    "ibvs-sphere-parabolic": ["simulation.noise_px=0.5", "simulation.iterations=60"],
    "tahri-rotation": ["simulation.iterations=40"],
    "comport-nonoverlapping-stereo": ["simulation.noise_px=0.2", "simulation.iterations=60"],
}


def _starts(sc: object, n: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    out = matrix_to_pose(initial_matrix(sc)) + rng.normal(size=(n, 6)) * np.array([0.03] * 3 + [0.08] * 3)
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_chunked_batch_equals_one_pass(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario(name, CASES[name])
    initial = _starts(sc, 23)
    ids = np.arange(23) * 3 + 100  # the trials' own noise streams, not their positions
    whole = omniservo.simulate(sc, initial, trial_ids=ids, record="final")
    assert isinstance(whole, Outcomes)
    per = max(1, limits.BATCH_BUDGET_BYTES // max_batch(sc, "final"))  # bytes per trial
    monkeypatch.setattr(limits, "BATCH_BUDGET_BYTES", 5 * per + per // 2)  # five trials a pass
    assert max_batch(sc, "final") == 5
    calls: list[tuple[int, int]] = []
    chunked = omniservo.simulate(
        sc, initial, trial_ids=ids, record="final", progress=lambda k, n: calls.append((k, n))
    )
    assert isinstance(chunked, Outcomes) and len(chunked) == 23
    assert chunked.messages == whole.messages
    a, b = chunked.columns(), whole.columns()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert [n for k, n in calls if k == 0] == [5, 5, 5, 5, 3]  # each chunk reports from iteration 0
    # a full record of the same batch is still refused, and says what record = "final" does
    with pytest.raises(omniservo.ScenarioError, match=r"in chunks of 5 trials|runs all 23 trials"):
        omniservo.simulate(sc, initial, trial_ids=ids)


def test_the_default_streams_of_a_chunked_batch_are_its_positions(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario("ibvs-sphere-parabolic", ["simulation.noise_px=0.5", "simulation.iterations=40"])
    initial = _starts(sc, 12)
    whole = omniservo.simulate(sc, initial, record="final")
    per = limits.BATCH_BUDGET_BYTES // max_batch(sc, "final")
    monkeypatch.setattr(limits, "BATCH_BUDGET_BYTES", 4 * per)
    chunked = omniservo.simulate(sc, initial, record="final")
    np.testing.assert_array_equal(chunked.final_pose, whole.final_pose)
    np.testing.assert_array_equal(chunked.final_error_norm, whole.final_error_norm)
