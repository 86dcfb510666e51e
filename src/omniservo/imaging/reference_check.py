"""What to inspect when the reference image of a run from images misses some of the pattern.

A run from images measures the reference in the image rendered at the desired pose; when
the detector misses points there the run cannot start. :func:`size_note` says how large the
pattern appears (each marker's side, or the board's square, in pixels, from the true
projection of its corners) and, for markers, the smallest size the detector finds: about
:data:`MIN_MODULE_PX` pixels per module of the marker (AprilTag 36h11 markers, 8 modules a
side with their black border, are found from about 12 px a side in a perspective view, and
missed from about 11.7 px). The run's frame sink writes the reference image and its
detections (:meth:`omniservo.imaging.video.RunVideo.reference_failed`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from omniservo.imaging.detect import tag_geometry
from omniservo.imaging.targets import PlanarTarget

Array = NDArray[np.float64]

__all__ = ["MIN_MODULE_PX", "apparent_sides", "index_ranges", "size_note"]

MIN_MODULE_PX = 1.5
"""Smallest apparent module of a marker the detector finds (pixels per module, measured)."""


def apparent_sides(target: PlanarTarget, pixels: Array) -> Array:
    """The apparent size (pixels) of each marker (the mean of its four sides) or, for a
    checkerboard, of each square (the distance between neighbouring corners), from the pixels
    ``(K, 2)`` of the target's points; NaN where a point is not in the image."""
    if target.kind == "tags":
        quads = pixels.reshape(-1, 4, 2)
        return np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=-1).mean(-1)
    rows, cols = target.pattern or (0, 0)
    grid = pixels.reshape(rows, cols, 2)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel()
    across = np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel()
    return np.concatenate([along, across])


def size_note(target: PlanarTarget, true_pixels: Array) -> str:
    """One clause on the apparent size of the pattern whose points project to ``true_pixels
    (K, 2)`` (NaN where out of the image), with the detector's minimum for markers."""
    sides = apparent_sides(target, true_pixels)
    sides = sides[np.isfinite(sides)]
    what = "tags" if target.kind == "tags" else "squares"
    if sides.size == 0:
        return f"the {what} are out of the image at the desired pose"
    low, high = float(sides.min()), float(sides.max())
    span = f"{low:.1f}-{high:.1f} px" if high - low >= 0.1 else f"{low:.1f} px"
    if target.kind != "tags":
        return f"the squares appear {span} wide"
    modules = tag_geometry(target)[1]
    return f"the tags appear {span} wide, the detector needs about {MIN_MODULE_PX * modules:.0f} px"


def index_ranges(indices: list[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` as ``"0-2, 5, 7-8"``."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)
