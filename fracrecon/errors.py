"""Exceptions raised by fracrecon.

Every failure a user can cause is a :class:`FracreconError`; the command line turns
it into a one-line message and exit code 1. Messages name the offending file or
parameter and say what to do.
"""

from __future__ import annotations

__all__ = [
    "FracreconError",
    "InputError",
    "SegmentationError",
    "SolverError",
    "OutputError",
    "ParameterError",
    "ResourceError",
]


class FracreconError(Exception):
    """Base class of every error fracrecon raises on purpose."""


class InputError(FracreconError):
    """An input file or folder cannot be read, or the slices do not form a stack."""


class SegmentationError(FracreconError):
    """The slices cannot be turned into inside/outside phase masks."""


class SolverError(FracreconError):
    """The solver parameters are invalid or the solve failed."""


class OutputError(FracreconError):
    """An output file cannot be written."""


class ParameterError(FracreconError, ValueError):
    """A parameter is out of its allowed range; the message names it and the range."""


class ResourceError(FracreconError):
    """The run needs more of a resource (memory) than the machine offers or the user allows."""
