"""Per-part correspondence between two slices, for the start of the solve.

The whole-slice starts (:func:`fracrecon.start.sdf_blend`,
:func:`fracrecon.start.aligned_blend`) move every part of a slice by one offset. Thin
parts that move their own way between slices (ribs, vessels, the branches of a fork) are
then blended with nothing that overlaps them and close half-way, and a part that ends
inside the gap is never closed by the end rule, which applies only to a whole empty slice.
:func:`part_blend` matches the connected parts of the two slices and blends each matched
pair along its own shift.

Rules (:func:`match_parts`; the constants below were chosen on the rib-cage probe,
``tools/parts_probe.py``):

- parts are the 8-connected components of each mask (``scipy.ndimage.label`` with a 3x3
  structure);
- a bottom part ``a`` and a top part ``b`` are a candidate pair when their bounding boxes
  lie within the search radius ``R = max(MIN_RADIUS, SIZE_RADIUS * diameter,
  GAP_RADIUS * gap)`` of each other (pixels; ``diameter`` the larger part's equivalent
  diameter ``2 sqrt(area / pi)``, ``gap`` the gap's length in pixels);
- the pair's shift is the :func:`fracrecon.start.overlap_shift` of the two parts'
  masks alone, cropped to a box round them; the pair is accepted when that shift is at
  most ``R`` and the overlap after it (at the shift rounded to whole pixels) is at least
  ``MIN_OVERLAP`` of the smaller part; only a pair whose overlap also covers
  ``MIN_OVERLAP`` of the larger part (two sections alike) may be taken one to one, so a
  speck or a half that splits from a larger part is joined as a split, not matched;
- a pair's score is the overlap as a fraction of the larger part (so a speck does not
  take an organ's partner) less ``SHIFT_PENALTY * |shift| / R`` (so, between parts of
  one size, the shorter shift wins: a neighbour is further away); one-to-one
  pairs are taken greedily, best score first, each when neither part is taken yet; a
  pair left over is kept when one of its parts is still free and the two overlap
  without a shift (a split or a merge), not when they only overlap after a shift (a
  neighbour);
- the kept pairs link parts into groups: a group of one bottom and one top part is
  carried along its shift (the rule of :func:`fracrecon.start.aligned_blend` on the
  pair alone: the moved blend united with the pair's own plain blend); a larger group
  (one part to many) keeps the whole-slice rule,
  :func:`fracrecon.start.aligned_blend` of the group's parts alone; a part in no
  group ends inside the gap as a dome (the end rule of
  :func:`fracrecon.start.sdf_blend` applied to that part alone), united with the
  plain blend of it and the other slice's parts it overlaps without a shift, if any.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .errors import ParameterError
from .start import (
    aligned_blend,
    limited_cubic_blend,
    overlap_shift,
    sdf_blend,
    signed_distance,
)

__all__ = [
    "GAP_RADIUS",
    "MARGIN",
    "MIN_OVERLAP",
    "MIN_RADIUS",
    "SHIFT_PENALTY",
    "SIZE_RADIUS",
    "PartMatch",
    "match_parts",
    "part_blend",
]

#: 8-connectivity in the plane: parts that touch at a corner are one part.
CONNECTIVITY = np.ones((3, 3), dtype=bool)
#: The search radius is never below this many pixels.
MIN_RADIUS = 3.0
#: The search radius in units of the larger part's equivalent diameter (the
#: ``moving_disk`` phantom's section moves 2.3 diameters a gap at every 2nd slice).
SIZE_RADIUS = 3.0
#: The search radius in units of the gap's length in pixels (a section of a tube at 45
#: degrees to the slices moves one gap length).
GAP_RADIUS = 2.0
#: Overlap after the shift, as a fraction of the smaller part, for a pair to be accepted.
MIN_OVERLAP = 0.5
#: How much a longer shift lowers a pair's score (at the full search radius).
SHIFT_PENALTY = 0.1
#: Pixels round a piece's parts in the box it is blended in. Beyond it the piece is
#: at least this far outside, where the start's interface profile is flat.
MARGIN = 8


@dataclass(frozen=True)
class PartMatch:
    """How the parts of two slices correspond (:func:`match_parts`).

    Attributes
    ----------
    bottom_labels, top_labels : (Y, X) int ndarray
        The parts of each slice, ``1..n`` (0 outside).
    pairs : tuple of (int, int, float, float)
        ``(bottom label, top label, dy, dx)``: one-to-one pairs and the shift in pixels
        that lays the bottom part onto the top one.
    groups : tuple of (tuple of int, tuple of int)
        ``(bottom labels, top labels)``: parts that split or merge (one to many).
    unmatched_bottom, unmatched_top : tuple of int
        Parts with no partner: they end inside the gap.
    """

    bottom_labels: np.ndarray
    top_labels: np.ndarray
    pairs: tuple[tuple[int, int, float, float], ...]
    groups: tuple[tuple[tuple[int, ...], tuple[int, ...]], ...]
    unmatched_bottom: tuple[int, ...]
    unmatched_top: tuple[int, ...]


@dataclass(frozen=True)
class _Candidate:
    bottom: int  # 0-based part index
    top: int
    shift: tuple[float, float]
    score: float
    touching: bool  # the parts overlap without a shift
    alike: bool  # the overlap after the shift covers MIN_OVERLAP of the larger part too


def _label(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels, ``(n, 4)`` boxes ``(y0, y1, x0, x1)`` and areas of a mask's parts."""
    labels, n = ndimage.label(mask, structure=CONNECTIVITY)
    boxes = np.array(
        [[s[0].start, s[0].stop, s[1].start, s[1].stop] for s in ndimage.find_objects(labels)],
        dtype=np.int64,
    ).reshape(n, 4)
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    return labels, boxes, areas


def _window(boxes: list[np.ndarray], shape: tuple[int, int], margin: int) -> tuple:
    """The slices of the box round ``boxes``, grown by ``margin`` and held to ``shape``."""
    stacked = np.array(boxes)
    y0 = max(int(stacked[:, 0].min()) - margin, 0)
    y1 = min(int(stacked[:, 1].max()) + margin, shape[0])
    x0 = max(int(stacked[:, 2].min()) - margin, 0)
    x1 = min(int(stacked[:, 3].max()) + margin, shape[1])
    return (slice(y0, y1), slice(x0, x1))


def _overlap_at(a: np.ndarray, b: np.ndarray, iy: int, ix: int) -> int:
    """Pixels of ``a`` moved by ``(iy, ix)`` that fall on ``b``."""
    ny, nx = a.shape
    ya, yb = slice(max(0, -iy), min(ny, ny - iy)), slice(max(0, iy), min(ny, ny + iy))
    xa, xb = slice(max(0, -ix), min(nx, nx - ix)), slice(max(0, ix), min(nx, nx + ix))
    return int(np.count_nonzero(a[ya, xa] & b[yb, xb]))


def _candidates(bottom: tuple, top: tuple, gap_px: float) -> list[_Candidate]:
    """Accepted pairs of a bottom and a top part (the rules in the module docstring)."""
    (b_labels, b_boxes, b_areas), (t_labels, t_boxes, t_areas) = bottom, top
    diameter_b = 2.0 * np.sqrt(b_areas / math.pi)
    diameter_t = 2.0 * np.sqrt(t_areas / math.pi)
    radius = np.maximum(
        np.maximum(SIZE_RADIUS * np.maximum(diameter_b[:, None], diameter_t[None, :]), MIN_RADIUS),
        GAP_RADIUS * gap_px,
    )
    apart_y = np.maximum(
        b_boxes[:, None, 0] - t_boxes[None, :, 1], t_boxes[None, :, 0] - b_boxes[:, None, 1]
    )
    apart_x = np.maximum(
        b_boxes[:, None, 2] - t_boxes[None, :, 3], t_boxes[None, :, 2] - b_boxes[:, None, 3]
    )
    near = np.hypot(np.maximum(apart_y, 0), np.maximum(apart_x, 0)) <= radius
    found = []
    for i, j in zip(*np.nonzero(near), strict=True):
        window = _window([b_boxes[i], t_boxes[j]], b_labels.shape, 1)
        a = b_labels[window] == i + 1
        b = t_labels[window] == j + 1
        dy, dx = overlap_shift(a, b)
        length = math.hypot(dy, dx)
        if length > radius[i, j]:
            continue
        overlap = _overlap_at(a, b, round(dy), round(dx))
        if overlap < MIN_OVERLAP * min(b_areas[i], t_areas[j]):
            continue
        score = overlap / max(b_areas[i], t_areas[j]) - SHIFT_PENALTY * length / radius[i, j]
        alike = overlap >= MIN_OVERLAP * max(b_areas[i], t_areas[j])
        found.append(
            _Candidate(int(i), int(j), (dy, dx), float(score), bool((a & b).any()), bool(alike))
        )
    return found


def _kept(candidates: list[_Candidate]) -> list[_Candidate]:
    """One-to-one pairs, best score first, then the splits and merges.

    Greedy: the pairs of like parts (``alike``) in order of score (ties to the lower
    labels), each kept when neither of its parts is taken yet. Then a pair left over is
    kept when one of its parts is still free and the two overlap without a shift: the
    free part splits from or merges into the taken one, and the pair's parts become one
    group.
    """
    order = sorted(candidates, key=lambda c: (-c.score, c.bottom, c.top))
    taken_bottom: set[int] = set()
    taken_top: set[int] = set()
    kept = []
    for c in order:
        if c.alike and c.bottom not in taken_bottom and c.top not in taken_top:
            kept.append(c)
            taken_bottom.add(c.bottom)
            taken_top.add(c.top)
    joined = [
        c
        for c in order
        if c.touching and c not in kept and (c.bottom not in taken_bottom or c.top not in taken_top)
    ]
    return kept + joined


def match_parts(bottom: np.ndarray, top: np.ndarray, *, gap_px: float = 0.0) -> PartMatch:
    """Match the connected parts of two slice masks (rules in the module docstring).

    Parameters
    ----------
    bottom, top : (Y, X) bool ndarray
    gap_px : float
        The gap's length in pixels, for the search radius (``GAP_RADIUS * gap_px``).

    Returns
    -------
    PartMatch
    """
    bottom_parts = _label(np.asarray(bottom, dtype=bool))
    top_parts = _label(np.asarray(top, dtype=bool))
    n_bottom, n_top = len(bottom_parts[2]), len(top_parts[2])
    kept = _kept(_candidates(bottom_parts, top_parts, gap_px))
    graph = coo_matrix(
        (np.ones(len(kept)), ([c.bottom for c in kept], [n_bottom + c.top for c in kept])),
        shape=(n_bottom + n_top, n_bottom + n_top),
    )
    _, component = connected_components(graph, directed=False)
    members: dict[int, list[int]] = {}
    for node, comp in enumerate(component):
        members.setdefault(int(comp), []).append(node)
    shift = {(c.bottom, c.top): c.shift for c in kept}
    pairs, groups, lone_bottom, lone_top = [], [], [], []
    for nodes in members.values():
        b = tuple(n + 1 for n in nodes if n < n_bottom)
        t = tuple(n - n_bottom + 1 for n in nodes if n >= n_bottom)
        if not t:
            lone_bottom.extend(b)
        elif not b:
            lone_top.extend(t)
        elif len(b) == 1 and len(t) == 1:
            pairs.append((b[0], t[0], *shift[(b[0] - 1, t[0] - 1)]))
        else:
            groups.append((b, t))
    return PartMatch(
        bottom_parts[0],
        top_parts[0],
        tuple(sorted(pairs)),
        tuple(sorted(groups)),
        tuple(sorted(lone_bottom)),
        tuple(sorted(lone_top)),
    )


def _moved_pair(d_bottom: np.ndarray, d_top: np.ndarray, nh: int, shift: tuple) -> np.ndarray:
    """Planes of two distance maps blended along ``shift`` (as in ``aligned_blend``)."""
    dy, dx = shift
    out = np.empty((nh + 1, *d_bottom.shape))
    out[0], out[nh] = d_bottom, d_top
    for k in range(1, nh):
        theta = k / nh
        if dy == 0.0 and dx == 0.0:
            out[k] = (1.0 - theta) * d_bottom + theta * d_top
            continue
        moved_bottom = ndimage.shift(d_bottom, (theta * dy, theta * dx), order=1, mode="nearest")
        moved_top = ndimage.shift(
            d_top, (-(1 - theta) * dy, -(1 - theta) * dx), order=1, mode="nearest"
        )
        out[k] = (1.0 - theta) * moved_bottom + theta * moved_top
    return out


def _dome(distance: np.ndarray, nh: int, end_depth: float, at_top: bool) -> np.ndarray:
    """The end rule for one part: its distance blended with ``-end_depth * max``."""
    theta = (np.arange(nh + 1, dtype=np.float64) / nh)[:, None, None]
    weight = theta if at_top else 1.0 - theta
    return weight * distance[None] - (1.0 - weight) * end_depth * float(distance.max())


#: A pair whose shift is at most this many pixels does not move: with the slices beyond
#: the gap given (``outer``), its plain blend is the four-slice limited cubic
#: (:func:`fracrecon.start.limited_cubic_blend`). A part that moves keeps the line:
#: the cubic through slices where it is elsewhere would carry it on past its path.
STILL = 1.0


def _outer_distances(outer: tuple | None, spacing: tuple) -> tuple | None:
    """The signed distances of the slices beyond the gap, or None where they are not given
    or one is empty or full (the four-slice start's fallback to the line)."""
    if outer is None:
        return None
    below, above = (np.asarray(m, dtype=bool) for m in outer[:2])
    if any(m.all() or not m.any() for m in (below, above)):
        return None
    return signed_distance(below, spacing), signed_distance(above, spacing), outer[2], outer[3]


def _plain_pair(d_bottom, d_top, nh: int, shift: tuple, window: tuple, far) -> np.ndarray:
    """A pair's own plain blend: the line, or the four-slice limited cubic for a pair that
    does not move when the slices beyond the gap are given (``far``)."""
    if far is None or math.hypot(*shift) > STILL:
        return _moved_pair(d_bottom, d_top, nh, (0.0, 0.0))
    below, above, t_below, t_above = far
    return limited_cubic_blend(below[window], d_bottom, d_top, above[window], nh, t_below, t_above)


def _pieces(match: PartMatch, nh: int, spacing: tuple, end_depth: float, far=None):
    """``(window, planes)`` of every pair, group and part with no partner (``far``: the
    outer slices' distances, :func:`_outer_distances`)."""
    b_labels, t_labels = match.bottom_labels, match.top_labels
    shape = b_labels.shape
    b_boxes = ndimage.find_objects(b_labels)
    t_boxes = ndimage.find_objects(t_labels)

    def box(s: tuple) -> np.ndarray:
        return np.array([s[0].start, s[0].stop, s[1].start, s[1].stop])

    for i, j, dy, dx in match.pairs:
        window = _window([box(b_boxes[i - 1]), box(t_boxes[j - 1])], shape, MARGIN)
        d_bottom = signed_distance(b_labels[window] == i, spacing)
        d_top = signed_distance(t_labels[window] == j, spacing)
        planes = _moved_pair(d_bottom, d_top, nh, (dy, dx))
        np.maximum(planes, _plain_pair(d_bottom, d_top, nh, (dy, dx), window, far), out=planes)
        yield window, planes
    for bottom_ids, top_ids in match.groups:
        boxes = [box(b_boxes[i - 1]) for i in bottom_ids] + [box(t_boxes[j - 1]) for j in top_ids]
        window = _window(boxes, shape, MARGIN)
        bottom = np.isin(b_labels[window], bottom_ids)
        top = np.isin(t_labels[window], top_ids)
        yield window, aligned_blend(bottom, top, nh, spacing, end_depth=end_depth)
    for at_top, lone, labels, other in (
        (False, match.unmatched_bottom, b_labels, t_labels),
        (True, match.unmatched_top, t_labels, b_labels),
    ):
        boxes = t_boxes if at_top else b_boxes
        other_boxes = b_boxes if at_top else t_boxes
        for i in lone:
            part = labels == i
            touched = np.unique(other[part])
            touched = touched[touched > 0]
            extent = [box(boxes[i - 1])] + [box(other_boxes[j - 1]) for j in touched]
            window = _window(extent, shape, MARGIN)
            distance = signed_distance(part[window], spacing)
            planes = _dome(distance, nh, end_depth, at_top)
            if touched.size:
                d_other = signed_distance(np.isin(other[window], touched), spacing)
                plain = _moved_pair(
                    d_other if at_top else distance, distance if at_top else d_other, nh, (0.0, 0.0)
                )
                np.maximum(planes, plain, out=planes)
            yield window, planes


def part_blend(
    bottom: np.ndarray,
    top: np.ndarray,
    nh: int,
    spacing: tuple[float, float] = (1.0, 1.0),
    *,
    end_depth: float = 0.5,
    gap: float | None = None,
    outer: tuple | None = None,
) -> np.ndarray:
    """``(nh + 1, Y, X)`` signed distances across a gap, each part carried its own way.

    The parts of the two slices are matched (:func:`match_parts`). Each one-to-one pair
    is blended along its own shift, from its own distance maps (computed on the pair
    alone, so the other parts do not pull on it): plane ``theta`` is the bottom part's
    distance moved by ``theta * D`` blended with the top part's moved back by
    ``(1 - theta) * D``, united with the pair's own plain blend (for a section that only
    slides the plain blend lies inside the moved one; where it changes shape as it
    slides, the union keeps what either holds). A group that splits or merges is the
    :func:`fracrecon.start.aligned_blend` of its parts alone (today's union rule).
    A part with no partner closes as a dome at ``1 / (1 + end_depth)`` of the gap
    (the end rule of :func:`fracrecon.start.sdf_blend`, with the part's own
    maximum distance), united with its plain blend with the other slice's parts it
    overlaps, if any. The planes are the union (the larger distance) of all of these;
    each is computed in a box :data:`MARGIN` pixels round its parts, and away from every
    box the planes are the plain blend of the two slices (there at least ``MARGIN``
    pixels outside). The whole-slice plain blend is not united in inside the boxes: it
    blends each part with the nearest part of the other slice, whichever pair that
    belongs to, and so leaves a stub of a carried part behind, cut off from it, and
    closes parts that do not overlap half-way, the losses this function exists to undo.

    With one slice empty every part of the other closes as its own dome (one part:
    exactly :func:`fracrecon.start.sdf_blend`); with a slice full, or both empty, it
    is :func:`fracrecon.start.sdf_blend`.

    Parameters
    ----------
    bottom, top : (Y, X) bool ndarray
        Masks of the gap's lower and upper slice.
    nh : int
        Grid steps across the gap (``nh + 1`` planes).
    spacing : (dy, dx)
        Pixel spacing; the distances are in its units.
    end_depth : float
        The end rule's depth (``fracrecon.start.START_END_DEPTH`` is 0.5).
    gap : float, optional
        The gap's length in the units of ``spacing``, for the matching radius; by
        default ``nh * min(spacing)`` (cubic cells, the pipeline's ``--nh auto``).
    outer : tuple, optional
        ``(below, above, t_below, t_above)``: the masks of the slices beyond the gap and
        their positions in gap lengths. A pair that does not move (shift at most
        :data:`STILL` pixels) then has the four-slice limited cubic as its plain blend
        (:func:`fracrecon.start.limited_cubic_blend`, the outer slices' distances
        taken over the whole slice); everything else is as without it.

    Returns
    -------
    (nh + 1, Y, X) float ndarray
        Positive inside; planes 0 and ``nh`` are the slices' own signed distances
        (:func:`fracrecon.start.signed_distance`), but for an empty slice next to a
        partial one, which holds the end rule's constant as in ``sdf_blend``.
    """
    bottom = np.asarray(bottom, dtype=bool)
    top = np.asarray(top, dtype=bool)
    if bottom.shape != top.shape or bottom.ndim != 2:
        raise ParameterError(f"two 2D masks of one shape needed, got {bottom.shape}, {top.shape}")
    if int(nh) != nh or nh < 1:
        raise ParameterError(f"nh must be an integer >= 1, got {nh}")
    if not end_depth >= 0.0:
        raise ParameterError(f"end_depth must be >= 0, got {end_depth}")
    nh = int(nh)
    gap_px = (nh * min(spacing) if gap is None else float(gap)) / min(spacing)
    plain = sdf_blend(bottom, top, nh, spacing, end_depth=end_depth)
    if bottom.all() or top.all() or not (bottom.any() or top.any()):
        return plain
    match = match_parts(bottom, top, gap_px=gap_px)
    covered = np.zeros(bottom.shape, dtype=bool)
    pieces = list(_pieces(match, nh, spacing, end_depth, _outer_distances(outer, spacing)))
    for window, _ in pieces:
        covered[window] = True
    ends = plain[0].copy(), plain[nh].copy()  # the slices' own signed distances
    plain[:, covered] = -np.inf
    for window, planes in pieces:
        np.maximum(plain[(slice(None), *window)], planes, out=plain[(slice(None), *window)])
    plain[0], plain[nh] = ends
    return plain
