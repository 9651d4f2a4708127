"""fracrecon.compare: figures against analytic solids, limits, reconstructions.

``fracrecon compare`` on the command line is tested in tests/test_cli_compare.py.
"""

import math

import nibabel as nib
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from fracrecon.compare import Tolerances, compare, load_surface, surface_samples, voxelize
from fracrecon.errors import InputError, ParameterError
from fracrecon.io import read_stack
from fracrecon.pipeline import reconstruct
from fracrecon.segment import segment_to_mask_stack
from fracrecon.solver import SolverParameters


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=3, radius=10.0)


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


def test_compare_gates_the_reconstruction_of_a_shifted_input(sample_pair):
    # the cylinder pair as `fracrecon run --nh 4` reads it: 1 mm pixels, slices nh apart
    stack = read_stack(sample_pair("cylinder"), default_slice_spacing=4.0)
    masks, _ = segment_to_mask_stack(stack)
    moved = masks.replace_images(np.roll(masks.images, 2, axis=2))  # 2 columns right
    params = SolverParameters(nh=4)
    first, second = (reconstruct(masks, params).to_mesh() for _ in range(2))
    c = compare(second, first)
    assert Tolerances(max_hausdorff=0, min_dice=1).violations(c) == []
    c = compare(reconstruct(moved, params).to_mesh(), first)
    limits = Tolerances(max_hausdorff=0.5, max_volume_change=1)
    assert limits.violations(c) == ["Hausdorff distance 2 mm > 0.5 mm"]
    assert Tolerances().violations(c) == []  # no limit: a report, not a check
    assert c.hausdorff == pytest.approx(2.0)
    assert c.dice < 1 and abs(c.volume_change) < 1e-6
