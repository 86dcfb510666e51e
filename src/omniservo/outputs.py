"""Writing a run's outputs (DESIGN §6), each file atomically (:mod:`omniservo.atomic`).

A file is written to a temporary name in its destination folder and renamed into place, so
a reader never sees half a file. The command line writes them into the staging folder of a
:class:`omniservo.rundir.RunFolder`, which replaces the previous run's outputs as a whole;
``result.json`` is written last and says whether the run finished (``"complete"``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omniservo.atomic import atomic_write_text
from omniservo.output_names import RUN_OUTPUTS
from omniservo.scenarios.schema import Scenario
from omniservo.sim.simulator import SimResult

if TYPE_CHECKING:
    from omniservo.settle import Verdict

TRAJECTORY_COLUMNS = (
    "k",
    "time",
    "tx",
    "ty",
    "tz",
    "tux",
    "tuy",
    "tuz",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "error_norm",
)

__all__ = ["RUN_OUTPUTS", "TRAJECTORY_COLUMNS", "result_summary", "trajectory_csv", "write_run"]


def trajectory_csv(result: SimResult, b: int = 0) -> str:
    """The CSV text of trial ``b``: the columns of :data:`TRAJECTORY_COLUMNS`, then ``e0, e1, …``."""
    n = int(result.iterations[b])
    cols = list(TRAJECTORY_COLUMNS)
    errors = None if result.errors is None else result.errors[b, :n]
    if errors is not None:
        cols += [f"e{i}" for i in range(errors.shape[1])]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for k in range(n):
        row: list[Any] = [k, repr(k * result.dt)]
        row += [repr(float(v)) for v in result.poses[b, k]]
        row += [repr(float(v)) for v in result.twists[b, k]]
        row.append(repr(float(result.error_norm[b, k])))
        if errors is not None:
            row += [repr(float(v)) for v in errors[k]]
        w.writerow(row)
    return buf.getvalue()


def result_summary(
    scenario: Scenario,
    result: SimResult,
    b: int = 0,
    complete: bool = True,
    verdict: Verdict | None = None,
) -> dict[str, Any]:
    """The ``result.json`` content of trial ``b``; ``complete`` False marks the results of a
    run that stopped before writing all its outputs (an interruption or a write error).

    With a ``verdict`` (:func:`omniservo.settle.judge`) it also holds ``outcome``
    (``"converged"``: the loop stopped below ``stop_error``; ``"settled"``: it ran to the end and
    meets the settle criterion; ``"not converged"``), ``settled``, the final window's
    ``window`` (iterations) and ``window_error_mean``, the ``noise_floor`` (null when not
    measured) and the ``settle_criterion`` that applied; a settled run's ``message`` says so.
    ``converged`` remains the loop's own stop decision."""
    from omniservo import __version__

    extra: dict[str, Any] = {}
    message = result.messages[b]
    if verdict is not None:
        settled = bool(verdict.settled[b])
        mean = float(verdict.window_error_mean[b])
        extra = {
            "outcome": verdict.outcome(b),
            "settled": settled,
            "window": verdict.window,
            "window_error_mean": mean if math.isfinite(mean) else None,
            "noise_floor": verdict.floor if math.isfinite(verdict.floor) and verdict.floor > 0 else None,
            "settle_criterion": verdict.criterion,
        }
        if settled:
            message = f"{message}; {verdict.note(b)}"
    return {
        "scenario": scenario.name,
        "scheme": scenario.scheme,
        "complete": complete,
        "converged": bool(result.converged[b]),
        "stop_reason": str(result.stop_reason[b]),
        **extra,
        "message": message,
        "iterations": int(result.iterations[b]),
        "final_translation_error_m": float(result.final_translation_error_m[b]),
        "final_rotation_error_deg": float(result.final_rotation_error_deg[b]),
        "final_pose": [float(v) for v in result.final_pose[b]],
        "desired_pose": [float(v) for v in result.desired_pose],
        "settings": scenario.model_dump(mode="json", exclude_none=True),
        "omniservo_version": __version__,
    }


def write_run(
    out: Path,
    scenario: Scenario,
    result: SimResult,
    complete: bool = True,
    verdict: Verdict | None = None,
) -> list[Path]:
    """Write ``trajectory.csv`` (a robot run: and ``joints.csv``) and then ``result.json`` of a
    single run into ``out`` (``complete``, ``verdict``: see :func:`result_summary`)."""
    out = Path(out)
    csv_path, json_path = out / "trajectory.csv", out / "result.json"
    atomic_write_text(csv_path, trajectory_csv(result))
    written = [csv_path]
    from omniservo.robots.run import RobotResult

    if isinstance(result, RobotResult) and result.joints is not None:  # its joints beside the poses
        from omniservo.robots.outputs import joints_csv

        atomic_write_text(out / "joints.csv", joints_csv(result))
        written.append(out / "joints.csv")
    summary = result_summary(scenario, result, complete=complete, verdict=verdict)
    atomic_write_text(json_path, json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return [*written, json_path]
