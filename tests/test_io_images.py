"""Plain image files and the read_stack dispatch."""

from __future__ import annotations

import imageio.v3 as iio
import nibabel as nib
import numpy as np
import pytest
import tifffile
from PIL import Image

from fracrecon.errors import InputError, ParameterError
from fracrecon.io import SUPPORTED, read_image, read_stack

LUMA = np.array([0.2125, 0.7154, 0.0721])  # ITU-R BT.709, as skimage.color.rgb2gray


def ramp(dtype=np.uint8, top=255, shape=(5, 7)):
    return (np.arange(np.prod(shape)).reshape(shape) * top // (np.prod(shape) - 1)).astype(dtype)


def test_gray_8_bit_png(tmp_path):
    data = ramp()
    iio.imwrite(tmp_path / "g.png", data)
    image = read_image(tmp_path / "g.png")
    assert image.dtype == np.uint8
    np.testing.assert_array_equal(image, data)


@pytest.mark.parametrize("name", ["g16.png", "g16.tif"])
def test_gray_16_bit(tmp_path, name):
    data = ramp(np.uint16, 65535)
    if name.endswith(".tif"):
        tifffile.imwrite(tmp_path / name, data)
    else:
        iio.imwrite(tmp_path / name, data)
    image = read_image(tmp_path / name)
    assert image.dtype == np.uint16
    np.testing.assert_array_equal(image, data)


def test_rgb_and_rgba_give_luminance_in_channel_scale(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, size=(4, 6, 1), dtype=np.uint8)
    iio.imwrite(tmp_path / "c.png", rgb)
    iio.imwrite(tmp_path / "ca.png", np.concatenate([rgb, alpha], axis=-1))
    expected = rgb.astype(float) @ LUMA
    for name in ("c.png", "ca.png"):
        image = read_image(tmp_path / name)
        assert image.shape == (4, 6)
        np.testing.assert_allclose(image, expected, atol=1e-9)


def test_gray_alpha_keeps_its_shape(tmp_path):
    gray = ramp(shape=(3, 4))
    Image.fromarray(gray).convert("LA").save(tmp_path / "la.png")
    np.testing.assert_array_equal(read_image(tmp_path / "la.png"), gray)


def test_palette_png(tmp_path):
    palette = [(0, 0, 0), (255, 0, 0), (0, 200, 0), (10, 20, 250)]
    index = np.array([[0, 1, 2, 3], [3, 2, 1, 0], [1, 1, 3, 3]], dtype=np.uint8)
    img = Image.new("P", (index.shape[1], index.shape[0]))
    img.putdata(index.ravel().tolist())
    img.putpalette([v for rgb in palette for v in rgb])
    img.save(tmp_path / "p.png")
    with Image.open(tmp_path / "p.png") as written:
        assert written.mode == "P"
    expected = np.array(palette, dtype=float)[index] @ LUMA
    np.testing.assert_allclose(read_image(tmp_path / "p.png"), expected, atol=1e-9)


def test_one_bit_png_is_zero_one(tmp_path):
    mask = ramp() > 100
    Image.fromarray(mask).save(tmp_path / "b.png")
    with Image.open(tmp_path / "b.png") as written:
        assert written.mode == "1"
    image = read_image(tmp_path / "b.png")
    assert image.dtype == np.uint8
    np.testing.assert_array_equal(image, mask.astype(np.uint8))


def test_stack_in_given_order_with_spacing(tmp_path):
    paths = []
    for name, value in [("c.png", 10), ("a.png", 20), ("b.png", 30)]:
        iio.imwrite(tmp_path / name, np.full((4, 5), value, np.uint8))
        paths.append(tmp_path / name)
    stack = read_stack(paths, default_slice_spacing=2.5)
    assert stack.sources == ("c.png", "a.png", "b.png")
    np.testing.assert_array_equal(stack.images[:, 0, 0], [10, 20, 30])
    np.testing.assert_allclose(stack.positions, [0.0, 2.5, 5.0])
    assert stack.spacing == (1.0, 1.0) and stack.frame == "RAS"
    np.testing.assert_array_equal(stack.axes, np.eye(3))
    stack = read_stack(paths, spacing=(0.5, 0.25, 3.0))
    assert stack.spacing == (0.25, 0.5)  # (dy, dx)
    np.testing.assert_allclose(stack.positions, [0.0, 3.0, 6.0])
    assert len(read_stack(paths[:1])) == 1


def test_png_detected_without_suffix(tmp_path):
    iio.imwrite(tmp_path / "slice.png", ramp())
    (tmp_path / "slice").write_bytes((tmp_path / "slice.png").read_bytes())
    np.testing.assert_array_equal(read_stack([tmp_path / "slice"]).images[0], ramp())


def test_shape_mismatch(tmp_path):
    iio.imwrite(tmp_path / "a.png", np.zeros((4, 5), np.uint8))
    iio.imwrite(tmp_path / "b.png", np.zeros((5, 4), np.uint8))
    with pytest.raises(InputError, match=r"'b.png' has shape \(5, 4\).*'a.png' has shape \(4, 5\)"):
        read_stack([tmp_path / "a.png", tmp_path / "b.png"])


def test_garbage_and_truncated_png(tmp_path):
    (tmp_path / "noise.png").write_bytes(np.random.default_rng(0).bytes(300))
    iio.imwrite(
        tmp_path / "full.png",
        np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8),
    )
    blob = (tmp_path / "full.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(blob[: len(blob) // 2])
    (tmp_path / "empty.tif").write_bytes(b"")
    for name, fmt in [("noise.png", "PNG"), ("cut.png", "PNG"), ("empty.tif", "TIFF")]:
        with pytest.raises(InputError, match=rf"{name}.*{fmt}"):
            read_stack([tmp_path / name])


def test_unknown_suffix_lists_supported_formats(tmp_path):
    (tmp_path / "scan.xyz").write_text("hello")
    with pytest.raises(InputError, match="unsupported format") as info:
        read_stack([tmp_path / "scan.xyz"])
    assert SUPPORTED in str(info.value)
    for suffix in (".png", ".nii.gz", ".dcm"):
        assert suffix in str(info.value)


def test_missing_path(tmp_path):
    with pytest.raises(InputError, match="missing.png.*does not exist"):
        read_stack([tmp_path / "missing.png"])


def test_mixed_families(tmp_path):
    iio.imwrite(tmp_path / "a.png", np.zeros((4, 5), np.uint8))
    nib.save(nib.Nifti1Image(np.zeros((4, 5, 2), np.uint8), np.eye(4)), tmp_path / "v.nii")
    with pytest.raises(InputError, match="mix formats"):
        read_stack([tmp_path / "a.png", tmp_path / "v.nii"])
    with pytest.raises(InputError, match="one NIfTI"):
        read_stack([tmp_path / "v.nii", tmp_path / "v.nii"])
    with pytest.raises(InputError, match="folder"):
        read_stack([tmp_path, tmp_path / "a.png"])


@pytest.mark.parametrize(
    "kwargs",
    [
        {"spacing": (1.0, 0.0, 1.0)},
        {"spacing": (1.0, 1.0)},
        {"default_slice_spacing": -1.0},
        {"axis": 3},
    ],
)
def test_bad_parameters(tmp_path, kwargs):
    iio.imwrite(tmp_path / "a.png", np.zeros((4, 5), np.uint8))
    with pytest.raises(ParameterError):
        read_stack([tmp_path / "a.png"], **kwargs)
