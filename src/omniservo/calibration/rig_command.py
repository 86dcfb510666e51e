"""The body of ``omniservo calibrate-rig``: a rig's cameras calibrated one by one against the
flange from their own views, and the rig file written.

Inputs per camera ``k`` (in the rig's order): a pose table (the CSV of
``omniservo calibrate-hand-eye``, :mod:`omniservo.calibration.files`: one row per view, the
image file and the flange pose ``bMe``, or the joint positions with ``--robot``), a camera
file and a board (one ``--board`` for every camera, or one per camera). Each camera is
calibrated eye-in-hand exactly as ``calibrate-hand-eye`` does
(:func:`omniservo.calibration.command.run_hand_eye`), its outputs in ``DIR/camera-K/``
(``hand_eye.toml``, ``eMc.txt``, ``views.csv``, ``pairs.csv``, ``warnings.txt``,
``residuals.png``). Then, only when every camera has a pose:

- ``DIR/rig.toml``: the rig's ``[camera]`` table, ``model = "rig"``, the camera poses in the
  flange frame (:func:`omniservo.calibration.rig_by_motion.write_rig_toml`) — the ``[camera]``
  table of a scenario;
- ``DIR/cameras.csv``: ``camera,table,views_used,views,rms_px,rms_deg,max_pair_rotation_deg,
  max_pair_translation_m,tx,ty,tz,tux,tuy,tuz`` — per camera its residuals and its pose
  ``eMc`` (metres, θu in radians).

Every input is read and checked before any camera is calibrated; a camera whose motions cannot
give a pose stops the command (exit code 2) with the cameras before it written, ``rig.toml``
not.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omniservo.atomic import atomic_write_text
from omniservo.calibration.command import HandEyeRun, run_hand_eye
from omniservo.calibration.files import parse_board, read_camera, read_pose_table
from omniservo.calibration.hand_eye import HandEyeError
from omniservo.calibration.rig_by_motion import RigCalibration, RigCalibrationError, write_rig_toml
from omniservo.cameras.rig import CameraRig
from omniservo.geometry import matrix_to_pose

CAMERAS_HEADER = (
    "camera,table,views_used,views,rms_px,rms_deg,max_pair_rotation_deg,max_pair_translation_m,"
    "tx,ty,tz,tux,tuy,tuz"
)
"""The header of ``cameras.csv``."""


@dataclass(frozen=True)
class RigRun:
    """What ``calibrate-rig`` computed: the calibration, each camera's hand-eye run, the
    warnings (one line each, prefixed by the camera) and the files written."""

    calibration: RigCalibration
    runs: tuple[HandEyeRun, ...]
    notes: tuple[str, ...]
    written: tuple[Path, ...]

    def lines(self) -> list[str]:
        """What the command prints: one line per camera (its pose on the flange, its residuals),
        then the files written."""
        out = []
        for k, pose in enumerate(matrix_to_pose(self.calibration.rig.rMc)):
            t = ", ".join(f"{1e3 * v:.3f}" for v in pose[:3])
            tu = ", ".join(f"{np.degrees(v):.4f}" for v in pose[3:])
            out.append(f"camera {k}: eMc t = [{t}] mm, θu = [{tu}]°")
            out.append("  " + self.calibration.summary(k))
        return [*out, "wrote " + ", ".join(str(p) for p in self.written)]


def _boards(boards: Sequence[str], n: int) -> list[str]:
    if len(boards) == 1:
        return list(boards) * n
    if len(boards) != n:
        raise RigCalibrationError(
            f"--board: expected one board for every camera or one per pose table ({n}), got {len(boards)}"
        )
    return list(boards)


def run_rig(
    tables: Sequence[Path],
    cameras: Sequence[Path],
    boards: Sequence[str],
    out: Path,
    *,
    method: str | None = None,
    robot: str | None = None,
) -> RigRun:
    """Calibrate camera ``k`` of a rig from ``tables[k]``, ``cameras[k]`` and its board, and write
    the outputs (module docstring) into ``out``. Raises :class:`RigCalibrationError` (counts that
    do not match, a camera whose motions give no pose) or the input errors of
    :mod:`omniservo.calibration.files`, each naming the file."""
    n = len(tables)
    if n == 0:
        raise RigCalibrationError("TABLES: expected one pose table per camera of the rig")
    if len(cameras) != n:
        raise RigCalibrationError(
            f"--camera: expected one camera file per pose table ({n}), got {len(cameras)}"
        )
    specs = _boards(boards, n)
    joints = None
    if robot is not None:
        from omniservo.robots.models import load_arm

        joints = load_arm(robot).dof
    models = []
    for k in range(n):  # every input checked before the first calibration
        models.append(read_camera(cameras[k]))
        parse_board(specs[k])
        read_pose_table(tables[k], joints)
    runs = []
    for k in range(n):
        try:
            runs.append(
                run_hand_eye(tables[k], cameras[k], specs[k], out / f"camera-{k}", method=method, robot=robot)
            )
        except HandEyeError as exc:
            raise RigCalibrationError(f"camera {k} ({tables[k]}): {exc}") from None
    results = tuple(r.result for r in runs)
    rig = CameraRig(tuple(models), np.stack([r.X for r in results]))
    calibration = RigCalibration(rig, results, tuple(str(t) for t in tables))
    notes = tuple(f"camera {k}: {line}" for k, r in enumerate(runs) for line in r.notes)
    rows = [CAMERAS_HEADER]
    for k, (r, pose) in enumerate(zip(runs, matrix_to_pose(rig.rMc), strict=True)):
        res = r.result
        name = str(tables[k]).replace('"', "'")
        rows.append(
            f'{k},"{name}",{len(r.used)},{len(r.images)},'
            f"{float(np.sqrt(np.mean(res.view_rms_px**2))):.6g},"
            f"{float(np.sqrt(np.mean(res.view_rms_deg**2))):.6g},"
            f"{float(res.pair_rotation_deg.max()):.6g},{float(res.pair_translation_m.max()):.6g},"
            + ",".join(f"{v:.17g}" for v in pose)
        )
    atomic_write_text(out / "cameras.csv", "\n".join(rows) + "\n")
    write_rig_toml(out / "rig.toml", calibration)
    written = (out / "rig.toml", out / "cameras.csv", *(out / f"camera-{k}" for k in range(n)))
    return RigRun(calibration, tuple(runs), notes, written)
