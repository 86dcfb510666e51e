"""Shared machinery of the fuzz and fault suites: profiles, the in-process CLI run with a time and
memory budget, the checks every outcome must pass, and the tally of outcomes.

Profiles: ``OMNISERVO_FUZZ=ci`` (default; derandomised, so CI is reproducible) or ``deep`` (many
more examples, random). ``OMNISERVO_FUZZ_SURVEY=FILE`` turns the fuzz tests into a survey: every
example is classified and appended to ``FILE`` (one JSON line each) instead of stopping at the
first bad one, so a report can count tried / handled / bad per category.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import resource
import signal
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, settings
from typer.testing import CliRunner

PROFILE = os.environ.get("OMNISERVO_FUZZ", "ci")
SURVEY = os.environ.get("OMNISERVO_FUZZ_SURVEY")

EXAMPLE_SECONDS = 20.0
"""Wall-clock budget of one fuzz example (s): beyond it the example is a hang."""

EXAMPLE_MEMORY = 4 << 30
"""Address space one in-process example may grow by (bytes) before allocations fail."""

MESSAGE_LIMIT = 300
"""Longest acceptable error message (characters, on one line)."""

_SUPPRESS = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]
settings.register_profile(
    "ci", max_examples=32, derandomize=True, deadline=None, suppress_health_check=_SUPPRESS, database=None
)
settings.register_profile("deep", max_examples=400, deadline=None, suppress_health_check=_SUPPRESS)
if PROFILE not in ("ci", "deep"):
    raise RuntimeError(f"OMNISERVO_FUZZ: expected ci or deep, got {PROFILE!r}")
FUZZ = settings.get_profile(PROFILE)
"""The active profile's settings; decorate each fuzz test with ``@FUZZ`` (or ``settings(FUZZ, …)``)."""


class HangError(Exception):
    """An example ran past :data:`EXAMPLE_SECONDS`."""


@contextlib.contextmanager
def budget(seconds: float = EXAMPLE_SECONDS, memory: int = EXAMPLE_MEMORY) -> Iterator[None]:
    """Raise :class:`HangError` in the main thread after ``seconds`` and cap the address space at the
    current size + ``memory`` bytes for the duration (compiled loops are interrupted only when
    they return to Python; the caller measures the wall time as well)."""

    def alarm(_signum: int, _frame: object) -> None:
        raise HangError(f"over {seconds:g} s")

    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as fh:
        size = int(fh.read().split()[0]) * resource.getpagesize()
    limit = size + memory if hard == resource.RLIM_INFINITY else min(hard, size + memory)
    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@dataclass
class CliOutcome:
    """What one in-process ``omniservo`` command did."""

    exit_code: int
    stdout: str
    stderr: str
    seconds: float
    exception: BaseException | None = None
    where: str = ""  # "file:line in function" of the innermost omniservo frame of an exception


def innermost(exc: BaseException) -> str:
    """``module.py:line in function`` of the innermost frame under ``src/omniservo`` (else the last)."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if "/omniservo/" in f.filename and "/tests/" not in f.filename]
    f = (ours or frames or [None])[-1]
    if f is None:
        return "?"
    path = f.filename.split("/src/")[-1]
    return f"{path}:{f.lineno} in {f.name}"


def run_cli(args: list[str], seconds: float = EXAMPLE_SECONDS) -> CliOutcome:
    """Run ``omniservo ARGS`` in this process (``typer.testing.CliRunner``) within :func:`budget`."""
    from omniservo.cli import app

    runner = CliRunner()
    t0 = time.perf_counter()
    try:
        with budget(seconds):
            r = runner.invoke(app, args, catch_exceptions=True)
    except HangError as exc:  # raised outside the runner's own handler
        return CliOutcome(1, "", "", time.perf_counter() - t0, exc, innermost(exc))
    elapsed = time.perf_counter() - t0
    exc = r.exception if r.exception is not None and not isinstance(r.exception, SystemExit) else None
    if exc is not None and r.exc_info is not None:
        exc = r.exc_info[1]
    return CliOutcome(r.exit_code, r.stdout, r.stderr, elapsed, exc, "" if exc is None else innermost(exc))


def message_problem(text: str, names: list[str]) -> str | None:
    """Why ``text`` (an error's stderr, or message) is not an acceptable error message, or None.

    Acceptable: one non-empty line of at most :data:`MESSAGE_LIMIT` characters that mentions at
    least one of ``names`` (the file, a key); or, for a scenario with several problems, one such
    ``error: …`` line per problem."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        return "empty error message"
    if len(lines) > 1 and not all(ln.startswith("error: ") for ln in lines):
        return f"multi-line error message ({len(lines)} lines)"
    for line in lines:
        if len(line) > MESSAGE_LIMIT:
            return f"error message of {len(line)} characters"
        if names and not any(n and n in line for n in names):
            return "error message names neither the file nor a key"
    return None


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite JSON constant {token}")


def nonfinite_in(folder: Path) -> str | None:
    """The first non-finite number in ``trajectory.csv`` / ``result.json`` of ``folder``, or None."""
    csv_path, json_path = folder / "trajectory.csv", folder / "result.json"
    if json_path.exists():
        try:
            json.loads(json_path.read_text(), parse_constant=_reject_constant)
        except ValueError as exc:
            return f"result.json: {exc}"
    if csv_path.exists():
        for i, line in enumerate(csv_path.read_text().splitlines()[1:], start=2):
            for cell in line.split(","):
                try:
                    value = float(cell)
                except ValueError:
                    continue
                if not math.isfinite(value):
                    return f"trajectory.csv line {i}: {cell}"
    return None


def listed_files(summary: dict[str, Any]) -> list[str]:
    """File names a ``result.json`` lists as the run's outputs (any list of names under a key
    such as ``files``/``outputs``/``written``; none if the format lists none)."""
    out: list[str] = []
    for key in ("files", "outputs", "written"):
        value = summary.get(key)
        if isinstance(value, list):
            out += [str(v) for v in value if isinstance(v, str)]
        elif isinstance(value, dict):
            out += [str(k) for k in value]
    return out


def run_folder_problem(folder: Path) -> str | None:
    """Why ``folder`` does not hold one complete run (``result.json`` readable, not marked
    ``"complete": false``, ``trajectory.csv`` and every listed file present), or None."""
    json_path = folder / "result.json"
    if not json_path.exists():
        return "no result.json"
    try:
        summary = json.loads(json_path.read_text())
    except ValueError as exc:
        return f"result.json unreadable ({exc})"
    if summary.get("complete") is False:
        return "result.json marked complete = false"
    if not (folder / "trajectory.csv").exists():
        return "no trajectory.csv"
    missing = [n for n in listed_files(summary) if not (folder / Path(n).name).exists()]
    if missing:
        return f"listed outputs missing: {missing}"
    return None


# ------------------------------------------------------------------------------------ the tally
@dataclass
class Verdict:
    """The classification of one example: ``handled`` or ``bad`` with a category and detail."""

    category: str
    bad: bool
    detail: str = ""
    example: dict[str, Any] = field(default_factory=dict)


def record(suite: str, verdict: Verdict) -> None:
    """Append ``verdict`` to the survey file (no-op unless :data:`SURVEY` is set)."""
    if not SURVEY:
        return
    row = {"suite": suite, "category": verdict.category, "bad": verdict.bad, "detail": verdict.detail}
    row["example"] = verdict.example
    with open(SURVEY, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(row, default=repr)[:4000] + "\n")


def conclude(suite: str, verdict: Verdict) -> None:
    """Record ``verdict``; outside a survey, fail the test if it is bad."""
    record(suite, verdict)
    if verdict.bad and not SURVEY:
        raise AssertionError(f"{verdict.category}: {verdict.detail}")


def short(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters (examples stay readable in reports)."""
    try:
        text = repr(value)
    except ValueError:  # an integer past Python's digit limit for str()
        return f"<int of about {int(value.bit_length() * 0.30103) + 1} digits>"
    return text if len(text) <= limit else f"{text[: limit - 20]}…<{len(text)} chars>"


SAFE_NAME = re.compile(r"^[A-Za-z0-9._-]+$")
