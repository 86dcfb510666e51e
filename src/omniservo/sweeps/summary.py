"""The numbers of an atlas: a sweep's results binned by initial rotation angle and translation
distance, and per variant the converged share with its Wilson interval (``summary.csv``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.geometry import inverse, log_so3, pose_to_matrix
from omniservo.status import STOP_REASONS
from omniservo.sweeps.stats import wilson
from omniservo.sweeps.taxonomy import CLASSES, class_counts, classify
from omniservo.tables import rows_csv

Array = NDArray[np.float64]
DEFAULT_BINS = 8
SUMMARY_COLUMNS = (
    "variant",
    "overrides",
    "trials",
    "converged",
    "converged_share",
    "ci95_low",
    "ci95_high",
    "median_iterations_converged",
    *(f"stop_{r}" for r in STOP_REASONS),
    *(f"class_{c}" for c in CLASSES[1:]),
    "rejected_draws",
)


@dataclass(frozen=True)
class Results:
    """A sweep's rows as NumPy columns ``(R,)`` and the variants' labels in order; their
    ``names`` by label (a label missing: its own name); each trial's failure class
    (:func:`~omniservo.sweeps.taxonomy.classify`, None: its stop reason); and, when the desired
    pose is known, the angle of each initial displacement's rotation axis to the desired
    sensor's optical axis (``rotation_axis_deg``, 0–90°: an axis is a line) and of its
    translation direction (``translation_axis_deg``, 0–180°: 0 is straight ahead). The path
    columns (``path_length_m``, ``path_rotation_deg``) and the closest approach to the image's
    edge (``min_edge_margin_px``) are None for a sweep written before they were recorded."""

    labels: list[str]
    variant: NDArray[np.str_]
    translation_m: Array
    rotation_deg: Array
    converged: NDArray[np.bool_]
    stop_reason: NDArray[np.str_]
    iterations: NDArray[np.int64]
    rejected: NDArray[np.int64]
    names: dict[str, str] = field(default_factory=dict)
    classes: NDArray[np.str_] | None = None
    rotation_axis_deg: Array | None = None
    translation_axis_deg: Array | None = None
    path_length_m: Array | None = None
    path_rotation_deg: Array | None = None
    min_edge_margin_px: Array | None = None

    @classmethod
    def from_table(
        cls, table: Any, labels: list[str], names: dict[str, str] | None = None, wMsd: Array | None = None
    ) -> Results:
        """From the Arrow table of :func:`omniservo.load_sweep`; ``names`` by label, and the
        desired sensor pose ``wMsd: (4, 4)`` (world frame) for the axis angles."""

        def col(name: str) -> np.ndarray:
            return np.asarray(table.column(name).to_numpy(zero_copy_only=False))

        def optional(name: str) -> Array | None:
            """A float column of later sweeps (NaN in chunks written before it; None if none has it)."""
            if name not in table.column_names:
                return None
            return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)

        # sweeps written before ``window_error_first``: the window's peak stands in for it
        first = col(
            "window_error_first" if "window_error_first" in table.column_names else "window_error_max"
        )
        classes = classify(
            col("stop_reason").astype(str),
            col("final_error_norm").astype(float),
            first.astype(float),
            col("final_translation_error_m").astype(float),
            col("final_rotation_error_deg").astype(float),
            col("initial_translation_m").astype(float),
            col("min_range_m").astype(float),
        )
        rot_axis = trans_axis = None
        if wMsd is not None:
            poses = np.stack([col(c).astype(float) for c in ("tx", "ty", "tz", "tux", "tuy", "tuz")], axis=-1)
            rot_axis, trans_axis = axis_angles(poses, wMsd)
        return cls(
            labels,
            col("variant").astype(str),
            col("initial_translation_m").astype(float),
            col("initial_rotation_deg").astype(float),
            col("converged").astype(bool),
            col("stop_reason").astype(str),
            col("iterations").astype(np.int64),
            col("rejected_draws").astype(np.int64),
            dict(names or {}),
            classes,
            rot_axis,
            trans_axis,
            optional("path_length_m"),
            optional("path_rotation_deg"),
            optional("min_edge_margin_px"),
        )

    def name(self, label: str) -> str:
        """The name of variant ``label``."""
        return self.names.get(label, label)

    def failure_classes(self) -> NDArray[np.str_]:
        """Each trial's class: :attr:`classes`, else its stop reason."""
        return self.classes if self.classes is not None else self.stop_reason

    def of(self, label: str) -> NDArray[np.bool_]:
        """The rows of variant ``label``."""
        return self.variant == label


def axis_angles(poses: Array, wMsd: Array) -> tuple[Array, Array]:
    """The initial displacements ``dM = wMsd⁻¹ · wMs₀`` of poses ``(R, 6)`` (world frame,
    ``[t (m), θu (rad)]``) from the desired sensor pose ``wMsd: (4, 4)``, as two angles
    ``(R,)`` in degrees to the desired sensor's optical axis ``z``: of the rotation axis ``u``
    (``acos |u_z|``, 0–90°; NaN for no rotation) and of the translation direction ``t/‖t‖``
    (``acos(t_z/‖t‖)``, 0–180°, 0 is towards the scene ahead; NaN for no translation)."""
    dM = inverse(np.asarray(wMsd, dtype=float))[None] @ pose_to_matrix(np.asarray(poses, dtype=float))
    thetau = log_so3(dM[:, :3, :3])
    theta = np.linalg.norm(thetau, axis=-1)
    t = dM[:, :3, 3]
    d = np.linalg.norm(t, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rot = np.where(
            theta > 1e-12, np.degrees(np.arccos(np.clip(np.abs(thetau[:, 2]) / theta, 0, 1))), np.nan
        )
        tra = np.where(d > 1e-12, np.degrees(np.arccos(np.clip(t[:, 2] / d, -1, 1))), np.nan)
    return rot, tra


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


def binned_share(res: Results, label: str, values: Array, e: Array) -> tuple[Array, Array, Array, Array]:
    """Per bin of edges ``e: (n + 1,)`` of ``values: (R,)`` (all rows; NaN values left out),
    for variant ``label``: trials, converged share (NaN when empty), Wilson 95 % low, high."""
    m = res.of(label) & np.isfinite(values)
    idx = bin_index(values[m], e)
    n = np.bincount(idx, minlength=len(e) - 1).astype(float)
    k = np.bincount(idx, weights=res.converged[m].astype(float), minlength=len(e) - 1)
    lo, hi = wilson(k, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(n > 0, k / np.where(n > 0, n, 1.0), np.nan)
    return n, share, lo, hi


def by_rotation(res: Results, label: str, r_edges: Array) -> tuple[Array, Array, Array, Array]:
    """Per rotation bin of one variant: trials, converged share, Wilson 95 % low and high
    (:func:`binned_share` of the initial rotation angle)."""
    return binned_share(res, label, res.rotation_deg, r_edges)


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
            "variant": res.name(label),
            "overrides": label,
            "trials": n,
            "converged": k,
            "converged_share": k / n if n else float("nan"),
            "ci95_low": float(lo),
            "ci95_high": float(hi),
            "median_iterations_converged": float(np.median(its)) if its.size else float("nan"),
        }
        for r in STOP_REASONS:
            row[f"stop_{r}"] = int((res.stop_reason[m] == r).sum())
        for c, count in class_counts(res.failure_classes()[m]).items():
            if c != "converged":
                row[f"class_{c}"] = count
        row["rejected_draws"] = int(res.rejected[m].sum())
        rows.append(row)
    return rows


def summary_csv(rows: list[dict[str, object]]) -> str:
    """The rows as CSV text with the header :data:`SUMMARY_COLUMNS`."""
    return rows_csv(rows, SUMMARY_COLUMNS)
