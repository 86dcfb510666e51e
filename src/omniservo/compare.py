"""Comparing runs: several scenarios, or one scenario under several ``--set`` variants.

For each run it measures (from the recorded trajectory, trial 0):

- ``iterations``: the rows run; ``k_converged``: the first iteration where ‖e‖ falls below
  1 % of its initial value (the stop iteration if the run converged sooner);
- ``v0_norm``, ``w0_norm``: the first twist's translational (m/s) and rotational (rad/s) norms;
- ``v_noise``, ``w_noise``: the standard deviation of the twist components over the final
  window — the last :data:`NOISE_WINDOW` rows run, or the last half of the rows of a shorter
  run (mean over the three axes; m/s and rad/s): the velocity noise at the noise floor,
  measured whether or not ‖e‖ ever fell below 1 % of its initial value;
- the final translation (m) and rotation (deg) errors.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from omniservo.atomic import atomic_write_text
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
    }


def noise_window(n: int) -> int:
    """Rows of the final window of a run of ``n`` rows: :data:`NOISE_WINDOW`, or ``n // 2`` for
    a run shorter than twice that (at least 1 row when ``n > 0``)."""
    return NOISE_WINDOW if n >= 2 * NOISE_WINDOW else max(n // 2, min(n, 1))


def run_all(
    scenarios: list[str],
    common: list[str],
    variants: list[str],
    notify: Callable[[str], None] | None = None,
) -> list[Run]:
    """Every scenario under every variant (``table.key=value[,table.key=value…]``). A run's
    label is its variant (``name [variant]`` when several scenarios are compared)."""
    runs = []
    for name in scenarios:
        for variant in variants or [""]:
            extra = [v for v in variant.split(",") if v.strip()]
            sc = load_scenario(name, [*common, *extra], notify)
            label = sc.name if not variant else variant if len(scenarios) == 1 else f"{sc.name} [{variant}]"
            runs.append(Run(label, sc.name, sc.scheme, simulate(sc)))
    return runs


def table_csv(rows: list[dict[str, object]]) -> str:
    """The rows as CSV text with the header :data:`COLUMNS`."""
    return rows_csv(rows, COLUMNS)


def figure(runs: list[Run]) -> plt.Figure:
    """‖e‖ (log), ‖v‖ and ‖ω‖ over time, one curve per run."""
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(7.0, 8.0), sharex=True, constrained_layout=True)
    for run in runs:
        r = run.result
        n = int(r.iterations[0])
        t = r.time[:n]
        a1.semilogy(t, r.error_norm[0, :n], lw=1.1, label=run.label)
        a2.plot(t, np.linalg.norm(r.twists[0, :n, :3], axis=1), lw=1.1)
        a3.plot(t, np.linalg.norm(r.twists[0, :n, 3:], axis=1), lw=1.1)
    a1.set_ylabel("‖e‖")
    a2.set_ylabel("‖v‖ (m/s)")
    a3.set_ylabel("‖ω‖ (rad/s)")
    a3.set_xlabel("time (s)")
    for a in (a1, a2, a3):
        a.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=7, loc="best")
    a1.set_title("Comparison")
    return fig


def write(out: Path, runs: list[Run]) -> tuple[list[dict[str, object]], list[Path]]:
    """Write ``compare.png`` and then ``compare.csv`` (the table, last: its presence marks a
    finished comparison) into ``out``; return the rows and the paths."""
    rows = [metrics(run) for run in runs]
    out = Path(out)
    png = save(figure(runs), out / "compare.png")
    csv_path = out / "compare.csv"
    atomic_write_text(csv_path, table_csv(rows))
    return rows, [csv_path, png]
