"""Warnings raised during a command reach stderr as one line each, not as Python's two lines
(source location, then the statement)."""

from __future__ import annotations

import warnings

import pytest
from typer.testing import CliRunner

from omniservo.cli import app


def test_a_warning_during_a_command_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    from omniservo.scenarios import loader

    names = loader.builtin_names

    def warning_names() -> list[str]:
        warnings.warn("overflow encountered\n  in multiply", RuntimeWarning, stacklevel=1)
        warnings.warn("a library's note", UserWarning, stacklevel=1)
        return names()

    monkeypatch.setattr(loader, "builtin_names", warning_names)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        r = CliRunner().invoke(app, ["list"])
    assert r.exit_code == 0, r.output
    assert r.stderr and set(r.stderr.splitlines()) == {  # "always": once per call
        "warning: overflow encountered in multiply (RuntimeWarning)",
        "warning: a library's note (UserWarning)",
    }


def test_long_warnings_are_cut() -> None:
    from omniservo.warning_lines import LIMIT, warning_line

    line = warning_line("x" * 5000, UserWarning)
    assert len(line) == LIMIT and line.endswith("…") and "\n" not in line
