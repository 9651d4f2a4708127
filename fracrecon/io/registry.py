"""The format tables: which reader reads an input, which writer writes a volume.

A new input format is one module (``SUFFIXES`` and ``read(paths, options)``) plus one
row of :data:`READERS`; a new volume format is a writer plus its suffixes in
:data:`VOLUME_FORMATS`. :func:`fracrecon.io.read_stack`,
:func:`fracrecon.io.detect_format`, the text :data:`SUPPORTED` and the output checks
are derived from the tables, never from a list of formats of their own.

Picking the reader of a file (:func:`reader_for`)
-------------------------------------------------
1. The suffix (:func:`~fracrecon.io.atomic.full_suffix`: lower case, ``.nii.gz`` and
   ``.seg.nrrd`` whole) is one of a row's ``suffixes``.
2. Else the first row whose ``sniff`` recognises the file's bytes (the DICM marker at
   offset 128; the NRRD magic line; the PNG, TIFF, JPEG and BMP signatures).
3. Else a file with no suffix at all goes to the row that ``takes_no_suffix`` (DICOM).

A folder given as input goes to the row that ``reads_folders`` (a DICOM series).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import OutputError
from . import dicom, images, nifti, nrrd
from ._common import ReadOptions
from .atomic import full_suffix

if TYPE_CHECKING:
    import numpy as np

    from ..stack import SliceStack

__all__ = [
    "READERS",
    "SUPPORTED",
    "VOLUME_FORMATS",
    "ReadOptions",
    "Reader",
    "check_volume_path",
    "folder_reader",
    "reader_for",
    "supported_formats",
    "write_volume",
]


@dataclass(frozen=True)
class Reader:
    """One input format of :func:`fracrecon.io.read_stack`: how it is known and read.

    Attributes
    ----------
    name : str
        The format's name in messages (``'DICOM'``).
    family : str
        Its key, as :func:`fracrecon.io.detect_format` returns it (``'dicom'``).
    suffixes : tuple of str
        Lower-case file suffixes, ``.nii.gz`` whole.
    read : callable
        ``read(paths: list[Path], options: ReadOptions) -> SliceStack``.
    what : str
        What the user gives, as :data:`SUPPORTED` lists it (``'one NIfTI volume'``); a
        reader of one file at a time also says it in the refusal of several files.
    sniff : callable, optional
        ``sniff(path) -> bool``: the file's bytes are of this format, whatever its name.
    many_files : bool
        The reader takes several files (one per slice); otherwise one file at a time.
    reads_folders : bool
        A folder given as input is read by this reader, as one series.
    takes_no_suffix : bool
        A file with no suffix and no known signature is tried with this reader.
    also_reads : callable, optional
        ``also_reads(path) -> list[Path]``: the files besides ``path`` that reading it
        reads (an NRRD header's detached data files; for the row that
        ``reads_folders``, the files of a folder given as input, those of its
        sub-folders included), so that no output is ever one of them.
    """

    name: str
    family: str
    suffixes: tuple[str, ...]
    read: Callable[[list[Path], ReadOptions], SliceStack]
    what: str
    sniff: Callable[[str | os.PathLike], bool] | None = None
    many_files: bool = True
    reads_folders: bool = False
    takes_no_suffix: bool = False
    also_reads: Callable[[Path], list[Path]] | None = None

    def describe(self) -> str:
        """This row's part of :data:`SUPPORTED`: what is given and its suffixes."""
        listed = ", ".join(self.suffixes) + (", or no suffix" if self.takes_no_suffix else "")
        return f"{self.what} ({listed})"


#: The input formats, in the order their signatures are tried.
READERS: tuple[Reader, ...] = (
    Reader(
        name="DICOM",
        family="dicom",
        suffixes=dicom.SUFFIXES,
        read=dicom.read,
        what="DICOM files",
        sniff=dicom.is_dicom_file,
        reads_folders=True,
        takes_no_suffix=True,
        also_reads=dicom.folder_files,
    ),
    Reader(
        name="NIfTI",
        family="nifti",
        suffixes=nifti.SUFFIXES,
        read=nifti.read,
        what="one NIfTI volume",
        many_files=False,
    ),
    Reader(
        name="NRRD",
        family="nrrd",
        suffixes=nrrd.SUFFIXES,
        read=nrrd.read,
        what="one NRRD volume or 3D Slicer segmentation",
        sniff=nrrd.is_nrrd_file,
        many_files=False,
        also_reads=nrrd.data_files,
    ),
    Reader(
        name="image",
        family="image",
        suffixes=images.SUFFIXES,
        read=images.read,
        what="image files, one per slice",
        sniff=images.is_image_file,
    ),
)


def supported_formats(readers: tuple[Reader, ...] | None = None) -> str:
    """The text that lists what ``readers`` (default :data:`READERS`) read, for messages."""
    readers = READERS if readers is None else readers
    folders = [f"a folder holding one {r.name} series" for r in readers if r.reads_folders]
    return "; ".join(folders + [r.describe() for r in readers])


#: What the readers read, as error messages list it.
SUPPORTED = supported_formats()


def reader_for(path: str | os.PathLike) -> Reader | None:
    """The row of :data:`READERS` that reads the file ``path``, or ``None`` if none does.

    The suffix decides; without a known suffix the file's bytes do (each row's
    ``sniff``, in table order); a file with no suffix at all goes to the row that
    ``takes_no_suffix``. ``path`` is taken for a file: folders are the business of
    :func:`folder_reader`. Only a regular file is sniffed: opening a FIFO (or a
    terminal) would wait for a writer.
    """
    suffix = full_suffix(path)
    for reader in READERS:
        if suffix in reader.suffixes:
            return reader
    if os.path.isfile(path):  # a FIFO or a device is never opened: a read could block
        for reader in READERS:
            if reader.sniff is not None and reader.sniff(path):
                return reader
    if not Path(path).suffix:
        for reader in READERS:
            if reader.takes_no_suffix:
                return reader
    return None


def folder_reader() -> Reader:
    """The row of :data:`READERS` that reads a folder (a DICOM series)."""
    return next(reader for reader in READERS if reader.reads_folders)


#: Volume writers by suffix: ``write(path, volume, plane_positions, stack, *, offset,
#: fill, label_map[, label_value, segments]) -> Path``, each readable back by a row of
#: :data:`READERS` (``label_map``: the label map, ``label_value`` where ``phase > 0``,
#: instead of the phase; ``label_value=None``: the volume holds the labels; a
#: ``.seg.nrrd`` is always a label map, as a 3D Slicer segmentation, whose segments take
#: the identities ``segments`` gives).
VOLUME_FORMATS: dict[str, Callable[..., Path]] = {
    **{suffix: nifti.write_volume for suffix in nifti.SUFFIXES},
    ".nrrd": nrrd.write_volume,
    ".seg.nrrd": nrrd.write_segmentation,
}


def _either(suffixes: Iterable[str]) -> str:
    """``'.a or .b'``, ``'.a, .b or .c'``."""
    names = list(suffixes)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def check_volume_path(path: str | os.PathLike, *, option: str | None = "--volume") -> Path:
    """Check, before any work, that ``path`` names a volume format of :data:`VOLUME_FORMATS`.

    Parameters
    ----------
    path : path-like
        The volume file to write; the suffix counts in any case (``.NII.GZ``).
    option : str or None
        The command-line option that named the file, first in the message; ``None``
        says ``volume`` instead.

    Returns
    -------
    Path

    Raises
    ------
    OutputError
        The suffix is not one of :data:`VOLUME_FORMATS`, e.g. ``--volume 'x.vtk': use a
        .nii, .nii.gz, .nrrd or .seg.nrrd file name``.
    """
    path = Path(path)
    if full_suffix(path) not in VOLUME_FORMATS:
        raise OutputError(
            f"{option or 'volume'} {str(path)!r}: use a {_either(VOLUME_FORMATS)} file name"
        )
    return path


def write_volume(
    path: str | os.PathLike,
    volume: np.ndarray,
    plane_positions: np.ndarray,
    stack: SliceStack,
    *,
    offset: tuple[int, int] = (0, 0),
    fill: float = -1.0,
    label_map: bool = False,
    label_value: int | None = 1,
    segments=None,
) -> Path:
    """Write a (Z, Y, X) volume in the world frame of ``stack``, by the suffix of ``path``.

    The writer of :data:`VOLUME_FORMATS` for the suffix gets the arguments as they are;
    they mean what they mean for :func:`fracrecon.io.nifti.write_volume` (``.nii``,
    ``.nii.gz``). With ``label_map`` the file holds ``label_value`` where ``phase > 0``
    (a NIfTI one with intent NIFTI_INTENT_LABEL), in the smallest integer type that
    holds it; ``label_value=None``: ``volume`` holds the label values (a multi-label
    map); ``segments``: each label value's segment identity in a ``.seg.nrrd``
    (:func:`fracrecon.io.nrrd.segment_identities`). ``label_value`` and ``segments``
    go to the writer only with ``label_map``. Returns the written file.

    Raises
    ------
    OutputError
        The suffix is not a volume format, or the file cannot be written.
    ParameterError
        The volume and positions do not fit each other or the stack.
    """
    writer = VOLUME_FORMATS.get(full_suffix(path))
    if writer is None:
        raise OutputError(
            f"cannot write {str(path)!r}: a volume is written as {_either(VOLUME_FORMATS)}"
        )
    labels = {"label_value": label_value, "segments": segments} if label_map else {}
    return writer(
        path,
        volume,
        plane_positions,
        stack,
        offset=offset,
        fill=fill,
        label_map=label_map,
        **labels,
    )
