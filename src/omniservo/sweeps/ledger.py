"""The ledger of a sweep, ``DIR/chunks.jsonl``: one JSON line per finished chunk (its number,
size in bytes and SHA-256), after a header line naming the sweep's fingerprint.

A finished chunk costs one appended line, whatever the number of chunks done (the state file
is not rewritten). The line is not synced to disk: the chunk file is (before its rename), and
a line lost in a power cut only costs its chunk's recomputation. A chunk file is this sweep's
finished chunk only when its bytes match its line here; anything else in ``results/`` (a
file cut short, a corrupted page, a copy of another chunk, another sweep's file) is damaged
and recomputed on resume.

A crash mid-append leaves at most one incomplete last line: ignored, so the chunk it
described is computed again. :func:`rewrite` compacts the ledger at the start of every run.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import NamedTuple

from omniservo.atomic import OutputError, atomic_write_text, output_mode

LEDGER = "chunks.jsonl"
FORMAT = "omniservo-sweep-chunks/1"
_LINE = re.compile(
    r'^\{"chunk": (0|[1-9]\d{0,17}), "size": (0|[1-9]\d{0,17}), "sha256": "([0-9a-f]{64})"\}$', re.MULTILINE
)


class Record(NamedTuple):
    """A finished chunk as written: its number, its size (bytes) and the SHA-256 of its file."""

    chunk: int
    size: int
    sha256: str

    def line(self) -> str:
        return f'{{"chunk": {self.chunk}, "size": {self.size}, "sha256": "{self.sha256}"}}\n'


def ledger_path(out: Path) -> Path:
    return Path(out) / LEDGER


def _header(fingerprint: str) -> str:
    return json.dumps({"format": FORMAT, "fingerprint": fingerprint}) + "\n"


def read_ledger(out: Path, fingerprint: str, chunks: int) -> tuple[dict[int, Record], str]:
    """The last record of each chunk in ``out``'s ledger, and why the ledger was not usable
    (empty when it was, or when there is none yet: a sweep that finished no chunk). Lines that
    are no record of this sweep are skipped; a ledger of another fingerprint yields nothing."""
    path = ledger_path(out)
    try:
        text = path.read_bytes().decode("utf-8", "replace")
    except FileNotFoundError:
        return {}, ""
    except OSError as exc:
        return {}, f"{path}: cannot be read ({exc.strerror or exc})"
    text = text[: text.rfind("\n") + 1]  # after the last newline: a line cut short by a crash
    head, _, body = text.partition("\n")
    if not head:
        return {}, ""
    try:
        header = json.loads(head)
    except ValueError:
        header = None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        return {}, f"{path}: not a sweep ledger (line 1)"
    if header.get("fingerprint") != fingerprint:
        return {}, f"{path}: records another sweep (its fingerprint differs from sweep.json's)"
    records: dict[int, Record] = {}
    for m in _LINE.finditer(body):  # lines written otherwise than by Record.line are skipped
        c = int(m.group(1))
        if c < chunks:
            records[c] = Record(c, int(m.group(2)), m.group(3))
    return records, ""


def rewrite(out: Path, fingerprint: str, records: dict[int, Record]) -> None:
    """Replace the ledger (atomically) by the header and ``records``, in chunk order."""
    text = _header(fingerprint) + "".join(records[c].line() for c in sorted(records))
    atomic_write_text(ledger_path(out), text)


class Appender:
    """The ledger open for appending (after :func:`rewrite`): :meth:`add` writes one line."""

    def __init__(self, out: Path) -> None:
        self.path = ledger_path(out)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, output_mode())
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def add(self, record: Record) -> None:
        try:
            os.write(self._fd, record.line().encode("ascii"))
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def close(self) -> None:
        os.close(self._fd)
