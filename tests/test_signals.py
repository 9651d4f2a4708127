"""Ctrl-C and SIGTERM during a real solve: exit 130 / 143, a message, the folder unchanged.

Each test starts ``python -m fracrecon.cli run`` with a solve that cannot stop by itself
(``--tol 0``), waits until the solve is running, sends the signal, and compares the
output folder with what it held before: earlier outputs, replaced only on success with
``--force``, must be untouched and no temporary file may be left.

"The solve is running" is read off ``/proc``, not guessed with a sleep: with ``--jobs 1``
the command's own process has logged its memory estimate (the line just before the
solve) and then used CPU time for a while; with ``--jobs 2`` the worker processes (found
by the command's session, as they are its grandchildren under the forkserver) exist and
have each used CPU time well past their start-up.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

PROC = Path("/proc")
#: options of a solve that does not stop by itself: the flow to the steady state, --tol 0
#: in float64 (the float32 default stops at its rounding floor whatever --tol)
LONG_SOLVE = [
    "--flow-time",
    "steady",
    "--nz",
    "64",
    "--nh",
    "14",
    "--tol",
    "0",
    "--max-iter",
    "1000000",
    "--dtype",
    "float64",
]

pytestmark = [
    pytest.mark.skipif(os.name != "posix", reason="POSIX signals"),
    pytest.mark.skipif(not (PROC / "self" / "stat").is_file(), reason="needs /proc"),
]

#: CPU seconds a process must use inside the solve before the signal is sent
SOLVING = 0.3
#: CPU seconds a worker process takes to start (forked by the forkserver, imports of
#: numpy, scipy.fft and fracrecon; about 0.2 s on a laptop core), before it solves
WORKER_START = 0.3


def _listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _default_signals() -> None:
    for signum in (signal.SIGINT, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


def _start(command: list) -> subprocess.Popen:
    """The command in its own session (so the cleanup can reach its worker processes)."""
    return subprocess.Popen(
        [str(c) for c in command],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        # a shell may start background jobs with SIGINT ignored, and nohup ignores SIGHUP;
        # Python then keeps ignoring them
        preexec_fn=_default_signals,
    )


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL whatever is left of the command's session, workers included."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _stat(pid: int) -> tuple[str, int, float] | None:
    """(state, session id, CPU seconds used: utime + stime) of process ``pid``; None once
    it is gone."""
    try:
        text = (PROC / str(pid) / "stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    # the fields after "pid (comm)": state ppid pgrp session ... utime (14) stime (15)
    fields = text[text.rindex(")") + 2 :].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return fields[0], int(fields[3]), cpu


def _cpu(pid: int) -> float:
    stat = _stat(pid)
    return 0.0 if stat is None else stat[2]


def _running(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[0] not in "ZX"  # a zombie has stopped


def _session_cpu(session: int) -> dict[int, float]:
    """CPU seconds of every running process of ``session``, by pid."""
    found = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None and stat[1] == session and stat[0] not in "ZX":
                found[int(entry.name)] = stat[2]
    return found


def _wait_until(proc: subprocess.Popen, ready: Callable[[str], bool], what: str, timeout: float):
    """Read the child's stderr until ``ready(stderr so far)``; what was read.

    stderr is drained all along (a full pipe would stop the child), and ``ready`` is
    polled every 50 ms.
    """
    seen = ""
    deadline = time.monotonic() + timeout
    fd = proc.stderr.fileno()
    while not ready(seen):
        if proc.poll() is not None:
            raise AssertionError(f"the command ended before {what}; stderr:\n{seen}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} after {timeout} s; stderr so far:\n{seen}")
        readable, _, _ = select.select([fd], [], [], 0.05)
        if readable:
            chunk = os.read(fd, 4096).decode(errors="replace")
            if not chunk:
                raise AssertionError(f"stderr closed before {what}:\n{seen}")
            seen += chunk
    return seen


def _solving_in_process(proc: subprocess.Popen) -> Callable[[str], bool]:
    """True once "memory estimate" was logged and the process used SOLVING s CPU since."""
    at_line = []

    def ready(seen: str) -> bool:
        if "memory estimate" not in seen:
            return False
        if not at_line:
            at_line.append(_cpu(proc.pid))
        return _cpu(proc.pid) - at_line[0] >= SOLVING

    return ready


def _solving_in_workers(
    proc: subprocess.Popen, count: int, workers: list[int]
) -> Callable[[str], bool]:
    """True once ``count`` other processes of the session each used start-up + SOLVING s
    CPU; their pids are put in ``workers``."""

    def ready(seen: str) -> bool:
        others = _session_cpu(proc.pid)  # the session id is the command's pid
        others.pop(proc.pid, None)
        workers[:] = [pid for pid, cpu in others.items() if cpu >= WORKER_START + SOLVING]
        return len(workers) >= count

    return ready


@pytest.mark.parametrize(
    ("signum", "code", "message"),
    [
        (signal.SIGINT, 130, "interrupted (Ctrl-C)"),
        (signal.SIGTERM, 143, "terminated (SIGTERM)"),
    ],
)
def test_signal_mid_solve_stops_cleanly_and_leaves_the_folder_as_it_was(
    tmp_path, sample_pair, signum, code, message
):
    out = tmp_path / "out"
    out.mkdir()
    (out / "obl.stl").write_bytes(b"mesh of an earlier run")
    (out / "obl.json").write_text('{"earlier": true}')
    before = _listing(out)
    command = [
        sys.executable,
        "-m",
        "fracrecon.cli",
        "run",
        *sample_pair("oblique"),
        *LONG_SOLVE,
        "--jobs",
        "1",
        "-o",
        out / "obl.stl",
        "--volume",
        out / "obl.nii.gz",
        "--json",
        out / "obl.json",
        "--force",
        "-v",
    ]
    proc = _start(command)
    try:
        seen = _wait_until(proc, _solving_in_process(proc), "solve in the process", timeout=60)
        assert proc.poll() is None, "the solve ended before the signal"
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        _kill_group(proc)
    stderr = seen + stderr.decode(errors="replace")
    assert proc.returncode == code, stderr
    assert message in stderr and "no output file was written or changed" in stderr
    assert "Traceback" not in stderr
    assert _listing(out) == before


@pytest.mark.parametrize(
    ("signum", "code", "message"),
    [(signal.SIGTERM, 143, "terminated (SIGTERM)"), (signal.SIGHUP, 129, "hung up (SIGHUP)")],
)
def test_a_stop_signal_with_worker_processes_stops_them(tmp_path, disk_pngs, signum, code, message):
    """SIGTERM (kill PID) and SIGHUP (a closed terminal, issue 21) alike: the workers
    are stopped, every temporary file removed, exit 128 + the signal."""
    slices = disk_pngs(tmp_path, radii=(12, 18, 12), shape=64)
    out = tmp_path / "out"
    out.mkdir()
    command = [sys.executable, "-m", "fracrecon.cli", "run", *slices, *LONG_SOLVE]
    command += ["--jobs", "2", "-o", out / "x.stl", "-v"]
    proc = _start(command)
    workers: list[int] = []
    try:
        # two gaps on two workers: both solving
        ready = _solving_in_workers(proc, 2, workers)
        seen = _wait_until(proc, ready, "solve in 2 workers", timeout=60)
        assert proc.poll() is None, "the run ended before the signal"
        proc.send_signal(signum)  # to the main process only, as `kill PID` does
        _, stderr = proc.communicate(timeout=10)
        # the command stopped its workers itself (before the cleanup below kills the rest)
        deadline = time.monotonic() + 10
        while any(_running(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        still = [pid for pid in workers if _running(pid)]
    finally:
        _kill_group(proc)
    stderr = seen + stderr.decode(errors="replace")
    assert proc.returncode == code, stderr
    assert message in stderr and "Traceback" not in stderr
    assert still == [], f"worker processes {still} still run after the command exited"
    assert _listing(out) == {}
