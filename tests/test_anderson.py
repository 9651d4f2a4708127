"""Anderson mixing of the seed's fixed-point map: the same steady state, fewer steps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fracrecon.io import read_stack
from fracrecon.segment import segment
from fracrecon.solver import AndersonMixer, SolverParameters, solve_gap

SAMPLES = Path(__file__).resolve().parent.parent / "sample_slices"


def _pair(name):
    stack = read_stack([SAMPLES / f"{name}_{end}.png" for end in ("bottom", "top")])
    mask = segment(stack.images).mask
    return np.where(mask[0], 1.0, -1.0), np.where(mask[1], 1.0, -1.0)


SAMPLE_PAIRS = sorted({p.name.rsplit("_", 1)[0] for p in SAMPLES.glob("*_top.png")})


def _defaults(**given) -> SolverParameters:
    """The command's defaults on a bundled pair (nh 10: its slices are 10 pixels apart), in
    float64, where the plain iteration runs to the paper's test (float32 stops at its
    rounding floor, 1e-5 short of the steady state)."""
    from fracrecon.presets import DEFAULTS, solver_values

    values = {**solver_values(DEFAULTS, 10), "dtype": "float64", "flow_time": None}
    return SolverParameters(**{**values, **given})  # flow_time None: to the steady state


def test_every_sample_pair_is_compared():
    assert len(SAMPLE_PAIRS) == 8 and "fig6d" in SAMPLE_PAIRS


@pytest.mark.parametrize("settings", ["paper", "defaults"])
@pytest.mark.parametrize("name", SAMPLE_PAIRS)
@pytest.mark.parametrize("s", [0.25, 0.5, 1.0])
def test_anderson_reaches_the_plain_steady_state(name, s, settings):
    bottom, top = _pair(name)
    make = SolverParameters if settings == "paper" else _defaults
    plain = solve_gap(bottom, top, make(s=s))
    mixed = solve_gap(bottom, top, make(s=s, iteration="anderson"))
    assert plain.report.stopped_by == "tol" and mixed.report.stopped_by == "residual"
    assert np.abs(mixed.phase - plain.phase).max() <= 1e-6
    assert np.array_equal(mixed.phase > 0, plain.phase > 0)  # identical inside cells
    assert mixed.report.iterations < plain.report.iterations
    if s == 1.0 and settings == "paper":  # where the plain iteration is slow, mixing pays
        assert mixed.report.iterations * 4 <= plain.report.iterations


def test_anderson_is_deterministic():
    bottom, top = _pair("oblique")
    params = SolverParameters(s=1.0, iteration="anderson")
    first, second = solve_gap(bottom, top, params), solve_gap(bottom, top, params)
    assert first.report.iterations == second.report.iterations
    assert first.phase.tobytes() == second.phase.tobytes()


def _iterate(a, b, mixer=None, tol=1e-9, cap=5000):
    """Steps of x <- A x + b (mixed when a mixer is given) to a residual below tol."""
    x = np.zeros(len(b))
    for steps in range(1, cap):
        g = a @ x + b
        r = g - x
        if np.abs(r).max() < tol:
            return steps, x
        if mixer is not None:
            mixer.mix(g, r)
        x = g
    raise AssertionError("no convergence")


def test_the_mixer_solves_a_linear_fixed_point_problem_fast():
    # x = A x + b with a slow contraction (spectral radius 0.99): the plain iteration
    # needs about 1,900 steps for a 1e-9 residual; Anderson mixing a small fraction
    rng = np.random.default_rng(0)
    n = 40
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    a = q @ np.diag(np.linspace(0.1, 0.99, n)) @ q.T
    b = rng.normal(size=n)
    exact = np.linalg.solve(np.eye(n) - a, b)
    plain_steps, plain = _iterate(a, b)
    mixed_steps, mixed = _iterate(a, b, AndersonMixer((n,), np.float64, 5, bound=1e6))
    assert mixed_steps * 5 < plain_steps
    np.testing.assert_allclose(mixed, exact, atol=1e-6)
    np.testing.assert_allclose(plain, exact, atol=1e-6)


def test_iteration_parameters_are_checked():
    from fracrecon.errors import ParameterError

    for kwargs, name in (
        ({"iteration": "newton"}, "iteration"),
        ({"depth": 0}, "depth"),
        ({"residual_tol": 0.0}, "residual_tol"),
    ):
        with pytest.raises(ParameterError, match=name):
            SolverParameters(**kwargs)


def test_the_memory_model_counts_the_mixing_history():
    import tracemalloc

    from fracrecon.solver import solve_memory

    y, x = np.mgrid[:96, :96]
    bottom = np.where((y - 48) ** 2 + (x - 45) ** 2 < 400, 1.0, -1.0)
    top = np.where((y - 48) ** 2 + (x - 51) ** 2 < 600, 1.0, -1.0)
    peaks = {}
    for iteration in ("plain", "anderson"):
        params = SolverParameters(nh=6, nz=64, max_iter=40, tol=0.0, iteration=iteration,
                                  residual_tol=1e-300)  # fmt: skip
        tracemalloc.start()
        try:
            solve_gap(bottom, top, params)
            peaks[iteration] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert 0.85 < solve_memory((96, 96), params) / peaks[iteration] < 1.15
    extra = solve_memory((96, 96), SolverParameters(nh=6, nz=64, iteration="anderson"))
    assert extra - solve_memory((96, 96), SolverParameters(nh=6, nz=64)) == 12 * 7 * 96 * 96 * 8


def _rule():
    from fracrecon.solver import _AndersonTest

    return _AndersonTest(SolverParameters(iteration="anderson"), None, (4,), np.float64)


def test_mixing_waits_for_a_steady_contraction():
    # the update dips below ANDERSON_START while a cell is still on its way (fig6d at the
    # defaults, steps 35-45 of its plain iteration): no mixing there, the plain steps go on
    rule, residual = _rule(), np.full(4, 1e-3)
    dip = [0.13, 0.1, 6.5e-2, 3.0e-2, 1.1e-2, 7.9e-3, 9.6e-3, 8.4e-3, 1.4e-2, 3.4e-2, 2.4e-2]
    for n, update in enumerate(dip, 1):
        new = np.zeros(4)
        assert rule(n, update, new, residual) is None
        assert not rule.mixing and not new.any()
    # a steady contraction (ratios 0.5, 0.52, 0.55): mixing from the third such ratio on
    for n, update in enumerate([8e-3, 4e-3, 2.08e-3, 1.144e-3], 12):
        rule(n, update, np.zeros(4), residual)
    assert rule.mixing
    # the next step is mixed: its iterate moves off the plain map's value
    rule(16, 6e-4, new := np.ones(4), np.full(4, 5e-4))
    assert not np.array_equal(new, np.ones(4))


def test_before_mixing_the_papers_test_stops_the_gap_as_plain_would():
    rule = _rule()  # a pinned interface: equal updates that never contract
    assert rule(1, 4e-3, np.zeros(4), np.full(4, 4e-3)) is None
    assert rule(2, 4e-3, np.zeros(4), np.full(4, 4e-3)) == "tol"
    assert not rule.mixing


def test_a_stalled_mixing_hands_the_gap_to_the_plain_iteration():
    from fracrecon.solver import ANDERSON_PATIENCE

    rule, new = _rule(), np.zeros(4)
    for n, update in enumerate([8e-3, 4e-3, 2e-3, 1e-3], 1):  # steady: mixing starts
        rule(n, update, new, np.full(4, update))
    assert rule.mixing
    # then a residual that no longer shrinks (a sharp interface pinned to the grid)
    residual = np.full(4, 2e-3)
    for n in range(5, ANDERSON_PATIENCE + 5):
        assert rule(n, 2e-3, new, residual) is None
    assert rule.stalled
    before = new.copy()
    assert rule(100, 1.5e-3, new, residual) is None  # plain from here: the paper's test ...
    assert rule(101, 1.5e-3, new, residual) == "tol"  # ... stops on equal updates
    np.testing.assert_array_equal(new, before)  # and nothing is mixed any more
    assert rule(102, 1e-11, new, residual) == "residual"
