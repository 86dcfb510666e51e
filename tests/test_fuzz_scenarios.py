"""Fuzzing the built-in scenarios: one to three mutations of a built-in's raw table, run as a user
runs it (``omniservo run FILE --out DIR``, in process).

An example passes when the run is refused (exit 2) with one line under 300 characters that names
the file or a key, the earlier run in the output folder left intact; or when it runs (exit 0 or 3)
to a complete output folder with only finite numbers in ``trajectory.csv`` and ``result.json``.
Anything else fails: a traceback, another exit code, a non-finite output, a long or multi-line
message, more than 20 s, files written or removed outside the output folder.

Profiles (:mod:`tests.fuzzing`): ``OMNISERVO_FUZZ=ci`` (default, 30 derandomised examples per
built-in) or ``deep``.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import given, reject
from hypothesis import strategies as st

from omniservo.scenarios.loader import builtin_names, read_raw
from tests.fuzzing import FUZZ, Verdict, conclude, message_problem, nonfinite_in, run_cli, short
from tests.fuzzing import run_folder_problem as folder_problem

NAMES = builtin_names()
ITERATIONS = 8
"""Iterations of every mutated run (``simulation.iterations`` is capped to this)."""

SCHEMES = ["ibvs-points", "ibvs-sphere", "homography", "invariants", "plucker", "pbvs", ""]
HUGE_INT = 10**5000  # more digits than Python parses by default
ABS_NAME = "@ABSOLUTE@"  # replaced by an absolute path inside the example's folder

EXTREMES: list[Any] = [
    0,
    -1,
    0.0,
    -0.0,
    1e300,
    -1e308,
    1.7976931348623157e308,
    5e-324,
    2**63,
    -(2**63) - 1,
    10**30,
    HUGE_INT,
    math.nan,
    math.inf,
    -math.inf,
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e999",
    "",
    "x" * 20_000,
    "[/]",
    "[bold red]a[/]\nb",
    "a\nb\r\nc",
    "../../escaped/x",
    ABS_NAME,
    True,
    False,
    [],
    [[]],
    [1e300, 1e300, 1e300],
    [-1e308, 0.0, 1e308],
    [0, 0, 0],
    [math.nan, 0.0, 0.0],
    {},
    {"nested": {"deeper": [1, {"x": 1}]}},
]
LENGTHS = [0, 1, 2, 3, 4, 5, 7, 64, 300]


# ------------------------------------------------------------------------------- the mutations
def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every key path of a raw table (dict keys and list indices), parents before children."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _tables(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if isinstance(node, dict):
        yield prefix
        for k, v in node.items():
            yield from _tables(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _tables(v, (*prefix, i))


def _get(node: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        node = node[p]
    return node


def _label(path: tuple[Any, ...]) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _stretched(items: list[Any], n: int) -> list[Any]:
    """``items`` cut or extended to ``n`` entries; extended numeric vectors are shifted a little so
    that new points are distinct."""
    if n <= len(items) or not items:
        return items[:n] if items else [0.0] * n
    out = list(items)
    for k in range(len(items), n):
        base = items[k % len(items)]
        if isinstance(base, list) and all(isinstance(x, float) for x in base):
            base = [x + 0.013 * (k + 1) * (j + 1) for j, x in enumerate(base)]
        out.append(copy.deepcopy(base))
    return out


def mutate(data: st.DataObject, raw: dict[str, Any]) -> list[str]:
    """Apply 1–3 drawn mutations to ``raw`` in place; returns their descriptions."""
    done: list[str] = []
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        op = data.draw(
            st.sampled_from(["replace", "replace", "replace", "delete", "unknown", "scheme", "length"])
        )
        if op == "scheme":
            value = data.draw(st.sampled_from(SCHEMES))
            raw["scheme"] = value
            done.append(f"scheme = {value!r}")
            continue
        if op == "unknown":
            table = data.draw(st.sampled_from(list(_tables(raw))))
            value = data.draw(st.sampled_from(EXTREMES))
            _get(raw, table)["zz_unknown"] = value
            done.append(f"add {_label((*table, 'zz_unknown'))} = {short(value, 40)}")
            continue
        paths = list(_paths(raw))
        if op == "length":
            paths = [p for p in paths if isinstance(_get(raw, p), list)]
        if op == "delete":
            paths = [p for p in paths if isinstance(p[-1], str)]
        if not paths:
            continue
        path = data.draw(st.sampled_from(paths))
        parent = _get(raw, path[:-1])
        if op == "delete":
            del parent[path[-1]]
            done.append(f"delete {_label(path)}")
        elif op == "length":
            n = data.draw(st.sampled_from(LENGTHS))
            parent[path[-1]] = _stretched(parent[path[-1]], n)
            done.append(f"{_label(path)}: length {n}")
        else:
            # a copy: the shared extremes must never be aliased into a table (a later mutation
            # inside it would change every example that draws it, and could make a cycle)
            value = copy.deepcopy(data.draw(st.sampled_from(EXTREMES)))
            parent[path[-1]] = value
            done.append(f"{_label(path)} = {short(value, 40)}")
    return done


def cap_iterations(raw: dict[str, Any]) -> None:
    """Keep every example quick: ``simulation.iterations`` ≤ :data:`ITERATIONS` (a mutated,
    non-integer value is left for the validation to refuse)."""
    sim = raw.get("simulation", {}) if isinstance(raw.get("simulation", {}), dict) else None
    if sim is None:
        return
    raw["simulation"] = sim
    it = sim.get("iterations", ITERATIONS)
    if (isinstance(it, int) and not isinstance(it, bool) and it > ITERATIONS) or "iterations" not in sim:
        sim["iterations"] = ITERATIONS


def _substitute(node: Any, absolute: str) -> Any:
    if isinstance(node, dict):
        return {k: _substitute(v, absolute) for k, v in node.items()}
    if isinstance(node, list):
        return [_substitute(v, absolute) for v in node]
    return absolute if node == ABS_NAME else node


def dump_toml(raw: dict[str, Any]) -> str | None:
    """TOML text of ``raw`` (huge integers included), or None if TOML cannot express it."""
    limit = sys.get_int_max_str_digits()
    sys.set_int_max_str_digits(0)
    try:
        return tomli_w.dumps(raw)
    except (TypeError, ValueError):
        return None
    finally:
        sys.set_int_max_str_digits(limit)


# -------------------------------------------------------------------------------- the baseline
_BASELINES: dict[str, Path] = {}
_BASE_ROOT = Path(tempfile.mkdtemp(prefix="omniservo-fuzz-base-"))


def baseline(name: str) -> Path:
    """A folder holding a complete run of built-in ``name`` (short, no figures), made once."""
    if name not in _BASELINES:
        out = _BASE_ROOT / name
        r = run_cli(
            [
                "run",
                name,
                "--out",
                str(out),
                "--no-plots",
                "--quiet",
                "--set",
                f"simulation.iterations={ITERATIONS}",
            ]
        )
        assert r.exit_code in (0, 3) and r.exception is None, (r.exit_code, r.stderr, r.exception)
        _BASELINES[name] = out
    return _BASELINES[name]


def _snapshot(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): None for p in root.rglob("*") if p.is_file()}


def _contents(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in ("result.json", "trajectory.csv")}


def judge(builtin: str, data: st.DataObject) -> Verdict:
    """Draw one mutated scenario of ``builtin``, run it, classify the outcome."""
    raw, _ = read_raw(builtin)
    raw = copy.deepcopy(raw)
    changes = mutate(data, raw)
    cap_iterations(raw)
    plots = data.draw(st.integers(0, 49), label="plots") == 0
    default_out = data.draw(st.integers(0, 9), label="default out") == 0
    bom = data.draw(st.integers(0, 39), label="bom") == 0
    with tempfile.TemporaryDirectory(prefix="fz-") as tmp:
        root = Path(tmp)
        absolute = root / "elsewhere" / "abs"
        absolute.mkdir(parents=True)
        (absolute / "image.png").write_bytes(b"not ours")
        raw = _substitute(raw, str(absolute))
        text = dump_toml(raw)
        if text is None:
            reject()
        src = root / "s.toml"
        src.write_text(("\ufeff" if bom else "") + text, encoding="utf-8")
        cwd = root / "work" / "a" / "b"
        cwd.mkdir(parents=True)
        if default_out:
            out = cwd / "runs"  # whatever folder under runs/ the name maps to
            args = ["run", str(src)]
        else:
            out = root / "out"
            shutil.copytree(baseline(builtin), out)
            args = ["run", str(src), "--out", str(out)]
        if not plots:
            args.append("--no-plots")
        before_out = _contents(out) if not default_out else {}
        before = _snapshot(root)

        old_cwd = os.getcwd()
        os.chdir(cwd)
        try:
            r = run_cli(args)
        finally:
            os.chdir(old_cwd)
        example = {
            "builtin": builtin,
            "changes": changes,
            "plots": plots,
            "default_out": default_out,
            "bom": bom,
        }

        def verdict(category: str, bad: bool, detail: str = "") -> Verdict:
            return Verdict(category, bad, detail, {**example, "exit": r.exit_code, "stderr": r.stderr[:400]})

        allowed = out
        after = _snapshot(root)
        stray = sorted(
            p for p in set(after) ^ set(before) if not (root / p).resolve().is_relative_to(allowed.resolve())
        )
        if r.exception is not None:
            return verdict(
                f"traceback {type(r.exception).__name__} at {r.where}", True, short(str(r.exception), 200)
            )
        if r.seconds > 20.0:
            return verdict("hang", True, f"{r.seconds:.1f} s")
        if stray:
            return verdict("files outside the output folder", True, short(stray, 200))
        if r.exit_code == 2:
            names = (
                [str(src), src.name]
                + [c.split(" ")[0] for c in changes]
                + [part for c in changes for part in c.split(" ")[0].replace("[", ".").split(".") if part]
            )
            names = [n for n in names if n not in ("add", "delete", "scheme")] + ["scheme"]
            problem = message_problem(r.stderr, names)
            if problem:
                return verdict("bad message", True, f"{problem}: {short(r.stderr, 200)}")
            if not default_out and (not (out / "result.json").exists() or _contents(out) != before_out):
                return verdict(
                    "earlier run lost on refusal", True, short(sorted(p.name for p in out.iterdir()), 200)
                )
            return verdict("refused (exit 2)", False)
        if r.exit_code in (0, 3):
            folders = [out] if not default_out else [p for p in out.iterdir() if p.is_dir()]
            if len(folders) != 1:
                return verdict("no single output folder", True, short(folders, 200))
            bad = nonfinite_in(folders[0])
            if bad:
                return verdict("non-finite output", True, bad)
            problem = folder_problem(folders[0])
            if problem:
                return verdict("incomplete output folder", True, problem)
            return verdict(f"ran (exit {r.exit_code})", False)
        return verdict(f"exit {r.exit_code}", True, short(r.stderr + r.stdout, 200))


@pytest.mark.parametrize("builtin", NAMES)
@FUZZ
@given(data=st.data())
def test_mutated_builtin_runs_or_is_refused(builtin: str, data: st.DataObject) -> None:
    conclude("scenarios", judge(builtin, data))
