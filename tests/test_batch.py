"""fracrecon.batch: manifests, globs, resume, force, per-row overrides, failures.

The command line (exit codes, what it prints, its options) is in tests/test_cli_batch.py.
"""

import csv
import dataclasses
import json

import nibabel as nib
import numpy as np
import pytest

from fracrecon.batch import BatchJob, BatchOptions, jobs_from_inputs, jobs_from_manifest, run_batch
from fracrecon.errors import InputError
from fracrecon.solver import SolverParameters

#: small and in this process: nh 3, at most 300 iterations, one gap at a time
FAST = BatchOptions(params=SolverParameters(nh=3, max_iter=300))


def _manifest(path, rows, header=("input", "output")):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def _statuses(outdir):
    summary = json.loads((outdir / "batch.json").read_text())
    return {j["name"]: j["status"] for j in summary["jobs"]}


def _failed(result):
    return [j.name for j in result.failed]


@pytest.fixture
def three_jobs(tmp_path, disc_nifti):
    """The jobs of a manifest (alpha, broken, beta: the second is not a NIfTI file) and
    an empty output folder."""
    data = tmp_path / "data"
    data.mkdir()
    disc_nifti(data / "a.nii.gz", 8)
    disc_nifti(data / "b.nii.gz", 10)
    (data / "broken.nii.gz").write_bytes(b"not a nifti file")
    manifest = _manifest(
        data / "jobs.csv",
        [["a.nii.gz", "alpha"], ["broken.nii.gz", ""], ["b.nii.gz", "beta"]],
    )
    out = tmp_path / "out"
    out.mkdir()
    return jobs_from_manifest(manifest), out


def test_broken_job_is_reported_others_finish_and_rerun_skips(three_jobs):
    jobs, out = three_jobs
    first = run_batch(jobs, out, FAST)
    assert _failed(first) == ["broken"]
    assert "broken.nii.gz" in first.failed[0].error
    assert _statuses(out) == {"alpha": "ok", "broken": "failed", "beta": "ok"}
    summary = json.loads((out / "batch.json").read_text())
    broken = next(j for j in summary["jobs"] if j["name"] == "broken")
    assert broken["error"] and "broken.nii.gz" in broken["error"]
    alpha = next(j for j in summary["jobs"] if j["name"] == "alpha")
    assert alpha["iterations"] > 0 and alpha["wall_time"] > 0
    for name in ("alpha", "beta"):
        assert (out / f"{name}.stl").stat().st_size > 0
        report = json.loads((out / f"{name}.json").read_text())
        assert report["results"][0]["mesh"]["watertight"]
    assert not (out / "broken.stl").exists()
    rows = list(csv.DictReader((out / "batch.csv").open()))
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]

    done = [out / f"{n}.{ext}" for n in ("alpha", "beta") for ext in ("stl", "json")]
    mtimes = [p.stat().st_mtime_ns for p in done]
    second = run_batch(jobs, out, FAST)
    assert _failed(second) == ["broken"]
    assert _statuses(out) == {"alpha": "skipped", "broken": "failed", "beta": "skipped"}
    assert [p.stat().st_mtime_ns for p in done] == mtimes


def test_force_redoes_finished_jobs(three_jobs):
    jobs, out = three_jobs
    run_batch(jobs, out, FAST)
    before = (out / "alpha.stl").stat().st_mtime_ns
    again = run_batch(jobs, out, FAST, force=True)
    assert _failed(again) == ["broken"]
    assert _statuses(out) == {"alpha": "ok", "broken": "failed", "beta": "ok"}
    assert (out / "alpha.stl").stat().st_mtime_ns != before


def test_changed_parameters_redo_the_job(tmp_path, disc_nifti):
    jobs = jobs_from_inputs([disc_nifti(tmp_path / "a.nii.gz", 8)])
    out = tmp_path / "out"
    out.mkdir()
    assert _failed(run_batch(jobs, out, FAST)) == []
    assert _failed(run_batch(jobs, out, FAST)) == []
    assert _statuses(out) == {"a": "skipped"}
    s1 = BatchOptions(params=dataclasses.replace(FAST.params, s=1.0))
    assert _failed(run_batch(jobs, out, s1)) == []
    assert _statuses(out) == {"a": "ok"}


def test_per_row_overrides_take_effect(tmp_path, disc_nifti):
    disc_nifti(tmp_path / "a.nii.gz", 8)
    manifest = _manifest(
        tmp_path / "jobs.csv",
        [["a.nii.gz", "plain", "", ""], ["a.nii.gz", "classic", "1", "nearest"]],
        header=("input", "output", "s", "method"),
    )
    out = tmp_path / "out"
    out.mkdir()
    result = run_batch(jobs_from_manifest(manifest), out, dataclasses.replace(FAST, volume=True))
    assert _failed(result) == [], result.failed
    plain = json.loads((out / "plain.json").read_text())
    classic = json.loads((out / "classic.json").read_text())
    assert plain["parameters"]["s"] == 0.5 and plain["results"][0]["method"] == "fch"
    assert classic["parameters"]["s"] == 1 and classic["batch"]["parameters"]["s"] == 1
    assert classic["results"][0]["method"] == "nearest"
    assert (out / "classic.nii.gz").exists()


def test_bad_override_fails_only_its_row(tmp_path, disc_nifti):
    disc_nifti(tmp_path / "a.nii.gz", 8)
    manifest = _manifest(
        tmp_path / "jobs.csv",
        [["a.nii.gz", "good", ""], ["a.nii.gz", "bad", "7"]],
        header=("input", "output", "s"),
    )
    out = tmp_path / "out"
    out.mkdir()
    result = run_batch(jobs_from_manifest(manifest), out, FAST)
    assert _failed(result) == ["bad"]
    assert _statuses(out) == {"good": "ok", "bad": "failed"}
    assert result.failed[0].error == "s must be in (0, 1], got 7.0"


def test_glob_patterns_are_expanded_sorted(tmp_path, disc_nifti):
    for name, radius in (("c", 6), ("a", 8), ("b", 9)):
        disc_nifti(tmp_path / f"{name}.nii.gz", radius)
    out = tmp_path / "out"
    out.mkdir()
    jobs = jobs_from_inputs([str(tmp_path / "*.nii.gz")])
    assert [j.name for j in jobs] == ["a", "b", "c"]
    result = run_batch(jobs, out, dataclasses.replace(FAST, mesh_format="obj"))
    assert _failed(result) == [], result.failed
    summary = json.loads((out / "batch.json").read_text())
    assert [j["name"] for j in summary["jobs"]] == ["a", "b", "c"]
    assert all((out / f"{n}.obj").exists() for n in "abc")


def test_manifest_errors_name_the_problem(tmp_path):
    bad = _manifest(tmp_path / "a.csv", [["x"]], header=("path",))
    with pytest.raises(InputError, match="no 'input' column"):
        jobs_from_manifest(bad)
    dup = _manifest(tmp_path / "b.csv", [["x.nii.gz", "same"], ["y.nii.gz", "same"]])
    with pytest.raises(InputError, match="two jobs write 'same'"):
        jobs_from_manifest(dup)
    with pytest.raises(InputError, match="'batch' is taken"):
        jobs_from_inputs([tmp_path / "batch.nii.gz"])
    with pytest.raises(InputError, match=r"pattern '.*\*\.nii\.gz' matches no file"):
        jobs_from_inputs([str(tmp_path / "*.nii.gz")])


def test_library_run_batch(tmp_path, disc_nifti):
    path = disc_nifti(tmp_path / "m.nii.gz", 8)
    out = tmp_path / "out"
    out.mkdir()
    seen = []
    options = BatchOptions(params=SolverParameters(nh=3, max_iter=300))
    result = run_batch(
        [BatchJob("m", (path,))], out, options, progress=lambda *a: seen.append(a[3])
    )
    assert [j.status for j in result.jobs] == ["ok"] and seen == ["running", "ok"]
    assert json.loads((out / "m.json").read_text())["batch"]["inputs"] == [str(path)]


def test_dask_local_cluster_gives_the_local_pool_outputs(tmp_path):
    # the same gap task runs on a two-worker cluster on loopback: byte-identical meshes
    distributed = pytest.importorskip("distributed")
    from fracrecon.pool import scheduler_executor

    yy, xx = np.mgrid[:32, :32]
    inputs = []
    for k, radii in enumerate([(5, 8, 6, 9), (7, 5, 8, 6)]):
        discs = [((yy - 15.5) ** 2 + (xx - 14.5 - j) ** 2 <= r**2) for j, r in enumerate(radii)]
        path = tmp_path / f"series{k}.nii.gz"
        data = np.stack(discs, axis=-1).astype(np.uint8)
        nib.save(nib.Nifti1Image(data, np.diag([1.0, 1.0, 3.0, 1.0])), path)
        inputs.append(str(path))
    jobs = jobs_from_inputs(inputs)
    options = BatchOptions(params=SolverParameters(nh=3))
    local = tmp_path / "local"
    local.mkdir()
    assert _failed(run_batch(jobs, local, options, n_jobs=2)) == []
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
        processes=True,
    ) as cluster:
        remote = tmp_path / "remote"
        remote.mkdir()
        with scheduler_executor(cluster.scheduler_address) as executor:
            assert executor is not None
            assert _failed(run_batch(jobs, remote, options, n_jobs=2, executor=executor)) == []
    meshes = sorted(p.name for p in local.glob("*.stl"))
    assert len(meshes) == 2 and meshes == sorted(p.name for p in remote.glob("*.stl"))
    for name in meshes:
        assert (local / name).read_bytes() == (remote / name).read_bytes()


def test_an_interrupted_batch_writes_its_summary_and_resumes(disc_nifti, tmp_path, monkeypatch):
    import fracrecon.batch as batch_module

    data = tmp_path / "data"
    data.mkdir()
    jobs = [
        BatchJob(name, (disc_nifti(data / f"{name}.nii.gz", r),))
        for name, r in (("one", 8), ("two", 9), ("three", 10))
    ]
    out = tmp_path / "out"
    out.mkdir()
    options = BatchOptions(params=SolverParameters(nh=3, max_iter=300))
    real = batch_module._solve_job
    calls = []

    def interrupted_second(job, *args, **kwargs):
        calls.append(job.name)
        if job.name == "two":
            raise KeyboardInterrupt
        return real(job, *args, **kwargs)

    monkeypatch.setattr(batch_module, "_solve_job", interrupted_second)
    with pytest.raises(KeyboardInterrupt):
        run_batch(jobs, out, options)
    assert _statuses(out) == {"one": "ok", "two": "interrupted", "three": "pending"}
    summary = json.loads((out / "batch.json").read_text())
    assert summary["counts"] == {"ok": 1, "skipped": 0, "failed": 0, "interrupted": 1, "pending": 1}
    assert not (out / "two.stl").exists()
    monkeypatch.setattr(batch_module, "_solve_job", real)
    result = run_batch(jobs, out, options)
    assert [j.status for j in result.jobs] == ["skipped", "ok", "ok"]
    assert _statuses(out) == {"one": "skipped", "two": "ok", "three": "ok"}


def test_pooled_batch_overlaps_jobs_and_keeps_their_order_outputs_and_failures(
    disc_nifti, tmp_path
):
    data = tmp_path / "data"
    data.mkdir()
    names = ["a", "broken", "b", "c"]
    for name, r in (("a", 8), ("b", 9), ("c", 10)):
        disc_nifti(data / f"{name}.nii.gz", r)
    (data / "broken.nii.gz").write_bytes(b"not a nifti file")
    jobs = [BatchJob(n, (data / f"{n}.nii.gz",)) for n in names]
    options = BatchOptions(params=SolverParameters(nh=3, max_iter=300))
    outs = {}
    for n_jobs in (1, 2):
        out = tmp_path / f"out{n_jobs}"
        out.mkdir()
        seen = []
        result = run_batch(
            jobs,
            out,
            options,
            n_jobs=n_jobs,
            progress=lambda i, c, n, s, seen=seen: seen.append((n, s)),
        )
        assert [j.name for j in result.jobs] == names
        assert [j.status for j in result.jobs] == ["ok", "failed", "ok", "ok"]
        assert sorted(n for n, s in seen if s != "running") == sorted(names)
        outs[n_jobs] = out
    for name in ("a", "b", "c"):
        assert (outs[1] / f"{name}.stl").read_bytes() == (outs[2] / f"{name}.stl").read_bytes()


def test_an_interrupt_while_the_previous_job_is_written_keeps_that_job(
    disc_nifti, tmp_path, monkeypatch
):
    import fracrecon.batch as batch_module

    data = tmp_path / "data"
    data.mkdir()
    jobs = [
        BatchJob(n, (disc_nifti(data / f"{n}.nii.gz", r),)) for n, r in (("one", 8), ("two", 9))
    ]
    out = tmp_path / "out"
    out.mkdir()
    real = batch_module._solve_job

    def interrupted_second(job, *args, **kwargs):
        if job.name == "two":
            raise KeyboardInterrupt
        return real(job, *args, **kwargs)

    monkeypatch.setattr(batch_module, "_solve_job", interrupted_second)
    options = BatchOptions(params=SolverParameters(nh=3, max_iter=300))
    with pytest.raises(KeyboardInterrupt):
        run_batch(jobs, out, options, n_jobs=2)
    assert _statuses(out) == {"one": "ok", "two": "interrupted"}
    assert (out / "one.stl").is_file() and (out / "one.json").is_file()
