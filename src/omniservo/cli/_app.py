"""What every command shares: the ``typer`` application, the consoles, one-line messages,
the exit on a bad input or a signal, the options several commands take, and :func:`main`.

The commands register themselves on :data:`app` in the modules next to this one
(:mod:`omniservo.cli.scenarios`, :mod:`~omniservo.cli.calibration`,
:mod:`~omniservo.cli.tracking`, :mod:`~omniservo.cli.sweeps`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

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
CommandsOption = Annotated[
    Path | None,
    typer.Option(
        "--commands-out",
        help="Also write the commands as ROS 2 messages (TwistStamped, JointState) in this MCAP file.",
    ),
]
TwistTopic = Annotated[str, typer.Option("--twist-topic", help="Topic of the camera twist.")]
TwistEeTopic = Annotated[str, typer.Option("--twist-ee-topic", help="Topic of the end-effector twist.")]
JointsTopic = Annotated[str, typer.Option("--joints-topic", help="Topic of the joint state (velocities).")]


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


def _unraisable(hook: Callable[[Any], object]) -> Callable[[Any], object]:
    """``sys.unraisablehook`` that drops a :class:`Terminated` raised where Python cannot pass it
    on (a weak-reference or finaliser callback run by the garbage collector): the signal is
    already in ``_received`` and acted on at the command's next check, so the interpreter's
    "Exception ignored in …" traceback would only be noise on stderr. Anything else goes to
    ``hook``."""

    def drop_terminated(unraisable: Any) -> object:
        if isinstance(unraisable.exc_value, Terminated):
            return None
        return hook(unraisable)

    return drop_terminated


def main() -> None:
    """Entry point of the ``omniservo`` script."""
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _terminate)
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    app()
