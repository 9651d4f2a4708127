"""One declared world frame for every mesh (issue 14): LPS by default, ``--space RAS``.

The object is an L-shaped prism, asymmetric in x and y, so a mirror shows. It is
written twice: as a DICOM CT series (LPS patient coordinates) and as the NIfTI of the
same physical object (its RAS affine is the DICOM geometry with diag(-1, -1, 1)
applied). Both go through ``fracrecon run`` and must give the same LPS mesh, placed
where the analytic geometry says, and declared ``SPACE=LPS`` in the file.
"""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest
import trimesh
from pydicom.uid import generate_uid

from fracrecon.compare import compare, compare_files
from fracrecon.errors import ParameterError
from fracrecon.mesh import (
    SPACE,
    SPACE_DECLARED,
    _write_binary_stl,
    load_mesh,
    mesh_space,
    read_space,
    signed_volume,
    to_space,
    write_mesh,
)
from fracrecon.preview import space_title

ROWS, COLS, SLICES = 20, 24, 4
DR, DC, GAP = 0.8, 0.6, 2.0  # row spacing, column spacing, slice gap (mm)
IPP = np.array([-30.0, 40.0, 100.0])  # LPS position of pixel (row 0, column 0), slice 0
HALF_VOXEL = np.array([DC, DR, GAP]) / 2  # x, y, z
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
FAST = ("--nh", "3", "--jobs", "1")


def _l_mask() -> np.ndarray:
    """(rows, cols) bool: an L of rows 4..15 and columns 3..8, plus rows 12..15, columns
    9..19 (the foot)."""
    mask = np.zeros((ROWS, COLS), bool)
    mask[4:16, 3:9] = True
    mask[12:16, 9:20] = True
    return mask


def _l_truth() -> tuple[np.ndarray, np.ndarray]:
    """The LPS bounding box (2, 3) and centroid (3,) of the prism whose cross-section is
    the L's pixels (each a DC x DR rectangle around its centre), from slice 0 to the
    last slice."""
    rects = [((4, 16), (3, 9)), ((12, 16), (9, 20))]  # (rows, columns), end exclusive
    areas, centres = [], []
    for (r0, r1), (c0, c1) in rects:
        areas.append((r1 - r0) * (c1 - c0))
        centres.append([(c0 + c1 - 1) / 2, (r0 + r1 - 1) / 2])  # pixel-centre units
    col, row = np.average(np.array(centres), axis=0, weights=areas)
    z = (SLICES - 1) * GAP / 2
    centroid = IPP + np.array([col * DC, row * DR, z])
    lo = IPP + np.array([(3 - 0.5) * DC, (4 - 0.5) * DR, 0.0])
    hi = IPP + np.array([(19 + 0.5) * DC, (15 + 0.5) * DR, (SLICES - 1) * GAP])
    return np.array([lo, hi]), centroid


def _hu() -> np.ndarray:
    """(slices, rows, cols) int16 HU: 700 inside the L, 40 outside, on every slice."""
    return np.repeat(np.where(_l_mask(), 700, 40)[None], SLICES, axis=0).astype(np.int16)


@pytest.fixture
def l_series(tmp_path, ct_slice, ct_series):
    """The L prism as a DICOM series folder (axial, rows along +y, columns along +x)."""
    uid = generate_uid()
    slices = [
        ct_slice(
            (image + 1024).astype(np.int16),
            series_uid=uid,
            ipp=list(IPP + [0.0, 0.0, k * GAP]),
            iop=[1, 0, 0, 0, 1, 0],
            spacing=(DR, DC),  # PixelSpacing: row spacing, column spacing
            slope=1,
            intercept=-1024,
            instance_number=k + 1,
        )
        for k, image in enumerate(_hu())
    ]
    ct_series(tmp_path / "series", slices, order=[2, 0, 3, 1])
    return tmp_path / "series"


@pytest.fixture
def l_nifti(tmp_path):
    """The same L prism as NIfTI: voxel (i column, j row, k slice), affine to RAS."""
    lps = np.eye(4)
    lps[:3, 0], lps[:3, 1], lps[:3, 2] = [DC, 0, 0], [0, DR, 0], [0, 0, GAP]
    lps[:3, 3] = IPP
    image = nib.Nifti1Image(_hu().transpose(2, 1, 0), LPS_TO_RAS @ lps)
    path = tmp_path / "l.nii.gz"
    nib.save(image, path)
    return path


def _run(cli, tmp_path, source, name, *extra):
    out = tmp_path / f"{name}.stl"
    report = tmp_path / f"{name}.json"
    result = cli("run", source, "--threshold", "300", "-o", out, "--json", report, *FAST, *extra)
    assert result.exit_code == 0, result.output
    return out, json.loads(report.read_text())


def _figures(path) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.load(path, force="mesh")  # the file's own coordinates
    return np.asarray(mesh.bounds), np.asarray(mesh.center_mass)


# ---- acceptance 1: DICOM and NIfTI meet in LPS, each declaring it -------------------------


def test_dicom_and_nifti_of_one_object_give_one_lps_mesh(cli, tmp_path, l_series, l_nifti):
    truth_box, truth_centre = _l_truth()
    figures = {}
    for name, source in (("dicom", l_series), ("nifti", l_nifti)):
        out, report = _run(cli, tmp_path, source, name, "--smooth", "0")
        assert out.read_bytes()[:10] == b"SPACE=LPS "
        assert read_space(out) == "LPS"
        assert report["space"] == "LPS" and report["results"][0]["space"] == "LPS"
        assert report["frame"] == ("LPS" if name == "dicom" else "RAS")  # the input's
        assert report["results"][0]["mesh"]["volume"] > 0
        figures[name] = _figures(out)
    for box, centre in figures.values():
        assert np.all(np.abs(box - truth_box) <= HALF_VOXEL), (box, truth_box)
        assert np.all(np.abs(centre - truth_centre) <= HALF_VOXEL), (centre, truth_centre)
    (box_d, centre_d), (box_n, centre_n) = figures["dicom"], figures["nifti"]
    assert np.all(np.abs(box_d - box_n) <= HALF_VOXEL)
    assert np.all(np.abs(centre_d - centre_n) <= HALF_VOXEL)


def test_space_ras_mirrors_x_and_y_and_declares_it(cli, tmp_path, l_series, l_nifti):
    mirror = np.array([-1.0, -1.0, 1.0])
    truth_box, truth_centre = _l_truth()
    ras_box = np.sort(truth_box * mirror, axis=0)  # min and max swap in x and y
    for name, source in (("dicom", l_series), ("nifti", l_nifti)):
        out, report = _run(cli, tmp_path, source, f"{name}_ras", "--space", "RAS")
        assert out.read_bytes()[:10] == b"SPACE=RAS "
        assert report["space"] == "RAS"
        assert report["results"][0]["mesh"]["volume"] > 0  # a half turn keeps the winding
        box, centre = _figures(out)
        assert np.all(np.abs(box - ras_box) <= HALF_VOXEL), (box, ras_box)
        assert np.all(np.abs(centre - truth_centre * mirror) <= HALF_VOXEL)
        lps, _ = _run(cli, tmp_path, source, f"{name}_lps")
        a, b = trimesh.load(out, force="mesh"), trimesh.load(lps, force="mesh")
        np.testing.assert_allclose(
            np.sort(a.vertices * mirror, axis=0), np.sort(b.vertices, axis=0)
        )
        # the files disagree; read through their declarations they are one surface
        assert compare_files(out, lps).dice == 1.0


# ---- acceptance 2: a run's mesh against its own --volume ------------------------------------


@pytest.mark.parametrize("kind", ["dicom", "nifti"])
def test_compare_of_a_mesh_with_its_own_volume_overlaps(cli, tmp_path, l_series, l_nifti, kind):
    source = l_series if kind == "dicom" else l_nifti
    volume = tmp_path / "phase.nii.gz"
    out, _ = _run(cli, tmp_path, source, kind, "--volume", volume)
    report_path = tmp_path / "compare.json"
    result = cli("compare", out, volume, "--json", report_path, "--min-dice", "0.95")
    assert result.exit_code == 0, result.output
    report = json.loads(report_path.read_text())
    assert report["dice"] >= 0.95 and report["space"] == "LPS"
    assert report["hausdorff"] < 2 * GAP  # the same place, not 200 mm away


def test_plain_images_keep_their_pixel_coordinates_in_either_frame(cli, tmp_path):
    """Image files carry no world frame: the mesh is in pixel units whatever --space, and
    declares the frame asked for; its own --volume still matches it."""
    import imageio.v3 as iio

    paths = []
    for k in range(3):
        paths.append(tmp_path / f"s{k}.png")
        iio.imwrite(paths[-1], np.where(_l_mask(), 255, 0).astype(np.uint8))
    boxes = {}
    for space in ("LPS", "RAS"):
        out, volume = tmp_path / f"{space}.ply", tmp_path / f"{space}.nii"
        result = cli("run", *paths, "-o", out, "--volume", volume, "--space", space, *FAST)
        assert result.exit_code == 0, result.output
        assert read_space(out) == space
        boxes[space] = trimesh.load(out, force="mesh").bounds
        assert compare_files(out, volume).dice >= 0.95
    np.testing.assert_allclose(boxes["LPS"], boxes["RAS"])
    assert np.all(boxes["LPS"][0] > -1)  # columns and rows, not mirrored to negative x, y
    np.testing.assert_allclose(boxes["LPS"][:, :2], [[2.5, 3.5], [19.5, 15.5]], atol=0.5)


def test_bad_space_is_a_usage_error(cli, tmp_path, l_nifti):
    result = cli("run", l_nifti, "-o", tmp_path / "x.stl", "--space", "LAS")
    assert result.exit_code == 2 and "--space" in result.output
    assert not (tmp_path / "x.stl").exists()


# ---- the declarations: written as Slicer writes them, read as Slicer reads them -------------


def _box(space: str | None = None) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    mesh.apply_translation([10.0, 20.0, 30.0])  # off the origin: a mirror moves it
    if space is not None:
        mesh.metadata[SPACE] = space
    return mesh


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
@pytest.mark.parametrize("space", ["LPS", "RAS"])
def test_each_format_declares_its_frame_and_reads_it_back(tmp_path, suffix, space):
    path = tmp_path / f"box{suffix}"
    write_mesh(_box(space), path)
    data = path.read_bytes()
    line = {
        ".stl": f"SPACE={space} ",
        ".obj": f"# SPACE={space}\n",
        ".ply": f"\ncomment SPACE={space}\n",
    }
    assert line[suffix].encode() in (data[:80] if suffix == ".stl" else data)
    if suffix == ".stl":
        assert data.startswith(line[suffix].encode())
    assert read_space(path) == space
    back = load_mesh(path)
    assert mesh_space(back) == space and back.metadata[SPACE_DECLARED]
    assert space_title(back) == f"SPACE={space}"  # the title of its preview
    np.testing.assert_allclose(back.bounds, _box().bounds)  # coordinates as written
    other = "RAS" if space == "LPS" else "LPS"
    moved = load_mesh(path, space=other)
    assert mesh_space(moved) == other
    np.testing.assert_allclose(moved.bounds, [[-11, -22, 27], [-9, -18, 33]])
    assert moved.volume == pytest.approx(48.0) and signed_volume(moved.vertices, moved.faces) > 0


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_the_declaration_is_the_only_change_to_the_bytes(tmp_path, suffix):
    """Take the declaration out and the file is what was written before, byte for byte:
    the STL writer with a zero header, trimesh's export of OBJ and PLY."""
    ours, theirs = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    write_mesh(_box("LPS"), ours)
    if suffix == ".stl":
        _write_binary_stl(_box().vertices, _box().faces, theirs)
    else:
        _box().export(theirs, file_type=suffix[1:])
    data = ours.read_bytes()
    if suffix == ".stl":
        plain = bytes(80) + data[80:]
    else:
        line = b"# SPACE=LPS\n" if suffix == ".obj" else b"comment SPACE=LPS\n"
        plain = data.replace(line, b"", 1)
    assert plain == theirs.read_bytes()


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_a_file_without_a_declaration_is_read_as_lps(tmp_path, suffix):
    path = tmp_path / f"plain{suffix}"
    _box().export(path, file_type=suffix[1:])  # trimesh's own writer: no SPACE=
    assert read_space(path) is None
    mesh = load_mesh(path)
    assert mesh_space(mesh) == "LPS" and not mesh.metadata[SPACE_DECLARED]
    assert "not declared" in space_title(mesh) and "LPS" in space_title(mesh)
    np.testing.assert_allclose(load_mesh(path, space="LPS").bounds, _box().bounds)


def test_slicer_headers_are_read_as_slicer_reads_them(tmp_path):
    """3D Slicer's binary STL header "3D Slicer output. SPACE=RAS", an ASCII STL whose solid
    line carries it, and a PLY/OBJ comment anywhere in the header."""
    binary = tmp_path / "slicer.stl"
    _box().export(binary, file_type="stl")
    data = bytearray(binary.read_bytes())
    data[:80] = b"3D Slicer output. SPACE=RAS".ljust(80, b" ")
    binary.write_bytes(bytes(data))
    assert read_space(binary) == "RAS"
    ascii_stl = tmp_path / "ascii.stl"
    text = trimesh.exchange.stl.export_stl_ascii(_box()).replace("solid", "solid x SPACE=RAS", 1)
    ascii_stl.write_text(text)
    assert read_space(ascii_stl) == "RAS"
    assert mesh_space(load_mesh(ascii_stl)) == "RAS"
    obj = tmp_path / "slicer.obj"
    obj.write_text(
        "# wavefront obj file written by the visualization toolkit\n# 3D Slicer "
        "output. SPACE=RAS\n\n" + _box().export(file_type="obj")
    )
    assert read_space(obj) == "RAS"
    late = tmp_path / "late.obj"  # a comment after the first vertex is not the header
    late.write_text(_box().export(file_type="obj") + "# SPACE=RAS\n")
    assert read_space(late) is None


def test_to_space_is_a_half_turn_that_keeps_the_volume_positive():
    box = _box("LPS")
    moved = to_space(box, "RAS")
    assert moved is not box and mesh_space(box) == "LPS"  # the input is left as it was
    np.testing.assert_allclose(moved.vertices, box.vertices * [-1, -1, 1])
    np.testing.assert_array_equal(moved.faces, box.faces)  # same winding: det(+1)
    assert np.linalg.det(np.diag([-1.0, -1.0, 1.0])) == 1.0
    assert signed_volume(moved.vertices, moved.faces) == pytest.approx(48.0)
    assert to_space(moved, "RAS") is moved
    with pytest.raises(ParameterError, match="space must be one of LPS, RAS"):
        to_space(box, "XYZ")


def test_compare_brings_two_frames_together():
    lps = _box("LPS")
    ras = to_space(lps, "RAS")
    same = compare(ras, lps)
    assert same.dice == 1.0 and same.hausdorff == pytest.approx(0.0, abs=1e-9)
    assert same.space == "LPS"
    mislabelled = _box("RAS")  # LPS coordinates said to be RAS: mirrored, 45 mm away
    assert compare(mislabelled, lps).dice == 0.0
    assert compare(_box(), _box("RAS")).dice == 1.0  # no frame (in memory): the other's
    assert compare(_box(), _box("RAS")).space == "RAS"


def test_a_mirrored_mesh_keeps_its_end_caps_on_an_oblique_stack():
    """The caps beyond the end slices (held still by the smoothing) are the same vertices
    in either frame, also when the stacking axis is tilted out of z."""
    from fracrecon.mesh import END_CAPS, phase_to_mesh
    from fracrecon.stack import SliceStack

    tilt = np.radians(30)
    axes = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    positions = np.arange(5) * 2.0
    geometry = SliceStack(
        np.zeros((5, 16, 16)), positions, origin=[5.0, -3.0, 2.0], axes=axes, frame="RAS"
    )
    y, x = np.mgrid[:16, :16]
    disk = np.where((y - 7.5) ** 2 + (x - 8) ** 2 < 25, 1.0, -1.0)
    phase = np.stack([disk] * 5)
    ras = phase_to_mesh(phase, positions, geometry, space="RAS")
    lps = phase_to_mesh(phase, positions, geometry, space="LPS")
    assert mesh_space(ras) == "RAS" and mesh_space(lps) == "LPS"
    np.testing.assert_allclose(lps.vertices, ras.vertices * [-1, -1, 1])
    np.testing.assert_array_equal(lps.faces, ras.faces)
    caps = ras.metadata[END_CAPS]
    assert 0 < caps.sum() < len(caps)
    np.testing.assert_array_equal(lps.metadata[END_CAPS], caps)
    assert signed_volume(lps.vertices, lps.faces) == pytest.approx(ras.volume) and ras.volume > 0


@pytest.mark.parametrize("space", ["LPS", "RAS"])
def test_preview_contours_follow_the_mesh_into_its_frame(space):
    """A reconstruction's slice contours are drawn where its mesh is, in either frame."""
    from scipy.spatial import cKDTree

    from fracrecon.pipeline import reconstruct
    from fracrecon.preview import _contours_on
    from fracrecon.solver import SolverParameters
    from fracrecon.stack import SliceStack

    masks = np.repeat(_l_mask()[None], 3, axis=0).astype(np.uint8)
    stack = SliceStack(masks, np.arange(3) * 2.0, origin=[40.0, -25.0, 5.0], frame="RAS")
    rec = reconstruct(stack, SolverParameters(nh=3), method="sdf")
    mesh = rec.to_mesh(space=space)
    lines = np.concatenate(_contours_on(mesh, rec))
    distance, _ = cKDTree(mesh.vertices).query(lines)
    assert distance.max() < 1.0  # on the surface (within a pixel), not 100 mm off


def test_batch_writes_the_frame_asked_for_and_redoes_a_job_in_another(cli, tmp_path, l_nifti):
    out = tmp_path / "out"
    args = ("batch", l_nifti, "-o", out, "--threshold", "300", *FAST)

    def statuses():
        return [j["status"] for j in json.loads((out / "batch.json").read_text())["jobs"]]

    assert cli(*args, "-q").exit_code == 0
    mesh = out / "l.stl"
    assert read_space(mesh) == "LPS" and json.loads((out / "l.json").read_text())["space"] == "LPS"
    lps_box = trimesh.load(mesh, force="mesh").bounds
    assert cli(*args, "-q").exit_code == 0 and statuses() == ["skipped"]
    assert cli(*args, "-q", "--space", "RAS").exit_code == 0 and statuses() == ["ok"]  # redone
    assert read_space(mesh) == "RAS" and json.loads((out / "l.json").read_text())["space"] == "RAS"
    ras_box = trimesh.load(mesh, force="mesh").bounds
    np.testing.assert_allclose(np.sort(ras_box * [-1, -1, 1], axis=0), lps_box, atol=1e-4)
