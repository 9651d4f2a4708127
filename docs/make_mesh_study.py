"""The mesh-as-read study of issue 21: small bodies, exact zeros, and ``--min-volume``.

Run from the repository root::

    python docs/make_mesh_study.py            # writes docs/mesh-study.md
    python docs/make_mesh_study.py --quick    # the islands case only, printed

Every case is a code-made input with the small bodies real segmentations have, run
through ``fracrecon run`` with the defaults, and its mesh file read back with
``trimesh.load`` (vertices merged by position, as every STL reader does). Each is run

- as the command ran before issue 21 (``before``): the smoothing without the body guard
  (``BODY_VOLUME_TOLERANCE`` infinite), marching cubes without the level clearance
  (``LEVEL_CLEARANCE`` 0), the mesh written without :func:`fracrecon.mesh.settle_mesh`;
- as it runs now (``now``).

The ``--min-volume`` table runs each case at several minimum volumes and scores the mesh
against the case's true inside (Dice of the mesh's voxelized inside against the truth on
the same voxels), so the default is chosen by what dropping bodies costs or gains.

Cases:

- ``islands``: a 1 mm NIfTI label map, an ellipsoid with a 27-voxel cavity and six
  islands of 1-4 voxels (the issue's own fixture).
- ``ct head``: a CT-like DICOM series (0.5 mm pixels, 2.5 mm slices, noise 20 HU),
  a head of soft tissue with air cells of 1-3 voxels inside the bone, thresholded at
  -500 HU (the air cells are cavities of the mesh).
- ``lung``: a Slicer-style lung label map (0.8 mm pixels, 2.5 mm slices): a lung with
  vessels cut out as thin tubes and small holes, and specks outside it, as a thresholded
  and painted segmentation has them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import fracrecon.job  # noqa: E402
import fracrecon.mesh  # noqa: E402
from fracrecon.cli import main  # noqa: E402

RNG = np.random.default_rng(21)


def _islands():
    n = 48
    x, y, z = np.mgrid[:n, :n, :n]
    vol = ((x - 24) / 14.0) ** 2 + ((y - 24) / 10.0) ** 2 + ((z - 24) / 12.0) ** 2 <= 1
    vol = vol.astype(np.uint8)
    vol[22:25, 22:25, 22:25] = 0
    islands = [
        (3, 3, 3, 1),
        (6, 40, 5, 2),
        (40, 6, 8, 3),
        (40, 40, 40, 4),
        (5, 5, 40, 2),
        (42, 10, 30, 1),
    ]
    for a, b, c, k in islands:
        for p in [(a, b, c), (a, b, c + 1), (a, b + 1, c), (a + 1, b, c)][:k]:
            vol[p] = 1
    return vol, (1.0, 1.0, 1.0)


def _ct_head():
    shape = (96, 96, 16)  # x, y, slices
    x, y, z = np.mgrid[: shape[0], : shape[1], : shape[2]]
    spacing = (0.5, 0.5, 2.5)
    r = np.sqrt(
        ((x - 48) * 0.5 / 20) ** 2 + ((y - 48) * 0.5 / 17) ** 2 + ((z - 7.5) * 2.5 / 18) ** 2
    )
    inside = r <= 1
    hu = np.where(inside, 40.0, -1000.0)
    bone = inside & (r > 0.88)
    hu[bone] = 700.0
    cells = np.argwhere(bone & (RNG.random(shape) < 0.01))
    for c in cells:  # air cells of 1-3 voxels in the bone
        size = RNG.integers(1, 4)
        hu[c[0] : c[0] + size, c[1] : c[1] + 1, c[2]] = -1000.0
    hu += RNG.normal(0, 20, shape)
    return hu, spacing, inside  # truth: the head without its air cells is not known


def _lung():
    shape = (80, 64, 24)
    spacing = (0.8, 0.8, 2.5)
    x, y, z = np.mgrid[: shape[0], : shape[1], : shape[2]]
    lung = ((x - 40) / 30.0) ** 2 + ((y - 32) / 24.0) ** 2 + ((z - 11.5) / 10.0) ** 2 <= 1
    vol = lung.copy()
    for _ in range(12):  # vessels: thin tubes cut out
        p = np.array([RNG.uniform(20, 60), RNG.uniform(15, 50)])
        d = RNG.normal(size=2)
        d /= np.linalg.norm(d)
        t = (x - p[0]) * d[1] - (y - p[1]) * d[0]
        vol &= ~((np.abs(t) < RNG.uniform(0.6, 1.2)) & (RNG.random() < 0.9))
    holes = np.argwhere(lung & (RNG.random(shape) < 0.002))
    for h in holes:
        vol[tuple(h)] = False  # one-voxel holes: small cavities
    specks = np.argwhere(~lung & (RNG.random(shape) < 0.0008))
    for s in specks:
        vol[tuple(s)] = True  # painted specks outside
    return vol.astype(np.uint8), spacing


def _nifti(path: Path, vol: np.ndarray, spacing) -> Path:
    import nibabel as nib

    img = nib.Nifti1Image(vol, np.diag([*spacing, 1.0]))
    img.header.set_intent("label")
    nib.save(img, path)
    return path


def _dicom_series(folder: Path, hu: np.ndarray, spacing) -> Path:
    import pydicom
    from pydicom.data import get_testdata_file
    from pydicom.uid import generate_uid

    folder.mkdir(parents=True, exist_ok=True)
    uid = generate_uid()
    for k in range(hu.shape[2]):
        ds = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
        stored = np.round(hu[:, :, k].T + 1024).astype(np.int16)
        ds.Rows, ds.Columns = stored.shape
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
        ds.PixelData = stored.tobytes()
        ds.RescaleSlope, ds.RescaleIntercept = 1.0, -1024.0
        ds.PixelSpacing = [spacing[1], spacing[0]]
        ds.ImageOrientationPatient = [1.0, 0, 0, 0, 1.0, 0]
        ds.ImagePositionPatient = [0.0, 0.0, k * spacing[2]]
        ds.SliceLocation = k * spacing[2]
        ds.InstanceNumber = k + 1
        ds.SeriesInstanceUID = uid
        ds.SOPInstanceUID = generate_uid()
        ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        ds.save_as(folder / f"s{(k * 7) % hu.shape[2]:03d}.dcm")  # names out of order
    return folder


@contextlib.contextmanager
def _as_before():
    """The meshing of before issue 21: no body guard, no level clearance, no settling."""
    saved = (
        fracrecon.mesh.BODY_VOLUME_TOLERANCE,
        fracrecon.mesh.LEVEL_CLEARANCE,
        fracrecon.job.settle_mesh,
    )
    fracrecon.mesh.BODY_VOLUME_TOLERANCE = math.inf
    fracrecon.mesh.LEVEL_CLEARANCE = 0.0
    fracrecon.job.settle_mesh = lambda mesh, **kwargs: mesh
    try:
        yield
    finally:
        (
            fracrecon.mesh.BODY_VOLUME_TOLERANCE,
            fracrecon.mesh.LEVEL_CLEARANCE,
            fracrecon.job.settle_mesh,
        ) = saved


def _run(args: list, work: Path) -> dict:
    report = work / "report.json"
    code = main(
        ["run", *map(str, args), "--json", str(report), "--force", "--jobs", "1", "-q"],
        standalone_mode=False,
    )
    if code not in (0, None):
        raise SystemExit(f"fracrecon run {args} exited {code}")
    return json.loads(report.read_text())["results"][0]


def _as_read(path: Path) -> dict:
    import trimesh

    mesh = trimesh.load(str(path), force="mesh")
    uses = np.unique(mesh.edges_sorted, axis=0, return_counts=True)[1]
    volumes = [abs(b.volume) for b in mesh.split(only_watertight=False)]
    return {
        "watertight": bool(mesh.is_watertight),
        "zero_area": int(np.count_nonzero(mesh.area_faces <= 1e-12)),
        "non_manifold": int(np.count_nonzero(uses > 2)),
        "open_edges": int(np.count_nonzero(uses == 1)),
        "bodies": int(mesh.body_count),
        "smallest": float(min(volumes)),
    }


def _mesh_dice(path: Path, truth: Path) -> float:
    """Dice of the mesh against the true label map, as ``fracrecon compare`` gives it."""
    import io
    from contextlib import redirect_stdout

    buffer = io.StringIO()
    with redirect_stdout(buffer):
        main(["compare", str(path), str(truth), "--json", "-"], standalone_mode=False)
    return float(json.loads(buffer.getvalue())["dice"])


def _cases(work: Path, quick: bool):
    vol, spacing = _islands()
    path = _nifti(work / "islands.nii.gz", vol, spacing)
    yield "islands", [path, "--label", 1], path, spacing
    if quick:
        return
    hu, spacing, _ = _ct_head()
    folder = _dicom_series(work / "head", hu, spacing)
    yield "ct head", [folder, "--threshold", -500], None, spacing
    vol, spacing = _lung()
    path = _nifti(work / "lung.nii.gz", vol, spacing)
    yield "lung", [path, "--label", 1], path, spacing


def main_study(quick: bool) -> str:
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rows, drops = [], []
        for name, args, truth, spacing in _cases(work, quick):
            for when in ("before", "now"):
                out = work / f"{name.replace(' ', '_')}_{when}.stl"
                with _as_before() if when == "before" else contextlib.nullcontext():
                    result = _run([*args, "-o", out], work)
                read = _as_read(out)
                rows.append((name, when, result["mesh"], read))
            voxel = float(np.prod(spacing))
            for factor in (0, 0.5, 1, 4):
                out = work / f"{name.replace(' ', '_')}_min.stl"
                result = _run([*args, "-o", out, "--min-volume", factor * voxel], work)
                m = result["mesh"]
                score = _mesh_dice(out, truth) if truth is not None else None
                drops.append((name, factor, voxel, m, score))
    lines += [
        "# Meshes as a reader sees them: small bodies, exact zeros, `--min-volume`",
        "",
        "Generated by `python docs/make_mesh_study.py` "
        f"(Python {platform.python_version()}, numpy {np.__version__}). "
        "Every mesh file is read back with `trimesh.load`, which merges vertices by "
        "position as VTK, numpy-stl and 3D Slicer do; `before` is the meshing before "
        "issue 21 (no body guard in the smoothing, no level clearance in marching "
        "cubes, the mesh written without settling), `now` the defaults. The cases are "
        "described in the script's docstring.",
        "",
        "## What a reader sees",
        "",
        "| case | meshing | run said | as read: watertight | zero-area faces | "
        "edges of > 2 faces | open edges | bodies | smallest body mm³ |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, when, said, read in rows:
        lines.append(
            f"| {name} | {when} | {'watertight' if said['watertight'] else 'NOT watertight'}"
            f" | {'yes' if read['watertight'] else '**no**'} | {read['zero_area']} | "
            f"{read['non_manifold']} | {read['open_edges']} | {read['bodies']} | "
            f"{read['smallest']:.3g} |"
        )
    lines += [
        "",
        "## `--min-volume`",
        "",
        "Each case at minimum volumes of 0, half, one and four of its voxels. Dice is the "
        "mesh's inside against the true label map on its voxels (the CT case has no label "
        "truth).",
        "",
        "| case | min volume (voxels) | mm³ | bodies kept | left out | volume left out mm³ "
        "| share of the volume | Dice vs truth |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, factor, voxel, m, score in drops:
        share = m["dropped_volume"] / (m["volume"] + m["dropped_volume"])
        lines.append(
            f"| {name} | {factor:g} | {factor * voxel:.3g} | {m['bodies']} | "
            f"{m['dropped_bodies']} | {m['dropped_volume']:.3g} | {100 * share:.2f}% | "
            f"{'—' if score is None else f'{score:.4f}'} |"
        )
    return "\n".join(lines) + "\n"


def cli() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    text = main_study(args.quick)
    if args.quick:
        print(text)
    else:
        (ROOT / "docs" / "mesh-study.md").write_text(text)
        print("wrote docs/mesh-study.md")


if __name__ == "__main__":
    cli()
