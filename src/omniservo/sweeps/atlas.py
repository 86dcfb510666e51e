"""The atlas of a sweep: the figures a study reports and its ``summary.csv``.

- ``share-map.png``: converged share over initial rotation angle × translation distance, one
  panel per variant, one colour scale (0–1) for all;
- ``share-vs-rotation.png``: converged share against the rotation angle with 95 % Wilson
  bands, the variants overlaid;
- ``iterations.png``: iterations to converge (median and quartiles of the converged trials)
  against the rotation angle;
- ``stop-reasons.png``: the share of each stop reason per rotation-angle bin, per variant.

Bins follow the grid of a grid sweep, else :data:`~omniservo.sweeps.summary.DEFAULT_BINS`
equal bins over the sampled ranges. The figures are PNG, PDF or SVG files
(:data:`~omniservo.rundir.FIGURE_FORMATS`); the variants are named by their labels, or by the
names given for them (``atlas --label``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from omniservo.atomic import atomic_write_text
from omniservo.errors import OmniservoError
from omniservo.plots import save
from omniservo.rundir import ATLAS_FIGURES, FIGURE_FORMATS
from omniservo.status import STOP_REASONS
from omniservo.sweeps.summary import (
    Results,
    bin_index,
    by_rotation,
    edges,
    share_map,
    summary_csv,
    summary_rows,
)

FIGURE_NAMES = ATLAS_FIGURES
"""The atlas's figures, as file names without their format's suffix (the names its output folder
holds, :data:`omniservo.rundir.ATLAS_FIGURES`)."""
FIGURES = tuple(f"{name}.png" for name in FIGURE_NAMES)
STOP_COLOURS = {
    "converged": "#2ca02c",
    "max_iterations": "#ff7f0e",
    "features_lost": "#d62728",
    "degenerate": "#9467bd",
    "diverged": "#7f7f7f",
}


def short(label: str, limit: int = 48) -> str:
    """A variant's label cut to ``limit`` characters for a title or a legend."""
    return label if len(label) <= limit else label[: limit - 1] + "…"


def _shown(label: str, names: Mapping[str, str] | None) -> str:
    """A variant as a title or a legend names it: its given name (else its label), cut short."""
    return short((names or {}).get(label, label))


def _grid(state: dict[str, Any]) -> tuple[list[float] | None, list[float] | None]:
    """The grid's translation and rotation values recorded in ``sweep.json`` (or None)."""
    grid = (state.get("scenario") or {}).get("sweep", {}).get("grid")
    if not grid:
        return None, None
    return list(grid["translation_m"]), list(grid["rotation_deg"])


def share_map_figure(
    res: Results, t_edges: np.ndarray, r_edges: np.ndarray, names: Mapping[str, str] | None = None
) -> Figure:
    n = len(res.labels)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols + 0.8, 3.4 * rows), squeeze=False, constrained_layout=True
    )
    mesh = None
    for i, label in enumerate(res.labels):
        ax = axes[i // cols][i % cols]
        share, count = share_map(res, label, t_edges, r_edges)
        mesh = ax.pcolormesh(r_edges, t_edges, share, vmin=0.0, vmax=1.0, cmap="viridis", shading="flat")
        if share.size <= 144:
            for ti in range(share.shape[0]):
                for ri in range(share.shape[1]):
                    if count[ti, ri] > 0:
                        x = (r_edges[ri] + r_edges[ri + 1]) / 2
                        y = (t_edges[ti] + t_edges[ti + 1]) / 2
                        colour = "black" if share[ti, ri] > 0.6 else "white"
                        ax.text(
                            x, y, f"{share[ti, ri]:.2f}", ha="center", va="center", fontsize=6, color=colour
                        )
        ax.set_title(_shown(label, names), fontsize=8)
        ax.set_xlabel("initial rotation (deg)")
        ax.set_ylabel("initial translation (m)")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    assert mesh is not None
    fig.colorbar(mesh, ax=axes.ravel().tolist(), label="converged share")
    return fig


def _centres(r_edges: np.ndarray, grid: list[float] | None) -> np.ndarray:
    """Where a rotation bin is drawn: its grid value, else its middle."""
    return np.unique(np.asarray(grid, dtype=float)) if grid else (r_edges[1:] + r_edges[:-1]) / 2


def share_rotation_figure(
    res: Results, r_edges: np.ndarray, grid: list[float] | None = None, names: Mapping[str, str] | None = None
) -> Figure:
    fig, ax = plt.subplots(figsize=(6.5, 4.0), constrained_layout=True)
    centre = _centres(r_edges, grid)
    for label in res.labels:
        n, share, lo, hi = by_rotation(res, label, r_edges)
        keep = n > 0
        (line,) = ax.plot(centre[keep], share[keep], marker="o", ms=3, lw=1.2, label=_shown(label, names))
        ax.fill_between(centre[keep], lo[keep], hi[keep], color=line.get_color(), alpha=0.2, lw=0)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("initial rotation (deg)")
    ax.set_ylabel("converged share (95 % Wilson band)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return fig


def iterations_figure(
    res: Results, r_edges: np.ndarray, grid: list[float] | None = None, names: Mapping[str, str] | None = None
) -> Figure:
    fig, ax = plt.subplots(figsize=(6.5, 4.0), constrained_layout=True)
    centre = _centres(r_edges, grid)
    for label in res.labels:
        m = res.of(label) & res.converged
        ri = bin_index(res.rotation_deg[m], r_edges)
        its = res.iterations[m]
        q = np.full((3, len(centre)), np.nan)
        for b in range(len(centre)):
            sel = its[ri == b]
            if sel.size:
                q[:, b] = np.percentile(sel, [25, 50, 75])
        keep = np.isfinite(q[1])
        (line,) = ax.plot(centre[keep], q[1, keep], marker="o", ms=3, lw=1.2, label=_shown(label, names))
        ax.fill_between(centre[keep], q[0, keep], q[2, keep], color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("initial rotation (deg)")
    ax.set_ylabel("iterations to converge (median, quartiles)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return fig


def stop_reasons_figure(res: Results, r_edges: np.ndarray, names: Mapping[str, str] | None = None) -> Figure:
    n = len(res.labels)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False, constrained_layout=True
    )
    centre = (r_edges[1:] + r_edges[:-1]) / 2
    width = float(np.min(np.diff(r_edges))) * 0.9
    for i, label in enumerate(res.labels):
        ax = axes[i // cols][i % cols]
        m = res.of(label)
        ri = bin_index(res.rotation_deg[m], r_edges)
        total = np.maximum(np.bincount(ri, minlength=len(centre)), 1)
        bottom = np.zeros(len(centre))
        for reason in STOP_REASONS:
            share = np.bincount(ri, weights=(res.stop_reason[m] == reason), minlength=len(centre)) / total
            if share.any():
                ax.bar(centre, share, width, bottom=bottom, color=STOP_COLOURS[reason], label=reason)
                bottom += share
        ax.set_title(_shown(label, names), fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_xlabel("initial rotation (deg)")
        ax.set_ylabel("share of trials")
        ax.legend(fontsize=6, loc="lower left")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    return fig


def variant_names(labels: Sequence[str], given: Sequence[str] | None) -> dict[str, str]:
    """The name of each variant label in the figures: ``given`` (one per variant, in order),
    else the label itself."""
    if given and len(given) != len(labels):
        raise OmniservoError(
            f"--label: expected {len(labels)} labels, one per variant of the sweep, got {len(given)}"
        )
    return dict(zip(labels, given or labels, strict=True))


def write_atlas(
    out: Path,
    res: Results,
    state: dict[str, Any],
    fmt: str = "png",
    labels: Sequence[str] | None = None,
) -> tuple[list[dict[str, object]], list[Path]]:
    """Write the figures of :data:`FIGURE_NAMES` as ``fmt`` files (``png``, ``pdf``, ``svg``),
    then ``summary.csv``, into ``out``; return the summary rows and the paths written.
    ``labels``: the variants' names in the figures, one per variant in order (``summary.csv``
    keeps the sweep's labels)."""
    if fmt not in FIGURE_FORMATS:
        raise OmniservoError(f"--format: expected one of {', '.join(FIGURE_FORMATS)}, got {fmt!r}")
    names = variant_names(res.labels, labels)
    out = Path(out)
    t_grid, r_grid = _grid(state)
    t_edges = edges(res.translation_m, t_grid)
    r_edges = edges(res.rotation_deg, r_grid)
    files = [out / f"{name}.{fmt}" for name in FIGURE_NAMES]
    paths = [
        save(share_map_figure(res, t_edges, r_edges, names), files[0]),
        save(share_rotation_figure(res, r_edges, r_grid, names), files[1]),
        save(iterations_figure(res, r_edges, r_grid, names), files[2]),
        save(stop_reasons_figure(res, r_edges, names), files[3]),
    ]
    rows = summary_rows(res)
    atomic_write_text(out / "summary.csv", summary_csv(rows))
    return rows, [*paths, out / "summary.csv"]
