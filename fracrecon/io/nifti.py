"""NIfTI volumes -> SliceStack (RAS world), and the reconstructed volume -> NIfTI.

Geometry
--------
With the image affine ``A`` (voxel index -> RAS mm) and slices taken along voxel axis
``a``, the two other voxel axes, in increasing order, are the slice columns ``x``
(axis ``ax_x``) and rows ``y`` (axis ``ax_y``)::

    dx = |A[:3, ax_x]|            axes[:, 0] = A[:3, ax_x] / dx
    dy = |A[:3, ax_y]|            axes[:, 1] = A[:3, ax_y] / dy
    dz = |A[:3, a]|               axes[:, 2] = A[:3, a] / dz
    positions = k * dz            origin = A[:3, 3]

so ``SliceStack.to_world`` reproduces ``A`` exactly, shear included.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections.abc import Iterator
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

__all__ = ["SUFFIXES", "label_dtype", "read", "read_nifti", "write_volume"]

logger = logging.getLogger(__name__)

SUFFIXES = (".nii", ".nii.gz")

#: NIfTI xform code written by :func:`write_volume` for a stack whose reader declared
#: none (DICOM, images): 1 = scanner-based anatomical coordinates (DICOM patient space
#: turned into RAS). A stack read from NIfTI keeps its own codes (``header_info``).
XFORM_CODE = 1
#: NIFTI_INTENT_LABEL: each voxel is an index into a set of labels
LABEL_INTENT = 1002

_LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
_UNIFORM_REL = 1e-6


#: deflate cannot compress by more than about 1032:1, so a .nii.gz file of n bytes
#: cannot hold more than this many times n bytes of header and data
_MAX_DEFLATE_RATIO = 1100


class _ForwardNibabel(logging.Handler):
    """nibabel's header fix-up reports as INFO records of this module, naming the file."""

    def __init__(self, name: str) -> None:
        super().__init__()
        self.name_of_file = name

    def emit(self, record: logging.LogRecord) -> None:
        logger.info("%s: %s", self.name_of_file, record.getMessage())


@contextlib.contextmanager
def _nibabel_reports_logged(path: Path) -> Iterator[None]:
    """Route nibabel's ``nibabel.global`` messages (printed to stderr by default) and its
    warnings to this module's logger for the duration of one read."""
    from nibabel.imageglobals import logger as nib_logger

    handlers, propagate = nib_logger.handlers[:], nib_logger.propagate
    forward = _ForwardNibabel(path.name)
    for handler in handlers:
        nib_logger.removeHandler(handler)
    nib_logger.addHandler(forward)
    nib_logger.propagate = False
    try:
        with warnings_logged(path, logger):
            yield
    finally:
        nib_logger.removeHandler(forward)
        for handler in handlers:
            nib_logger.addHandler(handler)
        nib_logger.propagate = propagate


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _check_size(path: Path, img, shape: tuple[int, ...]) -> None:
    """The data the header declares must fit in the file (before any is read)."""
    header = img.header
    offset = int(getattr(img.dataobj, "offset", header.get_data_offset()))
    needed = math.prod(shape) * np.dtype(header.get_data_dtype()).itemsize
    size = path.stat().st_size
    compressed = full_suffix(path).endswith(".gz")
    if not compressed and offset + needed > size:
        raise InputError(
            f"NIfTI file {str(path)!r} is truncated: its header declares {shape} voxels of "
            f"{header.get_data_dtype()} ({needed} bytes from offset {offset}), but the file "
            f"holds {size} bytes"
        )
    if compressed and offset + needed > _MAX_DEFLATE_RATIO * size:
        raise InputError(
            f"NIfTI file {str(path)!r} is truncated or damaged: its header declares {shape} "
            "voxels of "
            f"{header.get_data_dtype()} ({needed} bytes), more than a {size}-byte gzip file "
            "can hold"
        )


def _load(
    path: Path, volume_index: int | None, memory_limit: int | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, int | str]]:
    """Data (3D at most), affine and :func:`_header_info` of a NIfTI file; every failure is
    an InputError (a ResourceError when the header declares more data than
    ``memory_limit``)."""
    import nibabel as nib

    try:
        with _nibabel_reports_logged(path):
            return _load_checked(nib, path, volume_index, memory_limit)
    except (InputError, ResourceError):
        raise
    except Exception as exc:  # nibabel, gzip, zlib, mmap and numpy all raise their own types
        reason = _gzip_damage(path) or _reason(exc)
        if reason.startswith("Cannot work out file type"):  # nibabel's sniff found no header
            reason = "it has no valid NIfTI header (damaged, or not a NIfTI file)"
        raise InputError(f"cannot read {str(path)!r} as NIfTI: {reason}") from exc


def _gzip_damage(path: Path) -> str | None:
    """What is wrong with the gzip stream of a ``.gz`` file, None when it reads to its end.

    Called after a failed read only, to replace nibabel's "Cannot work out file type".
    """
    import gzip
    import zlib

    if not full_suffix(path).endswith(".gz"):
        return None
    try:
        with gzip.open(path, "rb") as fh:
            while fh.read(1 << 20):
                pass
    except gzip.BadGzipFile:
        return "it is not a gzip file, although its name ends in .gz"
    except (EOFError, zlib.error) as exc:
        return f"its gzip stream is truncated or damaged ({_reason(exc)})"
    except OSError as exc:
        return f"its gzip stream cannot be read ({_reason(exc)})"
    return None


def _header_info(nib, img) -> dict[str, int | str]:
    """The xform codes of the space ``img.affine`` is in, and the header's intent.

    ``img.affine`` is the sform when its code is set, else the qform when its code is
    set, else nibabel's fallback from the voxel sizes, which declares no space (then
    code 1, scanner, as :func:`write_volume` wrote before it kept codes). A written
    volume holds that one matrix as both sform and qform, so ``'sform_code'`` is its
    code, and ``'qform_code'`` is the input's qform code only where the input's qform
    holds the same matrix. (nibabel's load resets codes it does not know to 0.)
    """
    header = img.header
    fields = set(header.keys())
    sform, qform = (int(header[f]) if f in fields else 0 for f in ("sform_code", "qform_code"))
    code = sform or qform or 1
    if qform and sform:
        try:  # a damaged quaternion must not fail a read that uses the sform
            same = np.allclose(header.get_qform(), img.affine, rtol=1e-5, atol=1e-4)
        except Exception:
            same = False
        qform = qform if same else code
    info: dict[str, int | str] = {"sform_code": code, "qform_code": qform or code}
    intent = int(header["intent_code"]) if "intent_code" in fields else 0
    if intent and intent in nib.nifti1.intent_codes.value_set("code"):
        name = bytes(header["intent_name"][()]).split(b"\0")[0]
        info.update(intent_code=intent, intent_name=name.decode("ascii", "replace"))
    return info


def _load_checked(
    nib, path: Path, volume_index: int | None, memory_limit: int | None
) -> tuple[np.ndarray, np.ndarray, dict[str, int | str]]:
    """:func:`_load` without the translation of foreign exceptions."""
    img = nib.load(path)
    shape = tuple(int(n) for n in img.shape)
    if not shape or min(shape) < 1:
        raise InputError(
            f"{str(path)!r} has shape {shape}: a dimension holds no voxels (damaged header?)"
        )
    _check_size(path, img, shape)
    # drop trailing singleton dimensions beyond the third (e.g. (X, Y, Z, 1))
    while len(shape) > 3 and shape[-1] == 1:
        shape = shape[:-1]
    if len(shape) > 4:
        raise InputError(
            f"{str(path)!r} has {len(shape)} dimensions {shape}; "
            "only 2D, 3D and 4D NIfTI files are supported"
        )
    volumes = shape[3] if len(shape) == 4 else 1
    if len(shape) == 4 and volume_index is None:
        raise InputError(
            f"{str(path)!r} is 4D with {volumes} volumes (shape {shape}); choose one with "
            f"--volume-index (volume_index in the library), 0..{volumes - 1}"
        )
    if volume_index is not None and not 0 <= volume_index < volumes:
        raise InputError(
            f"--volume-index {volume_index} is out of range for {str(path)!r}, which holds "
            f"{volumes} volume(s); use 0..{volumes - 1}"
        )
    proxy = img.dataobj
    slope = float(getattr(proxy, "slope", 1.0))
    inter = float(getattr(proxy, "inter", 0.0))
    scaled = not (slope == 1.0 and inter == 0.0)
    dtype = np.dtype(np.float32) if scaled else np.dtype(img.header.get_data_dtype())
    check_decoded_size(
        str(path),
        math.prod(shape[:3]) * dtype.itemsize,
        f"{'x'.join(map(str, shape[:3]))} voxels of {dtype}",
        memory_limit,
    )
    # scaled data in float32, like DICOM after its modality LUT (half of float64's memory)
    if len(shape) == 4:
        data = np.asanyarray(proxy[(slice(None),) * 3 + (volume_index,)])
        data = data.astype(np.float32) if scaled else data
    else:
        data = img.get_fdata(dtype=np.float32) if scaled else np.asanyarray(proxy)
    data = np.asarray(data).reshape(shape[:3])
    affine = np.asarray(img.affine, dtype=np.float64)
    return data, affine, _header_info(nib, img)


def read_nifti(
    path: str | os.PathLike,
    *,
    axis: int = 2,
    volume_index: int | None = None,
    memory_limit: int | None = None,
) -> SliceStack:
    """Read a NIfTI volume as slices along one voxel axis.

    Parameters
    ----------
    path : path-like
        A ``.nii`` or ``.nii.gz`` file (2D, 3D, or 4D with ``volume_index``).
    axis : {0, 1, 2}
        Voxel axis the slices are taken along. The other two voxel axes, in
        increasing order, become the columns (x) and rows (y) of each slice; for
        ``axis=2``, ``images[k] = data[:, :, k].T``. A 2D file is one slice (axis 2).
    volume_index : int, optional
        Which volume of a 4D file to read; required for 4D files.
    memory_limit : int, optional
        Bytes the voxels may take, checked from the header before any is decompressed;
        default the memory available now.

    Returns
    -------
    SliceStack
        ``images`` (Z, Y, X) in the file's dtype (integer label maps stay integer;
        float32 when the header sets a scaling), geometry from the affine in RAS mm
        (see the module docstring), ``frame='RAS'``, ``sources`` ``"name[k]"``,
        ``header_info`` the xform codes of the affine's space and the intent (see
        :attr:`SliceStack.header_info`), which :func:`write_volume` keeps.

    Raises
    ------
    InputError
        The file is missing, corrupt or truncated; it is 4D without ``volume_index``;
        its affine is degenerate or implausible.
    ResourceError
        The header declares more voxel data than ``memory_limit``.
    ParameterError
        ``axis`` is not 0, 1 or 2.
    """
    if axis not in (0, 1, 2):
        raise ParameterError(
            f"axis must be 0, 1 or 2 (the voxel axis to slice along), got {axis!r}"
        )
    path = Path(path)
    if not path.is_file():
        raise InputError(f"NIfTI file {str(path)!r} does not exist")
    data, affine, header_info = _load(path, volume_index, memory_limit)
    if data.ndim < 2:
        raise InputError(f"{str(path)!r} has shape {data.shape}; a slice needs two dimensions")
    if data.ndim == 2:
        if axis != 2:
            logger.info("%s is 2D: read as one slice, axis=%d ignored", path.name, axis)
        data = data[:, :, np.newaxis]
        axis = 2
    if not np.issubdtype(data.dtype, np.number) or np.iscomplexobj(data):
        raise InputError(f"{str(path)!r} holds {data.dtype} voxels, not real numbers")
    ax_x, ax_y = (a for a in range(3) if a != axis)
    columns = affine[:3, [ax_x, ax_y, axis]]
    lengths = np.linalg.norm(columns, axis=0)
    shown = np.array2string(affine[:3], precision=4, separator=", ").replace("\n", "")
    if not np.all(np.isfinite(affine)) or np.any(lengths < 1e-12):
        raise InputError(f"{str(path)!r} has a degenerate affine {shown}; fix its sform/qform")
    # the voxel sizes (the one along the slices as a slice gap), origin and directions
    problem = geometry_problem(
        (lengths[1], lengths[0]), (0.0, lengths[2]), affine[:3, 3], columns / lengths
    )
    if problem:
        raise InputError(
            f"{str(path)!r} has an implausible affine {shown}: {problem}; fix its sform/qform"
        )
    images = np.ascontiguousarray(np.moveaxis(data, axis, 0).transpose(0, 2, 1))
    n = images.shape[0]
    return SliceStack(
        images=images,
        positions=np.arange(n, dtype=np.float64) * lengths[2],
        spacing=(float(lengths[1]), float(lengths[0])),
        origin=affine[:3, 3],
        axes=columns / lengths,
        frame="RAS",
        sources=tuple(f"{path.name}[{k}]" for k in range(n)),
        header_info=header_info,
    )


def read(paths: list[Path], options: ReadOptions) -> SliceStack:
    """The registry's entry point: :func:`read_nifti` of the one path, then the user spacing.

    Parameters
    ----------
    paths : list of Path
        One ``.nii``/``.nii.gz`` file.
    options : ReadOptions
        ``axis`` and ``volume_index`` go to :func:`read_nifti`; a given ``spacing``
        replaces the affine's spacing and positions, with a logged warning.

    Returns
    -------
    SliceStack
    """
    path = one_file(paths, "one NIfTI volume")
    stack = read_nifti(
        path,
        axis=options.axis,
        volume_index=options.volume_index,
        memory_limit=options.memory_limit,
    )
    return spacing_overridden(stack, options, path.name)


def _uniform_grid(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An even grid from the first to the last plane, and how to interpolate onto it.

    The grid step is the smallest plane spacing, shrunk just enough that the grid ends
    exactly on the last plane. Returns the grid, the lower plane of each grid point and
    its linear weight on the upper plane.
    """
    span = positions[-1] - positions[0]
    step = float(np.diff(positions).min())
    count = int(np.ceil(span / step - 1e-9)) + 1
    grid = np.linspace(positions[0], positions[-1], count)
    lower = np.clip(np.searchsorted(positions, grid, side="right") - 1, 0, len(positions) - 2)
    t = (grid - positions[lower]) / (positions[lower + 1] - positions[lower])
    return grid, lower, t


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
    """Write a (Z, Y, X) volume as a NIfTI file in the world frame of ``stack``.

    Parameters
    ----------
    path : path-like
        Target ``.nii`` or ``.nii.gz``; written atomically (temporary file, rename).
    volume : (Z, wy, wx) ndarray
        Values on planes of the in-plane grid of ``stack`` (the whole slice), or of a
        window of it whose first row and column are ``offset``; stored as float32.
    plane_positions : (Z,) array of float
        Stacking position (mm, as ``stack.positions``) of each plane, strictly
        increasing. Uneven planes are resampled linearly onto an even grid from the
        first to the last position with (about) the smallest plane spacing.
    stack : SliceStack
        Supplies spacing, origin, axes and frame; the file covers its whole slices.
    offset : (row, column) tuple of int
        Slice pixel of ``volume[:, 0, 0]`` when ``volume`` covers a window.
    fill : float
        Value of the voxels outside the window.
    label_map : bool
        Write a label map with intent NIFTI_INTENT_LABEL (and the input's intent name,
        if it had one) instead of the float32 values: ``label_value`` where
        ``volume > 0``, 0 elsewhere.
    label_value : int or None
        The label map's value inside (the label's own value; 1 for a mask). None: the
        ``volume`` holds the label values already (a multi-label map), and a resampled
        plane takes the nearest plane's labels. The data type is the smallest that holds
        the values (:func:`label_dtype`: uint8 below 256, then uint16, int32).
    segments : optional
        Accepted for the table's sake (a ``.seg.nrrd``'s segment identities); unused.

    Returns
    -------
    Path
        The written file. Its data is indexed ``data[x, y, k]`` and its affine maps
        voxel ``(x, y, k)`` to RAS mm: columns ``axes[:, 0] dx``, ``axes[:, 1] dy``,
        ``axes[:, 2] dz``, translation ``origin + axes[:, 2] plane_positions[0]``
        (an LPS stack is turned into RAS by ``diag(-1, -1, 1, 1)``). sform and qform
        carry the codes of ``stack.header_info`` (those of a NIfTI input, e.g. 4 for
        MNI space), else :data:`XFORM_CODE` (1, scanner); units mm. A sheared affine
        cannot be a qform, so then only the sform is set (qform code 0). The affine is
        stored in float32, as NIfTI-1 requires (about 1e-5 mm at 100 mm from the
        origin). The phase is not a label map, so an input's intent (e.g.
        NIFTI_INTENT_LABEL) is not written: the intent is none.

    Notes
    -----
    The file is written one plane at a time (a NIfTI file's data, ``x`` fastest, is the
    planes of a (Z, Y, X) C-order array one after the other), so writing costs one
    slice-sized plane of memory, not a full-size copy of the volume.

    Raises
    ------
    ParameterError
        The volume and positions do not fit each other or the stack.
    OutputError
        The suffix is not .nii/.nii.gz or the file cannot be written.
    """
    path = Path(path)
    suffix = full_suffix(path)
    if suffix not in SUFFIXES:
        raise OutputError(f"cannot write {str(path)!r}: a volume is written as .nii or .nii.gz")
    volume = np.asarray(volume)
    rows, cols = stack.shape[1:]
    y0, x0 = _check_window(volume, stack, offset)
    positions, source, weights, dz = _even_planes(plane_positions, volume.shape[0], stack)
    affine = _world_affine(stack, positions[0], dz)
    codes = _written_codes(stack, label_map=label_map)
    if label_map:
        codes.setdefault("intent_code", LABEL_INTENT)
    dtype = label_dtype(_label_range(volume, label_value)) if label_map else np.float32
    header = _header(affine, (cols, rows, positions.size), path, codes, dtype=dtype)
    plane = plane_function(
        volume, source, weights, (y0, x0), (rows, cols), fill,
        label_map=label_map, label_value=label_value, dtype=dtype,
    )  # fmt: skip
    _write_planes(path, header, (plane(k) for k in range(positions.size)))
    return path


def label_dtype(values) -> np.dtype:
    """The smallest of uint8, uint16 and int32 that holds every label value of ``values``.

    Raises
    ------
    OutputError
        A value does not fit an int32 (no label map format here holds it).
    """
    values = [int(v) for v in values] or [0]
    low, high = min(values), max(values)
    for dtype in (np.uint8, np.uint16, np.int32):
        info = np.iinfo(dtype)
        if info.min <= low and high <= info.max:
            return np.dtype(dtype)
    raise OutputError(
        f"label values {low}..{high} do not fit a 32-bit integer label map; relabel the "
        "input with smaller values"
    )


def _label_range(volume: np.ndarray, label_value: int | None) -> tuple[int, int]:
    """The lowest and highest value a label map of ``volume`` holds (0, the background,
    included)."""
    if label_value is not None:
        return 0, int(label_value)
    if volume.size == 0:
        return 0, 0
    return min(0, int(volume.min())), max(0, int(volume.max()))


def plane_function(
    volume, source, weights, window, shape, fill, *, label_map, label_value=1, dtype=None
):
    """A function ``k -> plane k`` of the whole slice, as a writer writes it.

    ``volume`` covers the slice rows and columns from ``window`` = ``(y0, x0)`` on; the
    rest of the ``shape`` = ``(rows, cols)`` plane is ``fill``. Plane ``k`` is
    ``volume[source[k]]`` blended linearly with the next by ``weights[k]``
    (:func:`_even_planes`): the float32 values; for a ``label_map``, ``label_value``
    where they are > 0; for ``label_value=None`` (a volume of labels), the labels of
    the nearer plane, 0 outside the window.
    """
    rows, cols = shape
    y0, x0 = window
    dtype = np.dtype(dtype or (np.uint8 if label_map else np.float32))

    def labels(k: int) -> np.ndarray:
        full = np.zeros((rows, cols), dtype=dtype)
        i = int(source[k]) + (1 if float(weights[k]) > 0.5 else 0)
        full[y0 : y0 + volume.shape[1], x0 : x0 + volume.shape[2]] = volume[i]
        return full

    def plane(k: int) -> np.ndarray:
        full = np.full((rows, cols), fill, dtype=np.float32)
        part = full[y0 : y0 + volume.shape[1], x0 : x0 + volume.shape[2]]
        i, t = int(source[k]), float(weights[k])
        part[...] = volume[i] if t == 0.0 else (1.0 - t) * volume[i] + t * volume[i + 1]
        if not label_map:
            return full
        inside = full > 0
        return inside.astype(dtype) * dtype.type(label_value)

    return labels if label_map and label_value is None else plane


def _check_window(volume: np.ndarray, stack: SliceStack, offset: tuple[int, int]) -> tuple:
    """``(y0, x0)`` of a volume that fits in the stack's slices at ``offset``."""
    rows, cols = stack.shape[1:]
    y0, x0 = (int(v) for v in offset)
    if (
        volume.ndim != 3
        or min(y0, x0) < 0
        or y0 + volume.shape[1] > rows
        or x0 + volume.shape[2] > cols
    ):
        raise ParameterError(
            f"a volume of shape {volume.shape} at offset {(y0, x0)} does not fit in the "
            f"stack's {rows}x{cols} slices; give (Z, {rows}, {cols}) planes, or a window of "
            "them with its offset"
        )
    return y0, x0


def _even_planes(plane_positions, planes: int, stack: SliceStack) -> tuple:
    """The planes to write: ``(positions, source plane, weight on the next, dz)``.

    Evenly spaced planes are written as they are; uneven ones are blended linearly
    onto an even grid (:func:`_uniform_grid`).
    """
    positions = np.asarray(plane_positions, dtype=np.float64).reshape(-1)
    if positions.shape[0] != planes:
        raise ParameterError(f"{planes} planes but {positions.shape[0]} plane positions")
    if not np.all(np.isfinite(positions)) or not np.all(np.diff(positions) > 0):
        raise ParameterError("plane positions must be finite and strictly increasing")
    source = np.arange(positions.size)
    weights = np.zeros(positions.size)
    if positions.size == 1:
        return (
            positions,
            source,
            weights,
            float(stack.slice_spacings.min()) if len(stack) > 1 else 1.0,
        )
    gaps = np.diff(positions)
    if (gaps.max() - gaps.min()) > _UNIFORM_REL * gaps.mean():
        grid, source, weights = _uniform_grid(positions)
        logger.info(
            "planes unevenly spaced (%.4g..%.4g mm): resampled to %d planes %.4g mm apart",
            gaps.min(),
            gaps.max(),
            grid.size,
            grid[1] - grid[0],
        )
        positions = grid
    dz = float(positions[-1] - positions[0]) / (positions.size - 1)
    return positions, source, weights, dz


def _world_affine(stack: SliceStack, first_position: float, dz: float) -> np.ndarray:
    """Voxel ``(x, y, k)`` -> RAS mm for planes ``dz`` apart from ``first_position``."""
    dy, dx = stack.spacing
    affine = np.eye(4)
    affine[:3, 0] = stack.axes[:, 0] * dx
    affine[:3, 1] = stack.axes[:, 1] * dy
    affine[:3, 2] = stack.axes[:, 2] * dz
    affine[:3, 3] = stack.origin + stack.axes[:, 2] * first_position
    if stack.frame == "LPS":
        affine = _LPS_TO_RAS @ affine
    return affine


def _written_codes(stack: SliceStack, *, label_map: bool = False) -> dict[str, int | str]:
    """The xform codes (and, for a label map, the intent) to write for ``stack``.

    The codes of ``stack.header_info`` (a NIfTI input's space), else
    :data:`XFORM_CODE` for both. The input's intent is kept only on a label map written
    from a labelled input (NIFTI_INTENT_LABEL); a float phase carries none.
    """
    info = stack.header_info
    codes: dict[str, int | str] = {
        "sform_code": int(info.get("sform_code", XFORM_CODE)),
        "qform_code": int(info.get("qform_code", XFORM_CODE)),
    }
    if label_map and info.get("intent_code") == LABEL_INTENT:
        codes.update(intent_code=LABEL_INTENT, intent_name=str(info.get("intent_name", "")))
    return codes


def _header(
    affine: np.ndarray, shape: tuple[int, int, int], path: Path, codes: dict, dtype=np.float32
):
    """The header nibabel would write for the whole ``shape`` array of ``dtype`` (float32,
    or uint8 for a label map), with the xform codes (and intent) of :func:`_written_codes`."""
    import nibabel as nib

    img = nib.Nifti1Image(np.zeros((1, 1, 1), dtype=dtype), affine)
    header = img.header
    header.set_data_shape(shape)
    img.set_sform(affine, code=int(codes["sform_code"]))
    if "intent_code" in codes:
        header.set_intent(int(codes["intent_code"]), name=str(codes.get("intent_name", "")))
    directions = affine[:3, :3] / np.linalg.norm(affine[:3, :3], axis=0)
    if np.allclose(directions.T @ directions, np.eye(3), atol=1e-6):
        img.set_qform(affine, code=int(codes["qform_code"]))
    else:
        logger.info("%s: sheared affine, written as sform only (qform code 0)", path.name)
        img.set_qform(affine, code=0)
    header.set_xyzt_units(xyz="mm")
    header["vox_offset"] = 352  # 348-byte header and the 4-byte extension flag
    return header


def _write_planes(path: Path, header, planes) -> None:
    """The header, no extensions, then each plane in the header's dtype: atomically, gzip
    by suffix."""
    import gzip

    try:
        with atomic_output(path) as tmp, open(tmp, "wb") as raw:
            # no file name and no time in the gzip header: the same volume, the same bytes
            fh = (
                gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=1, mtime=0)
                if full_suffix(path) == ".nii.gz"
                else contextlib.nullcontext(raw)
            )
            with fh as fh:
                fh.write(header.binaryblock)
                fh.write(bytes(4))  # no extensions
                dtype = header.get_data_dtype()  # the byte order the header declares
                for plane in planes:
                    fh.write(plane.astype(dtype, copy=False).tobytes())
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"cannot write {str(path)!r}: {exc}") from exc
