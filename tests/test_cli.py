"""End to end through click's CliRunner: PNG pairs, a DICOM series, NIfTI masks."""

import json
import math

import nibabel as nib
import numpy as np
import pytest
import trimesh
from pydicom.uid import generate_uid

from fracrecon import __version__


def test_version(cli):
    result = cli("--version")
    assert result.exit_code == 0 and __version__ in result.output


def test_help_shows_an_example(cli):
    result = cli("run", "--help")
    assert result.exit_code == 0
    assert "fracrecon run" in result.output and "--threshold" in result.output
    # "fracrecon run" is in the usage line anyway: the example is a command after it
    assert "Examples:" in result.output
    examples = result.output.split("Examples:", 1)[1].splitlines()
    assert any(line.strip().startswith("fracrecon run ") for line in examples), examples


def test_png_pair_to_watertight_stl_with_json_on_stdout(cli, sample_pair, tmp_path):
    out = tmp_path / "cyl.stl"
    result = cli(
        "run",
        *sample_pair("cylinder"),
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
    # image files: unit pixels, slices nh apart (cubic cells); 524 inside pixels of 64x64;
    # the smoothing keeps the caps on the end slices
    assert mesh.bounds[1][2] - mesh.bounds[0][2] == pytest.approx(4.0, abs=1e-2)
    assert 0.75 * 524 * 4 < mesh.volume < 1.02 * 524 * 4
    phi = nib.load(tmp_path / "phi.nii.gz")
    assert phi.shape == (64, 64, 5) and phi.get_fdata().dtype == np.float64
    assert np.asarray(phi.dataobj).dtype == np.float32


@pytest.mark.parametrize(("nh", "bodies"), [(10, 1), (14, 2)])
def test_figure2_oblique_cylinder_neck_holds_at_nh10_and_breaks_at_nh14(
    cli, sample_pair, tmp_path, nh, bodies
):
    out = tmp_path / "obl.stl"
    result = cli(
        "run",
        *sample_pair("oblique"),
        "--preset",
        "paper",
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
    mesh = trimesh.load(out, force="mesh")
    assert mesh.body_count == bodies
    # the first input is the lowest slice: the end caps are the discs of oblique_bottom
    # (centred at x = 0.4) and oblique_top (x = 0.6), in 1 mm pixels of a 64-pixel side
    z = mesh.vertices[:, 2]
    for end, cx in ((z.min(), 0.4), (z.max(), 0.6)):
        cap = mesh.vertices[np.abs(z - end) < 1e-3]
        assert cap[:, 0].mean() == pytest.approx(cx * 64 - 0.5, abs=0.25)


@pytest.mark.parametrize(("s", "bodies"), [("1", 1), ("0.5", 2)])
def test_figure5_two_cylinders_merge_only_at_s1(cli, sample_pair, tmp_path, s, bodies):
    result = cli(
        "run",
        *sample_pair("two_cylinders"),
        "--preset",
        "paper",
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
        ("--max-iter", "-1"),
        ("--threshold", "abc"),
        ("--label", "x"),
    ],
)
def test_out_of_range_options_exit_2_naming_the_option(cli, sample_pair, tmp_path, option, value):
    result = cli("run", *sample_pair("cylinder"), option, value, "-o", tmp_path / "x.stl")
    assert result.exit_code == 2
    assert option in result.output
    assert f"Invalid value for '{option}'" in result.output  # not "No such option"
    assert not (tmp_path / "x.stl").exists()


def test_missing_input_is_one_line_exit_1(cli, tmp_path):
    result = cli("run", tmp_path / "nope.png", tmp_path / "nope2.png", "-o", tmp_path / "x.stl")
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.png" in lines[0] and lines[0].startswith("error:")
    assert "Traceback" not in result.output


def test_existing_output_needs_force(cli, sample_pair, tmp_path):
    out = tmp_path / "x.stl"
    out.write_text("keep me")
    cylinder = sample_pair("cylinder")
    result = cli("run", *cylinder, "--nh", "3", "-o", out)
    assert result.exit_code == 1 and "--force" in result.stderr
    assert out.read_text() == "keep me"
    assert cli("run", *cylinder, "--nh", "3", "-o", out, "--force", "-q").exit_code == 0
    assert trimesh.load(out, force="mesh").is_watertight


def test_unknown_mesh_suffix_is_refused_before_work(cli, sample_pair, tmp_path):
    result = cli("run", *sample_pair("cylinder"), "-o", tmp_path / "x.off")
    assert result.exit_code == 1 and ".stl" in result.stderr


# ---------------------------------------------------------------- real-geometry inputs


def _ellipsoid_mask(shape, centre, radii):
    idx = np.indices(shape, dtype=float)
    r2 = sum(((idx[a] - centre[a]) / radii[a]) ** 2 for a in range(3))
    return r2 <= 1.0


def _world_bbox(points):
    return points.min(axis=0), points.max(axis=0)


@pytest.fixture
def write_mask_series(ct_slice, ct_series):
    """``write_mask_series(folder, mask, *, spacing, slice_gap, iop, origin)``: the mask
    (Z, Y, X) as CT slices in HU (bone 700, tissue 40) at IPP = origin + k gap n, written
    in a shuffled order; returns the world centres of the mask's voxels."""

    def write(folder, mask, *, spacing, slice_gap, iop, origin):
        row, col = np.asarray(iop[:3]), np.asarray(iop[3:])
        normal = np.cross(row, col)
        series_uid = generate_uid()
        rng = np.random.default_rng(0)
        order = rng.permutation(mask.shape[0])  # order[file_no] = k
        file_no = np.argsort(order)
        slope, intercept = 1.0, -1024.0
        slices = []
        for k in range(mask.shape[0]):
            hu = np.where(mask[k], 700.0, 40.0)
            ipp = np.asarray(origin) + k * slice_gap * normal
            slices.append(
                ct_slice(
                    np.round((hu - intercept) / slope).astype(np.uint16),
                    series_uid=series_uid,
                    ipp=ipp,
                    iop=iop,
                    spacing=spacing,
                    slope=slope,
                    intercept=intercept,
                    slice_location=float(np.dot(ipp, normal)),
                    instance_number=int(file_no[k] + 1),  # misleading: file order is shuffled
                )
            )
        names = [f"img{file_no[k]:03d}.dcm" for k in range(mask.shape[0])]
        ct_series(folder, slices, names=names, order=order)
        centres = []
        zz, yy, xx = np.nonzero(mask)
        for z, y, x in zip(zz, yy, xx, strict=True):
            centres.append(
                origin + x * spacing[1] * row + y * spacing[0] * col + z * slice_gap * normal
            )
        return np.asarray(centres)

    return write


def test_dicom_series_mesh_matches_foreground_world_bbox(cli, tmp_path, write_mask_series):
    folder = tmp_path / "series"
    folder.mkdir()
    (folder / "notes.txt").write_text("not a slice")
    mask = _ellipsoid_mask((7, 40, 48), (3.0, 19.5, 23.5), (3.6, 12.0, 16.0))
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    iop = [1.0, 0.0, 0.0, 0.0, c, s]  # tilted gantry
    spacing, gap = (0.8, 0.7), 3.0
    centres = write_mask_series(
        folder, mask, spacing=spacing, slice_gap=gap, iop=iop, origin=np.array([-20.0, 35.0, 110.0])
    )
    out = tmp_path / "bone.stl"
    result = cli(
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


def test_nifti_label_mesh_matches_foreground_world_bbox_and_label_each(cli, tmp_path):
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
    result = cli("run", path, "--label", "1", "--nh", "4", "-o", out, "--json", tmp_path / "r.json")
    assert result.exit_code == 0, result.output
    mesh = trimesh.load(out, force="mesh")
    assert mesh.is_watertight and mesh.body_count == 1
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ affine  # meshes are in LPS by default (--space)
    centres = nib.affines.apply_affine(lps, np.argwhere(labels == 1))
    lo, hi = _world_bbox(centres)
    np.testing.assert_allclose(mesh.bounds[0], lo, atol=2.5)
    np.testing.assert_allclose(mesh.bounds[1], hi, atol=2.5)

    result = cli("run", path, "--label", "each", "--nh", "3", "-o", tmp_path / "organ.stl", "-q")
    assert result.exit_code == 0, result.output
    for value in (1, 2):
        piece = trimesh.load(tmp_path / f"organ_label-{value}.stl", force="mesh")
        assert piece.is_watertight
        centres = nib.affines.apply_affine(lps, np.argwhere(labels == value))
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
def test_threshold_and_label_options_are_checked_alike(cli, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    result = cli(*args)
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_preset_paper_fills_in_only_what_was_not_given(cli, sample_pair, tmp_path):
    import json

    pair = sample_pair("oblique")
    given = cli("run", *pair, "--preset", "paper", "--nh", "6", "--slice-profile", "sdf",
                "-o", tmp_path / "a.stl", "--json", "-", "-q")  # fmt: skip
    assert given.exit_code == 0, given.output
    parameters = json.loads(given.stdout)["parameters"]
    assert parameters["nh"] == 6 and parameters["slice_profile"] == "sdf"
    assert parameters["init"] == "linear" and parameters["cell"] == 1 / 64
    plain = cli("run", *pair, "--preset", "paper", "-o", tmp_path / "b.stl", "--json", "-", "-q")
    assert json.loads(plain.stdout)["parameters"]["nh"] == 10


def test_nh_auto_makes_cubic_cells_and_reports_them(cli, tmp_path, ct_slice, ct_series):
    import json

    import pydicom.uid

    uid = pydicom.uid.generate_uid()
    y, x = np.mgrid[:24, :24]
    disk = np.where((y - 12) ** 2 + (x - 12) ** 2 < 36, 1724, 1064).astype(np.int16)
    slices = [
        ct_slice(disk, series_uid=uid, ipp=(0.0, 0.0, 3.0 * k), spacing=(0.75, 0.75))
        for k in range(3)
    ]
    folder = tmp_path / "series"
    ct_series(folder, slices)
    result = cli("run", folder, "--nh", "auto", "-o", tmp_path / "x.stl", "--json", "-", "-q")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["parameters"]["nh"] == 4  # 3 mm gaps, 0.75 mm pixels
    bad = cli("run", folder, "--nh", "many", "-o", tmp_path / "y.stl")
    assert bad.exit_code == 2 and "'many' is not an integer or 'auto'" in bad.output


def test_no_flags_run_the_documented_defaults_and_paper_restores_the_seed(
    cli, sample_pair, tmp_path
):
    import json

    from fracrecon.presets import DEFAULTS, MESH_OPTIONS, PRESETS
    from fracrecon.solver import paper_eps

    pair = sample_pair("oblique")
    plain = cli("run", *pair, "-o", tmp_path / "a.stl", "--json", "-", "-q")
    assert plain.exit_code == 0, plain.output
    report = json.loads(plain.stdout)
    got = report["parameters"]
    for name in ("s", "interface", "init", "slice_profile", "ends", "iteration", "dtype"):
        assert got[name] == DEFAULTS[name], name
    assert got["nh"] == 10  # 'auto' on image files: slices nh = 10 pixels apart
    assert report["results"][0]["mesh"]["watertight"]
    for name in MESH_OPTIONS:  # the meshing's options, in the result
        assert report["results"][0][name] == DEFAULTS[name], name
    paper = cli("run", *pair, "--preset", "paper", "-o", tmp_path / "b.stl", "--json", "-", "-q")
    report = json.loads(paper.stdout)
    got = report["parameters"]
    for name, value in PRESETS["paper"].items():
        field = {"cell_size": "cell"}.get(name, name)
        if name in MESH_OPTIONS:
            assert report["results"][0][name] == value, name
        elif name != "eps":
            assert got[field] == value, name
    assert got["eps"] == pytest.approx(paper_eps())


def test_eps_alone_replaces_the_default_interface(cli, sample_pair, tmp_path):
    import json

    pair = sample_pair("oblique")
    result = cli("run", *pair, "--eps", "0.02", "-o", tmp_path / "a.stl", "--json", "-", "-q")
    assert result.exit_code == 0, result.output
    got = json.loads(result.stdout)["parameters"]
    assert got["eps"] == 0.02 and got["interface"] is None
    both = cli("run", *pair, "--eps", "0.02", "--interface", "2", "-o", tmp_path / "b.stl")
    assert both.exit_code == 2 and "give one" in both.output


def _two_label_nifti(tmp_path):
    """A 24x24x5 label map: a box of label 1 through every slice, one of 2 in three."""
    labels = np.zeros((24, 24, 5), dtype=np.uint8)
    labels[4:12, 5:13, :] = 1
    labels[14:21, 12:20, 1:4] = 2
    path = tmp_path / "labels.nii.gz"
    nib.save(nib.Nifti1Image(labels, np.eye(4)), path)
    return path


def test_run_starts_its_gap_workers_once_for_every_label(cli, tmp_path, monkeypatch):
    # --jobs 2 with --label each: one pool, shared by the labels' solves, with the meshes
    # of --jobs 1
    from fracrecon import pool

    path = _two_label_nifti(tmp_path)
    started = []
    real = pool.gap_pool

    def counted(jobs):
        started.append(jobs)
        return real(jobs)

    monkeypatch.setattr(pool, "gap_pool", counted)
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}.stl"
        result = cli("run", path, "--label", "each", "--jobs", jobs, "--nh", "3", "-o", out, "-q")
        assert result.exit_code == 0, result.output
    assert started == [2]  # --jobs 1: no pool; --jobs 2: one for both labels
    for value in (1, 2):
        one, two = (tmp_path / f"jobs{j}_label-{value}.stl" for j in (1, 2))
        assert one.read_bytes() == two.read_bytes()


def test_a_shared_pool_starts_with_its_first_task_and_serves_the_next():
    import os

    from fracrecon.pool import shared_pool

    with shared_pool(1) as none:
        assert none is None  # one job: the gaps run in this process
    with shared_pool(2) as pool:
        assert not pool.running  # nothing started before the first gap
        first = {pool.submit(os.getpid).result() for _ in range(6)}
        assert pool.running and os.getpid() not in first
        later = {pool.submit(os.getpid).result() for _ in range(6)}
        assert len(first | later) <= 2  # the same two workers, not a new pool
        pool.shutdown()
        assert not pool.running
        with pytest.raises(RuntimeError):
            pool.submit(os.getpid)


def test_run_lets_its_gap_workers_go_before_the_last_meshing(cli, tmp_path, monkeypatch):
    # idle workers hold memory: the pool is shut down once the last label is solved
    import contextlib

    from fracrecon import cli as command
    from fracrecon import job as jobs

    path = _two_label_nifti(tmp_path)
    pools, open_at_meshing = [], []
    real_pool, real_finish = command.shared_pool, jobs.finish_job

    @contextlib.contextmanager
    def kept(workers):
        with real_pool(workers) as pool:
            pools.append(pool)
            yield pool

    def finish(solved):
        open_at_meshing.append(pools[0].running)
        return real_finish(solved)

    monkeypatch.setattr(command, "shared_pool", kept)
    monkeypatch.setattr(jobs, "finish_job", finish)
    out = tmp_path / "organ.stl"
    result = cli("run", path, "--label", "each", "--jobs", "2", "--nh", "3", "-o", out, "-q")
    assert result.exit_code == 0, result.output
    assert open_at_meshing == [True, False]  # label 1 meshed with the pool up, label 2 not
