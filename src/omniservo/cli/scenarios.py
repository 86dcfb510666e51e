"""The commands on scenarios: ``list``, ``show``, ``run`` and ``compare``."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer
from rich.table import Table

from omniservo.cli._app import (
    MESSAGE_LIMIT,
    CommandsOption,
    ForceOption,
    JointsTopic,
    SetOption,
    TwistEeTopic,
    TwistTopic,
    _abandon,
    _check_signal,
    _fail,
    _interrupted,
    _plain,
    _print_wide,
    _say,
    _target,
    _writing,
    app,
    err_console,
    one_line,
    out_console,
)
from omniservo.errors import OmniservoError

if TYPE_CHECKING:
    pass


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
    commands_out: CommandsOption = None,
    twist_topic: TwistTopic = "/omniservo/twist",
    twist_ee_topic: TwistEeTopic = "/omniservo/twist_ee",
    joints_topic: JointsTopic = "/omniservo/joint_velocity",
) -> None:
    """Simulate a scenario and write trajectory.csv, result.json and the figures."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from omniservo.outpaths import check_output_file
    from omniservo.output_names import FIGURE_FORMATS, RECORDING, RUN_OUTPUTS
    from omniservo.outputs import write_run
    from omniservo.ros_output import CommandTopics, commands_target, write_run_commands
    from omniservo.rundir import RunFolder, safe_folder_name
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
        topics = CommandTopics(twist_topic, twist_ee_topic, joints_topic)
        commands = commands_target(commands_out, out_dir, force)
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
        write_run_commands(commands_out, commands, stage, sc, result, topics)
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
    from omniservo.output_names import COMPARE_OUTPUTS, FIGURE_FORMATS
    from omniservo.rundir import RunFolder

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
        "min_edge_margin_px": "edge px",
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
        _plain(
            "path ratio: the path's length over the straight start-to-goal distance (nan: none); "
            "edge px: the closest a feature came to the image border or the mirror rim"
        )
    )
    out_console.print(_plain(f"wrote {out / 'compare.csv'} and {out / f'compare.{fmt}'}"))
