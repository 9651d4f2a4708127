"""Readers: image files, DICOM series, NIfTI volumes -> SliceStack; the NIfTI writer.

:func:`read_stack` picks the reader from what it is given::

    read_stack(["series_folder/"])          # DICOM series, ordered by header position
    read_stack(["ct.nii.gz"], axis=2)       # NIfTI volume, slices along voxel axis 2
    read_stack(["a.png", "b.png", "c.png"]) # images stacked in the order given
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

from ..errors import InputError, ParameterError
from ..stack import SliceStack
from . import dicom, images, nifti
from ._common import check_slice_spacing, check_spacing, override_spacing
from .atomic import full_suffix
from .dicom import is_dicom_file, read_series
from .images import read_image, read_images
from .nifti import read_nifti, write_volume

__all__ = [
    "SUPPORTED",
    "detect_format",
    "read_stack",
    "read_series",
    "read_nifti",
    "read_image",
    "read_images",
    "write_volume",
]

logger = logging.getLogger(__name__)

SUPPORTED = (
    "a folder holding one DICOM series; "
    f"DICOM files ({', '.join(dicom.SUFFIXES)}, or no suffix); "
    f"one NIfTI volume ({', '.join(nifti.SUFFIXES)}); "
    f"image files, one per slice ({', '.join(images.SUFFIXES)})"
)

_FAMILY_NAMES = {"dicom": "DICOM", "nifti": "NIfTI", "image": "image"}


def detect_format(path: str | os.PathLike) -> str | None:
    """Family of a file: ``'dicom'``, ``'nifti'``, ``'image'``, or ``None`` if unknown.

    The suffix decides; without a known suffix the magic bytes do (DICM at offset 128,
    PNG/TIFF/JPEG/BMP signatures); a file with no suffix at all is tried as DICOM.
    """
    suffix = full_suffix(path)
    if suffix in nifti.SUFFIXES:
        return "nifti"
    if suffix in dicom.SUFFIXES:
        return "dicom"
    if suffix in images.SUFFIXES:
        return "image"
    if is_dicom_file(path):
        return "dicom"
    if images.image_format(path) is not None:
        return "image"
    if not Path(path).suffix:
        return "dicom"
    return None


def read_stack(
    inputs: Sequence[str | os.PathLike],
    *,
    axis: int = 2,
    spacing: Sequence[float] | None = None,
    default_slice_spacing: float = 1.0,
    volume_index: int | None = None,
) -> SliceStack:
    """Read slices from a DICOM folder, DICOM files, a NIfTI volume or image files.

    Parameters
    ----------
    inputs : sequence of path-like
        One folder (a DICOM series), one ``.nii``/``.nii.gz`` file, one or more DICOM
        files (ordered by header position), or one or more image files (stacked in
        the order given). All files must be of one family.
    axis : {0, 1, 2}
        NIfTI only: the voxel axis to slice along.
    spacing : (dx, dy, dz) tuple of float, optional
        Column, row and slice spacing in mm. For images it sets the geometry; for
        DICOM and NIfTI it overrides the header (positions become ``k * dz``), with
        a logged warning.
    default_slice_spacing : float
        Slice spacing in mm for image files when ``spacing`` is not given.
    volume_index : int, optional
        NIfTI only: the volume of a 4D file.

    Returns
    -------
    SliceStack

    Raises
    ------
    InputError
        A path does not exist, the format is not supported, the files mix families,
        or the chosen reader fails.
    ParameterError
        ``spacing``, ``default_slice_spacing`` or ``axis`` is invalid.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    user_spacing = check_spacing(spacing)
    check_slice_spacing(default_slice_spacing)
    if axis not in (0, 1, 2):
        raise ParameterError(
            f"axis must be 0, 1 or 2 (the voxel axis to slice along), got {axis!r}"
        )
    paths = [Path(p) for p in inputs]
    if not paths:
        raise InputError(f"no input given; supported: {SUPPORTED}")
    for p in paths:
        try:
            p.stat()
        except FileNotFoundError:
            raise InputError(f"input {str(p)!r} does not exist") from None
        except OSError as exc:  # a name too long, a loop of links, no permission, ...
            raise InputError(f"cannot open input {str(p)!r}: {exc.strerror}") from exc

    folders = [p for p in paths if p.is_dir()]
    if folders:
        if len(paths) > 1:
            raise InputError(
                f"{str(folders[0])!r} is a folder; give one DICOM folder on its own, or a "
                "list of files"
            )
        return _maybe_override(read_series(folders[0]), user_spacing, folders[0].name)

    families = []
    for p in paths:
        family = detect_format(p)
        if family is None:
            raise InputError(f"{str(p)!r}: unsupported format; supported are {SUPPORTED}")
        families.append(family)
    if len(set(families)) > 1:
        seen = {}
        for p, f in zip(paths, families, strict=True):
            seen.setdefault(f, p)
        examples = ", ".join(f"{_FAMILY_NAMES[f]} ({p.name!r})" for f, p in seen.items())
        raise InputError(f"inputs mix formats: {examples}; give files of one format only")

    family = families[0]
    if family == "nifti":
        if len(paths) > 1:
            raise InputError(
                f"give one NIfTI volume at a time, got {len(paths)} ({paths[0].name!r}, ...)"
            )
        stack = read_nifti(paths[0], axis=axis, volume_index=volume_index)
        return _maybe_override(stack, user_spacing, paths[0].name)
    if family == "dicom":
        return _maybe_override(read_series(paths), user_spacing, paths[0].name)
    return read_images(paths, spacing=user_spacing, default_slice_spacing=default_slice_spacing)


def _maybe_override(
    stack: SliceStack, spacing: tuple[float, float, float] | None, source: str
) -> SliceStack:
    return stack if spacing is None else override_spacing(stack, spacing, source=source)
