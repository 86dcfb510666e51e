"""The atlas of a sweep: the figures a study reports, ``summary.csv`` and ``atlas.html``.

Figures (:data:`FIGURE_NAMES`; the variants named by their names, or by ``atlas --label``):

- ``share-map``: converged share over initial rotation angle × translation distance, one panel
  per variant, one colour scale (0–1), each cell's share and number of trials written in it;
- ``share-vs-rotation``, ``share-vs-distance``: converged share against the rotation angle
  (fine bins) and the distance, with 95 % Wilson bands, as small multiples (one panel per
  variant, the others in grey);
- ``share-vs-rotation-axis``, ``share-vs-translation-direction``: the same against the angle
  of the initial rotation's axis, and of the initial translation's direction, to the desired
  sensor's optical axis (bins of equal solid angle);
- ``failures``: each variant's failure classes (:mod:`omniservo.sweeps.taxonomy`), stacked;
- ``failures-vs-rotation``: the classes per rotation-angle bin, per variant;
- ``iterations``: iterations of the converged trials, their distribution per variant and the
  median against the rotation angle;
- ``path-quality``: the converged trials' path length over the straight-line distance,
  rotation travelled over the geodesic angle and closest approach to the image border or the
  mirror rim (:mod:`omniservo.sweeps.atlas_paths`).

Bins follow the grid of a grid sweep, else equal bins over the sampled ranges
(:data:`ROTATION_BINS` for the rotation angle, :data:`~omniservo.sweeps.summary.DEFAULT_BINS`
for the distance). The figures are PNG, PDF or SVG files
(:data:`~omniservo.output_names.FIGURE_FORMATS`); ``atlas.html`` embeds them as PNG
(:mod:`omniservo.sweeps.atlas_html`).
"""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.figure import Figure

from omniservo.atomic import atomic_write_text
from omniservo.errors import OmniservoError, ScenarioError
from omniservo.output_names import ATLAS_FIGURES, FIGURE_FORMATS
from omniservo.plots import save
from omniservo.sweeps.atlas_failures import failures_by_rotation_figure, failures_figure, iterations_figure
from omniservo.sweeps.atlas_html import atlas_html
from omniservo.sweeps.atlas_paths import path_quality_figure
from omniservo.sweeps.atlas_shares import share_curves_figure, share_map_figure, solid_angle_edges
from omniservo.sweeps.summary import Results, edges, summary_csv, summary_rows

FIGURE_NAMES = ATLAS_FIGURES
"""The atlas's figures, as file names without their format's suffix (the names its output folder
holds, :data:`omniservo.output_names.ATLAS_FIGURES`)."""
FIGURES = tuple(f"{name}.png" for name in FIGURE_NAMES)
ROTATION_BINS = 18
"""Rotation-angle bins of a sweep drawn from ranges (not a grid)."""
AXIS_BINS = 6
"""Bins of the rotation axis's angle to the optical axis (0–90°, equal solid angle)."""
DIRECTION_BINS = 8
"""Bins of the translation direction's angle to the optical axis (0–180°, equal solid angle)."""
CAPTIONS = {
    "share-map": "Converged share over initial rotation angle × translation distance; "
    "each cell: share, trials.",
    "share-vs-rotation": "Converged share against the initial rotation angle, 95 % Wilson band.",
    "share-vs-distance": "Converged share against the initial distance from the desired pose.",
    "share-vs-rotation-axis": "Converged share against the angle of the initial rotation's axis to the "
    "optical axis (0°: a rotation about the optical axis).",
    "share-vs-translation-direction": "Converged share against the angle of the initial translation to the "
    "optical axis (0°: ahead, towards the target; 180°: back).",
    "failures": "Why trials failed: failure classes per variant.",
    "failures-vs-rotation": "How trials ended, per rotation-angle bin.",
    "iterations": "Iterations to converge: distribution per variant, median against the rotation angle.",
    "path-quality": "Task-space paths of the converged trials: path length over the straight-line "
    "distance, rotation travelled over the geodesic angle (1: the straight way), and the closest "
    "a feature came to the image border or the mirror rim (pixels).",
}
"""One sentence per figure (the captions of ``atlas.html``)."""


def _grid(state: dict[str, Any]) -> tuple[list[float] | None, list[float] | None]:
    """The grid's translation and rotation values recorded in ``sweep.json`` (or None)."""
    grid = (state.get("scenario") or {}).get("sweep", {}).get("grid")
    if not grid:
        return None, None
    return list(grid["translation_m"]), list(grid["rotation_deg"])


def variant_names(res: Results, given: Sequence[str] | None) -> Results:
    """``res`` with its variants named ``given`` (``atlas --label``: one per variant, in the
    sweep's order) instead of their names, everywhere (figures, ``summary.csv``,
    ``atlas.html``); ``res`` itself without ``given``."""
    if not given:
        return res
    if len(given) != len(res.labels):
        raise OmniservoError(
            f"--label: expected {len(res.labels)} labels, one per variant of the sweep, got {len(given)}"
        )
    if len(set(given)) != len(given):
        twice = next(g for i, g in enumerate(given) if g in given[:i])
        raise OmniservoError(f"--label: the name {twice!r} is given to two variants")
    return dataclasses.replace(res, names=dict(zip(res.labels, given, strict=True)))


def desired_pose(state: dict[str, Any]) -> np.ndarray:
    """The desired sensor pose ``wMsd: (4, 4)`` of the scenario recorded in ``sweep.json``
    (every variant shares it)."""
    from omniservo.scenarios.build import desired_matrix
    from omniservo.scenarios.loader import validate

    scenario = state.get("scenario") or {}
    try:
        return np.asarray(desired_matrix(validate(scenario, str(scenario.get("name", "sweep.json")))))
    except (ScenarioError, ValueError, TypeError) as exc:
        raise OmniservoError(f"sweep.json: scenario: its desired pose cannot be read ({exc})") from None


def load_results(folder: Path, partial: bool = False) -> tuple[Results, dict[str, Any]]:
    """The results of the sweep in ``folder`` (:func:`omniservo.load_sweep`) with the variants'
    names and the axis angles, and its recorded state (``sweep.json`` as JSON-ready data)."""
    from omniservo.sweeps.api import load_sweep
    from omniservo.sweeps.state import read_state

    state = read_state(folder)
    if state is None:
        raise OmniservoError(f"{folder}: not a sweep folder (no sweep.json)")
    described = state.model_dump(mode="json")
    table = load_sweep(folder, partial=partial)
    return Results.from_table(table, state.labels, state.names, desired_pose(described)), described


def _figures(res: Results, state: dict[str, Any]) -> list[tuple[str, Callable[[], Figure]]]:
    """Each figure of :data:`FIGURE_NAMES` with the function that draws it."""
    names = [res.name(label) for label in res.labels]
    t_grid, r_grid = _grid(state)
    t_edges = edges(res.translation_m, t_grid)
    r_edges = edges(res.rotation_deg, r_grid)
    fine = edges(res.rotation_deg, r_grid, ROTATION_BINS)
    r_centres = np.unique(np.asarray(r_grid, dtype=float)) if r_grid else None
    t_centres = np.unique(np.asarray(t_grid, dtype=float)) if t_grid else None
    rot_axis = (
        res.rotation_axis_deg if res.rotation_axis_deg is not None else np.full(len(res.variant), np.nan)
    )
    direction = (
        res.translation_axis_deg if res.translation_axis_deg is not None else np.full_like(rot_axis, np.nan)
    )
    draw: dict[str, Callable[[], Figure]] = {
        "share-map": lambda: share_map_figure(res, t_edges, r_edges, names),
        "share-vs-rotation": lambda: share_curves_figure(
            res, res.rotation_deg, fine, "initial rotation (deg)", names, r_centres
        ),
        "share-vs-distance": lambda: share_curves_figure(
            res, res.translation_m, t_edges, "initial translation (m)", names, t_centres
        ),
        "share-vs-rotation-axis": lambda: share_curves_figure(
            res, rot_axis, solid_angle_edges(90.0, AXIS_BINS), "rotation axis to optical axis (deg)", names
        ),
        "share-vs-translation-direction": lambda: share_curves_figure(
            res,
            direction,
            solid_angle_edges(180.0, DIRECTION_BINS),
            "translation to optical axis (deg)",
            names,
        ),
        "failures": lambda: failures_figure(res, names),
        "failures-vs-rotation": lambda: failures_by_rotation_figure(res, r_edges, names),
        "iterations": lambda: iterations_figure(res, r_edges, names, r_centres),
        "path-quality": lambda: path_quality_figure(res, names),
    }
    return [(name, draw[name]) for name in FIGURE_NAMES]


def _png(fig: Figure) -> bytes:
    """The figure as PNG bytes (110 dpi, as the saved files)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return buf.getvalue()


def write_atlas(
    out: Path,
    res: Results,
    state: dict[str, Any],
    fmt: str = "png",
    labels: Sequence[str] | None = None,
) -> tuple[list[dict[str, object]], list[Path]]:
    """Write the figures of :data:`FIGURE_NAMES` as ``fmt`` files (``png``, ``pdf``, ``svg``),
    ``summary.csv`` and ``atlas.html`` (the figures embedded) into ``out``, each atomically;
    return the summary rows and the paths written. ``labels``: the variants' names, one per
    variant in order, instead of their own (:func:`variant_names`). ``state``: the recorded
    ``sweep.json`` (its grid sets the bins; the report shows its settings)."""
    if fmt not in FIGURE_FORMATS:
        raise OmniservoError(f"--format: expected one of {', '.join(FIGURE_FORMATS)}, got {fmt!r}")
    res = variant_names(res, labels)
    out = Path(out)
    paths: list[Path] = []
    embedded: list[tuple[str, str, bytes]] = []
    for name, draw in _figures(res, state):
        fig = draw()
        embedded.append((name, CAPTIONS[name], _png(fig)))
        paths.append(save(fig, out / f"{name}.{fmt}"))
    rows = summary_rows(res)
    atomic_write_text(out / "summary.csv", summary_csv(rows))
    atomic_write_text(out / "atlas.html", atlas_html(state, rows, embedded))
    return rows, [*paths, out / "summary.csv", out / "atlas.html"]
