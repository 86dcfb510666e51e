"""Every code block of the documentation that shows an output still produces it.

Two forms of block show an output (in ``docs/**/*.md`` and ``README.md``):

- A Python block with a line whose trailing comment gives the line's value: the value of an
  expression, or the value assigned. ``cam.fx, cam.xi  # 200.0, 1.0: why`` shows values;
  ``r.poses.shape  # (1, K, 6)`` and ``uv = cam.project(X)  # (..., N, 2) pixels`` show shapes.
  The value is the comment up to its first lower-case word, colon or semicolon; a capital letter
  is a size, bound where it first appears and the same throughout the page; ``...`` stands for
  the leading batch dimensions (also bound); an array matches a tuple by its shape; a trailing
  ``each`` applies the value to every item of the line's tuple. A number shown with d decimals
  matches to half a unit of its last decimal. Every Python block of a page that has such a line
  runs, in the page's order, in one namespace.
- A console block whose first line starts with ``$ ``: each ``$`` line is an ``omniservo``
  command (``> FILE`` redirects its output), run in a scratch folder, and the lines up to the
  next ``$`` line are its output. Blocks that show no output (``$`` lines only) are not run.
"""

from __future__ import annotations

import ast
import io
import re
import shlex
import tokenize
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("**/*.md")) + [ROOT / "README.md"]
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```", re.S | re.M)


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # of the opening fence, 1-based
    lang: str
    body: str

    def where(self, offset: int = 0) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line + 1 + offset}"


def _blocks(page: Path) -> list[Block]:
    text = page.read_text(encoding="utf-8")
    return [
        Block(page, text.count("\n", 0, m.start()) + 1, m.group(1).strip(), m.group(2))
        for m in FENCE.finditer(text)
    ]


# ---------------------------------------------------------------- values in comments


def _shown_value(comment: str) -> tuple[ast.expr, str, bool] | None:
    """The value a trailing comment shows (its AST and source text, and whether it is for
    ``each`` item), or None when the comment is prose."""
    text = comment.lstrip("#").strip()
    head = re.match(r"[^a-z:;]*", text)
    assert head is not None
    source = head.group(0).strip().rstrip(",").strip()
    each = re.match(r"each\b", text[head.end() :]) is not None
    if not source:
        return None
    try:
        tree = ast.parse(source, mode="eval").body
    except SyntaxError:
        return None
    allowed = (ast.Tuple, ast.Constant, ast.Name, ast.UnaryOp, ast.USub, ast.Load)
    if not all(isinstance(n, allowed) for n in ast.walk(tree)):
        return None
    names = [n.id for n in ast.walk(tree) if isinstance(n, ast.Name)]
    if any(not re.fullmatch(r"[A-Z]", name) for name in names):
        return None
    if not isinstance(tree, (ast.Tuple, ast.Constant, ast.UnaryOp)):
        return None
    return tree, source, each


def _match(pattern: ast.expr, source: str, value: Any, sizes: dict[str, Any]) -> str | None:
    """None when ``value`` matches the shown ``pattern``, else what differs."""
    if isinstance(value, np.ndarray) and isinstance(pattern, ast.Tuple):
        value = value.shape
    if isinstance(pattern, ast.Tuple):
        if not isinstance(value, (tuple, list)):
            return f"expected a tuple {ast.get_source_segment(source, pattern)}, got {value!r}"
        items = list(pattern.elts)
        dots = [i for i, e in enumerate(items) if isinstance(e, ast.Constant) and e.value is Ellipsis]
        values = list(value)
        if dots:
            (i,) = dots
            tail = len(items) - i - 1
            if len(values) < len(items) - 1:
                return f"expected {ast.get_source_segment(source, pattern)}, got {value!r}"
            lead = tuple(values[: len(values) - tail])
            if sizes.setdefault("...", lead) != lead:
                return f"...: expected {sizes['...']}, got {lead} in {value!r}"
            items, values = items[:i] + items[i + 1 :], values[:i] + values[len(values) - tail :]
        if len(items) != len(values):
            return f"expected {ast.get_source_segment(source, pattern)}, got {value!r}"
        for item, v in zip(items, values, strict=True):
            problem = _match(item, source, v, sizes)
            if problem:
                return f"{problem} in {value!r}"
        return None
    if isinstance(pattern, ast.Name):
        if sizes.setdefault(pattern.id, value) != value:
            return f"{pattern.id}: expected {sizes[pattern.id]}, got {value!r}"
        return None
    text = ast.get_source_segment(source, pattern) or ""
    shown = ast.literal_eval(pattern)
    if isinstance(shown, float) or "." in text:
        decimals = len(text.split(".", 1)[1]) if "." in text else 0
        ok = isinstance(value, (int, float, np.number)) and abs(float(value) - shown) <= 0.5 * 10.0**-decimals
    else:
        ok = type(value) is not bool and value == shown
    return None if ok else f"expected {text}, got {value!r}"


def _trailing_comments(code: str) -> dict[int, str]:
    """Line number (1-based) → the comment ending that line, for lines with code before it."""
    comments: dict[int, str] = {}
    lines = code.splitlines()
    try:
        for tok in tokenize.generate_tokens(io.StringIO(code).readline):
            if tok.type == tokenize.COMMENT and lines[tok.start[0] - 1][: tok.start[1]].strip():
                comments[tok.start[0]] = tok.string
    except (tokenize.TokenError, SyntaxError):
        return {}
    return comments


def _python_pages() -> list[Path]:
    pages = []
    for page in PAGES:
        blocks = [b for b in _blocks(page) if b.lang == "python"]
        if any(_shown_value(c) for b in blocks for c in _trailing_comments(b.body).values()):
            pages.append(page)
    return pages


@pytest.mark.parametrize("page", _python_pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_python_blocks_give_the_values_they_show(page: Path, tmp_path: Path, monkeypatch: Any) -> None:
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {"__name__": "__docs__"}
    sizes: dict[str, Any] = {}
    checked = 0
    for block in (b for b in _blocks(page) if b.lang == "python"):
        comments = _trailing_comments(block.body)
        for stmt in ast.parse(block.body).body:
            where = block.where(stmt.lineno - 1)
            shown = _shown_value(comments.get(stmt.end_lineno or stmt.lineno, ""))
            if shown is not None and isinstance(stmt, ast.Expr):
                value = eval(compile(ast.Expression(stmt.value), where, "eval"), namespace)
            else:
                exec(compile(ast.Module([stmt], []), where, "exec"), namespace)
                if shown is None:
                    continue
                if not (isinstance(stmt, ast.Assign) and isinstance(stmt.targets[0], ast.Name)):
                    pytest.fail(f"{where}: a shown value on a line that is neither an expression nor x = …")
                value = namespace[stmt.targets[0].id]
            pattern, source, each = shown
            items = list(value) if each else [value]
            for item in items:
                problem = _match(pattern, source, item, sizes)
                assert problem is None, f"{where}: {problem}"
            checked += 1
    assert checked


# ---------------------------------------------------------------- console sessions


def _console_blocks() -> list[Block]:
    out = []
    for page in PAGES:
        for b in _blocks(page):
            lines = [line for line in b.body.splitlines() if line.strip()]
            if lines and lines[0].startswith("$ ") and any(not line.startswith("$ ") for line in lines):
                out.append(b)
    return out


def _run_command(command: str, where: str) -> str:
    from omniservo.cli import app

    words = shlex.split(command, comments=True)
    target = None
    if ">" in words:
        i = words.index(">")
        words, target = words[:i], words[i + 1]
    if words[:1] == ["omniservo"]:
        args = words[1:]
    elif words[:3] == ["python", "-m", "omniservo"]:
        args = words[3:]
    else:
        pytest.fail(f"{where}: only omniservo commands can be checked, not {command!r}")
    result = CliRunner().invoke(app, args, env={"COLUMNS": "200"}, terminal_width=200)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    if target is not None:
        Path(target).write_text(result.stdout, encoding="utf-8")
        return result.stderr
    return result.output


@pytest.mark.parametrize("block", _console_blocks(), ids=lambda b: b.where())
def test_console_blocks_print_what_they_show(block: Block, tmp_path: Path, monkeypatch: Any) -> None:
    monkeypatch.chdir(tmp_path)
    lines = block.body.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith("$ ")]
    for i, end in zip(starts, [*starts[1:], len(lines)], strict=True):
        expected = [line.rstrip() for line in lines[i + 1 : end] if line.strip()]
        printed = _run_command(lines[i][2:], block.where(i))
        got = [line.rstrip() for line in printed.splitlines() if line.strip()]
        assert got == expected, f"{block.where(i)}: {lines[i]}"


def test_the_checks_find_the_blocks_that_show_outputs() -> None:
    assert ROOT / "docs" / "python.md" in _python_pages()
    assert any(b.page.name == "cli.md" for b in _console_blocks())
    assert {row[0].split(":")[0] for row in _measured_rows()} == {"README.md", "docs/baselines.md"}


# ---------------------------------------------------------------- measurements shown after a block


def _measured_rows() -> list[tuple[str, str, int | None, int, float]]:
    """The rows of the tables that give a built-in's iterations to 1 % of ‖e₀‖ and its path
    over the straight line: the README's after its ``omniservo compare`` block, and the
    baselines page's. Each row: (where, built-in, iterations or None, to 1 %, path)."""
    rows = []
    for page in (ROOT / "README.md", ROOT / "docs" / "baselines.md"):
        table: list[str] | None = None
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else []
            if cells and any("to 1 %" in c for c in cells):
                table = cells
            elif not cells:
                table = None
            elif table is not None and cells[0].startswith("`"):
                name = cells[0].split("`")[1]
                k_col = next(i for i, h in enumerate(table) if "to 1 %" in h)
                path_col = next(i for i, h in enumerate(table) if h.startswith("path"))
                its = int(cells[table.index("iterations")]) if "iterations" in table else None
                where = f"{page.relative_to(ROOT)}:{n}"
                rows.append((where, name, its, int(cells[k_col]), float(cells[path_col])))
    return rows


@pytest.mark.slow
@pytest.mark.parametrize(("where", "name", "iterations", "to_1pc", "path"), _measured_rows())
def test_tabled_runs_give_the_numbers_shown(
    where: str, name: str, iterations: int | None, to_1pc: int, path: float
) -> None:
    import omniservo

    r = omniservo.simulate(name)
    n = int(r.iterations[0])
    e = r.error_norm[0, :n]
    centre = r.poses[0, :n, :3]
    below = np.flatnonzero(e < 0.01 * e[0])
    assert below.size, f"{where}: {name} never reached 1 % of ‖e₀‖"
    length = np.linalg.norm(np.diff(centre, axis=0), axis=1).sum()
    ratio = length / np.linalg.norm(centre[0] - r.desired_pose[:3])
    assert (int(below[0]), round(float(ratio), 3)) == (to_1pc, path), where
    if iterations is not None:
        assert n == iterations, where


@pytest.mark.slow
def test_the_robot_page_gives_what_its_compare_block_runs() -> None:
    """docs/robots.md: what `omniservo compare robot-panda-joint-limits` under the three
    joint-limit policies gives (the sentence before its block)."""
    pytest.importorskip("pinocchio")
    import omniservo
    from omniservo.scenarios.loader import load_scenario

    text = " ".join((ROOT / "docs" / "robots.md").read_text(encoding="utf-8").split())
    shown = re.search(
        r"joint (\d+) would pass its lower limit at iteration (\d+).*?"
        r'with `"avoid"` it converges in (\d+) iterations, with `"qp"` in (\d+)',
        text,
    )
    assert shown, "docs/robots.md: the sentence giving the three policies' outcomes has changed"
    joint, stop_at, avoid, qp = (int(g) for g in shown.groups())
    runs = {
        p: omniservo.simulate(load_scenario("robot-panda-joint-limits", [f'robot.joint_limits="{p}"']))
        for p in ("stop", "avoid", "qp")
    }
    assert runs["stop"].stop_reason[0] == "joint_limit"
    message = runs["stop"].messages[0]
    assert f"iteration {stop_at}: joint panda_joint{joint} would pass its lower limit" in message
    assert runs["avoid"].converged[0] and runs["qp"].converged[0]
    assert (int(runs["avoid"].iterations[0]), int(runs["qp"].iterations[0])) == (avoid, qp)
