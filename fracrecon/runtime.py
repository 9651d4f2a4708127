"""What a command runs inside: failures as one line and an exit code, SIGTERM and SIGHUP,
logging.

The command line (:mod:`fracrecon.cli`) wraps every command body in :func:`guarded`; a
script or a service embedding fracrecon can do the same. Nothing here depends on click:
the caller passes the function that writes a line to the user.

- :func:`failure` maps an exception to its one-line message and exit code: 1 for a
  FracreconError, an OSError, a MemoryError and anything else (the last as an internal
  error: a bug), 130 for Ctrl-C, 143 for SIGTERM, 129 for SIGHUP (128 + the signal's
  number, as a shell reports a process that the signal ended).
- :func:`sigterm_raises` turns SIGTERM into :class:`Terminated` (a KeyboardInterrupt)
  and SIGHUP (a closed terminal, a dropped ssh connection) into :class:`HungUp`, so the
  cleanup of an interrupted run (temporary files, worker processes) runs alike. A
  SIGHUP that is ignored (``nohup``) stays ignored.
- :func:`log_to` routes the library's log records to the user as ``level: message``.
- :func:`library_messages` turns other libraries' warnings (Python warnings such as
  numpy's RuntimeWarning or Pillow's DecompressionBombWarning, and their log records)
  into info lines of fracrecon's, shown only when verbose, so that a normal run prints
  only fracrecon's own lines. Those made in the worker processes of
  :func:`fracrecon.pool.run_tasks` come back with each result and are made again in
  this process, so they take the same path.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from .errors import FracreconError

__all__ = [
    "Failure",
    "HungUp",
    "Terminated",
    "failure",
    "guarded",
    "library_messages",
    "log_to",
    "sigterm_raises",
]

logger = logging.getLogger("fracrecon")
_library = logging.getLogger("fracrecon.library")  # other libraries' messages, relayed


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that cleanup runs as for Ctrl-C."""


class HungUp(Terminated):
    """SIGHUP (the terminal closed, the ssh connection dropped), raised as SIGTERM is."""


#: the signals :func:`sigterm_raises` turns into exceptions, and the exception of each
_RAISED: dict[int, type[Terminated]] = {signal.SIGTERM: Terminated}
if hasattr(signal, "SIGHUP"):  # POSIX
    _RAISED[signal.SIGHUP] = HungUp


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """For one block, SIGTERM raises :class:`Terminated` and SIGHUP :class:`HungUp`; the
    old handlers are restored. A SIGHUP ignored when the block starts (``nohup``) is left
    ignored."""

    def handler(signum, frame) -> None:
        for other in _RAISED:  # a second signal must not cut the cleanup
            signal.signal(other, signal.SIG_IGN)
        raise _RAISED[signum]()

    previous: dict[int, object] = {}
    try:
        for signum in _RAISED:
            if signum != signal.SIGTERM and signal.getsignal(signum) is signal.SIG_IGN:
                continue
            previous[signum] = signal.signal(signum, handler)
    except ValueError:  # not the main thread (an embedding application): leave signals alone
        yield
        return
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


class _LineHandler(logging.Handler):
    """Log records as ``level: message`` lines through ``write``."""

    def __init__(self, write: Callable[[str], None]) -> None:
        super().__init__()
        self.write = write

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.write(f"{record.levelname.lower()}: {record.getMessage()}")
        except Exception:  # pragma: no cover - logging must never raise
            self.handleError(record)


@contextlib.contextmanager
def log_to(write: Callable[[str], None], *, quiet: bool, verbose: bool) -> Iterator[None]:
    """Route the library's log records to ``write`` for one block, then restore.

    Errors only when ``quiet``, info and up when ``verbose``, warnings and up otherwise.
    """
    handler = _LineHandler(write)
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.ERROR if quiet else logging.INFO if verbose else logging.WARNING)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


class _Relay(logging.Handler):
    """Another library's log record that no handler took, as an info record of ours."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            _library.info("%s %s: %s", record.name, record.levelname.lower(), record.getMessage())
        except Exception:  # pragma: no cover - logging must never raise
            self.handleError(record)


@contextlib.contextmanager
def library_messages(*, debug: bool = False) -> Iterator[None]:
    """For one block, other libraries' warnings become info records of fracrecon's.

    Python warnings (numpy, trimesh, Pillow, matplotlib) and the log records of other
    libraries that no handler takes (Python would print them raw on stderr) are logged
    by the ``fracrecon.library`` logger at INFO: under :func:`log_to` they are shown
    only when verbose. With ``debug`` both are left as Python shows them. The warning
    filters, ``warnings.showwarning`` and ``logging.lastResort`` are restored after.
    """
    if debug:
        yield
        return

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        _library.info("%s: %s (%s:%s)", category.__name__, message, filename, lineno)

    previous = logging.lastResort
    with warnings.catch_warnings():
        warnings.showwarning = show
        logging.lastResort = _Relay(logging.WARNING)
        try:
            yield
        finally:
            logging.lastResort = previous


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


@dataclass(frozen=True)
class Failure:
    """How a command failed: the line to show, the exit code, and the exception."""

    message: str
    code: int
    exception: BaseException


def failure(exc: BaseException, *, kept: str, newline: str = "") -> tuple[str, int]:
    """The one-line message and exit code of a command that raised ``exc``.

    ``kept`` says what happened to the outputs (for an interrupt); ``newline`` ends a
    progress line first.
    """
    if isinstance(exc, FracreconError):
        return f"error: {_one_line(exc)}", 1
    if isinstance(exc, HungUp):
        return f"{newline}hung up (SIGHUP): the run was stopped; {kept}", 129
    if isinstance(exc, Terminated):
        return f"{newline}terminated (SIGTERM): the run was stopped; {kept}", 143
    if isinstance(exc, KeyboardInterrupt):
        return f"{newline}interrupted (Ctrl-C): the run was stopped; {kept}", 130
    if isinstance(exc, MemoryError):
        return (
            "error: out of memory; reduce the need with --dtype float32, a smaller --nz, "
            "fewer --nh or --jobs, or cropped images",
            1,
        )
    if isinstance(exc, OSError):
        where = f"{exc.filename}: " if exc.filename else ""
        return (
            f"error: {where}{_one_line(exc.strerror or exc)} "
            f"({type(exc).__name__}; rerun with --debug for the traceback)",
            1,
        )
    return (
        f"error: internal error: {type(exc).__name__}: {_one_line(exc)}; this is a bug, "
        "rerun with --debug and report the traceback",
        1,
    )


def guarded(
    body: Callable[[], None],
    *,
    write: Callable[[str], None],
    quiet: bool = False,
    verbose: bool = False,
    transaction: bool = False,
    newline: str = "",
    passthrough: tuple[type[BaseException], ...] = (),
    debug: bool = False,
) -> Failure | None:
    """Run ``body``; give None when it succeeds, else its :class:`Failure`.

    The library's log lines go to ``write`` meanwhile, other libraries' warnings too
    when ``verbose`` (:func:`library_messages`; as Python shows them with ``debug``),
    and SIGTERM and SIGHUP raise. With
    ``transaction`` the outputs ``body`` writes are renamed into place only when it
    succeeds (:func:`fracrecon.io.atomic.output_transaction`), so a failed or stopped
    run leaves every output file as it was. Exceptions of the ``passthrough`` types
    (the caller's own exits) are raised as they are.
    """
    from .io.atomic import output_transaction

    kept = (
        "no output file was written or changed"
        if transaction
        else "no output was written for the unfinished step"
    )
    try:
        with (
            log_to(write, quiet=quiet, verbose=verbose),
            library_messages(debug=debug),
            sigterm_raises(),
        ):
            with output_transaction() if transaction else contextlib.nullcontext():
                body()
    except passthrough:
        raise
    except BaseException as exc:
        if not isinstance(exc, Exception | KeyboardInterrupt):
            raise  # SystemExit, GeneratorExit: not a failure of the run
        return Failure(*failure(exc, kept=kept, newline=newline), exc)
    return None
