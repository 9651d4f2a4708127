"""Shape-based baselines for filling a gap between two slice masks.

- ``nearest``: every plane copies the closer of the two slices (the lower one at a tie).
- ``sdf``: shape-based interpolation (Raya & Udupa 1990): the linear blend of the two
  slices' signed distance maps, computed with scipy's exact Euclidean distance transform
  at the physical pixel spacing; the surface is the blend's zero level set.
- ``mci`` (only when ``itk-morphologicalcontourinterpolation`` is installed, the extra
  ``fracrecon[mci]``): ITK's morphological contour interpolation (Albu et al. 2008,
  Zukić et al. 2016), the method behind 3D Slicer's "Fill between slices".

Each returns a phase-like array, > 0 inside, whose zero level set is the surface, so they
stitch and mesh exactly like the Cahn–Hilliard solution. The signed distances and their
blends are the starts' (:mod:`fracrecon.start`: :func:`~fracrecon.start.signed_distance`,
:func:`~fracrecon.start.sdf_blend`); this module uses them and re-exports them with the
other blends (``aligned_blend``, ``overlap_shift``, ``cubic_weights``,
``limited_cubic_blend``) under their old names.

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

from .errors import ParameterError
from .start import (  # the starts' blends, re-exported here for older callers
    aligned_blend,
    cubic_weights,
    limited_cubic_blend,
    overlap_shift,
    sdf_blend,
    signed_distance,
)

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
