"""The four-slice start: a cubic in z through the gap's slices and their outer
neighbours, held to the two slices' range (``start_slices=4``, ``--start-slices 4``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from fracrecon.cli import main
from fracrecon.errors import ParameterError
from fracrecon.metrics import dice
from fracrecon.pipeline import _outer_slices, reconstruct
from fracrecon.presets import PRESETS
from fracrecon.solver import SolverParameters, initial_phase
from fracrecon.stack import SliceStack
from fracrecon.start import cubic_weights, limited_cubic_blend


@pytest.mark.parametrize("nodes", [(-1.0, 2.0), (-0.5, 3.0), (-2.5, 1.25)])
def test_cubic_weights_reproduce_every_cubic(nodes):
    below, above = nodes
    rng = np.random.default_rng(1)
    coefficients = rng.normal(size=4)

    def cubic(z):
        return np.polyval(coefficients, z)

    values = np.array([cubic(below), cubic(0.0), cubic(1.0), cubic(above)])
    for theta in (0.0, 0.125, 0.5, 0.77, 1.0):
        w = cubic_weights(theta, below, above)
        assert w.sum() == pytest.approx(1.0, abs=1e-12)
        assert w @ values == pytest.approx(cubic(theta), abs=1e-12)
    # at the nodes the weights pick that node's value
    np.testing.assert_allclose(cubic_weights(0.0, below, above), [0, 1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(cubic_weights(1.0, below, above), [0, 0, 1, 0], atol=1e-15)


def test_even_weights_are_the_textbook_ones():
    # theta = 1/2 between evenly spaced slices: (-1, 9, 9, -1) / 16
    np.testing.assert_allclose(cubic_weights(0.5), np.array([-1, 9, 9, -1]) / 16, atol=1e-15)


def test_cubic_weights_refuse_inner_nodes():
    with pytest.raises(ParameterError, match="outside"):
        cubic_weights(0.5, 0.2, 2.0)


def test_limited_cubic_is_the_line_where_the_slices_lie_on_one():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(2, 5, 6))
    d = [a + b * z for z in (-1.0, 0.0, 1.0, 2.0)]
    blend = limited_cubic_blend(*d, nh=8)
    theta = (np.arange(9) / 8)[:, None, None]
    np.testing.assert_allclose(blend, (1 - theta) * d[1] + theta * d[2], atol=1e-12)


def test_limited_cubic_stays_in_the_two_slices_range_and_keeps_them():
    rng = np.random.default_rng(3)
    d = rng.normal(scale=5.0, size=(4, 7, 7))
    blend = limited_cubic_blend(*d, nh=6, below=-0.7, above=2.4)
    np.testing.assert_array_equal(blend[0], d[1])
    np.testing.assert_array_equal(blend[6], d[2])
    low, high = np.minimum(d[1], d[2]), np.maximum(d[1], d[2])
    assert np.all(blend >= low) and np.all(blend <= high)
    # and it differs from the line somewhere (the data curve)
    theta = (np.arange(7) / 6)[:, None, None]
    assert np.abs(blend - ((1 - theta) * d[1] + theta * d[2])).max() > 0.1


def _ball(n: int = 48, radius: float = 17.0) -> np.ndarray:
    z, y, x = np.mgrid[:n, :n, :n] - (n - 1) / 2
    return (x * x + y * y + z * z) <= radius * radius


def _disk(n: int, r: float, cy: float = 20.0, cx: float = 20.0) -> np.ndarray:
    y, x = np.mgrid[:n, :n]
    return (y - cy) ** 2 + (x - cx) ** 2 <= r * r


def test_the_cubic_follows_a_ball_closer_than_the_line():
    # exact distances of the disks a ball of radius 24 cuts at heights 0, 6, 12 and 18: the
    # gap [6, 12]'s mid plane (height 9) has radius sqrt(24^2 - 81), above the chord
    radius = 24.0
    rho = np.linspace(0.0, 30.0, 3001)[None, :]  # distance from the axis
    d = [np.sqrt(radius**2 - h * h) - rho for h in (0.0, 6.0, 12.0, 18.0)]
    radii = [np.sqrt(radius**2 - h * h) for h in (0.0, 6.0, 12.0, 18.0)]
    mid_cubic = limited_cubic_blend(*d, nh=2)[1]
    mid_line = 0.5 * (d[1] + d[2])
    true = np.sqrt(radius**2 - 81.0)

    def zero(profile):
        return float(rho[0][np.argmin(np.abs(profile[0]))])

    # by hand: weights (-1, 9, 9, -1) / 16 of the four radii
    assert zero(mid_cubic) == pytest.approx(np.dot([-1, 9, 9, -1], radii) / 16, abs=0.006)
    assert abs(zero(mid_line) - true) > 0.2  # the chord is 0.24 inside
    assert abs(zero(mid_cubic) - true) < abs(zero(mid_line) - true) / 5


def test_four_slice_start_fills_a_ball_better():
    truth = _ball()
    kept = np.arange(0, len(truth), 4)
    stack = SliceStack(truth[kept].astype(np.uint8), positions=kept.astype(float))
    held = np.setdiff1d(np.arange(kept[0], kept[-1] + 1), kept)
    scores = {}
    for slices in (2, 4):
        params = SolverParameters(
            nh=4,
            init="aligned",
            slice_profile="sdf",
            interface=0.75,
            max_iter=0,
            start_slices=slices,
            cell=1.0 / 64,
        )
        rec = reconstruct(stack, params, crop_margin=None)
        phase = rec.full_phase()  # planes at every 1 mm (nh = 4 per 4 mm gap)
        scores[slices] = dice(phase[held - kept[0]] > 0, truth[held])
    assert scores[4] > scores[2]


def test_first_and_last_gap_keep_the_two_slice_start():
    truth = _ball()
    kept = np.arange(0, len(truth), 4)
    stack = SliceStack(truth[kept].astype(np.uint8), positions=kept.astype(float))
    base = SolverParameters(nh=4, init="sdf", slice_profile="sdf", max_iter=0)
    two = reconstruct(stack, base, crop_margin=None).full_phase()
    four = reconstruct(stack, replace(base, start_slices=4), crop_margin=None).full_phase()
    np.testing.assert_array_equal(two[:5], four[:5])  # gap 0: no slice below it
    np.testing.assert_array_equal(two[-5:], four[-5:])  # last gap: none above
    assert not np.array_equal(two[5:-5], four[5:-5])


def test_outer_positions_are_gap_lengths():
    mask = np.zeros((4, 3, 3), bool)
    params = SolverParameters(init="aligned", start_slices=4)
    outer = _outer_slices(mask, np.array([0.0, 5.0, 7.0, 13.0]), 1, (0, 3, 0, 3), params)
    assert outer[2] == pytest.approx(-2.5) and outer[3] == pytest.approx(4.0)
    assert _outer_slices(mask, np.arange(4.0), 0, (0, 3, 0, 3), params) is None
    assert _outer_slices(mask, np.arange(4.0), 2, (0, 3, 0, 3), params) is None
    two = replace(params, start_slices=2)
    assert _outer_slices(mask, np.arange(4.0), 1, (0, 3, 0, 3), two) is None


def test_an_empty_outer_slice_falls_back_to_the_line():
    n = 40
    bottom, top = _disk(n, 8), _disk(n, 10)
    params = SolverParameters(init="sdf", slice_profile="sdf", start_slices=4, max_iter=0)
    line = initial_phase(np.where(bottom, 1.0, -1.0), np.where(top, 1.0, -1.0), 4, params)
    empty = np.zeros((n, n), bool)
    with_empty = initial_phase(
        np.where(bottom, 1.0, -1.0),
        np.where(top, 1.0, -1.0),
        4,
        params,
        outer=(empty, _disk(n, 11), -1.0, 2.0),
    )
    np.testing.assert_array_equal(line, with_empty)
    curved = initial_phase(
        np.where(bottom, 1.0, -1.0),
        np.where(top, 1.0, -1.0),
        4,
        params,
        outer=(_disk(n, 3), _disk(n, 11), -1.0, 2.0),
    )
    assert not np.array_equal(line, curved)


def test_start_slices_is_checked_and_the_paper_keeps_two():
    with pytest.raises(ParameterError, match="start_slices"):
        SolverParameters(start_slices=3)
    assert PRESETS["paper"]["start_slices"] == 2
    result = CliRunner().invoke(main, ["run", "a.png", "b.png", "--start-slices", "3"])
    assert result.exit_code == 2 and "--start-slices" in result.output
