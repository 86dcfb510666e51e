"""The state file of a sweep, ``DIR/sweep.json``: the resolved scenario and variants, the
seed, the package version, the chunk layout, the fingerprint and the chunks done so far.

It is rewritten atomically after every finished chunk; the chunk files themselves are the
truth about what is done (:func:`omniservo.sweeps.dataset.finished`), the list here a record
for people and tools. A folder is a sweep's when it holds this file with ``format`` =
:data:`FORMAT`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from omniservo.atomic import atomic_write_text
from omniservo.errors import OmniservoError
from omniservo.sweeps.plan import SweepPlan

STATE = "sweep.json"
FORMAT = "omniservo-sweep/1"


class StateError(OmniservoError):
    """A folder that is not (or not this) sweep's."""


def state_path(out: Path) -> Path:
    return Path(out) / STATE


def read_state(out: Path) -> dict[str, Any] | None:
    """The state of the sweep in ``out`` (None when ``out`` holds no ``sweep.json``)."""
    path = state_path(out)
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise StateError(f"{path}: not a readable sweep state file ({exc.__class__.__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise StateError(f"{path}: not an omniservo sweep state file (format {FORMAT} expected)")
    return data


def write_state(out: Path, plan: SweepPlan, done: list[int], complete: bool) -> None:
    """Record ``plan`` and the chunks ``done`` (sorted) in ``out/sweep.json``."""
    data = {
        "format": FORMAT,
        "fingerprint": plan.fingerprint,
        "name": plan.base.name,
        "chunks": plan.chunks,
        "complete": complete,
        "done": sorted(done),
        **plan.description(),
    }
    atomic_write_text(state_path(out), json.dumps(data, indent=1, ensure_ascii=False) + "\n")


def check_folder(out: Path, plan: SweepPlan, force: bool) -> bool:
    """Whether ``out`` may hold ``plan``'s results; True when it holds a previous run of the
    same sweep (resume). Refused with a one-line :class:`StateError`: a folder of another
    sweep or a changed scenario (unless ``force``: its results are discarded), a non-empty
    folder that is no sweep's (unless ``force``), a path that is not a folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StateError(f"{out}: exists and is not a folder")
    if not out.exists() or not any(out.iterdir()):
        return False
    state = read_state(out)
    if state is None:
        if not force:
            raise StateError(
                f"{out}: not empty and not a sweep folder (no {STATE}); choose another --out or --force"
            )
        return False
    if state.get("fingerprint") == plan.fingerprint:
        return True
    if not force:
        raise StateError(
            f"{out}: holds another sweep ({_difference(state, plan)}: {state.get('name')!r}); rerun with "
            "the same scenario and options to resume, or --force to discard its results"
        )
    return False


_ITEMS = {
    "trials": "the number of trials differs",
    "chunk": "the chunk size differs",
    "seed": "the seed differs",
    "variants": "the variants differ",
    "scenario": "the scenario differs",
    "version": "the package version differs",
}


def _difference(state: dict[str, Any], plan: SweepPlan) -> str:
    """What differs first between the recorded sweep and ``plan``."""
    new = json.loads(json.dumps(plan.description()))

    def key(item: str, data: dict[str, Any]) -> Any:
        if item == "variants":
            return [(v.get("label"), v.get("overrides")) for v in data.get("variants") or []]
        return data.get(item)

    for item, what in _ITEMS.items():
        if key(item, state) != key(item, new):
            return what
    return "the fingerprint differs"
