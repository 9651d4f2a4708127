"""Shape-based baselines for filling a gap between two slice masks.

- ``nearest``: every plane copies the closer of the two slices (the lower one at a tie).
- ``sdf``: shape-based interpolation (Raya & Udupa 1990): the linear blend of the two
  slices' signed distance maps, computed with scipy's exact Euclidean distance transform
  at the physical pixel spacing; the surface is the blend's zero level set.
- ``mci`` (only when ``itk-morphologicalcontourinterpolation`` is installed, the extra
  ``fracrecon[mci]``): ITK's morphological contour interpolation (Albu et al. 2008,
  Zukić et al. 2016), the method behind 3D Slicer's "Fill between slices".

Each returns a phase-like array, > 0 inside, whose zero level set is the surface, so they
stitch and mesh exactly like the Cahn–Hilliard solution.

References
----------
.. [1] S. P. Raya and J. K. Udupa, "Shape-based interpolation of multidimensional
   objects", IEEE Trans. Med. Imaging 9(1), 32-42 (1990).
.. [2] A. B. Albu, T. Beugeling and D. Laurendeau, "A morphology-based approach for
   interslice interpolation of anatomical slices from volumetric images", IEEE Trans.
   Biomed. Eng. 55(8), 2022-2038 (2008).
.. [3] D. Zukić et al., "ND morphological contour interpolation", The Insight Journal
   (2016), https://hdl.handle.net/10380/3563.
"""

from __future__ import annotations

import importlib.metadata

import numpy as np
from scipy import ndimage

from .errors import ParameterError

__all__ = [
    "BASELINES",
    "aligned_blend",
    "cubic_weights",
    "limited_cubic_blend",
    "overlap_shift",
    "sdf_blend",
    "MCI_HINT",
    "mci_available",
    "mci_gap",
    "signed_distance",
    "interpolate_gap",
]

#: How to get the optional ``mci`` baseline.
MCI_HINT = (
    "the mci baseline needs ITK's morphological contour interpolation: "
    "pip install itk-morphologicalcontourinterpolation (or the extra fracrecon[mci])"
)


def mci_available() -> bool:
    """Whether ``itk-morphologicalcontourinterpolation`` is installed (itk is not imported)."""
    try:
        importlib.metadata.distribution("itk-morphologicalcontourinterpolation")
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


#: Methods this module fills a gap with (``mci`` only when its package is installed).
BASELINES = ("nearest", "sdf", *(("mci",) if mci_available() else ()))


def signed_distance(mask: np.ndarray, spacing: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Signed Euclidean distance of a 2D mask, positive inside, in the units of ``spacing``.

    ``d = edt(mask) - edt(~mask)``: an inside pixel holds its distance to the nearest
    outside pixel centre, an outside pixel minus its distance to the nearest inside one,
    so the zero level set runs halfway between the boundary pixels. An empty mask is
    ``-D`` everywhere and a full one ``+D``, with ``D`` the image diagonal.

    Parameters
    ----------
    mask : (Y, X) bool ndarray
    spacing : (dy, dx)
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ParameterError(f"signed_distance needs a 2D mask, got shape {mask.shape}")
    if not mask.any() or mask.all():
        diagonal = float(np.hypot(mask.shape[0] * spacing[0], mask.shape[1] * spacing[1]))
        return np.full(mask.shape, diagonal if mask.all() else -diagonal)
    inside = ndimage.distance_transform_edt(mask, sampling=spacing)
    outside = ndimage.distance_transform_edt(~mask, sampling=spacing)
    return inside - outside


def sdf_blend(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    spacing: tuple[float, float] = (1.0, 1.0),
    *,
    end_depth: float = 1.0,
    outer: tuple | None = None,
) -> np.ndarray:
    """``(nh + 1, Y, X)`` linear blend of the two masks' signed distances over the gap.

    When one slice is empty (the shape ends in this gap), its distance map is taken as
    the constant ``-max(d_other)`` instead of minus the image diagonal: the blend then
    erodes the other slice's shape evenly and closes it at the middle of the gap, where
    nearest-slice interpolation puts the end too. (Minus the diagonal would erase the
    shape within the first plane or two of the gap: on a 64x64 slice the diagonal is 90
    pixels, so one tenth of the way the shape has already lost 9 pixels all round.) A
    full slice next to a partial one is treated the same way with the signs swapped.

    ``end_depth`` scales that constant: ``-end_depth * max(d_other)``. At 1 the shape
    closes half-way; below 1 it closes later (at ``1 / (1 + end_depth)`` of the gap) and
    fuller, a dome rather than a cone: 0.5 closes it two thirds of the way, with about
    the cap volume of a sphere's pole cut at a random height (fracrecon's start uses
    0.5, docs/surface-study.md).

    ``outer``: ``(below, above, t_below, t_above)``, the masks of the slices beyond the
    gap and their positions in gap lengths. When given and none of the four masks is
    empty or full, the blend is :func:`limited_cubic_blend` through the four slices
    instead of the line through two (where one is empty, the end rule above).
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    d_bottom = signed_distance(bottom, spacing)
    d_top = signed_distance(top, spacing)
    if outer is not None and not any(_uniform(m) for m in (outer[0], bottom, top, outer[1])):
        d_below = signed_distance(np.asarray(outer[0], dtype=bool), spacing)
        d_above = signed_distance(np.asarray(outer[1], dtype=bool), spacing)
        return limited_cubic_blend(d_below, d_bottom, d_top, d_above, nh, outer[2], outer[3])
    d_bottom, d_top = (
        _end_distance(bottom, d_bottom, d_top, end_depth),
        _end_distance(top, d_top, d_bottom, end_depth),
    )
    theta = (np.arange(nh + 1, dtype=np.float64) / nh)[:, None, None]
    return (1.0 - theta) * d_bottom[None] + theta * d_top[None]


def _uniform(mask: np.ndarray) -> bool:
    """Whether a mask is all inside or all outside."""
    return bool(np.all(mask) or not np.any(mask))


def cubic_weights(theta: float, below: float = -1.0, above: float = 2.0) -> np.ndarray:
    """Lagrange weights at ``theta`` of the cubic through nodes ``(below, 0, 1, above)``.

    The gap runs from its bottom slice at 0 to its top slice at 1; ``below < 0`` and
    ``above > 1`` are the outer neighbours' positions in gap lengths (-1 and 2 for evenly
    spaced slices). The weights sum to 1 and reproduce every cubic in ``theta`` exactly.
    """
    nodes = (below, 0.0, 1.0, above)
    if not (below < 0.0 and above > 1.0):
        raise ParameterError(f"outer nodes must lie outside [0, 1], got {below}, {above}")
    weights = np.ones(4)
    for j, zj in enumerate(nodes):
        for m, zm in enumerate(nodes):
            if m != j:
                weights[j] *= (theta - zm) / (zj - zm)
    return weights


def limited_cubic_blend(
    d_below: np.ndarray,
    d_bottom: np.ndarray,
    d_top: np.ndarray,
    d_above: np.ndarray,
    nh: int,
    below: float = -1.0,
    above: float = 2.0,
) -> np.ndarray:
    """``(nh + 1, Y, X)`` signed distances across a gap by a cubic through four slices.

    At every pixel, the cubic in z through the gap's two slices' distances (at 0 and 1)
    and its outer neighbours' (at ``below`` and ``above`` gap lengths,
    :func:`cubic_weights`), limited to the range of the two slices' own values there,
    so it never leaves the interval the linear blend stays in (no new parts, no
    overshoot past either slice). Where the four values lie on a line it is the linear
    blend; where they curve, the surface keeps its slope across the slice planes
    instead of the linear blend's kink at every slice. The end planes are the two
    slices' distances exactly.
    """
    low = np.minimum(d_bottom, d_top)
    high = np.maximum(d_bottom, d_top)
    out = np.empty((nh + 1, *d_bottom.shape))
    out[0], out[nh] = d_bottom, d_top
    for k in range(1, nh):
        w = cubic_weights(k / nh, below, above)
        plane = w[0] * d_below + w[1] * d_bottom + w[2] * d_top + w[3] * d_above
        np.clip(plane, low, high, out=out[k])
    return out


def overlap_shift(bottom: np.ndarray, top: np.ndarray) -> tuple[float, float]:
    """The in-plane shift ``(dy, dx)`` in pixels that best lays ``bottom`` onto ``top``.

    The peak of the masks' cross-correlation (their overlap in pixels at every integer
    shift, by FFT on a zero-padded grid, so nothing wraps round), refined to sub-pixel by
    a parabola through the peak and its neighbours along each axis. Zero shift wins a
    tie, and a slice that is empty or full gives ``(0, 0)``: there is nothing to align.
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    if not (bottom.any() and top.any()) or bottom.all() or top.all():
        return (0.0, 0.0)
    ny, nx = bottom.shape
    size = (2 * ny, 2 * nx)
    corr = np.fft.irfft2(
        np.fft.rfft2(top.astype(np.float64), size)
        * np.conj(np.fft.rfft2(bottom.astype(np.float64), size)),
        size,
    )
    corr = np.round(corr)  # overlaps are whole pixel counts; rounding makes ties exact
    peak = np.unravel_index(int(np.argmax(corr)), corr.shape)
    if corr[peak] <= corr[0, 0]:
        return (0.0, 0.0)
    shift = []
    for axis, (k, n) in enumerate(zip(peak, size, strict=True)):
        before = corr[(k - 1) % n, peak[1]] if axis == 0 else corr[peak[0], (k - 1) % n]
        after = corr[(k + 1) % n, peak[1]] if axis == 0 else corr[peak[0], (k + 1) % n]
        curve = before - 2.0 * corr[peak] + after
        offset = 0.5 * (before - after) / curve if curve < 0 else 0.0
        shift.append(float((k if k < n // 2 else k - n) + np.clip(offset, -0.5, 0.5)))
    return (shift[0], shift[1])


def aligned_blend(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    spacing: tuple[float, float] = (1.0, 1.0),
    *,
    end_depth: float = 1.0,
    outer: tuple | None = None,
) -> np.ndarray:
    """:func:`sdf_blend` along the shift that lays one slice onto the other.

    Plane ``theta`` blends the bottom slice's signed distance moved by ``theta * D`` and
    the top slice's moved back by ``(1 - theta) * D``, with ``D`` the
    :func:`overlap_shift` of the two masks, so a section that slides sideways between
    the slices (an oblique vessel, a tilted organ) is carried along its path instead of
    fading out at one place and in at another: a disk that moves by more than its
    diameter stays one slanted tube, where the plain blend cuts it in two. Each plane is
    the union (the larger distance) of that moved blend and the plain one, so a part the
    shift does not fit (one branch of a fork that moves another way) keeps the plain
    blend's join instead of being carried away from its continuation; for one section
    that only slides, the plain blend lies inside the moved one and changes nothing.
    The end planes are the slices' own distances; with no shift (and where the shape
    ends in the gap) it is :func:`sdf_blend` with its ``end_depth`` (and its ``outer``
    slices: the plain blend is then the four-slice cubic).
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    out = sdf_blend(bottom, top, nh, spacing, end_depth=end_depth, outer=outer)
    dy, dx = overlap_shift(bottom, top)
    if dy == 0.0 and dx == 0.0:
        return out
    d_bottom, d_top = out[0], out[nh]
    for k in range(1, nh):
        theta = k / nh
        moved_bottom = ndimage.shift(d_bottom, (theta * dy, theta * dx), order=1, mode="nearest")
        moved_top = ndimage.shift(
            d_top, (-(1 - theta) * dy, -(1 - theta) * dx), order=1, mode="nearest"
        )
        np.maximum(out[k], (1.0 - theta) * moved_bottom + theta * moved_top, out=out[k])
    return out


def _end_distance(
    mask: np.ndarray, distance: np.ndarray, other: np.ndarray, depth: float = 1.0
) -> np.ndarray:
    """``distance`` of ``mask``, or the end-of-shape constant when ``mask`` is empty or
    full and the other slice is neither (see :func:`sdf_blend`)."""
    other_uniform = bool(np.all(other == other.flat[0]))
    if other_uniform:
        return distance
    if not mask.any():
        return np.full(mask.shape, -depth * float(other.max()))
    if mask.all():
        return np.full(mask.shape, -depth * float(other.min()))
    return distance


def mci_gap(bottom: np.ndarray, top: np.ndarray, nh: int) -> np.ndarray:
    """``(nh + 1, Y, X)`` bool planes between two masks by ITK's morphological contour
    interpolation.

    The gap is one ITK image of ``nh + 1`` slices along the stack with the two masks at
    slices 0 and ``nh``, declared as the only labelled slices (so an empty end slice is
    interpolated towards, not ignored), interpolated along the stack axis with one work
    unit (deterministic). ITK works in index space: the in-plane spacing is not used.

    Raises
    ------
    ParameterError
        ``itk-morphologicalcontourinterpolation`` is not installed (:data:`MCI_HINT`).
    """
    try:
        import itk
    except ImportError as exc:
        raise ParameterError(MCI_HINT) from exc
    volume = np.zeros((nh + 1, *bottom.shape), dtype=np.uint8)
    volume[0] = bottom
    volume[nh] = top
    image = itk.image_from_array(volume)
    try:
        interpolator = itk.MorphologicalContourInterpolator[type(image)].New()
    except (AttributeError, KeyError) as exc:  # itk without the remote module
        raise ParameterError(MCI_HINT) from exc
    interpolator.SetInput(image)
    interpolator.SetAxis(2)  # ITK index (x, y, z): z is the stacking axis
    interpolator.SetLabel(1)
    interpolator.SetUseCustomSlicePositions(True)
    interpolator.SetLabeledSliceIndices(2, 1, [0, nh])
    interpolator.SetNumberOfWorkUnits(1)
    interpolator.Update()
    planes = np.asarray(itk.array_from_image(interpolator.GetOutput())) > 0
    planes[0], planes[nh] = bottom, top
    return planes


def interpolate_gap(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    method: str,
    spacing: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Fill the gap between two masks with a baseline method.

    Parameters
    ----------
    bottom, top : (Y, X) bool ndarray
        Masks of the lower and upper slice.
    nh : int
        Grid steps between them.
    method : {'nearest', 'sdf', 'mci'}
        ``'mci'`` only when ``itk-morphologicalcontourinterpolation`` is installed.
    spacing : (dy, dx)
        Pixel spacing in mm, for the distance transform (not used by ``mci``).

    Returns
    -------
    (nh + 1, Y, X) ndarray
        Phase-like planes from the lower slice to the upper one, > 0 inside, in
        [-1, 1]; for ``sdf`` the signed distance in pixels, clipped to [-1, 1], so the
        zero level set keeps its sub-pixel position.
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    if bottom.shape != top.shape or bottom.ndim != 2:
        raise ParameterError(f"two 2D masks of one shape needed, got {bottom.shape}, {top.shape}")
    if nh < 1:
        raise ParameterError(f"nh must be >= 1, got {nh}")
    if method == "nearest":
        theta = np.arange(nh + 1) / nh
        planes = np.where((theta <= 0.5)[:, None, None], bottom[None], top[None])
        return np.where(planes, 1.0, -1.0)
    if method == "sdf":
        pixel = min(spacing)
        return np.clip(sdf_blend(bottom, top, nh, spacing) / pixel, -1.0, 1.0)
    if method == "mci":
        if "mci" not in BASELINES:
            raise ParameterError(MCI_HINT)
        return np.where(mci_gap(bottom, top, nh), 1.0, -1.0)
    raise ParameterError(f"method must be one of {', '.join(BASELINES)}, got {method!r}")
