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
from pydicom.data import get_testdata_file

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


def _png() -> bytes:
    image = np.zeros((12, 12), dtype=np.uint8)
    image[3:9, 4:10] = 255
    return iio.imwrite("<bytes>", image, extension=".png")


def _dicom() -> bytes:
    ds = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
    raw = np.arange(8 * 8, dtype=np.uint16).reshape(8, 8)
    ds.Rows, ds.Columns = raw.shape
    ds.PixelData = raw.tobytes()
    buffer = io.BytesIO()
    ds.save_as(buffer)
    return buffer.getvalue()


def _nifti() -> bytes:
    data = np.zeros((6, 6, 3), dtype=np.int16)
    data[1:5, 2:5, :] = 1
    img = nib.Nifti1Image(data, np.diag([0.8, 0.9, 2.0, 1.0]))
    return img.to_bytes()


VALID = {".png": _png(), ".dcm": _dicom(), ".nii": _nifti()}
VALID[".nii.gz"] = gzip.compress(VALID[".nii"], mtime=0)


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


@pytest.mark.parametrize("suffix", list(VALID))
def test_valid_seed_files_are_read(suffix, tmp_path):
    path = tmp_path / f"slice{suffix}"
    path.write_bytes(VALID[suffix])
    assert len(read_stack([path])) >= 1


@pytest.mark.parametrize("suffix", list(VALID))
@FUZZ
@given(payload=st.binary(max_size=2048))
def test_random_bytes_raise_only_fracrecon_errors(suffix, payload):
    _read(suffix, payload)


@pytest.mark.parametrize("suffix", list(VALID))
@FUZZ
@given(data=st.data())
def test_mutated_files_raise_only_fracrecon_errors(suffix, data):
    _read(suffix, data.draw(mutated(VALID[suffix])))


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
def dicom_with_bad_elements(draw) -> bytes:
    """The seed DICOM with a few interpreted elements replaced by raw bytes."""
    from pydicom.datadict import dictionary_VR, tag_for_keyword
    from pydicom.dataelem import RawDataElement
    from pydicom.tag import Tag

    ds = pydicom.dcmread(io.BytesIO(VALID[".dcm"]))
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
def nifti_with_bad_fields(draw) -> bytes:
    """The seed NIfTI with a few header fields overwritten by random bytes or extremes."""
    header = nib.Nifti1Header()
    fields = [name for name in header.structarr.dtype.names if name != "magic"]
    data = bytearray(VALID[".nii"])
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
@given(payload=dicom_with_bad_elements())
def test_dicom_with_corrupt_elements_raises_only_fracrecon_errors(payload):
    _read(".dcm", payload)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
@FUZZ
@given(payload=nifti_with_bad_fields())
def test_nifti_with_corrupt_header_fields_raises_only_fracrecon_errors(suffix, payload):
    _read(suffix, gzip.compress(payload, mtime=0) if suffix == ".nii.gz" else payload)


@FUZZ
@given(data=st.data())
def test_mutated_nifti_inside_gzip_raises_only_fracrecon_errors(data):
    # mutate the uncompressed header and data, then compress: reaches the NIfTI parser
    _read(".nii.gz", gzip.compress(data.draw(mutated(VALID[".nii"])), mtime=0))
