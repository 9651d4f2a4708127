"""``--init parts``: the start of the solve carries each connected part along its own
shift (:func:`fracrecon.parts.part_blend`), through ``run``'s path."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from fracrecon.parts import part_blend
from fracrecon.pipeline import _gap_tasks, reconstruct
from fracrecon.solver import SolverParameters, initial_phase
from fracrecon.stack import SliceStack
from fracrecon.start import START_END_DEPTH


def _disks(n: int, centres, r: float) -> np.ndarray:
    y, x = np.mgrid[:n, :n]
    return np.any([(y - cy) ** 2 + (x - cx) ** 2 <= r * r for cy, cx in centres], axis=0)


PARAMS = SolverParameters(nh=8, init="parts", slice_profile="sdf", interface=0.75)


def test_the_start_is_the_part_blend_on_the_interface_profile():
    bottom = _disks(48, [(24, 10), (24, 38)], 4)
    top = _disks(48, [(24, 18), (24, 30)], 4)  # two disks that move towards each other
    start = initial_phase(np.where(bottom, 1.0, -1.0), np.where(top, 1.0, -1.0), 8, PARAMS,
                          gap=8.0)  # fmt: skip
    distance = part_blend(bottom, top, 8, end_depth=START_END_DEPTH, gap=8.0)
    expected = np.tanh(distance * PARAMS.cell / (math.sqrt(2.0) * PARAMS.eps))
    np.testing.assert_allclose(start, expected, atol=1e-12)


def test_the_pipeline_gives_each_gap_its_length_in_pixels():
    masks = np.zeros((3, 20, 20), np.uint8)
    masks[:, 5:12, 5:12] = 1
    stack = SliceStack(masks, positions=[0.0, 6.0, 15.0], spacing=(1.5, 1.5))
    params = replace(PARAMS, nh=4)
    windows = [(0, 20, 0, 20), (0, 20, 0, 20)]
    tasks = list(_gap_tasks(masks.astype(bool), windows, params, "fch", stack, [None] * 2,
                            lambda i, r: None))  # fmt: skip
    assert [t[7] for t in tasks] == [4.0, 6.0]  # 6 mm and 9 mm over 1.5 mm pixels


def test_two_sections_moving_apart_stay_two_tubes():
    # two disks 6 px across that move 14 px apart over an 8 px gap: the whole-slice shift
    # fits neither, so the aligned start keeps half their area mid-gap; parts carries each one
    n = 56
    bottom = _disks(n, [(28, 21), (28, 35)], 3)
    top = _disks(n, [(28, 7), (28, 49)], 3)
    stack = SliceStack(np.stack([bottom, top]).astype(np.uint8), positions=[0.0, 8.0])
    solved = {}
    for init in ("aligned", "parts"):
        rec = reconstruct(stack, replace(PARAMS, init=init, flow_time=1.0), crop_margin=None)
        solved[init] = rec.full_phase()[4] > 0  # the middle plane
    areas = {k: int(v.sum()) for k, v in solved.items()}
    true_area = int(bottom.sum())  # two disks of the same size
    assert abs(areas["parts"] - true_area) < 0.25 * true_area
    assert areas["aligned"] < 0.6 * true_area  # measured: half of it
    from scipy import ndimage

    assert ndimage.label(solved["parts"])[1] == 2


def test_a_still_part_takes_the_four_slice_cubic_and_a_moving_one_does_not():
    n = 48
    radii = (6.0, 10.0, 12.0, 13.0)  # a section that grows ever slower: the cubic bends
    still = [_disks(n, [(24, 24)], r) for r in radii]
    flat = part_blend(still[1], still[2], 4, gap=4.0)
    curved = part_blend(still[1], still[2], 4, gap=4.0, outer=(still[0], still[3], -1.0, 2.0))
    assert curved[2].max() > flat[2].max() - 1e-9 and not np.array_equal(flat, curved)
    # held to the two slices' range: never beyond the larger of them
    from fracrecon.start import signed_distance

    high = np.maximum(signed_distance(still[1]), signed_distance(still[2]))
    assert np.all(curved[1:-1] <= high + 1e-9)
    moving = [_disks(n, [(24, 8 + 8 * k)], 4) for k in range(4)]
    plain = part_blend(moving[1], moving[2], 4, gap=4.0)
    given = part_blend(moving[1], moving[2], 4, gap=4.0, outer=(moving[0], moving[3], -1.0, 2.0))
    np.testing.assert_array_equal(plain, given)
