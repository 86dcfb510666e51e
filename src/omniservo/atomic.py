"""Writing files atomically: a temporary file in the destination folder, renamed into place.

A reader never sees half a file, and an interrupted write leaves the previous complete file
(or none) under the final name. This module sits below everything that writes an output (run
outputs, videos, calibration tables), so it imports nothing from the package but its errors.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omniservo.errors import OmniservoError


class OutputError(OmniservoError, OSError):
    """An output cannot be written (the message names the path)."""


def output_mode() -> int:
    """The permission bits of a new output file: ``0666`` less the umask (``mkstemp`` would
    make it private)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def temporary_beside(path: Path, suffix: str = "") -> Path:
    """A new empty temporary file next to ``path`` (same folder, so a rename is atomic), with
    the permissions of an output; raises :class:`OutputError` naming the folder."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write here ({exc.strerror or exc})") from None
    os.fchmod(fd, output_mode())
    os.close(fd)
    return Path(tmp)


def atomic_write(path: Path, write: Callable[[io.BufferedWriter], Any]) -> None:
    """Create ``path`` by calling ``write(file)`` on a temporary file, then renaming it.
    Raises :class:`OutputError` naming the path when it cannot be written."""
    tmp = temporary_beside(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))
