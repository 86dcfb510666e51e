"""Camera files in scenario files: ``[camera] file = "camera.toml"``, resolved by the loader.

A ``[camera]`` table (or a rig's ``[[camera.cameras]]`` entry) may name a file holding a
calibrated central camera instead of inlining its intrinsics: a camera TOML as
``omniservo calibrate --out`` and ``omniservo import-camera`` write (a ``[camera]`` table of
model ``perspective``, ``unified`` or ``mirror``), or an OpenCV ``FileStorage`` file (YAML, XML
or JSON) of ``cv2.omnidir`` values ``K``, ``D``, ``xi`` and the image size, read by
:func:`omniservo.imaging.camera_file.camera_from_opencv_file`. Keys written beside ``file``
override the file's values; a rig camera's pose (``t``, ``thetau``…) and ``points`` stay in
the scenario. :func:`resolve_camera_files` replaces each such table by the merged values, with
``file`` holding the file's absolute path, so the validated scenario carries plain intrinsics
and records where they came from. Relative paths are taken from the scenario file's folder
(from the current directory for a built-in, a table without a folder, or a ``--set`` value).

The file is checked with ``stat`` before it is opened (a folder, a FIFO or a device is refused
without reading it; a symbolic-link loop is named) and opened without blocking. Every problem
is one line naming the scenario, the key and the file.
"""

from __future__ import annotations

import errno
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from omniservo.errors import OmniservoError, ScenarioError, problems_message
from omniservo.scenarios.camera_schema import (
    MirrorCameraCfg,
    PerspectiveCameraCfg,
    RigMirrorCfg,
    RigPerspectiveCfg,
    RigUnifiedCfg,
    UnifiedCameraCfg,
)
from omniservo.scenarios.limits import quote

__all__ = ["MAX_CAMERA_FILE_BYTES", "forget_file_values", "read_camera_file", "resolve_camera_files"]

CENTRAL: dict[str, type[BaseModel]] = {
    "perspective": PerspectiveCameraCfg,
    "unified": UnifiedCameraCfg,
    "mirror": MirrorCameraCfg,
}
"""The schema class of a single central camera, by ``model``."""

RIG_MEMBER: dict[str, type[BaseModel]] = {
    "perspective": RigPerspectiveCfg,
    "unified": RigUnifiedCfg,
    "mirror": RigMirrorCfg,
}
"""The schema class of a rig's camera (its intrinsics, its pose in the rig, its points), by ``model``."""

MAX_CAMERA_FILE_BYTES = 1 << 20
"""The largest camera file read (1 MiB; a calibrated camera takes a few hundred bytes)."""

TOML_SUFFIXES = (".toml",)
OPENCV_SUFFIXES = (".yaml", ".yml", ".xml", ".json", ".yaml.gz", ".yml.gz", ".xml.gz", ".json.gz")
EXPECTED = (
    "expected a camera TOML (a [camera] table, as `omniservo calibrate` writes) or an OpenCV "
    "YAML/XML/JSON file (K, D, xi, image size)"
)

_KINDS = (
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
)


class CameraFileError(OmniservoError, ValueError):
    """A camera file cannot be used: the message names the file and what was expected
    (``missing``: there is no file at that path)."""

    def __init__(self, message: str, missing: bool = False) -> None:
        super().__init__(message)
        self.missing = missing


def read_camera_file(path: Path) -> dict[str, Any]:
    """The ``[camera]`` table of a central camera held in the file ``path`` (absolute).

    A ``.toml`` file gives its ``[camera]`` table (model ``perspective``, ``unified`` or
    ``mirror``); an OpenCV ``FileStorage`` file gives the ``model = "unified"`` table of its
    ``cv2.omnidir`` values (:func:`omniservo.imaging.camera_file.camera_table`: pixels, ξ and
    the distortion ``k1, k2, p1, p2``). The file is checked with ``stat`` first and never opened
    when it is not a regular file. Raises :class:`CameraFileError` naming the file.
    """
    _stat(path)
    name = path.name.lower()
    if name.endswith(TOML_SUFFIXES):
        return _read_toml(path)
    if name.endswith(OPENCV_SUFFIXES):
        return _read_opencv(path)
    raise CameraFileError(
        f"{path}: not a camera file (its name should end in .toml, .yaml, .yml, .xml or .json); {EXPECTED}"
    )


def _stat(path: Path) -> os.stat_result:
    """``os.stat`` of ``path``, refusing what is not a small regular file (nothing is opened)."""
    try:
        info = os.stat(path)
    except ValueError:  # a NUL character in the path
        raise CameraFileError(f"{quote(str(path))}: not a usable path (it holds a NUL character)") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise CameraFileError(f"{path}: a loop of symbolic links; {EXPECTED}") from None
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            dangling = os.path.lexists(path)
            raise CameraFileError(
                f"{path}: {'a symbolic link to a missing file' if dangling else 'no such file'}", missing=True
            ) from None
        raise CameraFileError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    if stat.S_ISDIR(info.st_mode):
        raise CameraFileError(f"{path}: is a folder; {EXPECTED}")
    for test, kind in _KINDS:
        if test(info.st_mode):
            raise CameraFileError(f"{path}: is {kind}, not a regular file; {EXPECTED}")
    if not stat.S_ISREG(info.st_mode):
        raise CameraFileError(f"{path}: not a regular file; {EXPECTED}")
    if info.st_size > MAX_CAMERA_FILE_BYTES:
        raise CameraFileError(
            f"{path}: {info.st_size} bytes, too large for a camera file (at most {MAX_CAMERA_FILE_BYTES})"
        )
    return info


def _read_bytes(path: Path) -> bytes:
    """The bytes of the regular file ``path``, opened without blocking (it may have been
    replaced by a FIFO since :func:`_stat`) and checked again once open."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise CameraFileError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_CAMERA_FILE_BYTES:
            raise CameraFileError(f"{path}: not a regular file of at most {MAX_CAMERA_FILE_BYTES} bytes")
        with os.fdopen(fd, "rb", closefd=False) as stream:
            return stream.read(MAX_CAMERA_FILE_BYTES + 1)
    except OSError as exc:
        raise CameraFileError(f"{path}: cannot read the file ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def _read_toml(path: Path) -> dict[str, Any]:
    """The ``[camera]`` table of a camera TOML, its values checked by the schema."""
    try:
        text = _read_bytes(path).decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        reason = f"not UTF-8 text: {exc.reason}"
        raise CameraFileError(f"{path}: not a camera file ({reason}); {EXPECTED}") from None
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        reason = " ".join(str(exc).split())[:120]
        raise CameraFileError(f"{path}: not a camera file (not valid TOML: {reason}); {EXPECTED}") from None
    table = data.get("camera")
    if not isinstance(table, dict):
        raise CameraFileError(f"{path}: not a camera file (no [camera] table); {EXPECTED}")
    model = table.get("model")
    if model not in CENTRAL:
        got = "no model" if model is None else f"model = {quote(model)}"
        raise CameraFileError(
            f"{path}: camera.model: expected a central camera ('perspective', 'unified' or 'mirror'), "
            f"got {got}"
        )
    if "file" in table:
        raise CameraFileError(
            f"{path}: camera.file: a camera file holds the camera's values, not a reference to another file"
        )
    return dict(table)


def _read_opencv(path: Path) -> dict[str, Any]:
    """The ``model = "unified"`` table of an OpenCV FileStorage file of ``cv2.omnidir`` values."""
    try:
        from omniservo.imaging.camera_file import camera_from_opencv_file, camera_table
    except ImportError:
        raise CameraFileError(
            f"{path}: reading an OpenCV file needs OpenCV (pip install 'omniservo[images]'); "
            "or give a camera TOML (`omniservo import-camera` writes one)"
        ) from None
    try:
        return camera_table(camera_from_opencv_file(path))
    except OmniservoError as exc:  # the reader's message names the file and the node
        text = " ".join(str(exc).split())
        raise CameraFileError(text if text.startswith(str(path)) else f"{path}: {text}") from None


# ----------------------------------------------------------------------------- resolution
def forget_file_values(table: dict[str, Any], previous: str, member: bool = False) -> None:
    """Remove from the camera ``table`` (in place) the values it took from the camera file
    ``previous``, before an override names another file.

    A table of a loaded scenario (``Scenario.model_dump()``, what a sweep variant starts from)
    holds every value of its file and every default, with ``file`` the file's absolute path:
    each key whose value equals the previous file's (or, for a key the file lacks, the
    schema's default) is removed, so the new file's values are not masked by the old ones;
    keys of other values (written beside ``file``) stay. A relative ``previous`` (a scenario
    file's own table, whose keys are all written in it) or an unreadable one changes nothing.
    ``member``: the table is a rig's camera (its pose keys are judged against their defaults).
    """
    if not Path(previous).is_absolute():
        return
    try:
        values = read_camera_file(Path(previous))
    except CameraFileError:
        return
    fields = (RIG_MEMBER if member else CENTRAL)[values["model"]].model_fields
    for name in [k for k in table if k in fields and k != "file"]:
        if table[name] == values.get(name, fields[name].default):
            del table[name]


def resolve_camera_files(
    data: dict[str, Any],
    label: str,
    folder: Path | None = None,
    overridden: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """``data`` (a raw scenario table) with every camera table that names a ``file`` replaced
    by the file's values overridden by the table's own keys, and ``file`` by the file's
    absolute path (a new dict; ``data`` is not changed).

    ``folder`` is the scenario file's folder, which relative paths are taken from (None: the
    current directory); a ``file`` written by an override (one of ``overridden``, the ``--set``
    keys) is taken from the current directory. Raises :class:`ScenarioError` with one line per
    problem, each naming ``label`` and the key (``LABEL, --set: KEY`` for an override's).
    """
    camera = data.get("camera")
    if not isinstance(camera, dict):
        return data
    problems: list[str] = []
    camera = _without_null_file(camera)
    if "file" in camera:
        if camera.get("model") in ("rig", "generalised"):
            where = _where(label, "camera.file", overridden)
            instead = (
                "give file in each [[camera.cameras]] entry"
                if camera["model"] == "rig"
                else "a generalised camera has no intrinsics"
            )
            problems.append(f"{where}: camera.file: for a central camera; {instead}")
        else:
            camera = _resolved(camera, "camera", CENTRAL, label, folder, overridden, problems)
    members = camera.get("cameras")
    if camera.get("model") == "rig" and isinstance(members, list):
        members = list(members)
        for i, member in enumerate(members):
            if isinstance(member, dict):
                member = members[i] = _without_null_file(member)
            if isinstance(member, dict) and "file" in member:
                key = f"camera.cameras[{i}]"
                members[i] = _resolved(member, key, RIG_MEMBER, label, folder, overridden, problems)
        camera["cameras"] = members
    if problems:
        raise ScenarioError(problems_message(problems), problems, label)
    return {**data, "camera": camera}


def _without_null_file(table: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``table`` without ``file`` when it is null: a scenario dumped to JSON (a
    sweep's ``sweep.json``, a run's ``result.json``) records the unset key as null, and reading
    the dump back must give the same scenario."""
    return {k: v for k, v in table.items() if not (k == "file" and v is None)}


def _where(label: str, key: str, overridden: frozenset[str]) -> str:
    """``label``, or ``label, --set`` when ``key`` (or a table holding it) is an override's."""
    return f"{label}, --set" if _from_command_line(key, overridden) else label


def _from_command_line(key: str, overridden: frozenset[str]) -> bool:
    return any(key == o or key.startswith((f"{o}.", f"{o}[")) for o in overridden)


def _resolved(
    table: dict[str, Any],
    prefix: str,
    classes: dict[str, type[BaseModel]],
    label: str,
    folder: Path | None,
    overridden: frozenset[str],
    problems: list[str],
) -> dict[str, Any]:
    """The camera table ``table`` (at key ``prefix``) completed by its file, or ``table`` as it
    is with the problems appended to ``problems``."""
    key = f"{prefix}.file"
    written = table["file"]
    if not isinstance(written, str) or not written.strip():
        problems.append(
            f"{_where(label, key, overridden)}: {key}: expected the path of a camera file (a string), "
            f"got {quote(written)}"
        )
        return table
    base = Path.cwd() if folder is None or _from_command_line(key, overridden) else folder
    path = Path(os.path.abspath(base / Path(written).expanduser()))
    try:
        values = read_camera_file(path)
    except CameraFileError as exc:
        relative = exc.missing and not Path(written).expanduser().is_absolute()
        origin = "the current directory" if base == Path.cwd() else "the scenario file's folder"
        hint = f" (a relative path is taken from {origin})" if relative else ""
        problems.append(f"{_where(label, key, overridden)}: {key}: {exc}{hint}")
        return table
    model = values["model"]
    given = {k: v for k, v in table.items() if k != "file"}
    bad = len(problems)
    if "model" in given and given["model"] != model:
        mkey = f"{prefix}.model"
        problems.append(
            f"{_where(label, mkey, overridden)}: {mkey}: {quote(given['model'])}, but {path} holds a "
            f"{model} camera (remove model, or give model = {model!r})"
        )
    keys = ["model", *(k for k in classes[model].model_fields if k not in ("model", "file"))]
    for name in given:
        if name not in keys:
            nkey = f"{prefix}.{name}"
            problems.append(
                f"{_where(label, nkey, overridden)}: {nkey}: not a key of the {model} camera in {path} "
                f"(its keys: {', '.join(keys)})"
            )
    if len(problems) > bad:
        return table
    if given.get("mirror") == "parabolic" and "d" not in given:
        values.pop("d", None)  # the file's hyperbolic or elliptic mirror made parabolic: no d
    merged = {"model": model, **values, **given, "file": str(path.resolve())}
    where = (_where(label, key, overridden), key, path)
    _check_file_values(merged, values, set(given), classes[model], where, problems)
    return merged


def _check_file_values(
    merged: dict[str, Any],
    values: dict[str, Any],
    given: set[str],
    cls: type[BaseModel],
    where: tuple[str, str, Path],
    problems: list[str],
) -> None:
    """Append a problem for each value of the file (``values``; a key not in ``given``) the
    schema ``cls`` refuses in the ``merged`` table: it is the file's to fix. The scenario's own
    keys, and checks of the whole table the file alone passes, are left to the scenario's
    validation, which names them. ``where``: the message's label, the ``file`` key, the path."""
    try:
        cls.model_validate(merged)
    except ValidationError as exc:
        errors = exc.errors()
    else:
        return
    whole = _table_errors(CENTRAL[values["model"]], values)  # the file's table on its own
    label, key, path = where
    for err in errors:
        name = str(err["loc"][0]) if err["loc"] else ""
        msg = str(err["msg"]).removeprefix("Value error, ")
        if name in given or (not name and msg not in whole):
            continue
        shown = f"{name}: " if name else ""
        got = "" if isinstance(err.get("input"), dict) else f" (got {quote(err.get('input'))})"
        problems.append(f"{label}: {key}: {path}: {shown}{msg[:1].lower()}{msg[1:]}{got}")


def _table_errors(cls: type[BaseModel], table: dict[str, Any]) -> set[str]:
    """The messages of the checks of a whole table (not of one key) that ``table`` fails."""
    try:
        cls.model_validate(table)
    except ValidationError as exc:
        return {str(e["msg"]).removeprefix("Value error, ") for e in exc.errors() if not e["loc"]}
    return set()
