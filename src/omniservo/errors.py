"""Exceptions that carry a message meant for the user, one line each."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class OmniservoError(Exception):
    """Base class: the message is complete and printable as is."""


class ScenarioError(OmniservoError, ValueError):
    """A scenario file or override is unreadable or invalid (CLI exit code 2).

    ``problems`` holds every problem found, one line each (a file with three bad keys gives
    three); the message is one line, the first problem and how many more there are, and
    :meth:`lines` gives what the command line prints: one line per problem, the first
    :data:`MAX_PROBLEMS_SHOWN` of them and then one saying how many more. ``label`` names the
    file (and overrides) the problems are in. A single problem is the message itself.
    """

    def __init__(self, message: str, problems: Sequence[str] = (), label: str = "") -> None:
        super().__init__(message)
        self.problems: tuple[str, ...] = tuple(problems) or (message,)
        self.label = label

    def lines(self) -> list[str]:
        """The problems as the command line prints them, one line each (capped)."""
        if len(self.problems) == 1:
            return [str(self)]
        shown = list(self.problems[:MAX_PROBLEMS_SHOWN])
        rest = len(self.problems) - len(shown)
        if rest:
            shown.append(f"{self.label or 'scenario'}: … and {rest} more problem{'s' if rest > 1 else ''}")
        return shown

    def __reduce__(self) -> tuple[Any, ...]:  # keep the problems across processes (sweep workers)
        return (type(self), (str(self), self.problems, self.label))


MAX_PROBLEMS_SHOWN = 10
"""Problems :meth:`ScenarioError.lines` lists, one line each, before ``… and N more``."""


def problems_message(problems: Sequence[str]) -> str:
    """The one-line message of a :class:`ScenarioError` holding ``problems``: the first, and how
    many more there are (all of them are on the exception, one line each)."""
    rest = len(problems) - 1
    return problems[0] + (f" (and {rest} more problem{'s' if rest > 1 else ''})" if rest else "")


class SetupError(OmniservoError, ValueError):
    """A run cannot start: e.g. the target is not visible from the desired pose."""
