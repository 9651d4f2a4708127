"""The starts of the solve (fracrecon.start): the registry, each row against its formula
and against the solver's path, and the blends against hand-computed truth."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

import fracrecon.baselines
import fracrecon.start
from fracrecon.cli import main
from fracrecon.errors import ParameterError
from fracrecon.parts import part_blend
from fracrecon.presets import DEFAULTS, PRESETS
from fracrecon.solver import INITS, SolverParameters, initial_phase, solve_gap
from fracrecon.start import (
    FOLD_CLAMP,
    START_END_DEPTH,
    STARTS,
    aligned_blend,
    fold_blend,
    overlap_shift,
    sdf_blend,
    signed_distance,
    start_for,
)

PACKAGE = Path(fracrecon.start.__file__).resolve().parent


def _disk(n, centre, radius):
    y, x = np.indices((n, n), dtype=float)
    return np.hypot(x - centre[0], y - centre[1]) < radius


def _phase(mask):
    return np.where(mask, 1.0, -1.0)


# A gap whose section grows and slides, and its outer neighbours: every start differs
# from every other on it, and the four-slice start from the two-slice one.
N = 48
SLICES = [_disk(N, (14.0 + 5 * k, 24.0), r) for k, r in enumerate((5.0, 8.0, 10.0, 11.0))]
BELOW, BOTTOM, TOP, ABOVE = (_phase(m) for m in SLICES)
OUTER = (BELOW, ABOVE, -1.0, 2.0)
NH = 6
GAP = 6.0


def _params(init, start_slices=4):
    return SolverParameters(nh=NH, init=init, start_slices=start_slices, interface=0.75)


def _profile(distance, params):
    return np.tanh(distance * params.cell / (math.sqrt(2.0) * params.eps))


def _call(name, params, outer=OUTER):
    return STARTS[name](BOTTOM, TOP, NH, cell=params.cell, eps=params.eps, outer=outer, gap=GAP)


def test_the_registry_holds_every_init_the_solver_and_the_command_line_accept():
    assert list(STARTS) == ["linear", "sdf", "aligned", "parts", "auto", "fold"]
    assert INITS == tuple(STARTS)
    for name in STARTS:
        assert SolverParameters(init=name).init == name
    assert DEFAULTS["init"] in STARTS and PRESETS["paper"]["init"] in STARTS
    choices = {
        command: tuple(p.type.choices)
        for command, cmd in main.commands.items()
        for p in cmd.params
        if p.name == "init"
    }
    assert {"run", "preview", "batch", "evaluate", "fill"} <= set(choices)
    assert all(set(c) == set(STARTS) for c in choices.values()), choices


def test_an_unknown_start_is_refused_with_the_choices():
    with pytest.raises(
        ParameterError, match="'linear' or 'sdf' or 'aligned' or 'parts' or 'auto' or 'fold'"
    ):
        SolverParameters(init="spline")
    choices = "'linear', 'sdf', 'aligned', 'parts', 'auto', 'fold'"
    with pytest.raises(ParameterError, match=f"{choices}, got 'spline'"):
        start_for("spline")
    assert start_for("aligned") is STARTS["aligned"]


@pytest.mark.parametrize("start_slices", [2, 4])
@pytest.mark.parametrize("name", list(STARTS))
def test_each_row_is_the_solvers_start(name, start_slices):
    params = _params(name, start_slices)
    via_solver = initial_phase(BOTTOM, TOP, NH, params, OUTER, GAP)
    row = _call(name, params, OUTER if start_slices == 4 else None)
    assert row.shape == (NH + 1, N, N) and row.dtype == np.float64
    np.testing.assert_array_equal(via_solver, row)


@pytest.mark.parametrize("name", list(STARTS))
def test_the_solver_flows_from_the_rows_start(name):
    # max_iter=0: the solve returns its start, which must be the row's
    params = SolverParameters(nh=NH, init=name, start_slices=4, interface=0.75, max_iter=0)
    solved = solve_gap(BOTTOM, TOP, params, outer=OUTER, gap=GAP).phase
    np.testing.assert_array_equal(solved[1:-1], _call(name, params)[1:-1])


@pytest.mark.parametrize("ending", [False, True])
def test_each_row_is_its_formula(ending):
    # ending: the shape ends in the gap (its top slice empty), where the aligned and the
    # per-part starts close it as a dome of START_END_DEPTH and the plain one half-way
    top = -np.ones_like(TOP) if ending else TOP
    above = -np.ones_like(ABOVE) if ending else ABOVE
    outer = (BELOW, above, -1.0, 2.0)
    b, t, masks = BOTTOM > 0, top > 0, (BELOW > 0, above > 0, -1.0, 2.0)
    theta = (np.arange(NH + 1) / NH)[:, None, None]
    expected = {
        "linear": (1.0 - theta) * BOTTOM + theta * top,
        "sdf": sdf_blend(b, t, NH, outer=masks),
        "aligned": aligned_blend(b, t, NH, end_depth=START_END_DEPTH, outer=masks),
        "fold": fold_blend(
            b, t, NH, end_depth=START_END_DEPTH, outer=masks, clamp=FOLD_CLAMP * GAP
        ),
        "parts": part_blend(b, t, NH, end_depth=START_END_DEPTH, gap=GAP, outer=masks),
    }
    for name, field in expected.items():
        params = _params(name)
        if name != "linear":
            field = _profile(field, params)
        row = STARTS[name](BOTTOM, top, NH, cell=params.cell, eps=params.eps, outer=outer, gap=GAP)
        np.testing.assert_array_equal(row, field, err_msg=name)
    if ending:  # the dome closes later than the plain blend's cone
        assert (expected["aligned"][NH // 2] > 0).any() and not (expected["sdf"][NH // 2] > 0).any()


def test_the_rows_differ_on_a_sliding_section():
    # 'auto' on one gap alone is 'aligned' (tests/test_auto_start.py); a stack chooses.
    # 'fold' is 'aligned' on a section that slides (below)
    fields = {name: _call(name, _params(name)) for name in STARTS if name not in ("auto", "fold")}
    names = list(fields)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not np.array_equal(fields[a], fields[b]), (a, b)
    assert np.array_equal(_call("fold", _params("fold")), fields["aligned"])


def test_the_clamp_ends_a_part_the_other_slice_lacks_later_by_its_formula():
    """A big disk in both slices and a small one (radius 2.5, 2.8 pixels deep at its
    centre) in the bottom slice only, far from the big disk: at the small disk's centre
    the plain blend is (1 - t) d_b + t d_t with d_t about -17, so the disk closes before
    t = 1/5; with the
    distances clipped to c = 3 it is (1 - t) d_b - t c, so it closes at d_b / (d_b + c),
    past 2/5. Far from every contour (both distances past c, the same sign) the blend is
    the full one, so a flow starts from a saturated phase; the big disk, the same in both
    slices, is untouched; the end planes are the slices' own distances."""
    big = _disk(N, (30.0, 24.0), 10.0)
    bottom = big | _disk(N, (8.0, 8.0), 2.5)
    top = big.copy()
    nh, c = 10, 3.0
    plain = sdf_blend(bottom, top, nh)
    clamped = fold_blend(bottom, top, nh, clamp=c)
    d_b, d_t = signed_distance(bottom), signed_distance(top)
    centre = (8, 8)
    assert d_t[centre] < -10 and 2.0 < d_b[centre] < 3.0
    theta = np.arange(nh + 1) / nh
    np.testing.assert_allclose(plain[:, 8, 8], (1 - theta) * d_b[centre] + theta * d_t[centre])
    np.testing.assert_allclose(clamped[1:-1, 8, 8], ((1 - theta) * d_b[centre] - theta * c)[1:-1])
    end_plain = np.flatnonzero(plain[:, 8, 8] <= 0)[0] / nh
    end_clamped = np.flatnonzero(clamped[:, 8, 8] <= 0)[0] / nh
    assert end_plain <= 0.2 and end_clamped >= d_b[centre] / (d_b[centre] + c) > 0.4
    far = (np.abs(d_b) > c) & (np.abs(d_t) > c) & (np.sign(d_b) == np.sign(d_t))
    np.testing.assert_array_equal(clamped[:, far], plain[:, far])
    np.testing.assert_array_equal(clamped[:, big], plain[:, big])
    np.testing.assert_array_equal(clamped[[0, nh]], np.stack([d_b, d_t]))


def test_only_the_signed_distance_rows_take_the_outer_slices():
    # a section that stays put and grows ever slower: the cubic through four slices bends
    # away from the line through two (the per-part start takes it for a part that does
    # not move, fracrecon.parts.STILL)
    below, bottom, top, above = (_phase(_disk(N, (24.0, 24.0), r)) for r in (6, 10, 12, 13))
    for name in STARTS:
        params = _params(name)
        row = STARTS[name]
        four = row(
            bottom, top, NH, cell=params.cell, eps=params.eps, outer=(below, above, -1.0, 2.0)
        )
        two = row(bottom, top, NH, cell=params.cell, eps=params.eps, outer=None)
        assert np.array_equal(two, four) == (name == "linear"), name


def test_two_start_slices_ignore_the_outer_slices_and_no_params_is_the_paper():
    for name in STARTS:
        params = _params(name, start_slices=2)
        given = initial_phase(BOTTOM, TOP, NH, params, OUTER, GAP)
        np.testing.assert_array_equal(given, initial_phase(BOTTOM, TOP, NH, params, None, GAP))
    np.testing.assert_array_equal(
        initial_phase(BOTTOM, TOP, NH), _call("linear", SolverParameters(), outer=None)
    )


def _imports(path: Path) -> set[str]:
    """Modules ``path`` imports at its top level (``from .x import`` gives ``x``)."""
    names = set()
    for node in _tree(path).body:
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            names.add(node.module)
    return names


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


def test_the_baselines_and_parts_use_the_start_not_the_other_way_round():
    assert "baselines" not in _imports(PACKAGE / "start.py")
    assert "parts" not in _imports(PACKAGE / "start.py")  # only lazily, in parts_start
    assert "start" in _imports(PACKAGE / "baselines.py")
    assert "start" in _imports(PACKAGE / "parts.py")
    assert "baselines" not in _imports(PACKAGE / "parts.py")
    assert not {"baselines", "parts"} & _imports(PACKAGE / "solver.py")
    # the old names still import from fracrecon.baselines, as the same objects
    old = ("signed_distance", "sdf_blend", "aligned_blend", "overlap_shift")
    for name in (*old, "cubic_weights", "limited_cubic_blend"):
        assert getattr(fracrecon.baselines, name) is getattr(fracrecon.start, name), name


def test_the_solver_dispatches_through_the_registry():
    body = next(
        node
        for node in _tree(PACKAGE / "solver.py").body
        if isinstance(node, ast.FunctionDef) and node.name == "initial_phase"
    )

    def on_init(node):
        return isinstance(node, ast.Compare) and (
            isinstance(node.left, ast.Attribute) and node.left.attr == "init"
        )

    compared = [node for node in ast.walk(body) if on_init(node)]
    assert not compared  # no if/elif chain on params.init
    assert any(isinstance(n, ast.Name) and n.id == "STARTS" for n in ast.walk(body))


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
