"""The field a reconstruction is meshed from: every plane as a signed distance.

The planes of a stitched phase do not share one interface profile. A slice plane holds
its mask's signed distance through the wide profile ``tanh(d h / (sqrt(2) eps))``
(:func:`fracrecon.solver.slice_phase`); a plane the flow solved holds the flow's own,
much sharper interface (a fraction of a cell at the default s = 0.5). Marching cubes
places a vertex on an edge between two planes by linear interpolation of their values,
so two profiles of different widths put it closer to the sharper plane than the surface
is, and a sharp plane's zero level is pinned to its pixel edges.

:func:`distance_field` gives every plane the same profile before meshing:

1. ``psi = atanh(phase)`` undoes a tanh profile, whatever its width; where the phase is
   not saturated (``|phase| < BAND``) the signed distance in pixels is
   ``psi / |grad psi|`` (central differences): exact for a tanh profile of a straight
   contour at any sub-pixel position, first order in the contour's curvature.
2. Elsewhere, and where that estimate is not within half a pixel of it, the Euclidean
   distance of the plane's inside (:func:`fracrecon.baselines.signed_distance`, zero
   halfway between boundary pixels).
3. The distance ``d`` becomes ``tanh(d / DISTANCE_SCALE)``: the same near-linear
   profile on every plane, bounded, with the phase's sign. A plane with no zero level
   (all outside, beyond the end of a shape) keeps its phase, which says how near it
   comes to the shape.

The inside (``phase > 0``) of every plane is unchanged, so the mesh's topology in each
plane is the phase's. A reconstruction replaces only the planes that need it
(:meth:`fracrecon.pipeline.Reconstruction.to_mesh`): those the flow or a baseline
filled. Its slice planes, and the planes of a gap that kept its start (``--ends
start``), hold a blend of signed distances through the slice profile already, which
carries along the stack what an in-plane distance cannot (near a cap, on a surface
nearly parallel to the slices); docs/surface-study.md measures it ("meshed from the
phase" rows).
"""

from __future__ import annotations

import numpy as np

from .baselines import signed_distance
from .errors import ParameterError

__all__ = [
    "ANCHOR",
    "DISTANCE_SCALE",
    "MESH_FIELDS",
    "anchor_planes",
    "moved_across",
    "check_mesh_field",
    "distance_field",
    "plane_distance",
]

#: What a reconstruction is meshed from: ``'distance'`` (:func:`distance_field`),
#: ``'anchored'`` (that field held to the start's own surface wherever the flow moved it
#: by less than :data:`ANCHOR` pixels, :func:`anchor_planes`) or ``'phase'`` (the phase
#: itself, as the paper does).
MESH_FIELDS = ("distance", "anchored", "phase")

#: Pixels: ``'anchored'`` keeps the start's surface where the flow moved a voxel centre
#: across it from less than this far. On the MNI white matter (1 mm, kept every 2nd or
#: 4th slice) every voxel the flow moves across the start's surface lies within half a
#: pixel of it; the flow's contour there is pinned to the pixel grid (docs/method.md).
ANCHOR = 0.5

#: Pixels: the field is ``tanh(d / DISTANCE_SCALE)``, nearly linear within 2 pixels of
#: the surface (it is the slice profile of the default 0.75-cell interface at s = 0.5).
DISTANCE_SCALE = 3.7

#: ``|phase|`` below this counts as resolved: its ``atanh`` carries the sub-pixel place.
BAND = 0.98

_CLIP = 1.0 - 1e-6  # atanh(1 - 1e-6) = 7.25: no infinity for a saturated +-1


def check_mesh_field(field: str) -> str:
    """``field`` when it is one of :data:`MESH_FIELDS`, else a ParameterError naming them."""
    if field not in MESH_FIELDS:
        raise ParameterError(f"mesh_field must be one of {', '.join(MESH_FIELDS)}, got {field!r}")
    return field


def plane_distance(phase: np.ndarray) -> np.ndarray | None:
    """Signed distance in pixels (positive inside) of one plane's zero level.

    Parameters
    ----------
    phase : (Y, X) ndarray
        Phase of one plane, > 0 inside.

    Returns
    -------
    (Y, X) ndarray of float64, or None
        None when the plane is all inside or all outside (it has no zero level).
    """
    phase = np.asarray(phase, dtype=np.float64)
    inside = phase > 0
    if not inside.any() or inside.all():
        return None
    distance = signed_distance(inside)
    psi = np.arctanh(np.clip(phase, -_CLIP, _CLIP))
    gy, gx = np.gradient(psi)
    slope = np.hypot(gy, gx)
    band = (np.abs(phase) < BAND) & (slope > 1e-6)
    estimate = np.zeros_like(distance)
    np.divide(psi, slope, out=estimate, where=band)
    band &= np.abs(estimate) < np.abs(distance) + 0.5
    distance[band] = estimate[band]
    return distance


def distance_field(phase: np.ndarray, planes: np.ndarray | None = None) -> np.ndarray:
    """``phase`` with planes replaced by ``tanh(plane_distance / DISTANCE_SCALE)``.

    Parameters
    ----------
    phase : (P, Y, X) ndarray
        Stitched phase, > 0 inside.
    planes : (P,) bool ndarray, optional
        The planes to replace (default every one); the others are copied as they are.

    Returns
    -------
    (P, Y, X) ndarray of float32
        The interior of an array with a border of -1 (what
        :func:`fracrecon.mesh.phase_to_mesh` takes as its padding, so it makes no copy).
        A plane that is all inside or all outside keeps its phase: it has no contour
        to measure from, and its phase says how near it comes to having one.
    """
    phase = np.asarray(phase)
    if phase.ndim != 3:
        raise ParameterError(f"distance_field needs a (P, Y, X) phase, got shape {phase.shape}")
    p, y, x = phase.shape
    planes = np.ones(p, bool) if planes is None else np.asarray(planes, dtype=bool)
    if planes.shape != (p,):
        raise ParameterError(f"planes must be one bool per plane ({p}), got {planes.shape}")
    padded = np.full((p + 2, y + 2, x + 2), -1.0, dtype=np.float32)
    field = padded[1:-1, 1:-1, 1:-1]
    for k in range(p):  # plane by plane: one float64 plane at a time
        distance = plane_distance(phase[k]) if planes[k] else None
        field[k] = phase[k] if distance is None else np.tanh(distance / DISTANCE_SCALE)
    return field


def moved_across(phase: np.ndarray, start_distance: np.ndarray) -> np.ndarray:
    """Where the flow put a voxel on the other side of the start's surface from
    :data:`ANCHOR` pixels or more (bool, the shape of ``phase``).

    Parameters
    ----------
    phase : (K, Y, X) ndarray
        The flow's phase on a gap's inner planes (> 0 inside).
    start_distance : (K, Y, X) ndarray
        The start's signed distance there, in pixels (> 0 inside).
    """
    return ((phase > 0) != (start_distance > 0)) & (np.abs(start_distance) >= ANCHOR)


def anchor_planes(field: np.ndarray, start_distance: np.ndarray, moved: np.ndarray) -> None:
    """Hold a gap's mesh field to its start where the flow moved the surface only a little.

    Parameters
    ----------
    field : (K, Y, X) float32 ndarray
        The gap's inner planes of :func:`distance_field` of the flow's phase (needed
        only where ``moved``); changed in place.
    start_distance : (K, Y, X) ndarray
        The start's signed distance there, in pixels.
    moved : (K, Y, X) bool ndarray
        :func:`moved_across` of the flow's phase and ``start_distance``.

    Every voxel takes ``tanh(start_distance / DISTANCE_SCALE)`` (the start's surface, to
    a fraction of a pixel, in the profile of :func:`distance_field`) unless the flow put
    it on the other side of the start's surface from :data:`ANCHOR` pixels or more
    (``moved``): the flow decides where the start is wrong by more than that (a waist it
    closes, a thin part it keeps), and the start keeps its sub-pixel surface where the
    flow's narrow interface would pin it to the pixel grid. The inside of the field is
    the flow's everywhere but at the voxels it moved less than :data:`ANCHOR` across.
    """
    kept = np.tanh(np.asarray(start_distance, dtype=np.float64) / DISTANCE_SCALE)
    np.copyto(field, kept.astype(field.dtype), where=~moved)
