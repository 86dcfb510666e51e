"""Exceptions that carry a message meant for the user, one line each."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class OmniservoError(Exception):
    """Base class: the message is complete and printable as is."""


class ScenarioError(OmniservoError, ValueError):
    """A scenario file or override is unreadable or invalid (CLI exit code 2).

    ``problems`` holds every problem found, one line each (a file with three bad keys gives
    three); the message is those lines, the first :data:`MAX_PROBLEMS_SHOWN` of them and then
    one saying how many more there are. A single problem is the message itself.
    """

    def __init__(self, message: str, problems: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.problems: tuple[str, ...] = tuple(problems) or (message,)

    def __reduce__(self) -> tuple[Any, ...]:  # keep the problems across processes (sweep workers)
        return (type(self), (str(self), self.problems))


MAX_PROBLEMS_SHOWN = 10
"""Problems a :class:`ScenarioError`'s message lists, one line each, before ``… and N more``."""


def problems_message(problems: Sequence[str], label: str) -> str:
    """The message of a :class:`ScenarioError` holding ``problems`` (one line each) of the file
    ``label``: the first :data:`MAX_PROBLEMS_SHOWN`, then ``LABEL: … and N more problems``."""
    shown = list(problems[:MAX_PROBLEMS_SHOWN])
    rest = len(problems) - len(shown)
    if rest:
        shown.append(f"{label}: … and {rest} more problem{'s' if rest > 1 else ''}")
    return "\n".join(shown)


class SetupError(OmniservoError, ValueError):
    """A run cannot start: e.g. the target is not visible from the desired pose."""
