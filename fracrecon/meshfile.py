"""What a mesh file holds, read from its header before the file itself is read.

:func:`fracrecon.mesh.load_mesh` calls :func:`check_mesh_file` before it hands the file
to trimesh: a file whose header contradicts its size, or an OBJ face with index 0 (OBJ
indices are 1-based), is an :class:`~fracrecon.errors.InputError`; a mesh whose faces
need more memory to load and use than the limit (``--max-memory``, default the memory
available now) is a :class:`~fracrecon.errors.ResourceError`, raised before any of it
is read.

The face count comes from the header where there is one: the uint32 at byte 80 of a
binary STL, ``element face N`` of a PLY, the ``POLYGONS`` line of a binary legacy VTK
file (found by stepping over the blocks before it), ``NumberOfPolys`` of a VTP's Piece
(a compressed one's: or a third of ``NumberOfPoints``, whichever is more;
:func:`fracrecon.vtkfile.face_count`). An OBJ, an ASCII STL or an ASCII VTK file has
none in front; its size
stands for it (:data:`FILE_BYTES_PER_FACE`, a little less than trimesh writes, so the
count is over- rather than underestimated). Polygons of more than three corners become
several triangles, which a header count does not see.

Memory per face (:data:`BYTES_PER_FACE`), measured with tracemalloc and ru_maxrss
(they agreed within 1 %) on icospheres of 328k and 1.31M faces, trimesh 5.2, numpy 2.4:
the peak of :func:`~fracrecon.mesh.load_mesh` (trimesh's parse, the finite check,
merging vertices) and of what ``fracrecon preview`` does after it (drawing a decimated
copy, the summary), above what the process held before:

======================  ==========  ====================  ==================
file                    load_mesh   load + preview        on disk per face
======================  ==========  ====================  ==================
binary STL              756 B       756 B                 50 B
ASCII STL               2015 B      2012 B                298 B (trimesh's)
OBJ                     272 B       470 B                 42 B (trimesh's)
PLY (binary)            254 B       478 B                 19 B
VTK (binary legacy)     165 B       474 B                 22 B
VTK (ASCII legacy)      182 B       474 B                 35 B (VTK's)
VTP (appended raw)      165 B       474 B                 38 B
VTP (ASCII)             212 B       474 B                 50 B (VTK's)
======================  ==========  ====================  ==================

(The VTK rows: a 328k-face icosphere, tracemalloc, trimesh 5.2, numpy 2.4, VTK 9.7's
writers for the ASCII files; read by :mod:`fracrecon.vtkfile`. A zlib-compressed VTP
peaks as its uncompressed one.)

``fracrecon compare`` of two such meshes peaked at 1510 (OBJ) to 1880 (binary STL)
bytes per face of the pair, so :data:`COMPARE_BYTES_PER_FACE` counts 950 bytes for each
face of each mesh. Time, on one core of the 2-core test machine: the 1.31M-face binary
STL loads in 5.5 s and previews in 10 s; comparing it with itself takes 57 s.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError, ResourceError

__all__ = [
    "BYTES_PER_FACE",
    "COMPARE_BYTES_PER_FACE",
    "FILE_BYTES_PER_FACE",
    "MeshSize",
    "check_mesh_file",
    "check_mesh_memory",
    "check_obj_indices",
    "mesh_size",
]

logger = logging.getLogger(__name__)

#: Peak bytes a face costs to load and preview, by kind of file (see the module notes).
BYTES_PER_FACE = {
    "stl": 760, "ascii stl": 2020, "obj": 480, "ply": 480,
    "vtk": 480, "ascii vtk": 480, "vtp": 480,
}  # fmt: skip
#: Peak bytes each face of each of the two meshes costs ``fracrecon compare``.
COMPARE_BYTES_PER_FACE = 950
#: Bytes a face takes at least in a file without a face count (trimesh writes 42 in an
#: OBJ of a million faces, 298 in an ASCII STL): the size over this is the face count.
FILE_BYTES_PER_FACE = {"obj": 30, "ascii stl": 250, "ascii vtk": 16}

_STL_HEADER = 84
_STL_FACET_BYTES = 50
_PLY_HEADER_LINES = 4096
_LINE = 4096
_PLY_TYPES = {
    **dict.fromkeys(("char", "uchar", "int8", "uint8"), 1),
    **dict.fromkeys(("short", "ushort", "int16", "uint16"), 2),
    **dict.fromkeys(("int", "uint", "int32", "uint32", "float", "float32"), 4),
    **dict.fromkeys(("double", "float64"), 8),
}
_FACE_LISTS = ("vertex_indices", "vertex_index")

#: the plural of a PLY element name where adding "s" is wrong
_PLURAL = {"vertex": "vertices"}


@dataclass(frozen=True)
class MeshSize:
    """How many faces a mesh file holds, and where that figure comes from.

    Attributes
    ----------
    faces : int
        The face count (triangles), from the header or estimated from the size.
    kind : {'stl', 'ascii stl', 'obj', 'ply', 'vtk', 'ascii vtk', 'vtp'}
        The kind of file, the row of :data:`BYTES_PER_FACE`.
    source : str
        ``'its header'``, or ``'estimated from its size of 600 MiB'``.
    """

    faces: int
    kind: str
    source: str

    @property
    def bytes_per_face(self) -> int:
        return BYTES_PER_FACE[self.kind]


def mesh_size(path: str | os.PathLike, file_type: str) -> MeshSize | None:
    """The faces of the mesh file ``path`` of trimesh's ``file_type``, read from its
    header (binary STL, PLY, binary VTK, VTP) or estimated from its size (OBJ, ASCII STL,
    ASCII VTK); None for a
    header this cannot read (trimesh then says what is wrong).

    Raises
    ------
    InputError
        A PLY header declares more elements than the bytes after it can hold.
    """
    path = Path(path)
    size = path.stat().st_size
    if file_type == "stl":
        with path.open("rb") as fh:
            head = fh.read(_STL_HEADER)
        count = int.from_bytes(head[80:], "little") if len(head) == _STL_HEADER else -1
        if size == _STL_HEADER + _STL_FACET_BYTES * count:
            return MeshSize(count, "stl", "its header")
        return _by_size(size, "ascii stl")
    if file_type == "obj":
        return _by_size(size, "obj")
    if file_type == "ply":
        return _ply_size(path, size)
    if file_type in ("vtk", "vtp"):
        from .vtkfile import face_count

        counts = face_count(path, file_type)
        if counts.from_header:
            return MeshSize(counts.faces, counts.kind, "its header")
        return _by_size(size, counts.kind)
    return None


def _by_size(size: int, kind: str) -> MeshSize:
    from .memory import format_bytes

    faces = math.ceil(size / FILE_BYTES_PER_FACE[kind])
    return MeshSize(faces, kind, f"estimated from its size of {format_bytes(size)}")


def _ply_size(path: Path, size: int) -> MeshSize | None:
    """The face count of a PLY header, after checking that the bytes after the header
    can hold every element it declares (each at its smallest: a triangle a face)."""
    elements: list[list] = []  # [name, count, least bytes binary, least bytes ascii]
    binary = None
    with path.open("rb") as fh:
        if fh.readline(_LINE).strip() != b"ply":
            return None
        for _ in range(_PLY_HEADER_LINES):
            words = fh.readline(_LINE).split()
            if not words:
                continue
            if words[0] == b"format" and len(words) > 1:
                binary = words[1] != b"ascii"
            elif words[0] == b"element":
                if len(words) != 3 or not words[2].isdigit():
                    return None  # trimesh says what is wrong
                elements.append([words[1].decode("ascii", "replace"), int(words[2]), 0, 0])
            elif words[0] == b"property" and elements:
                least = _least_bytes(words, face=elements[-1][0] == "face")
                if least is None:
                    return None
                elements[-1][2] += least[0]
                elements[-1][3] += least[1]
            elif words[0] == b"end_header":
                body = size - fh.tell()
                break
        else:
            return None
    if binary is None:
        return None
    least = sum(count * (b if binary else a) for _, count, b, a in elements)
    counts = {name: count for name, count, _, _ in elements}
    faces = counts.get("face", 0)
    if least > body:
        held = ", ".join(
            f"{count} {_PLURAL.get(name, name + 's')}" for name, count, _, _ in elements
        )
        raise InputError(
            f"cannot read the mesh {str(path)!r} as PLY: its header declares {faces} faces "
            f"({held}), which take at least {least} bytes, but {body} bytes follow the "
            f"header: it is truncated or corrupt"
        )
    return MeshSize(faces, "ply", "its header")


def _least_bytes(words: list[bytes], *, face: bool) -> tuple[int, int] | None:
    """Least (binary, ASCII) bytes of one PLY property of an element record: a scalar,
    or a list (its count, and three indices for a face's corner list)."""
    if len(words) == 3 and words[1].decode("ascii", "replace") in _PLY_TYPES:
        return _PLY_TYPES[words[1].decode("ascii")], 2  # a digit and a separator
    if len(words) == 5 and words[1] == b"list":
        count_type, item_type = (w.decode("ascii", "replace") for w in words[2:4])
        if count_type not in _PLY_TYPES or item_type not in _PLY_TYPES:
            return None
        items = 3 if face and words[4].decode("ascii", "replace") in _FACE_LISTS else 0
        return _PLY_TYPES[count_type] + items * _PLY_TYPES[item_type], 2 + 2 * items
    return None


def _room(limit: int | None) -> tuple[int | None, int, str]:
    """(bytes there is room for, bytes held, how the message names the limit)."""
    from .memory import available_memory, format_bytes, resident_memory

    if limit is None:
        room = available_memory()
        return room, 0, f"the memory available now ({format_bytes(room or 0)})"
    held = resident_memory() or 0
    return (
        max(int(limit) - held, 0),
        held,
        f"the --max-memory limit ({format_bytes(limit)}) less the {format_bytes(held)} "
        f"this process holds",
    )


def _option_size(n: int) -> str:
    """``n`` bytes as a --max-memory value, rounded up: ``7.2G``, ``900M``."""
    if n >= 2**30:
        return f"{math.ceil(n / 2**30 * 10) / 10:g}G"
    return f"{math.ceil(n / 2**20)}M"


def check_mesh_memory(
    files: Sequence[tuple[str | os.PathLike, MeshSize]],
    *,
    limit: int | None = None,
    purpose: str = "to draw",
    bytes_per_face: int = 0,
) -> int:
    """Refuse meshes whose faces need more memory than ``limit`` to read and use.

    Parameters
    ----------
    files : sequence of (path, MeshSize)
        The mesh files to be held at once (the two of a comparison).
    limit : int, optional
        Bytes the command may use (``--max-memory``), what this process holds already
        counted in; default the memory available now (no check when that is unknown).
    purpose : str
        What the meshes are read for, in the message (``'to compare'``).
    bytes_per_face : int
        What a face costs the caller's work at least (:data:`COMPARE_BYTES_PER_FACE`);
        each face counts the larger of this and its file's :data:`BYTES_PER_FACE`.

    Returns
    -------
    int
        The estimate, in bytes.

    Raises
    ------
    ResourceError
        The estimate exceeds the room; the message names the files, their face counts,
        the estimate, the limit and the fixes.
    """
    from .memory import format_bytes

    need = sum(s.faces * max(s.bytes_per_face, bytes_per_face) for _, s in files)
    room, held, named = _room(limit)
    if room is None or need <= room:
        return need
    if len(files) == 1:
        path, size = files[0]
        what = f"mesh {str(path)!r} has {size.faces} faces ({size.source}): reading it"
    else:
        listed = " and ".join(f"{str(p)!r} ({s.faces} faces, {s.source})" for p, s in files)
        what = f"meshes {listed}: reading them"
    raise ResourceError(
        f"{what} {purpose} needs about {format_bytes(need)}, more than {named}; give "
        f"--max-memory {_option_size(need + held)} or more on a machine that has it, or "
        f"decimate the mesh to fewer faces first (e.g. MeshLab's quadric edge collapse)"
    )


def check_mesh_file(
    path: str | os.PathLike,
    file_type: str,
    *,
    memory_limit: int | None = None,
    purpose: str = "to draw",
    bytes_per_face: int = 0,
) -> MeshSize | None:
    """The checks :func:`fracrecon.mesh.load_mesh` makes before reading ``path``: the
    header against the size (:func:`mesh_size`), the memory its faces need
    (:func:`check_mesh_memory`), and an OBJ's indices (:func:`check_obj_indices`).

    Returns the :class:`MeshSize` (None where the header cannot be read), for
    :func:`check_loaded_faces`.
    """
    try:
        size = mesh_size(path, file_type)
    except OSError as exc:
        raise InputError(f"cannot read the mesh {str(path)!r}: {exc.strerror or exc}") from exc
    if size is not None:
        check_mesh_memory(
            [(path, size)], limit=memory_limit, purpose=purpose, bytes_per_face=bytes_per_face
        )
    if file_type == "obj":
        check_obj_indices(path)
    return size


def check_loaded_faces(path: str | os.PathLike, size: MeshSize | None, faces: int) -> None:
    """Refuse a PLY that held fewer faces than its header declares (trimesh reads what
    there is without a word)."""
    if size is not None and size.kind == "ply" and faces < size.faces:
        raise InputError(
            f"cannot read the mesh {str(path)!r} as PLY: its header declares {size.faces} "
            f"faces but the file holds {faces}: it is truncated or corrupt"
        )


#: a face line ("f", then corners "v", "v/vt", "v//vn", "v/vt/vn") with a zero index
_OBJ_ZERO_FACE = re.compile(rb"^[ \t]*f[ \t][^\n#]*?(?<=[ \t/])-?0+(?=[/ \t\r\n#]|$)")
_CHUNK = 4 * 2**20
_BEFORE = np.zeros(256, dtype=bool)
_BEFORE[list(b" \t/-")] = True
_AFTER = np.zeros(256, dtype=bool)
_AFTER[list(b" \t/\r\n#")] = True


def check_obj_indices(path: str | os.PathLike) -> None:
    """Refuse an OBJ with a face index 0: OBJ indices start at 1 (negative ones count
    back from the last vertex), and trimesh reads a 0 into a wrong face without a word.

    The file is scanned in chunks of 4 MiB with numpy for a digit 0 that a separator
    precedes and follows, and only the lines holding one (zero coordinates of integer
    vertices, a corrupt face) are matched as text: about 0.5 s for the 52 MiB OBJ of
    1.31M faces, which trimesh then loads in 3.7 s.

    Raises
    ------
    InputError
        Naming the file and the line of the first such face.
    """
    path = Path(path)
    line_no = 0
    with path.open("rb") as fh:
        while True:
            chunk = fh.read(_CHUNK)
            if not chunk:
                return
            if not chunk.endswith(b"\n"):
                chunk += fh.readline()  # whole lines only
            _check_text(path, chunk, line_no)
            found = _zero_face_line(chunk)
            if found is not None:
                at, text = found
                line = line_no + chunk.count(b"\n", 0, at) + 1
                shown = text.strip().decode("ascii", "replace")[:60]
                raise InputError(
                    f"cannot read the mesh {str(path)!r} as OBJ: the face {shown!r} on line "
                    f"{line} has index 0, but OBJ indices are 1-based: the file is corrupt"
                )
            line_no += chunk.count(b"\n")


def _check_text(path: Path, chunk: bytes, line_no: int) -> None:
    """Refuse an OBJ chunk that is not text (a NUL byte, or bytes that are not UTF-8):
    trimesh reads such a file as no triangles, or asks for a text decoder it lacks."""
    newline = b"\n"
    at, what = chunk.find(b"\0"), "a NUL byte"
    if at < 0:
        try:
            chunk.decode("utf-8")
            return
        except UnicodeDecodeError as exc:
            at, what = exc.start, "bytes that are not text"
    line = line_no + chunk.count(newline, 0, at) + 1
    raise InputError(
        f"cannot read the mesh {str(path)!r} as OBJ: it is corrupt or not text ({what} on "
        f"line {line})"
    )


def _zero_face_line(chunk: bytes) -> tuple[int, bytes] | None:
    """(offset, text) of the first face line of ``chunk`` with a zero index, or None."""
    padded = np.frombuffer(b"\n" + chunk + b"\n", dtype=np.uint8)
    zeros = np.flatnonzero(padded[1:-1] == ord("0"))  # offsets in chunk
    # a zero that starts a token (after a separator or a minus sign) and ends it, or that
    # another zero follows (checked by the pattern); "0.5", "10" and "205" are not
    after = padded[zeros + 2]
    found = zeros[_BEFORE[padded[zeros]] & (_AFTER[after] | (after == ord("0")))]
    if len(found) == 0:
        return None
    # on a line that starts with "f" (or with blanks, left to the pattern)
    newlines = np.flatnonzero(padded == ord("\n"))
    firsts = newlines[np.searchsorted(newlines, found + 1) - 1] + 1
    found = found[np.isin(padded[firsts], np.frombuffer(b"f \t", dtype=np.uint8))]
    for at in found:  # offsets in chunk
        start = chunk.rfind(b"\n", 0, int(at)) + 1
        stop = chunk.find(b"\n", int(at))
        text = chunk[start : len(chunk) if stop < 0 else stop]
        if _OBJ_ZERO_FACE.match(text + b"\n"):
            return start, text
    return None
