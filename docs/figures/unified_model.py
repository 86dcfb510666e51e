"""Draws the unified central model (the concepts page's figure) with omniservo's own camera.

A world point X is projected to the unit sphere (Xs = X/‖X‖), then from the point (0, 0, −ξ)
onto the normalised plane, for three values of ξ; the pixel of each is the camera's own
``project`` (checked against the construction). Usage: ``python3 unified_model.py OUT.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from omniservo import UnifiedCamera


def draw(out: Path) -> None:
    X = np.array([1.3, 0.0, 0.6])  # a point in the camera frame (m), in the x–z plane
    Xs = X / np.linalg.norm(X)
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.9), constrained_layout=True)
    circle = np.linspace(0, 2 * np.pi, 200)
    for ax, xi in zip(axes, (0.0, 0.8, 1.5), strict=True):
        cam = UnifiedCamera(1.0, 1.0, 0.0, 0.0, xi=xi)
        m = cam.project(X[None])[0]  # fx = 1, cx = 0: the normalised point m itself
        # the construction: from (0, −ξ) through Xs to the plane z = 1 − ξ (unit distance)
        assert np.isclose(m[0], Xs[0] / (Xs[2] + xi))
        ax.plot(np.cos(circle), np.sin(circle), color="0.6", lw=1)
        ax.axhline(1 - xi, color="tab:blue", lw=1, alpha=0.6)
        ax.plot([0, X[0]], [0, X[2]], color="k", lw=1)
        ax.plot([0, m[0]], [-xi, 1 - xi], color="tab:red", lw=1, ls="--")
        ax.plot(*X[[0, 2]], "ko")
        ax.plot(*Xs[[0, 2]], "o", color="tab:orange")
        ax.plot(0, -xi, "s", color="tab:red")
        ax.plot(m[0], 1 - xi, "o", color="tab:blue")
        ax.annotate("X", X[[0, 2]], textcoords="offset points", xytext=(5, 5))
        ax.annotate("Xs", Xs[[0, 2]], textcoords="offset points", xytext=(5, -12))
        ax.annotate("m", (m[0], 1 - xi), textcoords="offset points", xytext=(5, 5))
        ax.annotate("(0, −ξ)", (0, -xi), textcoords="offset points", xytext=(6, -4))
        ax.set_title(f"ξ = {xi:g}" + (" (perspective)" if xi == 0 else " (fisheye)" if xi > 1 else ""))
        ax.set_aspect("equal")
        ax.set_xlim(-1.6, 2.2)
        ax.set_ylim(-1.8, 1.6)
        ax.set_xlabel("x")
    axes[0].set_ylabel("z (optical axis)")
    fig.savefig(out, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    draw(Path(sys.argv[1]))
