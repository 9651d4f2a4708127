"""Warnings and log records made in worker processes reach the user as in one process.

Issue 15: with ``--jobs > 1`` a worker's numpy RuntimeWarning (and any ``warnings.warn``
or log record of a library) went raw to stderr, once per worker, while the same warning
in the main process became one ``info:`` line shown only with ``-v``. Now each worker
sends what its task warned and logged back with the result, and the main process makes
it again through its own warning filters and loggers.

The real warning: with ``--eps 1e-320`` the slice profile's scale ``cell / (sqrt 2 eps)``
overflows, and numpy warns in every gap's start (solver.py, ``tanh(distance * scale)``);
the solve goes on, so the run succeeds.
"""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
#: a tiny eps: the slice profiles overflow (RuntimeWarning) in every gap's task
OVERFLOW = ("--eps", "1e-320", "--max-iter", "5")
#: fracrecon's one-line form of a Python warning: ``info: Category: text (file:line)``
RELAYED = re.compile(r"^info: RuntimeWarning: .+ encountered in \w+ \(.+\.py:\d+\)$")


def _fracrecon(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fracrecon.cli", *(str(a) for a in args)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=300,
    )


def _no_raw_warning(err: str) -> None:
    for line in err.splitlines():
        assert "Warning" not in line or line.startswith("info: "), line
        assert not line.startswith("  "), line  # Python's echo of the warning's source line
        assert not re.match(r"^\S+\.py:\d+: ", line), line  # Python's own warning format


def _relayed(err: str) -> list[str]:
    return [line for line in err.splitlines() if "RuntimeWarning" in line]


def test_a_worker_warning_is_one_line_once_as_with_one_job(tmp_path, disk_pngs):
    slices = disk_pngs(tmp_path)
    here = _fracrecon("run", *slices, "--jobs", "1", *OVERFLOW, "-v", "-o", tmp_path / "a.stl")
    pooled = _fracrecon("run", *slices, "--jobs", "2", *OVERFLOW, "-v", "-o", tmp_path / "b.stl")
    assert here.returncode == pooled.returncode == 0, pooled.stderr
    _no_raw_warning(pooled.stderr)
    lines = _relayed(pooled.stderr)
    assert lines and all(RELAYED.match(line) for line in lines), lines
    assert len(set(lines)) == len(lines)  # each warning once, not once per worker or gap
    assert lines == _relayed(here.stderr)  # the same lines as when the gaps run here
    assert (tmp_path / "a.stl").read_bytes() == (tmp_path / "b.stl").read_bytes()


def test_a_worker_warning_is_not_shown_without_verbose(tmp_path, disk_pngs):
    done = _fracrecon(
        "run", *disk_pngs(tmp_path), "--jobs", "2", *OVERFLOW, "-o", tmp_path / "x.stl"
    )
    assert done.returncode == 0, done.stderr
    assert "Warning" not in done.stderr, done.stderr
    assert "overflow" not in done.stderr, done.stderr


def test_batch_workers_warn_in_the_one_line_form(tmp_path, disk_masks):
    volume = tmp_path / "disks.nii.gz"
    nib.save(nib.Nifti1Image(np.moveaxis(disk_masks(), 0, -1), np.eye(4)), volume)
    out = tmp_path / "results"
    out.mkdir()
    done = _fracrecon("batch", volume, "--label", "1", "--jobs", "2", *OVERFLOW, "-v", "-o", out)
    assert done.returncode == 0, done.stderr
    _no_raw_warning(done.stderr)
    lines = _relayed(done.stderr)
    assert lines and all(RELAYED.match(line) for line in lines), lines
    assert len(set(lines)) == len(lines)


# ---- the pool itself: warnings, log records and errors of a task --------------------------


class NoisyWarning(UserWarning):
    """A warning class of this module: the main process finds it by name."""


def noisy_task(index: int, fail: bool = False, delay: float = 0.0) -> tuple[int]:
    """A task (module level: a worker imports it) that warns and logs, and may fail."""
    time.sleep(delay)
    warnings.warn("the same in every task", NoisyWarning, stacklevel=1)
    warnings.warn(f"only task {index}", RuntimeWarning, stacklevel=1)
    logging.getLogger("fracrecon.noisy").warning("task %d: a warning of ours", index)
    logging.getLogger("fracrecon.noisy").info("task %d: an info of ours", index)
    logging.getLogger("trimesh").warning("task %d: another library's record", index)
    if fail:
        raise ValueError(f"task {index} failed")
    return (index,)


#: run_tasks of noisy_task on 2 workers under guarded(), in a fresh process: pytest's own
#: log handlers would take the other library's record, and the workers' raw stderr is
#: this process's stderr
POOLED = """
import sys
sys.path.insert(0, sys.argv[3])
from test_worker_messages import noisy_task
from fracrecon.pool import run_tasks
from fracrecon.runtime import guarded

mode, fail = sys.argv[1], sys.argv[2] == "fail"
# task 0 sleeps: it finishes after the others
tasks = [(0, True)] if fail else [(i, False, 0.5 if i == 0 else 0.0) for i in range(4)]
results = []
failed = guarded(
    lambda: run_tasks(noisy_task, tasks, jobs=2, on_result=results.append),
    write=print, verbose=mode == "verbose", debug=mode == "debug",
)
print("results", sorted(results))
print("failed", failed and failed.message)
"""


def _pooled(mode: str, fail: bool = False) -> tuple[list[str], str]:
    """(the lines the user got, raw stderr) of the noisy tasks on 2 workers."""
    done = subprocess.run(
        [sys.executable, "-c", POOLED, mode, "fail" if fail else "ok", str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines(), done.stderr


def _line_of(text: str) -> int:
    source = Path(__file__).read_text().splitlines()
    return next(n for n, line in enumerate(source, 1) if f'"{text}"' in line)


@pytest.mark.parametrize("mode", ["normal", "verbose"])
def test_pool_tasks_warnings_and_records_are_made_again_here(mode):
    lines, err = _pooled(mode)
    verbose = int(mode == "verbose")
    assert err == ""  # nothing raw from the workers
    assert lines[-2:] == ["results [0, 1, 2, 3]", "failed None"]
    lines = lines[:-2]
    ours = [line for line in lines if line.endswith(": a warning of ours")]
    assert ours == [f"warning: task {i}: a warning of ours" for i in range(4)]  # in task order
    for i in range(4):  # each task's own lines once
        assert lines.count(f"warning: task {i}: a warning of ours") == 1
        assert lines.count(f"info: task {i}: an info of ours") == verbose
        other = f"info: trimesh warning: task {i}: another library's record"
        assert lines.count(other) == verbose
        only = [line for line in lines if f"RuntimeWarning: only task {i} (" in line]
        assert len(only) == verbose, lines
    same = [line for line in lines if "NoisyWarning: the same in every task (" in line]
    assert len(same) == verbose, lines  # four tasks, one line: as in one process
    assert all(line.startswith(("info: ", "warning: ")) for line in lines), lines
    if verbose:  # the warning's class and place as the worker had them
        where = f"({Path(__file__)}:{_line_of('the same in every task')})"
        assert same[0] == f"info: NoisyWarning: the same in every task {where}"


def test_pool_tasks_warnings_are_raw_with_debug():
    lines, err = _pooled("debug")
    assert err.count("NoisyWarning: the same in every task") == 1  # as Python shows it, once
    assert err.count("RuntimeWarning: only task") == 4
    assert "warning: task 0: a warning of ours" in lines  # fracrecon's own lines as ever


def test_a_failed_task_s_warnings_come_before_its_error():
    lines, err = _pooled("verbose", fail=True)
    assert err == ""
    assert (
        lines[-1] == "failed error: internal error: ValueError: task 0 failed; this is a bug, "
        "rerun with --debug and report the traceback"
    )
    assert "warning: task 0: a warning of ours" in lines
    assert lines.index("warning: task 0: a warning of ours") < len(lines) - 2
    assert any("RuntimeWarning: only task 0 (" in line for line in lines), lines
