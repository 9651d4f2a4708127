"""fracrecon.runtime: every failure as one line and its exit code, SIGTERM, log routing."""

from __future__ import annotations

import logging
import os
import signal

import pytest

from fracrecon.errors import InputError
from fracrecon.io.atomic import write_text
from fracrecon.runtime import Terminated, failure, guarded, log_to, sigterm_raises

KEPT = "no output file was written or changed"


@pytest.mark.parametrize(
    ("exc", "code", "message"),
    [
        (InputError("input 'a.png' is gone\n  really"), 1, "error: input 'a.png' is gone really"),
        (Terminated(), 143, f"terminated (SIGTERM): the run was stopped; {KEPT}"),
        (KeyboardInterrupt(), 130, f"interrupted (Ctrl-C): the run was stopped; {KEPT}"),
        (MemoryError(), 1, "error: out of memory; reduce the need with --dtype float32"),
        (
            PermissionError(13, "Permission denied", "/x/y.stl"),
            1,
            "error: /x/y.stl: Permission denied (PermissionError; rerun with --debug",
        ),
        (ValueError("odd"), 1, "error: internal error: ValueError: odd; this is a bug"),
    ],
)  # fmt: skip
def test_failure_gives_one_line_and_the_exit_code(exc, code, message):
    line, exit_code = failure(exc, kept=KEPT)
    assert exit_code == code
    assert line.startswith(message), line
    assert "\n" not in line


def test_guarded_success_failure_and_passthrough(tmp_path):
    lines = []
    assert guarded(lambda: None, write=lines.append) is None

    def broken():
        raise InputError("bad input")

    failed = guarded(broken, write=lines.append)
    assert (failed.message, failed.code) == ("error: bad input", 1)
    assert isinstance(failed.exception, InputError)

    class Exit(Exception):
        pass

    def exits():
        raise Exit()

    with pytest.raises(Exit):
        guarded(exits, write=lines.append, passthrough=(Exit,))
    with pytest.raises(SystemExit):
        guarded(lambda: (_ for _ in ()).throw(SystemExit(3)), write=lines.append)


def test_a_guarded_transaction_takes_back_what_a_failed_body_wrote(tmp_path):
    def writes_then_fails():
        write_text(tmp_path / "report.json", "{}")
        raise KeyboardInterrupt

    failed = guarded(writes_then_fails, write=print, transaction=True)
    assert failed.code == 130 and KEPT in failed.message
    assert list(tmp_path.iterdir()) == []
    failed = guarded(writes_then_fails, write=print)  # without: each file is whole at once
    assert "no output was written for the unfinished step" in failed.message
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_sigterm_raises_inside_the_block_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated), sigterm_raises():
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10**7):  # the handler runs between bytecodes
            pass
    assert signal.getsignal(signal.SIGTERM) == before


@pytest.mark.parametrize(
    ("quiet", "verbose", "expected"),
    [
        (False, False, ["warning: w", "error: e"]),
        (True, False, ["error: e"]),
        (False, True, ["info: i", "warning: w", "error: e"]),
    ],
)
def test_log_lines_follow_quiet_and_verbose(quiet, verbose, expected):
    lines = []
    log = logging.getLogger("fracrecon.pipeline")
    with log_to(lines.append, quiet=quiet, verbose=verbose):
        log.info("i")
        log.warning("w")
        log.error("e")
    log.warning("after")  # the handler is gone again
    assert lines == expected
