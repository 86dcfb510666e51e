"""Shared settings of the sweep tests: a small, fast, noisy 4-point IBVS sweep."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

SCENARIO = "ibvs-perspective"
SWEEP = [
    "sweep.trials=40",
    "sweep.chunk=8",
    "sweep.seed=7",
    "sweep.translation_m=[0.0, 0.2]",
    "sweep.rotation_deg=[0.0, 40.0]",
    "sweep.require_visible=true",
    "simulation.noise_px=0.5",
    "simulation.iterations=300",
]
VARIANTS = ["", "control.gain=1.2"]


def assert_same_rows(a: pa.Table, b: pa.Table) -> None:
    """The two tables hold the same columns and the same rows in the same order (NaN equal
    to NaN)."""
    assert a.column_names == b.column_names
    assert a.num_rows == b.num_rows
    for name in a.column_names:
        x = np.asarray(a.column(name).to_numpy(zero_copy_only=False))
        y = np.asarray(b.column(name).to_numpy(zero_copy_only=False))
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            assert x.tolist() == y.tolist(), name
