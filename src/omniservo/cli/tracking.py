"""The ``track`` command: a recorded video, image folder or ROS 2 bag replayed through ``Servo``."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from omniservo.cli._app import (
    CommandsOption,
    ForceOption,
    JointsTopic,
    SetOption,
    TwistEeTopic,
    TwistTopic,
    _abandon,
    _check_signal,
    _fail,
    _plain,
    _say,
    _target,
    _writing,
    app,
    out_console,
)
from omniservo.errors import OmniservoError

if TYPE_CHECKING:
    pass


@app.command()
def track(
    scenario: Annotated[
        str, typer.Option("--scenario", help="Built-in name or TOML file (camera, scheme, target).")
    ],
    video: Annotated[
        Path | None, typer.Argument(help="A video file, or a directory of images (name order); or --bag.")
    ] = None,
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
    bag: Annotated[
        Path | None, typer.Option("--bag", help="A ROS 2 bag (MCAP or .db3 file, or bag folder) to read.")
    ] = None,
    topic: Annotated[
        str | None, typer.Option("--topic", help="The bag's image topic (default: its only one).")
    ] = None,
    commands_out: CommandsOption = None,
    twist_topic: TwistTopic = "/omniservo/twist",
    twist_ee_topic: TwistEeTopic = "/omniservo/twist_ee",
    joints_topic: JointsTopic = "/omniservo/joint_velocity",
) -> None:
    """Measure the target in every frame of a recorded video and write the twist the scheme
    would command (twists.csv, one row per frame) and an annotated video (track.mp4, one frame
    per row). The interaction matrices use the desired pose's ranges, as a real robot would.
    The frames may come from a ROS 2 bag's image topic (--bag, --topic; stamps kept), and the
    commands go to an MCAP file of ROS 2 messages with --commands-out.
    Exit 0 when at least one frame was measured, 3 when none was, 2 on bad input."""
    from omniservo.imaging.bags import track_frames
    from omniservo.imaging.replay import read_reference, replay
    from omniservo.output_names import TRACK_OUTPUTS
    from omniservo.ros_output import CommandTopics, commands_target, replay_commands
    from omniservo.rundir import RunFolder, safe_folder_name
    from omniservo.scenarios.loader import load_scenario
    from omniservo.servo import Servo

    try:
        sc = load_scenario(scenario, set_ or [], notify=_say)
        topics = CommandTopics(twist_topic, twist_ee_topic, joints_topic)
        frames = track_frames(video, bag, topic)  # a bad path fails here, before any output or setup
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
        commands = commands_target(commands_out, out_dir, force)
        folder = _writing(RunFolder(out_dir, TRACK_OUTPUTS, "twists.csv", notify=_say))
    except OmniservoError as exc:
        _fail(exc)

    def report(line: str) -> None:
        _say(line)

    fps = sc.imaging.fps if sc.imaging else 25.0
    try:
        with replay_commands(commands_out, commands, folder.staging, sc, topics) as log:
            summary = replay(servo, frames, folder.staging, fps, None if quiet else report, log)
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
