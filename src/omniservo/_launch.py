"""The first moments of the ``omniservo`` command, before it has set its own signal handlers.

The command sets them in :func:`omniservo.cli.main`, which only runs once the package and its
dependencies (NumPy, Numba, the kernels' modules, Typer, Rich) are imported: seconds on a
loaded machine. A SIGTERM or SIGINT in that window would end the process without a word
(SIGTERM: status −15). :func:`guard`, called first by the package's ``__init__``, sets at once
in that case a handler that says what the command's own handler says before any output folder
is open — nothing was written — and exits with 128 + the signal number. It does so only when
this process is the command (the ``omniservo`` script or ``python -m omniservo``): importing the
package as a library leaves the signal handlers alone.

Only the standard library's ``os``, ``signal`` and ``sys`` are imported here.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Sequence

NOTHING_WRITTEN = "nothing was written; any earlier outputs are unchanged"
"""What an interrupted command that has not opened an output folder says it kept."""
COMMAND = "omniservo"
_OPTIONS_WITH_VALUE = ("-X", "-W")  # interpreter options whose value is the next argument


def launched_as_command(argv: Sequence[str]) -> bool:
    """Whether the interpreter's own command line ``argv`` (``sys.orig_argv``) runs the
    ``omniservo`` script or ``-m omniservo``; a ``-c`` program or any other script is not."""
    args = iter(argv[1:])
    for arg in args:
        if arg == "-m":
            return next(args, "") == COMMAND
        if arg.startswith("-c"):
            return False
        if arg in _OPTIONS_WITH_VALUE:
            next(args, None)
        elif not arg.startswith("-"):
            return os.path.basename(arg) in (COMMAND, f"{COMMAND}.exe", f"{COMMAND}-script.py")
    return False


def _before_main(signum: int, _frame: object) -> None:
    sys.stderr.write(f"interrupted by {signal.Signals(signum).name}: {NOTHING_WRITTEN}\n")
    sys.stderr.flush()
    os._exit(128 + signum)


def guard() -> None:
    """In the ``omniservo`` command, handle SIGTERM and SIGINT until the command sets its own
    handlers; elsewhere do nothing."""
    if launched_as_command(getattr(sys, "orig_argv", ())):
        try:
            for s in (signal.SIGTERM, signal.SIGINT):
                signal.signal(s, _before_main)
        except ValueError:  # not the main thread: the command imports the package from it
            pass
