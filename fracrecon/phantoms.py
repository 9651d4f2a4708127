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
                       by more than its diameter from slice to slice      (Cavalieri)
====================== ================================================= ======================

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

Square roots are written as ``(Q - r^2) / (sqrt(Q) + r)``, which is ``sqrt(Q) - r``
with the sign of ``Q - r^2`` exactly, so ``level < 0`` gives the very masks of the
former ``Q < r^2`` tests.

Distance to the true surface
----------------------------
:meth:`Phantom.truth_distance` is the exact ``|level|`` where the level is a signed
distance (``level_is_distance``). For the others it is the distance to a **reference
surface**: the marching-cubes surface of the level function on a cubic grid of step
``REFERENCE_STEP = 0.2`` mm (:meth:`Phantom.reference_surface`), a triangle mesh whose
exact point-to-triangle distance is taken on the triangles near each query point. How
far that reference is from the true surface was measured against the exact distance
(points within 3 mm of the surface, default 48-pixel phantoms, 0.2 mm step):

- on the **sphere** (smooth, radius 12.96 mm) the reference distance differs from the
  exact one by at most 0.0006 mm (RMS 0.0002 mm), 0.3% of the step;
  ``REFERENCE_TOLERANCE = 0.002`` mm is the bound the tests hold it to.
- on the **straight cylinder** (a sharp 90-degree rim) by at most 0.04 mm, and that
  only within about one step of the rim, where marching cubes cuts the edge (RMS
  0.003 mm); ``REFERENCE_EDGE_TOLERANCE = 0.05`` mm.

The faceting error of a smooth part shrinks as ``step^2 / radius``, the cut at a sharp
edge as ``step``. The phantoms whose reference is used have sharp edges where their
flat ends meet the tube (``bent_tube``, ``branching_tube``, ``moving_disk``) or a crease
where two parts meet (``touching_blobs``, the fork of ``branching_tube``): there the
edge tolerance holds, elsewhere the smooth one.
"""

from __future__ import annotations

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
]

logger = logging.getLogger(__name__)

#: Default in-plane pixel spacing (dy, dx) and slice spacing, mm.
DEFAULT_SPACING = (1.0, 0.9)
DEFAULT_SLICE_SPACING = 1.5

#: Grid step of the marching-cubes reference surface, mm.
REFERENCE_STEP = 0.2
#: Largest difference between the reference and the exact distance on smooth parts, mm
#: (measured on the sphere at ``REFERENCE_STEP``: 0.0006 mm; see the module docstring).
REFERENCE_TOLERANCE = 0.002
#: The same within about one step of a sharp edge, mm (measured on the straight
#: cylinder's rim: 0.04 mm).
REFERENCE_EDGE_TOLERANCE = 0.05

_COARSE = 5  # coarse scan step for the reference's bounding box, in reference steps
_MAX_REFERENCE_POINTS = 30_000_000  # grid points of the reference, about 120 MB float32
_NEIGHBOURS = 4  # reference triangles checked per query point

#: ``level(x, y, z)``: mm in the phantom's frame -> level (mm), elementwise.
Level = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class _Reference:
    """A reference surface in the phantom's frame and the index to query it."""

    vertices: np.ndarray
    faces: np.ndarray
    step: float
    samples: cKDTree
    owners: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Exact distance from frame points to the triangles of their nearest samples."""
        from trimesh.triangles import closest_point

        k = min(_NEIGHBOURS, self.samples.n)
        _, index = self.samples.query(points, k=k)
        index = np.asarray(index).reshape(len(points), k)
        triangles = self.vertices[self.faces]
        best = np.full(len(points), np.inf)
        for column in range(k):
            faces = self.owners[index[:, column]]
            closest = closest_point(triangles[faces], points)
            best = np.minimum(best, np.linalg.norm(closest - points, axis=1))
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
        integrals included); None for ``branching_tube``.
    level_is_distance : bool
        The level is the exact signed distance, so :meth:`truth_distance` is
        ``|level|``; otherwise it is the distance to the reference surface.
    """

    name: str
    stack: SliceStack = field(repr=False)
    volume: float
    description: str
    level: Level = field(repr=False, compare=False)
    centre: np.ndarray = field(repr=False, compare=False)
    true_area: float | None = None
    level_is_distance: bool = False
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
            ``|level|`` where the level is the exact signed distance
            (``level_is_distance``); otherwise :meth:`reference_distance`, within
            ``REFERENCE_TOLERANCE`` of the exact distance on smooth parts and
            ``REFERENCE_EDGE_TOLERANCE`` near sharp edges (module docstring).
        """
        if self.level_is_distance:
            return np.abs(self.level_at(points))
        return self.reference_distance(points, step=step)

    def reference_distance(self, points: np.ndarray, *, step: float | None = None) -> np.ndarray:
        """Distance (mm) from world points ``(N, 3)`` to the reference surface.

        The exact point-to-triangle distance to the reference mesh
        (:meth:`reference_surface`), taken over the triangles of the 4 samples nearest to
        each point (samples every ``step`` on the mesh). Used by :meth:`truth_distance`
        where no closed form exists; available for every phantom so that it can be
        checked against the closed form.
        """
        q = self.to_frame(points)
        return self._reference(step).distance(q)

    def reference_surface(self, *, step: float | None = None) -> trimesh.Trimesh:
        """The marching-cubes surface of the level function, in world mm.

        Parameters
        ----------
        step : float, optional
            Cubic grid step, mm; default ``REFERENCE_STEP``, made coarser (and logged)
            if the grid around the shape would exceed 3e7 points.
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

    from .compare import surface_samples

    explicit = step is not None
    step = float(REFERENCE_STEP if step is None else step)
    if not (math.isfinite(step) and step > 0):
        raise ParameterError(f"the reference step must be a positive number of mm, got {step!r}")
    lo, hi = field
    coarse = _COARSE * step
    axes = [np.arange(a, b + coarse / 2, coarse) for a, b in zip(lo, hi)]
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

    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    samples, owners = surface_samples(mesh, step)
    return _Reference(
        vertices=vertices, faces=faces, step=step, samples=cKDTree(samples), owners=owners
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
    level_is_distance: bool = False,
) -> Phantom:
    """Sample ``level(x, y, z) < 0`` (mm, centred on the origin) on a stack of slices.

    The slices run from below ``-half_height`` to above ``+half_height``, with one
    empty slice beyond each end of the shape.
    """
    if not isinstance(size, int) or size < 8:
        raise ParameterError(f"size must be an integer >= 8 pixels, got {size!r}")
    dy, dx = (float(v) for v in spacing)
    if not (dy > 0 and dx > 0 and slice_spacing > 0):
        raise ParameterError(
            f"spacing and slice_spacing must be positive, got {spacing}, {slice_spacing}"
        )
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
        level_is_distance=level_is_distance,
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
        level_is_distance=True,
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
        level_is_distance=True,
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
        level_is_distance=True,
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
    :func:`_slanted_cylinder_area`. Level: the in-plane signed distance to the circle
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
}


def make_phantom(name: str, **options) -> Phantom:
    """The phantom ``name`` (a key of :data:`PHANTOMS`) with ``options``."""
    if name not in PHANTOMS:
        raise ParameterError(f"unknown phantom {name!r}; choose one of {', '.join(PHANTOMS)}")
    return PHANTOMS[name](**options)
