"""DICOM series reading, checked against the geometry written into the headers."""

from __future__ import annotations

import logging

import numpy as np
import pydicom
import pytest
from pydicom.data import get_testdata_file
from pydicom.uid import generate_uid

from fracrecon.errors import InputError
from fracrecon.io import read_series, read_stack

ANGLE = np.deg2rad(30.0)
ROW_COSINE = np.array([1.0, 0.0, 0.0])  # +column direction
COL_COSINE = np.array([0.0, np.cos(ANGLE), np.sin(ANGLE)])  # +row direction
NORMAL = np.cross(ROW_COSINE, COL_COSINE)
PIXEL_SPACING = (0.7, 0.5)  # (row spacing dy, column spacing dx)
ROWS, COLUMNS = 12, 16
SLOPE, INTERCEPT = 2.0, -1024.0
CORNER = np.array([-100.0, -50.0, 30.0])  # IPP of the lowest slice
GAP = 2.5


@pytest.fixture(scope="session")
def make_slice(ct_slice):
    """``make_slice(k, series_uid, stored=None)`` -> (dataset, stored values, IPP): slice k
    of an oblique series, random stored values unless given."""

    def make(k: int, series_uid: str, stored: np.ndarray | None = None):
        if stored is None:
            rng = np.random.default_rng(k)
            stored = rng.integers(0, 2000, size=(ROWS, COLUMNS), dtype=np.int16)
        ipp = CORNER + k * GAP * NORMAL
        ds = ct_slice(
            stored,
            series_uid=series_uid,
            ipp=ipp,
            iop=[*ROW_COSINE, *COL_COSINE],
            spacing=PIXEL_SPACING,
            slope=SLOPE,
            intercept=INTERCEPT,
            slice_location=-10.0 * k,  # misleading: the reverse of the true order
            instance_number=(3 * k + 2) % 7,  # misleading as well
        )
        return ds, stored, ipp

    return make


@pytest.fixture(scope="session")
def write_series(make_slice, ct_series):
    """``write_series(folder, n=6, *, names=None, series_uid=None)``: n slices under
    shuffled names; returns {name: (stored values, IPP)} in true order."""

    def write(folder, n=6, *, names=None, series_uid=None):
        series_uid = series_uid or generate_uid()
        names = names or ["b07.dcm", "a01.dcm", "IM0004", "z99.dcm", "c03.dicom", "m12.dcm"][:n]
        built = [make_slice(k, series_uid) for k in range(len(names))]
        ct_series(folder, [ds for ds, _, _ in built], names=names)
        return {name: (raw, ipp) for name, (_, raw, ipp) in zip(names, built, strict=True)}

    return write


@pytest.fixture
def series(tmp_path, write_series):
    folder = tmp_path / "series"
    truth = write_series(folder)
    (folder / "README.txt").write_text("exported by a scanner\n")
    (folder / ".hidden").write_bytes(b"\0" * 200)
    return folder, truth


def check_against_truth(stack, truth):
    names = list(truth)  # written in the true order of positions
    assert stack.sources == tuple(names)
    assert stack.frame == "LPS"
    assert stack.images.dtype == np.float32
    assert stack.spacing == PIXEL_SPACING
    np.testing.assert_allclose(stack.axes, np.column_stack([ROW_COSINE, COL_COSINE, NORMAL]))
    ipps = np.array([truth[n][1] for n in names])
    np.testing.assert_allclose(stack.positions, ipps @ NORMAL, atol=1e-9)
    np.testing.assert_allclose(np.diff(stack.positions), GAP, atol=1e-9)
    dy, dx = PIXEL_SPACING
    for k, name in enumerate(names):
        raw, ipp = truth[name]
        np.testing.assert_array_equal(stack.images[k], raw * SLOPE + INTERCEPT)
        # pixel (row 0, column 0) is IPP; DICOM: IPP + r dx column + c dy row
        for x, y in [(0, 0), (COLUMNS - 1, 0), (0, ROWS - 1), (5, 7)]:
            expected = ipp + ROW_COSINE * dx * x + COL_COSINE * dy * y
            got = stack.to_world(np.array([[x, y, stack.positions[k]]]))[0]
            np.testing.assert_allclose(got, expected, atol=1e-6)


def test_folder_series_ordered_by_position(series, caplog):
    folder, truth = series
    with caplog.at_level(logging.INFO, logger="fracrecon.io.dicom"):
        stack = read_series(folder)
    check_against_truth(stack, truth)
    assert "README.txt" in caplog.text
    assert ".hidden" in caplog.text


def test_file_list_ordered_by_position_not_by_argument_order(series):
    folder, truth = series
    paths = [folder / n for n in reversed(sorted(truth))]
    check_against_truth(read_series(paths), truth)
    check_against_truth(read_stack(paths), truth)


def test_read_stack_folder(series):
    folder, truth = series
    check_against_truth(read_stack([folder]), truth)


def test_dicom_detected_by_magic_with_unknown_suffix(write_series, tmp_path):
    truth = write_series(tmp_path / "s", n=3, names=["one.IMA", "two.IMA", "three.IMA"])
    stack = read_stack([tmp_path / "s" / n for n in truth])
    assert stack.sources == tuple(truth)


def test_spacing_override(series, caplog):
    folder, truth = series
    with caplog.at_level(logging.WARNING):
        stack = read_stack([folder], spacing=(0.3, 0.4, 1.5))
    assert "overrides" in caplog.text
    assert stack.spacing == (0.4, 0.3)
    np.testing.assert_allclose(stack.positions, np.arange(6) * 1.5)
    first_ipp = truth[list(truth)[0]][1]
    np.testing.assert_allclose(stack.to_world(np.zeros((1, 3)))[0], first_ipp, atol=1e-9)


def test_uneven_spacing_is_allowed_with_warning(make_slice, tmp_path, caplog):
    folder = tmp_path / "uneven"
    folder.mkdir()
    uid = generate_uid()
    for k, step in enumerate([0.0, 1.0, 2.0, 5.0]):
        ds, _, _ = make_slice(k, uid)
        ds.ImagePositionPatient = [float(v) for v in CORNER + step * NORMAL]
        ds.save_as(folder / f"s{k}.dcm")
    with caplog.at_level(logging.WARNING):
        stack = read_series(folder)
    np.testing.assert_allclose(np.diff(stack.positions), [1.0, 1.0, 3.0], atol=1e-9)
    assert "uneven" in caplog.text and "s2.dcm" in caplog.text and "s3.dcm" in caplog.text


def test_slice_location_fallback(make_slice, tmp_path, caplog):
    folder = tmp_path / "noipp"
    folder.mkdir()
    uid = generate_uid()
    for k, location in enumerate([4.0, -2.0, 1.0]):
        ds, _, _ = make_slice(k, uid)
        del ds.ImagePositionPatient
        del ds.ImageOrientationPatient
        ds.SliceLocation = location
        ds.save_as(folder / f"s{k}.dcm")
    with caplog.at_level(logging.WARNING):
        stack = read_series(folder)
    assert stack.sources == ("s1.dcm", "s2.dcm", "s0.dcm")
    np.testing.assert_allclose(stack.positions, [-2.0, 1.0, 4.0])
    assert "SliceLocation" in caplog.text


def test_duplicate_position(write_series, tmp_path):
    folder = tmp_path / "dup"
    write_series(folder, n=3, names=["a.dcm", "b.dcm", "c.dcm"])
    ds = pydicom.dcmread(folder / "a.dcm")
    ds.SOPInstanceUID = generate_uid()
    ds.save_as(folder / "a_copy.dcm")
    with pytest.raises(InputError, match="same position") as info:
        read_series(folder)
    assert "'a.dcm'" in str(info.value) and "'a_copy.dcm'" in str(info.value)


def test_mixed_series(write_series, tmp_path):
    folder = tmp_path / "mixed"
    write_series(folder, n=3, names=["a.dcm", "b.dcm", "c.dcm"], series_uid="1.2.3.4")
    ds = pydicom.dcmread(folder / "c.dcm")
    ds.SeriesInstanceUID = "1.2.3.5"
    ds.save_as(folder / "c.dcm")
    with pytest.raises(InputError, match="SeriesInstanceUID") as info:
        read_series(folder)
    message = str(info.value)
    assert "1.2.3.4" in message and "1.2.3.5" in message and "'c.dcm'" in message


@pytest.mark.parametrize(
    ("keyword", "value", "shown"),
    [
        ("ImageOrientationPatient", [0.0, 1.0, 0.0, 1.0, 0.0, 0.0], "ImageOrientationPatient"),
        ("PixelSpacing", [0.9, 0.9], "0.9"),
    ],
)
def test_differing_geometry(write_series, tmp_path, keyword, value, shown):
    folder = tmp_path / "geom"
    write_series(folder, n=3, names=["a.dcm", "b.dcm", "c.dcm"])
    ds = pydicom.dcmread(folder / "b.dcm")
    setattr(ds, keyword, value)
    ds.save_as(folder / "b.dcm")
    with pytest.raises(InputError, match=keyword) as info:
        read_series(folder)
    assert shown in str(info.value) and "'b.dcm'" in str(info.value)


def test_differing_size(write_series, tmp_path):
    folder = tmp_path / "size"
    write_series(folder, n=2, names=["a.dcm", "b.dcm"])
    ds = pydicom.dcmread(folder / "b.dcm")
    ds.Rows, ds.Columns = 8, 8
    ds.PixelData = np.zeros((8, 8), np.int16).tobytes()
    ds.save_as(folder / "b.dcm")
    with pytest.raises(InputError, match=r"Rows x Columns.*\(12, 16\) vs \(8, 8\)"):
        read_series(folder)


def test_multiframe_rejected(write_series, tmp_path):
    folder = tmp_path / "mf"
    write_series(folder, n=2, names=["a.dcm", "b.dcm"])
    ds = pydicom.dcmread(folder / "b.dcm")
    ds.NumberOfFrames = 2
    ds.PixelData = np.zeros((2, ROWS, COLUMNS), np.int16).tobytes()
    ds.save_as(folder / "b.dcm")
    with pytest.raises(InputError, match="single-frame"):
        read_series(folder)


@pytest.mark.parametrize("content", [None, "notes"])
def test_folder_without_slices(tmp_path, content):
    folder = tmp_path / "empty"
    folder.mkdir()
    if content:
        (folder / "README.txt").write_text(content)
        ds = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
        del ds.PixelData  # a DICOM file without pixels, like a DICOMDIR
        ds.save_as(folder / "DICOMDIR")
    with pytest.raises(InputError, match="holds no readable DICOM slice") as info:
        read_stack([folder])
    assert str(folder) in str(info.value)


def test_explicit_non_dicom_file(tmp_path):
    path = tmp_path / "notes.dcm"
    path.write_text("not a dicom file at all")
    with pytest.raises(InputError, match="notes.dcm"):
        read_stack([path])


@pytest.mark.parametrize("name", ["CT_small.dcm", "MR_small.dcm"])
def test_pydicom_test_files(name):
    path = get_testdata_file(name)
    ds = pydicom.dcmread(path)
    stack = read_stack([path])
    assert stack.shape == (1, ds.Rows, ds.Columns)
    slope = float(ds.get("RescaleSlope", 1.0))
    intercept = float(ds.get("RescaleIntercept", 0.0))
    np.testing.assert_array_equal(stack.images[0], ds.pixel_array * slope + intercept)
    ipp = np.array([float(v) for v in ds.ImagePositionPatient])
    world = stack.to_world(np.array([[0.0, 0.0, stack.positions[0]]]))[0]
    np.testing.assert_allclose(world, ipp, atol=1e-6)
    assert stack.spacing == tuple(float(v) for v in ds.PixelSpacing)


def test_ct_small_in_hounsfield_units():
    stack = read_series(get_testdata_file("CT_small.dcm"))
    raw = pydicom.dcmread(get_testdata_file("CT_small.dcm")).pixel_array
    assert stack.images[0, 0, 0] == raw[0, 0] - 1024.0  # slope 1, intercept -1024


def _read_peak(folder):
    import tracemalloc

    tracemalloc.start()
    try:
        stack = read_series(folder)
        return stack, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_series_is_read_one_file_at_a_time_into_a_float32_stack(make_slice, tmp_path):
    # Two 24-file series that differ only in image size: the peak grows by the float32
    # stack and a few slices in flight, about 4 bytes a pixel. Decoding every file first
    # and stacking float64 copies (the old way) cost about 20 bytes a pixel.
    peaks, pixels = [], []
    uid = generate_uid()
    for size in (64, 192):
        folder = tmp_path / f"s{size}"
        folder.mkdir()
        for k in range(24):
            ds, _, _ = make_slice(k, uid, np.full((size, size), k, dtype=np.int16))
            ds.save_as(folder / f"s{k:02d}.dcm")
        stack, peak = _read_peak(folder)
        assert stack.images.dtype == np.float32 and stack.images.shape == (24, size, size)
        # exact HU (raw k * slope + intercept), in position order
        np.testing.assert_array_equal(stack.images[:, -1, -1], np.arange(24) * SLOPE + INTERCEPT)
        peaks.append(peak)
        pixels.append(24 * size * size)
    per_pixel = (peaks[1] - peaks[0]) / (pixels[1] - pixels[0])
    assert 4.0 <= per_pixel < 6.0, per_pixel
