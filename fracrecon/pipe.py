"""A mesh sent to a stream instead of a file: ``fracrecon run -o -``.

The mesh is written as every output is (:func:`fracrecon.mesh.write_mesh`, inside the
run's output transaction) to a file in a temporary folder of its own
(:func:`stream_path`); the caller sends that file's bytes to the stream
(:func:`send`) only once the whole run has succeeded, so a run that fails sends
nothing, never half a mesh. The folder and the file go when the block ends.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import OutputError
from .mesh import MESH_FORMAT_NAMES

__all__ = ["DEFAULT_FORMAT", "STDOUT", "is_stream", "send", "stream_path"]

#: The output name that means stdout, and the format a mesh is sent in by default
STDOUT = "-"
DEFAULT_FORMAT = "stl"
_CHUNK = 2**20


def is_stream(path: str | os.PathLike | None) -> bool:
    """True for ``-`` (stdout)."""
    return path is not None and os.fspath(path) == STDOUT


@contextlib.contextmanager
def stream_path(mesh_format: str = DEFAULT_FORMAT) -> Iterator[Path]:
    """A path ``stdout.FORMAT`` in a new temporary folder, removed with it after the
    block; ``mesh_format`` one of :data:`fracrecon.mesh.MESH_FORMAT_NAMES`."""
    if mesh_format not in MESH_FORMAT_NAMES:
        raise ValueError(f"mesh_format must be one of {', '.join(MESH_FORMAT_NAMES)}")
    with tempfile.TemporaryDirectory(prefix="fracrecon-stdout-") as folder:
        yield Path(folder) / f"stdout.{mesh_format}"


def send(path: str | os.PathLike, stream: BinaryIO) -> int:
    """Copy the file ``path`` to the binary ``stream`` and flush it; the bytes sent.

    Raises
    ------
    OutputError
        The stream takes no more (a closed pipe, a full disk), naming stdout.
    """
    try:
        with open(path, "rb") as fh:
            shutil.copyfileobj(fh, stream, _CHUNK)
        stream.flush()
    except OSError as exc:
        raise OutputError(
            f"cannot write the mesh to stdout: {exc.strerror or exc}; make room where stdout "
            "goes, or give -o a file name"
        ) from exc
    return os.path.getsize(path)
