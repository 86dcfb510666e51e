"""The ``omniservo`` command line.

Exit codes: 0 the run converged, 3 it ran but did not converge, 2 bad input (the message
names the file and the key), 1 an unexpected internal error, 130 and 143 interrupted by
SIGINT (Ctrl-C) and SIGTERM. ``run``, ``track`` and ``compare`` write through a
:class:`omniservo.rundir.RunFolder`: a failed or interrupted command never destroys the
previous complete outputs of its folder. Every user string printed (names, paths, values,
messages) is printed as plain text, on one line and capped in length.

One concept: the command line — each command's options, what it prints and its exit code;
the work itself is done by the modules it calls.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from omniservo._launch import NOTHING_WRITTEN
from omniservo.errors import OmniservoError, ScenarioError

if TYPE_CHECKING:
    from omniservo.rundir import RunFolder

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Visual servoing with any camera that sees viewing rays.",
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help text is plain: "[camera] table" is not a markup tag
)
out_console = Console()
err_console = Console(stderr=True)

MESSAGE_LIMIT = 300
"""Longest line the command line prints for an error or a note (characters)."""

SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", "-s", help="Override a scenario key: table.key=value (repeatable)."),
]
ForceOption = Annotated[
    bool,
    typer.Option(
        "--force",
        help="Write into an output folder that also holds files omniservo never writes "
        "(they are left alone); run: also replace an existing --rerun file.",
    ),
]


def one_line(text: object, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` as one printable line: whitespace runs (newlines too) folded to one space,
    other control characters escaped, cut to ``limit`` characters ending with ``…``."""
    line = " ".join(str(text).split())
    line = "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in line)
    return line if len(line) <= limit else line[: limit - 1] + "…"


def _plain(text: object) -> Text:
    """A user string for a rich table or line: never read as markup."""
    return Text(one_line(text, 10 * MESSAGE_LIMIT))


def _print_wide(renderable: Table) -> None:
    """Print a table on stdout at its natural width (never cut or folded at the terminal's)."""
    from rich.measure import Measurement

    width = Measurement.get(out_console, out_console.options.update_width(10_000), renderable).maximum
    console = out_console if width <= out_console.width else Console(width=width, highlight=False)
    console.print(renderable)


def _say(line: str) -> None:
    """A one-line note on stderr."""
    err_console.print(Text(one_line(line)), highlight=False, soft_wrap=True)


def _fail(exc: OmniservoError | str, kept: str = "") -> None:
    """Print ``error: …`` (one line, what was kept appended; a scenario with several problems:
    one line each) and exit 2."""
    lines = exc.lines() if isinstance(exc, ScenarioError) else [str(exc)]
    if kept:
        lines[-1] = f"{lines[-1]}; {kept}"
    for message in lines:
        line = Text("error:", style="bold red") + Text(" " + one_line(message, MESSAGE_LIMIT - 7))
        err_console.print(line, highlight=False, soft_wrap=True)
    raise typer.Exit(2)


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGINT, raised like Ctrl-C so that outputs being written are finished or kept."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signum}")
        self.signum = signum


_received: list[int] = []  # the signal received, kept in case its exception was swallowed


def _check_signal() -> None:
    """Raise :class:`Terminated` again for a signal whose exception was swallowed (a signal
    handled inside a callback from compiled code ends there)."""
    if _received:
        raise Terminated(_received[0])


def _abandon(folder: RunFolder, exc: BaseException) -> None:
    """A command interrupted by ``exc`` (a signal): keep what it computed apart, release the
    folder, say what was kept and exit (:func:`_interrupted`)."""
    if not folder.committed:
        with contextlib.suppress(OSError):
            folder.keep_partial()
    folder.close()
    _interrupted(exc, folder.kept())


def _interrupted(exc: BaseException, kept: str) -> None:
    """Say which signal ended the command and what was kept; exit 128 + the signal number."""
    signum = getattr(exc, "signum", signal.SIGINT)
    _say(f"interrupted by {signal.Signals(signum).name}: {kept}")
    raise typer.Exit(128 + int(signum))


def _target(out: Path | None, default: str, force: bool) -> Path:
    """The checked output folder: ``out``, or ``runs/<default>``."""
    from omniservo.rundir import check_target

    return check_target(out if out is not None else Path("runs") / default, force)


def _version(value: bool) -> None:
    if value:
        from omniservo import __version__

        out_console.print(Text(f"omniservo {__version__}"), highlight=False)
        raise typer.Exit(0)


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
    ] = False,
) -> None:
    """Visual servoing with any camera that sees viewing rays."""
    from omniservo.warning_lines import one_line_warnings

    one_line_warnings(lambda line: err_console.print(Text(line), highlight=False, soft_wrap=True))


@app.command("list")
def list_cmd() -> None:
    """List the built-in scenarios: name, scheme and description, one line each (never cut)."""
    from omniservo.scenarios.loader import builtin_names, load_scenario

    rows = [("name", "scheme", "description")]
    for name in builtin_names():
        sc = load_scenario(name)
        rows.append((one_line(name), one_line(sc.scheme), one_line(sc.description, 10 * MESSAGE_LIMIT)))
    w0, w1 = (max(len(r[i]) for r in rows) for i in (0, 1))
    sys.stdout.write("".join(f"{a:<{w0}}  {b:<{w1}}  {c}".rstrip() + "\n" for a, b, c in rows))


@app.command()
def show(
    scenario: Annotated[str, typer.Argument(help="Built-in name or path to a TOML file.")],
    set_: SetOption = None,
) -> None:
    """Print a scenario as resolved TOML (overrides applied, defaults filled in)."""
    from omniservo.scenarios.loader import load_scenario, to_toml

    try:
        sc = load_scenario(scenario, set_ or [], notify=_say)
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
    force: ForceOption = False,
    fmt: Annotated[
        str, typer.Option("--format", help="Format of the figures: png, pdf or svg (vector, for papers).")
    ] = "png",
    rerun: Annotated[
        Path | None,
        typer.Option("--rerun", help="Also record the run for the Rerun viewer in this .rrd file."),
    ] = None,
) -> None:
    """Simulate a scenario and write trajectory.csv, result.json and the figures."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from omniservo.outpaths import check_output_file
    from omniservo.outputs import write_run
    from omniservo.rundir import FIGURE_FORMATS, RECORDING, RUN_OUTPUTS, RunFolder, safe_folder_name
    from omniservo.runner import simulate
    from omniservo.scenarios.build import build_camera, target_points
    from omniservo.scenarios.loader import load_scenario
    from omniservo.sim.simulator import SimResult

    try:
        if fmt not in FIGURE_FORMATS:
            raise OmniservoError(
                f"--format: expected one of {', '.join(FIGURE_FORMATS)}, got {one_line(fmt, 40)!r}"
            )
        if rerun is not None and (rerun.suffix != ".rrd" or rerun.is_dir()):
            raise OmniservoError(f"--rerun: expected a path to a .rrd file, got {one_line(rerun, 80)}")
        sc = load_scenario(scenario, set_ or [], notify=_say)
        out_dir = _target(out, safe_folder_name(sc.name), force)
        # a recording in the run's own folder is staged and committed with the run (None here)
        recording = rerun and check_output_file(rerun, "--rerun", ".rrd", out_dir, RECORDING, force)
        folder = _writing(RunFolder(out_dir, RUN_OUTPUTS, "result.json", notify=_say))
    except OmniservoError as exc:
        _fail(exc)
    stage = folder.staging
    result: SimResult | None = None

    def keep_partial() -> str:
        """Keep what was computed (``result.json`` marked incomplete) in ``partial/``."""
        with contextlib.suppress(OSError):
            if result is not None:
                write_run(stage, sc, result, complete=False)
        with contextlib.suppress(OSError):
            folder.keep_partial()
        return folder.kept()

    try:
        with Progress(
            TextColumn("{task.description}", style="bold", markup=False),
            BarColumn(),
            TextColumn("iteration {task.completed}"),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
            disable=quiet,
        ) as bar:
            task = bar.add_task(one_line(sc.name, 60), total=sc.simulation.iterations)
            video = None
            im = sc.imaging
            if im is not None and im.enabled and (im.video or im.raw_video):
                from omniservo.cameras.unified import UnifiedCamera
                from omniservo.imaging.video import RunVideo

                # The scenario schema rejects [imaging] enabled unless the camera is a single
                # central one, which build_camera returns as a UnifiedCamera.
                camera = cast(UnifiedCamera, build_camera(sc.camera))
                video = RunVideo(stage, camera, im.fps, im.raw_video, annotated=im.video)
            try:

                def progress(k: int, _n: int) -> None:
                    _check_signal()
                    bar.update(task, completed=k)

                result = simulate(sc, progress=progress, frame_sink=video)
            finally:
                if video is not None:
                    video.close()  # kept even when the run fails
        from omniservo.settle import judge

        verdict = judge(sc, result.outcomes)  # before the figures: their titles give the outcome
        if not no_plots:
            from omniservo.plots import write_figures

            families = sc.scheme == "plucker" and (sc.plucker is None or sc.plucker.components == "both")
            sensor, points = build_camera(sc.camera), target_points(sc.target)
            write_figures(stage, sensor, points, result, families, fmt, verdict.outcome(0))
        if rerun is not None and recording is None:
            from omniservo.viewer import record_run

            record_run(stage / RECORDING, build_camera(sc.camera), target_points(sc.target), result, sc.name)
        write_run(stage, sc, result, verdict=verdict)  # result.json last: the run is complete
        _check_signal()
        folder.commit()
    except OmniservoError as exc:
        staged = folder.staging.is_dir() and any(folder.staging.iterdir())  # e.g. a failed reference
        if result is None and not isinstance(exc, OSError) and not staged:
            folder.close()  # bad input found while setting up the run: nothing to keep
            _fail(exc)
        kept = keep_partial()
        folder.close()
        _fail(exc, kept)
    except KeyboardInterrupt as exc:
        kept = folder.kept() if folder.committed else keep_partial()
        folder.close()
        _interrupted(exc, kept)
    except BaseException:
        kept = keep_partial()
        folder.close()
        _say(f"internal error: {kept}")
        raise
    folder.close()
    assert result is not None  # the commit above follows the simulation
    if recording is not None:  # after the commit: a recording that fails keeps the run complete
        from omniservo.viewer import record_run

        try:
            record_run(recording, build_camera(sc.camera), target_points(sc.target), result, sc.name)
        except OmniservoError as exc:
            _fail(exc, folder.kept())
    if not quiet:
        table = Table(title=_plain(f"{sc.name} ({sc.scheme})"), show_header=False, box=None)
        n_run = int(result.iterations[0])
        table.add_row("outcome", _plain(verdict.outcome(0)))
        table.add_row("stop reason", _plain(result.stop_reason[0]))
        # iterations are numbered from 0, as in the message ("converged at iteration k")
        table.add_row("iterations", _plain(f"{n_run} (k = 0 … {n_run - 1})" if n_run else "0"))
        table.add_row("final translation error", f"{result.final_translation_error_m[0]:.3e} m")
        table.add_row("final rotation error", f"{result.final_rotation_error_deg[0]:.3e} deg")
        note = verdict.note(0)
        table.add_row("message", _plain(result.messages[0] + (f"; {note}" if note else "")))
        table.add_row("outputs", _plain(out_dir))
        out_console.print(table)
    raise typer.Exit(0 if verdict.ok[0] else 3)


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
    force: ForceOption = False,
    fmt: Annotated[
        str, typer.Option("--format", help="Format of the figure: png, pdf or svg (vector, for papers).")
    ] = "png",
    label: Annotated[
        list[str] | None,
        typer.Option("--label", help="A run's label, one per run in order (repeatable)."),
    ] = None,
) -> None:
    """Run scenarios (or variants of them), overlay their pose errors, ‖e‖ and velocities;
    write a table."""
    from omniservo.compare import run_all, write
    from omniservo.rundir import COMPARE_OUTPUTS, FIGURE_FORMATS, RunFolder

    try:
        if fmt not in FIGURE_FORMATS:
            raise OmniservoError(
                f"--format: expected one of {', '.join(FIGURE_FORMATS)}, got {one_line(fmt, 40)!r}"
            )
        folder = RunFolder(_target(out, "compare", force), COMPARE_OUTPUTS, "compare.csv", notify=_say)
        _writing(folder)
    except OmniservoError as exc:
        _fail(exc)
    try:
        runs = run_all(scenarios, set_ or [], variant or [], notify=_say, labels=label)
        rows, _ = write(folder.staging, runs, fmt)
        _check_signal()
        folder.commit()
    except OmniservoError as exc:
        with contextlib.suppress(OSError):
            folder.keep_partial()
        folder.close()
        _fail(exc, folder.kept() if isinstance(exc, OSError) else "")
    except KeyboardInterrupt as exc:
        _abandon(folder, exc)
    finally:
        folder.close()
    heads = {
        "label": "run",
        "stop_reason": "stop",
        "k_converged": "k 1%",
        "v0_norm": "|v0| m/s",
        "w0_norm": "|w0| rad/s",
        "v_noise": "v std (final)",
        "w_noise": "w std (final)",
        "final_translation_error_m": "t err m",
        "final_rotation_error_deg": "r err deg",
        "path_length_m": "path m",
        "path_ratio": "path ratio",
    }
    from omniservo.compare import NOISE_WINDOW

    table = Table(*heads.values(), title="comparison", box=None)
    for row in rows:
        table.add_row(*(f"{row[c]:.3g}" if isinstance(row[c], float) else _plain(row[c]) for c in heads))
    _print_wide(table)
    out_console.print(
        _plain(f"v std, w std: over the last {NOISE_WINDOW} iterations (the last half of a shorter run)")
    )
    out_console.print(
        _plain("path ratio: the path's length over the straight start-to-goal distance (nan: none)")
    )
    out_console.print(_plain(f"wrote {out / 'compare.csv'} and {out / f'compare.{fmt}'}"))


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
    force: ForceOption = False,
) -> None:
    """Measure the target in every frame of a recorded video and write the twist the scheme
    would command (twists.csv, one row per frame) and an annotated video (track.mp4, one frame
    per row). The interaction matrices use the desired pose's ranges, as a real robot would.
    Exit 0 when at least one frame was measured, 3 when none was, 2 on bad input."""
    from omniservo.imaging.replay import open_frames, read_reference, replay
    from omniservo.rundir import TRACK_OUTPUTS, RunFolder, safe_folder_name
    from omniservo.scenarios.loader import load_scenario
    from omniservo.servo import Servo

    try:
        sc = load_scenario(scenario, set_ or [], notify=_say)
        frames = open_frames(video)  # a bad path fails here, before any output or setup
        ref_image = read_reference(reference) if reference is not None else None
        try:
            servo = Servo(sc, reference_image=ref_image)
        except OmniservoError as exc:
            raise OmniservoError(f"{reference}: {exc}" if reference is not None else str(exc)) from None
        if servo.tracker is None:
            raise OmniservoError(
                f"{sc.name}: track needs a [target] pattern to detect and the camera's width and height"
            )
        out_dir = _target(out, f"track-{safe_folder_name(sc.name)}", force)
        folder = _writing(RunFolder(out_dir, TRACK_OUTPUTS, "twists.csv", notify=_say))
    except OmniservoError as exc:
        _fail(exc)

    def report(line: str) -> None:
        _say(line)

    fps = sc.imaging.fps if sc.imaging else 25.0
    try:
        summary = replay(servo, frames, folder.staging, fps, report=None if quiet else report)
        _check_signal()
        written = folder.commit()
    except OmniservoError as exc:
        with contextlib.suppress(OSError):
            folder.keep_partial()
        folder.close()
        _fail(exc, folder.kept())
    except KeyboardInterrupt as exc:
        _abandon(folder, exc)
    finally:
        folder.close()
    if not quiet:
        states = ", ".join(f"{k}: {v}" for k, v in summary.states.items())
        names = ", ".join(str(p) for p in written)
        out_console.print(_plain(f"{summary.frames} frames ({states}); wrote {names}"))
    raise typer.Exit(0 if summary.measured else 3)


_opened: list[RunFolder] = []  # the output folders this process has opened


def _writing(folder: RunFolder) -> RunFolder:
    """Open ``folder`` and remember it: from then on a signal is handled by the command."""
    folder.open()
    _opened.append(folder)
    return folder


def _terminate(signum: int, _frame: object) -> None:
    """SIGTERM (and SIGINT) end the command: outputs being written are finished or kept. Before
    any output folder is open nothing has been touched, and once every one is committed the
    outputs are complete: in both cases say so and exit at once (a fast run spends much of its
    life in those two phases, and a signal there must not surface as an exception in the
    interpreter's shutdown, without a word)."""
    _received.append(signum)
    name = signal.Signals(signum).name
    if not _opened or all(f.committed for f in _opened):
        kept = NOTHING_WRITTEN if not _opened else "; ".join(f.kept() for f in _opened)
        sys.stderr.write(f"interrupted by {name}: {kept}\n")
        sys.stderr.flush()
        os._exit(128 + signum)
    raise Terminated(signum)


def main() -> None:
    """Entry point of the ``omniservo`` script."""
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _terminate)
    app()


@app.command("sweep")
def sweep_cmd(
    scenario: Annotated[str, typer.Argument(help="Built-in name or TOML file with a [sweep] table.")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="The sweep folder (resumed when it holds this sweep).")
    ],
    trials: Annotated[int | None, typer.Option("--trials", "-n", help="Number of initial poses.")] = None,
    variant: Annotated[
        list[str] | None,
        typer.Option(
            "--variant",
            "-V",
            help="A variant: NAME=table.key=value[,…] (NAME: letters, digits, _ or -, no dot) or a bare "
            "table.key=value[,…] (repeatable; same poses for all).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Address of a running Dask scheduler, tcp://host:8786.")
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", "-w", help="Local worker processes (default 1; 0: no Dask).")
    ] = None,
    chunk: Annotated[
        int | None, typer.Option("--chunk", help="Trials per task (default: the table's).")
    ] = None,
    set_: SetOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or table.")] = False,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Discard the results of another sweep in the folder, or write into a non-empty one.",
        ),
    ] = False,
) -> None:
    """Run a scenario's [sweep]: every variant from the same initial poses, in chunks on Dask,
    into DIR/results (Parquet, one file per chunk) and DIR/sweep.json; rerun to resume."""
    from omniservo.atomic import OutputError
    from omniservo.sweeps.driver import SchedulerError, execute
    from omniservo.sweeps.plan import make_plan
    from omniservo.sweeps.progress import SweepBar
    from omniservo.sweeps.state import StateError

    try:
        if scheduler is not None and workers is not None:
            raise OmniservoError(
                "give either --scheduler (an existing cluster) or --workers (a local one), not both"
            )
        if workers is not None and workers < 0:
            raise OmniservoError(f"--workers: expected a non-negative integer, got {workers}")
        plan = make_plan(scenario, set_ or [], variant or [], trials, chunk)
    except OmniservoError as exc:
        _fail(exc)
    previous = {s: signal.signal(s, _terminate_sweep) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with SweepBar(err_console, one_line(plan.base.name, 40), disable=quiet) as bar:
            run = execute(
                plan,
                out,
                workers=1 if workers is None else workers,
                scheduler=scheduler,
                force=force,
                progress=bar.update,
                notify=_say,
            )
    except (StateError, SchedulerError) as exc:  # refused before anything was written
        _fail(exc)
    except OmniservoError as exc:  # a write that failed may succeed again, not a failed chunk
        _fail(exc, _sweep_kept(out, resumable=isinstance(exc, OutputError)))
    except KeyboardInterrupt as exc:
        _interrupted(exc, _sweep_kept(out) or "nothing was written")
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if not quiet:
        from omniservo.sweeps.report import print_shares, shares

        title = f"{plan.base.name}: {plan.trials} trials × {len(plan.variants)} variants"
        print_shares(out_console, _plain(title), shares(out))
        out_console.print(
            _plain(
                f"computed {len(run.computed)} chunks, reused {len(run.reused)}, "
                f"in {run.seconds:.1f} s; wrote {out}"
            )
        )


def _terminate_sweep(signum: int, _frame: object) -> None:
    """SIGTERM and SIGINT during a sweep: stop; the chunks written so far are complete."""
    raise Terminated(signum)


def _sweep_kept(out: Path, resumable: bool = True) -> str:
    """What an interrupted or failed sweep left in ``out``."""
    from omniservo.sweeps.report import kept

    return kept(out, resumable)


@app.command("atlas")
def atlas_cmd(
    folder: Annotated[Path, typer.Argument(help="A sweep folder (written by omniservo sweep).")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output folder (default DIR/atlas).")
    ] = None,
    partial: Annotated[
        bool, typer.Option("--partial", help="Use the finished chunks of an unfinished sweep.")
    ] = False,
    fmt: Annotated[
        str, typer.Option("--format", help="Format of the figures: png, pdf or svg (vector, for papers).")
    ] = "png",
    label: Annotated[
        list[str] | None,
        typer.Option(
            "--label", help="A variant's name instead of its own, one per variant in order (repeatable)."
        ),
    ] = None,
    force: ForceOption = False,
) -> None:
    """Figures of a sweep (converged share per cell and against rotation, distance and axes;
    failure classes; iterations), summary.csv and a self-contained atlas.html."""
    from omniservo.rundir import ATLAS_OUTPUTS, RunFolder
    from omniservo.sweeps.atlas import load_results, write_atlas
    from omniservo.sweeps.dataset import IncompleteError
    from omniservo.sweeps.report import print_shares

    target = out if out is not None else folder / "atlas"
    try:
        target = _target(target, "atlas", force)
        res, described = load_results(folder, partial)
        written = _writing(RunFolder(target, ATLAS_OUTPUTS, "summary.csv", notify=_say))
    except IncompleteError as exc:
        _fail(exc.cli_message)
    except OmniservoError as exc:
        _fail(exc)
    try:
        rows, paths = write_atlas(written.staging, res, described, one_line(fmt, 40), label)
        _check_signal()
        written.commit()
    except OmniservoError as exc:
        with contextlib.suppress(OSError):
            written.keep_partial()
        written.close()
        _fail(exc, written.kept())
    except KeyboardInterrupt as exc:
        _abandon(written, exc)
    finally:
        written.close()
    print_shares(out_console, _plain(str(described["name"])), rows)
    out_console.print(_plain(f"wrote {', '.join(p.name for p in paths)} in {target}"))
