"""The output-path policy for a file a command writes outside its output folder.

An output folder is checked by :func:`omniservo.rundir.check_target` and written through a
:class:`omniservo.rundir.RunFolder`. A single file named by an option (``run --rerun
FILE.rrd``) follows the same policy, checked before any work:

- inside the command's own output folder it is one of the folder's outputs, under its fixed
  name, staged and committed with the others (so the next run there owns it and replaces it);
- elsewhere its folder must exist, be writable (a temporary file is created and removed
  there), and be neither the root folder, a system folder (:data:`~omniservo.rundir.SYSTEM_FOLDERS`)
  nor the output folder of another command; an existing file is replaced only with ``--force``,
  a folder never. The file is written atomically (a temporary name, then a rename, which
  replaces a link in its place rather than writing through it).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from omniservo.atomic import OutputError
from omniservo.output_names import COMMAND_OUTPUTS
from omniservo.rundir import LOCK_NAME, STAGING_PREFIX, place_problem


def is_output_folder(folder: Path) -> bool:
    """Whether ``folder`` holds the outputs, the lock or a staging folder of an omniservo command."""
    try:
        names = {e.name for e in folder.iterdir()}
    except OSError:
        return False
    return bool(names & {*COMMAND_OUTPUTS, LOCK_NAME}) or any(n.startswith(STAGING_PREFIX) for n in names)


def check_output_file(
    path: Path, option: str, suffix: str, own_folder: Path, own_name: str, force: bool = False
) -> Path | None:
    """Where the file of ``option`` (e.g. ``--rerun``) goes: None when ``path`` is ``own_name``
    in the command's output folder ``own_folder`` (it is then staged with the other outputs),
    else ``path`` once checked (module docstring). Raises :class:`OutputError` (one line
    naming the option and the path) when it may not be written there."""
    path = Path(path)
    if path.suffix != suffix or path.name == suffix:
        raise OutputError(f"{option}: expected a path to a {suffix} file, got {path}")
    parent = path.parent
    if parent.resolve() == Path(own_folder).resolve():
        if path.name != own_name:
            raise OutputError(
                f"{option}: {path}: in the output folder {own_folder} the file is named {own_name}"
            )
        return None
    if not parent.is_dir():
        missing = "is not a folder" if os.path.lexists(parent) else "does not exist"
        raise OutputError(f"{option}: {path}: {parent} {missing}")
    if (problem := place_problem(parent.resolve())) is not None:
        raise OutputError(f"{option}: {path}: {problem}")
    if os.path.isdir(path):
        raise OutputError(f"{option}: {path}: is a folder, not a {suffix} file")
    if os.path.lexists(path) and not force:
        raise OutputError(f"{option}: {path}: exists; pass --force to replace it")
    if is_output_folder(parent) and not force:
        raise OutputError(
            f"{option}: {path}: {parent} is the output folder of an omniservo command; "
            "choose another folder or pass --force"
        )
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{option}: {path}: cannot write here ({exc.strerror or exc})") from None
    return path
