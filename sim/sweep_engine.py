"""A sweep's cells on a Dask cluster (dask.distributed): a LocalCluster here, or an existing one.

Every cell not yet done is one Dask task (:func:`sim.sweep.run_cell` in a worker process); results
go to the :class:`sim.sweep_store.ResultStore` as each batch of them comes back. What Dask does
for us: it spreads the cells over the workers, and when a worker dies mid-cell the scheduler runs
that cell again on another (up to ``distributed.scheduler.allowed-failures`` times, default 3,
then the cell is recorded as failed). A cell that raises is a result like any other (its error is
recorded, the sweep goes on). Ctrl-C cancels what has not finished and keeps what has.

A LocalCluster's workers never see SIGINT (:func:`_interrupts_held`): a Ctrl-C in the terminal
reaches the whole process group, and the sweep, not each worker, decides what it means.

References
----------
README.md, "Parameter sweeps: mission-sim sweep"; Dask, "dask.distributed: Resilience".
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from multiprocessing import resource_tracker

from dask.system import CPU_COUNT
from distributed import (
    Client,
    KilledWorker,
    LocalCluster,
    as_completed,
    get_worker,
)
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from protocol.progress import Progress
from sim.sweep import Cell, CellResult, StudyTable, Sweep, run_cell
from sim.sweep_store import ResultStore

__all__ = [
    "STARTED_TOPIC",
    "ClusterError",
    "SweepRun",
    "Work",
    "dask_client",
    "run_cells",
    "says_no_workers",
]

STARTED_TOPIC = "auvloc-sweep-started"
"""The Dask event topic on which a worker says it has started a cell (for the progress bar)."""

CONNECT_TIMEOUT_S = 10.0
"""How long to try to reach an existing scheduler."""

WORKERS_CHECK_S = 2.0
"""How often the cluster's worker count is looked at (Dask's own scheduler-info interval)."""

Work = Callable[[Cell, StudyTable], CellResult]
"""What a cell is: :func:`sim.sweep.run_cell`, or (benchmarks, tests) anything shaped like it."""


class ClusterError(RuntimeError):
    """The cluster cannot be started or reached (exit 1)."""


@dataclass(frozen=True)
class SweepRun:
    """What one run of a sweep did: cells done before it, finished and failed in it, ``lost``
    (cancelled by the cluster, not by us: the scheduler went away), and whether interrupted."""

    total: int
    skipped: int
    ran: int
    failed: int
    lost: int
    interrupted: bool
    elapsed_s: float


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _interrupts_held() -> Iterator[None]:
    """SIGINT blocked while the local cluster starts, then as before in this (the main) thread.

    Every thread started meanwhile, and every process those threads start (the workers, those a
    nanny starts again after one died, the planners they run), inherits the block: a Ctrl-C
    reaches the sweep alone, and one pressed meanwhile waits until the block is lifted here.
    """
    # multiprocessing's resource tracker unblocks SIGINT in the thread that first starts it: here.
    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int | None) -> Iterator[Client]:
    """A Client of the scheduler at ``scheduler`` (``tcp://HOST:8786``), or of a LocalCluster.

    The LocalCluster has ``workers`` processes (default: the cores) of one thread each, on
    loopback (its HTTP server, and dashboard where bokeh is installed, on a free port). Both are closed on leaving, with SIGINT ignored meanwhile (a
    second Ctrl-C must not cut that short). Raises ClusterError.
    """
    with contextlib.ExitStack() as stack:
        stack.callback(signal.signal, signal.SIGINT, signal.getsignal(signal.SIGINT))
        if scheduler is not None:
            # The client logs a traceback for each reconnection attempt; the sweep says it once.
            logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
            try:
                client = stack.enter_context(Client(scheduler, timeout=CONNECT_TIMEOUT_S))
            except (OSError, TimeoutError, ValueError) as exc:
                raise ClusterError(
                    f"cannot reach the Dask scheduler at {scheduler}: {exc}"
                ) from None
        else:
            with _interrupts_held():
                try:
                    cluster = stack.enter_context(
                        LocalCluster(
                            n_workers=workers or CPU_COUNT,
                            threads_per_worker=1,
                            processes=True,
                            host="127.0.0.1",
                            dashboard_address="127.0.0.1:0",
                            silence_logs=logging.CRITICAL,  # a failing cell is reported in its row
                        )
                    )
                except (OSError, TimeoutError) as exc:
                    raise ClusterError(f"cannot start a local Dask cluster: {exc}") from None
                client = stack.enter_context(Client(cluster))
        stack.callback(signal.signal, signal.SIGINT, signal.SIG_IGN)
        yield client


def says_no_workers(before: int | None, now: int) -> bool:
    """Whether a worker count ``now`` (``before`` at the last look, None at the first) is news to
    say: none at the start, or none since the last worker left. Dask waits for workers without a
    word, which looked like a hang; said once, not at every look."""
    return now == 0 and (before is None or before > 0)


@contextlib.contextmanager
def _workers_watched(client: Client, say: Callable[[str], None]) -> Iterator[None]:
    """Meanwhile, a thread looks at the cluster's worker count every WORKERS_CHECK_S (asleep
    between) and says when there are none (:func:`says_no_workers`)."""
    stop = threading.Event()
    address = client.scheduler.address if client.scheduler is not None else "?"

    def watch() -> None:
        before: int | None = None
        while not stop.is_set():
            try:
                # One number a worker. scheduler_info(n_workers=0)["n_workers"] came in 2025
                # (distributed pull request 9045); 2024.8, which pyproject allows, ignores the
                # argument and has no such key, and the KeyError kept the watch silent.
                now = len(client.nthreads())
            except Exception:  # a scheduler gone is the sweep's to report (its cells lost)
                now = -1
            if now >= 0 and says_no_workers(before, now) and not stop.is_set():
                say(f"the cluster at {address} has no workers; waiting for one")
            before = now if now >= 0 else before
            stop.wait(WORKERS_CHECK_S)

    thread = threading.Thread(target=watch, name="auvloc-sweep-workers", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=WORKERS_CHECK_S)  # a look at a scheduler gone may hang: not waited


def _on_worker(work: Work, cell: Cell, study: StudyTable) -> CellResult:
    """The task each cell is: say it started (the progress bar's "running"), run it, say where."""
    worker = get_worker()
    worker.log_event(STARTED_TOPIC, cell.key)
    return replace(work(cell, study), worker=worker.address)


def _failure(cell: Cell, exc: BaseException) -> CellResult:
    """The row of a cell whose task Dask gave up on (its worker died too often, or it did not load)."""
    if isinstance(exc, KilledWorker):
        message = (
            f"its worker died every time it ran it (distributed.scheduler.allowed-failures): {exc}"
        )
    else:
        message = f"{type(exc).__name__}: {exc}"
    return CellResult(cell.key, cell.seed, {}, message, 0.0, 0.0)


def _progress(console: Console | None) -> Progress:
    return Progress(
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("cells, {task.fields[running]} running, {task.fields[failed]} failed"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        # Messages go to stderr all the same, each on one line off a terminal (not cut at 80).
        console=console or Console(stderr=True, soft_wrap=True),
        transient=True,
        disable=console is None,
        speed_estimate_period=3600.0,  # cells may take minutes each
    )


def run_cells(
    client: Client,
    sweep: Sweep,
    store: ResultStore,
    *,
    work: Work = run_cell,
    console: Console | None = None,
) -> SweepRun:
    """Run every cell of ``sweep`` that ``store`` does not hold as done, on ``client``'s cluster.

    Each finished batch is written to ``store`` before the next is awaited. A progress bar goes to
    ``console`` if there is one (:func:`protocol.console.progress_console`). Ctrl-C (KeyboardInterrupt) cancels the
    cells not finished and returns with ``interrupted``.
    """
    started = time.perf_counter()
    done_before = store.done
    todo = [cell for cell in sweep.cells if cell.key not in done_before]
    token = uuid.uuid4().hex[:8]
    lock = threading.Lock()
    running: set[str] = set()
    finished: set[str] = set()
    ran = failed = lost = 0
    interrupted = False
    progress = _progress(console)
    task = progress.add_task(
        "sweep",
        total=len(sweep.cells),
        completed=len(sweep.cells) - len(todo),
        running=0,
        failed=0,
    )

    def on_started(event: tuple[float, str]) -> None:  # on the client's event loop: no blocking
        with lock:
            if event[1] not in finished:
                running.add(event[1])
            count = len(running)
        progress.update(task, running=count)

    def say(message: str) -> None:
        progress.console.print(message, markup=False, highlight=False)

    with progress, _workers_watched(client, say):
        client.subscribe_topic(STARTED_TOPIC, on_started)
        futures = []
        results: list[CellResult] = []
        try:
            futures = [
                client.submit(
                    _on_worker, work, cell, sweep.study, key=f"cell-{token}-{index}", pure=False
                )
                for index, cell in enumerate(todo)
            ]
            cell_of = {future.key: cell for future, cell in zip(futures, todo, strict=True)}
            completed = as_completed(futures)
            for batch in completed.batches():
                results = []
                for future in batch:
                    cell = cell_of[future.key]
                    if future.status in ("pending", "lost"):
                        # Its result died with a worker before we had it: it is run again.
                        completed.add(future)
                        continue
                    if future.status == "finished":
                        results.append(future.result())
                    elif future.status == "error":
                        results.append(_failure(cell, future.exception()))
                    else:
                        lost += 1
                    future.release()  # a result held by a worker that dies is not recomputed
                store.add(results)
                with lock:
                    for result in results:
                        finished.add(result.key)
                        running.discard(result.key)
                    count = len(running)
                ran += len(results)
                failed += sum(not result.ok for result in results)
                progress.update(task, advance=len(results), running=count, failed=failed)
        except KeyboardInterrupt:
            interrupted = True
            progress.stop()
            progress.console.print("interrupted: keeping the cells done, stopping the others")
            with _sigint_ignored():  # a second Ctrl-C must not cut the clean-up short
                store.add(results)  # the batch at hand, had it not been written yet
                client.cancel([future for future in futures if not future.done()])
        finally:
            client.unsubscribe_topic(STARTED_TOPIC)
    return SweepRun(
        total=len(sweep.cells),
        skipped=len(sweep.cells) - len(todo),
        ran=ran,
        failed=failed,
        lost=lost,
        interrupted=interrupted,
        elapsed_s=time.perf_counter() - started,
    )
