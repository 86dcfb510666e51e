"""The calibration commands: ``calibrate``, ``calibrate-hand-eye``, ``calibrate-rig`` and
``import-camera`` (the work is in :mod:`omniservo.imaging.calibrate` and :mod:`omniservo.calibration`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from omniservo.cli._app import (
    _fail,
    _plain,
    _say,
    _target,
    app,
    out_console,
)
from omniservo.errors import OmniservoError


@app.command("calibrate")
def calibrate_cmd(
    images: Annotated[list[Path], typer.Argument(help="Images of the calibration pattern.")],
    rows: Annotated[int, typer.Option("--rows", help="Rows of INNER corners of the checkerboard.")],
    cols: Annotated[int, typer.Option("--cols", help="Columns of INNER corners of the checkerboard.")],
    square: Annotated[float, typer.Option("--square", help="Side of a square (metres).")],
    pattern: Annotated[str, typer.Option("--pattern", help="The pattern: checkerboard.")] = "checkerboard",
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Write the scenario [camera] table (TOML) here.")
    ] = None,
) -> None:
    """Calibrate a unified camera (cv2.omnidir: xi and distortion) from checkerboard images;
    with --out, also draw the image's coverage by the views next to the table (NAME-coverage.png)."""
    from omniservo.imaging.calibrate import CalibrationError, calibrate, calibration_comments
    from omniservo.imaging.camera_file import camera_table, write_camera_toml
    from omniservo.imaging.coverage import SIDES, image_coverage, write_coverage_figure

    figure = None if out is None else out.with_name(f"{out.stem}-coverage.png")
    try:
        if pattern != "checkerboard":
            raise CalibrationError(f"--pattern: unsupported pattern {pattern!r} (supported: checkerboard)")
        result = calibrate(list(images), rows, cols, square)
        coverage = image_coverage(result.camera, result.corners)
        if out is not None and figure is not None:
            write_camera_toml(out, result.camera, calibration_comments(result) + coverage.lines())
            write_coverage_figure(figure, result.camera, result.corners, coverage)
    except OmniservoError as exc:
        _fail(exc)
    table = Table("key", "value", title="calibrated camera", box=None)
    for key, value in camera_table(result.camera).items():
        table.add_row(_plain(key), f"{value:.6g}" if isinstance(value, float) else _plain(value))
    table.add_row("RMS reprojection", f"{result.rms:.4f} px")
    table.add_row("views used", f"{result.n_views} of {len(images)}")
    sides = ", ".join(f"{name} {coverage.sides[name]:.0%}" for name in SIDES)
    table.add_row("image covered", f"{coverage.fraction:.0%} (outer quarters: {sides})")
    out_console.print(table)
    views = Table("view", title="views", box=None)
    views.add_column("image", overflow="fold")
    views.add_column("status", overflow="fold")
    rms = dict(zip(result.used.tolist(), result.per_view_rms.tolist(), strict=True))
    reasons = {s.index: s.reason for s in result.skipped}
    for i, name in enumerate(result.names):
        status = f"used, RMS {rms[i]:.3f} px" if i in rms else f"skipped: {reasons.get(i, '')}"
        views.add_row(str(i), _plain(name), _plain(status))
    out_console.print(views)
    if coverage.warning is not None:
        _say(f"warning: {coverage.warning}")
    if out is not None:
        out_console.print(_plain(f"wrote {out} and {figure}"))


@app.command("calibrate-hand-eye")
def calibrate_hand_eye_cmd(
    poses: Annotated[
        Path,
        typer.Argument(
            help="CSV, one row per view after the header image,x,y,z,qx,qy,qz,qw: the image file "
            "(relative to the CSV) and the flange pose bMe (metres, unit quaternion scalar last); "
            "with --robot: image then one column per joint (rad)."
        ),
    ],
    camera: Annotated[
        Path, typer.Option("--camera", help="Camera file: the TOML of calibrate/import-camera, or OpenCV's.")
    ],
    board: Annotated[
        str,
        typer.Option(
            "--board",
            help=(
                "checkerboard:ROWSxCOLS:SQUARE (inner corners, m), aruco:ROWSxCOLS:TAG:SPACING[:DICT] "
                "or charuco:ROWSxCOLS:SQUARE:MARKER[:DICT] (squares, m)."
            ),
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    eye_to_hand: Annotated[
        bool, typer.Option("--eye-to-hand", help="Camera fixed, target on the flange (solve bMc, eMo).")
    ] = False,
    method: Annotated[
        str | None,
        typer.Option("--method", help="OpenCV's initial method: TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS."),
    ] = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="Joint positions in the CSV, for this arm (e.g. panda).")
    ] = None,
) -> None:
    """Hand-eye calibration (AX = XB, refined on the target's rays) for any camera model; writes
    hand_eye.toml, eMc.txt or bMc.txt, views.csv, pairs.csv, warnings.txt and residuals.png."""
    from omniservo.calibration.command import run_hand_eye  # the command's body

    try:
        done = run_hand_eye(
            poses, camera, board, _target(out, "hand-eye", True),
            eye_to_hand=eye_to_hand, method=method, robot=robot,
        )  # fmt: skip
    except OmniservoError as exc:
        _fail(exc)
    for line in done.notes:
        _say(f"warning: {line}")
    for line in done.lines():
        out_console.print(_plain(line))


@app.command("calibrate-rig")
def calibrate_rig_cmd(
    tables: Annotated[
        list[Path],
        typer.Argument(help="One pose table per camera, in the rig's order (the CSV of calibrate-hand-eye)."),
    ],
    camera: Annotated[list[Path], typer.Option("--camera", help="Camera file of each table, in order.")],
    board: Annotated[
        list[str],
        typer.Option("--board", help="The board (as calibrate-hand-eye): once for all, or per table."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")],
    method: Annotated[str | None, typer.Option("--method", help="OpenCV's initial method.")] = None,
    robot: Annotated[str | None, typer.Option("--robot", help="Joint positions in the tables.")] = None,
) -> None:
    """Calibrate a rig whose cameras share no view: each camera eye-in-hand against the flange
    from its own views; writes rig.toml (the scenario [camera] table, rig frame = flange),
    cameras.csv and each camera's hand-eye outputs in camera-K/."""
    from omniservo.calibration.rig_command import run_rig  # the command's body

    try:
        done = run_rig(
            tables, camera, board, _target(out, "rig-calibration", True), method=method, robot=robot
        )
    except OmniservoError as exc:
        _fail(exc)
    for line in done.notes:
        _say(f"warning: {line}")
    for line in done.lines():
        out_console.print(_plain(line))


@app.command("import-camera")
def import_camera(
    source: Annotated[
        Path, typer.Argument(help="OpenCV FileStorage file (YAML/XML/JSON) with K, D, xi, image size.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Write the scenario [camera] table (TOML) here.")],
) -> None:
    """Turn existing cv2.omnidir calibration values (K, D, xi) into a scenario [camera] table."""
    from omniservo.imaging.camera_file import camera_from_opencv_file, write_camera_toml

    try:
        camera = camera_from_opencv_file(source)
        write_camera_toml(out, camera, [f"Imported from {source.name} (cv2.omnidir K, D, xi)."])
    except OmniservoError as exc:
        _fail(exc)
    out_console.print(_plain(f"wrote {out}: fx {camera.fx:.6g}, fy {camera.fy:.6g}, xi {camera.xi:.6g}"))
