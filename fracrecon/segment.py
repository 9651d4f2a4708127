"""Slice images to inside/outside masks and to the phase field of the solver.

A stack of images becomes a boolean mask (``True`` inside the shape) by one of three rules,
described by a :class:`Segmentation`:

- a fixed level: foreground is ``images > threshold`` (strictly greater);
- Otsu's method: the same rule with the level from :func:`skimage.filters.threshold_otsu`
  computed once over every pixel of the stack (one global level, so that the slices of one
  series are cut at the same intensity). A 0/255 mask image is separated exactly;
- a label map: foreground is ``images == label``, or ``images != 0`` for ``label='any'``.
  A segment may also be given by its name (``segment='right lung'``): a stack read from
  a 3D Slicer segmentation carries its segment table (:func:`segment_table`), and
  :func:`segment_to_mask_stack` looks the name up there (exactly, else in any case) and
  selects that segment's label value.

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

import dataclasses
import logging
import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import DTypeLike

if TYPE_CHECKING:
    from .stack import SliceStack

from .errors import InputError, ParameterError, SegmentationError

__all__ = [
    "NamedSegment",
    "Segmentation",
    "SegmentResult",
    "find_segment",
    "is_segment_name",
    "resolve_segment",
    "segment",
    "segment_to_mask_stack",
    "segment_info",
    "segment_table",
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
    segment : str, optional
        Instead of ``label``: the name of a segment, which :func:`resolve_segment`
        replaces by its label value from the stack's segment table (a 3D Slicer
        segmentation's). See :meth:`of_label`.

    Raises
    ------
    ParameterError
        If a field is outside its allowed values.
    """

    threshold: float | Literal["otsu"] = "otsu"
    invert: bool = False
    label: int | Literal["any"] | None = None
    nan_as_background: bool = False
    segment: str | None = None

    @classmethod
    def of_label(cls, label: int | str | None, **fields) -> Segmentation:
        """The segmentation of a ``--label`` value: an integer (``5`` or ``'5'``) or
        ``'any'`` is ``label``, any other string (but ``'each'``) a segment name
        (``segment``); None thresholds."""
        if is_segment_name(label):
            return cls(segment=str(label), **fields)
        if isinstance(label, str) and label not in ("any", "each"):
            label = int(label)  # is_segment_name: its digits
        return cls(label=label, **fields)  # type: ignore[arg-type]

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

        if self.segment is not None:
            if not isinstance(self.segment, str) or not self.segment.strip():
                raise ParameterError(
                    f"label (a segment name) must not be empty, got {self.segment!r}"
                )
            if self.label is not None:
                raise ParameterError(
                    f"label {self.label!r} and segment {self.segment!r} both choose a label; "
                    "give one"
                )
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
        if self.label is not None or self.segment is not None:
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
        The label selected (a segment name's label value), ``None`` when thresholding.
    foreground_fraction : float
        Fraction of all pixels of the stack that are foreground, in (0, 1).
    empty_slices : tuple of int
        Indices of slices without foreground (the shape ends there).
    segment_name : str or None
        The name of the segment selected by name (as the file writes it), else ``None``.
    """

    mask: np.ndarray
    threshold_used: float | None
    label_used: int | Literal["any"] | None
    foreground_fraction: float
    empty_slices: tuple[int, ...]
    segment_name: str | None = None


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
    if seg.segment is not None:
        raise ParameterError(
            f"segment {seg.segment!r} is a name; segment the stack with "
            "segment_to_mask_stack(stack, seg), which finds it in the stack's segment table, "
            "or give its label value"
        )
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
    :func:`fracrecon.pipeline.reconstruct` takes. A segment name as the label is first
    resolved against the stack's segment table (:func:`resolve_segment`): the result's
    ``label_used`` is its label value, ``segment_name`` the name.
    """
    segmentation, named = resolve_segment(segmentation, stack)
    result = segment(stack.images, segmentation)
    if named is not None:
        result = dataclasses.replace(result, segment_name=named.name)
    return stack.replace_images(result.mask.view(np.uint8)), result


# ---- segments by name ----------------------------------------------------------------

#: Segments a message lists before it gives the count
_SHOWN_SEGMENTS = 4


@dataclass(frozen=True)
class NamedSegment:
    """One segment of a segmentation's table: its name, label value and layer."""

    name: str
    label: int
    layer: int = 0


def is_segment_name(label: object) -> bool:
    """Whether a ``--label`` value names a segment: a string that is not ``'any'``,
    ``'each'`` or an integer (``'5'`` is the label value 5, as on the command line)."""
    if not isinstance(label, str) or label in ("any", "each"):
        return False
    try:
        int(label)
    except ValueError:
        return True
    return False


def segment_info(segments: Sequence[NamedSegment]) -> dict[str, int | str]:
    """The :attr:`~fracrecon.stack.SliceStack.header_info` entries of a segment table:
    ``Segment{N}_Name``, ``Segment{N}_LabelValue`` and ``Segment{N}_Layer`` for
    ``N = 0, 1, ...``, as 3D Slicer's header writes them (what :func:`segment_table`
    reads back)."""
    info: dict[str, int | str] = {}
    for n, s in enumerate(segments):
        info.update(
            {
                f"Segment{n}_Name": s.name,
                f"Segment{n}_LabelValue": s.label,
                f"Segment{n}_Layer": s.layer,
            }
        )
    return info


def segment_table(header_info: Mapping[str, int | str]) -> tuple[NamedSegment, ...]:
    """The segments a stack's ``header_info`` lists (:func:`segment_info`); empty for a
    stack read from anything but a segmentation."""
    segments = []
    while f"Segment{len(segments)}_Name" in header_info:
        n = len(segments)
        segments.append(
            NamedSegment(
                name=str(header_info[f"Segment{n}_Name"]),
                label=int(header_info[f"Segment{n}_LabelValue"]),
                layer=int(header_info.get(f"Segment{n}_Layer", 0)),
            )
        )
    return tuple(segments)


def _listed(segments: Sequence[NamedSegment]) -> str:
    """``'right lung' (label 5), 'left lung' (label 4), ... (7 in all)``; with the layer
    when the segments lie in more than one."""
    layers = len({s.layer for s in segments}) > 1
    shown = ", ".join(
        f"{s.name!r} (label {s.label}" + (f", layer {s.layer})" if layers else ")")
        for s in segments[:_SHOWN_SEGMENTS]
    )
    if len(segments) > _SHOWN_SEGMENTS:
        shown += f", ... ({len(segments)} in all)"
    return shown


def find_segment(
    segments: Sequence[NamedSegment], name: str, *, where: str, layer: int | None = None
) -> NamedSegment:
    """The segment called ``name``: the one of that exact name, else the one whose name
    matches it in any case.

    Parameters
    ----------
    segments : sequence of NamedSegment
        The table of the input (:func:`segment_table`).
    name : str
        The name asked for (``--label NAME``).
    where : str
        The input, for the messages (``'chest.seg.nrrd'``).
    layer : int, optional
        The layer that is read (``--volume-index``): the segment must lie in it.

    Raises
    ------
    InputError
        The input has no segment names, no segment or several segments match ``name``,
        or the segment lies in another layer than ``layer``; one line that lists (some
        of) the segments.
    """
    if not segments:
        raise InputError(
            f"{where} has no segment names (a 3D Slicer .seg.nrrd has them); give --label N "
            "(a label value) or any"
        )
    matches = [s for s in segments if s.name == name]
    if not matches:
        folded = name.strip().casefold()
        matches = [s for s in segments if s.name.strip().casefold() == folded]
    if not matches:
        raise InputError(
            f"{where} has no segment named {name!r}; its segments: {_listed(segments)}; "
            "give --label NAME or N"
        )
    if len(matches) > 1:
        how = "named" if matches[0].name == name else "whose names match, in any case,"
        fix = "its label value with --label N"
        if len({s.layer for s in matches}) > 1:
            fix += " and its layer with --volume-index L"
        raise InputError(
            f"{where} has {len(matches)} segments {how} {name!r}: {_listed(matches)}; give {fix}"
        )
    found = matches[0]
    if layer is not None and layer != found.layer:
        raise InputError(
            f"segment {found.name!r} of {where} is in layer {found.layer}, but --volume-index "
            f"{layer} reads layer {layer}; leave out --volume-index (the name picks its layer) "
            f"or give --volume-index {found.layer}"
        )
    return found


def _input_name(stack: SliceStack) -> str:
    """The input of ``stack`` for a message: ``'chest.seg.nrrd'``, ``'a.png' (and 3 more
    files)``."""
    names = list(dict.fromkeys(re.sub(r"\[\d+\]$", "", s) for s in stack.sources))
    first = repr(names[0]) if names else "the input"
    return first + (f" (and {len(names) - 1} more files)" if len(names) > 1 else "")


def resolve_segment(
    segmentation: Segmentation | None, stack: SliceStack
) -> tuple[Segmentation | None, NamedSegment | None]:
    """``segmentation`` with its ``segment`` name replaced by that segment's label value
    in ``stack``'s segment table, and the segment; ``(segmentation, None)`` when it
    names no segment.

    Raises
    ------
    InputError
        As :func:`find_segment`: the stack has no segment names, the name is unknown or
        ambiguous, or the segment is not in the layer that was read (``header_info``'s
        ``'volume_index'``).
    """
    if segmentation is None or segmentation.segment is None:
        return segmentation, None
    read = stack.header_info.get("volume_index")
    found = find_segment(
        segment_table(stack.header_info),
        segmentation.segment,
        where=_input_name(stack),
        layer=None if read is None else int(read),
    )
    logger.info("segment %r is label %d of layer %d", found.name, found.label, found.layer)
    return dataclasses.replace(segmentation, label=found.label, segment=None), found


def upsample_masks(masks: SliceStack, factor: int) -> SliceStack:
    """The slice masks of ``masks`` on a grid ``factor`` times finer in the plane.

    Each slice's signed distance (:func:`fracrecon.start.signed_distance`, zero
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

    from .start import signed_distance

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
