"""A label volume written back on its input's own grid (``fracrecon fill``).

The output is the same kind of file as the input, holding the same header: the same
shape, dtype and geometry (a NIfTI's affine, sform/qform and their codes, intent; an
NRRD's space, space directions and origin, and every other field, a 3D Slicer
segmentation's ``Segment*_`` and ``Segmentation_*`` keys), only the voxels are new. A
segmentation's ``Segment{N}_Extent`` is brought up to the voxels its label now holds.

The slices a reader gives (:class:`~fracrecon.stack.SliceStack` images ``(Z, Y, X)``)
are ``np.moveaxis(data, axis, 0).transpose(0, 2, 1)`` of the file's voxel array (both
readers); :func:`file_order` undoes it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError
from .atomic import atomic_output, full_suffix

__all__ = [
    "LABEL_KINDS",
    "check_label_input",
    "check_label_output",
    "file_order",
    "label_kind",
    "segmentation_layers",
    "write_like",
]

#: The kinds of label volume ``fill`` reads and writes, by suffix.
LABEL_KINDS = {
    ".nii": "nifti",
    ".nii.gz": "nifti",
    ".nrrd": "nrrd",
    ".nhdr": "nrrd",
    ".seg.nrrd": "seg.nrrd",
}


def label_kind(path: str | os.PathLike) -> str | None:
    """``'nifti'``, ``'nrrd'`` or ``'seg.nrrd'`` by suffix; None for another file."""
    return LABEL_KINDS.get(full_suffix(path))


def check_label_input(source: str | os.PathLike) -> None:
    """An InputError when ``source`` is a NIfTI that is not 3D (from its header alone):
    fill writes back the grid it read, one 3D label map."""
    if label_kind(source) != "nifti" or not Path(source).is_file():
        return
    import nibabel as nib

    try:
        shape = tuple(nib.load(str(source)).shape)
    except Exception:  # damaged: the reader says what is wrong
        return
    if len(shape) != 3:
        raise InputError(
            f"{str(source)!r} has shape {shape}; fill reads a 3D label map: save the volume "
            "to fill as a file of its own"
        )


def check_label_output(source: str | os.PathLike, output: str | os.PathLike) -> None:
    """An OutputError unless ``output`` is a label volume of ``source``'s kind (an
    ``.nhdr`` input is written as an attached ``.nrrd``)."""
    kind, out = label_kind(source), label_kind(output)
    if kind is None:
        raise InputError(
            f"{str(source)!r} is not a label volume fill reads; give a NIfTI (.nii, .nii.gz), "
            "NRRD (.nrrd, .nhdr) or 3D Slicer segmentation (.seg.nrrd)"
        )
    allowed = {"nifti": ".nii or .nii.gz", "nrrd": ".nrrd", "seg.nrrd": ".seg.nrrd"}[kind]
    if out != kind or full_suffix(output) == ".nhdr":
        raise OutputError(
            f"output {str(output)!r} must be the input's kind of file, {allowed}, to keep "
            f"its grid and header; name it with that suffix"
        )


def file_order(images: np.ndarray, axis: int) -> np.ndarray:
    """The file's voxel array of slices ``images`` (Z, Y, X) taken along ``axis``."""
    return np.moveaxis(np.asarray(images).transpose(0, 2, 1), 0, axis)


def segmentation_layers(source: str | os.PathLike) -> tuple[int, int | None]:
    """``(layers, list_axis)`` of a 3D Slicer segmentation, from its header alone: the
    number of layers of overlapping segments along its list axis (``(1, None)`` for one
    layer, or a file that is not an NRRD)."""
    source = Path(source)
    if label_kind(source) != "seg.nrrd":
        return 1, None
    from . import nrrd as nrrd_io

    nrrd = nrrd_io._pynrrd()
    with open(source, "rb") as fh:
        lines, _ = nrrd_io._header_text(fh, source)
    header = nrrd.read_header(lines)
    _, _, list_axis = nrrd_io._geometry(source, header)
    if list_axis is None:
        return 1, None
    return int(np.atleast_1d(header["sizes"])[list_axis]), list_axis


def write_like(
    source: str | os.PathLike,
    output: str | os.PathLike,
    images: np.ndarray | list,
    *,
    axis: int,
    memory_limit: int | None = None,
) -> None:
    """Write ``images`` (the slices of ``source`` along ``axis``; a list of them, one per
    layer, for a segmentation of several layers) to ``output``, with ``source``'s header;
    atomically."""
    source, output = Path(source), Path(output)
    check_label_output(source, output)
    if isinstance(images, list):  # layers: back along the file's list axis
        _, list_axis = segmentation_layers(source)
        data = np.stack([file_order(layer, axis) for layer in images], axis=list_axis or 0)
    else:
        data = file_order(images, axis)
    if label_kind(source) == "nifti":
        _write_nifti(source, output, data)
    else:
        _write_nrrd(source, output, data, memory_limit)


def _write_nifti(source: Path, output: Path, data: np.ndarray) -> None:
    import nibabel as nib

    img = nib.load(str(source))
    if tuple(img.shape) != data.shape:
        raise InputError(
            f"{str(source)!r} has shape {tuple(img.shape)}; fill writes 3D label volumes "
            f"of its shape {data.shape}"
        )
    header = img.header.copy()
    dtype = img.get_data_dtype()
    new = type(img)(np.asarray(data, dtype=dtype), img.affine, header)
    new.set_qform(img.get_qform(), int(img.header["qform_code"]))
    new.set_sform(img.get_sform(), int(img.header["sform_code"]))
    new.header.set_data_dtype(dtype)
    with atomic_output(output) as tmp:
        try:
            nib.save(new, str(tmp))
        except OSError as exc:
            raise OutputError(f"cannot write {str(output)!r}: {exc.strerror or exc}") from exc


_DATA_KEYS = ("data file", "datafile", "line skip", "lineskip", "byte skip", "byteskip")


def _write_nrrd(source: Path, output: Path, data: np.ndarray, memory_limit) -> None:
    from . import nrrd as nrrd_io

    nrrd = nrrd_io._pynrrd()
    header, sizes, dtype = nrrd_io._load_header(source)  # its data was read once already
    if sizes != data.shape:
        raise InputError(
            f"{str(source)!r} has sizes {tuple(int(n) for n in sizes)}; fill writes "
            f"3D label volumes of its sizes {data.shape}"
        )
    header = {k: v for k, v in header.items() if k not in _DATA_KEYS}
    if header.get("encoding") not in ("raw", "gzip", "gz", "bzip2", "bz2"):
        header["encoding"] = "gzip"  # ascii/text: written compressed
    data = np.asarray(data, dtype=dtype)
    if full_suffix(output) == ".seg.nrrd":
        _, list_axis = segmentation_layers(source)
        layers = data if list_axis is None else np.moveaxis(data, list_axis, 0)
        header = _extents_updated(header, layers)
    with atomic_output(output) as tmp:
        try:
            nrrd.write(str(tmp), data, header, index_order="F")
        except OSError as exc:
            raise OutputError(f"cannot write {str(output)!r}: {exc.strerror or exc}") from exc


def _extents_updated(header: dict, data: np.ndarray) -> dict:
    """``Segment{N}_Extent`` of every segment: the index box of its label's voxels
    (``i0 i1 j0 j1 k0 k1``, inclusive; ``0 -1 0 -1 0 -1`` when it has none), as Slicer
    writes it."""
    header = dict(header)
    n = 0
    while f"Segment{n}_LabelValue" in header or f"Segment{n}_ID" in header:
        try:
            value = int(str(header.get(f"Segment{n}_LabelValue", n + 1)).strip())
        except ValueError:
            n += 1
            continue
        layer = data
        if data.ndim == 4:  # the segment's own layer (the layers along the first axis)
            try:
                index = int(str(header.get(f"Segment{n}_Layer", 0)).strip())
            except ValueError:
                index = 0
            layer = data[min(max(index, 0), data.shape[0] - 1)]
        where = np.nonzero(layer == value)
        if where[0].size:
            box = []
            for axis in where:
                box += [int(axis.min()), int(axis.max())]
            header[f"Segment{n}_Extent"] = " ".join(map(str, box))
        else:
            header[f"Segment{n}_Extent"] = "0 -1 0 -1 0 -1"
        n += 1
    return header
