r"""The start of the solve: the field the flow of one gap begins from.

Every start is a row of :data:`STARTS`, chosen by ``SolverParameters.init`` (``--init``)
and called by :func:`fracrecon.solver.initial_phase` with one signature
(:class:`Start`): the gap's two slice phases ``bottom`` and ``top`` (> 0 inside), the
grid steps ``nh`` across the gap, and, by keyword, the cell side ``cell`` and the
interface parameter ``eps``, the slices beyond the gap ``outer`` (the four-slice start;
None for two slices) and the gap's length in pixels ``gap``. Each returns the
``(nh + 1, Y, X)`` planes from the bottom slice to the top one.

- ``linear`` (the seed paper): :math:`\phi(\theta) = (1 - \theta)\,\phi_b + \theta\,\phi_t`,
  ``theta = k / nh``.
- ``sdf``: :func:`sdf_blend` of the two masks' signed distances ``d`` (in cells), mapped
  to the equilibrium profile of the interface, :math:`\tanh(d h / (\sqrt 2 \varepsilon))`.
- ``aligned``: the same profile of :func:`aligned_blend` (the blend carried along the
  shift that lays one slice onto the other), the shape closing as a dome of
  :data:`START_END_DEPTH` where it ends in the gap.
- ``parts``: the same profile of :func:`fracrecon.parts.part_blend` (each connected part
  carried along its own shift).
- ``fold``: :func:`fold_blend`, the aligned blend with the signed distances clipped to
  :data:`FOLD_CLAMP` of the gap where the slices do not slide (folded anatomy).
- ``auto``: ``fold``, ``aligned`` or ``parts``, chosen once for a whole stack by
  :func:`choose_start` (:func:`fracrecon.pipeline.reconstruct` does it before the
  gaps are solved): whichever predicts each of the stack's own slices best from its
  two neighbours, ``fold`` unless another wins by :data:`AUTO_MARGIN`. Called on one gap
  alone, with no neighbours to choose by, it is ``fold``.

With ``outer`` given, the three signed-distance starts interpolate in z through four
slices (:func:`limited_cubic_blend`) where none of the four is empty or full.

The blends (:func:`signed_distance`, :func:`sdf_blend`, :func:`overlap_shift`,
:func:`aligned_blend`, :func:`cubic_weights`, :func:`limited_cubic_blend`) live here;
:mod:`fracrecon.baselines` and :mod:`fracrecon.parts` build on them.

References
----------
.. [1] S. P. Raya and J. K. Udupa, "Shape-based interpolation of multidimensional
   objects", IEEE Trans. Med. Imaging 9(1), 32-42 (1990).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy import ndimage

from .errors import ParameterError

__all__ = [
    "AUTO_BODIES",
    "AUTO_CHOICES",
    "AUTO_CLOSE",
    "AUTO_MARGIN",
    "AUTO_TRIPLES",
    "FOLD_CLAMP",
    "START_END_DEPTH",
    "START_SLICES",
    "STARTS",
    "Start",
    "StartChoice",
    "auto_start",
    "choose_start",
    "aligned_blend",
    "aligned_start",
    "cubic_weights",
    "limited_cubic_blend",
    "linear_start",
    "overlap_shift",
    "parts_start",
    "sdf_blend",
    "sdf_start",
    "signed_distance",
    "fold_blend",
    "fold_start",
    "start_for",
]

#: Slices a signed-distance start interpolates through: the gap's two, or those and
#: their outer neighbours (the limited cubic, :func:`limited_cubic_blend`).
START_SLICES = (2, 4)

#: ``end_depth`` of the aligned and per-part starts where the shape ends in a gap (one
#: slice empty): it closes two thirds of the way, as a dome (:func:`sdf_blend`; the
#: measurement is in docs/surface-study.md).
START_END_DEPTH = 0.5

#: Gap lengths: the ``fold`` start (:func:`fold_start`) blends the slices' signed
#: distances clipped to this much of the gap (:func:`sdf_blend`'s ``clamp``). On the MNI
#: white matter kept every 4th 1 mm slice it takes the start's surface from 0.445 to
#: 0.373 mm (symmetric RMS; 3D Slicer's 0.428), every 2nd from 0.194 to 0.170; on the
#: 8 phantoms the default's mean RMS is 0.166 / 0.377 / 1.099 mm with it forced, against
#: 0.168 / 0.376 / 1.099 (meshed by distance). ``init='auto'`` takes it first
#: (:data:`AUTO_CHOICES`, docs/method.md).
FOLD_CLAMP = 0.75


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
    clamp: float | None = None,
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

    ``clamp`` (in the units of ``spacing``; None: not used): where neither slice is
    empty or full, the distances blended are clipped to ``[-clamp, clamp]`` (far from
    the blend's surface the full blend is kept, :func:`_merged`). A part of one slice
    that the other does not hold (a branch, a gyrus) is then no longer pulled shut by
    the other slice's distance from it, which grows with how far away that slice's
    contour lies: it ends at ``r / (r + clamp)`` of the gap at the latest for a
    half-width ``r``, not ``r / (r + D)`` with ``D`` that distance; a gap between parts
    (a sulcus) opens the same way. A contour that moves by more than ``clamp`` between
    the slices no longer moves evenly: it stays nearer each slice and crosses faster
    mid-gap (the ``fold`` start, :func:`fold_blend`, docs/method.md). The end rule's
    dome (one slice empty) is not clipped.
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    d_bottom = signed_distance(bottom, spacing)
    d_top = signed_distance(top, spacing)
    if outer is not None and not any(_uniform(m) for m in (outer[0], bottom, top, outer[1])):
        d_below = signed_distance(np.asarray(outer[0], dtype=bool), spacing)
        d_above = signed_distance(np.asarray(outer[1], dtype=bool), spacing)
        four = (d_below, d_bottom, d_top, d_above)
        full = limited_cubic_blend(*four, nh, outer[2], outer[3])
        if clamp is None:
            return full
        clipped = limited_cubic_blend(*(_clipped(d, clamp) for d in four), nh, outer[2], outer[3])
        return _merged(clipped, full, clamp)
    d_bottom, d_top = (
        _end_distance(bottom, d_bottom, d_top, end_depth),
        _end_distance(top, d_top, d_bottom, end_depth),
    )
    theta = (np.arange(nh + 1, dtype=np.float64) / nh)[:, None, None]
    full = (1.0 - theta) * d_bottom[None] + theta * d_top[None]
    if clamp is None or _uniform(bottom) or _uniform(top):
        return full
    clipped = (1.0 - theta) * _clipped(d_bottom, clamp)[None] + theta * _clipped(d_top, clamp)[None]
    return _merged(clipped, full, clamp)


def _clipped(distance: np.ndarray, clamp: float) -> np.ndarray:
    """``distance`` clipped to ``[-clamp, clamp]``."""
    return np.clip(distance, -clamp, clamp)


def _merged(clipped: np.ndarray, full: np.ndarray, clamp: float) -> np.ndarray:
    """The blend of clipped distances where it is within ``clamp`` of 0 (its zero level
    and the band round it), the blend of the full ones where every distance it blends
    was clipped the same way (there the full blend has that sign and at least that
    size): one field with the clipped blend's surface and a distance's size away from
    it, so a flow starts from a saturated phase. Planes 0 and ``nh`` are ``full``'s,
    the slices' own distances."""
    out = np.where(np.abs(clipped) >= clamp * (1.0 - 1e-9), full, clipped)
    out[0], out[-1] = full[0], full[-1]
    return out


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
    drop_floating: bool = True,
    shift: tuple[float, float] | None = None,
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

    A part carried along ``D`` faster than its own width per plane, or one the shift
    does not fit (a branch moving another way, whose moved blend fades out and in
    again), leaves pieces of the moved blend in the middle of the gap that touch
    neither slice: bodies no slice holds. Such a body (a 26-connected piece of the
    inside that touches neither end plane) takes the plain blend's values, which are
    outside there (the plain blend's inside always reaches a slice). On a vessel tree
    drawn every 4th slice that takes 13-voxel pieces off the start and raises its
    predictions of the slices from 0.636 to 0.645 (:func:`choose_start` keeps them:
    with two planes across a double gap they are mostly parts carried faster than their
    width); on the MNI fill it moves CSF's Dice by 0.0001. ``drop_floating=False`` keeps
    them. ``shift``: the masks' :func:`overlap_shift` when the caller has it already.
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    out = sdf_blend(bottom, top, nh, spacing, end_depth=end_depth, outer=outer)
    dy, dx = overlap_shift(bottom, top) if shift is None else shift
    if dy == 0.0 and dx == 0.0:
        return out
    plain = out.copy()
    d_bottom, d_top = out[0], out[nh]
    for k in range(1, nh):
        np.maximum(out[k], _moved(d_bottom, d_top, k / nh, dy, dx), out=out[k])
    if drop_floating:
        floating = _floating(out > 0)
        out[floating] = plain[floating]
    return out


#: Pixels: a slice that the overlap shift moves by more than this keeps the aligned
#: blend in the ``fold`` start (:func:`fold_blend`).
FOLD_STILL = 1.0


def fold_blend(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    spacing: tuple[float, float] = (1.0, 1.0),
    *,
    end_depth: float = 1.0,
    outer: tuple | None = None,
    clamp: float | None = None,
    drop_floating: bool = True,
    shift: tuple[float, float] | None = None,
) -> np.ndarray:
    """:func:`sdf_blend` with ``clamp`` (a part or a gap the other slice lacks ends
    later) where the slices do not slide (:func:`overlap_shift` at most
    :data:`FOLD_STILL` pixels), else :func:`aligned_blend` (a section that slides is
    carried along as before, with its ``drop_floating``). ``shift``: the masks'
    :func:`overlap_shift` when the caller has it already."""
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    shift = overlap_shift(bottom, top) if shift is None else shift
    if _slides(shift):
        return aligned_blend(
            bottom,
            top,
            nh,
            spacing,
            end_depth=end_depth,
            outer=outer,
            drop_floating=drop_floating,
            shift=shift,
        )
    return sdf_blend(bottom, top, nh, spacing, end_depth=end_depth, outer=outer, clamp=clamp)


def _slides(shift: tuple[float, float]) -> bool:
    """Whether an :func:`overlap_shift` makes :func:`fold_blend` the aligned blend."""
    return math.hypot(*shift) > FOLD_STILL


def _moved(d_bottom, d_top, theta: float, dy: float, dx: float) -> np.ndarray:
    """Plane ``theta`` of two distance maps blended along the shift ``(dy, dx)``."""
    moved_bottom = ndimage.shift(d_bottom, (theta * dy, theta * dx), order=1, mode="nearest")
    back = (-(1 - theta) * dy, -(1 - theta) * dx)
    moved_top = ndimage.shift(d_top, back, order=1, mode="nearest")
    return (1.0 - theta) * moved_bottom + theta * moved_top


def _floating(inside: np.ndarray) -> np.ndarray:
    """The voxels of ``inside`` (planes across a gap) in 26-connected pieces that touch
    neither the first plane nor the last: bodies inside the gap that no slice holds."""
    labels, count = ndimage.label(inside, structure=np.ones((3, 3, 3), dtype=bool))
    if count == 0:
        return np.zeros(inside.shape, dtype=bool)
    held = np.zeros(count + 1, dtype=bool)
    held[np.unique(labels[0])] = True
    held[np.unique(labels[-1])] = True
    held[0] = True  # the outside
    return ~held[labels]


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


class Start(Protocol):
    """The signature every row of :data:`STARTS` has.

    Parameters
    ----------
    bottom, top : (Y, X) ndarray
        Phases of the gap's lower and upper slice, > 0 inside.
    nh : int
        Grid steps across the gap.
    cell : float
        Side of a grid cell in box units (``SolverParameters.cell``).
    eps : float
        The interface parameter (``SolverParameters.eps``).
    outer : tuple, optional
        ``(below, above, t_below, t_above)``: the phases (> 0 inside) of the slices
        beyond the gap and their positions in gap lengths, for the four-slice start;
        None: the two slices.
    gap : float, optional
        The gap's length in pixels (the per-part start's search radius).

    Returns
    -------
    (nh + 1, Y, X) float64 ndarray
    """

    def __call__(
        self,
        bottom: np.ndarray,
        top: np.ndarray,
        nh: int,
        *,
        cell: float,
        eps: float,
        outer: tuple | None = None,
        gap: float | None = None,
    ) -> np.ndarray: ...


def _profile(distance: np.ndarray, cell: float, eps: float) -> np.ndarray:
    """Signed distances in cells mapped to the interface profile ``tanh(d h / (sqrt 2 eps))``."""
    return np.tanh(distance * cell / (math.sqrt(2.0) * eps))


def _outer_masks(outer: tuple | None) -> tuple | None:
    """``outer`` with its two phases as masks (> 0 inside)."""
    if outer is None:
        return None
    return (np.asarray(outer[0]) > 0, np.asarray(outer[1]) > 0, outer[2], outer[3])


def linear_start(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    cell: float,
    eps: float,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """The paper's start, ``(1 - theta) bottom + theta top`` (``cell``, ``eps``, ``outer``
    and ``gap`` are not used)."""
    theta = (np.arange(nh + 1, dtype=np.float64) / nh)[:, None, None]
    return (1.0 - theta) * bottom[None] + theta * top[None]


def sdf_start(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    cell: float,
    eps: float,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """The interface profile of :func:`sdf_blend` of the two masks (``gap`` not used)."""
    distance = sdf_blend(bottom > 0, top > 0, nh, outer=_outer_masks(outer))
    return _profile(distance, cell, eps)


def aligned_start(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    cell: float,
    eps: float,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """The interface profile of :func:`aligned_blend` of the two masks, with
    :data:`START_END_DEPTH` (``gap`` not used)."""
    distance = aligned_blend(
        bottom > 0, top > 0, nh, end_depth=START_END_DEPTH, outer=_outer_masks(outer)
    )
    return _profile(distance, cell, eps)


def fold_start(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    cell: float,
    eps: float,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """The interface profile of :func:`fold_blend` of the two masks, with
    :data:`START_END_DEPTH` and the distances clipped to :data:`FOLD_CLAMP` of the gap's
    length ``gap`` in pixels (no ``gap``: not clipped): for folded anatomy, where a fold
    or a gyrus that ends in the gap is otherwise pulled shut early by the other slice."""
    clamp = None if gap is None else FOLD_CLAMP * float(gap)
    distance = fold_blend(
        bottom > 0,
        top > 0,
        nh,
        end_depth=START_END_DEPTH,
        outer=_outer_masks(outer),
        clamp=clamp,
    )
    return _profile(distance, cell, eps)


def parts_start(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    cell: float,
    eps: float,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """The interface profile of :func:`fracrecon.parts.part_blend` of the two masks, with
    :data:`START_END_DEPTH`; ``gap`` sets its search radius."""
    from .parts import part_blend  # parts builds on this module's blends

    distance = part_blend(
        bottom > 0, top > 0, nh, end_depth=START_END_DEPTH, gap=gap, outer=_outer_masks(outer)
    )
    return _profile(distance, cell, eps)


def auto_start(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    *,
    cell: float,
    eps: float,
    outer: tuple | None = None,
    gap: float | None = None,
) -> np.ndarray:
    """``init='auto'`` on one gap alone: :func:`fold_start` (a stack chooses between
    :data:`AUTO_CHOICES` by :func:`choose_start` before its gaps are solved)."""
    return fold_start(bottom, top, nh, cell=cell, eps=eps, outer=outer, gap=gap)


#: The starts by name (``SolverParameters.init``, ``--init``): adding a start adds a row.
STARTS: dict[str, Start] = {
    "linear": linear_start,
    "sdf": sdf_start,
    "aligned": aligned_start,
    "parts": parts_start,
    "auto": auto_start,
    "fold": fold_start,
}

#: What ``init='auto'`` chooses between, the first unless another wins by
#: :data:`AUTO_MARGIN`. ``fold`` first: on the MNI white matter at 4 mm gaps its mesh is
#: 0.403 mm (symmetric RMS) from the truth against aligned's 0.469 (3D Slicer's 0.429),
#: and its predictions of the slices are within 0.004 of aligned's; ``aligned`` wins
#: where a surface nearly parallel to the slices moves farther than the clip (a ball
#: that grows fast), ``parts`` where thin parts move their own way (docs/method.md,
#: "The defaults, and why").
AUTO_CHOICES = ("fold", "aligned", "parts")

#: Leave-one-slice-out Dice a start must win by to replace the first choice. On the MNI
#: tissue maps drawn every 4th slice fold predicts as well as the others or better (GM
#: 0.7984 against aligned's 0.7984 and parts' 0.7981, WM 0.7871 against 0.7871 and 0.7798,
#: CSF 0.3868 against 0.3891 and 0.3687); on the code-made rib cage parts wins by 0.11 to
#: 0.23 (docs/method.md, "The defaults, and why").
AUTO_MARGIN = 0.01

#: At most this many slices (evenly spread over the stack) are predicted from their
#: neighbours to choose the start.
AUTO_TRIPLES = 16

#: Where two starts predict the slices within :data:`AUTO_CLOSE` of each other, the
#: other one is taken when the first breaks the stack into at least this fraction (and
#: at least one) more 6-connected bodies (each gap's blend at its middle plane): a vessel
#: tree drawn every 4th slice is one body by the per-part start and four by the aligned
#: start, whose predictions score 0.629 and 0.636; the MNI white matter is 80 and 87
#: (a quarter more would be 100), the grey matter 207 and 195.
AUTO_BODIES = 0.25

#: How close two starts' predictions must be for their bodies to decide.
AUTO_CLOSE = 0.02

_AUTO_BORDER = 8  # pixels round a triple's foreground that its blends are computed on


@dataclass(frozen=True)
class StartChoice:
    """What ``init='auto'`` chose for a stack, and why.

    Attributes
    ----------
    chosen : str
        The start the stack's gaps are solved from (a row of :data:`STARTS`).
    scores : dict
        Start name -> Dice of its predictions of the stack's own slices, each from the
        slice before and the slice after it (the middle plane of the start across that
        double gap), over all the slices tried; empty when none could be tried.
    slices : int
        How many slices were predicted.
    bodies : dict
        Start name -> 6-connected bodies over the stack (:func:`choose_start`), for the
        starts whose predictions were too close to call; empty otherwise.
    """

    chosen: str
    scores: dict = field(default_factory=dict)
    slices: int = 0
    bodies: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "chosen": self.chosen,
            "scores": {k: round(float(v), 6) for k, v in self.scores.items()},
            "slices": self.slices,
            "bodies": dict(self.bodies),
        }


def _triples(masks: np.ndarray) -> list[int]:
    """The middle slices tried: some foreground in the three, at most AUTO_TRIPLES."""
    middles = [i for i in range(1, len(masks) - 1) if masks[i - 1 : i + 2].any()]
    if len(middles) > AUTO_TRIPLES:
        picks = np.linspace(0, len(middles) - 1, AUTO_TRIPLES).round().astype(int)
        middles = [middles[p] for p in np.unique(picks)]
    return middles


def _box(masks: np.ndarray) -> tuple[slice, slice]:
    """The in-plane box round the foreground of ``masks`` (Z, Y, X), _AUTO_BORDER wider."""
    rows = np.flatnonzero(masks.any(axis=(0, 2)))
    cols = np.flatnonzero(masks.any(axis=(0, 1)))
    return (
        slice(max(rows[0] - _AUTO_BORDER, 0), rows[-1] + _AUTO_BORDER + 1),
        slice(max(cols[0] - _AUTO_BORDER, 0), cols[-1] + _AUTO_BORDER + 1),
    )


def _predicted(name: str, bottom, top, theta: float, gap: float, shift=None) -> np.ndarray:
    """Inside of the plane at ``theta`` of start ``name``'s blend across a gap (``shift``:
    the masks' :func:`overlap_shift`, for aligned and fold, when the caller has it)."""
    nh = 2 if abs(theta - 0.5) < 1e-9 else 8
    plane = min(max(int(round(theta * nh)), 1), nh - 1)
    # aligned and fold keep floating pieces: with two planes from each slice a thin part
    # carried faster than its width per plane would float in the middle one, which
    # cubic cells do not see
    kept = {"end_depth": START_END_DEPTH, "drop_floating": False, "shift": shift}
    if name == "aligned":
        return aligned_blend(bottom, top, nh, **kept)[plane] > 0
    if name == "fold":
        return fold_blend(bottom, top, nh, clamp=FOLD_CLAMP * gap, **kept)[plane] > 0
    phases = np.where(bottom, 1.0, -1.0), np.where(top, 1.0, -1.0)
    return STARTS[name](*phases, nh, cell=1.0, eps=1.0, gap=gap)[plane] > 0


def _predictions(choices, bottom, top, theta: float, gap: float) -> dict:
    """Start name -> :func:`_predicted` of each of ``choices``; the overlap shift found
    once, and fold's prediction where it slides is aligned's (the same blend)."""
    shift = overlap_shift(bottom, top) if {"aligned", "fold"} & set(choices) else None
    got: dict = {}
    for name in choices:
        same = "aligned" if name == "fold" and _slides(shift) else name
        if same not in got:
            got[same] = _predicted(same, bottom, top, theta, gap, shift)
        got[name] = got[same]
    return {name: got[name] for name in choices}


def choose_start(
    masks: np.ndarray,
    positions: np.ndarray,
    spacing: tuple[float, float] = (1.0, 1.0),
    choices: tuple[str, ...] = AUTO_CHOICES,
) -> StartChoice:
    """The start ``init='auto'`` takes for a stack: the one that predicts its slices best.

    Each slice ``i`` (at most :data:`AUTO_TRIPLES`, spread evenly over those with some
    foreground in it or a neighbour) is predicted from slices ``i - 1`` and ``i + 1``:
    the plane at its own position in each start's blend across that double gap (two
    slices, the gap's length setting the per-part search radius), on the box round the
    three slices' foreground. Each start's predictions are scored by one Dice over all
    of them against the slices themselves. The first of ``choices`` is kept unless
    another scores :data:`AUTO_MARGIN` more, or scores within that margin and makes
    fewer bodies of the stack (:data:`AUTO_BODIES`). Fewer than three slices: the first
    choice.

    Parameters
    ----------
    masks : (Z, Y, X) bool ndarray
        The slice masks, sorted by position.
    positions : (Z,) ndarray
        Their positions along the stack, strictly increasing.
    spacing : (dy, dx)
        Pixel spacing, in the units of ``positions``.
    choices : tuple of str
        Rows of :data:`STARTS` to choose between.
    """
    masks = np.asarray(masks, dtype=bool)
    positions = np.asarray(positions, dtype=np.float64)
    for name in choices:
        start_for(name)
    middles = _triples(masks)
    if not middles:
        return StartChoice(choices[0])
    hits = dict.fromkeys(choices, 0)
    totals = dict.fromkeys(choices, 0)
    for i in middles:
        three = masks[i - 1 : i + 2]
        box = _box(three)
        bottom, middle, top = (m[box] for m in three)
        span = positions[i + 1] - positions[i - 1]
        theta = (positions[i] - positions[i - 1]) / span
        predicted = _predictions(choices, bottom, top, theta, span / min(spacing))
        for name, got in predicted.items():
            hits[name] += 2 * int(np.count_nonzero(got & middle))
            totals[name] += int(np.count_nonzero(got)) + int(np.count_nonzero(middle))
    scores = {n: (hits[n] / totals[n] if totals[n] else 1.0) for n in choices}
    chosen = choices[0]
    for name in choices[1:]:
        if scores[name] > scores[chosen] + AUTO_MARGIN:
            chosen = name
    bodies: dict = {}
    close = [  # within AUTO_CLOSE, not the very same predictions (no evidence either way)
        n
        for n in choices
        if n != chosen and scores[chosen] != scores[n] >= scores[chosen] - AUTO_CLOSE
    ]
    if close:  # too close to call by the predictions: the one that breaks fewer bodies
        bodies = _bodies(masks, positions, spacing, (chosen, *close))
        for name in close:
            if bodies[chosen] >= bodies[name] + max(1, AUTO_BODIES * bodies[name]):
                chosen = name
    return StartChoice(chosen, scores, len(middles), bodies)


def _bodies(masks: np.ndarray, positions: np.ndarray, spacing: tuple, names) -> dict:
    """Start name -> 6-connected bodies of that start over the whole stack, for each of
    ``names``: each gap's blend at its middle plane (two slices, :func:`_predictions`; on
    the box round the stack's foreground)."""
    box = _box(masks)
    planes = {n: np.zeros((2 * len(masks) - 1, *masks[0][box].shape), bool) for n in names}
    for i in range(len(masks) - 1):
        bottom, top = masks[i][box], masks[i + 1][box]
        middle = {}
        if bottom.any() or top.any():
            gap = (positions[i + 1] - positions[i]) / min(spacing)
            middle = _predictions(names, bottom, top, 0.5, gap)
        for name in names:
            planes[name][2 * i], planes[name][2 * i + 2] = bottom, top
            if middle:
                planes[name][2 * i + 1] = middle[name]
    return {name: int(ndimage.label(planes[name])[1]) for name in names}


def start_for(name: str) -> Start:
    """The row ``name`` of :data:`STARTS`; an unknown name is refused with the choices."""
    try:
        return STARTS[name]
    except KeyError:
        choices = ", ".join(repr(n) for n in STARTS)
        raise ParameterError(f"init must be one of {choices}, got {name!r}") from None
