"""One chunk of a sweep: draw its initial poses, run every variant on them (outcome-only
batches), and return the rows as an Arrow table — the unit of work a Dask worker runs.

Rows are variant-major, then by trial. The columns (:data:`COLUMNS`): ``variant`` (the label:
the sets' text, ``base`` for none), ``variant_name`` (the name figures and tables show), ``trial``; the
initial pose ``tx, ty, tz`` (m) and ``tux, tuy, tuz`` (θu, rad) in the world frame;
``initial_translation_m`` and ``initial_rotation_deg`` (its distance and angle from the
desired pose); ``rejected_draws`` (poses refused by ``require_visible``); then the outcome
columns of :meth:`omniservo.sim.outcomes.Outcomes.columns` (stop, iterations, final errors,
path statistics, final pose ``final_tx … final_tuz``, ``message``).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from omniservo.runner import simulate
from omniservo.sim.outcomes import OUTCOME_COLUMNS
from omniservo.sweeps.plan import SweepPlan
from omniservo.sweeps.sampling import initial_poses

POSE_COLUMNS = ("tx", "ty", "tz", "tux", "tuy", "tuz")
COLUMNS = (
    "variant",
    "variant_name",
    "trial",
    *POSE_COLUMNS,
    "initial_translation_m",
    "initial_rotation_deg",
    "rejected_draws",
    *OUTCOME_COLUMNS,
    *(f"final_{name}" for name in POSE_COLUMNS),
    "message",
)
"""The columns of a sweep's results, in order."""


def run_chunk(plan: SweepPlan, c: int) -> pa.Table:
    """The rows of chunk ``c`` of ``plan``: ``len(variants) × len(trial_range(c))`` rows."""
    trials = np.arange(plan.trial_range(c).start, plan.trial_range(c).stop, dtype=np.int64)
    init = initial_poses(plan.base, trials)
    pieces = []
    for variant in plan.variants:
        out = simulate(variant.scenario, init.poses, trial_ids=trials, record="final").columns()
        cols: dict[str, object] = {
            "variant": pa.array([variant.label] * len(trials), pa.string()),
            "variant_name": pa.array([variant.name or variant.label] * len(trials), pa.string()),
            "trial": pa.array(trials, pa.int64()),
        }
        for j, name in enumerate(POSE_COLUMNS):
            cols[name] = pa.array(init.poses[:, j], pa.float64())
        cols["initial_translation_m"] = pa.array(init.translation_m, pa.float64())
        cols["initial_rotation_deg"] = pa.array(init.rotation_deg, pa.float64())
        cols["rejected_draws"] = pa.array(init.rejected, pa.int64())
        for name in COLUMNS[len(cols) :]:
            value = out[name]
            cols[name] = pa.array(value.tolist() if value.dtype.kind in "OU" else value)
        pieces.append(pa.table(cols))
    return pa.concat_tables(pieces)
