"""fracrecon.evaluate: which slices are scored, reading the planes, records.

``fracrecon evaluate`` on the command line is tested in tests/test_cli_evaluate.py.
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from fracrecon import evaluate as evaluation
from fracrecon.baselines import BASELINES
from fracrecon.errors import InputError, ParameterError
from fracrecon.evaluate import (
    evaluate,
    format_table,
    gap_steps,
    kept_and_scored,
    parse_methods,
    phase_at,
    read_truth,
    records_csv,
)
from fracrecon.metrics import score
from fracrecon.phantoms import make_phantom
from fracrecon.pipeline import reconstruct
from fracrecon.segment import Segmentation
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack

FAST = SolverParameters(nh=4, max_iter=300)


@pytest.fixture(scope="module")
def tube():
    return make_phantom("bent_tube", size=32)


def test_kept_and_scored_slices():
    kept, scored = kept_and_scored(17, 4)
    assert kept.tolist() == [0, 4, 8, 12, 16]
    assert scored.tolist() == [k for k in range(16) if k % 4]
    kept, scored = kept_and_scored(19, 4)  # slices 17, 18 lie past the last kept one
    assert kept.tolist() == [0, 4, 8, 12, 16] and scored.max() == 15
    with pytest.raises(InputError, match="at least 5 slices"):
        kept_and_scored(4, 4)
    with pytest.raises(ParameterError, match="keep_every"):
        kept_and_scored(10, 1)


def test_gap_steps_are_the_next_multiple_of_k():
    assert gap_steps(10, 2) == 10 and gap_steps(10, 4) == 12 and gap_steps(10, 8) == 16
    assert gap_steps(3, 8) == 8


def test_phase_at_reads_planes_exactly_and_interpolates_between():
    phase = np.arange(5, dtype=float)[:, None, None] * np.ones((5, 2, 2))
    planes = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    out, on = phase_at(phase, planes, np.array([0.5, 1.5 + 1e-13]))
    assert on and out[:, 0, 0].tolist() == [1.0, 3.0]
    out, on = phase_at(phase, planes, np.array([0.25, 2.0]))
    assert not on and out[:, 0, 0].tolist() == [0.5, 4.0]
    with pytest.raises(ParameterError, match="outside"):
        phase_at(phase, planes, np.array([2.5]))


def test_nearest_scores_equal_the_scores_of_copying_the_closer_kept_slice(tube):
    truth = tube.mask
    result = evaluate(tube.stack, keep_every=3, methods="nearest", params=FAST)
    (record,) = result.records
    assert record.method == "nearest" and record.s is None and record.init is None
    assert record.nh == 6 and record.on_planes  # nh rounded up to a multiple of 3
    scored = np.array(result.scored)
    closer = np.where(scored % 3 <= 1, scored - scored % 3, scored - scored % 3 + 3)
    expected = score(
        truth[closer],
        truth[scored],
        spacing=tube.stack.spacing,
        positions=tube.stack.positions[scored],
    )
    assert record.dice == pytest.approx(expected.dice)
    assert record.hd95 == pytest.approx(expected.hd95)
    assert record.assd == pytest.approx(expected.assd)
    assert record.scored_slices == scored.size
    assert 0.5 < record.dice < 1.0


def test_one_record_per_fch_method_and_s_and_one_per_baseline(tube):
    result = evaluate(
        tube.stack, keep_every=2, methods=["fch", "fch-sdf", "sdf"], s=(0.5, 1.0), params=FAST
    )
    keys = [(r.method, r.s, r.init) for r in result.records]
    assert keys == [
        ("fch", 0.5, "linear"),
        ("fch", 1.0, "linear"),
        ("fch-sdf", 0.5, "sdf"),
        ("fch-sdf", 1.0, "sdf"),
        ("sdf", None, None),
    ]
    for r in result.records:
        assert 0.0 <= r.dice <= 1.0 and r.wall_time > 0
        assert r.nz == result.params.nz
    assert all(r.iterations > 0 for r in result.records[:4])
    assert result.records[-1].iterations == 0
    # s < 1 keeps the thin tube; the records say how far each method is from the truth
    assert result.records[0].dice > 0.7
    dice = {(r.method, r.s): r.dice for r in result.records}
    assert min(dice["fch", 0.5], dice["fch-sdf", 0.5], dice["sdf", None]) > 0.85
    assert max(dice["fch", 1.0], dice["fch-sdf", 1.0]) < 0.5  # s = 1 cuts the thin tube


def test_the_z_box_option(tube):
    small = evaluate(tube.stack, keep_every=2, methods="fch", s=0.5, params=FAST, nz="min")
    paper = evaluate(tube.stack, keep_every=2, methods="fch", s=0.5, params=FAST, nz=64)
    assert small.records[0].nz == 4 + 3 and paper.records[0].nz == 64
    with pytest.raises(ParameterError, match="nz"):
        evaluate(tube.stack, keep_every=2, methods="fch", params=FAST, nz="max")


def test_uneven_slices_are_read_between_planes():
    masks = np.zeros((5, 16, 16), dtype=np.uint8)
    masks[:, 4:12, 4:12] = 1
    stack = SliceStack(images=masks, positions=[0.0, 1.0, 3.0, 4.0, 4.5])
    result = evaluate(stack, keep_every=2, methods="sdf", params=FAST)
    (record,) = result.records
    assert result.scored == (1, 3) and not record.on_planes
    assert record.dice == 1.0  # a prism is interpolated exactly by every method


def test_records_to_json_csv_and_table(tube):
    result = evaluate(tube.stack, keep_every=2, methods="nearest,sdf", params=FAST)
    d = result.to_dicts()
    assert [r["method"] for r in d] == ["nearest", "sdf"]
    json.dumps(d, allow_nan=False)
    lines = records_csv(result.records).splitlines()
    assert lines[0].startswith("method,s,init,keep_every") and len(lines) == 3
    table = format_table(result.records)
    assert "Dice" in table[0] and table[2].startswith("nearest") and len(table) == 4


def test_infinite_distances_become_null_in_json():
    record = evaluation.EvaluationRecord(
        method="fch", s=1.0, init="linear", keep_every=2, nh=10, nz=24, dice=0.0,
        jaccard=0.0, hd95=math.inf, hausdorff=math.inf, assd=math.inf,
        rel_volume_error=-1.0, wall_time=0.1, iterations=3, converged=True,
        scored_slices=2, on_planes=True,
    )  # fmt: skip
    d = record.to_dict()
    assert d["hd95"] is None and d["assd"] is None and d["dice"] == 0.0
    assert "inf" in format_table([record])[2]


def test_method_names_are_checked(monkeypatch):
    assert parse_methods("fch, sdf,fch") == ("fch", "sdf")
    with pytest.raises(ParameterError, match="must be one of"):
        parse_methods("spline")
    monkeypatch.setattr(evaluation, "BASELINES", ("nearest", "sdf"))
    with pytest.raises(ParameterError, match="pip install itk-morphologicalcontourinterpolation"):
        parse_methods("mci")


def test_kept_slices_without_foreground_are_refused():
    masks = np.zeros((5, 8, 8), dtype=np.uint8)
    masks[1, 2:5, 2:5] = 1
    stack = SliceStack(images=masks, positions=np.arange(5.0))
    with pytest.raises(InputError, match="no foreground"):
        evaluate(stack, keep_every=2, methods="nearest", segmentation=Segmentation(label=1))


@pytest.mark.skipif("mci" not in BASELINES, reason="itk-morphologicalcontourinterpolation")
@pytest.mark.filterwarnings("ignore:builtin type:DeprecationWarning")  # SWIG, inside itk
def test_mci_baseline(tube):
    result = evaluate(tube.stack, keep_every=2, methods="mci", params=FAST)
    (record,) = result.records
    assert record.method == "mci" and 0.7 < record.dice <= 1.0


def test_a_folder_of_png_slices_is_read_in_natural_order(tmp_path):
    from PIL import Image

    for k in range(11):
        image = np.zeros((8, 8), dtype=np.uint8)
        image[1 : 2 + k % 6, 2:6] = 255
        Image.fromarray(image).save(tmp_path / f"slice{k}.png")
    stack = read_truth([tmp_path])
    assert len(stack) == 11
    assert [int((s > 0).sum()) for s in stack.images] == [4 * (1 + k % 6) for k in range(11)]


def test_scores_do_not_depend_on_jobs_and_the_crop_can_be_turned_off(tube):
    args = dict(keep_every=2, methods=["fch", "sdf"], s=0.5, params=FAST)
    one = evaluate(tube.stack, **args)
    two = evaluate(tube.stack, **args, jobs=2)
    whole = evaluate(tube.stack, **args, crop_margin=None)
    fields = ("dice", "jaccard", "hd95", "assd", "rel_volume_error", "iterations")
    for a, b in zip(one.records, two.records, strict=True):
        assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]
    # the crop changes the fch solve a little (docs/method.md), the sdf baseline not at all
    assert [getattr(whole.records[1], f) for f in fields] == [
        getattr(one.records[1], f) for f in fields
    ]
    assert abs(whole.records[0].dice - one.records[0].dice) < 0.05


def test_records_score_the_mesh_against_a_known_surface():
    from fracrecon.mesh import smooth_mesh
    from fracrecon.metrics import surface_error
    from fracrecon.phantoms import make_phantom

    sphere = make_phantom("sphere", spacing=(1.0, 1.0), slice_spacing=1.0)
    params = SolverParameters(nh=2, interface=0.75, slice_profile="sdf", ends="start")
    result = evaluate(sphere.stack, keep_every=2, methods=["fch-aligned", "sdf"], s=0.5,
                      params=params, truth_surface=sphere.truth_distance,
                      true_area=sphere.true_area, smooth=20)  # fmt: skip
    fch, sdf = result.records
    assert fch.init == "aligned" and fch.iterations > 0
    # the same numbers by hand: the kept slices' reconstruction, meshed and smoothed
    kept = dataclasses.replace(
        sphere.stack,
        images=(sphere.stack.images[::2] > 0).astype(np.uint8),
        positions=sphere.stack.positions[::2],
        sources=sphere.stack.sources[::2],
    )
    rec = reconstruct(kept, dataclasses.replace(result.params, s=0.5, init="aligned"))
    expected = surface_error(smooth_mesh(rec.to_mesh(), 20), sphere.truth_distance,
                             true_area=sphere.true_area)  # fmt: skip
    assert fch.surface_rms == pytest.approx(expected.rms, rel=1e-9)
    assert fch.area_error == pytest.approx(expected.area_error, rel=1e-9)
    # a sphere 28.8 mm across from 2 mm gaps: within a pixel everywhere
    assert 0 < fch.surface_rms < 0.3 and fch.surface_p95 < 1.0
    assert sdf.surface_rms is not None and sdf.surface_p95 >= sdf.surface_rms
    assert "surf RMS mm" in format_table(result.records)[0]
    plain = evaluate(sphere.stack, keep_every=2, methods=["sdf"], params=params)
    assert plain.records[0].surface_rms is None
    assert "surf RMS" not in format_table(plain.records)[0]


def test_the_default_rows_solve_with_the_parameters_as_given(tube):
    """``default``: the parameters as run takes them, ``init`` and ``nh`` unchanged (run
    does not round); the method rows of the same call are rounded, unless round_nh."""
    params = dataclasses.replace(FAST, init="aligned", nh=4)
    rounded = evaluate(tube.stack, keep_every=3, methods="default,fch-aligned", s=0.5,
                       params=params)  # fmt: skip
    default, aligned = rounded.records
    assert (default.method, default.init, default.nh) == ("default", "aligned", 4)
    assert aligned.nh == 6 and aligned.on_planes and not default.on_planes
    assert rounded.run_params.nh == 4 and rounded.params.nh == 6
    assert "on planes" in format_table(rounded.records)[0]
    exact = evaluate(tube.stack, keep_every=3, methods="default,fch-aligned", s=0.5,
                     params=params, round_nh=False)  # fmt: skip
    fields = ("dice", "jaccard", "hd95", "assd", "rel_volume_error", "iterations", "nh")
    a, b = exact.records
    assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]
    assert [getattr(a, f) for f in fields] == [getattr(default, f) for f in fields]
    report = evaluation.evaluation_report(exact, ["x.nii.gz"])
    assert report["run_parameters"]["nh"] == 4 and report["parameters"]["nh"] == 4


def test_auto_nh_is_the_cubic_steps_of_the_kept_slices():
    from fracrecon.pipeline import cubic_steps

    sphere = make_phantom("sphere", size=24, spacing=(1.0, 1.0), slice_spacing=1.0)
    result = evaluate(sphere.stack, keep_every=3, methods="default,sdf", s=0.5,
                      params=FAST, auto_nh=True, round_nh=False)  # fmt: skip
    kept = sphere.stack.take(np.arange(0, len(sphere.stack), 3))
    assert [r.nh for r in result.records] == [cubic_steps(kept)] * 2 == [3, 3]
    assert all(r.on_planes for r in result.records)
