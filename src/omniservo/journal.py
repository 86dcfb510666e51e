"""The commit journal of a staging folder, read as untrusted input.

:class:`omniservo.rundir.RunFolder` writes a journal into its staging folder before the first
rename of a commit, so that the next run into the folder can finish a commit cut short by
``kill -9``. Anyone who can write into the output folder can plant such a folder, so the next
run believes a journal only when it names, as plain names inside the output folder, files of
the omniservo command that wrote it (identified by its marker): no separators, no ``..``, no
absolute paths. The file itself is read without following a link and must be a small regular
file. Anything else is refused (:class:`~omniservo.atomic.OutputError`, one line) before
anything is touched.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omniservo.atomic import OutputError

JOURNAL_LIMIT = 64 << 10
"""Largest journal read (bytes); the journal of a run is well under 2 kB."""

_KEYS = frozenset(("outputs", "owned", "marker"))


@dataclass(frozen=True)
class Journal:
    """A validated journal: the staged names to move in (``outputs``), the names of the target
    the command owns and replaces (``owned``), and its ``marker`` (moved in last)."""

    outputs: tuple[str, ...]
    owned: tuple[str, ...]
    marker: str


def is_plain_name(name: object) -> bool:
    """Whether ``name`` is one entry of a folder: a non-empty string without a separator or a
    NUL, not ``.`` or ``..``."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and not any(c in name for c in "/\\\0")
        and len(name.encode("utf-8", "surrogateescape")) <= 255
    )


def _names(value: Any, key: str) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise ValueError(f"{key!r} is not a list of names")
    for name in value:
        if not is_plain_name(name):
            raise ValueError(f"{key!r} holds {str(name)[:60]!r}, not a plain file name")
    return tuple(value)


def parse_journal(text: str, commands: Mapping[str, Sequence[str]]) -> Journal:
    """The journal in ``text``; ``commands`` maps each command's marker to its output names.
    Raises :class:`ValueError` saying what is wrong."""
    data = json.loads(text)
    if not isinstance(data, dict) or set(data) != _KEYS:
        raise ValueError("expected an object with outputs, owned and marker")
    outputs, owned = _names(data["outputs"], "outputs"), _names(data["owned"], "owned")
    marker = data["marker"]
    if not is_plain_name(marker) or marker not in commands:
        raise ValueError(f"'marker' is {str(marker)[:60]!r}, not the marker of an omniservo command")
    known = set(commands[marker])
    for name in (*owned, *outputs):
        if name not in known:
            raise ValueError(f"{name[:60]!r} is not an output of the command of {marker}")
    if marker not in owned or not set(outputs) <= set(owned):
        raise ValueError("the outputs are not among the owned names")
    return Journal(outputs, owned, marker)


def read_journal(path: Path, commands: Mapping[str, Sequence[str]]) -> Journal:
    """Read and check the journal at ``path`` (never through a link); :class:`OutputError`
    naming it when it is not a journal omniservo writes."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        why = "a symbolic link" if exc.errno == errno.ELOOP else (exc.strerror or str(exc))
        raise _refused(path, why) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _refused(path, "not a regular file")
        if st.st_size > JOURNAL_LIMIT:
            raise _refused(path, f"{st.st_size} bytes")
        raw = os.read(fd, JOURNAL_LIMIT + 1)
    except OSError as exc:
        if isinstance(exc, OutputError):
            raise
        raise _refused(path, exc.strerror or str(exc)) from None
    finally:
        os.close(fd)
    try:
        return parse_journal(raw.decode("utf-8"), commands)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError too
        raise _refused(path, str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__) from None


def _refused(path: Path, why: str) -> OutputError:
    return OutputError(
        f"{path}: not a commit journal omniservo writes ({why}); nothing was changed, "
        f"remove {path.parent} to write here again"
    )
