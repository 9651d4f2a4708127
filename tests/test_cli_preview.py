"""``fracrecon preview`` and ``fracrecon run --preview`` on the command line.

What the pictures show is tested on the library in tests/test_preview.py.
"""

import json
import os
import subprocess
import sys

import nibabel as nib
import numpy as np
import pytest
import trimesh


def test_run_preview_without_matplotlib_stops_before_solving(
    cli, sample_pair, no_matplotlib, tmp_path
):
    # the command line names the extra before solving: no mesh is written
    out = tmp_path / "m.stl"
    result = cli(
        "run", *sample_pair("cylinder"), "--nh", "4", "-o", out, "--preview", tmp_path / "v.png"
    )
    assert result.exit_code == 1
    assert "pip install 'fracrecon[plot]'" in result.output
    assert not out.exists() and not (tmp_path / "v.png").exists()


def test_preview_command_on_a_mesh_file_needs_no_display(png_rgb, tmp_path):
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
    assert png_rgb(out).shape == (480, 256, 3)


def test_preview_command_reconstructs_slice_inputs_with_contours(
    cli, sample_pair, png_rgb, contour_pixels, tmp_path
):
    pytest.importorskip("matplotlib")
    out = tmp_path / "v.png"
    result = cli(
        "preview", *sample_pair("oblique"), "--nh", "4", "--jobs", "1", "-o", out,
        "--width", "320", "--height", "240", "--elev", "40", "--azim", "-100",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    rgb = png_rgb(out)
    assert rgb.shape == (240, 320, 3) and contour_pixels(rgb) > 200
    result = cli(
        "preview", *sample_pair("oblique"), "--nh", "4", "--no-contours", "-o", out, "--force"
    )
    assert result.exit_code == 0, result.output
    assert contour_pixels(png_rgb(out)) == 0


def test_preview_command_refuses_what_it_cannot_do(cli, sample_pair, tmp_path):
    mesh_path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=1).export(mesh_path)
    result = cli("preview", mesh_path, "-o", tmp_path / "v.png", "--contours")
    assert result.exit_code == 2 and "slice inputs" in result.output
    result = cli("preview", mesh_path, "-o", tmp_path / "v.jpg")
    assert result.exit_code == 1 and ".png" in result.output
    result = cli("preview", mesh_path, "-o", tmp_path / "v.png", "--width", "8")
    assert result.exit_code == 2 and "Invalid value for '--width'" in result.output
    result = cli("preview", *sample_pair("oblique"), "--label", "each", "-o", tmp_path / "v.png")
    assert result.exit_code == 2 and "Invalid value for '--label'" in result.output
    result = cli("preview", tmp_path / "missing.stl", "-o", tmp_path / "v.png")
    assert result.exit_code == 1 and "missing.stl" in result.output
    result = cli("preview", mesh_path, "-o", tmp_path / "no" / "v.png")
    assert result.exit_code == 1 and "does not exist" in result.output
    assert not list(tmp_path.glob("*.png"))


def test_preview_command_keeps_an_existing_picture_without_force(cli, png_rgb, tmp_path):
    pytest.importorskip("matplotlib")
    mesh_path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=1).export(mesh_path)
    out = tmp_path / "v.png"
    out.write_bytes(b"old")
    result = cli("preview", mesh_path, "-o", out)
    assert result.exit_code == 1 and "--force" in result.output
    assert out.read_bytes() == b"old"
    assert cli("preview", mesh_path, "-o", out, "--force").exit_code == 0
    png_rgb(out)  # a PNG file now


def test_run_preview_renders_after_the_run(cli, sample_pair, png_rgb, contour_pixels, tmp_path):
    pytest.importorskip("matplotlib")
    out, view = tmp_path / "cyl.stl", tmp_path / "cyl.png"
    cylinder = sample_pair("cylinder")
    result = cli("run", *cylinder, "--nh", "4", "-o", out, "--preview", view, "--json", "-")
    assert result.exit_code == 0, result.output
    (res,) = json.loads(result.stdout)["results"]
    assert res["preview"] == str(view)
    assert out.exists() and contour_pixels(png_rgb(view)) > 100


def test_run_preview_is_checked_before_any_work(cli, sample_pair, tmp_path):
    out = tmp_path / "cyl.stl"
    cylinder = sample_pair("cylinder")
    # a picture that is not a PNG; a folder that is missing (named, and said to be missing)
    missing = tmp_path / "no" / "v.png"
    for bad, message in ((tmp_path / "v.jpg", ".png"), (missing, f"'{missing.parent}'")):
        result = cli("run", *cylinder, "--nh", "4", "-o", out, "--preview", bad)
        assert result.exit_code == 1 and message in result.output
        assert "iterations" not in result.output and not out.exists()
    assert "does not exist" in result.output
    (tmp_path / "v.png").write_bytes(b"old")
    result = cli("run", *cylinder, "--nh", "4", "-o", out, "--preview", tmp_path / "v.png")
    assert result.exit_code == 1 and "--force" in result.output and not out.exists()
    assert (tmp_path / "v.png").read_bytes() == b"old"


def test_run_preview_with_label_each_gives_one_picture_per_label(cli, png_rgb, tmp_path):
    pytest.importorskip("matplotlib")
    labels = np.zeros((24, 24, 3), np.int16)
    labels[3:10, 4:12, :] = 1
    labels[13:21, 10:20, :] = 2
    path = tmp_path / "labels.nii.gz"
    nib.save(nib.Nifti1Image(labels, np.diag([0.8, 0.8, 2.0, 1.0])), path)
    result = cli(
        "run", path, "--label", "each", "--method", "nearest", "--nh", "2",
        "-o", tmp_path / "organ.stl", "--preview", tmp_path / "organ.png",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    for lab in (1, 2):
        assert png_rgb(tmp_path / f"organ_label-{lab}.png").shape == (480, 640, 3)
