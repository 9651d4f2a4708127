"""Helpers shared by the readers: argument checks and the spacing override."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError, ParameterError
from ..stack import SliceStack

__all__ = [
    "ReadOptions",
    "check_spacing",
    "check_slice_spacing",
    "one_file",
    "override_spacing",
    "spacing_overridden",
    "warnings_logged",
]

logger = logging.getLogger(__name__)


def check_spacing(spacing: Sequence[float] | None) -> tuple[float, float, float] | None:
    """Validate a user ``(dx, dy, dz)`` spacing in mm; ``None`` passes through."""
    if spacing is None:
        return None
    try:
        values = tuple(float(v) for v in spacing)
    except (TypeError, ValueError) as exc:
        raise ParameterError(
            f"spacing must be three numbers (dx, dy, dz) in mm, got {spacing!r}"
        ) from exc
    if len(values) != 3 or not all(math.isfinite(v) and v > 0 for v in values):
        raise ParameterError(
            f"spacing must be three positive numbers (dx, dy, dz) in mm, got {spacing!r}"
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
    if not (math.isfinite(dz) and dz > 0):
        raise ParameterError(
            f"default_slice_spacing must be a positive number of mm, got {value!r}"
        )
    return dz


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

    Raises
    ------
    ParameterError
        ``spacing``, ``default_slice_spacing`` or ``axis`` is invalid (checked in that
        order).
    """

    axis: int = 2
    spacing: tuple[float, float, float] | None = None
    default_slice_spacing: float = 1.0
    volume_index: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "spacing", check_spacing(self.spacing))
        check_slice_spacing(self.default_slice_spacing)
        if self.axis not in (0, 1, 2):
            raise ParameterError(
                f"axis must be 0, 1 or 2 (the voxel axis to slice along), got {self.axis!r}"
            )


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
