"""Hints for mistyped names in scenario input: a built-in scenario's name, and a ``model`` (or
other union tag) that names no table, with the spelling or the table meant."""

from __future__ import annotations

import difflib
from collections.abc import Sequence

from omniservo.scenarios.limits import quote

MODEL_ALIASES: dict[str, str] = {
    "fisheye": "use model = 'unified' with ξ > 1 (or the fisheye constructor, UnifiedCamera.fisheye)",
    "pinhole": "use model = 'perspective'",
    "catadioptric": "use model = 'mirror' (from the mirror's p, d and f) or 'unified' (ξ given directly)",
    "omnidirectional": "use model = 'mirror' (from the mirror's p, d and f) or 'unified' (ξ given directly)",
}
"""What a camera ``model`` named after a kind of camera rather than a table should be."""


def did_you_mean(text: str, names: Sequence[str]) -> str:
    """``"did you mean 'x'? "`` for the one of ``names`` closest to ``text``, or ``""``."""
    close = difflib.get_close_matches(text, list(names), n=1, cutoff=0.75)
    return f"did you mean {close[0]!r}? " if close else ""


def unknown_tag(key: str, tag: object, expected: Sequence[str]) -> str:
    """The description of a table whose ``key`` (``model``) is ``tag``, none of ``expected``."""
    alias = MODEL_ALIASES.get(tag.strip().lower()) if key == "model" and isinstance(tag, str) else None
    if alias is not None and "unified" in expected:
        return f"no {key} {quote(tag)}: {alias}"
    hint = did_you_mean(tag, expected) if isinstance(tag, str) else ""
    return f"{hint}expected {key} = {' | '.join(repr(e) for e in expected)} (got {quote(tag)})"
