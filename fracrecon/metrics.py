"""Overlap and surface-distance scores of a reconstructed mask against the truth.

The scores compare a *prediction* with the *truth* on the slices that were scored (in
:mod:`fracrecon.evaluate`: the slices that were removed and reconstructed). Both are
``(N, Y, X)`` boolean stacks of those ``N`` slices; ``spacing`` ``(dy, dx)`` is the
in-plane pixel spacing and ``positions`` the stacking position of each scored slice, in
mm, so every distance is in mm and uneven or non-contiguous slices are placed where
they are.

Definitions
-----------
Overlap scores are **pooled** over all scored slices (one sum of pixels, not a mean of
per-slice scores), with ``P`` and ``T`` the prediction and truth pixel sets:

- ``dice = 2 |P & T| / (|P| + |T|)``; ``jaccard = |P & T| / |P | T|``. Both are 1 when
  ``P`` and ``T`` are both empty (nothing to find, nothing found).
- ``rel_volume_error = (|P| - |T|) / |T|``, signed (positive: the prediction is too
  big). Pixel counts, so with one slice thickness it is the relative volume error.
  0 when both are empty, ``inf`` when only ``T`` is empty.

Surface distances are measured between the **contours** of the scored slices, placed in
3D at their physical positions:

- The contour of a slice is its set of boundary pixels: inside pixels with at least
  one 4-connected neighbour outside (the mask minus its in-plane erosion by a cross,
  pixels on the image border count as boundary), as in MedPy, but per slice, so the
  stack's own top and bottom faces are not surface.
- A contour pixel ``(k, y, x)`` sits at ``(positions[k], y dy, x dx)`` mm. For each
  prediction contour pixel the distance to the nearest truth contour pixel (on any
  scored slice) is taken, and vice versa, with a k-d tree (exact Euclidean nearest
  neighbour; uneven positions are fine).
- ``hd95`` is the 95th percentile (numpy's linear interpolation) of the two directed
  distance sets pooled together, as MedPy's ``hd95``; ``hausdorff`` is their maximum;
  ``assd`` is the mean of the two directed means, as MedPy's ``assd``.
- A slice where only one of prediction and truth is empty still counts: its contour
  pixels are measured to the nearest contour of the other on the other scored slices,
  so a missing or extra piece costs its 3D distance to the nearest true surface, not
  a made-up penalty. Slices where both are empty contribute nothing.
- If both stacks are empty everywhere every distance is 0; if only one of them is
  empty everywhere there is no surface to measure to and every distance is ``inf``.

Because distances go to the nearest contour on *any* scored slice, an in-plane error
larger than the distance to a neighbouring scored slice can be shortened by a contour
there when the surface slopes: this is the 3D distance to the sampled true surface,
which is what a surface distance means, sampled at the scored slices only.

Mesh against the true surface
-----------------------------
:func:`surface_error` scores a whole mesh against a surface known exactly, through a
distance function such as :meth:`fracrecon.phantoms.Phantom.truth_distance`:

- The mesh is sampled on a barycentric lattice (:func:`fracrecon.compare.surface_samples`:
  a triangle with longest edge ``L`` gets ``(n + 1)(n + 2) / 2`` points,
  ``n = ceil(L / spacing)``), so every point of the mesh is within ``spacing`` of a
  sample. Sample ``i`` on triangle ``t`` has the weight ``w_i = A_t / n_t``, the
  triangle's area over its sample count, so the weights of a triangle add up to its
  area and the statistics are area averages over the mesh, whatever the triangle sizes.
- With ``d_i`` the distance of sample ``i`` to the true surface and ``W = sum w_i``
  (the mesh area): ``mean = sum w_i d_i / W``; ``rms = sqrt(sum w_i d_i^2 / W)``;
  ``p95`` is the smallest ``d_j`` such that the samples with ``d_i <= d_j`` carry at
  least 95% of ``W`` (the weighted inverse distribution function, no interpolation:
  95% of the mesh area, as sampled, is within ``p95`` of the truth); ``max`` is the
  largest ``d_i``.
- ``area_error = 100 (area - true_area) / true_area``, in percent, with ``area`` the
  mesh's exact area (the sum of its triangles').

References
----------
.. [1] O. Maier et al., MedPy, ``medpy.metric.binary`` (``dc``, ``jc``, ``hd95``,
   ``assd``, ``ravd``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .errors import ParameterError

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "Scores",
    "SurfaceError",
    "surface_error",
    "weighted_percentile",
    "dice",
    "jaccard",
    "relative_volume_error",
    "contour_points",
    "surface_distances",
    "score",
]

_CROSS = ndimage.generate_binary_structure(2, 1)[None]  # in-plane 4-neighbourhood


@dataclass(frozen=True)
class Scores:
    """Scores of a prediction against the truth (see the module docstring).

    Attributes
    ----------
    dice, jaccard : float
        Pooled overlap, in [0, 1].
    hd95, hausdorff, assd : float
        Surface distances in mm (``inf`` when only one side has a surface).
    rel_volume_error : float
        ``(|P| - |T|) / |T|``, signed.
    predicted_pixels, true_pixels : int
        ``|P|`` and ``|T|`` over the scored slices.
    """

    dice: float
    jaccard: float
    hd95: float
    hausdorff: float
    assd: float
    rel_volume_error: float
    predicted_pixels: int
    true_pixels: int

    def to_dict(self) -> dict:
        return asdict(self)


def _pair(prediction: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    prediction = np.asarray(prediction, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if prediction.shape != truth.shape:
        raise ParameterError(
            f"prediction and truth must have one shape, got {prediction.shape} and {truth.shape}"
        )
    return prediction, truth


def _stack3(mask: np.ndarray) -> np.ndarray:
    if mask.ndim == 2:
        return mask[None]
    if mask.ndim != 3:
        raise ParameterError(f"masks must be (Y, X) or (N, Y, X), got shape {mask.shape}")
    return mask


def dice(prediction: np.ndarray, truth: np.ndarray) -> float:
    """Pooled Dice coefficient ``2 |P & T| / (|P| + |T|)``; 1 when both are empty."""
    prediction, truth = _pair(prediction, truth)
    total = int(prediction.sum()) + int(truth.sum())
    if total == 0:
        return 1.0
    return 2.0 * int(np.logical_and(prediction, truth).sum()) / total


def jaccard(prediction: np.ndarray, truth: np.ndarray) -> float:
    """Pooled Jaccard index ``|P & T| / |P | T|``; 1 when both are empty."""
    prediction, truth = _pair(prediction, truth)
    union = int(np.logical_or(prediction, truth).sum())
    if union == 0:
        return 1.0
    return int(np.logical_and(prediction, truth).sum()) / union


def relative_volume_error(prediction: np.ndarray, truth: np.ndarray) -> float:
    """``(|P| - |T|) / |T|``, signed; 0 when both are empty, ``inf`` when only T is."""
    prediction, truth = _pair(prediction, truth)
    p, t = int(prediction.sum()), int(truth.sum())
    if t == 0:
        return 0.0 if p == 0 else math.inf
    return (p - t) / t


def contour_points(
    mask: np.ndarray,
    *,
    spacing: tuple[float, float] = (1.0, 1.0),
    positions: np.ndarray | None = None,
) -> np.ndarray:
    """Physical coordinates ``(M, 3)`` (position, y, x in mm) of the contour pixels.

    Parameters
    ----------
    mask : (N, Y, X) or (Y, X) bool ndarray
    spacing : (dy, dx)
        In-plane pixel spacing, mm.
    positions : (N,) array of float, optional
        Stacking position of each slice, mm; default ``0, 1, 2, ...``.
    """
    mask = _stack3(np.asarray(mask, dtype=bool))
    positions = _positions(positions, mask.shape[0])
    dy, dx = _spacing(spacing)
    eroded = ndimage.binary_erosion(mask, structure=_CROSS, border_value=0)
    k, y, x = np.nonzero(mask & ~eroded)
    return np.column_stack([positions[k], y * dy, x * dx])


def surface_distances(
    prediction: np.ndarray,
    truth: np.ndarray,
    *,
    spacing: tuple[float, float] = (1.0, 1.0),
    positions: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Directed contour distances (mm): prediction -> truth and truth -> prediction.

    Each prediction contour pixel's distance to the nearest truth contour pixel, and
    the reverse (see the module docstring). When one side has no contour the other's
    distances are all ``inf``; when neither has one both arrays are empty.
    """
    prediction, truth = _pair(prediction, truth)
    p = contour_points(prediction, spacing=spacing, positions=positions)
    t = contour_points(truth, spacing=spacing, positions=positions)
    if len(p) == 0 or len(t) == 0:
        return np.full(len(p), math.inf), np.full(len(t), math.inf)
    d_pt, _ = cKDTree(t).query(p, k=1)
    d_tp, _ = cKDTree(p).query(t, k=1)
    return np.asarray(d_pt, dtype=np.float64), np.asarray(d_tp, dtype=np.float64)


def score(
    prediction: np.ndarray,
    truth: np.ndarray,
    *,
    spacing: tuple[float, float] = (1.0, 1.0),
    positions: np.ndarray | None = None,
) -> Scores:
    """All scores of ``prediction`` against ``truth`` on the scored slices.

    Parameters
    ----------
    prediction, truth : (N, Y, X) or (Y, X) bool ndarray
        The scored slices, one shape.
    spacing : (dy, dx)
        In-plane pixel spacing, mm.
    positions : (N,) array of float, optional
        Stacking position of each scored slice, mm (default ``0, 1, 2, ...``).

    Returns
    -------
    Scores
    """
    prediction, truth = _pair(prediction, truth)
    d_pt, d_tp = surface_distances(prediction, truth, spacing=spacing, positions=positions)
    if d_pt.size == 0 and d_tp.size == 0:
        hd95 = hausdorff = assd = 0.0
    elif d_pt.size == 0 or d_tp.size == 0:
        hd95 = hausdorff = assd = math.inf
    else:
        pooled = np.concatenate([d_pt, d_tp])
        hd95 = float(np.percentile(pooled, 95))
        hausdorff = float(pooled.max())
        assd = 0.5 * (float(d_pt.mean()) + float(d_tp.mean()))
    return Scores(
        dice=dice(prediction, truth),
        jaccard=jaccard(prediction, truth),
        hd95=hd95,
        hausdorff=hausdorff,
        assd=assd,
        rel_volume_error=relative_volume_error(prediction, truth),
        predicted_pixels=int(prediction.sum()),
        true_pixels=int(truth.sum()),
    )


def _spacing(spacing: tuple[float, float]) -> tuple[float, float]:
    values = tuple(float(v) for v in spacing)
    if len(values) != 2 or not all(math.isfinite(v) and v > 0 for v in values):
        raise ParameterError(f"spacing must be two positive numbers (dy, dx), got {spacing}")
    return values  # type: ignore[return-value]


def _positions(positions: np.ndarray | None, count: int) -> np.ndarray:
    if positions is None:
        return np.arange(count, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64).reshape(-1)
    if positions.shape[0] != count or not np.all(np.isfinite(positions)):
        raise ParameterError(
            f"positions must be {count} finite numbers (one per slice), got {positions.shape[0]}"
        )
    return positions


@dataclass(frozen=True)
class SurfaceError:
    """How far a mesh is from a true surface (see "Mesh against the true surface" in the
    module docstring).

    Attributes
    ----------
    rms, p95, max, mean : float
        Area-weighted RMS, 95th percentile, maximum and mean of the distance from the
        mesh's samples to the true surface, mm.
    area : float
        Area of the mesh, mm^2.
    area_error : float or None
        ``100 (area - true_area) / true_area``, percent; None without ``true_area``.
    samples : int
        Number of samples on the mesh.
    sample_spacing : float
        Lattice spacing of the samples, mm: every mesh point is within it of a sample.
    """

    rms: float
    p95: float
    max: float
    mean: float
    area: float
    area_error: float | None
    samples: int
    sample_spacing: float

    def to_dict(self) -> dict:
        return asdict(self)


def weighted_percentile(values: np.ndarray, weights: np.ndarray, percentile: float) -> float:
    """The smallest value whose cumulative weight reaches ``percentile`` % of the total.

    With the values sorted, ``v_1 <= v_2 <= ...``, this is ``v_j`` for the first ``j``
    with ``w_1 + ... + w_j >= percentile / 100 * sum(w)``: the inverse of the weighted
    distribution function, without interpolation (numpy's ``inverted_cdf`` method when
    the weights are equal). ``percentile = 100`` gives the largest value of positive
    weight.

    Parameters
    ----------
    values : (N,) array of float
    weights : (N,) array of float
        Non-negative, with a positive sum.
    percentile : float
        In ``[0, 100]``.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    weights = np.asarray(weights, dtype=np.float64).reshape(-1)
    if values.shape != weights.shape or values.size == 0:
        raise ParameterError(
            f"values and weights must be one non-empty length, got {values.size} and {weights.size}"
        )
    if not (np.all(np.isfinite(weights)) and np.all(weights >= 0) and weights.sum() > 0):
        raise ParameterError("weights must be finite, non-negative and not all zero")
    if not 0 <= percentile <= 100:
        raise ParameterError(f"percentile must be in [0, 100], got {percentile!r}")
    order = np.argsort(values, kind="stable")
    cumulative = np.cumsum(weights[order])
    # a relative slack of 1e-12 so that a cumulative weight equal to the target in exact
    # arithmetic is not missed by rounding
    target = percentile / 100 * cumulative[-1] * (1 - 1e-12)
    j = int(np.searchsorted(cumulative, target, side="left"))
    j = min(j, len(order) - 1)
    while weights[order[j]] == 0 and j + 1 < len(order) and cumulative[j] < cumulative[-1]:
        j += 1  # skip values without weight at the boundary
    return float(values[order[j]])


def surface_error(
    mesh: trimesh.Trimesh,
    distance: Callable[[np.ndarray], np.ndarray],
    *,
    sample_spacing: float | None = None,
    true_area: float | None = None,
) -> SurfaceError:
    """Area-weighted distance of a mesh to a true surface, and its area error.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The surface to score, in the units of ``distance`` (mm).
    distance : callable
        ``distance(points)`` with ``points`` an (N, 3) array returns the (N,) unsigned
        distances to the true surface, e.g.
        :meth:`fracrecon.phantoms.Phantom.truth_distance`.
    sample_spacing : float, optional
        Lattice spacing of the samples on the mesh, mm; default a quarter of the mesh's
        mean edge length.
    true_area : float, optional
        Area of the true surface, mm^2, for ``area_error``
        (:attr:`fracrecon.phantoms.Phantom.true_area`).

    Returns
    -------
    SurfaceError
        ``rms``, ``p95``, ``max``, ``mean`` of the distances, weighted by area (module
        docstring), the mesh area and the area error.
    """
    from .compare import surface_samples

    faces = np.asarray(mesh.faces)
    if faces.ndim != 2 or len(faces) == 0:
        raise ParameterError("the mesh has no triangles to sample")
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    area = float(areas.sum())
    if not (math.isfinite(area) and area > 0):
        raise ParameterError(f"the mesh must have a positive finite area, got {area!r}")
    if true_area is not None and not (math.isfinite(true_area) and true_area > 0):
        raise ParameterError(f"true_area must be a positive number of mm^2, got {true_area!r}")
    if sample_spacing is None:
        sample_spacing = float(np.mean(mesh.edges_unique_length)) / 4
    if not (math.isfinite(sample_spacing) and sample_spacing > 0):
        raise ParameterError(
            f"sample_spacing must be a positive number of mm, got {sample_spacing!r}"
        )
    points, owners = surface_samples(mesh, sample_spacing)
    counts = np.bincount(owners, minlength=len(faces))
    weights = areas[owners] / counts[owners]
    d = np.asarray(distance(points), dtype=np.float64)
    if d.shape != (len(points),):
        raise ParameterError(
            f"distance returned shape {d.shape} for {len(points)} points; it must return (N,)"
        )
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ParameterError("distance must return finite, non-negative (unsigned) distances")
    total = float(weights.sum())
    return SurfaceError(
        rms=math.sqrt(float(np.dot(weights, d**2)) / total),
        p95=weighted_percentile(d, weights, 95.0),
        max=float(d.max()),
        mean=float(np.dot(weights, d)) / total,
        area=area,
        area_error=None if true_area is None else 100.0 * (area - true_area) / true_area,
        samples=len(points),
        sample_spacing=float(sample_spacing),
    )
