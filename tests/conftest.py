"""Fixtures shared by the test files: the command line, CT slices, PNG slice pairs.

Every input is built in ``tmp_path`` (or in memory) by the test that needs it; nothing is
written into the working tree. The builders are factory fixtures (they return a function)
so that each test keeps the geometry and values it checks in its own file.
"""

from __future__ import annotations

import builtins
from collections.abc import Callable, Sequence
from pathlib import Path

import imageio.v3 as iio
import nibabel as nib
import numpy as np
import pydicom
import pytest
from click.testing import CliRunner, Result
from pydicom.data import get_testdata_file
from pydicom.uid import generate_uid

SAMPLE_SLICES = Path(__file__).resolve().parent.parent / "sample_slices"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ---- the command line -------------------------------------------------------------------


@pytest.fixture
def cli() -> Callable[..., Result]:
    """``cli(*args, debug=False)``: ``fracrecon ARGS`` run in this process by click's runner.

    The arguments are turned into strings (paths, numbers). ``debug=True`` puts
    ``--debug`` before them. An exception that escapes the command fails the test
    (``catch_exceptions=False``): the command must turn every failure into an exit code.
    The result has ``exit_code``, ``output`` (both streams), ``stdout`` and ``stderr``.
    """
    from fracrecon.cli import main  # here: a library test file does not need the CLI

    runner = CliRunner()

    def invoke(*args, debug: bool = False) -> Result:
        argv = (["--debug"] if debug else []) + [str(a) for a in args]
        return runner.invoke(main, argv, catch_exceptions=False)

    return invoke


# ---- DICOM: CT slices on pydicom's CT_small.dcm -------------------------------------------


def _ct_slice(
    stored: np.ndarray,
    *,
    series_uid: str,
    ipp: Sequence[float] = (0.0, 0.0, 0.0),
    iop: Sequence[float] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
    spacing: Sequence[float] = (1.0, 1.0),
    slope: float = 1.0,
    intercept: float = -1024.0,
    instance_number: int = 1,
    slice_location: float | None = None,
    sop_uid: str | None = None,
) -> pydicom.Dataset:
    """pydicom's CT_small.dcm holding ``stored`` at the given geometry.

    stored : (Rows, Columns) int16 or uint16 ndarray
        The stored values; HU = stored * slope + intercept. BitsAllocated, BitsStored,
        HighBit and PixelRepresentation follow the dtype (signed for int16).
    series_uid : str
        SeriesInstanceUID (a series is the slices that share it).
    ipp, iop, spacing
        ImagePositionPatient, ImageOrientationPatient (row cosine, column cosine) and
        PixelSpacing (row spacing, column spacing), in mm.
    instance_number : int
    slice_location : float, optional
        SliceLocation; by default the true one, IPP projected on the slice normal.
    sop_uid : str, optional
        SOPInstanceUID, also in the file meta; a fresh one by default.
    """
    stored = np.asarray(stored)
    if stored.ndim != 2 or stored.dtype not in (np.dtype(np.int16), np.dtype(np.uint16)):
        raise TypeError(
            f"stored values must be 2D int16 or uint16, got {stored.dtype} {stored.shape}"
        )
    ds = pydicom.dcmread(get_testdata_file("CT_small.dcm"))  # explicit VR little endian
    ds.Rows, ds.Columns = stored.shape
    ds.BitsAllocated, ds.BitsStored, ds.HighBit = 16, 16, 15
    ds.PixelRepresentation = 1 if stored.dtype == np.int16 else 0
    ds.PixelData = stored.astype(stored.dtype.newbyteorder("<")).tobytes()
    ds.RescaleSlope, ds.RescaleIntercept = slope, intercept
    ds.PixelSpacing = [float(v) for v in spacing]
    ds.ImageOrientationPatient = [float(v) for v in iop]
    ds.ImagePositionPatient = [float(v) for v in ipp]
    if slice_location is None:
        normal = np.cross(np.asarray(iop[:3], float), np.asarray(iop[3:], float))
        slice_location = float(np.dot(np.asarray(ipp, float), normal))
    ds.SliceLocation = float(slice_location)
    ds.InstanceNumber = int(instance_number)
    ds.SeriesInstanceUID = series_uid
    ds.SOPInstanceUID = sop_uid or generate_uid()
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
    return ds


def _ct_series(
    folder: Path,
    slices: Sequence[pydicom.Dataset],
    *,
    names: Sequence[str] | None = None,
    order: Sequence[int] | None = None,
) -> list[Path]:
    """Save the datasets ``slices`` (in slice order) as files in ``folder``.

    folder : Path
        Made when missing; files already there stay.
    names : sequence of str, optional
        The file name of each slice; ``s0.dcm``, ``s1.dcm``, ... by default.
    order : sequence of int, optional
        The slice indices in the order the files are written (a shuffled order checks
        that nothing depends on it); slice order by default.

    Returns the paths in slice order.
    """
    names = [f"s{k}.dcm" for k in range(len(slices))] if names is None else list(names)
    if len(names) != len(slices):
        raise ValueError(f"{len(slices)} slices but {len(names)} names")
    order = range(len(slices)) if order is None else order
    if sorted(order) != list(range(len(slices))):
        raise ValueError(f"order {list(order)} is not a permutation of the slices")
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / name for name in names]
    for k in order:
        slices[k].save_as(paths[k])
    return paths


@pytest.fixture(scope="session")
def ct_slice() -> Callable[..., pydicom.Dataset]:
    """``ct_slice(stored, *, series_uid, ipp, iop, spacing, slope, intercept,
    instance_number, slice_location, sop_uid)`` -> pydicom.Dataset: a CT slice built on
    pydicom's CT_small.dcm (see :func:`_ct_slice`)."""
    return _ct_slice


@pytest.fixture(scope="session")
def ct_series() -> Callable[..., list[Path]]:
    """``ct_series(folder, slices, *, names=None, order=None)`` -> paths in slice order:
    the datasets written as files of one folder (see :func:`_ct_series`)."""
    return _ct_series


# ---- PNG slice pairs ----------------------------------------------------------------------


@pytest.fixture(scope="session")
def sample_pair() -> Callable[[str], tuple[Path, Path]]:
    """``sample_pair(name)`` -> (bottom, top): a committed pair of sample_slices/, e.g.
    ``'cylinder'``, ``'oblique'``, ``'two_cylinders'`` (64x64 masks, 0 and 255)."""

    def pair(name: str) -> tuple[Path, Path]:
        bottom, top = SAMPLE_SLICES / f"{name}_bottom.png", SAMPLE_SLICES / f"{name}_top.png"
        for path in (bottom, top):
            if not path.is_file():
                raise FileNotFoundError(f"no sample slice {path}")
        return bottom, top

    return pair


def _disk(radius: float, n: int) -> np.ndarray:
    y, x = np.mgrid[:n, :n]
    inside = (y - n / 2 + 0.5) ** 2 + (x - n / 2 + 0.5) ** 2 < radius**2
    return np.where(inside, 255, 0).astype(np.uint8)


#: radii of :func:`disk_masks`' slices: six concentric disks, one tube of five gaps
DISK_RADII = (8, 12, 16, 12, 8, 10)


def _disk_masks(radii=DISK_RADII, shape: int = 48) -> np.ndarray:
    y, x = np.mgrid[:shape, :shape]
    c = shape // 2
    return np.stack([((y - c) ** 2 + (x - c) ** 2 < r**2) for r in radii]).astype(np.uint8)


@pytest.fixture(scope="session")
def disk_masks() -> Callable[..., np.ndarray]:
    """``(radii=DISK_RADII, shape=48) -> (Z, shape, shape)`` uint8 masks of centred disks."""
    return _disk_masks


@pytest.fixture(scope="session")
def disk_pngs() -> Callable[..., list[Path]]:
    """``(folder, radii=DISK_RADII, shape=48) -> paths``: the :func:`disk_masks` slices as
    0/255 PNGs m0.png, m1.png..."""

    def write(folder: Path, radii=DISK_RADII, shape: int = 48) -> list[Path]:
        paths = []
        for k, mask in enumerate(_disk_masks(radii, shape)):
            paths.append(folder / f"m{k}.png")
            iio.imwrite(paths[-1], mask * np.uint8(255))
        return paths

    return write


@pytest.fixture
def png_pair(tmp_path) -> tuple[Path, Path]:
    """Two small valid PNG slices, ``tmp_path/a.png`` and ``b.png``: 24x24 uint8, centred
    disks of radius 6 and 8 pixels (255 in 0)."""
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    iio.imwrite(a, _disk(6, 24))
    iio.imwrite(b, _disk(8, 24))
    return a, b


# ---- NIfTI masks --------------------------------------------------------------------------


@pytest.fixture(scope="session")
def disc_nifti() -> Callable[[Path, float], Path]:
    """``disc_nifti(path, radius)`` -> path: a tiny NIfTI mask, three 32x32 slices (uint8)
    of a centred disc of ``radius`` pixels, 1 x 1 x 3 mm voxels."""

    def write(path: Path, radius: float) -> Path:
        yy, xx = np.mgrid[:32, :32]
        disc = ((yy - 15.5) ** 2 + (xx - 15.5) ** 2 <= radius**2).astype(np.uint8)
        data = np.stack([disc, disc, disc], axis=-1)
        nib.save(nib.Nifti1Image(data, np.diag([1.0, 1.0, 3.0, 1.0])), path)
        return path

    return write


# ---- pictures -----------------------------------------------------------------------------


@pytest.fixture(scope="session")
def png_rgb() -> Callable[[Path], np.ndarray]:
    """``png_rgb(path)`` -> (H, W, 3) uint8: a written picture, checked to be a PNG file."""
    pil = pytest.importorskip("PIL.Image")

    def read(path: Path) -> np.ndarray:
        assert Path(path).read_bytes()[:8] == PNG_MAGIC, f"{path} is not a PNG file"
        with pil.open(path) as im:
            return np.asarray(im.convert("RGB"))

    return read


@pytest.fixture(scope="session")
def contour_pixels() -> Callable[[np.ndarray], int]:
    """``contour_pixels(rgb)``: how many pixels are within a small distance of the colour
    :mod:`fracrecon.preview` draws slice contours in."""
    from fracrecon.preview import CONTOUR_COLOR

    target = np.asarray(CONTOUR_COLOR) * 255

    def count(rgb: np.ndarray) -> int:
        return int((np.abs(rgb.astype(float) - target).max(axis=-1) < 40).sum())

    return count


@pytest.fixture
def no_matplotlib(monkeypatch) -> None:
    """Make ``import matplotlib`` (and mpl_toolkits) fail, as on a machine without it."""
    real_import = builtins.__import__

    def refuse(name, *args, **kwargs):
        if name.split(".")[0] in ("matplotlib", "mpl_toolkits"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", refuse)


# ---- meshes ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sphere():
    """An icosphere of radius 10 (1280 faces), the reference mesh of the mesh-file tests."""
    import trimesh

    return trimesh.creation.icosphere(subdivisions=3, radius=10.0)


@pytest.fixture
def ref(tmp_path, sphere) -> Path:
    """``sphere`` written as ``ref.stl`` in the test's folder."""
    path = tmp_path / "ref.stl"
    sphere.export(path)
    return path
