"""``fracrecon batch`` on the command line: exit codes, what it prints, its options.

What the batch does (skips, failures, overrides, pools) is tested on the library in
tests/test_batch.py.
"""

import json

import pytest

FAST = ("--nh", "3", "--jobs", "1", "--max-iter", "300")


def _statuses(outdir):
    summary = json.loads((outdir / "batch.json").read_text())
    return {j["name"]: j["status"] for j in summary["jobs"]}


@pytest.fixture
def manifest(tmp_path, disc_nifti):
    """Three jobs: alpha is fine, broken is not a NIfTI file, bad asks for s = 7."""
    data = tmp_path / "data"
    data.mkdir()
    disc_nifti(data / "a.nii.gz", 8)
    (data / "broken.nii.gz").write_bytes(b"not a nifti file")
    path = data / "jobs.csv"
    path.write_text("input,output,s\na.nii.gz,alpha,\nbroken.nii.gz,,\na.nii.gz,bad,7\n")
    return path


def test_failed_jobs_are_named_on_stderr_and_exit_1_on_every_run(cli, manifest, tmp_path):
    out = tmp_path / "out"  # made by the command
    first = cli("batch", manifest, "-o", out, *FAST)
    assert first.exit_code == 1
    assert "failed: broken" in first.stderr and "failed: bad" in first.stderr
    assert "broken.nii.gz" in first.stderr and "s must be in (0, 1], got 7.0" in first.stderr
    assert _statuses(out) == {"alpha": "ok", "broken": "failed", "bad": "failed"}
    second = cli("batch", manifest, "-o", out, *FAST)
    assert second.exit_code == 1
    assert "failed: broken" in second.stderr
    assert _statuses(out) == {"alpha": "skipped", "broken": "failed", "bad": "failed"}
    before = (out / "alpha.stl").stat().st_mtime_ns
    forced = cli("batch", manifest, "-o", out, "--force", *FAST)
    assert forced.exit_code == 1
    assert _statuses(out) == {"alpha": "ok", "broken": "failed", "bad": "failed"}
    assert (out / "alpha.stl").stat().st_mtime_ns != before


def test_options_are_the_defaults_of_every_job_of_a_pattern(cli, tmp_path, disc_nifti):
    for name, radius in (("c", 6), ("a", 8), ("b", 9)):
        disc_nifti(tmp_path / f"{name}.nii.gz", radius)
    out = tmp_path / "out"
    pattern = str(tmp_path / "*.nii.gz")  # quoted: the command expands it
    args = ("batch", pattern, "-o", out, *FAST, "--format", "obj")
    result = cli(*args, "--s", "1", "--volume")
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "batch.json").read_text())
    assert [j["name"] for j in summary["jobs"]] == ["a", "b", "c"]
    for name in "abc":
        assert (out / f"{name}.obj").exists() and (out / f"{name}.nii.gz").exists()
        parameters = json.loads((out / f"{name}.json").read_text())["parameters"]
        assert (parameters["s"], parameters["nh"], parameters["max_iter"]) == (1, 3, 300)
    assert cli(*args, "--s", "1", "--volume").exit_code == 0
    assert _statuses(out) == {"a": "skipped", "b": "skipped", "c": "skipped"}
    assert cli(*args).exit_code == 0  # s back to its default: every job is redone
    assert _statuses(out) == {"a": "ok", "b": "ok", "c": "ok"}


def test_pattern_matching_nothing_is_an_error(cli, tmp_path):
    result = cli("batch", str(tmp_path / "*.nii.gz"), "-o", tmp_path / "out")
    assert result.exit_code == 1 and "matches no file" in result.stderr


def test_unreachable_scheduler_is_one_line(cli, tmp_path, disc_nifti):
    pytest.importorskip("distributed")
    path = disc_nifti(tmp_path / "a.nii.gz", 6)
    result = cli("batch", path, "-o", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:9")
    assert result.exit_code == 1
    assert "Dask scheduler" in result.output
