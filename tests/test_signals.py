"""Ctrl-C and SIGTERM during a real solve: exit 130 / 143, a message, the folder unchanged.

Each test starts ``python -m fracrecon.cli run`` on the paper's oblique pair with a solve
that cannot stop by itself (``--tol 0``), waits until the solve has begun (the memory
estimate is logged just before it), sends the signal, and compares the output folder
with what it held before: earlier outputs, replaced only on success with ``--force``,
must be untouched and no temporary file may be left.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

SAMPLES = Path(__file__).resolve().parent.parent / "sample_slices"

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX signals")


def _listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _start(command: list) -> subprocess.Popen:
    """The command in its own session (so the cleanup can reach its worker processes)."""
    return subprocess.Popen(
        [str(c) for c in command],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        # a shell may start background jobs with SIGINT ignored; Python then keeps ignoring it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL whatever is left of the command's session, workers included."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _wait_for(proc: subprocess.Popen, text: str, timeout: float) -> str:
    """Read the child's stderr until a line holds ``text``; what was read."""
    seen = ""
    deadline = time.monotonic() + timeout
    fd = proc.stderr.fileno()
    while text not in seen:
        left = deadline - time.monotonic()
        if left <= 0 or proc.poll() is not None:
            raise AssertionError(f"{text!r} did not appear; stderr so far:\n{seen}")
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            chunk = os.read(fd, 4096).decode(errors="replace")
            if not chunk:
                raise AssertionError(f"stderr closed before {text!r}:\n{seen}")
            seen += chunk
    return seen


@pytest.mark.parametrize(
    ("signum", "code", "message"),
    [
        (signal.SIGINT, 130, "interrupted (Ctrl-C)"),
        (signal.SIGTERM, 143, "terminated (SIGTERM)"),
    ],
)
def test_signal_mid_solve_stops_cleanly_and_leaves_the_folder_as_it_was(
    tmp_path, signum, code, message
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
        SAMPLES / "oblique_bottom.png",
        SAMPLES / "oblique_top.png",
        "--nz",
        "64",
        "--nh",
        "14",
        "--tol",
        "0",
        "--max-iter",
        "1000000",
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
        seen = _wait_for(proc, "memory estimate", timeout=60)
        time.sleep(0.5)  # well inside the solve (it would run for minutes)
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


def test_sigterm_with_worker_processes_stops_them_and_exits_143(tmp_path):
    slices = []
    for k, radius in enumerate((12, 18, 12)):
        path = tmp_path / f"m{k}.png"
        y, x = np.mgrid[:64, :64]
        iio.imwrite(path, np.where((y - 32) ** 2 + (x - 32) ** 2 < radius**2, 255, 0).astype("u1"))
        slices.append(path)
    out = tmp_path / "out"
    out.mkdir()
    command = [sys.executable, "-m", "fracrecon.cli", "run", *slices, "--nz", "64", "--nh", "14"]
    command += ["--tol", "0", "--max-iter", "1000000", "--jobs", "2", "-o", out / "x.stl", "-v"]
    proc = _start(command)
    try:
        seen = _wait_for(proc, "memory estimate", timeout=60)
        time.sleep(1.5)  # the workers have started their solves
        proc.send_signal(signal.SIGTERM)  # to the main process only, as `kill PID` does
        _, stderr = proc.communicate(timeout=10)
    finally:
        _kill_group(proc)
    stderr = seen + stderr.decode(errors="replace")
    assert proc.returncode == 143, stderr
    assert "terminated (SIGTERM)" in stderr and "Traceback" not in stderr
    assert _listing(out) == {}
