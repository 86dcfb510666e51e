"""Per-trial stop criteria, decided in one compiled pass over the batch, and the one sentence
that reports each stop (the simulator's and the step API's)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.observation import FeatureSet
from omniservo.status import StopReason

# the kernel's codes (Numba freezes these module-level ints)
RUNNING = int(StopReason.RUNNING)
FEATURES_LOST = int(StopReason.FEATURES_LOST)
DEGENERATE = int(StopReason.DEGENERATE)
NON_FINITE = int(StopReason.NON_FINITE)
DIVERGED = int(StopReason.DIVERGED)
CONVERGED = int(StopReason.CONVERGED)

PLAUSIBLE_LINEAR = 10.0
"""A commanded linear speed above this (m/s) is one no robot executes: the result warns."""
PLAUSIBLE_ANGULAR = 10.0
"""A commanded angular speed above this (rad/s) is one no robot executes: the result warns."""


@numba.njit(cache=True, inline="always")
def classify_one(seen, degenerate, en, finite, e0, ratio, stop_error):  # pragma: no cover - compiled
    """The stop code of one trial (the precedence of :func:`classify`): every feature ``seen``,
    the scheme's ``degenerate``, ‖e‖ ``en``, error and twist ``finite``, ‖e₀‖ ``e0`` (compiled
    helper)."""
    if not seen:
        return FEATURES_LOST
    if degenerate:
        return DEGENERATE
    if not (finite and np.isfinite(en)):
        return NON_FINITE
    if en > ratio * e0:
        return DIVERGED
    if en < stop_error:
        return CONVERGED
    return RUNNING


@batch_kernel
def _classify_kernel(visible, degenerate, error, twist, e0, ratio, stop_error, first, en, code, nchunks: int):
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, error.shape[0]):  # pragma: no cover - compiled
            s = 0.0
            for j in range(error.shape[1]):
                s += error[b, j] * error[b, j]
            en[b] = np.sqrt(s)
            if first:
                e0[b] = en[b]
            seen = True
            for n in range(visible.shape[1]):
                seen = seen and visible[b, n]
            finite = True
            for j in range(twist.shape[1]):
                finite = finite and np.isfinite(twist[b, j])
            code[b] = classify_one(seen, degenerate[b], en[b], finite, e0[b], ratio, stop_error)


def classify(
    visible: NDArray[np.bool_],
    degenerate: NDArray[np.bool_],
    error: NDArray[np.float64],
    twist: NDArray[np.float64],
    e0: NDArray[np.float64],
    diverge_ratio: float,
    stop_error: float,
    first: bool,
) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
    """‖e‖ ``(B,)`` and a stop code ``(B,)`` per trial, in this order of precedence:

    ``FEATURES_LOST`` (a point of ``visible: (B, N)`` is not), ``DEGENERATE`` (the scheme's
    ``degenerate: (B,)``), ``NON_FINITE`` (error or twist ``(B, 6)`` not finite), ``DIVERGED``
    (‖e‖ > ``diverge_ratio`` · ‖e₀‖), ``CONVERGED`` (‖e‖ < ``stop_error``), else ``RUNNING``.
    With ``first`` the initial norms ``e0: (B,)`` are set from this iteration.
    """
    en = np.empty(error.shape[0])
    code = np.empty(error.shape[0], dtype=np.int8)
    _classify_kernel(
        np.ascontiguousarray(visible),
        np.ascontiguousarray(degenerate),
        np.ascontiguousarray(error),
        np.ascontiguousarray(twist),
        e0,
        diverge_ratio,
        stop_error,
        first,
        en,
        code,
    )
    return en, code


def stop_message(
    reason: StopReason,
    k: int,
    *,
    detail: str = "",
    stop_error: float = 0.0,
    diverge_ratio: float = 0.0,
) -> str:
    """The one-line report of a trial that stopped at iteration ``k`` for ``reason`` (or, for
    ``MAX_ITERATIONS``, ran ``k`` iterations without converging). ``detail``: what was lost
    (a clause, for ``FEATURES_LOST``), why the geometry is degenerate (``DEGENERATE``) or which
    joint reached its limit (``JOINT_LIMIT``)."""
    if reason is StopReason.FEATURES_LOST:
        return f"{detail} at iteration {k}"
    if reason is StopReason.DEGENERATE:
        return f"degenerate geometry at iteration {k}: {detail}"
    if reason in (StopReason.DIVERGED, StopReason.NON_FINITE):
        return (
            f"diverged at iteration {k}: the error grew past {diverge_ratio:g}× its initial value "
            "or became non-finite"
        )
    if reason is StopReason.CONVERGED:
        return f"converged at iteration {k} (‖e‖ < {stop_error:g})"
    if reason is StopReason.JOINT_LIMIT:
        return f"joint limit at iteration {k}: {detail}"
    if reason is StopReason.MAX_ITERATIONS:
        return f"not converged after {k} iterations (stop_error {stop_error:g})"
    raise ValueError(f"reason: {reason!r} is not a stop")


def trial_message(
    why: StopReason,
    k: int,
    r: int,
    visible: NDArray[np.bool_],
    scheme_why: str | list[str],
    stop_error: float,
    diverge_ratio: float,
    features: FeatureSet,
) -> str:
    """The message of row ``r`` of a batch, stopped at iteration ``k`` for ``why``: what it lost
    (its features visible ``visible: (R, F)``, named by ``features``), or why its geometry is
    degenerate (``scheme_why``: one sentence, or one per row)."""
    detail = ""
    if why is StopReason.FEATURES_LOST:
        detail = features.lost(visible[r])
    elif why is StopReason.DEGENERATE:
        detail = scheme_why if isinstance(scheme_why, str) else scheme_why[r]
    return stop_message(why, k, detail=detail, stop_error=stop_error, diverge_ratio=diverge_ratio)
