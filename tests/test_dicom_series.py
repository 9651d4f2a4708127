"""DICOM folders as scanners write them: several series, study folders, rounded positions."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pydicom
import pytest
from pydicom.uid import generate_uid
from test_errors import _one_error_line  # the one-line error check of every CLI test

from fracrecon.errors import InputError, ParameterError
from fracrecon.io import ReadOptions, read_series, read_stack, write_volume

N = 24
FAST = ("--nh", "3", "--jobs", "1")  # small and in-process
UID_A, UID_B = "1.2.826.0.1.3680043.8.498.1001", "1.2.826.0.1.3680043.8.498.2002"


@pytest.fixture
def write_series(ct_slice, ct_series):
    """``write_series(folder, n, *, uid, number, description, gap, jitter)`` -> paths: a
    CT disk series (HU 700 in 40) of ``n`` slices ``gap`` mm apart along z, each position
    moved by ``jitter[k]`` mm."""

    def write(folder, n=3, *, uid=None, number=None, description=None, gap=2.5, jitter=None):
        y, x = np.mgrid[:N, :N]
        inside = (y - N / 2 + 0.5) ** 2 + (x - N / 2 + 0.5) ** 2 < 7**2
        stored = (np.where(inside, 700, 40) + 1024).astype(np.int16)
        uid = uid or generate_uid()
        jitter = np.zeros(n) if jitter is None else np.asarray(jitter, float)
        slices = []
        for k in range(n):
            ds = ct_slice(
                stored,
                series_uid=uid,
                ipp=[-10.0, -20.0, 30.0 + k * gap + jitter[k]],
                iop=[1, 0, 0, 0, 1, 0],
                spacing=(0.7, 0.7),
                slope=1,
                intercept=-1024,
                instance_number=k + 1,
            )
            for keyword, value in (("SeriesNumber", number), ("SeriesDescription", description)):
                if value is None:
                    if keyword in ds:
                        delattr(ds, keyword)
                else:
                    setattr(ds, keyword, value)
            slices.append(ds)
        return ct_series(folder, slices)

    return write


@pytest.fixture
def two_series(tmp_path, write_series):
    """A folder with series A (3 slices, number 3, 'Axial 2.5') and B (4 slices, number
    7, 'Bone'), files a*.dcm and b*.dcm."""
    folder = tmp_path / "two"
    write_series(tmp_path / "a", 3, uid=UID_A, number=3, description="Axial 2.5")
    write_series(tmp_path / "b", 4, uid=UID_B, number=7, description="Bone")
    folder.mkdir()
    for name in ("a", "b"):
        for path in sorted((tmp_path / name).iterdir()):
            path.rename(folder / f"{name}{path.name}")
    return folder


def _lists_both(message: str) -> None:
    assert UID_A in message and UID_B in message
    assert "SeriesNumber 3" in message and "SeriesNumber 7" in message
    assert "'Axial 2.5'" in message and "'Bone'" in message
    assert "3 slices" in message and "4 slices" in message


# ==================================================== item 1: --series picks one series


def test_two_series_refusal_lists_every_series_and_the_option(two_series):
    with pytest.raises(InputError) as info:
        read_series(two_series)
    message = str(info.value)
    _lists_both(message)
    assert "--series" in message and str(two_series) in message
    assert "'as0.dcm'" in message and "'bs0.dcm'" in message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("series", "count", "prefix"),
    [
        (UID_A, 3, "a"),
        (UID_B, 4, "b"),
        ("3", 3, "a"),
        (" 7 ", 4, "b"),
        ("Axial 2.5", 3, "a"),
        ("bone", 4, "b"),  # any case
        ("BONE", 4, "b"),
    ],
)
def test_series_picks_by_uid_number_or_description(two_series, series, count, prefix):
    stack = read_stack([two_series], series=series)
    assert len(stack) == count
    assert all(name.startswith(prefix) for name in stack.sources)
    np.testing.assert_allclose(np.diff(stack.positions), 2.5)


def test_series_uid_before_number_before_description(tmp_path, write_series):
    folder = tmp_path / "tricky"
    # a description that is the other series' number, a number that is a description
    write_series(folder / "x", 2, uid=UID_A, number=5, description="7")
    write_series(folder / "y", 3, uid=UID_B, number=7, description="CT")
    for sub in ("x", "y"):
        for path in sorted((folder / sub).iterdir()):
            path.rename(folder / f"{sub}{path.name}")
        (folder / sub).rmdir()
    assert len(read_series(folder, series="7")) == 3  # SeriesNumber 7, not description '7'
    assert len(read_series(folder, series=UID_A)) == 2


def test_single_series_folder_is_read_without_series(tmp_path, write_series):
    write_series(tmp_path / "one", 3, uid=UID_A, number=3, description="Axial 2.5")
    assert len(read_series(tmp_path / "one")) == 3
    assert len(read_series(tmp_path / "one", series="axial 2.5")) == 3


def test_unmatched_series_lists_the_series(two_series):
    with pytest.raises(InputError, match="matches no") as info:
        read_series(two_series, series="Lung")
    _lists_both(str(info.value))
    assert "'Lung'" in str(info.value)


def test_ambiguous_series_lists_the_series(tmp_path, write_series):
    folder = tmp_path / "same_number"
    write_series(folder / "x", 2, uid=UID_A, number=1, description="Axial 2.5")
    write_series(folder / "y", 3, uid=UID_B, number=1, description="Bone")
    for sub in ("x", "y"):
        for path in sorted((folder / sub).iterdir()):
            path.rename(folder / f"{sub}{path.name}")
        (folder / sub).rmdir()
    with pytest.raises(InputError, match="ambiguous") as info:
        read_series(folder, series="1")
    message = str(info.value)
    assert UID_A in message and UID_B in message and "SeriesInstanceUID" in message
    assert len(read_series(folder, series=UID_B)) == 3


def test_series_picks_among_given_files(two_series):
    files = sorted(two_series.iterdir())
    with pytest.raises(InputError, match="--series"):
        read_stack(files)
    assert len(read_stack(files, series="Bone")) == 4


def test_series_without_number_or_description_is_listed(tmp_path, write_series):
    folder = tmp_path / "bare"
    write_series(folder / "x", 2, uid=UID_A)
    write_series(folder / "y", 2, uid=UID_B)
    for sub in ("x", "y"):
        for path in sorted((folder / sub).iterdir()):
            path.rename(folder / f"{sub}{path.name}")
        (folder / sub).rmdir()
    with pytest.raises(InputError, match="no SeriesNumber") as info:
        read_series(folder)
    assert UID_A in str(info.value) and UID_B in str(info.value)


def test_empty_series_option_is_refused():
    with pytest.raises(ParameterError, match="series"):
        ReadOptions(series="  ")
    assert ReadOptions(series=" 7 ").series == "7"


def test_cli_refusal_names_the_option_and_run_series_picks_one(cli, two_series, tmp_path):
    line = _one_error_line(cli("run", two_series, "-o", tmp_path / "x.stl", *FAST))
    assert "--series" in line
    _lists_both(line)
    result = cli("run", two_series, "--series", "7", "-o", tmp_path / "b.stl", "--json", "-", *FAST)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "b.stl").is_file()
    line = _one_error_line(
        cli("run", two_series, "--series", "Lung", "-o", tmp_path / "c.stl", *FAST)
    )
    assert "'Lung'" in line and UID_A in line
    assert not (tmp_path / "c.stl").exists()


@pytest.mark.parametrize("command", ["run", "preview", "evaluate"])
def test_series_option_is_offered(cli, command):
    result = cli(command, "--help")
    assert result.exit_code == 0
    assert "--series" in result.output and "UID|NUMBER|DESCRIPTION" in result.output


# ====================================== item 3: rounding in slice positions counts as even

JITTER = 1e-5 * 0.5 * np.array([0, 1, -1, 1, 0, -1, 1, 1, -1, 0, 1, -1] * 6)[:71]


def test_rounded_positions_are_even(tmp_path, write_series):
    write_series(tmp_path / "jitter", 71, gap=0.5, jitter=JITTER)
    stack = read_series(tmp_path / "jitter")
    gaps = np.diff(stack.positions)
    assert gaps.max() - gaps.min() < 1e-9
    assert stack.positions[0] == pytest.approx(30.0)
    assert stack.positions[-1] == pytest.approx(65.0)
    # the volume writer then keeps 71 planes 0.5 mm apart instead of resampling to 72
    path = write_volume(tmp_path / "v.nii", stack.images, stack.positions, stack)
    image = nib.load(path)
    assert image.shape[2] == 71
    assert float(image.header.get_zooms()[2]) == pytest.approx(0.5, rel=1e-5)


def test_uneven_positions_beyond_rounding_are_kept(tmp_path, write_series):
    jitter = np.array([0.0, 1e-3, 0.0, 0.0])  # 4e-4 of the 2.5 mm gap
    write_series(tmp_path / "uneven", 4, jitter=jitter)
    stack = read_series(tmp_path / "uneven")
    np.testing.assert_allclose(stack.positions, 30.0 + 2.5 * np.arange(4) + jitter, atol=1e-9)


def test_cli_volume_of_rounded_positions_has_the_slice_planes(cli, tmp_path, write_series):
    jitter = 1e-5 * 2.5 * np.array([0, 1, -1, 1, -1, 0])
    write_series(tmp_path / "jitter", 6, jitter=jitter)
    result = cli(
        "run", tmp_path / "jitter", "-o", tmp_path / "x.stl", "--volume", tmp_path / "v.nii", *FAST
    )
    assert result.exit_code == 0, result.output
    image = nib.load(tmp_path / "v.nii")
    assert image.shape[2] == 5 * 3 + 1  # 5 gaps of nh 3 planes, plus the last slice
    assert float(image.header.get_zooms()[2]) == pytest.approx(2.5 / 3, rel=1e-5)


# ============================================== item 2: a study folder, series in sub-folders


def test_study_folder_with_one_series_in_a_sub_folder_is_read(tmp_path, write_series):
    study = tmp_path / "study"
    write_series(study / "SE1", 3, uid=UID_A)
    (study / "notes").mkdir()
    (study / "notes" / "README.txt").write_text("exported\n")
    (study / "DICOMDIR.txt").write_text("index\n")
    stack = read_stack([study])
    assert len(stack) == 3 and stack.sources == ("s0.dcm", "s1.dcm", "s2.dcm")


def test_study_folder_with_two_series_lists_them_by_sub_folder(tmp_path, write_series):
    study = tmp_path / "study"
    write_series(study / "SE1", 3, uid=UID_A, number=3, description="Axial 2.5")
    write_series(study / "SE2", 4, uid=UID_B, number=7, description="Bone")
    with pytest.raises(InputError) as info:
        read_stack([study])
    message = str(info.value)
    _lists_both(message)
    assert "--series" in message and "'SE1/s0.dcm'" in message and "'SE2/s0.dcm'" in message
    assert len(read_stack([study], series="bone")) == 4
    assert len(read_stack([study], series=UID_A)) == 3


def test_slices_beside_sub_folders_are_the_series(tmp_path, write_series):
    folder = tmp_path / "series"
    write_series(folder, 3, uid=UID_A)
    write_series(folder / "derived", 4, uid=UID_B)
    assert len(read_series(folder)) == 3  # the sub-folder is not searched


def test_study_folder_without_slices_names_its_sub_folders(tmp_path):
    study = tmp_path / "study"
    for name in ("reports", "scout"):
        (study / name).mkdir(parents=True)
        (study / name / "README.txt").write_text("no images\n")
    with pytest.raises(InputError, match="holds no readable DICOM slice") as info:
        read_stack([study])
    assert "'reports'" in str(info.value) and "'scout'" in str(info.value)


def test_cli_study_folder_with_series(cli, tmp_path, write_series):
    study = tmp_path / "study"
    write_series(study / "SE1", 3, uid=UID_A, number=3, description="Axial 2.5")
    write_series(study / "SE2", 4, uid=UID_B, number=7, description="Bone")
    line = _one_error_line(cli("run", study, "-o", tmp_path / "x.stl", *FAST))
    assert "SE1/s0.dcm" in line and "SE2/s0.dcm" in line and "--series" in line
    result = cli("run", study, "--series", "3", "-o", tmp_path / "a.stl", *FAST)
    assert result.exit_code == 0, result.output


def test_series_labels_are_read_from_the_file(two_series):
    ds = pydicom.dcmread(sorted(two_series.iterdir())[0])
    assert ds.SeriesNumber == 3 and ds.SeriesDescription == "Axial 2.5"


def test_evaluate_scores_the_series_it_is_asked_for(cli, two_series):
    """Without --series the two-series folder is refused; with it, evaluate reads the
    series picked (its slice count is the table's first line)."""
    refused = cli("evaluate", two_series, "--keep-every", "2", "--method", "nearest")
    assert refused.exit_code == 1 and "--series" in refused.output
    for pick, count in (("3", 3), ("Bone", 4)):  # A by its number, B by its description
        done = cli("evaluate", two_series, "--series", pick, "--keep-every", "2",
                   "--method", "nearest")  # fmt: skip
        assert done.exit_code == 0, done.output
        assert done.output.startswith(f"{count} slices, kept 2 (every 2)"), done.output
