"""Reading hostile mesh files (issue: items 8 and 17).

8. A mesh too large for the memory limit (``--max-memory``, default the memory available
   now) is refused from its header before it is read: the face count of a binary STL
   (byte 80) or of a PLY (``element face N``), the size of an OBJ or ASCII STL. The big
   files here are sparse (``truncate``): they cost no disk, and a loader that reads them
   fails the test by its time limit or its address-space limit instead of passing.
17. An OBJ face with index 0 (OBJ indices start at 1) and a PLY header that declares
   more faces than the file holds are refused, not read into a wrong mesh.
"""

from __future__ import annotations

import os
import resource
import struct
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import trimesh
from test_hostile_compare import _one_error_line  # the one-line check of the mesh tests

from fracrecon.errors import InputError, ResourceError
from fracrecon.mesh import load_mesh
from fracrecon.meshfile import BYTES_PER_FACE

ROOT = Path(__file__).resolve().parent.parent
TEN_MILLION = 10_000_000
#: the address space a child may map: the interpreter and its libraries fit, a loaded
#: 10-million-face mesh (about 7 GiB) does not
CHILD_ADDRESS_SPACE = 3 * 2**30


def _sparse_stl(path: Path, faces: int = TEN_MILLION) -> Path:
    """A binary STL whose header declares ``faces`` triangles and whose size matches,
    all zeros past the header: a sparse file, no disk used."""
    with path.open("wb") as fh:
        fh.write(b"fracrecon test: a huge STL".ljust(80, b" ") + struct.pack("<I", faces))
        fh.truncate(84 + 50 * faces)
    return path


def _sparse_ply(path: Path, faces: int = TEN_MILLION) -> Path:
    """A binary PLY declaring ``faces`` triangles (and half as many vertices), sized as
    such a file is: 12 bytes a vertex, 13 a triangle."""
    vertices = faces // 2
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {faces}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    with path.open("wb") as fh:
        fh.write(header)
        fh.truncate(len(header) + 12 * vertices + 13 * faces)
    return path


def _sparse_obj(path: Path, size: int = 600 * 2**20) -> Path:
    """An OBJ of ``size`` bytes: one triangle, then zeros (sparse)."""
    with path.open("wb") as fh:
        fh.write(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        fh.truncate(size)
    return path


def _limited_child():
    """In the child, before exec: cap its address space (RLIMIT_AS)."""
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_ADDRESS_SPACE, CHILD_ADDRESS_SPACE))


def _fracrecon(*args, limit_memory: bool = True, timeout: float = 20):
    """``fracrecon ARGS`` in a child process with a time limit (a read of the whole file
    fails the test rather than blocking it) and, by default, an address-space limit."""
    return subprocess.run(
        [sys.executable, "-m", "fracrecon.cli", *[str(a) for a in args]],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=timeout,
        preexec_fn=_limited_child if limit_memory else None,
    )


def _one_child_error_line(done, *words: str) -> str:
    assert done.returncode == 1, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr[-2000:]
    assert lines[0].startswith("error: "), lines
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


# ---- item 8: a mesh too big for the memory limit is refused from its header --------------


def test_preview_refuses_a_10_million_face_stl_from_its_header(tmp_path):
    big = _sparse_stl(tmp_path / "big.stl")
    done = _fracrecon("preview", big, "-o", tmp_path / "view.png", "--max-memory", "2G")
    line = _one_child_error_line(
        done, str(big), "10000000 faces", "2 GiB", "--max-memory", "decimate"
    )
    assert "GiB" in line.split("needs about", 1)[1]  # the estimate, in the message
    assert not (tmp_path / "view.png").exists()


def test_preview_refuses_it_within_the_memory_available_by_default(tmp_path):
    """No --max-memory: the limit is the memory available now, which the child's
    address-space limit caps at 3 GiB."""
    big = _sparse_stl(tmp_path / "big.stl")
    done = _fracrecon("preview", big, "-o", tmp_path / "view.png")
    _one_child_error_line(done, str(big), "10000000 faces", "memory available now")


def test_compare_refuses_a_10_million_face_stl_from_its_header(tmp_path, ref):
    big = _sparse_stl(tmp_path / "big.stl")
    done = _fracrecon("compare", big, ref)
    _one_child_error_line(done, str(big), "10000000 faces", "memory available now", "decimate")


def test_compare_takes_max_memory(cli, tmp_path, ref):
    big = _sparse_stl(tmp_path / "big.stl")
    _one_error_line(cli("compare", ref, big, "--max-memory", "2G"), str(big), "2 GiB")
    ok = cli("compare", ref, ref, "--max-memory", "4G")
    assert ok.exit_code == 0, ok.output


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (_sparse_ply, ("10000000 faces",)),
        (_sparse_obj, ("faces", "estimated from its size")),
    ],
    ids=["ply-header", "obj-size"],
)
def test_preview_refuses_a_huge_ply_or_obj_before_reading_it(tmp_path, make, words):
    big = make(tmp_path / f"big{'.ply' if make is _sparse_ply else '.obj'}")
    done = _fracrecon("preview", big, "-o", tmp_path / "view.png", "--max-memory", "1G")
    _one_child_error_line(done, str(big), *words, "1 GiB")


def test_load_mesh_refuses_before_reading(tmp_path, monkeypatch):
    """The library call: a ResourceError from the header; trimesh is never asked."""
    big = _sparse_stl(tmp_path / "big.stl")

    def no_read(*args, **kwargs):
        raise AssertionError("the file was read")

    monkeypatch.setattr(trimesh, "load", no_read)
    with pytest.raises(ResourceError, match=r"'.*big\.stl' has 10000000 faces"):
        load_mesh(big, memory_limit=2**30)


def test_a_mesh_within_the_limit_still_loads(tmp_path, sphere, ref):
    assert len(load_mesh(ref, memory_limit=2**31).faces) == len(sphere.faces)
    for suffix in (".obj", ".ply"):
        path = tmp_path / f"ok{suffix}"
        sphere.export(path)
        assert len(load_mesh(path, memory_limit=2**31).faces) == len(sphere.faces)


def test_the_estimate_per_face_covers_the_measured_load(tmp_path):
    """tracemalloc's peak of load_mesh on an 82k-face binary STL (the costliest format
    to load) stays within the figure the check uses."""
    mesh = trimesh.creation.icosphere(subdivisions=6, radius=10.0)
    path = tmp_path / "fine.stl"
    mesh.export(path)
    load_mesh(path)  # imports and caches outside the measurement
    tracemalloc.start()
    try:
        loaded = load_mesh(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    per_face = peak / len(loaded.faces)
    assert per_face <= BYTES_PER_FACE["stl"], per_face
    assert per_face > 0.7 * BYTES_PER_FACE["stl"], per_face  # and not far above it


# ---- item 17: an OBJ index 0, a PLY header claiming faces it does not hold -----------------


@pytest.mark.parametrize(
    "face", ["f 0 1 2", "f 1 2 0", "f 1/0 2/1 3/1", "f 1//1 2//1 0//1"], ids=str
)
def test_an_obj_face_with_index_0_is_refused(tmp_path, face):
    path = tmp_path / "zero.obj"
    path.write_text(f"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvn 0 0 1\n{face}\nf 1 2 3\n")
    with pytest.raises(InputError, match=r"'.*zero\.obj'.*line 7 has index 0"):
        load_mesh(path)


@pytest.mark.parametrize("command", ["preview", "compare"])
def test_an_obj_index_0_is_one_line_naming_the_file(cli, tmp_path, ref, command):
    path = tmp_path / "zero.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 0 1 2\nf 1 2 3\n")
    args = ("-o", tmp_path / "v.png") if command == "preview" else (ref,)
    _one_error_line(cli(command, path, *args), str(path), "index 0", "1-based")


def test_obj_indices_that_look_like_zero_are_not_refused(tmp_path):
    """Negative (relative) indices, 10, 003 and zero coordinates are all valid."""
    path = tmp_path / "fine.obj"
    path.write_text(
        "v 0 0 0\nv 10 0 0\nv 0 10 0\nv 0 0 10\n"
        + "v 0 0 0\n" * 6
        + "f -10 -9 -8\nf 1 2 4\nf 1 3 4\nf 2 3 4\nf 003 2 1\n"
    )
    assert len(load_mesh(path).faces) >= 4


def _ply(faces_declared: int, *, binary: bool) -> bytes:
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {faces_declared}\n"
        "property list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    if binary:
        body = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4").tobytes()
        return header + body + struct.pack("<B3i", 3, 0, 1, 2)
    return header + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"


@pytest.mark.parametrize("binary", [False, True], ids=["ascii", "binary"])
def test_a_ply_header_claiming_10_to_the_9_faces_but_holding_one_is_refused(cli, tmp_path, binary):
    path = tmp_path / "liar.ply"
    path.write_bytes(_ply(10**9, binary=binary))
    with pytest.raises(InputError, match=r"'.*liar\.ply'.*1000000000 faces"):
        load_mesh(path)
    _one_error_line(
        cli("preview", path, "-o", tmp_path / "v.png"), str(path), "1000000000 faces", "corrupt"
    )


def test_a_ply_holding_fewer_faces_than_it_declares_is_refused(tmp_path):
    """Two declared, one there, after long vertex lines: the size could hold both, so it
    is caught after the read (trimesh reads the one face without a word)."""
    path = tmp_path / "short.ply"
    header, _ = _ply(2, binary=False).split(b"end_header\n")
    vertices = b"0.000000 0.000000 0.000000\n1.000000 0.000000 0.000000\n0.000000 1.000000 0.0\n"
    path.write_bytes(header + b"end_header\n" + vertices + b"3 0 1 2\n")
    with pytest.raises(InputError, match=r"'.*short\.ply'.* 2 faces but the file holds 1"):
        load_mesh(path)


def test_a_truthful_ply_still_loads(tmp_path):
    for binary in (False, True):
        path = tmp_path / f"one{int(binary)}.ply"
        path.write_bytes(_ply(1, binary=binary))
        assert len(load_mesh(path).faces) == 1
