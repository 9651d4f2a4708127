"""The sample meshes are the meshes of before: byte for byte where the arithmetic is the same.

tests/data/sample_meshes.json holds the SHA-256 of five meshes that ``fracrecon run``
wrote from the bundled sample pairs at commit b30b8fd, before the job module (one per
mesh format, the default solve, s = 1, a baseline, the signed-distance start in float32
on two workers). Here the same jobs go through :func:`fracrecon.job.run_job` and the
files must hash the same.

Bytes can only match where numpy and scipy compute the same floats (their builds pick
SIMD kernels by CPU). The file also holds the hash of a probe, four tiny gap solves;
where the probe differs, the platform's arithmetic differs, and the meshes are checked
by their vertex and face counts and volume instead (1e-6 relative).

The files declare their world frame now (``SPACE=LPS``, issue 14), which the meshes of
before did not: the declaration is taken out before hashing (:func:`_undeclared`), and
plain images keep their pixel coordinates in either frame, so the rest is unchanged.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fracrecon.io import read_stack
from fracrecon.job import Job, Outputs, run_job
from fracrecon.segment import Segmentation
from fracrecon.solver import SolverParameters, solve_gap

ROOT = Path(__file__).resolve().parent.parent
RECORD = json.loads((ROOT / "tests" / "data" / "sample_meshes.json").read_text())


def _probe() -> str:
    """SHA-256 of four small gap solves: both starts, both float types."""
    y, x = np.mgrid[:24, :24]
    bottom = np.where((y - 11.5) ** 2 + (x - 10.5) ** 2 < 36, 1.0, -1.0)
    top = np.where((y - 12.5) ** 2 + (x - 13.5) ** 2 < 49, 1.0, -1.0)
    parts = []
    for init in ("linear", "sdf"):
        for dtype in ("float64", "float32"):
            params = SolverParameters(nh=4, max_iter=30, init=init, dtype=dtype)
            parts.append(solve_gap(bottom, top, params).phase.tobytes())
    return hashlib.sha256(b"".join(parts)).hexdigest()


SAME_ARITHMETIC = _probe() == RECORD["probe"]


def _undeclared(data: bytes, suffix: str) -> bytes:
    """The bytes of a mesh file as written before it declared its frame."""
    if suffix == ".stl":
        assert data[:10] == b"SPACE=LPS "
        return bytes(80) + data[80:]
    line = b"# SPACE=LPS\n" if suffix == ".obj" else b"comment SPACE=LPS\n"
    assert data.count(line) == 1
    return data.replace(line, b"", 1)


@pytest.mark.parametrize("name", sorted(RECORD["meshes"]))
def test_sample_mesh_is_the_mesh_of_before(tmp_path, name):
    case = RECORD["meshes"][name]
    options = dict(case["options"])
    jobs = options.pop("jobs", 1)
    method = options.pop("method", "fch")
    pair = [ROOT / "sample_slices" / f"{case['pair']}_{end}.png" for end in ("bottom", "top")]
    params = SolverParameters(**options)
    stack = read_stack(pair, default_slice_spacing=float(params.nh))  # as `fracrecon run`
    path = tmp_path / name
    job = Job(stack, params=params, segmentation=Segmentation(), method=method)
    job.outputs = Outputs(mesh=path)
    run_job(job, jobs=jobs)
    if SAME_ARITHMETIC:
        data = _undeclared(path.read_bytes(), path.suffix)
        assert hashlib.sha256(data).hexdigest() == case["sha256"]
    else:  # another CPU or library build: the same mesh up to rounding
        mesh = trimesh.load(path, force="mesh")
        assert (len(mesh.vertices), len(mesh.faces)) == (case["vertices"], case["faces"])
        assert mesh.volume == pytest.approx(case["volume"], rel=1e-6)


def test_the_probe_is_deterministic():
    assert _probe() == _probe()
