"""What ``omniservo sweep`` and ``omniservo atlas`` print: the converged share of each variant
with its 95 % Wilson interval, and what an interrupted sweep kept."""

from __future__ import annotations

from pathlib import Path
from typing import cast

from rich.console import Console
from rich.table import Table
from rich.text import Text

from omniservo.errors import OmniservoError
from omniservo.sweeps.state import read_state


def kept(out: Path, resumable: bool = True) -> str:
    """The chunks an interrupted or failed sweep left in ``out``, as a sentence (empty when
    it left no sweep there); it advises resuming only when ``resumable`` (an interruption, a
    failure to write), not after a failure that running again would repeat."""
    from omniservo.sweeps.ledger import read_ledger

    try:
        state = read_state(out)
    except OmniservoError:
        state = None
    if state is None:
        return ""
    records, _ = read_ledger(out, state.fingerprint, state.chunks)
    text = f"{len(records)} of {state.chunks} chunks kept in {out}"
    return f"{text}; rerun the same command to resume" if resumable else text


def shares(out: Path) -> list[dict[str, object]]:
    """The summary rows (:func:`omniservo.sweeps.summary.summary_rows`) of the sweep in ``out``."""
    from omniservo.sweeps.api import load_sweep
    from omniservo.sweeps.summary import Results, summary_rows

    state = read_state(out)
    labels, names = (state.labels, state.names) if state is not None else ([], {})
    return summary_rows(Results.from_table(load_sweep(out), labels, names))


def print_shares(console: Console, title: Text, rows: list[dict[str, object]]) -> None:
    """Print one line per variant: trials, converged share, its 95 % interval, median
    iterations of the converged trials."""
    table = Table("variant", "trials", "converged", "95 % CI", "median its", title=title, box=None)
    for row in rows:
        low, high = cast(float, row["ci95_low"]), cast(float, row["ci95_high"])
        table.add_row(
            Text(str(row["variant"])),
            str(row["trials"]),
            f"{cast(float, row['converged_share']):.1%}",
            f"{low:.1%} – {high:.1%}",
            f"{cast(float, row['median_iterations_converged']):.0f}",
        )
    console.print(table)
