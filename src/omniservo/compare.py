"""Comparing runs: several scenarios, or one scenario under several ``--set`` variants.

For each run it measures (from the recorded trajectory, trial 0):

- ``iterations``: the rows run; ``k_converged``: the first iteration where ‖e‖ falls below
  1 % of its initial value (the stop iteration if the run converged sooner);
- ``v0_norm``, ``w0_norm``: the first twist's translational (m/s) and rotational (rad/s) norms;
- ``v_noise``, ``w_noise``: the standard deviation of the twist components over the final
  window — the last :data:`NOISE_WINDOW` rows run, or the last half of the rows of a shorter
  run (mean over the three axes; m/s and rad/s): the velocity noise at the noise floor,
  measured whether or not ‖e‖ ever fell below 1 % of its initial value;
- the final translation (m) and rotation (deg) errors;
- ``path_length_m``: the length of the sensor's path (m); ``path_ratio``: that length over the
  straight-line distance from the start to the desired position (1: a straight path; NaN when
  the start is at the desired position, as in a pure rotation);
- ``min_edge_margin_px``: the closest a feature came to the image border or the mirror rim
  (pixels, :mod:`omniservo.cameras.edge`; NaN for an unbounded image).

The figure (:func:`figure`) compares what means the same in every scheme: the translation (m)
and rotation (deg) errors of the pose, the velocity norms; ‖e‖ is drawn as it is when the runs
share a scheme, else relative to its initial value (each scheme's error has its own definition
and units).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omniservo.atomic import atomic_write_text
from omniservo.compare_figure import figure
from omniservo.errors import OmniservoError
from omniservo.output_names import FIGURE_FORMATS
from omniservo.plots import save
from omniservo.runner import simulate
from omniservo.scenarios.loader import load_scenario
from omniservo.sim.simulator import SimResult
from omniservo.tables import rows_csv

NOISE_WINDOW = 100
"""Rows of the final window over which the velocity noise is measured (the last 100 of the
Tahri et al. 2013 comparison's 300 iterations)."""

COLUMNS = (
    "label",
    "scenario",
    "scheme",
    "stop_reason",
    "iterations",
    "k_converged",
    "v0_norm",
    "w0_norm",
    "v_noise",
    "w_noise",
    "final_translation_error_m",
    "final_rotation_error_deg",
    "path_length_m",
    "path_ratio",
    "min_edge_margin_px",
)


@dataclass(frozen=True)
class Run:
    """One compared run: its label and result."""

    label: str
    scenario: str
    scheme: str
    result: SimResult


def metrics(run: Run) -> dict[str, object]:
    """The table row of a run (see the module docstring)."""
    r = run.result
    n = int(r.iterations[0])
    en = r.error_norm[0, :n]
    tw = r.twists[0, :n]
    below = np.flatnonzero(en <= 0.01 * en[0]) if n else np.array([], dtype=int)
    k_conv = int(below[0]) if below.size else n
    tail = tw[n - noise_window(n) :]
    return {
        "label": run.label,
        "scenario": run.scenario,
        "scheme": run.scheme,
        "stop_reason": str(r.stop_reason[0]),
        "iterations": n,
        "k_converged": k_conv,
        "v0_norm": float(np.linalg.norm(tw[0, :3])) if n else float("nan"),
        "w0_norm": float(np.linalg.norm(tw[0, 3:])) if n else float("nan"),
        "v_noise": float(tail[:, :3].std(axis=0).mean()) if n else float("nan"),
        "w_noise": float(tail[:, 3:].std(axis=0).mean()) if n else float("nan"),
        "final_translation_error_m": float(r.final_translation_error_m[0]),
        "final_rotation_error_deg": float(r.final_rotation_error_deg[0]),
        "path_length_m": float(r.outcomes.path_length_m[0]),
        "path_ratio": path_ratio(r),
        "min_edge_margin_px": float(r.outcomes.min_edge_margin_px[0]),  # type: ignore[index]
    }


STRAIGHT_MIN_M = 1e-9
"""Below this start-to-goal distance (m) a run has no straight-line path to compare with."""


def path_ratio(r: SimResult, b: int = 0) -> float:
    """Trial ``b``'s path length over the straight-line distance from its start to the desired
    position (NaN when that distance is below :data:`STRAIGHT_MIN_M`)."""
    straight = float(np.linalg.norm(r.poses[b, 0, :3] - r.desired_pose[:3])) if r.poses.shape[1] else 0.0
    return float(r.outcomes.path_length_m[b]) / straight if straight >= STRAIGHT_MIN_M else float("nan")


def noise_window(n: int) -> int:
    """Rows of the final window of a run of ``n`` rows: :data:`NOISE_WINDOW`, or ``n // 2`` for
    a run shorter than twice that (at least 1 row when ``n > 0``)."""
    return NOISE_WINDOW if n >= 2 * NOISE_WINDOW else max(n // 2, min(n, 1))


def run_all(
    scenarios: list[str],
    common: list[str],
    variants: list[str],
    notify: Callable[[str], None] | None = None,
    labels: list[str] | None = None,
) -> list[Run]:
    """Every scenario under every variant (``table.key=value[,table.key=value…]``). A run's
    label is its variant (``name [variant]`` when several scenarios are compared), or the
    run's item of ``labels`` (one per run, scenario by scenario, variants in order); a count
    that does not match is refused before any run."""
    count = len(scenarios) * max(len(variants), 1)
    if labels and len(labels) != count:
        raise OmniservoError(
            f"--label: expected {count} labels, one per run ({len(scenarios)} scenario(s) × "
            f"{max(len(variants), 1)} variant(s)), got {len(labels)}"
        )
    runs: list[Run] = []
    for name in scenarios:
        for variant in variants or [""]:
            extra = [v for v in variant.split(",") if v.strip()]
            sc = load_scenario(name, [*common, *extra], notify)
            label = sc.name if not variant else variant if len(scenarios) == 1 else f"{sc.name} [{variant}]"
            runs.append(Run(labels[len(runs)] if labels else label, sc.name, sc.scheme, simulate(sc)))
    return runs


def table_csv(rows: list[dict[str, object]]) -> str:
    """The rows as CSV text with the header :data:`COLUMNS`."""
    return rows_csv(rows, COLUMNS)


def write(out: Path, runs: list[Run], fmt: str = "png") -> tuple[list[dict[str, object]], list[Path]]:
    """Write the figure ``compare.<fmt>`` (``png``, ``pdf`` or ``svg``) and then
    ``compare.csv`` (the table, last: its presence marks a finished comparison) into ``out``;
    return the rows and the paths."""
    if fmt not in FIGURE_FORMATS:
        raise OmniservoError(f"--format: expected one of {', '.join(FIGURE_FORMATS)}, got {fmt!r}")
    rows = [metrics(run) for run in runs]
    out = Path(out)
    fig_path = save(figure(runs), out / f"compare.{fmt}")
    csv_path = out / "compare.csv"
    atomic_write_text(csv_path, table_csv(rows))
    return rows, [csv_path, fig_path]
