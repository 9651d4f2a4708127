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

What a task warns or logs in a worker comes back with its result: the worker catches
its Python warnings (numpy's RuntimeWarning, ``warnings.warn``) and the log records
that reach its root logger, and :func:`run_tasks` gives them to this process's warning
machinery and loggers, task by task in the order of the tasks (not the order they
finish in) and each task's in the order they were made, before it hands on the result
or raises the task's error. So they take the path they take when the gap runs here
(:func:`fracrecon.runtime.library_messages`, :func:`fracrecon.runtime.log_to`), and a
warning repeated by several tasks or workers shows once, as it does in one process.
Tasks that a Dask worker runs in one of its threads are left as they are: the warning
filters are process-wide, and that worker logs them itself.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import itertools
import logging
import multiprocessing
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, ProcessPoolExecutor, wait
from multiprocessing.connection import Connection

from .errors import FracreconError

__all__ = ["gap_pool", "run_tasks", "scheduler_executor", "shared_pool"]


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


class _SharedPool(Executor):
    """A :func:`gap_pool` of ``jobs`` workers, started on its first task (so after the
    caller's input is segmented and its pixels let go, as a pool of one
    :func:`fracrecon.pipeline.reconstruct` is) and kept for the next; :meth:`shutdown`
    lets the workers go."""

    def __init__(self, jobs: int) -> None:
        self._jobs = jobs
        self._workers = contextlib.ExitStack()
        self._pool: ProcessPoolExecutor | None = None
        self._closed = False

    @property
    def running(self) -> bool:
        """Whether the workers are up."""
        return self._pool is not None and not self._closed

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if self._closed:
            raise RuntimeError("cannot submit to a pool that was shut down")
        if self._pool is None:
            self._pool = self._workers.enter_context(gap_pool(self._jobs))
        return self._pool.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._closed = True
        self._workers.close()


@contextlib.contextmanager
def shared_pool(jobs: int) -> Iterator[_SharedPool | None]:
    """One local pool for several :func:`fracrecon.pipeline.reconstruct` calls (their
    ``executor``), or None when ``jobs`` is 1: a run with several labels starts its
    workers once. They start with the first gap; ``shutdown()`` lets them go before the
    block ends (before the last meshing). On an interrupt or an error they are stopped,
    as :func:`gap_pool` stops them."""
    if jobs <= 1:
        yield None
        return
    pool = _SharedPool(jobs)
    with pool._workers:
        yield pool
    pool._closed = True


#: A message of a task: ("warning", (text, category module, category name, file, line))
#: or ("log", the attributes of a LogRecord).
Message = tuple[str, tuple]


class _Collect(logging.Handler):
    """Log records, made picklable (message formatted, no arguments or exception)."""

    def __init__(self, messages: list[Message]) -> None:
        super().__init__(logging.NOTSET)
        self.messages = messages

    def emit(self, record: logging.LogRecord) -> None:
        try:
            attrs = dict(record.__dict__)
            attrs.update(msg=record.getMessage(), args=None, exc_info=None)
            if record.exc_info and not record.exc_text:
                attrs["exc_text"] = logging.Formatter().formatException(record.exc_info)
            attrs.pop("message", None)
            plain = (str, int, float, bool, type(None))
            self.messages.append(
                ("log", tuple((k, v if isinstance(v, plain) else str(v)) for k, v in attrs.items()))
            )
        except Exception:  # pragma: no cover - logging must never raise
            self.handleError(record)


@contextlib.contextmanager
def _captured(level: int) -> Iterator[list[Message]]:
    """In a worker, for one task: its warnings (each distinct one once) and the log
    records at ``level`` and up of fracrecon's loggers (other libraries' at their own
    levels), collected instead of printed."""
    messages: list[Message] = []
    seen: set[tuple] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        key = (str(message), category, filename, lineno)
        if key not in seen:
            seen.add(key)
            named = (category.__module__, category.__qualname__)
            messages.append(("warning", (str(message), *named, filename, lineno)))

    root, ours = logging.getLogger(), logging.getLogger("fracrecon")
    handler, old_level = _Collect(messages), ours.level
    with warnings.catch_warnings():
        warnings.simplefilter("always")  # this process's filters decide, at the replay
        warnings.showwarning = show
        root.addHandler(handler)
        ours.setLevel(level)
        try:
            yield messages
        finally:
            root.removeHandler(handler)
            ours.setLevel(old_level)


def _reporting(level: int, function: Callable, *task) -> tuple[object, list[Message]]:
    """``(function(*task), messages)``, run in a worker; on an error the messages go
    with the exception (``_fracrecon_messages``)."""
    if threading.current_thread() is not threading.main_thread():
        return function(*task), []  # a Dask worker's thread: see the module docstring
    with _captured(level) as messages:
        try:
            result = function(*task)
        except BaseException as exc:
            with contextlib.suppress(AttributeError, TypeError):  # an exception with slots
                exc._fracrecon_messages = messages  # type: ignore[attr-defined]
            raise
    return result, messages


def _category(module: str, name: str) -> type[Warning]:
    """The warning class ``module.name``, or UserWarning when it cannot be imported here."""
    try:
        found = importlib.import_module(module)
        for part in name.split("."):
            found = getattr(found, part)
    except (ImportError, AttributeError):
        return UserWarning
    return found if isinstance(found, type) and issubclass(found, Warning) else UserWarning


#: warning registries of source files that are no loaded module's (see _where)
_registries: dict[str, dict] = {}


def _where(filename: str) -> tuple[str | None, dict]:
    """The module name and warning registry that a warning from ``filename`` has here:
    those of the loaded module of that file, so that a warning a worker and this process
    both give (or several workers) shows once under the "default" filter, as in one
    process."""
    for name, module in list(sys.modules.items()):
        if getattr(module, "__file__", None) == filename:
            return name, module.__dict__.setdefault("__warningregistry__", {})
    return None, _registries.setdefault(filename, {})


def _replay(messages: Iterable[Message]) -> None:
    """A worker's warnings and log records, made again in this process."""
    for kind, payload in messages:
        if kind == "warning":
            text, module, name, filename, lineno = payload
            where, registry = _where(filename)
            category = _category(module, name)
            warnings.warn_explicit(text, category, filename, lineno, where, registry)
        else:
            record = logging.makeLogRecord(dict(payload))
            logger = logging.getLogger(record.name)
            if logger.isEnabledFor(record.levelno):
                logger.handle(record)


class _InOrder:
    """The tasks' messages made again here in the order the tasks were submitted, not
    the order they finish in: the lines are those of one process running the tasks one
    after the other, whatever the number of workers. A task's messages wait for those
    of the tasks before it."""

    def __init__(self) -> None:
        self.held: dict[int, list[Message]] = {}
        self.next = 0

    def result(self, index: int, future: Future) -> object:
        """The task's result after the messages due; on its error, all messages held."""
        try:
            result, messages = future.result()
        except BaseException as exc:
            self.held[index] = getattr(exc, "_fracrecon_messages", [])
            for i in sorted(self.held):
                _replay(self.held.pop(i))
            raise
        self.held[index] = messages
        while self.next in self.held:
            _replay(self.held.pop(self.next))
            self.next += 1
        return result


def _drive(
    executor: Executor,
    function: Callable,
    tasks: Iterator[tuple],
    in_flight: int,
    on_result: Callable,
) -> None:
    """Submit ``function(*task)`` to ``executor``, at most ``in_flight`` at once."""
    level = logging.getLogger("fracrecon").getEffectiveLevel()
    numbered = enumerate(tasks)
    replay = _InOrder()
    pending: dict[Future, int] = {}

    def submit(index: int, task: tuple) -> None:
        pending[executor.submit(_reporting, level, function, *task)] = index

    for index, task in itertools.islice(numbered, in_flight):
        submit(index, task)
    while pending:
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            on_result(*replay.result(pending.pop(future), future))  # type: ignore[misc]
            for index, task in itertools.islice(numbered, 1):
                submit(index, task)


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
    the warnings and log records of the tasks are made again here in the tasks' order
    (see the module docstring). ``2 jobs`` tasks are in flight at most. ``function``
    must be picklable (module level). A local pool is started and stopped here; a
    caller's ``executor`` is not stopped.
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
