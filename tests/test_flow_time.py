"""``flow_time``: the flow run for a set time from its start instead of to the steady
state (``--flow-time T|steady``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from fracrecon.cli import main
from fracrecon.cli_options import FlowTime
from fracrecon.errors import ParameterError
from fracrecon.job import gap_line
from fracrecon.presets import DEFAULTS, PRESETS
from fracrecon.solver import SolverParameters, solve_gap


def _slices(n: int = 32):
    y, x = np.mgrid[:n, :n]
    bottom = np.where((y - 14) ** 2 + (x - 15) ** 2 <= 36, 1.0, -1.0)
    top = np.where((y - 17) ** 2 + (x - 16) ** 2 <= 49, 1.0, -1.0)
    return bottom, top


BASE = SolverParameters(nh=4, interface=0.75, init="aligned", slice_profile="sdf")


@pytest.mark.parametrize(("time", "dt", "steps"), [(1.0, 0.1, 10), (0.25, 0.1, 3), (0.3, 0.1, 3)])
def test_the_flow_stops_after_its_time(time, dt, steps):
    bottom, top = _slices()
    report = solve_gap(bottom, top, replace(BASE, flow_time=time, dt=dt)).report
    assert report.iterations == steps
    assert report.stopped_by == "flow_time"
    assert report.converged  # stopped by its own rule, not by the cap: no warning


def test_a_short_flow_is_the_steps_it_counts():
    bottom, top = _slices()
    timed = solve_gap(bottom, top, replace(BASE, flow_time=1.0)).phase
    capped = solve_gap(bottom, top, replace(BASE, max_iter=10)).phase
    np.testing.assert_array_equal(timed, capped)
    steady = solve_gap(bottom, top, BASE)
    assert steady.report.iterations > 10 and steady.report.stopped_by in ("tol", "floor")
    assert not np.array_equal(timed, steady.phase)


def test_the_cap_still_wins_and_anderson_runs_to_its_test():
    bottom, top = _slices()
    report = solve_gap(bottom, top, replace(BASE, flow_time=5.0, max_iter=7)).report
    assert (report.iterations, report.stopped_by) == (7, "max_iter")
    anderson = replace(BASE, flow_time=0.2, iteration="anderson", residual_tol=1e-6)
    assert solve_gap(bottom, top, anderson).report.stopped_by == "residual"


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "1"])
def test_flow_time_is_checked(bad):
    with pytest.raises(ParameterError, match="flow_time"):
        SolverParameters(flow_time=bad)


def test_the_option_reads_a_time_or_steady():
    assert FlowTime().convert("steady", None, None) is None
    assert FlowTime().convert("0.5", None, None) == 0.5
    for bad in ("0", "-2", "nan", "soon"):
        result = CliRunner().invoke(main, ["run", "a.png", "b.png", "--flow-time", bad])
        assert result.exit_code == 2 and "--flow-time" in result.output, bad


def test_the_paper_runs_to_the_steady_state():
    assert PRESETS["paper"]["flow_time"] is None
    assert DEFAULTS["flow_time"] is None or DEFAULTS["flow_time"] > 0


def test_the_gap_line_says_the_flow_ran_its_time():
    bottom, top = _slices()
    report = solve_gap(bottom, top, replace(BASE, flow_time=1.0)).report
    record = {"gap": 0, "bottom": "a", "top": "b", **report.to_dict()}
    assert "ran its flow time" in gap_line(record)


def test_the_gap_line_says_a_gap_kept_its_start():
    bottom, top = _slices()
    report = solve_gap(bottom, top, replace(BASE, max_iter=0)).report
    record = {"gap": 0, "bottom": "a", "top": "b", **report.to_dict()}
    assert "kept its start (stopped by start)" in gap_line(record)
