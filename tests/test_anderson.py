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


@pytest.mark.parametrize("name", ["oblique", "two_cylinders", "fig6b"])
@pytest.mark.parametrize("s", [0.25, 0.5, 1.0])
def test_anderson_reaches_the_plain_steady_state(name, s):
    bottom, top = _pair(name)
    plain = solve_gap(bottom, top, SolverParameters(s=s))
    mixed = solve_gap(bottom, top, SolverParameters(s=s, iteration="anderson"))
    assert plain.report.stopped_by == "tol" and mixed.report.stopped_by == "residual"
    assert np.abs(mixed.phase - plain.phase).max() <= 1e-6
    assert np.array_equal(mixed.phase > 0, plain.phase > 0)  # identical inside cells
    if s == 1.0:  # where the plain iteration is slow, mixing pays
        assert mixed.report.iterations * 5 <= plain.report.iterations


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


def test_a_stalled_mixing_hands_the_gap_to_the_plain_iteration():
    from fracrecon.solver import ANDERSON_PATIENCE, _AndersonTest

    rule = _AndersonTest(SolverParameters(iteration="anderson"), None, (4,), np.float64)
    new, residual = np.zeros(4), np.full(4, 4e-3)
    # a residual that no longer shrinks (a sharp interface pinned to the grid)
    for n in range(1, ANDERSON_PATIENCE + 2):
        assert rule(n, 4e-3, new, residual) is None
    assert rule.stalled
    before = new.copy()
    assert rule(100, 4e-3, new, residual) is None  # plain from here: the paper's test ...
    assert rule(101, 4e-3, new, residual) == "tol"  # ... stops on equal updates
    np.testing.assert_array_equal(new, before)  # and nothing is mixed any more
    assert rule(102, 1e-11, new, residual) == "residual"
