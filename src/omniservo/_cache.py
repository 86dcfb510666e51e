"""Where the compiled kernels live on disk: one folder per kernel and version of its sources.

Numba checks a cached kernel against the source file that defines it, and only that file. Many
kernels inline helpers defined elsewhere (``project_one``/``lift_one`` from
``cameras/unified.py`` in the kernels of ``observation.py`` and ``cameras/rig.py``,
``plucker_one``, ``to_frame_one``, …): after an edit to such a helper, a cache check that looks
at the kernel's own file alone would load the kernel compiled with the old helper. This module
closes that gap with a cache locator of its own (:class:`PackageKernelLocator`, consulted by
Numba before its own locators): a kernel of the package is stored in
``<root>/<module>/<kernel>/<hash>``, where ``<module>`` is its module's dotted name inside the
package (``cameras.rig``), ``<kernel>`` its qualified name and ``<hash>`` the hash of every
source file the kernel is built from (:mod:`omniservo._kernel_sources`: its own file and the
files of every helper and constant it uses, transitively). An edit recompiles the kernels that
depend on the edited file and no others; a checkout elsewhere, or a fresh clone, of the same
sources loads the same kernels (the key is the content, not the path or the modification time).

``<root>`` is, in order of preference,

- ``$NUMBA_CACHE_DIR/omniservo`` when the user sets ``NUMBA_CACHE_DIR``,
- ``$XDG_CACHE_HOME/omniservo`` when it is an absolute path,
- ``~/.cache/omniservo``,

and, when that cannot be written, ``<temporary directory>/omniservo-<uid>``. When no candidate
can be written the package's kernels fall back on Numba's own locators and a warning says so.
In each kernel's folder, the folders of other hashes are removed but for the :data:`KEEP` most
recently used, so a checkout that changes often does not fill the disk.

The locator must be in place before the first ``@numba.njit(cache=True)`` decorator of the
package runs (Numba picks a kernel's cache folder when the decorator runs), so the package's
``__init__`` calls :func:`configure_kernel_cache` before it imports any module that defines a
kernel. Other libraries' cached functions keep Numba's own locations.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from types import FunctionType
from typing import Any

from numba.core.caching import CacheImpl, _CacheLocator

from omniservo._kernel_sources import KernelSources

PACKAGE_DIR = Path(__file__).resolve().parent
"""The package's source folder: its kernels are the ones this module places."""

KEEP = 4
"""How many source-hash folders of one kernel (the current one included) survive a prune."""

HASH_DIGITS = 16
_HASH_NAME = re.compile(rf"[0-9a-f]{{{HASH_DIGITS}}}")

_root: Path | None = None
_configured = False
_sources: KernelSources | None = None


def cache_roots(environ: Mapping[str, str] = os.environ) -> list[Path]:
    """The folders that hold the package's kernel folders, most preferred first."""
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


def writable_root(environ: Mapping[str, str] = os.environ) -> Path | None:
    """The first of :func:`cache_roots` that can be written, or ``None``."""
    return next((root for root in cache_roots(environ) if _writable(root)), None)


def prune(folder: Path, current: str, keep: int = KEEP) -> list[Path]:
    """Remove the source-hash folders of ``folder`` but ``current`` and the ``keep - 1`` most recent.

    Only subfolders named like a source hash are considered; anything else in ``folder`` stays.
    Recency is the folder's modification time, which :func:`kernel_folder` refreshes whenever it
    picks the folder. Returns the folders removed. Errors (a folder another process removes at
    the same time, a read-only file) are ignored: a prune is housekeeping only.
    """
    try:
        entries = [entry for entry in os.scandir(folder) if _HASH_NAME.fullmatch(entry.name)]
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


def module_key(relative: str) -> str:
    """``cameras/rig.py`` → ``cameras.rig``; a package's ``__init__.py`` → its own name."""
    parts = relative.removesuffix(".py").split("/")
    if parts[-1] == "__init__":
        parts = parts[:-1] or ["__init__"]
    return ".".join(parts)


def kernel_folder(root: Path, relative: str, qualname: str, digest: str) -> Path | None:
    """``<root>/<module>/<kernel>/<digest>``, created, marked as just used and with the folders
    of the kernel's older sources pruned; ``None`` when it cannot be written."""
    kernel = root / module_key(relative) / re.sub(r"[^A-Za-z0-9_.-]", "_", qualname)
    folder = kernel / digest[:HASH_DIGITS]
    if not _writable(folder):
        return None
    with contextlib.suppress(OSError):
        os.utime(folder)
    prune(kernel, folder.name)
    return folder


class PackageKernelLocator(_CacheLocator):
    """Numba cache locator for the package's kernels: ``<root>/<module>/<kernel>/<hash>``, the hash
    being that of the sources the kernel is built from.

    The source stamp Numba stores with each index is that hash as well, so an index is trusted
    only for the very sources it was compiled from, whatever the files' modification times.
    """

    def __init__(self, py_func: FunctionType, folder: Path, stamp: str) -> None:
        self._lineno = py_func.__code__.co_firstlineno
        self._folder = folder
        self._stamp = stamp

    def get_cache_path(self) -> str:
        return str(self._folder)

    def get_source_stamp(self) -> str:
        return self._stamp

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: FunctionType, py_file: str) -> PackageKernelLocator | None:
        if _root is None or _sources is None:
            return None
        files = _sources.files_of(py_func)
        if files is None:
            return None
        relative = Path(py_func.__code__.co_filename).resolve().relative_to(_sources.package_dir)
        digest = _sources.hash_of(files)
        folder = kernel_folder(_root, relative.as_posix(), py_func.__qualname__, digest)
        if folder is None:
            return None
        return cls(py_func, folder, digest)


def configure_kernel_cache(environ: Mapping[str, str] = os.environ) -> Path | None:
    """Put :class:`PackageKernelLocator` first among Numba's cache locators; returns the root.

    The root is chosen on the first call only; later calls return it again. Returns ``None``,
    with a warning, when no root can be written (the package's kernels then use Numba's own
    locators, which do not notice edits to helpers inlined from other modules).
    """
    global _root, _sources, _configured
    if not _configured:
        _configured = True
        _root = writable_root(environ)
        _sources = KernelSources(PACKAGE_DIR)
        if _root is None:
            warnings.warn(
                "omniservo: no writable folder for the compiled-kernel cache; Numba's default "
                "cache location is used, which does not notice edits to helpers inlined from "
                "other modules",
                stacklevel=2,
            )
        else:
            locators: list[Any] = CacheImpl._locator_classes
            if PackageKernelLocator not in locators:
                locators.insert(0, PackageKernelLocator)
    return _root
