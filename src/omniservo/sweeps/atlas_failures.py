"""The atlas's figures of how trials end: the failure classes of each variant
(:mod:`omniservo.sweeps.taxonomy`) as one stacked bar per variant and per rotation bin, and the
iterations the converged trials took (their distribution per variant, and the median against
the rotation angle).
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from omniservo.sweeps.atlas_shares import colour, panels
from omniservo.sweeps.summary import Results, bin_index
from omniservo.sweeps.taxonomy import CLASSES, FAILURES

Array = NDArray[np.float64]
CLASS_COLOURS = {
    "converged": "#2ca02c",
    "still_decreasing": "#ffbb78",
    "stalled": "#ff7f0e",
    "near_goal": "#98df8a",
    "retreated": "#8c564b",
    "features_lost": "#d62728",
    "degenerate": "#9467bd",
    "diverged": "#7f7f7f",
    "joint_limit": "#17becf",
}
"""The colour of each failure class."""
CLASS_TEXT = {
    "converged": "converged",
    "still_decreasing": "out of iterations, ‖e‖ still decreasing",
    "stalled": "stalled (local minimum)",
    "near_goal": "out of iterations near the goal",
    "retreated": "retreated (camera retreat)",
    "features_lost": "features lost",
    "degenerate": "degenerate",
    "diverged": "diverged",
    "joint_limit": "joint limit",
}
"""How a figure's legend names each class."""


def failures_figure(res: Results, names: Sequence[str]) -> Figure:
    """One stacked bar per variant: the share of its trials in each failure class
    (:data:`~omniservo.sweeps.taxonomy.FAILURES`), the count written in each segment and the
    total failed over the bar."""
    classes = res.failure_classes()
    n = len(res.labels)
    fig, ax = plt.subplots(figsize=(max(4.5, 1.3 * n + 2.8) + 2.2, 3.8), constrained_layout=True)
    x = np.arange(n)
    bottom = np.zeros(n)
    totals = np.array([np.count_nonzero(res.of(label)) for label in res.labels], dtype=float)
    used: set[str] = set()
    for c in FAILURES:
        counts = np.array([np.count_nonzero(res.of(label) & (classes == c)) for label in res.labels], float)
        if not counts.any():
            continue
        share = counts / np.maximum(totals, 1)
        ax.bar(x, share, 0.6, bottom=bottom, color=CLASS_COLOURS[c], label=CLASS_TEXT[c])
        for xi, (k, s, b) in enumerate(zip(counts, share, bottom, strict=True)):
            if k:
                ax.text(xi, b + s / 2, f"{k:.0f}", ha="center", va="center", fontsize=6)
        bottom += share
        used.add(c)
    top = max(float(bottom.max(initial=0.0)), 0.02)
    for xi, (b, t) in enumerate(zip(bottom, totals, strict=True)):
        ax.text(xi, b + top * 0.02, f"{b * t:.0f} / {t:.0f}", ha="center", va="bottom", fontsize=6.5)
    ax.set_ylim(0, top * 1.15)
    ax.set_xticks(x, list(names), rotation=20, ha="right", fontsize=7)
    ax.set_ylabel("share of trials that failed")
    ax.set_title("why trials failed (numbers: trials; over each bar: failed / all)", fontsize=8)
    if used:
        ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    else:
        ax.text(0.5, 0.5, "every trial converged", transform=ax.transAxes, ha="center", fontsize=9)
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def failures_by_rotation_figure(res: Results, r_edges: Array, names: Sequence[str]) -> Figure:
    """Per variant (one panel each) and rotation-angle bin: the share of trials of each class
    (:data:`~omniservo.sweeps.taxonomy.CLASSES`), stacked."""
    classes = res.failure_classes()
    fig, axes = panels(len(res.labels))
    centre = (r_edges[1:] + r_edges[:-1]) / 2
    width = float(np.min(np.diff(r_edges))) * 0.9
    for i, (label, ax) in enumerate(zip(res.labels, axes, strict=True)):
        m = res.of(label)
        ri = bin_index(res.rotation_deg[m], r_edges)
        total = np.maximum(np.bincount(ri, minlength=len(centre)), 1)
        bottom = np.zeros(len(centre))
        for c in CLASSES:
            share = np.bincount(ri, weights=(classes[m] == c), minlength=len(centre)) / total
            if share.any():
                ax.bar(centre, share, width, bottom=bottom, color=CLASS_COLOURS[c], label=CLASS_TEXT[c])
                bottom += share
        ax.set_title(names[i], fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_xlabel("initial rotation (deg)", fontsize=8)
        ax.set_ylabel("share of trials", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=5.5, loc="lower left")
    return fig


def iterations_figure(
    res: Results, r_edges: Array, names: Sequence[str], centres: Array | None = None
) -> Figure:
    """Iterations of the converged trials: left, their distribution per variant (violin, with
    the median and quartiles marked, the count under each); right, the median per rotation bin
    (drawn at ``centres``, default the bins' middles), one line per variant."""
    fig, (left, right) = plt.subplots(
        1, 2, figsize=(max(8.0, 1.2 * len(res.labels) + 6.0), 3.8), constrained_layout=True
    )
    data = [res.iterations[res.of(label) & res.converged].astype(float) for label in res.labels]
    centre = (r_edges[1:] + r_edges[:-1]) / 2 if centres is None else np.asarray(centres, dtype=float)
    for i, its in enumerate(data):
        if its.size == 0:
            left.text(i, 0, "none", ha="center", va="bottom", fontsize=6)
            continue
        if its.size > 1 and np.ptp(its) > 0:
            parts = left.violinplot([its], positions=[i], widths=0.7, showextrema=False)
            for body in parts["bodies"]:  # type: ignore[attr-defined]
                body.set_facecolor(colour(i))
                body.set_alpha(0.35)
        q1, med, q3 = np.percentile(its, [25, 50, 75])
        left.vlines(i, q1, q3, color=colour(i), lw=3)
        left.plot([i], [med], marker="o", color="white", mec=colour(i), ms=5)
        left.annotate(f"n = {its.size}", (i, float(its.min())), xytext=(0, -9), textcoords="offset points",
                      ha="center", fontsize=6)  # fmt: skip
        m = res.of(res.labels[i]) & res.converged
        ri = bin_index(res.rotation_deg[m], r_edges)
        med_bin = np.array(
            [np.median(its[ri == b]) if np.any(ri == b) else np.nan for b in range(len(centre))]
        )
        keep = np.isfinite(med_bin)
        right.plot(centre[keep], med_bin[keep], marker="o", ms=3, lw=1.3, color=colour(i), label=names[i])
    left.set_xticks(np.arange(len(names)), list(names), rotation=20, ha="right", fontsize=7)
    left.set_ylabel("iterations to converge")
    left.set_title("distribution (bar: quartiles, dot: median)", fontsize=8)
    left.grid(True, axis="y", alpha=0.3)
    right.set_xlabel("initial rotation (deg)")
    right.set_ylabel("median iterations to converge")
    right.set_title("median per rotation bin", fontsize=8)
    right.grid(True, alpha=0.3)
    if any(d.size for d in data):
        right.legend(fontsize=6.5, loc="best")
    return fig
