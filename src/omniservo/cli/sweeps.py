"""The study commands: ``sweep`` and ``atlas`` (the work is in :mod:`omniservo.sweeps`)."""

from __future__ import annotations

import contextlib
import signal
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from omniservo.cli._app import (
    ForceOption,
    SetOption,
    Terminated,
    _abandon,
    _check_signal,
    _fail,
    _interrupted,
    _plain,
    _say,
    _target,
    _writing,
    app,
    err_console,
    one_line,
    out_console,
)
from omniservo.errors import OmniservoError

if TYPE_CHECKING:
    pass


@app.command("sweep")
def sweep_cmd(
    scenario: Annotated[str, typer.Argument(help="Built-in name or TOML file with a [sweep] table.")],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="The sweep folder (resumed when it holds this sweep).")
    ],
    trials: Annotated[int | None, typer.Option("--trials", "-n", help="Number of initial poses.")] = None,
    variant: Annotated[
        list[str] | None,
        typer.Option(
            "--variant",
            "-V",
            help="A variant: NAME=table.key=value[,…] (NAME: letters, digits, _ or -, no dot) or a bare "
            "table.key=value[,…] (repeatable; same poses for all).",
        ),
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option("--scheduler", help="Address of a running Dask scheduler, tcp://host:8786.")
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", "-w", help="Local worker processes (default 1; 0: no Dask).")
    ] = None,
    chunk: Annotated[
        int | None, typer.Option("--chunk", help="Trials per task (default: the table's).")
    ] = None,
    set_: SetOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or table.")] = False,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Discard the results of another sweep in the folder, or write into a non-empty one.",
        ),
    ] = False,
) -> None:
    """Run a scenario's [sweep]: every variant from the same initial poses, in chunks on Dask,
    into DIR/results (Parquet, one file per chunk) and DIR/sweep.json; rerun to resume."""
    from omniservo.atomic import OutputError
    from omniservo.sweeps.driver import SchedulerError, execute
    from omniservo.sweeps.plan import make_plan
    from omniservo.sweeps.progress import SweepBar
    from omniservo.sweeps.state import StateError

    try:
        if scheduler is not None and workers is not None:
            raise OmniservoError(
                "give either --scheduler (an existing cluster) or --workers (a local one), not both"
            )
        if workers is not None and workers < 0:
            raise OmniservoError(f"--workers: expected a non-negative integer, got {workers}")
        plan = make_plan(scenario, set_ or [], variant or [], trials, chunk)
    except OmniservoError as exc:
        _fail(exc)
    previous = {s: signal.signal(s, _terminate_sweep) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with SweepBar(err_console, one_line(plan.base.name, 40), disable=quiet) as bar:
            run = execute(
                plan,
                out,
                workers=1 if workers is None else workers,
                scheduler=scheduler,
                force=force,
                progress=bar.update,
                notify=_say,
            )
    except (StateError, SchedulerError) as exc:  # refused before anything was written
        _fail(exc)
    except OmniservoError as exc:  # a write that failed may succeed again, not a failed chunk
        _fail(exc, _sweep_kept(out, resumable=isinstance(exc, OutputError)))
    except KeyboardInterrupt as exc:
        _interrupted(exc, _sweep_kept(out) or "nothing was written")
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if not quiet:
        from omniservo.sweeps.report import print_shares, shares

        title = f"{plan.base.name}: {plan.trials} trials × {len(plan.variants)} variants"
        print_shares(out_console, _plain(title), shares(out))
        out_console.print(
            _plain(
                f"computed {len(run.computed)} chunks, reused {len(run.reused)}, "
                f"in {run.seconds:.1f} s; wrote {out}"
            )
        )


def _terminate_sweep(signum: int, _frame: object) -> None:
    """SIGTERM and SIGINT during a sweep: stop; the chunks written so far are complete."""
    raise Terminated(signum)


def _sweep_kept(out: Path, resumable: bool = True) -> str:
    """What an interrupted or failed sweep left in ``out``."""
    from omniservo.sweeps.report import kept

    return kept(out, resumable)


@app.command("atlas")
def atlas_cmd(
    folder: Annotated[Path, typer.Argument(help="A sweep folder (written by omniservo sweep).")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output folder (default DIR/atlas).")
    ] = None,
    partial: Annotated[
        bool, typer.Option("--partial", help="Use the finished chunks of an unfinished sweep.")
    ] = False,
    fmt: Annotated[
        str, typer.Option("--format", help="Format of the figures: png, pdf or svg (vector, for papers).")
    ] = "png",
    label: Annotated[
        list[str] | None,
        typer.Option(
            "--label", help="A variant's name instead of its own, one per variant in order (repeatable)."
        ),
    ] = None,
    force: ForceOption = False,
) -> None:
    """Figures of a sweep (converged share per cell and against rotation, distance and axes;
    failure classes; iterations), summary.csv and a self-contained atlas.html."""
    from omniservo.output_names import ATLAS_OUTPUTS
    from omniservo.rundir import RunFolder
    from omniservo.sweeps.atlas import load_results, write_atlas
    from omniservo.sweeps.dataset import IncompleteError
    from omniservo.sweeps.report import print_shares

    target = out if out is not None else folder / "atlas"
    try:
        target = _target(target, "atlas", force)
        res, described = load_results(folder, partial)
        written = _writing(RunFolder(target, ATLAS_OUTPUTS, "summary.csv", notify=_say))
    except IncompleteError as exc:
        _fail(exc.cli_message)
    except OmniservoError as exc:
        _fail(exc)
    try:
        rows, paths = write_atlas(written.staging, res, described, one_line(fmt, 40), label)
        _check_signal()
        written.commit()
    except OmniservoError as exc:
        with contextlib.suppress(OSError):
            written.keep_partial()
        written.close()
        _fail(exc, written.kept())
    except KeyboardInterrupt as exc:
        _abandon(written, exc)
    finally:
        written.close()
    print_shares(out_console, _plain(str(described["name"])), rows)
    out_console.print(_plain(f"wrote {', '.join(p.name for p in paths)} in {target}"))
