"""The command line's progress display over the gaps of a reconstruction.

This is presentation for :mod:`fracrecon.cli`, not library code: unlike the library
modules it writes, but only to the stream it is given (the command line gives it
stderr). The library only calls it, as a :class:`fracrecon.pipeline.GapProgress`.

- On a terminal: a bar of the gaps finished out of the total with an ETA, drawn by
  ``tqdm`` (the extra ``fracrecon[progress]``), or without it a one-line display of the
  same. It counts finished gaps, so it never goes back, whatever ``--jobs`` and in
  whatever order the gaps finish; with one job it also shows the running solve's
  iteration. It is cleared when the reconstruction ends.
- Off a terminal (a log file, a pipe): one line per gap as it finishes,
  ``3/15 gaps done (gap 7: 120 iterations, 1.20 s)``, flushed at once.
- ``--quiet``: nothing.

:func:`echo` writes a message line (a warning during the run) above an active bar
instead of through it.
"""

from __future__ import annotations

import contextlib
import io
import os
import time
from collections.abc import Iterator
from typing import IO

from .pipeline import GapProgress
from .solver import GapReport

__all__ = ["GapDisplay", "echo", "gap_display"]

#: seconds between two redraws of the running solve's iteration on a terminal
REDRAW = 0.2
#: width of the one-line display's bar, in characters
BAR = 24

_active: GapDisplay | None = None  # the display drawn on a terminal now, if any


def _duration(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def _columns(stream: IO[str]) -> int:
    """The width of the terminal ``stream`` is, 0 when it reports none."""
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return 0


class GapDisplay(GapProgress):
    """Progress over the gaps of one reconstruction, written to ``stream``.

    Parameters
    ----------
    stream : text stream
        Where to write (stderr on the command line).
    label : str
        Put before every line (``"label 2: "`` for one label of ``--label each``).
    enabled : bool
        False writes nothing (``--quiet``).
    tty : bool, optional
        Whether ``stream`` is a terminal (default: ``stream.isatty()``).
    use_tqdm : bool
        Draw the terminal bar with tqdm when it is installed.
    """

    def __init__(
        self,
        stream: IO[str],
        *,
        label: str = "",
        enabled: bool = True,
        tty: bool | None = None,
        use_tqdm: bool = True,
    ) -> None:
        self.stream = stream
        self.label = label
        self.enabled = enabled
        self.tty = bool(stream.isatty()) if tty is None else tty
        self.use_tqdm = use_tqdm
        self.done = 0
        self.count: int | None = None
        self.status = ""
        self._bar = None  # the tqdm bar, once drawn
        self._drawn = False
        self._started = time.monotonic()
        self._redrawn = 0.0

    # ---- what the pipeline calls -------------------------------------------------------

    def __call__(self, gap_index: int, gap_count: int, iteration: int, update: float) -> None:
        if not (self.enabled and self.tty):
            return
        self.count = gap_count
        self.status = f"gap {gap_index} iteration {iteration} update {update:.1e}"
        now = time.monotonic()
        if now - self._redrawn >= REDRAW:
            self._redrawn = now
            self._draw()

    def gap_done(self, gap_index: int, gap_count: int, report: GapReport) -> None:
        if not self.enabled:
            return
        self.count = gap_count
        self.done = min(self.done + 1, gap_count)
        if not self.tty:
            self.stream.write(
                f"{self.label}{self.done}/{gap_count} gaps done (gap {gap_index}: "
                f"{report.iterations} iterations, {report.wall_time:.2f} s)\n"
            )
            self.stream.flush()
            return
        self.status = ""
        self._draw(advance=1)

    def close(self) -> None:
        """Clear the bar (a terminal); nothing more is drawn after."""
        global _active
        if self._bar is not None:
            self._bar.close()
        elif self._drawn:
            self.stream.write("\r" + " " * 79 + "\r")
            self.stream.flush()
        self._bar, self._drawn, self.enabled = None, False, False
        if _active is self:
            _active = None

    # ---- drawing on a terminal ---------------------------------------------------------

    def _draw(self, advance: int = 0) -> None:
        global _active
        _active = self
        if self._bar is None and not self._drawn:
            self._bar = self._tqdm(initial=self.done - advance)
        if self._bar is not None:
            self._bar.set_postfix_str(self.status, refresh=False)
            self._bar.update(advance)  # the rate, and so the ETA
            if self._bar.last_print_n != self._bar.n or not advance:
                self._bar.refresh()  # every finished gap drawn, within mininterval too
            return
        self._drawn = True
        self.stream.write("\r" + self.line())
        self.stream.flush()

    def _tqdm(self, initial: int):
        """A tqdm bar over the gaps, ``initial`` done, or None (not installed, or not
        wanted)."""
        if not self.use_tqdm:
            return None
        try:
            from tqdm import tqdm
        except ImportError:  # the one-line display instead: pip install 'fracrecon[progress]'
            return None
        # a terminal that reports no size (0 x 0: some containers, a bare pty) would get
        # no bar at all from tqdm: it gets 79 columns instead
        sized = _columns(self.stream) > 0
        bar = tqdm(
            total=self.count,
            initial=initial,
            desc=f"{self.label}gaps",
            unit="gap",
            file=self.stream,
            leave=False,
            dynamic_ncols=sized,
            ncols=None if sized else 79,
            nrows=None if sized else 24,
            mininterval=0.1,
        )
        # the bar is made when the first count comes; its clock (elapsed time, rate and
        # so ETA) starts with the display, before the first gap finished
        waited = time.monotonic() - self._started
        bar.start_t -= waited  # on tqdm's own clock
        bar.last_print_t -= waited
        return bar

    def line(self) -> str:
        """The one-line display without tqdm: ``gaps 3/15 [###-----] ETA 0:12 ...``."""
        count = self.count or 1
        filled = BAR * self.done // count
        eta = "?"
        if self.done:
            left = (time.monotonic() - self._started) / self.done * (count - self.done)
            eta = _duration(left)
        text = f"{self.label}gaps {self.done}/{count} [{'#' * filled}{'-' * (BAR - filled)}]"
        text += f" ETA {eta}"
        if self.status:
            text += f" {self.status}"
        return text.ljust(79)

    def write_above(self, line: str) -> None:
        """``line`` on its own line, the bar drawn again below it."""
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
            return
        self.stream.write("\r" + " " * 79 + "\r" + line + "\n")
        if self._drawn:
            self.stream.write("\r" + self.line())
        self.stream.flush()


@contextlib.contextmanager
def gap_display(stream: IO[str], *, quiet: bool, label: str = "") -> Iterator[GapDisplay]:
    """A :class:`GapDisplay` on ``stream`` for one block (none when ``quiet``), closed
    (a terminal's bar cleared) at its end, also on an error."""
    display = GapDisplay(stream, label=label, enabled=not quiet)
    try:
        yield display
    finally:
        display.close()


def echo(line: str, stream: IO[str]) -> None:
    """Write the message ``line`` to ``stream``, above the bar drawn there if any."""
    if _active is not None and _active.stream is stream:
        _active.write_above(line)
        return
    stream.write(line + "\n")
    stream.flush()
