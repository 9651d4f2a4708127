"""Pictures: fracrecon.preview against the meshes and slices they draw.

``fracrecon preview`` and ``fracrecon run --preview`` are tested in tests/test_cli_preview.py.
"""

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from fracrecon import FracreconError, SliceStack, SolverParameters, reconstruct
from fracrecon.preview import (
    check_preview_path,
    decimate,
    render_mesh,
    render_reconstruction,
    slice_contours,
)


def _disk_stack(spacing=(1.0, 1.0), axes=None, origin=(0.0, 0.0, 0.0)):
    yy, xx = np.mgrid[:40, :40]
    bottom = (yy - 20) ** 2 + (xx - 17) ** 2 < 10**2
    top = (yy - 20) ** 2 + (xx - 23) ** 2 < 9**2
    return SliceStack(
        images=np.stack([bottom, top]).astype(np.uint8),
        positions=np.array([0.0, 6.0]),
        spacing=spacing,
        origin=np.asarray(origin),
        axes=np.eye(3) if axes is None else axes,
    )


@pytest.fixture(scope="module")
def disk_rec():
    return reconstruct(_disk_stack(), SolverParameters(nh=4), method="sdf")


# ---------------------------------------------------------------- library


def test_preview_of_a_mesh_is_a_png_of_the_asked_size(png_rgb, contour_pixels, tmp_path):
    pytest.importorskip("matplotlib")
    out = render_mesh(
        trimesh.creation.icosphere(subdivisions=2), tmp_path / "v.png", width=300, height=200
    )
    rgb = png_rgb(out)
    assert rgb.shape == (200, 300, 3)
    background = (rgb == 255).all(axis=-1).mean()
    assert 0.2 < background < 0.95  # a surface is drawn, and it fits in the picture
    assert contour_pixels(rgb) == 0  # no contours asked for
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically


def test_shading_follows_the_face_normals(png_rgb, tmp_path):
    pytest.importorskip("matplotlib")
    box = trimesh.creation.box(extents=(10, 10, 10))
    rgb = png_rgb(render_mesh(box, tmp_path / "box.png", elev=30, azim=-60, width=200, height=200))
    shades = {tuple(c) for c in rgb.reshape(-1, 3)[(rgb.reshape(-1, 3) < 250).any(axis=1)]}
    # the three visible faces of the cube get three clearly different grey levels
    levels = sorted({int(np.mean(c)) // 12 for c in shades})
    assert len(levels) >= 3


def test_slice_contours_lie_on_the_mesh_in_world_coordinates():
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    axes = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    stack = _disk_stack(spacing=(0.7, 1.3), axes=axes, origin=(5.0, -3.0, 40.0))
    rec = reconstruct(stack, SolverParameters(nh=4), method="sdf")
    mesh = rec.to_mesh()
    lines = slice_contours(rec.masks, stack)
    assert len(lines) == 2
    for line in lines:
        np.testing.assert_allclose(line[0], line[-1])  # closed
    points = np.concatenate(lines)
    distance, _ = cKDTree(mesh.vertices).query(points)
    assert distance.max() < 1e-6  # the surface passes through every slice contour
    np.testing.assert_allclose(np.unique(np.round(points[:, 2], 9)), [40.0, 46.0])


def test_slice_contours_keep_at_most_max_slices_with_both_ends():
    masks = np.zeros((30, 12, 12), bool)
    masks[:, 4:8, 4:8] = True
    stack = SliceStack(images=masks.astype(np.uint8), positions=np.arange(30.0))
    lines = slice_contours(masks, stack, max_slices=5)
    heights = sorted({float(line[0, 2]) for line in lines})
    assert len(heights) == 5 and heights[0] == 0.0 and heights[-1] == 29.0
    assert len(slice_contours(masks, stack, max_slices=None)) == 30


def test_reconstruction_preview_draws_the_contours(png_rgb, contour_pixels, tmp_path, disk_rec):
    pytest.importorskip("matplotlib")
    with_lines = png_rgb(render_reconstruction(disk_rec, tmp_path / "a.png", width=320, height=240))
    without = png_rgb(
        render_reconstruction(disk_rec, tmp_path / "b.png", contours=False, width=320, height=240)
    )
    assert with_lines.shape == (240, 320, 3)
    assert contour_pixels(with_lines) > 200
    assert contour_pixels(without) == 0


def test_decimate_bounds_the_face_count_and_keeps_the_shape():
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=10.0)  # 81920 faces
    coarse = decimate(sphere, 4000)
    assert 500 < len(coarse.faces) <= 4000
    np.testing.assert_allclose(coarse.bounds, sphere.bounds, atol=1.0)
    assert decimate(coarse, 4000) is coarse


def test_big_meshes_are_decimated_before_drawing(png_rgb, tmp_path):
    pytest.importorskip("matplotlib")
    sphere = trimesh.creation.icosphere(subdivisions=6)
    rgb = png_rgb(render_mesh(sphere, tmp_path / "s.png", width=160, height=120, max_faces=3000))
    assert rgb.shape == (120, 160, 3)


@pytest.mark.parametrize("name", ["view.jpg", "view", "view.png.gz"])
def test_preview_path_must_be_a_png(tmp_path, name):
    with pytest.raises(FracreconError, match=r"\.png"):
        check_preview_path(tmp_path / name)


def test_missing_matplotlib_names_the_extra(no_matplotlib, tmp_path):
    with pytest.raises(FracreconError, match=r"pip install 'fracrecon\[plot\]'"):
        check_preview_path(tmp_path / "v.png")
