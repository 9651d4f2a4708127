"""``fracrecon compare`` against hostile meshes (issue 15, items 6, 9 and 15; issue 14).

Bad meshes are refused with one line naming the file and exit code 1: a NaN vertex, a
mesh scaled beyond any scan, a mesh with holes (unless ``--allow-open``), a corrupt STL.
The work is bounded before it is allocated (surface samples, the Dice grid), fast on
meshes far apart, and stopped at once by SIGTERM and Ctrl-C. Other libraries' warnings
reach stderr only with ``-v``.
"""

from __future__ import annotations

import logging
import os
import select
import signal
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fracrecon import compare as compare_module
from fracrecon.compare import compare
from fracrecon.errors import InputError
from fracrecon.mesh import load_mesh

ROOT = Path(__file__).resolve().parent.parent


def _one_error_line(result, *words: str) -> str:
    """The command failed with exit 1 and one ``error:`` line holding ``words``."""
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines
    for word in words:
        assert word in lines[0], lines[0]
    assert "Traceback" not in result.output
    return lines[0]


# ---- item 6: bad meshes are refused --------------------------------------------------------


def test_a_mesh_with_a_nan_vertex_is_refused_naming_the_file(cli, tmp_path, sphere, ref):
    bad = sphere.copy()
    vertices = bad.vertices.copy()
    vertices[0, 0] = np.nan
    bad.vertices = vertices
    path = tmp_path / "nan.obj"
    bad.export(path)
    _one_error_line(cli("compare", path, ref), str(path), "NaN")


def test_an_in_memory_mesh_with_an_infinite_vertex_is_refused(sphere):
    bad = sphere.copy()
    vertices = bad.vertices.copy()
    vertices[3, 2] = np.inf
    bad.vertices = vertices
    with pytest.raises(InputError, match="'NEW' has a NaN or infinite coordinate"):
        compare(bad, sphere)


def test_a_mesh_scaled_beyond_any_scan_is_refused(cli, tmp_path, sphere, ref):
    huge = sphere.copy().apply_scale(1e30)  # Dice 1.0 and exit 0 before
    path = tmp_path / "huge.stl"
    huge.export(path)
    _one_error_line(cli("compare", path, ref), str(path), "mm from the origin", "scale")


def test_a_mesh_with_holes_is_refused_unless_allow_open(cli, tmp_path, sphere, ref):
    holed = sphere.copy()
    holed.update_faces(np.arange(len(holed.faces)) >= 4)
    path = tmp_path / "holed.stl"
    holed.export(path)
    _one_error_line(cli("compare", path, ref), str(path), "not watertight", "--allow-open")

    result = cli("compare", path, ref, "--allow-open", "--json", "-")
    assert result.exit_code == 0, result.output
    assert "not watertight" in result.stderr  # the warning stays
    assert '"watertight": false' in result.stdout


def test_check_surface_accepts_a_closed_mesh_and_refuses_a_point(sphere):
    compare_module.check_surface(sphere, "closed.stl")  # no error
    flat = trimesh.Trimesh([[0, 0, 0]] * 3, [[0, 1, 2]], process=False)
    with pytest.raises(InputError, match="single point"):
        compare_module.check_surface(flat, "point.stl", allow_open=True)


def test_a_dice_grid_beyond_the_cell_cap_is_refused_with_a_voxels_that_fits(cli, sphere, ref):
    line = _one_error_line(cli("compare", ref, ref, "--voxels", 4000), "--voxels")
    fit = int(line.split("--voxels ")[1].split()[0])
    assert 8 <= fit < 4000
    _, _, shape = compare_module._dice_grid(sphere, sphere, fit)  # the advice fits
    assert int(np.prod(shape)) <= compare_module.MAX_CELLS


# ---- item 9: the sample count is bounded before anything is allocated ----------------------


def test_a_tiny_sample_spacing_is_refused_before_sampling(cli, monkeypatch, sphere, ref):
    sampled = []
    real = compare_module.surface_samples

    def spy(mesh, spacing):
        sampled.append(spacing)
        if spacing < 1e-3:
            raise AssertionError("sampled at the refused spacing (gigabytes)")
        return real(mesh, spacing)

    monkeypatch.setattr(compare_module, "surface_samples", spy)
    line = _one_error_line(cli("compare", ref, ref, "--sample-spacing", "1e-4"), "--sample-spacing")
    assert sampled == []
    workable = float(line.split("--sample-spacing ")[1].split()[0])
    edges = compare_module._longest_edges(sphere)
    cap = compare_module._sample_cap(edges)
    assert compare_module._sample_count(edges, workable) <= cap  # the advice works
    assert compare_module._sample_count(edges, workable / 1.2) > cap  # and is not far off


def test_the_default_spacing_of_a_fine_mesh_stays_within_the_sample_cap():
    fine = trimesh.creation.icosphere(subdivisions=6, radius=10.0)
    spacing = compare_module._sample_spacing({"new": fine, "ref": fine}, None)
    edges = compare_module._longest_edges(fine)
    assert spacing > 0.25 * float(np.mean(fine.edges_unique_length))  # coarsened
    assert compare_module._sample_count(edges, spacing) <= compare_module.MAX_SAMPLES


# ---- item 15: corrupt mesh files are one clear line ------------------------------------------


def _binary_stl(sphere: trimesh.Trimesh, tmp_path: Path, name: str) -> bytes:
    path = tmp_path / name
    sphere.export(path)
    return path.read_bytes()


@pytest.mark.parametrize(
    "damage",
    [
        lambda data: data[:80] + struct.pack("<I", 10**8) + data[84:],  # a false count
        lambda data: data[: len(data) // 2],  # truncated
        lambda data: data[:40],  # shorter than the header
    ],
    ids=["false-count", "truncated", "short"],
)
@pytest.mark.parametrize("command", ["compare", "preview"])
def test_a_corrupt_stl_is_one_line_naming_the_file(cli, tmp_path, sphere, ref, damage, command):
    path = tmp_path / "corrupt.stl"
    path.write_bytes(damage(_binary_stl(sphere, tmp_path, "good.stl")))
    args = (path, ref) if command == "compare" else (path, "-o", tmp_path / "v.png")
    line = _one_error_line(cli(command, *args), str(path), "STL")
    assert "module" not in line and "charset" not in line


def test_a_binary_obj_is_one_line_naming_the_file(cli, tmp_path, ref):
    path = tmp_path / "binary.obj"
    path.write_bytes(bytes(range(256)) * 8)  # not UTF-8: trimesh wanted charset_normalizer
    line = _one_error_line(cli("compare", path, ref), str(path), "OBJ", "corrupt")
    assert "module" not in line


def test_stl_files_that_are_valid_still_load(tmp_path, sphere):
    data = _binary_stl(sphere, tmp_path, "good.stl")
    solid_header = tmp_path / "solid_header.stl"  # binary, with a header saying "solid"
    solid_header.write_bytes(b"solid made by some exporter".ljust(80) + data[80:])
    ascii_stl = tmp_path / "ascii.stl"
    ascii_stl.write_bytes(trimesh.exchange.stl.export_stl_ascii(sphere).encode())
    for path in (solid_header, ascii_stl):
        mesh = load_mesh(path)
        assert len(mesh.faces) == len(sphere.faces)
        assert mesh.is_watertight


# ---- item 15: other libraries' warnings only with -v ----------------------------------------


def _noisy_library() -> None:
    warnings.warn("raw library warning", RuntimeWarning, stacklevel=1)
    logging.getLogger("trimesh").warning("raw library log record")


#: guarded() over a library that warns and logs, in a fresh process (pytest catches both)
NOISY = """
import logging, sys, warnings
from fracrecon.runtime import guarded

def noisy():
    warnings.warn("raw library warning", RuntimeWarning)
    logging.getLogger("trimesh").warning("raw library log record")

mode = sys.argv[1]
guarded(noisy, write=print, verbose=mode == "verbose", debug=mode == "debug")
"""


def _guarded_noisy(mode: str) -> tuple[list[str], str]:
    """(the lines guarded wrote, raw stderr) in ``mode``."""
    done = subprocess.run(
        [sys.executable, "-c", NOISY, mode], capture_output=True, text=True, env=_env(), timeout=60
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines(), done.stderr


def test_library_warnings_are_relayed_only_when_verbose():
    lines, err = _guarded_noisy("normal")
    assert (lines, err) == ([], "")

    lines, err = _guarded_noisy("verbose")
    assert err == ""  # nothing raw on stderr
    assert len(lines) == 2, lines
    assert lines[0].startswith("info: RuntimeWarning: raw library warning (")
    assert lines[1] == "info: trimesh warning: raw library log record"


def test_library_warnings_are_left_raw_with_debug():
    lines, err = _guarded_noisy("debug")
    assert lines == []
    assert "RuntimeWarning: raw library warning" in err
    assert "raw library log record" in err


def test_compare_prints_only_its_own_lines(cli, monkeypatch, ref):
    real = compare_module.load_surface

    def noisy(path, **kwargs):
        _noisy_library()
        return real(path, **kwargs)

    monkeypatch.setattr(compare_module, "load_surface", noisy)
    result = cli("compare", ref, ref)
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    assert result.stdout.startswith("volume ")

    verbose = cli("compare", ref, ref, "-v")
    assert verbose.exit_code == 0, verbose.output
    assert "info: RuntimeWarning: raw library warning" in verbose.stderr


# ---- issue 14: meshes far apart: fast, and stopped by signals -------------------------------


def _command(*args) -> list[str]:
    return [sys.executable, "-m", "fracrecon.cli", *[str(a) for a in args]]


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_meshes_200_mm_apart_compare_within_seconds(tmp_path):
    near = trimesh.creation.icosphere(subdivisions=5, radius=10.0)
    far = near.copy().apply_translation([200.0, 0.0, 0.0])
    near.export(tmp_path / "near.stl")
    far.export(tmp_path / "far.stl")
    done = subprocess.run(
        _command("compare", tmp_path / "far.stl", tmp_path / "near.stl", "--json", "-"),
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=_env(),
        timeout=30,  # minutes before
    )
    assert done.returncode == 0, done.stderr
    import json

    report = json.loads(done.stdout)
    # two spheres shifted by 200 mm: the exact Hausdorff distance is the shift
    assert report["hausdorff"] == pytest.approx(200.0, abs=0.01 * 200 + report["sample_spacing"])
    assert report["dice"] == 0.0


@pytest.fixture(scope="module")
def far_apart(tmp_path_factory) -> tuple[Path, Path]:
    """Two fine spheres 200 mm apart: a comparison of several CPU seconds."""
    folder = tmp_path_factory.mktemp("far")
    near = trimesh.creation.icosphere(subdivisions=6, radius=10.0)
    near.export(folder / "near.stl")
    near.apply_translation([200.0, 0.0, 0.0]).export(folder / "far.stl")
    return folder / "far.stl", folder / "near.stl"


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_a_far_comparison_at_once(far_apart, signum, code):
    proc = subprocess.Popen(
        _command("compare", *far_apart, "-v"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
        env=_env(),
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        seen, deadline = b"", time.monotonic() + 60
        while b"sample spacing" not in seen:  # logged just before the sampling
            assert proc.poll() is None and time.monotonic() < deadline, seen
            if select.select([proc.stderr], [], [], 0.05)[0]:
                seen += os.read(proc.stderr.fileno(), 4096)
        start = _cpu_seconds(proc.pid)
        while _cpu_seconds(proc.pid) < start + 0.5:  # well into sampling and distances
            assert proc.poll() is None, seen
            time.sleep(0.02)
        proc.send_signal(signum)
        sent = time.monotonic()
        _, err = proc.communicate(timeout=10)
        waited = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == code, err
    assert waited < 2.0, waited
    last = err.decode().strip().splitlines()[-1]
    assert last.startswith(("terminated (SIGTERM)", "interrupted (Ctrl-C)")), err
    assert b"Traceback" not in err


def test_compare_json_onto_one_of_its_inputs_is_refused_even_with_force(cli, tmp_path, ref):
    other = tmp_path / "other.stl"
    other.write_bytes(ref.read_bytes())
    before = ref.read_bytes()
    result = cli("compare", other, ref, "--json", ref, "--force")
    _one_error_line(result, "--json")
    assert ref.read_bytes() == before  # the input is intact
