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
import signal
import threading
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
"""How long to wait for the first worker to join an existing scheduler, and mid-sweep for a
worker to come back when every one has left (s)."""
POLL_S = 0.05
"""How often the driver looks for a finished chunk while none is ready (s)."""
WORKER_CHECK_S = 1.0
"""How often the driver asks the scheduler for its workers while no chunk finishes (s)."""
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
        client = None
        try:
            with _signals_held():
                try:
                    client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
                except Exception as exc:  # Dask raises many kinds; any is "cannot use this scheduler"
                    raise SchedulerError(
                        f"--scheduler {scheduler}: cannot connect ({exc.__class__.__name__}: {exc})"
                    ) from None
            try:
                client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
            except (TimeoutError, OSError):
                raise SchedulerError(
                    f"--scheduler {scheduler}: no worker joined within {WORKER_TIMEOUT_S:g} s; "
                    f"start workers with `dask worker {scheduler}`"
                ) from None
            yield client
        finally:
            if client is not None:
                client.close()
        return
    import dask

    workers = max(workers, 1)
    environ = worker_environment(workers)
    cluster = local = None
    try:
        with _signals_held():
            with dask.config.set({**LOCAL_CONFIG, "distributed.nanny.pre-spawn-environ": environ}):
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.CRITICAL,
                )
            local = Client(cluster, set_as_default=False)
        yield local
    finally:
        if local is not None:
            local.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while a Dask client or cluster starts, and deliver the first one
    received once it has: a cluster interrupted while its workers start cannot be closed
    (Dask's exit hook then fails on the half-started workers, with a traceback)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def hold(signum: int, _frame: object) -> None:
        received.append(signum)

    previous = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if received:
            signal.raise_signal(received[0])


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
            if scheme == "tcp":
                _identify(scheduler, deadline)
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


def _identify(scheduler: str, deadline: float) -> None:
    """Refuse a listener at ``scheduler`` that does not answer Dask's handshake and an
    ``identity`` request as a scheduler before ``deadline`` (``time.monotonic()``): one that
    never answers, or sends what is no Dask message. The exchange runs in a thread of its own
    (its own event loop, whatever loop the caller runs), abandoned at the deadline."""
    import asyncio

    from distributed.comm import connect

    answer: list[object] = []

    async def ask() -> object:
        comm = await connect(scheduler, timeout=max(deadline - time.monotonic(), 0.1))
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    def exchange() -> None:
        try:
            answer.append(asyncio.run(asyncio.wait_for(ask(), max(deadline - time.monotonic(), 0.1))))
        except BaseException as exc:  # any failure of the exchange is its answer
            answer.append(exc)

    thread = threading.Thread(target=exchange, name="omniservo-scheduler-probe", daemon=True)
    thread.start()
    thread.join(max(deadline - time.monotonic(), 0.0) + 0.5)
    reply = answer[0] if answer else None
    if isinstance(reply, dict) and reply.get("type") == "Scheduler":
        return
    if reply is None or isinstance(reply, (TimeoutError, asyncio.TimeoutError)):
        why = "it accepted the connection but sent no answer"
    elif isinstance(reply, BaseException):
        why = f"its answer is no Dask message ({reply.__class__.__name__})"
    else:
        why = "its answer is not a Dask scheduler's"
    raise SchedulerError(
        f"--scheduler {scheduler}: no Dask scheduler answered within {CONNECT_TIMEOUT_S:g} s ({why}); "
        "start one with `dask scheduler`"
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
                where = f"--scheduler {scheduler}" if scheduler is not None else f"--workers {workers}"
                _distributed(client, plan, todo, store, where)
        finally:
            appender.close()
    return SweepRun(out, plan, tuple(todo), reused, time.perf_counter() - start)


def _distributed(
    client: Any, plan: SweepPlan, todo: list[int], store: Callable[[int, Any], None], where: str
) -> None:
    """Run chunks ``todo`` on Dask, at most a few per worker in flight, storing each result
    as it arrives. When every worker has left and none has come back within
    :data:`WORKER_TIMEOUT_S`, stop with a :class:`SchedulerError` naming ``where`` (the option
    that chose the cluster)."""
    from distributed import KilledWorker, as_completed

    slots = 2 * max(sum(client.nthreads().values()), 1) + 2
    pending = iter(todo)
    futures: dict[Any, int] = {}
    watch = _WorkerWatch(client, where)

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
        while not queue.is_empty():
            if not queue.has_ready():
                watch.check()
                time.sleep(POLL_S)
                continue
            f = next(queue)
            c = futures[f]
            try:
                table = _fetch(f, watch)
            except KilledWorker:
                raise SchedulerError(
                    f"{where}: chunk {c} (trials {plan.trial_range(c).start}–{plan.trial_range(c).stop - 1}) "
                    "ended every worker that ran it (out of memory?); try a smaller --chunk"
                ) from None
            store(futures.pop(f), table)
            f.release()
            nxt = submit()
            if nxt is not None:
                queue.add(nxt)
    finally:
        for f in futures:
            f.cancel()


def _fetch(future: Any, watch: _WorkerWatch) -> Any:
    """The result of a finished chunk. Fetching it may wait: when the worker holding it died
    before it was sent, the scheduler runs the chunk again, which needs a worker."""
    while True:
        try:
            return future.result(timeout=WORKER_CHECK_S)
        except TimeoutError:
            watch.check()


class _WorkerWatch:
    """Whether a cluster still has a worker, asked at most every :data:`WORKER_CHECK_S`."""

    def __init__(self, client: Any, where: str) -> None:
        self.client = client
        self.where = where
        self.remote = where.startswith("--scheduler ")
        self.asked = time.monotonic()
        self.alone_since: float | None = None

    def check(self) -> None:
        """Raise :class:`SchedulerError` once no worker has been seen for
        :data:`WORKER_TIMEOUT_S`."""
        now = time.monotonic()
        if now - self.asked < WORKER_CHECK_S:
            return
        self.asked = now
        try:
            workers = len(self.client.nthreads(callback_timeout=CONNECT_TIMEOUT_S))
        except Exception:  # a scheduler that does not answer has no worker to offer
            workers = 0
        if workers:
            self.alone_since = None
            return
        if self.alone_since is None:
            self.alone_since = now
        elif now - self.alone_since >= WORKER_TIMEOUT_S:
            hint = f"; start workers with `dask worker {self.where[12:]}`" if self.remote else ""
            raise SchedulerError(
                f"{self.where}: every worker left mid-sweep and none came back within "
                f"{WORKER_TIMEOUT_S:g} s{hint}"
            )
