"""Readers: image files, DICOM series, NIfTI and NRRD volumes -> SliceStack; the writers.

:func:`read_stack` picks the reader from what it is given::

    read_stack(["series_folder/"])          # DICOM series, ordered by header position
    read_stack(["ct.nii.gz"], axis=2)       # NIfTI volume, slices along voxel axis 2
    read_stack(["seg.seg.nrrd"])            # NRRD volume or 3D Slicer segmentation
    read_stack(["a.png", "b.png", "c.png"]) # images stacked in the order given

The formats are rows of the tables in :mod:`fracrecon.io.registry`: :data:`READERS`
(suffixes, magic bytes, the reader) and :data:`VOLUME_FORMATS` (the volume writers by
suffix); a new format is one module and one row.
"""

from __future__ import annotations

import contextlib
import logging
import os
import stat
from collections.abc import Sequence
from pathlib import Path

from ..errors import InputError
from ..stack import SliceStack
from . import dicom, images, nifti, nrrd  # noqa: F401 - the reader modules, as attributes
from ._common import ReadOptions, one_file
from .dicom import read_series
from .images import read_image, read_images
from .nifti import read_nifti
from .nrrd import read_nrrd
from .registry import (
    READERS,
    SUPPORTED,
    VOLUME_FORMATS,
    Reader,
    check_volume_path,
    folder_reader,
    reader_for,
    write_volume,
)

__all__ = [
    "READERS",
    "SUPPORTED",
    "VOLUME_FORMATS",
    "ReadOptions",
    "Reader",
    "check_volume_path",
    "detect_format",
    "file_kind",
    "input_files",
    "read_stack",
    "read_series",
    "read_nifti",
    "read_nrrd",
    "read_image",
    "read_images",
    "reader_for",
    "write_volume",
]

logger = logging.getLogger(__name__)


def detect_format(path: str | os.PathLike) -> str | None:
    """Family of a file: ``'dicom'``, ``'nifti'``, ``'nrrd'``, ``'image'``, or ``None``.

    The suffix decides; without a known suffix the magic bytes do (DICM at offset 128,
    the NRRD magic line, PNG/TIFF/JPEG/BMP signatures); a file with no suffix at all is
    tried as DICOM. The family is the ``family`` of the row
    :func:`~fracrecon.io.registry.reader_for` picks.
    """
    reader = reader_for(path)
    return None if reader is None else reader.family


#: what :func:`stat.S_IFMT` of a file that is neither regular nor a folder is, in words
_KINDS = {
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


def file_kind(mode: int) -> str:
    """What a file of ``st_mode`` ``mode`` that is not a regular one is, in words
    (``'a FIFO (named pipe)'``, ``'a character device'``, ...)."""
    return _KINDS.get(stat.S_IFMT(mode), "not a regular file")


def input_files(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """Every file that reading ``inputs`` may read: the inputs themselves, and what their
    readers read besides (each row's ``also_reads``: an NRRD header's detached data
    files; a folder's files, those of a study folder's sub-folders included).

    For the output checks, before any work: nothing is decoded, a special file is never
    opened, and a path that cannot be looked at is given as it is (the reader says why).
    """
    files = []
    for item in map(Path, inputs):
        files.append(item)
        with contextlib.suppress(OSError, ValueError):
            mode = item.stat().st_mode
            reader = None
            if stat.S_ISDIR(mode):
                reader = folder_reader()
            elif stat.S_ISREG(mode):
                reader = reader_for(item)
            if reader is not None and reader.also_reads is not None:
                files.extend(reader.also_reads(item))
    return files


def read_stack(
    inputs: Sequence[str | os.PathLike],
    *,
    axis: int = 2,
    spacing: Sequence[float] | None = None,
    default_slice_spacing: float = 1.0,
    volume_index: int | None = None,
    memory_limit: int | None = None,
    series: str | None = None,
) -> SliceStack:
    """Read slices from a DICOM folder, DICOM files, a NIfTI or NRRD volume or image files.

    Parameters
    ----------
    inputs : sequence of path-like
        One folder (a DICOM series), one ``.nii``/``.nii.gz`` file, one ``.nrrd``,
        ``.nhdr`` or ``.seg.nrrd`` file (a 3D Slicer segmentation), one or more DICOM
        files (ordered by header position), or one or more image files (stacked in
        the order given). All files must be of one family.
    axis : {0, 1, 2}
        NIfTI and NRRD: the voxel axis to slice along.
    spacing : (dx, dy, dz) tuple of float, optional
        Column, row and slice spacing in mm. For images it sets the geometry; for
        DICOM and NIfTI it overrides the header (positions become ``k * dz``), with
        a logged warning.
    default_slice_spacing : float
        Slice spacing in mm for image files when ``spacing`` is not given.
    volume_index : int, optional
        NIfTI and NRRD: the volume of a 4D file (a segmentation's layer).
    memory_limit : int, optional
        Bytes the decoded pixels may take, checked from the file headers before any
        pixel is decompressed; default the memory available now.
    series : str, optional
        DICOM only: the series to read from files (or a folder) holding several, by
        SeriesInstanceUID, else SeriesNumber, else SeriesDescription (any case).

    Returns
    -------
    SliceStack

    Raises
    ------
    InputError
        A path does not exist, the format is not supported, the files mix families,
        or the chosen reader fails.
    ResourceError
        The headers say the pixels decode to more than ``memory_limit``.
    ParameterError
        ``spacing``, ``default_slice_spacing``, ``axis`` or ``series`` is invalid.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    options = ReadOptions(
        axis=axis,
        spacing=spacing,
        default_slice_spacing=default_slice_spacing,
        volume_index=volume_index,
        memory_limit=memory_limit,
        series=series,
    )
    paths = _existing(inputs)
    reader = _reader_of(paths)
    if not reader.many_files:
        one_file(paths, reader.what)
    return reader.read(paths, options)


def _existing(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """The inputs as paths, each of which exists and is a regular file or a folder (else
    an InputError naming it: a FIFO, ``/dev/stdin`` or a device is refused at once)."""
    paths = [Path(p) for p in inputs]
    if not paths:
        raise InputError(f"no input given; supported: {SUPPORTED}")
    for p in paths:
        try:
            mode = p.stat().st_mode
        except FileNotFoundError:
            raise InputError(f"input {str(p)!r} does not exist") from None
        except OSError as exc:  # a name too long, a loop of links, no permission, ...
            raise InputError(f"cannot open input {str(p)!r}: {exc.strerror}") from exc
        if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):  # reading it could wait for ever
            raise InputError(
                f"input {str(p)!r} is {file_kind(mode)}, not a regular file; fracrecon reads "
                "regular files and folders only: save the data to a file and give that"
            )
    return paths


def _reader_of(paths: list[Path]) -> Reader:
    """The one row of the reader table that reads all of ``paths``."""
    folders = [p for p in paths if p.is_dir()]
    if folders:
        reader = folder_reader()
        if len(paths) > 1:
            raise InputError(
                f"{str(folders[0])!r} is a folder; give one {reader.name} folder on its own, "
                "or a list of files"
            )
        return reader
    readers = []
    for p in paths:
        reader = reader_for(p)
        if reader is None:
            raise InputError(f"{str(p)!r}: unsupported format; supported are {SUPPORTED}")
        readers.append(reader)
    if len({r.family for r in readers}) > 1:
        seen: dict[str, tuple[Reader, Path]] = {}
        for p, r in zip(paths, readers, strict=True):
            seen.setdefault(r.family, (r, p))
        examples = ", ".join(f"{r.name} ({p.name!r})" for r, p in seen.values())
        raise InputError(f"inputs mix formats: {examples}; give files of one format only")
    return readers[0]
