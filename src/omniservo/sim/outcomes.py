"""What a batch keeps per trial when only the outcome matters: the stop, the final pose and a
few path statistics, accumulated during the loop in O(B) memory whatever the number of
iterations (``simulate(…, record="final")``; a full record carries the same
:class:`Outcomes`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
__all__ = ["Outcomes", "PathStats"]

OUTCOME_COLUMNS = (
    "converged",
    "stop_reason",
    "iterations",
    "final_translation_error_m",
    "final_rotation_error_deg",
    "initial_error_norm",
    "final_error_norm",
    "max_error_ratio",
    "window_error_mean",
    "window_error_max",
    "window_error_first",
    "min_range_m",
    "min_edge_margin_px",
    "path_length_m",
    "path_rotation_deg",
    "lost_iteration",
    "peak_linear_speed",
    "peak_angular_speed",
)
"""The per-trial scalar columns of :meth:`Outcomes.columns`, in order (the final pose adds six)."""


@dataclass(frozen=True)
class Outcomes:
    """The outcome of ``B`` trials, every array ``(B,)`` unless said otherwise.

    ``final_pose (B, 6)`` is the sensor pose ``[t (m), θu (rad)]`` (world frame) at which the
    trial stopped; the final errors compare it with ``desired_pose (6,)`` (metres, degrees).
    Path statistics, over the iterations the trial ran (iteration ``k`` observes the pose at
    the start of period ``k``):

    - ``initial_error_norm``, ``final_error_norm``: ‖e‖ at the first and the last iteration;
    - ``max_error_ratio``: the largest ‖e‖/‖e₀‖ (1 when ‖e‖ only decreased; NaN when ‖e₀‖ = 0);
    - ``window_error_mean``, ``window_error_max``: ‖e‖ over the last ``window`` iterations (or
      all of them, when fewer), the quantities a settle criterion judges a noisy run by;
      ``window_error_first``: ‖e‖ at the first of them (iteration ``max(0, iterations −
      window)``), against which ``final_error_norm`` tells a still decreasing ‖e‖ from a stalled
      one;
    - ``min_range_m``: the smallest range from a (sub-)camera centre to a visible target point
      over the run (m; NaN when the sensor reports no ranges);
    - ``min_edge_margin_px``: the closest a visible feature's true projection came to the edge
      of its camera's image — the image border or the mirror rim / image circle
      (:mod:`omniservo.cameras.edge`; pixels; NaN for an unbounded image or a sensor without
      one);
    - ``path_length_m``, ``path_rotation_deg``: the length of the sensor's path and the sum of
      its rotation angles, from the initial pose to the final one;
    - ``lost_iteration``: the iteration at which a feature left the view (−1: none did);
    - ``peak_linear_speed``, ``peak_angular_speed``: the fastest commanded twist (m/s, rad/s).

    A trial stopped at iteration 0 (``iterations == 0``: degenerate, features lost or not
    finite from the start) ran no iteration: its error statistics (``initial_error_norm``,
    ``final_error_norm``, ``max_error_ratio``, ``window_error_mean``, ``window_error_max``,
    ``window_error_first``), ``min_range_m`` and ``min_edge_margin_px`` are NaN, its path and
    peaks (``path_length_m``, ``path_rotation_deg``, ``peak_linear_speed``,
    ``peak_angular_speed``) 0, and its final pose is the initial one.
    """

    converged: NDArray[np.bool_]
    stop_reason: NDArray[np.str_]
    iterations: NDArray[np.int64]
    final_pose: Array  # (B, 6)
    final_translation_error_m: Array
    final_rotation_error_deg: Array
    messages: list[str]
    dt: float
    desired_pose: Array  # (6,)
    window: int
    initial_error_norm: Array
    final_error_norm: Array
    max_error_ratio: Array
    window_error_mean: Array
    window_error_max: Array
    min_range_m: Array
    path_length_m: Array
    path_rotation_deg: Array
    lost_iteration: NDArray[np.int64]
    peak_linear_speed: Array
    peak_angular_speed: Array
    # last: records built without them still construct
    window_error_first: Array | None = None
    min_edge_margin_px: Array | None = None

    def __post_init__(self) -> None:
        for name in ("window_error_first", "min_edge_margin_px"):
            if getattr(self, name) is None:  # not given: unknown, NaN for every trial
                object.__setattr__(self, name, np.full(len(self.iterations), np.nan))

    def __len__(self) -> int:
        return int(self.iterations.shape[0])

    def trial(self, b: int) -> Outcomes:
        """Trial ``b`` alone (a batch of one)."""
        sl = slice(b, b + 1)
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return Outcomes(**{k: v[sl] if _per_trial(k, v) else v for k, v in values.items()})

    @classmethod
    def concat(cls, parts: list[Outcomes]) -> Outcomes:
        """The outcomes of consecutive batches ``parts`` (of one scenario: the same ``dt``,
        desired pose and window) as one batch, their trials in order."""
        if not parts:
            raise ValueError("parts: expected at least one batch of outcomes")
        values: dict[str, object] = {}
        for f in fields(cls):
            v = getattr(parts[0], f.name)
            if _per_trial(f.name, v):
                each = [getattr(p, f.name) for p in parts]
                v = [m for e in each for m in e] if f.name == "messages" else np.concatenate(each)
            values[f.name] = v
        return cls(**values)  # type: ignore[arg-type]

    def columns(self) -> dict[str, np.ndarray]:
        """One ``(B,)`` column per outcome (:data:`OUTCOME_COLUMNS`), then the final pose as
        ``final_tx … final_tuz`` and the ``message``: ready for a table (pandas, Parquet)."""
        out: dict[str, np.ndarray] = {name: np.asarray(getattr(self, name)) for name in OUTCOME_COLUMNS}
        for j, name in enumerate(("tx", "ty", "tz", "tux", "tuy", "tuz")):
            out[f"final_{name}"] = self.final_pose[:, j]
        out["message"] = np.asarray(self.messages, dtype=object)
        return out


def _per_trial(name: str, value: object) -> bool:
    """Whether the field ``name`` of :class:`Outcomes` holds one entry per trial: the messages
    and the ``(B, …)`` arrays (not the desired pose, ``dt`` or the window, shared by all)."""
    return name == "messages" or (isinstance(value, np.ndarray) and name != "desired_pose")


class PathStats:
    """The running per-trial statistics of :class:`Outcomes`, updated once per iteration for
    the rows that ran it (arrays indexed by trial ``(B,)``; the ring of the last ``window`` ‖e‖
    values is ``(B, window)``)."""

    def __init__(self, B: int, window: int) -> None:
        self.window = max(int(window), 1)
        self.e0 = np.full(B, np.nan)
        self.last = np.full(B, np.nan)
        self.ratio = np.full(B, np.nan)
        self.ring = np.full((B, self.window), np.nan)
        # the smallest range (column 0, metres) and edge margin (column 1, pixels) seen
        self.near = np.full((B, 2), np.inf)
        self.length = np.zeros(B)
        self.turn = np.zeros(B)
        self.lost = np.full(B, -1, dtype=np.int64)
        self.peak = np.zeros((B, 2))
        self.prev: Array | None = None  # (B, 4, 4) the previous pose of each trial

    def start(self, T: Array) -> None:
        """The initial sensor poses ``T: (B, 4, 4)`` (every trial runs iteration 0)."""
        self.prev = np.array(T, dtype=float, copy=True)

    def moved(self, rows: NDArray[np.int64], T: Array) -> None:
        """Trials ``rows`` are at the poses ``T: (R, 4, 4)``: extend their paths."""
        assert self.prev is not None
        _moved_kernel(
            np.asarray(rows, dtype=np.int64), np.ascontiguousarray(T), self.prev, self.length, self.turn
        )

    def iteration(
        self,
        k: int,
        rows: NDArray[np.int64],
        en: Array,
        twist: Array,
        rho: Array | None,
        visible: NDArray[np.bool_],
        margin: Array | None = None,
    ) -> None:
        """Iteration ``k`` of trials ``rows`` (recorded rows only): ‖e‖ ``(R,)``, the twist
        ``(R, 6)``, the true ranges ``rho: (R, F)`` (or None), the visibility ``(R, F)`` and the
        edge margins ``margin: (R, F)`` (pixels, or None)."""
        none = np.empty((len(rows), 0))
        _iteration_kernel(
            k,
            np.asarray(rows, dtype=np.int64),
            np.ascontiguousarray(en, dtype=float),
            np.ascontiguousarray(twist, dtype=float),
            none if rho is None else np.ascontiguousarray(rho, dtype=float),
            none if margin is None else np.ascontiguousarray(margin, dtype=float),
            np.ascontiguousarray(visible, dtype=np.bool_),
            self.e0,
            self.last,
            self.ratio,
            self.ring,
            self.near,
            self.peak,
        )

    def nearest(self) -> tuple[Array, Array]:
        """The smallest range (metres) and edge margin (pixels) each trial saw ``(B,)`` each
        (NaN where none was finite)."""
        near = np.where(np.isfinite(self.near), self.near, np.nan)
        return near[:, 0].copy(), near[:, 1].copy()

    def lost_at(self, k: int, rows: NDArray[np.int64]) -> None:
        """Trials ``rows`` lost a feature at iteration ``k``."""
        self.lost[rows] = k

    def window_stats(self) -> tuple[Array, Array]:
        """‖e‖'s mean and maximum over each trial's last ``window`` iterations ``(B,)`` each
        (NaN for a trial that recorded none)."""
        ring = self.ring
        count = np.isfinite(ring).sum(axis=1)
        total = np.where(np.isfinite(ring), ring, 0.0).sum(axis=1)
        peak = np.where(np.isfinite(ring), ring, -np.inf).max(axis=1, initial=-np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        return mean, np.where(count > 0, peak, np.nan)

    def window_first(self, iterations: NDArray[np.int64]) -> Array:
        """‖e‖ at the first iteration of each trial's last ``window`` ``(B,)``: iteration
        ``max(0, n − window)`` of a trial that ran ``n = iterations[b]`` iterations, read from
        the ring after the loop (NaN for a trial that ran none)."""
        n = np.asarray(iterations, dtype=np.int64)
        slot = np.where(n > self.window, n % self.window, 0)
        first = self.ring[np.arange(n.shape[0]), slot]
        return np.where(n > 0, first, np.nan)


@numba.njit(cache=True, inline="always")
def step_length_one(prev, T):  # pragma: no cover - compiled
    """The step from pose ``prev: (4, 4)`` to ``T: (4, 4)``: its length (m) and its rotation
    (degrees, the angle of ``R_prevᵀ R``) (compiled helper)."""
    d0 = T[0, 3] - prev[0, 3]
    d1 = T[1, 3] - prev[1, 3]
    d2 = T[2, 3] - prev[2, 3]
    # M = R_prevᵀ R: the angle from its trace and antisymmetric part (geometry.rotation_angle)
    m00 = prev[0, 0] * T[0, 0] + prev[1, 0] * T[1, 0] + prev[2, 0] * T[2, 0]
    m11 = prev[0, 1] * T[0, 1] + prev[1, 1] * T[1, 1] + prev[2, 1] * T[2, 1]
    m22 = prev[0, 2] * T[0, 2] + prev[1, 2] * T[1, 2] + prev[2, 2] * T[2, 2]
    m01 = prev[0, 0] * T[0, 1] + prev[1, 0] * T[1, 1] + prev[2, 0] * T[2, 1]
    m10 = prev[0, 1] * T[0, 0] + prev[1, 1] * T[1, 0] + prev[2, 1] * T[2, 0]
    m02 = prev[0, 0] * T[0, 2] + prev[1, 0] * T[1, 2] + prev[2, 0] * T[2, 2]
    m20 = prev[0, 2] * T[0, 0] + prev[1, 2] * T[1, 0] + prev[2, 2] * T[2, 0]
    m12 = prev[0, 1] * T[0, 2] + prev[1, 1] * T[1, 2] + prev[2, 1] * T[2, 2]
    m21 = prev[0, 2] * T[0, 1] + prev[1, 2] * T[1, 1] + prev[2, 2] * T[2, 1]
    s0 = 0.5 * (m21 - m12)
    s1 = 0.5 * (m02 - m20)
    s2 = 0.5 * (m10 - m01)
    tr = m00 + m11 + m22
    return (
        math.sqrt(d0 * d0 + d1 * d1 + d2 * d2),
        math.degrees(math.atan2(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2), 0.5 * (tr - 1.0))),
    )


@numba.njit(cache=True, nogil=True)
def _moved_kernel(rows, T, prev, length, turn):  # pragma: no cover - compiled
    """Per row ``r`` of trial ``b = rows[r]``: the step from ``prev[b]`` to ``T[r]`` added to the
    path length and rotation (:func:`step_length_one`), then ``prev[b] = T[r]``."""
    for r in range(rows.shape[0]):
        b = rows[r]
        dl, da = step_length_one(prev[b], T[r])
        length[b] += dl
        turn[b] += da
        for i in range(4):
            for j in range(4):
                prev[b, i, j] = T[r, i, j]


@numba.njit(cache=True, inline="always")
def iteration_one(
    k, b, e, twist, rho, margin, visible, e0, last, ratio, ring, near, peak
):  # pragma: no cover
    """Iteration ``k``'s statistics of trial ``b``: ‖e‖ ``e``, its twist ``(6,)``, true ranges
    ``rho: (F,)``, edge margins ``margin: (F,)`` (either empty when the sensor has none) and
    visibility ``(F,)``, the nearest of each into ``near[b]`` (compiled helper of
    :meth:`PathStats.iteration`)."""
    window = ring.shape[1]
    if k == 0:
        e0[b] = e
    last[b] = e
    q = e / e0[b] if e0[b] > 0.0 else math.nan
    if not math.isnan(q) and (math.isnan(ratio[b]) or q > ratio[b]):  # fmax: NaN only if both
        ratio[b] = q
    ring[b, k % window] = e
    for f in range(rho.shape[0]):
        v = rho[f]
        if visible[f] and np.isfinite(v) and v < near[b, 0]:
            near[b, 0] = v
    for f in range(margin.shape[0]):
        v = margin[f]
        if visible[f] and v < near[b, 1]:  # False for NaN
            near[b, 1] = v
    lin = math.sqrt(twist[0] * twist[0] + twist[1] * twist[1] + twist[2] * twist[2])
    ang = math.sqrt(twist[3] * twist[3] + twist[4] * twist[4] + twist[5] * twist[5])
    if np.isfinite(lin) and lin > peak[b, 0]:
        peak[b, 0] = lin
    if np.isfinite(ang) and ang > peak[b, 1]:
        peak[b, 1] = ang


@numba.njit(cache=True, nogil=True)
def _iteration_kernel(
    k, rows, en, twist, rho, margin, visible, e0, last, ratio, ring, near, peak
):  # pragma: no cover - compiled
    """One iteration's statistics for the trials ``rows`` (see :meth:`PathStats.iteration`)."""
    for r in range(rows.shape[0]):
        iteration_one(
            k, rows[r], en[r], twist[r], rho[r], margin[r], visible[r],
            e0, last, ratio, ring, near, peak,
        )  # fmt: skip
