"""Hostile option values and inputs: each a clear one-line error, never a traceback.

Huge integers and non-finite numbers are usage errors (exit code 2) naming the option
and its range; impossible geometry (spacing, affine) and decompression bombs are refused
before any work with a message naming the option or the file.
"""

from __future__ import annotations

import gzip
import os
import struct
import subprocess
import sys
import tracemalloc
import zlib
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
from pydicom.uid import generate_uid

from fracrecon.errors import InputError, ResourceError
from fracrecon.io import read_series, read_stack
from fracrecon.segment import segment
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack

ROOT = Path(__file__).resolve().parent.parent

HUGE = "9" * 23


def _usage_error(result, option: str, *words: str) -> None:
    assert result.exit_code == 2, result.output
    assert option in result.output, result.output
    for word in words:
        assert word in result.output, result.output
    assert "Traceback" not in result.output and "internal error" not in result.output


# ---- huge integers (item 7) ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("option", "value", "bound"),
    [
        ("--nh", HUGE, "10000"),
        ("--nz", HUGE, "100000"),
        ("--jobs", HUGE, "1024"),
        ("--max-iter", HUGE, "1000000000"),
        ("--smooth", HUGE, "1000"),
        ("--max-memory", HUGE, "1024T"),
        ("--max-memory", "9" * 400 + "G", "1024T"),
    ],
)
def test_a_huge_integer_is_a_usage_error_naming_the_option_and_its_range(
    cli, png_pair, tmp_path, option, value, bound
):
    result = cli("run", *png_pair, "-o", tmp_path / "x.stl", option, value)
    _usage_error(result, option, bound)
    assert not (tmp_path / "x.stl").exists()


def test_a_huge_nh_of_evaluate_is_a_usage_error(cli, tmp_path):
    result = cli("evaluate", tmp_path / "m.nii.gz", "--keep-every", "2", "--nh", HUGE)
    _usage_error(result, "--nh", "10000")


# ---- nan and out-of-range numbers (item 12) -------------------------------------------------


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_crop_margin_must_be_a_finite_number_at_least_0(cli, png_pair, tmp_path, value):
    result = cli("run", *png_pair, "-o", tmp_path / "x.stl", "--crop-margin", value)
    _usage_error(result, "--crop-margin")


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf"])
def test_compare_sample_spacing_must_be_finite_and_positive(cli, tmp_path, value):
    result = cli("compare", tmp_path / "a.stl", tmp_path / "b.stl", "--sample-spacing", value)
    _usage_error(result, "--sample-spacing")


@pytest.mark.parametrize(("option", "value"), [("--elev", "nan"), ("--azim", "inf")])
def test_preview_angles_must_be_finite(cli, tmp_path, option, value):
    result = cli("preview", tmp_path / "a.stl", "-o", tmp_path / "v.png", option, value)
    _usage_error(result, option)
    assert not (tmp_path / "v.png").exists()


# ---- geometry (item 8) -----------------------------------------------------------------


def _one_line_error(result, *words: str) -> None:
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    assert "Warning" not in result.output and "Traceback" not in result.output


@pytest.mark.parametrize(
    "spacing", [("1e12", "1", "1"), ("1e-9", "1", "1"), ("1", "1", "inf"), ("1", "2e4", "1")]
)
def test_an_implausible_spacing_option_is_a_usage_error(cli, png_pair, tmp_path, spacing):
    result = cli("run", *png_pair, "-o", tmp_path / "x.stl", "--nh", "3", "--spacing", *spacing)
    _usage_error(result, "--spacing", "0.0001", "10000")
    assert not (tmp_path / "x.stl").exists()


def _disc_volume(affine: np.ndarray, path) -> None:
    y, x = np.mgrid[:16, :16]
    disc = ((y - 8) ** 2 + (x - 8) ** 2 < 25).astype(np.uint8)
    nib.Nifti1Image(np.stack([disc.T] * 3, axis=-1), affine).to_filename(path)


@pytest.mark.parametrize(
    ("affine", "words"),
    [
        (np.diag([1e30, 1e30, 1e30, 1.0]), "outside 0.0001..10000 mm"),
        (np.diag([1e-9, 1.0, 1.0, 1.0]), "outside 0.0001..10000 mm"),
        (np.diag([1.0, 1.0, 1e5, 1.0]), "slice gap of 100000 mm"),
        # two voxel axes along the same world direction: a singular affine
        (np.array([[1.0, 1.0, 0, 0], [0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]), "degenerate"),
        (np.array([[1.0, 0, 0, 1e30], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]), "origin"),
    ],
)
def test_a_nifti_with_an_implausible_affine_is_refused_naming_the_file(
    cli, tmp_path, affine, words
):
    path = tmp_path / "bad.nii.gz"
    _disc_volume(affine, path)
    result = cli("run", path, "--nh", "3", "-o", tmp_path / "x.stl")
    _one_line_error(result, "bad.nii.gz", words)
    assert not (tmp_path / "x.stl").exists()


def test_a_dicom_series_with_an_implausible_pixel_spacing_is_refused(
    cli, tmp_path, ct_slice, ct_series
):
    y, x = np.mgrid[:16, :16]
    stored = np.where((y - 8) ** 2 + (x - 8) ** 2 < 25, 2000, 0).astype(np.int16)
    uid = generate_uid()
    slices = [
        ct_slice(stored, series_uid=uid, ipp=(0, 0, z), spacing=(1e12, 1e12), instance_number=k)
        for k, z in enumerate((0.0, 2.0, 4.0))
    ]
    ct_series(tmp_path / "ct", slices)
    result = cli("run", tmp_path / "ct", "--nh", "3", "-o", tmp_path / "x.stl")
    _one_line_error(result, "ct", "pixel spacing", "outside 0.0001..10000 mm")


@pytest.mark.parametrize(
    "geometry",
    [
        {"spacing": (1e-9, 1.0)},
        {"spacing": (1.0, 1e12)},
        {"positions": [0.0, 1e9]},
        {"positions": [0.0, np.inf]},
        {"origin": [0.0, np.nan, 0.0]},
        {"axes": np.full((3, 3), np.nan)},
    ],
)
def test_a_slice_stack_refuses_implausible_geometry(geometry):
    fields = {"images": np.zeros((2, 4, 4)), "positions": [0.0, 1.0], **geometry}
    with pytest.raises(InputError, match="implausible slice geometry"):
        SliceStack(**fields)


# ---- the memory guard (item 3) ------------------------------------------------------------

#: every bomb decodes to this many bytes (uint8 pixels): 1 GiB
SIDE = 1024 * 32


def _nifti_bomb(path: Path) -> Path:
    """A 1 MB .nii.gz of zeros whose header declares 1024^3 uint8 voxels (1 GiB).

    The gzip file is one member of the header and 16 MiB of zeros, then that member of
    zeros again (gzip readers read concatenated members): built in a blink."""
    header = nib.Nifti1Header()
    header.set_data_shape((1024, 1024, 1024))
    header.set_data_dtype(np.uint8)
    header["vox_offset"] = 352
    zeros = bytes(16 * 2**20)
    with open(path, "wb") as fh:
        fh.write(gzip.compress(header.binaryblock + bytes(4), mtime=0))
        member = gzip.compress(zeros, compresslevel=9, mtime=0)
        fh.write(member * (2**30 // len(zeros)))
    return path


def _png_bomb(path: Path) -> Path:
    """A valid 1 MB PNG of SIDE x SIDE black 8-bit pixels (1 GiB decoded).

    Its zlib stream repeats one compressed block of rows (a full flush resets the
    compressor, so the same rows compress to the same bytes) and ends with an empty final
    block and the Adler-32 of all those zeros, which is ``(n mod 65521) << 16 | 1``."""
    rows = 256
    chunk = bytes((SIDE + 1) * rows)  # a filter byte 0 and the pixels of each row
    compressor = zlib.compressobj(9)
    first = compressor.compress(chunk) + compressor.flush(zlib.Z_FULL_FLUSH)
    again = compressor.compress(chunk) + compressor.flush(zlib.Z_FULL_FLUSH)
    n = (SIDE + 1) * SIDE
    tail = b"\x03\x00" + struct.pack(">I", ((n % 65521) << 16) | 1)
    stream = first + again * (SIDE // rows - 1) + tail

    def block(kind: bytes, data: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + data))
        return struct.pack(">I", len(data)) + kind + data + crc

    ihdr = struct.pack(">IIBBBBB", SIDE, SIDE, 8, 0, 0, 0, 0)  # 8-bit gray
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + block(b"IHDR", ihdr) + block(b"IDAT", stream) + block(b"IEND", b"")
    )
    return path


def _tiff_bomb(path: Path) -> Path:
    """A 1 MB deflate TIFF of SIDE x SIDE zeros: one compressed tile, written again and
    again (tifffile writes an iterator of bytes as encoded tiles)."""
    import tifffile

    tile = zlib.compress(bytes(1024 * 1024), 9)
    tiles = (tile for _ in range((SIDE // 1024) ** 2))
    tifffile.imwrite(
        path, data=tiles, shape=(SIDE, SIDE), dtype="uint8", tile=(1024, 1024), compression="zlib"
    )
    return path


BOMBS = {"bomb.nii.gz": _nifti_bomb, "bomb.png": _png_bomb, "bomb.tif": _tiff_bomb}


def _run_under_a_ceiling(args: list, ceiling: int) -> subprocess.CompletedProcess:
    """``fracrecon ARGS`` in a child whose address space is capped at ``ceiling`` bytes."""
    import resource

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (ceiling, ceiling))

    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "fracrecon.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        preexec_fn=cap,
        timeout=60,
    )


@pytest.mark.skipif(sys.platform != "linux", reason="RLIMIT_AS and /proc/self/statm")
@pytest.mark.parametrize("limit", [None, "100M"], ids=["no-limit", "max-memory"])
@pytest.mark.parametrize("name", sorted(BOMBS))
def test_a_decompression_bomb_stops_with_a_one_line_message_under_a_memory_ceiling(
    tmp_path, name, limit
):
    bomb = BOMBS[name](tmp_path / name)
    assert bomb.stat().st_size < 2 * 2**20
    args = ["run", bomb, "--nh", "3", "--jobs", "1", "-o", tmp_path / "x.stl"]
    args += [] if limit is None else ["--max-memory", limit]
    # 1 GiB of address space: the interpreter and its libraries fit, the pixels do not
    result = _run_under_a_ceiling(args, 2**30)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, result.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    source = "the memory available now" if limit is None else "the --max-memory limit (100 MiB)"
    assert name in lines[0] and "decodes to" in lines[0] and source in lines[0], lines[0]
    assert not (tmp_path / "x.stl").exists()


def test_the_size_check_runs_before_decoding_in_the_library(tmp_path):
    png = _png_bomb(tmp_path / "big.png")
    with pytest.raises(ResourceError, match=r"big\.png.* decodes to 1 GiB \(32768x32768"):
        read_stack([png], memory_limit=100 * 2**20)
    # several slices count together: two files of 40 KiB each exceed a 64 KiB limit
    y, x = np.mgrid[:200, :200]
    import imageio.v3 as iio

    slices = []
    for k in range(2):
        slices.append(tmp_path / f"s{k}.png")
        iio.imwrite(slices[-1], np.where(x + y > 150 + k, 255, 0).astype(np.uint8))
    assert read_stack(slices, memory_limit=2**20).shape == (2, 200, 200)
    with pytest.raises(ResourceError, match="2 slices of 200x200"):
        read_stack(slices, memory_limit=64 * 2**10)


def test_a_dicom_series_is_sized_from_rows_and_columns_before_decoding(
    tmp_path, ct_slice, ct_series
):
    uid = generate_uid()
    slices = []
    for k in range(2):
        ds = ct_slice(np.zeros((16, 16), np.int16), series_uid=uid, ipp=(0, 0, 2.0 * k))
        ds.Rows = ds.Columns = 30000  # the header lies: decoding would need 7 GB
        slices.append(ds)
    ct_series(tmp_path / "ct", slices)
    with pytest.raises(ResourceError, match="2 slices of 30000x30000 pixels"):
        read_series(tmp_path / "ct", memory_limit=2**30)


def test_otsu_on_a_huge_integer_range_uses_a_bounded_histogram():
    images = np.zeros((2, 64, 64), dtype=np.int64)
    images[:, 20:40, 20:40] = 10**12  # skimage's bin per integer value: 8 TB
    images[0, 0, 0] = -(10**12)
    tracemalloc.start()
    try:
        result = segment(images)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20, peak
    assert int(result.mask.sum()) == 2 * 20 * 20


@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.uint16, np.float32, np.float64])
def test_otsu_levels_are_skimage_levels_where_its_histogram_is_small(dtype):
    from skimage.filters import threshold_otsu

    rng = np.random.default_rng(3)
    info = np.iinfo(dtype) if np.issubdtype(dtype, np.integer) else None
    low, high = (0, 200) if info is None else (max(info.min, -1024), min(info.max, 3000))
    images = rng.integers(low, high, (3, 32, 32)).astype(dtype)
    if info is None:
        images = images * np.asarray(0.37, dtype=dtype)
    assert segment(images).threshold_used == float(threshold_otsu(images.ravel()))


def test_the_memory_advice_names_only_what_lowers_the_stage_that_is_too_big():
    from fracrecon.memory import check_memory, estimate_memory
    from fracrecon.solver import SolverParameters

    # 20 CT slices of 512x512, nh 4: marching cubes and the export need the most
    params = SolverParameters(nh=4, nz=8)
    need = estimate_memory((20, 512, 512), params, window=(300, 300))
    with pytest.raises(ResourceError) as caught:
        check_memory((20, 512, 512), params, limit=need - 1, window=(300, 300))
    message = str(caught.value)
    assert "meshing" in message and "--nh" in message, message
    for cure in ("--dtype", "--nz", "--jobs", "solve"):
        assert cure not in message, message
    # two slices in a deep z box: the solve needs the most
    params = SolverParameters(nh=4, nz=256)
    with pytest.raises(ResourceError) as caught:
        check_memory((2, 256, 256), params, limit=2**20, jobs=1)
    message = str(caught.value)
    assert "--dtype float32" in message and "--nz" in message, message


def test_an_explicit_memory_limit_counts_what_the_process_holds_already():
    from fracrecon.memory import check_memory, estimate_memory, resident_memory
    from fracrecon.solver import SolverParameters

    params = SolverParameters(nh=4)
    need = estimate_memory((3, 64, 64), params)
    assert check_memory((3, 64, 64), params, limit=need) == need
    with pytest.raises(ResourceError, match="leaves beside the .* this process holds"):
        check_memory((3, 64, 64), params, limit=need, held=2**20)
    if sys.platform == "linux":
        assert 10 * 2**20 < resident_memory() < 2**40


def test_max_memory_bounds_the_whole_process_not_only_the_solve(cli, png_pair, tmp_path):
    from fracrecon.memory import estimate_memory, resident_memory

    held = resident_memory()
    if held is None:
        pytest.skip("no resident-memory figure on this platform")
    # a limit above the solve's own estimate but below it plus what the process holds
    need = estimate_memory((2, 24, 24), SolverParameters(nh=3))
    limit = need + held // 2
    result = cli("run", *png_pair, "--nh", "3", "--jobs", "1", "--no-crop",
                 "--max-memory", str(limit), "-o", tmp_path / "x.stl")  # fmt: skip
    assert result.exit_code == 1, result.output
    assert "holds" in result.output and "--max-memory" in result.output  # what it holds counts
    assert not (tmp_path / "x.stl").exists()


def test_batch_reads_within_its_max_memory(cli, tmp_path):
    bomb = _nifti_bomb(tmp_path / "bomb.nii.gz")
    out = tmp_path / "out"
    result = cli("batch", str(bomb), "-o", out, "--max-memory", "100M", "--nh", "3",
                 "--jobs", "1")  # fmt: skip
    assert result.exit_code == 1, result.output
    # the job fails on the header's size, against the limit given, before decoding
    assert "decodes to" in result.stderr and "--max-memory limit (100 MiB)" in result.stderr


def test_a_huge_keep_every_is_a_usage_error(cli, png_pair):
    result = cli("evaluate", *png_pair, "--keep-every", "1" + "0" * 25)
    assert result.exit_code == 2, result.output
    assert "--keep-every" in result.output and "100000" in result.output
    assert "Traceback" not in result.output
