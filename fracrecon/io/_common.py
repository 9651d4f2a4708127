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

from ..errors import ParameterError
from ..stack import SliceStack

__all__ = ["check_spacing", "check_slice_spacing", "override_spacing", "warnings_logged"]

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
