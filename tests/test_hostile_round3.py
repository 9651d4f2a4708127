"""Hostile inputs, third round: inputs a reader reads without being named, special files
as inputs, SIGHUP, a symbolic link loop as output folder, a full stdout, RescaleSlope 0.

The numbers are the issue's: 3 (``--force`` onto a file a reader reads: an ``.nhdr``'s
data file, a slice of a study folder's sub-folder), 5 (a FIFO or ``/dev/stdin`` as the
input), 7 (SIGHUP), 14 (an output folder that is a link loop), 15 (``--json -`` into a
full stdout), 16 (``RescaleSlope 0``). Each case stops with one line that names the file
and the fix (or, for a signal, its exit code), and leaves every file as it was.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pydicom.uid import generate_uid
from test_errors import _one_error_line  # the one-line error check of every CLI test
from test_signals import (
    _kill_group,
)

from fracrecon.batch import BatchJob, BatchOptions, run_batch
from fracrecon.errors import OutputError
from fracrecon.job import check_job_outputs
from fracrecon.solver import SolverParameters

N = 16
FAST = ("--nh", "3", "--jobs", "1", "--max-iter", "300")
#: a hanging command fails the test after this many seconds instead of blocking it
HANG = 60


def _listing(folder: Path) -> dict[str, bytes | str]:
    """Each entry of ``folder`` (hidden ones included): a file's bytes, else its kind."""
    out: dict[str, bytes | str] = {}
    for p in sorted(folder.iterdir()):
        out[p.name] = (
            f"-> {os.readlink(p)}" if p.is_symlink() else p.read_bytes() if p.is_file() else "?"
        )
    return out


def _command(*args) -> list[str]:
    return [sys.executable, "-m", "fracrecon.cli", *(str(a) for a in args)]


def _error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ") and "Traceback" not in stderr, stderr
    return lines[0]


# ---- 3: inputs a reader reads without being named ----------------------------------


def _detached_nrrd(folder: Path, data_name: str = "ct.raw") -> tuple[Path, Path]:
    """``ct.nhdr`` and its raw int16 data file: a disc of 100 on four slices."""
    y, x = np.mgrid[:N, :N]
    disc = np.where((y - 7.5) ** 2 + (x - 7.5) ** 2 < 25, 100, 0).astype("<i2")
    data = folder / data_name
    data.write_bytes(np.stack([disc] * 4).tobytes())
    header = folder / "ct.nhdr"
    header.write_text(
        "NRRD0004\ntype: int16\ndimension: 3\nspace: left-posterior-superior\n"
        f"sizes: {N} {N} 4\nspace directions: (1,0,0) (0,1,0) (0,0,2)\n"
        f"space origin: (0,0,0)\nendian: little\nencoding: raw\ndata file: {data_name}\n\n"
    )
    return header, data


def test_json_onto_the_data_file_of_an_nhdr_is_refused_even_with_force(cli, tmp_path):
    header, data = _detached_nrrd(tmp_path)
    before = _listing(tmp_path)
    result = cli("run", header, "-o", tmp_path / "x.stl", "--json", data, "--force", *FAST)
    line = _one_error_line(result)
    assert "--json" in line and "ct.raw" in line and "is also an input" in line, line
    assert _listing(tmp_path) == before  # the volume's data is still there, nothing written


def test_an_nhdr_data_file_elsewhere_and_in_list_form_is_an_input(tmp_path):
    from fracrecon.io.nrrd import data_files

    (tmp_path / "data").mkdir()
    one = tmp_path / "one.nhdr"
    one.write_text("NRRD0004\ntype: int16\ndimension: 3\nsizes: 2 2 2\ndata file: data/v.raw\n\n")
    assert data_files(one) == [tmp_path / "data" / "v.raw"]
    pattern = tmp_path / "many.nhdr"
    pattern.write_text("NRRD0005\ndatafile: s%02d.raw 1 5 2\n\n")
    assert data_files(pattern) == [tmp_path / f"s{k:02d}.raw" for k in (1, 3, 5)]
    listed = tmp_path / "list.nhdr"
    listed.write_text("NRRD0005\ntype: float\ndata file: LIST 2\na.raw\n/abs/b.raw\n")
    assert data_files(listed) == [tmp_path / "a.raw", Path("/abs/b.raw")]
    attached = tmp_path / "plain.nrrd"
    attached.write_bytes(b"NRRD0004\ntype: int16\nencoding: raw\n\n\x00\x01")
    assert data_files(attached) == []
    assert data_files(tmp_path / "no.nhdr") == []  # the reader says what is missing
    with pytest.raises(OutputError, match="also an input"):
        check_job_outputs([], json_path=tmp_path / "s03.raw", inputs=[pattern], force=True)


def test_a_batch_job_never_replaces_the_data_file_of_its_nhdr(tmp_path):
    # the batch replaces its jobs' files on every run: a data file named as a job's mesh
    header, data = _detached_nrrd(tmp_path, "ct.stl")
    before = _listing(tmp_path)
    job = BatchJob(name="ct", inputs=(header,))
    options = BatchOptions(params=SolverParameters(nh=3, max_iter=300))
    result = run_batch([job], tmp_path, options, n_jobs=1)
    (failed,) = result.failed
    assert "is also an input" in failed.error and "ct.stl" in failed.error
    assert data.read_bytes() == before["ct.stl"]


@pytest.fixture
def study(tmp_path, ct_slice, ct_series):
    """A study folder: a DICOMDIR (no pixel data) at the top, series A (number 3) and B
    (number 7) in the sub-folders A/ and B/, three slices s0.dcm..s2.dcm each."""
    y, x = np.mgrid[:N, :N]
    stored = (np.where((y - 7.5) ** 2 + (x - 7.5) ** 2 < 25, 700, 40) + 1024).astype(np.int16)
    folder = tmp_path / "study"
    for sub, number in (("A", 3), ("B", 7)):
        uid = generate_uid()
        slices = []
        for k in range(3):
            ds = ct_slice(stored, series_uid=uid, ipp=[0.0, 0.0, 2.0 * k], instance_number=k + 1)
            ds.SeriesNumber = number
            slices.append(ds)
        ct_series(folder / sub, slices)
    (folder / "DICOMDIR").write_bytes(bytes(128) + b"DICM" + bytes(16))
    return folder


def test_json_onto_a_slice_of_a_study_sub_folder_is_refused_even_with_force(cli, study, tmp_path):
    before = _listing(study / "A")
    result = cli(
        "run", study, "--series", "3", "--threshold", "200", "-o", tmp_path / "x.stl",
        "--json", study / "A" / "s1.dcm", "--force", *FAST,
    )  # fmt: skip
    line = _one_error_line(result)
    assert "s1.dcm" in line and "is also an input" in line, line
    assert _listing(study / "A") == before
    assert not (tmp_path / "x.stl").exists()


def test_a_new_output_in_a_study_sub_folder_is_still_allowed(cli, study):
    # only what the reader may read counts: a mesh or report beside the slices is not
    out = study / "A" / "bone.stl"
    args = ("run", study, "--series", "3", "--threshold", "200", "-o", out, *FAST, "-q")
    assert cli(*args).exit_code == 0
    assert cli(*args, "--force", "--json", study / "A" / "r.json").exit_code == 0


# ---- 5: a FIFO, /dev/stdin ------------------------------------------------------------


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
@pytest.mark.parametrize("name", ["slices", "slice.png", "ct.nii.gz", "ct.nhdr"])
def test_a_fifo_as_input_is_refused_at_once(tmp_path, name):
    fifo = tmp_path / name
    os.mkfifo(fifo)
    command = _command("run", fifo, "-o", tmp_path / "x.stl", *FAST)
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=HANG, stdin=subprocess.DEVNULL
    )
    assert result.returncode == 1, result.stderr
    line = _error_line(result.stderr)
    assert name in line and "FIFO" in line and "not a regular file" in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_dev_stdin_in_a_manifest_is_refused_without_waiting_for_stdin(tmp_path):
    manifest = tmp_path / "jobs.csv"
    manifest.write_text("input,output\n/dev/stdin,piped\n")
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _command("batch", manifest, "-o", out, *FAST),
        stdin=subprocess.PIPE,  # held open: a reader of stdin would wait for ever
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _, stderr = proc.communicate(timeout=HANG)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == 1, stderr
    assert "failed: piped" in stderr and "/dev/stdin" in stderr, stderr
    assert "not a regular file" in stderr and "does not exist" not in stderr, stderr


def test_a_folder_input_is_still_allowed(cli, study, tmp_path):
    result = cli("run", study / "B", "--threshold", "200", "-o", tmp_path / "x.stl", *FAST)
    assert result.exit_code == 0, result.output


# ---- 7: SIGHUP -------------------------------------------------------------------------


def _full_pipe() -> tuple[int, int]:
    """A pipe whose buffer is already full: the first write to it blocks until read."""
    read_end, write_end = os.pipe()
    size = fcntl.fcntl(write_end, getattr(fcntl, "F_SETPIPE_SZ", 1031), 4096)
    os.set_blocking(write_end, False)
    os.write(write_end, b"#" * size)
    os.set_blocking(write_end, True)
    return read_end, write_end


def _temporary_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, F_SETPIPE_SZ")
def test_sighup_mid_write_rolls_back_and_exits_129(tmp_path, sample_pair):
    out = tmp_path / "out"
    out.mkdir()
    (out / "obl.stl").write_bytes(b"mesh of an earlier run")
    before = _listing(out)
    # the report goes to a full stdout: the run blocks there with its outputs written
    # to temporary files, not yet renamed onto their targets
    read_end, write_end = _full_pipe()
    command = _command(
        "run", *sample_pair("oblique"), *FAST, "-o", out / "obl.stl",
        "--volume", out / "obl.nii.gz", "--json", "-", "--force",
    )  # fmt: skip
    proc = subprocess.Popen(
        command,
        stdout=write_end,
        stderr=subprocess.PIPE,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL),
    )
    os.close(write_end)
    try:
        deadline = time.monotonic() + HANG
        while len(_temporary_files(out)) < 2:  # the mesh's and the volume's
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no temporary files"
            time.sleep(0.01)
        proc.send_signal(signal.SIGHUP)
        with os.fdopen(read_end, "rb") as stdout:  # let it flush what it holds, and exit
            stdout.read()
        stderr = proc.stderr.read().decode(errors="replace")
        proc.wait(timeout=30)
    finally:
        _kill_group(proc)
    assert proc.returncode == 129, stderr
    assert "hung up (SIGHUP)" in stderr and "no output file was written or changed" in stderr
    assert "Traceback" not in stderr
    assert _listing(out) == before  # no temporary file left, the earlier mesh kept


def test_sighup_is_left_ignored_under_nohup():
    from fracrecon.runtime import sigterm_raises

    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with sigterm_raises():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, previous)


def test_exit_code_129_is_documented():
    root = Path(__file__).resolve().parent.parent
    for doc in ("README.md", "docs/usage.md"):
        text = " ".join((root / doc).read_text().split())
        assert "129 hung up (SIGHUP" in text, doc


# ---- 14: an output folder that is a symbolic link loop --------------------------------


@pytest.mark.parametrize("below", ["", "sub"])
def test_an_output_folder_in_a_link_loop_is_called_a_link_loop(cli, png_pair, tmp_path, below):
    loop = tmp_path / "loop"
    os.symlink("loop", loop)
    folder = loop / below if below else loop
    line = _one_error_line(cli("run", *png_pair, "-o", folder / "x.stl", *FAST))
    assert "symbolic link loop" in line and "'loop'" in line.replace(str(tmp_path) + "/", "")
    assert "does not exist" not in line


def test_a_batch_output_folder_in_a_link_loop_is_called_a_link_loop(cli, tmp_path, disc_nifti):
    source = disc_nifti(tmp_path / "a.nii.gz", 6)
    os.symlink("loop", tmp_path / "loop")
    line = _one_error_line(cli("batch", source, "-o", tmp_path / "loop", *FAST))
    assert "symbolic link loop" in line and "does not exist" not in line


# ---- 15: --json - into a full stdout --------------------------------------------------


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_json_to_a_full_stdout_names_stdout_and_writes_nothing(tmp_path, sample_pair):
    out = tmp_path / "out"
    out.mkdir()
    command = _command("run", *sample_pair("oblique"), *FAST, "-o", out / "x.stl", "--json", "-")
    with open("/dev/full", "w") as full:
        result = subprocess.run(
            command, stdout=full, stderr=subprocess.PIPE, text=True, timeout=HANG
        )
    assert result.returncode == 1, result.stderr
    lines = [line for line in result.stderr.splitlines() if "gaps done" not in line]
    line = _error_line("\n".join(lines))  # no mesh line, no gap line before it
    assert "cannot write the JSON report to stdout: No space left on device" in line, line
    assert "Exception ignored" not in result.stderr
    assert _listing(out) == {}  # the mesh is not written without its report


# ---- 16: RescaleSlope 0 ---------------------------------------------------------------


@pytest.mark.parametrize("slope", [0.0, float("nan")])
def test_rescale_slope_zero_is_a_header_error_naming_the_tag_and_file(
    cli, tmp_path, ct_slice, ct_series, slope
):
    y, x = np.mgrid[:N, :N]
    stored = (np.where((y - 7.5) ** 2 + (x - 7.5) ** 2 < 25, 700, 40) + 1024).astype(np.int16)
    uid = generate_uid()
    slices = [ct_slice(stored, series_uid=uid, ipp=[0.0, 0.0, 2.0 * k]) for k in range(3)]
    slices[1].RescaleSlope = slope
    folder = tmp_path / "ct"
    ct_series(folder, slices)
    args = ("run", folder, "--threshold", "200", "-o", tmp_path / "x.stl", *FAST)
    line = _one_error_line(cli(*args))
    assert "s1.dcm" in line and "RescaleSlope" in line and "(0028,1053)" in line, line
    assert "threshold" not in line
    assert not (tmp_path / "x.stl").exists()
