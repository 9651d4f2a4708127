"""``fracrecon compare`` on the command line: exit codes, what it prints, its JSON.

The figures themselves are tested on the library in tests/test_compare.py.
"""

import json

import numpy as np
import pytest
from PIL import Image


def _shifted_pair(tmp_path, pair, columns):
    paths = []
    for side, source in zip(("bottom", "top"), pair, strict=True):
        image = np.array(Image.open(source))
        path = tmp_path / f"shift{columns}_{side}.png"
        Image.fromarray(np.roll(image, columns, axis=1)).save(path)
        paths.append(path)
    return paths


def test_run_is_byte_identical_and_compare_gates_a_shifted_input(cli, sample_pair, tmp_path):
    pair = sample_pair("cylinder")
    first, second, moved = tmp_path / "a.stl", tmp_path / "b.stl", tmp_path / "c.stl"
    for out in (first, second):
        result = cli("run", *pair, "--nh", "4", "--smooth", "0", "-o", out, "-q")
        assert result.exit_code == 0, result.output
    assert first.read_bytes() == second.read_bytes()

    result = cli("compare", second, first, "--max-hausdorff", "0", "--min-dice", "1")
    assert result.exit_code == 0, result.output
    assert "within every limit" in result.output

    result = cli(
        "run", *_shifted_pair(tmp_path, pair, 2), "--nh", "4", "--smooth", "0", "-o", moved, "-q"
    )
    assert result.exit_code == 0, result.output
    result = cli("compare", moved, first, "--max-hausdorff", "0.5", "--max-volume-change", "1")
    assert result.exit_code == 1
    assert result.output.splitlines()[-1] == "outside: Hausdorff distance 2 mm > 0.5 mm"

    result = cli("compare", moved, first, "--json", "-")
    assert result.exit_code == 0  # no limit: a report, not a check
    report = json.loads(result.stdout)
    # 2 mm to the float32 rounding of the STL's coordinates (about 1e-5 mm here)
    assert report["hausdorff"] == pytest.approx(2.0, abs=1e-4) and report["within"]
    # the same shape moved: the volume to rounding (the distance maps end at the image edge)
    assert report["dice"] < 1 and abs(report["volume_change"]) < 1e-4


def test_compare_cli_errors(cli, tmp_path):
    result = cli("compare", tmp_path / "a.stl", tmp_path / "b.stl")
    assert result.exit_code == 1 and "does not exist" in result.output
    result = cli("compare", "a.stl", "b.stl", "--min-dice", "1.5")
    assert result.exit_code == 2 and "--min-dice" in result.output
    assert "Invalid value for '--min-dice'" in result.output
