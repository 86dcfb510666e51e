"""Silencing what compiled libraries print straight to the process's file descriptors 1 and 2
(urdfdom's parse errors, FFmpeg's demuxer notes): Python's ``sys.stderr`` does not see those
writes, so the descriptors themselves are pointed at a temporary file for the duration, and
the text is handed back for the caller to fold into its own one-line message."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator


class Captured:
    """The text written to descriptors 1 and 2 inside :func:`native_output_captured`."""

    text: str = ""

    def lines(self) -> list[str]:
        """The non-empty lines, stripped."""
        return [ln.strip() for ln in self.text.splitlines() if ln.strip()]


@contextlib.contextmanager
def native_output_captured() -> Iterator[Captured]:
    """Redirect descriptors 1 and 2 to a temporary file; yields a :class:`Captured` whose
    ``text`` is set on exit. Python-level output is flushed first so that none is lost."""
    captured = Captured()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with tempfile.TemporaryFile(mode="w+b") as sink:
        saved = [os.dup(1), os.dup(2)]
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield captured
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            captured.text = sink.read().decode("utf-8", errors="replace")
