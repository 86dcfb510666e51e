"""The ``omniservo`` command line.

Exit codes: 0 the run converged, 3 it ran but did not converge, 2 bad input (the message
names the file and the key), 1 an unexpected internal error, 130 and 143 interrupted by
SIGINT (Ctrl-C) and SIGTERM. ``run``, ``track`` and ``compare`` write through a
:class:`omniservo.rundir.RunFolder`: a failed or interrupted command never destroys the
previous complete outputs of its folder. Every user string printed (names, paths, values,
messages) is printed as plain text, on one line and capped in length.

Each command's options, what it prints and its exit code are in the module of its group; the
work itself is done by the modules they call. Importing this package registers the commands,
in the order ``omniservo --help`` lists them.
"""

from __future__ import annotations

from omniservo.cli._app import MESSAGE_LIMIT, app, main, one_line

# The commands register in the order omniservo --help lists them.
# isort: off
from omniservo.cli import scenarios
from omniservo.cli import calibration
from omniservo.cli import tracking
from omniservo.cli import sweeps
# isort: on

__all__ = ["MESSAGE_LIMIT", "app", "calibration", "main", "one_line", "scenarios", "sweeps", "tracking"]
