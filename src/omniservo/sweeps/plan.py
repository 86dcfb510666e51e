"""What a sweep runs: the resolved scenario, its variants and the chunks of trials.

A :class:`SweepPlan` is built once by the driver (every variant validated before anything
runs) and sent to the workers with each chunk. Its ``fingerprint`` names everything the results
depend on; a folder holding results of another fingerprint is another sweep.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from importlib import metadata
from pathlib import PurePath
from typing import Any

from omniservo.errors import ScenarioError
from omniservo.runner import max_batch
from omniservo.scenarios.build import build_camera
from omniservo.scenarios.limits import BATCH_BUDGET_BYTES, quote
from omniservo.scenarios.loader import apply_overrides, load_scenario, validate
from omniservo.scenarios.schema import Scenario
from omniservo.scenarios.sweep_schema import MAX_CHUNKS, SweepVariantCfg, check_variant_name

BASE_LABEL = "base"
"""The label of the scenario run as it is (no variant)."""
FIXED_TABLES = ("sweep", "desired")
"""Tables a variant may not change: every variant runs from the same initial poses."""


def package_version() -> str:
    """The installed omniservo version (``unknown`` when not installed)."""
    try:
        return metadata.version("omniservo")
    except metadata.PackageNotFoundError:
        return "unknown"


_NAMED = re.compile(r"([^\W\d_][\w-]*)=(?=\s*$|\s*[A-Za-z_][\w-]*(?:\[\d+\])?(?:\.[\w-]+(?:\[\d+\])?)*\s*=)")
"""``NAME=`` at the start of a ``--variant`` text: a name (no dot) followed by ``=`` and either
nothing (the scenario as it is) or an override ``key=…``. A bare set never matches: its first
``=`` follows a key and is followed by a TOML value, which never starts with ``key=``."""


def parse_variant(text: str) -> tuple[str | None, str]:
    """A ``--variant`` text as its name (None when unnamed) and its ``table.key=value[,…]``
    sets: ``NAME=SET`` when it starts with a name (letters, digits, ``_``, ``-``; no dot) and
    ``=`` followed by nothing or by ``key=``; otherwise the whole text is the sets
    (``scheme="homography"``, ``control.gain=2``)."""
    m = _NAMED.match(text.strip())
    if m is None:
        return None, text
    return m.group(1), text.strip()[m.end() :]


def default_name(label: str, scheme: str) -> str:
    """The name of an unnamed variant: ``SCHEME (base)`` for the scenario as it is (label
    :data:`BASE_LABEL`), else its label (the sets' text)."""
    return f"{scheme} (base)" if label == BASE_LABEL else label


@dataclass(frozen=True)
class Variant:
    """One compared variant: its ``label`` (the sets' text, :data:`BASE_LABEL` for none: the
    ``variant`` column), its ``name`` (given, or :func:`default_name`; the ``variant_name``
    column), whether the name was ``given``, its ``overrides`` and the resolved scenario."""

    label: str
    overrides: tuple[str, ...]
    scenario: Scenario
    name: str = ""
    given: bool = False


@dataclass(frozen=True)
class SweepPlan:
    """The resolved ``base`` scenario (its ``[sweep]`` table complete), the ``variants`` run on
    every trial, ``trials`` in chunks of ``chunk``, and the package ``version``."""

    base: Scenario
    variants: tuple[Variant, ...]
    trials: int
    chunk: int
    version: str

    @property
    def chunks(self) -> int:
        """The number of chunks."""
        return -(-self.trials // self.chunk)

    def trial_range(self, c: int) -> range:
        """The trials of chunk ``c``."""
        return range(c * self.chunk, min((c + 1) * self.chunk, self.trials))

    def description(self) -> dict[str, Any]:
        """What the results depend on, as JSON-ready data (recorded in ``sweep.json``)."""
        return {
            "scenario": self.base.model_dump(mode="json"),
            "variants": [
                {
                    "label": v.label,
                    **({"name": v.name} if v.given else {}),
                    "overrides": list(v.overrides),
                    "scenario": v.scenario.model_dump(mode="json"),
                }
                for v in self.variants
            ],
            "trials": self.trials,
            "chunk": self.chunk,
            "seed": self.seed,
            "version": self.version,
        }

    @property
    def seed(self) -> int:
        assert self.base.sweep is not None  # made so by make_plan
        return self.base.sweep.seed

    @property
    def fingerprint(self) -> str:
        """SHA-256 of :meth:`description` (:func:`fingerprint_of`)."""
        return fingerprint_of(self.description())


def fingerprint_of(description: dict[str, Any]) -> str:
    """SHA-256 of a sweep's description as canonical JSON (sorted keys, no spaces): the same
    for the plan's and for the one read back from ``sweep.json``."""
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def split_variant(text: str) -> tuple[str, ...]:
    """``table.key=value[,table.key=value…]`` as its overrides; commas inside quotes, brackets
    or braces (TOML arrays and inline tables) do not split."""
    parts: list[str] = []
    depth, quote_char, start = 0, "", 0
    for i, c in enumerate(text):
        if quote_char:
            quote_char = "" if c == quote_char else quote_char
        elif c in "\"'":
            quote_char = c
        elif c in "[{":
            depth += 1
        elif c in "]}":
            depth -= 1
        elif c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return tuple(p.strip() for p in parts if p.strip())


def _resolve(scenario: Scenario | str | PurePath, overrides: list[str]) -> Scenario:
    """The scenario with ``overrides`` applied and validated (as ``--set``)."""
    if isinstance(scenario, (str, PurePath)):
        return load_scenario(str(scenario), overrides)
    if not isinstance(scenario, Scenario):
        raise TypeError(
            f"scenario: expected a Scenario, a built-in name or a TOML path, got {type(scenario).__name__}"
        )
    if not overrides:
        return scenario
    data = apply_overrides(scenario.model_dump(mode="python", exclude_none=True), overrides, scenario.name)
    resolved = validate(data, scenario.name)
    try:
        build_camera(resolved.camera)
    except ValueError as exc:
        raise ScenarioError(f"{scenario.name}: camera: {exc}") from None
    return resolved


def make_plan(
    scenario: Scenario | str | PurePath,
    overrides: list[str] | None = None,
    variants: list[str] | None = None,
    trials: int | None = None,
    chunk: int | None = None,
) -> SweepPlan:
    """Resolve a sweep: the scenario (``overrides`` as ``--set``; ``trials``/``chunk`` replace
    the ``[sweep]`` table's), and every variant (default: the table's ``variants``, else the
    scenario as it is). Raises :class:`ScenarioError` naming the first problem."""
    extra = list(overrides or [])
    for key, value in (("trials", trials), ("chunk", chunk)):
        if value is not None:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ScenarioError(f"--{key}: expected a positive integer, got {quote(value)}")
            extra.append(f"sweep.{key}={value}")
    base = _resolve(scenario, extra)
    cfg = base.sweep
    if cfg is None:
        raise ScenarioError(
            f"{base.name}: sweep: the scenario has no [sweep] table (add one, or --set sweep.trials=… "
            "and sweep.rotation_deg=[min, max])"
        )
    if base.imaging is not None and base.imaging.enabled:
        raise ScenarioError(f"{base.name}: sweep: a run from images simulates one trial at a time")
    chunks = -(-cfg.count // cfg.chunk)
    if chunks > MAX_CHUNKS:
        raise ScenarioError(
            f"{base.name}: sweep.chunk: {cfg.count} trials in chunks of {cfg.chunk} make {chunks} chunks "
            f"(one file each), above the limit of {MAX_CHUNKS}; use --chunk {-(-cfg.count // MAX_CHUNKS)} "
            "or more"
        )
    given = _variant_texts(variants, cfg.variants, base.name)
    resolved: list[Variant] = []
    for where, name, text in given:
        parts = split_variant(text)
        for part in parts:
            table = part.partition("=")[0].strip().split(".")[0]
            if table in FIXED_TABLES:
                raise ScenarioError(
                    f"{where}: {table}.* is shared by every variant (same initial poses); "
                    "change it in the scenario"
                )
        label = ",".join(parts) or BASE_LABEL
        same = next((v for v in resolved if v.label == label), None)
        if same is not None:
            raise ScenarioError(f"{where}: the same sets as the variant {quote(same.name)} (given twice)")
        try:
            sc = _resolve(base, list(parts))
            _check_runs(sc, min(cfg.chunk, cfg.count))
        except ScenarioError as exc:
            if not parts:
                raise
            problems = [f"{where}: {p}" for p in exc.problems]
            raise ScenarioError(f"{where}: {exc}", problems, f"{where}: {exc.label}") from None
        shown = name if name is not None else default_name(label, sc.scheme)
        if any(v.name == shown for v in resolved):
            raise ScenarioError(f"{where}: the name {quote(shown)} is given to two variants")
        resolved.append(Variant(label, parts, sc, shown, name is not None))
    return SweepPlan(base, tuple(resolved), cfg.count, cfg.chunk, package_version())


def _variant_texts(
    cli: list[str] | None, table: list[str | SweepVariantCfg], scenario: str
) -> list[tuple[str, str | None, str]]:
    """Each variant to run as ``(where, name, sets)``: the ``--variant`` texts (``NAME=SET`` or
    a bare ``SET``, :func:`parse_variant`) when given, else the ``[sweep]`` table's, else the
    scenario as it is; ``where`` names the option or the key in error messages."""
    out: list[tuple[str, str | None, str]] = []
    if cli:
        for text in cli:
            if not isinstance(text, str):
                raise ScenarioError(f"--variant: expected [NAME=]table.key=value[,…] text, got {quote(text)}")
            name, sets = parse_variant(text)
            if name is not None:
                try:
                    check_variant_name(name)
                except ValueError as exc:
                    raise ScenarioError(f"--variant {quote(text)}: {exc}") from None
            out.append((f"--variant {quote(text)}", name, sets))
        return out
    for i, item in enumerate(table):
        where = f"{scenario}: sweep.variants[{i}]"
        if isinstance(item, SweepVariantCfg):
            out.append((f"{where} ({quote(item.name)})", item.name, item.set))
        else:
            out.append((f"{where} {quote(item)}", None, item))
    return out or [("the scenario", None, "")]


def _check_runs(scenario: Scenario, batch: int) -> None:
    """Refuse a variant a sweep cannot run, before anything is written: a ``[robot]`` (a sweep
    draws camera poses, a robot starts from joint positions), a run from images (one trial at
    a time), or chunks of ``batch`` trials above what one outcome-only batch of it admits."""
    if scenario.robot is not None:
        raise ScenarioError(
            f"{scenario.name}: robot: a sweep draws initial camera poses, a [robot] scenario starts "
            "from joint positions (robot.q0); sweeps of robots are not supported"
        )
    if scenario.imaging is not None and scenario.imaging.enabled:
        raise ScenarioError(
            f"{scenario.name}: imaging.enabled: a run from images simulates one trial at a time"
        )
    most = max_batch(scenario, "final")
    if batch > most:
        raise ScenarioError(
            f"{scenario.name}: sweep.chunk: a chunk runs {batch} trials at once, above the {most} that "
            f"fit the working-memory budget of {BATCH_BUDGET_BYTES / 2**30:g} GiB per iteration; "
            f"use --chunk {most} or less"
        )
