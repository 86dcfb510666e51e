"""The state file of a sweep, ``DIR/sweep.json``: the resolved scenario and variants, the
seed, the package version, the chunk layout, the fingerprint, and whether the sweep is
complete.

It is written (atomically) when a run starts and when it has finished every chunk, never per
chunk: the chunks done are in the ledger (:mod:`omniservo.sweeps.ledger`). A folder is a
sweep's when it holds this file with ``format`` = :data:`FORMAT`. Reading it validates every
key by a schema, checks that the chunk count follows from ``trials`` and ``chunk``, and that
the fingerprint is the one of the recorded scenario, variants and layout (so an edited file is
refused, naming the key).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from omniservo.atomic import atomic_write_text
from omniservo.errors import OmniservoError
from omniservo.rundir import LOCK_NAME, STAGING_PREFIX
from omniservo.scenarios.limits import quote
from omniservo.sweeps.plan import SweepPlan, default_name, fingerprint_of

STATE = "sweep.json"
FORMAT = "omniservo-sweep/2"
"""The state format; ``omniservo-sweep/1`` (a list of chunks done, no checksums) is refused."""


class StateError(OmniservoError):
    """A folder that is not (or not this) sweep's."""


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class VariantState(_Record):
    label: str = Field(min_length=1)
    name: str | None = Field(default=None, min_length=1)
    """The given name (absent in sweeps of unnamed variants, and in those written before names)."""
    overrides: list[str]
    scenario: dict[str, Any]

    @property
    def shown(self) -> str:
        """The variant's name: the given one, else :func:`~omniservo.sweeps.plan.default_name`."""
        return self.name or default_name(self.label, str(self.scenario.get("scheme", "")))


class SweepState(_Record):
    """The validated contents of ``sweep.json``."""

    format: Literal["omniservo-sweep/2"]
    fingerprint: str = Field(pattern=r"^[0-9a-f]{64}$")
    name: str
    chunks: int = Field(ge=1)
    complete: bool
    scenario: dict[str, Any]
    variants: list[VariantState] = Field(min_length=1)
    trials: int = Field(ge=1)
    chunk: int = Field(ge=1)
    seed: int
    version: str

    @property
    def labels(self) -> list[str]:
        """The variants' labels, in order."""
        return [v.label for v in self.variants]

    @property
    def names(self) -> dict[str, str]:
        """Each variant's name by its label."""
        return {v.label: v.shown for v in self.variants}


_DESCRIPTION = ("scenario", "variants", "trials", "chunk", "seed", "version")
"""The keys of :meth:`SweepPlan.description`, from which the fingerprint is computed."""


def state_path(out: Path) -> Path:
    return Path(out) / STATE


def _validate(path: Path, data: Any) -> SweepState:
    """``data`` (read from ``path``) as a :class:`SweepState`, or :class:`StateError` naming
    the first wrong key."""
    if not isinstance(data, dict) or data.get("format") not in (FORMAT, "omniservo-sweep/1"):
        raise StateError(f"{path}: not an omniservo sweep state file (format {FORMAT} expected)")
    if data["format"] != FORMAT:
        raise StateError(
            f"{path}: written by an earlier omniservo (format {data['format']}, no chunk checksums); "
            "rerun its sweep with --force to recompute it"
        )
    try:
        state = SweepState.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"][:1].lower() + err["msg"][1:]
        raise StateError(f"{path}: {key}: {msg}") from None
    if state.chunks != -(-state.trials // state.chunk):
        raise StateError(
            f"{path}: chunks: {state.chunks} does not follow from trials = {state.trials} in chunks "
            f"of {state.chunk}"
        )
    if state.name != state.scenario.get("name"):
        raise StateError(f"{path}: name: {quote(state.name)} is not the recorded scenario's name")
    if fingerprint_of({k: data[k] for k in _DESCRIPTION}) != state.fingerprint:
        raise StateError(
            f"{path}: fingerprint: does not match the recorded scenario, variants and layout "
            "(the file was edited)"
        )
    return state


def read_state(out: Path) -> SweepState | None:
    """The validated state of the sweep in ``out`` (None when ``out`` holds no ``sweep.json``);
    :class:`StateError` naming the file and the key when it is not a valid one."""
    path = state_path(out)
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise StateError(f"{path}: not a readable sweep state file ({exc.__class__.__name__})") from None
    return _validate(path, data)


def write_state(out: Path, plan: SweepPlan, complete: bool) -> None:
    """Record ``plan`` in ``out/sweep.json``, and whether every chunk is done."""
    data = {
        "format": FORMAT,
        "fingerprint": plan.fingerprint,
        "name": plan.base.name,
        "chunks": plan.chunks,
        "complete": complete,
        **plan.description(),
    }
    atomic_write_text(state_path(out), json.dumps(data, indent=1, ensure_ascii=False) + "\n")


def _ours(name: str) -> bool:
    """Whether ``name`` is the folder lock's (held by this run while it checks the folder)."""
    return name == LOCK_NAME or name.startswith(STAGING_PREFIX)


def check_folder(out: Path, plan: SweepPlan, force: bool) -> bool:
    """Whether ``out`` may hold ``plan``'s results; True when it holds a previous run of the
    same sweep (resume). Refused with a one-line :class:`StateError`: a folder of another
    sweep, a changed scenario or an invalid ``sweep.json`` (unless ``force``: its results are
    discarded), a non-empty folder that is no sweep's (unless ``force``), a path that is not a
    folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StateError(f"{out}: exists and is not a folder")
    if not out.exists() or not any(not _ours(e.name) for e in out.iterdir()):
        return False
    try:
        state = read_state(out)
    except StateError:
        if force:
            return False
        raise
    if state is None:
        if not force:
            raise StateError(
                f"{out}: not empty and not a sweep folder (no {STATE}); choose another --out or --force"
            )
        return False
    if state.fingerprint == plan.fingerprint:
        return True
    if force:
        return False
    if state.complete:
        raise StateError(
            f"{out}: holds another sweep ({_difference(state, plan)}), complete; choose another "
            "--out, or --force to discard its results"
        )
    raise StateError(
        f"{out}: holds another sweep ({_difference(state, plan)}), unfinished; resume it with its "
        "own scenario and options, or --force to discard its results"
    )


_ITEMS = {
    "trials": "the number of trials",
    "chunk": "the chunk size",
    "seed": "the seed",
    "variants": "the variants",
    "scenario": "the scenario",
    "version": "the package version",
}


def _first_difference(old: Any, new: Any, key: str) -> tuple[str, Any, Any] | None:
    """The first key (dotted path under ``key``) where ``old`` and ``new`` differ, with both
    values (a missing one as None), or None when they are equal."""
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new), key=str):
            found = _first_difference(old.get(k), new.get(k), f"{key}.{k}" if key else str(k))
            if found is not None:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            found = _first_difference(a, b, f"{key}[{i}]")
            if found is not None:
                return found
        return None
    return None if old == new else (key, old, new)


def _difference(state: SweepState, plan: SweepPlan) -> str:
    """What differs first between the recorded sweep and ``plan``, with both values."""
    recorded = state.model_dump(mode="json")
    new = json.loads(json.dumps(plan.description()))
    for item, what in _ITEMS.items():
        old_value, new_value = recorded.get(item), new.get(item)
        if item == "variants":
            old_value = [v["label"] for v in old_value or []]
            new_value = [v["label"] for v in new_value or []]
        if item == "scenario":
            found = _first_difference(old_value, new_value, "")
            if found is not None:
                key, a, b = found
                return f"{what} differs at {key}: {quote(a)} there, {quote(b)} now"
        elif old_value != new_value:
            return f"{what} differs: {quote(old_value)} there, {quote(new_value)} now"
    return "the variants' scenarios differ"
