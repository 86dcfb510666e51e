"""Where the compiled kernels live on disk: one folder per version of the package's sources.

Numba checks a cached kernel against the source file that defines it, and only that file. Many
kernels inline helpers defined elsewhere (``project_one``/``lift_one`` from ``cameras/unified.py``
in the kernels of ``observation.py`` and ``cameras/rig.py``, ``plucker_one``, ``to_frame_one``, …):
after an edit to such a helper, a cache check that looks at the kernel's own file alone would
load the kernel compiled with the old helper. :func:`configure_kernel_cache` closes that gap by
pointing Numba's cache (``numba.config.CACHE_DIR``) at a folder named by a hash of every ``*.py``
file of the package, so any edit anywhere in the package selects a fresh folder and every
kernel is compiled again once.

The folder is ``<root>/omniservo/<hash>``, where ``<root>`` is, in order of preference,

- ``$NUMBA_CACHE_DIR`` when the user sets it,
- ``$XDG_CACHE_HOME`` when it is an absolute path,
- ``~/.cache``,

and, when that cannot be written, ``<temporary directory>/omniservo-<uid>/<hash>``. When no
candidate can be written the setting is left as it was (Numba then uses its own default) and a
warning says so. Folders of other hashes beside the current one are removed, except the
:data:`KEEP` most recently used, so a checkout that changes often does not fill the disk.

The setting is process-wide: it must be in force before the first ``@numba.njit(cache=True)``
decorator of the package runs (Numba picks a kernel's cache folder when the decorator runs), so
the package's ``__init__`` calls :func:`configure_kernel_cache` before it imports any module
that defines a kernel. Other libraries' cached Numba functions decorated later in the same
process are stored in the same folder.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numba

PACKAGE_DIR = Path(__file__).resolve().parent
"""The package's source folder, the one hashed by :func:`source_hash`."""

KEEP = 4
"""How many source-hash folders (the current one included) survive a prune."""

HASH_DIGITS = 16
_HASH_NAME = re.compile(rf"[0-9a-f]{{{HASH_DIGITS}}}")

_configured: Path | None = None

# Numba fills its configuration module at run time from the environment: the settings exist, but
# a type checker cannot see them.
_numba_config: Any = numba.config


def source_hash(package_dir: Path = PACKAGE_DIR) -> str:
    """Hash of every ``*.py`` file under ``package_dir``: their relative paths and contents.

    Returns ``HASH_DIGITS`` lowercase hex digits. ``__pycache__`` folders are skipped; the walk
    is sorted, so the hash does not depend on the file system's listing order.
    """
    digest = hashlib.sha256()
    for folder, subfolders, files in os.walk(package_dir):
        subfolders[:] = sorted(name for name in subfolders if name != "__pycache__")
        for name in sorted(files):
            if not name.endswith(".py"):
                continue
            path = os.path.join(folder, name)
            relative = os.path.relpath(path, package_dir).replace(os.sep, "/")
            with open(path, "rb") as source:
                content = source.read()
            digest.update(relative.encode())
            digest.update(b"\0")
            digest.update(len(content).to_bytes(8, "little"))
            digest.update(content)
    return digest.hexdigest()[:HASH_DIGITS]


def cache_roots(environ: Mapping[str, str] = os.environ) -> list[Path]:
    """The folders that hold one subfolder per source hash, most preferred first."""
    if environ.get("NUMBA_CACHE_DIR"):
        preferred = Path(environ["NUMBA_CACHE_DIR"]).expanduser() / "omniservo"
    elif environ.get("XDG_CACHE_HOME") and os.path.isabs(environ["XDG_CACHE_HOME"]):
        preferred = Path(environ["XDG_CACHE_HOME"]) / "omniservo"
    else:
        preferred = Path.home() / ".cache" / "omniservo"
    owner = os.getuid() if hasattr(os, "getuid") else "user"
    return [preferred, Path(tempfile.gettempdir()) / f"omniservo-{owner}"]


def _writable(folder: Path) -> bool:
    """Whether ``folder`` exists (created if needed) and a file can be written in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def prune(root: Path, current: str, keep: int = KEEP) -> list[Path]:
    """Remove the source-hash folders of ``root`` but ``current`` and the ``keep - 1`` most recent.

    Only subfolders named like a source hash are considered; anything else in ``root`` stays.
    Recency is the folder's modification time, which :func:`kernel_cache_folder` refreshes
    whenever it picks the folder. Returns the folders removed. Errors (a folder another process
    removes at the same time, a read-only file) are ignored: a prune is housekeeping only.
    """
    try:
        entries = [entry for entry in os.scandir(root) if _HASH_NAME.fullmatch(entry.name)]
        others = [
            (entry.stat().st_mtime, Path(entry.path))
            for entry in entries
            if entry.name != current and entry.is_dir(follow_symlinks=False)
        ]
    except OSError:
        return []
    others.sort(reverse=True)
    removed = [path for _, path in others[max(keep - 1, 0) :]]
    for path in removed:
        shutil.rmtree(path, ignore_errors=True)
    return removed


def kernel_cache_folder(environ: Mapping[str, str] = os.environ, sources: Path = PACKAGE_DIR) -> Path | None:
    """The folder for the kernels compiled from ``sources``, or ``None`` if none can be written.

    Tries each of :func:`cache_roots` in turn; the folder found is created, marked as just used
    (its modification time) and the older folders beside it are pruned (:func:`prune`).
    """
    current = source_hash(sources)
    for root in cache_roots(environ):
        folder = root / current
        if not _writable(folder):
            continue
        with contextlib.suppress(OSError):
            os.utime(folder)
        prune(root, current)
        return folder
    return None


def configure_kernel_cache() -> Path | None:
    """Point Numba's on-disk cache at the folder of the current sources; returns that folder.

    The folder is chosen (and the sources hashed) on the first call only; later calls set the
    same folder again. Returns ``None``, with a warning, when no folder can be written.
    """
    global _configured
    if _configured is None:
        _configured = kernel_cache_folder()
        if _configured is None:
            warnings.warn(
                "omniservo: no writable folder for the compiled-kernel cache; Numba's default "
                "cache location is used, which does not notice edits to helpers inlined from "
                "other modules",
                stacklevel=2,
            )
            return None
    _numba_config.CACHE_DIR = str(_configured)
    return _configured
