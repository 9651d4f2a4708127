"""Hostile outputs and manifests: one output check before any work, nothing lost.

Two outputs on one file, an output that is an input (by path, link or inode), ``--force``
onto links and special files, names too long for their folder, manifests that are not
UTF-8 or whose rows do not fit their header, and a batch resumed over a cut-short mesh.
Each case stops with exit code 1 (or a library error) and a message that names the
paths and the fix, and leaves every file as it was.
"""

from __future__ import annotations

import dataclasses
import json
import os
import stat
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest

from fracrecon.batch import BatchJob, BatchOptions, jobs_from_manifest, run_batch
from fracrecon.errors import InputError, OutputError
from fracrecon.job import check_job_outputs, check_outputs
from fracrecon.solver import SolverParameters

FAST = ("--nh", "3", "--jobs", "1", "--max-iter", "300", "-q")
BATCH = BatchOptions(params=SolverParameters(nh=3, max_iter=300))


def _one_line_error(result) -> str:
    """The command failed with exit code 1 and one line on stderr, no traceback."""
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output and "internal error" not in result.output
    return lines[0]


def _listing(folder) -> dict[str, bytes | str]:
    """Each entry of ``folder``: a file's bytes, or what a link points to."""
    out: dict[str, bytes | str] = {}
    for p in sorted(folder.iterdir()):
        out[p.name] = os.readlink(p) if p.is_symlink() else p.read_bytes() if p.is_file() else ""
    return out


@pytest.fixture
def label_map(tmp_path):
    """``labels.nii.gz``: labels 1 and 2, two discs side by side on three slices."""
    yy, xx = np.mgrid[:32, :32]
    plane = np.zeros((32, 32), np.uint8)
    plane[(yy - 10) ** 2 + (xx - 10) ** 2 <= 25] = 1
    plane[(yy - 21) ** 2 + (xx - 21) ** 2 <= 25] = 2
    path = tmp_path / "labels.nii.gz"
    nib.save(nib.Nifti1Image(np.stack([plane] * 3, axis=-1), np.diag([1.0, 1, 3, 1])), path)
    return path


# ---- 1, 10: two outputs on one file ---------------------------------------------------


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (("-o", "x.stl", "--json", "x.stl"), ("-o", "--json")),
        (("-o", "y.stl", "--volume", "v.nii", "--json", "v.nii"), ("--volume", "--json")),
        (("-o", "y.stl", "--preview", "p.png", "--json", "./p.png"), ("--preview", "--json")),
    ],
)
def test_two_outputs_on_one_path_are_refused_naming_both(cli, png_pair, tmp_path, options, named):
    before = _listing(tmp_path)
    args = [tmp_path / a if not a.startswith("-") else a for a in options]
    line = _one_line_error(cli("run", *png_pair, *args, *FAST))
    assert "given as two outputs" in line
    assert all(f"{option} '" in line for option in named), line
    assert _listing(tmp_path) == before  # nothing written


def test_a_json_path_equal_to_a_label_mesh_is_refused_before_the_solve(
    cli, label_map, tmp_path, monkeypatch
):
    import fracrecon.cli

    def no_solve(*args, **kwargs):
        raise AssertionError("solved despite the clash")

    monkeypatch.setattr(fracrecon.cli, "run_job", no_solve)
    before = _listing(tmp_path)
    mesh, report = tmp_path / "organ.stl", tmp_path / "organ_label-2.stl"
    result = cli("run", label_map, "--label", "each", "-o", mesh, "--json", report, *FAST)
    line = _one_line_error(result)
    assert f"--json {str(report)!r}" in line and f"-o {str(report)!r}" in line
    assert _listing(tmp_path) == before


def test_two_hard_links_of_one_file_are_two_outputs_on_one_file(tmp_path):
    (tmp_path / "a.stl").write_text("old")
    os.link(tmp_path / "a.stl", tmp_path / "b.json")
    with pytest.raises(OutputError, match="given as two outputs"):
        check_outputs([tmp_path / "a.stl", tmp_path / "b.json"], force=True)


def test_evaluate_json_and_csv_on_one_file_are_refused(cli, disc_nifti, tmp_path):
    truth = disc_nifti(tmp_path / "truth.nii.gz", 8)
    report = tmp_path / "X"
    result = cli("evaluate", truth, "--keep-every", "2", "--json", report, "--csv", report)
    line = _one_line_error(result)
    assert f"--json {str(report)!r}" in line and f"--csv {str(report)!r}" in line
    assert not report.exists()
    # a hard link of an existing --json file is the same file too, with --force
    report.write_text("kept")
    os.link(report, tmp_path / "Y")
    args = ("--json", report, "--csv", tmp_path / "Y", "--force")
    assert "given as two outputs" in _one_line_error(
        cli("evaluate", truth, "--keep-every", "2", *args)
    )
    assert report.read_text() == "kept"


# ---- 5: an output that is an input ------------------------------------------------------


def test_a_hard_link_of_an_input_is_an_input_even_with_force(cli, png_pair, tmp_path):
    bottom, top = png_pair
    os.link(top, tmp_path / "view.png")  # another name of the same file
    before = _listing(tmp_path)
    result = cli("preview", bottom, top, "-o", tmp_path / "view.png", "--force", *FAST)
    assert "is also an input" in _one_line_error(result)
    assert _listing(tmp_path) == before  # the input is intact


def test_the_volume_onto_the_input_is_refused_even_with_force(cli, disc_nifti, tmp_path):
    source = disc_nifti(tmp_path / "in.nii.gz", 8)
    before = _listing(tmp_path)
    args = ("-o", tmp_path / "x.stl", "--volume", source, "--force")
    line = _one_line_error(cli("run", source, *args, *FAST))
    assert "--volume" in line and "is also an input" in line
    assert _listing(tmp_path) == before


def test_a_file_of_an_input_folder_is_an_input(tmp_path):
    series = tmp_path / "series"
    series.mkdir()
    (series / "IM0001").write_bytes(b"a slice")
    with pytest.raises(OutputError, match="is also an input"):
        check_outputs([series / "IM0001"], inputs=[series], force=True)
    check_outputs([series / "new.json"], inputs=[series])  # a new file there is not


# ---- 4: --force onto links and special files --------------------------------------------


def test_force_never_replaces_a_symbolic_link(cli, png_pair, tmp_path):
    real = tmp_path / "real.stl"
    real.write_text("the user's mesh")
    (tmp_path / "link.stl").symlink_to(real)
    (tmp_path / "dangling.stl").symlink_to(tmp_path / "nowhere.stl")
    before = _listing(tmp_path)
    for name in ("link.stl", "dangling.stl"):
        result = cli("run", *png_pair, "-o", tmp_path / name, "--force", *FAST)
        line = _one_line_error(result)
        assert "is a symbolic link" in line and "remove the link" in line
    assert _listing(tmp_path) == before  # both links and the file they name kept


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_force_never_replaces_a_fifo_or_a_folder(tmp_path):
    os.mkfifo(tmp_path / "pipe.json")
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(OutputError, match=r"--json '.*pipe\.json' is a FIFO \(named pipe\)"):
        check_job_outputs([], json_path=tmp_path / "pipe.json", force=True)
    with pytest.raises(OutputError, match="is a folder"):
        check_outputs([tmp_path / "dir.json"], force=True)
    assert stat.S_ISFIFO(os.lstat(tmp_path / "pipe.json").st_mode)


# ---- 16: names too long for their folder --------------------------------------------------


@pytest.mark.parametrize("length", [300, 250])  # the name itself; only its temporary name
def test_a_name_too_long_for_its_folder_stops_before_reading(cli, tmp_path, length):
    output = tmp_path / ("m" * (length - 4) + ".stl")
    # the input does not exist: an output check after reading would say so instead
    result = cli("run", tmp_path / "a.png", tmp_path / "b.png", "-o", output, *FAST)
    line = _one_line_error(result)
    assert "too long for its folder" in line and "choose a shorter name" in line
    assert list(tmp_path.iterdir()) == []


def test_a_batch_job_with_a_too_long_name_fails_before_its_solve(disc_nifti, tmp_path, monkeypatch):
    import fracrecon.batch

    source = disc_nifti(tmp_path / "a.nii.gz", 8)
    out = tmp_path / "out"
    out.mkdir()
    read = []
    real = fracrecon.batch.read_stack
    monkeypatch.setattr(
        fracrecon.batch, "read_stack", lambda *a, **k: read.append(a) or real(*a, **k)
    )
    jobs = [BatchJob("n" * 300, (source,)), BatchJob("fine", (source,))]
    failed, fine = run_batch(jobs, out, BATCH).jobs
    assert failed.status == "failed" and "too long for its folder" in failed.error
    assert fine.status == "ok" and len(read) == 1  # the long name's input was never read


# ---- batch output folder and resume ---------------------------------------------------


def test_batch_output_folder_that_is_a_file_is_one_clear_line(cli, disc_nifti, tmp_path):
    source = disc_nifti(tmp_path / "a.nii.gz", 8)
    (tmp_path / "results").write_text("not a folder")
    line = _one_line_error(cli("batch", source, "-o", tmp_path / "results", *FAST))
    assert "is a file, not a folder" in line and "FileExistsError" not in line
    assert (tmp_path / "results").read_text() == "not a folder"


def test_resume_redoes_a_job_whose_mesh_was_cut_short(disc_nifti, tmp_path):
    source = disc_nifti(tmp_path / "a.nii.gz", 8)
    out = tmp_path / "out"
    out.mkdir()
    jobs = [BatchJob("a", (source,))]
    options = dataclasses.replace(BATCH, volume=True)
    assert [j.status for j in run_batch(jobs, out, options).jobs] == ["ok"]
    whole = (out / "a.stl").read_bytes()
    record = json.loads((out / "a.json").read_text())["files"]
    assert set(record) == {"mesh", "volume"}
    assert record["mesh"]["size"] == len(whole) and len(record["mesh"]["sha256"]) == 64
    assert [j.status for j in run_batch(jobs, out, options).jobs] == ["skipped"]
    (out / "a.stl").write_bytes(whole[:100])  # cut short: the size differs
    assert [j.status for j in run_batch(jobs, out, options).jobs] == ["ok"]
    assert (out / "a.stl").read_bytes() == whole
    volume = (out / "a.nii.gz").read_bytes()  # same size, other bytes: the hash differs
    (out / "a.nii.gz").write_bytes(bytes(len(volume)))
    assert [j.status for j in run_batch(jobs, out, options).jobs] == ["ok"]
    assert (out / "a.nii.gz").read_bytes() == volume


# ---- 11, 14: manifests ------------------------------------------------------------------


def test_a_latin1_manifest_is_one_line_naming_the_file_and_the_fix(cli, tmp_path):
    manifest = tmp_path / "jobs.csv"
    manifest.write_bytes("input,output\nscan.nii.gz,café\n".encode("latin-1"))
    with pytest.raises(InputError, match=r"is not UTF-8 text \(byte 0xe9 on line 2\)"):
        jobs_from_manifest(manifest)
    line = _one_line_error(cli("batch", manifest, "-o", tmp_path / "out", *FAST))
    assert str(manifest) in line and "save it as UTF-8" in line
    # UTF-8, with or without a byte-order mark, reads
    manifest.write_bytes("\ufeffinput,output\nscan.nii.gz,café\n".encode())
    assert [j.name for j in jobs_from_manifest(manifest)] == ["café"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("input,output\na.nii.gz,alpha,0.5\n", r"line 2: 3 cells for 2 columns"),
        ("input,output,s\na.nii.gz,alpha,0.5\nb.nii.gz,beta,1,7\n", r"line 3: 4 cells for 3"),
        ("input,input\na.nii.gz,b.nii.gz\n", r"column 'input' is in the header twice"),
        ("input,s,output,s\na.nii.gz,0.5,a,1\n", r"column 's' is in the header twice"),
    ],
)
def test_manifest_rows_and_header_must_fit(cli, tmp_path, text, message):
    manifest = tmp_path / "jobs.csv"
    manifest.write_text(text)
    with pytest.raises(InputError, match=message):
        jobs_from_manifest(manifest)
    line = _one_line_error(cli("batch", manifest, "-o", tmp_path / "out", *FAST))
    assert str(manifest) in line


def test_empty_trailing_cells_of_a_spreadsheet_are_not_extra(tmp_path):
    manifest = tmp_path / "jobs.csv"
    manifest.write_text("input,output\na.nii.gz,alpha,,\n")
    [job] = jobs_from_manifest(manifest)
    assert job.name == "alpha" and job.overrides == {}


# ---- 13: two runs onto the same new outputs -----------------------------------------------


def test_an_output_that_appears_during_the_run_is_kept(cli, png_pair, tmp_path, monkeypatch):
    import fracrecon.cli

    mesh, report = tmp_path / "x.stl", tmp_path / "x.json"
    real = fracrecon.cli.run_job

    def other_run_first(job, **kwargs):  # after the check, before this run's files
        finished = real(job, **kwargs)
        mesh.write_text("the other run's mesh")
        return finished

    monkeypatch.setattr(fracrecon.cli, "run_job", other_run_first)
    line = _one_line_error(cli("run", *png_pair, "-o", mesh, "--json", report, *FAST))
    assert f"{str(mesh)!r} appeared while this run was working" in line
    assert mesh.read_text() == "the other run's mesh"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png", "x.stl"]


@pytest.mark.skipif(os.name != "posix", reason="POSIX processes")
def test_two_runs_at_once_onto_the_same_outputs_one_wins(tmp_path, sample_pair):
    import subprocess
    import sys

    import trimesh

    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root)}
    mesh, report = tmp_path / "x.stl", tmp_path / "x.json"
    # a solve of a few seconds: both runs are past their checks before either writes
    command = [sys.executable, "-m", "fracrecon.cli", "run", *sample_pair("cylinder")]
    command += ["-o", mesh, "--json", report, "--nh", "3", "--jobs", "1", "--tol", "0"]
    command += ["--max-iter", "3000", "--dtype", "float64", "-q"]  # float64: --tol 0 holds
    runs = [
        subprocess.Popen(
            [str(c) for c in command], cwd=root, env=env, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outcomes = sorted((run.wait(timeout=120), run.stderr.read()) for run in runs)
    (ok, _), (failed, message) = outcomes
    assert (ok, failed) == (0, 1), outcomes
    # the loser is refused in one line: as a rule when its write finds the winner's file
    # (the race); on a loaded machine it can start so late that the winner has written
    # before its checks, which then refuse it (the same outcome for the user)
    raced = f"{str(mesh)!r} appeared while this run was working" in message
    late = "exists; pass --force to replace it" in message
    assert raced or late, message
    assert len(message.strip().splitlines()) == 1
    faces = json.loads(report.read_text())["results"][0]["mesh"]["faces"]
    surviving = trimesh.load(mesh, force="mesh")
    assert len(surviving.faces) == faces and surviving.is_watertight
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json", "x.stl"]


def test_a_manifest_where_the_summary_goes_is_kept(cli, disc_nifti, tmp_path):
    disc_nifti(tmp_path / "a.nii.gz", 8)
    manifest = tmp_path / "batch.csv"  # the name of the batch's own summary, in -o
    manifest.write_text("input,output\na.nii.gz,alpha\n")
    line = _one_line_error(cli("batch", manifest, "-o", tmp_path, *FAST))
    assert f"{str(manifest)!r} is also an input" in line
    assert manifest.read_text() == "input,output\na.nii.gz,alpha\n"
    assert not (tmp_path / "alpha.stl").exists()
