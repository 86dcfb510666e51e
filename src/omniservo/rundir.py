"""The output folder of a command as a transaction: locked, staged, replaced when finished.

A command that writes outputs (``run``, ``track``, ``compare``) opens a :class:`RunFolder` on
its target folder:

- ``.omniservo.lock`` in the target refuses a second concurrent writer. It is an advisory
  ``flock``, so the lock of a process that died is free again; the next run takes it over and
  says so;
- the outputs are written into a staging folder ``.omniservo-staging-<pid>-<random>`` inside
  the target (same file system, so moving a file into place is a rename, and nothing is ever
  written outside the target);
- :meth:`RunFolder.commit` replaces the previous outputs of the command — only the names it
  owns, never anything else in the folder — by the staged ones. The command's marker file
  (``result.json`` of a run) is removed first and moved in last, so the folder never shows a
  mix of old and new files as a complete run. A journal written into the staging folder before
  the first rename lets the next run finish a commit cut short by ``kill -9``; SIGINT and
  SIGTERM wait until the renames are done;
- :meth:`RunFolder.keep_partial` moves the staged files of an unfinished run into ``partial/``
  in the target and leaves a previous complete run untouched; :meth:`RunFolder.close` drops
  whatever is still staged and releases the lock.

Opening a folder removes what dead runs left there: their staging folders (finishing a commit
that had begun) and the hidden temporary files of interrupted atomic writes (``.NAME.xxxxxxxx``).
A journal is believed only when it names the command's own output files
(:mod:`omniservo.journal`), and no link is ever followed: the lock is opened with
``O_NOFOLLOW`` and must be a regular file with one name, and the commit moves, replaces and
removes entries of the target itself (a link in their place is replaced or removed, never
written through; a folder in their place is refused).

The module also chooses and checks target folders: :func:`safe_folder_name` turns a scenario
name into one folder name, :func:`check_target` refuses folders a run must not write into.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import signal
import stat
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from omniservo.atomic import OutputError, atomic_write_text, output_mode
from omniservo.journal import Journal, read_journal
from omniservo.output_names import (  # the names each command writes; imported from here too
    COMMAND_OUTPUTS,
)

LOCK_NAME = ".omniservo.lock"
"""The lock file in a target folder (holds the pid of the run writing there)."""

PARTIAL = "partial"
"""The subfolder of a target that keeps the outputs of an unfinished run."""

STAGING_PREFIX = ".omniservo-staging-"
"""Prefix of the staging folders in a target (followed by ``<pid>-<random>``)."""

JOURNAL = ".omniservo-commit.json"
"""The file in a staging folder that says its commit has begun (and what it moves)."""

OMNISERVO_NAMES = frozenset((*(n for names in COMMAND_OUTPUTS.values() for n in names), LOCK_NAME, PARTIAL))
"""Every name omniservo writes directly in an output folder."""

SYSTEM_FOLDERS = (Path("/proc"), Path("/sys"), Path("/dev"))
"""Folders of the kernel's pseudo file systems and devices: never an output's place."""

NAME_LIMIT = 64
"""Longest folder name :func:`safe_folder_name` returns (characters)."""

# a temporary file of omniservo.atomic: "." + name + "." + 8 characters of mkstemp [+ suffix]
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}(?:\.[A-Za-z0-9]+)?$")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_folder_name(name: str, default: str = "scenario") -> str:
    """``name`` reduced to one safe folder name: letters, digits and ``-_.`` (any other run of
    characters becomes ``-``), no leading dot or dash, at most :data:`NAME_LIMIT` characters;
    ``default`` when nothing is left."""
    safe = _UNSAFE.sub("-", name).lstrip(".-")[:NAME_LIMIT].rstrip(".-")
    return safe or default


def _is_ours(name: str) -> bool:
    """Whether ``name`` in an output folder is something omniservo writes there."""
    if name in OMNISERVO_NAMES or name.startswith(STAGING_PREFIX):
        return True
    m = _TEMPORARY.match(name)
    return m is not None and m.group("name") in OMNISERVO_NAMES


def place_problem(resolved: Path) -> str | None:
    """Why no output may be written into the (resolved) folder ``resolved``, or None: the root
    folder and the :data:`SYSTEM_FOLDERS` are never an output's place."""
    if resolved == Path(resolved.anchor):
        return "refusing to write outputs into the root folder"
    for system in SYSTEM_FOLDERS:
        if resolved == system or system in resolved.parents:
            return f"refusing to write outputs into the system folder {system}"
    return None


def check_target(folder: Path, force: bool = False) -> Path:
    """``folder`` if a command may write its outputs there, else :class:`OutputError` naming
    it: never the root folder, a system folder or the home directory, not a file, and (unless
    ``force``) not a folder holding entries omniservo never writes."""
    folder = Path(folder)
    resolved = folder.resolve()
    if (problem := place_problem(resolved)) is not None:
        raise OutputError(f"{folder}: {problem}")
    if resolved == Path.home().resolve():
        raise OutputError(f"{folder}: refusing to write outputs into the home directory")
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: is a file, not an output folder")
    if folder.is_dir() and not force:
        try:
            foreign = sorted(e.name for e in folder.iterdir() if not _is_ours(e.name))
        except OSError as exc:
            raise OutputError(f"{folder}: cannot read the folder ({exc.strerror or exc})") from None
        if foreign:
            shown = ", ".join(foreign[:3]) + (", …" if len(foreign) > 3 else "")
            raise OutputError(
                f"{folder}: holds files omniservo does not write ({shown}); "
                "choose another folder or pass --force"
            )
    return folder


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM arriving inside the block are delivered when it ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _mode(path: Path) -> int | None:
    """The ``st_mode`` of ``path`` itself (a link is not followed), None when it is missing."""
    try:
        return os.lstat(path).st_mode
    except FileNotFoundError:
        return None


def _is_folder(path: Path) -> bool:
    """Whether ``path`` is a real folder (not a link to one)."""
    mode = _mode(path)
    return mode is not None and stat.S_ISDIR(mode)


def _remove(path: Path) -> None:
    """Remove a file, a link or a folder (a link is removed, never followed)."""
    if _is_folder(path):
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def _check_replaceable(target: Path, names: Sequence[str]) -> None:
    """:class:`OutputError` when one of ``names`` in ``target`` is a folder (an output file is
    replaced, never a folder of the user's emptied)."""
    for name in names:
        if _is_folder(target / name):
            raise OutputError(f"{target / name}: is a folder, not an output file")


def _finish_commit(target: Path, staging: Path, journal: Journal) -> None:
    """Carry out (or finish) the commit ``journal`` of ``staging``: idempotent, so a commit cut
    short at any point is completed by running it again. Only regular files are moved in (a
    staged link stays behind and is removed with the staging folder)."""
    new, marker = journal.outputs, journal.marker
    moved = [n for n in new if n != marker] + [marker]
    staged = {n for n in moved if (mode := _mode(staging / n)) is not None and stat.S_ISREG(mode)}
    if marker in staged:
        (target / marker).unlink(missing_ok=True)  # from here the old run no longer looks complete
    for name in journal.owned:
        if name not in new:
            _remove(target / name)
    _remove(target / PARTIAL)
    for name in moved:
        if name in staged:
            os.replace(staging / name, target / name)
    shutil.rmtree(staging)


class RunFolder:
    """The target folder of one command, opened as a transaction (module docstring).

    ``outputs`` are the names the command writes (:data:`RUN_OUTPUTS`, …), ``marker`` the one
    whose presence means a complete run; ``notify(line)`` is told about locks taken over and
    leftovers removed. Write into :attr:`staging`, then :meth:`commit` or :meth:`keep_partial`;
    :meth:`close` (or the ``with`` block's end) discards anything left staged."""

    def __init__(
        self,
        target: Path,
        outputs: Sequence[str],
        marker: str,
        notify: Callable[[str], None] = lambda _line: None,
    ) -> None:
        if marker not in outputs:
            raise ValueError(f"marker {marker!r} is not one of the outputs")
        self.target = Path(target)
        self.outputs = tuple(outputs)
        self.marker = marker
        self.notify = notify
        self.staging = self.target / f"{STAGING_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
        self.had_complete = False
        """Whether the target held a complete run of this command when opened."""
        self.committed = False
        self.partial: Path | None = None
        self._fd: int | None = None
        self._created = False

    # ------------------------------------------------------------------ opening and closing
    def open(self) -> RunFolder:
        """Create the target if needed, take its lock, clean what dead runs left, create the
        staging folder; :class:`OutputError` naming the folder when any of that fails."""
        try:
            self._created = not self.target.exists()
            self.target.mkdir(parents=True, exist_ok=True)
            self._lock()
            try:
                self._clean()
                self.had_complete = (self.target / self.marker).is_file()
                for name in self.outputs:
                    p = self.target / name
                    if p.is_dir() and not p.is_symlink():
                        raise OutputError(f"{p}: is a folder, not an output file")
                self.staging.mkdir()
            except BaseException:
                self._unlock()
                raise
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise
            raise OutputError(f"{self.target}: cannot write here ({exc.strerror or exc})") from None
        return self

    def close(self) -> None:
        """Discard what is still staged and release the lock (the target is removed again if
        this run created it and left it empty)."""
        with signals_deferred():
            if self.staging.exists():
                shutil.rmtree(self.staging, ignore_errors=True)
            self._unlock()
            if self._created:
                with contextlib.suppress(OSError):
                    self.target.rmdir()  # only succeeds when empty

    def __enter__(self) -> RunFolder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the lock
    def _lock(self) -> None:
        path = self.target / LOCK_NAME
        while True:
            fd = _open_lock(path)
            if fd is None:  # removed by its holder between two looks
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_pid(fd)
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                who = f" (pid {holder})" if holder else ""
                raise OutputError(
                    f"{self.target}: another omniservo run{who} is writing into this folder"
                ) from None
            try:  # the previous holder may have removed the file between our open and flock
                same = os.fstat(fd).st_ino == os.lstat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._fd = fd
        previous = _read_pid(fd)
        if previous and previous != os.getpid():
            state = "no longer running" if not _alive(previous) else "not holding it"
            self.notify(f"note: {self.target}: took over the lock left by pid {previous} ({state})")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)

    def _unlock(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            (self.target / LOCK_NAME).unlink()
        os.close(self._fd)
        self._fd = None

    # ------------------------------------------------------------------ leftovers of dead runs
    def _clean(self) -> None:
        """Holding the lock, every staging folder belongs to a dead run: finish its commit if it
        had begun, else remove it; remove the temporary files of interrupted writes. Every
        journal is read and checked before anything is touched."""
        stale: list[tuple[Path, Journal | None]] = []
        temporaries: list[Path] = []
        for entry in sorted(self.target.iterdir()):
            name = entry.name
            if name.startswith(STAGING_PREFIX) and _is_folder(entry):
                journal = None
                if _mode(entry / JOURNAL) is not None:
                    journal = read_journal(entry / JOURNAL, COMMAND_OUTPUTS)
                    _check_replaceable(self.target, journal.owned)
                stale.append((entry, journal))
            elif (
                (m := _TEMPORARY.match(name)) and m.group("name") in OMNISERVO_NAMES and not _is_folder(entry)
            ):
                temporaries.append(entry)
        for entry, journal in stale:
            pid = entry.name[len(STAGING_PREFIX) :].split("-", 1)[0]
            if journal is not None:
                _finish_commit(self.target, entry, journal)
                self.notify(f"note: {self.target}: finished the commit of the run of pid {pid}")
            else:
                shutil.rmtree(entry)
                self.notify(f"note: {self.target}: removed the staging folder of dead run pid {pid}")
        for entry in temporaries:
            entry.unlink(missing_ok=True)
        if temporaries:
            n = len(temporaries)
            self.notify(f"note: {self.target}: removed {n} temporary file(s) of interrupted writes")

    # ------------------------------------------------------------------ ending the transaction
    def _staged(self) -> list[str]:
        return [n for n in self.outputs if (self.staging / n).is_file()]

    def commit(self) -> list[Path]:
        """Replace the previous outputs by the staged ones (an older ``partial/`` is removed);
        the paths now in the target."""
        new = self._staged()
        try:
            _check_replaceable(self.target, self.outputs)
            journal = Journal(tuple(new), self.outputs, self.marker)
            text = json.dumps({"outputs": new, "owned": list(self.outputs), "marker": self.marker})
            atomic_write_text(self.staging / JOURNAL, text)
            with signals_deferred():
                _finish_commit(self.target, self.staging, journal)
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise
            raise OutputError(f"{self.target}: cannot move the outputs in ({exc.strerror or exc})") from None
        self.committed = True
        return [self.target / n for n in new]

    def keep_partial(self) -> Path | None:
        """Move the staged outputs of an unfinished run into ``partial/`` (replacing an older
        one), leaving the target's complete run untouched; the folder, or None when nothing
        was staged."""
        if not self.staging.is_dir() or not self._staged():
            return None
        dest = self.target / PARTIAL
        try:
            with signals_deferred():
                for entry in self.staging.iterdir():
                    if entry.name not in self.outputs:
                        _remove(entry)
                if dest.is_symlink() or dest.exists():
                    old = self.target / f"{STAGING_PREFIX}{os.getpid()}-old-{secrets.token_hex(4)}"
                    os.rename(dest, old)
                    _remove(old)
                os.rename(self.staging, dest)
        except OSError as exc:
            raise OutputError(f"{dest}: cannot keep the partial results ({exc.strerror or exc})") from None
        self.partial = dest
        return dest

    def kept(self) -> str:
        """One sentence on what the target holds now (for messages after a failure)."""
        if self.committed:
            return f"the new outputs are complete and kept in {self.target}"
        parts = []
        if self.partial is not None:
            parts.append(f"partial results kept in {self.partial}")
        if self.had_complete:
            parts.append(f"the previous complete run in {self.target} is untouched")
        else:
            parts.append(f"no complete run in {self.target}")
        return "; ".join(parts)


def _open_lock(path: Path) -> int | None:
    """A descriptor of the lock file ``path``, created if missing, never through a link (None
    when it vanished between two looks); :class:`OutputError` when something else than a
    regular file with one name is in its place."""
    flags = os.O_RDWR | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        return os.open(path, flags | os.O_CREAT | os.O_EXCL, output_mode())
    except FileExistsError:
        pass
    mode = _mode(path)
    if mode is None:
        return None
    if not stat.S_ISREG(mode):  # never opened: a device or a fifo must not be touched
        kind = "a symbolic link" if stat.S_ISLNK(mode) else "not a regular file"
        raise OutputError(f"{path}: is {kind}, not the lock file of omniservo; remove it")
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise
        link = "a symbolic link"  # put in its place since the look above
        raise OutputError(f"{path}: is {link}, not the lock file of omniservo; remove it") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:  # writing the pid would change another file
        os.close(fd)
        raise OutputError(f"{path}: has other names (hard links), not the lock file of omniservo; remove it")
    return fd


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None
