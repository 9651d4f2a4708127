"""``init='auto'``: a stack chooses between the fold, the aligned and the per-part start by
how well each predicts the stack's own slices from their neighbours
(fracrecon.start.choose_start)."""

import dataclasses
import json

import imageio.v3 as iio
import numpy as np
import pytest

from fracrecon.pipeline import reconstruct
from fracrecon.presets import DEFAULTS, PRESETS
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack
from fracrecon.start import (
    AUTO_CHOICES,
    AUTO_MARGIN,
    AUTO_TRIPLES,
    STARTS,
    StartChoice,
    auto_start,
    choose_start,
    fold_start,
)

N = 64


def _disk(centre, radius, n=N):
    y, x = np.mgrid[:n, :n]
    return (y - centre[0]) ** 2 + (x - centre[1]) ** 2 < radius**2


def _ribs(count=5):
    """Two disks of radius 3 moving apart, each 8 px a slice (more than its diameter), in
    opposite directions: no one shift lays a slice onto the next."""
    return np.stack([_disk((20, 12 + 8 * k), 3) | _disk((44, 52 - 8 * k), 3) for k in range(count)])


def _ball(count=7):
    return np.stack([_disk((32, 32), 6 + 2 * min(k, count - 1 - k)) for k in range(count)])


def _still(count=7):
    """A disk whose radius grows 1 px every other slice: nothing moves farther than
    fold's clip, so every start predicts the same slices."""
    return np.stack([_disk((32, 32), 8 + min(k, count - 1 - k) // 2) for k in range(count)])


def test_ribs_choose_parts_a_fast_ball_aligned_and_a_still_shape_keeps_fold():
    ribs = choose_start(_ribs(), np.arange(5.0))
    assert ribs.chosen == "parts" and ribs.slices == 3
    assert ribs.scores["parts"] > ribs.scores["fold"] + AUTO_MARGIN
    # the ball's radius grows 2 px a slice, its rim nearly parallel to the slices: the
    # clip of fold bends it, and aligned predicts it by more than the margin
    ball = choose_start(_ball(), np.arange(7.0))
    assert ball.chosen == "aligned"
    assert ball.scores["aligned"] > ball.scores["fold"] + AUTO_MARGIN
    assert abs(ball.scores["parts"] - ball.scores["aligned"]) <= AUTO_MARGIN
    still = choose_start(_still(), np.arange(7.0))
    assert AUTO_CHOICES[0] == "fold" == still.chosen
    assert still.scores["fold"] == still.scores["aligned"] == still.scores["parts"]


def test_scores_are_the_dice_of_the_middle_plane():
    # bottom and top the same square: both starts predict it; the middle slice is the
    # square moved by 3 columns, so the Dice is 2 * overlap / (|A| + |M|) by hand
    square = np.zeros((N, N), bool)
    square[20:30, 20:30] = True
    middle = np.roll(square, 3, axis=1)
    choice = choose_start(np.stack([square, middle, square]), np.array([0.0, 1.0, 2.0]))
    expected = 2 * 70 / (100 + 100)
    assert choice.scores == dict.fromkeys(AUTO_CHOICES, pytest.approx(expected))
    assert choice.chosen == "fold" and choice.slices == 1


def test_uneven_positions_predict_at_the_slice_position():
    # a disk whose radius grows linearly with position: the middle slice at 1/4 of the
    # double gap has radius 8, which the blend at theta 1/4 predicts, not the one at 1/2
    stack = np.stack([_disk((32, 32), 6), _disk((32, 32), 8), _disk((32, 32), 14)])
    choice = choose_start(stack, np.array([0.0, 1.0, 4.0]))
    assert choice.scores["aligned"] > 0.97
    halfway = choose_start(stack, np.array([0.0, 2.0, 4.0]))
    assert halfway.scores["aligned"] < choice.scores["aligned"] - 0.1


def test_too_few_slices_or_nothing_to_try_keep_the_first_choice():
    assert choose_start(_ribs(2), np.arange(2.0)) == StartChoice("fold")
    empty = np.zeros((4, N, N), bool)
    assert choose_start(empty, np.arange(4.0)) == StartChoice("fold")


def test_at_most_auto_triples_slices_are_tried():
    many = np.repeat(_ball(7), 6, axis=0)
    choice = choose_start(many, np.arange(float(len(many))))
    assert choice.slices == AUTO_TRIPLES < len(many) - 2


def test_auto_on_one_gap_alone_is_fold():
    bottom, top = (np.where(m, 1.0, -1.0) for m in _ball(2))
    args = dict(cell=1.0, eps=0.5, gap=8.0)
    assert np.array_equal(auto_start(bottom, top, 4, **args), fold_start(bottom, top, 4, **args))
    assert "auto" in STARTS


@pytest.mark.parametrize(
    "masks, chosen", [(_ribs(), "parts"), (_ball(), "aligned"), (_still(), "fold")]
)
def test_reconstruct_with_auto_is_the_chosen_start_exactly(masks, chosen):
    stack = SliceStack(masks.astype(np.uint8), positions=np.arange(float(len(masks))))
    params = SolverParameters(nh=4, s=0.5, interface=0.75, init="auto", max_iter=10)
    auto = reconstruct(stack, params)
    assert auto.start_choice is not None and auto.start_choice.chosen == chosen
    assert auto.params.init == chosen
    fixed = reconstruct(stack, dataclasses.replace(params, init=chosen))
    assert fixed.start_choice is None
    assert np.array_equal(auto.window_phase, fixed.window_phase)


def test_defaults_choose_and_the_paper_does_not():
    assert DEFAULTS["init"] == "auto" and PRESETS["paper"]["init"] == "linear"


def test_run_reports_the_choice(cli, tmp_path):
    paths = []
    for k, mask in enumerate(_ribs()):
        paths.append(tmp_path / f"r{k}.png")
        iio.imwrite(paths[-1], mask.astype(np.uint8) * np.uint8(255))
    out = tmp_path / "ribs.stl"
    result = cli("run", *paths, "-o", out, "--json", "-")
    assert result.exit_code == 0, result.output
    (res,) = json.loads(result.stdout)["results"]
    assert res["start"]["chosen"] == "parts" and res["start"]["slices"] == 3
    assert set(res["start"]["scores"]) == set(AUTO_CHOICES)
    fixed = cli("run", *paths, "-o", tmp_path / "a.stl", "--init", "aligned", "--json", "-")
    assert json.loads(fixed.stdout)["results"][0]["start"] is None


def test_a_vessel_tree_the_aligned_start_breaks_takes_the_per_part_start():
    # drawn every 4th slice the two starts predict the slices within AUTO_CLOSE of each
    # other; the aligned start's mid-gap planes break the tree into several bodies
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "docs"))
    from make_surface_study import SPACING, kept_stack

    from fracrecon.phantoms import make_phantom
    from fracrecon.start import AUTO_CLOSE

    stack, _ = kept_stack(make_phantom("vessel_tree", spacing=SPACING, slice_spacing=1.0), 4)
    choice = choose_start(stack.images > 0, stack.positions)
    assert abs(choice.scores["parts"] - choice.scores["fold"]) <= AUTO_CLOSE
    assert choice.bodies["parts"] == 1 < choice.bodies["fold"] and choice.chosen == "parts"


def test_the_aligned_start_holds_no_body_that_neither_slice_holds():
    # a big disk sets the shift (10 columns); a small disk of radius 1.5 moves with it,
    # 5 columns a plane at nh = 2: its moved blend in the middle plane touches neither
    # slice's disk, a body no slice holds, which takes the plain blend's (outside) values
    from scipy import ndimage

    from fracrecon.start import aligned_blend, sdf_blend

    bottom = _disk((40, 16), 9) | _disk((10, 10), 1.5)
    top = _disk((40, 26), 9) | _disk((10, 20), 1.5)
    blend = aligned_blend(bottom, top, 2, end_depth=0.5)
    labels, count = ndimage.label(blend > 0, structure=np.ones((3, 3, 3), bool))
    held = set(np.unique(labels[0])) | set(np.unique(labels[-1]))
    assert set(range(1, count + 1)) <= held
    assert not (blend[1, 6:15, 12:19] > 0).any()  # the small disk's piece mid-gap
    plain = sdf_blend(bottom, top, 2, end_depth=0.5)
    assert not (plain[1, 6:15, 12:19] > 0).any()
    assert (blend[1, 31:50, 12:40] > 0).sum() > 200  # the big disk is carried


def test_fill_chooses_the_start_per_label():
    from fracrecon.fill import fill_labels
    from fracrecon.presets import solver_values

    ribs = _ribs()  # label 1: two small disks that move apart, on every 4th slice
    images = np.zeros((17, N, N), np.uint8)
    for k in range(5):
        images[4 * k][ribs[k]] = 1
        images[4 * k][_disk((50, 50), 6 + min(k, 4 - k))] = 2  # label 2: one round body
    stack = SliceStack(images, positions=np.arange(17.0))
    params = SolverParameters(**solver_values(DEFAULTS, nh=4))
    result = fill_labels(stack, params=params, memory_limit=None)
    starts = {record.label: record.start for record in result.labels}
    assert starts == {1: "parts", 2: "fold"}
    assert result.labels[0].to_dict()["start"] == "parts"


def test_the_fold_start_predicts_a_sliding_section_as_the_aligned_one():
    # a disk carried 8 px a slice (more than its width): fold is aligned there, and its
    # predictions keep the disk in the middle plane as aligned's do (no floating drop)
    masks = np.stack([_disk((32, 12 + 8 * k), 3) for k in range(5)])
    choice = choose_start(masks, np.arange(5.0))
    assert choice.scores["fold"] == choice.scores["aligned"] > 0.5


def test_predictions_share_the_shift_and_equal_each_start_predicted_alone():
    # choose_start finds each triple's overlap shift once and takes aligned's prediction
    # for fold's where fold slides: the same planes as each start predicted on its own
    from fracrecon.start import _predicted, _predictions

    still = _disk((32, 16), 6), _disk((32, 16), 6) | _disk((32, 44), 5)  # a part begins
    sliding = _disk((32, 20), 3), _disk((32, 28), 3)
    for (bottom, top), slides in ((still, False), (sliding, True)):
        shared = _predictions(AUTO_CHOICES, bottom, top, 0.75, 4.0)
        for name in AUTO_CHOICES:
            np.testing.assert_array_equal(shared[name], _predicted(name, bottom, top, 0.75, 4.0))
        # still: fold's clip keeps the new part 3/4 of the way up, aligned's has closed it
        assert (shared["fold"] == shared["aligned"]).all() == slides
