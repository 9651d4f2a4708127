"""NIfTI reading and writing, checked against nibabel's own affine arithmetic."""

from __future__ import annotations

import gzip
import itertools
import logging

import nibabel as nib
import numpy as np
import pytest
from nibabel.affines import apply_affine

from fracrecon.errors import InputError, OutputError, ParameterError
from fracrecon.io import read_nifti, read_stack, write_volume
from fracrecon.stack import SliceStack

SHAPE = (5, 6, 7)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def oblique_affine(shear=0.0):
    a = np.eye(4)
    a[:3, :3] = rotation([1, 2, 3], 0.7) @ np.diag([0.8, 1.3, 2.5])
    a[:3, 1] += shear * a[:3, 0]
    a[:3, 3] = [-20.0, 35.5, 12.25]
    return a


def label_volume():
    rng = np.random.default_rng(0)
    return rng.integers(0, 4, size=SHAPE).astype(np.int16)


def save(tmp_path, data, affine, name="vol.nii.gz"):
    path = tmp_path / name
    nib.save(nib.Nifti1Image(data, affine), path)
    return path, nib.load(path).affine  # the affine as stored (float32)


def check_voxels(stack, data, affine, axis):
    """Every voxel: same value, and to_world equals nibabel's apply_affine."""
    others = [a for a in range(3) if a != axis]
    ijk = np.array(list(itertools.product(*(range(n) for n in data.shape))))
    k, x, y = ijk[:, axis], ijk[:, others[0]], ijk[:, others[1]]
    np.testing.assert_array_equal(stack.images[k, y, x], data[tuple(ijk.T)])
    xyp = np.column_stack([x, y, stack.positions[k]])
    np.testing.assert_allclose(stack.to_world(xyp), apply_affine(affine, ijk), atol=1e-9)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_label_volume_along_each_axis(tmp_path, axis):
    data = label_volume()
    path, affine = save(tmp_path, data, oblique_affine())
    stack = read_nifti(path, axis=axis)
    expected_shape = {0: (5, 7, 6), 1: (6, 7, 5), 2: (7, 6, 5)}[axis]
    assert stack.shape == expected_shape
    assert stack.images.dtype == np.int16  # label values stay integers
    assert stack.frame == "RAS"
    assert stack.sources[1] == "vol.nii.gz[1]"
    check_voxels(stack, data, affine, axis)


def test_axis_two_is_transpose_of_each_plane(tmp_path):
    data = label_volume()
    path, _ = save(tmp_path, data, oblique_affine())
    stack = read_stack([path])
    for k in range(SHAPE[2]):
        np.testing.assert_array_equal(stack.images[k], data[:, :, k].T)


def test_sheared_affine_kept_exactly(tmp_path):
    data = label_volume()
    path, affine = save(tmp_path, data, oblique_affine(shear=0.4), name="shear.nii")
    stack = read_nifti(path)
    assert abs(stack.axes[:, 0] @ stack.axes[:, 1]) > 0.1  # not orthogonal
    check_voxels(stack, data, affine, 2)


def test_scaling_applied_when_set(tmp_path):
    data = label_volume()
    img = nib.Nifti1Image(data, np.eye(4))
    img.header.set_slope_inter(2.0, 0.5)
    nib.save(img, tmp_path / "scaled.nii")
    stack = read_nifti(tmp_path / "scaled.nii")
    assert stack.images.dtype == np.float32
    np.testing.assert_array_equal(stack.images[3], data[:, :, 3].T * 2.0 + 0.5)


def test_2d_is_one_slice(tmp_path):
    data = np.arange(30, dtype=np.uint8).reshape(5, 6)
    path, affine = save(tmp_path, data, oblique_affine(), name="flat.nii")
    stack = read_nifti(path)
    assert stack.shape == (1, 6, 5)
    np.testing.assert_array_equal(stack.images[0], data.T)
    world = stack.to_world(np.array([[4.0, 5.0, 0.0]]))[0]
    np.testing.assert_allclose(world, apply_affine(affine, [4, 5, 0]), atol=1e-9)


def test_4d_needs_volume_index(tmp_path):
    data = np.stack([label_volume() + t for t in range(3)], axis=-1)
    path, affine = save(tmp_path, data, oblique_affine(), name="four.nii.gz")
    with pytest.raises(InputError, match="volume_index"):
        read_stack([path])
    stack = read_stack([path], volume_index=2)
    check_voxels(stack, data[..., 2], affine, 2)
    with pytest.raises(InputError, match="out of range"):
        read_nifti(path, volume_index=3)


def test_bad_axis():
    with pytest.raises(ParameterError, match="axis"):
        read_nifti("whatever.nii", axis=3)


def test_corrupt_files(tmp_path):
    good, _ = save(tmp_path, label_volume(), oblique_affine(), name="good.nii.gz")
    blob = good.read_bytes()
    cases = {
        "random.nii.gz": np.random.default_rng(1).bytes(500),
        "truncated.nii.gz": blob[: len(blob) // 2],
        "header_only.nii.gz": gzip.compress(gzip.decompress(blob)[:400]),
        "plain_truncated.nii": gzip.decompress(blob)[:360],
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(InputError, match=name):
            read_stack([tmp_path / name])


def phase_field(shape, seed=3):
    return np.random.default_rng(seed).uniform(-1, 1, size=shape).astype(np.float32)


def world_of(stack, positions):
    z, y, x = np.meshgrid(
        np.arange(len(positions)),
        np.arange(stack.shape[1]),
        np.arange(stack.shape[2]),
        indexing="ij",
    )
    xyp = np.column_stack([x.ravel(), y.ravel(), np.asarray(positions)[z.ravel()]])
    return stack.to_world(xyp)


@pytest.mark.parametrize("frame", ["RAS", "LPS"])
def test_write_volume_round_trip(tmp_path, frame):
    affine = oblique_affine()
    stack = SliceStack(
        images=np.zeros((4, 6, 5)),
        positions=np.array([2.0, 4.5, 7.0, 9.5]),
        spacing=(1.3, 0.8),
        origin=affine[:3, 3],
        axes=affine[:3, :3] / np.linalg.norm(affine[:3, :3], axis=0),
        frame=frame,
    )
    volume = phase_field((4, 6, 5))
    out = write_volume(tmp_path / "phase.nii.gz", volume, stack.positions, stack)
    back = read_nifti(out)
    np.testing.assert_array_equal(back.images, volume)
    assert back.images.dtype == np.float32
    expected = world_of(stack, stack.positions)
    if frame == "LPS":
        expected = expected * [-1, -1, 1]
    np.testing.assert_allclose(world_of(back, back.positions), expected, atol=1e-4)
    header = nib.load(out).header
    assert int(header["sform_code"]) == 1 and int(header["qform_code"]) == 1
    assert header.get_xyzt_units()[0] == "mm"
    np.testing.assert_allclose(nib.load(out).get_qform(), nib.load(out).get_sform(), atol=1e-5)
    assert not list(tmp_path.glob(".*tmp*"))  # atomic write left no temporary file


def test_write_volume_sheared_stack(tmp_path, caplog):
    data = label_volume()
    path, _ = save(tmp_path, data, oblique_affine(shear=0.4), name="shear.nii")
    stack = read_nifti(path)
    volume = phase_field(stack.shape)
    with caplog.at_level(logging.INFO):
        out = write_volume(tmp_path / "out.nii", volume, stack.positions, stack)
    back = read_nifti(out)
    np.testing.assert_allclose(
        world_of(back, back.positions), world_of(stack, stack.positions), atol=1e-4
    )
    assert int(nib.load(out).header["qform_code"]) == 0
    assert "shear" in caplog.text


@pytest.mark.parametrize(
    ("positions", "planes"),
    [([0.0, 1.0, 3.0, 4.0], 5), ([0.0, 1.0, 2.5], 4), ([10.0, 10.5, 12.0, 13.5], 8)],
)
def test_write_volume_resamples_uneven_planes(tmp_path, caplog, positions, planes):
    """A field linear in the stacking position is reproduced exactly by the resampling."""
    stack = SliceStack(images=np.zeros((2, 3, 4)), positions=[0.0, 1.0], origin=[1.0, 2.0, 3.0])
    positions = np.array(positions)
    x = np.arange(4)[None, None, :]
    volume = 0.5 * positions[:, None, None] - 2.0 + 0.1 * x + np.zeros((1, 3, 1))
    with caplog.at_level(logging.INFO):
        out = write_volume(tmp_path / "uneven.nii", volume.astype(np.float32), positions, stack)
    assert "resampled" in caplog.text
    back = read_nifti(out)
    assert len(back) == planes
    world = world_of(back, back.positions).reshape(planes, 3, 4, 3)
    position = world[..., 2] - 3.0  # identity axes: z - origin z
    assert position[0].min() == pytest.approx(positions[0], abs=1e-4)
    assert position[-1].max() == pytest.approx(positions[-1], abs=1e-4)
    assert np.diff(position[:, 0, 0]).max() <= np.diff(positions).min() + 1e-6
    np.testing.assert_allclose(back.images, 0.5 * position - 2.0 + 0.1 * x, atol=1e-4)


def test_write_volume_rejects_bad_arguments(tmp_path):
    stack = SliceStack(images=np.zeros((2, 3, 4)), positions=[0.0, 1.0])
    with pytest.raises(OutputError, match=".nii"):
        write_volume(tmp_path / "out.vtk", np.zeros((2, 3, 4)), [0.0, 1.0], stack)
    with pytest.raises(ParameterError, match="shape"):
        write_volume(tmp_path / "out.nii", np.zeros((2, 4, 3)), [0.0, 1.0], stack)
    with pytest.raises(ParameterError, match="increasing"):
        write_volume(tmp_path / "out.nii", np.zeros((2, 3, 4)), [1.0, 1.0], stack)
    with pytest.raises(OutputError, match="does not exist"):
        write_volume(tmp_path / "no" / "out.nii", np.zeros((2, 3, 4)), [0.0, 1.0], stack)
    assert not list(tmp_path.iterdir())


def test_write_volume_from_a_window_equals_the_full_volume_and_streams(tmp_path):
    import tracemalloc

    rng = np.random.default_rng(3)
    axes = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    stack = SliceStack(
        images=np.zeros((3, 160, 200)),
        positions=[0.0, 10.0, 20.5],
        spacing=(0.7, 0.5),
        origin=[10.0, -20.0, 30.0],
        axes=axes,
        frame="LPS",
    )
    positions = np.append(np.arange(20.0), 20.5)  # uneven: resampled plane by plane
    window = rng.uniform(-1, 1, (21, 40, 30)).astype(np.float32)
    full = np.full((21, 160, 200), -1.0, dtype=np.float32)
    full[:, 100:140, 20:50] = window
    a = write_volume(tmp_path / "full.nii.gz", full, positions, stack)
    tracemalloc.start()
    try:
        b = write_volume(tmp_path / "win.nii.gz", window, positions, stack, offset=(100, 20))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    ia, ib = nib.load(a), nib.load(b)
    np.testing.assert_array_equal(ia.affine, ib.affine)
    np.testing.assert_array_equal(ia.get_fdata(), ib.get_fdata())
    assert ib.shape == (200, 160, 22)  # 0..20.5 mm at about the smallest spacing, 1 mm
    # a few slice-sized planes at a time, not the full (22, 160, 200) float32 volume
    assert peak < 0.25 * 22 * 160 * 200 * 4, peak
    with pytest.raises(ParameterError, match="does not fit"):
        write_volume(tmp_path / "bad.nii", window, positions, stack, offset=(130, 20))


def test_write_volume_takes_a_window_at_the_slice_corner(tmp_path):
    # a crop window starting at row 0, column 0 (foreground near the corner) is a window
    # like any other, not a full-size volume of the wrong shape
    stack = SliceStack(images=np.zeros((2, 10, 12)), positions=[0.0, 1.0])
    window = np.arange(2 * 4 * 5, dtype=np.float32).reshape(2, 4, 5)
    out = write_volume(tmp_path / "corner.nii", window, [0.0, 1.0], stack, offset=(0, 0))
    data = nib.load(out).get_fdata().transpose(2, 1, 0)
    np.testing.assert_array_equal(data[:, :4, :5], window)
    assert np.all(data[:, 4:, :] == -1) and np.all(data[:, :, 5:] == -1)
