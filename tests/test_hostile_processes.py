"""Worker processes die with their parent: SIGKILL or SIGHUP of a ``--jobs 2`` run.

A killed main process cannot stop its workers itself; before, they finished their gap and
then slept forever, holding the caller's stderr pipe (a ``capture_output`` caller hung)
and leaking semaphores. Each test starts a run that cannot stop by itself (``--tol 0``)
in its own session, waits until two workers solve (read off ``/proc``, as in
test_signals.py), kills the main process only, and then expects every other process of
the session (fork server, workers, resource tracker) gone and the stderr pipe closed
within 10 s.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from test_signals import (
    LONG_SOLVE,
    PROC,
    _kill_group,
    _session_cpu,
    _solving_in_workers,
    _start,
    _wait_until,
)

pytestmark = [
    pytest.mark.skipif(os.name != "posix", reason="POSIX signals"),
    pytest.mark.skipif(not (PROC / "self" / "stat").is_file(), reason="needs /proc"),
]

#: seconds the workers have to die after the main process
GRACE = 10.0


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGHUP])
def test_workers_die_with_a_killed_main_process(tmp_path, signum, disk_pngs):
    slices = disk_pngs(tmp_path, radii=(12, 18, 12), shape=64)
    command = [sys.executable, "-m", "fracrecon.cli", "run", *slices, *LONG_SOLVE]
    command += ["--jobs", "2", "-o", tmp_path / "x.stl", "-v"]
    proc = _start(command)
    workers: list[int] = []
    try:
        _wait_until(proc, _solving_in_workers(proc, 2, workers), "solve in 2 workers", 60)
        proc.send_signal(signum)  # the main process only: it cannot clean up
        deadline = time.monotonic() + GRACE
        # the stderr pipe closes once nothing of the run holds it any more: before, the
        # workers held it for ever and a capture_output caller hung
        try:
            proc.communicate(timeout=GRACE)
            closed = True
        except subprocess.TimeoutExpired:
            closed = False
        left = _session_cpu(proc.pid)
        while left and time.monotonic() < deadline:
            time.sleep(0.05)
            left = _session_cpu(proc.pid)
    finally:
        _kill_group(proc)
    # SIGKILL kills the main process where it stands; SIGHUP is handled as SIGTERM is
    # (issue 21): the run cleans up and exits 128 + 1
    assert proc.returncode == (-signum if signum == signal.SIGKILL else 128 + signum)
    assert closed, f"stderr still open {GRACE} s after the kill"
    assert left == {}, f"processes {sorted(left)} of the run (workers {workers}) still run"
