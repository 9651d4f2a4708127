"""fracrecon.segment against hand-computed masks, and every error path with its message."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from fracrecon.errors import ParameterError, SegmentationError
from fracrecon.segment import Segmentation, SegmentResult, label_values, segment, to_phase


def two_level_stack(low: float = 0, high: float = 255, dtype=np.uint8) -> np.ndarray:
    """3 slices of 6x6: a 2x2 square in slice 0, 3x3 in slice 1, 1 pixel in slice 2."""
    images = np.full((3, 6, 6), low, dtype=dtype)
    images[0, 1:3, 1:3] = high
    images[1, 2:5, 2:5] = high
    images[2, 0, 5] = high
    return images


def expected_two_level_mask() -> np.ndarray:
    mask = np.zeros((3, 6, 6), dtype=bool)
    mask[0, 1:3, 1:3] = True
    mask[1, 2:5, 2:5] = True
    mask[2, 0, 5] = True
    return mask


# --- Segmentation validation ---------------------------------------------------------


def test_defaults():
    seg = Segmentation()
    assert seg.threshold == "otsu"
    assert seg.invert is False
    assert seg.label is None
    assert seg.mode == "otsu"
    assert Segmentation(threshold=3).mode == "value"
    assert Segmentation(label="any").mode == "label"


def test_numeric_threshold_is_stored_as_float():
    seg = Segmentation(threshold=np.int16(7))
    assert seg.threshold == 7.0 and isinstance(seg.threshold, float)


@pytest.mark.parametrize("bad", ["Otsu", "mean", float("nan"), float("inf"), -np.inf, True, None])
def test_bad_threshold(bad):
    with pytest.raises(ParameterError, match=r"threshold must be a finite number or 'otsu'"):
        Segmentation(threshold=bad)


def test_parameter_error_is_a_value_error():
    with pytest.raises(ValueError):
        Segmentation(threshold="mean")


@pytest.mark.parametrize("bad", [1, "yes", None])
def test_bad_invert(bad):
    with pytest.raises(ParameterError, match=r"invert must be True or False"):
        Segmentation(invert=bad)


@pytest.mark.parametrize("bad", ["each", "all", 1.5, 2.0, True])
def test_bad_label(bad):
    with pytest.raises(ParameterError, match=r"label must be a non-zero integer label value"):
        Segmentation(label=bad)


def test_label_zero_is_refused_with_a_hint():
    with pytest.raises(ParameterError, match=r"0 is the background; use label='any'"):
        Segmentation(label=0)


def test_segmentation_is_frozen():
    seg = Segmentation()
    with pytest.raises(AttributeError):
        seg.threshold = 3  # type: ignore[misc]


# --- thresholding ----------------------------------------------------------------------


def test_threshold_is_strictly_greater():
    images = np.array([[[1, 2, 3], [4, 5, 6]]], dtype=np.int16)
    result = segment(images, Segmentation(threshold=3))
    np.testing.assert_array_equal(result.mask, [[[False, False, False], [True, True, True]]])
    assert result.threshold_used == 3.0
    assert result.label_used is None
    assert result.foreground_fraction == pytest.approx(0.5)
    assert result.empty_slices == ()


def test_threshold_between_levels_of_float_images():
    images = np.array([[[0.1, 0.5], [0.50001, 0.9]]])
    result = segment(images, Segmentation(threshold=0.5))
    np.testing.assert_array_equal(result.mask, [[[False, False], [True, True]]])


def test_otsu_separates_a_0_255_stack_exactly():
    images = two_level_stack()
    result = segment(images)
    assert isinstance(result, SegmentResult)
    np.testing.assert_array_equal(result.mask, expected_two_level_mask())
    assert result.mask.dtype == np.bool_
    assert 0 <= result.threshold_used < 255
    assert result.foreground_fraction == pytest.approx(14 / 108)


@pytest.mark.parametrize(
    ("dtype", "low", "high"),
    [
        (np.float32, 0.0, 1.0),
        (np.float64, -100.0, 900.0),
        (np.int16, -1000, 3000),
        (np.uint16, 0, 4000),
    ],
)
def test_otsu_separates_two_levels_in_any_dtype(dtype, low, high):
    result = segment(two_level_stack(low=low, high=high, dtype=dtype), Segmentation())
    np.testing.assert_array_equal(result.mask, expected_two_level_mask())
    assert low <= result.threshold_used < high


def test_otsu_is_one_global_level_not_per_slice():
    # Slice 0 is dark (0 / 60), slice 1 bright (200 / 255). A per-slice Otsu would find an
    # object in both slices; one global level puts slice 0 outside and slice 1 inside.
    images = np.zeros((2, 4, 4), dtype=np.uint8)
    images[0] = 0
    images[0, :2, :2] = 60
    images[1] = 200
    images[1, :2, :2] = 255
    result = segment(images)
    assert 60 <= result.threshold_used < 200
    assert not result.mask[0].any()
    assert result.mask[1].all()
    assert result.empty_slices == (0,)


def test_bool_images_are_read_as_0_1():
    result = segment(expected_two_level_mask())
    np.testing.assert_array_equal(result.mask, expected_two_level_mask())


def test_invert_flips_after_thresholding():
    images = two_level_stack()
    result = segment(images, Segmentation(threshold=100, invert=True))
    np.testing.assert_array_equal(result.mask, ~expected_two_level_mask())
    assert result.threshold_used == 100.0
    # The Otsu level is chosen on the images, then the mask is flipped.
    otsu = segment(images, Segmentation(invert=True))
    np.testing.assert_array_equal(otsu.mask, ~expected_two_level_mask())
    assert otsu.threshold_used == segment(images).threshold_used


def test_empty_slices_are_reported_not_refused():
    images = two_level_stack()
    images[1] = 0
    result = segment(images, Segmentation(threshold=100))
    assert result.empty_slices == (1,)
    assert not result.mask[1].any()
    assert result.foreground_fraction == pytest.approx(5 / 108)


def test_empty_slices_at_both_ends():
    images = np.zeros((4, 3, 3), dtype=np.uint8)
    images[1:3, 1, 1] = 255
    assert segment(images).empty_slices == (0, 3)


def test_full_slice_is_allowed_and_logged(caplog):
    images = two_level_stack()
    images[2] = 255
    with caplog.at_level(logging.WARNING, logger="fracrecon.segment"):
        result = segment(images, Segmentation(threshold=100))
    assert result.mask[2].all()
    assert "foreground in every pixel" in caplog.text


# --- labels ----------------------------------------------------------------------------


def label_map(dtype=np.int32) -> np.ndarray:
    images = np.zeros((2, 3, 4), dtype=dtype)
    images[0] = [[0, 1, 1, 0], [0, 2, 2, 0], [5, 0, 0, 0]]
    images[1] = [[0, 0, 1, 0], [2, 2, 0, 0], [0, 0, 0, 0]]
    return images


def test_label_n_selects_equal_pixels():
    result = segment(label_map(), Segmentation(label=2))
    expected = np.zeros((2, 3, 4), dtype=bool)
    expected[0, 1, 1:3] = True
    expected[1, 1, 0:2] = True
    np.testing.assert_array_equal(result.mask, expected)
    assert result.label_used == 2
    assert result.threshold_used is None
    assert result.foreground_fraction == pytest.approx(4 / 24)


def test_label_ignores_threshold():
    a = segment(label_map(), Segmentation(label=1, threshold=100))
    b = segment(label_map(), Segmentation(label=1))
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.threshold_used is None


def test_label_any_selects_non_zero():
    result = segment(label_map(), Segmentation(label="any"))
    np.testing.assert_array_equal(result.mask, label_map() != 0)
    assert result.label_used == "any"
    assert result.foreground_fraction == pytest.approx(8 / 24)


def test_label_on_whole_number_floats():
    result = segment(label_map(np.float32), Segmentation(label=5))
    assert result.mask.sum() == 1 and result.mask[0, 2, 0]
    assert result.empty_slices == (1,)


def test_label_with_invert():
    result = segment(label_map(), Segmentation(label="any", invert=True))
    np.testing.assert_array_equal(result.mask, label_map() == 0)


def test_label_absent_lists_the_labels_present():
    with pytest.raises(
        SegmentationError,
        match=r"nothing to reconstruct: .*label 7.*hold labels \[1, 2, 5\].*--label",
    ):
        segment(label_map(), Segmentation(label=7))


def test_label_out_of_dtype_range_is_just_absent():
    with pytest.raises(SegmentationError, match=r"nothing to reconstruct"):
        segment(label_map(np.uint8), Segmentation(label=300))


def test_label_on_fractional_images_is_refused():
    images = label_map(np.float64)
    images[0, 0, 0] = 0.5
    with pytest.raises(SegmentationError, match=r"integer-valued label map.*--threshold"):
        segment(images, Segmentation(label=1))


def test_label_values():
    assert label_values(label_map()) == [1, 2, 5]
    assert label_values(label_map(np.float32)) == [1, 2, 5]
    assert label_values(np.array([[-3, 0], [4, -3]])) == [-3, 4]
    assert label_values(np.zeros((2, 2, 2), dtype=np.uint8)) == []
    values = label_values(label_map(np.uint16))
    assert all(type(v) is int for v in values)


def test_label_values_refuses_non_integer_images():
    with pytest.raises(SegmentationError, match=r"not a label map.*--threshold"):
        label_values(np.array([[0.0, 1.5]]))
    with pytest.raises(SegmentationError, match=r"not a label map"):
        label_values(np.array([[0.0, np.nan]]))


# --- error paths -----------------------------------------------------------------------


def test_nan_names_the_slice():
    images = two_level_stack(dtype=np.float64)
    images[2, 3, 3] = np.nan
    with pytest.raises(SegmentationError, match=r"slice 2 has NaN pixels"):
        segment(images)
    # Label selection does not skip the check.
    with pytest.raises(SegmentationError, match=r"slice 2 has NaN pixels"):
        segment(images, Segmentation(label="any"))


def test_nan_in_several_slices_names_the_first():
    images = two_level_stack(dtype=np.float32)
    images[1, 0, 0] = np.nan
    images[2, 0, 0] = np.nan
    with pytest.raises(SegmentationError, match=r"slice 1 has NaN pixels \(and 1 more slices\)"):
        segment(images, Segmentation(threshold=1))


def test_inf_names_the_slice():
    images = two_level_stack(dtype=np.float64)
    images[0, 0, 0] = np.inf
    with pytest.raises(SegmentationError, match=r"slice 0 has infinite pixels"):
        segment(images)


def test_constant_stack_otsu():
    with pytest.raises(
        SegmentationError, match=r"image is constant \(every pixel is 7\).*--threshold"
    ):
        segment(np.full((3, 4, 4), 7, dtype=np.uint8))


def test_constant_stack_with_fixed_level_is_nothing_to_reconstruct():
    with pytest.raises(SegmentationError, match=r"nothing to reconstruct"):
        segment(np.full((3, 4, 4), 7, dtype=np.uint8), Segmentation(threshold=10))


def test_every_slice_empty():
    with pytest.raises(
        SegmentationError,
        match=r"nothing to reconstruct: no pixel is foreground in any slice with threshold 255;"
        r".*span \[0, 255\].*lower --threshold, --invert, or --label",
    ):
        segment(two_level_stack(), Segmentation(threshold=255))


def test_every_pixel_foreground():
    with pytest.raises(
        SegmentationError,
        match=r"nothing to reconstruct: every pixel is foreground with threshold -1;"
        r".*higher --threshold, --invert",
    ):
        segment(two_level_stack(), Segmentation(threshold=-1))


def test_every_pixel_foreground_after_invert_suggests_the_other_way():
    with pytest.raises(
        SegmentationError,
        match=r"every pixel is foreground with threshold 255, inverted;.*lower --threshold",
    ):
        segment(two_level_stack(), Segmentation(threshold=255, invert=True))


def test_every_pixel_labelled():
    with pytest.raises(SegmentationError, match=r"every pixel is foreground with label 'any'"):
        segment(np.ones((2, 2, 2), dtype=np.uint8), Segmentation(label="any"))


@pytest.mark.parametrize("shape", [(4, 4), (1, 2, 3, 4), (0, 4, 4)])
def test_images_must_be_a_stack(shape):
    with pytest.raises(SegmentationError, match=r"non-empty \(Z, Y, X\) stack"):
        segment(np.zeros(shape))


def test_images_must_be_real():
    with pytest.raises(SegmentationError, match=r"real numbers"):
        segment(np.zeros((1, 2, 2), dtype=complex))


def test_seg_must_be_a_segmentation():
    with pytest.raises(ParameterError, match=r"seg must be a Segmentation"):
        segment(two_level_stack(), {"threshold": 3})  # type: ignore[arg-type]


# --- phase -----------------------------------------------------------------------------


def test_to_phase():
    mask = np.array([[True, False], [False, True]])
    phase = to_phase(mask)
    np.testing.assert_array_equal(phase, [[1.0, -1.0], [-1.0, 1.0]])
    assert phase.dtype == np.float64
    assert to_phase(mask, dtype=np.float32).dtype == np.float32


def test_to_phase_needs_a_boolean_mask():
    with pytest.raises(ParameterError, match=r"boolean mask"):
        to_phase(np.array([0, 1]))


def test_segment_then_phase_round_trip():
    result = segment(two_level_stack())
    phase = to_phase(result.mask)
    np.testing.assert_array_equal(phase > 0, expected_two_level_mask())
    assert set(np.unique(phase)) == {-1.0, 1.0}


def _upsample_case():
    from fracrecon.stack import SliceStack

    y, x = np.mgrid[:40, :50]
    disk = (y - 20.3) ** 2 + (x - 24.1) ** 2 < 12.2**2
    box = np.zeros((40, 50), bool)
    box[10:30, 5:25] = True
    axes = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # columns x, y, n
    return SliceStack(
        np.stack([disk, box]).astype(np.uint8),
        np.array([0.0, 3.0]),
        spacing=(0.8, 0.5),
        origin=np.array([10.0, -4.0, 7.0]),
        axes=axes,
    )


@pytest.mark.parametrize("factor", [2, 3])
def test_upsampled_masks_tile_the_same_area_in_the_same_place(factor):
    from fracrecon.segment import upsample_masks

    stack = _upsample_case()
    fine = upsample_masks(stack, factor)
    assert fine.shape == (2, 40 * factor, 50 * factor)
    assert fine.spacing == (0.8 / factor, 0.5 / factor)
    np.testing.assert_array_equal(fine.positions, stack.positions)
    # the centre of fine pixel (f r + (f - 1) / 2, f c + (f - 1) / 2) is coarse pixel (r, c)
    coarse = np.array([[3.0, 7.0, 0.0], [49.0, 39.0, 3.0]])  # (column, row, position)
    mid = (factor - 1) / 2
    finer = np.column_stack(
        [factor * coarse[:, 0] + mid, factor * coarse[:, 1] + mid, coarse[:, 2]]
    )
    np.testing.assert_allclose(fine.to_world(finer), stack.to_world(coarse), atol=1e-12)
    pixel, fine_pixel = 0.8 * 0.5, 0.8 * 0.5 / factor**2
    # an axis-aligned box keeps its area exactly: its edges fall between fine centres
    assert fine.images[1].sum() * fine_pixel == pytest.approx(stack.images[1].sum() * pixel)
    # a disk keeps its area to within the length of its contour times 1/20 pixel
    true_area = np.pi * 12.2**2 * pixel
    assert abs(fine.images[0].sum() * fine_pixel - true_area) < 2 * np.pi * 12.2 * 0.05 * pixel


def test_upsample_of_one_is_the_stack_and_a_bad_factor_is_refused():
    from fracrecon.segment import upsample_masks

    stack = _upsample_case()
    assert upsample_masks(stack, 1) is stack
    for bad in (0, 5, 1.5):
        with pytest.raises(ParameterError, match="upsample must be an integer 1..4"):
            upsample_masks(stack, bad)
