"""The ``omniservo`` command line.

Exit codes: 0 the run converged, 3 it ran but did not converge, 2 bad input (the message
names the file and the key), 1 an unexpected internal error.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Annotated, cast

import typer
from rich.console import Console
from rich.table import Table

from omniservo.errors import OmniservoError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Visual servoing with any camera that sees viewing rays.",
    pretty_exceptions_enable=False,
)
out_console = Console()
err_console = Console(stderr=True)

SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", "-s", help="Override a scenario key: table.key=value (repeatable)."),
]


def _fail(exc: OmniservoError) -> None:
    err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


@app.command("list")
def list_cmd() -> None:
    """List the built-in scenarios."""
    from omniservo.scenarios.loader import builtin_names, load_scenario

    table = Table("name", "scheme", "description", box=None, pad_edge=False)
    for name in builtin_names():
        sc = load_scenario(name)
        table.add_row(name, sc.scheme, sc.description)
    out_console.print(table)


@app.command()
def show(
    scenario: Annotated[str, typer.Argument(help="Built-in name or path to a TOML file.")],
    set_: SetOption = None,
) -> None:
    """Print a scenario as resolved TOML (overrides applied, defaults filled in)."""
    from omniservo.scenarios.loader import load_scenario, to_toml

    try:
        sc = load_scenario(scenario, set_ or [])
    except OmniservoError as exc:
        _fail(exc)
    sys.stdout.write(to_toml(sc))


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(help="Built-in name or path to a TOML file.")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output folder (default runs/NAME).")
    ] = None,
    set_: SetOption = None,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Do not write the figures.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print nothing but errors.")] = False,
) -> None:
    """Simulate a scenario and write trajectory.csv, result.json and the figures."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from omniservo.outputs import remove_stale_outputs, write_run
    from omniservo.runner import simulate
    from omniservo.scenarios.build import build_camera, target_points
    from omniservo.scenarios.loader import load_scenario

    try:
        sc = load_scenario(scenario, set_ or [])
        out_dir = out if out is not None else Path("runs") / sc.name
        remove_stale_outputs(out_dir)
        with Progress(
            TextColumn(f"[bold]{sc.name}[/]"),
            BarColumn(),
            TextColumn("iteration {task.completed}"),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
            disable=quiet,
        ) as bar:
            task = bar.add_task("servo", total=sc.simulation.iterations)
            video = None
            im = sc.imaging
            if im is not None and im.enabled and (im.video or im.raw_video):
                from omniservo.cameras.unified import UnifiedCamera
                from omniservo.imaging.video import RunVideo

                # The scenario schema rejects [imaging] enabled unless the camera is a single
                # central one, which build_camera returns as a UnifiedCamera.
                camera = cast(UnifiedCamera, build_camera(sc.camera))
                video = RunVideo(out_dir, camera, im.fps, im.raw_video, annotated=im.video)
            try:
                result = simulate(sc, progress=lambda k, _n: bar.update(task, completed=k), frame_sink=video)
            finally:
                videos = video.close() if video is not None else []  # kept even when the run fails
        written = write_run(out_dir, sc, result) + videos
        if not no_plots:
            from omniservo.plots import write_figures

            families = sc.scheme == "plucker" and (sc.plucker is None or sc.plucker.components == "both")
            sensor, points = build_camera(sc.camera), target_points(sc.target)
            written += write_figures(out_dir, sensor, points, result, families)
    except OmniservoError as exc:
        _fail(exc)
    if not quiet:
        table = Table(title=f"{sc.name} ({sc.scheme})", show_header=False, box=None)
        table.add_row("stop reason", str(result.stop_reason[0]))
        table.add_row("iterations", str(int(result.iterations[0])))
        table.add_row("final translation error", f"{result.final_translation_error_m[0]:.3e} m")
        table.add_row("final rotation error", f"{result.final_rotation_error_deg[0]:.3e} deg")
        table.add_row("message", result.messages[0])
        table.add_row("outputs", str(out_dir))
        out_console.print(table)
    raise typer.Exit(0 if result.converged[0] else 3)


@app.command()
def compare(
    scenarios: Annotated[list[str], typer.Argument(help="Built-in names or TOML files.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("runs/compare"),
    set_: SetOption = None,
    variant: Annotated[
        list[str] | None,
        typer.Option(
            "--variant",
            "-V",
            help="A variant of every scenario: table.key=value[,table.key=value] (repeatable).",
        ),
    ] = None,
) -> None:
    """Run scenarios (or variants of them) and overlay ‖e‖ and the velocities; write a table."""
    from omniservo.compare import run_all, write

    try:
        runs = run_all(scenarios, set_ or [], variant or [])
        rows, _ = write(out, runs)
    except OmniservoError as exc:
        _fail(exc)
    heads = {
        "label": "run",
        "stop_reason": "stop",
        "k_converged": "k 1%",
        "v0_norm": "|v0| m/s",
        "w0_norm": "|w0| rad/s",
        "v_noise": "v std",
        "w_noise": "w std",
        "final_translation_error_m": "t err m",
        "final_rotation_error_deg": "r err deg",
    }
    table = Table(*heads.values(), title="comparison", box=None)
    for row in rows:
        table.add_row(*(f"{row[c]:.3g}" if isinstance(row[c], float) else str(row[c]) for c in heads))
    out_console.print(table)
    out_console.print(f"wrote {out / 'compare.csv'} and {out / 'compare.png'}")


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
    """Calibrate a unified camera (cv2.omnidir: xi and distortion) from checkerboard images."""
    from omniservo.imaging.calibrate import CalibrationError, calibrate, calibration_comments
    from omniservo.imaging.camera_file import camera_table, write_camera_toml

    try:
        if pattern != "checkerboard":
            raise CalibrationError(f"--pattern: unsupported pattern {pattern!r} (supported: checkerboard)")
        result = calibrate(list(images), rows, cols, square)
        if out is not None:
            write_camera_toml(out, result.camera, calibration_comments(result))
    except OmniservoError as exc:
        _fail(exc)
    table = Table("key", "value", title="calibrated camera", box=None)
    for key, value in camera_table(result.camera).items():
        table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value))
    table.add_row("RMS reprojection", f"{result.rms:.4f} px")
    table.add_row("views used", f"{result.n_views} of {len(images)}")
    out_console.print(table)
    views = Table("view", title="views", box=None)
    views.add_column("image", overflow="fold")
    views.add_column("status", overflow="fold")
    rms = dict(zip(result.used.tolist(), result.per_view_rms.tolist(), strict=True))
    reasons = {s.index: s.reason for s in result.skipped}
    for i, name in enumerate(result.names):
        status = f"used, RMS {rms[i]:.3f} px" if i in rms else f"skipped: {reasons.get(i, '')}"
        views.add_row(str(i), name, status)
    out_console.print(views)
    if out is not None:
        out_console.print(f"wrote {out}")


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
    out_console.print(f"wrote {out}: fx {camera.fx:.6g}, fy {camera.fy:.6g}, xi {camera.xi:.6g}")


@app.command()
def track(
    video: Annotated[Path, typer.Argument(help="A video file, or a directory of images (name order).")],
    scenario: Annotated[
        str, typer.Option("--scenario", help="Built-in name or TOML file (camera, scheme, target).")
    ],
    reference: Annotated[
        Path | None,
        typer.Option("--reference", help="Reference image (default: the scenario's desired pose)."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output folder (default runs/track-NAME).")
    ] = None,
    set_: SetOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No per-frame messages.")] = False,
) -> None:
    """Measure the target in every frame of a recorded video and write the twist the scheme
    would command (twists.csv, one row per frame) and an annotated video (track.mp4, one frame
    per row). The interaction matrices use the desired pose's ranges, as a real robot would.
    Exit 0 when at least one frame was measured, 3 when none was, 2 on bad input."""
    from omniservo.imaging.replay import open_frames, read_reference, replay
    from omniservo.scenarios.loader import load_scenario
    from omniservo.servo import Servo

    try:
        sc = load_scenario(scenario, set_ or [])
        ref_image = read_reference(reference) if reference is not None else None
        try:
            servo = Servo(sc, reference_image=ref_image)
        except OmniservoError as exc:
            raise OmniservoError(f"{reference}: {exc}" if reference is not None else str(exc)) from None
        if servo.tracker is None:
            raise OmniservoError(
                f"{sc.name}: track needs a [target] pattern to detect and the camera's width and height"
            )
        out_dir = out if out is not None else Path("runs") / f"track-{sc.name}"
        frames = open_frames(video)  # a bad path fails here, before any output
    except OmniservoError as exc:
        _fail(exc)

    def report(line: str) -> None:
        err_console.print(line, highlight=False, soft_wrap=True)

    fps = sc.imaging.fps if sc.imaging else 25.0
    summary = replay(servo, frames, out_dir, fps, report=None if quiet else report)
    if not quiet:
        states = ", ".join(f"{k}: {v}" for k, v in summary.states.items())
        written = ", ".join(str(p) for p in summary.written)
        out_console.print(f"{summary.frames} frames ({states}); wrote {written}")
    raise typer.Exit(0 if summary.measured else 3)


def _terminate(signum: int, _frame: object) -> None:
    """SIGTERM ends the command like Ctrl-C: outputs being written are finished or cleaned up."""
    raise KeyboardInterrupt(f"signal {signum}")


def main() -> None:
    """Entry point of the ``omniservo`` script."""
    signal.signal(signal.SIGTERM, _terminate)
    app()
