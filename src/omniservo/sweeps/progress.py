"""The progress bar of ``omniservo sweep``: trials done, trials per second, time left and the
converged share so far (rich, on stderr)."""

from __future__ import annotations

import time
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


class SweepBar:
    """A context manager whose :meth:`update` is a :data:`omniservo.sweeps.driver.Progress`;
    the rate counts only the trials computed since it opened (not those resumed)."""

    def __init__(self, console: Console, description: str, disable: bool = False) -> None:
        self._bar = Progress(
            TextColumn("{task.description}", style="bold", markup=False),
            BarColumn(),
            TextColumn("{task.fields[count]}"),
            TextColumn("{task.fields[rate]}"),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[share]}"),
            console=console,
            transient=True,
            disable=disable,
        )
        self._task = self._bar.add_task(description, total=None, count="", rate="", share="")
        self._start: tuple[float, int] | None = None

    def __enter__(self) -> SweepBar:
        self._bar.__enter__()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._bar.__exit__(kind, exc, tb)

    def update(self, done: int, total: int, converged: int, rows: int) -> None:
        """``done`` of ``total`` trials, ``converged`` of ``rows`` runs (all variants)."""
        now = time.perf_counter()
        if self._start is None:
            self._start = (now, done)
        t0, d0 = self._start
        rate = f"{(done - d0) / (now - t0):.0f} trials/s" if now > t0 and done > d0 else ""
        share = f"converged {converged / rows:.1%}" if rows else ""
        count = f"{done}/{total} trials"
        self._bar.update(self._task, completed=done, total=total, count=count, rate=rate, share=share)
