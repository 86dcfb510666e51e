"""Robust homography estimation from viewing rays with outliers: RANSAC (MSAC scoring) over
minimal samples of 4 point pairs, single or batched.

The hypotheses of a batch of samples are solved at once by the DLT of
:func:`~omniservo.estimation.homography.estimate_homography` and scored on the sphere by the
angle between each measured ray and its transfer, so that rays anywhere on the sphere (an
omnidirectional camera sees behind its z = 0 plane) are handled alike. Status words are those of
:mod:`omniservo.estimation.homography` (:class:`~omniservo.status.Status`), plus
``NO_CONSENSUS``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.estimation.homography import (
    MIN_POINTS,
    OK_MESSAGE,
    HomographyEstimate,
    estimate_homography,
    prepare_rays,
    transfer_angles,
)
from omniservo.status import Status, status_message

Array = NDArray[np.float64]

_USABLE = (Status.OK, Status.NEGATIVE_DET)
"""Statuses of an estimate that is a homography (a camera behind the plane included)."""


@dataclass(frozen=True)
class RansacResult:
    """Result of :func:`ransac_homography` (or, with a leading batch axis on every field, of
    :func:`ransac_homography_batch`).

    ``H (3, 3)`` normalised (identity unless ``status`` is OK or NEGATIVE_DET), ``inliers (N,)``,
    ``status`` (the :class:`~omniservo.status.Status` word of the estimate, or ``NO_CONSENSUS``;
    int8 when batched), ``trials_run`` (minimal samples drawn, degenerate ones included),
    ``residual`` (RMS angle in rad over the inliers).
    """

    H: Array
    inliers: NDArray[np.bool_]
    status: int | NDArray[np.int8]
    trials_run: int | NDArray[np.int64]
    residual: float | Array

    def message(self, b: int | None = None) -> str:
        """A sentence for the status (of trial ``b`` for a batched result)."""
        code = self.status if b is None else np.asarray(self.status)[b]
        return status_message(code, OK_MESSAGE)


_SAMPLE = MIN_POINTS
_EVAL_BLOCK = 1 << 18  # hypotheses × points evaluated at once


def _sample_subsets(rng: np.random.Generator, n: int, k: int) -> NDArray[np.int64]:
    """``k`` uniform 4-subsets of ``range(n)`` (Floyd's algorithm, vectorised over samples)."""
    out = np.empty((k, _SAMPLE), dtype=np.int64)
    for col, j in enumerate(range(n - _SAMPLE, n)):
        t = rng.integers(0, j + 1, size=k)
        taken = (out[:, :col] == t[:, None]).any(axis=1)
        out[:, col] = np.where(taken, j, t)
    return out


def _trials_needed(ratio: float, confidence: float) -> float:
    """Samples needed to draw one all-inlier sample with probability ``confidence``."""
    p = ratio**_SAMPLE
    if p >= 1.0:
        return 1.0
    if p <= 0.0:
        return math.inf
    return math.log1p(-confidence) / math.log1p(-p)


def ransac_homography(
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    threshold: float = 2e-3,
    confidence: float = 0.999,
    max_trials: int = 2000,
    seed: int = 0,
    mask: ArrayLike | None = None,
) -> RansacResult:
    """Robust homography from ``Xs, Xs_ref: (N, 3)`` rays with outliers.

    Minimal samples of 4 points (uniform, ``numpy.random.default_rng(seed)``), drawn in growing
    batches; each batch is solved at once by :func:`estimate_homography` without refinement,
    degenerate samples (any status but OK/NEGATIVE_DET) are skipped, and so are hypotheses for
    which one of their own 4 points has ``Xsᵀ H Xs* ≤ 0`` (its ray would be behind). Every
    hypothesis is scored on all points at once (MSAC: ``Σ min(θᵢ², threshold²)``, θᵢ the angle
    between ``Xsᵢ`` and ``H Xs*ᵢ``, so a point with ``Xsᵢᵀ H Xs*ᵢ ≤ 0`` is an outlier); inliers have
    ``θᵢ < threshold`` (radians). Sampling stops after ``log(1 − confidence)/log(1 − w⁴)``
    samples for the best inlier ratio ``w`` so far, or ``max_trials``. The best hypothesis's
    inliers are refit (DLT + refinement), the inliers recomputed once with that fit, and, if
    they changed, refit again: the returned H is the fit to the returned inliers.
    """
    x, xr, used, _ = prepare_rays(
        np.asarray(Xs, dtype=float)[None], np.asarray(Xs_ref, dtype=float)[None], mask
    )
    x, xr, used = x[0], xr[0], used[0]
    n_all = used.shape[0]
    idx = np.flatnonzero(used)
    n = idx.size
    eye = np.eye(3)
    none = np.zeros(n_all, dtype=bool)
    if n < MIN_POINTS:
        return RansacResult(eye, none, Status.TOO_FEW_PAIRS, 0, 0.0)
    xu, xru = x[idx], xr[idx]
    rng = np.random.default_rng(seed)
    thr2 = float(threshold) ** 2
    best_cost, best_count, best_inl = math.inf, 0, None
    trials, needed, batch = 0, math.inf, 32
    while trials < min(needed, max_trials):
        k = int(min(batch, max_trials - trials, max(needed - trials, 1)))
        batch = min(2 * batch, 1024)
        samples = _sample_subsets(rng, n, k)
        trials += k
        est = estimate_homography(xu[samples], xru[samples], refine=False)
        ok = np.isin(est.status, _USABLE)
        Hs, sm = est.H[ok], samples[ok]
        if Hs.shape[0]:
            own = np.einsum("kni,kij,knj->kn", xu[sm], Hs, xru[sm])
            Hs = Hs[(own > 0.0).all(axis=1)]
        step = max(1, _EVAL_BLOCK // n)
        for s0 in range(0, Hs.shape[0], step):
            th = transfer_angles(Hs[s0 : s0 + step], xu, xru)  # (K, n)
            cost = np.minimum(th * th, thr2).sum(axis=1)
            j = int(np.argmin(cost))
            if cost[j] < best_cost:
                best_cost, best_inl = float(cost[j]), th[j] < threshold
                best_count = int(best_inl.sum())
        if best_count:
            needed = _trials_needed(best_count / n, confidence)
    if best_inl is None or best_count < MIN_POINTS:
        # No usable sample: say why when the whole set is degenerate.
        whole = Status(int(estimate_homography(xu, xru, refine=False).status))
        why = whole if whole in (Status.COLLINEAR, Status.ILL_CONDITIONED) else Status.NO_CONSENSUS
        return RansacResult(eye, none, why, trials, 0.0)

    def fit(inl: NDArray[np.bool_]) -> tuple[HomographyEstimate, NDArray[np.bool_]]:
        e = estimate_homography(xu, xru, mask=inl, refine=True)
        return e, transfer_angles(e.H, xu, xru) < threshold

    est, inl = fit(best_inl)
    if est.status in _USABLE and inl.sum() >= MIN_POINTS and not np.array_equal(inl, best_inl):
        est2, _ = fit(inl)
        if est2.status in _USABLE:
            est = est2
    status = Status(int(est.status))
    if status in _USABLE and inl.sum() < MIN_POINTS:
        status = Status.NO_CONSENSUS
    if status not in _USABLE:
        return RansacResult(eye, none, status, trials, 0.0)
    th = transfer_angles(est.H, xu, xru)[inl]
    inliers = none.copy()
    inliers[idx[inl]] = True
    return RansacResult(est.H, inliers, status, trials, float(np.sqrt(np.mean(th * th))))


def ransac_homography_batch(
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    threshold: float = 2e-3,
    confidence: float = 0.999,
    max_trials: int = 2000,
    seed: int = 0,
    mask: ArrayLike | None = None,
    seeds: ArrayLike | None = None,
) -> RansacResult:
    """:func:`ransac_homography` for each trial of ``Xs: (B, N, 3)`` (``Xs_ref: (B, N, 3)`` or
    ``(N, 3)``, ``mask: (B, N)``), trial ``b`` seeded with ``seed + b``, or with ``seeds[b]``
    when ``seeds: (B,)`` is given (e.g. one seed for all, so that a trial's result does not
    depend on its position in the batch).

    A plain loop over trials: each trial stops after its own number of samples, so lock-step
    vectorisation over trials would waste the work of the early finishers; within a trial the
    hypotheses are vectorised. Every field of the result gets a leading ``B`` axis.
    """
    Xs = np.asarray(Xs, dtype=float)
    nb, n = Xs.shape[0], Xs.shape[1]
    Xr = np.broadcast_to(np.asarray(Xs_ref, dtype=float), Xs.shape)
    M = None if mask is None else np.broadcast_to(np.asarray(mask, dtype=bool), (nb, n))
    S = seed + np.arange(nb) if seeds is None else np.broadcast_to(np.asarray(seeds, dtype=np.int64), (nb,))
    fits = [
        ransac_homography(
            Xs[b], Xr[b], threshold, confidence, max_trials, int(S[b]), None if M is None else M[b]
        )
        for b in range(nb)
    ]
    return RansacResult(
        H=np.stack([f.H for f in fits]) if fits else np.zeros((0, 3, 3)),
        inliers=np.stack([f.inliers for f in fits]) if fits else np.zeros((0, n), dtype=bool),
        status=np.array([f.status for f in fits], dtype=np.int8),
        trials_run=np.array([f.trials_run for f in fits], dtype=np.int64),
        residual=np.array([f.residual for f in fits], dtype=float),
    )
