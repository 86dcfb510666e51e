"""The body of ``omniservo calibrate-hand-eye``: read the views, calibrate, write the outputs.

Inputs are described in :mod:`omniservo.calibration.files`. Each view's image is read, the
board detected and its pose estimated from the lifted rays (:mod:`omniservo.calibration.views`);
views without a pose are left out (and listed). The outputs, each written atomically into the
output folder (the summary ``hand_eye.toml`` last):

- ``hand_eye.toml``: ``mode``, ``method``, the views used, the solution ``X`` (``[eMc]`` or
  ``[bMc]``) and the target pose (``[bMo]`` or ``[eMo]``), each as ``t`` (m), ``thetau`` (rad),
  ``thetau_deg`` and the row-major ``matrix``; the residual summary and the warnings;
- ``eMc.txt`` or ``bMc.txt``: the 4 × 4 matrix, four lines of four numbers;
- ``views.csv``: ``view,image,used,rms_deg,rms_px,rotation_deg,translation_m,message`` — per
  view the RMS ray residual (degrees, pixels) and the discrepancy of its pose from the solution;
- ``pairs.csv``: ``view_i,view_j,rotation_deg,translation_m`` — ``AX = XB`` per consecutive pair;
- ``warnings.txt``: one warning per line (empty without one);
- ``residuals.png``: the per-view residuals and the per-pair consistency.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from omniservo.atomic import atomic_write, atomic_write_text
from omniservo.calibration.files import (
    HandEyeInputError,
    parse_board,
    quaternion_poses,
    read_camera,
    read_pose_table,
)
from omniservo.calibration.hand_eye import MIN_VIEWS, HandEyeResult, HandEyeWarning, Mode, calibrate_hand_eye
from omniservo.calibration.views import TargetViews, poses_from_pixels
from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import matrix_to_pose
from omniservo.imaging.targets import PlanarTarget

OUTPUTS = ("eMc.txt", "bMc.txt", "views.csv", "pairs.csv", "warnings.txt", "residuals.png", "hand_eye.toml")
"""The files the command may write into its folder (the summary last)."""


@dataclass(frozen=True)
class HandEyeRun:
    """What the command computed: the result, the images, each view's target poses, the
    indices of the views used, the warnings (one line each) and the output files."""

    result: HandEyeResult
    images: tuple[Path, ...]
    views: TargetViews
    used: tuple[int, ...]
    notes: tuple[str, ...]
    written: tuple[Path, ...]

    def lines(self) -> list[str]:
        """What the command prints: the solution, the residuals, the files written."""
        r = self.result
        mode = r.mode.replace("_", "-")
        head = f"{r.x_name} ({r.method}, {mode}, {len(self.used)} of {len(self.images)} views):"
        rows = [" ".join(f"{v: .6f}" for v in row) for row in r.X]
        rms = float(np.sqrt(np.mean(r.view_rms_px**2)))
        worst = (
            f"RMS ray residual {rms:.3f} px; AX = XB worst pair {r.pair_rotation_deg.max():.3g} deg, "
            f"{1e3 * r.pair_translation_m.max():.3g} mm"
        )
        return [head, *rows, worst, *(f"wrote {p}" for p in self.written)]


def _detect_all(
    images: tuple[Path, ...], lines: tuple[int, ...], table: Path, camera: UnifiedCamera, camera_path: Path,
    board: PlanarTarget,
) -> TargetViews:  # fmt: skip
    """Detect ``board`` in every image and estimate its poses (rows named for the errors)."""
    from omniservo.imaging.detect import TrackError, detect
    from omniservo.imaging.image_files import ImageFileError, read_gray_file

    pixels = np.full((len(images), board.n_points, 2), np.nan)
    notes = []
    for b, path in enumerate(images):
        try:
            image = read_gray_file(path)
        except ImageFileError as exc:
            raise HandEyeInputError(f"{table}: row {lines[b]}, column image: {exc}") from None
        if camera.width is not None and image.shape != (camera.height, camera.width):
            raise HandEyeInputError(
                f"{table}: row {lines[b]}, column image: {path} is {image.shape[1]}x{image.shape[0]} pixels, "
                f"the camera of {camera_path} is {camera.width}x{camera.height}"
            )
        try:
            det = detect(image, camera, board, min_points=6)
        except TrackError as exc:
            raise HandEyeInputError(f"--board: {exc}") from None
        pixels[b] = det.pixels
        notes.append(det.message)
    return poses_from_pixels(camera, board.corners_o, pixels, notes)


def run_hand_eye(
    table_path: Path,
    camera_path: Path,
    board_spec: str,
    out: Path,
    *,
    eye_to_hand: bool = False,
    method: str | None = None,
    robot: str | None = None,
) -> HandEyeRun:
    """Calibrate from the pose table at ``table_path`` (flange poses, or joint positions of
    ``robot``), the camera file and the board, and write the outputs (module docstring) into
    ``out``. Raises :class:`~omniservo.calibration.hand_eye.HandEyeError` (bad input, degenerate
    motions) before writing anything."""
    from omniservo.calibration.hand_eye import DEFAULT_METHOD

    mode: Mode = "eye_to_hand" if eye_to_hand else "eye_in_hand"
    arm = None
    if robot is not None:
        from omniservo.robots.models import load_arm

        arm = load_arm(robot)
    table = read_pose_table(table_path, None if arm is None else arm.dof)
    bMe = quaternion_poses(table.values) if arm is None else arm.forward(table.values)
    camera = read_camera(camera_path)
    board = parse_board(board_spec)
    views = _detect_all(table.images, table.lines, table.path, camera, camera_path, board)
    used = tuple(int(i) for i in np.flatnonzero(views.ok))
    if len(used) < MIN_VIEWS:
        first = next(i for i in range(len(table.images)) if i not in used)
        raise HandEyeInputError(
            f"{table.path}: the board has a pose in {len(used)} of {len(table.images)} images, hand-eye "
            f"calibration needs {MIN_VIEWS} (row {table.lines[first]}, {table.images[first].name}: "
            f"{views.messages[first]})"
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HandEyeWarning)  # they are in the result and in the files
        result = calibrate_hand_eye(
            bMe[list(used)],
            views.cMo[list(used)],
            mode=mode,
            method=method or DEFAULT_METHOD,
            rays=views.rays[list(used)],
            points=board.corners_o,
            camera=camera,
        )
    skipped = [i for i in range(len(table.images)) if i not in used]
    notes = list(result.warnings)
    if skipped:
        notes.append(
            f"{len(skipped)} of {len(table.images)} views without a target pose were left out "
            f"(first: {table.images[skipped[0]].name}: {views.messages[skipped[0]]})"
        )
    out.mkdir(parents=True, exist_ok=True)
    written = _write(out, result, table.images, views, used, notes)
    return HandEyeRun(result, table.images, views, used, tuple(notes), written)


def _pose_table(M: np.ndarray) -> dict[str, object]:
    pose = matrix_to_pose(M)
    return {
        "t": [float(v) for v in pose[:3]],
        "thetau": [float(v) for v in pose[3:]],
        "thetau_deg": [float(np.degrees(v)) for v in pose[3:]],
        "matrix": [[float(v) for v in row] for row in M],
    }


def _write(
    out: Path, r: HandEyeResult, images: tuple[Path, ...], views: TargetViews, used: tuple[int, ...],
    notes: list[str],
) -> tuple[Path, ...]:  # fmt: skip
    names = {u: k for k, u in enumerate(used)}
    rows = ["view,image,used,rms_deg,rms_px,rotation_deg,translation_m,message"]
    for i, path in enumerate(images):
        msg = views.messages[i].replace('"', "'")
        if i in names:
            k = names[i]
            rows.append(
                f'{i},"{path.name}",1,{r.view_rms_deg[k]:.6g},{r.view_rms_px[k]:.6g},'
                f'{r.view_rotation_deg[k]:.6g},{r.view_translation_m[k]:.6g},"{msg}"'
            )
        else:
            rows.append(f'{i},"{path.name}",0,,,,,"{msg}"')
    pairs = ["view_i,view_j,rotation_deg,translation_m"]
    for (a, b), rot, tr in zip(r.pairs, r.pair_rotation_deg, r.pair_translation_m, strict=True):
        pairs.append(f"{used[a]},{used[b]},{rot:.6g},{tr:.6g}")
    summary = {
        "mode": r.mode,
        "method": r.method,
        "views_used": len(used),
        "views": len(images),
        r.x_name: _pose_table(r.X),
        r.target_name: _pose_table(r.target),
        "residuals": {
            "rms_deg": float(np.sqrt(np.mean(r.view_rms_deg**2))),
            "rms_px": float(np.sqrt(np.mean(r.view_rms_px**2))),
            "max_pair_rotation_deg": float(r.pair_rotation_deg.max()),
            "max_pair_translation_m": float(r.pair_translation_m.max()),
        },
        "warnings": notes,
    }
    x_file = out / f"{r.x_name}.txt"
    buf = io.StringIO()
    np.savetxt(buf, r.X, fmt="%.17g")
    atomic_write_text(x_file, buf.getvalue())
    atomic_write_text(out / "views.csv", "\n".join(rows) + "\n")
    atomic_write_text(out / "pairs.csv", "\n".join(pairs) + "\n")
    atomic_write_text(out / "warnings.txt", "".join(n + "\n" for n in notes))
    _figure(out / "residuals.png", r, used)
    atomic_write_text(out / "hand_eye.toml", tomli_w.dumps(summary))
    return (out / "hand_eye.toml", x_file, out / "views.csv", out / "pairs.csv", out / "warnings.txt",
            out / "residuals.png")  # fmt: skip


def _figure(path: Path, r: HandEyeResult, used: tuple[int, ...]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 6.0))
    x = np.arange(len(used))
    a1.bar(x, r.view_rms_px, color="tab:blue")
    a1.set_xticks(x, [str(u) for u in used], fontsize=7)
    a1.set_ylabel("RMS ray residual (px)")
    a1.set_xlabel("view")
    deg = a1.twinx()
    deg.plot(x, r.view_rms_deg, "k.", ms=4)
    deg.set_ylabel("RMS ray residual (deg)")
    a1.set_title(f"{r.x_name} by {r.method} ({r.mode.replace('_', '-')}), {len(used)} views", fontsize=10)
    p = np.arange(len(r.pair_rotation_deg))
    a2.plot(p, r.pair_rotation_deg, "o-", color="tab:orange", ms=3, label="rotation (deg)")
    a2.set_ylabel("AX = XB: rotation (deg)")
    a2.set_xlabel("consecutive view pair")
    mm = a2.twinx()
    mm.plot(p, 1e3 * r.pair_translation_m, "s--", color="tab:green", ms=3, label="translation (mm)")
    mm.set_ylabel("translation (mm)")
    fig.tight_layout()
    try:
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    finally:
        plt.close(fig)
