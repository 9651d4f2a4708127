"""``fracrecon evaluate`` on the command line: the table, the JSON, exit codes.

What the scores are is tested on the library in tests/test_evaluate.py.
"""

import json

import nibabel as nib
import numpy as np
import pytest

from fracrecon.phantoms import make_phantom


@pytest.fixture(scope="module")
def tube(tmp_path_factory):
    """The bent tube phantom (32 pixels) as a NIfTI mask, slices along k."""
    phantom = make_phantom("bent_tube", size=32)
    dy, dx = phantom.stack.spacing
    dz = float(phantom.stack.positions[1] - phantom.stack.positions[0])
    path = tmp_path_factory.mktemp("tube") / "mask.nii.gz"
    data = phantom.stack.images.transpose(2, 1, 0)
    nib.save(nib.Nifti1Image(data, np.diag([dx, dy, dz, 1.0])), path)
    return path


def test_cli_prints_the_table_for_a_nifti_mask(cli, tmp_path, tube):
    result = cli(
        "evaluate", tube, "--keep-every", "2", "--method", "fch,nearest,sdf", "--s", "0.5",
        "--nh", "4", "--max-iter", "200", "--csv", tmp_path / "s.csv",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert "kept" in lines[0] and "Dice" in lines[1] and "HD95" in lines[1]
    assert [line.split()[0] for line in lines[3:]] == ["fch", "nearest", "sdf"]
    assert (tmp_path / "s.csv").read_text().count("\n") == 4


def test_cli_json_on_stdout_has_one_record_per_method_and_s(cli, tube):
    result = cli(
        "evaluate", tube, "--keep-every", "3", "--method", "fch,fch-sdf,nearest",
        "--s", "0.5,1", "--nh", "3", "--max-iter", "100", "--label", "1", "--json", "-",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    pairs = [(r["method"], r["s"]) for r in report["records"]]
    assert pairs == [
        ("fch", 0.5),
        ("fch", 1.0),
        ("fch-sdf", 0.5),
        ("fch-sdf", 1.0),
        ("nearest", None),
    ]
    assert report["keep_every"] == 3 and report["kept"][:2] == [0, 3]
    assert "Dice" in result.stderr  # the table moves to stderr


@pytest.mark.parametrize(
    "args, hint",
    [
        (["--method", "spline"], "--method"),
        (["--s", "0.5,2"], "--s"),
        (["--s", "a"], "--s"),
        (["--nz", "3"], "--nz"),
        (["--label", "each"], "--label"),
        (["--keep-every", "1"], "--keep-every"),
        (["--preset", "nope"], "--preset"),
        (["--init", "nope"], "--init"),
        (["--nh", "1"], "--nh"),
    ],
)
def test_cli_usage_errors(cli, tube, args, hint):
    result = cli("evaluate", tube, "--keep-every", "2", *args)
    assert result.exit_code == 2 and hint in result.output
    assert f"Invalid value for '{hint}'" in result.output  # not "No such option"


def test_cli_input_errors_exit_1(cli, tmp_path, tube):
    result = cli("evaluate", tube, "--keep-every", "99")
    assert result.exit_code == 1 and "error:" in result.output
    out = tmp_path / "r.json"
    out.write_text("{}")
    result = cli("evaluate", tube, "--keep-every", "2", "--json", out, "--method", "sdf")
    assert result.exit_code == 1 and "--force" in result.output


def test_cli_rows_default_to_run_s_options_first(cli, tube):
    """Without --method the first row is ``default``: run's own options (--nh auto:
    cubic cells, the auto start); --preset paper changes it as it changes run."""
    result = cli("evaluate", tube, "--keep-every", "2", "--max-iter", "100", "--json", "-")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    methods = [r["method"] for r in report["records"]]
    assert methods == ["default", "fch", "fch-sdf", "nearest", "sdf"]
    default = report["records"][0]
    assert default["init"] == "auto" and default["s"] == 0.5
    assert report["run_parameters"]["slice_profile"] == "sdf"
    assert report["run_parameters"]["nh"] == default["nh"] == 3  # 3 mm gaps, 0.9 mm pixels
    paper = cli("evaluate", tube, "--keep-every", "2", "--preset", "paper", "--method",
                "default", "--max-iter", "100", "--json", "-")  # fmt: skip
    assert paper.exit_code == 0, paper.output
    (record,) = json.loads(paper.stdout)["records"]
    assert record["nh"] == 10 and record["init"] == "linear"
    assert json.loads(paper.stdout)["run_parameters"]["dtype"] == "float64"
