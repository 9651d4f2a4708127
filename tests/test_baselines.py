"""The baselines against hand-computed truth (the starts' blends: tests/test_start.py)."""

import math

import numpy as np
import pytest

from fracrecon.baselines import interpolate_gap
from fracrecon.errors import ParameterError
from fracrecon.pipeline import reconstruct
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack
from fracrecon.start import signed_distance


def _disk(n, centre, radius):
    y, x = np.indices((n, n), dtype=float)
    return np.hypot(x - centre[0], y - centre[1]) < radius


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
