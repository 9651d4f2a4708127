"""fracrecon compare: figures against analytic solids, limits, the CLI; determinism of run."""

import json
import math
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from PIL import Image
from scipy.spatial import cKDTree

from fracrecon.cli import main
from fracrecon.compare import Tolerances, compare, load_surface, surface_samples, voxelize
from fracrecon.errors import InputError, ParameterError

SAMPLES = Path(__file__).resolve().parent.parent / "sample_slices"


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=3, radius=10.0)


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_a_mesh_against_itself_is_identical(sphere):
    c = compare(sphere, sphere.copy())
    assert (c.volume_change, c.area_change, c.dice) == (0.0, 0.0, 1.0)
    assert (c.hd95, c.hausdorff, c.assd) == (0.0, 0.0, 0.0)
    assert c.watertight


def test_a_shifted_sphere(sphere):
    shifted = sphere.copy().apply_translation([1.0, 0.0, 0.0])
    c = compare(shifted, sphere)
    assert abs(c.volume_change) < 1e-9
    # the exact Hausdorff distance of two unit-shifted spheres is the shift
    assert c.hausdorff == pytest.approx(1.0, abs=c.sample_spacing)
    assert c.hausdorff <= 1.0 + 1e-9  # never above the truth: exact point-triangle distances
    # Dice of two spheres of radius R whose centres are d apart: lens / sphere volume
    r, d = 10.0, 1.0
    lens = math.pi * (4 * r + d) * (2 * r - d) ** 2 / 12
    assert c.dice == pytest.approx(lens / (4 / 3 * math.pi * r**3), abs=0.005)


def test_concentric_spheres():
    small = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    large = trimesh.creation.icosphere(subdivisions=4, radius=11.0)
    c = compare(large, small)
    assert c.volume_change == pytest.approx(100 * (11**3 / 10**3 - 1), abs=0.5)
    assert c.area_change == pytest.approx(100 * (11**2 / 10**2 - 1), abs=0.5)
    assert c.dice == pytest.approx(2 * 10**3 / (10**3 + 11**3), abs=0.003)
    assert (c.assd, c.hd95, c.hausdorff) == pytest.approx((1.0, 1.0, 1.0), abs=0.02)


def test_samples_cover_every_triangle_within_the_spacing():
    box = trimesh.creation.box([4.0, 2.0, 1.0])
    points, owners = surface_samples(box, 0.25)
    assert set(owners.tolist()) == set(range(len(box.faces)))
    # random surface points are all within the spacing of a sample
    probe, _ = trimesh.sample.sample_surface(box, 500, seed=1)
    assert cKDTree(points).query(probe)[0].max() <= 0.25
    a, _ = surface_samples(box, 0.25)  # deterministic
    np.testing.assert_array_equal(a, points)


def test_voxelize_a_box_exactly():
    box = trimesh.creation.box([4.0, 2.0, 1.0])  # centred on the origin
    inside = voxelize(box, np.array([-2.75, -1.75, -1.25]), 0.5, (12, 8, 6))
    assert inside.sum() == 8 * 4 * 2  # voxel centres inside a 4 x 2 x 1 box, pitch 0.5


def test_tolerances():
    c = compare(trimesh.creation.box([2, 2, 2]), trimesh.creation.box([2, 2, 2.2]))
    assert Tolerances(max_volume_change=10).violations(c) == []
    reasons = Tolerances(max_volume_change=5, max_hausdorff=0.05, min_dice=0.99).violations(c)
    assert reasons == [
        "Hausdorff distance 0.1 mm > 0.05 mm",
        "volume change -9.091% exceeds 5%",
        "Dice 0.9551 < 0.99",
    ]
    assert c.dice == pytest.approx(2 * 8 / (8 + 8.8), abs=0.005)  # voxelisation error
    with pytest.raises(ParameterError, match="min_dice"):
        Tolerances(min_dice=2)
    with pytest.raises(ParameterError, match="max_hausdorff"):
        Tolerances(max_hausdorff=-1)


def test_nifti_volumes_are_compared_through_their_surface(tmp_path):
    mask = np.zeros((20, 20, 20), dtype=np.uint8)
    mask[5:15, 5:15, 5:15] = 1
    path = tmp_path / "cube.nii.gz"
    nib.save(nib.Nifti1Image(mask, np.diag([0.5, 0.5, 2.0, 1.0])), path)
    surface = load_surface(path)
    # the surface runs halfway between voxel centres: a 5 x 5 x 20 mm box, less what
    # marching cubes cuts off its edges and corners
    assert surface.volume == pytest.approx(5.0 * 5.0 * 20.0, rel=0.02)
    assert surface.is_watertight
    with pytest.raises(InputError, match="does not exist"):
        load_surface(tmp_path / "missing.stl")
    (tmp_path / "x.txt").write_text("no")
    with pytest.raises(InputError, match="cannot compare"):
        load_surface(tmp_path / "x.txt")


def _shifted_pair(tmp_path, columns):
    paths = []
    for side in ("bottom", "top"):
        image = np.array(Image.open(SAMPLES / f"cylinder_{side}.png"))
        path = tmp_path / f"shift{columns}_{side}.png"
        Image.fromarray(np.roll(image, columns, axis=1)).save(path)
        paths.append(path)
    return paths


def test_run_is_byte_identical_and_compare_gates_a_shifted_input(tmp_path):
    pair = [SAMPLES / "cylinder_bottom.png", SAMPLES / "cylinder_top.png"]
    first, second, moved = tmp_path / "a.stl", tmp_path / "b.stl", tmp_path / "c.stl"
    for out in (first, second):
        result = _run("run", *pair, "--nh", "4", "-o", out, "-q")
        assert result.exit_code == 0, result.output
    assert first.read_bytes() == second.read_bytes()

    result = _run("compare", second, first, "--max-hausdorff", "0", "--min-dice", "1")
    assert result.exit_code == 0, result.output
    assert "within every limit" in result.output

    result = _run("run", *_shifted_pair(tmp_path, 2), "--nh", "4", "-o", moved, "-q")
    assert result.exit_code == 0, result.output
    result = _run("compare", moved, first, "--max-hausdorff", "0.5", "--max-volume-change", "1")
    assert result.exit_code == 1
    assert result.output.splitlines()[-1] == "outside: Hausdorff distance 2 mm > 0.5 mm"

    result = _run("compare", moved, first, "--json", "-")
    assert result.exit_code == 0  # no limit: a report, not a check
    report = json.loads(result.stdout)
    assert report["hausdorff"] == pytest.approx(2.0) and report["within"]
    assert report["dice"] < 1 and abs(report["volume_change"]) < 1e-6


def test_compare_cli_errors(tmp_path):
    result = _run("compare", tmp_path / "a.stl", tmp_path / "b.stl")
    assert result.exit_code == 1 and "does not exist" in result.output
    result = _run("compare", "a.stl", "b.stl", "--min-dice", "1.5")
    assert result.exit_code == 2 and "--min-dice" in result.output
