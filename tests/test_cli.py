"""End to end through click's CliRunner: PNG pairs, a DICOM series, NIfTI masks."""

import json
import math
from pathlib import Path

import nibabel as nib
import numpy as np
import pydicom
import pytest
import trimesh
from click.testing import CliRunner
from pydicom.data import get_testdata_file
from pydicom.uid import generate_uid

from fracrecon import __version__
from fracrecon.cli import main

SAMPLES = Path(__file__).resolve().parent.parent / "sample_slices"


def _run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    return result


def _pair(name):
    return SAMPLES / f"{name}_bottom.png", SAMPLES / f"{name}_top.png"


def test_version():
    result = _run("--version")
    assert result.exit_code == 0 and __version__ in result.output


def test_help_shows_an_example():
    result = _run("run", "--help")
    assert result.exit_code == 0
    assert "fracrecon run" in result.output and "--threshold" in result.output


def test_png_pair_to_watertight_stl_with_json_on_stdout(tmp_path):
    out = tmp_path / "cyl.stl"
    result = _run(
        "run",
        *_pair("cylinder"),
        "--nh",
        "4",
        "-o",
        out,
        "--json",
        "-",
        "--volume",
        tmp_path / "phi.nii.gz",
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    (res,) = report["results"]
    assert res["gaps"][0]["iterations"] > 1 and res["gaps"][0]["converged"]
    assert res["mesh"]["watertight"] and res["mesh"]["bodies"] == 1
    mesh = trimesh.load(out, force="mesh")
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(res["mesh"]["volume"], rel=1e-6)
    # image files: unit pixels, slices nh apart (cubic cells); 524 inside pixels of 64x64
    assert mesh.bounds[1][2] - mesh.bounds[0][2] == pytest.approx(4.0, abs=1e-2)
    assert 0.75 * 524 * 4 < mesh.volume < 1.02 * 524 * 4
    phi = nib.load(tmp_path / "phi.nii.gz")
    assert phi.shape == (64, 64, 5) and phi.get_fdata().dtype == np.float64
    assert np.asarray(phi.dataobj).dtype == np.float32


@pytest.mark.parametrize(("nh", "bodies"), [(10, 1), (14, 2)])
def test_figure2_oblique_cylinder_neck_holds_at_nh10_and_breaks_at_nh14(tmp_path, nh, bodies):
    out = tmp_path / "obl.stl"
    result = _run(
        "run",
        *_pair("oblique"),
        "--s",
        "1",
        "--nz",
        "64",
        "--nh",
        nh,
        "-o",
        out,
        "--json",
        tmp_path / "r.json",
    )
    assert result.exit_code == 0, result.output
    res = json.loads((tmp_path / "r.json").read_text())["results"][0]
    assert res["mesh"]["watertight"] and res["mesh"]["bodies"] == bodies
    assert trimesh.load(out, force="mesh").body_count == bodies


@pytest.mark.parametrize(("s", "bodies"), [("1", 1), ("0.5", 2)])
def test_figure5_two_cylinders_merge_only_at_s1(tmp_path, s, bodies):
    result = _run(
        "run",
        *_pair("two_cylinders"),
        "--s",
        s,
        "--nz",
        "64",
        "-o",
        tmp_path / "two.stl",
        "--json",
        "-",
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["results"][0]["mesh"]["bodies"] == bodies


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--s", "0"),
        ("--s", "1.5"),
        ("--alpha", "2"),
        ("--nh", "1"),
        ("--dt", "-1"),
        ("--max-iter", "0"),
        ("--threshold", "abc"),
        ("--label", "x"),
    ],
)
def test_out_of_range_options_exit_2_naming_the_option(tmp_path, option, value):
    result = _run("run", *_pair("cylinder"), option, value, "-o", tmp_path / "x.stl")
    assert result.exit_code == 2
    assert option in result.output
    assert not (tmp_path / "x.stl").exists()


def test_missing_input_is_one_line_exit_1(tmp_path):
    result = _run("run", tmp_path / "nope.png", tmp_path / "nope2.png", "-o", tmp_path / "x.stl")
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.png" in lines[0] and lines[0].startswith("error:")
    assert "Traceback" not in result.output


def test_existing_output_needs_force(tmp_path):
    out = tmp_path / "x.stl"
    out.write_text("keep me")
    result = _run("run", *_pair("cylinder"), "--nh", "3", "-o", out)
    assert result.exit_code == 1 and "--force" in result.stderr
    assert out.read_text() == "keep me"
    assert _run("run", *_pair("cylinder"), "--nh", "3", "-o", out, "--force", "-q").exit_code == 0
    assert trimesh.load(out, force="mesh").is_watertight


def test_unknown_mesh_suffix_is_refused_before_work(tmp_path):
    result = _run("run", *_pair("cylinder"), "-o", tmp_path / "x.vtk")
    assert result.exit_code == 1 and ".stl" in result.stderr


# ---------------------------------------------------------------- real-geometry inputs


def _ellipsoid_mask(shape, centre, radii):
    idx = np.indices(shape, dtype=float)
    r2 = sum(((idx[a] - centre[a]) / radii[a]) ** 2 for a in range(3))
    return r2 <= 1.0


def _world_bbox(points):
    return points.min(axis=0), points.max(axis=0)


def _write_dicom_series(folder, mask, *, spacing, slice_gap, iop, origin):
    """Write mask (Z, Y, X) as CT slices in HU (bone 700, tissue 40) at IPP = origin + k gap n."""
    template = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
    row, col = np.asarray(iop[:3]), np.asarray(iop[3:])
    normal = np.cross(row, col)
    series_uid = generate_uid()
    rng = np.random.default_rng(0)
    order = rng.permutation(mask.shape[0])
    centres = []
    for file_no, k in enumerate(order):
        ds = template.copy()
        hu = np.where(mask[k], 700.0, 40.0)
        slope, intercept = 1.0, -1024.0
        raw = np.round((hu - intercept) / slope).astype(np.uint16)
        ds.Rows, ds.Columns = raw.shape
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.PixelData = raw.tobytes()
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
        ds.PixelSpacing = [spacing[0], spacing[1]]
        ds.ImageOrientationPatient = list(iop)
        ipp = np.asarray(origin) + k * slice_gap * normal
        ds.ImagePositionPatient = ipp.tolist()
        ds.SliceLocation = float(np.dot(ipp, normal))
        ds.InstanceNumber = int(file_no + 1)  # misleading: file order is shuffled
        ds.SeriesInstanceUID = series_uid
        ds.SOPInstanceUID = generate_uid()
        ds.save_as(folder / f"img{file_no:03d}.dcm")
    zz, yy, xx = np.nonzero(mask)
    for z, y, x in zip(zz, yy, xx, strict=True):
        centres.append(
            origin + x * spacing[1] * row + y * spacing[0] * col + z * slice_gap * normal
        )
    return np.asarray(centres)


def test_dicom_series_mesh_matches_foreground_world_bbox(tmp_path):
    folder = tmp_path / "series"
    folder.mkdir()
    (folder / "notes.txt").write_text("not a slice")
    mask = _ellipsoid_mask((7, 40, 48), (3.0, 19.5, 23.5), (3.6, 12.0, 16.0))
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    iop = [1.0, 0.0, 0.0, 0.0, c, s]  # tilted gantry
    spacing, gap = (0.8, 0.7), 3.0
    centres = _write_dicom_series(
        folder, mask, spacing=spacing, slice_gap=gap, iop=iop, origin=np.array([-20.0, 35.0, 110.0])
    )
    out = tmp_path / "bone.stl"
    result = _run(
        "run",
        folder,
        "--threshold",
        "200",
        "--nh",
        "4",
        "-o",
        out,
        "--json",
        "-",
        "--volume",
        tmp_path / "bone.nii.gz",
    )
    assert result.exit_code == 0, result.output
    res = json.loads(result.stdout)["results"][0]
    assert res["mesh"]["watertight"] and res["mesh"]["bodies"] == 1
    assert res["segmentation"]["threshold_used"] == 200
    mesh = trimesh.load(out, force="mesh")
    lo, hi = _world_bbox(centres)
    voxel = max(spacing[0], spacing[1], gap)
    np.testing.assert_allclose(mesh.bounds[0], lo, atol=voxel)
    np.testing.assert_allclose(mesh.bounds[1], hi, atol=voxel)


def test_nifti_label_mesh_matches_foreground_world_bbox_and_label_each(tmp_path):
    labels = np.zeros((36, 30, 9), dtype=np.uint8)  # (i, j, k): slices along k
    organ = _ellipsoid_mask(labels.shape, (17.0, 14.0, 4.0), (11.0, 9.0, 4.4))
    labels[organ] = 1
    labels[4:9, 3:8, 2:7] = 2
    angle = math.radians(25)
    rot = np.array(
        [[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]]
    )
    affine = np.eye(4)
    affine[:3, :3] = rot @ np.diag([0.9, 1.1, 2.5])
    affine[:3, 3] = [12.0, -40.0, 7.0]
    path = tmp_path / "mask.nii.gz"
    nib.save(nib.Nifti1Image(labels, affine), path)
    out = tmp_path / "liver.obj"
    result = _run(
        "run", path, "--label", "1", "--nh", "4", "-o", out, "--json", tmp_path / "r.json"
    )
    assert result.exit_code == 0, result.output
    mesh = trimesh.load(out, force="mesh")
    assert mesh.is_watertight and mesh.body_count == 1
    centres = nib.affines.apply_affine(affine, np.argwhere(labels == 1))
    lo, hi = _world_bbox(centres)
    np.testing.assert_allclose(mesh.bounds[0], lo, atol=2.5)
    np.testing.assert_allclose(mesh.bounds[1], hi, atol=2.5)

    result = _run("run", path, "--label", "each", "--nh", "3", "-o", tmp_path / "organ.stl", "-q")
    assert result.exit_code == 0, result.output
    for value in (1, 2):
        piece = trimesh.load(tmp_path / f"organ_label-{value}.stl", force="mesh")
        assert piece.is_watertight
        centres = nib.affines.apply_affine(affine, np.argwhere(labels == value))
        lo, hi = _world_bbox(centres)
        np.testing.assert_allclose(piece.bounds[0], lo, atol=2.5)
        np.testing.assert_allclose(piece.bounds[1], hi, atol=2.5)


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", "a.png", "b.png", "-o", "x.stl", "--label", "1", "--threshold", "5"],
         "--label and --threshold exclude each other"),
        (["batch", "a.nii.gz", "-o", "out", "--label", "2", "--threshold", "otsu1"],
         "not a number or 'otsu'"),
        (["batch", "a.nii.gz", "-o", "out", "--label", "any", "--threshold", "0.5"],
         "--label and --threshold exclude each other"),
        (["batch", "a.nii.gz", "-o", "out", "--label", "each"], "one label per job"),
        (["preview", "a.png", "b.png", "-o", "x.png", "--label", "each"], "one surface"),
    ],
)  # fmt: skip
def test_threshold_and_label_options_are_checked_alike(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, result.output
    assert message in result.output
