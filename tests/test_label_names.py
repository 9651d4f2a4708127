"""``--label NAME``: a segment of a 3D Slicer segmentation picked by its name.

The segmentations are written by hand, as in ``test_io_nrrd.py``: one label volume of
three segments (``'right lung'`` label 5, ``'left lung'`` label 4, ``'heart'`` label 3),
and two overlapping segments in two layers, both label 1.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from test_errors import _one_error_line
from test_io_nrrd import FAST, ball, nrrd_bytes, segment_keys

from fracrecon.errors import InputError, ParameterError
from fracrecon.io import read_stack
from fracrecon.segment import Segmentation, segment, segment_to_mask_stack

CHEST = (("right lung", 5, 0), ("left lung", 4, 0), ("heart", 3, 0))


def chest(tmp_path, segments=CHEST, name="chest.seg.nrrd"):
    """A label volume: a ball of label 5 and a block of label 4 beside it."""
    data = ball(value=5)
    data[19:23, 1:5, 1:4] = 4
    path = tmp_path / name
    path.write_bytes(nrrd_bytes(data, keys=segment_keys(*segments)))
    return path


def overlapping(tmp_path):
    """Liver (layer 0) and, inside it, Tumor (layer 1), both label 1."""
    liver, tumor = ball(radius=6.0), np.zeros((24, 20, 5), np.uint8)
    tumor[8:16, 6:13, 0:5] = 1
    path = tmp_path / "overlap.seg.nrrd"
    keys = segment_keys(("Liver", 1, 0), ("Tumor", 1, 1))
    path.write_bytes(nrrd_bytes(np.stack([liver, tumor]), keys=keys, list_axis=True))
    return path, tumor


def run(cli, source, label, out, *extra):
    """``fracrecon run SOURCE --label LABEL -o OUT --json -``: (result, the report)."""
    result = cli("run", source, "--label", label, *FAST, "-o", out, "--json", "-", *extra)
    report = json.loads(result.stdout) if result.exit_code == 0 else None
    return result, report


def used(report) -> int:
    return report["results"][0]["segmentation"]["label_used"]


def test_an_exact_name_with_a_space_is_its_label_value(cli, tmp_path):
    result, report = run(cli, chest(tmp_path), "right lung", tmp_path / "lung.stl")
    assert result.exit_code == 0, result.output
    assert used(report) == 5
    result, report = run(cli, chest(tmp_path), "left lung", tmp_path / "left.stl")
    assert result.exit_code == 0, result.output
    assert used(report) == 4


def test_a_name_in_another_case_is_found(cli, tmp_path):
    result, report = run(cli, chest(tmp_path), "Right LUNG", tmp_path / "lung.stl")
    assert result.exit_code == 0, result.output
    assert used(report) == 5


def test_an_exact_name_wins_over_one_in_another_case(tmp_path):
    path = chest(tmp_path, (("Lung", 4, 0), ("lung", 5, 0)))
    stack = read_stack([path])
    _, result = segment_to_mask_stack(stack, Segmentation(segment="lung"))
    assert result.label_used == 5 and result.segment_name == "lung"
    with pytest.raises(InputError, match="2 segments whose names match, in any case,") as e:
        segment_to_mask_stack(stack, Segmentation(segment="LUNG"))
    assert "'Lung' (label 4), 'lung' (label 5)" in str(e.value)


def test_an_unknown_name_is_one_line_listing_some_names_and_the_count(cli, tmp_path):
    many = (*CHEST, ("trachea", 6, 0), ("aorta", 7, 0), ("spine", 8, 0), ("liver", 9, 0))
    source = chest(tmp_path, many)
    line = _one_error_line(cli("run", source, "--label", "right lungs", *FAST, "-o",
                               tmp_path / "x.stl"))  # fmt: skip
    assert "has no segment named 'right lungs'" in line and "chest.seg.nrrd" in line
    assert "'right lung' (label 5), 'left lung' (label 4), 'heart' (label 3)" in line
    assert "(7 in all)" in line and "'spine'" not in line
    assert line.endswith("give --label NAME or N")
    assert not (tmp_path / "x.stl").exists()


def test_an_ambiguous_name_is_one_line(cli, tmp_path):
    source = chest(tmp_path, (("lung", 5, 0), ("lung", 4, 0), ("heart", 3, 0)))
    line = _one_error_line(cli("run", source, "--label", "lung", *FAST, "-o", tmp_path / "x.stl"))
    assert "has 2 segments named 'lung': 'lung' (label 5), 'lung' (label 4)" in line
    assert "--label N" in line


def test_a_name_on_png_slices_says_names_need_a_segmentation(cli, sample_pair, tmp_path):
    result = cli("run", *sample_pair("cylinder"), "--label", "right lung", "-o", tmp_path / "x.stl")
    assert result.exit_code == 2
    assert "Invalid value for '--label'" in result.output
    assert ".seg.nrrd" in result.output and "--label N" in result.output
    assert not (tmp_path / "x.stl").exists()


def test_a_name_on_a_plain_nrrd_says_names_need_a_segmentation(cli, tmp_path):
    plain = tmp_path / "plain.nrrd"
    plain.write_bytes(nrrd_bytes(ball(value=5)))
    line = _one_error_line(cli("run", plain, "--label", "liver", *FAST, "-o", tmp_path / "x.stl"))
    assert "plain.nrrd' has no segment names" in line
    assert ".seg.nrrd" in line and "--label N" in line
    # and in the library, on a stack read from it
    with pytest.raises(InputError, match="'plain.nrrd' has no segment names"):
        segment_to_mask_stack(read_stack([plain]), Segmentation(segment="liver"))


def test_a_name_picks_its_layer_of_overlapping_segments(cli, tmp_path):
    source, tumor = overlapping(tmp_path)
    result, report = run(cli, source, "tumor", tmp_path / "by_name.stl")
    assert result.exit_code == 0, result.output
    assert used(report) == 1
    by_name = trimesh.load(tmp_path / "by_name.stl")
    result, _ = run(cli, source, "1", tmp_path / "by_layer.stl", "--volume-index", "1")
    assert result.exit_code == 0, result.output
    by_layer = trimesh.load(tmp_path / "by_layer.stl")
    np.testing.assert_array_equal(by_name.vertices, by_layer.vertices)
    np.testing.assert_array_equal(by_name.faces, by_layer.faces)
    liver, _ = run(cli, source, "1", tmp_path / "liver.stl", "--volume-index", "0")
    assert liver.exit_code == 0, liver.output
    assert abs(trimesh.load(tmp_path / "liver.stl").volume - by_name.volume) > 20  # mm^3
    # the name given with its own layer is fine, with another one refused
    result, _ = run(cli, source, "Tumor", tmp_path / "same.stl", "--volume-index", "1")
    assert result.exit_code == 0, result.output
    line = _one_error_line(cli("run", source, "--label", "Tumor", "--volume-index", "0",
                               *FAST, "-o", tmp_path / "x.stl"))  # fmt: skip
    assert "segment 'Tumor'" in line and "is in layer 1" in line
    assert "--volume-index 0 reads layer 0" in line


def test_a_name_gives_the_mesh_of_its_label_value(cli, tmp_path):
    source = chest(tmp_path)
    by_name, report = run(cli, source, "right lung", tmp_path / "name.stl")
    assert by_name.exit_code == 0, by_name.output
    by_value, _ = run(cli, source, "5", tmp_path / "value.stl")
    assert by_value.exit_code == 0, by_value.output
    a, b = trimesh.load(tmp_path / "name.stl"), trimesh.load(tmp_path / "value.stl")
    assert len(a.faces) > 100
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)


def test_batch_takes_a_name_as_option_and_in_the_manifest(cli, tmp_path):
    source = chest(tmp_path)
    result = cli("batch", source, "--label", "Left Lung", *FAST, "-o", tmp_path / "a", "-q")
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "a" / "chest.json").read_text())
    assert used(report) == 4
    manifest = tmp_path / "jobs.csv"
    manifest.write_text("input,output,label\nchest.seg.nrrd,lung,right lung\n")
    result = cli("batch", manifest, *FAST, "-o", tmp_path / "b", "-q")
    assert result.exit_code == 0, result.output
    assert used(json.loads((tmp_path / "b" / "lung.json").read_text())) == 5


def test_evaluate_scores_the_named_segment(cli, tmp_path):
    source = chest(tmp_path)
    args = ("evaluate", source, "--keep-every", "2", "--method", "nearest", "--json", "-")
    by_name = cli(*args, "--label", "right lung")
    assert by_name.exit_code == 0, by_name.output
    by_value = cli(*args, "--label", "5")

    def scores(result):
        return [
            {k: v for k, v in r.items() if k != "wall_time"}
            for r in json.loads(result.stdout)["records"]
        ]

    assert scores(by_name) == scores(by_value)


def test_the_library_takes_a_name_as_segment_and_refuses_it_unresolved():
    assert Segmentation.of_label("right lung") == Segmentation(segment="right lung")
    assert Segmentation.of_label("5") == Segmentation(label=5)  # an integer is a value
    assert Segmentation.of_label("any") == Segmentation(label="any")
    with pytest.raises(ParameterError, match="label must be"):
        Segmentation.of_label("each")
    with pytest.raises(ParameterError, match="must not be empty"):
        Segmentation(segment="  ")
    with pytest.raises(ParameterError, match="both choose a label"):
        Segmentation(label=1, segment="liver")
    images = np.zeros((2, 4, 4), np.uint8)
    with pytest.raises(ParameterError, match="is a name; segment the stack with"):
        segment(images, Segmentation(segment="liver"))
