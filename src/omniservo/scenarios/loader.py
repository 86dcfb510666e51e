"""Finding, reading, overriding and validating scenario files.

``load_scenario("ibvs-perspective")`` reads a built-in scenario shipped in
``omniservo/scenarios/builtin/``; any other string is a path to a TOML file. Every failure is
a :class:`~omniservo.errors.ScenarioError` whose message names the file and the key.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
import typing
import warnings
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from omniservo.errors import ScenarioError, problems_message
from omniservo.scenarios import limits
from omniservo.scenarios.build import build_camera, declared_points, target_points
from omniservo.scenarios.camera_files import forget_file_values, resolve_camera_files
from omniservo.scenarios.hints import did_you_mean, unknown_tag
from omniservo.scenarios.limits import quote
from omniservo.scenarios.planarity import check_plane
from omniservo.scenarios.schema import InvariantsCfg, Scenario

_BUILTIN = "omniservo.scenarios.builtin"
_BUILTIN_MARK = " (built-in)"  # ends the label of a built-in scenario


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    root = resources.files(_BUILTIN)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_raw(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    """The raw TOML table of a built-in name or a path, and a label for messages."""
    if not isinstance(name_or_path, (str, Path)):
        raise ScenarioError(
            f"scenario: expected a built-in name or a TOML path, got {type(name_or_path).__name__}"
        )
    text = str(name_or_path)
    path = Path(text)
    if text in builtin_names() and not path.exists():
        label = f"{text}{_BUILTIN_MARK}"
        raw = resources.files(_BUILTIN).joinpath(f"{text}.toml").read_text(encoding="utf-8")
    else:
        label = text
        if not path.exists():
            names = builtin_names()
            hint = ", ".join(names)
            hint = hint if len(hint) <= 120 else f"{len(names)} of them: `omniservo list`"
            close = did_you_mean(path.name.removesuffix(".toml"), names)
            raise ScenarioError(
                f"{_cap(text, 120)}: no such file, and not a built-in scenario ({close}built-ins: {hint})"
            )
        try:
            raw = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{text}: cannot read the file ({exc.__class__.__name__}: {exc})") from None
    raw = raw.removeprefix("\ufeff")  # a UTF-8 byte-order mark, as some editors write
    try:
        return tomllib.loads(raw), label
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: not valid TOML ({_cap(str(exc))})") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ScenarioError(f"{label}: not a readable TOML value ({_cap(str(exc))})") from None


def _cap(text: str, limit: int = 160) -> str:
    """``text`` on one line, cut to ``limit`` characters with ``…``."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _parse_value(text: str, key: str, label: str) -> Any:
    """A ``--set`` value: TOML syntax (``1.5``, ``[1, 0]``, ``"x"``, ``true``) or a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ScenarioError(f"{label}: {key}: not a readable value ({_cap(str(exc), 120)})") from None


ALTERNATIVES: tuple[frozenset[str], ...] = (
    frozenset({"thetau", "thetau_deg", "rxyz_deg"}),
    frozenset({"max_angular", "max_angular_deg"}),
    frozenset({"points", "random", "pattern"}),
    frozenset({"centres", "centres_on_sphere"}),
)
"""Keys of one table that give the same value in different forms: an override of one of them
replaces the others of its table (``--set initial.thetau_deg=…`` on a file giving ``thetau``)."""

SCHEME_TABLES = {"homography": "homography", "invariants": "invariants", "plucker": "plucker"}
"""The option tables that belong to one scheme (table name → scheme)."""


def apply_overrides(
    data: dict[str, Any],
    overrides: list[str],
    label: str,
    notify: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Apply ``table.key=value`` overrides to a raw scenario table (returns a new dict).

    An override of one form of a value (:data:`ALTERNATIVES`, e.g. ``thetau_deg``) removes the
    other forms from its table; an override of a camera's ``file`` whose table was loaded from
    an earlier file (an absolute path) removes the values it took from that file
    (:func:`~omniservo.scenarios.camera_files.forget_file_values`). An override of ``scheme``
    sets aside the file's option tables of the other schemes (``[plucker]``, ``[homography]``,
    ``[invariants]``) unless an override also writes into them, and says so in one line through
    ``notify``.
    """
    data = copy.deepcopy(data)
    written: set[str] = set()  # the top-level tables the overrides write into
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(
                f"--set {quote(item)}: expected table.key=value, e.g. simulation.noise_px=0.5"
            )
        parts = key.split(".")
        written.add(_indexed(parts[0])[0])
        node: Any = data
        for part in parts[:-1]:
            node = _child(node, part, key, label)
        name, index = _indexed(parts[-1])
        if index is None:
            before = node.get(name) if isinstance(node, dict) else None
            node[name] = _parse_value(value.strip(), key, label)
            if name == "file" and parts[0] == "camera" and isinstance(before, str):
                forget_file_values(node, before, member=len(parts) > 2)  # a loaded scenario's camera
            if isinstance(node, dict):
                for group in ALTERNATIVES:
                    if name in group:
                        for other in group - {name}:
                            node.pop(other, None)
                if name == "mirror" and node[name] == "parabolic" and node.pop("d", None) is not None:
                    note = f"{label}: {key} = 'parabolic': the file's d is set aside (a parabola has none)"
                    _note(note, notify)
        else:
            _child(node, name, key, label)[index] = _parse_value(value.strip(), key, label)
    scheme = data.get("scheme")
    if "scheme" in written and isinstance(scheme, str):
        aside = [
            table
            for table, owner in SCHEME_TABLES.items()
            if owner != scheme and table in data and table not in written
        ]
        for table in aside:
            del data[table]
        if aside:
            tables = ", ".join(f"[{t}]" for t in aside)
            _note(
                f"{label}: scheme = {scheme!r}: the {tables} table{'s' if len(aside) > 1 else ''} "
                f"of the file {'are' if len(aside) > 1 else 'is'} set aside",
                notify,
            )
    return data


def _note(line: str, notify: Callable[[str], None] | None) -> None:
    """Pass a one-line note to ``notify``, or issue it as a :class:`UserWarning`."""
    if notify is not None:
        notify(line)
    else:
        warnings.warn(line, UserWarning, stacklevel=3)


def _indexed(part: str) -> tuple[str, int | None]:
    """``"cameras[1]"`` → ``("cameras", 1)``; ``"fx"`` → ``("fx", None)``."""
    name, bracket, rest = part.partition("[")
    if not bracket:
        return part, None
    if not rest.endswith("]") or not rest[:-1].isdigit():
        raise ScenarioError(f"--set: {quote(part)}: expected name[index] with a non-negative integer index")
    return name, int(rest[:-1])


def _child(node: Any, part: str, key: str, label: str) -> Any:
    """The table (or array item, ``name[i]``) ``part`` of ``node``, created when absent."""
    name, index = _indexed(part)
    child = node.setdefault(name, {} if index is None else [])
    if index is not None:
        if not isinstance(child, list) or index >= len(child):
            raise ScenarioError(f"{label}: --set {key}: {name} has no item [{index}]")
        child = child[index]
    if not isinstance(child, dict) and not (index is None and isinstance(child, list)):
        raise ScenarioError(f"{label}: --set {key}: {part} is not a table")
    return child


def _key_path(data: Any, err: Mapping[str, Any]) -> str:
    """Dotted key of a pydantic error, without the union tags pydantic inserts (a tag that is
    also a key of the table, as ``camera.mirror``, is dropped once: it is the model's name)."""
    loc = list(err["loc"])
    keep: list[str] = []
    node = data
    tag_dropped = False
    for i, part in enumerate(loc):
        if isinstance(node, dict) and not tag_dropped and node.get("model") == part and i < len(loc) - 1:
            tag_dropped = True  # the discriminated union's tag: camera.model's value
            continue
        if isinstance(node, dict) and part in node:
            node = node[part]
            keep.append(str(part))
            tag_dropped = False
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
            keep.append(f"[{part}]")
            tag_dropped = False
        elif i == len(loc) - 1 and err["type"] in ("missing", "extra_forbidden"):
            keep.append(str(part))
    return ".".join(keep).replace(".[", "[") or "(top level)"


def _model_at(data: Any, loc: list[Any]) -> type[BaseModel] | None:
    """The schema class of the table at ``loc`` (a pydantic error location, union tags
    included) in the raw table ``data``, or None when it cannot be told."""
    annotation: Any = Scenario
    node = data
    for part in loc:
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                return None
            annotation = _list_item(annotation)
            node = node[part]
            continue
        model = _table_class(annotation, node)
        if model is None:
            return None
        if isinstance(node, dict) and node.get("model") == part and annotation is not model:
            annotation = model  # the union's tag, as pydantic inserts it
            continue
        field = model.model_fields.get(str(part))
        if field is None:
            return None
        annotation = field.annotation
        node = node.get(part) if isinstance(node, dict) else None
    return _table_class(annotation, node)


def _list_item(annotation: Any) -> Any:
    """The item annotation of a ``list[…]`` annotation (``Optional`` and ``Annotated`` unwrapped)."""
    for candidate in (annotation, *typing.get_args(annotation)):
        while typing.get_origin(candidate) is typing.Annotated:
            candidate = typing.get_args(candidate)[0]
        if typing.get_origin(candidate) is list:
            return typing.get_args(candidate)[0]
    return None


def _table_class(annotation: Any, node: Any) -> type[BaseModel] | None:
    """The schema class a raw value ``node`` is validated as, for a field's ``annotation``
    (``Optional``, ``list[…]``, ``Annotated`` and discriminated unions unwrapped)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is list:
        return _table_class(args[0], node[0] if isinstance(node, list) and node else None)
    if typing.get_origin(annotation) is typing.Annotated:
        return _table_class(args[0], node)
    models = [c for a in args if (c := _table_class(a, node)) is not None]
    if len(models) > 1 and isinstance(node, dict):
        tagged = [m for m in models if typing.get_args(m.model_fields.get("model", _NO_FIELD).annotation)]
        for m in tagged:
            if node.get("model") in typing.get_args(m.model_fields["model"].annotation):
                return m
        return None
    return models[0] if len(models) == 1 else None


class _NoField:
    annotation = None


_NO_FIELD: Any = _NoField()


def _describe(err: Mapping[str, Any], data: Any = None) -> str:
    kind = err["type"]
    msg = err["msg"]
    if kind == "extra_forbidden":
        model = _model_at(data, list(err["loc"])[:-1])
        if model is None:
            return "unknown key"
        keys = list(model.model_fields)
        close = difflib.get_close_matches(str(err["loc"][-1]), keys, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        kind_of = ""
        if "model" in keys and isinstance(data, Mapping):
            tag = typing.get_args(model.model_fields["model"].annotation)
            kind_of = f" of a {tag[0]} camera" if tag else ""
        return _cap(f"unknown key ({hint}the keys{kind_of}: {', '.join(keys)})", 240)
    if kind == "missing":
        return "required key is missing"
    if kind == "union_tag_invalid":
        ctx = err.get("ctx", {})
        expected = [t.strip(" '") for t in str(ctx.get("expected_tags", "")).split(",")]
        return unknown_tag(str(ctx.get("discriminator", "")).strip("'"), ctx.get("tag"), expected)
    if kind == "value_error":
        msg = msg.removeprefix("Value error, ")
    got = err.get("input")
    if kind not in ("missing",) and not isinstance(got, dict):
        return f"{msg[0].lower()}{msg[1:]} (got {quote(got)})"
    return f"{msg[0].lower()}{msg[1:]}"


def validate(
    data: dict[str, Any], label: str, overridden: frozenset[str] = frozenset(), folder: Path | None = None
) -> Scenario:
    """Validate a raw scenario table; raise :class:`ScenarioError` naming every bad key, one line
    each (``LABEL, --set: KEY`` when the key is one of the ``overridden`` keys, not the file's).

    A camera table naming a ``file`` is first completed from it
    (:func:`~omniservo.scenarios.camera_files.resolve_camera_files`; relative paths from
    ``folder``, the scenario file's, or the current directory when None or for an override)."""
    data = resolve_camera_files(data, label, folder, overridden)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        problems: list[str] = []
        seen: set[str] = set()
        for err in exc.errors():
            key = _key_path(data, err)
            if err["type"] == "union_tag_invalid":  # the tag's own key: camera.model
                key = f"{key}.{str(err.get('ctx', {}).get('discriminator', '')).strip(chr(39))}"
            if key in seen:  # another branch of a union: the first says what was expected
                continue
            seen.add(key)
            where = f"{label}, --set" if key in overridden else label  # the override's key, not the file's
            problems.append(" ".join(f"{where}: {key}: {_describe(err, data)}".split()))
        raise ScenarioError(problems_message(problems), problems, label) from None


def _check_rotation_vectors(scenario: Scenario, label: str) -> None:
    """Refuse a θu given in radians whose norm exceeds π: degrees typed as radians
    (``thetau = [10, -15, 35]``) would otherwise pass as some other rotation."""
    poses: list[tuple[str, Any]] = [("desired", scenario.desired), ("initial", scenario.initial)]
    if scenario.target.pattern is not None:
        poses.append(("target.pattern", scenario.target.pattern))
    cameras = getattr(scenario.camera, "cameras", None) or []
    poses += [(f"camera.cameras[{i}]", cam) for i, cam in enumerate(cameras)]
    if scenario.robot is not None:
        robot = scenario.robot
        names = ("base", "mount", "camera_pose", "target_mount")
        poses += [(f"robot.{name}", getattr(robot, name)) for name in names]
    for where, pose in poses:
        if pose is not None and pose.thetau is not None and math.hypot(*pose.thetau) > math.pi + 1e-9:
            raise ScenarioError(
                f"{label}: {where}.thetau: ‖θu‖ = {math.hypot(*pose.thetau):.4g} rad is more than π "
                "(a rotation vector in radians); for degrees use thetau_deg"
            )


def load_scenario(
    name_or_path: str | Path,
    overrides: list[str] | None = None,
    notify: Callable[[str], None] | None = None,
) -> Scenario:
    """Read and validate a built-in scenario (by name) or a TOML file (by path).

    ``overrides`` are ``table.key=value`` strings applied before validation (CLI ``--set``;
    see :func:`apply_overrides`). ``notify(line)`` receives the one-line notes of the
    overrides (tables set aside by a change of scheme); without it they are issued as
    :class:`UserWarning`.
    """
    if overrides is not None and (
        isinstance(overrides, str) or not all(isinstance(item, str) for item in overrides)
    ):
        raise ScenarioError("overrides: expected a list of 'table.key=value' strings (as --set)")
    data, label = read_raw(name_or_path)
    data = apply_overrides(data, overrides or [], label, notify)
    overridden = frozenset(item.partition("=")[0].strip() for item in overrides or [])
    builtin = label == f"{name_or_path}{_BUILTIN_MARK}"
    folder = None if builtin else Path(name_or_path).absolute().parent  # of relative camera files
    scenario = validate(data, label, overridden, folder)
    _check_rotation_vectors(scenario, label)
    try:
        build_camera(scenario.camera)  # the camera's own checks (mirror geometry, rig poses)
    except ValueError as exc:
        raise ScenarioError(
            f"{label}: camera.{exc}" if scenario.camera.model == "rig" else f"{label}: camera: {exc}"
        ) from None
    translation = (scenario.invariants or InvariantsCfg()).translation_feature
    key = "target.random.count" if scenario.target.random is not None else "target"
    try:
        limits.check_points(scenario.scheme, declared_points(scenario.target), translation, key)
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    try:
        n_points = len(target_points(scenario.target))
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    if scenario.scheme in ("ibvs-points", "ibvs-sphere", "invariants") and n_points < 3:
        raise ScenarioError(f"{label}: target.points: {scenario.scheme} needs at least 3 points")
    if scenario.scheme == "homography" and n_points < 4:
        raise ScenarioError(f"{label}: target.points: the homography needs at least 4 points")
    if scenario.robot is not None:
        from omniservo.robots.run import check_robot

        check_robot(scenario, label)
    if scenario.scheme in ("2.5d", "pbvs") and n_points < 4:
        raise ScenarioError(f"{label}: target.points: {scenario.scheme} needs at least 4 points")
    try:
        check_plane(scenario, lambda line: _note(f"{label}: {line}", notify))
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    return scenario


def to_toml(scenario: Scenario) -> str:
    """The resolved scenario (defaults filled in) as TOML text: a table's scalars and arrays
    first, each array on one line (an array of arrays longer than a line: one item per line),
    then its sub-tables; ``model`` first in a camera table. Reading it back gives the same
    scenario."""
    data = scenario.model_dump(mode="python", exclude_none=True)
    lines: list[str] = []
    _emit_table(clean_floats(data), [], lines, array_item=False)
    return "\n".join(lines).lstrip("\n") + "\n"


def clean_floats(node: Any) -> Any:
    """``node`` with integral floats as floats (``1.0``, not ``1``), recursively."""
    if isinstance(node, dict):
        return {k: clean_floats(v) for k, v in node.items()}
    if isinstance(node, list):
        return [clean_floats(v) for v in node]
    if isinstance(node, float) and math.isfinite(node) and node == int(node) and abs(node) < 1e15:
        return float(node)
    return node


def _is_table_array(value: Any) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def _emit_table(table: dict[str, Any], path: list[str], lines: list[str], array_item: bool) -> None:
    """Append ``table`` at ``path`` to ``lines`` (a header, its values, then its sub-tables)."""
    keys = sorted(table, key=lambda k: k != "model")
    plain = [k for k in keys if not isinstance(table[k], dict) and not _is_table_array(table[k])]
    if path and (plain or array_item or len(plain) == len(keys)):
        name = ".".join(_toml_key(p) for p in path)
        lines += ["", f"[[{name}]]" if array_item else f"[{name}]"]
    lines += [f"{_toml_key(k)} = {_toml_value(table[k])}" for k in plain]
    for k in keys:
        value = table[k]
        if isinstance(value, dict):
            _emit_table(value, [*path, k], lines, array_item=False)
        elif _is_table_array(value):
            for item in value:
                _emit_table(item, [*path, k], lines, array_item=True)


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() and key.isascii() else _toml_value(key)


def _toml_value(value: Any) -> str:
    """One value as inline TOML."""
    if isinstance(value, list):
        items = [_toml_value(v) for v in value]
        inline = "[" + ", ".join(items) + "]"
        if len(inline) <= 96 or not all(isinstance(v, list) for v in value):
            return inline
        return "[\n" + "".join(f"    {item},\n" for item in items) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    return tomli_w.dumps({"v": value})[4:].rstrip("\n")
