"""Helpers shared by the readers: argument checks, the size guard, the spacing override."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError, ParameterError, ResourceError
from ..stack import SPACING_RANGE, SliceStack

__all__ = [
    "ReadOptions",
    "check_decoded_size",
    "check_spacing",
    "check_slice_spacing",
    "one_file",
    "override_spacing",
    "spacing_overridden",
    "warnings_logged",
]

logger = logging.getLogger(__name__)


def _plausible(value: float) -> bool:
    low, high = SPACING_RANGE
    return math.isfinite(value) and low <= value <= high


def check_spacing(spacing: Sequence[float] | None) -> tuple[float, float, float] | None:
    """Validate a user ``(dx, dy, dz)`` spacing in mm (each in
    :data:`~fracrecon.stack.SPACING_RANGE`); ``None`` passes through."""
    if spacing is None:
        return None
    try:
        values = tuple(float(v) for v in spacing)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            f"spacing must be three numbers (dx, dy, dz) in mm, got {spacing!r}"
        ) from exc
    if len(values) != 3 or not all(_plausible(v) for v in values):
        low, high = SPACING_RANGE
        shown = " ".join(f"{v:g}" for v in values)
        raise ParameterError(
            f"spacing must be three positive numbers (dx, dy, dz) from {low:g} to {high:g} mm, "
            f"got {shown}"
        )
    return values  # type: ignore[return-value]


def check_slice_spacing(value: float) -> float:
    """Validate the default slice spacing (mm) used for plain image files."""
    try:
        dz = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            f"default_slice_spacing must be a positive number of mm, got {value!r}"
        ) from exc
    if not _plausible(dz):
        low, high = SPACING_RANGE
        raise ParameterError(
            f"default_slice_spacing must be a positive number of mm from {low:g} to {high:g}, "
            f"got {value!r}"
        )
    return dz


def check_decoded_size(where: str, nbytes: int, what: str, limit: int | None) -> None:
    """Refuse an input whose header says it decodes to more than ``limit`` bytes.

    Called with the sizes from the headers, before any pixel is decompressed: a small
    compressed file can inflate to gigabytes (a decompression bomb).

    Parameters
    ----------
    where : str
        The file or folder, for the message.
    nbytes : int
        Bytes the decoded pixels take.
    what : str
        How that size comes about (``'3 slices of 30000x30000 uint8'``), for the message.
    limit : int, optional
        The memory limit (``--max-memory``); default the memory available now (no check
        when that is unknown).

    Raises
    ------
    ResourceError
        ``nbytes`` exceeds the limit; the message names the file and both sizes.
    """
    from ..memory import available_memory, format_bytes

    source = "the --max-memory limit"
    if limit is None:
        limit, source = available_memory(), "the memory available now"
        if limit is None:
            return
    if nbytes > limit:
        raise ResourceError(
            f"{where!r} decodes to {format_bytes(nbytes)} ({what}), more than {source} "
            f"({format_bytes(limit)}); crop or downsample the input"
        )


def override_spacing(
    stack: SliceStack, spacing: tuple[float, float, float], *, source: str
) -> SliceStack:
    """Replace a header's pixel spacing and slice positions by a user ``(dx, dy, dz)``.

    The slice order is kept, positions become ``k * dz``, and the origin moves so the
    first slice stays where the header put it.
    """
    dx, dy, dz = spacing
    logger.warning(
        "%s: spacing (dx, dy, dz) = (%g, %g, %g) mm given; it overrides the header's "
        "pixel spacing (dy, dx) = (%g, %g) mm and slice positions",
        source,
        dx,
        dy,
        dz,
        *stack.spacing,
    )
    origin = stack.origin + stack.axes[:, 2] * stack.positions[0]
    return dataclasses.replace(
        stack,
        positions=np.arange(len(stack), dtype=np.float64) * dz,
        spacing=(dy, dx),
        origin=origin,
    )


@contextlib.contextmanager
def warnings_logged(path: Path, log: logging.Logger) -> Iterator[None]:
    """A reader library's warnings about ``path`` become INFO records of ``log``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            for w in caught:
                log.info("%s: %s", path.name, str(w.message).splitlines()[0])


@dataclasses.dataclass(frozen=True)
class ReadOptions:
    """What every reader's ``read(paths, options)`` is told, validated once.

    Attributes
    ----------
    axis : {0, 1, 2}
        Volume readers: the voxel axis to slice along.
    spacing : (dx, dy, dz) tuple of float or None
        Column, row and slice spacing in mm given by the user; it sets the geometry of
        plain images and overrides a header's. Stored as the checked tuple.
    default_slice_spacing : float
        Slice spacing in mm for plain images when ``spacing`` is not given.
    volume_index : int or None
        Volume readers: the volume of a 4D file.
    memory_limit : int or None
        Bytes the decoded pixels may take (checked from the headers, before decoding);
        None: the memory available now.
    series : str or None
        DICOM: the series to read from files of several, by SeriesInstanceUID, else
        SeriesNumber, else SeriesDescription (any case). Stored stripped.

    Raises
    ------
    ParameterError
        ``spacing``, ``default_slice_spacing``, ``axis`` or ``series`` (empty) is invalid
        (checked in that order).
    """

    axis: int = 2
    spacing: tuple[float, float, float] | None = None
    default_slice_spacing: float = 1.0
    volume_index: int | None = None
    memory_limit: int | None = None
    series: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "spacing", check_spacing(self.spacing))
        check_slice_spacing(self.default_slice_spacing)
        if self.axis not in (0, 1, 2):
            raise ParameterError(
                f"axis must be 0, 1 or 2 (the voxel axis to slice along), got {self.axis!r}"
            )
        if self.series is not None:
            series = str(self.series).strip()
            if not series:
                raise ParameterError(
                    "series must name a DICOM series (SeriesInstanceUID, SeriesNumber or "
                    f"SeriesDescription), got {self.series!r}"
                )
            object.__setattr__(self, "series", series)


def spacing_overridden(stack: SliceStack, options: ReadOptions, source: str) -> SliceStack:
    """``stack`` with the user's spacing of ``options`` in place of the header's, if given."""
    if options.spacing is None:
        return stack
    return override_spacing(stack, options.spacing, source=source)


def one_file(paths: list[Path], what: str) -> Path:
    """The only path of ``paths``, for a reader of one file at a time (``what`` names it)."""
    if len(paths) != 1:
        raise InputError(f"give {what} at a time, got {len(paths)} ({paths[0].name!r}, ...)")
    return paths[0]
