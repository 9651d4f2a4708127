"""VTK polygon meshes: legacy ``.vtk`` (POLYDATA) and VTK XML PolyData ``.vtp``, in numpy.

3D Slicer reads and writes its models in both (``vtkMRMLModelStorageNode.cxx`` in
Slicer/Slicer), and declares their world frame so:

- legacy ``.vtk``: the header line (the file's second line) holds ``SPACE=LPS`` or
  ``SPACE=RAS`` (Slicer writes ``3D Slicer output. SPACE=LPS``, file version 4.2);
- ``.vtp``: a string array named ``SPACE`` in the data set's FieldData, its first value
  ``LPS`` or ``RAS``.

Slicer reads ``SPACE=RAS`` (``.vtp``: a value holding ``RAS``) as RAS, else ``LPS`` as
LPS, and a file without a declaration in the frame of its storage node (LPS for a new
one, with a warning). :func:`write_legacy` and :func:`write_xml` declare the frame the
same way; :func:`read_legacy` and :func:`read_xml` return the declaration they find.

What is written: a binary legacy file of version 4.2 (what Slicer writes; big-endian
float32 points, ``POLYGONS`` of int32 ``3 a b c`` records), and an XML file with its
arrays appended raw and uncompressed (float32 points, int64 connectivity and offsets),
the frame as an ASCII string array.

What is read: legacy files of version 3 to 5.1, ASCII or binary (``POLYGONS`` as
records or as ``OFFSETS``/``CONNECTIVITY``; ``VERTICES`` and ``LINES`` are skipped, as
are ``FIELD``, ``METADATA`` and everything from ``POINT_DATA``/``CELL_DATA`` on); XML
files whose arrays are ``ascii``, ``binary`` (base64) or ``appended`` (raw or base64),
uncompressed or zlib-compressed, either byte order. Polygons of more than three corners
are split into fans of triangles. A file whose counts do not fit its size, whose arrays
are shorter or longer than its counts say, with a corner index outside its points, with
triangle strips, or (legacy) not POLYDATA is an :class:`~fracrecon.errors.InputError`
naming it; :func:`face_count` reads the counts before the file is read, for the memory
check of :mod:`fracrecon.meshfile`.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import os
import re
import warnings
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = [
    "VtkCounts",
    "face_count",
    "read_legacy",
    "read_xml",
    "write_legacy",
    "write_xml",
]

_WRITER = "fracrecon output."


def _check_space(space: str) -> str:
    if space not in ("LPS", "RAS"):
        raise ValueError(f"space must be LPS or RAS, got {space!r}")
    return space


# ---- writing --------------------------------------------------------------------------


def write_legacy(
    vertices: np.ndarray, faces: np.ndarray, path: str | os.PathLike, *, space: str
) -> None:
    """A binary legacy VTK POLYDATA file (version 4.2, as Slicer writes) of a triangle
    mesh, its header line declaring ``SPACE={space}``."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if len(vertices) >= 2**31:
        raise ValueError(f"a legacy VTK file holds under 2**31 points, got {len(vertices)}")
    records = np.empty((len(faces), 4), dtype=">i4")
    records[:, 0] = 3
    records[:, 1:] = faces
    with open(path, "wb") as fh:
        fh.write(
            f"# vtk DataFile Version 4.2\n{_WRITER} SPACE={_check_space(space)}\nBINARY\n"
            f"DATASET POLYDATA\nPOINTS {len(vertices)} float\n".encode("ascii")
        )
        fh.write(vertices.astype(">f4").tobytes())
        fh.write(f"\nPOLYGONS {len(faces)} {4 * len(faces)}\n".encode("ascii"))
        fh.write(records.tobytes())
        fh.write(b"\n")


def write_xml(
    vertices: np.ndarray, faces: np.ndarray, path: str | os.PathLike, *, space: str
) -> None:
    """A VTK XML PolyData file of a triangle mesh, its arrays appended raw (each after
    its UInt64 byte count), its FieldData holding the string array ``SPACE``."""
    points = np.ascontiguousarray(vertices, dtype="<f4")
    connectivity = np.ascontiguousarray(faces, dtype="<i8").reshape(-1)
    offsets = np.arange(3, 3 * len(faces) + 1, 3, dtype="<i8")
    blocks = [points, connectivity, offsets]
    starts = np.cumsum([0] + [8 + b.nbytes for b in blocks[:-1]])
    codes = " ".join(str(b) for b in _check_space(space).encode("ascii"))
    head = f"""<?xml version="1.0"?>
<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian" header_type="UInt64">
  <PolyData>
    <FieldData>
      <Array type="String" Name="SPACE" NumberOfTuples="1" format="ascii">{codes} 0</Array>
    </FieldData>
    <Piece NumberOfPoints="{len(points)}" NumberOfVerts="0" NumberOfLines="0" \
NumberOfStrips="0" NumberOfPolys="{len(faces)}">
      <Points>
        <DataArray type="Float32" Name="Points" NumberOfComponents="3" format="appended" \
offset="{starts[0]}"/>
      </Points>
      <Polys>
        <DataArray type="Int64" Name="connectivity" format="appended" offset="{starts[1]}"/>
        <DataArray type="Int64" Name="offsets" format="appended" offset="{starts[2]}"/>
      </Polys>
    </Piece>
  </PolyData>
  <AppendedData encoding="raw">
   _"""
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        for block in blocks:
            fh.write(np.uint64(block.nbytes).astype("<u8").tobytes())
            fh.write(block.tobytes())
        fh.write(b"\n  </AppendedData>\n</VTKFile>\n")


# ---- counts before reading ------------------------------------------------------------


@dataclass(frozen=True)
class VtkCounts:
    """What a VTK file's header says it holds.

    Attributes
    ----------
    faces : int
        Polygons (each at least one triangle); estimated from the size for an ASCII
        legacy file, which states its polygon count only after its points.
    kind : {'vtk', 'ascii vtk', 'vtp'}
    from_header : bool
        ``faces`` is the header's count, not an estimate.
    """

    faces: int
    kind: str
    from_header: bool


#: bytes a face takes at least in an ASCII legacy file (``3 a b c`` and half a point)
ASCII_BYTES_PER_FACE = 16
_HEAD = 2**20  # bytes of an XML file searched for its Piece (after any FieldData)


def face_count(path: str | os.PathLike, file_type: str) -> VtkCounts:
    """The faces ``path`` (``file_type`` ``'vtk'`` or ``'vtp'``) holds, from its header.

    Raises
    ------
    InputError
        The header is not a VTK one, or declares more than the file's size can hold.
    """
    path = Path(path)
    size = path.stat().st_size
    if file_type == "vtp":
        return _xml_counts(path, size)
    with path.open("rb") as fh:
        head = _legacy_head(path, fh)
        if head.binary:
            sections = _walk_binary(path, fh, size, read=False)
            return VtkCounts(sections.polygons, "vtk", True)
    return VtkCounts(-(-size // ASCII_BYTES_PER_FACE), "ascii vtk", False)


def _corrupt(path: Path, kind: str, why: str) -> InputError:
    return InputError(f"cannot read the mesh {str(path)!r} as {kind}: {why}")


# ---- legacy files ---------------------------------------------------------------------

_LEGACY_TYPES = {
    "bit": None,
    "char": "i1",
    "unsigned_char": "u1",
    "short": "i2",
    "unsigned_short": "u2",
    "int": "i4",
    "unsigned_int": "u4",
    "long": "i8",
    "unsigned_long": "u8",
    "vtktypeint64": "i8",
    "vtktypeuint64": "u8",
    "vtktypeint32": "i4",
    "vtkidtype": "i4",  # vtkDataWriter writes vtkIdType as int
    "float": "f4",
    "double": "f8",
}
_LINE = 1024


@dataclass
class _LegacyHead:
    header: str
    binary: bool


@dataclass
class _Sections:
    points: np.ndarray | None = None
    point_count: int = 0
    polygons: int = 0
    offsets: np.ndarray | None = None  # cell ends into connectivity, from 0
    connectivity: np.ndarray | None = None
    strips: int = 0


def _legacy_head(path: Path, fh) -> _LegacyHead:
    lines = [fh.readline(_LINE) for _ in range(4)]
    if not lines[0].startswith(b"# vtk DataFile Version"):
        raise _corrupt(path, "VTK", "it does not start with '# vtk DataFile Version'")
    kind = lines[2].strip().upper()
    if kind not in (b"ASCII", b"BINARY"):
        raise _corrupt(path, "VTK", f"its third line is {lines[2][:40]!r}, not ASCII or BINARY")
    dataset = lines[3].split()
    if dataset[:1] != [b"DATASET"] or len(dataset) != 2:
        raise _corrupt(path, "VTK", "its fourth line is not 'DATASET ...'")
    if dataset[1].upper() != b"POLYDATA":
        name = dataset[1].decode("ascii", "replace")
        raise InputError(
            f"{str(path)!r} holds a VTK {name}, not POLYDATA: fracrecon reads surface meshes "
            f"(in 3D Slicer, export the model as a surface, or use .vtp)"
        )
    return _LegacyHead(lines[1].decode("utf-8", "replace").strip(), kind == b"BINARY")


def _dtype(path: Path, word: bytes, *, binary: bool) -> np.dtype:
    code = _LEGACY_TYPES.get(word.decode("ascii", "replace").lower())
    if code is None:
        raise _corrupt(path, "VTK", f"unknown data type {word.decode('ascii', 'replace')!r}")
    return np.dtype((">" if binary else "<") + code)


def _count(path: Path, word: bytes, what: str) -> int:
    if not word.isdigit():
        raise _corrupt(
            path, "VTK", f"{what} {word[:20].decode('ascii', 'replace')!r} is not a count"
        )
    return int(word)


class _BinaryFile:
    """A binary legacy file read (or, with ``read=False``, stepped over) block by block,
    every block checked against the bytes left."""

    def __init__(self, path: Path, fh, size: int, read: bool) -> None:
        self.path, self.fh, self.size, self.read = path, fh, size, read

    def line(self) -> list[bytes]:
        while True:
            raw = self.fh.readline(_LINE)
            if not raw:
                return []
            words = raw.split()
            if words:
                return words

    def block(self, count: int, dtype: np.dtype, what: str) -> np.ndarray | None:
        need = count * dtype.itemsize
        left = self.size - self.fh.tell()
        if need > left:
            raise _corrupt(
                self.path,
                "VTK",
                f"it declares {what} ({need} bytes) but {left} bytes follow: it is truncated "
                "or corrupt",
            )
        if not self.read:
            self.fh.seek(need, os.SEEK_CUR)
            return None
        return np.frombuffer(self.fh.read(need), dtype=dtype)


def _walk_binary(path: Path, fh, size: int, *, read: bool) -> _Sections:
    """The sections of a binary legacy file after its four head lines."""
    f = _BinaryFile(path, fh, size, read)
    found = _Sections()
    while words := f.line():
        key = words[0].upper()
        if key == b"POINTS" and len(words) == 3:
            n = _count(path, words[1], "the point count")
            found.point_count = n
            found.points = f.block(3 * n, _dtype(path, words[2], binary=True), f"{n} points")
        elif key in (b"VERTICES", b"LINES", b"POLYGONS", b"TRIANGLE_STRIPS") and len(words) == 3:
            _binary_cells(f, found, key, words)
        elif key == b"METADATA":  # text lines, to a blank line
            while fh.readline(_LINE).strip():
                pass
        elif key == b"FIELD" and len(words) == 3:
            _skip_binary_field(f, _count(path, words[2], "the array count"))
        elif key in (b"POINT_DATA", b"CELL_DATA"):
            break
        else:
            shown = b" ".join(words)[:40].decode("ascii", "replace")
            raise _corrupt(path, "VTK", f"unexpected line {shown!r}: it is corrupt")
    return found


def _binary_cells(f: _BinaryFile, found: _Sections, key: bytes, words: list[bytes]) -> None:
    path = f.path
    n = _count(path, words[1], "the cell count")
    total = _count(path, words[2], "the cell list size")
    peek = f.fh.tell()
    following = f.line()
    if following[:1] == [b"OFFSETS"] and len(following) == 2:  # version 5: two arrays
        offsets = f.block(n, _dtype(path, following[1], binary=True), f"{n} offsets")
        words2 = f.line()
        if words2[:1] != [b"CONNECTIVITY"] or len(words2) != 2:
            raise _corrupt(path, "VTK", "OFFSETS without CONNECTIVITY after them")
        connectivity = f.block(total, _dtype(path, words2[1], binary=True), f"{total} indices")
        cells = max(n - 1, 0)
        if offsets is not None and len(offsets):
            offsets = offsets[1:] - offsets[0]
    else:
        f.fh.seek(peek)
        records = f.block(total, np.dtype(">i4"), f"{_cells(n)} of {total} numbers")
        cells = n
        offsets, connectivity = (None, None) if records is None else _records(path, records, n)
    if key == b"POLYGONS":
        found.polygons = cells
        found.offsets, found.connectivity = offsets, connectivity
    elif key == b"TRIANGLE_STRIPS":
        found.strips = cells


def _skip_binary_field(f: _BinaryFile, arrays: int) -> None:
    for _ in range(arrays):
        words = f.line()
        if len(words) != 4:
            raise _corrupt(f.path, "VTK", "a FIELD array without 'NAME COMPONENTS TUPLES TYPE'")
        count = _count(f.path, words[1], "a component count") * _count(
            f.path, words[2], "a tuple count"
        )
        if words[3].lower() in (b"string", b"utf8_string"):
            for _ in range(count):
                _skip_binary_string(f)
            continue
        f.block(count, _dtype(f.path, words[3], binary=True), f"a FIELD array of {count} values")


def _skip_binary_string(f: _BinaryFile) -> None:
    """Step over one string of binary legacy data: its length in 1, 2, 4 or 8 bytes
    (the top two bits of the first say which: 11, 10, 01, 00), then its bytes."""
    raw = f.fh.read(1)
    width = {3: 1, 2: 2, 1: 4, 0: 8}[raw[0] >> 6] if raw else 1
    raw += f.fh.read(width - 1)
    if len(raw) < width:
        raise _corrupt(f.path, "VTK", "its FIELD data is cut short: it is truncated or corrupt")
    length = int.from_bytes(raw, "big") & ((1 << (8 * width - 2)) - 1)
    f.block(length, np.dtype("u1"), f"a string of {length} bytes")


def _cells(n: int) -> str:
    return "1 cell" if n == 1 else f"{n} cells"


def _records(path: Path, records: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(ends, connectivity) of ``n`` legacy cell records ``k i1 .. ik``."""
    records = records.astype(np.int64)
    if len(records) == 4 * n and (n == 0 or np.all(records[0::4] == 3)):  # triangles
        keep = np.ones(len(records), dtype=bool)
        keep[0::4] = False
        return np.arange(3, 3 * n + 1, 3, dtype=np.int64), records[keep]
    ends, at = np.empty(n, dtype=np.int64), 0
    keep = np.ones(len(records), dtype=bool)
    for i in range(n):  # mixed polygons: walk the records
        if at >= len(records) or records[at] < 0:
            raise _corrupt(path, "VTK", "its cell records do not fit their declared size")
        keep[at] = False
        at += 1 + int(records[at])
        ends[i] = at - i - 1
    if at != len(records):
        raise _corrupt(path, "VTK", "its cell records do not fit their declared size")
    return ends, records[keep]


def read_legacy(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, str | None]:
    """``(vertices, faces, space)`` of a legacy VTK POLYDATA file; ``space`` is the
    frame the header line declares (``SPACE=RAS``/``SPACE=LPS``), None without one."""
    path = Path(path)
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = _legacy_head(path, fh)
        if head.binary:
            found = _walk_binary(path, fh, size, read=True)
        else:
            found = _ascii_sections(path, fh.read())
    if found.strips:
        raise _corrupt(path, "VTK", "it holds triangle strips, which fracrecon does not read")
    if found.points is None:
        raise InputError(f"mesh {str(path)!r} has no POINTS")
    vertices = found.points.astype(np.float64).reshape(-1, 3)
    faces = _triangles(path, "VTK", found.offsets, found.connectivity, len(vertices))
    return vertices, faces, _declared(head.header)


def _declared(text: str) -> str | None:
    for space in ("RAS", "LPS"):  # Slicer's GetCoordinateSystemFromFileHeader
        if f"SPACE={space}" in text:
            return space
    return None


_KEYWORD = re.compile(
    rb"^[ \t]*(POINTS|VERTICES|LINES|POLYGONS|TRIANGLE_STRIPS|OFFSETS|CONNECTIVITY|FIELD|"
    rb"METADATA|POINT_DATA|CELL_DATA)\b([^\n]*)$",
    re.MULTILINE | re.IGNORECASE,
)


def _numbers(path: Path, text: bytes, count: int, dtype: str, what: str) -> np.ndarray:
    """The ``count`` numbers of ASCII ``text``, checked to be exactly that many."""
    return _ascii_numbers(path, "VTK", text, count, dtype, what)


def _ascii_numbers(
    path: Path, kind: str, text: bytes, count: int, dtype: str, what: str
) -> np.ndarray:
    values = None
    if not text.strip():
        values = np.zeros(0, dtype)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a word that is no number: not a short array
            with contextlib.suppress(ValueError, DeprecationWarning):
                values = np.fromstring(text, dtype=dtype, sep=" ")
    if values is None:
        held = len(text.split())
        if held == count:
            raise _corrupt(path, kind, f"{what}: a value is not a number of type {dtype}")
    else:
        held = len(values)
    if held != count:
        raise _corrupt(
            path, kind, f"it declares {what} ({count} numbers) but holds {held}: it is "
            "truncated or corrupt",
        )  # fmt: skip
    return values


def _ascii_sections(path: Path, text: bytes) -> _Sections:
    """The sections of an ASCII legacy file's body (after its four head lines): each
    block of numbers runs from its keyword line to the next keyword line."""
    found = _Sections()
    marks = list(_KEYWORD.finditer(text))
    blocks: dict[bytes, tuple[list[bytes], bytes]] = {}
    owner = b""  # the cell section an OFFSETS or CONNECTIVITY block belongs to
    for i, mark in enumerate(marks):
        key = mark.group(1).upper()
        if key in (b"POINT_DATA", b"CELL_DATA"):
            break
        if key in (b"OFFSETS", b"CONNECTIVITY"):
            key = owner + b"/" + key
        elif key in (b"VERTICES", b"LINES", b"POLYGONS", b"TRIANGLE_STRIPS"):
            owner = key
        end = marks[i + 1].start() if i + 1 < len(marks) else len(text)
        blocks.setdefault(key, (mark.group(2).split(), text[mark.end() : end]))
    if b"POINTS" in blocks:
        args, body = blocks[b"POINTS"]
        n = _count(path, args[0] if args else b"", "the point count")
        found.points = _numbers(path, body, 3 * n, "f8", f"{n} points")
    for key in (b"POLYGONS", b"TRIANGLE_STRIPS"):
        if key not in blocks:
            continue
        args, body = blocks[key]
        if len(args) != 2:
            raise _corrupt(path, "VTK", f"{key.decode()} without 'CELLS SIZE'")
        n, total = (_count(path, a, "a cell count") for a in args)
        if key + b"/OFFSETS" in blocks:  # version 5: two arrays
            offsets = _numbers(path, blocks[key + b"/OFFSETS"][1], n, "i8", f"{n} offsets")
            connectivity = _numbers(
                path, blocks.get(key + b"/CONNECTIVITY", ([], b""))[1], total, "i8",
                f"{total} indices",
            )  # fmt: skip
            cells, pair = max(n - 1, 0), (offsets[1:] - offsets[:1], connectivity)
        else:
            records = _numbers(path, body, total, "i8", f"{_cells(n)} of {total} numbers")
            cells, pair = n, _records(path, records, n)
        if key == b"POLYGONS":
            found.polygons, (found.offsets, found.connectivity) = cells, pair
        else:
            found.strips = cells
    return found


# ---- cells -> triangles ---------------------------------------------------------------


def _triangles(
    path: Path, kind: str, ends: np.ndarray | None, connectivity: np.ndarray | None, points: int
) -> np.ndarray:
    """(T, 3) int64 triangles of polygons ``connectivity[end[i-1]:end[i]]`` (fans for
    more than three corners), every index checked against ``points``."""
    if ends is None or connectivity is None or len(ends) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    ends = np.asarray(ends, dtype=np.int64)
    connectivity = np.asarray(connectivity, dtype=np.int64)
    sizes = np.diff(ends, prepend=0)
    if ends[-1] != len(connectivity) or np.any(sizes < 0):
        raise _corrupt(path, kind, "its polygon offsets do not fit its connectivity")
    if len(connectivity) and (connectivity.min() < 0 or connectivity.max() >= points):
        raise _corrupt(
            path, kind, f"a polygon corner index is outside its {points} points: it is corrupt"
        )
    polygons = sizes >= 3  # points and lines among the polygons are no surface
    if np.all(sizes == 3):
        return connectivity.reshape(-1, 3)
    starts = (ends - sizes)[polygons]
    fans = sizes[polygons] - 2
    first = np.repeat(starts, fans)
    step = np.arange(int(fans.sum())) - np.repeat(np.cumsum(fans) - fans, fans) + 1
    return np.column_stack(
        [connectivity[first], connectivity[first + step], connectivity[first + step + 1]]
    )


# ---- XML files ------------------------------------------------------------------------

_XML_TYPES = {
    "Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4", "UInt32": "u4",
    "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8",
}  # fmt: skip
_ATTRIBUTE = re.compile(rb'\b(\w+)="([^"]*)"')


def _piece_attributes(path: Path, head: bytes) -> dict[str, str]:
    if b"<!DOCTYPE" in head or b"<!ENTITY" in head:
        raise _corrupt(path, "VTP", "it declares a DOCTYPE or entities, which VTK files do not")
    if b"<VTKFile" not in head:
        raise _corrupt(path, "VTP", "it is not a VTK XML file (no <VTKFile> element)")
    found = re.search(rb"<VTKFile\b[^>]*>", head)
    attributes = dict(_ATTRIBUTE.findall(found.group(0))) if found else {}
    if attributes.get(b"type") != b"PolyData":
        shown = attributes.get(b"type", b"?").decode("ascii", "replace")
        raise InputError(f"{str(path)!r} is a VTK XML {shown} file, not PolyData")
    piece = re.search(rb"<Piece\b[^>]*>", head)
    if piece is None:
        raise _corrupt(path, "VTP", f"no <Piece> in its first {_HEAD} bytes")
    return {k.decode(): v.decode("ascii", "replace") for k, v in _ATTRIBUTE.findall(piece.group(0))}


def _piece_count(path: Path, piece: dict[str, str], name: str) -> int:
    value = piece.get(name, "0")
    if not value.isdigit():
        raise _corrupt(path, "VTP", f"its Piece's {name} {value[:20]!r} is not a count")
    return int(value)


def _xml_counts(path: Path, size: int) -> VtkCounts:
    with path.open("rb") as fh:
        head = fh.read(_HEAD)
    piece = _piece_attributes(path, head)
    points = _piece_count(path, piece, "NumberOfPoints")
    polys = _piece_count(path, piece, "NumberOfPolys")
    # uncompressed, a point takes at least 6 bytes (3 ASCII digits and blanks) and a
    # polygon 4 (3 corners and an offset, one byte each); compressed data: unknown
    compressed = b"compressor=" in head
    least = 0 if compressed else 6 * points + 4 * polys
    if least > size:
        raise _corrupt(
            path,
            "VTP",
            f"it declares {points} points and {polys} polygons, which take at least {least} "
            f"bytes, but the file has {size} bytes: it is truncated or corrupt",
        )
    # compressed, the size bounds neither count: the points are counted too (a third of
    # a face each at least, so a surface's points, about half its faces, change nothing)
    # and inflating never outgrows the memory check
    return VtkCounts(max(polys, -(-points // 3)) if compressed else polys, "vtp", True)


@dataclass
class _XmlFile:
    path: Path
    byte_order: str  # '<' or '>'
    header: np.dtype  # of the byte counts
    compressed: bool
    appended: bytes | None  # after the '_'
    appended_base64: bool


def _split_appended(path: Path, data: bytes) -> tuple[bytes, bytes | None, bool]:
    """(XML text, appended bytes after '_' or None, whether those are base64)."""
    at = data.find(b"<AppendedData")
    if at < 0:
        return data, None, False
    tag_end = data.find(b">", at)
    underscore = data.find(b"_", tag_end)
    if tag_end < 0 or underscore < 0:
        raise _corrupt(path, "VTP", "its AppendedData has no '_' marker")
    encoding = dict(_ATTRIBUTE.findall(data[at:tag_end])).get(b"encoding", b"raw")
    body = data[underscore + 1 :]
    if encoding == b"base64":
        body = body.split(b"<", 1)[0]
    return data[:at] + b"</VTKFile>", body, encoding == b"base64"


def read_xml(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, str | None]:
    """``(vertices, faces, space)`` of a VTK XML PolyData file; ``space`` is the frame
    its FieldData ``SPACE`` string array declares, None without one."""
    path = Path(path)
    data = path.read_bytes()
    _piece_attributes(path, data[:_HEAD])
    text, appended, appended_base64 = _split_appended(path, data)
    del data
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise _corrupt(path, "VTP", f"its XML is malformed ({exc})") from exc
    del text
    compressor = root.get("compressor")
    if compressor not in (None, "", "vtkZLibDataCompressor"):
        raise _corrupt(path, "VTP", f"its compressor {compressor} is not zlib; resave it without")
    header = {"UInt32": "u4", "UInt64": "u8"}.get(root.get("header_type", "UInt32"))
    if header is None:
        raise _corrupt(path, "VTP", f"unknown header_type {root.get('header_type')!r}")
    order = ">" if root.get("byte_order") == "BigEndian" else "<"
    f = _XmlFile(path, order, np.dtype(order + header), bool(compressor), appended, appended_base64)
    pieces = root.findall("PolyData/Piece")
    if len(pieces) != 1:
        raise _corrupt(path, "VTP", f"it has {len(pieces)} pieces; fracrecon reads one")
    piece = pieces[0]
    points = _piece_count(path, dict(piece.attrib), "NumberOfPoints")
    polys = _piece_count(path, dict(piece.attrib), "NumberOfPolys")
    if _piece_count(path, dict(piece.attrib), "NumberOfStrips"):
        raise _corrupt(path, "VTP", "it holds triangle strips, which fracrecon does not read")
    coordinates = piece.find("Points/DataArray")
    if coordinates is None:
        raise InputError(f"mesh {str(path)!r} has no Points")
    vertices = _xml_array(f, coordinates, 3 * points, f"{points} points")
    ends = connectivity = None
    cells = {a.get("Name"): a for a in piece.findall("Polys/DataArray")}
    if polys:
        if "offsets" not in cells or "connectivity" not in cells:
            raise _corrupt(path, "VTP", "its Polys lack the offsets or connectivity array")
        ends = _xml_array(f, cells["offsets"], polys, f"{polys} polygon offsets")
        count = int(ends[-1]) if len(ends) and ends[-1] >= 0 else 0
        connectivity = _xml_array(f, cells["connectivity"], count, f"{count} corner indices")
    faces = _triangles(path, "VTP", ends, connectivity, points)
    return vertices.astype(np.float64).reshape(-1, 3), faces, _xml_space(f, root)


def _xml_space(f: _XmlFile, root: ET.Element) -> str | None:
    """Slicer's GetCoordinateSystemFromFieldData: the string array ``SPACE``."""
    for array in root.findall("PolyData/FieldData/Array"):
        if array.get("Name") == "SPACE" and array.get("type") == "String":
            raw = _xml_bytes(f, array, "the SPACE array")
            if array.get("format") == "ascii":
                raw = bytes(int(w) & 0xFF for w in raw.split()[:64])
            value = raw.split(b"\0", 1)[0].decode("ascii", "replace")
            return "RAS" if "RAS" in value else "LPS" if "LPS" in value else None
    return None


def _xml_array(f: _XmlFile, array: ET.Element, count: int, what: str) -> np.ndarray:
    """The ``count`` numbers of a DataArray, checked to be exactly that many."""
    kind = _XML_TYPES.get(array.get("type", ""))
    if kind is None:
        raise _corrupt(f.path, "VTP", f"{what}: unknown type {array.get('type')!r}")
    raw = _xml_bytes(f, array, what, expected=count * np.dtype(kind).itemsize)
    if array.get("format") == "ascii":
        return _ascii_numbers(f.path, "VTP", raw, count, kind, what)
    dtype = np.dtype(f.byte_order + kind)
    if len(raw) != count * dtype.itemsize:
        raise _holds(f.path, what, count, len(raw) // dtype.itemsize)
    return np.frombuffer(raw, dtype=dtype)


def _holds(path: Path, what: str, count: int, held: int) -> InputError:
    return _corrupt(
        path, "VTP", f"it declares {what} but the array holds {held} values: it is truncated "
        "or corrupt",
    )  # fmt: skip


def _xml_bytes(f: _XmlFile, array: ET.Element, what: str, expected: int | None = None) -> bytes:
    """The bytes of a DataArray (an ASCII array: its text), decoded and decompressed."""
    fmt = array.get("format", "ascii")
    if fmt == "ascii":
        return (array.text or "").encode("ascii", "replace")
    if fmt == "binary":
        return _encoded(f, "".join((array.text or "").split()).encode("ascii"), what, expected)
    if fmt != "appended" or f.appended is None:
        raise _corrupt(f.path, "VTP", f"{what}: format {fmt!r} without appended data")
    offset = array.get("offset", "")
    if not offset.isdigit() or int(offset) > len(f.appended):
        raise _corrupt(f.path, "VTP", f"{what}: offset {offset[:20]!r} is outside the file")
    if f.appended_base64:
        return _encoded(f, f.appended[int(offset) :], what, expected)
    return _blocks(f, memoryview(f.appended)[int(offset) :], what, expected)


def _encoded(f: _XmlFile, text: bytes, what: str, expected: int | None) -> bytes:
    """Base64 data: uncompressed, the byte count and data are encoded together;
    compressed, the header of block sizes is encoded on its own, then the data."""
    size = f.header.itemsize
    try:
        if not f.compressed:
            head = base64.b64decode(text[: 4 * -(-size // 3)])[:size]
            if len(head) < size:
                raise _corrupt(f.path, "VTP", f"{what}: its data is cut short")
            total = int(np.frombuffer(head, f.header)[0])
            _check_expected(f, what, total, expected)
            chars = 4 * -(-(size + total) // 3)
            return _blocks(f, memoryview(base64.b64decode(text[:chars])), what, expected)
        first = base64.b64decode(text[: 4 * -(-size // 3)])[:size]
        blocks = int(np.frombuffer(first, f.header)[0]) if len(first) == size else -1
        if blocks < 0 or blocks > len(text):
            raise _corrupt(f.path, "VTP", f"{what}: its compression header is corrupt")
        chars = 4 * -(-(size * (3 + blocks)) // 3)
        header = base64.b64decode(text[:chars])
        compressed = sum(np.frombuffer(header[3 * size :], f.header, count=blocks).tolist())
        body = base64.b64decode(text[chars : chars + 4 * -(-compressed // 3)])
    except (binascii.Error, ValueError) as exc:
        raise _corrupt(f.path, "VTP", f"{what}: its base64 data is corrupt ({exc})") from exc
    return _blocks(f, memoryview(header + body), what, expected)


def _check_expected(f: _XmlFile, what: str, total: int, expected: int | None) -> None:
    if expected is not None and total != expected:
        raise _corrupt(
            f.path, "VTP", f"it declares {what} ({expected} bytes) but the array holds "
            f"{total} bytes: it is truncated or corrupt",
        )  # fmt: skip


def _blocks(f: _XmlFile, data: memoryview, what: str, expected: int | None) -> bytes:
    """Raw data at the start of ``data``: its byte count and bytes, or (compressed) its
    block header and zlib blocks, each inflated to no more than its declared size."""
    size = f.header.itemsize
    cut = _corrupt(f.path, "VTP", f"{what}: its data is cut short: it is truncated or corrupt")
    if len(data) < size:
        raise cut
    first = int(np.frombuffer(data[:size], f.header)[0])
    if not f.compressed:
        _check_expected(f, what, first, expected)
        if len(data) < size + first:
            raise cut
        return bytes(data[size : size + first])
    blocks = first
    if len(data) < size * (3 + blocks):
        raise cut
    block_size, last, *lengths = np.frombuffer(data[size : size * (3 + blocks)], f.header).tolist()
    total = block_size * max(blocks - 1, 0) + (last or block_size) * (blocks > 0)
    _check_expected(f, what, total, expected)
    out, at = [], size * (3 + blocks)
    for i, length in enumerate(lengths):
        want = block_size if i < blocks - 1 or not last else last
        if at + length > len(data):
            raise cut
        try:
            block = zlib.decompressobj().decompress(data[at : at + length], want)
        except zlib.error as exc:
            raise _corrupt(f.path, "VTP", f"{what}: its zlib data is corrupt ({exc})") from exc
        if len(block) != want:
            raise cut
        out.append(block)
        at += length
    return b"".join(out)
