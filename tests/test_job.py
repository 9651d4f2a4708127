"""fracrecon.job: the checks before any work, one whole job, all outputs or none."""

from __future__ import annotations

import json
import weakref

import nibabel as nib
import numpy as np
import pytest
import trimesh

import fracrecon.job
from fracrecon.errors import OutputError
from fracrecon.job import (
    Job,
    Outputs,
    check_job_outputs,
    check_outputs,
    labelled,
    run_job,
    run_report,
)
from fracrecon.mesh import summarize
from fracrecon.segment import Segmentation
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack

PARAMS = SolverParameters(nh=3, max_iter=200)


def _pixels(n=32):
    """Two slices of 0..200 pixels: disks of radius 7 and 9 (HU-like values)."""
    y, x = np.mgrid[:n, :n]
    disks = [((y - 15.5) ** 2 + (x - c) ** 2 < r**2) for c, r in ((14.5, 7), (17.5, 9))]
    images = np.stack(disks).astype(np.float32) * 200.0
    return SliceStack(images=images, positions=[0.0, 3.0], spacing=(0.5, 0.5))


def test_labelled_names():
    from pathlib import Path

    assert labelled(Path("a/organ.nii.gz"), 3) == Path("a/organ_label-3.nii.gz")
    assert labelled(Path("mesh.stl"), None) == Path("mesh.stl")
    out = Outputs(mesh=Path("m.stl"), preview=Path("p.png")).for_label(2)
    assert (out.mesh, out.volume, out.preview) == (
        Path("m_label-2.stl"),
        None,
        Path("p_label-2.png"),
    )


def test_check_outputs_refuses_each_kind_of_bad_output(tmp_path):
    (tmp_path / "old.stl").write_text("earlier")
    (tmp_path / "folder.stl").mkdir()
    source = tmp_path / "in.png"
    source.write_bytes(b"pixels")
    check_outputs([tmp_path / "new.stl", tmp_path / "new.json"], inputs=[source])
    check_outputs([tmp_path / "old.stl"], force=True)
    cases = [
        ([tmp_path / "old.stl"], "exists; pass --force"),
        ([tmp_path / "folder.stl"], "is a folder"),
        ([tmp_path / "no" / "x.stl"], "does not exist"),
        ([tmp_path / "x.stl", tmp_path / "." / "x.stl"], "given as two outputs"),
        ([tmp_path / "in.png"], "is also an input"),
    ]
    for paths, message in cases:
        with pytest.raises(OutputError, match=message):
            check_outputs(paths, inputs=[source], force=message != "exists; pass --force")


def test_an_output_reached_through_a_link_is_still_the_input(tmp_path):
    source = tmp_path / "in.png"
    source.write_bytes(b"pixels")
    (tmp_path / "link.png").symlink_to(source)
    with pytest.raises(OutputError, match="also an input"):
        check_outputs([tmp_path / "link.png"], inputs=[source], force=True)


def test_check_job_outputs_checks_the_formats_first(tmp_path):
    with pytest.raises(OutputError, match="unknown suffix"):
        check_job_outputs([Outputs(mesh=tmp_path / "x.off")])
    with pytest.raises(OutputError, match=r"--volume .*use a \.nii, \.nii\.gz, \.nrrd"):
        check_job_outputs([Outputs(mesh=tmp_path / "x.stl", volume=tmp_path / "v.mha")])
    with pytest.raises(OutputError, match=r"--label-map .*use a \.nii, \.nii\.gz, \.nrrd"):
        check_job_outputs([Outputs(mesh=tmp_path / "x.stl", label_map=tmp_path / "l.vtk")])
    with pytest.raises(OutputError, match="given as two outputs"):
        check_job_outputs([Outputs(mesh=tmp_path / "x.stl")], json_path=tmp_path / "x.stl")
    check_job_outputs([Outputs(mesh=tmp_path / "x.stl")], json_path="-")  # stdout


def test_run_job_writes_every_output_and_reports_it(tmp_path):
    out = Outputs(mesh=tmp_path / "x.stl", volume=tmp_path / "v.nii.gz")
    job = Job(_pixels(), params=PARAMS, segmentation=Segmentation(threshold=100.0), outputs=out)
    finished = run_job(job)
    record = finished.record
    assert record["output"] == str(out.mesh) and record["volume"] == str(out.volume)
    assert record["segmentation"]["threshold_used"] == 100.0
    assert len(record["gaps"]) == 1 and record["gaps"][0]["converged"]
    # the report's figures are those of the mesh on disk
    mesh = trimesh.load(out.mesh, force="mesh")
    assert record["mesh"]["faces"] == len(mesh.faces) == finished.summary.faces
    assert record["mesh"]["volume"] == pytest.approx(mesh.volume, rel=1e-5)
    assert finished.summary == summarize(finished.mesh)
    volume = nib.load(out.volume)
    assert volume.shape == (32, 32, 4)  # (x, y, planes): 2 slices, nh = 3
    report = run_report(["in"], finished.reconstruction.stack, PARAMS, [record])
    assert json.loads(json.dumps(report))["slices"] == 2


def test_solving_lets_the_pixels_go(tmp_path):
    stack = _pixels()
    pixels = weakref.ref(stack.images)
    job = Job(stack, params=PARAMS, segmentation=Segmentation(threshold=100.0))
    job.outputs = Outputs(mesh=tmp_path / "x.stl")
    del stack
    run_job(job)
    assert job.stack.images.dtype == np.uint8  # the job now holds the 1-byte masks
    assert pixels() is None  # and nothing holds the float32 pixels


def test_a_failing_output_leaves_none_of_the_job_written(tmp_path, monkeypatch):
    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fracrecon.job, "write_volume", full_disk)
    out = Outputs(mesh=tmp_path / "x.stl", volume=tmp_path / "v.nii.gz")
    job = Job(_pixels(), params=PARAMS, segmentation=Segmentation(threshold=100.0), outputs=out)
    with pytest.raises(OSError, match="No space"):
        run_job(job)
    assert list(tmp_path.iterdir()) == []  # the mesh was written, then taken back


def test_smoothing_is_applied_and_reported(tmp_path):
    job = Job(_pixels(), params=PARAMS, segmentation=Segmentation(threshold=100.0), smooth=8)
    job.outputs = Outputs(mesh=tmp_path / "x.stl")
    smoothed = run_job(job)
    plain = run_job(Job(_pixels(), params=PARAMS, segmentation=Segmentation(threshold=100.0)))
    assert smoothed.record["smooth"] == 8 and plain.record["smooth"] == 0
    assert np.array_equal(smoothed.mesh.faces, plain.mesh.faces)  # same faces, moved vertices
    assert not np.allclose(smoothed.mesh.vertices, plain.mesh.vertices)
    assert smoothed.summary.volume == pytest.approx(plain.summary.volume, rel=0.05)
    assert smoothed.summary.area < plain.summary.area  # the staircase is shaved off
