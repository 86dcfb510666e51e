"""The atlas's converged-share figures: the map over (rotation angle, translation distance) with
each cell's share and trial count, and the share against one initial quantity (rotation
angle, distance, rotation axis or translation direction to the optical axis) as small
multiples — one panel per variant, its own curve and 95 % Wilson band in colour, the other
variants' curves in light grey — so that five variants stay legible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from omniservo.sweeps.summary import Results, binned_share, share_map

Array = NDArray[np.float64]
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
"""One colour per variant, in the sweep's order (cycled)."""
OTHERS = "#c8c8c8"
"""The light grey of the other variants' curves in a panel."""


def colour(i: int) -> str:
    """The colour of the ``i``-th variant."""
    return COLOURS[i % len(COLOURS)]


def panels(n: int, width: float = 3.6, height: float = 2.9) -> tuple[Figure, list[Axes]]:
    """A figure of ``n`` panels, at most 3 per row (the unused ones hidden), and its axes."""
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(width * cols, height * rows), squeeze=False, constrained_layout=True
    )
    flat = [ax for row in axes for ax in row]
    for ax in flat[n:]:
        ax.axis("off")
    return fig, flat[:n]


def share_curves_figure(
    res: Results,
    values: Array,
    e: Array,
    xlabel: str,
    names: Sequence[str],
    centres: Array | None = None,
) -> Figure:
    """Converged share against ``values: (R,)`` binned by edges ``e``, one panel per variant
    (``names`` in the sweep's order): its share (markers at the bins' ``centres``, default
    their middles) with its Wilson band, the trials of each bin under it, the other variants
    in grey."""
    centre = (e[1:] + e[:-1]) / 2 if centres is None else np.asarray(centres, dtype=float)
    curves = [binned_share(res, label, values, e) for label in res.labels]
    fig, axes = panels(len(res.labels))
    for i, ax in enumerate(axes):
        for j, (n, share, _, _) in enumerate(curves):
            if j != i:
                keep = n > 0
                ax.plot(centre[keep], share[keep], color=OTHERS, lw=1.0, zorder=1)
        n, share, lo, hi = curves[i]
        keep = n > 0
        ax.fill_between(centre[keep], lo[keep], hi[keep], color=colour(i), alpha=0.18, lw=0, zorder=2)
        ax.plot(centre[keep], share[keep], color=colour(i), marker="o", ms=3, lw=1.6, zorder=3)
        if keep.sum() <= 24:
            for x, c in zip(centre[keep], n[keep], strict=True):
                ax.annotate(f"{c:.0f}", (x, 1.04), xytext=(0, -2), textcoords="offset points",
                            ha="center", va="top", fontsize=5.5, color="#555555")  # fmt: skip
        ax.set_title(names[i], fontsize=8, color=colour(i))
        ax.set_ylim(-0.02, 1.1)
        ax.set_xlim(e[0], e[-1])
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel("converged share", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    fig.suptitle("converged share, 95 % Wilson band (top: trials per bin; grey: the other variants)",
                 fontsize=8)  # fmt: skip
    return fig


def share_map_figure(res: Results, t_edges: Array, r_edges: Array, names: Sequence[str]) -> Figure:
    """Converged share over (rotation angle, translation distance) bins, one panel per variant
    on one colour scale (0–1); each cell holds its share and its number of trials."""
    fig, axes = panels(len(res.labels), 4.0, 3.3)
    mesh = None
    for i, (label, ax) in enumerate(zip(res.labels, axes, strict=True)):
        share, count = share_map(res, label, t_edges, r_edges)
        mesh = ax.pcolormesh(r_edges, t_edges, share, vmin=0.0, vmax=1.0, cmap="viridis", shading="flat")
        small = share.size <= 144
        for ti in range(share.shape[0]):
            for ri in range(share.shape[1]):
                if count[ti, ri] == 0:
                    continue
                x = (r_edges[ri] + r_edges[ri + 1]) / 2
                y = (t_edges[ti] + t_edges[ti + 1]) / 2
                ink = "black" if share[ti, ri] > 0.6 else "white"
                text = f"{share[ti, ri]:.2f}\nn={count[ti, ri]:.0f}" if small else f"{count[ti, ri]:.0f}"
                ax.text(x, y, text, ha="center", va="center", fontsize=7 if small else 4.5, color=ink,
                        linespacing=0.9)  # fmt: skip
        ax.set_title(names[i], fontsize=8)
        ax.set_xlabel("initial rotation (deg)", fontsize=8)
        ax.set_ylabel("initial translation (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    assert mesh is not None
    fig.colorbar(mesh, ax=axes, label="converged share (cells: share, n = trials)")
    return fig


def solid_angle_edges(top_deg: float, bins: int) -> Array:
    """Edges ``(bins + 1,)`` in degrees over [0, ``top_deg``] (90 or 180) of equal solid
    angle: uniform in ``cos``, so that directions uniform on the sphere fill the bins equally."""
    low = math.cos(math.radians(top_deg))
    return np.degrees(np.arccos(np.linspace(1.0, low, bins + 1)))
