"""Every way a run can fail: exit code and message, and nothing lost (issue 5).

One test (or one parametrised case) per row of the table in issue 5, through click's
CliRunner. Inputs are tiny (24x24 slices, ``--nh 3``) so the file runs in seconds. The
signal rows (SIGINT, SIGTERM on a real process) are in tests/test_signals.py.
"""

from __future__ import annotations

import gzip
import json
import os
import re
import tracemalloc
from pathlib import Path

import imageio.v3 as iio
import nibabel as nib
import numpy as np
import pydicom
import pytest
import trimesh
from PIL import Image
from pydicom.uid import generate_uid

import fracrecon.io
import fracrecon.io.atomic
import fracrecon.job
import fracrecon.memory
import fracrecon.pipeline
import fracrecon.runtime
from fracrecon.errors import InputError
from fracrecon.memory import available_memory, estimate_memory
from fracrecon.solver import SolverParameters, solve_gap

N = 24  # slice side in pixels
FAST = ("--nh", "3", "--jobs", "1")  # small and in-process


def _one_error_line(result, code=1):
    """The run failed with ``code`` and said so in one ``error:`` line, no traceback."""
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    return lines[0]


def _listing(folder):
    """Names, sizes and contents of everything in ``folder`` (hidden files included)."""
    return {p.name: p.read_bytes() if p.is_file() else "<dir>" for p in sorted(folder.iterdir())}


def disk(radius, *, value=255, dtype=np.uint8, n=N):
    y, x = np.mgrid[:n, :n]
    return np.where((y - n / 2 + 0.5) ** 2 + (x - n / 2 + 0.5) ** 2 < radius**2, value, 0).astype(
        dtype
    )


@pytest.fixture
def out(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    return folder


# ------------------------------------------------------------------ DICOM builders


@pytest.fixture
def disk_slice(ct_slice):
    """``disk_slice(k, *, uid, ...)``: a CT slice (HU 700 disk in 40) at z = k * gap."""

    def make(k, *, uid, gap=2.5, shape=(N, N), spacing=(0.7, 0.7), iop=None, radius=7):
        hu = np.where(disk(radius, value=1, n=shape[0])[: shape[0], : shape[1]] > 0, 700, 40)
        return ct_slice(
            (hu + 1024).astype(np.int16),  # signed 16-bit, as CT_small
            series_uid=uid,
            ipp=[0.0, 0.0, k * gap],
            iop=iop or [1, 0, 0, 0, 1, 0],
            spacing=spacing,
            slope=1,
            intercept=-1024,
            instance_number=k + 1,
            slice_location=k * gap,
        )

    return make


@pytest.fixture
def disk_series(disk_slice, ct_series):
    """``disk_series(folder, ks=(0, 1, 2), **disk_slice options)``: files ``s{k}.dcm``."""

    def write(folder, ks=(0, 1, 2), **kwargs):
        uid = generate_uid()
        slices = [disk_slice(k, uid=uid, **kwargs) for k in ks]
        return ct_series(folder, slices, names=[f"s{k}.dcm" for k in ks])

    return write


# ====================================================== a path that does not exist


def test_missing_input_names_the_path(cli, tmp_path, out):
    result = cli("run", tmp_path / "nope.png", tmp_path / "nope2.png", "-o", out / "x.stl")
    line = _one_error_line(result)
    assert "nope.png" in line and "does not exist" in line


def test_folder_with_no_readable_slice_names_the_folder(cli, tmp_path, out):
    folder = tmp_path / "empty_series"
    folder.mkdir()
    (folder / "README.txt").write_text("no slices here")
    (folder / "junk.dcm").write_bytes(os.urandom(300))
    line = _one_error_line(cli("run", folder, "-o", out / "x.stl", *FAST))
    assert "empty_series" in line and "no readable DICOM slice" in line


def test_unreadable_path_is_one_line(cli, tmp_path, out):
    # a name longer than the file system allows: stat() fails with ENAMETOOLONG
    line = _one_error_line(cli("run", tmp_path / ("x" * 300 + ".png"), "-o", out / "x.stl"))
    assert "cannot open input" in line and "too long" in line


# ============================ a known suffix with random or truncated bytes


def _truncated(data: bytes, keep: float) -> bytes:
    return data[: int(len(data) * keep)]


def _valid_png() -> bytes:
    return iio.imwrite("<bytes>", disk(7), extension=".png")


def _valid_dicom(tmp_path) -> bytes:
    return (tmp_path / "seed" / "s0.dcm").read_bytes()


def _valid_nifti() -> bytes:
    return nib.Nifti1Image(np.stack([disk(6), disk(8)], axis=-1), np.eye(4)).to_bytes()


@pytest.mark.parametrize(
    ("name", "make", "expected"),
    [
        ("t.png", lambda tp: _truncated(_valid_png(), 0.3), "as a PNG file"),
        ("t2.png", lambda tp: _truncated(_valid_png(), 0.6), "as a PNG file"),
        ("r.png", lambda tp: os.urandom(500), "as a PNG file"),
        ("t.dcm", lambda tp: _truncated(_valid_dicom(tp), 0.5), "DICOM"),
        ("t2.dcm", lambda tp: _truncated(_valid_dicom(tp), 0.95), "DICOM"),
        ("r.dcm", lambda tp: os.urandom(500), "DICOM"),
        ("t.nii", lambda tp: _truncated(_valid_nifti(), 0.6), "NIfTI"),
        ("r.nii", lambda tp: os.urandom(500), "NIfTI"),
        ("t.nii.gz", lambda tp: _truncated(gzip.compress(_valid_nifti()), 0.5), "NIfTI"),
        ("h.nii.gz", lambda tp: _truncated(gzip.compress(_valid_nifti()), 0.05), "NIfTI"),
        ("r.nii.gz", lambda tp: os.urandom(500), "NIfTI"),
        ("plain.nii.gz", lambda tp: _valid_nifti(), "NIfTI"),  # .gz suffix, not gzip
    ],
)
def test_damaged_file_names_the_file_and_format(
    cli, disk_series, tmp_path, out, png_pair, name, make, expected
):
    seed = disk_series(tmp_path / "seed", ks=(0, 1))
    bad = tmp_path / name
    bad.write_bytes(make(tmp_path))
    inputs = {".png": [bad, png_pair[1]], ".dcm": [bad, seed[1]]}.get(bad.suffix, [bad])
    line = _one_error_line(cli("run", *inputs, "-o", out / "x.stl", *FAST))
    assert name in line and expected in line
    assert _listing(out) == {}


# ============================================================ an unknown suffix


def test_unknown_suffix_lists_the_supported_formats(cli, tmp_path, out):
    for name in ("a.xyz", "b.xyz"):
        (tmp_path / name).write_bytes(b"not an image at all")
    line = _one_error_line(cli("run", tmp_path / "a.xyz", tmp_path / "b.xyz", "-o", out / "x.stl"))
    assert "a.xyz" in line and "unsupported format" in line
    for fmt in (".png", ".tif", ".dcm", ".nii.gz", "DICOM series"):
        assert fmt in line


# ========================================= slices of different shapes or spacing


def test_png_slices_of_different_shapes_give_both_shapes(cli, tmp_path, out, png_pair):
    small = tmp_path / "small.png"
    iio.imwrite(small, disk(4, n=16))
    line = _one_error_line(cli("run", png_pair[0], small, "-o", out / "x.stl", *FAST))
    assert "small.png" in line and "(16, 16)" in line and "(24, 24)" in line


def test_dicom_slices_of_different_shapes_give_both_shapes(
    cli, disk_series, disk_slice, tmp_path, out
):
    folder = tmp_path / "series"
    disk_series(folder, ks=(0, 1))
    uid = pydicom.dcmread(folder / "s0.dcm").SeriesInstanceUID
    disk_slice(2, uid=uid, shape=(16, 16)).save_as(folder / "s2.dcm")
    line = _one_error_line(cli("run", folder, "-o", out / "x.stl", *FAST))
    assert "Rows x Columns" in line and "(24, 24)" in line and "(16, 16)" in line
    assert "s2.dcm" in line


def test_dicom_slices_of_different_pixel_spacing_give_both_spacings(
    cli, disk_series, disk_slice, tmp_path, out
):
    folder = tmp_path / "series"
    disk_series(folder, ks=(0, 1))
    uid = pydicom.dcmread(folder / "s0.dcm").SeriesInstanceUID
    disk_slice(2, uid=uid, spacing=(0.9, 0.9)).save_as(folder / "s2.dcm")
    line = _one_error_line(cli("run", folder, "-o", out / "x.stl", *FAST))
    assert "PixelSpacing" in line and "[0.7, 0.7]" in line and "[0.9, 0.9]" in line
    assert "s2.dcm" in line


# ============================================================ fewer than two slices


def test_one_slice_is_refused(cli, out, png_pair):
    line = _one_error_line(cli("run", png_pair[0], "-o", out / "x.stl", *FAST))
    assert "need at least two slices" in line and "a.png" in line


def test_one_dicom_file_is_refused(cli, disk_series, tmp_path, out):
    (path,) = disk_series(tmp_path / "series", ks=(0,))
    line = _one_error_line(cli("run", path, "-o", out / "x.stl", *FAST))
    assert "need at least two slices" in line and "s0.dcm" in line


# ====================== DICOM: same position, two series, two orientations


def test_two_dicom_slices_at_one_position_name_both_files(cli, disk_series, tmp_path, out):
    folder = tmp_path / "series"
    disk_series(folder, ks=(0, 1, 2))
    ds = pydicom.dcmread(folder / "s1.dcm")
    ds.SOPInstanceUID = generate_uid()
    ds.save_as(folder / "s1_copy.dcm")
    line = _one_error_line(cli("run", folder, "-o", out / "x.stl", *FAST))
    assert "s1.dcm" in line and "s1_copy.dcm" in line and "same position" in line


def test_two_series_in_one_folder_name_the_files(cli, disk_series, disk_slice, tmp_path, out):
    folder = tmp_path / "series"
    disk_series(folder, ks=(0, 1))
    disk_slice(2, uid=generate_uid()).save_as(folder / "other.dcm")
    line = _one_error_line(cli("run", folder, "-o", out / "x.stl", *FAST))
    assert "SeriesInstanceUID" in line and "other.dcm" in line and "s0.dcm" in line


def test_two_orientations_in_one_series_name_the_files(cli, disk_series, disk_slice, tmp_path, out):
    folder = tmp_path / "series"
    disk_series(folder, ks=(0, 1))
    uid = pydicom.dcmread(folder / "s0.dcm").SeriesInstanceUID
    disk_slice(2, uid=uid, iop=[1, 0, 0, 0, 0.8, 0.6]).save_as(folder / "tilted.dcm")
    line = _one_error_line(cli("run", folder, "-o", out / "x.stl", *FAST))
    assert "ImageOrientationPatient" in line and "tilted.dcm" in line


# ============================ an uneven DICOM gap (a missing file): warning, solved


def test_missing_dicom_file_warns_about_the_gap_and_solves_it_at_its_spacing(
    cli, disk_series, tmp_path, out
):
    folder = tmp_path / "series"
    disk_series(folder, ks=(0, 1, 2, 3, 5), radius=7)  # s4.dcm is missing
    result = cli(
        "run",
        folder,
        "--threshold",
        "200",
        "-o",
        out / "x.stl",
        "--json",
        out / "r.json",
        *FAST,
        "--smooth",
        "0",
    )
    assert result.exit_code == 0, result.output
    warning = [line for line in result.stderr.splitlines() if "uneven" in line]
    assert len(warning) == 1, result.stderr
    assert "s3.dcm" in warning[0] and "s5.dcm" in warning[0] and "5 mm" in warning[0]
    assert "1 slice missing?" in warning[0]
    report = json.loads((out / "r.json").read_text())
    assert report["slice_positions"] == [0.0, 2.5, 5.0, 7.5, 12.5]
    last = report["results"][0]["gaps"][-1]
    assert (last["bottom"], last["top"]) == ("s3.dcm", "s5.dcm")
    assert last["top_position"] - last["bottom_position"] == pytest.approx(5.0)
    mesh = trimesh.load(out / "x.stl", force="mesh")
    assert mesh.is_watertight
    assert mesh.bounds[1][2] - mesh.bounds[0][2] == pytest.approx(12.5, abs=0.05)


# ============================================================ NaN or inf pixels


def _nifti_with(tmp_path, value):
    data = np.stack([disk(6), disk(8), disk(7)], axis=-1).astype(np.float32)
    data[0, 0, 1] = value  # one bad pixel in slice 1 (a background corner)
    data[1:3, 1:3, 2] = value
    path = tmp_path / "bad.nii"
    nib.save(nib.Nifti1Image(data, np.eye(4)), path)
    return path


@pytest.mark.parametrize(("value", "word"), [(np.nan, "NaN"), (np.inf, "infinite")])
def test_nan_or_inf_pixels_are_an_error(cli, tmp_path, out, value, word):
    line = _one_error_line(cli("run", _nifti_with(tmp_path, value), "-o", out / "x.stl", *FAST))
    assert f"slice 1 has {word} pixels (and 1 more slices)" in line
    assert "--nan-as-background" in line
    assert _listing(out) == {}


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_nan_as_background_masks_them_with_a_warning(cli, tmp_path, out, value):
    path = _nifti_with(tmp_path, value)
    result = cli(
        "run", path, "--nan-as-background", "-o", out / "x.stl", "--json", out / "r.json", *FAST
    )
    assert result.exit_code == 0, result.output
    assert "warning: 5 NaN or infinite pixels in 2 slices" in result.stderr
    assert "treated as background" in result.stderr
    seg = json.loads((out / "r.json").read_text())["results"][0]["segmentation"]
    assert 0 <= seg["threshold_used"] < 255  # Otsu over the finite pixels only
    inside = sum(int((disk(r) > 0).sum()) for r in (6, 8, 7))  # the bad pixels are outside
    assert seg["foreground_fraction"] == pytest.approx(inside / (3 * N * N))
    assert trimesh.load(out / "x.stl", force="mesh").is_watertight


# ================================== a slice with no foreground: the shape ends


def test_an_empty_end_slice_closes_the_surface(cli, tmp_path, out, png_pair):
    empty = tmp_path / "empty.png"
    iio.imwrite(empty, np.zeros((N, N), np.uint8))
    result = cli(
        "run", *png_pair, empty, "-o", out / "x.stl", "--json", "-", "--threshold", "100", *FAST
    )
    assert result.exit_code == 0, result.output
    res = json.loads(result.stdout)["results"][0]
    assert res["segmentation"]["empty_slices"] == [2]
    assert res["mesh"]["watertight"]
    mesh = trimesh.load(out / "x.stl", force="mesh")
    assert mesh.is_watertight and mesh.volume > 0


# ======================== every slice empty, or every pixel foreground


@pytest.mark.parametrize(
    ("fill", "threshold", "expected"),
    [
        (0, "10", "no pixel is foreground in any slice with threshold 10"),
        (255, "10", "every pixel is foreground with threshold 10"),
        (0, "otsu", "the image is constant (every pixel is 0)"),
    ],
)
def test_nothing_to_reconstruct_names_the_threshold(cli, tmp_path, out, fill, threshold, expected):
    paths = [tmp_path / "p0.png", tmp_path / "p1.png"]
    for path in paths:
        iio.imwrite(path, np.full((N, N), fill, np.uint8))
    line = _one_error_line(cli("run", *paths, "--threshold", threshold, "-o", out / "x.stl"))
    assert "nothing to reconstruct" in line and expected in line
    assert "--threshold" in line


# ========================== RGB, RGBA, 16-bit, palette and 1-bit PNGs are read


def _write_png(path, mask, mode):
    if mode == "L16":
        iio.imwrite(path, np.where(mask, 40000, 1000).astype(np.uint16))
    elif mode == "RGB":
        rgb = np.zeros((*mask.shape, 3), np.uint8)
        rgb[mask] = (200, 30, 10)
        iio.imwrite(path, rgb)
    elif mode == "RGBA":
        rgba = np.zeros((*mask.shape, 4), np.uint8)
        rgba[mask] = (10, 220, 30, 255)
        rgba[..., 3] = np.where(mask, 255, 90)  # alpha is dropped, not mixed in
        iio.imwrite(path, rgba)
    elif mode == "P":
        Image.fromarray(np.where(mask, 200, 20).astype(np.uint8)).convert("P").save(path)
    elif mode == "1":
        Image.fromarray(mask).save(path)
    with Image.open(path) as image:
        return image.mode


@pytest.mark.parametrize(
    ("mode", "pil_mode"),
    [("RGB", "RGB"), ("RGBA", "RGBA"), ("L16", "I;16"), ("P", "P"), ("1", "1")],
)
def test_png_flavours_are_read_and_segmented_exactly(cli, tmp_path, out, mode, pil_mode):
    masks = [disk(6, value=1) > 0, disk(8, value=1) > 0]
    paths = [tmp_path / f"{mode}{k}.png" for k in range(2)]
    for path, mask in zip(paths, masks, strict=True):
        assert _write_png(path, mask, mode) == pil_mode
    result = cli("run", *paths, "-o", out / "x.stl", "--json", "-", *FAST)
    assert result.exit_code == 0, result.output
    seg = json.loads(result.stdout)["results"][0]["segmentation"]
    assert seg["foreground_fraction"] == pytest.approx(sum(m.sum() for m in masks) / (2 * N * N))


# =========================================================== 4D and 2D NIfTI


def test_4d_nifti_needs_volume_index(cli, tmp_path, out):
    data = np.stack([np.stack([disk(6), disk(8)], axis=-1)] * 3, axis=-1)  # (24, 24, 2, 3)
    path = tmp_path / "four.nii.gz"
    nib.save(nib.Nifti1Image(data, np.eye(4)), path)
    line = _one_error_line(cli("run", path, "-o", out / "x.stl", *FAST))
    assert "four.nii.gz" in line and "4D with 3 volumes" in line and "--volume-index" in line
    assert "0..2" in line
    line = _one_error_line(cli("run", path, "--volume-index", "3", "-o", out / "x.stl", *FAST))
    assert "--volume-index 3 is out of range" in line
    assert cli("run", path, "--volume-index", "2", "-o", out / "x.stl", *FAST).exit_code == 0


def test_2d_nifti_is_one_slice_and_refused_as_such(cli, tmp_path, out):
    path = tmp_path / "flat.nii"
    nib.save(nib.Nifti1Image(disk(6), np.eye(4)), path)
    line = _one_error_line(cli("run", path, "-o", out / "x.stl", *FAST))
    assert "need at least two slices" in line and "got 1 (flat.nii[0])" in line


# ===================================================== options out of range: exit 2


@pytest.mark.parametrize(
    ("option", "value", "expected"),
    [
        ("--s", "0", "in (0, 1]"),
        ("--s", "1.5", "in (0, 1]"),
        ("--alpha", "2", "in [0, 1]"),
        ("--alpha", "-0.1", "in [0, 1]"),
        ("--nh", "1", ">= 2"),
        ("--dt", "-1", "> 0"),
        ("--dt", "0", "> 0"),
        ("--tol", "-1", ">= 0"),
        ("--max-iter", "-1", ">= 0"),
        ("--eps", "0", "> 0"),
        ("--cell-size", "0", "> 0"),
        ("--nz", "5", ">= nh + 3"),
        ("--s", "nan", "in (0, 1]"),
        ("--max-memory", "lots", "size such as 2G"),
        ("--max-memory", "0", "positive size"),
        ("--threshold", "inf", "finite"),
        ("--jobs", "0", "x>=1"),
        ("--crop-margin", "-1", "x>=0"),
    ],
)
def test_out_of_range_option_exits_2_with_the_range(cli, out, png_pair, option, value, expected):
    result = cli("run", *png_pair, "--nh", "3", option, value, "-o", out / "x.stl")
    assert result.exit_code == 2, result.output
    assert option in result.stderr and expected in " ".join(result.stderr.split())
    assert "Traceback" not in result.output
    assert _listing(out) == {}


@pytest.mark.parametrize("values", [("0", "1", "1"), ("1", "nan", "1"), ("1", "1", "-2")])
def test_bad_spacing_exits_2_before_reading(cli, out, png_pair, monkeypatch, values):
    monkeypatch.setattr(fracrecon.io, "read_stack", _must_not_run("read_stack"))
    result = cli("run", *png_pair, "--spacing", *values, "-o", out / "x.stl")
    assert result.exit_code == 2, result.output
    assert "--spacing" in result.stderr and "three positive numbers" in result.stderr


def test_unknown_mesh_suffix_is_refused_before_any_work(cli, out, png_pair, monkeypatch):
    monkeypatch.setattr(fracrecon.io, "read_stack", _must_not_run("read_stack"))
    line = _one_error_line(cli("run", *png_pair, "-o", out / "x.off"))
    assert ".stl, .obj, .ply, .vtk, .vtp" in line


# ================================ an output folder that is missing or read-only


def _must_not_run(name):
    def fail(*args, **kwargs):
        raise AssertionError(f"{name} ran although the output cannot be written")

    return fail


@pytest.mark.parametrize("which", ["-o", "--volume", "--json"])
def test_missing_output_folder_stops_before_reading(
    cli, tmp_path, out, png_pair, monkeypatch, which
):
    monkeypatch.setattr(fracrecon.io, "read_stack", _must_not_run("read_stack"))
    monkeypatch.setattr(fracrecon.job, "reconstruct", _must_not_run("reconstruct"))
    missing = tmp_path / "no" / "such"
    targets = {"-o": out / "x.stl", "--volume": None, "--json": None}
    names = {"-o": "x.stl", "--volume": "v.nii.gz", "--json": "r.json"}
    targets[which] = missing / names[which]
    args = ["-o", targets["-o"]]
    for option in ("--volume", "--json"):
        if targets[option] is not None:
            args += [option, targets[option]]
    line = _one_error_line(cli("run", *png_pair, *args, *FAST))
    assert str(missing) in line and "does not exist" in line


def test_read_only_output_folder_stops_before_reading(cli, out, png_pair, monkeypatch):
    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    # root ignores file modes, so the refusal of the file system is simulated here;
    # test_read_only_folder_by_mode checks the real thing when not root
    monkeypatch.setattr(fracrecon.io.atomic.tempfile, "mkstemp", refuse)
    monkeypatch.setattr(fracrecon.io, "read_stack", _must_not_run("read_stack"))
    line = _one_error_line(cli("run", *png_pair, "-o", out / "x.stl", *FAST))
    assert "cannot write in the output folder" in line and "Permission denied" in line


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root may write anywhere")
def test_read_only_folder_by_mode(cli, out, png_pair, monkeypatch):
    monkeypatch.setattr(fracrecon.job, "reconstruct", _must_not_run("reconstruct"))
    os.chmod(out, 0o555)
    try:
        line = _one_error_line(cli("run", *png_pair, "-o", out / "x.stl", *FAST))
    finally:
        os.chmod(out, 0o755)
    assert "cannot write in the output folder" in line


def test_output_that_is_a_folder_is_refused(cli, out, png_pair, monkeypatch):
    (out / "x.stl").mkdir()
    monkeypatch.setattr(fracrecon.io, "read_stack", _must_not_run("read_stack"))
    line = _one_error_line(cli("run", *png_pair, "-o", out / "x.stl", "--force", *FAST))
    assert "is a folder" in line


# ================================ a solve that does not converge: written, reported


def test_non_converging_solve_writes_the_mesh_and_says_so(cli, out, png_pair):
    result = cli("run", *png_pair, "--max-iter", "3", "-o", out / "x.stl", "--json", out / "r.json")
    assert result.exit_code == 0, result.output
    assert "warning: gap 0 (a.png -> b.png) stopped at the iteration cap 3" in result.stderr
    assert "raise --max-iter" in result.stderr
    report = json.loads((out / "r.json").read_text())
    assert report["converged"] is False
    (gap,) = report["results"][0]["gaps"]
    assert gap["converged"] is False and gap["stopped_by"] == "max_iter" and gap["iterations"] == 3
    assert trimesh.load(out / "x.stl", force="mesh").is_watertight


# ============================== a failed or interrupted run: no partial output


@pytest.fixture
def previous_outputs(out):
    """An output folder holding the results of an earlier run (replaced with --force)."""
    (out / "x.stl").write_bytes(b"earlier mesh")
    (out / "v.nii.gz").write_bytes(b"earlier volume")
    (out / "r.json").write_text('{"earlier": true}')
    (out / "notes.txt").write_text("not ours")
    return out


OUTPUTS = ("-o", "x.stl", "--volume", "v.nii.gz", "--json", "r.json")


def _outputs_in(folder):
    return [str(folder / a) if a.endswith((".stl", ".gz", ".json")) else a for a in OUTPUTS]


@pytest.mark.parametrize(
    ("exception", "code", "expected"),
    [
        (KeyboardInterrupt(), 130, "interrupted (Ctrl-C)"),
        (fracrecon.runtime.Terminated(), 143, "terminated (SIGTERM)"),
        (OSError(28, "No space left on device"), 1, "No space left on device"),
    ],
)
def test_a_run_stopped_after_the_mesh_leaves_the_folder_as_it_was(
    cli, previous_outputs, png_pair, monkeypatch, exception, code, expected
):
    before = _listing(previous_outputs)

    def stop(*args, **kwargs):  # the mesh is written (to its temporary file) by now
        assert any(p.name.startswith(".x.stl.") for p in previous_outputs.iterdir())
        raise exception

    monkeypatch.setattr(fracrecon.job, "write_volume", stop)
    result = cli("run", *png_pair, *_outputs_in(previous_outputs), "--force", *FAST)
    assert result.exit_code == code, result.output
    assert expected in result.stderr and "Traceback" not in result.output
    assert _listing(previous_outputs) == before


def test_an_interrupted_solve_leaves_the_folder_as_it_was(
    cli, previous_outputs, png_pair, monkeypatch
):
    before = _listing(previous_outputs)
    real = fracrecon.job.reconstruct

    def interrupted(*args, progress=None, **kwargs):
        def ctrl_c(gap, count, iteration, update):
            if iteration >= 50:
                raise KeyboardInterrupt

        return real(*args, progress=ctrl_c, **kwargs)

    monkeypatch.setattr(fracrecon.job, "reconstruct", interrupted)
    result = cli(
        "run", *png_pair, *_outputs_in(previous_outputs), "--force", "--tol", "0",
        "--dtype", "float64", "--flow-time", "steady", *FAST,  # --tol 0: past step 50
    )  # fmt: skip
    assert result.exit_code == 130, result.output
    assert "interrupted (Ctrl-C)" in result.stderr
    assert "no output file was written or changed" in result.stderr
    assert _listing(previous_outputs) == before


def test_an_interrupted_label_each_run_leaves_no_mesh_of_the_labels_done(
    cli, tmp_path, out, monkeypatch
):
    labels = np.zeros((N, N, 2), np.uint8)
    labels[..., 0][disk(6) > 0] = 1
    labels[..., 1][disk(8) > 0] = 1
    labels[2:6, 2:6, :] = 2
    path = tmp_path / "labels.nii.gz"
    nib.save(nib.Nifti1Image(labels, np.eye(4)), path)
    real, calls = fracrecon.job.segment_to_mask_stack, []

    def second_is_interrupted(stack, segmentation):
        calls.append(segmentation.label)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(stack, segmentation)

    monkeypatch.setattr(fracrecon.job, "segment_to_mask_stack", second_is_interrupted)
    result = cli("run", path, "--label", "each", "-o", out / "organ.stl", *FAST)
    assert result.exit_code == 130, result.output
    assert calls == [1, 2]  # label 1 was meshed and written to its temporary file
    assert _listing(out) == {}


def test_existing_output_is_kept_without_force(cli, previous_outputs, png_pair, monkeypatch):
    before = _listing(previous_outputs)
    monkeypatch.setattr(fracrecon.io, "read_stack", _must_not_run("read_stack"))
    for option, name in (("-o", "x.stl"), ("--volume", "v.nii.gz"), ("--json", "r.json")):
        args = ["-o", previous_outputs / "new.stl", option, previous_outputs / name]
        if option == "-o":
            args = args[2:]
        line = _one_error_line(cli("run", *png_pair, *args, *FAST))
        assert name in line and "exists; pass --force" in line
    assert _listing(previous_outputs) == before


def test_force_replaces_every_output_only_when_the_run_succeeds(cli, previous_outputs, png_pair):
    result = cli("run", *png_pair, *_outputs_in(previous_outputs), "--force", "-q", *FAST)
    assert result.exit_code == 0, result.output
    assert trimesh.load(previous_outputs / "x.stl", force="mesh").is_watertight
    assert nib.load(previous_outputs / "v.nii.gz").shape == (N, N, 4)
    assert json.loads((previous_outputs / "r.json").read_text())["converged"] is True
    assert (previous_outputs / "notes.txt").read_text() == "not ours"
    assert sorted(p.name for p in previous_outputs.iterdir()) == [
        "notes.txt",
        "r.json",
        "v.nii.gz",
        "x.stl",
    ]


# ============================= unexpected exceptions: one line, --debug traceback


@pytest.mark.parametrize(
    ("exception", "expected"),
    [
        (RuntimeError("boom"), "internal error: RuntimeError: boom; this is a bug"),
        (MemoryError(), "out of memory; reduce the need with --dtype float32"),
        (
            PermissionError(13, "Permission denied", "/some/file"),
            "/some/file: Permission denied",
        ),
    ],
)
def test_unexpected_exception_is_one_line_and_debug_shows_the_traceback(
    cli, out, png_pair, monkeypatch, exception, expected
):
    def fail(*args, **kwargs):
        raise exception

    monkeypatch.setattr(fracrecon.job, "reconstruct", fail)
    line = _one_error_line(cli("run", *png_pair, "-o", out / "x.stl", *FAST))
    assert expected in line
    # the out-of-memory line names its cures instead of the traceback switch
    assert ("--debug" in line) is not isinstance(exception, MemoryError)
    result = cli("run", *png_pair, "-o", out / "x.stl", *FAST, debug=True)
    assert result.exit_code == 1
    assert "Traceback" in result.stderr and expected in result.stderr
    assert _listing(out) == {}


def test_debug_shows_the_traceback_of_an_input_error(cli, tmp_path, out):
    result = cli("run", tmp_path / "nope.png", "-o", out / "x.stl", debug=True)
    assert result.exit_code == 1
    assert "Traceback" in result.stderr and "InputError" in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("error: input")


def test_multi_line_library_message_is_printed_on_one_line(cli, tmp_path, out, monkeypatch):
    def fail(*args, **kwargs):
        raise InputError("first line\n  second line")

    monkeypatch.setattr(fracrecon.io, "read_stack", fail)
    line = _one_error_line(cli("run", tmp_path / "a.png", "-o", out / "x.stl"))
    assert line == "error: first line second line"


# ================================================================= memory estimate


def test_a_run_over_max_memory_stops_before_solving_with_the_figure(
    cli, out, png_pair, monkeypatch
):
    # the check runs inside reconstruct, once the crop window is known, before any solve
    monkeypatch.setattr(fracrecon.pipeline, "solve_one_gap", _must_not_run("solve_one_gap"))
    held = _one_error_line(
        cli("run", *png_pair, "--max-memory", "100K", "-o", out / "x.stl", *FAST)
    )  # the limit bounds the whole process, which holds more than 100K already
    assert "this process already holds" in held and "give --max-memory" in held, held
    monkeypatch.setattr(fracrecon.job, "resident_memory", lambda: 0)  # the solve alone
    line = _one_error_line(  # a float64 solve: float32 is one of the cures
        cli("run", *png_pair, "--max-memory", "100K", "--dtype", "float64", "-o", out / "x.stl",
            *FAST)
    )  # fmt: skip
    assert re.search(r"the run needs about \d+(\.\d+)? [KMG]iB for 2 slices", line), line
    assert "more than the --max-memory limit (100 KiB)" in line
    for cure in ("--dtype float32", "--nz", "--nh"):
        assert cure in line
    assert _listing(out) == {}


def test_a_run_over_the_available_memory_stops_with_the_figure(cli, out, png_pair, monkeypatch):
    monkeypatch.setattr(fracrecon.memory, "available_memory", lambda: 50_000)
    real = fracrecon.pipeline.solve_one_gap
    monkeypatch.setattr(fracrecon.pipeline, "solve_one_gap", _must_not_run("solve_one_gap"))
    line = _one_error_line(cli("run", *png_pair, "-o", out / "x.stl", "--dtype", "float32", *FAST))
    assert "more than the memory available now (48.8 KiB)" in line
    assert "--dtype float32" not in line  # already float32: not offered
    monkeypatch.setattr(fracrecon.pipeline, "solve_one_gap", real)
    result = cli("run", *png_pair, "--max-memory", "1.5G", "-o", out / "x.stl", "-q", *FAST)
    assert result.exit_code == 0, result.output  # an explicit limit replaces the guess


def _fake_root(tmp_path, meminfo_kib, cgroup=None, v1=False):
    (tmp_path / "proc").mkdir()
    (tmp_path / "proc/meminfo").write_text(
        f"MemTotal: 99999999 kB\nMemFree: 1234 kB\nMemAvailable:   {meminfo_kib} kB\n"
    )
    if cgroup is not None:
        limit, usage = cgroup
        folder = tmp_path / ("sys/fs/cgroup/memory" if v1 else "sys/fs/cgroup")
        folder.mkdir(parents=True)
        names = (
            ("memory.limit_in_bytes", "memory.usage_in_bytes")
            if v1
            else ("memory.max", "memory.current")
        )
        (folder / names[0]).write_text(f"{limit}\n")
        (folder / names[1]).write_text(f"{usage}\n")
    return tmp_path


@pytest.mark.parametrize(
    ("cgroup", "v1", "expected"),
    [
        (None, False, 2_000_000 * 1024),  # MemAvailable alone
        (("max", 10**6), False, 2_000_000 * 1024),  # v2 without a limit
        ((600_000_000, 100_000_000), False, 500_000_000),  # v2: limit less usage
        ((600_000_000, 700_000_000), False, 0),  # over the limit already
        ((300_000_000, 50_000_000), True, 250_000_000),  # v1
        ((2**62, 0), True, 2_000_000 * 1024),  # v1's "no limit" is a huge number
    ],
)
def test_available_memory_is_meminfo_capped_by_the_cgroup(tmp_path, cgroup, v1, expected):
    root = _fake_root(tmp_path, 2_000_000, cgroup, v1)
    assert available_memory(root) == expected


def test_available_memory_of_this_machine_is_its_meminfo_figure():
    meminfo = Path("/proc/meminfo")
    if not meminfo.exists():
        pytest.skip("no /proc/meminfo here")
    kib = next(int(x.split()[1]) for x in meminfo.read_text().splitlines() if "MemAvailable" in x)
    # MemAvailable moves a little between the two reads; a cgroup can only lower it
    assert 0 < available_memory() <= kib * 1024 * 1.05


def test_memory_estimate_matches_a_measured_solve():
    """Calibration check: the estimate of one gap solve against tracemalloc's peak."""
    params = SolverParameters(nh=6, nz=64, max_iter=5, tol=0)
    bottom = np.where(disk(20, value=1, n=96) > 0, 1.0, -1.0)
    top = np.where(disk(28, value=1, n=96) > 0, 1.0, -1.0)
    tracemalloc.start()
    try:
        solve_gap(bottom, top, params)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # the float32 volume and its float16 starts, 2 bytes a stack pixel for the masks, a
    # gap's two float64 slices
    volume_and_slices = (1 * 6 + 1) * 96 * 96 * (4 + 2) + 2 * 2 * 96 * 96 + 2 * 96 * 96 * 8
    solver = estimate_memory((2, 96, 96), params) - volume_and_slices
    assert 0.9 < solver / peak < 1.15, (solver, peak)
    f32 = estimate_memory((2, 96, 96), SolverParameters(nh=6, nz=64, dtype="float32"))
    assert f32 < estimate_memory((2, 96, 96), params)
    assert estimate_memory((2, 96, 96), params, jobs=4) == estimate_memory((2, 96, 96), params)
    assert estimate_memory((9, 96, 96), params, jobs=4) > estimate_memory((9, 96, 96), params)


def test_temporary_files_of_killed_runs_are_removed_by_the_next_write(tmp_path):
    import subprocess
    import sys

    from fracrecon.io.atomic import _owner, atomic_output

    host = _owner().rsplit("-", 1)[0]
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    dead_pid = int(dead.stdout)
    stale = tmp_path / f".out.stl.{host}-{dead_pid}.k2j4h1xz.tmp.stl"
    live = tmp_path / f".out.stl.{host}-1.a8d7f6s5.tmp.stl"  # pid 1 is always running
    elsewhere = tmp_path / f".out.stl.otherhost-{dead_pid}.q1w2e3r4.tmp.stl"
    other_target = tmp_path / f".other.stl.{host}-{dead_pid}.z9x8c7v6.tmp.stl"
    for p in (stale, live, elsewhere, other_target):
        p.write_bytes(b"partial")
    with atomic_output(tmp_path / "out.stl") as tmp:
        tmp.write_bytes(b"solid")
    assert (tmp_path / "out.stl").read_bytes() == b"solid"
    assert not stale.exists()
    assert live.exists() and elsewhere.exists() and other_target.exists()


@pytest.mark.parametrize("command", ["run", "preview", "evaluate", "compare", "batch"])
def test_debug_works_after_every_subcommand_too(cli, tmp_path, command):
    missing = tmp_path / "nope.png"
    args = {
        "run": [missing, "-o", tmp_path / "x.stl"],
        "preview": [missing, "-o", tmp_path / "x.png"],
        "evaluate": [missing, "--keep-every", "2"],
        "compare": [missing, missing],
        "batch": [missing, "-o", tmp_path / "out"],
    }[command]
    plain = cli(command, *args)
    assert plain.exit_code in (1, 2) and "Traceback" not in plain.output
    result = cli(command, *args, "--debug")
    assert result.exit_code == plain.exit_code, result.output
    assert "No such option" not in result.output
    if plain.exit_code == 1 and command != "batch":  # batch records a failed job instead
        assert "Traceback" in result.stderr
