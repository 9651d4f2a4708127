"""Ground-truth shapes made by code, for tests and the accuracy study.

Every phantom is an exact solid described in mm, sampled at pixel centres of a stack of
``size x size`` slices: pixel ``(row y, column x)`` of slice ``k`` is inside when the
point ``(x dx, y dy, k dz)`` (shifted so the shape sits in the middle of the field of
view) is inside the solid. The shapes scale with the field of view ``L = size * dx``
(``size * dy`` for rows), and the slices cover the shape's extent along the stack with
one empty slice beyond each end, so every slice spacing gives a closed object. The
spacing is anisotropic by default (``1.0 x 0.9 mm`` pixels, ``1.5 mm`` slices).

Each phantom knows its analytic volume, in mm^3, to check the sampling against, and its
surface, to measure a mesh against (:meth:`Phantom.truth_distance`).

====================== ================================================= ======================
name                   what it tests                                     volume
====================== ================================================= ======================
``oblique_ellipsoid``  an ellipsoid turned about two axes: sections      ``4/3 pi a b c``
                       drift and turn from slice to slice
``torus``              a ring tilted 35 degrees: a hole that opens and   ``2 pi^2 R r^2``
                       closes between slices
``bent_tube``          a tube along a circular arc (flat ends):          ``pi r^2 R theta``
                       sections that move sideways and stretch           (Pappus)
``branching_tube``     a trunk splitting into two branches (a Y): one    trunk + the integral
                       region becomes two between slices                 of the exact section
``touching_blobs``     two overlapping spheres: joined in the middle     two spheres minus
                       slices, apart in the others                       their lens
``sphere``             a ball: the simplest round surface                ``4/3 pi r^3``
``straight_cylinder``  a capped cylinder along the stack: every slice    ``pi r^2 h``
                       the same disk, flat ends between slices
``moving_disk``        a steeply slanted tube: its disk moves sideways   ``pi r^2 h``
                       by more than its diameter from slice to slice     (Cavalieri)
``rib_cage``           8 curved tubes 4.6-7.6 mm thick round the stack,  ``pi r^2 R theta +
                       each crossing the slices at its own angle (30-54  4/3 pi r^3`` a rib
                       degrees): separate parts that slide sideways      (Pappus, round ends)
``vessel_tree``        a trunk and branches, oblique to the stack, whose the capsules' less
                       four ends lie between slices (mid-gap at K = 4    their overlaps
                       and 8 at the surface study's 1 mm slices)         (quadrature)
====================== ================================================= ======================

The rib cage (96 pixels) and the vessel tree (48) are laid out in mm at the surface
study's 1 mm pixels; like every shape they scale with the field of view, so at the
default 0.9 mm columns they are 0.9 of that size.

The surface: level functions
----------------------------
Each phantom is the set ``level(x, y, z) < 0`` of a **level function** in its own frame
(mm, centred on the origin; :attr:`Phantom.centre` places that origin in the stack's
world frame). The level is zero exactly on the surface, negative inside, positive
outside, and 1-Lipschitz, so ``|level|`` never exceeds the distance to the surface and
equals it near smooth parts where the level is a signed distance:

- ``sphere``, ``torus`` and ``straight_cylinder``: the exact signed distance
  (``|p| - r``; ``hypot(rho - R, z') - r`` in the ring's body frame; the capped
  cylinder's ``min(max(d_r, d_z), 0) + |max((d_r, d_z), 0)|``).
- ``oblique_ellipsoid``: ``c (sqrt(q^T A q) - 1)``, ``c`` the smallest semi-axis.
- ``bent_tube``: the larger of the ring's signed distance and the signed distance to the
  two end planes. ``touching_blobs``: the smaller of the two spheres' signed distances.
- ``branching_tube``, ``moving_disk``: the in-plane signed distance to each slice's
  circle, divided by ``sqrt(1 + slope^2)`` (``slope`` the sideways motion per mm along
  the stack), combined with the end planes by ``max`` and the branches by ``min``.
- ``rib_cage``: the smallest of the ribs' ``|p - c| - r``, ``c`` the nearest point of
  the rib's arc (its polar angle clipped to the span): the exact signed distance, since
  the tubes are apart (3 mm or more) and thinner than their bend.
- ``vessel_tree``: the smallest of the capsules' ``|p - c| - r``, ``c`` the nearest point
  of the capsule's segment: exact outside, a lower bound of the distance inside where
  two capsules overlap.

Square roots are written as ``(Q - r^2) / (sqrt(Q) + r)``, which is ``sqrt(Q) - r``
with the sign of ``Q - r^2`` exactly, so ``level < 0`` gives the very masks of the
former ``Q < r^2`` tests.

Distance to the true surface
----------------------------
:meth:`Phantom.truth_distance` is exact where a closed form or a safe numerical one
exists (:attr:`Phantom.exact_distance`): ``|level|`` for ``sphere``, ``torus``,
``straight_cylinder`` and ``rib_cage``, a one-dimensional minimisation for
``moving_disk`` (exact to about 1e-9 mm). For ``oblique_ellipsoid``, ``bent_tube``,
``branching_tube``, ``touching_blobs`` and ``vessel_tree`` it is the distance to a
**reference surface**: the marching-cubes
surface of the level function on a cubic grid of step ``REFERENCE_STEP = 0.2`` mm
(:meth:`Phantom.reference_surface`), with the exact point-to-triangle distance to its
triangles near each query point (:meth:`Phantom.reference_distance`).

How far the reference is from the truth was measured against the exact distance at
20000 points within 3 mm of the surface (default 48-pixel phantoms, 0.2 mm step):

- **Smooth parts**: the sphere of radius 12.96 mm: at most 0.0011 mm (RMS 0.0006 mm);
  a sphere of 4.32 mm: 0.0034 mm; the torus: 0.0032 mm. The error is about
  ``0.4 step^2 / rho``, ``rho`` the smallest radius of curvature: at most 0.006 mm on
  the phantoms of issue 12 that use the reference (``rho`` 2.65 mm on the ellipsoid,
  2.8 mm or more on the tubes), 0.0105 mm on the vessel tree (``rho`` 1.53 mm, its
  thinnest vessel; 0.0087 mm measured along the vessels' normals).
  ``REFERENCE_TOLERANCE = 0.0015`` mm is the bound the tests hold the default sphere
  to. The reference's area is within 0.02% there (the ellipsoid's against Legendre's
  formula: -0.019%).
- **Sharp edges**: marching cubes cuts a 90-degree edge by about half a step. On the
  straight cylinder the reference distance is off by up to 0.11 mm (0.57 step) for the
  points whose nearest surface point is within about a step of a rim, which includes
  every point of the wedge outside the rim, however far; for the points whose nearest
  surface point is 0.5 mm or more from a rim, the smooth bound holds (0.001 mm). RMS
  over all points 0.009 mm; the area is 0.5% short. ``REFERENCE_EDGE_TOLERANCE = 0.12``
  mm. The flat ends of ``bent_tube`` and ``branching_tube`` have such rims;
  ``touching_blobs``, the fork and the vessel tree's joints have creases.
- A thin or acute shape is beyond it: ``moving_disk``'s side is a ribbon 1.26 mm
  thick whose edges have a 0.13 mm radius of curvature, and its ends meet the side at
  12 degrees; there the reference is off by up to 0.7 mm, which is why it has an exact
  distance.

Halving the step quarters the smooth error and halves the edge error, at eight times
the grid (a step of 0.1 mm moves the ellipsoid's reference by at most 0.0044 mm and the
bent tube's, at its rims, by 0.084 mm).

The vessel tree's volume
------------------------
The union of overlapping capsules has no closed form. Its volume is the sum of the
capsules' ``pi r^2 l + 4/3 pi r^3`` less what the sum counts twice or more, the
integral over the plane of ``sum L_i - L``, with ``L_i`` the length of the vertical
chord through capsule ``i`` and ``L`` that of the union (both exact: a capsule is convex,
its chord the hull of the chords through its end balls and its cylinder). The
integrand is zero but over the overlaps; the midpoint rule integrates it on a lattice of
``0.04 r`` (``r`` the thinnest radius) over the boxes common to two capsules. Its
error: -0.010 mm^3 on two capsules end to end, whose overlap is exactly their joint's
ball (33.5 mm^3 at ``r = 2`` mm); 0.006 mm^3 on the default tree (against a lattice 16
times finer; overlap 309 mm^3 of a 1910 mm^3 tree at 1 mm pixels): 3e-6 of the volume.
A 0.25 mm voxel count of the tree is within 0.03% of it.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy import integrate, special
from scipy.spatial import cKDTree

from .errors import ParameterError
from .stack import SliceStack

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "PHANTOMS",
    "REFERENCE_EDGE_TOLERANCE",
    "REFERENCE_STEP",
    "REFERENCE_TOLERANCE",
    "Phantom",
    "make_phantom",
    "oblique_ellipsoid",
    "torus",
    "bent_tube",
    "branching_tube",
    "touching_blobs",
    "sphere",
    "straight_cylinder",
    "moving_disk",
    "rib_cage",
    "vessel_tree",
]

logger = logging.getLogger(__name__)

#: Default in-plane pixel spacing (dy, dx) and slice spacing, mm.
DEFAULT_SPACING = (1.0, 0.9)
DEFAULT_SLICE_SPACING = 1.5

#: Grid step of the marching-cubes reference surface, mm.
REFERENCE_STEP = 0.2
#: Largest difference between the reference and the exact distance on the default sphere
#: at ``REFERENCE_STEP``, mm (measured: 0.0011 mm; module docstring).
REFERENCE_TOLERANCE = 0.0015
#: The same for points whose nearest surface point is within about a step of a 90-degree
#: edge, mm (measured on the straight cylinder's rims: 0.11 mm).
REFERENCE_EDGE_TOLERANCE = 0.12

_COARSE = 5  # coarse scan step for the reference's bounding box, in reference steps
# (at least 1/128 of the field of view)
_MAX_REFERENCE_POINTS = 30_000_000  # grid points of the reference, about 120 MB float32
_NEIGHBOURS = 16  # reference triangles checked per query point
_CHUNK = 65536  # query points at a time

#: ``level(x, y, z)``: mm in the phantom's frame -> level (mm), elementwise.
Level = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class _Reference:
    """A reference surface in the phantom's frame and the index to query it."""

    vertices: np.ndarray
    faces: np.ndarray
    step: float
    triangles: np.ndarray
    centroids: cKDTree
    radius: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Exact distance from frame points to the triangles of their nearest centroids.

        The triangles of a marching-cubes surface fit in a grid cell, so the nearest
        triangle's centroid is within ``radius`` (the largest centroid-to-vertex
        distance, about ``step``) of the nearest point; the 16 nearest centroids reach
        about ``1.4 step`` across a flat patch and so include it (checked against the
        exact distance, module docstring). A triangle whose centroid is farther than
        the best distance so far plus ``radius`` cannot be nearer, and is skipped.
        """
        from trimesh.triangles import closest_point

        k = min(_NEIGHBOURS, self.centroids.n)
        best = np.full(len(points), np.inf)
        for start in range(0, len(points), _CHUNK):
            part = points[start : start + _CHUNK]
            reach, index = self.centroids.query(part, k=k, workers=-1)
            reach, index = (np.asarray(a).reshape(len(part), k) for a in (reach, index))
            nearest = best[start : start + len(part)]  # a view: updated in place
            for column in range(k):
                todo = np.flatnonzero(reach[:, column] - self.radius < nearest)
                if todo.size == 0:
                    break
                triangles = self.triangles[index[todo, column]]
                closest = closest_point(triangles, part[todo])
                distance = np.linalg.norm(closest - part[todo], axis=1)
                nearest[todo] = np.minimum(nearest[todo], distance)
        return best


@dataclass(frozen=True)
class Phantom:
    """A sampled ground-truth shape and its exact surface.

    Attributes
    ----------
    name : str
    stack : SliceStack
        ``images`` is the (Z, Y, X) uint8 mask (1 inside), with the phantom's geometry.
    volume : float
        Analytic volume of the solid, mm^3.
    description : str
    level : callable
        ``level(x, y, z)``, mm in the phantom's frame: negative inside, zero on the
        surface, positive outside, 1-Lipschitz (see the module docstring). The mask is
        ``level < 0`` at the pixel centres.
    centre : (3,) ndarray
        World position (mm, the stack's frame) of the origin of the phantom's frame;
        the phantom's x, y, z axes are the stack's column, row and stacking axes.
    true_area : float or None
        Analytic surface area, mm^2, where it is known in closed form (elliptic
        integrals included); None for ``branching_tube`` and ``vessel_tree``.
    exact_distance : callable or None
        ``exact_distance(x, y, z)``: the exact unsigned distance (mm) from frame points to
        the surface, where it is known: ``|level|`` where the level is the signed
        distance, a numerical minimisation for ``moving_disk``; None where
        :meth:`truth_distance` falls back on the reference surface.
    bodies : int
        Number of connected pieces of the solid (the ribs of ``rib_cage``; 1 for the
        others), to check a mesh's body count against.
    """

    name: str
    stack: SliceStack = field(repr=False)
    volume: float
    description: str
    level: Level = field(repr=False, compare=False)
    centre: np.ndarray = field(repr=False, compare=False)
    true_area: float | None = None
    exact_distance: Level | None = field(default=None, repr=False, compare=False)
    bodies: int = 1
    _references: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def mask(self) -> np.ndarray:
        """(Z, Y, X) bool."""
        return self.stack.images > 0

    @property
    def voxel_volume(self) -> float:
        """Volume of the sampled mask, pixel count times voxel size (mm^3)."""
        dy, dx = self.stack.spacing
        dz = float(self.stack.positions[1] - self.stack.positions[0])
        return float(self.mask.sum()) * dx * dy * dz

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """World points ``(N, 3)`` (mm) in the phantom's frame, where :attr:`level` applies."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
            raise ParameterError(f"points must be a finite (N, 3) array, got {points.shape}")
        axes = self.stack.axes
        if not np.allclose(axes.T @ axes, np.eye(3), atol=1e-9):
            raise ParameterError("the phantom's stack axes must be orthonormal to place its shape")
        return (points - self.centre) @ axes

    def level_at(self, points: np.ndarray) -> np.ndarray:
        """Level function at world points ``(N, 3)`` (mm): < 0 inside, 0 on the surface."""
        q = self.to_frame(points)
        return np.asarray(self.level(q[:, 0], q[:, 1], q[:, 2]), dtype=np.float64)

    def truth_distance(self, points: np.ndarray, *, step: float | None = None) -> np.ndarray:
        """Unsigned distance (mm) from world points to the true surface.

        Parameters
        ----------
        points : (N, 3) ndarray
            World coordinates, mm (the frame of the stack, so of meshes made from it).
        step : float, optional
            Grid step of the reference surface (mm) where one is used; default
            ``REFERENCE_STEP``.

        Returns
        -------
        (N,) ndarray
            :attr:`exact_distance` where the phantom has one; otherwise
            :meth:`reference_distance`, within about ``0.4 step^2 / rho`` of the exact
            distance on smooth parts of curvature radius ``rho`` (0.006 mm or less at
            the default step) and ``REFERENCE_EDGE_TOLERANCE`` for points whose
            nearest surface point is within a step of a sharp edge (module docstring).
        """
        if self.exact_distance is not None:
            q = self.to_frame(points)
            return np.asarray(self.exact_distance(q[:, 0], q[:, 1], q[:, 2]), dtype=np.float64)
        return self.reference_distance(points, step=step)

    def reference_distance(self, points: np.ndarray, *, step: float | None = None) -> np.ndarray:
        """Distance (mm) from world points ``(N, 3)`` to the reference surface.

        The exact point-to-triangle distance to the reference mesh
        (:meth:`reference_surface`), taken over the 16 triangles whose centroids are
        nearest to each point. Used by :meth:`truth_distance` where no exact distance
        exists; available for every phantom so that it can be checked against one.
        ``step`` as for :meth:`reference_surface`.
        """
        q = self.to_frame(points)
        return self._reference(step).distance(q)

    def reference_surface(self, *, step: float | None = None) -> trimesh.Trimesh:
        """The marching-cubes surface of the level function, in world mm.

        Built once per step and kept (a few tenths of a second for the default
        phantoms). Its distance to the true surface is stated in the module docstring.

        Parameters
        ----------
        step : float, optional
            Cubic grid step, mm; default ``REFERENCE_STEP``, made coarser (and logged)
            if the grid around the shape would exceed 3e7 points. An explicit step that
            needs more raises :class:`~fracrecon.errors.ParameterError`.

        Returns
        -------
        trimesh.Trimesh
            Not processed (vertices as marching cubes made them).
        """
        import trimesh

        ref = self._reference(step)
        vertices = self.centre + ref.vertices @ self.stack.axes.T
        return trimesh.Trimesh(vertices=vertices, faces=ref.faces, process=False)

    def _reference(self, step: float | None) -> _Reference:
        key = None if step is None else float(step)
        if key not in self._references:
            self._references[key] = _build_reference(self.level, self._field(), step)
        return self._references[key]

    def _field(self) -> tuple[np.ndarray, np.ndarray]:
        """Corners of the field of view in the frame, one pixel and slice beyond it."""
        stack = self.stack
        dy, dx = stack.spacing
        _, rows, columns = stack.shape
        positions = stack.positions
        dz = float(np.max(np.diff(positions))) if len(positions) > 1 else max(dx, dy)
        half = np.array(
            [(columns + 1) / 2 * dx, (rows + 1) / 2 * dy, (positions[-1] - positions[0]) / 2 + dz]
        )
        return -half, half


def _build_reference(level: Level, field: tuple[np.ndarray, np.ndarray], step: float | None):
    """Marching cubes of ``level`` on a cubic grid around its zero set in ``field``.

    A coarse scan bounds the shape first: since the level is 1-Lipschitz, every surface
    point lies within ``g sqrt(3) / 2`` of a coarse point (step ``g``) whose level is at
    most that much, so the box of those points, grown by ``g``, holds the surface.
    """
    from skimage.measure import marching_cubes

    explicit = step is not None
    step = float(REFERENCE_STEP if step is None else step)
    if not (math.isfinite(step) and step > 0):
        raise ParameterError(f"the reference step must be a positive number of mm, got {step!r}")
    lo, hi = field
    coarse = max(_COARSE * step, float(np.max(hi - lo)) / 128)
    axes = [np.arange(a, b + coarse / 2, coarse) for a, b in zip(lo, hi, strict=True)]
    near = level(*np.meshgrid(*axes, indexing="ij")) <= coarse * math.sqrt(3) / 2
    if not near.any():
        raise ParameterError("the phantom's level function has no zero set in its field of view")
    index = np.nonzero(near)
    box_lo = np.array([axes[i][index[i].min()] - coarse for i in range(3)])
    box_hi = np.array([axes[i][index[i].max()] + coarse for i in range(3)])
    count = np.ceil((box_hi - box_lo) / step).astype(int) + 1
    if int(np.prod(count)) > _MAX_REFERENCE_POINTS:
        coarser = float(np.cbrt(np.prod(box_hi - box_lo) / _MAX_REFERENCE_POINTS)) * 1.01
        if explicit:
            raise ParameterError(
                f"a reference step of {step:g} mm needs {int(np.prod(count))} grid points; "
                f"give a step of at least {coarser:.3g} mm"
            )
        logger.info("reference surface: step %.3g mm instead of %.3g mm", coarser, step)
        step = coarser
        count = np.ceil((box_hi - box_lo) / step).astype(int) + 1
    x, y, z = (box_lo[i] + step * np.arange(count[i]) for i in range(3))
    volume = np.empty(tuple(count), dtype=np.float32)
    chunk = max(1, 2_000_000 // (len(y) * len(z)))
    for start in range(0, len(x), chunk):
        part = np.meshgrid(x[start : start + chunk], y, z, indexing="ij")
        volume[start : start + chunk] = level(*part)
    sides = (volume[0], volume[-1], volume[:, 0], volume[:, -1], volume[..., 0], volume[..., -1])
    if min(float(side.min()) for side in sides) <= 0:
        raise ParameterError("the phantom's surface reaches the edge of its reference grid")
    vertices, faces, _, _ = marching_cubes(volume, 0.0, spacing=(step, step, step))
    vertices = vertices.astype(np.float64) + box_lo
    triangles = vertices[faces]
    centroids = triangles.mean(axis=1)
    radius = float(np.linalg.norm(triangles - centroids[:, None], axis=2).max())
    return _Reference(
        vertices=vertices,
        faces=faces,
        step=step,
        triangles=triangles,
        centroids=cKDTree(centroids),
        radius=radius,
    )


def _rotation(about_x: float, about_y: float) -> np.ndarray:
    """Rotation by ``about_x`` then ``about_y`` (degrees); columns are the body axes."""
    a, b = math.radians(about_x), math.radians(about_y)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    return ry @ rx


def _root_minus(square: np.ndarray, radius: float) -> np.ndarray:
    """``sqrt(square) - radius``, with the sign of ``square - radius**2`` exactly.

    ``(Q - r^2) / (sqrt(Q) + r)``: the subtraction of two floats has the exact sign of
    their difference, so this is negative exactly where ``Q < r**2`` (``radius > 0``).
    """
    return (square - radius**2) / (np.sqrt(square) + radius)


def _unsigned(level: Level) -> Level:
    """``|level|``: the exact distance where ``level`` is a signed distance."""

    def distance(x, y, z):
        return np.abs(level(x, y, z))

    return distance


def _check_sampling(size: int, spacing: tuple[float, float], slice_spacing: float) -> None:
    """Refuse a sampling that cannot hold a phantom."""
    if not isinstance(size, int) or size < 8:
        raise ParameterError(f"size must be an integer >= 8 pixels, got {size!r}")
    dy, dx = (float(v) for v in spacing)
    if not (dy > 0 and dx > 0 and slice_spacing > 0):
        raise ParameterError(
            f"spacing and slice_spacing must be positive, got {spacing}, {slice_spacing}"
        )


def _sample(
    name: str,
    level: Level,
    half_height: float,
    volume: float,
    description: str,
    *,
    size: int,
    spacing: tuple[float, float],
    slice_spacing: float,
    true_area: float | None = None,
    exact_distance: Level | None = None,
    bodies: int = 1,
) -> Phantom:
    """Sample ``level(x, y, z) < 0`` (mm, centred on the origin) on a stack of slices.

    The slices run from below ``-half_height`` to above ``+half_height``, with one
    empty slice beyond each end of the shape.
    """
    _check_sampling(size, spacing, slice_spacing)
    dy, dx = (float(v) for v in spacing)
    count = 2 * int(math.floor(half_height / slice_spacing)) + 3
    z = (np.arange(count) - (count - 1) / 2) * slice_spacing
    x = (np.arange(size) - (size - 1) / 2) * dx
    y = (np.arange(size) - (size - 1) / 2) * dy
    zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
    mask = (level(xx, yy, zz) < 0).astype(np.uint8)
    stack = SliceStack(
        images=mask,
        positions=z - z[0],
        spacing=(dy, dx),
        origin=np.array([x[0], y[0], z[0]]),
        sources=tuple(f"{name}[{k}]" for k in range(count)),
    )
    # the frame's origin is the middle pixel of the middle slice: column and row
    # (size - 1) / 2 at stacking position -z[0]
    middle = (size - 1) / 2
    centre = stack.to_world(np.array([[middle, middle, -z[0]]]))[0]
    return Phantom(
        name=name,
        stack=stack,
        volume=float(volume),
        description=description,
        level=level,
        centre=centre,
        true_area=None if true_area is None else float(true_area),
        exact_distance=exact_distance,
        bodies=bodies,
    )


def _ellipsoid_area(a: float, b: float, c: float) -> float:
    """Surface area of the ellipsoid with semi-axes ``a, b, c`` (Legendre's formula)."""
    a, b, c = sorted((a, b, c), reverse=True)
    if a - c <= 1e-12 * a:
        return 4.0 * math.pi * a**2
    phi = math.acos(c / a)
    m = a**2 * (b**2 - c**2) / (b**2 * (a**2 - c**2))
    e, f = special.ellipeinc(phi, m), special.ellipkinc(phi, m)
    s = math.sin(phi)
    return 2 * math.pi * c**2 + 2 * math.pi * a * b / s * (e * s**2 + f * (1 - s**2))


def oblique_ellipsoid(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    axes: tuple[float, float, float] = (0.32, 0.18, 0.14),
    about_x: float = 30.0,
    about_y: float = 40.0,
) -> Phantom:
    """An ellipsoid with semi-axes ``axes`` (fractions of the field of view) turned by
    ``about_x`` then ``about_y`` degrees.

    Level ``c (sqrt(p^T Q p) - 1)``, ``c`` the smallest semi-axis (1-Lipschitz, exact
    along the shortest axis). Area by Legendre's formula (incomplete elliptic integrals).
    """
    fov = size * min(spacing)
    a, b, c = (f * fov for f in axes)
    rot = _rotation(about_x, about_y)
    inv = np.diag([1 / a**2, 1 / b**2, 1 / c**2])
    quad = rot @ inv @ rot.T  # x^T Q x < 1
    smallest = min(a, b, c)

    def level(x, y, z):
        p = np.stack([x, y, z], axis=-1)
        return smallest * _root_minus(np.einsum("...i,ij,...j->...", p, quad, p), 1.0)

    # half extent along z of the ellipsoid x^T Q x = 1 is sqrt((Q^-1)_zz)
    half = math.sqrt(np.linalg.inv(quad)[2, 2])
    return _sample(
        "oblique_ellipsoid",
        level,
        half,
        4.0 / 3.0 * math.pi * a * b * c,
        f"ellipsoid, semi-axes {a:.3g}, {b:.3g}, {c:.3g} mm, turned {about_x:g} and "
        f"{about_y:g} degrees",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=_ellipsoid_area(a, b, c),
    )


def torus(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    major: float = 0.26,
    minor: float = 0.1,
    tilt: float = 35.0,
) -> Phantom:
    """A torus (ring radius ``major``, tube radius ``minor``, fractions of the field of
    view) whose axis is tilted ``tilt`` degrees from the stacking axis.

    Level: the exact signed distance ``hypot(rho - R, z') - r`` in body coordinates.
    Area ``4 pi^2 R r``.
    """
    fov = size * min(spacing)
    big, small = major * fov, minor * fov
    rot = _rotation(tilt, 0.0)

    def level(x, y, z):
        p = np.stack([x, y, z], axis=-1) @ rot  # body coordinates
        rho = np.hypot(p[..., 0], p[..., 1])
        return _root_minus((rho - big) ** 2 + p[..., 2] ** 2, small)

    t = math.radians(tilt)
    half = big * math.sin(t) + small
    return _sample(
        "torus",
        level,
        half,
        2.0 * math.pi**2 * big * small**2,
        f"torus, radii {big:.3g} and {small:.3g} mm, axis tilted {tilt:g} degrees",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=4.0 * math.pi**2 * big * small,
        exact_distance=_unsigned(level),
    )


def bent_tube(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    bend: float = 0.3,
    radius: float = 0.09,
    angle: float = 110.0,
) -> Phantom:
    """A tube of radius ``radius`` along a circular arc of radius ``bend`` (fractions of
    the field of view) spanning ``angle`` degrees in the x-z plane, with flat ends.

    The arc's centre lies on the -x side; the arc is symmetric about z = 0, where the
    tube runs along the stack. Volume by Pappus: ``pi r^2 R theta``; area
    ``2 pi r R theta + 2 pi r^2``. Level: the larger of the ring's signed distance and
    ``rho sin(|phi| - theta / 2)``, the signed distance to the end planes.
    """
    fov = size * min(spacing)
    big, small = bend * fov, radius * fov
    half_angle = math.radians(angle) / 2
    if small >= big:
        raise ParameterError("the tube radius must be smaller than the bend radius")
    centre_x = -big * (1 + math.cos(half_angle)) / 2  # the arc's x range centred on 0
    # |phi| <= half_angle exactly where |phi| - (the next float above half_angle) < 0
    limit = float(np.nextafter(half_angle, np.inf))

    def level(x, y, z):
        u, w = x - centre_x, z
        rho = np.hypot(u, w)
        phi = np.arctan2(w, u)
        tube = _root_minus((rho - big) ** 2 + y**2, small)
        return np.maximum(tube, rho * np.sin(np.abs(phi) - limit))

    half = (big + small) * math.sin(half_angle)
    return _sample(
        "bent_tube",
        level,
        half,
        math.pi * small**2 * big * 2 * half_angle,
        f"tube of radius {small:.3g} mm along a {angle:g}-degree arc of radius {big:.3g} mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=2 * math.pi * small * big * 2 * half_angle + 2 * math.pi * small**2,
    )


def _two_disk_area(radius: float, distance: float) -> float:
    """Area of the union of two disks of ``radius`` whose centres are ``distance`` apart."""
    if distance >= 2 * radius:
        return 2 * math.pi * radius**2
    lens = 2 * radius**2 * math.acos(distance / (2 * radius)) - 0.5 * distance * math.sqrt(
        4 * radius**2 - distance**2
    )
    return 2 * math.pi * radius**2 - lens


def branching_tube(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    radius: float = 0.09,
    trunk: float = 0.25,
    branches: float = 0.35,
    spread: float = 0.6,
) -> Phantom:
    """A Y: a trunk of circular sections (radius ``radius``) below the fork, above it two
    branches whose circular sections move apart, ``spread`` mm sideways per mm up.

    Lengths are fractions of the field of view: the trunk is ``trunk`` long, the
    branches ``branches``. Every section is an exact disk or union of two disks, so by
    Cavalieri the volume is the trunk's ``pi r^2 h`` plus the integral over the
    branches' height of :func:`_two_disk_area`, evaluated by adaptive quadrature.
    The area has no closed form (``true_area`` is None). Level: the in-plane signed
    distance to the nearer branch's circle over ``sqrt(1 + spread^2)``, and the end
    planes.
    """
    fov = size * min(spacing)
    r = radius * fov
    low, high = trunk * fov, branches * fov
    fork = (low - high) / 2  # the Y's extent, trunk and branches, is centred on z = 0
    bottom = fork - low
    top = fork + high
    # z >= bottom and z <= top exactly where these signed distances are < 0
    below, above = float(np.nextafter(bottom, -np.inf)), float(np.nextafter(top, np.inf))
    lipschitz = math.sqrt(1 + spread**2)

    def level(x, y, z):
        offset = spread * np.clip(z - fork, 0.0, None)
        left = _root_minus((x + offset) ** 2 + y**2, r)
        right = _root_minus((x - offset) ** 2 + y**2, r)
        ends = np.maximum(below - z, z - above)
        return np.maximum(np.minimum(left, right) / lipschitz, ends)

    branch_volume, _ = integrate.quad(
        lambda h: _two_disk_area(r, 2 * spread * h), 0.0, high, points=[r / spread], limit=200
    )
    half = max(abs(bottom), abs(top))
    return _sample(
        "branching_tube",
        level,
        half,
        math.pi * r**2 * low + branch_volume,
        f"Y-shaped tube of radius {r:.3g} mm: trunk {low:.3g} mm, branches {high:.3g} mm "
        f"spreading {spread:g} mm/mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
    )


def touching_blobs(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    radius: float = 0.2,
    separation: float = 0.36,
) -> Phantom:
    """Two spheres of ``radius`` whose centres are ``separation`` apart along x
    (fractions of the field of view): with ``separation < 2 radius`` they overlap in
    the slices with ``|z| < sqrt(radius^2 - separation^2 / 4)`` and are apart in the
    others. Volume: two spheres minus the lens ``pi (4R + d)(2R - d)^2 / 12``; area:
    two spheres minus the caps inside each other, ``4 pi R^2 + 2 pi R d``. Level: the
    smaller of the two spheres' signed distances."""
    fov = size * min(spacing)
    big, d = radius * fov, separation * fov
    if not 0 < d < 2 * big:
        raise ParameterError("separation must be positive and below twice the radius")

    def level(x, y, z):
        a = _root_minus((x + d / 2) ** 2 + y**2 + z**2, big)
        b = _root_minus((x - d / 2) ** 2 + y**2 + z**2, big)
        return np.minimum(a, b)

    lens = math.pi * (4 * big + d) * (2 * big - d) ** 2 / 12
    return _sample(
        "touching_blobs",
        level,
        big,
        2 * 4.0 / 3.0 * math.pi * big**3 - lens,
        f"two spheres of radius {big:.3g} mm, centres {d:.3g} mm apart, joined for "
        f"|z| < {math.sqrt(big**2 - d**2 / 4):.3g} mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=4 * math.pi * big**2 + 2 * math.pi * big * d,
    )


def sphere(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    radius: float = 0.3,
) -> Phantom:
    """A ball of ``radius`` (a fraction of the field of view) in the middle of the stack.

    Level: the exact signed distance ``|p| - r``. Volume ``4/3 pi r^3``, area
    ``4 pi r^2``.
    """
    r = radius * size * min(spacing)
    if not r > 0:
        raise ParameterError(f"radius must be positive, got {radius!r}")

    def level(x, y, z):
        return np.sqrt(x**2 + y**2 + z**2) - r

    return _sample(
        "sphere",
        level,
        r,
        4.0 / 3.0 * math.pi * r**3,
        f"sphere of radius {r:.3g} mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=4.0 * math.pi * r**2,
        exact_distance=_unsigned(level),
    )


def straight_cylinder(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    radius: float = 0.23,
    height: float = 0.59,
) -> Phantom:
    """A capped cylinder of ``radius`` and ``height`` (fractions of the field of view)
    along the stacking axis: every slice through it is the same disk.

    The default height puts the flat ends within 0.01 mm of half-way between slices at
    the default sampling (48 pixels of 0.9 mm, 1.5 mm slices) and at 96 pixels of 0.45
    mm with 0.5 mm slices, so the slice count times the spacing is the height there.
    Level: the exact signed distance of the capped cylinder,
    ``min(max(d_r, d_z), 0) + hypot(max(d_r, 0), max(d_z, 0))`` with
    ``d_r = hypot(x, y) - r`` and ``d_z = |z| - h / 2``. Volume ``pi r^2 h``, area
    ``2 pi r h + 2 pi r^2``.
    """
    fov = size * min(spacing)
    r, h = radius * fov, height * fov
    if not (r > 0 and h > 0):
        raise ParameterError(f"radius and height must be positive, got {radius!r}, {height!r}")

    def level(x, y, z):
        d_r = np.hypot(x, y) - r
        d_z = np.abs(z) - h / 2
        outside = np.hypot(np.maximum(d_r, 0.0), np.maximum(d_z, 0.0))
        return np.minimum(np.maximum(d_r, d_z), 0.0) + outside

    return _sample(
        "straight_cylinder",
        level,
        h / 2,
        math.pi * r**2 * h,
        f"capped cylinder along the stack, radius {r:.3g} mm, height {h:.3g} mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=2 * math.pi * r * h + 2 * math.pi * r**2,
        exact_distance=_unsigned(level),
    )


def _slanted_cylinder_area(radius: float, height: float, slope: float) -> float:
    """Area of ``{(x - slope z)^2 + y^2 < r^2, |z| < h / 2}``: lateral part and two disks.

    The lateral surface ``(r cos t + slope z, r sin t, z)`` has the area element
    ``r sqrt(1 + slope^2 cos^2 t) dt dz``, which integrates to
    ``4 r h sqrt(1 + slope^2) E(slope^2 / (1 + slope^2))`` (complete elliptic integral
    of the second kind, parameter ``m``).
    """
    m = slope**2 / (1 + slope**2)
    lateral = 4 * radius * height * math.sqrt(1 + slope**2) * float(special.ellipe(m))
    return lateral + 2 * math.pi * radius**2


def _slanted_tube_distance(radius: float, height: float, slope: float, u: tuple) -> Level:
    """Exact distance to the surface of ``{|p_xy - slope z u| < r, |z| < h / 2}``.

    In the coordinates ``a`` (along the in-plane unit vector ``u``), ``b`` (across it)
    and ``z``, the side is ``(slope s + r cos t, r sin t, s)`` with ``|s| <= h / 2``. For
    a fixed ``t`` the squared distance is a quadratic in ``s``, minimised in closed form
    and clipped to the ends; what remains, a smooth function of ``t`` alone with at
    most two minima, is sampled at 256 angles and each of its two lowest sampled minima
    refined by golden-section search to ``1e-11`` rad. The ends are disks, at a closed
    form distance. The result is the smallest of the three, exact to about ``1e-9`` mm.
    """
    r, half = radius, height / 2
    angles = np.linspace(0.0, 2 * math.pi, 256, endpoint=False)
    width = angles[1]
    golden = (math.sqrt(5) - 1) / 2

    def side(t: np.ndarray, a: np.ndarray, b: np.ndarray, z: np.ndarray) -> np.ndarray:
        da = r * np.cos(t) - a  # s such that slope s + da is nearest to 0 and s to z
        s = np.clip((z - slope * da) / (1 + slope**2), -half, half)
        return (slope * s + da) ** 2 + (r * np.sin(t) - b) ** 2 + (s - z) ** 2

    def disk(a: np.ndarray, b: np.ndarray, z: np.ndarray, end: float) -> np.ndarray:
        rho = np.hypot(a - slope * end, b)
        return np.hypot(np.maximum(rho - r, 0.0), z - end)

    def lateral(a: np.ndarray, b: np.ndarray, z: np.ndarray) -> np.ndarray:
        a, b, z = a[:, None], b[:, None], z[:, None]
        values = side(angles[None, :], a, b, z)
        minima = (values <= np.roll(values, 1, axis=1)) & (values <= np.roll(values, -1, axis=1))
        lowest = np.argsort(np.where(minima, values, np.inf), axis=1)[:, :2]
        lo, hi = angles[lowest] - width, angles[lowest] + width
        for _ in range(50):  # golden section: the bracket shrinks to 2 width 0.618^50
            left, right = hi - golden * (hi - lo), lo + golden * (hi - lo)
            better = side(left, a, b, z) < side(right, a, b, z)
            hi = np.where(better, right, hi)
            lo = np.where(better, lo, left)
        return np.sqrt(side((lo + hi) / 2, a, b, z).min(axis=1))

    def distance(x, y, z):
        x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, z)))
        shape = x.shape
        x, y, z = x.reshape(-1), y.reshape(-1), z.reshape(-1)
        a, b = x * u[0] + y * u[1], y * u[0] - x * u[1]
        out = np.minimum(disk(a, b, z, half), disk(a, b, z, -half))
        for start in range(0, len(a), 4096):
            part = slice(start, start + 4096)
            out[part] = np.minimum(out[part], lateral(a[part], b[part], z[part]))
        return out.reshape(shape)

    return distance


def moving_disk(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    radius: float = 0.07,
    height: float = 0.243,
    tilt: float = 78.0,
    direction: float = 45.0,
) -> Phantom:
    """A slanted tube whose disk moves sideways by more than its diameter between slices.

    Every plane of the stack cuts a disk of ``radius`` (a fraction of the field of
    view); its centre moves ``tan(tilt)`` mm per mm along the stack, in the in-plane
    direction ``direction`` degrees from the x axis towards y, so the tube's axis is
    tilted ``tilt`` degrees from the stacking axis, like a vessel crossing the slices at
    a shallow angle. The ends are flat, in planes of the stack, ``height`` (a fraction
    of the field of view) apart. At the defaults the disk (6.05 mm across) moves
    ``1.5 tan(78 deg) = 7.06`` mm from one slice to the next, so the disks of two
    consecutive slices do not overlap, and the ends lie within 0.002 mm of half-way
    between slices at 1.5 and at 0.5 mm slices.

    Volume ``pi r^2 h`` (Cavalieri: every section is the same disk); area by
    :func:`_slanted_cylinder_area`; exact distance by :func:`_slanted_tube_distance`.
    Level: the in-plane signed distance to the circle
    divided by ``sqrt(1 + tan(tilt)^2)``, which makes it 1-Lipschitz, and ``|z| - h / 2``
    at the ends.
    """
    fov = size * min(spacing)
    r, h = radius * fov, height * fov
    if not (r > 0 and h > 0):
        raise ParameterError(f"radius and height must be positive, got {radius!r}, {height!r}")
    if not 0 <= tilt < 90:
        raise ParameterError(f"tilt must be in [0, 90) degrees, got {tilt!r}")
    slope = math.tan(math.radians(tilt))
    ux, uy = math.cos(math.radians(direction)), math.sin(math.radians(direction))
    lipschitz = math.sqrt(1 + slope**2)

    def level(x, y, z):
        side = _root_minus((x - slope * ux * z) ** 2 + (y - slope * uy * z) ** 2, r)
        return np.maximum(side / lipschitz, np.abs(z) - h / 2)

    return _sample(
        "moving_disk",
        level,
        h / 2,
        math.pi * r**2 * h,
        f"slanted tube of radius {r:.3g} mm and height {h:.3g} mm, moving {slope:.3g} mm "
        f"sideways per mm ({slope * slice_spacing:.3g} mm per slice)",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=_slanted_cylinder_area(r, h, slope),
        exact_distance=_slanted_tube_distance(r, h, slope, (ux, uy)),
    )


#: The ribs of :func:`rib_cage`, bottom to top on each side: (side: -1 for -x, +1 for
#: +x; tilt of the rib's plane against the slices, degrees; height of the arc's centre;
#: bend radius; span, degrees; tube radius). Lengths in mm at the design field of view
#: ``_RIB_FOV``, scaled with the field of view like every phantom's.
_RIBS = (
    (-1, 30.0, -31.75, 38.0, 110.0, 2.4),
    (-1, 37.0, -15.75, 40.0, 104.0, 3.6),
    (-1, 44.0, 0.25, 39.0, 112.0, 2.8),
    (-1, 51.0, 16.25, 36.0, 100.0, 3.2),
    (1, 33.0, -23.75, 39.0, 106.0, 3.0),
    (1, 40.0, -7.75, 37.0, 114.0, 2.3),
    (1, 47.0, 8.25, 40.0, 102.0, 3.8),
    (1, 54.0, 24.25, 35.0, 108.0, 2.6),
)
_RIB_FOV = 96.0


def _arc_points(side: float, tilt: float, height: float, bend: float, span: float, step: float):
    """Points every ``step`` (mm or less) along one rib's arc, in the phantom's frame."""
    count = max(2, int(math.ceil(bend * span / step)) + 1)
    psi = np.linspace(-span / 2, span / 2, count)
    return np.column_stack(
        [
            side * bend * np.cos(psi),
            bend * np.sin(psi) * math.cos(tilt),
            height + bend * np.sin(psi) * math.sin(tilt),
        ]
    )


def _check_ribs(ribs: list[tuple]) -> None:
    """Refuse ribs that are not tubes of a simple arc, or that touch one another.

    The arcs are sampled every ``0.01 r`` (``r`` the thinnest tube), so two tubes pass
    when they are at least ``0.005 r`` apart: the volume is then the sum of theirs.
    """
    thinnest = min(rib[5] for rib in ribs)
    for side, tilt, _, bend, span, radius in ribs:
        if side not in (-1, 1) or not 0 <= tilt < math.pi / 2:
            raise ParameterError(
                f"a rib's side must be -1 or 1 and its tilt in [0, 90) degrees, got {side}, "
                f"{math.degrees(tilt):g}"
            )
        if not (0 < radius < bend and 0 < span <= math.pi):
            raise ParameterError(
                "a rib needs 0 < tube radius < bend radius and a span in (0, 180] degrees, "
                f"got radius {radius:.3g} mm, bend {bend:.3g} mm, span {math.degrees(span):g}"
            )
    arcs = [_arc_points(*rib[:5], 0.01 * thinnest) for rib in ribs]
    for i, j in itertools.combinations(range(len(ribs)), 2):
        gap = float(cKDTree(arcs[j]).query(arcs[i])[0].min()) - ribs[i][5] - ribs[j][5]
        if gap <= 0:
            raise ParameterError(f"ribs {i} and {j} overlap (gap {gap:.3g} mm); move them apart")


def _rib_level(ribs: list[tuple]) -> Level:
    """The smaller of the ribs' signed distances: each ``|p - c| - r``, ``c`` the nearest
    point of its arc (the point at the polar angle of ``p`` in the rib's plane, clipped to
    the span)."""

    def level(x, y, z):
        out = None
        for side, tilt, height, bend, span, radius in ribs:
            c, s = math.cos(tilt), math.sin(tilt)
            u = side * x  # along the arc's middle, in its plane
            v = y * c + (z - height) * s  # in the plane, across the chest
            w = (z - height) * c - y * s  # normal to the plane
            angle = np.clip(np.arctan2(v, u), -span / 2, span / 2)
            square = (u - bend * np.cos(angle)) ** 2 + (v - bend * np.sin(angle)) ** 2 + w**2
            rib = _root_minus(square, radius)
            out = rib if out is None else np.minimum(out, rib)
        return out

    return level


def rib_cage(
    *,
    size: int = 96,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    ribs: tuple[tuple, ...] = _RIBS,
) -> Phantom:
    """Curved tubes round the stacking axis, each crossing the slices at its own angle.

    Each rib is a tube (radius ``r``) round a circular arc (radius ``R``, span
    ``theta``) with rounded (hemispherical) ends. The arc's centre is on the stacking
    axis at the rib's ``height``; its middle points along ``side`` x, and its plane is
    the x-y plane turned ``tilt`` about the x axis, so the rib's section in a slice is a
    blob that slides ``1 / tan(tilt)`` mm along y per mm up the stack. ``ribs`` holds
    one ``(side, tilt, height, R, theta, r)`` per rib, angles in degrees and lengths in
    mm at a 96 mm field of view (scaled with it). The default: 8 ribs, 4 a side, tilts
    30 to 54 degrees (each its own), tubes 4.6 to 7.6 mm thick at the 96 pixels of 1 mm
    of the surface study (0.9 of that at the default 0.9 mm columns), at least 3.4 mm
    apart (3.0 mm at 0.9 mm), so 8 separate bodies.

    Level: the smaller of the ribs' signed distances, ``|p - c| - r`` with ``c`` the
    nearest point of the arc; the exact signed distance of the union, since the tubes
    are apart and ``r < R``. Volume (Pappus, and a ball for the two ends):
    ``sum(pi r^2 R theta + 4/3 pi r^3)``; area ``sum(2 pi r R theta + 4 pi r^2)``.
    Ribs that touch are refused.
    """
    _check_sampling(size, spacing, slice_spacing)
    scale = size * min(spacing) / _RIB_FOV
    if not ribs:
        raise ParameterError("the rib cage needs at least one rib")
    tubes = [
        (side, math.radians(tilt), height * scale, bend * scale, math.radians(span), r * scale)
        for side, tilt, height, bend, span, r in ribs
    ]
    _check_ribs(tubes)
    level = _rib_level(tubes)
    half = max(
        abs(height) + bend * math.sin(span / 2) * math.sin(tilt) + r
        for _, tilt, height, bend, span, r in tubes
    )
    volume = sum(
        math.pi * r**2 * bend * span + 4 / 3 * math.pi * r**3 for *_, bend, span, r in tubes
    )
    area = sum(2 * math.pi * r * bend * span + 4 * math.pi * r**2 for *_, bend, span, r in tubes)
    radii = [t[5] for t in tubes]
    return _sample(
        "rib_cage",
        level,
        half,
        volume,
        f"{len(tubes)} curved tubes of radius {min(radii):.3g} to {max(radii):.3g} mm, "
        f"tilted {min(ribs, key=lambda r: r[1])[1]:g} to {max(ribs, key=lambda r: r[1])[1]:g} "
        "degrees against the slices",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
        true_area=area,
        exact_distance=_unsigned(level),
        bodies=len(tubes),
    )


#: The vessels of :func:`vessel_tree`: (start, end, radius), mm at ``_TREE_FOV``.
_VESSELS = (
    ((-13.0, -6.0, -28.6), (-8.0, -2.0, -8.0), 2.9),  # trunk
    ((-8.0, -2.0, -8.0), (-1.0, 2.0, 6.0), 2.6),  # trunk, on after a bend
    ((-8.0, -2.0, -8.0), (7.0, -9.0, 0.0), 2.0),  # branch A, 64 degrees off the stack
    ((7.0, -9.0, 0.0), (14.0, -15.0, 8.8), 1.7),  # A's end: top at 10.5
    ((-1.0, 2.0, 6.0), (-14.0, 9.0, 17.7), 1.8),  # branch B: top at 19.5
    ((-1.0, 2.0, 6.0), (5.0, 8.0, 15.0), 2.2),  # branch C
    ((5.0, 8.0, 15.0), (13.0, 3.0, 19.8), 1.7),  # C's first end: top at 21.5
    ((5.0, 8.0, 15.0), (2.0, 15.0, 28.8), 1.7),  # C's second end: top at 30.5
)
_TREE_FOV = 48.0
#: Step of the overlap quadrature in :func:`_capsule_overlap`, in units of the thinnest
#: radius (module docstring: its error).
_OVERLAP_STEP = 0.04


def _cylinder_chord(a, axis: np.ndarray, radius: float, x: np.ndarray, y: np.ndarray):
    """Heights ``t0 < t1`` where the vertical lines through ``(x, y)`` cross the cylinder
    of ``radius`` round the segment from ``a`` along ``axis``, between its end planes,
    and whether they do.

    With ``tau`` the height above ``a``, the squared distance to the axis line is the
    quadratic ``(1 - u_z^2) tau^2 - 2 s0 u_z tau + (w^2 - s0^2)``, ``w`` the offset from
    ``a`` in the plane and ``s0 = w . u``; the end planes bound ``s0 + tau u_z`` to
    ``[0, length]``.
    """
    length = float(np.linalg.norm(axis))
    u = axis / length
    wx, wy = x - a[0], y - a[1]
    s0 = wx * u[0] + wy * u[1]
    rest = wx**2 + wy**2 - s0**2 - radius**2
    steep = 1.0 - u[2] ** 2
    if steep < 1e-12:  # along the stack: the whole slab or nothing
        t0 = np.full(len(x), min(0.0, length * u[2]))
        return a[2] + t0, a[2] + np.full(len(x), max(0.0, length * u[2])), rest < 0
    disc = (s0 * u[2]) ** 2 - steep * rest  # a quarter of the discriminant
    root = np.sqrt(np.maximum(disc, 0.0))
    t0, t1 = (s0 * u[2] - root) / steep, (s0 * u[2] + root) / steep
    if abs(u[2]) > 1e-12:
        ends = (-s0 / u[2], (length - s0) / u[2])
        low, high = ends if u[2] > 0 else ends[::-1]
        t0, t1 = np.maximum(t0, low), np.minimum(t1, high)
        hit = (disc > 0) & (t1 > t0)
    else:  # across the stack: the slab is a band of lines
        hit = (disc > 0) & (s0 >= 0) & (s0 <= length)
    return a[2] + t0, a[2] + t1, hit


def _capsule_chords(capsules: list[tuple], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(N, C, 2)``: where the vertical lines through ``(x, y)`` enter and leave each
    capsule (``(inf, -inf)`` where they miss it).

    A capsule is convex, so a line meets it in one interval: the hull of where it meets
    the two end balls and the cylinder between the end planes.
    """
    out = np.empty((len(x), len(capsules), 2))
    for k, (a, b, r) in enumerate(capsules):
        lo = np.full(len(x), np.inf)
        hi = np.full(len(x), -np.inf)
        pieces = [_cylinder_chord(a, np.subtract(b, a), r, x, y)]
        for centre in (a, b):
            room = r**2 - (x - centre[0]) ** 2 - (y - centre[1]) ** 2
            half = np.sqrt(np.maximum(room, 0.0))
            pieces.append((centre[2] - half, centre[2] + half, room > 0))
        for t0, t1, hit in pieces:
            lo = np.where(hit, np.minimum(lo, t0), lo)
            hi = np.where(hit, np.maximum(hi, t1), hi)
        out[:, k, 0], out[:, k, 1] = lo, hi
    return out


def _union_length(chords: np.ndarray) -> np.ndarray:
    """``(N,)``: length of the union of each row's intervals ``chords`` ``(N, C, 2)``."""
    order = np.argsort(chords[..., 0], axis=1)
    lo = np.take_along_axis(chords[..., 0], order, axis=1)
    hi = np.take_along_axis(chords[..., 1], order, axis=1)
    reach = np.maximum.accumulate(hi, axis=1)  # the union's end so far
    before = np.concatenate([np.full((len(lo), 1), -np.inf), reach[:, :-1]], axis=1)
    with np.errstate(invalid="ignore"):  # a missed capsule: -inf - inf
        new = hi - np.maximum(lo, before)
    return np.where(np.isfinite(new) & (new > 0), new, 0.0).sum(axis=1)


def _capsule_overlap(capsules: list[tuple], step: float) -> float:
    """Volume counted twice or more by the capsules' sum: ``iint (sum L_i - L) dx dy``.

    ``L_i`` is the length of the vertical chord through capsule ``i``, ``L`` that of the
    union; the integrand is zero except over overlaps, which lie in the boxes common to
    two capsules, so the midpoint rule runs on a lattice of ``step`` over those boxes
    alone (each lattice point once).
    """
    boxes = [
        (np.minimum(a, b) - r, np.maximum(a, b) + r)
        for a, b, r in ((np.asarray(a, float), np.asarray(b, float), r) for a, b, r in capsules)
    ]
    lo = np.min([box[0] for box in boxes], axis=0)
    hi = np.max([box[1] for box in boxes], axis=0)
    count = np.ceil((hi[:2] - lo[:2]) / step).astype(int)
    selected = np.zeros(tuple(count), dtype=bool)
    for i, j in itertools.combinations(range(len(boxes)), 2):
        low, high = np.maximum(boxes[i][0], boxes[j][0]), np.minimum(boxes[i][1], boxes[j][1])
        if np.any(low >= high):
            continue
        first = np.floor((low[:2] - lo[:2]) / step).astype(int)
        last = np.ceil((high[:2] - lo[:2]) / step).astype(int)
        selected[first[0] : last[0], first[1] : last[1]] = True
    ix, iy = np.nonzero(selected)
    total = 0.0
    for start in range(0, len(ix), 200_000):
        x = lo[0] + (ix[start : start + 200_000] + 0.5) * step
        y = lo[1] + (iy[start : start + 200_000] + 0.5) * step
        chords = _capsule_chords(capsules, x, y)
        each = np.clip(chords[..., 1] - chords[..., 0], 0.0, None).sum(axis=1)
        total += float((each - _union_length(chords)).sum())
    return total * step**2


def _capsule_level(capsules: list[tuple]) -> Level:
    """The smaller of the capsules' signed distances ``|p - c| - r``, ``c`` the nearest
    point of the axis segment."""

    def level(x, y, z):
        out = None
        for a, b, radius in capsules:
            axis = np.subtract(b, a)
            t = ((x - a[0]) * axis[0] + (y - a[1]) * axis[1] + (z - a[2]) * axis[2]) / (axis @ axis)
            t = np.clip(t, 0.0, 1.0)
            square = (
                (x - a[0] - t * axis[0]) ** 2
                + (y - a[1] - t * axis[1]) ** 2
                + (z - a[2] - t * axis[2]) ** 2
            )
            vessel = _root_minus(square, radius)
            out = vessel if out is None else np.minimum(out, vessel)
        return out

    return level


def vessel_tree(
    *,
    size: int = 48,
    spacing: tuple[float, float] = DEFAULT_SPACING,
    slice_spacing: float = DEFAULT_SLICE_SPACING,
    vessels: tuple[tuple, ...] = _VESSELS,
) -> Phantom:
    """A trunk with branches, oblique to the stack, whose ends lie between slices.

    The vessels are capsules (a cylinder round a straight segment, rounded ends), one
    ``(start, end, r)`` each in ``vessels``, lengths in mm at a 48 mm field of view
    (scaled with it). The default: a trunk (radius 2.9 then 2.6 mm, bent at z = -8) that
    gives off branch A (64 degrees from the stacking axis) and splits into B and C,
    which splits again: four ends, radii 1.7 to 2.2 mm, at the 48 pixels of 1 mm of the
    surface study (0.9 of that at the default 0.9 mm columns). There the slices are
    1 mm apart at ``z = -32 ... 32`` and the ends' tops are at ``z = 10.5, 19.5, 21.5,
    30.5``: between two slices of every 2nd, 4th and 8th slice kept (2.5, 3.5, 1.5 and
    2.5 mm above a kept slice at K = 4; 2.5, 3.5, 5.5, 6.5 mm at K = 8), half-way
    between slices at K = 1.

    Level: the smaller of the capsules' signed distances (exact outside, a lower bound
    of the distance inside where capsules overlap). Volume: the capsules'
    ``pi r^2 l + 4/3 pi r^3``, minus what their overlaps count twice
    (:func:`_capsule_overlap`: the exact chords along the stack, integrated by the
    midpoint rule; module docstring). The area has no closed form (``true_area`` is
    None): distances go to the reference surface.
    """
    _check_sampling(size, spacing, slice_spacing)
    scale = size * min(spacing) / _TREE_FOV
    if not vessels:
        raise ParameterError("the vessel tree needs at least one vessel")
    capsules = []
    for start, end, radius in vessels:
        a, b = np.asarray(start, float) * scale, np.asarray(end, float) * scale
        if a.shape != (3,) or b.shape != (3,) or not radius > 0 or np.allclose(a, b):
            raise ParameterError(
                f"a vessel needs two distinct (x, y, z) ends and a positive radius, got "
                f"{start}, {end}, {radius!r}"
            )
        capsules.append((a, b, float(radius) * scale))
    thinnest = min(c[2] for c in capsules)
    overlap = _capsule_overlap(capsules, _OVERLAP_STEP * thinnest)
    volume = sum(
        math.pi * r**2 * np.linalg.norm(b - a) + 4 / 3 * math.pi * r**3 for a, b, r in capsules
    )
    half = max(max(abs(a[2]), abs(b[2])) + r for a, b, r in capsules)
    return _sample(
        "vessel_tree",
        _capsule_level(capsules),
        half,
        float(volume) - overlap,
        f"tree of {len(capsules)} capsules of radius {thinnest:.3g} to "
        f"{max(c[2] for c in capsules):.3g} mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
    )


#: Every phantom by name.
PHANTOMS: dict[str, Callable[..., Phantom]] = {
    "oblique_ellipsoid": oblique_ellipsoid,
    "torus": torus,
    "bent_tube": bent_tube,
    "branching_tube": branching_tube,
    "touching_blobs": touching_blobs,
    "sphere": sphere,
    "straight_cylinder": straight_cylinder,
    "moving_disk": moving_disk,
    "rib_cage": rib_cage,
    "vessel_tree": vessel_tree,
}


def make_phantom(name: str, **options) -> Phantom:
    """The phantom ``name`` (a key of :data:`PHANTOMS`) with ``options``."""
    if name not in PHANTOMS:
        raise ParameterError(f"unknown phantom {name!r}; choose one of {', '.join(PHANTOMS)}")
    return PHANTOMS[name](**options)
