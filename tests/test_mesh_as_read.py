"""Meshes as other programs read them (issue 21, part 1).

Every reader of an STL merges vertices by position (trimesh's ``load``, VTK, numpy-stl,
3D Slicer). So a mesh is checked here as ``trimesh.load`` gives it back: watertight,
every edge shared by exactly two faces, no face of zero area, and the number of bodies
the run reported. The inputs are the ones that broke before: islands of 1-4 voxels and a
cavity (the default smoothing shrank them to points), slices whose start holds exact
zeros (marching cubes left the surface open there), a Slicer-style segmentation of
several bodies, and a DICOM series.
"""

from __future__ import annotations

import json
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import trimesh
from pydicom.uid import generate_uid
from scipy import ndimage as ndi
from skimage.measure import marching_cubes
from test_io_nrrd import nrrd_bytes, segment_keys

import fracrecon.job
from fracrecon.errors import ParameterError
from fracrecon.mesh import (
    edge_topology,
    phase_to_mesh,
    settle_mesh,
    signed_volume,
    smooth_mesh,
    summarize,
)
from fracrecon.stack import SliceStack

#: the islands of the fixture: (corner voxel, voxels)
ISLANDS = [((3, 3, 3), 1), ((6, 33, 5), 2), ((33, 6, 8), 3), ((33, 33, 30), 4), ((5, 5, 30), 2)]


def _islands_volume(n: int = 40) -> np.ndarray:
    """(x, y, z) uint8: an ellipsoid with a 3x3x3 cavity, and islands of 1-4 voxels."""
    x, y, z = np.mgrid[:n, :n, :n]
    c = n / 2
    vol = ((x - c) / 12.0) ** 2 + ((y - c) / 8.0) ** 2 + ((z - c) / 10.0) ** 2 <= 1
    vol = vol.astype(np.uint8)
    vol[19:22, 19:22, 19:22] = 0  # the cavity
    for (a, b, k), count in ISLANDS:
        for p in [(a, b, k), (a, b, k + 1), (a, b + 1, k), (a + 1, b, k)][:count]:
            vol[p] = 1
    return vol


@pytest.fixture
def islands_nifti(tmp_path) -> Path:
    path = tmp_path / "islands.nii.gz"
    img = nib.Nifti1Image(_islands_volume(), np.diag([1.0, 1.0, 1.0, 1.0]))
    img.header.set_intent("label")
    nib.save(img, path)
    return path


def _as_read(path: Path) -> trimesh.Trimesh:
    """The mesh as trimesh's ``load`` gives it: vertices merged by position."""
    mesh = trimesh.load(str(path), force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def _edge_uses(mesh: trimesh.Trimesh) -> np.ndarray:
    """How many faces use each distinct (undirected) edge."""
    return np.unique(mesh.edges_sorted, axis=0, return_counts=True)[1]


def _check_as_read(path: Path, reported: dict) -> trimesh.Trimesh:
    """``path`` read back is what the report says, and closed and manifold if it says so."""
    mesh = _as_read(path)
    assert reported["watertight"], reported
    assert mesh.is_watertight, path
    assert np.all(_edge_uses(mesh) == 2), np.bincount(_edge_uses(mesh))
    assert mesh.is_winding_consistent
    assert np.count_nonzero(mesh.area_faces <= 1e-12) == 0
    assert mesh.body_count == reported["bodies"]
    assert len(mesh.faces) == reported["faces"] and len(mesh.vertices) == reported["vertices"]
    return mesh


def _run_json(cli, tmp_path, *args) -> dict:
    report = tmp_path / "report.json"
    result = cli("run", *args, "--json", report, "--force", "--jobs", 1)
    assert result.exit_code == 0, result.output
    return json.loads(report.read_text())["results"][0]


# ---- the run's mesh, read back in every format ---------------------------------------------


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_islands_and_a_cavity_are_closed_manifold_shells_as_read(
    cli, tmp_path, islands_nifti, suffix
):
    out = tmp_path / f"islands{suffix}"
    result = _run_json(cli, tmp_path, islands_nifti, "--label", 1, "-o", out)
    mesh = _check_as_read(out, result["mesh"])
    # every island and the cavity is a body of its own, none shrunk to a speck: the
    # smallest (one voxel) keeps a volume of the order of its marching-cubes octahedron
    volumes = sorted(abs(b.volume) for b in mesh.split(only_watertight=False))
    # + the ellipsoid and its cavity (and a piece the aligned start carries mid-gap)
    assert len(volumes) >= len(ISLANDS) + 2
    assert volumes[0] > 0.15, volumes  # a one-voxel island's octahedron is 1/6 mm^3
    cavity = min(b.volume for b in mesh.split(only_watertight=False))
    assert -27 < cavity < -8, cavity  # a 3x3x3-voxel hole, wound inward


def test_a_run_s_mesh_compares_with_its_own_volume(cli, tmp_path, islands_nifti):
    out, volume = tmp_path / "islands.stl", tmp_path / "islands_phase.nii.gz"
    _run_json(cli, tmp_path, islands_nifti, "--label", 1, "-o", out, "--volume", volume)
    result = cli("compare", out, volume, "--json", "-")
    assert result.exit_code == 0, result.output
    figures = json.loads(result.stdout)
    assert figures["dice"] >= 0.9, figures


def test_the_start_with_exact_zeros_is_closed_unsmoothed(cli, tmp_path):
    """Blobs whose aligned start (``--max-iter 0``) holds exact zeros midway between two
    slices: marching cubes dropped degenerate triangles there and left edges open."""
    rng = np.random.default_rng(1)
    field = ndi.gaussian_filter(rng.standard_normal((40, 40, 10)), (2, 2, 1))
    vol = (field > np.quantile(field, 0.7)).astype(np.uint8)
    path = tmp_path / "blobs.nii.gz"
    nib.save(nib.Nifti1Image(vol, np.diag([0.8, 0.8, 3.0, 1.0])), path)
    for extra in (["--smooth", 0, "--max-iter", 0], []):
        out = tmp_path / "blobs.stl"
        result = _run_json(cli, tmp_path, path, "--label", 1, "-o", out, *extra)
        _check_as_read(out, result["mesh"])


def test_a_slicer_segmentation_of_many_bodies_reads_back_closed(cli, tmp_path):
    """A .seg.nrrd as Slicer writes it: two segments, one of a main body and specks."""
    data = np.zeros((30, 30, 8), np.uint8)  # the file's (i, j, k)
    i, j = np.meshgrid(np.arange(30), np.arange(30), indexing="ij")
    for k in range(1, 7):
        data[..., k][(i - 12) ** 2 + (j - 14) ** 2 < (8 - abs(k - 3.5)) ** 2] = 1
    for p in [(25, 3, 2), (26, 26, 4), (3, 25, 5), (26, 3, 6)]:
        data[p] = 2  # single-voxel specks of the second segment
    data[25:28, 25:28, 1:3] = 2
    path = tmp_path / "lungs.seg.nrrd"
    keys = segment_keys(("main", 1, 0), ("specks", 2, 0))
    path.write_bytes(nrrd_bytes(data, keys=keys))
    for label in (1, 2):
        out = tmp_path / f"seg{label}.stl"
        result = _run_json(cli, tmp_path, path, "--label", label, "-o", out)
        _check_as_read(out, result["mesh"])


def test_a_dicom_series_mesh_reads_back_closed_and_compares(cli, tmp_path, ct_slice, ct_series):
    """A thresholded CT series with a body and islands of one and two pixels."""
    uid = generate_uid()
    yy, xx = np.mgrid[:32, :32]
    slices = []
    for k in range(6):
        hu = np.full((32, 32), -1000.0)
        hu[(yy - 15) ** 2 + (xx - 16) ** 2 < (9 - abs(k - 2.5)) ** 2] = 40.0
        hu[2 + k, 28] = 40.0  # a speck moving one pixel a slice
        if k == 3:
            hu[28:30, 3] = 40.0
        if k in (1, 4):
            hu[29, 28 - k] = 40.0  # one-pixel specks of one slice
        stored = np.round(hu + 1024).astype(np.int16)
        slices.append(
            ct_slice(
                stored,
                series_uid=uid,
                ipp=(-20.0, -30.0, 2.5 * k),
                spacing=(0.7, 0.7),
                instance_number=k + 1,
            )
        )
    folder = tmp_path / "series"
    ct_series(folder, slices, order=[3, 0, 5, 1, 4, 2])
    out, volume = tmp_path / "ct.stl", tmp_path / "ct.nii.gz"
    result = _run_json(cli, tmp_path, folder, "--threshold", -500, "-o", out, "--volume", volume)
    _check_as_read(out, result["mesh"])
    compared = cli("compare", out, volume, "--json", "-")
    assert compared.exit_code == 0, compared.output
    assert json.loads(compared.stdout)["dice"] >= 0.9


# ---- --min-volume --------------------------------------------------------------------------


def test_min_volume_drops_the_small_bodies_and_reports_them(cli, tmp_path, islands_nifti):
    out = tmp_path / "big.stl"
    full = _run_json(cli, tmp_path, islands_nifti, "--label", 1, "-o", out)["mesh"]
    assert full["dropped_bodies"] == 0
    report = tmp_path / "report.json"
    result = cli(
        "run",
        islands_nifti,
        "--label",
        1,
        "-o",
        out,
        "--min-volume",
        5,
        "--json",
        report,
        "--force",
        "--jobs",
        1,
    )
    assert result.exit_code == 0, result.output
    entry = json.loads(report.read_text())["results"][0]
    m = entry["mesh"]
    assert entry["min_volume"] == 5
    # every island is under 5 mm^3 (at most 4 voxels of 1 mm^3); the ellipsoid and the
    # 27-voxel cavity are not
    assert m["bodies"] == 2 and m["dropped_bodies"] == full["bodies"] - 2, m
    assert m["dropped_bodies"] >= len(ISLANDS)
    assert 0 < m["dropped_volume"] < 5 * m["dropped_bodies"]
    assert m["volume"] == pytest.approx(full["volume"] - m["dropped_volume"], abs=0.05)
    assert f"{m['dropped_bodies']} under the minimum volume left out" in result.output
    _check_as_read(out, m)


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "x"])
def test_min_volume_out_of_range_is_a_usage_error(cli, tmp_path, islands_nifti, value):
    result = cli("run", islands_nifti, "-o", tmp_path / "x.stl", "--min-volume", value)
    assert result.exit_code == 2, result.output
    assert "--min-volume" in result.output
    assert not (tmp_path / "x.stl").exists()


def test_a_job_refuses_a_negative_min_volume():
    stack = SliceStack(np.zeros((2, 4, 4), np.uint8), positions=np.array([0.0, 1.0]))
    with pytest.raises(ParameterError, match="min_volume"):
        fracrecon.job.Job(stack, min_volume=-1.0)


# ---- an open mesh is said to be open ------------------------------------------------------


def test_an_open_mesh_is_reported_and_warned_of(cli, tmp_path, islands_nifti, monkeypatch):
    settle = fracrecon.job.settle_mesh

    def with_a_hole(mesh, **kwargs):
        settled = settle(mesh, **kwargs)
        settled.update_faces(np.arange(1, len(settled.faces)))  # one face less
        return settled

    monkeypatch.setattr(fracrecon.job, "settle_mesh", with_a_hole)
    report = tmp_path / "report.json"
    result = cli(
        "run",
        islands_nifti,
        "--label",
        1,
        "-o",
        tmp_path / "open.stl",
        "--json",
        report,
        "--jobs",
        1,
    )
    assert result.exit_code == 0, result.output
    assert "NOT watertight" in result.output
    assert "warning" in result.output.lower() and "holes or pinches" in result.output
    assert json.loads(report.read_text())["results"][0]["mesh"]["watertight"] is False


# ---- the pieces: marching cubes at the level, smoothing, settling --------------------------


def _plain_stack(planes: int, n: int) -> SliceStack:
    return SliceStack(
        np.zeros((planes, n, n), np.uint8),
        positions=np.arange(planes, dtype=float),
        spacing=(1.0, 1.0),
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_marching_cubes_of_a_field_with_exact_zeros_is_closed(seed):
    """A field rounded to quarters (about 1,400 values exactly at the level): skimage's
    marching cubes alone leaves these three open; the placed mesh is closed."""
    rng = np.random.default_rng(seed)
    f = ndi.gaussian_filter(rng.standard_normal((12, 24, 24)), 2)
    f = np.clip(np.round(f / f.std() * 2) / 4, -1, 1).astype(np.float32)
    raw_v, raw_f, _, _ = marching_cubes(np.pad(f, 1, constant_values=-1), 0, allow_degenerate=False)
    assert not edge_topology(raw_f, len(raw_v))[0]  # the case this guards against
    before = f.copy()
    mesh = phase_to_mesh(f, np.arange(12.0), _plain_stack(12, 24))
    assert np.array_equal(f, before)  # the caller's phase is given back as it was
    assert edge_topology(mesh.faces, len(mesh.vertices))[0]
    assert summarize(settle_mesh(mesh)).watertight


def _octahedron() -> trimesh.Trimesh:
    """The marching-cubes surface of one inside voxel: 6 vertices, 8 faces, volume 1/6."""
    phase = -np.ones((3, 3, 3), np.float32)
    phase[1, 1, 1] = 1.0
    return phase_to_mesh(phase, np.arange(3.0), _plain_stack(3, 3))


def test_smoothing_keeps_a_one_voxel_body():
    mesh = _octahedron()
    assert len(mesh.faces) == 8
    volume = signed_volume(mesh.vertices, mesh.faces)
    assert volume == pytest.approx(1 / 6, rel=1e-6)
    smooth_mesh(mesh, 150)  # before: 0.76 of it a pass pair, a point after 150 passes
    assert signed_volume(mesh.vertices, mesh.faces) == pytest.approx(volume, rel=0.1)
    assert summarize(settle_mesh(mesh)).watertight


def _sphere_mesh(radius: float, n: int = 48) -> trimesh.Trimesh:
    z, y, x = np.mgrid[:n, :n, :n] - (n - 1) / 2
    phase = np.tanh(radius - np.sqrt(x**2 + y**2 + z**2)).astype(np.float32)
    return phase_to_mesh(phase, np.arange(float(n)), _plain_stack(n, n))


def test_smoothing_holds_a_small_body_within_the_tolerance_and_leaves_a_large_one_free():
    small, large = _sphere_mesh(2.0), _sphere_mesh(12.0)
    both = trimesh.util.concatenate([small, large.apply_translation([100.0, 0, 0])])
    v_small = signed_volume(small.vertices, small.faces)
    v_large = signed_volume(large.vertices, large.faces)
    free = large.copy()
    smooth_mesh(free, 150)  # the large sphere alone: never held
    smooth_mesh(both, 150)
    pieces = sorted(both.split(only_watertight=False), key=lambda m: len(m.faces))
    assert abs(pieces[0].volume / v_small - 1) <= 0.1  # held: 40% lost before
    assert abs(pieces[1].volume / v_large - 1) < 0.02
    np.testing.assert_allclose(
        np.sort(pieces[1].vertices, axis=0), np.sort(free.vertices, axis=0), atol=1e-9
    )


def test_settling_merges_at_float32_drops_degenerate_faces_and_small_bodies():
    far = _octahedron().apply_translation([300.0, 0, 0])
    big = _sphere_mesh(6.0)
    mesh = trimesh.util.concatenate([big, far])
    # a vertex within float32 rounding of its neighbour: one position in the file
    v = np.array(mesh.vertices)
    f = np.array(mesh.faces)
    a, b = f[-1, 0], f[-1, 1]
    v[a] = v[b] + np.array([1e-6, 0, 0])  # at x = 300 a float32 step is 3e-5
    mesh = trimesh.Trimesh(v, f, process=False)
    settled = settle_mesh(mesh)
    info = settled.metadata["fracrecon_settled"]
    assert info["degenerate_faces"] >= 2 and info["dropped_bodies"] == 0
    assert len(settled.vertices) == len(v) - 1
    assert np.array_equal(settled.vertices, settled.vertices.astype(np.float32))
    kept = settle_mesh(
        trimesh.util.concatenate([big, _octahedron().apply_translation([300.0, 0, 0])]),
        min_volume=1.0,
    )
    figures = summarize(kept)
    assert figures.bodies == 1 and figures.dropped_bodies == 1 and figures.watertight
    assert figures.dropped_volume == pytest.approx(1 / 6, rel=1e-4)
