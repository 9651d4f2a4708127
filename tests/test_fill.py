"""fracrecon fill (issue 22, first part): a label volume drawn on every few slices, filled on
its own grid with the drawing kept bit for bit.

The volumes are code-made: two ellipsoids with label values 1 and 7 that overlap, so the
fill has to decide between them, drawn on every 4th slice. The truth is the full volume,
so the fill is scored by held-out Dice against it, and against the signed-distance
baseline on the same drawing.
"""

from __future__ import annotations

import json
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
from test_errors import _one_error_line  # the one-line error check of every CLI test
from test_io_nrrd import nrrd_bytes, segment_keys

from fracrecon.errors import InputError, ParameterError
from fracrecon.fill import annotated_slices, fill_labels, fill_steps, parse_annotated
from fracrecon.metrics import dice
from fracrecon.stack import SliceStack

N = 40
K = 4


def _truth(n: int = N, dtype=np.int16) -> np.ndarray:
    """(i, j, k): label 1 and, over part of it, label 7 (the later one wins)."""
    i, j, k = np.mgrid[:n, :n, :n]
    vol = np.zeros((n, n, n), dtype)
    vol[((i - 17) / 10.0) ** 2 + ((j - 20) / 9.0) ** 2 + ((k - 19) / 13.0) ** 2 <= 1] = 1
    vol[((i - 27) / 7.0) ** 2 + ((j - 20) / 7.0) ** 2 + ((k - 21) / 10.0) ** 2 <= 1] = 7
    return vol


def _drawn(truth: np.ndarray, k: int = K) -> np.ndarray:
    sparse = np.zeros_like(truth)
    sparse[:, :, ::k] = truth[:, :, ::k]
    return sparse


AFFINE = np.array(
    [[-0.9, 0.0, 0.0, 40.0], [0.0, 0.8, 0.1, -30.0], [0.0, 0.0, 1.0, 12.5], [0, 0, 0, 1.0]]
)


@pytest.fixture
def drawn_nifti(tmp_path) -> Path:
    img = nib.Nifti1Image(_drawn(_truth()), AFFINE)
    img.header.set_intent("label")
    img.set_qform(AFFINE, 1)
    img.set_sform(AFFINE, 2)
    path = tmp_path / "drawn.nii.gz"
    nib.save(img, path)
    return path


def _data(path: Path) -> np.ndarray:
    return np.asanyarray(nib.load(str(path)).dataobj)


def _heldout_dice(filled: np.ndarray, truth: np.ndarray, label: int) -> float:
    held = np.ones(truth.shape[2], bool)
    held[::K] = False
    return dice(filled[:, :, held] == label, truth[:, :, held] == label)


# ---- the command, NIfTI ---------------------------------------------------------------------


def test_fill_keeps_the_grid_the_header_and_every_drawn_voxel(cli, tmp_path, drawn_nifti):
    out = tmp_path / "filled.nii.gz"
    result = cli("fill", drawn_nifti, "-o", out, "--jobs", 1)
    assert result.exit_code == 0, result.output
    src, new = nib.load(str(drawn_nifti)), nib.load(str(out))
    assert new.shape == src.shape and new.get_data_dtype() == src.get_data_dtype()
    np.testing.assert_array_equal(new.affine, src.affine)
    np.testing.assert_array_equal(new.get_sform(), src.get_sform())
    np.testing.assert_array_equal(new.get_qform(), src.get_qform())
    assert int(new.header["sform_code"]) == 2 and int(new.header["qform_code"]) == 1
    assert new.header.get_intent()[0] == "label"
    drawn, filled = _data(drawn_nifti), _data(out)
    # the annotated slices bit for bit, and no drawn voxel anywhere changed
    np.testing.assert_array_equal(filled[:, :, ::K], drawn[:, :, ::K])
    assert np.all(filled[drawn != 0] == drawn[drawn != 0])
    assert set(np.unique(filled)) == {0, 1, 7}
    truth = _truth()
    for label in (1, 7):
        assert _heldout_dice(filled, truth, label) > 0.9, label
    # nothing beyond a label's first and last annotated slice
    for label in (1, 7):
        slices = annotated_slices(np.moveaxis(drawn, 2, 0), label)
        present = annotated_slices(np.moveaxis(filled, 2, 0), label)
        assert present[0] == slices[0] and present[-1] == slices[-1]


def test_fill_beats_the_signed_distance_blend_on_the_same_drawing(cli, tmp_path, drawn_nifti):
    scores = {}
    for method in ("fch", "sdf"):
        out = tmp_path / f"{method}.nii.gz"
        result = cli("fill", drawn_nifti, "-o", out, "--method", method, "--jobs", 1, "-q")
        assert result.exit_code == 0, result.output
        filled = _data(out)
        scores[method] = np.mean([_heldout_dice(filled, _truth(), lab) for lab in (1, 7)])
    assert scores["fch"] > scores["sdf"], scores


def test_fill_does_not_depend_on_jobs(cli, tmp_path, drawn_nifti):
    outs = []
    for jobs in (1, 2):
        out = tmp_path / f"j{jobs}.nii.gz"
        assert cli("fill", drawn_nifti, "-o", out, "--jobs", jobs, "-q").exit_code == 0
        outs.append(_data(out))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_fill_json_and_meshes(cli, tmp_path, drawn_nifti):
    out, report = tmp_path / "filled.nii.gz", tmp_path / "fill.json"
    mesh = tmp_path / "organ.stl"
    result = cli("fill", drawn_nifti, "-o", out, "--mesh", mesh, "--json", report, "--jobs", 1)
    assert result.exit_code == 0, result.output
    r = json.loads(report.read_text())
    assert r["kind"] == "fill" and r["annotated"] is None
    by_label = {entry["label"]: entry for entry in r["labels"]}
    assert set(by_label) == {1, 7}
    filled, drawn = _data(out), _data(drawn_nifti)
    for label, entry in by_label.items():
        assert entry["annotated"] == annotated_slices(np.moveaxis(drawn, 2, 0), label).tolist()
        added = int(np.count_nonzero((filled == label) & (drawn == 0)))
        assert entry["voxels_added"] == added > 0
        assert entry["mesh"]["watertight"]
        assert (tmp_path / f"organ_label-{label}.stl").is_file()


def test_a_single_label_fills_as_run_meshes_it(tmp_path):
    """One label: the fill at a slice the solve's planes fall on is run's inside there."""
    truth = (_truth() > 0).astype(np.uint8)
    stack = SliceStack(
        np.moveaxis(_drawn(truth), 2, 0), positions=np.arange(N, dtype=float), spacing=(1.0, 1.0)
    )
    result = fill_labels(stack, memory_limit=None)
    (record,) = result.labels
    assert record.nh == K  # 1 mm slices, 1 mm pixels, every 4th slice: planes on slices
    rec = result.solved[0].reconstruction
    field = rec.mesh_volume("distance")
    y0, y1, x0, x1 = rec.window
    for s in (9, 10, 11, 21):
        plane = int(np.flatnonzero(np.isclose(rec.plane_positions, float(s)))[0])
        inside = np.zeros(stack.shape[1:], bool)
        inside[y0:y1, x0:x1] = field[plane] > 0
        np.testing.assert_array_equal(result.images[s] == 1, inside)


def test_the_deeper_label_takes_a_voxel_two_claim_and_labels_do_not_come_apart():
    """Two labels tiling a box (left half 1, right half 2), drawn every 4th slice: the
    fill tiles it too, no background crack between them, each side to its own label."""
    n = 32
    vol = np.zeros((n, 24, 24), np.uint8)  # (slices, rows, columns)
    vol[:, 4:20, 4:12] = 1
    vol[:, 4:20, 12:20] = 2
    for s in range(n):  # the boundary between them moves with the slice
        shift = s // 8
        vol[s, 4:20, 4 : 12 + shift] = 1
        vol[s, 4:20, 12 + shift : 20] = 2
    drawn = np.zeros_like(vol)
    drawn[::K] = vol[::K]
    stack = SliceStack(drawn, positions=np.arange(n, dtype=float), spacing=(1.0, 1.0))
    filled = fill_labels(stack, memory_limit=None).images
    inner = slice(1, n - K * 0 - 4)  # the slices between the first and last drawn one
    union_truth = vol[inner] > 0
    union_fill = filled[inner] > 0
    # the box is filled whole: at most its outline differs, never a crack inside it
    assert np.all(union_fill[:, 6:18, 6:18])
    assert dice(union_fill, union_truth) > 0.97
    for label in (1, 2):
        assert dice(filled[inner] == label, vol[inner] == label) > 0.9


def _moving_disks_beside_a_ball(n: int = 29, size: int = 64) -> np.ndarray:
    """(slices, rows, columns): label 1, two 7-px disks moving 2 px a slice in opposite
    directions (8 px between drawn slices, more than their width: rib sections); label
    2, a ball between them."""
    vol = np.zeros((n, size, size), np.uint8)
    yy, xx = np.mgrid[:size, :size]
    for s in range(n):
        r2 = 110 - (s - n // 2) ** 2 / 3.0
        vol[s][(yy - 32) ** 2 + (xx - 32) ** 2 <= r2] = 2
        for cy, cx in ((14, 4 + 2 * s), (50, 60 - 2 * s)):
            vol[s][(yy - cy) ** 2 + (xx - cx) ** 2 <= 9] = 1
    return vol


def test_a_thin_moving_label_keeps_its_own_fill_beside_other_labels():
    """The background never takes a voxel a label's own reconstruction puts inside: the
    moving disks fill as they do alone (each slice holds them), not holed mid-gap."""
    from fracrecon.presets import DEFAULTS, solver_values
    from fracrecon.solver import SolverParameters

    truth = _moving_disks_beside_a_ball()
    drawn = np.zeros_like(truth)
    drawn[::K] = truth[::K]
    params = SolverParameters(**solver_values(DEFAULTS, nh=K))
    held = np.setdiff1d(np.arange(len(truth)), np.arange(0, len(truth), K))
    alone = np.where(drawn == 1, 1, 0).astype(np.uint8)
    fills = {}
    for name, images in (("beside", drawn), ("alone", alone)):
        stack = SliceStack(images, positions=np.arange(len(truth)) * 2.5, spacing=(0.8, 0.8))
        fills[name] = fill_labels(stack, params=params, memory_limit=None).images
    for name, filled in fills.items():
        counts = [(filled[s] == 1).sum() for s in held]
        assert min(counts) > 0.5 * (truth[0] == 1).sum(), (name, counts)
    beside = dice(fills["beside"][held] == 1, truth[held] == 1)
    assert beside > 0.9
    assert beside > dice(fills["alone"][held] == 1, truth[held] == 1) - 0.02
    assert dice(fills["beside"][held] == 2, truth[held] == 2) > 0.95


def test_a_label_fills_the_free_voxels_of_another_label_s_slice(tmp_path):
    """A slice annotated for one label only is not annotated for the others (the
    per-label rule): they fill its free voxels, never its drawn ones."""
    n = 12
    vol = np.zeros((n, 16, 16), np.uint8)
    vol[0, 4:12, 4:12] = 3
    vol[8, 4:12, 4:12] = 3
    vol[4, 4:12, 4:11] = 5  # another label in between, drawn on its own slice only
    stack = SliceStack(vol, positions=np.arange(n, dtype=float), spacing=(1.0, 1.0))
    result = fill_labels(stack, memory_limit=None)
    assert [r.label for r in result.labels] == [3]  # label 5 has one annotated slice
    drawn = vol[4] != 0
    assert np.all(result.images[4][drawn] == 5)  # a drawn voxel never changes
    # slice 4 is not annotated for label 3: it fills the square's free column there
    assert np.all(result.images[4][4:12, 11] == 3)
    assert set(np.unique(result.images[2])) == {0, 3}


# ---- declared annotated slices --------------------------------------------------------------


def test_declared_slices_end_a_label_by_the_end_rule_and_copy_the_slices(cli, tmp_path):
    truth = _truth(dtype=np.uint8)
    drawn = _drawn(truth)
    path = tmp_path / "drawn.nii.gz"
    nib.save(nib.Nifti1Image(drawn, np.eye(4)), path)
    out = tmp_path / "filled.nii.gz"
    result = cli("fill", path, "-o", out, "--annotated", f"0:{N}:{K}", "--jobs", 1, "-q")
    assert result.exit_code == 0, result.output
    filled = _data(out)
    np.testing.assert_array_equal(filled[:, :, ::K], drawn[:, :, ::K])
    # label 7 first appears on slice 12 and last on 28: with declared slices it ends in
    # the gaps beyond them (a dome), where by default nothing goes past them
    default = tmp_path / "default.nii.gz"
    assert cli("fill", path, "-o", default, "--jobs", 1, "-q").exit_code == 0
    beyond = slice(29, 32)
    assert np.count_nonzero(_data(default)[:, :, beyond] == 7) == 0
    assert np.count_nonzero(filled[:, :, beyond] == 7) > 0


def test_parse_annotated():
    assert parse_annotated("0,4,8", 10).tolist() == [0, 4, 8]
    assert parse_annotated("0:12:4", 12).tolist() == [0, 4, 8]
    assert parse_annotated("1:4, 9", 10).tolist() == [1, 2, 3, 9]
    for bad, word in [
        ("0,40", "outside"),
        ("0:50:4", "outside"),
        ("a,b", "not a slice"),
        ("3", "two or more"),
        ("0:8:0", "step"),
    ]:
        with pytest.raises(ParameterError, match=word):
            parse_annotated(bad, 12)


def test_fill_steps_land_on_the_slices():
    stack = SliceStack(
        np.zeros((13, 4, 4), np.uint8), positions=np.arange(13) * 2.0, spacing=(0.5, 0.5)
    )
    assert fill_steps(stack, np.array([0, 4, 8, 12])) == 16  # 4 slices x 4 steps a slice
    assert fill_steps(stack, np.array([0, 3, 8])) == 16  # uneven: cubic, median gap 8 mm


# ---- NRRD and Slicer segmentations ----------------------------------------------------------


def _nrrd_fixture(tmp_path, suffix: str, keys=()) -> Path:
    path = tmp_path / f"drawn{suffix}"
    path.write_bytes(nrrd_bytes(_drawn(_truth(dtype=np.uint8)), keys=keys))
    return path


@pytest.mark.parametrize("suffix", [".nrrd", ".seg.nrrd"])
def test_nrrd_and_segmentations_keep_their_header(cli, tmp_path, suffix):
    import nrrd

    keys = []
    if suffix == ".seg.nrrd":
        keys = segment_keys(("liver", 1, 0), ("tumor", 7, 0)) + [
            ("Segment0_Color", "0.8 0.2 0.2"),
            ("Segment1_Tags", "TerminologyEntry:x~SCT^85756007^Tissue|"),
        ]
    path = _nrrd_fixture(tmp_path, suffix, keys)
    out = tmp_path / f"filled{suffix}"
    result = cli("fill", path, "-o", out, "--jobs", 1, "-q")
    assert result.exit_code == 0, result.output
    before, head_before = nrrd.read(str(path))
    after, head_after = nrrd.read(str(out))
    assert after.shape == before.shape and after.dtype == before.dtype
    for key in ("space", "sizes", "kinds", *(k for k, _ in keys)):
        assert str(head_after[key]) == str(head_before[key]), key
    np.testing.assert_array_equal(head_after["space directions"], head_before["space directions"])
    np.testing.assert_array_equal(head_after["space origin"], head_before["space origin"])
    np.testing.assert_array_equal(after[:, :, ::K], before[:, :, ::K])
    assert np.count_nonzero(after) > np.count_nonzero(before)
    if suffix == ".seg.nrrd":
        where = np.argwhere(after == 7)
        box = " ".join(f"{lo} {hi}" for lo, hi in zip(where.min(0), where.max(0), strict=True))
        assert head_after["Segment1_Extent"] == box


def test_an_nrrd_s_data_is_read_once(cli, tmp_path, monkeypatch):
    # the writer takes the input's header, sizes and type from its header alone
    import fracrecon.io.nrrd as nrrd_io

    loads = []
    real = nrrd_io._load
    monkeypatch.setattr(nrrd_io, "_load", lambda *a, **k: loads.append(a[0]) or real(*a, **k))
    path = _nrrd_fixture(tmp_path, ".nrrd")
    result = cli("fill", path, "-o", tmp_path / "filled.nrrd", "--jobs", 1, "-q")
    assert result.exit_code == 0, result.output
    assert len(loads) == 1


# ---- refusals ---------------------------------------------------------------------------------


def test_refusals_are_one_line(cli, tmp_path, drawn_nifti):
    out = tmp_path / "x.nii.gz"
    one = np.zeros((8, 8, 8), np.uint8)
    one[2:5, 2:5, 3] = 1
    single = tmp_path / "single.nii.gz"
    nib.save(nib.Nifti1Image(one, np.eye(4)), single)
    _one_error_line(cli("fill", single, "-o", out), code=1)
    assert "two annotated slices" in cli("fill", single, "-o", out).output
    negative = tmp_path / "negative.nii.gz"
    nib.save(nib.Nifti1Image(-_drawn(_truth()), np.eye(4)), negative)
    assert "labels >= 0" in _one_error_line(cli("fill", negative, "-o", out), code=1)
    floats = tmp_path / "floats.nii.gz"
    nib.save(nib.Nifti1Image(_drawn(_truth()).astype(np.float32) * 0.5, np.eye(4)), floats)
    assert "whole numbers" in _one_error_line(cli("fill", floats, "-o", out), code=1)
    line = _one_error_line(cli("fill", drawn_nifti, "-o", out, "--annotated", "0,4,99"), code=1)
    assert "outside" in line and "99" in line
    line = _one_error_line(cli("fill", drawn_nifti, "-o", drawn_nifti, "--force"), code=1)
    assert "input" in line
    line = _one_error_line(cli("fill", drawn_nifti, "-o", tmp_path / "x.nrrd"), code=1)
    assert ".nii" in line
    assert not out.exists()


def test_a_4d_nifti_is_refused(cli, tmp_path):
    four = tmp_path / "four.nii.gz"
    nib.save(nib.Nifti1Image(np.zeros((8, 8, 8, 2), np.uint8), np.eye(4)), four)
    line = _one_error_line(cli("fill", four, "-o", tmp_path / "x.nii.gz"), code=1)
    assert "(8, 8, 8, 2)" in line and "3D label map" in line and "--volume-index" not in line


def test_the_library_refuses_what_is_not_a_label_map():
    stack = SliceStack(np.full((4, 4, 4), 0.5, np.float32), positions=np.arange(4.0))
    with pytest.raises(InputError, match="whole numbers"):
        fill_labels(stack, memory_limit=None)


# ---- overlapping layers, and Slicer's own reader ---------------------------------------------


def _layered(tmp_path) -> tuple[Path, np.ndarray]:
    """A segmentation of two layers whose segments overlap: liver (1) in layer 0, a
    tumour (1) in layer 1 inside it, drawn every 4th slice; the list axis first."""
    truth = _truth(dtype=np.uint8)
    layers = np.stack([(truth > 0).astype(np.uint8), (truth == 7).astype(np.uint8)])
    drawn = layers.copy()
    keep = np.zeros(N, bool)
    keep[::K] = True
    drawn[:, :, :, ~keep] = 0
    keys = segment_keys(("liver", 1, 0), ("tumor", 1, 1))
    path = tmp_path / "layers.seg.nrrd"
    path.write_bytes(nrrd_bytes(drawn, keys=keys, list_axis=True))
    return path, drawn


def test_overlapping_layers_are_each_filled_and_written_back_as_layers(cli, tmp_path):
    import nrrd

    path, drawn = _layered(tmp_path)
    out = tmp_path / "filled.seg.nrrd"
    result = cli("fill", path, "-o", out, "--jobs", 1, "--json", tmp_path / "r.json", "-q")
    assert result.exit_code == 0, result.output
    after, header = nrrd.read(str(out))
    assert after.shape == drawn.shape
    np.testing.assert_array_equal(after[:, :, :, ::K], drawn[:, :, :, ::K])
    truth = _truth()
    held = np.ones(N, bool)
    held[::K] = False
    liver = dice(after[0][:, :, held] == 1, truth[:, :, held] > 0)
    tumor = dice(after[1][:, :, held] == 1, truth[:, :, held] == 7)
    assert liver > 0.9 and tumor > 0.9, (liver, tumor)
    # the tumour stays inside its own layer: the liver's layer is not cut by it
    assert np.count_nonzero(after[0][after[1] == 1]) == np.count_nonzero(after[1])
    for n, layer in ((0, 0), (1, 1)):
        where = np.argwhere(after[layer] == 1)
        box = " ".join(f"{lo} {hi}" for lo, hi in zip(where.min(0), where.max(0), strict=True))
        assert header[f"Segment{n}_Extent"] == box
    assert json.loads((tmp_path / "r.json").read_text())["layers"] == 2


def test_slicer_s_reader_reads_the_filled_segmentation_as_the_same_segments(cli, tmp_path):
    slicerio = pytest.importorskip("slicerio")
    keys = segment_keys(("liver", 1, 0), ("tumor", 7, 0)) + [
        ("Segment0_Color", "0.8 0.2 0.2"),
        ("Segment1_Color", "0.2 0.8 0.2"),
    ]
    path = _nrrd_fixture(tmp_path, ".seg.nrrd", keys)
    out = tmp_path / "filled.seg.nrrd"
    assert cli("fill", path, "-o", out, "--jobs", 1, "-q").exit_code == 0
    before, after = slicerio.read_segmentation(str(path)), slicerio.read_segmentation(str(out))

    def identity(seg):
        return [
            (s["name"], s["labelValue"], s["layer"], tuple(s["color"])) for s in seg["segments"]
        ]

    assert identity(after) == identity(before)
    assert [s["name"] for s in after["segments"]] == ["liver", "tumor"]
    voxels = after["voxels"]
    np.testing.assert_array_equal(voxels[:, :, ::K], before["voxels"][:, :, ::K])
    assert np.count_nonzero(voxels == 7) > np.count_nonzero(before["voxels"] == 7)
    np.testing.assert_allclose(after["ijkToLPS"], before["ijkToLPS"])


def test_label_name_picks_the_segment_to_fill(cli, tmp_path):
    keys = segment_keys(("liver", 1, 0), ("right lung", 7, 0))
    path = _nrrd_fixture(tmp_path, ".seg.nrrd", keys)
    by_name, by_value = tmp_path / "name.seg.nrrd", tmp_path / "value.seg.nrrd"
    assert cli("fill", path, "-o", by_name, "--label", "Right Lung", "-q").exit_code == 0
    assert cli("fill", path, "-o", by_value, "--label", 7, "-q").exit_code == 0
    import nrrd

    np.testing.assert_array_equal(nrrd.read(str(by_name))[0], nrrd.read(str(by_value))[0])
    result = cli("fill", path, "-o", tmp_path / "x.seg.nrrd", "--label", "left lung")
    assert "left lung" in _one_error_line(result, code=1)


def test_run_warns_that_a_sparse_drawing_gives_slabs_and_names_fill(cli, tmp_path, drawn_nifti):
    result = cli("run", drawn_nifti, "--label", 1, "-o", tmp_path / "x.stl", "--jobs", 1)
    assert result.exit_code == 0, result.output
    assert "slabs, not one solid" in result.output and "fracrecon fill" in result.output
    full = tmp_path / "full.nii.gz"
    nib.save(nib.Nifti1Image(_truth(), AFFINE), full)
    result = cli("run", full, "--label", 1, "-o", tmp_path / "y.stl", "--jobs", 1)
    assert result.exit_code == 0 and "slabs" not in result.output
