"""Baselines and the signed-distance start against hand-computed truth."""

import math

import numpy as np
import pytest

from fracrecon.baselines import (
    aligned_blend,
    interpolate_gap,
    overlap_shift,
    sdf_blend,
    signed_distance,
)
from fracrecon.errors import ParameterError
from fracrecon.pipeline import reconstruct
from fracrecon.solver import SolverParameters, initial_phase
from fracrecon.stack import SliceStack


def _disk(n, centre, radius):
    y, x = np.indices((n, n), dtype=float)
    return np.hypot(x - centre[0], y - centre[1]) < radius


def test_signed_distance_of_a_half_plane_is_exact():
    mask = np.zeros((6, 10), dtype=bool)
    mask[:, :5] = True  # columns 0..4 inside
    d = signed_distance(mask, spacing=(2.0, 0.5))
    # inside column j: 0.5 mm per column to column 5; outside: minus the distance to column 4
    expected = np.where(np.arange(10) <= 4, (5 - np.arange(10)) * 0.5, (4 - np.arange(10)) * 0.5)
    np.testing.assert_allclose(d, np.broadcast_to(expected, d.shape))


def test_signed_distance_of_a_disk_is_radial_within_a_pixel():
    mask = _disk(64, (31.5, 31.5), 20.0)
    d = signed_distance(mask)
    y, x = np.indices(mask.shape)
    exact = 20.0 - np.hypot(x - 31.5, y - 31.5)
    assert np.abs(d - exact).max() < 1.0


def test_empty_and_full_masks_have_constant_distance():
    assert np.all(signed_distance(np.zeros((4, 3), bool)) == -5.0)
    assert np.all(signed_distance(np.ones((4, 3), bool), spacing=(1.0, 1.0)) == 5.0)


def test_sdf_blend_of_concentric_disks_has_the_mean_radius():
    # the signed distances of concentric disks are r - rho: their blend is a disk of the mean
    small, large = _disk(80, (39.5, 39.5), 10.0), _disk(80, (39.5, 39.5), 30.0)
    planes = interpolate_gap(small, large, 4, method="sdf")
    for k, radius in enumerate([10.0, 15.0, 20.0, 25.0, 30.0]):
        area = (planes[k] > 0).sum()
        assert area == pytest.approx(math.pi * radius**2, rel=0.04)
    assert planes.min() >= -1.0 and planes.max() <= 1.0


def test_nearest_copies_the_closer_slice_lower_at_a_tie():
    bottom, top = _disk(16, (5, 5), 3), _disk(16, (10, 10), 3)
    planes = interpolate_gap(bottom, top, 4, method="nearest")
    for k in range(5):
        expected = bottom if k <= 2 else top
        np.testing.assert_array_equal(planes[k], np.where(expected, 1.0, -1.0))


def test_unknown_method_is_refused():
    with pytest.raises(ParameterError, match="nearest, sdf"):
        interpolate_gap(np.ones((3, 3), bool), np.ones((3, 3), bool), 2, method="spline")


def test_sdf_start_is_the_tanh_profile_of_the_distance_blend():
    params = SolverParameters(init="sdf")
    bottom = np.where(_disk(32, (12, 16), 6), 1.0, -1.0)
    top = np.where(_disk(32, (20, 16), 8), 1.0, -1.0)
    start = initial_phase(bottom, top, 4, params)
    distance = sdf_blend(bottom > 0, top > 0, 4)
    np.testing.assert_allclose(start, np.tanh(distance * params.cell / (math.sqrt(2) * params.eps)))
    # the paper's eps makes the profile go from -0.9 to 0.9 over four cells
    assert np.tanh(2 * params.cell / (math.sqrt(2) * params.eps)) == pytest.approx(0.9)
    linear = initial_phase(bottom, top, 4)
    np.testing.assert_allclose(linear[2], 0.5 * (bottom + top))


def test_reconstruct_with_baselines_stitches_the_original_slices():
    masks = np.stack([_disk(24, (8, 12), 5), _disk(24, (14, 12), 5), _disk(24, (16, 12), 4)])
    stack = SliceStack(images=masks.astype(np.uint8), positions=[0.0, 3.0, 4.0])
    params = SolverParameters(nh=4)
    rec = reconstruct(stack, params, method="nearest")
    np.testing.assert_array_equal(rec.phase[::4], np.where(masks, 1.0, -1.0))
    np.testing.assert_array_equal(rec.phase[1:3], np.where(masks[[0, 0]], 1.0, -1.0))
    np.testing.assert_array_equal(rec.phase[3], np.where(masks[1], 1.0, -1.0))
    np.testing.assert_allclose(rec.plane_positions, [0, 0.75, 1.5, 2.25, 3, 3.25, 3.5, 3.75, 4])
    assert all(g.stopped_by == "direct" and g.converged for g in rec.gaps)
    with pytest.raises(ParameterError, match="method"):
        reconstruct(stack, params, method="spline")


def test_constant_gaps_are_not_solved():
    masks = np.zeros((3, 16, 16), dtype=np.uint8)
    masks[2, 4:10, 4:10] = 1
    stack = SliceStack(images=masks, positions=[0.0, 1.0, 2.0])
    rec = reconstruct(stack, SolverParameters(nh=3))
    assert rec.gaps[0].stopped_by == "constant" and rec.gaps[0].iterations == 0
    assert np.all(rec.phase[:4] == -1.0)
    assert rec.gaps[1].stopped_by == "tol" and rec.gaps[1].iterations > 1


@pytest.mark.parametrize("empty_end", ["top", "bottom"])
def test_sdf_closes_a_shape_at_the_middle_of_a_gap_to_an_empty_slice(empty_end):
    # the empty slice's distance is -R, R = max(d_disk): the blend of the disk's
    # d = r - rho with -R is > 0 for rho < r - R theta / (1 - theta), an even erosion,
    # and nothing is left from the middle of the gap on (where R theta / (1 - theta) >= R)
    r = 16.0
    disk, empty = _disk(96, (47.5, 47.5), r), np.zeros((96, 96), bool)
    big = signed_distance(disk).max()
    nh = 8
    pair = (disk, empty) if empty_end == "top" else (empty, disk)
    planes = interpolate_gap(*pair, nh, method="sdf")
    if empty_end == "bottom":
        planes = planes[::-1]
    for k in range(1, nh // 2):
        theta = k / nh
        radius = r - big * theta / (1 - theta)
        assert math.sqrt((planes[k] > 0).sum() / math.pi) == pytest.approx(radius, abs=0.75)
    assert not np.any(planes[nh // 2 :] > 0)
    # a full slice against the disk: the outside shrinks the same way, the last of it
    # (the farthest corner) closing in the middle of the gap
    full = np.ones_like(disk)
    planes = interpolate_gap(disk, full, nh, method="sdf")
    assert np.all(planes[nh // 2 + 1 :] > 0) and np.any(planes[nh // 2 - 1] <= 0)
    assert (planes[nh // 2] <= 0).sum() <= 4


@pytest.mark.parametrize("shift", [(0.0, 0.0), (7.0, -12.0), (3.4, 5.6)])
def test_overlap_shift_finds_the_translation_of_a_disk(shift):
    bottom = _disk(80, (30.0, 34.0), 8.0)
    top = _disk(80, (30.0 + shift[1], 34.0 + shift[0]), 8.0)
    dy, dx = overlap_shift(bottom, top)
    # a rasterized disk moves in whole pixels at its edge: the shift to within half a pixel
    assert abs(dy - shift[0]) <= 0.5 and abs(dx - shift[1]) <= 0.5


def test_overlap_shift_of_an_empty_slice_is_zero():
    assert overlap_shift(np.zeros((20, 20), bool), _disk(20, (9.5, 9.5), 4.0)) == (0.0, 0.0)


def test_aligned_blend_carries_a_disk_that_moves_more_than_its_diameter():
    # a disk of radius 5 moves 16 pixels: the plain blend cuts it, the aligned one moves it
    bottom, top = _disk(64, (20.0, 24.0), 5.0), _disk(64, (36.0, 24.0), 5.0)
    nh = 4
    aligned = aligned_blend(bottom, top, nh)
    assert np.array_equal(aligned[0], signed_distance(bottom))
    assert np.array_equal(aligned[nh], signed_distance(top))
    for k in range(nh + 1):
        inside = aligned[k] > 0
        assert inside.sum() == pytest.approx(bottom.sum(), rel=0.05)
        ys, xs = np.nonzero(inside)
        assert xs.mean() == pytest.approx(20.0 + 16.0 * k / nh, abs=0.5)
    plain = sdf_blend(bottom, top, nh)
    assert not (plain[nh // 2] > 0).any()  # the plain blend has nothing at mid-gap


def test_aligned_blend_keeps_the_join_of_a_part_the_shift_does_not_fit():
    # a big disk slides 10 pixels, a small one stays put: the shift fits the big one; the
    # small one keeps the plain blend's join instead of being carried off
    bottom = _disk(80, (20.0, 40.0), 9.0) | _disk(80, (56.0, 40.0), 5.0)
    top = _disk(80, (30.0, 40.0), 9.0) | _disk(80, (56.0, 40.0), 5.0)
    assert overlap_shift(bottom, top) == pytest.approx((0.0, 10.0), abs=0.5)
    mid = aligned_blend(bottom, top, 4)[2]
    assert mid[40, 56] > 0  # the small disk's centre, inside at every plane
    assert mid[40, 25] > 0  # the big disk half-way along its path
    assert np.all(mid >= sdf_blend(bottom, top, 4)[2])  # the union of the two blends
