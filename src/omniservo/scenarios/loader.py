"""Finding, reading, overriding and validating scenario files.

``load_scenario("ibvs-perspective")`` reads a built-in scenario shipped in
``omniservo/scenarios/builtin/``; any other string is a path to a TOML file. Every failure is
a :class:`~omniservo.errors.ScenarioError` whose message names the file and the key.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import ValidationError

from omniservo.errors import ScenarioError
from omniservo.scenarios import limits
from omniservo.scenarios.build import build_camera, check_plane, declared_points, target_points
from omniservo.scenarios.limits import quote
from omniservo.scenarios.schema import InvariantsCfg, Scenario

_BUILTIN = "omniservo.scenarios.builtin"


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
        label = f"{text} (built-in)"
        raw = resources.files(_BUILTIN).joinpath(f"{text}.toml").read_text(encoding="utf-8")
    else:
        label = text
        if not path.exists():
            hint = ", ".join(builtin_names())
            hint = hint if len(hint) <= 120 else f"{len(builtin_names())} of them: `omniservo list`"
            raise ScenarioError(
                f"{_cap(text, 120)}: no such file, and not a built-in scenario (built-ins: {hint})"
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


def apply_overrides(data: dict[str, Any], overrides: list[str], label: str) -> dict[str, Any]:
    """Apply ``table.key=value`` overrides to a raw scenario table (returns a new dict)."""
    data = copy.deepcopy(data)
    for item in overrides:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(
                f"--set {quote(item)}: expected table.key=value, e.g. simulation.noise_px=0.5"
            )
        parts = key.split(".")
        node: Any = data
        for part in parts[:-1]:
            node = _child(node, part, key, label)
        name, index = _indexed(parts[-1])
        if index is None:
            node[name] = _parse_value(value.strip(), key, label)
        else:
            _child(node, name, key, label)[index] = _parse_value(value.strip(), key, label)
    return data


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
    """Dotted key of a pydantic error, without the union tags pydantic inserts."""
    loc = list(err["loc"])
    keep: list[str] = []
    node = data
    for i, part in enumerate(loc):
        if isinstance(node, dict) and part in node:
            node = node[part]
            keep.append(str(part))
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            node = node[part]
            keep.append(f"[{part}]")
        elif i == len(loc) - 1 and err["type"] in ("missing", "extra_forbidden"):
            keep.append(str(part))
    return ".".join(keep).replace(".[", "[") or "(top level)"


def _describe(err: Mapping[str, Any]) -> str:
    kind = err["type"]
    msg = err["msg"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key is missing"
    if kind == "value_error":
        msg = msg.removeprefix("Value error, ")
    got = err.get("input")
    if kind not in ("missing",) and not isinstance(got, dict):
        return f"{msg[0].lower()}{msg[1:]} (got {quote(got)})"
    return f"{msg[0].lower()}{msg[1:]}"


def validate(data: dict[str, Any], label: str) -> Scenario:
    """Validate a raw scenario table; raise :class:`ScenarioError` naming the first bad key."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        first = errors[0]
        more = (
            f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
            if len(errors) > 1
            else ""
        )
        raise ScenarioError(f"{label}: {_key_path(data, first)}: {_describe(first)}{more}") from None


def load_scenario(name_or_path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read and validate a built-in scenario (by name) or a TOML file (by path).

    ``overrides`` are ``table.key=value`` strings applied before validation (CLI ``--set``).
    """
    if overrides is not None and (
        isinstance(overrides, str) or not all(isinstance(item, str) for item in overrides)
    ):
        raise ScenarioError("overrides: expected a list of 'table.key=value' strings (as --set)")
    data, label = read_raw(name_or_path)
    data = apply_overrides(data, overrides or [], label)
    scenario = validate(data, label)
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
        check_plane(scenario)
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    return scenario


def to_toml(scenario: Scenario) -> str:
    """The resolved scenario (defaults filled in) as TOML text."""
    data = scenario.model_dump(mode="python", exclude_none=True)

    def clean(node: Any) -> Any:
        if isinstance(node, dict):
            return {k: clean(v) for k, v in node.items()}
        if isinstance(node, list):
            return [clean(v) for v in node]
        if isinstance(node, float) and math.isfinite(node) and node == int(node) and abs(node) < 1e15:
            return float(node)
        return node

    return tomli_w.dumps(clean(data))
