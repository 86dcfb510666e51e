"""How much of the image the views of a calibration cover, and a warning when the outer image is bare.

A calibration is only measured where the board was seen: elsewhere the model extrapolates.
Fifteen views near the centre of a 640 × 480 ξ = 0.95 image calibrate the centre to 0.005°
with an RMS reprojection error of 0.095 px, yet leave the rays beyond 300 px from the centre
off by 3.5° (median), and nothing in the RMS shows it.
:func:`image_coverage` measures the part of the image inside the views' boards (the convex
hull of each view's corners), over the pixels the camera can lift: overall, and in each side
of the *outer image*, the outer quarter of the image's height (top, bottom) or width (left,
right). :attr:`Coverage.warning` names the sides less than :data:`MIN_SIDE_COVERAGE` covered;
:func:`write_coverage_figure` draws the covered area and each view's corners.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.atomic import atomic_write
from omniservo.cameras.unified import UnifiedCamera

Array = NDArray[np.float64]

__all__ = ["MIN_SIDE_COVERAGE", "SIDES", "Coverage", "image_coverage", "write_coverage_figure"]

MIN_SIDE_COVERAGE = 0.1
"""Least fraction of each side of the outer image inside some view's board before
:attr:`Coverage.warning` names that side."""

SIDES = ("top", "bottom", "left", "right")
"""The four parts of the outer image: the outer quarter of the image's height (top, bottom)
or width (left, right)."""

_MAX_CELLS = 1_000_000  # the coverage mask is computed on cells of ``scale`` px, at most this many


@dataclass(frozen=True, eq=False)
class Coverage:
    """The coverage of an image by the views of a calibration (module docstring).

    ``fraction``: part of the valid image (pixels the camera lifts) inside some view's board;
    ``outer``: the same over the outer image (the valid pixels outside the central half of
    the width and of the height); ``sides``: the same over each of its :data:`SIDES`.
    ``covered``, ``valid``: masks ``(rows, cols)`` of cells of ``scale`` × ``scale`` pixels.
    """

    fraction: float
    outer: float
    sides: dict[str, float]
    covered: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    scale: int

    @property
    def bare(self) -> list[str]:
        """The sides of the outer image under :data:`MIN_SIDE_COVERAGE` covered."""
        return [name for name in SIDES if self.sides[name] < MIN_SIDE_COVERAGE]

    @property
    def warning(self) -> str | None:
        """One sentence naming the sides of the outer image the views leave bare, or None."""
        bare = self.bare
        if not bare:
            return None
        named = [f"{name} ({self.sides[name]:.0%})" for name in bare]
        listed = named[0] if len(named) == 1 else ", ".join(named[:-1]) + " and " + named[-1]
        return (
            f"the views cover under {MIN_SIDE_COVERAGE:.0%} of the image's outer {listed} "
            f"quarter{'s' if len(bare) > 1 else ''}: the calibration extrapolates there; "
            "add views with the board near those edges"
        )

    def lines(self) -> list[str]:
        """The coverage in a few lines (for the head of a camera file)."""
        sides = ", ".join(f"{name} {self.sides[name]:.0%}" for name in SIDES)
        text = [f"The views cover {self.fraction:.0%} of the image, {self.outer:.0%} of the outer quarters"]
        text[0] += f" ({sides})."
        return text + ([f"warning: {self.warning}"] if self.warning else [])


def image_coverage(camera: UnifiedCamera, corners: Sequence[ArrayLike]) -> Coverage:
    """The coverage of the image of ``camera`` (its width and height) by views whose detected
    corners are ``corners`` (one ``(N, 2)`` pixel array per view)."""
    if camera.width is None or camera.height is None:
        raise ValueError("camera: the coverage needs the image size (width and height)")
    w, h = camera.width, camera.height
    scale = max(1, math.ceil(math.sqrt(w * h / _MAX_CELLS)))
    cols, rows = math.ceil(w / scale), math.ceil(h / scale)
    u, v = np.meshgrid((np.arange(cols) + 0.5) * scale - 0.5, (np.arange(rows) + 0.5) * scale - 0.5)
    centres = np.stack([u, v], -1)
    valid = camera.in_image(centres) & camera.liftable(centres)
    covered = np.zeros((rows, cols), np.uint8)
    for c in corners:
        pts = np.asarray(c, dtype=float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(-1)]
        if pts.shape[0] >= 3:
            hull = cv2.convexHull(np.rint((pts + 0.5) / scale * 16).astype(np.int32))
            cv2.fillConvexPoly(covered, hull, 1, cv2.LINE_8, 4)  # 4 fractional bits: sub-cell vertices
    inside = covered.astype(bool) & valid
    zones = {"top": v < h / 4, "bottom": v >= 3 * h / 4, "left": u < w / 4, "right": u >= 3 * w / 4}

    def part(zone: NDArray[np.bool_]) -> float:
        zone = zone & valid
        return float(inside[zone].sum() / zone.sum()) if zone.any() else 1.0

    outer = zones["top"] | zones["bottom"] | zones["left"] | zones["right"]
    sides = {name: part(zone) for name, zone in zones.items()}
    return Coverage(part(np.ones_like(valid)), part(outer), sides, inside, valid, scale)


def write_coverage_figure(
    path: Path, camera: UnifiedCamera, corners: Sequence[ArrayLike], coverage: Coverage
) -> Path:
    """Draw the image area (grey where the camera lifts no ray), the part the views cover
    (green), each view's corners (dots), the frame inside which the outer image lies, and write the
    figure as a PNG at ``path`` (atomically); ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = camera.width or 1, camera.height or 1
    shade = np.where(coverage.valid, 1.0, 0.6)[..., None] * np.ones(3)
    shade[coverage.covered] = (0.55, 0.85, 0.55)
    fig, ax = plt.subplots(figsize=(7.0, 7.0 * h / w + 0.6))
    ax.imshow(shade, extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="nearest")
    for c in corners:
        pts = np.asarray(c, dtype=float).reshape(-1, 2)
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=2)
    ax.plot(np.array([1, 3, 3, 1, 1]) * w / 4 - 0.5, np.array([1, 1, 3, 3, 1]) * h / 4 - 0.5, "k--", lw=0.8)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    title = f"covered: {coverage.fraction:.0%} of the image, {coverage.outer:.0%} outside the dashed frame"
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    try:
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    finally:
        plt.close(fig)
    return path
