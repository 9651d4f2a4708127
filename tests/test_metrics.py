"""Overlap and surface-distance scores against values computed by hand."""

import math

import numpy as np
import pytest

from fracrecon.errors import ParameterError
from fracrecon.metrics import contour_points, dice, jaccard, relative_volume_error, score


def _squares(shift, size=10, n=32):
    """Two size x size squares at rows/columns 10.., the second `shift` columns right."""
    a = np.zeros((n, n), dtype=bool)
    b = np.zeros((n, n), dtype=bool)
    a[10 : 10 + size, 10 : 10 + size] = True
    b[10 : 10 + size, 10 + shift : 10 + size + shift] = True
    return a, b


def test_offset_squares_match_the_hand_computed_scores():
    # 10x10 squares, the second 3 columns right: overlap 10x7.
    a, b = _squares(3)
    s = score(a, b)
    assert s.dice == pytest.approx(2 * 70 / 200)
    assert s.jaccard == pytest.approx(70 / 130)
    assert s.rel_volume_error == 0.0
    # contour of A (36 pixels) to the contour of B, by hand:
    #   top and bottom rows: columns 10, 11, 12 -> 3, 2, 1; columns 13..19 -> 0
    #   left column (8 pixels)  -> 3 (B's left column)
    #   right column, rows 11..18 -> 1, 2, 3, 3, 3, 3, 2, 1 (B's top/bottom rows or right column)
    # sum 2 * 6 + 24 + 18 = 54 over 36 pixels: mean 1.5; B to A is the mirror image.
    assert s.assd == pytest.approx(1.5)
    # pooled 72 distances: 28 zeros, 8 ones, 8 twos, 28 threes; the 95th percentile is 3
    assert s.hd95 == pytest.approx(3.0)
    assert s.hausdorff == pytest.approx(3.0)


def test_distances_scale_with_the_pixel_spacing():
    a, b = _squares(3)
    s = score(a, b, spacing=(2.0, 2.0))
    assert (s.assd, s.hd95, s.hausdorff) == pytest.approx((3.0, 6.0, 6.0))
    assert s.dice == pytest.approx(0.7)
    # anisotropic: columns 0.5 mm apart, rows 1 mm; the 1.5 mm shift is along the columns
    s = score(a, b, spacing=(1.0, 0.5))
    assert s.hausdorff == pytest.approx(1.5)


def test_offset_cubes_match_the_hand_computed_scores():
    # 6x6x6 cubes, the second 2 columns right; slices 3 mm apart (every slice is scored)
    a = np.zeros((8, 12, 14), dtype=bool)
    b = np.zeros_like(a)
    a[1:7, 2:8, 2:8] = True
    b[1:7, 2:8, 4:10] = True
    s = score(a, b, positions=np.arange(8) * 3.0)
    assert s.dice == pytest.approx(2 * (6 * 6 * 4) / (2 * 216))
    assert s.jaccard == pytest.approx(144 / 288)
    # per slice, the contour of A (20 pixels) to that of B: rows 0, 0, 0, 0, 1, 2 twice,
    # left column 2 x 4, right column 1, 2, 2, 1: sum 20 over 20 pixels -> mean 1;
    # contours on other slices are farther (the cube's contour is the same on each)
    assert s.assd == pytest.approx(1.0)
    assert s.hd95 == pytest.approx(2.0)
    assert s.hausdorff == pytest.approx(2.0)


def test_disk_against_a_larger_disk():
    n = 80
    y, x = np.indices((n, n))
    r = np.hypot(x - 39.5, y - 39.5)
    small, large = r < 20, r < 24
    s = score(small, large, spacing=(0.5, 0.5))
    assert s.dice == pytest.approx(2 * 20**2 / (20**2 + 24**2), rel=0.02)
    assert s.dice == pytest.approx(2 * small.sum() / (small.sum() + large.sum()))
    # the contours are 4 pixels = 2 mm apart, up to the pixelation of the circles
    assert s.assd == pytest.approx(2.0, abs=0.25)
    assert s.hd95 == pytest.approx(2.0, abs=0.5)
    assert s.rel_volume_error == pytest.approx(small.sum() / large.sum() - 1)  # too small


def test_sphere_against_a_slightly_larger_sphere():
    z, y, x = np.indices((40, 40, 40))
    r = np.sqrt((x - 19.5) ** 2 + (y - 19.5) ** 2 + (z - 19.5) ** 2)
    small, large = r < 12, r < 14
    s = score(small, large)
    assert s.dice == pytest.approx(2 * 12**3 / (12**3 + 14**3), rel=0.02)
    # every contour point of one sphere is about 2 from the other's sampled surface
    assert s.assd == pytest.approx(2.0, abs=0.3)
    assert 1.5 <= s.hd95 <= 3.0


def test_both_empty_is_perfect_and_one_empty_is_infinitely_far():
    empty = np.zeros((3, 8, 8), dtype=bool)
    full = empty.copy()
    full[1, 2:5, 2:5] = True
    s = score(empty, empty)
    assert (s.dice, s.jaccard, s.hd95, s.hausdorff, s.assd, s.rel_volume_error) == (
        1.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
    missed = score(empty, full)
    assert missed.dice == 0.0 and missed.jaccard == 0.0
    assert math.isinf(missed.hd95) and math.isinf(missed.assd)
    assert missed.rel_volume_error == -1.0
    invented = score(full, empty)
    assert math.isinf(invented.rel_volume_error) and invented.dice == 0.0


def test_a_slice_missing_in_the_prediction_costs_its_distance_to_the_next_slices():
    truth = np.zeros((5, 12, 12), dtype=bool)
    truth[:, 3:9, 3:9] = True  # a square prism, slices 1 mm apart
    prediction = truth.copy()
    prediction[2] = False
    s = score(prediction, truth)
    # prediction contours lie on the truth's: 0; the truth's slice 2 is 1 mm from the
    # prediction's slices 1 and 3: its 20 distances are 1, the other 80 are 0
    assert s.assd == pytest.approx(0.5 * (0.0 + 20 / 100))
    assert s.hausdorff == pytest.approx(1.0)
    assert s.hd95 == pytest.approx(1.0)  # 20 ones among 180 pooled distances (> 5%)
    assert s.dice == pytest.approx(2 * 4 * 36 / (4 * 36 + 5 * 36))


def test_contour_points_are_the_four_connected_boundary_in_mm():
    mask = np.zeros((1, 5, 5), dtype=bool)
    mask[0, 1:4, 1:4] = True
    points = contour_points(mask, spacing=(2.0, 0.5), positions=[7.0])
    assert len(points) == 8  # the centre pixel is interior
    assert set(map(tuple, points)) == {
        (7.0, 2.0 * y, 0.5 * x) for y in (1, 2, 3) for x in (1, 2, 3) if (y, x) != (2, 2)
    }


def test_pooled_overlap_functions():
    a = np.array([[1, 1, 0, 0]], bool)
    b = np.array([[0, 1, 1, 1]], bool)
    assert dice(a, b) == pytest.approx(2 / 5)
    assert jaccard(a, b) == pytest.approx(1 / 4)
    assert relative_volume_error(a, b) == pytest.approx(-1 / 3)


def test_bad_inputs_are_refused():
    with pytest.raises(ParameterError, match="one shape"):
        score(np.zeros((2, 3, 3), bool), np.zeros((2, 3, 4), bool))
    with pytest.raises(ParameterError, match="positions"):
        score(np.zeros((2, 3, 3), bool), np.zeros((2, 3, 3), bool), positions=[0.0])
    with pytest.raises(ParameterError, match="spacing"):
        score(np.zeros((3, 3), bool), np.zeros((3, 3), bool), spacing=(0.0, 1.0))
