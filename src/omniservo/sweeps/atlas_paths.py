"""The atlas's task-space figure: how far the converged trials travelled against the shortest
way home — the sensor's path length over the straight-line distance of its initial
displacement, and the rotation it turned through over the displacement's geodesic angle (both
1 for a straight, single-axis return; the quantities the papers' decoupled laws argue about) —
and how close their features came to leaving the image on the way: the smallest margin of a
visible feature to the image border or the mirror rim (:mod:`omniservo.cameras.edge`).

Trials that start within :data:`MIN_TRANSLATION_M` or :data:`MIN_ROTATION_DEG` of the goal are
left out of the ratio concerned (a ratio over a near-zero distance says nothing); each panel
writes how many trials it shows.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from omniservo.sweeps.atlas_shares import colour
from omniservo.sweeps.summary import Results

Array = NDArray[np.float64]
MIN_TRANSLATION_M = 0.01
"""Smallest initial distance (m) whose path-length ratio is drawn."""
MIN_ROTATION_DEG = 1.0
"""Smallest initial rotation (degrees) whose rotation ratio is drawn."""


def path_ratios(res: Results) -> tuple[Array, Array]:
    """Per row ``(R,)``: the path length over the initial distance (NaN below
    :data:`MIN_TRANSLATION_M` or without the path columns) and the rotation travelled over the
    initial rotation angle (NaN below :data:`MIN_ROTATION_DEG`)."""
    nan = np.full(len(res.variant), np.nan)
    if res.path_length_m is None or res.path_rotation_deg is None:
        return nan, nan.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        length = np.where(
            res.translation_m >= MIN_TRANSLATION_M, res.path_length_m / res.translation_m, np.nan
        )
        turn = np.where(
            res.rotation_deg >= MIN_ROTATION_DEG, res.path_rotation_deg / res.rotation_deg, np.nan
        )
    return length, turn


def _violins(ax: Axes, data: Sequence[Array], names: Sequence[str], ylabel: str, log: bool = True) -> None:
    """One violin per variant (quartile bar, median dot, count under it), of ``log10`` of the
    values with a dashed line at 1 when ``log``, of the values themselves otherwise."""
    for i, raw in enumerate(data):
        if raw.size == 0:
            ax.text(i, 1.0 if log else 0.0, "none", ha="center", va="bottom", fontsize=6)
            continue
        v = np.log10(raw) if log else raw
        if v.size > 1 and np.ptp(v) > 0:
            parts = ax.violinplot([v], positions=[i], widths=0.7, showextrema=False)
            for body in parts["bodies"]:  # type: ignore[attr-defined]
                body.set_facecolor(colour(i))
                body.set_alpha(0.35)
        q1, med, q3 = np.percentile(v, [25, 50, 75])
        ax.vlines(i, q1, q3, color=colour(i), lw=3)
        ax.plot([i], [med], marker="o", color="white", mec=colour(i), ms=5)
        # the count under the violin on a log scale, over it on a linear one (whose floor is 0)
        at, dy, va = (float(v.min()), -9, "baseline") if log else (float(v.max()), 3, "bottom")
        ax.annotate(f"n = {v.size}", (i, at), xytext=(0, dy), textcoords="offset points",
                    ha="center", va=va, fontsize=6)  # fmt: skip
    if log:
        ticks = ax.get_yticks()
        ax.set_yticks(ticks, [f"{10**t:.3g}" for t in ticks])
        ax.axhline(0.0, color="0.4", lw=0.8, ls="--")
    ax.set_xticks(np.arange(len(names)), list(names), rotation=20, ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y", alpha=0.3)


def path_quality_figure(res: Results, names: Sequence[str]) -> Figure:
    """The converged trials' path-length and rotation ratios (:func:`path_ratios`), their
    distribution per variant on a log scale (the dashed line is 1, the straight way), and their
    closest approach to the image's edge in pixels (``min_edge_margin_px``; a panel that says
    so for a sweep that did not record it or a sensor without a bounded image)."""
    length, turn = path_ratios(res)
    fig, (left, middle, right) = plt.subplots(
        1, 3, figsize=(max(11.0, 1.8 * len(res.labels) + 8.0), 3.8), constrained_layout=True
    )
    for ax, ratio, ylabel, title in (
        (left, length, "path length / initial distance", "translation: path over straight line"),
        (middle, turn, "rotation travelled / initial angle", "rotation: travelled over geodesic"),
    ):
        data = [
            ratio[res.of(label) & res.converged & np.isfinite(ratio) & (ratio > 0)] for label in res.labels
        ]
        _violins(ax, data, names, ylabel)
        ax.set_title(f"{title} (converged trials)", fontsize=8)
    margin = res.min_edge_margin_px
    if margin is None or not np.isfinite(margin).any():
        note = "no edge margins recorded\n(an unbounded image, or a sweep\nwritten before them)"
        right.text(0.5, 0.5, note, ha="center", va="center", fontsize=7, transform=right.transAxes)
        right.set_xticks([])
        right.set_yticks([])
    else:
        data = [margin[res.of(label) & res.converged & np.isfinite(margin)] for label in res.labels]
        _violins(right, data, names, "closest approach (px)", log=False)
        right.set_ylim(0.0, 1.12 * max((float(d.max()) for d in data if d.size), default=1.0))
    right.set_title("closest approach to the image border or rim (converged trials)", fontsize=8)
    return fig
