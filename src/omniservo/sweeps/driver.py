"""Running a sweep: the chunks not yet in the folder, on Dask (a ``LocalCluster`` of worker
processes, or an existing cluster at a scheduler address) or in this process.

The folder is locked (the lock of run folders, :class:`omniservo.rundir.RunFolder`) before
it is checked and before the cluster starts, so a second sweep into it is refused. Every
finished chunk is written by the driver as soon as it arrives (atomically, then one line
appended to the ledger), so a crash, ``kill -9`` or Ctrl-C loses at most the chunks in
flight; a chunk file that does not match its ledger line is computed again on resume. A
worker lost mid-sweep costs only its chunk, which the scheduler gives to another worker.
The workers need the package, not the output folder: results travel back to the driver.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow.compute as pc
import pyarrow.parquet as pq

from omniservo.atomic import OutputError
from omniservo.errors import OmniservoError
from omniservo.rundir import RunFolder
from omniservo.sweeps import dataset, ledger
from omniservo.sweeps.plan import SweepPlan
from omniservo.sweeps.state import STATE, StateError, check_folder, write_state
from omniservo.sweeps.task import run_chunk

CONNECT_TIMEOUT_S = 5.0
"""How long to wait for a scheduler at ``--scheduler`` before giving up (s)."""
WORKER_TIMEOUT_S = 60.0
"""How long to wait for the first worker to join an existing scheduler (s)."""
LOCAL_CONFIG = {"distributed.worker.profile.enabled": False}
"""Dask settings of a local cluster: the workers' statistical profiler (a stack sample every
10 ms) costs a CPU-bound chunk about a third of its speed; the same setting for ``dask
worker`` is the environment variable ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False``."""


def worker_environment(workers: int) -> dict[str, str]:
    """The environment a local cluster's nannies give their workers (Dask's
    ``distributed.nanny.pre-spawn-environ``, replaced): the cores shared among the workers'
    compiled kernels and BLAS, and no fixed ``MALLOC_TRIM_THRESHOLD_`` (Dask's default fixes
    it, which turns off glibc's adaptive thresholds and costs the loop's large temporaries a
    fresh mapping each time)."""
    threads = str(max(1, (os.cpu_count() or 1) // max(workers, 1)))
    return {"NUMBA_NUM_THREADS": threads, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}


Progress = Callable[[int, int, int, int], None]
"""``progress(done_trials, total_trials, converged_rows, rows)``, after every finished chunk
(and once at the start, counting the chunks already in the folder)."""


class SchedulerError(OmniservoError):
    """No Dask scheduler (or no worker) to run the sweep on."""


@dataclass(frozen=True)
class SweepRun:
    """What a call of :func:`execute` did: the chunks it ``computed`` and those it ``reused``
    from an earlier run in the same folder, and the wall time (s)."""

    out: Path
    plan: SweepPlan
    computed: tuple[int, ...]
    reused: tuple[int, ...]
    seconds: float


def _converged(path: Path) -> tuple[int, int]:
    """Converged rows and rows of a chunk file."""
    col = pq.read_table(path, columns=["converged"])["converged"]
    return int(pc.sum(col).as_py() or 0), len(col)


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A Dask client: of the scheduler at ``scheduler``, or of a new ``LocalCluster`` of
    ``workers`` single-threaded processes whose compiled kernels share the cores."""
    from distributed import Client, LocalCluster

    for name in ("distributed", "distributed.client", "distributed.worker", "distributed.nanny"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    if scheduler is not None:
        _probe(scheduler)
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except Exception as exc:  # Dask raises many kinds; any is "cannot use this scheduler"
            raise SchedulerError(
                f"--scheduler {scheduler}: cannot connect ({exc.__class__.__name__}: {exc})"
            ) from None
        try:
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            except (TimeoutError, OSError):
                raise SchedulerError(
                    f"--scheduler {scheduler}: no worker joined within {WORKER_TIMEOUT_S:g} s; "
                    f"start workers with `dask worker {scheduler}`"
                ) from None
            yield client
        finally:
            client.close()
        return
    import dask

    workers = max(workers, 1)
    environ = worker_environment(workers)
    with dask.config.set({**LOCAL_CONFIG, "distributed.nanny.pre-spawn-environ": environ}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.CRITICAL,
        )
    try:
        client = Client(cluster, set_as_default=False)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def _probe(scheduler: str) -> None:
    """Refuse at once a scheduler address that is malformed or where nothing listens (a TCP
    connection attempt of at most :data:`CONNECT_TIMEOUT_S`)."""
    import socket

    from distributed.comm import parse_address, parse_host_port

    try:
        scheme, location = parse_address(scheduler)
        host, port = parse_host_port(location)
    except (ValueError, TypeError):
        raise SchedulerError(
            f"--scheduler {scheduler}: expected an address such as tcp://host:8786"
        ) from None
    if scheme not in ("tcp", "tls"):
        raise SchedulerError(f"--scheduler {scheduler}: expected a tcp:// or tls:// address, got {scheme}://")
    deadline = time.monotonic() + CONNECT_TIMEOUT_S
    while True:  # a scheduler just started may not listen yet: try again until the deadline
        try:
            socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
            return
        except ConnectionRefusedError as exc:
            if time.monotonic() + 0.2 >= deadline:
                reason = exc.strerror or "refused"
                break
            time.sleep(0.2)
        except OSError as exc:
            reason = exc.strerror or exc.__class__.__name__
            break
    raise SchedulerError(
        f"--scheduler {scheduler}: no Dask scheduler answered within {CONNECT_TIMEOUT_S:g} s "
        f"({reason}); start one with `dask scheduler`"
    )


def execute(
    plan: SweepPlan,
    out: Path,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    force: bool = False,
    progress: Progress | None = None,
    notify: Callable[[str], None] = lambda _line: None,
) -> SweepRun:
    """Compute the chunks of ``plan`` missing from ``out`` and write them there.

    ``workers = 0`` runs the chunks in this process (no Dask); otherwise on ``scheduler`` (an
    address such as ``tcp://host:8786``) or a ``LocalCluster`` of ``workers`` processes.
    Raises :class:`~omniservo.sweeps.state.StateError` for a folder of another sweep (unless
    ``force``) or locked by another running sweep, :class:`SchedulerError` when no scheduler
    answers. ``notify(line)`` is told about damaged chunks computed again and locks taken over.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise OmniservoError(f"--workers: expected a non-negative integer, got {workers!r}")
    start = time.perf_counter()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StateError(f"{out}: exists and is not a folder")
    lock = RunFolder(out, (STATE,), STATE, notify)
    try:
        lock.open()
    except OutputError as exc:  # another sweep (or run) is writing there: refused like a foreign folder
        raise StateError(str(exc)) from None
    try:
        return _execute(plan, out, workers, scheduler, force, progress, notify, start)
    finally:
        lock.close()


def _execute(
    plan: SweepPlan,
    out: Path,
    workers: int,
    scheduler: str | None,
    force: bool,
    progress: Progress | None,
    notify: Callable[[str], None],
    start: float,
) -> SweepRun:
    """:func:`execute` holding the folder's lock."""
    resume = check_folder(out, plan, force)
    found = dataset.survey(out, plan.fingerprint, plan.chunks) if resume else dataset.Survey()
    if found.ledger:
        notify(f"note: {found.ledger}; its chunks are computed again")
    for path, why in (found.damaged[c] for c in sorted(found.damaged)):
        notify(f"note: {path}: damaged, {why}; computing it again")
    done = found.good
    reused = tuple(sorted(done))
    todo = [c for c in range(plan.chunks) if c not in done]
    local = workers == 0 and scheduler is None
    # connect first: a missing scheduler leaves the folder as it was
    with _client(scheduler, workers) if todo and not local else contextlib.nullcontext() as client:
        if not resume:
            dataset.clear(out)
        dataset.remove_temporaries(out)
        ledger.rewrite(out, plan.fingerprint, {c: found.records[c] for c in reused})
        write_state(out, plan, complete=len(reused) == plan.chunks)
        appender = ledger.Appender(out)
        trials_done = sum(len(plan.trial_range(c)) for c in reused)
        conv = rows = 0
        for c in reused:
            a, b = _converged(done[c])
            conv, rows = conv + a, rows + b
        if progress is not None:
            progress(trials_done, plan.trials, conv, rows)
        finished = list(reused)

        def store(c: int, table: Any) -> None:
            nonlocal trials_done, conv, rows
            appender.add(dataset.write_chunk(out, c, table, plan.fingerprint))
            finished.append(c)
            if len(finished) == plan.chunks:
                write_state(out, plan, complete=True)
            trials_done += len(plan.trial_range(c))
            conv += int(pc.sum(table["converged"]).as_py() or 0)
            rows += table.num_rows
            if progress is not None:
                progress(trials_done, plan.trials, conv, rows)

        try:
            if client is None:
                for c in todo:
                    store(c, run_chunk(plan, c))
            else:
                _distributed(client, plan, todo, store)
        finally:
            appender.close()
    return SweepRun(out, plan, tuple(todo), reused, time.perf_counter() - start)


def _distributed(client: Any, plan: SweepPlan, todo: list[int], store: Callable[[int, Any], None]) -> None:
    """Run chunks ``todo`` on Dask, at most a few per worker in flight, storing each result
    as it arrives."""
    from distributed import as_completed

    slots = 2 * max(sum(client.nthreads().values()), 1) + 2
    pending = iter(todo)
    futures: dict[Any, int] = {}

    def submit() -> Any:
        c = next(pending, None)
        if c is None:
            return None
        f = client.submit(run_chunk, plan, c, key=f"omniservo-chunk-{plan.fingerprint[:12]}-{c}", pure=False)
        futures[f] = c
        return f

    first = [f for f in (submit() for _ in range(slots)) if f is not None]
    queue = as_completed(first, loop=client.loop)
    try:
        for f in queue:
            table = f.result()
            store(futures.pop(f), table)
            f.release()
            nxt = submit()
            if nxt is not None:
                queue.add(nxt)
    finally:
        for f in futures:
            f.cancel()
