"""Stitching, foreground crop and parallel gaps against their uncropped, serial twins."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fracrecon.errors import InputError, ParameterError
from fracrecon.mesh import phase_to_mesh, write_mesh
from fracrecon.pipeline import (
    crop_cells,
    crop_window,
    interface_width,
    reconstruct,
    stitch_positions,
)
from fracrecon.segment import Segmentation
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack


def _disk(shape, centre, radius):
    y, x = np.indices(shape, dtype=float)
    return np.hypot(x - centre[0], y - centre[1]) < radius


def test_crop_window_is_bounding_box_plus_margin_at_fast_sizes():
    mask = np.zeros((2, 200, 300), dtype=bool)
    mask[0, 50:61, 100:131] = True  # 11 rows, 31 columns
    mask[1, 55:70, 120:140] = True  # rows 50..69, columns 100..139 together
    y0, y1, x0, x1 = crop_window(mask, 10, fast=False)
    assert (y0, y1, x0, x1) == (40, 80, 90, 150)
    y0, y1, x0, x1 = crop_window(mask, 10)
    assert y1 - y0 == 40 and x1 - x0 == 60  # 40 and 60 are fast lengths already
    assert y0 <= 40 and y1 >= 80 and x0 <= 90 and x1 >= 150
    # near the border the window shifts inside; wider than the slice it is the slice
    edge = np.zeros((1, 50, 50), dtype=bool)
    edge[0, 0:5, 45:50] = True
    y0, y1, x0, x1 = crop_window(edge, 8)
    assert y0 == 0 and x1 == 50 and y1 - y0 >= 13 and x1 - x0 >= 13
    assert crop_window(edge, 40) == (0, 50, 0, 50)
    assert crop_window(np.zeros((1, 5, 5), bool), 3) is None
    assert crop_window(edge, None) == (0, 50, 0, 50)


def test_interface_width_of_the_paper_eps_is_four_cells():
    assert interface_width(SolverParameters()) == pytest.approx(4.0)
    assert interface_width(SolverParameters(s=0.5, interface=0.75)) == 0.75
    # the paper's eps: 16 cells at 4 widths; a narrow calibrated interface: 8-cell widths
    assert crop_cells(SolverParameters(), 4.0) == 16
    assert crop_cells(SolverParameters(s=0.5, interface=0.75), 4.0) == 32
    assert crop_cells(SolverParameters(s=1.0, interface=12.0), 4.0) == 48


def test_stitch_positions_divide_each_gap_evenly():
    np.testing.assert_allclose(stitch_positions([0.0, 2.0, 5.0], 2), [0, 1, 2, 3.5, 5])


def _scattered_stack(n=128):
    masks = np.stack(
        [
            _disk((n, n), (50, 60), 12) | _disk((n, n), (75, 62), 8),
            _disk((n, n), (60, 58), 14),
            _disk((n, n), (66, 64), 10),
        ]
    )
    return SliceStack(images=masks.astype(np.uint8), positions=[0.0, 10.0, 20.0])


def _max_vertex_distance(a, b):
    """Symmetric max distance between two meshes' vertex sets (>= surface distance)."""
    da = cKDTree(b.vertices).query(a.vertices)[0].max()
    db = cKDTree(a.vertices).query(b.vertices)[0].max()
    return max(da, db)


@pytest.mark.parametrize(
    "options",
    [{"s": 1.0}, {"s": 0.5}, {"interface": 0.75, "init": "aligned", "slice_profile": "sdf"}],
)
def test_cropped_and_uncropped_meshes_agree_within_a_voxel(options):
    stack = _scattered_stack()
    params = SolverParameters(nh=6, **options)
    cropped = reconstruct(stack, params)
    whole = reconstruct(stack, params, crop_margin=None)
    assert cropped.window != whole.window == (0, 128, 0, 128)
    assert all(w[1] - w[0] < 128 for w in cropped.gap_windows)
    a = cropped.to_mesh()
    b = phase_to_mesh(whole.window_phase, whole.plane_positions, stack)
    assert whole.offset == (0, 0)
    # in-plane pixels are 1 mm here, planes 10/6 mm apart: within about one pixel. The
    # volume moves a little with the box (the far field is a mass reservoir; measured
    # 1.5% in the default 9-plane box at s = 1, 0.5% with the default 0.75-cell interface)
    narrow = "interface" in options
    assert _max_vertex_distance(a, b) < (1.1 if narrow else 1.0)
    assert a.volume == pytest.approx(b.volume, rel=0.01 if narrow else 0.02)
    assert a.body_count == b.body_count == 1


def test_full_phase_is_minus_one_outside_the_window():
    stack = _scattered_stack()
    rec = reconstruct(stack, SolverParameters(nh=3, max_iter=20))
    full = rec.phase
    y0, y1, x0, x1 = rec.window
    assert full.shape == (7, 128, 128)
    # the stitched volume is float32 (what marching cubes and the NIfTI use); phase is
    # its float64 copy on the whole slice
    assert rec.window_phase.dtype == np.float32 and full.dtype == np.float64
    np.testing.assert_array_equal(full[:, y0:y1, x0:x1], rec.window_phase)
    outside = np.ones(full.shape[1:], bool)
    outside[y0:y1, x0:x1] = False
    assert np.all(full[:, outside] == -1.0)


def test_jobs_give_byte_identical_meshes(tmp_path):
    n = 64
    masks = np.stack(
        [_disk((n, n), (cx, 32), r) for cx, r in [(28, 10), (32, 12), (36, 9), (33, 11)]]
    )
    stack = SliceStack(images=masks.astype(np.uint8), positions=[0.0, 4.0, 8.0, 12.0])
    params = SolverParameters(nh=4)
    outputs = []
    for jobs in (1, 2, 1):  # in this process, on two worker processes, and again
        out = tmp_path / f"j{jobs}_{len(outputs)}.stl"
        write_mesh(reconstruct(stack, params, jobs=jobs).to_mesh(), out)
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]


def test_bad_pipeline_options_are_refused():
    stack = _scattered_stack()
    with pytest.raises(ParameterError, match="crop_margin"):
        reconstruct(stack, crop_margin=-1)
    with pytest.raises(ParameterError, match="jobs"):
        reconstruct(stack, jobs=0)


def test_memory_check_uses_the_crop_window():
    from fracrecon.errors import ResourceError
    from fracrecon.memory import estimate_memory

    n = 256
    masks = np.stack([_disk((n, n), (100, 120), 10), _disk((n, n), (104, 120), 11)])
    stack = SliceStack(images=masks.astype(np.uint8), positions=[0.0, 5.0])
    params = SolverParameters(nh=4, max_iter=5)
    rec = reconstruct(stack, params)
    y0, y1, x0, x1 = rec.window
    cropped = estimate_memory(stack.shape, params, window=(y1 - y0, x1 - x0))
    whole = estimate_memory(stack.shape, params)
    assert cropped < whole / 4
    limit = int((cropped * whole) ** 0.5)
    reconstruct(stack, params, memory_limit=limit)
    with pytest.raises(ResourceError, match="--max-memory"):
        reconstruct(stack, params, memory_limit=limit, crop_margin=None)


def test_reconstruct_takes_the_mask_stack_of_the_pixels():
    from fracrecon.segment import segment_to_mask_stack

    masks_stack = _scattered_stack()
    pixels = masks_stack.replace_images(masks_stack.images * 100.0 + 7.0)
    params = SolverParameters(nh=3, max_iter=30)
    masks, result = segment_to_mask_stack(pixels, Segmentation(threshold=50.0))
    assert masks.images.dtype == np.uint8 and np.shares_memory(masks.images, result.mask)
    assert masks.images.nbytes * 8 == pixels.images.nbytes  # 1 byte a pixel, not 8
    assert result.threshold_used == 50.0
    via_masks = reconstruct(masks, params)
    direct = reconstruct(masks_stack, params)  # the same 0/1 masks, made by hand
    np.testing.assert_array_equal(via_masks.window_phase, direct.window_phase)
    np.testing.assert_array_equal(via_masks.masks, masks_stack.images > 0)
    # pixels are not masks: reconstruct says how to make them
    with pytest.raises(ParameterError, match="segment_to_mask_stack"):
        reconstruct(pixels, params)
    with pytest.raises(ParameterError, match="segment_to_mask_stack"):
        reconstruct(masks_stack.replace_images(masks_stack.images * 255), params)
    empty = masks_stack.replace_images(np.zeros_like(masks_stack.images))
    with pytest.raises(InputError, match="no foreground"):
        reconstruct(empty, params)


def test_take_keeps_the_geometry_of_the_slices_taken():
    stack = _scattered_stack()
    part = stack.take([0, 2])
    assert np.array_equal(part.images, stack.images[[0, 2]])
    assert part.positions.tolist() == [0.0, 20.0] and part.sources == stack.sources[::2]
    assert part.spacing == stack.spacing and np.array_equal(part.origin, stack.origin)
    masks = stack.take([1], images=np.ones((1, 128, 128), np.uint8))
    assert masks.images.sum() == 128 * 128 and masks.positions.tolist() == [10.0]
