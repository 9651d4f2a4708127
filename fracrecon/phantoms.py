"""Ground-truth shapes made by code, for tests and the accuracy study.

Every phantom is an exact solid described in mm, sampled at pixel centres of a stack of
``size x size`` slices: pixel ``(row y, column x)`` of slice ``k`` is inside when the
point ``(x dx, y dy, k dz)`` (shifted so the shape sits in the middle of the field of
view) is inside the solid. The shapes scale with the field of view ``L = size * dx``
(``size * dy`` for rows), and the slices cover the shape's extent along the stack with
one empty slice beyond each end, so every slice spacing gives a closed object. The
spacing is anisotropic by default (``1.0 x 0.9 mm`` pixels, ``1.5 mm`` slices).

Each phantom knows its analytic volume, in mm^3, to check the sampling against.

========================  ==================================================  ======================
name                      what it tests                                        volume
========================  ==================================================  ======================
``oblique_ellipsoid``     an ellipsoid turned about two axes: sections drift    ``4/3 pi a b c``
                          and turn from slice to slice
``torus``                 a ring tilted 35 degrees: a hole that opens and       ``2 pi^2 R r^2``
                          closes between slices
``bent_tube``             a tube along a circular arc (flat ends): sections     ``pi r^2 R theta``
                          that move sideways and stretch                        (Pappus)
``branching_tube``        a trunk splitting into two branches (a Y): one        trunk + the integral
                          region becomes two between slices                     of the exact section
``touching_blobs``        two overlapping spheres: joined in the middle         two spheres minus
                          slices, apart in the others                           their lens
========================  ==================================================  ======================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import integrate

from .errors import ParameterError
from .stack import SliceStack

__all__ = [
    "PHANTOMS",
    "Phantom",
    "make_phantom",
    "oblique_ellipsoid",
    "torus",
    "bent_tube",
    "branching_tube",
    "touching_blobs",
]

#: Default in-plane pixel spacing (dy, dx) and slice spacing, mm.
DEFAULT_SPACING = (1.0, 0.9)
DEFAULT_SLICE_SPACING = 1.5

Inside = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Phantom:
    """A sampled ground-truth shape.

    Attributes
    ----------
    name : str
    stack : SliceStack
        ``images`` is the (Z, Y, X) uint8 mask (1 inside), with the phantom's geometry.
    volume : float
        Analytic volume of the solid, mm^3.
    description : str
    """

    name: str
    stack: SliceStack = field(repr=False)
    volume: float
    description: str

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


def _rotation(about_x: float, about_y: float) -> np.ndarray:
    """Rotation by ``about_x`` then ``about_y`` (degrees); columns are the body axes."""
    a, b = math.radians(about_x), math.radians(about_y)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    return ry @ rx


def _sample(
    name: str,
    inside: Inside,
    half_height: float,
    volume: float,
    description: str,
    *,
    size: int,
    spacing: tuple[float, float],
    slice_spacing: float,
) -> Phantom:
    """Sample ``inside(x, y, z)`` (mm, centred on the origin) on a stack of slices.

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
    mask = inside(xx, yy, zz).astype(np.uint8)
    stack = SliceStack(
        images=mask,
        positions=z - z[0],
        spacing=(dy, dx),
        origin=np.array([x[0], y[0], z[0]]),
        sources=tuple(f"{name}[{k}]" for k in range(count)),
    )
    return Phantom(name=name, stack=stack, volume=float(volume), description=description)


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
    ``about_x`` then ``about_y`` degrees."""
    fov = size * min(spacing)
    a, b, c = (f * fov for f in axes)
    rot = _rotation(about_x, about_y)
    inv = np.diag([1 / a**2, 1 / b**2, 1 / c**2])
    quad = rot @ inv @ rot.T  # x^T Q x < 1

    def inside(x, y, z):
        p = np.stack([x, y, z], axis=-1)
        return np.einsum("...i,ij,...j->...", p, quad, p) < 1.0

    # half extent along z of the ellipsoid x^T Q x = 1 is sqrt((Q^-1)_zz)
    half = math.sqrt(np.linalg.inv(quad)[2, 2])
    return _sample(
        "oblique_ellipsoid",
        inside,
        half,
        4.0 / 3.0 * math.pi * a * b * c,
        f"ellipsoid, semi-axes {a:.3g}, {b:.3g}, {c:.3g} mm, turned {about_x:g} and "
        f"{about_y:g} degrees",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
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
    view) whose axis is tilted ``tilt`` degrees from the stacking axis."""
    fov = size * min(spacing)
    big, small = major * fov, minor * fov
    rot = _rotation(tilt, 0.0)

    def inside(x, y, z):
        p = np.stack([x, y, z], axis=-1) @ rot  # body coordinates
        rho = np.hypot(p[..., 0], p[..., 1])
        return (rho - big) ** 2 + p[..., 2] ** 2 < small**2

    t = math.radians(tilt)
    half = big * math.sin(t) + small
    return _sample(
        "torus",
        inside,
        half,
        2.0 * math.pi**2 * big * small**2,
        f"torus, radii {big:.3g} and {small:.3g} mm, axis tilted {tilt:g} degrees",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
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
    tube runs along the stack. Volume by Pappus: ``pi r^2 R theta``.
    """
    fov = size * min(spacing)
    big, small = bend * fov, radius * fov
    half_angle = math.radians(angle) / 2
    if small >= big:
        raise ParameterError("the tube radius must be smaller than the bend radius")
    centre_x = -big * (1 + math.cos(half_angle)) / 2  # the arc's x range centred on 0

    def inside(x, y, z):
        u, w = x - centre_x, z
        rho = np.hypot(u, w)
        phi = np.arctan2(w, u)
        return ((rho - big) ** 2 + y**2 < small**2) & (np.abs(phi) <= half_angle)

    half = (big + small) * math.sin(half_angle)
    return _sample(
        "bent_tube",
        inside,
        half,
        math.pi * small**2 * big * 2 * half_angle,
        f"tube of radius {small:.3g} mm along a {angle:g}-degree arc of radius {big:.3g} mm",
        size=size,
        spacing=spacing,
        slice_spacing=slice_spacing,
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
    """
    fov = size * min(spacing)
    r = radius * fov
    low, high = trunk * fov, branches * fov
    fork = (low - high) / 2  # the Y's extent, trunk and branches, is centred on z = 0
    bottom = fork - low
    top = fork + high

    def inside(x, y, z):
        offset = spread * np.clip(z - fork, 0.0, None)
        left = (x + offset) ** 2 + y**2 < r**2
        right = (x - offset) ** 2 + y**2 < r**2
        return (left | right) & (z >= bottom) & (z <= top)

    branch_volume, _ = integrate.quad(
        lambda h: _two_disk_area(r, 2 * spread * h), 0.0, high, points=[r / spread], limit=200
    )
    half = max(abs(bottom), abs(top))
    return _sample(
        "branching_tube",
        inside,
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
    others. Volume: two spheres minus the lens ``pi (4R + d)(2R - d)^2 / 12``."""
    fov = size * min(spacing)
    big, d = radius * fov, separation * fov
    if not 0 < d < 2 * big:
        raise ParameterError("separation must be positive and below twice the radius")

    def inside(x, y, z):
        a = (x + d / 2) ** 2 + y**2 + z**2 < big**2
        b = (x - d / 2) ** 2 + y**2 + z**2 < big**2
        return a | b

    lens = math.pi * (4 * big + d) * (2 * big - d) ** 2 / 12
    return _sample(
        "touching_blobs",
        inside,
        big,
        2 * 4.0 / 3.0 * math.pi * big**3 - lens,
        f"two spheres of radius {big:.3g} mm, centres {d:.3g} mm apart, joined for "
        f"|z| < {math.sqrt(big**2 - d**2 / 4):.3g} mm",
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
}


def make_phantom(name: str, **options) -> Phantom:
    """The phantom ``name`` (a key of :data:`PHANTOMS`) with ``options``."""
    if name not in PHANTOMS:
        raise ParameterError(f"unknown phantom {name!r}; choose one of {', '.join(PHANTOMS)}")
    return PHANTOMS[name](**options)
