"""Legacy ``.vtk`` and XML ``.vtp`` meshes (issue 24, part 1): written and read by
:mod:`fracrecon.vtkfile` with the frame declared as 3D Slicer declares it, read back by
VTK's own readers, VTK's own files read by ours, and hostile files refused in one line."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from test_hostile_compare import _one_error_line

from fracrecon.errors import InputError, ResourceError
from fracrecon.mesh import (
    MESH_FORMAT_NAMES,
    SPACE,
    SPACE_DECLARED,
    load_mesh,
    mesh_space,
    read_space,
    write_mesh,
)
from fracrecon.meshfile import mesh_size
from fracrecon.vtkfile import face_count, read_legacy, read_xml

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = [
    ROOT / "sample_slices" / "oblique_bottom.png",
    ROOT / "sample_slices" / "oblique_top.png",
]
FAST = ("--nh", "3", "--jobs", "1")


def _box(space: str) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    mesh.apply_translation([10.0, 20.0, 30.0])
    mesh.metadata[SPACE] = space
    return mesh


def test_the_table_has_both_vtk_rows():
    assert MESH_FORMAT_NAMES[-2:] == ("vtk", "vtp")


@pytest.mark.parametrize("suffix", [".vtk", ".vtp"])
@pytest.mark.parametrize("space", ["LPS", "RAS"])
def test_round_trip_keeps_vertices_faces_and_frame(tmp_path, suffix, space):
    mesh = _box(space)
    path = tmp_path / f"box{suffix}"
    write_mesh(mesh, path)
    vertices, faces, declared = (read_legacy if suffix == ".vtk" else read_xml)(path)
    np.testing.assert_array_equal(vertices, mesh.vertices.astype(np.float32))
    np.testing.assert_array_equal(faces, mesh.faces)
    assert declared == space and read_space(path) == space
    back = load_mesh(path)
    assert mesh_space(back) == space and back.metadata[SPACE_DECLARED]
    np.testing.assert_allclose(back.bounds, mesh.bounds)
    other = "RAS" if space == "LPS" else "LPS"
    np.testing.assert_allclose(load_mesh(path, space=other).bounds, [[-11, -22, 27], [-9, -18, 33]])


def test_the_declarations_are_slicers(tmp_path):
    """Legacy: ``SPACE=`` in the header line (Slicer's GetCoordinateSystemFromFileHeader
    of vtkPolyDataReader::GetHeader); XML: a FieldData string array named SPACE."""
    write_mesh(_box("RAS"), tmp_path / "b.vtk")
    lines = (tmp_path / "b.vtk").read_bytes().split(b"\n", 4)
    assert lines[0] == b"# vtk DataFile Version 4.2" and b"SPACE=RAS" in lines[1]
    assert lines[2:4] == [b"BINARY", b"DATASET POLYDATA"]
    write_mesh(_box("LPS"), tmp_path / "b.vtp")
    text = (tmp_path / "b.vtp").read_bytes()
    assert b'<Array type="String" Name="SPACE" NumberOfTuples="1" format="ascii">76 80 83 0' in text


def test_a_file_without_a_declaration_is_lps(tmp_path):
    path = tmp_path / "plain.vtk"
    path.write_bytes(
        b"# vtk DataFile Version 3.0\nsome mesh\nASCII\nDATASET POLYDATA\nPOINTS 4 float\n"
        b"0 0 0 1 0 0 0 1 0 0 0 1\nPOLYGONS 2 9\n4 0 1 2 3\n3 0 1 3\n"
    )
    vertices, faces, declared = read_legacy(path)
    assert declared is None and faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 3]]  # a fan
    back = load_mesh(path)
    assert mesh_space(back) == "LPS" and not back.metadata[SPACE_DECLARED]


# ---- VTK's own readers and writers ----------------------------------------------------


def _vtk_points_and_faces(data) -> tuple[np.ndarray, np.ndarray]:
    from vtk.util.numpy_support import vtk_to_numpy

    points = vtk_to_numpy(data.GetPoints().GetData())
    polys = vtk_to_numpy(data.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return points, polys


@pytest.mark.parametrize("space", ["LPS", "RAS"])
def test_vtk_reads_our_files_with_the_same_vertices_faces_and_frame(tmp_path, sphere, space):
    vtk = pytest.importorskip("vtk")
    mesh = sphere.copy()
    mesh.metadata[SPACE] = space
    write_mesh(mesh, tmp_path / "s.vtk")
    write_mesh(mesh, tmp_path / "s.vtp")
    legacy = vtk.vtkPolyDataReader()
    legacy.SetFileName(str(tmp_path / "s.vtk"))
    legacy.Update()
    assert legacy.IsFilePolyData() and f"SPACE={space}" in legacy.GetHeader()
    xml = vtk.vtkXMLPolyDataReader()
    xml.SetFileName(str(tmp_path / "s.vtp"))
    xml.Update()
    assert xml.GetOutput().GetFieldData().GetAbstractArray("SPACE").GetValue(0) == space
    for reader in (legacy, xml):
        points, polys = _vtk_points_and_faces(reader.GetOutput())
        np.testing.assert_array_equal(points, mesh.vertices.astype(np.float32))
        np.testing.assert_array_equal(polys, mesh.faces)


def _vtk_poly_data(vtk, sphere, space: str):
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.asarray(sphere.vertices, dtype=np.float64), deep=True))
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 3 * len(sphere.faces) + 1, 3)
    cells.SetData(
        numpy_to_vtkIdTypeArray(offsets, deep=True),
        numpy_to_vtkIdTypeArray(np.asarray(sphere.faces).reshape(-1).copy(), deep=True),
    )
    data = vtk.vtkPolyData()
    data.SetPoints(points)
    data.SetPolys(cells)
    frame = vtk.vtkStringArray()
    frame.SetName("SPACE")
    frame.InsertNextValue(space)
    data.GetFieldData().AddArray(frame)
    return data


LEGACY = [(42, "ascii"), (42, "binary"), (51, "ascii"), (51, "binary")]
XML = [(mode, encode, zlib) for mode in (0, 1) for encode in (0,) for zlib in (0, 1)] + [
    (2, encode, zlib) for encode in (0, 1) for zlib in (0, 1)
]


@pytest.mark.parametrize(("version", "kind"), LEGACY, ids=[f"{v}-{k}" for v, k in LEGACY])
def test_we_read_vtks_legacy_files(tmp_path, sphere, version, kind):
    """As Slicer writes them: vtkPolyDataWriter, header '3D Slicer output. SPACE=RAS',
    with a FIELD (string) array and METADATA blocks that VTK 9 adds."""
    vtk = pytest.importorskip("vtk")
    writer = vtk.vtkPolyDataWriter()
    writer.SetInputData(_vtk_poly_data(vtk, sphere, "RAS"))
    writer.SetFileVersion(version)
    writer.SetFileType(vtk.VTK_BINARY if kind == "binary" else vtk.VTK_ASCII)
    writer.SetHeader("3D Slicer output. SPACE=RAS")
    writer.SetFileName(str(tmp_path / "v.vtk"))
    assert writer.Write()
    vertices, faces, declared = read_legacy(tmp_path / "v.vtk")
    np.testing.assert_allclose(vertices, sphere.vertices)
    np.testing.assert_array_equal(faces, sphere.faces)
    assert declared == "RAS"
    assert face_count(tmp_path / "v.vtk", "vtk").faces >= len(sphere.faces)


@pytest.mark.parametrize(("mode", "encode", "zlib"), XML, ids=[f"{m}{e}{z}" for m, e, z in XML])
def test_we_read_vtks_xml_files(tmp_path, sphere, mode, encode, zlib):
    """ASCII, inline base64, appended raw and base64, each plain and zlib-compressed
    (Slicer writes appended zlib)."""
    vtk = pytest.importorskip("vtk")
    writer = vtk.vtkXMLPolyDataWriter()
    writer.SetInputData(_vtk_poly_data(vtk, sphere, "RAS"))
    writer.SetDataMode(mode)
    writer.SetEncodeAppendedData(encode)
    writer.SetCompressorType(zlib)
    writer.SetFileName(str(tmp_path / "v.vtp"))
    assert writer.Write()
    vertices, faces, declared = read_xml(tmp_path / "v.vtp")
    np.testing.assert_allclose(vertices, sphere.vertices)
    np.testing.assert_array_equal(faces, sphere.faces)
    assert declared == "RAS"
    assert load_mesh(tmp_path / "v.vtp").metadata[SPACE] == "RAS"


# ---- the command line -----------------------------------------------------------------


def test_run_writes_vtk_and_vtp_that_compare_equal_to_its_stl(cli, tmp_path):
    for suffix in ("stl", "vtk", "vtp"):
        result = cli("run", *SAMPLES, "--s", "0.5", "-o", tmp_path / f"o.{suffix}", *FAST)
        assert result.exit_code == 0, result.output
    stl = load_mesh(tmp_path / "o.stl")
    for suffix in ("vtk", "vtp"):
        back = load_mesh(tmp_path / f"o.{suffix}")
        assert len(back.faces) == len(stl.faces) and mesh_space(back) == "LPS"
        result = cli("compare", tmp_path / f"o.{suffix}", tmp_path / "o.stl", "--json", "-")
        assert result.exit_code == 0, result.output
        assert '"hausdorff": 0.0' in result.stdout
    preview = cli("preview", tmp_path / "o.vtp", "-o", tmp_path / "o.png")
    assert preview.exit_code == 0 and (tmp_path / "o.png").stat().st_size > 0


# ---- hostile files --------------------------------------------------------------------


def _legacy_bytes(points: int = 3, polygons: int = 1, *, cut: int = 0) -> bytes:
    body = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], ">f4").tobytes()
    data = (
        f"# vtk DataFile Version 4.2\nx SPACE=LPS\nBINARY\nDATASET POLYDATA\nPOINTS {points} "
        "float\n".encode() + body + f"\nPOLYGONS {polygons} {4 * polygons}\n".encode()
        + struct.pack(">4i", 3, 0, 1, 2) + b"\n"
    )  # fmt: skip
    return data[: len(data) - cut] if cut else data


def _vtp_bytes(polys: int = 1, *, connectivity: str = "0 1 2", offsets: str = "3") -> bytes:
    return f"""<?xml version="1.0"?>
<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">
<PolyData><Piece NumberOfPoints="3" NumberOfPolys="{polys}">
<Points><DataArray type="Float32" NumberOfComponents="3" format="ascii">0 0 0 1 0 0 0 1 0
</DataArray></Points>
<Polys><DataArray type="Int64" Name="connectivity" format="ascii">{connectivity}</DataArray>
<DataArray type="Int64" Name="offsets" format="ascii">{offsets}</DataArray></Polys>
</Piece></PolyData></VTKFile>
""".encode()


HOSTILE = {
    "vtk-truncated": (".vtk", _legacy_bytes(cut=10), "truncated or corrupt"),
    "vtk-lying-points": (".vtk", _legacy_bytes(points=10**9), "1000000000 points"),
    "vtk-lying-polygons": (".vtk", _legacy_bytes(polygons=10**8), "truncated or corrupt"),
    "vtk-grid": (
        ".vtk",
        b"# vtk DataFile Version 4.2\nx\nASCII\nDATASET UNSTRUCTURED_GRID\n",
        "not POLYDATA",
    ),
    "vtk-not-vtk": (".vtk", b"solid nothing\n", "does not start with"),
    "vtk-ascii-short": (
        ".vtk",
        b"# vtk DataFile Version 4.2\nx\nASCII\nDATASET POLYDATA\nPOINTS 5 float\n0 0 0\n",
        "holds 3",
    ),
    "vtp-lying-polys": (".vtp", _vtp_bytes(10**9), "1000000000 polygons"),
    "vtp-short-array": (".vtp", _vtp_bytes(connectivity="0 1"), "holds 2"),
    "vtp-bad-index": (".vtp", _vtp_bytes(connectivity="0 1 7"), "outside its 3 points"),
    "vtp-entity": (
        ".vtp",
        b'<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "aaaa">]><VTKFile type="PolyData">',
        "entities",
    ),
    "vtp-malformed": (".vtp", _vtp_bytes()[:-40], "malformed"),
    "vtp-not-a-number": (".vtp", _vtp_bytes(connectivity="0 1 x"), "not a number"),
}


@pytest.mark.parametrize("case", list(HOSTILE))
def test_a_hostile_file_is_one_line_naming_it(cli, tmp_path, ref, case):
    suffix, data, words = HOSTILE[case]
    path = tmp_path / f"bad{suffix}"
    path.write_bytes(data)
    with pytest.raises(InputError, match=words):
        load_mesh(path)
    _one_error_line(cli("preview", path, "-o", tmp_path / "v.png"), str(path), words)
    _one_error_line(cli("compare", path, ref), str(path))
    assert not (tmp_path / "v.png").exists()


def _sparse_vtp(path: Path, faces: int = 10_000_000) -> Path:
    """A VTP declaring ``faces`` polygons, sized as its raw arrays would be (sparse)."""
    head = (
        '<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" header_type="UInt64">'
        f'<PolyData><Piece NumberOfPoints="{faces // 2}" NumberOfPolys="{faces}">'
    ).encode()
    with path.open("wb") as fh:
        fh.write(head)
        fh.truncate(len(head) + 38 * faces)
    return path


def _sparse_vtk(path: Path, faces: int = 10_000_000) -> Path:
    """A binary legacy file declaring ``faces`` triangles; its blocks are zeros (sparse)."""
    points = faces // 2
    with path.open("wb") as fh:
        head = "# vtk DataFile Version 4.2\nx\nBINARY\nDATASET POLYDATA\n"
        fh.write(f"{head}POINTS {points} float\n".encode())
        fh.seek(12 * points, 1)
        fh.write(f"\nPOLYGONS {faces} {4 * faces}\n".encode())
        fh.truncate(fh.tell() + 16 * faces)
    return path


@pytest.mark.parametrize("make", [_sparse_vtk, _sparse_vtp], ids=["vtk", "vtp"])
def test_a_huge_vtk_file_is_refused_from_its_header(cli, tmp_path, monkeypatch, ref, make):
    big = make(tmp_path / f"big.{'vtk' if make is _sparse_vtk else 'vtp'}")
    assert mesh_size(big, big.suffix[1:]).faces == 10_000_000

    def no_read(*args, **kwargs):
        raise AssertionError("the file was read")

    monkeypatch.setattr("fracrecon.vtkfile.read_legacy", no_read)
    monkeypatch.setattr("fracrecon.vtkfile.read_xml", no_read)
    with pytest.raises(ResourceError, match="10000000 faces"):
        load_mesh(big, memory_limit=2**30)
    result = cli("preview", big, "-o", tmp_path / "v.png", "--max-memory", "1G")
    _one_error_line(result, str(big), "10000000 faces", "--max-memory")
    _one_error_line(cli("compare", big, ref, "--max-memory", "1G"), str(big), "10000000 faces")


def test_a_zlib_bomb_header_is_refused(tmp_path):
    """A compressed array whose block header declares more bytes than its counts: refused
    before it is inflated."""
    import base64
    import zlib

    block = zlib.compress(b"\0" * 36)
    header = struct.pack("<4I", 1, 10**9, 10**9, len(block))
    data = _vtp_bytes().replace(b'byte_order="LittleEndian"', b'compressor="vtkZLibDataCompressor"')
    data = data.replace(
        b'NumberOfComponents="3" format="ascii">0 0 0 1 0 0 0 1 0\n',
        b'NumberOfComponents="3" format="binary">' + base64.b64encode(header)
        + base64.b64encode(block),
    )  # fmt: skip
    path = tmp_path / "bomb.vtp"
    path.write_bytes(data)
    with pytest.raises(InputError, match=r"3 points \(36 bytes\) but the array holds 1000000000"):
        load_mesh(path)


def test_a_compressed_vtp_declaring_too_many_points_is_refused_before_inflating(tmp_path):
    """Compressed, the size bounds nothing: 3e9 points (a consistent block header, a few
    bytes of zlib) count as 1e9 faces for the memory check, before any inflating."""
    import base64
    import zlib

    block = zlib.compress(b"\0" * 1024)
    header = struct.pack("<4Q", 1, 36 * 10**9, 36 * 10**9, len(block))
    data = (
        _vtp_bytes()
        .replace(
            b'byte_order="LittleEndian"',
            b'byte_order="LittleEndian" header_type="UInt64" compressor="vtkZLibDataCompressor"',
        )
        .replace(b'NumberOfPoints="3"', b'NumberOfPoints="3000000000"')
    )
    data = data.replace(
        b'NumberOfComponents="3" format="ascii">0 0 0 1 0 0 0 1 0\n',
        b'NumberOfComponents="3" format="binary">' + base64.b64encode(header)
        + base64.b64encode(block),
    )  # fmt: skip
    path = tmp_path / "many.vtp"
    path.write_bytes(data)
    with pytest.raises(ResourceError, match="1000000000 faces"):
        load_mesh(path, memory_limit=2**30)
