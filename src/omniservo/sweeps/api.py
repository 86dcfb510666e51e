"""The Python entry points of sweeps: :func:`sweep` runs one (as ``omniservo sweep``) and
returns its results, :func:`load_sweep` reads a sweep folder back.

Both return a :class:`pyarrow.Table` (columns: :data:`omniservo.sweeps.task.COLUMNS`, rows by
variant then trial); ``table.to_pandas()`` turns it into a DataFrame where pandas is installed.
"""

from __future__ import annotations

import tempfile
from pathlib import Path, PurePath
from typing import TYPE_CHECKING

from omniservo.errors import OmniservoError
from omniservo.scenarios.limits import quote
from omniservo.scenarios.schema import Scenario
from omniservo.sweeps.plan import make_plan
from omniservo.sweeps.state import read_state

if TYPE_CHECKING:
    import pyarrow as pa

    from omniservo.sweeps.driver import Progress


def sweep(
    scenario: Scenario | str | PurePath,
    out: str | PurePath | None = None,
    *,
    trials: int | None = None,
    variants: list[str] | None = None,
    overrides: list[str] | None = None,
    chunk: int | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> pa.Table:
    """Run the ``[sweep]`` of ``scenario`` and return its results (one row per variant and
    trial).

    ``out``: the sweep folder (resumed when it holds this sweep; default: a temporary folder,
    deleted afterwards); ``trials``/``chunk`` replace the table's; ``variants`` as
    ``sweep --variant``: ``NAME=table.key=value[,…]`` or a bare ``table.key=value[,…]``, all run
    from the same initial poses;
    ``overrides`` as ``--set``; ``workers`` Dask worker processes on this machine (0: in this
    process, without Dask), or an existing cluster at ``scheduler`` (``tcp://host:8786``).
    """
    from omniservo.sweeps import dataset  # pyarrow and Dask: the ``sweeps`` extra
    from omniservo.sweeps.driver import execute

    if out is not None:
        _folder_argument("out", out)
    for name, texts in (("variants", variants), ("overrides", overrides)):
        if texts is not None and (
            isinstance(texts, (str, bytes)) or not all(isinstance(t, str) for t in texts)
        ):
            raise TypeError(f"{name}: expected a list of strings, got {quote(texts)}")
    if progress is not None and not callable(progress):
        raise TypeError(
            "progress: expected a function progress(done, total, converged, rows) or None, "
            f"got {quote(progress)}"
        )
    plan = make_plan(scenario, overrides, variants, trials, chunk)
    labels = [v.label for v in plan.variants]
    names = {v.label: v.name for v in plan.variants}
    if out is not None:
        run = execute(plan, Path(out), workers=workers, scheduler=scheduler, force=force, progress=progress)
        return dataset.read(run.out, plan.fingerprint, plan.chunks, labels, names=names)
    with tempfile.TemporaryDirectory(prefix="omniservo-sweep-") as tmp:
        execute(plan, Path(tmp), workers=workers, scheduler=scheduler, progress=progress)
        return dataset.read(Path(tmp), plan.fingerprint, plan.chunks, labels, names=names)


def _folder_argument(name: str, value: object) -> None:
    """Refuse, naming the argument, a folder that is neither a string nor a path."""
    if not isinstance(value, (str, PurePath)) or not str(value):
        raise TypeError(f"{name}: expected a folder path (str or pathlib.Path), got {quote(value)}")


def load_sweep(folder: str | PurePath, *, partial: bool = False) -> pa.Table:
    """The results of the sweep in ``folder`` (written by ``omniservo sweep``). An unfinished
    sweep, or one with a damaged chunk (every chunk is verified against the checksum recorded
    when it was written), is refused naming the chunk unless ``partial``: then its intact
    finished chunks only."""
    from omniservo.sweeps import dataset

    _folder_argument("folder", folder)
    out = Path(folder)
    state = read_state(out)
    if state is None:
        raise OmniservoError(f"{out}: not a sweep folder (no sweep.json)")
    return dataset.read(
        out, state.fingerprint, state.chunks, state.labels, partial=bool(partial), names=state.names
    )
