"""SliceStack: the slices of one series, with their physical geometry.

Geometry convention
-------------------
A stack holds ``Z`` slices of ``Y`` rows by ``X`` columns. Pixel ``(row y, column x)``
of the slice at stacking position ``p`` (mm along the stacking axis) sits in world
coordinates at::

    world = origin + axes[:, 0] * dx * x + axes[:, 1] * dy * y + axes[:, 2] * p

``axes`` holds unit vectors as columns (+column direction, +row direction, stacking
axis); they need not be orthogonal (a sheared NIfTI affine is kept exactly).
``frame`` names the world convention: ``'LPS'`` for DICOM patient coordinates,
``'RAS'`` for NIfTI world coordinates (and for plain images, which have no world
information and get the identity).

Plausible geometry
------------------
Pixel and slice spacings lie in :data:`SPACING_RANGE` (0.1 um to 10 m) and the origin
within :data:`MAX_COORDINATE` mm of the world origin: outside them a mesh degenerates
(its float32 vertices collapse, or its volume overflows) and the header is wrong.
:func:`geometry_problem` says what is wrong, for the readers to name their file.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

__all__ = ["MAX_COORDINATE", "SPACING_RANGE", "SliceStack", "geometry_problem"]

FRAMES = ("LPS", "RAS")

#: (smallest, largest) pixel or slice spacing in mm
SPACING_RANGE = (1e-4, 1e4)
#: largest absolute world coordinate of a stack's origin, in mm (1 km)
MAX_COORDINATE = 1e6


def spacing_problem(values: Sequence[float], what: str) -> str | None:
    """What is wrong with spacings ``values`` (mm) named ``what``; None when all are fine."""
    low, high = SPACING_RANGE
    for value in values:
        if not (math.isfinite(value) and low <= value <= high):
            shown = ", ".join(f"{v:.6g}" for v in values)
            return f"{what} ({shown}) mm is outside {low:g}..{high:g} mm"
    return None


def geometry_problem(
    spacing: Sequence[float],
    positions: np.ndarray | Sequence[float] = (),
    origin: np.ndarray | Sequence[float] = (0.0, 0.0, 0.0),
    axes: np.ndarray | None = None,
) -> str | None:
    """What makes a stack's geometry implausible, as a phrase; None when it is fine.

    Parameters
    ----------
    spacing : (dy, dx) sequence of float
        Pixel spacing in mm.
    positions : (Z,) array of float
        Slice positions in mm (increasing); their gaps must be spacings too.
    origin : (3,) array of float
    axes : (3, 3) array of float, optional
        The slice axes as columns; finite and not degenerate.
    """
    problem = spacing_problem([float(v) for v in spacing], "the pixel spacing")
    if problem:
        return problem
    positions = np.asarray(positions, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(positions)):
        return "a slice position is not a finite number"
    gaps = np.diff(positions)
    if gaps.size:
        low, high = SPACING_RANGE
        bad = gaps[~((gaps >= low) & (gaps <= high))]
        if bad.size:
            return f"a slice gap of {bad[0]:.6g} mm is outside {low:g}..{high:g} mm"
    origin = np.asarray(origin, dtype=np.float64).reshape(-1)
    if not (np.all(np.isfinite(origin)) and np.all(np.abs(origin) <= MAX_COORDINATE)):
        shown = ", ".join(f"{v:.6g}" for v in origin)
        return f"the origin ({shown}) mm is not within {MAX_COORDINATE:g} mm of the world origin"
    if axes is not None:
        axes = np.asarray(axes, dtype=np.float64)
        if not np.all(np.isfinite(axes)) or abs(np.linalg.det(axes)) < 1e-6:
            return "the slice axes are degenerate (the image orientation is invalid)"
    return None


@dataclass(frozen=True)
class SliceStack:
    """Slices sorted by position, with their geometry.

    Parameters
    ----------
    images : (Z, Y, X) ndarray
        Pixel values in image units (HU for CT after the modality LUT, label values for
        label maps). Any real numeric dtype.
    positions : (Z,) ndarray of float
        Position of each slice along the stacking axis, in mm, strictly increasing.
    spacing : (dy, dx) tuple of float
        In-plane pixel spacing in mm: distance between rows, distance between columns.
    origin : (3,) ndarray of float
        World coordinate (mm) of pixel (row 0, column 0) at stacking position 0.
    axes : (3, 3) ndarray of float
        Unit vectors, as columns: +column (x), +row (y), stacking axis.
    frame : {'LPS', 'RAS'}
        World convention of ``origin`` and ``axes``.
    sources : tuple of str
        One label per slice for messages (file name, or ``file[k]`` for volumes).
    header_info : mapping of str to int or str
        What the reader learned from the file header about its world space, for the
        writers to keep; empty when there is none. The NIfTI reader fills
        ``'sform_code'`` and ``'qform_code'`` (``nibabel.nifti1.xform_codes`` of the
        space the geometry is in) and, when the header has an intent, ``'intent_code'``
        and ``'intent_name'``.
    """

    images: np.ndarray
    positions: np.ndarray
    spacing: tuple[float, float] = (1.0, 1.0)
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axes: np.ndarray = field(default_factory=lambda: np.eye(3))
    frame: str = "RAS"
    sources: tuple[str, ...] = ()
    header_info: Mapping[str, int | str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        images = np.asarray(self.images)
        if images.ndim != 3:
            raise InputError(f"a slice stack needs (Z, Y, X) images, got shape {images.shape}")
        if not np.issubdtype(images.dtype, np.number) or np.iscomplexobj(images):
            raise InputError(f"slice pixels must be real numbers, got dtype {images.dtype}")
        positions = np.asarray(self.positions, dtype=np.float64).reshape(-1)
        if positions.shape[0] != images.shape[0]:
            raise InputError(f"{images.shape[0]} slices but {positions.shape[0]} slice positions")
        if positions.size > 1 and not np.all(np.diff(positions) > 0):
            raise InputError("slice positions must be strictly increasing; sort the slices first")
        spacing = tuple(float(v) for v in self.spacing)
        if len(spacing) != 2 or not all(np.isfinite(v) and v > 0 for v in spacing):
            raise InputError(f"pixel spacing must be two positive numbers (dy, dx), got {spacing}")
        origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        axes = np.asarray(self.axes, dtype=np.float64).reshape(3, 3)
        problem = geometry_problem(spacing, positions, origin, axes)
        if problem:
            raise InputError(f"implausible slice geometry: {problem}")
        if self.frame not in FRAMES:
            raise InputError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        sources = tuple(self.sources) or tuple(f"slice {k}" for k in range(images.shape[0]))
        if len(sources) != images.shape[0]:
            raise InputError(f"{images.shape[0]} slices but {len(sources)} source labels")
        object.__setattr__(self, "images", images)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "spacing", spacing)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "sources", sources)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(Z, Y, X)."""
        return tuple(self.images.shape)  # type: ignore[return-value]

    def __len__(self) -> int:
        return int(self.images.shape[0])

    @property
    def slice_spacings(self) -> np.ndarray:
        """(Z-1,) distance in mm between consecutive slices."""
        return np.diff(self.positions)

    def world_matrix(self) -> np.ndarray:
        """4x4 matrix mapping ``(x, y, p, 1)`` (column, row, position in mm) to world mm."""
        dy, dx = self.spacing
        m = np.eye(4)
        m[:3, 0] = self.axes[:, 0] * dx
        m[:3, 1] = self.axes[:, 1] * dy
        m[:3, 2] = self.axes[:, 2]
        m[:3, 3] = self.origin
        return m

    def to_world(self, xyp: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` points given as (column, row, position mm) to world mm."""
        xyp = np.asarray(xyp, dtype=np.float64)
        m = self.world_matrix()
        return xyp @ m[:3, :3].T + m[:3, 3]

    def take(self, indices, images: np.ndarray | None = None) -> SliceStack:
        """The slices at ``indices`` (increasing), with the same geometry: their positions
        and sources, and their images, or ``images`` (one per index) in their place."""
        indices = np.asarray(indices, dtype=np.intp).reshape(-1)
        return dataclasses.replace(
            self,
            images=self.images[indices] if images is None else images,
            positions=self.positions[indices],
            sources=tuple(self.sources[k] for k in indices),
        )

    def replace_images(self, images: np.ndarray) -> SliceStack:
        """The same geometry with other images of the same (Z, Y, X) shape."""
        if np.shape(images) != self.images.shape:
            raise InputError(f"new images have shape {np.shape(images)}, expected {self.shape}")
        return dataclasses.replace(self, images=images)
