"""The committed sample_slices/ are what tools/make_sample_slices.py writes, and are right."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from fracrecon.segment import segment

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_slices"
SCRIPT = ROOT / "tools" / "make_sample_slices.py"
N = 64

# Analytic areas on the unit square, written out from the paper's Section 4 formulas:
# sqrt(a (x-cx)^2 + b (y-cy)^2) < r is an ellipse of area pi r^2 / sqrt(a b).
DISK_02 = math.pi * 0.2**2
AREAS = {
    "oblique_top": DISK_02,
    "oblique_bottom": DISK_02,
    "cylinder_top": DISK_02,
    "cylinder_bottom": DISK_02,
    "two_cylinders_top": 2 * math.pi * 0.15**2,
    "two_cylinders_bottom": 2 * math.pi * 0.15**2,
    "fig6a_top": math.pi * 0.2**2 / math.sqrt(0.5),
    "fig6a_bottom": math.pi * 0.2**2 / math.sqrt(0.5),
    "fig6b_top": DISK_02,
    "fig6b_bottom": 0.6**2,
    "fig6c_top": 2 * math.pi * 0.15**2 / math.sqrt(0.5),
    "fig6c_bottom": math.pi * 0.3**2 / math.sqrt(0.5),
    "fig6d_top": 3 * math.pi * 0.12**2 / math.sqrt(0.5),
    "fig6d_bottom": math.pi * 0.3**2 / math.sqrt(0.5),
    "moving_disk_top": math.pi * 0.15**2,
    "moving_disk_bottom": math.pi * 0.15**2,
}


def load_script():
    spec = importlib.util.spec_from_file_location("make_sample_slices", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    # dataclasses look their module up in sys.modules while the script runs
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


def read(name: str) -> np.ndarray:
    from skimage.io import imread

    return imread(SAMPLES / f"{name}.png")


def test_regenerating_gives_the_committed_files(tmp_path):
    written = load_script().write_samples(tmp_path)
    names = sorted(p.name for p in written)
    assert names == sorted([f"{n}.png" for n in AREAS] + ["README.md"])
    for name in names:
        committed = SAMPLES / name
        assert committed.exists(), f"{name} is not committed; run tools/make_sample_slices.py"
        assert (tmp_path / name).read_bytes() == committed.read_bytes(), (
            f"sample_slices/{name} differs from what tools/make_sample_slices.py writes"
        )


@pytest.mark.parametrize("name", sorted(AREAS))
def test_images_are_64x64_masks_with_the_analytic_area(name):
    image = read(name)
    assert image.shape == (N, N) and image.dtype == np.uint8
    assert set(np.unique(image)) == {0, 255}
    count = int(np.count_nonzero(image))
    assert count == pytest.approx(AREAS[name] * N * N, rel=0.03)
    # The README reports the same count.
    readme = (SAMPLES / "README.md").read_text(encoding="utf-8")
    case, side = name.rsplit("_", 1)
    row = next(line for line in readme.splitlines() if f"`{case}_top.png`" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert int(cells[-2 if side == "top" else -1]) == count


def test_orientation_x_is_column_y_is_row():
    # oblique_top is centred at (x, y) = (0.6, 0.5): column 0.6*64 - 0.5, row 0.5*64 - 0.5.
    for name, cx in (("oblique_top", 0.6), ("oblique_bottom", 0.4)):
        rows, cols = np.nonzero(read(name))
        assert cols.mean() == pytest.approx(cx * N - 0.5, abs=0.25)
        assert rows.mean() == pytest.approx(0.5 * N - 0.5, abs=0.25)
    # fig6a_top is stretched along y (rows), fig6a_bottom along x (columns).
    rows, cols = np.nonzero(read("fig6a_top"))
    assert np.ptp(rows) > np.ptp(cols)
    np.testing.assert_array_equal(read("fig6a_bottom"), read("fig6a_top").T)
    # fig6d_top: one ellipse on the left half at mid height, two on the right.
    top = read("fig6d_top") > 0
    assert top[:, : N // 2].any() and top[:, N // 2 :].any()
    assert not top[N // 2, N // 2 :].any()


def test_the_moving_disk_moves_more_than_its_diameter():
    bottom, top = read("moving_disk_bottom") > 0, read("moving_disk_top") > 0
    assert not (bottom & top).any()  # the two sections do not overlap
    (rb, cb), (rt, ct) = (np.argwhere(m).mean(axis=0) for m in (bottom, top))
    diameter = 2 * 0.15 * N  # pixels
    assert math.hypot(rt - rb, ct - cb) > diameter
    assert ct - cb == pytest.approx(0.5 * N, abs=0.25) and rt == pytest.approx(rb)
    # the gap between them is wider than a disk's radius: no shared edge or corner
    assert not (ndimage.binary_dilation(bottom, iterations=int(0.15 * N)) & top).any()
    np.testing.assert_array_equal(np.roll(bottom, N // 2, axis=1), top)


def test_square_is_closed_interval():
    # Pixel centres (i + 0.5)/64 in [0.2, 0.8]: i = 13 .. 50.
    expected = np.zeros((N, N), dtype=np.uint8)
    expected[13:51, 13:51] = 255
    np.testing.assert_array_equal(read("fig6b_bottom"), expected)


def test_default_segmentation_recovers_the_masks():
    stack = np.stack([read("oblique_bottom"), read("oblique_top")])
    result = segment(stack)
    np.testing.assert_array_equal(result.mask, stack == 255)
    assert result.empty_slices == ()
