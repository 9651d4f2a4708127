"""DICOM series (single-frame files) -> SliceStack in LPS patient coordinates.

Geometry
--------
ImageOrientationPatient holds the row direction cosine ``r`` (the direction in which
the column index grows, our ``axes[:, 0]``) and the column direction cosine ``c``
(row index grows, ``axes[:, 1]``); the slice normal is ``n = r x c`` (``axes[:, 2]``).
A slice's stacking position is ``p = ImagePositionPatient . n`` and the slices are
sorted by ``p``, never by file name. PixelSpacing is ``[dy, dx]`` (row spacing,
column spacing). The origin is ``IPP_0 - p_0 n`` for the first sorted slice, so that
``origin + n p_k`` is ImagePositionPatient of every slice ``k``. Gaps within 1e-4 of
their median (the rounding of ImagePositionPatient as scanners write it) are taken as
even: the positions are spread evenly from the first to the last.

Series
------
A folder is read with its own files; when it holds no DICOM image itself (a study
folder), the files of its sub-folders, one level down. Files of several
SeriesInstanceUIDs are refused with a list of the series (UID, SeriesNumber,
SeriesDescription, slice count), unless ``series`` names one of them.

Without ImagePositionPatient/ImageOrientationPatient the position falls back to
SliceLocation, then to InstanceNumber times SpacingBetweenSlices (or SliceThickness,
or 1 mm); the axes are then the identity unless every slice has an orientation.

Pixel values go through the modality LUT (RescaleSlope/RescaleIntercept or a Modality
LUT Sequence), so CT slices are in Hounsfield units, stored as float32 (exact for the
integer HU of CT; 4 bytes a pixel instead of 8). The pixels are decoded one file at a
time into the stack and each file's pixel data is let go once converted, so reading
a series holds the float32 stack and one slice in flight, not every file's pixel
data as well.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..stack import SliceStack, geometry_problem
from ._common import ReadOptions, check_decoded_size, spacing_overridden, warnings_logged
from .atomic import full_suffix

__all__ = ["SUFFIXES", "folder_files", "is_dicom_file", "read", "read_series"]

logger = logging.getLogger(__name__)

SUFFIXES = (".dcm", ".dicom")

_PIXEL_KEYWORDS = ("PixelData", "FloatPixelData", "DoubleFloatPixelData")
_POSITION_TOL = 1e-3  # mm; slices closer than this are at the same position
_ORIENTATION_TOL = 1e-4
_UNEVEN_REL = 0.01  # relative deviation from the median gap that is reported
_EVEN_REL = 1e-4  # gaps this close to their median (relative) are rounding: the slices are even

#: the header elements the reader looks at; they are converted right after reading, so a
#: corrupt value is reported with its file instead of surfacing later as a crash
_HEADER_KEYWORDS = (
    "SeriesInstanceUID",
    "NumberOfFrames",
    "SamplesPerPixel",
    "PhotometricInterpretation",
    "Rows",
    "Columns",
    "BitsAllocated",
    "BitsStored",
    "HighBit",
    "PixelRepresentation",
    "PlanarConfiguration",
    "PixelSpacing",
    "ImagerPixelSpacing",
    "ImageOrientationPatient",
    "ImagePositionPatient",
    "SliceLocation",
    "InstanceNumber",
    "SpacingBetweenSlices",
    "SliceThickness",
    "RescaleSlope",
    "RescaleIntercept",
    "RescaleType",
    "ModalityLUTSequence",
)


def is_dicom_file(path: str | os.PathLike) -> bool:
    """True when ``path`` has the DICM marker at byte offset 128 (DICOM Part 10)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(128)
            return fh.read(4) == b"DICM"
    except OSError:
        return False


@dataclass
class _Slice:
    path: Path
    ds: object  # pydicom Dataset


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _read_header(path: Path, *, strict: bool) -> _Slice | None:
    """Read a file's header (pixel data deferred); ``None`` when skipped in a folder."""
    import pydicom

    try:
        with warnings_logged(path, logger):
            ds = pydicom.dcmread(path, defer_size="1 KB", force=True)
    except Exception as exc:  # pydicom raises many types on garbage input
        if strict:
            raise InputError(f"cannot read {str(path)!r} as DICOM: {_reason(exc)}") from exc
        logger.info("skipping %s: not a DICOM file (%s)", path.name, _reason(exc))
        return None
    if not any(keyword in ds for keyword in _PIXEL_KEYWORDS):
        marker = "" if is_dicom_file(path) else " and no DICM marker"
        if strict:
            raise InputError(f"{str(path)!r} is not a DICOM image: it has no pixel data{marker}")
        logger.info("skipping %s: no pixel data%s", path.name, marker)
        return None
    for keyword in _HEADER_KEYWORDS:
        try:
            with warnings_logged(path, logger):
                ds.get(keyword)  # converts the raw value, once
        except Exception as exc:  # pydicom's value conversion raises many types
            raise InputError(
                f"{str(path)!r} is a damaged DICOM file: its {keyword} cannot be read "
                f"({_reason(exc)})"
            ) from exc
    return _Slice(path, ds)


def _folder_candidates(folder: Path) -> tuple[list[Path], list[Path]]:
    """The folder's own files that may be DICOM (.dcm/.dicom, no suffix, or DICM marker)
    and its sub-folders (not hidden)."""
    try:
        entries = sorted(folder.iterdir())
    except OSError as exc:
        raise InputError(f"cannot list the folder {str(folder)!r}: {exc.strerror}") from exc
    candidates, subfolders = [], []
    for path in entries:
        if path.name.startswith("."):
            logger.info("skipping hidden file %s", path.name)
        elif path.is_dir():
            subfolders.append(path)
        elif not path.is_file():
            logger.info("skipping %s: not a file", path.name)
        elif _may_be_dicom(path):
            candidates.append(path)
        else:
            logger.info("skipping %s: not a DICOM file", path.name)
    return candidates, subfolders


def _may_be_dicom(path: Path) -> bool:
    """A file of a folder is tried as DICOM: .dcm/.dicom, no suffix, or the DICM marker."""
    return full_suffix(path) in SUFFIXES or not path.suffix or is_dicom_file(path)


def folder_files(folder: str | os.PathLike) -> list[Path]:
    """Every file that reading the folder ``folder`` may read, for the output checks.

    The files directly in it, and those of its sub-folders (not hidden) that may be
    DICOM, as a study folder's series are read (:func:`read_series`); nothing is read
    or logged. An unreadable folder gives what could be listed (the reader says why).
    """
    folder = Path(folder)
    files = []
    try:
        entries = sorted(folder.iterdir())
    except OSError:
        return files
    for path in entries:
        if path.is_file():
            files.append(path)
        elif path.is_dir() and not path.name.startswith("."):
            try:
                files.extend(
                    p
                    for p in sorted(path.iterdir())
                    if not p.name.startswith(".") and p.is_file() and _may_be_dicom(p)
                )
            except OSError:
                continue
    return files


def _headers(paths: list[Path]) -> list[_Slice]:
    """The headers of the files of ``paths`` that are DICOM images (others skipped)."""
    return [s for p in paths if (s := _read_header(p, strict=False))]


def _folder_slices(folder: Path) -> list[_Slice]:
    """The DICOM images of ``folder``, else of its sub-folders (one level, a study folder)."""
    candidates, subfolders = _folder_candidates(folder)
    slices = _headers(candidates)
    if slices:
        for sub in subfolders:
            logger.info("skipping the sub-folder %s: the folder holds DICOM slices", sub.name)
        return slices
    for sub in subfolders:
        try:
            files, _ = _folder_candidates(sub)
        except InputError as exc:
            logger.info("skipping the sub-folder %s: %s", sub.name, exc)
            continue
        slices += _headers(files)
    if not slices:
        searched = (
            f", nor do its sub-folders {', '.join(repr(p.name) for p in subfolders)}"
            if subfolders
            else ""
        )
        raise InputError(
            f"folder {str(folder)!r} holds no readable DICOM slice{searched}; give a folder of "
            "DICOM files, or pass image files (PNG, TIFF, ...) one by one in order"
        )
    return slices


@dataclass
class _Series:
    """The slices of one SeriesInstanceUID, with the labels a user may pick them by."""

    uid: str | None
    number: int | None
    description: str
    slices: list[_Slice]

    def describe(self, base: Path | None) -> str:
        first = self.slices[0].path
        example = first.relative_to(base).as_posix() if base is not None else first.name
        number = "no SeriesNumber" if self.number is None else f"SeriesNumber {self.number}"
        return (
            f"SeriesInstanceUID {self.uid or '(none)'} ({number}, "
            f"SeriesDescription {self.description!r}, {len(self.slices)} "
            f"slice{'s' if len(self.slices) != 1 else ''}, e.g. {example!r})"
        )


def _label(s: _Slice, keyword: str) -> str | None:
    """A series label as text, ``None`` when absent or unreadable (a label is never fatal)."""
    try:
        with warnings_logged(s.path, logger):
            value = s.ds.get(keyword)
    except Exception:  # pydicom's value conversion raises many types
        return None
    text = "" if value is None else str(value).strip()
    return text or None


def _series_of(slices: list[_Slice]) -> list[_Series]:
    """The slices grouped by SeriesInstanceUID, in the order of their first file."""
    groups: dict[str | None, list[_Slice]] = {}
    for s in slices:
        groups.setdefault(_label(s, "SeriesInstanceUID"), []).append(s)
    found = []
    for uid, members in groups.items():
        number = _label(members[0], "SeriesNumber")
        try:
            number = None if number is None else int(float(number))
        except (ValueError, OverflowError):
            number = None
        description = _label(members[0], "SeriesDescription") or ""
        found.append(_Series(uid, number, description, members))
    return found


def _given_slices(paths: list[Path]) -> tuple[list[_Slice], str, Path | None]:
    """The DICOM images of one folder or a list of files, what they are (for messages)
    and the folder their names in messages are relative to."""
    if len(paths) == 1 and paths[0].is_dir():
        return _folder_slices(paths[0]), str(paths[0]), paths[0]
    if not paths:
        raise InputError("no DICOM files given")
    for p in paths:
        if not p.is_file():
            raise InputError(f"DICOM file {str(p)!r} does not exist")
    slices = [_read_header(p, strict=True) for p in paths]
    return slices, f"the {len(paths)} DICOM files given", None


def _pick_series(
    slices: list[_Slice], where: str, base: Path | None, series: str | None
) -> list[_Slice]:
    """The slices of the one series of ``slices``, or of the one that ``series`` names.

    ``series`` is a SeriesInstanceUID, else a SeriesNumber, else a SeriesDescription
    (exact, any case).
    """
    found = _series_of(slices)
    listing = "; ".join(f.describe(base) for f in found)
    if series is None:
        if len(found) == 1:
            return slices
        raise InputError(
            f"{where!r} holds {len(found)} DICOM series; pick one with "
            f"--series UID|NUMBER|DESCRIPTION: {listing}"
        )
    value = series.strip()
    matches = [f for f in found if f.uid == value]
    how = "SeriesInstanceUID"
    if not matches:
        try:
            number = int(value)
        except ValueError:
            number = None
        matches = [f for f in found if number is not None and f.number == number]
        how = "SeriesNumber"
    if not matches:
        matches = [f for f in found if f.description.casefold() == value.casefold()]
        how = "SeriesDescription"
    if len(matches) == 1:
        return matches[0].slices
    if matches:
        raise InputError(
            f"--series {series!r} is ambiguous: {len(matches)} DICOM series of {where!r} have "
            f"that {how}; give the SeriesInstanceUID: {listing}"
        )
    raise InputError(
        f"--series {series!r} matches no SeriesInstanceUID, SeriesNumber or "
        f"SeriesDescription of the {len(found)} DICOM series of {where!r}: {listing}"
    )


def _floats(s: _Slice, keyword: str, count: int) -> np.ndarray | None:
    """A numeric multi-valued element as a float array, ``None`` when absent or empty."""
    value = s.ds.get(keyword)
    if value is None or value == "":
        return None
    try:
        values = np.array([float(v) for v in (value if count > 1 else [value])])
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{s.path.name!r} has an invalid {keyword} {value!r}") from exc
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise InputError(
            f"{s.path.name!r} has an invalid {keyword} {value!r}; expected {count} numbers"
        )
    return values


def _check_same(slices: list[_Slice], what: str, values: list, same) -> None:
    for s, v in zip(slices[1:], values[1:], strict=True):
        if not same(values[0], v):
            raise InputError(
                f"{slices[0].path.name!r} and {s.path.name!r} differ in {what}: "
                f"{_show(values[0])} vs {_show(v)}; give the files of one series only"
            )


def _show(value) -> str:
    if isinstance(value, np.ndarray):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    return repr(value)


def _int(s: _Slice, keyword: str, default: int) -> int:
    """An integer element, ``default`` when absent or empty."""
    value = s.ds.get(keyword)
    if value is None or value == "":
        return default
    try:
        return int(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(
            f"{s.path.name!r} has an invalid {keyword} {value!r}; expected an integer"
        ) from exc


def _check_single_frame_gray(s: _Slice) -> None:
    n_frames = _int(s, "NumberOfFrames", 1)
    if n_frames > 1:
        raise InputError(
            f"{s.path.name!r} is a multi-frame DICOM ({n_frames} frames); only single-frame "
            "files (one slice per file) are supported"
        )
    samples = _int(s, "SamplesPerPixel", 1) or 1
    if samples != 1:
        raise InputError(
            f"{s.path.name!r} has {samples} samples per pixel "
            f"({s.ds.get('PhotometricInterpretation', '?')}); only grayscale DICOM is supported"
        )


#: the modality LUT's elements that must be finite numbers, with their tags; the slope
#: also non-zero (a zero maps every pixel to the intercept: an image of one value)
_RESCALE_TAGS = {"RescaleSlope": "(0028,1053)", "RescaleIntercept": "(0028,1052)"}


def _check_rescale(s: _Slice) -> None:
    """RescaleSlope and RescaleIntercept, where the modality LUT uses them, make an image."""
    if s.ds.get("ModalityLUTSequence"):
        return  # the LUT sequence is applied instead
    for keyword, tag in _RESCALE_TAGS.items():
        value = s.ds.get(keyword)
        if value is None or value == "":
            continue
        try:
            number = float(value)
        except (TypeError, ValueError, OverflowError):
            number = math.nan
        if not math.isfinite(number):
            why = "not a finite number"
        elif keyword == "RescaleSlope" and number == 0:
            why = "which maps every pixel to one value (RescaleIntercept)"
        else:
            continue
        raise InputError(
            f"DICOM header error in {str(s.path)!r}: {keyword} {tag} is {value}, {why}; fix "
            "the header (a CT slope is usually 1) or leave the file out"
        )


def _check_consistent(slices: list[_Slice]) -> None:
    for s in slices:
        _check_single_frame_gray(s)
        _check_rescale(s)
    _check_same(
        slices,
        "SeriesInstanceUID",
        [s.ds.get("SeriesInstanceUID") for s in slices],
        lambda a, b: a == b,
    )
    _check_same(
        slices,
        "Rows x Columns",
        [(_int(s, "Rows", 0), _int(s, "Columns", 0)) for s in slices],
        lambda a, b: a == b,
    )
    _check_same(
        slices,
        "PixelSpacing",
        [_pixel_spacing(s) for s in slices],
        lambda a, b: (
            (a is None and b is None)
            or (a is not None and b is not None and np.allclose(a, b, rtol=1e-5, atol=1e-6))
        ),
    )
    _check_same(
        slices,
        "ImageOrientationPatient",
        [_floats(s, "ImageOrientationPatient", 6) for s in slices],
        lambda a, b: (
            (a is None and b is None)
            or (a is not None and b is not None and np.allclose(a, b, atol=_ORIENTATION_TOL))
        ),
    )


def _pixel_spacing(s: _Slice) -> np.ndarray | None:
    spacing = _floats(s, "PixelSpacing", 2)
    if spacing is None:
        spacing = _floats(s, "ImagerPixelSpacing", 2)
    if spacing is not None and not np.all(spacing > 0):
        raise InputError(f"{s.path.name!r} has a non-positive PixelSpacing {_show(spacing)}")
    return spacing


def _axes(s: _Slice) -> np.ndarray:
    iop = _floats(s, "ImageOrientationPatient", 6)
    if iop is None:
        return np.eye(3)
    r, c = iop[:3], iop[3:]
    n = np.cross(r, c)
    if np.linalg.norm(r) < 1e-6 or np.linalg.norm(c) < 1e-6 or np.linalg.norm(n) < 1e-6:
        raise InputError(f"{s.path.name!r} has a degenerate ImageOrientationPatient {_show(iop)}")
    r = r / np.linalg.norm(r)
    c = c / np.linalg.norm(c)
    n = np.cross(r, c)
    return np.column_stack([r, c, n / np.linalg.norm(n)])


def _positions(slices: list[_Slice], normal: np.ndarray) -> tuple[np.ndarray, str]:
    """Stacking position of each slice and the rule that gave it."""
    ipps = [_floats(s, "ImagePositionPatient", 3) for s in slices]
    iops = [_floats(s, "ImageOrientationPatient", 6) for s in slices]
    if all(p is not None for p in ipps) and all(o is not None for o in iops):
        return np.array([float(p @ normal) for p in ipps]), "ImagePositionPatient"
    if len(slices) == 1:
        return np.zeros(1), "single slice"
    locations = [_floats(s, "SliceLocation", 1) for s in slices]
    if all(v is not None for v in locations):
        return np.array([float(v[0]) for v in locations]), "SliceLocation"
    numbers = [_floats(s, "InstanceNumber", 1) for s in slices]
    if all(v is not None for v in numbers):
        step = 1.0
        for keyword in ("SpacingBetweenSlices", "SliceThickness"):
            value = _floats(slices[0], keyword, 1)
            if value is not None and value[0] > 0:
                step = float(value[0])
                break
        return np.array([float(v[0]) * step for v in numbers]), "InstanceNumber"
    raise InputError(
        f"cannot order {len(slices)} DICOM slices (e.g. {slices[0].path.name!r}): they lack "
        "ImagePositionPatient/ImageOrientationPatient, SliceLocation and InstanceNumber"
    )


def _pixels(s: _Slice) -> np.ndarray:
    from pydicom.pixels import apply_modality_lut

    try:
        with warnings_logged(s.path, logger):
            raw = s.ds.pixel_array
    except Exception as exc:  # missing decoder plugin, corrupt or truncated pixel data
        syntax = getattr(getattr(s.ds, "file_meta", None), "TransferSyntaxUID", None)
        syntax = getattr(syntax, "name", syntax) or "unknown"
        raise InputError(
            f"cannot decode the DICOM pixel data of {str(s.path)!r} (transfer syntax {syntax}): "
            f"{_reason(exc)}"
        ) from exc
    try:
        with warnings_logged(s.path, logger):
            values = apply_modality_lut(raw, s.ds)
    except Exception as exc:
        raise InputError(
            f"cannot apply the modality LUT of {str(s.path)!r}: {_reason(exc)}"
        ) from exc
    values = np.asarray(values)
    if values.ndim != 2:
        raise InputError(f"{str(s.path)!r} holds pixel data of shape {values.shape}, not 2D")
    # the decoded pixels are copied into the stack: let the file's pixel data (and
    # pydicom's cached array, which goes with it) go
    with warnings_logged(s.path, logger):
        for keyword in _PIXEL_KEYWORDS:
            if keyword in s.ds:
                del s.ds[keyword]
    return values


def _read_pixels(slices: list[_Slice]) -> np.ndarray:
    """The slices' pixels after the modality LUT, one file at a time, as (Z, Y, X) float32."""
    first = _pixels(slices[0])
    images = np.empty((len(slices), *first.shape), dtype=np.float32)
    images[0] = first
    for k, s in enumerate(slices[1:], start=1):
        values = _pixels(s)
        if values.shape != first.shape:
            raise InputError(
                f"{str(s.path)!r} holds {values.shape[0]}x{values.shape[1]} pixels but "
                f"{str(slices[0].path)!r} holds {first.shape[0]}x{first.shape[1]}; "
                "a series needs one image size"
            )
        images[k] = values
    return images


def _report_gaps(positions: np.ndarray, names: list[str]) -> None:
    gaps = np.diff(positions)
    if gaps.size < 2:
        return
    median = float(np.median(gaps))
    uneven = np.flatnonzero(np.abs(gaps - median) > max(_POSITION_TOL, _UNEVEN_REL * median))
    for k in uneven[:3]:
        ratio = gaps[k] / median
        missing = round(ratio) - 1
        hint = (
            f"; {missing} slice{'s' if missing > 1 else ''} missing?"
            if missing >= 1 and abs(ratio - round(ratio)) < 0.1
            else ""
        )
        logger.warning(
            "uneven slice spacing: %.4g mm between %s and %s (median gap %.4g mm%s); "
            "the gap is solved with its real spacing",
            gaps[k],
            names[k],
            names[k + 1],
            median,
            hint,
        )
    if uneven.size > 3:
        logger.warning("uneven slice spacing: %d more uneven gaps", uneven.size - 3)


def _evened(positions: np.ndarray) -> np.ndarray:
    """``positions`` evenly spaced from the first to the last when every gap is within
    :data:`_EVEN_REL` of the median gap (the rounding of ImagePositionPatient), else as
    they are; the move is at most that fraction of a gap."""
    gaps = np.diff(positions)
    if gaps.size < 2:
        return positions
    median = float(np.median(gaps))
    deviation = float(np.abs(gaps - median).max())
    if deviation == 0.0 or deviation > _EVEN_REL * median:
        return positions
    logger.info(
        "slice gaps within %.2g mm of their median %.6g mm: taken as evenly spaced",
        deviation,
        median,
    )
    return np.linspace(positions[0], positions[-1], positions.size)


def read_series(
    inputs: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    series: str | None = None,
    memory_limit: int | None = None,
) -> SliceStack:
    """Read a DICOM series into a SliceStack sorted by slice position.

    Parameters
    ----------
    inputs : path-like or sequence of path-like
        A folder (its own files are read, or, when it holds no DICOM image itself, the
        files of its sub-folders, one level down, as in a study folder; files that are
        not DICOM or hold no pixel data, such as DICOMDIR or README.txt, are skipped)
        or a list of DICOM files (each must be a DICOM image).
    series : str, optional
        The series to read when the files hold several: its SeriesInstanceUID, else
        its SeriesNumber, else its SeriesDescription (exact, any case). Without it,
        files of several series are refused with a list of them.
    memory_limit : int, optional
        Bytes the decoded slices may take, checked from Rows x Columns x NumberOfFrames
        before any pixel data is decoded; default the memory available now.

    Returns
    -------
    SliceStack
        ``images`` (Z, Y, X) float32 after the modality LUT (HU for CT), ``positions``
        along the slice normal in mm, ``spacing`` from PixelSpacing, ``origin`` and
        ``axes`` in LPS patient coordinates, ``frame='LPS'``, ``sources`` the file names.

    Raises
    ------
    InputError
        No readable slice; two slices at the same position; files of several series
        and no ``series`` (the message lists them), or a ``series`` that matches none
        or several; files of different orientation, size or pixel spacing; multi-frame
        or colour files; undecodable pixel data; an implausible geometry (spacing,
        positions, origin).
    ResourceError
        The slices decode to more than ``memory_limit``.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    paths = [Path(p) for p in inputs]
    slices = _pick_series(*_given_slices(paths), series)
    _check_consistent(slices)
    axes = _axes(slices[0])
    positions, rule = _positions(slices, axes[:, 2])
    order = np.argsort(positions, kind="stable")
    slices = [slices[k] for k in order]
    positions = positions[order]
    names = [s.path.name for s in slices]
    duplicates = np.flatnonzero(np.diff(positions) < _POSITION_TOL)
    if duplicates.size:
        k = int(duplicates[0])
        raise InputError(
            f"{names[k]!r} and {names[k + 1]!r} lie at the same position "
            f"{positions[k]:.6g} mm ({rule}); remove the duplicate slice"
        )
    if rule != "ImagePositionPatient" and len(slices) > 1:
        logger.warning("DICOM slices ordered by %s (ImagePositionPatient missing)", rule)
    _report_gaps(positions, names)

    spacing = _pixel_spacing(slices[0])
    if spacing is None:
        logger.warning("%s has no PixelSpacing; assuming 1 mm pixels", names[0])
        spacing = np.ones(2)
    normal = axes[:, 2]
    ipp0 = _floats(slices[0], "ImagePositionPatient", 3)
    origin = np.zeros(3) if ipp0 is None else ipp0 - positions[0] * normal
    if rule == "ImagePositionPatient":
        _check_in_plane_offsets(slices, origin, positions, normal, float(spacing.min()))
    positions = _evened(positions)
    where = str(paths[0]) if len(paths) == 1 else str(slices[0].path)
    problem = geometry_problem(spacing, positions, origin, axes)
    if problem:
        raise InputError(
            f"{where!r} has an implausible geometry: {problem} (from PixelSpacing and {rule}); "
            "fix the DICOM headers"
        )
    _check_size(where, slices, memory_limit)

    images = _read_pixels(slices)
    return SliceStack(
        images=images,
        positions=positions,
        spacing=(float(spacing[0]), float(spacing[1])),
        origin=origin,
        axes=axes,
        frame="LPS",
        sources=tuple(names),
    )


def _check_size(where: str, slices: list[_Slice], memory_limit: int | None) -> None:
    """Rows x Columns x NumberOfFrames of the series, as float32, against the limit."""
    rows, columns = _int(slices[0], "Rows", 0), _int(slices[0], "Columns", 0)
    frames = sum(max(_int(s, "NumberOfFrames", 1), 1) for s in slices)
    check_decoded_size(
        where,
        frames * rows * columns * 4,  # float32 after the modality LUT
        f"{frames} slices of {rows}x{columns} pixels as float32",
        memory_limit,
    )


def read(paths: list[Path], options: ReadOptions) -> SliceStack:
    """The registry's entry point: :func:`read_series` of ``paths``, then the user spacing.

    Parameters
    ----------
    paths : list of Path
        One folder, or DICOM files.
    options : ReadOptions
        ``series`` picks the series (see :func:`read_series`); ``spacing``, when given,
        replaces the header's pixel spacing and slice positions (positions become
        ``k * dz``), with a logged warning.

    Returns
    -------
    SliceStack
    """
    stack = read_series(paths, series=options.series, memory_limit=options.memory_limit)
    return spacing_overridden(stack, options, paths[0].name)


def _check_in_plane_offsets(
    slices: list[_Slice],
    origin: np.ndarray,
    positions: np.ndarray,
    normal: np.ndarray,
    pixel: float,
) -> None:
    """Slices must lie on one line along the normal (no gantry tilt or in-plane shift)."""
    for s, p in zip(slices, positions, strict=True):
        ipp = _floats(s, "ImagePositionPatient", 3)
        offset = float(np.linalg.norm(ipp - origin - p * normal))
        if offset > 0.5 * pixel:
            raise InputError(
                f"{s.path.name!r} is shifted {offset:.3g} mm in-plane from the first slice "
                "(gantry tilt or a moved field of view); such series are not supported"
            )
        if offset > 1e-2:
            logger.warning(
                "%s is shifted %.3g mm in-plane from the first slice", s.path.name, offset
            )
