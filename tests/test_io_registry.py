"""The format tables: readers by suffix and magic, volume writers, mesh formats."""

from __future__ import annotations

import dataclasses
import functools
import gzip
import shutil

import nibabel as nib
import numpy as np
import pytest
import trimesh
from PIL import Image
from pydicom.data import get_testdata_file

from fracrecon import mesh as mesh_module
from fracrecon.errors import InputError, OutputError, ParameterError
from fracrecon.io import (
    READERS,
    SUPPORTED,
    VOLUME_FORMATS,
    Reader,
    ReadOptions,
    check_volume_path,
    detect_format,
    nifti,
    read_stack,
    reader_for,
    registry,
    write_volume,
)
from fracrecon.mesh import (
    MESH_FORMAT_NAMES,
    MESH_FORMATS,
    MESH_SUFFIXES,
    MeshFormat,
    check_mesh_path,
    is_mesh_path,
    load_mesh,
    write_mesh,
)
from fracrecon.stack import SliceStack

#: the text the formats were listed with before the table; the table must say the same
LEGACY_SUPPORTED = (
    "a folder holding one DICOM series; DICOM files (.dcm, .dicom, or no suffix); "
    "one NIfTI volume (.nii, .nii.gz); "
    "one NRRD volume or 3D Slicer segmentation (.nrrd, .nhdr, .seg.nrrd, .seg.nhdr); "
    "image files, one per slice (.png, .tif, .tiff, .jpg, .jpeg, .bmp)"
)


def _png(path):
    image = np.zeros((6, 5), dtype=np.uint8)
    image[1:4, 1:3] = 200
    Image.fromarray(image).save(path, format="PNG")
    return path


def _dicom(path):
    shutil.copyfile(get_testdata_file("CT_small.dcm"), path)
    return path


def _nifti(path):
    data = np.arange(24, dtype=np.int16).reshape(2, 3, 4)
    nib.save(nib.Nifti1Image(data, np.eye(4)), path)
    return path


def _nrrd(path):
    header = (
        "NRRD0004\ntype: unsigned char\ndimension: 3\nspace: left-posterior-superior\n"
        "sizes: 2 2 2\nspace directions: (1,0,0) (0,1,0) (0,0,1)\nencoding: raw\n\n"
    )
    path.write_bytes(header.encode() + bytes(8))
    return path


#: a sample file per family, written under a name without the family's suffix
MAGIC_SAMPLES = {"image": _png, "dicom": _dicom, "nrrd": _nrrd}


def _reader(family):
    return next(r for r in READERS if r.family == family)


# ---- readers -------------------------------------------------------------------------


@pytest.mark.parametrize("row", READERS, ids=lambda r: r.name)
def test_every_reader_is_reached_by_each_of_its_suffixes_in_any_case(tmp_path, row):
    assert row.suffixes
    for suffix in row.suffixes:
        for name in (f"slice{suffix}", f"SLICE{suffix.upper()}"):
            assert reader_for(tmp_path / name) is row  # the suffix alone decides
            assert detect_format(tmp_path / name) == row.family


def test_every_reader_with_a_sniff_is_reached_by_its_magic_bytes(tmp_path):
    sniffing = [r for r in READERS if r.sniff is not None]
    assert {r.family for r in sniffing} == set(MAGIC_SAMPLES)  # a new sniff needs a sample
    for row in sniffing:
        for name in (f"{row.family}.bin", f"{row.family}_no_suffix"):
            path = MAGIC_SAMPLES[row.family](tmp_path / name)
            assert reader_for(path) is row
            assert detect_format(path) == row.family


def test_a_png_and_a_dicom_without_their_suffix_are_read_by_their_magic(tmp_path):
    png = read_stack([_png(tmp_path / "slice.bin")], default_slice_spacing=2.0)
    assert png.images.shape == (1, 6, 5) and png.frame == "RAS"
    assert int((png.images > 0).sum()) == 6
    dicom = read_stack([_dicom(tmp_path / "ct.bin")])
    assert dicom.frame == "LPS" and dicom.images.shape == (1, 128, 128)


def test_a_nifti_without_its_suffix_has_no_magic_and_is_tried_as_dicom(tmp_path):
    # today's rule, kept: the NIfTI row has no sniff; no suffix at all means DICOM
    assert _reader("nifti").sniff is None
    bare = _nifti(tmp_path / "vol.nii")
    no_suffix = bare.rename(tmp_path / "vol")
    assert reader_for(no_suffix) is _reader("dicom")
    assert reader_for(no_suffix.rename(tmp_path / "vol.bin")) is None
    with pytest.raises(InputError, match="DICOM"):
        read_stack([tmp_path / "vol.bin"])  # unsupported: the message lists DICOM first


def test_a_folder_goes_to_the_folder_reader(tmp_path):
    assert registry.folder_reader() is _reader("dicom")
    _dicom(tmp_path / "a.dcm")
    assert read_stack([tmp_path]).frame == "LPS"
    with pytest.raises(InputError) as info:
        read_stack([tmp_path, tmp_path / "a.dcm"])
    assert str(info.value) == (
        f"{str(tmp_path)!r} is a folder; give one DICOM folder on its own, or a list of files"
    )


def test_supported_lists_every_row_and_keeps_its_text():
    assert SUPPORTED == LEGACY_SUPPORTED
    for row in READERS:
        assert row.describe() in SUPPORTED
        assert all(suffix in SUPPORTED for suffix in row.suffixes)


def test_an_unknown_suffix_lists_the_supported_formats(tmp_path):
    path = tmp_path / "scan.xyz"
    path.write_bytes(b"not an image")
    with pytest.raises(InputError) as info:
        read_stack([path])
    assert str(info.value) == f"{str(path)!r}: unsupported format; supported are {SUPPORTED}"


def test_mixed_and_repeated_single_file_formats_are_refused_by_row(tmp_path):
    png, vol = _png(tmp_path / "a.png"), _nifti(tmp_path / "v.nii")
    with pytest.raises(InputError) as info:
        read_stack([png, vol])
    assert str(info.value) == (
        "inputs mix formats: image ('a.png'), NIfTI ('v.nii'); give files of one format only"
    )
    with pytest.raises(InputError) as info:
        read_stack([vol, _nifti(tmp_path / "w.nii")])
    assert str(info.value) == "give one NIfTI volume at a time, got 2 ('v.nii', ...)"


def test_a_new_row_is_all_it_takes_to_read_a_new_format(tmp_path, monkeypatch):
    seen = []

    def read(paths, options):
        seen.append((paths, options))
        return SliceStack(images=np.zeros((len(paths), 2, 2)), positions=np.arange(len(paths)))

    row = Reader(name="Fake", family="fake", suffixes=(".fake",), read=read, what="fake files")
    monkeypatch.setattr(registry, "READERS", (*READERS, row))
    files = [tmp_path / "a.fake", tmp_path / "b.FAKE"]
    for f in files:
        f.write_bytes(b"x")
    assert detect_format(files[0]) == "fake"
    stack = read_stack(files, axis=1, spacing=(1, 2, 3), volume_index=4)
    assert len(stack) == 2
    ((paths, options),) = seen
    assert paths == files
    assert options == ReadOptions(axis=1, spacing=(1.0, 2.0, 3.0), volume_index=4)
    assert "fake files (.fake)" in registry.supported_formats()


def test_read_options_are_checked_in_the_order_read_stack_checks_them():
    assert ReadOptions(spacing=[1, 2, 3]).spacing == (1.0, 2.0, 3.0)
    with pytest.raises(ParameterError, match="spacing must be three positive"):
        ReadOptions(spacing=(1, -2, 3), axis=7)
    with pytest.raises(ParameterError, match="default_slice_spacing"):
        ReadOptions(default_slice_spacing=0, axis=7)
    with pytest.raises(ParameterError, match="axis must be 0, 1 or 2"):
        ReadOptions(axis=3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ReadOptions().axis = 1  # type: ignore[misc]


def test_each_reader_module_reads_through_one_signature(tmp_path):
    options = ReadOptions(spacing=(0.5, 0.25, 4.0))
    png = _reader("image").read([_png(tmp_path / "a.png"), _png(tmp_path / "b.png")], options)
    assert png.spacing == (0.25, 0.5) and list(png.positions) == [0.0, 4.0]
    vol = _reader("nifti").read([_nifti(tmp_path / "v.nii.gz")], ReadOptions(axis=0))
    assert vol.images.shape == (2, 4, 3)
    ct = _reader("dicom").read([_dicom(tmp_path / "ct.dcm")], options)
    assert ct.spacing == (0.25, 0.5)


def test_read_truth_classifies_a_folder_through_the_registry(tmp_path):
    from fracrecon.evaluate import read_truth

    for k in (10, 2, 1):
        image = np.zeros((4, 4), dtype=np.uint8)
        image[0, : k % 4 + 1] = 255
        Image.fromarray(image).save(tmp_path / f"s{k}.png")
    (tmp_path / "notes.txt").write_text("not a slice")
    stack = read_truth([tmp_path])  # natural order: s1, s2, s10
    assert stack.sources == ("s1.png", "s2.png", "s10.png")
    _dicom(tmp_path / "scan.bin")  # a DICOM file by its magic: the folder is a DICOM series
    assert read_truth([tmp_path]).frame == "LPS"


# ---- volumes -------------------------------------------------------------------------


def test_check_volume_path_refuses_other_suffixes_naming_the_table(tmp_path):
    with pytest.raises(OutputError) as info:
        check_volume_path("x.mha")
    assert str(info.value) == "--volume 'x.mha': use a .nii, .nii.gz, .nrrd or .seg.nrrd file name"
    with pytest.raises(OutputError, match=r"^volume 'y\.vtk': use a \.nii, \.nii\.gz, \.nrrd"):
        check_volume_path("y.vtk", option=None)
    for name in ("a.nii", "a.NII", "a.nii.gz", "a.NII.GZ", "a.Nii.Gz", "a.nrrd", "a.SEG.NRRD"):
        assert check_volume_path(tmp_path / name) == tmp_path / name
    assert set(VOLUME_FORMATS) == {*nifti.SUFFIXES, ".nrrd", ".seg.nrrd"}


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_write_volume_through_the_table_writes_the_bytes_of_the_nifti_writer(tmp_path, suffix):
    stack = SliceStack(images=np.zeros((3, 5, 6)), positions=[0.0, 1.5, 3.0], spacing=(0.5, 0.75))
    volume = np.random.default_rng(1).normal(size=(3, 2, 4))
    a = write_volume(tmp_path / f"table{suffix}", volume, stack.positions, stack, offset=(1, 2))
    b = nifti.write_volume(
        tmp_path / f"direct{suffix}", volume, stack.positions, stack, offset=(1, 2)
    )
    # a gzip header names its (temporary, random) file: compare what it holds
    unpack = gzip.decompress if suffix.endswith(".gz") else bytes
    assert unpack(a.read_bytes()) == unpack(b.read_bytes())
    with pytest.raises(OutputError, match=r"a volume is written as \.nii, \.nii\.gz, \.nrrd"):
        write_volume(tmp_path / "out.mha", volume, stack.positions, stack)


def test_a_new_volume_row_is_checked_and_dispatched(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setitem(VOLUME_FORMATS, ".mha", lambda *args, **kw: calls.append(kw) or args[0])
    assert check_volume_path("x.mha").name == "x.mha"
    with pytest.raises(OutputError, match=r"\.nrrd, \.seg\.nrrd or \.mha file name"):
        check_volume_path("x.vtk")
    stack = SliceStack(images=np.zeros((2, 2, 2)), positions=[0.0, 1.0])
    assert write_volume("x.mha", np.zeros((2, 2, 2)), [0.0, 1.0], stack) == "x.mha"
    assert calls == [{"offset": (0, 0), "fill": -1.0, "label_map": False}]


# ---- meshes --------------------------------------------------------------------------


def test_the_mesh_table_views():
    assert MESH_FORMAT_NAMES == ("stl", "obj", "ply", "vtk", "vtp")
    assert MESH_SUFFIXES == {
        ".stl": "stl", ".obj": "obj", ".ply": "ply", ".vtk": "vtk", ".vtp": "vtp"
    }  # fmt: skip
    assert all(is_mesh_path(f"a{s.upper()}") for s in MESH_FORMATS)
    assert not is_mesh_path("a.nii")


@pytest.mark.parametrize("suffix", list(MESH_FORMATS))
def test_load_mesh_reads_back_each_written_format(tmp_path, suffix):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=3.0)
    path = tmp_path / f"sphere{suffix}"
    write_mesh(sphere, path)
    back = load_mesh(path)
    assert (len(back.vertices), len(back.faces)) == (len(sphere.vertices), len(sphere.faces))
    assert back.volume == pytest.approx(sphere.volume, rel=1e-5)


def test_load_mesh_messages(tmp_path):
    with pytest.raises(InputError, match="is not a mesh file; use one of .stl, .obj, .ply"):
        load_mesh(tmp_path / "a.nii")
    with pytest.raises(InputError, match="does not exist"):
        load_mesh(tmp_path / "missing.stl")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(InputError, match="has no triangles to draw$"):
        load_mesh(empty)
    with pytest.raises(InputError, match="has no triangles to compare$"):
        load_mesh(empty, purpose="to compare")


def test_preview_and_compare_share_the_one_loader(tmp_path):
    from fracrecon import compare, preview

    assert preview.load_mesh is load_mesh and preview.is_mesh_path is is_mesh_path
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(InputError, match="has no triangles to compare"):
        compare.load_surface(empty)


def test_a_new_mesh_row_is_accepted_written_and_loaded(tmp_path, monkeypatch):
    with pytest.raises(OutputError, match="unknown suffix '.off'; use one of .stl, .obj, .ply"):
        check_mesh_path(tmp_path / "a.off")
    row = MeshFormat("off", functools.partial(mesh_module._export, file_type="off"))
    monkeypatch.setitem(MESH_FORMATS, ".off", row)
    assert check_mesh_path(tmp_path / "a.OFF") == "off"
    assert is_mesh_path("a.off")
    box = trimesh.creation.box()
    write_mesh(box, tmp_path / "a.off")
    back = load_mesh(tmp_path / "a.off")
    assert (len(back.vertices), len(back.faces)) == (8, 12)
