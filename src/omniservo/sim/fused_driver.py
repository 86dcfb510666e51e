"""The driver of the fused loops (:mod:`omniservo.sim.fused`): whole runs per trial in compiled
code, in chunks of iterations, and the stop reasons and messages of their codes."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.observation import FeatureSet
from omniservo.sim.fused.central import NON_FINITE_POSE
from omniservo.sim.fused.contract import FUSED_CHUNK, PENDING, Fused
from omniservo.sim.outcomes import PathStats
from omniservo.sim.records import Records
from omniservo.sim.settings import SimSettings
from omniservo.sim.stop import RUNNING, trial_message
from omniservo.status import StopReason

Array = NDArray[np.float64]
NO_ERRORS = np.empty((0, 0, 0))
"""The error-component record of a record kept without them."""


def loop_fused(
    fused: Fused,
    start: Array,
    ids: NDArray[np.int64],
    settings: SimSettings,
    features: FeatureSet,
    stats: PathStats,
    rec: Records | None,
    record_errors: bool,
    progress: Any,
) -> tuple[Array, NDArray[np.int64], NDArray[np.object_], list[str], NDArray[np.int64]]:
    """The fused loop (:mod:`omniservo.sim.fused`): whole runs per trial in compiled code, in
    chunks of :data:`FUSED_CHUNK` iterations when a record grows or a progress callback
    waits, else in one call. Returns what :func:`_loop` returns."""
    B, K = start.shape[0], settings.iterations
    T = np.array(start, dtype=float, copy=True, order="C")
    code = np.full(B, RUNNING, dtype=np.int8)
    kstop = np.full(B, -1, dtype=np.int64)
    iters = np.zeros(B, dtype=np.int64)
    e0 = np.full(B, np.nan)
    lost_visible = np.ones((B, features.count), dtype=bool)
    detail = np.zeros(B, dtype=np.int64)  # the scheme's code for why a step was degenerate
    stats.start(T)
    assert stats.prev is not None
    kfrom = np.zeros(B, dtype=np.int64)
    work = fused.buffers(B)
    state = (code, kstop, iters, e0, lost_visible, detail, kfrom, *work, stats.e0, stats.last,
             stats.ratio, stats.ring, stats.near, stats.length, stats.turn, stats.peak,
             stats.prev, stats.lost)  # fmt: skip
    trial_keys = np.asarray(ids).astype(np.uint64)
    step = K if progress is None and rec is None else FUSED_CHUNK
    k0 = 0
    while k0 < K:
        running = int(np.count_nonzero(code == RUNNING))
        if running == 0:
            break
        if progress is not None:
            progress(k0, running)
        k1 = min(K, k0 + step)
        arrays = None
        if rec is not None:
            rec.ensure(k1 - 1, fused.rows if record_errors else None)
            a = rec.arrays
            arrays = (a["poses"], a["twists"], a["err"], a.get("errors", NO_ERRORS))
        fused.run(T, trial_keys, state, k1, arrays, record_errors)
        pending = np.flatnonzero(code == PENDING)
        while pending.size:  # systems only the per-operation solve decides
            fused.solve(work, pending)
            code[pending] = RUNNING
            fused.run(T, trial_keys, state, k1, arrays, record_errors)
            pending = np.flatnonzero(code == PENDING)
        k0 = k1
    reason = np.full(B, StopReason.MAX_ITERATIONS.label, dtype=object)
    bounds = (settings.stop_error, settings.diverge_ratio)
    messages = [""] * B
    for c in np.unique(code[code != RUNNING]).tolist():
        rows = np.flatnonzero(code == c)
        if c == NON_FINITE_POSE:
            reason[rows] = StopReason.DIVERGED.label
            for b in rows.tolist():
                messages[b] = (
                    f"diverged at iteration {int(kstop[b])}: the step made the pose non-finite "
                    "(the final pose is the last finite one)"
                )
            continue
        why = StopReason(c)
        reason[rows] = why.label
        if why is StopReason.FEATURES_LOST:
            for b in rows.tolist():
                messages[b] = trial_message(
                    why,
                    int(kstop[b]),
                    b,
                    lost_visible,
                    "",
                    *bounds,
                    features,
                )
            continue
        keys = kstop[rows] * (1 << 20) + (detail[rows] if why is StopReason.DEGENERATE else 0)
        for key in np.unique(keys).tolist():  # one sentence per (iteration, detail)
            same = rows[keys == key]
            k, b0 = int(kstop[same[0]]), int(same[0])
            text = trial_message(
                why, k, 0, lost_visible, fused.degenerate_why(int(detail[b0])), *bounds, features
            )
            for b in same.tolist():
                messages[b] = text
    return T, np.flatnonzero(code == RUNNING), reason, messages, iters
