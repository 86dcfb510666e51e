"""The README's quick start: exactly two commands, the second is what CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _quick_start() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1]
    block = re.search(r"```[a-z]*\n(.*?)```", section, re.S)
    assert block, "no fenced code block in the quick start"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_quick_start_has_two_commands() -> None:
    commands = _quick_start()
    assert len(commands) == 2
    assert "omniservo run" in commands[0]
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    test_command = _quick_start()[1]
    body = [line.strip() for line in ci.splitlines() if line.strip() and not line.startswith("#")]
    assert test_command in body, (test_command, body)


def test_builtin_scenarios_named_in_the_readme_exist() -> None:
    from omniservo.scenarios import builtin_names

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for name in re.findall(r"omniservo run ([a-z][a-z0-9-]+)(?![.\w])", text):
        assert name in builtin_names(), name
