"""Every ``omniservo`` command line written in the documentation names a real command and
real options of it.

The code blocks of ``docs/**/*.md`` and ``README.md`` (fenced blocks of any language, ``$``
prompts and ``#`` comments dropped, lines continued with a trailing backslash joined) are
searched for lines starting with ``omniservo``; each must parse under the command line's own
definition: a known command, known options (long or short), and a value after each option that
takes one. The command is not run (``tests/test_doc_outputs.py`` runs the blocks that show an
output); this catches the documentation drifting from the options.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from omniservo.cli import app

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted((ROOT / "docs").glob("**/*.md")) + [ROOT / "README.md"]
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```", re.S | re.M)
GROUP = typer.main.get_command(app)
COMMANDS: dict = GROUP.commands  # type: ignore[attr-defined]


def _command_lines(text: str) -> list[str]:
    """The ``omniservo …`` lines of the page's fenced code blocks."""
    lines: list[str] = []
    for _, body in FENCE.findall(text):
        joined = re.sub(r"\\\n\s*", " ", body)
        for raw in joined.splitlines():
            line = raw.strip().removeprefix("$ ").strip()
            if line.startswith("omniservo "):
                lines.append(line)
    return lines


def _words(line: str) -> list[str]:
    """The command's words: shell-split, up to a comment, a pipe, a redirection or a ``;``."""
    lexer = shlex.shlex(line, posix=True, punctuation_chars=";|&<>")
    lexer.whitespace_split = True
    lexer.commenters = "#"
    words: list[str] = []
    for word in lexer:
        if word in {";", "|", "||", "&", "&&", ">", ">>", "<", "2>"}:
            break
        words.append(word)
    return words


def problems(line: str) -> list[str]:
    """What is wrong with one documented command line (empty when it parses)."""
    words = _words(line)[1:]
    while words and words[0].startswith("-") and words[0] in {"--version", "--help"}:
        words = words[1:]
    if not words:
        return []
    command = COMMANDS.get(words[0])
    if command is None:
        return [f"no command {words[0]!r}"]
    if any(w in {"[", "]", "…", "..."} or w.startswith("[") for w in words):
        return []  # a usage synopsis with optional parts, not a command line
    takes_value: dict[str, bool] = {}
    for param in command.params:
        if param.param_type_name == "option":
            for opt in (*param.opts, *param.secondary_opts):
                takes_value[opt] = not param.is_flag and not param.count
    found: list[str] = []
    rest = iter(words[1:])
    for word in rest:
        if word == "--":
            break
        if not word.startswith("-") or re.fullmatch(r"-\d.*", word):
            continue
        name = word.split("=", 1)[0]
        if name not in takes_value:
            found.append(f"{words[0]}: no option {name!r}")
        elif takes_value[name] and "=" not in word and next(rest, None) is None:
            found.append(f"{words[0]}: {name} needs a value")
    return found


CASES = [
    pytest.param(page, line, id=f"{page.relative_to(ROOT)}:{i}")
    for page in PAGES
    for i, line in enumerate(_command_lines(page.read_text(encoding="utf-8")))
]


def test_the_pages_show_many_command_lines() -> None:
    assert len(CASES) >= 30
    pages = {case.values[0] for case in CASES}
    assert ROOT / "docs" / "real-robot.md" in pages


@pytest.mark.parametrize(("page", "line"), CASES)
def test_documented_command_line_parses(page: Path, line: str) -> None:
    assert problems(line) == [], f"{page.relative_to(ROOT)}: {line}"


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("omniservo runn x", "no command 'runn'"),
        ("omniservo run x --outt d", "run: no option '--outt'"),
        ("omniservo calibrate-hand-eye p.csv --camera", "calibrate-hand-eye: --camera needs a value"),
        ("omniservo track --bag b.mcap --topic /t --scenario s.toml --out d", None),
    ],
)
def test_the_check_itself(line: str, expected: str | None) -> None:
    assert problems(line) == ([] if expected is None else [expected])
