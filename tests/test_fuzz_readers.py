"""Fuzz the readers: random bytes and mutated valid files may only raise FracreconError.

Each format gets random bytes and mutations of a small valid file (bytes overwritten,
inserted, deleted, and the file truncated), written under the format's suffix and given
to :func:`fracrecon.io.read_stack`. Any exception other than a FracreconError is a bug
(the command line would show a traceback instead of a one-line message).
"""

from __future__ import annotations

import gzip
import io
import tempfile
from pathlib import Path

import imageio.v3 as iio
import nibabel as nib
import numpy as np
import pydicom
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from fracrecon.errors import FracreconError
from fracrecon.io import dicom as dicom_io
from fracrecon.io import read_stack

EXAMPLES = 100

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,  # nothing written into the working tree
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.filter_too_much,
    ],
)


PNG_SEED = np.zeros((12, 12), dtype=np.uint8)
PNG_SEED[3:9, 4:10] = 255
DICOM_SEED = np.arange(8 * 8, dtype=np.uint16).reshape(8, 8)  # stored values, HU - 1024
NIFTI_SEED = np.zeros((6, 6, 3), dtype=np.int16)  # (i, j, k): three slices along k
NIFTI_SEED[1:5, 2:5, :] = 1
NRRD_SEED = NIFTI_SEED.astype(np.uint8)  # (i, j, k), written fastest axis first


def _png() -> bytes:
    return iio.imwrite("<bytes>", PNG_SEED, extension=".png")


def _nifti() -> bytes:
    return nib.Nifti1Image(NIFTI_SEED, np.diag([0.8, 0.9, 2.0, 1.0])).to_bytes()


def _nrrd(keys: str = "") -> bytes:
    header = (
        "NRRD0004\ntype: unsigned char\ndimension: 3\nspace: left-posterior-superior\n"
        "sizes: 6 6 3\nspace directions: (0.8,0,0) (0,0.9,0) (0,0,2)\n"
        "kinds: domain domain domain\nencoding: raw\nspace origin: (1,2,3)\n" + keys + "\n"
    )
    return header.encode() + NRRD_SEED.tobytes(order="F")


SEGMENT_KEYS = "Segment0_ID:=Segment_1\nSegment0_LabelValue:=1\nSegment0_Layer:=0\n"

SUFFIXES = [".png", ".dcm", ".nii", ".nii.gz", ".nrrd", ".seg.nrrd"]


@pytest.fixture(scope="module")
def valid(ct_slice) -> dict[str, bytes]:
    """A small valid file of each format, by suffix (the seeds of the mutations)."""
    dicom = ct_slice(
        DICOM_SEED,
        series_uid="1.2.826.0.1.3680043.8.498.1",  # fixed: the same seed bytes every run
        sop_uid="1.2.826.0.1.3680043.8.498.2",
    )
    buffer = io.BytesIO()
    dicom.save_as(buffer)
    files = {".png": _png(), ".dcm": buffer.getvalue(), ".nii": _nifti()}
    files[".nii.gz"] = gzip.compress(files[".nii"], mtime=0)
    files[".nrrd"], files[".seg.nrrd"] = _nrrd(), _nrrd(SEGMENT_KEYS)
    return files


@st.composite
def mutated(draw, original: bytes) -> bytes:
    """``original`` with a few random edits and possibly truncated."""
    data = bytearray(original)
    for _ in range(draw(st.integers(0, 6))):
        if not data:
            break
        at = draw(st.integers(0, len(data) - 1))
        kind = draw(st.sampled_from(["set", "insert", "delete", "fill"]))
        if kind == "set":
            data[at] = draw(st.integers(0, 255))
        elif kind == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif kind == "delete":
            del data[at : at + draw(st.integers(1, 16))]
        else:  # a run of one byte value, as in a zeroed or 0xff-filled block
            length = draw(st.integers(1, 64))
            data[at : at + length] = bytes([draw(st.sampled_from([0, 0xFF, 0x7F]))]) * length
    if draw(st.booleans()):
        data = data[: draw(st.integers(0, len(data)))]
    return bytes(data)


def _read(suffix: str, payload: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"slice{suffix}"
        path.write_bytes(payload)
        try:
            read_stack([path])
        except FracreconError:
            pass


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_valid_seed_files_are_read(valid, suffix, tmp_path):
    path = tmp_path / f"slice{suffix}"
    path.write_bytes(valid[suffix])
    stack = read_stack([path])
    expected = {
        ".png": PNG_SEED[None],
        ".dcm": DICOM_SEED[None] - 1024.0,  # slope 1, intercept -1024
        ".nii": NIFTI_SEED.transpose(2, 1, 0),
        ".nii.gz": NIFTI_SEED.transpose(2, 1, 0),
        ".nrrd": NRRD_SEED.transpose(2, 1, 0),
        ".seg.nrrd": NRRD_SEED.transpose(2, 1, 0),
    }[suffix]
    assert len(stack) == len(expected)
    np.testing.assert_array_equal(stack.images, expected)


@pytest.mark.parametrize("suffix", SUFFIXES)
@FUZZ
@given(payload=st.binary(max_size=2048))
def test_random_bytes_raise_only_fracrecon_errors(suffix, payload):
    _read(suffix, payload)


@pytest.mark.parametrize("suffix", SUFFIXES)
@FUZZ
@given(data=st.data())
def test_mutated_files_raise_only_fracrecon_errors(valid, suffix, data):
    _read(suffix, data.draw(mutated(valid[suffix])))


# DICOM elements the reader interprets (its own list), and three more it meets, given
# raw bytes under their own VR or another one
DICOM_KEYWORDS = [
    *dicom_io._HEADER_KEYWORDS,
    "SeriesInstanceUID",
    "SpecificCharacterSet",
    "PixelData",
]
NUMBERISH = st.sampled_from(
    [b"", b"x", b"nan", b"-inf", b"1e400", b"0", b"-1", b"1\\2", b"1\\2\\3\\4\\5\\6\\7"]
)


@st.composite
def dicom_with_bad_elements(draw, seed: bytes) -> bytes:
    """The ``seed`` DICOM with a few interpreted elements replaced by raw bytes."""
    from pydicom.datadict import dictionary_VR, tag_for_keyword
    from pydicom.dataelem import RawDataElement
    from pydicom.tag import Tag

    ds = pydicom.dcmread(io.BytesIO(seed))
    for keyword in draw(st.lists(st.sampled_from(DICOM_KEYWORDS), min_size=1, max_size=4)):
        tag = Tag(tag_for_keyword(keyword))
        vr = draw(st.sampled_from([dictionary_VR(tag), "UN", "LO", "US", "DS"]))
        value = draw(st.one_of(NUMBERISH, st.binary(max_size=24)))
        if len(value) % 2:
            value += b" "
        ds[tag] = RawDataElement(tag, vr, len(value), value, 0, False, True)
    buffer = io.BytesIO()
    try:
        ds.save_as(buffer)
    except Exception:  # pydicom refuses to write some of these values: not a test case
        reject()
    return buffer.getvalue()


@st.composite
def nifti_with_bad_fields(draw, seed: bytes) -> bytes:
    """The ``seed`` NIfTI with a few header fields overwritten by random bytes or extremes."""
    header = nib.Nifti1Header()
    fields = [name for name in header.structarr.dtype.names if name != "magic"]
    data = bytearray(seed)
    for name in draw(st.lists(st.sampled_from(fields), min_size=1, max_size=4)):
        dtype = header.structarr.dtype.fields[name][0]
        offset = header.structarr.dtype.fields[name][1]
        if dtype.kind in "iuf" and draw(st.booleans()):
            base = dtype.base
            extremes = (
                [np.nan, np.inf, -np.inf, 0.0, -1.0, 1e30]
                if base.kind == "f"
                else sorted(
                    {0, 1, np.iinfo(base).max, np.iinfo(base).min, max(-1, np.iinfo(base).min)}
                )
            )
            values = np.full(dtype.shape, draw(st.sampled_from(extremes)), dtype=base)
            raw = values.astype(base.newbyteorder("<")).tobytes()
        else:
            raw = draw(st.binary(min_size=dtype.itemsize, max_size=dtype.itemsize))
        data[offset : offset + dtype.itemsize] = raw
    return bytes(data)


@FUZZ
@given(data=st.data())
def test_dicom_with_corrupt_elements_raises_only_fracrecon_errors(valid, data):
    _read(".dcm", data.draw(dicom_with_bad_elements(valid[".dcm"])))


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
@FUZZ
@given(data=st.data())
def test_nifti_with_corrupt_header_fields_raises_only_fracrecon_errors(valid, suffix, data):
    payload = data.draw(nifti_with_bad_fields(valid[".nii"]))
    _read(suffix, gzip.compress(payload, mtime=0) if suffix == ".nii.gz" else payload)


@FUZZ
@given(data=st.data())
def test_mutated_nifti_inside_gzip_raises_only_fracrecon_errors(valid, data):
    # mutate the uncompressed header and data, then compress: reaches the NIfTI parser
    _read(".nii.gz", gzip.compress(data.draw(mutated(valid[".nii"])), mtime=0))
