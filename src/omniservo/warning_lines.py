"""Warnings on the command line as one line each (``warning: MESSAGE (Category)``) instead of
Python's default two (the source file and line, then the offending statement), so that stderr
holds one line per problem whatever library raised the warning."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, TextIO

LIMIT = 300
"""Longest warning line printed (characters)."""


def warning_line(message: Warning | str, category: type[Warning]) -> str:
    """The one line printed for a warning: its message with whitespace runs (newlines too)
    collapsed, cut to :data:`LIMIT` characters, and its category."""
    text = " ".join(str(message).split())
    line = f"warning: {text} ({category.__name__})"
    return line if len(line) <= LIMIT else line[: LIMIT - 1] + "…"


def one_line_warnings(write: Callable[[str], Any]) -> None:
    """Show every later warning through ``write(line)`` as :func:`warning_line` (Python's
    filters still decide which are shown, and how often)."""

    def show(
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: TextIO | None = None,
        line: str | None = None,
    ) -> None:
        write(warning_line(message, category))

    warnings.showwarning = show
