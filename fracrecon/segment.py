"""Slice images to inside/outside masks and to the phase field of the solver.

A stack of images becomes a boolean mask (``True`` inside the shape) by one of three rules,
described by a :class:`Segmentation`:

- a fixed level: foreground is ``images > threshold`` (strictly greater);
- Otsu's method: the same rule with the level from :func:`skimage.filters.threshold_otsu`
  computed once over every pixel of the stack (one global level, so that the slices of one
  series are cut at the same intensity). A 0/255 mask image is separated exactly;
- a label map: foreground is ``images == label``, or ``images != 0`` for ``label='any'``.

``invert`` flips the mask after thresholding or labelling (for dark objects on a bright
background). NaN or infinite pixels are refused, unless ``nan_as_background`` is set: then
they are outside the shape whatever the rule (and left out of Otsu's level). The phase
that the Cahn-Hilliard solver starts from is ``+1`` inside and ``-1`` outside
(:func:`to_phase`).

References
----------
.. [1] N. Otsu, "A threshold selection method from gray-level histograms", IEEE Trans.
   Systems, Man, and Cybernetics 9(1), 62-66 (1979).
"""

from __future__ import annotations

import logging
import math
import numbers
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import DTypeLike

if TYPE_CHECKING:
    from .stack import SliceStack

from .errors import ParameterError, SegmentationError

__all__ = [
    "Segmentation",
    "SegmentResult",
    "segment",
    "segment_to_mask_stack",
    "label_values",
    "to_phase",
    "upsample_masks",
]

#: Largest ``--upsample`` factor: the solve grid has ``U**2`` times the cells in the
#: plane (``U**3`` with cubic cells), so 4 is already 64 times the work.
MAX_UPSAMPLE = 4

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Segmentation:
    """How to turn slice images into inside/outside masks.

    Parameters
    ----------
    threshold : float or {'otsu'}, default 'otsu'
        Intensity level; a pixel is foreground when its value is strictly greater. ``'otsu'``
        picks the level by Otsu's method over all pixels of the stack. Not used when
        ``label`` is set.
    invert : bool, default False
        Flip the mask after thresholding or labelling (the object is dark).
    label : int or {'any'} or None, default None
        Select pixels of a label map instead of thresholding: an integer ``N`` selects
        ``images == N``, ``'any'`` selects every non-zero label. ``None`` thresholds.
    nan_as_background : bool, default False
        Treat NaN and infinite pixels as background (outside, also with ``invert``), with
        a logged warning, instead of refusing them.

    Raises
    ------
    ParameterError
        If a field is outside its allowed values.
    """

    threshold: float | Literal["otsu"] = "otsu"
    invert: bool = False
    label: int | Literal["any"] | None = None
    nan_as_background: bool = False

    def __post_init__(self) -> None:
        threshold = self.threshold
        if isinstance(threshold, str):
            if threshold != "otsu":
                raise ParameterError(
                    f"threshold must be a finite number or 'otsu', got {threshold!r}"
                )
        elif (
            isinstance(threshold, (bool, np.bool_))
            or not isinstance(threshold, numbers.Real)
            or not math.isfinite(threshold)
        ):
            raise ParameterError(f"threshold must be a finite number or 'otsu', got {threshold!r}")
        else:
            object.__setattr__(self, "threshold", float(threshold))

        if not isinstance(self.invert, (bool, np.bool_)):
            raise ParameterError(f"invert must be True or False, got {self.invert!r}")
        object.__setattr__(self, "invert", bool(self.invert))
        if not isinstance(self.nan_as_background, (bool, np.bool_)):
            raise ParameterError(
                f"nan_as_background must be True or False, got {self.nan_as_background!r}"
            )
        object.__setattr__(self, "nan_as_background", bool(self.nan_as_background))

        label = self.label
        if label is None or label == "any":
            return
        if isinstance(label, (bool, np.bool_)) or not isinstance(label, numbers.Integral):
            raise ParameterError(
                f"label must be a non-zero integer label value, 'any' or None, got {label!r}"
            )
        if label == 0:
            raise ParameterError(
                "label must be a non-zero integer label value, 'any' or None, got 0 "
                "(0 is the background; use label='any' to take every non-zero label)"
            )
        object.__setattr__(self, "label", int(label))

    @property
    def mode(self) -> Literal["otsu", "value", "label"]:
        """Which rule applies: ``'label'``, ``'otsu'`` or a fixed ``'value'``."""
        if self.label is not None:
            return "label"
        return "otsu" if self.threshold == "otsu" else "value"


@dataclass(frozen=True)
class SegmentResult:
    """The masks of a stack and how they were obtained.

    Attributes
    ----------
    mask : (Z, Y, X) ndarray of bool
        ``True`` inside the shape.
    threshold_used : float or None
        The intensity level applied (the Otsu level when ``threshold='otsu'``); ``None`` when
        a label was selected.
    label_used : int or {'any'} or None
        The label selected, ``None`` when thresholding.
    foreground_fraction : float
        Fraction of all pixels of the stack that are foreground, in (0, 1).
    empty_slices : tuple of int
        Indices of slices without foreground (the shape ends there).
    """

    mask: np.ndarray
    threshold_used: float | None
    label_used: int | Literal["any"] | None
    foreground_fraction: float
    empty_slices: tuple[int, ...]


def _as_stack(images: np.ndarray, *, nan_as_background: bool = False) -> np.ndarray:
    """Check that ``images`` is a (Z, Y, X) real stack with finite pixels.

    With ``nan_as_background`` non-finite pixels are allowed (and logged).
    """
    images = np.asarray(images)
    if images.ndim != 3 or images.size == 0:
        raise SegmentationError(
            f"segmentation needs a non-empty (Z, Y, X) stack of images, got shape {images.shape}"
        )
    if images.dtype == np.bool_:
        images = images.astype(np.uint8)
    if not np.issubdtype(images.dtype, np.number) or np.iscomplexobj(images):
        raise SegmentationError(f"slice pixels must be real numbers, got dtype {images.dtype}")
    if np.issubdtype(images.dtype, np.floating):
        finite = np.isfinite(images)
        if not finite.all():
            bad = np.flatnonzero(~finite.all(axis=(1, 2)))
            k = int(bad[0])
            what = "NaN" if np.isnan(images[k]).any() else "infinite"
            others = f" (and {bad.size - 1} more slices)" if bad.size > 1 else ""
            if not nan_as_background:
                raise SegmentationError(
                    f"slice {k} has {what} pixels{others}; fix or crop the input images "
                    "before segmenting, or pass --nan-as-background (nan_as_background=True) "
                    "to treat them as background"
                )
            count = int((~finite).sum())
            if count == finite.size:
                raise SegmentationError("nothing to reconstruct: every pixel is NaN or infinite")
            logger.warning(
                "%d NaN or infinite pixels in %d slices (first: slice %d) are treated as "
                "background",
                count,
                bad.size,
                k,
            )
    return images


def _finite(images: np.ndarray) -> np.ndarray | None:
    """Boolean mask of finite pixels, or None when every pixel is finite."""
    if not np.issubdtype(images.dtype, np.floating):
        return None
    finite = np.isfinite(images)
    return None if finite.all() else finite


def _is_integer_valued(images: np.ndarray) -> bool:
    if np.issubdtype(images.dtype, np.integer):
        return True
    return bool(np.all(images == np.round(images)))


#: Otsu's histogram: one bin per integer value up to this many values (exactly what
#: skimage does for 8- and 16-bit data); a wider integer range, like float data, gets
#: fixed bins: skimage's bin per value of a huge int32 range asked for gigabytes
_OTSU_EXACT_BINS = 2**16 + 1
_OTSU_INT_BINS = 4096
_OTSU_FLOAT_BINS = 256  # skimage's default for float images
_OTSU_CHUNK = 2**22  # pixels histogrammed at a time (a bounded temporary)


def _otsu_histogram(values: np.ndarray, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """(counts, bin centres) of ``values`` over ``[lo, hi]``, in bounded memory."""
    flat = values.reshape(-1)
    chunks = (flat[k : k + _OTSU_CHUNK] for k in range(0, flat.size, _OTSU_CHUNK))
    if np.issubdtype(values.dtype, np.integer) and int(hi) - int(lo) < _OTSU_EXACT_BINS:
        counts = np.zeros(int(hi) - int(lo) + 1, dtype=np.int64)
        for chunk in chunks:
            counts += np.bincount(chunk.astype(np.int64) - int(lo), minlength=counts.size)
        return counts, np.arange(int(lo), int(hi) + 1)
    if np.issubdtype(values.dtype, np.integer):
        bins, lo, hi = _OTSU_INT_BINS, float(lo), float(hi)
    else:
        bins = _OTSU_FLOAT_BINS
    counts = np.zeros(bins, dtype=np.int64)
    edges = None
    for chunk in chunks:
        part, edges = np.histogram(chunk, bins=bins, range=(lo, hi))
        counts += part
    return counts, (edges[:-1] + edges[1:]) / 2


def _otsu_level(images: np.ndarray) -> float:
    """Otsu's level over every pixel of the stack, from a histogram of bounded size."""
    from skimage.filters import threshold_otsu

    lo, hi = images.min(), images.max()
    if lo == hi:
        raise SegmentationError(
            f"nothing to reconstruct: the image is constant (every pixel is {lo.item()!r}), "
            "so Otsu's method cannot pick a level; give a fixed level with --threshold"
        )
    return float(threshold_otsu(hist=_otsu_histogram(images, lo, hi)))


def segment(images: np.ndarray, seg: Segmentation | None = None) -> SegmentResult:
    """Segment a stack of slice images into inside/outside masks.

    Parameters
    ----------
    images : (Z, Y, X) ndarray
        Pixel values (any real dtype; bool is read as 0/1). Must not contain NaN or inf.
    seg : Segmentation, optional
        The rule; default ``Segmentation()`` (Otsu over the whole stack).

    Returns
    -------
    SegmentResult
        The boolean mask, the level or label used, the foreground fraction and the indices
        of empty slices.

    Raises
    ------
    SegmentationError
        If a slice has NaN or infinite pixels, Otsu is asked for on a constant stack, a label
        is selected in a map that is not integer valued, or the mask is empty or full in
        every slice ("nothing to reconstruct").
    ParameterError
        If ``seg`` is not a :class:`Segmentation`.

    Notes
    -----
    Foreground is strictly above the level, the convention of
    :func:`skimage.filters.threshold_otsu`. Otsu's level is computed over all pixels of the
    stack at once, not per slice. Slices with no foreground are allowed (the shape ends
    there) and listed in ``empty_slices``.

    Examples
    --------
    >>> import numpy as np
    >>> images = np.zeros((2, 4, 4), dtype=np.uint8)
    >>> images[:, 1:3, 1:3] = 255
    >>> result = segment(images)
    >>> int(result.mask.sum()), result.threshold_used
    (8, 0.0)
    """
    if seg is None:
        seg = Segmentation()
    if not isinstance(seg, Segmentation):
        raise ParameterError(f"seg must be a Segmentation, got {type(seg).__name__}")
    images = _as_stack(images, nan_as_background=seg.nan_as_background)
    finite = _finite(images)
    valid = images if finite is None else images[finite]  # the values that count

    threshold_used: float | None = None
    if seg.label is not None:
        if not _is_integer_valued(valid):
            raise SegmentationError(
                f"label={seg.label!r} needs an integer-valued label map, but the images have "
                "fractional values; threshold them with --threshold instead of --label"
            )
        mask = images != 0 if seg.label == "any" else images == seg.label
        rule = f"label {seg.label!r}"
    else:
        if seg.threshold == "otsu":
            threshold_used = _otsu_level(valid)
            rule = f"Otsu threshold {threshold_used:g}"
        else:
            threshold_used = float(seg.threshold)
            rule = f"threshold {threshold_used:g}"
        # compare in float64 (a strong scalar), so a float32 stack is cut exactly where
        # the same values in float64 would be
        mask = images > np.float64(threshold_used)
    if seg.invert:
        mask = ~mask
        rule += ", inverted"
    if finite is not None:
        mask &= finite  # NaN and inf are background (only reached with nan_as_background)

    empty, fraction = _check_foreground(mask, rule, seg, valid)
    return SegmentResult(
        mask=mask,
        threshold_used=threshold_used,
        label_used=seg.label,
        foreground_fraction=fraction,
        empty_slices=empty,
    )


def _check_foreground(
    mask: np.ndarray, rule: str, seg: Segmentation, valid: np.ndarray
) -> tuple[tuple[int, ...], float]:
    """``(empty slices, foreground fraction)`` of a mask that is neither empty nor full."""
    per_slice = mask.sum(axis=(1, 2))
    empty = tuple(int(k) for k in np.flatnonzero(per_slice == 0))
    n_fg = int(per_slice.sum())
    if n_fg == 0:
        raise SegmentationError(
            f"nothing to reconstruct: no pixel is foreground in any slice with {rule}; "
            f"{_hint(seg, valid, too='few')}"
        )
    if n_fg == mask.size:
        raise SegmentationError(
            f"nothing to reconstruct: every pixel is foreground with {rule}; "
            f"{_hint(seg, valid, too='many')}"
        )
    full = np.flatnonzero(per_slice == mask[0].size)
    if full.size:
        logger.warning("slices %s are foreground in every pixel with %s", full.tolist(), rule)
    if empty:
        logger.info("slices %s have no foreground with %s", list(empty), rule)
    fraction = n_fg / mask.size
    logger.debug("segmented with %s: foreground fraction %.4f", rule, fraction)
    return empty, fraction


def segment_to_mask_stack(
    stack: SliceStack, segmentation: Segmentation | None = None
) -> tuple[SliceStack, SegmentResult]:
    """Segment ``stack`` and give the same geometry holding the masks instead of the pixels.

    The returned stack's images are the mask as uint8 (a view, no copy): one byte a
    pixel instead of the 4 or 8 of the pixels, which can then be let go. It is what
    :func:`fracrecon.pipeline.reconstruct` takes.
    """
    result = segment(stack.images, segmentation)
    return stack.replace_images(result.mask.view(np.uint8)), result


def upsample_masks(masks: SliceStack, factor: int) -> SliceStack:
    """The slice masks of ``masks`` on a grid ``factor`` times finer in the plane.

    Each slice's signed distance (:func:`fracrecon.baselines.signed_distance`, zero
    halfway between boundary pixels) is interpolated with a cubic spline onto pixels
    ``factor`` times smaller that tile the same area (``grid_mode``: fine pixel ``j``'s
    centre is coarse coordinate ``(j + 0.5) / factor - 0.5``), and the new mask is where
    it is positive. The contour then runs between the coarse pixels' corners instead of
    along their edges, and the solve grid (with ``--nh auto`` also the steps per gap)
    resolves it ``factor`` times finer. No fine pixel centre falls halfway between two
    coarse centres, so a straight edge keeps its place and a shape its area. The world
    placement is unchanged: the spacing is divided by ``factor`` and the origin moved to
    the first fine pixel's centre.

    Parameters
    ----------
    masks : SliceStack
        0/1 slice masks, as :func:`segment_to_mask_stack` gives.
    factor : int
        1 (``masks`` itself) to :data:`MAX_UPSAMPLE`.

    Returns
    -------
    SliceStack
        ``(Z, factor * Y, factor * X)`` uint8 masks with the same positions and sources.
    """
    import dataclasses

    from scipy import ndimage

    from .baselines import signed_distance

    if not isinstance(factor, numbers.Integral) or not 1 <= factor <= MAX_UPSAMPLE:
        raise ParameterError(f"upsample must be an integer 1..{MAX_UPSAMPLE}, got {factor!r}")
    if factor == 1:
        return masks
    z, y, x = masks.shape
    fine = np.empty((z, y * factor, x * factor), dtype=np.uint8)
    for k in range(z):  # slice by slice: one fine float plane at a time
        distance = signed_distance(masks.images[k] > 0)
        fine[k] = ndimage.zoom(distance, factor, order=3, mode="nearest", grid_mode=True) > 0
    dy, dx = masks.spacing
    shift = 0.5 / factor - 0.5  # of a coarse pixel, along the rows and the columns
    origin = masks.origin + masks.axes[:, 0] * dx * shift + masks.axes[:, 1] * dy * shift
    return dataclasses.replace(
        masks, images=fine, spacing=(dy / factor, dx / factor), origin=origin
    )


def _hint(seg: Segmentation, images: np.ndarray, *, too: Literal["few", "many"]) -> str:
    """What the user can change when the mask is empty or full."""
    if seg.label is not None:
        present = label_values(images)
        shown = ", ".join(str(v) for v in present[:20]) + (" ..." if len(present) > 20 else "")
        return (
            f"the images hold labels [{shown}]; choose one with --label, "
            "or use --invert or --threshold"
            if present
            else "the label map has no non-zero label; use --threshold instead of --label"
        )
    lo, hi = images.min().item(), images.max().item()
    # more foreground comes from a lower level, or from a higher one once inverted
    direction = "lower" if (too == "few") != seg.invert else "higher"
    return (
        f"pixel values span [{lo:g}, {hi:g}]; try a {direction} --threshold, --invert, "
        "or --label for a label map"
    )


def label_values(images: np.ndarray, *, ignore_nonfinite: bool = False) -> list[int]:
    """The non-zero label values present in a label map.

    Parameters
    ----------
    images : ndarray
        Label map of any shape, integer valued (an integer dtype, or floats that are all
        whole numbers, as NIfTI label maps often are).
    ignore_nonfinite : bool, default False
        Skip NaN and infinite values (background under ``nan_as_background``) instead
        of refusing them.

    Returns
    -------
    list of int
        Sorted distinct non-zero values.

    Raises
    ------
    SegmentationError
        If the images are not integer valued (or hold NaN or inf).
    """
    images = np.asarray(images)
    if images.dtype == np.bool_:
        images = images.astype(np.uint8)
    if not np.issubdtype(images.dtype, np.number) or np.iscomplexobj(images):
        raise SegmentationError(f"a label map must hold integers, got dtype {images.dtype}")
    if not np.issubdtype(images.dtype, np.integer):
        if ignore_nonfinite:
            images = images[np.isfinite(images)]
        if not np.isfinite(images).all() or not _is_integer_valued(images):
            raise SegmentationError(
                "the images are not a label map (they hold non-integer values); "
                "--label each needs integer labels, threshold the images with --threshold"
            )
    values = np.unique(images)
    return [int(v) for v in values if v != 0]


def to_phase(mask: np.ndarray, *, dtype: DTypeLike = np.float64) -> np.ndarray:
    """The phase field of a mask: +1 inside, -1 outside.

    Parameters
    ----------
    mask : ndarray of bool
        ``True`` inside, any shape.
    dtype : dtype, default float64
        Data type of the result.

    Returns
    -------
    ndarray
        Same shape as ``mask``, values +1 and -1.

    Raises
    ------
    ParameterError
        If ``mask`` is not boolean.
    """
    mask = np.asarray(mask)
    if mask.dtype != np.bool_:
        raise ParameterError(f"to_phase needs a boolean mask, got dtype {mask.dtype}")
    return np.where(mask, 1, -1).astype(dtype)
