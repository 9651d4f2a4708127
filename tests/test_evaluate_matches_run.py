"""``fracrecon evaluate`` scores what ``fracrecon run`` makes (issue 22, item 6).

Its ``default`` row is ``run`` on the kept slices: the label map ``run --label-map``
writes for them, read at the removed slices, scores the same against the truth. So
does ``--preset paper`` in both commands, and every solver option of ``run`` is one of
``evaluate``'s with the same default.
"""

import json

import click
import nibabel as nib
import numpy as np
import pytest

from fracrecon.io import read_stack
from fracrecon.metrics import score
from fracrecon.phantoms import make_phantom

SCORES = ("dice", "jaccard", "hd95", "hausdorff", "assd", "rel_volume_error")


def _save(path, images, spacing, dz):
    """``(Z, Y, X)`` masks as a NIfTI volume, slices along k, ``dz`` mm apart."""
    dy, dx = spacing
    data = np.ascontiguousarray(images.transpose(2, 1, 0)).astype(np.uint8)
    nib.save(nib.Nifti1Image(data, np.diag([dx, dy, dz, 1.0])), path)
    return path


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """A bent tube (1 mm pixels, slices 1 mm apart) as the full truth, and the kept
    slices of K = 2 and K = 4 as volumes of their own (what ``run`` is given)."""
    folder = tmp_path_factory.mktemp("case")
    phantom = make_phantom("bent_tube", size=32, spacing=(1.0, 1.0), slice_spacing=1.0)
    images = (phantom.stack.images > 0).astype(np.uint8)
    truth = _save(folder / "truth.nii.gz", images, phantom.stack.spacing, 1.0)
    kept = {
        k: _save(folder / f"kept{k}.nii.gz", images[::k], phantom.stack.spacing, float(k))
        for k in (2, 4)
    }
    return truth, kept


def _run_scores(cli, tmp_path, truth_path, kept_path, keep_every, *args) -> dict:
    """``run --label-map`` on the kept slices, scored at the removed slices."""
    label_map = tmp_path / "labels.nii.gz"
    result = cli("run", kept_path, "-o", tmp_path / "mesh.stl", "--label-map", label_map,
                 "--label", "1", "--jobs", "1", *args)  # fmt: skip
    assert result.exit_code == 0, result.output
    truth = read_stack([truth_path])
    planes = read_stack([label_map])
    count = len(truth)
    scored = [k for k in range((count - 1) // keep_every * keep_every) if k % keep_every]
    at = [int(np.argmin(np.abs(planes.positions - truth.positions[k]))) for k in scored]
    assert np.allclose(planes.positions[at], truth.positions[scored], atol=1e-6)
    got = score(planes.images[at] > 0, truth.images[scored] > 0, spacing=truth.spacing,
                positions=truth.positions[scored])  # fmt: skip
    return {name: getattr(got, name) for name in SCORES}


def _evaluate_record(cli, truth_path, keep_every, *args) -> dict:
    result = cli("evaluate", truth_path, "--keep-every", keep_every, "--method", "default",
                 "--label", "1", "--jobs", "1", "--json", "-", *args)  # fmt: skip
    assert result.exit_code == 0, result.output
    (record,) = json.loads(result.stdout)["records"]
    assert record["method"] == "default" and record["on_planes"]
    return record


def test_the_default_row_is_runs_label_map_at_the_removed_slices(cli, tmp_path, case):
    truth, kept = case
    record = _evaluate_record(cli, truth, 4)
    expected = _run_scores(cli, tmp_path, truth, kept[4], 4)
    assert record["nh"] == 4  # --nh auto: cubic cells, 4 mm gaps of 1 mm pixels
    assert record["init"] == "auto" and record["s"] == 0.5
    for name in SCORES:
        assert record[name] == pytest.approx(expected[name], abs=1e-9), name
    assert 0.8 < record["dice"] < 1.0


def test_evaluate_preset_paper_is_run_preset_paper(cli, tmp_path, case):
    truth, kept = case
    args = ("--preset", "paper", "--max-iter", "400")
    record = _evaluate_record(cli, truth, 2, *args)
    expected = _run_scores(cli, tmp_path, truth, kept[2], 2, *args)
    assert record["nh"] == 10 and record["init"] == "linear"  # the paper's
    for name in SCORES:
        assert record[name] == pytest.approx(expected[name], abs=1e-9), name
    # and it is not the defaults' row
    default = _evaluate_record(cli, truth, 2)
    assert default["nh"] == 2 and default["dice"] != record["dice"]


def test_a_flag_of_run_is_evaluates_with_the_same_default():
    from fracrecon.cli import evaluate, run

    def named(command):
        return {p.name: p for p in command.params if isinstance(p, click.Option)}

    own = named(evaluate)
    # the options evaluate takes as lists (or with more values) have their own names
    shared = set(named(run)) - {"method", "s", "nz", "output", "mesh_format", "volume",
                                "json_path", "preview", "label_map", "label", "volume_index",
                                "nan_as_background"}  # fmt: skip
    assert shared - set(own) == set(), "options of run missing from evaluate"
    for name in shared:
        assert own[name].default == named(run)[name].default, name
    assert own["nh"].default == "auto" and own["preset"].default is None
    assert own["s_values"].default == str(named(run)["s"].default)
