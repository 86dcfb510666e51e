"""The stated limits of a run: the physical ranges a scenario's numbers must lie in (so that the
dynamics stay finite) and the resource bounds of a batch (points, pairs, triangles, trials),
each checked before anything large is allocated.

The README's "Scenario files" section lists them; a violation is one line naming the key and
the limit.
"""

from __future__ import annotations

import math

from omniservo.errors import ScenarioError

MAX_COORDINATE_M = 1e6
"""|x|, |y|, |z| of every translation, target point, centre and radius (metres)."""
MAX_ROTATION = 1e6
"""|θu| components (rad, or degrees with ``_deg``)."""
MAX_DT_S = 1e3
"""``simulation.dt`` (seconds)."""
MAX_GAIN = 1e6
"""Every gain: ``control.gain``, ``lambda0``, ``lambda_inf``, ``slope0``, ``lambda_v``, ``lambda_w`` (1/s)."""
MAX_SPEED = 1e6
"""``max_linear`` (m/s), ``max_angular`` (rad/s) and ``max_angular_deg`` (deg/s)."""
MAX_FOCAL_PX = 1e8
"""``fx``, ``fy``, ``f`` and |``cx``|, |``cy``|, |``skew``| (pixels)."""
MAX_XI = 1e3
"""ξ of the unified model. Beyond it every ray maps within ``f/ξ`` of the principal point: the
normalised points collapse to zero, the features no longer observe the pose and the error is
below any stop threshold from the start (a false convergence)."""
MAX_DISTORTION = 1e3
"""|k1|, |k2|, |p1|, |p2| (dimensionless)."""
MAX_NOISE = 1e6
"""``noise_px`` (pixels), ``noise_direction`` and ``noise_moment`` (m)."""
MAX_RENDER_SAMPLES = 64_000_000
"""Rendered samples per frame (width × height × supersample²) of a closed loop from images: the
renderer keeps one ray (12 bytes) and a flag per sample, about 0.8 GB at this limit."""
MAX_POINTS = 100_000
"""Target points of any scheme (``points``, ``random.count``, a pattern's corners)."""
MAX_TRIALS = 1_000_000
"""Trials of one batch (``simulate(initial=…)``)."""
MAX_MESSAGE_INPUT = 80
"""Characters of an offending input quoted in an error message (the rest is elided with …)."""
RECORD_ERRORS_BUDGET_BYTES = 1 << 28
"""Recorded error components, trials × iterations × rows × 8 bytes, kept by default only
within this budget (256 MiB)."""
BATCH_BUDGET_BYTES = 1 << 30
"""Working memory of one iteration of a batch: trials × :func:`bytes_per_trial` (1 GiB)."""
BYTES_PER_ROW = 1024
"""Working memory per feature row (value, interaction row, its copies in the law) and trial."""
BYTES_PER_POINT = 1024
"""Working memory per target point (observation, rays, visibility) and trial."""
FUSED_BYTES_PER_TRIAL = 4096
"""Working memory per trial of an outcome-only batch in a fused loop (:mod:`omniservo.sim.fused`):
its state, path statistics and outcome columns, about 2 KB measured for 4 points."""
FUSED_BYTES_PER_ROW = 128
"""Working memory per feature row and trial in a fused loop (the system kept for the SVD)."""


def feature_rows(scheme: str, n: int, translation_feature: str = "weighted_inv_d") -> int:
    """An upper bound on the feature rows of ``scheme`` with ``n`` target points: 2 per image
    point, 3 per sphere point, 6 per Plücker line, 2 per point in the homography's DLT, the
    ``n(n−1)/2`` pairs (or ``n(n−1)(n−2)/6`` triangles for ``area``) of the invariants plus the
    three rows of the rotation."""
    if scheme == "invariants":
        groups = math.comb(n, 3) if translation_feature == "area" else math.comb(n, 2)
        return groups + 3
    return {"ibvs-points": 2, "ibvs-sphere": 3, "homography": 2, "plucker": 6}.get(scheme, 6) * n


def bytes_per_trial(
    scheme: str, n: int, translation_feature: str = "weighted_inv_d", fused: bool = False
) -> int:
    """Estimated working memory of one iteration of one trial (bytes); with ``fused``, of one
    trial of an outcome-only batch in a fused loop."""
    rows = feature_rows(scheme, n, translation_feature)
    if fused:
        return FUSED_BYTES_PER_TRIAL + FUSED_BYTES_PER_ROW * rows
    return BYTES_PER_ROW * rows + BYTES_PER_POINT * n


def quote(value: object) -> str:
    """``repr(value)``, cut to :data:`MAX_MESSAGE_INPUT` characters with ``…``."""
    if isinstance(value, int) and value.bit_length() > 256:  # repr of a huge int may be refused
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    try:
        text = repr(value)
    except ValueError:  # an item too large to convert (an integer of thousands of digits)
        return f"a {type(value).__name__} too large to show"
    return text if len(text) <= MAX_MESSAGE_INPUT else text[: MAX_MESSAGE_INPUT - 1] + "…"


def _what(scheme: str, translation_feature: str) -> str:
    if scheme != "invariants":
        return f"the {scheme} scheme"
    grows = "triangles grow as N³" if translation_feature == "area" else "pairs grow as N²"
    return f"the invariants scheme ({translation_feature}: {grows})"


def check_points(
    scheme: str, n: int, translation_feature: str = "weighted_inv_d", key: str = "target"
) -> None:
    """Refuse ``n`` target points that :data:`MAX_POINTS` or one trial's share of
    :data:`BATCH_BUDGET_BYTES` does not admit (:class:`ScenarioError`, naming ``key``)."""
    most = max_points(scheme, translation_feature)
    if n > most:
        raise ScenarioError(
            f"{key}: {_what(scheme, translation_feature)} handles at most {most} points "
            f"(working memory budget {BATCH_BUDGET_BYTES / 2**30:g} GiB per iteration); got {n}"
        )


def max_points(scheme: str, translation_feature: str = "weighted_inv_d") -> int:
    """The most target points one trial of ``scheme`` admits."""
    lo, hi = 3, MAX_POINTS
    if bytes_per_trial(scheme, hi, translation_feature) <= BATCH_BUDGET_BYTES:
        return hi
    while hi - lo > 1:  # bytes_per_trial grows with n
        mid = (lo + hi) // 2
        if bytes_per_trial(scheme, mid, translation_feature) <= BATCH_BUDGET_BYTES:
            lo = mid
        else:
            hi = mid
    return lo


def check_batch(
    scheme: str,
    n: int,
    trials: int,
    translation_feature: str = "weighted_inv_d",
    fused: bool = False,
    fusable: bool = False,
) -> None:
    """Refuse a batch of ``trials`` over :data:`MAX_TRIALS` or over :data:`BATCH_BUDGET_BYTES`
    (:class:`ScenarioError`, naming ``initial``), before any of it is allocated. ``fused``: an
    outcome-only batch that runs in a fused loop (:func:`bytes_per_trial`); ``fusable``: the
    batch would, were it outcome-only. The refusal of a full record says what an outcome-only
    batch would do: run every trial at once, or in chunks (:func:`omniservo.simulate`)."""
    if trials > MAX_TRIALS:
        raise ScenarioError(f"initial: a batch holds at most {MAX_TRIALS} trials; got {trials}")
    per = bytes_per_trial(scheme, n, translation_feature, fused)
    if trials > max_batch(scheme, n, translation_feature, fused):
        most = max(1, BATCH_BUDGET_BYTES // per)
        need = trials * bytes_per_trial(scheme, n, translation_feature, fused=fusable)
        if fused:  # not reached from simulate, which runs such a batch in chunks
            outcome_only = ""
        elif need <= BATCH_BUDGET_BYTES:
            outcome_only = (
                f", or keep only the outcomes (record = 'final'): that batch runs all {trials} trials "
                f"(~{need / 2**30:.2g} GiB)"
            )
        else:
            chunk = max_batch(scheme, n, translation_feature, fusable)
            outcome_only = (
                f", or keep only the outcomes (record = 'final'), which runs them in chunks of {chunk} trials"
            )
        raise ScenarioError(
            f"initial: {trials} trials of {n} points need ~{trials * per / 2**30:.3g} GiB per iteration "
            f"(budget {BATCH_BUDGET_BYTES / 2**30:g} GiB): run batches of at most {most} trials{outcome_only}"
        )


def max_batch(scheme: str, n: int, translation_feature: str = "weighted_inv_d", fused: bool = False) -> int:
    """The most trials one batch admits (:func:`check_batch` refuses exactly the larger ones):
    :data:`MAX_TRIALS`, or fewer when their working memory would exceed the budget."""
    return min(MAX_TRIALS, BATCH_BUDGET_BYTES // bytes_per_trial(scheme, n, translation_feature, fused))
