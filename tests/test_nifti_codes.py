"""``--volume`` keeps the NIfTI input's sform/qform codes; a float phase carries no intent.

The input's xform codes (``nibabel.nifti1.xform_codes``: 1 scanner, 2 aligned,
3 Talairach, 4 MNI, 5 template) say which space the affine is in; the written volume
holds that affine, so it must say the same. DICOM input stays code 1 (scanner).
"""

from __future__ import annotations

import math

import nibabel as nib
import numpy as np
import pytest
from pydicom.uid import generate_uid

from fracrecon.io.nifti import LABEL_INTENT, _written_codes, read_nifti, write_volume

MNI = 4


def _rotated_affine(shear: float = 0.0) -> np.ndarray:
    """Voxels 0.9 x 1.1 x 2.5 mm, turned 20 degrees about z, away from the origin."""
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    affine = np.eye(4)
    affine[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag(
        [0.9, 1.1, 2.5]
    )
    affine[0, 1] += shear
    affine[:3, 3] = [-12.0, 30.5, -40.0]
    return affine


def _disc_labels() -> np.ndarray:
    """(24, 24, 4) uint8: a disc of label 1 growing over four slices."""
    yy, xx = np.mgrid[:24, :24]
    r2 = (yy - 11.5) ** 2 + (xx - 11.5) ** 2
    return np.stack([(r2 <= r**2).astype(np.uint8) for r in (5, 6, 7, 6)], axis=-1)


def _save(path, affine, *, sform=MNI, qform=MNI, qform_affine=None, intent=None):
    img = nib.Nifti1Image(_disc_labels(), affine)
    img.set_sform(affine, code=sform)
    img.set_qform(affine if qform_affine is None else qform_affine, code=qform)
    if intent is not None:
        img.header.set_intent(intent, name="bones")
    nib.save(img, path)
    return path


def _run_volume(cli, tmp_path, source, *extra):
    out = tmp_path / "phase.nii.gz"
    result = cli("run", source, *extra, "--nh", "2", "-o", tmp_path / "m.stl", "--volume", out)
    assert result.exit_code == 0, result.output
    return nib.load(out)


def _assert_affine_of_planes(written, affine, slices):
    """The written planes span the input's first to last slice on its in-plane grid."""
    out = written.affine
    np.testing.assert_allclose(out[:3, :2], affine[:3, :2], atol=1e-5)
    np.testing.assert_allclose(out[:3, 3], affine[:3, 3], atol=1e-4)
    span = out[:3, 2] * (written.shape[2] - 1)
    np.testing.assert_allclose(span, affine[:3, 2] * (slices - 1), atol=1e-4)
    np.testing.assert_allclose(written.get_qform(), written.get_sform(), atol=1e-5)


def test_run_volume_keeps_mni_codes_and_affine(cli, tmp_path):
    affine = _rotated_affine()
    source = _save(tmp_path / "mni.nii.gz", affine)
    written = _run_volume(cli, tmp_path, source)
    assert int(written.header["sform_code"]) == MNI
    assert int(written.header["qform_code"]) == MNI
    _assert_affine_of_planes(written, affine, slices=4)


def test_run_volume_of_a_label_map_keeps_codes_but_no_intent_on_the_phase(cli, tmp_path):
    source = _save(tmp_path / "labels.nii.gz", _rotated_affine(), intent="label")
    assert read_nifti(source).header_info["intent_code"] == LABEL_INTENT
    written = _run_volume(cli, tmp_path, source, "--label", "1")
    assert (int(written.header["sform_code"]), int(written.header["qform_code"])) == (MNI, MNI)
    assert written.get_data_dtype() == np.float32
    assert written.header.get_intent()[0] == "none"  # the phase is not a label index


def test_run_volume_of_dicom_input_stays_scanner_code(cli, tmp_path, ct_slice, ct_series):
    yy, xx = np.mgrid[:20, :20]
    series_uid, gap = generate_uid(), 2.0
    slices = []
    for k, radius in enumerate((4, 5, 6)):
        stored = np.where((yy - 9.5) ** 2 + (xx - 9.5) ** 2 <= radius**2, 2000, 0)
        ipp = (5.0, -7.0, 30.0 + k * gap)
        slices.append(
            ct_slice(stored.astype(np.int16), series_uid=series_uid, ipp=ipp, spacing=(0.5, 0.5))
        )
    ct_series(tmp_path / "dicom", slices)
    written = _run_volume(cli, tmp_path, tmp_path / "dicom", "--threshold", "200")
    assert (int(written.header["sform_code"]), int(written.header["qform_code"])) == (1, 1)
    # LPS patient space turned into RAS: x and y flip sign
    expected = np.diag([-0.5, -0.5, gap, 1.0])
    expected[:3, 3] = [-5.0, 7.0, 30.0]
    _assert_affine_of_planes(written, expected, slices=3)


@pytest.mark.parametrize(
    ("sform", "qform", "moved_qform", "written"),
    [
        (MNI, MNI, False, (MNI, MNI)),
        (2, 0, False, (2, 2)),  # nibabel's default: the written qform is the sform's copy
        (0, 3, False, (3, 3)),  # the affine comes from the qform
        (0, 0, False, (1, 1)),  # no space declared: scanner, as before
        (MNI, 1, False, (MNI, 1)),  # both hold the same matrix: each keeps its code
        (MNI, 1, True, (MNI, MNI)),  # the written qform holds the MNI matrix, not the scanner's
        (5, MNI, True, (5, 5)),
    ],
)
def test_write_volume_codes_follow_the_space_of_the_read_affine(
    tmp_path, sform, qform, moved_qform, written
):
    affine = _rotated_affine()
    moved = affine.copy()
    moved[:3, 3] += [3.0, -2.0, 5.0]
    source = _save(
        tmp_path / "in.nii",
        affine,
        sform=sform,
        qform=qform,
        qform_affine=moved if moved_qform else None,
    )
    stack = read_nifti(source)
    phase = np.zeros(stack.shape, dtype=np.float32)
    out = nib.load(write_volume(tmp_path / "out.nii", phase, stack.positions, stack))
    assert (int(out.header["sform_code"]), int(out.header["qform_code"])) == written
    np.testing.assert_allclose(out.affine, nib.load(source).affine, atol=1e-4)


def test_sheared_mni_volume_keeps_the_sform_code_only(tmp_path):
    affine = _rotated_affine(shear=0.4)
    source = _save(tmp_path / "shear.nii", affine, qform=0)
    stack = read_nifti(source)
    phase = np.zeros(stack.shape, dtype=np.float32)
    out = nib.load(write_volume(tmp_path / "out.nii", phase, stack.positions, stack))
    assert (int(out.header["sform_code"]), int(out.header["qform_code"])) == (MNI, 0)
    np.testing.assert_allclose(out.affine, affine, atol=1e-4)


def test_unknown_xform_code_counts_as_unset(tmp_path):
    path = _save(tmp_path / "odd.nii", _rotated_affine())
    raw = bytearray(path.read_bytes())
    raw[254:256] = (9).to_bytes(2, "little")  # sform_code (int16 at byte 254): unknown
    # nibabel resets an unknown code to 0 on load: the affine is then the qform
    path.write_bytes(bytes(raw))
    info = read_nifti(path).header_info
    assert (info["sform_code"], info["qform_code"]) == (MNI, MNI)


def test_label_intent_is_kept_for_a_label_map_only(tmp_path):
    labelled = read_nifti(_save(tmp_path / "l.nii", _rotated_affine(), intent="label"))
    assert labelled.header_info["intent_name"] == "bones"
    assert _written_codes(labelled, label_map=True) == {
        "sform_code": MNI,
        "qform_code": MNI,
        "intent_code": LABEL_INTENT,
        "intent_name": "bones",
    }
    assert "intent_code" not in _written_codes(labelled)  # the float phase
    zscore = read_nifti(_save(tmp_path / "z.nii", _rotated_affine(), intent="z score"))
    assert zscore.header_info["intent_code"] == 5
    assert "intent_code" not in _written_codes(zscore, label_map=True)
