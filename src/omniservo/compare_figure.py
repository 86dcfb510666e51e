"""The figure of a comparison (``compare.png``): curves over time, one per run, in panels that
compare across schemes — the pose error (translation, rotation) and the velocity norms — and
‖e‖, drawn relative to its initial value when the runs' schemes differ."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from omniservo.geometry import compose, inverse, matrix_to_pose, pose_to_matrix
from omniservo.sim.simulator import SimResult

Array = NDArray[np.float64]

LINE_STYLES = ("-", "--", "-.", ":")


class Compared(Protocol):
    """A compared run (:class:`omniservo.compare.Run`): its label, scheme and trial 0."""

    @property
    def label(self) -> str: ...

    @property
    def scheme(self) -> str: ...

    @property
    def result(self) -> SimResult: ...


def curve_styles(n: int) -> list[dict[str, Any]]:
    """The line properties of ``n`` overlaid curves, so that none hides another where they
    coincide: each its colour and dash pattern, the earlier ones wider and underneath."""
    styles = []
    for i in range(n):
        width = 1.1 + 2.4 * (n - 1 - i) / (n - 1) if n > 1 else 1.2
        styles.append(
            {"color": f"C{i % 10}", "ls": LINE_STYLES[i % len(LINE_STYLES)], "lw": width, "zorder": 2 + i}
        )
    return styles


def pose_error_norms(r: SimResult, b: int = 0) -> tuple[Array, Array]:
    """The translation (m) and rotation angle (deg) of trial ``b``'s pose in the desired frame,
    ``c*Mc``, at each row it ran: two arrays ``(n,)``."""
    n = int(r.iterations[b])
    cdMc = compose(inverse(pose_to_matrix(r.desired_pose))[None], pose_to_matrix(r.poses[b, :n]))
    err = matrix_to_pose(cdMc)
    return np.linalg.norm(err[:, :3], axis=1), np.degrees(np.linalg.norm(err[:, 3:], axis=1))


def figure(runs: Sequence[Compared]) -> Figure:
    """Per run over time: ‖e‖ (log; relative to ‖e₀‖ when the schemes differ), the translation
    (m) and rotation (deg) errors of the pose (log, unless all zero), ‖v‖ (m/s) and ‖ω‖ (rad/s)."""
    fig, axes = plt.subplots(5, 1, figsize=(7.0, 11.0), sharex=True, constrained_layout=True)
    a_e, a_t, a_r, a_v, a_w = axes
    relative = len({run.scheme for run in runs}) > 1
    for run, style in zip(runs, curve_styles(len(runs)), strict=True):
        r = run.result
        n = int(r.iterations[0])
        t = r.time[:n]
        en = r.error_norm[0, :n]
        if relative:
            en = en / en[0] if n and en[0] > 0 else np.full(n, np.nan)
        a_e.semilogy(t, en, label=run.label, **style)
        trans, rot = pose_error_norms(r)
        a_t.plot(t, trans, **style)
        a_r.plot(t, rot, **style)
        a_v.plot(t, np.linalg.norm(r.twists[0, :n, :3], axis=1), **style)
        a_w.plot(t, np.linalg.norm(r.twists[0, :n, 3:], axis=1), **style)
    for a in (a_t, a_r):  # log where there is something to scale (a pure translation has no rotation error)
        if any(np.nanmax(line.get_ydata(), initial=0.0) > 0 for line in a.get_lines()):
            a.set_yscale("log")
    a_e.set_ylabel("‖e‖ / ‖e₀‖" if relative else "‖e‖")
    a_t.set_ylabel("translation error (m)")
    a_r.set_ylabel("rotation error (deg)")
    a_v.set_ylabel("‖v‖ (m/s)")
    a_w.set_ylabel("‖ω‖ (rad/s)")
    a_w.set_xlabel("time (s)")
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
    a_e.legend(fontsize=7, loc="best")
    a_e.set_title(
        "Comparison: ‖e‖ relative to its start (each scheme's error has its own units)"
        if relative
        else "Comparison"
    )
    return fig
