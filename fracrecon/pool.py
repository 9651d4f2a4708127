"""Where gap solves run when they run at once: a local process pool, or a Dask cluster.

:func:`run_tasks` feeds tasks to an executor with a bounded number in flight (so the
memory held by waiting results stays bounded) and hands each result to a callback as
it comes. :func:`gap_pool` is the local pool (one FFT thread per worker, Ctrl-C left to
the parent); :func:`scheduler_executor` gives a Dask cluster's executor instead. The
task function is the caller's: :mod:`fracrecon.pipeline` runs the same one in-process
when there is no pool, so the results do not depend on where they were computed.

Workers die with the process that started the pool, even when it cannot stop them (it
was killed with SIGKILL, or SIGHUP ended it): each worker holds the read end of a pipe
whose only write end the parent holds, and a watchdog thread exits the worker when the
pipe reads end-of-file, which the kernel gives when the parent is gone, zombie or not.
(``os.getppid()`` would not do: under the fork server a worker's parent is the fork
server, which lives as long as the workers do.) On Linux the worker also asks for
SIGKILL when its own parent dies (``prctl(PR_SET_PDEATHSIG)``). With the workers gone,
the fork server and the resource tracker see their pipes close and exit too; the tracker
unlinks the semaphores the killed parent left.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from multiprocessing.connection import Connection

from .errors import FracreconError

__all__ = ["gap_pool", "run_tasks", "scheduler_executor"]


def _pool_context():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _signal_on_parent_death() -> None:
    """Linux: the kernel sends this process SIGKILL when its parent dies (best effort)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # no libc to ask: the watchdog still runs
        pass


def _watch_parent(lifeline: Connection) -> None:
    """Block until the parent's end of ``lifeline`` closes, then end this process now."""
    try:
        lifeline.recv_bytes()
    except (EOFError, OSError):
        pass
    os._exit(1)  # not sys.exit: the worker's main thread may be inside a solve


def _start_worker(lifeline: Connection) -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it stops the workers), and
    the worker dies with the parent (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _signal_on_parent_death()
    threading.Thread(
        target=_watch_parent, args=(lifeline,), name="fracrecon-parent-watchdog", daemon=True
    ).start()


@contextlib.contextmanager
def gap_pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """A local pool of ``jobs`` worker processes for gap solves (one FFT thread each).

    Pass it as ``executor`` to several :func:`fracrecon.pipeline.reconstruct` calls to
    keep the workers between them. On an interrupt or an error the running solves are
    stopped instead of awaited.
    """
    context = _pool_context()
    # the workers' lifeline: they get the read end; the write end stays here only, and
    # closes when the pool is done or this process dies
    lifeline, keep_alive = context.Pipe(duplex=False)
    try:
        with ProcessPoolExecutor(
            max_workers=jobs,
            mp_context=context,
            initializer=_start_worker,
            initargs=(lifeline,),
        ) as pool:
            try:
                yield pool
            except BaseException:
                # the process list must be taken before shutdown() forgets it
                processes = list((getattr(pool, "_processes", None) or {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for process in processes:
                    process.terminate()
                raise
    finally:
        keep_alive.close()
        lifeline.close()


def _drive(
    executor: Executor,
    function: Callable,
    tasks: Iterator[tuple],
    in_flight: int,
    on_result: Callable,
) -> None:
    """Submit ``function(*task)`` to ``executor``, at most ``in_flight`` at once."""
    pending = {executor.submit(function, *t) for t in itertools.islice(tasks, in_flight)}
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            on_result(*future.result())
            for task in itertools.islice(tasks, 1):
                pending.add(executor.submit(function, *task))


def run_tasks(
    function: Callable,
    tasks: Iterable[tuple],
    *,
    jobs: int,
    on_result: Callable,
    executor: Executor | None = None,
) -> None:
    """Run ``function(*task)`` for every task on ``jobs`` processes (or on ``executor``).

    ``on_result(*function(*task))`` is called in this thread as each result arrives;
    ``2 jobs`` tasks are in flight at most. ``function`` must be picklable (module
    level). A local pool is started and stopped here; a caller's ``executor`` is
    not stopped.
    """
    tasks = iter(tasks)
    if executor is not None:
        _drive(executor, function, tasks, 2 * jobs, on_result)
        return
    with gap_pool(jobs) as pool:
        _drive(pool, function, tasks, 2 * jobs, on_result)


@contextlib.contextmanager
def scheduler_executor(address: str | None) -> Iterator[Executor | None]:
    """A Dask cluster's executor for a scheduler ``address``, or None (local processes).

    Raises
    ------
    FracreconError
        Dask distributed is not installed (the message names the extra), or the
        scheduler cannot be reached.
    """
    if address is None:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise FracreconError(
            "--scheduler needs Dask distributed: pip install 'fracrecon[dask]'"
        ) from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise FracreconError(f"cannot reach the Dask scheduler {address!r}: {exc}") from exc
    try:
        yield client.get_executor()
    finally:
        client.close()
