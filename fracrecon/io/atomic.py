"""Atomic output: write to a temporary file beside the target, then rename.

:func:`atomic_output` renames its temporary file onto the target as soon as the writer
is done. Inside :func:`output_transaction` the renames wait until the whole block has
succeeded, so a run that writes several files (mesh, volume, report) and fails or is
interrupted half-way leaves every target as it was.

A target marked by :func:`create_only` (an output checked without ``--force``) is placed
with no-replace semantics: a hard link of the finished file, which fails when the target
appeared meanwhile (another run writing the same file), then the temporary name removed.
So of two runs onto the same new files one wins and the other stops with an error; the
winner's files are never replaced.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import os
import re
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ..errors import OutputError

__all__ = [
    "atomic_output",
    "create_only",
    "output_transaction",
    "check_writable_folder",
    "full_suffix",
    "write_text",
]

#: (temporary, target) pairs waiting for the end of the innermost output_transaction
_PENDING: contextvars.ContextVar[list[tuple[Path, Path]] | None] = contextvars.ContextVar(
    "fracrecon_pending_outputs", default=None
)


#: resolved targets that must be created, never replaced (see :func:`create_only`)
_CREATE_ONLY: set[str] = set()


def _key(path: str | os.PathLike) -> str:
    return os.path.normcase(os.path.realpath(path))


def create_only(paths, *, only: bool = True) -> None:
    """Mark ``paths`` as new files: their finished files never replace an existing one.

    With ``only=False`` the mark is taken off (the outputs of a ``--force`` run). The
    latest call for a path decides; a placed file loses its mark.
    """
    for path in paths:
        (_CREATE_ONLY.add if only else _CREATE_ONLY.discard)(_key(path))


def _place(tmp: Path, target: Path) -> tuple[int, int] | None:
    """Put the finished ``tmp`` at ``target``; ``(st_dev, st_ino)`` when it was created new.

    Raises
    ------
    OutputError
        A target marked by :func:`create_only` exists now.
    """
    key = _key(target)
    if key not in _CREATE_ONLY:
        os.replace(tmp, target)
        return None
    try:
        try:
            os.link(tmp, target)
        except FileExistsError:
            raise
        except OSError as exc:  # no hard links here (FAT, some network file systems)
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
                raise
            os.close(os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
            os.replace(tmp, target)  # onto the empty file just made ours
        else:
            os.unlink(tmp)
    except FileExistsError:
        raise OutputError(
            f"{str(target)!r} appeared while this run was working (another run writing the "
            "same file?); it was kept as it is and this run's copy discarded; pass --force "
            "to replace it"
        ) from None
    _CREATE_ONLY.discard(key)
    info = os.stat(target)
    return info.st_dev, info.st_ino


def _undo(created: list[tuple[Path, tuple[int, int]]]) -> None:
    """Remove the files a failed transaction created new (if they are still its own)."""
    for target, identity in created:
        with contextlib.suppress(OSError):
            info = os.stat(target)
            if (info.st_dev, info.st_ino) == identity:
                os.unlink(target)
                _CREATE_ONLY.add(_key(target))


def full_suffix(path: str | os.PathLike) -> str:
    """Lower-case suffix, with ``.nii.gz`` (and other ``.gz``) and 3D Slicer's
    segmentations ``.seg.nrrd``, ``.seg.nhdr`` kept whole."""
    name = Path(path).name.lower()
    suffixes = Path(name).suffixes
    if len(suffixes) >= 2 and (
        suffixes[-1] == ".gz" or (suffixes[-2] == ".seg" and suffixes[-1] in (".nrrd", ".nhdr"))
    ):
        return "".join(suffixes[-2:])
    return suffixes[-1] if suffixes else ""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success.

    On any exception the temporary file is removed and the target is left as it was.
    The temporary name keeps the target's suffix so writers that dispatch on it work.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"output folder {str(folder)!r} does not exist; create it first")
    suffix = full_suffix(target)
    owner = _owner()
    _remove_stale(folder, target.name, suffix)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.{owner}.", suffix=f".tmp{suffix}", dir=folder
        )
    except OSError as exc:
        raise OutputError(f"cannot write in {str(folder)!r}: {exc.strerror}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        pending = _PENDING.get()
        if pending is None:
            _place(tmp, target)
        else:
            pending.append((tmp, target))
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through :func:`atomic_output`."""
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def _owner() -> str:
    """``HOST-PID`` of this process, as it appears in its temporary file names."""
    host = "".join(c if c.isalnum() or c in "-_" else "_" for c in socket.gethostname())
    return f"{host or 'host'}-{os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process, or no permission to ask: assume alive
        return True
    return True


def _remove_stale(folder: Path, name: str, suffix: str) -> None:
    """Remove temporary files of ``name`` left by dead processes of this host.

    A process killed outright (SIGKILL, power loss) cannot remove its temporary file;
    the next write of the same target does. Only files whose ``HOST-PID`` names this
    host and a process that no longer exists are removed, so a concurrent writer (or one
    on another machine sharing the folder) is never touched.
    """
    host = _owner().rsplit("-", 1)[0]
    pattern = re.compile(
        rf"^\.{re.escape(name)}\.{re.escape(host)}-(\d+)\..+\.tmp{re.escape(suffix)}$"
    )
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for entry in entries:
        match = pattern.match(entry.name)
        if match and int(match.group(1)) != os.getpid() and not _alive(int(match.group(1))):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)


def _remove(paths: list[Path]) -> None:
    for tmp in paths:
        with contextlib.suppress(OSError):
            tmp.unlink()


@contextlib.contextmanager
def output_transaction() -> Iterator[None]:
    """Hold back the renames of every :func:`atomic_output` in the block until it ends.

    When the block succeeds the temporary files are renamed onto their targets, in the
    order they were written; when it raises (an error, Ctrl-C, SIGTERM) they are removed
    and no target is touched. A transaction inside another joins the outer one.

    Raises
    ------
    OutputError
        A rename fails; the files not yet renamed are removed.
    """
    if _PENDING.get() is not None:
        yield
        return
    pending: list[tuple[Path, Path]] = []
    token = _PENDING.set(pending)
    try:
        yield
    except BaseException:
        _remove([tmp for tmp, _ in pending])
        raise
    finally:
        _PENDING.reset(token)
    created: list[tuple[Path, tuple[int, int]]] = []
    for k, (tmp, target) in enumerate(pending):
        try:
            identity = _place(tmp, target)
        except (OSError, OutputError) as exc:
            _remove([t for t, _ in pending[k:]])
            _undo(created)  # the new files go again; replaced ones cannot come back
            undone = {t for t, _ in created}
            done = ", ".join(repr(str(t)) for _, t in pending[:k] if t not in undone) or "none"
            if isinstance(exc, OutputError):
                raise OutputError(f"{exc}; outputs already written: {done}") from None
            raise OutputError(
                f"cannot rename the finished {str(target)!r} into place: {exc.strerror}; "
                f"outputs already written: {done}"
            ) from exc
        if identity is not None:
            created.append((target, identity))


def check_writable_folder(path: str | os.PathLike) -> Path:
    """The folder of output ``path``, after checking it exists and takes new files.

    The check creates and removes an empty hidden file there, which answers for
    permissions, read-only mounts and ACLs alike (``os.access`` does not, for root).

    Raises
    ------
    OutputError
        The folder does not exist, is not a folder, or a file cannot be created in it.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.exists():
        raise OutputError(
            f"output folder {str(folder)!r} of {str(target)!r} does not exist; create it first"
        )
    if not folder.is_dir():
        raise OutputError(f"{str(folder)!r} (the folder of {str(target)!r}) is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".fracrecon-write-check.", dir=folder)
    except OSError as exc:
        raise OutputError(
            f"cannot write in the output folder {str(folder)!r} of {str(target)!r}: "
            f"{exc.strerror}; choose a writable folder"
        ) from exc
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    return folder
