"""Per-trial stop criteria, decided in one compiled pass over the batch."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range

RUNNING, FEATURES_LOST, DEGENERATE, NON_FINITE, DIVERGED, CONVERGED = range(6)
REASON = {
    FEATURES_LOST: "features_lost",
    DEGENERATE: "degenerate",
    NON_FINITE: "diverged",
    DIVERGED: "diverged",
    CONVERGED: "converged",
}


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
            finite = np.isfinite(en[b])
            for j in range(twist.shape[1]):
                finite = finite and np.isfinite(twist[b, j])
            if not seen:
                code[b] = FEATURES_LOST
            elif degenerate[b]:
                code[b] = DEGENERATE
            elif not finite:
                code[b] = NON_FINITE
            elif en[b] > ratio * e0[b]:
                code[b] = DIVERGED
            elif en[b] < stop_error:
                code[b] = CONVERGED
            else:
                code[b] = RUNNING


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
