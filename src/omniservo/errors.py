"""Exceptions that carry a message meant for the user, one line each."""


class OmniservoError(Exception):
    """Base class: the message is complete and printable as is."""


class ScenarioError(OmniservoError, ValueError):
    """A scenario file or override is unreadable or invalid (CLI exit code 2)."""


class SetupError(OmniservoError, ValueError):
    """A run cannot start: e.g. the target is not visible from the desired pose."""
