"""Write the synthetic example inputs of docs/usage.md: a CT series and a NIfTI label map.

Run from the repository root::

    python docs/make_example_data.py ct ct_series/         # 16 DICOM CT slices
    python docs/make_example_data.py labels organs.nii.gz  # a label map with labels 1 and 2

Nothing here is patient data. The CT series is made from pydicom's ``CT_small.dcm``
test file used as a template (its headers, new pixels and geometry): 16 axial slices of
128x128 pixels, 0.8 mm pixels, 4 mm apart, in Hounsfield units after the modality LUT
(air -1000, soft tissue 40, bone 700, a little noise), holding a bent bone with a knob
at its upper end. The files are written in shuffled order under meaningless names, as
a scanner export may be: fracrecon orders them by ImagePositionPatient. The label map
is 96x96x12 voxels of 1 x 1 x 4 mm with a tilted ellipsoid (label 1) and a bent
blunt capsule (label 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import nibabel as nib
import numpy as np
import pydicom
from pydicom.data import get_testdata_file
from pydicom.uid import generate_uid


def bone_hu(x: np.ndarray, y: np.ndarray, z: float) -> np.ndarray:
    """HU of one axial slice at height ``z`` mm (0 at the bottom slice), grid in mm."""
    body = (x / 44.0) ** 2 + (y / 36.0) ** 2 < 1.0
    centre = 9.0 * np.sin(z / 24.0)  # the shaft bends towards +x as it rises
    radius = 7.0 + 7.0 * np.exp(-(((z - 58.0) / 8.0) ** 2))  # a knob near the top
    bone = (x - centre) ** 2 + (y + 4.0) ** 2 < radius**2
    return np.where(bone, 700.0, np.where(body, 40.0, -1000.0))


def write_ct_series(folder: Path, *, slices: int = 16, size: int = 128) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    template = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
    pixel, gap = 0.8, 4.0
    origin = np.array([-(size / 2) * pixel, -(size / 2) * pixel, -120.0])
    x = origin[0] + pixel * np.arange(size)[None, :]
    y = origin[1] + pixel * np.arange(size)[:, None]
    rng = np.random.default_rng(6)
    series_uid, study_uid = generate_uid(), generate_uid()
    for file_no, k in enumerate(rng.permutation(slices)):
        hu = bone_hu(x, y, k * gap) + rng.normal(0.0, 15.0, (size, size))
        raw = np.clip(np.round(hu + 1024.0), 0, 4095).astype(np.uint16)
        ds = template.copy()
        ds.Rows, ds.Columns = raw.shape
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.PixelData = raw.tobytes()
        ds.RescaleSlope, ds.RescaleIntercept = 1.0, -1024.0
        ds.PixelSpacing = [pixel, pixel]
        ds.SliceThickness = gap
        ds.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        position = origin + [0.0, 0.0, k * gap]
        ds.ImagePositionPatient = position.tolist()
        ds.SliceLocation = float(position[2])
        ds.InstanceNumber = int(k + 1)
        ds.SeriesInstanceUID, ds.StudyInstanceUID = series_uid, study_uid
        ds.SOPInstanceUID = generate_uid()
        ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        ds.SeriesDescription = "fracrecon synthetic bone"
        ds.save_as(folder / f"IM{file_no:04d}")
    print(f"wrote {slices} CT slices to {folder}/")


def write_label_map(path: Path) -> None:
    shape, voxel = (96, 96, 12), (1.0, 1.0, 4.0)
    i, j, k = np.indices(shape, dtype=float)
    x, y, z = i * voxel[0], j * voxel[1], k * voxel[2]
    labels = np.zeros(shape, np.uint8)
    # label 1: an ellipsoid tilted by 30 degrees in the x-z plane
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    u, w = (x - 34) * c + (z - 22) * s, -(x - 34) * s + (z - 22) * c
    labels[(u / 24) ** 2 + ((y - 40) / 18) ** 2 + (w / 14) ** 2 < 1] = 1
    # label 2: a blunt capsule whose axis bends in y as it rises
    axis_y = 62 + 10 * np.sin(z / 14.0)
    labels[((x - 68) / 9) ** 2 + ((y - axis_y) / 7) ** 2 < 1 - ((z - 22) / 21) ** 8] = 2
    affine = np.diag([*voxel, 1.0])
    affine[:3, 3] = (-48.0, -48.0, 10.0)
    nib.save(nib.Nifti1Image(labels, affine), path)
    counts = {int(v): int((labels == v).sum()) for v in (1, 2)}
    print(f"wrote {path}: {shape} voxels of {voxel} mm, label voxels {counts}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("ct", help="a DICOM CT series").add_argument("folder", type=Path)
    sub.add_parser("labels", help="a NIfTI label map").add_argument("path", type=Path)
    args = parser.parse_args()
    if args.what == "ct":
        write_ct_series(args.folder)
    else:
        write_label_map(args.path)


if __name__ == "__main__":
    main()
