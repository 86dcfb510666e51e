"""The numbers of an atlas: a sweep's results binned by initial rotation angle and translation
distance, and per variant the converged share with its Wilson interval (``summary.csv``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.status import STOP_REASONS
from omniservo.sweeps.stats import wilson
from omniservo.tables import rows_csv

Array = NDArray[np.float64]
DEFAULT_BINS = 8
SUMMARY_COLUMNS = (
    "variant",
    "trials",
    "converged",
    "converged_share",
    "ci95_low",
    "ci95_high",
    "median_iterations_converged",
    *(f"stop_{r}" for r in STOP_REASONS),
    "rejected_draws",
)


@dataclass(frozen=True)
class Results:
    """A sweep's rows as NumPy columns ``(R,)`` and the variants' labels in order."""

    labels: list[str]
    variant: NDArray[np.str_]
    translation_m: Array
    rotation_deg: Array
    converged: NDArray[np.bool_]
    stop_reason: NDArray[np.str_]
    iterations: NDArray[np.int64]
    rejected: NDArray[np.int64]

    @classmethod
    def from_table(cls, table: Any, labels: list[str]) -> Results:
        """From the Arrow table of :func:`omniservo.load_sweep`."""

        def col(name: str) -> np.ndarray:
            return np.asarray(table.column(name).to_numpy(zero_copy_only=False))

        return cls(
            labels,
            col("variant").astype(str),
            col("initial_translation_m").astype(float),
            col("initial_rotation_deg").astype(float),
            col("converged").astype(bool),
            col("stop_reason").astype(str),
            col("iterations").astype(np.int64),
            col("rejected_draws").astype(np.int64),
        )

    def of(self, label: str) -> NDArray[np.bool_]:
        """The rows of variant ``label``."""
        return self.variant == label


def edges(values: Array, grid: list[float] | None, bins: int = DEFAULT_BINS) -> Array:
    """Bin edges ``(n + 1,)``: around each grid value (midway between neighbours), else
    ``bins`` equal bins over the values' range (one bin when they are all equal)."""
    if grid:
        g = np.unique(np.asarray(grid, dtype=float))
        if g.size == 1:
            return np.array([g[0] - 0.5, g[0] + 0.5]) if g[0] >= 0.5 else np.array([0.0, max(2 * g[0], 1.0)])
        mid = (g[1:] + g[:-1]) / 2.0
        return np.concatenate([[g[0] - (mid[0] - g[0])], mid, [g[-1] + (g[-1] - mid[-1])]])
    lo, hi = float(values.min()), float(values.max())
    if not hi > lo:
        return np.array([lo - 0.5, hi + 0.5]) if lo >= 0.5 else np.array([0.0, max(2 * hi, 1.0)])
    return np.linspace(lo, hi, bins + 1)


def bin_index(values: Array, e: Array) -> NDArray[np.int64]:
    """The bin ``(R,)`` of each value among edges ``e`` (the last bin closed)."""
    return np.clip(np.searchsorted(e, values, side="right") - 1, 0, len(e) - 2).astype(np.int64)


def share_map(res: Results, label: str, t_edges: Array, r_edges: Array) -> tuple[Array, Array]:
    """Converged share and trial count ``(len(t_edges) − 1, len(r_edges) − 1)`` of one
    variant over (translation distance, rotation angle) bins (NaN share in empty bins)."""
    m = res.of(label)
    ti = bin_index(res.translation_m[m], t_edges)
    ri = bin_index(res.rotation_deg[m], r_edges)
    shape = (len(t_edges) - 1, len(r_edges) - 1)
    n = np.zeros(shape)
    k = np.zeros(shape)
    np.add.at(n, (ti, ri), 1.0)
    np.add.at(k, (ti, ri), res.converged[m].astype(float))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, k / np.where(n > 0, n, 1.0), np.nan), n


def by_rotation(res: Results, label: str, r_edges: Array) -> tuple[Array, Array, Array, Array]:
    """Per rotation bin of one variant: trials, converged share, Wilson 95 % low and high."""
    m = res.of(label)
    ri = bin_index(res.rotation_deg[m], r_edges)
    n = np.bincount(ri, minlength=len(r_edges) - 1).astype(float)
    k = np.bincount(ri, weights=res.converged[m].astype(float), minlength=len(r_edges) - 1)
    lo, hi = wilson(k, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n > 0, k / np.where(n > 0, n, 1.0), np.nan)
    return n, share, lo, hi


def summary_rows(res: Results) -> list[dict[str, object]]:
    """One row per variant (:data:`SUMMARY_COLUMNS`)."""
    rows: list[dict[str, object]] = []
    for label in res.labels:
        m = res.of(label)
        n = int(m.sum())
        k = int(res.converged[m].sum())
        lo, hi = wilson(k, n)
        its = res.iterations[m & res.converged]
        row: dict[str, object] = {
            "variant": label,
            "trials": n,
            "converged": k,
            "converged_share": k / n if n else float("nan"),
            "ci95_low": float(lo),
            "ci95_high": float(hi),
            "median_iterations_converged": float(np.median(its)) if its.size else float("nan"),
        }
        for r in STOP_REASONS:
            row[f"stop_{r}"] = int((res.stop_reason[m] == r).sum())
        row["rejected_draws"] = int(res.rejected[m].sum())
        rows.append(row)
    return rows


def summary_csv(rows: list[dict[str, object]]) -> str:
    """The rows as CSV text with the header :data:`SUMMARY_COLUMNS`."""
    return rows_csv(rows, SUMMARY_COLUMNS)
