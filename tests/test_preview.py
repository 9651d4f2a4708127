"""Pictures: fracrecon.preview, ``fracrecon preview`` and ``fracrecon run --preview``."""

import builtins
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from scipy.spatial import cKDTree

from fracrecon import FracreconError, SliceStack, SolverParameters, reconstruct
from fracrecon.cli import main
from fracrecon.preview import (
    CONTOUR_COLOR,
    check_preview_path,
    decimate,
    render_mesh,
    render_reconstruction,
    slice_contours,
)

SAMPLES = Path(__file__).resolve().parent.parent / "sample_slices"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _pair(name):
    return SAMPLES / f"{name}_bottom.png", SAMPLES / f"{name}_top.png"


def _image(path):
    pil = pytest.importorskip("PIL.Image")
    assert Path(path).read_bytes()[:8] == PNG_MAGIC
    with pil.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _contour_pixels(rgb):
    """Pixels within a small distance of the contour colour."""
    target = np.asarray(CONTOUR_COLOR) * 255
    return int((np.abs(rgb.astype(float) - target).max(axis=-1) < 40).sum())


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


def test_preview_of_a_mesh_is_a_png_of_the_asked_size(tmp_path):
    pytest.importorskip("matplotlib")
    out = render_mesh(
        trimesh.creation.icosphere(subdivisions=2), tmp_path / "v.png", width=300, height=200
    )
    rgb = _image(out)
    assert rgb.shape == (200, 300, 3)
    background = (rgb == 255).all(axis=-1).mean()
    assert 0.2 < background < 0.95  # a surface is drawn, and it fits in the picture
    assert _contour_pixels(rgb) == 0  # no contours asked for
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically


def test_shading_follows_the_face_normals(tmp_path):
    pytest.importorskip("matplotlib")
    box = trimesh.creation.box(extents=(10, 10, 10))
    rgb = _image(render_mesh(box, tmp_path / "box.png", elev=30, azim=-60, width=200, height=200))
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


def test_reconstruction_preview_draws_the_contours(tmp_path, disk_rec):
    pytest.importorskip("matplotlib")
    with_lines = _image(render_reconstruction(disk_rec, tmp_path / "a.png", width=320, height=240))
    without = _image(
        render_reconstruction(disk_rec, tmp_path / "b.png", contours=False, width=320, height=240)
    )
    assert with_lines.shape == (240, 320, 3)
    assert _contour_pixels(with_lines) > 200
    assert _contour_pixels(without) == 0


def test_decimate_bounds_the_face_count_and_keeps_the_shape():
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=10.0)  # 81920 faces
    coarse = decimate(sphere, 4000)
    assert 500 < len(coarse.faces) <= 4000
    np.testing.assert_allclose(coarse.bounds, sphere.bounds, atol=1.0)
    assert decimate(coarse, 4000) is coarse


def test_big_meshes_are_decimated_before_drawing(tmp_path):
    pytest.importorskip("matplotlib")
    sphere = trimesh.creation.icosphere(subdivisions=6)
    rgb = _image(render_mesh(sphere, tmp_path / "s.png", width=160, height=120, max_faces=3000))
    assert rgb.shape == (120, 160, 3)


@pytest.mark.parametrize("name", ["view.jpg", "view", "view.png.gz"])
def test_preview_path_must_be_a_png(tmp_path, name):
    with pytest.raises(FracreconError, match=r"\.png"):
        check_preview_path(tmp_path / name)


def test_missing_matplotlib_names_the_extra(monkeypatch, tmp_path):
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name.split(".")[0] in ("matplotlib", "mpl_toolkits"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    with pytest.raises(FracreconError, match=r"pip install 'fracrecon\[plot\]'"):
        check_preview_path(tmp_path / "v.png")
    # the command line says so before solving: no mesh is written
    out = tmp_path / "m.stl"
    result = _run(
        "run", *_pair("cylinder"), "--nh", "4", "-o", out, "--preview", tmp_path / "v.png"
    )
    assert result.exit_code == 1
    assert "pip install 'fracrecon[plot]'" in result.output
    assert not out.exists() and not (tmp_path / "v.png").exists()


# ---------------------------------------------------------------- command line


def test_preview_command_on_a_mesh_file_needs_no_display(tmp_path):
    pytest.importorskip("matplotlib")
    mesh_path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=3).export(mesh_path)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "TkAgg"  # an interactive backend asked for: never loaded
    out = tmp_path / "view.png"
    done = subprocess.run(
        [sys.executable, "-m", "fracrecon.cli", "preview", mesh_path, "-o", out, "--width", "256"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "preview" in done.stdout and "1 body" in done.stdout
    assert _image(out).shape == (480, 256, 3)


def test_preview_command_reconstructs_slice_inputs_with_contours(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "v.png"
    result = _run(
        "preview", *_pair("oblique"), "--nh", "4", "--jobs", "1", "-o", out,
        "--width", "320", "--height", "240", "--elev", "40", "--azim", "-100",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    rgb = _image(out)
    assert rgb.shape == (240, 320, 3) and _contour_pixels(rgb) > 200
    result = _run("preview", *_pair("oblique"), "--nh", "4", "--no-contours", "-o", out, "--force")
    assert result.exit_code == 0, result.output
    assert _contour_pixels(_image(out)) == 0


def test_preview_command_refuses_what_it_cannot_do(tmp_path):
    mesh_path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=1).export(mesh_path)
    result = _run("preview", mesh_path, "-o", tmp_path / "v.png", "--contours")
    assert result.exit_code == 2 and "slice inputs" in result.output
    result = _run("preview", mesh_path, "-o", tmp_path / "v.jpg")
    assert result.exit_code == 1 and ".png" in result.output
    result = _run("preview", mesh_path, "-o", tmp_path / "v.png", "--width", "8")
    assert result.exit_code == 2
    result = _run("preview", *_pair("oblique"), "--label", "each", "-o", tmp_path / "v.png")
    assert result.exit_code == 2
    result = _run("preview", tmp_path / "missing.stl", "-o", tmp_path / "v.png")
    assert result.exit_code == 1 and "missing.stl" in result.output
    result = _run("preview", mesh_path, "-o", tmp_path / "no" / "v.png")
    assert result.exit_code == 1 and "does not exist" in result.output
    assert not list(tmp_path.glob("*.png"))


def test_preview_command_keeps_an_existing_picture_without_force(tmp_path):
    pytest.importorskip("matplotlib")
    mesh_path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=1).export(mesh_path)
    out = tmp_path / "v.png"
    out.write_bytes(b"old")
    result = _run("preview", mesh_path, "-o", out)
    assert result.exit_code == 1 and "--force" in result.output
    assert out.read_bytes() == b"old"
    assert _run("preview", mesh_path, "-o", out, "--force").exit_code == 0
    assert out.read_bytes()[:8] == PNG_MAGIC


def test_run_preview_renders_after_the_run(tmp_path):
    pytest.importorskip("matplotlib")
    out, view = tmp_path / "cyl.stl", tmp_path / "cyl.png"
    args = ("run", *_pair("cylinder"), "--nh", "4", "-o", out, "--preview", view, "--json", "-")
    result = _run(*args)
    assert result.exit_code == 0, result.output
    (res,) = json.loads(result.stdout)["results"]
    assert res["preview"] == str(view)
    assert out.exists() and _contour_pixels(_image(view)) > 100


def test_run_preview_is_checked_before_any_work(tmp_path):
    out = tmp_path / "cyl.stl"
    for bad, message in ((tmp_path / "v.jpg", ".png"), (tmp_path / "no" / "v.png", "no")):
        result = _run("run", *_pair("cylinder"), "--nh", "4", "-o", out, "--preview", bad)
        assert result.exit_code == 1 and message in result.output
        assert "iterations" not in result.output and not out.exists()
    (tmp_path / "v.png").write_bytes(b"old")
    result = _run(
        "run", *_pair("cylinder"), "--nh", "4", "-o", out, "--preview", tmp_path / "v.png"
    )
    assert result.exit_code == 1 and "--force" in result.output and not out.exists()
    assert (tmp_path / "v.png").read_bytes() == b"old"


def test_run_preview_with_label_each_gives_one_picture_per_label(tmp_path):
    pytest.importorskip("matplotlib")
    labels = np.zeros((24, 24, 3), np.int16)
    labels[3:10, 4:12, :] = 1
    labels[13:21, 10:20, :] = 2
    path = tmp_path / "labels.nii.gz"
    nib.save(nib.Nifti1Image(labels, np.diag([0.8, 0.8, 2.0, 1.0])), path)
    result = _run(
        "run", path, "--label", "each", "--method", "nearest", "--nh", "2",
        "-o", tmp_path / "organ.stl", "--preview", tmp_path / "organ.png",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    for lab in (1, 2):
        assert _image(tmp_path / f"organ_label-{lab}.png").shape == (480, 640, 3)
