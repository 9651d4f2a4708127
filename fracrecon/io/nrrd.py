"""NRRD volumes and 3D Slicer segmentations -> SliceStack; the reconstructed volume -> NRRD.

Reading (``.nrrd``, ``.nhdr`` with a detached data file, Slicer's ``.seg.nrrd``) needs
pynrrd (``pip install 'fracrecon[nrrd]'``), which parses the header; writing needs
nothing beyond numpy.

Reading no more than declared
-----------------------------
The data is read here, not by pynrrd, and never past what the header declares: raw data
up to its ``sizes x type`` bytes (a longer file is read that far, with a warning), gzip
and bzip2 data decoded a bounded piece at a time until those bytes are out (one more is
an error: a decompression bomb costs what its header declares, which the memory limit
bounds before any byte is decoded). A data file must be a regular file (it is opened
without blocking, so a FIFO is refused, not waited on); one outside the header's folder
is read, and logged.

Geometry
--------
NRRD lists its axes fastest first. With the ``space directions`` column ``d_i`` of
spatial axis ``i`` (mm per voxel step, in the ``space`` of the file) and ``space
origin`` ``o`` (the centre of the first voxel), voxel ``(i, j, k)`` sits at
``o + i d_0 + j d_1 + k d_2``. That is the affine ``A`` of a NIfTI file, so slices are
taken along voxel axis ``--axis`` exactly as :mod:`fracrecon.io.nifti` takes them::

    dx = |A[:3, ax_x]|   dy = |A[:3, ax_y]|   dz = |A[:3, a]|   origin = o

``space: left-posterior-superior`` (or ``LPS``) gives a stack in frame ``'LPS'``,
``right-anterior-superior`` (``RAS``) one in frame ``'RAS'``; any other space, or none,
is refused: without it the file does not say where the patient is.

Non-spatial axes
----------------
At most one axis may have ``none`` as its space direction (a ``list`` or ``vector``
axis, e.g. Slicer's layers); ``--volume-index`` picks one volume along it. A
segmentation (``Segment0_ID`` and friends, as Slicer writes them) stores segments as one
3D label volume (each segment's ``Segment{N}_LabelValue``), or, when segments overlap, as
one such volume per layer (``Segment{N}_Layer``) along a leading ``list`` axis. The label
volume is read as a NIfTI label map is, so ``--label N`` picks the segment of label value
N and ``--label each`` meshes every one. Layers whose values never share a voxel and
never repeat a label are merged into one label volume; otherwise ``--volume-index``
names the layer. The stack carries the segment table in its ``header_info``
(:func:`fracrecon.segment.segment_info`), so ``--label NAME`` finds a segment by name;
:func:`segment_layer` gives the layer a name needs, from the header alone. The table
also carries each segment's :data:`IDENTITY_KEYS` (``Segment{N}_Color``, ``_Tags``, ...),
which :func:`segment_identities` gives a writer, so a written segment keeps them.

Writing
-------
:func:`write_volume` writes the float32 phase (or a label map: the label's value where
``phase > 0``, or a volume of labels, in uint8, uint16 or int32) as a gzip NRRD in LPS
mm, as 3D Slicer writes volumes; :func:`write_segmentation` writes the label map as a
Slicer segmentation (``.seg.nrrd``) of one segment per label value, each with its input
segment's identity (or named after the file), with the keys Slicer's segmentation
storage node writes. Both write one plane at a time, atomically.
"""

from __future__ import annotations

import bz2
import dataclasses
import gzip
import logging
import math
import os
import re
import stat
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError, ParameterError, ResourceError
from ..segment import (
    NamedSegment,
    find_segment,
    is_segment_name,
    segment_info,
    segment_table,
)
from ..stack import SliceStack, geometry_problem
from ._common import (
    ReadOptions,
    check_decoded_size,
    one_file,
    spacing_overridden,
    warnings_logged,
)
from .atomic import atomic_output, full_suffix
from .nifti import _check_window, _even_planes, label_dtype, plane_function

__all__ = [
    "SEGMENTATION_SUFFIXES",
    "SUFFIXES",
    "is_nrrd_file",
    "read",
    "read_nrrd",
    "IDENTITY_KEYS",
    "segment_identities",
    "segment_layer",
    "write_segmentation",
    "write_volume",
]

logger = logging.getLogger(__name__)

#: Slicer segmentations, a full suffix of their own (``full_suffix`` keeps ``.seg.nrrd``)
SEGMENTATION_SUFFIXES = (".seg.nrrd", ".seg.nhdr")
SUFFIXES = (".nrrd", ".nhdr", *SEGMENTATION_SUFFIXES)

#: the spaces read, by their NRRD names (and abbreviations), as stack frames
_SPACES = {
    "left-posterior-superior": "LPS",
    "lps": "LPS",
    "right-anterior-superior": "RAS",
    "ras": "RAS",
}
_SPACE_NAMES = {"LPS": "left-posterior-superior", "RAS": "right-anterior-superior"}
_LPS_FROM_RAS = np.diag([-1.0, -1.0, 1.0])

#: what Slicer gives a first segment (its "tissue" colour), and calls the representation
_SEGMENT_COLOR = "0.501961 0.682353 0.501961"
_LABELMAP = "Binary labelmap"
#: the colours Slicer gives new segments, in turn (its GenericAnatomyColors from 1:
#: tissue, bone, skin, connective tissue, blood, organ, mass, muscle)
_SEGMENT_COLORS = (
    _SEGMENT_COLOR,
    "0.945098 0.839216 0.568627",
    "0.694118 0.478431 0.396078",
    "0.435294 0.721569 0.823529",
    "0.847059 0.396078 0.309804",
    "0.866667 0.509804 0.396078",
    "0.564706 0.933333 0.564706",
    "0.752941 0.407843 0.345098",
)

#: numpy's code of each NRRD ``type`` (the spec's names; ``block`` is not read)
_TYPES = {
    **dict.fromkeys(("signed char", "int8", "int8_t"), "i1"),
    **dict.fromkeys(("uchar", "unsigned char", "uint8", "uint8_t"), "u1"),
    **dict.fromkeys(("short", "short int", "signed short", "signed short int"), "i2"),
    **dict.fromkeys(("int16", "int16_t"), "i2"),
    **dict.fromkeys(("ushort", "unsigned short", "unsigned short int", "uint16"), "u2"),
    "uint16_t": "u2",
    **dict.fromkeys(("int", "signed int", "int32", "int32_t"), "i4"),
    **dict.fromkeys(("uint", "unsigned int", "uint32", "uint32_t"), "u4"),
    **dict.fromkeys(("longlong", "long long", "long long int", "signed long long"), "i8"),
    **dict.fromkeys(("signed long long int", "int64", "int64_t"), "i8"),
    **dict.fromkeys(("ulonglong", "unsigned long long", "unsigned long long int"), "u8"),
    **dict.fromkeys(("uint64", "uint64_t"), "u8"),
    "float": "f4",
    "double": "f8",
}

#: the encodings read, by their NRRD names (any case)
_ENCODINGS = {
    **dict.fromkeys(("raw",), "raw"),
    **dict.fromkeys(("ascii", "text", "txt"), "ascii"),
    **dict.fromkeys(("gzip", "gz"), "gzip"),
    **dict.fromkeys(("bzip2", "bz2"), "bzip2"),
}

#: ``data file: <format> <min> <max> <step> [<subdim>]``: numbered data files
_NUMBERED = re.compile(r"^(\S*%\S*)\s+([-+]?\d+)\s+([-+]?\d+)\s+([-+]?\d+)(\s+\d+)?$")

#: the most header bytes read in search of the blank line that ends a header
_HEADER_BYTES = 64 * 2**20
#: bytes read from a file, and decoded bytes taken from a decompressor, at a time
_READ_CHUNK = 2**20
_DECODE_CHUNK = 16 * 2**20

#: a segment's identity beyond its name, label and layer: what a written segment keeps
IDENTITY_KEYS = ("ID", "Color", "ColorAutoGenerated", "NameAutoGenerated", "Tags")
_SEGMENT_KEY = re.compile(
    r"^Segment(\d+)_(Name|LabelValue|Layer|" + "|".join(IDENTITY_KEYS) + r")$"
)


def _pynrrd():
    """The ``nrrd`` module of pynrrd, or an InputError naming the extra to install."""
    try:
        import nrrd
    except ImportError:
        raise InputError(
            "reading NRRD files needs pynrrd: pip install 'fracrecon[nrrd]' (or pip install pynrrd)"
        ) from None
    return nrrd


def is_nrrd_file(path: str | os.PathLike) -> bool:
    """The file starts with an NRRD magic line (``NRRD000N``), whatever its name."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return False
    return len(head) == 8 and head[:7] == b"NRRD000" and head[7:8].isdigit()


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _frame(path: Path, header: dict) -> str:
    """``'LPS'`` or ``'RAS'`` from the header's ``space``; else an InputError."""
    space = header.get("space")
    if space is None:
        raise InputError(
            f"NRRD file {str(path)!r} has no 'space' field, so it does not say where the "
            "patient is; fracrecon reads 'space: left-posterior-superior' or "
            "'right-anterior-superior' (add the field for the frame the data is in)"
        )
    frame = _SPACES.get(str(space).strip().lower())
    if frame is None:
        raise InputError(
            f"NRRD file {str(path)!r} has 'space: {space}'; fracrecon reads only "
            "left-posterior-superior (LPS) and right-anterior-superior (RAS): resample the "
            "volume into one of them"
        )
    return frame


def _geometry(path: Path, header: dict) -> tuple[list[int], np.ndarray, int | None]:
    """The spatial axes (in file order), the affine over them, the non-spatial axis."""
    shape = tuple(int(n) for n in np.atleast_1d(header["sizes"]))
    directions = header.get("space directions")
    if directions is None:
        raise InputError(
            f"NRRD file {str(path)!r} has no 'space directions' field, so its voxels have no "
            "size or orientation; add one (one vector per axis, 'none' for a list axis)"
        )
    directions = np.asarray(directions, dtype=np.float64)
    if directions.ndim != 2 or directions.shape != (len(shape), 3):
        raise InputError(
            f"NRRD file {str(path)!r}: 'space directions' must hold one 3-vector (or 'none') "
            f"for each of its {len(shape)} axes, got shape {directions.shape}"
        )
    spatial = [a for a in range(len(shape)) if not np.all(np.isnan(directions[a]))]
    others = [a for a in range(len(shape)) if a not in spatial]
    if len(spatial) != 3 or len(others) > 1:
        raise InputError(
            f"NRRD file {str(path)!r} has {len(spatial)} spatial axes and {len(others)} "
            f"other axes (sizes {shape}); fracrecon reads 3D volumes, with at most one list "
            "axis (the volume of it chosen with --volume-index)"
        )
    origin = header.get("space origin")
    origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    if origin.shape != (3,) or np.any(np.isnan(directions[spatial])):
        raise InputError(
            f"NRRD file {str(path)!r}: 'space origin' and 'space directions' must be "
            "3-vectors of numbers"
        )
    affine = np.eye(4)
    affine[:3, :3] = directions[spatial].T
    affine[:3, 3] = origin
    return spatial, affine, (others[0] if others else None)


def _segments(header: dict) -> list[dict]:
    """The segments a Slicer segmentation's header lists: index, id, name, label, layer."""
    found: dict[int, dict] = {}
    for key, value in header.items():
        match = _SEGMENT_KEY.match(str(key))
        if match:
            found.setdefault(int(match[1]), {})[match[2]] = str(value).strip()
    segments = []
    for index in sorted(found):
        fields = found[index]
        try:
            label = int(fields.get("LabelValue", "1"))
            layer = int(fields.get("Layer", "0"))
        except ValueError:
            continue  # not a segment this reader can place; the data says what is there
        name = fields.get("Name") or fields.get("ID") or f"Segment_{index}"
        identity = {key: fields[key] for key in IDENTITY_KEYS if key in fields}
        segments.append(
            {"index": index, "name": name, "label": label, "layer": layer, "identity": identity}
        )
    return segments


def _named(header: dict) -> list[NamedSegment]:
    """The segments of the header as :class:`~fracrecon.segment.NamedSegment`."""
    return [NamedSegment(s["name"], s["label"], s["layer"]) for s in _segments(header)]


def segment_layer(
    inputs: Sequence[str | os.PathLike], label: object, volume_index: int | None = None
) -> int | None:
    """The volume index that reads the segment ``label`` names: its layer, when the one
    input is a 3D Slicer segmentation stored in several layers; else ``volume_index``.

    Only the header is read. ``label`` that is not a segment name
    (:func:`~fracrecon.segment.is_segment_name`: an integer, ``'any'``, ``'each'``,
    None), or inputs other than one NRRD file, give ``volume_index`` unchanged (the
    reader and the segmentation say what is wrong there).

    Raises
    ------
    InputError
        The file has no segment names, the name is unknown or ambiguous, or
        ``volume_index`` is not the segment's layer (:func:`~fracrecon.segment.find_segment`);
        the header cannot be read.
    """
    if not is_segment_name(label) or len(inputs) != 1:
        return volume_index
    path = Path(inputs[0])
    if not path.is_file() or not is_nrrd_file(path):
        return volume_index
    nrrd = _pynrrd()
    try:
        with open(path, "rb") as fh:
            lines, _ = _header_text(fh, path)
        header = nrrd.read_header(lines)
    except InputError:
        raise
    except Exception as exc:  # pynrrd's own errors
        raise InputError(f"cannot read {str(path)!r} as NRRD: {_reason(exc)}") from exc
    found = find_segment(_named(header), str(label), where=repr(str(path)), layer=volume_index)
    _, _, list_axis = _geometry(path, header)
    several = list_axis is not None and int(np.atleast_1d(header["sizes"])[list_axis]) > 1
    return found.layer if several else volume_index


def _shown(segments: list[dict], most: int = 4) -> str:
    """The first ``most`` segments (name, layer, label), and how many more there are."""
    listed = "; ".join(
        f"{s['name']}: layer {s['layer']}, label {s['label']}" for s in segments[:most]
    )
    if len(segments) <= most:
        return listed
    return f"{len(segments)} segments: {listed}; and {len(segments) - most} more"


def _clipped(text: str, most: int = 60) -> str:
    return text if len(text) <= most else text[: most - 3] + "..."


# ---- reading the header and the data ------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Layout:
    """Where an NRRD file's data lies and how it is stored, as its header declares it."""

    path: Path
    kind: str  # the NRRD ``type``
    dtype: np.dtype
    sizes: tuple[int, ...]  # file order, fastest first
    encoding: str  # 'raw', 'ascii', 'gzip' or 'bzip2'
    byte_skip: int
    line_skip: int
    data_file: Path | None  # None: the data follows the header in ``path``

    @property
    def nbytes(self) -> int:
        return math.prod(self.sizes) * self.dtype.itemsize

    @property
    def voxels(self) -> str:
        return "x".join(str(n) for n in self.sizes) + f" voxels of {self.kind}"

    @property
    def where(self) -> str:
        what = "NRRD file" if self.data_file is None else "NRRD header"
        return f"{what} {str(self.path)!r}"

    @property
    def source(self) -> str:
        return "the file" if self.data_file is None else f"its data file {str(self.data_file)!r}"

    @property
    def stream(self) -> str:
        """What a compressed stream is called in a message: its gzip data, or its data
        file's."""
        if self.data_file is None:
            return f"its {self.encoding} data"
        return f"the {self.encoding} data of its data file {str(self.data_file)!r}"


def _header_text(fh, path: Path) -> tuple[list[bytes], dict[str, str]]:
    """The header's lines (magic first, up to the blank line that ends it, or the end of
    the file) and its fields as written (not its ``key:=value`` pairs).

    At most :data:`_HEADER_BYTES` bytes are read; the fields that say where the data is
    are checked here, before pynrrd parses the lines.
    """
    magic = fh.readline(64)
    if not magic.startswith(b"NRRD"):
        raise InputError(
            f"cannot read {str(path)!r} as NRRD: it does not start with an NRRD magic line "
            "(NRRD0001 to NRRD0005)"
        )
    lines, size, fields = [magic], len(magic), {}
    while True:
        line = fh.readline(_HEADER_BYTES + 1 - size)
        size += len(line)
        if size > _HEADER_BYTES:
            raise InputError(
                f"cannot read {str(path)!r} as NRRD: its header runs past "
                f"{_HEADER_BYTES // 2**20} MiB without the blank line that ends it"
            )
        if not line:
            return lines, fields
        lines.append(line)
        text = line.decode("ascii", "ignore").strip()  # as pynrrd reads it
        if not text:
            return lines, fields
        if text.startswith("#"):
            continue
        field, colon, value = text.partition(":")
        if not colon:
            raise InputError(
                f"cannot read {str(path)!r} as NRRD: header line {len(lines)} "
                f"({_clipped(text)!r}) is not a 'field: value' line"
            )
        if value.startswith("="):
            continue  # a key/value pair, free text
        field, value = field.strip(), value.strip()
        fields[field] = value
        if field in ("data file", "datafile") and value.split()[:1] == ["LIST"]:
            raise InputError(
                f"NRRD header {str(path)!r} has 'data file: LIST' (its data files listed "
                "after the header): LIST data files are not supported; join the data into "
                "one file and name it in 'data file:'"
            )


def _field(fields: dict[str, str], *names: str) -> tuple[str, str | None]:
    """The name the header uses (of the spellings ``names``) and its value, or None."""
    for name in names:
        if name in fields:
            return name, fields[name]
    return names[0], None


def _whole_number(path: Path, fields: dict, names: tuple, low: int, meaning: str) -> int:
    name, raw = _field(fields, *names)
    if raw is None:
        return 0
    if re.fullmatch(r"[-+]?[0-9]+", raw) and int(raw) >= low:
        return int(raw)
    raise InputError(f"NRRD file {str(path)!r} has '{name}: {_clipped(raw)}'; {meaning}")


def _layout(path: Path, fields: dict[str, str]) -> _Layout:
    """The data's type, sizes, encoding, skips and file, checked, from the raw fields."""
    for field in ("dimension", "type", "encoding", "sizes"):
        if field not in fields:
            raise InputError(
                f"cannot read {str(path)!r} as NRRD: its header has no {field!r} field "
                "(damaged or truncated?)"
            )
    kind = fields["type"]
    if kind not in _TYPES:
        raise InputError(
            f"NRRD file {str(path)!r} has 'type: {_clipped(kind)}', which fracrecon does not "
            "read; use an integer, float or double type"
        )
    encoding = _ENCODINGS.get(fields["encoding"].lower())
    if encoding is None:
        raise InputError(
            f"NRRD file {str(path)!r} has 'encoding: {_clipped(fields['encoding'])}', which "
            "fracrecon does not read; use raw, gzip, bzip2 or ascii"
        )
    raw_sizes = fields["sizes"]
    tokens = raw_sizes.split()
    if not tokens or not all(re.fullmatch(r"[0-9]+", t) and int(t) >= 1 for t in tokens):
        raise InputError(
            f"NRRD file {str(path)!r} declares 'sizes: {_clipped(raw_sizes)}': every axis "
            "needs a whole number of voxels, 1 or more (damaged header?)"
        )
    sizes = tuple(int(t) for t in tokens)
    dimension = fields["dimension"]
    if not re.fullmatch(r"[0-9]+", dimension) or int(dimension) != len(sizes):
        raise InputError(
            f"NRRD file {str(path)!r} declares 'dimension: {_clipped(dimension)}', but its "
            f"'sizes: {_clipped(raw_sizes)}' lists {len(sizes)} axes (damaged header?)"
        )
    byte_skip = _whole_number(
        path, fields, ("byte skip", "byteskip"), -1,
        "it must be -1 (the data ends the file) or a number of bytes, 0 or more",
    )  # fmt: skip
    line_skip = _whole_number(
        path, fields, ("line skip", "lineskip"), 0, "it must be a number of lines, 0 or more"
    )
    if byte_skip == -1 and encoding == "ascii":
        raise InputError(
            f"NRRD file {str(path)!r} has 'byte skip: -1' with ascii data; -1 (the data ends "
            "the file) is for raw or compressed data: give the bytes to skip"
        )
    return _Layout(
        path, kind, np.dtype(_TYPES[kind]), sizes, encoding, byte_skip, line_skip,
        _data_file(path, fields),
    )  # fmt: skip


def _byte_order(layout: _Layout, fields: dict[str, str]) -> _Layout:
    """``layout`` with the byte order of its type from ``endian`` (bytes and ascii: none)."""
    if layout.dtype.itemsize == 1 or layout.encoding == "ascii":
        return layout
    endian = fields.get("endian", "").lower()
    if endian not in ("little", "big"):
        given = f"'endian: {_clipped(fields['endian'])}'" if "endian" in fields else "no 'endian'"
        raise InputError(
            f"NRRD file {str(layout.path)!r} has {given}; its 'type: {layout.kind}' data "
            "needs 'endian: little' or 'endian: big'"
        )
    order = "<" if endian == "little" else ">"
    return dataclasses.replace(layout, dtype=layout.dtype.newbyteorder(order))


def _data_file(path: Path, fields: dict[str, str]) -> Path | None:
    """The detached data file a header names (relative to its folder), or None."""
    name, value = _field(fields, "data file", "datafile")
    if value is None:
        return None
    numbered = _NUMBERED.match(value)
    if numbered:
        pattern, first, last, step = numbered.group(1, 2, 3, 4)
        raise InputError(
            f"NRRD header {str(path)!r} names numbered data files ('{name}: "
            f"{_clipped(value)}': {pattern} for {first} to {last} in steps of {step}), which "
            "fracrecon does not read; join them into one data file and name it in "
            "'data file:'"
        )
    data = Path(value)
    if not data.is_absolute():
        data = path.parent / data
    folder, real = os.path.realpath(path.parent), os.path.realpath(data)
    try:
        inside = os.path.commonpath([folder, real]) == folder
    except ValueError:  # another drive
        inside = False
    if not inside:
        logger.info(
            "%s: its data file %s is outside the header's folder (%s)", path.name, value, real
        )
    return data


def _open_data_file(layout: _Layout):
    """The detached data file, open for reading; a missing, special or unreadable file is
    an InputError (a FIFO is opened without waiting for a writer, then refused)."""
    data = layout.data_file
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(data, flags)
    except FileNotFoundError as exc:
        raise InputError(
            f"NRRD header {str(layout.path)!r} names a data file that does not exist "
            f"({exc.filename!r}); keep the data file beside the header"
        ) from exc
    except OSError as exc:
        raise InputError(
            f"NRRD header {str(layout.path)!r} names data file {str(data)!r}, which cannot "
            f"be opened: {exc.strerror or exc}"
        ) from exc
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise InputError(
            f"NRRD header {str(layout.path)!r} names data file {str(data)!r}, which is not a "
            "regular file (a device, pipe or folder); name the file on disk that holds the data"
        )
    return os.fdopen(fd, "rb")


def _skip_lines(fh, layout: _Layout) -> None:
    """Move ``fh`` past ``line skip`` lines, a block at a time."""
    left = layout.line_skip
    while left:
        block = fh.read(_READ_CHUNK)
        if not block:
            raise InputError(
                f"{layout.where} has 'line skip: {layout.line_skip}', but {layout.source} "
                f"ends after {layout.line_skip - left} lines"
            )
        if block.count(b"\n") < left:
            left -= block.count(b"\n")
            continue
        at = 0
        while left:
            at, left = block.index(b"\n", at) + 1, left - 1
        fh.seek(at - len(block), os.SEEK_CUR)


def _read_exactly(fh, nbytes: int, layout: _Layout, start: int) -> np.ndarray:
    out = np.empty(nbytes, np.uint8)
    view, got = memoryview(out), 0
    while got < nbytes:
        n = fh.readinto(view[got : got + _DECODE_CHUNK])
        if not n:
            raise _truncated(layout, start, start + got)
        got += n
    return out


def _truncated(layout: _Layout, start: int, size: int) -> InputError:
    return InputError(
        f"{layout.where} is truncated: its header declares {layout.voxels} "
        f"({layout.nbytes} bytes from byte {start}), but {layout.source} holds {size} bytes"
    )


def _raw(fh, layout: _Layout) -> np.ndarray:
    """The declared bytes of raw data, and no more: a longer file is read only that far."""
    size, here = os.fstat(fh.fileno()).st_size, fh.tell()
    needed, skip = layout.nbytes, layout.byte_skip
    start = size - needed if skip == -1 else here + skip
    if skip > 0 and start > size:
        raise InputError(
            f"{layout.where} has 'byte skip: {skip}', past the end of {layout.source} "
            f"({size} bytes); fix the header"
        )
    if start < here or start + needed > size:
        raise _truncated(layout, start, size)
    if skip != -1 and start + needed < size:
        logger.warning(
            "%s: %s holds %d bytes past the %d its header declares; they are not read",
            layout.path.name,
            layout.source,
            size - start - needed,
            needed,
        )
    fh.seek(start)
    return _read_exactly(fh, needed, layout, start).view(layout.dtype)


def _ascii(fh, layout: _Layout) -> np.ndarray:
    """The declared number of values of ascii data, and no more."""
    count = math.prod(layout.sizes)
    if layout.byte_skip:
        fh.seek(layout.byte_skip, os.SEEK_CUR)
    values = np.fromfile(fh, dtype=layout.dtype, count=count, sep=" ")
    if values.size < count:
        raise InputError(
            f"{layout.where} is truncated: its header declares {layout.voxels} ({count} "
            f"values), but {layout.source} holds {values.size} that read as numbers"
        )
    return values


class _Inflater:
    """The decoded bytes of a gzip or bzip2 stream, taken a bounded piece at a time."""

    def __init__(self, fh, layout: _Layout) -> None:
        self._fh = fh
        self._layout = layout
        self._gzip = layout.encoding == "gzip"
        # gzip (or a zlib stream: window bits + 32 take either), else bzip2
        self._codec = (
            zlib.decompressobj(zlib.MAX_WBITS | 32) if self._gzip else bz2.BZ2Decompressor()
        )
        self._input = b""
        self._drained = False  # the file has no more bytes

    def _needs_input(self) -> bool:
        return not self._input if self._gzip else self._codec.needs_input

    def read(self, most: int) -> bytes:
        """At most ``most`` decoded bytes; ``b''`` once the stream or the file has ended."""
        while not self._codec.eof:
            if self._needs_input() and not self._drained:
                self._input = self._fh.read(_READ_CHUNK)
                self._drained = not self._input
            try:
                out = self._codec.decompress(self._input, most)
            except (zlib.error, OSError, EOFError, ValueError) as exc:
                raise InputError(
                    f"cannot read {str(self._layout.path)!r} as NRRD: {self._layout.stream} "
                    f"is damaged ({_reason(exc)})"
                ) from exc
            self._input = self._codec.unconsumed_tail if self._gzip else b""
            if out:
                return out
            if self._drained:
                return b""
        return b""


def _inflated(fh, layout: _Layout, limit: int | None) -> np.ndarray:
    """The declared bytes of compressed data: decoding stops as soon as more comes out."""
    inflater = _Inflater(fh, layout)
    skip, needed = layout.byte_skip, layout.nbytes
    if skip == -1:
        return _last_bytes(inflater, layout, limit).view(layout.dtype)
    if skip:  # skipped after decoding: those bytes are decoded too
        check_decoded_size(
            str(layout.path), skip + needed, f"'byte skip: {skip}', then {layout.voxels}", limit
        )
    left = skip
    while left:
        chunk = inflater.read(min(left, _DECODE_CHUNK))
        if not chunk:
            raise _ended(layout, skip - left, f"within its 'byte skip: {skip}'")
        left -= len(chunk)
    out, got = np.empty(needed, np.uint8), 0
    while got < needed:
        chunk = inflater.read(min(needed - got, _DECODE_CHUNK))
        if not chunk:
            raise _ended(layout, skip + got, f"of the {skip + needed} its header declares")
        out[got : got + len(chunk)] = np.frombuffer(chunk, np.uint8)
        got += len(chunk)
    if inflater.read(1):
        skipped = f" after 'byte skip: {skip}'" if skip else ""
        raise InputError(
            f"{layout.where}: {layout.stream} decodes to more than "
            f"the {needed} bytes its header declares ({layout.voxels}{skipped}); the header "
            "or the data is wrong"
        )
    return out.view(layout.dtype)


def _ended(layout: _Layout, got: int, context: str) -> InputError:
    return InputError(
        f"cannot read {str(layout.path)!r} as NRRD: {layout.stream} ends after {got} "
        f"decoded bytes, {context} ({layout.voxels}); it is truncated or damaged"
    )


def _last_bytes(inflater: _Inflater, layout: _Layout, limit: int | None) -> np.ndarray:
    """The last declared bytes of the whole stream (``byte skip: -1``), held in a ring;
    the stream counts against the memory limit as it is decoded."""
    needed = layout.nbytes
    ring, total = np.empty(needed, np.uint8), 0
    while chunk := inflater.read(_DECODE_CHUNK):
        total += len(chunk)
        check_decoded_size(
            str(layout.path),
            total,
            f"at least: 'byte skip: -1' decodes the whole {layout.encoding} stream to find its "
            f"last {needed} bytes",
            limit,
        )
        tail = np.frombuffer(chunk, np.uint8)[-needed:]
        at = (total - tail.size) % needed
        first = min(tail.size, needed - at)
        ring[at : at + first] = tail[:first]
        ring[: tail.size - first] = tail[first:]
    if total < needed:
        raise _ended(layout, total, f"fewer than the {needed} its header declares")
    at = total % needed
    return np.concatenate((ring[at:], ring[:at]))


def _data(fh, layout: _Layout, limit: int | None) -> np.ndarray:
    """The data of ``fh`` (at its start: after the header, or a data file's first byte) in
    file axis order, fastest first."""
    _skip_lines(fh, layout)
    if layout.encoding == "raw":
        flat = _raw(fh, layout)
    elif layout.encoding == "ascii":
        flat = _ascii(fh, layout)
    else:
        flat = _inflated(fh, layout, limit)
    return flat.reshape(layout.sizes[::-1]).T


def _load_header(path: Path) -> tuple[dict, tuple[int, ...], np.dtype]:
    """The header, the sizes (file order, fastest first) and the dtype of an NRRD file,
    from its header alone (its data is not read); failures are InputErrors."""
    nrrd = _pynrrd()
    try:
        with warnings_logged(path, logger), open(path, "rb") as fh:
            lines, fields = _header_text(fh, path)
            layout = _byte_order(_layout(path, fields), fields)
            header = nrrd.read_header(lines)
    except (InputError, ResourceError):
        raise
    except Exception as exc:  # pynrrd raises its own types
        raise InputError(f"cannot read {str(path)!r} as NRRD: {_reason(exc)}") from exc
    header["sizes"] = np.array(layout.sizes, dtype=np.int64)
    return header, tuple(layout.sizes), layout.dtype


def _load(path: Path, memory_limit: int | None) -> tuple[np.ndarray, dict]:
    """The data (file axis order, fastest first) and the header; failures are InputErrors.

    pynrrd parses the header's lines; the data is read here, no further than the header
    declares: raw data up to its declared bytes, compressed data decoded a bounded piece
    at a time until the declared bytes are out (one more is an error), a data file only
    if it is a regular file.
    """
    nrrd = _pynrrd()
    try:
        with warnings_logged(path, logger), open(path, "rb") as fh:
            lines, fields = _header_text(fh, path)
            layout = _layout(path, fields)
            check_decoded_size(str(path), layout.nbytes, layout.voxels, memory_limit)
            layout = _byte_order(layout, fields)
            header = nrrd.read_header(lines)
            header["sizes"] = np.array(layout.sizes, dtype=np.int64)
            if layout.data_file is None:
                data = _data(fh, layout, memory_limit)
            else:
                with _open_data_file(layout) as data_fh:
                    data = _data(data_fh, layout, memory_limit)
    except (InputError, ResourceError):
        raise
    except Exception as exc:  # pynrrd, zlib, bz2 and numpy raise their own types
        raise InputError(f"cannot read {str(path)!r} as NRRD: {_reason(exc)}") from exc
    return data, header


def _one_volume(path: Path, data: np.ndarray, header: dict, axis_of_list, volume_index):
    """The 3D volume of ``data``: the volume chosen along its list axis, or the merged
    layers of a segmentation; ``data`` itself when it has no list axis."""
    if axis_of_list is None:  # one volume: --volume-index 0 is it, as for a 3D NIfTI
        data, axis_of_list = data[np.newaxis], 0
    data = np.moveaxis(data, axis_of_list, 0)
    count = data.shape[0]
    segments = _segments(header)
    if volume_index is not None:
        if not 0 <= volume_index < count:
            raise InputError(
                f"--volume-index {volume_index} is out of range for {str(path)!r}, which holds "
                f"{count} volume(s); use 0..{count - 1}"
            )
        return data[volume_index]
    if count == 1:
        return data[0]
    if segments:
        merged = _merged_layers(data)
        if merged is not None:
            logger.info("%s: %d layers hold no overlap, read as one label map", path.name, count)
            return merged
        raise InputError(
            f"{str(path)!r} is a 3D Slicer segmentation whose segments overlap, in {count} "
            f"layers ({_shown(segments)}); choose a layer with --volume-index 0..{count - 1}, "
            "then its segment with --label"
        )
    sizes = tuple(int(n) for n in header["sizes"])
    raise InputError(
        f"{str(path)!r} holds {count} volumes along its axis {axis_of_list} (sizes {sizes}); "
        f"choose one with --volume-index (volume_index in the library), 0..{count - 1}"
    )


def _merged_layers(layers: np.ndarray) -> np.ndarray | None:
    """One label volume of label layers that never share a voxel or a value, else None."""
    occupied = layers != 0
    if np.any(occupied.sum(axis=0) > 1):
        return None
    values = [set(np.unique(layer[layer != 0]).tolist()) for layer in layers]
    if sum(len(v) for v in values) != len(set().union(*values)):
        return None
    return layers.sum(axis=0, dtype=layers.dtype)


def read_nrrd(
    path: str | os.PathLike,
    *,
    axis: int = 2,
    volume_index: int | None = None,
    memory_limit: int | None = None,
) -> SliceStack:
    """Read an NRRD volume (or a Slicer segmentation) as slices along one voxel axis.

    Parameters
    ----------
    path : path-like
        A ``.nrrd`` file, a ``.nhdr`` header (its ``data file`` beside it), or a
        ``.seg.nrrd`` segmentation.
    axis : {0, 1, 2}
        Spatial voxel axis (in the file's order) the slices are taken along; the other
        two, in increasing order, are the columns (x) and rows (y) of each slice.
    volume_index : int, optional
        The volume (a segmentation's layer) along the file's list axis, if it has one.
    memory_limit : int, optional
        Bytes the decoded data may take, checked from the header before any is read;
        default the memory available now. Whatever the limit, no more is read or decoded
        than the header declares (bytes a compressed ``byte skip`` skips count as data).

    Returns
    -------
    SliceStack
        ``images`` (Z, Y, X) in the file's dtype, geometry from ``space directions`` and
        ``space origin``, ``frame`` from ``space`` (``'LPS'`` or ``'RAS'``), ``sources``
        ``"name[k]"``, ``header_info`` ``{'space': ...}`` (the space's NRRD name: the file
        declares a world frame, even one with identity axes at the origin) and, for a
        segmentation, its segment table (:func:`fracrecon.segment.segment_info`) and the
        ``'volume_index'`` read, if one was given.

    Raises
    ------
    InputError
        The file is missing, damaged or truncated, pynrrd is not installed, its space is
        missing or not LPS/RAS, its geometry is degenerate, or a list axis needs
        ``volume_index``; its compressed data decodes to more than the header declares;
        its data file is not a regular file (a device, FIFO, folder), is a ``LIST`` or
        numbered data files; a header field (``sizes``, ``dimension``, ``byte skip``,
        ``line skip``, ``type``, ``encoding``, ``endian``) cannot be read.
    ResourceError
        The header declares more data than ``memory_limit``.
    ParameterError
        ``axis`` is not 0, 1 or 2.
    """
    if axis not in (0, 1, 2):
        raise ParameterError(
            f"axis must be 0, 1 or 2 (the voxel axis to slice along), got {axis!r}"
        )
    path = Path(path)
    if not path.is_file():
        raise InputError(f"NRRD file {str(path)!r} does not exist")
    data, header = _load(path, memory_limit)
    frame = _frame(path, header)
    spatial, affine, list_axis = _geometry(path, header)
    volume = _one_volume(path, data, header, list_axis, volume_index)
    if not np.issubdtype(volume.dtype, np.number) or np.iscomplexobj(volume):
        raise InputError(f"{str(path)!r} holds {volume.dtype} voxels, not real numbers")
    segments = _named(header)
    info = segment_info(segments)  # for --label NAME
    for n, segment in enumerate(_segments(header)):  # and what a written segment keeps
        info.update({f"Segment{n}_{key}": v for key, v in segment["identity"].items()})
    if segments and volume_index is not None:
        info["volume_index"] = volume_index  # the layer read: its segments only
    for segment in _segments(header):
        logger.info(
            "%s: segment %r is label %d of layer %d",
            path.name,
            segment["name"],
            segment["label"],
            segment["layer"],
        )
    return _stack(path, volume, affine, axis, frame, info)


def _stack(path: Path, volume: np.ndarray, affine: np.ndarray, axis: int, frame: str, info=None):
    """Slices of the (i, j, k) ``volume`` along voxel axis ``axis``, placed by ``affine``;
    ``info``: more ``header_info`` (the segment table)."""
    ax_x, ax_y = (a for a in range(3) if a != axis)
    columns = affine[:3, [ax_x, ax_y, axis]]
    lengths = np.linalg.norm(columns, axis=0)
    shown = np.array2string(affine[:3], precision=4, separator=", ").replace("\n", "")
    if not np.all(np.isfinite(affine)) or np.any(lengths < 1e-12):
        raise InputError(
            f"{str(path)!r} has degenerate space directions/origin {shown}; fix its header"
        )
    problem = geometry_problem(
        (lengths[1], lengths[0]), (0.0, lengths[2]), affine[:3, 3], columns / lengths
    )
    if problem:
        raise InputError(
            f"{str(path)!r} has implausible space directions/origin {shown}: {problem}; fix "
            "its header"
        )
    images = np.ascontiguousarray(np.moveaxis(volume, axis, 0).transpose(0, 2, 1))
    n = images.shape[0]
    return SliceStack(
        images=images,
        positions=np.arange(n, dtype=np.float64) * lengths[2],
        spacing=(float(lengths[1]), float(lengths[0])),
        origin=affine[:3, 3],
        axes=columns / lengths,
        frame=frame,
        sources=tuple(f"{path.name}[{k}]" for k in range(n)),
        # the space the file declared: a world frame, even with identity axes at 0
        header_info={"space": _SPACE_NAMES[frame], **(info or {})},
    )


def read(paths: list[Path], options: ReadOptions) -> SliceStack:
    """The registry's entry point: :func:`read_nrrd` of the one path, then the user spacing."""
    path = one_file(paths, "one NRRD volume")
    stack = read_nrrd(
        path,
        axis=options.axis,
        volume_index=options.volume_index,
        memory_limit=options.memory_limit,
    )
    return spacing_overridden(stack, options, path.name)


# ---- writing ------------------------------------------------------------------------


def _vector(values) -> str:
    return "(" + ",".join(repr(float(v)) for v in values) + ")"


def _lps_geometry(stack: SliceStack, first_position: float, dz: float) -> tuple:
    """Space directions (one column per axis x, y, k) and origin of the planes, in LPS mm."""
    dy, dx = stack.spacing
    directions = stack.axes * np.array([dx, dy, dz])
    origin = stack.origin + stack.axes[:, 2] * first_position
    if stack.frame == "RAS":
        directions, origin = _LPS_FROM_RAS @ directions, _LPS_FROM_RAS @ origin
    return directions, origin


#: the NRRD ``type`` of each dtype written
_TYPE_NAMES = {"f4": "float", "u1": "unsigned char", "u2": "unsigned short", "i4": "int"}


def _header_lines(kind: str, sizes, directions, origin, extra: list[str], dtype) -> list[str]:
    """The NRRD header of a 3D volume of ``dtype`` in LPS mm, gzip encoded, with key/value
    lines."""
    dtype = np.dtype(dtype)
    lines = [
        "NRRD0004",
        "# Complete NRRD file format specification at:",
        "# http://teem.sourceforge.net/nrrd/format.html",
        f"# written by fracrecon: {kind}",
        f"type: {_TYPE_NAMES[dtype.str[1:]]}",
        "dimension: 3",
        "space: left-posterior-superior",
        "sizes: " + " ".join(str(int(n)) for n in sizes),
        "space directions: " + " ".join(_vector(directions[:, a]) for a in range(3)),
        "kinds: domain domain domain",
    ]
    if dtype.itemsize > 1:
        lines.append("endian: little")
    lines += ["encoding: gzip", f"space origin: {_vector(origin)}", *extra]
    return lines


def _write(path: Path, lines: list[str], planes, count: int, dtype) -> None:
    """The header, a blank line, then the gzip stream of every plane (little endian):
    atomically."""
    dtype = np.dtype(dtype).newbyteorder("<")
    try:
        with atomic_output(path) as tmp, open(tmp, "wb") as raw:
            raw.write(("\n".join(lines) + "\n\n").encode("utf-8"))
            # no file name and no time in the gzip header: the same volume, the same bytes
            with gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=1, mtime=0) as fh:
                for k in range(count):
                    fh.write(planes(k).astype(dtype, copy=False).tobytes())
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"cannot write {str(path)!r}: {exc}") from exc


def _prepared(path, volume, plane_positions, stack, offset, suffixes) -> tuple:
    """The checked volume, its even planes and their LPS geometry, for either writer."""
    path = Path(path)
    if full_suffix(path) not in suffixes:
        raise OutputError(
            f"cannot write {str(path)!r}: this writer writes {' or '.join(suffixes)} files"
        )
    volume = np.asarray(volume)
    window = _check_window(volume, stack, offset)
    positions, source, weights, dz = _even_planes(plane_positions, volume.shape[0], stack)
    directions, origin = _lps_geometry(stack, positions[0], dz)
    return path, volume, window, positions.size, source, weights, directions, origin


def _label_values(volume: np.ndarray, label_value: int | None) -> list[int]:
    """The non-zero label values a label map of ``volume`` holds."""
    if label_value is not None:
        return [int(label_value)]
    return [int(v) for v in np.unique(volume) if v != 0]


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
    """Write a (Z, Y, X) volume as a gzip NRRD file in LPS mm (as 3D Slicer writes them).

    Parameters
    ----------
    path : path-like
        Target ``.nrrd``; written atomically (temporary file, rename).
    volume : (Z, wy, wx) ndarray
        The phase on planes of the in-plane grid of ``stack``, or of a window of it whose
        first row and column are ``offset`` (as :func:`fracrecon.io.nifti.write_volume`).
    plane_positions : (Z,) array of float
        Stacking position (mm) of each plane, strictly increasing; uneven planes are
        resampled linearly onto an even grid.
    stack : SliceStack
        Supplies spacing, origin, axes and frame; the file covers its whole slices.
    offset : (row, column) tuple of int
    fill : float
        Value of the voxels outside the window.
    label_map : bool
        Write a label map instead of the float32 phase: ``label_value`` where the phase
        is > 0, 0 elsewhere.
    label_value : int or None
        The label map's value inside (1 for a mask); None: ``volume`` holds the labels
        (a multi-label map). The type is the smallest that holds them (uint8, uint16,
        int32: :func:`fracrecon.io.nifti.label_dtype`).
    segments : optional
        Accepted for the table's sake (a ``.seg.nrrd``'s segment identities); unused.

    Returns
    -------
    Path
        The written file: sizes ``X Y Z``, space directions ``axes[:, 0] dx``,
        ``axes[:, 1] dy``, ``axes[:, 2] dz`` and space origin ``origin + axes[:, 2]
        plane_positions[0]``, turned into LPS for a RAS stack.

    Raises
    ------
    ParameterError
        The volume and positions do not fit each other or the stack.
    OutputError
        The suffix is not .nrrd or the file cannot be written.
    """
    path, volume, window, count, source, weights, directions, origin = _prepared(
        path, volume, plane_positions, stack, offset, (".nrrd",)
    )
    dtype = np.dtype(np.float32)
    if label_map:
        dtype = label_dtype([0, *_label_values(volume, label_value)])
    planes = plane_function(
        volume, source, weights, window, stack.shape[1:], fill,
        label_map=label_map, label_value=label_value, dtype=dtype,
    )  # fmt: skip
    kind = "label map (phase > 0)" if label_map else "phase"
    sizes = (stack.shape[2], stack.shape[1], count)
    lines = _header_lines(kind, sizes, directions, origin, [], dtype)
    _write(path, lines, planes, count, dtype)
    return path


def _extents(planes, count: int, values: Sequence[int]) -> dict[int, tuple[int, ...]]:
    """``(i0, i1, j0, j1, k0, k1)`` of each label value's voxels (Slicer's empty
    ``0 -1 0 -1 0 -1`` for a value that has none)."""
    low: dict[int, list[int]] = {}
    high: dict[int, list[int]] = {}
    for k in range(count):
        plane = planes(k)
        for value in np.unique(plane):
            value = int(value)
            if value == 0 or value not in values:
                continue
            mask = plane == value
            rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
            here = (int(cols[0]), int(rows[0]), k), (int(cols[-1]), int(rows[-1]), k)
            lo, hi = low.setdefault(value, list(here[0])), high.setdefault(value, list(here[1]))
            for axis in range(3):
                lo[axis], hi[axis] = min(lo[axis], here[0][axis]), max(hi[axis], here[1][axis])
    empty = (0, -1, 0, -1, 0, -1)
    return {
        v: tuple(x for axis in range(3) for x in (low[v][axis], high[v][axis]))
        if v in low
        else empty
        for v in values
    }


def segment_identities(header_info) -> dict[int, dict[str, str]]:
    """The identity of each segment of a stack read from a 3D Slicer segmentation, by
    label value: its ``Name``, ``LabelValue`` and the :data:`IDENTITY_KEYS` the file
    has (``Color``, ``Tags``: the terminology, ``ID``, ...), as ``Segment{N}_`` keys
    without the prefix. Only the segments of the layer read (``volume_index``); empty
    for a stack read from anything else. What :func:`write_segmentation` takes as
    ``segments``."""
    read = header_info.get("volume_index")
    found: dict[int, dict[str, str]] = {}
    for n, segment in enumerate(segment_table(header_info)):
        if read is not None and segment.layer != int(read):
            continue
        keys = {"Name": segment.name, "LabelValue": str(segment.label)}
        for key in IDENTITY_KEYS:
            if f"Segment{n}_{key}" in header_info:
                keys[key] = str(header_info[f"Segment{n}_{key}"])
        found.setdefault(segment.label, keys)
    return found


def _file_stem(path: Path) -> str:
    """The name of ``path`` without ``.seg.nrrd``, printable: a file name that is not UTF-8
    (undecodable bytes, held as surrogates) or holds control characters still names a
    segment, those characters as U+FFFD."""
    stem = os.fsencode(path.name[: -len(".seg.nrrd")]).decode("utf-8", "replace")
    stem = " ".join(stem.split())
    return "".join(c if c.isprintable() else "\ufffd" for c in stem)


def _segment_keys(path: Path, values: list[int], segments, extents) -> dict[str, str]:
    """The ``Segment{N}_`` keys of each label value, in order: the input segment's
    identity where ``segments`` has it, else a segment named after the file (and its
    label value, for several) in Slicer's colours for new segments."""
    stem, keys, ids = _file_stem(path), {}, set()
    for n, value in enumerate(values):
        fallback = (stem or "Segment_1") if len(values) == 1 else f"{stem}_label-{value}"
        given = dict((segments or {}).get(value, {}))
        segment = {
            "Color": _SEGMENT_COLORS[n % len(_SEGMENT_COLORS)],
            "ColorAutoGenerated": "1",
            "ID": "Segment_1" if value == 1 else f"Segment_{value}",
            "Name": fallback,
            "NameAutoGenerated": "0",
            "Tags": "",
            **given,
        }
        while segment["ID"] in ids:  # an ID is unique in the file
            segment["ID"] += "_"
        ids.add(segment["ID"])
        segment.update(
            LabelValue=str(value),
            Layer="0",
            Extent=" ".join(str(v) for v in extents[value]),
        )
        keys.update({f"Segment{n}_{key}": v for key, v in sorted(segment.items())})
    return keys


def write_segmentation(
    path: str | os.PathLike,
    volume: np.ndarray,
    plane_positions: np.ndarray,
    stack: SliceStack,
    *,
    offset: tuple[int, int] = (0, 0),
    fill: float = -1.0,
    label_map: bool = True,
    label_value: int | None = 1,
    segments=None,
) -> Path:
    """Write the mask ``phase > 0`` of a (Z, Y, X) phase (or a volume of labels) as a 3D
    Slicer segmentation.

    The arguments mean what they mean for :func:`write_volume` (``label_map`` is
    accepted for the table's sake: a segmentation is always a label map). The file is a
    ``.seg.nrrd`` in LPS mm holding one segment per label value, all in layer 0, with the
    keys Slicer's segmentation storage node writes (``Segment{N}_ID``, ``_Name``,
    ``_Color``, ``_NameAutoGenerated``, ``_ColorAutoGenerated``, ``_Extent``, ``_Tags``,
    ``_LabelValue``, ``_Layer``, ``Segmentation_MasterRepresentation``,
    ``_ContainedRepresentationNames``, ``_ConversionParameters``,
    ``_ReferenceImageExtentOffset``).

    Parameters
    ----------
    label_value : int or None
        The one segment's label value (default 1); None: ``volume`` holds the labels,
        one segment per non-zero value.
    segments : mapping of int to mapping of str to str, optional
        The identity of each label value's segment (:func:`segment_identities`: the
        input segment's ``Name``, ``Color``, ``Tags``, ``ID``, ...), kept as it is. A
        value without one is named after the file (``NAME`` for one segment,
        ``NAME_label-N`` for several), ``ID`` ``Segment_N``, in Slicer's first colours.

    Returns
    -------
    Path

    Raises
    ------
    ParameterError
        The volume and positions do not fit each other or the stack.
    OutputError
        The suffix is not .seg.nrrd or the file cannot be written.
    """
    path, volume, window, count, source, weights, directions, origin = _prepared(
        path, volume, plane_positions, stack, offset, (".seg.nrrd",)
    )
    values = _label_values(volume, label_value)
    dtype = label_dtype([0, *values])
    planes = plane_function(
        volume, source, weights, window, stack.shape[1:], fill,
        label_map=True, label_value=label_value, dtype=dtype,
    )  # fmt: skip
    keys = {
        **_segment_keys(path, values, segments, _extents(planes, count, values)),
        "Segmentation_ContainedRepresentationNames": f"{_LABELMAP}|",
        "Segmentation_ConversionParameters": "",
        "Segmentation_MasterRepresentation": _LABELMAP,
        "Segmentation_ReferenceImageExtentOffset": "0 0 0",
    }
    sizes = (stack.shape[2], stack.shape[1], count)
    extra = [f"{key}:={value}" for key, value in keys.items()]
    lines = _header_lines("3D Slicer segmentation", sizes, directions, origin, extra, dtype)
    _write(path, lines, planes, count, dtype)
    return path


#: how much of a header :func:`data_files` reads, and how many names it gives at most
_HEADER_LIMIT = 1 << 20
_DATA_FILES_LIMIT = 100_000


def data_files(path: str | os.PathLike) -> list[Path]:
    """The detached data files an NRRD header names (``data file:``), for the output checks.

    Reads only the header lines (no pynrrd). A relative name is taken from the header's
    folder, as the reader takes it. The three forms of the field are named as far as
    they can be: one file; ``FORMAT MIN MAX STEP [SUBDIM]`` (``slice%03d.raw 1 40 1``),
    every file of the range; ``LIST [SUBDIM]``, the names on the lines after it.

    Parameters
    ----------
    path : path-like
        An ``.nrrd`` or ``.nhdr`` file.

    Returns
    -------
    list of Path
        Empty for a file with its data attached, and for anything that is not a
        readable regular file starting with the NRRD magic line (the reader says why).
    """
    path = Path(path)
    try:
        if not os.path.isfile(path):  # never open a FIFO or a device here
            return []
        with open(path, "rb") as fh:
            lines = fh.read(_HEADER_LIMIT).decode("latin-1").splitlines()
    except OSError:
        return []
    if not lines or not re.fullmatch(r"NRRD000\d", lines[0].strip()):
        return []
    for k, line in enumerate(lines[1:], start=1):
        if not line.strip():
            break  # the end of the header: attached data follows
        key, sep, value = line.partition(":")
        if not sep or value.startswith("=") or key.strip().lower() not in ("data file", "datafile"):
            continue
        names = _data_file_names(value.strip(), lines[k + 1 :])
        return [path.parent / name for name in names]
    return []


def _data_file_names(value: str, rest: list[str]) -> list[str]:
    """The names of a ``data file:`` value (``rest``: the header lines after it)."""
    words = value.split()
    if words and words[0] == "LIST":
        names = []
        for line in rest:
            if not line.strip():
                break
            names.append(line.strip())
        return names[:_DATA_FILES_LIMIT]
    if len(words) in (4, 5) and "%" in words[0]:
        try:
            first, last, step = (int(w) for w in words[1:4])
            numbers = range(first, last + (1 if step > 0 else -1), step)
            return [words[0] % n for n in numbers[:_DATA_FILES_LIMIT]]
        except (ValueError, TypeError):
            pass  # not a valid pattern: the whole value is one name
    return [value] if value else []
