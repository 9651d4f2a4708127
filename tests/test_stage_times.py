"""The stage split of benchmarks/bench.py (``--only stages``) measures ``fracrecon run`` itself.

The bench times a run by wrapping, in a child process, the library functions that the
command and :func:`fracrecon.job.run_job` call. These tests check that the wrapped run is
the same run (its STL is byte for byte the plain command's), that every wrapped stage is
reached, and that the split adds up by construction: disjoint spans inside the process's
lifetime, the gap solves inside the solve stage. No timing thresholds.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("fracrecon_bench", ROOT / "benchmarks/bench.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _args(sample_pair, out: Path, *extra) -> list[str]:
    bottom, top = sample_pair("oblique")
    return ["run", str(bottom), str(top), "--jobs", "1", "-q", "--force", "-o", str(out), *extra]


def test_the_timed_run_is_the_command_and_its_stages_add_up(bench, sample_pair, tmp_path):
    timed_out, plain_out = tmp_path / "timed.stl", tmp_path / "plain.stl"
    volume = tmp_path / "v.nii.gz"
    got = bench._timed_run(
        _args(sample_pair, timed_out, "--volume", str(volume), "--json", "-"),
        tmp_path,
        volume=True,
    )
    plain = subprocess.run(
        [sys.executable, "-m", "fracrecon.cli", *_args(sample_pair, plain_out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert plain.returncode == 0, plain.stderr
    assert timed_out.read_bytes() == plain_out.read_bytes()  # the timers change nothing

    stages = got["stages"]
    wanted = {stage for _, _, stage in bench.STAGE_CALLS}
    wanted |= {"interpreter start", "import fracrecon.cli", "options, output checks", "exit"}
    assert set(stages) == wanted
    assert all(seconds >= 0 for seconds in stages.values()), stages
    assert sum(stages.values()) <= got["total"]  # disjoint spans within the process's life
    # the per-gap times are the report's, and the gaps are solved inside the solve stage
    assert got["gap_sum"] == sum(g["wall_time"] for g in got["gaps"])
    assert 0 < got["gap_sum"] <= stages["solve"]
    assert len(got["gaps"]) == 1 and got["gap_median"] == got["gap_sum"]
    # every table row names stages the run has
    for _, names in bench.STAGE_ROWS:
        assert set(names) <= set(stages), names


def test_a_stage_the_run_never_reaches_is_reported(bench, sample_pair, tmp_path):
    # volume=True times the --volume writer, but this run writes no volume
    with pytest.raises(RuntimeError, match=r"no call of the stages \['write volume'\]"):
        bench._timed_run(
            _args(sample_pair, tmp_path / "a.stl", "--json", "-"), tmp_path, volume=True
        )


def test_the_end_series_has_empty_end_slices_and_the_same_middle(bench, tmp_path):
    import pydicom

    def organ_pixels(folder: Path) -> dict[float, int]:
        """Position -> pixels above 110 HU (the organ) of each slice."""
        out = {}
        for path in folder.iterdir():
            ds = pydicom.dcmread(path)
            hu = ds.pixel_array.astype(float) * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
            out[float(ds.ImagePositionPatient[2])] = int((hu > 110).sum())
        return out

    for name, ends in (("full", 0), ("ends", 2)):
        (tmp_path / name).mkdir()
        bench.write_phantom_series(tmp_path / name, 8, 64, empty_ends=ends)
    full, ends = organ_pixels(tmp_path / "full"), organ_pixels(tmp_path / "ends")
    order = sorted(full)
    assert sorted(ends) == order
    assert all(full[z] > 0 for z in order)
    assert [ends[z] for z in order[:2] + order[-2:]] == [0, 0, 0, 0]
    assert [ends[z] for z in order[2:-2]] == [full[z] for z in order[2:-2]]
    assert order == [2.5 * k for k in range(8)]
