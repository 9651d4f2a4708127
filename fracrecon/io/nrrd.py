"""NRRD volumes and 3D Slicer segmentations -> SliceStack; the reconstructed volume -> NRRD.

Reading (``.nrrd``, ``.nhdr`` with a detached data file, Slicer's ``.seg.nrrd``) needs
pynrrd (``pip install 'fracrecon[nrrd]'``); writing needs nothing beyond numpy.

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
names the layer.

Writing
-------
:func:`write_volume` writes the float32 phase (or, for a label map, the uint8 mask
``phase > 0``) as a gzip NRRD in LPS mm, as 3D Slicer writes volumes;
:func:`write_segmentation` writes the mask as a Slicer segmentation (``.seg.nrrd``) of
one segment, label value 1, with the keys Slicer's segmentation storage node writes.
Both write one plane at a time, atomically.
"""

from __future__ import annotations

import gzip
import logging
import math
import os
import re
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError, ParameterError, ResourceError
from ..stack import SliceStack, geometry_problem
from ._common import (
    ReadOptions,
    check_decoded_size,
    one_file,
    spacing_overridden,
    warnings_logged,
)
from .atomic import atomic_output, full_suffix
from .nifti import _check_window, _even_planes

__all__ = [
    "SEGMENTATION_SUFFIXES",
    "SUFFIXES",
    "is_nrrd_file",
    "read",
    "read_nrrd",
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

#: bytes per value of each NRRD ``type`` (the spec's names; ``block`` is not read)
_TYPE_SIZES = {
    **dict.fromkeys(("signed char", "int8", "int8_t", "uchar", "unsigned char"), 1),
    **dict.fromkeys(("uint8", "uint8_t"), 1),
    **dict.fromkeys(("short", "short int", "signed short", "signed short int"), 2),
    **dict.fromkeys(("int16", "int16_t", "ushort", "unsigned short"), 2),
    **dict.fromkeys(("unsigned short int", "uint16", "uint16_t"), 2),
    **dict.fromkeys(("int", "signed int", "int32", "int32_t", "uint", "unsigned int"), 4),
    **dict.fromkeys(("uint32", "uint32_t", "float"), 4),
    **dict.fromkeys(("longlong", "long long", "long long int", "signed long long"), 8),
    **dict.fromkeys(("signed long long int", "int64", "int64_t", "ulonglong"), 8),
    **dict.fromkeys(("unsigned long long", "unsigned long long int", "uint64"), 8),
    **dict.fromkeys(("uint64_t", "double"), 8),
}

_SEGMENT_KEY = re.compile(r"^Segment(\d+)_(ID|Name|LabelValue|Layer)$")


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
        segments.append({"index": index, "name": name, "label": label, "layer": layer})
    return segments


def _shown(segments: list[dict]) -> str:
    return "; ".join(f"{s['name']}: layer {s['layer']}, label {s['label']}" for s in segments)


def _check_data_size(path: Path, header: dict, offset: int, limit) -> None:
    """The decoded data fits the memory limit, and a raw attached file holds it all."""
    kind = str(header["type"]).strip()
    if kind not in _TYPE_SIZES:
        raise InputError(
            f"NRRD file {str(path)!r} has 'type: {kind}', which fracrecon does not read; "
            "use an integer, float or double type"
        )
    sizes = [int(n) for n in np.atleast_1d(header["sizes"])]
    if not sizes or min(sizes) < 1:
        raise InputError(
            f"NRRD file {str(path)!r} declares sizes {sizes}: every axis needs a voxel "
            "(damaged header?)"
        )
    needed = math.prod(sizes) * _TYPE_SIZES[kind]
    shown = "x".join(str(n) for n in sizes)
    check_decoded_size(str(path), needed, f"{shown} voxels of {kind}", limit)
    detached = header.get("data file", header.get("datafile"))
    encoding = str(header.get("encoding", "")).lower()
    skips = any(
        int(header.get(k, 0) or 0) for k in ("byte skip", "byteskip", "line skip", "lineskip")
    )
    if detached is None and encoding == "raw" and not skips:
        size = path.stat().st_size
        if offset + needed > size:
            raise InputError(
                f"NRRD file {str(path)!r} is truncated: its header declares {shown} voxels of "
                f"{kind} ({needed} bytes after the {offset}-byte header), but the file holds "
                f"{size} bytes"
            )


def _load(path: Path, memory_limit: int | None) -> tuple[np.ndarray, dict]:
    """The data (file axis order, fastest first) and the header; failures are InputErrors."""
    nrrd = _pynrrd()
    try:
        with warnings_logged(path, logger), open(path, "rb") as fh:
            header = nrrd.read_header(fh)
            for field in ("dimension", "type", "encoding", "sizes"):
                if field not in header:
                    raise InputError(
                        f"NRRD file {str(path)!r} has no {field!r} field (damaged header?)"
                    )
            _check_data_size(path, header, fh.tell(), memory_limit)
            data = nrrd.read_data(header, fh, str(path), index_order="F")
    except (InputError, ResourceError):
        raise
    except FileNotFoundError as exc:  # a detached data file that is not there
        raise InputError(
            f"NRRD header {str(path)!r} names a data file that does not exist "
            f"({exc.filename!r}); keep the data file beside the header"
        ) from exc
    except Exception as exc:  # pynrrd, zlib, bz2 and numpy raise their own types
        raise InputError(f"cannot read {str(path)!r} as NRRD: {_reason(exc)}") from exc
    return np.asarray(data), header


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
    raise InputError(
        f"{str(path)!r} holds {count} volumes along its axis {axis_of_list} (sizes "
        f"{tuple(header['sizes'])}); choose one with --volume-index (volume_index in the "
        f"library), 0..{count - 1}"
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
        default the memory available now.

    Returns
    -------
    SliceStack
        ``images`` (Z, Y, X) in the file's dtype, geometry from ``space directions`` and
        ``space origin``, ``frame`` from ``space`` (``'LPS'`` or ``'RAS'``), ``sources``
        ``"name[k]"``, ``header_info`` ``{'space': ...}`` (the space's NRRD name: the file
        declares a world frame, even one with identity axes at the origin).

    Raises
    ------
    InputError
        The file is missing, damaged or truncated, pynrrd is not installed, its space is
        missing or not LPS/RAS, its geometry is degenerate, or a list axis needs
        ``volume_index``.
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
    for segment in _segments(header):
        logger.info(
            "%s: segment %r is label %d of layer %d",
            path.name,
            segment["name"],
            segment["label"],
            segment["layer"],
        )
    return _stack(path, volume, affine, axis, frame)


def _stack(path: Path, volume: np.ndarray, affine: np.ndarray, axis: int, frame: str):
    """Slices of the (i, j, k) ``volume`` along voxel axis ``axis``, placed by ``affine``."""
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
        header_info={"space": _SPACE_NAMES[frame]},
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


def _planes(volume, source, weights, window, shape, fill, *, label_map: bool):
    """A function ``k -> plane k`` of the whole slice: float32 phase or uint8 mask."""
    rows, cols = shape
    y0, x0 = window

    def plane(k: int) -> np.ndarray:
        full = np.full((rows, cols), fill, dtype=np.float32)
        part = full[y0 : y0 + volume.shape[1], x0 : x0 + volume.shape[2]]
        i, t = int(source[k]), float(weights[k])
        part[...] = volume[i] if t == 0.0 else (1.0 - t) * volume[i] + t * volume[i + 1]
        return (full > 0).astype(np.uint8) if label_map else full

    return plane


def _header_lines(kind: str, sizes, directions, origin, extra: list[str]) -> list[str]:
    """The NRRD header of a 3D volume in LPS mm, gzip encoded, with key/value lines."""
    lines = [
        "NRRD0004",
        "# Complete NRRD file format specification at:",
        "# http://teem.sourceforge.net/nrrd/format.html",
        f"# written by fracrecon: {kind}",
        "type: float" if kind == "phase" else "type: unsigned char",
        "dimension: 3",
        "space: left-posterior-superior",
        "sizes: " + " ".join(str(int(n)) for n in sizes),
        "space directions: " + " ".join(_vector(directions[:, a]) for a in range(3)),
        "kinds: domain domain domain",
    ]
    if kind == "phase":
        lines.append("endian: little")
    lines += ["encoding: gzip", f"space origin: {_vector(origin)}", *extra]
    return lines


def _write(path: Path, lines: list[str], planes, count: int, dtype: str) -> None:
    """The header, a blank line, then the gzip stream of every plane: atomically."""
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


def write_volume(
    path: str | os.PathLike,
    volume: np.ndarray,
    plane_positions: np.ndarray,
    stack: SliceStack,
    *,
    offset: tuple[int, int] = (0, 0),
    fill: float = -1.0,
    label_map: bool = False,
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
        Write the uint8 mask ``phase > 0`` (1 inside) instead of the float32 phase.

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
    planes = _planes(volume, source, weights, window, stack.shape[1:], fill, label_map=label_map)
    kind = "label map (phase > 0)" if label_map else "phase"
    sizes = (stack.shape[2], stack.shape[1], count)
    lines = _header_lines(kind, sizes, directions, origin, [])
    _write(path, lines, planes, count, "u1" if label_map else "<f4")
    return path


def _extent(planes, count: int) -> tuple[int, ...]:
    """``(i0, i1, j0, j1, k0, k1)`` of the non-zero voxels (Slicer's empty ``0 -1 ...``)."""
    low, high = [None, None, None], [None, None, None]
    for k in range(count):
        mask = planes(k)
        if not mask.any():
            continue
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        for axis, lo, hi in ((0, cols[0], cols[-1]), (1, rows[0], rows[-1]), (2, k, k)):
            low[axis] = lo if low[axis] is None else min(low[axis], lo)
            high[axis] = hi if high[axis] is None else max(high[axis], hi)
    if low[0] is None:
        return (0, -1, 0, -1, 0, -1)
    return tuple(int(v) for axis in range(3) for v in (low[axis], high[axis]))


def write_segmentation(
    path: str | os.PathLike,
    volume: np.ndarray,
    plane_positions: np.ndarray,
    stack: SliceStack,
    *,
    offset: tuple[int, int] = (0, 0),
    fill: float = -1.0,
    label_map: bool = True,
) -> Path:
    """Write the mask ``phase > 0`` of a (Z, Y, X) phase as a 3D Slicer segmentation.

    The arguments mean what they mean for :func:`write_volume` (``label_map`` is
    accepted for the table's sake: a segmentation is always the mask). The file is a
    ``.seg.nrrd`` of uint8 voxels in LPS mm holding one segment, ``Segment_1`` with
    label value 1 in layer 0, named after the file, with the keys Slicer's segmentation
    storage node writes (``Segment0_ID``, ``_Name``, ``_Color``, ``_NameAutoGenerated``,
    ``_ColorAutoGenerated``, ``_Extent``, ``_Tags``, ``_LabelValue``, ``_Layer``,
    ``Segmentation_MasterRepresentation``, ``_ContainedRepresentationNames``,
    ``_ConversionParameters``, ``_ReferenceImageExtentOffset``).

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
    planes = _planes(volume, source, weights, window, stack.shape[1:], fill, label_map=True)
    name = " ".join(path.name[: -len(".seg.nrrd")].split()) or "Segment_1"
    keys = {
        "Segment0_Color": _SEGMENT_COLOR,
        "Segment0_ColorAutoGenerated": "1",
        "Segment0_Extent": " ".join(str(v) for v in _extent(planes, count)),
        "Segment0_ID": "Segment_1",
        "Segment0_LabelValue": "1",
        "Segment0_Layer": "0",
        "Segment0_Name": name,
        "Segment0_NameAutoGenerated": "0",
        "Segment0_Tags": "",
        "Segmentation_ContainedRepresentationNames": f"{_LABELMAP}|",
        "Segmentation_ConversionParameters": "",
        "Segmentation_MasterRepresentation": _LABELMAP,
        "Segmentation_ReferenceImageExtentOffset": "0 0 0",
    }
    sizes = (stack.shape[2], stack.shape[1], count)
    extra = [f"{key}:={value}" for key, value in keys.items()]
    lines = _header_lines("3D Slicer segmentation", sizes, directions, origin, extra)
    _write(path, lines, planes, count, "u1")
    return path
