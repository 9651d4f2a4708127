"""Hostile NRRD inputs: bombs, endless and oversized data files, odd headers and names.

Each is refused in one line naming the file and the field (or read, where the format
allows it), with no more memory than the header declares. What could exhaust memory or
hang on a broken reader runs in a child process under an address-space ceiling
(``RLIMIT_AS``) and a timeout; the bombs are built here, a few MB on disk at most.
"""

from __future__ import annotations

import base64
import gzip
import logging
import os
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from test_errors import _one_error_line  # the one-line error check of every CLI test
from test_io_nrrd import FAST, ball, nrrd_bytes, segment_keys

from fracrecon.errors import ResourceError
from fracrecon.io import read_stack

nrrd = pytest.importorskip("nrrd")

ROOT = Path(__file__).resolve().parent.parent
linux_only = pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_AS, /dev/zero, FIFOs")

#: 24 x 20 x 6 voxels of uchar: the 2,880 bytes the issue's bomb declares
SIZES = "24 20 6"
DECLARED = 24 * 20 * 6

#: ``bz2.compress(bytes(2**30), 9)``: 1 GiB of zeros in 785 bytes (made once; 11 s to make)
BZ2_GIB_OF_ZEROS = base64.b64decode(
    "QlpoOTFBWSZTWQ4J4t8BX45AAMAAAAggADCATUZCoCWpCoCXMUFZJlNZDgni3wFfjkAAwAAACCAAMIBNRkKgJakK"
    "gJcxQVkmU1kOCeLfAV+OQADAAAAIIAAwgE1GQqAlqQqAlzFBWSZTWQ4J4t8BX45AAMAAAAggADCATUZCoCWpCoCX"
    "MUFZJlNZDgni3wFfjkAAwAAACCAAMIBNRkKgJakKgJcxQVkmU1kOCeLfAV+OQADAAAAIIAAwgE1GQqAlqQqAlzFB"
    "WSZTWQ4J4t8BX45AAMAAAAggADCATUZCoCWpCoCXMUFZJlNZDgni3wFfjkAAwAAACCAAMIBNRkKgJakKgJcxQVkm"
    "U1kOCeLfAV+OQADAAAAIIAAwgE1GQqAlqQqAlzFBWSZTWQ4J4t8BX45AAMAAAAggADCATUZCoCWpCoCXMUFZJlNZ"
    "Dgni3wFfjkAAwAAACCAAMIBNRkKgJakKgJcxQVkmU1kOCeLfAV+OQADAAAAIIAAwgE1GQqAlqQqAlzFBWSZTWQ4J"
    "4t8BX45AAMAAAAggADCATUZCoCWpCoCXMUFZJlNZDgni3wFfjkAAwAAACCAAMIBNRkKgJakKgJcxQVkmU1kOCeLf"
    "AV+OQADAAAAIIAAwgE1GQqAlqQqAlzFBWSZTWQ4J4t8BX45AAMAAAAggADCATUZCoCWpCoCXMUFZJlNZDgni3wFf"
    "jkAAwAAACCAAMIBNRkKgJakKgJcxQVkmU1kOCeLfAV+OQADAAAAIIAAwgE1GQqAlqQqAlzFBWSZTWQ4J4t8BX45A"
    "AMAAAAggADCATUZCoCWpCoCXMUFZJlNZDgni3wFfjkAAwAAACCAAMIBNRkKgJakKgJcxQVkmU1kOCeLfAV+OQADA"
    "AAAIIAAwgE1GQqAlqQqAlzFBWSZTWQ4J4t8BX45AAMAAAAggADCATUZCoCWpCoCXMUFZJlNZDgni3wFfjkAAwAAA"
    "CCAAMIBNRkKgJakKgJcxQVkmU1lIfF/JAIpSyADAAAAEAAggADDMBSmmkSJDYUSJDxdyRThQkPaI5AI="
)


def _header(*, sizes=SIZES, encoding="gzip", extra=(), dimension=None) -> bytes:
    """An LPS uchar NRRD header (attached or detached: ``extra`` may name a data file)."""
    lines = [
        "NRRD0004",
        "type: unsigned char",
        f"dimension: {dimension or len(sizes.split())}",
        "space: left-posterior-superior",
        f"sizes: {sizes}",
        "space directions: (1,0,0) (0,1,0) (0,0,2)",
        "kinds: domain domain domain",
        f"encoding: {encoding}",
        *extra,
    ]
    return ("\n".join(lines) + "\n\n").encode()


def _gzip_zeros(fh, mib: int) -> None:
    """Write a valid gzip stream of ``mib`` MiB of zeros, one flushed 1 KiB block a MiB.

    After a full flush the compressor starts afresh, so every MiB compresses to the same
    bytes: the stream is written without compressing (or holding) the MiBs themselves.
    """
    block = bytes(2**20)
    deflate = zlib.compressobj(9, zlib.DEFLATED, 31)
    first = deflate.compress(block) + deflate.flush(zlib.Z_FULL_FLUSH)
    again = deflate.compress(block) + deflate.flush(zlib.Z_FULL_FLUSH)
    end = deflate.flush()[:-8]  # the final empty block; its trailer is for two MiB only
    fh.write(first)
    crc = zlib.crc32(block)
    for _ in range(mib - 1):
        fh.write(again)
        crc = zlib.crc32(block, crc)
    fh.write(end + crc.to_bytes(4, "little") + (mib * 2**20 % 2**32).to_bytes(4, "little"))


def _gz(payload: bytes) -> bytes:
    return gzip.compress(payload, mtime=0)


#: a child's read of one file: the shape of the stack it gives, its warnings on stderr
READ_ONE = (
    "import logging, sys; logging.basicConfig(level=logging.WARNING); "
    "from fracrecon.io import read_stack; print(read_stack([sys.argv[1]]).shape)"
)


def _child(args: list, *, ceiling: int = 2**30, timeout: float = 30) -> subprocess.CompletedProcess:
    """``python ARGS`` (``-m fracrecon.cli ...``: the command line) in a child capped at
    ``ceiling`` bytes of address space."""
    import resource

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (ceiling, ceiling))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        preexec_fn=cap,
        timeout=timeout,
    )


def _child_error(result: subprocess.CompletedProcess) -> str:
    """The child failed with exit code 1 and one ``error:`` line; that line."""
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 1, result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def _run(path: Path, tmp_path: Path, *extra) -> list:
    """``-m fracrecon.cli run PATH ... EXTRA``: a child's command line (``[2:]``: the CLI's)."""
    return ["-m", "fracrecon.cli", "run", path, "--jobs", "1", "--nh", "3",
            "-o", tmp_path / "x.stl", *extra]  # fmt: skip


# ================================================ 1. decompression bombs, --max-memory


@linux_only
def test_a_gzip_bomb_stops_once_more_than_the_declared_size_comes_out(tmp_path):
    bomb = tmp_path / "bomb.nrrd"
    with open(bomb, "wb") as fh:
        fh.write(_header())
        _gzip_zeros(fh, 1024)  # 1 GiB decoded, 1 MB on disk
    assert bomb.stat().st_size < 2 * 2**20
    # 1 GiB of address space: the interpreter fits, the decoded stream does not
    line = _child_error(_child(_run(bomb, tmp_path, "--max-memory", "100M")))
    assert "bomb.nrrd" in line and f"more than the {DECLARED} bytes" in line, line
    assert not (tmp_path / "x.stl").exists()


@linux_only
def test_a_bzip2_bomb_of_a_detached_header_stops_at_the_declared_size(tmp_path):
    (tmp_path / "bomb.raw.bz2").write_bytes(BZ2_GIB_OF_ZEROS)
    header = tmp_path / "bomb.nhdr"
    header.write_bytes(_header(encoding="bzip2", extra=["data file: bomb.raw.bz2"]))
    line = _child_error(_child(_run(header, tmp_path, "--max-memory", "100M")))
    assert "bomb.nhdr" in line and f"more than the {DECLARED} bytes" in line, line


def test_a_byte_skip_of_compressed_data_counts_against_max_memory(cli, tmp_path):
    """``byte skip`` of gzip data skips decoded bytes: they are decoded, so they count."""
    path = tmp_path / "skip.nrrd"
    path.write_bytes(_header(extra=["byte skip: 900000000"]) + _gz(bytes(DECLARED)))
    result = cli(*_run(path, tmp_path, "--max-memory", "100M")[2:])
    line = _one_error_line(result)
    assert "skip.nrrd" in line and "byte skip: 900000000" in line, line
    assert "more than the --max-memory limit (100 MiB)" in line, line


def test_a_byte_skip_of_minus_one_counts_the_whole_stream_against_the_limit(tmp_path):
    """``byte skip: -1`` of gzip data: the last bytes of the stream, which is decoded
    whole to find them; the stream counts against the memory limit as it is decoded."""
    data = ball()
    sizes = " ".join(str(n) for n in data.shape)
    path = tmp_path / "end.nrrd"
    payload = bytes(4 * 2**20) + data.tobytes(order="F")
    path.write_bytes(_header(sizes=sizes, extra=["byte skip: -1"]) + _gz(payload))
    with pytest.raises(ResourceError, match=r"end\.nrrd.*byte skip: -1.*--max-memory limit"):
        read_stack([path], memory_limit=2**20)
    stack = read_stack([path], memory_limit=8 * 2**20)
    np.testing.assert_array_equal(stack.images, data.transpose(2, 1, 0))


# ============================================ 2, 5. endless and non-regular data files


@linux_only
@pytest.mark.parametrize(("device", "encoding"), [("/dev/zero", "gzip"), ("/dev/urandom", "bzip2")])
def test_an_endless_device_as_data_file_is_refused_at_once(tmp_path, device, encoding):
    header = tmp_path / "dev.nhdr"
    header.write_bytes(_header(encoding=encoding, extra=[f"data file: {device}"]))
    line = _child_error(_child(_run(header, tmp_path), timeout=20))
    assert "dev.nhdr" in line and device in line and "not a regular file" in line, line


@linux_only
def test_a_fifo_as_data_file_is_refused_without_waiting_for_a_writer(tmp_path):
    os.mkfifo(tmp_path / "pipe.raw")
    header = tmp_path / "pipe.nhdr"
    header.write_bytes(_header(encoding="raw", extra=["data file: pipe.raw"]))
    line = _child_error(_child(_run(header, tmp_path), timeout=20))  # a hang fails here
    assert "pipe.nhdr" in line and "pipe.raw" in line and "not a regular file" in line, line


# ===================================================== 4. data past the declared size


@linux_only
def test_an_attached_file_with_a_huge_tail_reads_only_the_declared_bytes(tmp_path):
    path = tmp_path / "tail.nrrd"
    path.write_bytes(nrrd_bytes(ball(), encoding="raw"))
    with open(path, "r+b") as fh:
        fh.truncate(path.stat().st_size + 3 * 2**30)  # a sparse 3 GiB tail
    result = _child(["-c", READ_ONE, path])
    assert result.returncode == 0 and result.stdout.split() == ["(5,", "20,", "24)"], result
    assert "tail.nrrd" in result.stderr and "not read" in result.stderr, result.stderr


@linux_only
def test_a_30_gib_data_file_is_read_only_as_far_as_declared(tmp_path):
    data = ball()
    raw = tmp_path / "big.raw"
    raw.write_bytes(data.tobytes(order="F"))
    with open(raw, "r+b") as fh:
        fh.truncate(30 * 2**30)  # sparse
    header = tmp_path / "big.nhdr"
    sizes = " ".join(str(n) for n in data.shape)
    header.write_bytes(_header(sizes=sizes, encoding="raw", extra=["data file: big.raw"]))
    result = _child(["-c", READ_ONE, header])
    assert result.returncode == 0 and result.stdout.split() == ["(5,", "20,", "24)"], result
    assert "big.raw" in result.stderr and "not read" in result.stderr, result.stderr


def test_the_declared_bytes_are_what_is_read(tmp_path):
    """The tail is ignored, and a byte skip or a line skip is honoured, raw or gzip."""
    data = ball()
    raw = data.tobytes(order="F")
    sizes = " ".join(str(n) for n in data.shape)
    cases = {
        "tail.nhdr": (["data file: a.raw"], "raw", raw + b"\xff" * 1000),
        "skip.nhdr": (["data file: b.raw", "byte skip: 7"], "raw", b"x" * 7 + raw),
        "end.nhdr": (["data file: c.raw", "byte skip: -1"], "raw", b"x" * 50 + raw),
        "lines.nhdr": (["data file: d.raw", "line skip: 2"], "raw", b"P5\n24 20\n" + raw),
        "gz.nhdr": (["data file: e.gz", "byte skip: 3"], "gzip", _gz(b"abc" + raw)),
        "gzend.nhdr": (["data file: f.gz", "byte skip: -1"], "gzip", _gz(b"a" * 99 + raw)),
    }
    for name, (extra, encoding, payload) in cases.items():
        (tmp_path / extra[0].split()[-1]).write_bytes(payload)
        (tmp_path / name).write_bytes(_header(sizes=sizes, encoding=encoding, extra=extra))
        stack = read_stack([tmp_path / name])
        np.testing.assert_array_equal(stack.images, data.transpose(2, 1, 0), err_msg=name)


# ===================================================== 6. a label map's odd file name


def test_a_label_map_name_that_is_not_utf8_still_writes(cli, tmp_path):
    source = tmp_path / "in.nrrd"
    source.write_bytes(nrrd_bytes(ball()))
    target = tmp_path / os.fsdecode(b"seg\xff.seg.nrrd")
    result = cli("run", source, *FAST, "-o", tmp_path / "m.stl", "--label-map", target)
    assert result.exit_code == 0, result.output
    assert nrrd.read(str(target))[0].any()
    # pynrrd drops what is not ASCII from a header; the name is there, in UTF-8
    assert "Segment0_Name:=seg\N{REPLACEMENT CHARACTER}\n".encode() in target.read_bytes()


# ===================================================== 9. a data file elsewhere


def test_a_data_file_outside_the_header_folder_is_read_and_logged(tmp_path, caplog):
    data = ball()
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "b").mkdir()
    (tmp_path / "far.raw").write_bytes(data.tobytes(order="F"))
    header = tmp_path / "a" / "b" / "near.nhdr"
    sizes = " ".join(str(n) for n in data.shape)
    header.write_bytes(_header(sizes=sizes, encoding="raw", extra=["data file: ../../far.raw"]))
    with caplog.at_level(logging.INFO, logger="fracrecon"):
        stack = read_stack([header])
    assert stack.shape == (5, 20, 24)
    logged = [r.getMessage() for r in caplog.records if "outside" in r.getMessage()]
    assert logged and "near.nhdr" in logged[0] and "far.raw" in logged[0], caplog.text


# ===================================================== 10, 11. forms not read


def test_a_list_of_data_files_is_refused_by_name(cli, tmp_path):
    for k in range(3):
        (tmp_path / f"s{k}.raw").write_bytes(bytes(480))
    header = tmp_path / "list.nhdr"
    text = _header(encoding="raw", sizes="24 20 3").decode().rstrip("\n")
    header.write_text(text + "\ndata file: LIST\ns0.raw\ns1.raw\ns2.raw\n")
    line = _one_error_line(cli("run", header, *FAST, "-o", tmp_path / "x.stl"))
    assert "list.nhdr" in line and "LIST data files are not supported" in line, line


def test_numbered_data_files_are_refused_by_name_not_as_missing(cli, tmp_path):
    for k in range(6):
        (tmp_path / f"f{k:03d}.raw").write_bytes(bytes(480))
    header = tmp_path / "many.nhdr"
    header.write_bytes(_header(encoding="raw", extra=["data file: f%03d.raw 0 5 1"]))
    line = _one_error_line(cli("run", header, *FAST, "-o", tmp_path / "x.stl"))
    assert "many.nhdr" in line and "f%03d.raw" in line and "does not exist" not in line, line


# ===================================================== 12. header values in plain words


@pytest.mark.parametrize(
    ("make", "shown", "not_shown"),
    [
        (
            lambda: _header(encoding="raw", sizes="99999999999999999999999 20 6") + bytes(16),
            "99999999999999999999999",
            "-9223372036854775808",
        ),
        (
            lambda: _header(encoding="raw", extra=["byte skip: 99999999999"]) + bytes(DECLARED),
            "byte skip: 99999999999",
            "negative dimensions",
        ),
        (
            lambda: nrrd_bytes(np.zeros((3, 4, 5, 6), np.uint8), encoding="raw", list_axis=True),
            "(3, 4, 5, 6)",
            "np.int64",
        ),
    ],
    ids=["sizes", "byte-skip", "4d"],
)
def test_header_values_are_shown_as_the_field_and_plain_numbers(
    cli, tmp_path, make, shown, not_shown
):
    path = tmp_path / "odd.nrrd"
    path.write_bytes(make())
    line = _one_error_line(cli("run", path, *FAST, "-o", tmp_path / "x.stl"))
    assert "odd.nrrd" in line and shown in line and not_shown not in line, line


# ===================================================== 13. thousands of segments


def test_thousands_of_overlapping_segments_are_counted_not_listed(cli, tmp_path):
    layers = 3000
    data = np.zeros((layers, 2, 2, 2), np.uint8)
    data[:, 0, 0, 0] = 1  # every layer holds the same voxel: they overlap
    keys = segment_keys(*((f"Segment {n}", 1, n) for n in range(layers)))
    path = tmp_path / "many.seg.nrrd"
    path.write_bytes(nrrd_bytes(data, keys=keys, list_axis=True))
    line = _one_error_line(cli("run", path, *FAST, "-o", tmp_path / "x.stl"))
    assert "many.seg.nrrd" in line and "3000 segments" in line and "Segment 0" in line, line
    assert "Segment 2999" not in line and len(line) < 600, line[:600]
