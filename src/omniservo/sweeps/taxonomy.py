"""Why a trial did not converge: the failure classes of an atlas, from a sweep's outcome
columns alone.

A trial's class (:data:`CLASSES`) follows from its ``stop_reason`` where the loop itself named
the failure — ``features_lost``, ``degenerate``, ``diverged``, ``joint_limit`` — and, for a trial
that ran out of iterations (``max_iterations``), from how it ended, tested in this order:

- ``retreated``: the sensor ended farther from the desired pose than
  :data:`RETREAT_RATIO` × (its initial distance + its closest range to a target point,
  ``min_range_m``): it moved away from the target instead of towards the goal, as the camera
  of a 180° rotation about the optical axis of four coplanar points does under image-point
  IBVS (the camera retreat of Chaumette, 1998): ‖e‖ then still falls, ever more slowly, towards the limit the
  features reach at infinite range;
- ``near_goal``: the trial ended within :data:`POSE_TOLERANCE_M` and
  :data:`POSE_TOLERANCE_DEG` of the desired pose, whatever ‖e‖ did over its last iterations
  (a noise floor above ``stop_error``, on which ‖e‖ rises and falls at random, or a stop
  criterion too tight for the period);
- ``still_decreasing``: farther than that, ‖e‖ fell by at least :data:`STALL_DECREASE` (a
  share) over the last ``window`` iterations (``1 − final_error_norm / window_error_first``):
  more iterations would have gone on;
- ``stalled``: farther than that, ‖e‖ stopped decreasing (less than :data:`STALL_DECREASE`
  over the window): the law's fixed point ``L̂⁺e = 0`` with ``e ≠ 0``, a local minimum
  (Chaumette, 1998: local minima of IBVS).

Sweeps written before ``window_error_first`` existed hold only ``window_error_max``, the largest
‖e‖ of the window, which stands in for it (it is ≥ the first value: a decrease is then judged
against the window's peak).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

CLASSES = (
    "converged",
    "still_decreasing",
    "stalled",
    "near_goal",
    "retreated",
    "features_lost",
    "degenerate",
    "diverged",
    "joint_limit",
)
"""The classes of :func:`classify`, in the order of the atlas's stacked bars."""
FAILURES = CLASSES[1:]
"""The classes of the trials that did not converge."""
STALL_DECREASE = 0.01
"""The least relative decrease of ‖e‖ over the final window of a trial still converging."""
POSE_TOLERANCE_M = 0.01
"""A final translation error above this (m) is large."""
POSE_TOLERANCE_DEG = 1.0
"""A final rotation error above this (degrees) is large."""
RETREAT_RATIO = 3.0
"""A final distance from the desired pose above this many times (initial distance + closest
range) is a retreat."""


def classify(
    stop_reason: NDArray[np.str_],
    final_error_norm: Array,
    window_error_first: Array,
    final_translation_error_m: Array,
    final_rotation_error_deg: Array,
    initial_translation_m: Array,
    min_range_m: Array,
) -> NDArray[np.str_]:
    """The class (:data:`CLASSES`) of each trial, every argument ``(R,)``: the stop reason,
    ‖e‖ at the last iteration and at the first of the final window, the final pose error
    (m, degrees), the initial distance from the desired pose (m) and the closest range to a
    target point over the run (m, NaN when unknown: then no trial is a retreat)."""
    reason = np.asarray(stop_reason).astype(str)
    out = reason.astype(f"<U{max(len(c) for c in CLASSES)}")
    ran_out = reason == "max_iterations"
    last = np.asarray(final_error_norm, dtype=float)
    first = np.asarray(window_error_first, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        decrease = np.where(first > 0, 1.0 - last / np.where(first > 0, first, 1.0), 0.0)
    far = (np.asarray(final_translation_error_m) > POSE_TOLERANCE_M) | (
        np.asarray(final_rotation_error_deg) > POSE_TOLERANCE_DEG
    )
    reach = np.asarray(initial_translation_m, dtype=float) + np.asarray(min_range_m, dtype=float)
    retreat = np.asarray(final_translation_error_m) > RETREAT_RATIO * reach  # False where NaN
    falling = np.nan_to_num(decrease, nan=0.0) >= STALL_DECREASE
    out[ran_out] = np.select(
        [retreat[ran_out], ~far[ran_out], falling[ran_out]],
        ["retreated", "near_goal", "still_decreasing"],
        "stalled",
    )
    return out


def class_counts(classes: NDArray[np.str_]) -> dict[str, int]:
    """The number of trials of each class (:data:`CLASSES`, every class present, 0 when none)."""
    return {c: int(np.count_nonzero(classes == c)) for c in CLASSES}
