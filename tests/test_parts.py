"""Per-part correspondence (fracrecon.parts) against shapes whose planes are known."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage
from skimage import measure

from fracrecon.errors import ParameterError
from fracrecon.parts import match_parts, part_blend
from fracrecon.start import aligned_blend, overlap_shift, sdf_blend, signed_distance

SHAPE = (64, 96)


def disk(cy: float, cx: float, r: float, shape: tuple[int, int] = SHAPE) -> np.ndarray:
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (yy - cy) ** 2 + (xx - cx) ** 2 < r * r


def parts_of(plane: np.ndarray) -> list[tuple[float, float, float]]:
    """``(cy, cx, equivalent radius)`` of each 8-connected part of ``plane > 0``, by x.

    The centre is weighted by the distance inside (sub-pixel, where a mask's own centroid
    moves in whole-pixel steps); the radius is the mask's equivalent radius.
    """
    mask = plane > 0
    labels, n = ndimage.label(mask, structure=np.ones((3, 3)))
    found = []
    for k in range(1, n + 1):
        cy, cx = ndimage.center_of_mass(np.where(labels == k, plane, 0.0))
        found.append((cy, cx, math.sqrt(np.count_nonzero(labels == k) / math.pi)))
    return sorted(found, key=lambda p: p[1])


def contour_radius(plane: np.ndarray) -> float:
    """Equivalent radius of the area inside the zero contours of ``plane`` (sub-pixel)."""
    area = 0.0
    for c in measure.find_contours(plane, 0.0):
        area += abs(0.5 * np.sum(c[:-1, 0] * c[1:, 1] - c[1:, 0] * c[:-1, 1]))
    return math.sqrt(area / math.pi)


def dome_radius(r: float, theta: float, end_depth: float = 0.5) -> float:
    """Radius of a disk's section at ``theta`` under the end rule: ``(1 - theta)(r - rho)
    - theta * end_depth * r = 0``, or 0 once it has closed."""
    return max(r * (1.0 - theta * (1.0 + end_depth)) / (1.0 - theta), 0.0)


@pytest.mark.parametrize("shift", [(0.0, 10.0), (3.0, 7.5)])
def test_a_sliding_disk_is_carried_along_aligned_blends_shift(shift):
    r = 6.0
    bottom = disk(30, 30, r)
    top = disk(30 + shift[0], 30 + shift[1], r)
    nh = 10
    out = part_blend(bottom, top, nh)
    dy, dx = overlap_shift(bottom, top)
    reference = aligned_blend(bottom, top, nh, end_depth=0.5)
    slice_radius = parts_of(signed_distance(bottom))[0][2]
    for k in range(nh + 1):
        ((cy, cx, radius),) = parts_of(out[k])
        assert cy == pytest.approx(30 + k / nh * dy, abs=0.25)
        assert cx == pytest.approx(30 + k / nh * dx, abs=0.25)
        assert radius == pytest.approx(slice_radius, abs=0.5)
    # near the surface (5 px either side) the field is aligned_blend's, value for value:
    # for one part the pair's rule is the whole slice's
    band = np.abs(reference) < 5.0
    np.testing.assert_allclose(out[band], reference[band], atol=1e-9)
    ((ry, rx, _),) = parts_of(reference[nh // 2])
    ((cy, cx, _),) = parts_of(out[nh // 2])
    assert (cy, cx) == pytest.approx((ry, rx), abs=0.25)
    assert cx == pytest.approx(30 + shift[1] / 2, abs=0.3)


def test_two_disks_moving_apart_stay_two_slanted_tubes():
    r, move = 4.0, 12.0  # each moves by more than its diameter, in opposite directions
    bottom = disk(20, 30, r) | disk(44, 60, r)
    top = disk(20, 30 + move, r) | disk(44, 60 - move, r)
    nh = 10
    out = part_blend(bottom, top, nh)
    slice_radius = parts_of(signed_distance(disk(20, 30, r)))[0][2]
    for k in range(nh + 1):
        theta = k / nh
        found = sorted(parts_of(out[k]), key=lambda p: p[0])
        assert len(found) == 2, (k, found)
        expected = [(20, 30 + theta * move), (44, 60 - theta * move)]
        for (cy, cx, radius), (ey, ex) in zip(found, expected, strict=True):
            assert (cy, cx) == pytest.approx((ey, ex), abs=0.3)
            assert radius == pytest.approx(slice_radius, abs=0.5)
    for blend in (sdf_blend, aligned_blend):  # the whole-slice starts cut a tube
        planes = blend(bottom, top, nh, end_depth=0.5)
        assert any(len(parts_of(planes[k])) != 2 for k in range(nh + 1)), blend.__name__


def test_a_part_with_no_partner_closes_as_its_own_dome_at_two_thirds():
    r = 8.0
    lone = disk(32, 20, r)
    bottom = lone | disk(32, 70, 5)
    top = disk(32, 73, 5)  # the other part only slides a little
    nh = 12
    out = part_blend(bottom, top, nh)
    match = match_parts(bottom, top, gap_px=nh)
    assert len(match.pairs) == 1 and match.unmatched_bottom == (1,) and not match.unmatched_top
    alone = sdf_blend(lone, np.zeros_like(lone), nh, end_depth=0.5)
    window = (slice(None), slice(None), slice(0, 45))
    assert np.array_equal(out[window] > 0, alone[window] > 0)
    depth = float(signed_distance(lone).max())  # the disk's distance is about depth - rho
    for k in range(nh):
        expected = dome_radius(depth, k / nh)
        assert contour_radius(out[k][:, :45]) == pytest.approx(expected, abs=0.3), k
    # the dome's top touches zero at 2/3 of the gap (12 steps: plane 8) and not before
    assert out[7][:, :45].max() > 0.5
    assert out[8][:, :45].max() == pytest.approx(0.0, abs=1e-9)
    assert out[9][:, :45].max() < 0.0
    # the whole-slice blend closes it earlier: the other slice's distance pulls it down
    plain = sdf_blend(bottom, top, nh, end_depth=0.5)
    assert np.count_nonzero(plain[window] > 0) < np.count_nonzero(out[window] > 0)


def test_a_split_keeps_the_union_rule_and_loses_no_overlap():
    bottom = disk(32, 40, 10)
    top = disk(32, 34, 5) | disk(32, 47, 5)
    nh = 8
    match = match_parts(bottom, top, gap_px=nh)
    assert match.groups == (((1,), (1, 2)),) and not match.pairs
    out = part_blend(bottom, top, nh)
    both = bottom & top
    for k in range(nh + 1):
        assert (out[k][both] > 0).all(), k
    reference = aligned_blend(bottom, top, nh, end_depth=0.5)
    assert np.array_equal(out > 0, reference > 0)


def test_end_planes_are_the_slices_own_signed_distances():
    rng = np.random.default_rng(4)
    bottom = ndimage.binary_opening(rng.random(SHAPE) > 0.7, iterations=1)
    bottom |= disk(30, 30, 7)
    top = np.roll(bottom, (2, 5), axis=(0, 1)) | disk(10, 80, 4)
    spacing = (0.8, 1.3)
    out = part_blend(bottom, top, 6, spacing)
    assert out.shape == (7, *SHAPE)
    assert np.array_equal(out[0], signed_distance(bottom, spacing))
    assert np.array_equal(out[6], signed_distance(top, spacing))
    assert np.isfinite(out).all()


def test_empty_and_full_slices_behave_like_sdf_blend():
    # including the end planes: an empty slice next to a partial one holds the end
    # rule's constant, as in sdf_blend (its mask is the same: empty)
    empty = np.zeros(SHAPE, dtype=bool)
    full = np.ones(SHAPE, dtype=bool)
    one = disk(30, 40, 9)
    cases = [(empty, one), (one, empty), (empty, empty), (full, one), (one, full), (full, full)]
    for bottom, top in cases:
        expected = sdf_blend(bottom, top, 6, end_depth=0.5)
        np.testing.assert_allclose(part_blend(bottom, top, 6), expected, atol=1e-12)


def test_with_one_slice_empty_every_part_closes_as_its_own_dome():
    big, small = disk(30, 25, 10), disk(30, 70, 4)
    nh = 12
    out = part_blend(big | small, np.zeros(SHAPE, dtype=bool), nh)
    for mask, window in ((big, slice(0, 48)), (small, slice(48, None))):
        alone = sdf_blend(mask, np.zeros(SHAPE, dtype=bool), nh, end_depth=0.5)
        assert np.array_equal(out[:, :, window] > 0, alone[:, :, window] > 0)
    # sdf_blend closes the small part with the big one's depth: long before 2/3
    plain = sdf_blend(big | small, np.zeros(SHAPE, dtype=bool), nh, end_depth=0.5)
    assert not (plain[6][:, 48:] > 0).any() and (out[7][:, 48:] > 0).any()


def test_a_small_part_moving_two_diameters_in_a_short_gap_is_carried():
    # the moving_disk phantom at every 2nd slice: the radius comes from the part's size
    bottom, top = disk(32, 30, 3), disk(32, 44, 3)
    match = match_parts(bottom, top, gap_px=3)
    assert [p[:2] for p in match.pairs] == [(1, 1)]
    out = part_blend(bottom, top, 3)
    assert [len(parts_of(plane)) for plane in out] == [1, 1, 1, 1]


def test_a_part_moving_beyond_the_search_radius_is_two_domes():
    bottom = disk(32, 10, 3)
    top = disk(32, 80, 3)  # 70 px in a 4-step gap: far beyond any radius
    match = match_parts(bottom, top, gap_px=4)
    assert not match.pairs and match.unmatched_bottom == (1,) and match.unmatched_top == (1,)
    out = part_blend(bottom, top, 4)
    assert len(parts_of(out[1])) == 1 and len(parts_of(out[3])) == 1


def test_a_speck_does_not_take_an_organs_partner():
    organ = disk(32, 30, 5)
    moved = disk(32, 42, 5)  # moves by more than its diameter: no overlap in place
    speck = disk(32, 42, 1.5)  # a speck in the bottom slice where the organ goes
    assert not (organ & moved).any() and not (organ & speck).any()
    match = match_parts(organ | speck, moved, gap_px=10)
    organ_label = int(match.bottom_labels[32, 30])
    paired = (organ_label, 1) in [p[:2] for p in match.pairs]
    assert paired or any(organ_label in g[0] and 1 in g[1] for g in match.groups)
    assert organ_label not in match.unmatched_bottom and not match.unmatched_top


def test_a_lone_part_beside_a_carried_pair_adds_no_stub():
    # a thin bar slides by four widths; a disk that ends in the gap sits just beyond the
    # bar's start. The plain two-slice blend of the bar and that disk leaves a stub of
    # the bar behind, cut off from the carried bar: the blend is not united in.
    bar, moved_bar = np.zeros(SHAPE, dtype=bool), np.zeros(SHAPE, dtype=bool)
    bar[30:33, 30:60] = True
    moved_bar[42:45, 30:60] = True
    lone = disk(24, 45, 6)
    assert not (lone & bar).any()
    nh = 12
    out = part_blend(bar, moved_bar | lone, nh)
    for k in range(nh + 1):
        found = parts_of(out[k])
        bars = [p for p in found if p[0] > 28]
        assert len(bars) == 1, (k, found)
        assert bars[0][0] == pytest.approx(31 + 12 * k / nh, abs=0.3)
        assert len(found) == 1 + (k / nh > 1 / 3 + 1e-9), (k, found)  # the dome opens at 1/3
    plain = sdf_blend(bar, moved_bar | lone, nh, end_depth=0.5)
    united = np.maximum(out, plain)
    assert any(len(parts_of(united[k])) > 1 + (k / nh > 1 / 3) for k in range(nh + 1))


def test_parts_touching_at_a_corner_are_one_part():
    mask = np.zeros((8, 8), dtype=bool)
    mask[2, 2] = mask[3, 3] = True
    match = match_parts(mask, mask)
    assert match.bottom_labels.max() == 1
    assert match.pairs == ((1, 1, 0.0, 0.0),)


def test_it_is_deterministic():
    rng = np.random.default_rng(11)
    bottom = ndimage.binary_opening(rng.random(SHAPE) > 0.6)
    top = ndimage.binary_opening(rng.random(SHAPE) > 0.6)
    first = part_blend(bottom, top, 5)
    second = part_blend(bottom.copy(), top.copy(), 5)
    assert np.array_equal(first, second)
    one, two = match_parts(bottom, top, gap_px=5), match_parts(bottom, top, gap_px=5)
    assert (one.pairs, one.groups, one.unmatched_bottom, one.unmatched_top) == (
        two.pairs,
        two.groups,
        two.unmatched_bottom,
        two.unmatched_top,
    )


@pytest.mark.parametrize(
    ("bottom", "top", "nh", "kwargs", "message"),
    [
        (np.zeros((4, 4)), np.zeros((4, 5)), 2, {}, "one shape"),
        (np.zeros((4, 4, 2)), np.zeros((4, 4, 2)), 2, {}, "2D"),
        (np.zeros((4, 4)), np.zeros((4, 4)), 0, {}, "nh must be"),
        (np.zeros((4, 4)), np.zeros((4, 4)), 2.5, {}, "nh must be"),
        (np.zeros((4, 4)), np.zeros((4, 4)), 2, {"end_depth": -1.0}, "end_depth"),
    ],
)
def test_bad_arguments_are_refused_with_the_value(bottom, top, nh, kwargs, message):
    with pytest.raises(ParameterError, match=message):
        part_blend(bottom, top, nh, **kwargs)


def test_a_speck_does_not_take_a_half_that_splits_from_a_larger_part():
    # bottom: two lobes joined by a bridge, and a speck on the right lobe's edge; top: the
    # two lobes apart. The right lobe is a split from the joined part (a group, kept by
    # the union rule), not the partner of the speck it also overlaps: a pair needs the
    # overlap to cover half of the larger part too.
    n = 80
    y, x = np.mgrid[:n, :n]
    left = (y - 40) ** 2 + (x - 22) ** 2 <= 12**2
    right = (y - 40) ** 2 + (x - 58) ** 2 <= 12**2
    bridge = (abs(y - 40) <= 3) & (x > 22) & (x < 58)
    speck = (abs(y - 40) <= 1) & (abs(x - 71) <= 1)
    bottom = (left | right | bridge) & ~((abs(y - 40) <= 2) & (abs(x - 69) <= 2)) | speck
    top = left | right
    match = match_parts(bottom, top, gap_px=4)
    speck_label = int(match.bottom_labels[40, 71])
    assert not any(i == speck_label for i, _, _, _ in match.pairs)
    mid = part_blend(bottom, top, 4, gap=4)[2] > 0
    assert np.count_nonzero(mid & right) >= 0.9 * np.count_nonzero(right)
