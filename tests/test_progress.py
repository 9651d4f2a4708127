"""The gaps' progress: finished gaps counted whatever ``--jobs``, a bar on a terminal (tqdm,
or the one-line display without it), one line per finished gap elsewhere, none when quiet.

Issue 14: with ``--jobs 2`` the old bar showed the index of the last gap to finish, so it
went back (gap 11/15, then 10/15); off a terminal nothing came until the end.
"""

from __future__ import annotations

import io
import os
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fracrecon.pipeline import GapProgress, reconstruct
from fracrecon.progress import GapDisplay, echo, gap_display
from fracrecon.solver import GapReport, SolverParameters
from fracrecon.stack import SliceStack

ROOT = Path(__file__).resolve().parent.parent
#: radii of the disks of the test stack: 6 slices, 5 gaps
DONE = re.compile(r"^(\d+)/(\d+) gaps done \(gap (\d+): (\d+) iterations, [0-9.]+ s\)$")


class FakeTerminal(io.StringIO):
    """A text stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def _report(iterations: int = 10, wall_time: float = 0.5) -> GapReport:
    return GapReport(iterations, "tol", 0.0, 0.0, wall_time, (8, 8, 8), 4)


# ---- the display, on streams it is given ---------------------------------------------


def test_off_a_terminal_each_finished_gap_is_one_line_counted_in_order():
    stream = io.StringIO()
    display = GapDisplay(stream)
    display(0, 5, 50, 1e-3)  # a solve's iterations: nothing off a terminal
    for gap in (3, 0, 4, 1, 2):  # the order gaps finish in, on a pool
        display.gap_done(gap, 5, _report(iterations=10 * gap, wall_time=1.25))
    display.close()
    lines = stream.getvalue().splitlines()
    assert lines == [
        f"{k}/5 gaps done (gap {g}: {10 * g} iterations, 1.25 s)"
        for k, g in zip(range(1, 6), (3, 0, 4, 1, 2), strict=True)
    ]


def test_quiet_writes_nothing_on_a_terminal_or_off():
    for stream in (io.StringIO(), FakeTerminal()):
        with gap_display(stream, quiet=True) as display:
            display(0, 3, 50, 1e-3)
            display.gap_done(0, 3, _report())
        assert stream.getvalue() == ""


def _counts(text: str, pattern: str) -> list[int]:
    return [int(m) for m in re.findall(pattern, text)]


def test_the_one_line_display_counts_finished_gaps_and_gives_an_eta():
    stream = FakeTerminal()
    display = GapDisplay(stream, label="label 2: ", use_tqdm=False)
    display(1, 4, 100, 2e-3)  # the running solve: 0 done yet
    line = f"label 2: gaps 0/4 [{'-' * 24}] ETA ? gap 1 iteration 100 update 2.0e-03"
    assert stream.getvalue() == "\r" + line.ljust(79)
    for gap in (3, 1, 0, 2):
        display.gap_done(gap, 4, _report())
    text = stream.getvalue()
    assert _counts(text, r"gaps (\d)/4") == [0, 1, 2, 3, 4]  # never back
    assert "[" + "#" * 12 + "-" * 12 + "]" in text  # 2 of 4
    assert re.search(r"gaps 1/4 \[#{6}-{18}\] ETA \d+:\d\d", text)
    display.close()
    assert stream.getvalue().endswith("\r" + " " * 79 + "\r")  # cleared for the summary


def test_a_message_goes_above_the_one_line_display():
    stream = FakeTerminal()
    with gap_display(stream, quiet=False) as display:
        display.use_tqdm = False
        display.gap_done(0, 2, _report())
        echo("warning: something", stream)
        after = stream.getvalue()
    assert "\rwarning: something\n\rgaps 1/2" in after.replace(" " * 79 + "\r", "")
    echo("after the display", stream)  # no display: a plain line
    assert stream.getvalue().endswith("after the display\n")


def test_the_tqdm_bar_counts_finished_gaps_with_an_eta():
    pytest.importorskip("tqdm")
    stream = FakeTerminal()
    display = GapDisplay(stream)
    time.sleep(0.5)  # reading and the first solves: the bar is drawn only at a first count
    for gap in (4, 2, 0, 3, 1):
        display.gap_done(gap, 5, _report())
        time.sleep(0.02)
    drawn = stream.getvalue()
    counts = _counts(drawn, r"gaps:.*?(\d)/5")
    assert counts == [0, 1, 2, 3, 4, 5], drawn  # finished gaps, not the last one's index
    # elapsed<remaining, rate: the clock started with the display, not with the bar
    # (about 2 gap/s after 0.5 s, so 2 s left; a clock started at the bar: 80000 gap/s, 0 s)
    first = re.search(r"1/5 \[00:00<00:0(\d), +([0-9.]+)gap/s\]", drawn)
    assert first and int(first[1]) >= 1 and float(first[2]) <= 2.5, drawn
    display.close()
    assert stream.getvalue().endswith("\r")  # leave=False: the bar is cleared


def test_the_tqdm_bar_shows_the_running_solve_with_one_job():
    pytest.importorskip("tqdm")
    stream = FakeTerminal()
    display = GapDisplay(stream)
    display(2, 3, 150, 4e-5)
    assert re.search(r"gaps:.*0/3.*gap 2 iteration 150 update 4\.0e-05", stream.getvalue())
    display.close()


def test_without_tqdm_a_terminal_gets_the_one_line_display(monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm raises ImportError
    stream = FakeTerminal()
    display = GapDisplay(stream)
    display.gap_done(1, 2, _report())
    assert stream.getvalue().startswith(f"\rgaps 1/2 [{'#' * 12}{'-' * 12}] ETA ")
    display.close()


# ---- the library calls it once per gap ------------------------------------------------


class _Recorder(GapProgress):
    def __init__(self) -> None:
        self.done: list[int] = []
        self.steps = 0

    def __call__(self, gap_index, gap_count, iteration, update) -> None:
        self.steps += 1

    def gap_done(self, gap_index, gap_count, report) -> None:
        assert gap_count == 6
        self.done.append(gap_index)


@pytest.mark.parametrize("jobs", [1, 2])
def test_reconstruct_tells_of_every_gap_once_also_the_empty_ones(jobs, disk_masks):
    # slices 0-1 and 5-6 empty: gap 0 (empty -> empty) has nothing to solve, gap 5 ends
    masks = disk_masks(radii=(0, 0, 8, 12, 8, 0, 0))
    stack = SliceStack(images=masks, positions=[4.0 * k for k in range(7)])
    recorder = _Recorder()
    params = SolverParameters(nh=4, max_iter=200)
    reconstruct(stack, params, jobs=jobs, progress=recorder)
    assert sorted(recorder.done) == list(range(6))
    assert recorder.done[0] == 0  # the empty gap is known done before any solve
    assert (recorder.steps > 0) == (jobs == 1)  # iterations only from solves run here


# ---- the command line ------------------------------------------------------------------


def _command(*args) -> list[str]:
    return [sys.executable, "-m", "fracrecon.cli", *(str(a) for a in args)]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_run_jobs_2_off_a_terminal_writes_one_line_per_gap_as_it_finishes(tmp_path, disk_pngs):
    # --tol 0: every gap runs its 600 steps (about a second), so the run is still going
    # when the first gap's line arrives
    command = _command(
        "run", *disk_pngs(tmp_path), "--jobs", "2", "--tol", "0", "--max-iter", 600,
        "--flow-time", "steady", "--dtype", "float64",  # float32: its floor, whatever --tol
    )  # fmt: skip
    proc = subprocess.Popen(
        [*command, "-o", tmp_path / "x.stl"],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,  # the summary: a few lines, no risk of a full pipe
        text=True,
        env=_env(),
    )
    try:
        first = proc.stderr.readline()
        running = proc.poll() is None
        rest = proc.stderr.read()  # not communicate(): it would skip what readline buffered
        proc.wait(timeout=300)
        out = proc.stdout.read()
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, first + rest
    assert running, "the first gap's line came only when the run had ended"
    lines = (first + rest).splitlines()
    done = [DONE.match(line) for line in lines[:5]]
    assert all(done), lines
    assert [int(m[1]) for m in done] == [1, 2, 3, 4, 5]  # counts, in order
    assert {int(m[2]) for m in done} == {5}
    assert sorted(int(m[3]) for m in done) == [0, 1, 2, 3, 4]  # each gap once
    assert all(int(m[4]) == 600 for m in done)
    assert out.startswith("gap 0 (m0.png -> m1.png): 600 iterations")  # the summary, as before


def test_run_quiet_writes_no_progress(tmp_path, disk_pngs):
    done = subprocess.run(
        [*_command("run", *disk_pngs(tmp_path), "--jobs", "2", "-q", "-o", tmp_path / "x.stl")],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert (done.stdout, done.stderr) == ("", "")
    assert (tmp_path / "x.stl").stat().st_size > 84


def _on_a_terminal(command: list, columns: int) -> tuple[int, str]:
    """Run ``command`` with its stderr on a pseudo-terminal ``columns`` wide (0: one that
    reports no size, as a bare pty does): (exit code, what it drew)."""
    pty = pytest.importorskip("pty")
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24 if columns else 0, columns, 0, 0))
    proc = subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave, env=_env()
    )
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline:
            if not select.select([master], [], [], 1.0)[0]:
                continue
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the terminal's other side closed
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(master)
        if time.monotonic() >= deadline:
            proc.kill()
    return proc.wait(timeout=60), b"".join(chunks).decode()


@pytest.mark.skipif(os.name != "posix", reason="pseudo-terminals")
@pytest.mark.parametrize("columns", [100, 0])
def test_run_jobs_2_on_a_terminal_draws_a_tqdm_bar_that_never_goes_back(
    tmp_path, columns, disk_pngs
):
    pytest.importorskip("tqdm")
    command = _command(
        "run", *disk_pngs(tmp_path), "--jobs", "2", "--tol", "0", "--max-iter", 300,
        "--flow-time", "steady", "--dtype", "float64",  # float32: its floor, whatever --tol
    )  # fmt: skip
    code, drawn = _on_a_terminal([*command, "-o", tmp_path / "x.stl"], columns)
    assert code == 0, drawn
    counts = _counts(drawn, r"gaps:.*?(\d)/5")
    assert counts[0] == 0 and counts[-1] >= 4, drawn  # drawn from the start, to the end
    assert counts == sorted(counts), drawn  # finished gaps: never back
    widths = {len(line) for line in re.findall(r"gaps:[^\r]*", drawn)}
    assert max(widths) <= (columns or 79), widths
    assert "gaps done" not in drawn  # the terminal gets the bar, not the log lines
    # the iteration cap warnings come out above the bar, each a whole line
    above = re.findall(r"(?:^|\r)warning: gap \d [^\r\n]*--max-iter\r?\n", drawn)
    assert len(above) == 5, drawn
    cleared = drawn[drawn.rindex("gaps:") :].split("\r")[1:]  # after the last bar drawn
    assert len(cleared) == 2 and cleared[0].strip(" ") == cleared[1] == "", cleared
