"""``fracrecon run -o -`` (a mesh to stdout) and ``python -m fracrecon`` (issue 24, part 3)."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from fracrecon.mesh import load_mesh

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = [
    ROOT / "sample_slices" / "oblique_bottom.png",
    ROOT / "sample_slices" / "oblique_top.png",
]
FAST = ("--nh", "3", "--jobs", "1")


def _stl_triangles(data: bytes) -> int:
    """The triangle count of a binary STL, checked against its size."""
    assert len(data) >= 84
    count = int.from_bytes(data[80:84], "little")
    assert len(data) == 84 + 50 * count
    return count


def _fracrecon(*args, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fracrecon", *map(str, args)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
        **kwargs,
    )


def test_o_dash_sends_the_same_binary_stl_as_a_file(cli, tmp_path):
    to_file = cli("run", *SAMPLES, "-o", tmp_path / "x.stl", *FAST)
    assert to_file.exit_code == 0, to_file.output
    piped = cli("run", *SAMPLES, "-o", "-", *FAST)
    assert piped.exit_code == 0, piped.stderr
    data = piped.stdout_bytes
    assert data == (tmp_path / "x.stl").read_bytes()  # nothing else on stdout
    assert _stl_triangles(data) == len(load_mesh(tmp_path / "x.stl").faces)
    assert "mesh -: " in piped.stderr and "gap 0" in piped.stderr  # the lines: on stderr
    assert list(tmp_path.iterdir()) == [tmp_path / "x.stl"]


@pytest.mark.parametrize("fmt", ["obj", "ply", "vtk", "vtp"])
def test_format_chooses_what_is_sent(cli, tmp_path, fmt):
    piped = cli("run", *SAMPLES, "-o", "-", "--format", fmt, "-q", *FAST)
    assert piped.exit_code == 0, piped.stderr
    path = tmp_path / f"sent.{fmt}"
    path.write_bytes(piped.stdout_bytes)
    assert cli("run", *SAMPLES, "-o", tmp_path / "x.stl", "-q", *FAST).exit_code == 0
    assert len(load_mesh(path).faces) == len(load_mesh(tmp_path / "x.stl").faces)


def test_the_json_report_names_stdout(cli, tmp_path):
    piped = cli("run", *SAMPLES, "-o", "-", "--json", tmp_path / "r.json", "-q", *FAST)
    assert piped.exit_code == 0, piped.stderr
    assert '"output": "-"' in (tmp_path / "r.json").read_text()
    _stl_triangles(piped.stdout_bytes)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("-o", "-", "--json", "-"), "both want stdout"),
        (("-o", "-", "--label", "each"), "one mesh"),
        (("-o", "{tmp}/x.stl", "--format", "obj"), "--format is the mesh type of -o -"),
    ],
    ids=["json-dash", "label-each", "format-with-a-file"],
)
def test_conflicts_are_usage_errors(cli, tmp_path, args, words):
    result = cli("run", *SAMPLES, *[a.format(tmp=tmp_path) for a in args], *FAST)
    assert result.exit_code == 2 and words in result.stderr, result.output
    assert result.stdout_bytes == b"" and not list(tmp_path.iterdir())


def test_a_failed_run_sends_nothing(cli, tmp_path):
    result = cli("run", tmp_path / "missing.png", SAMPLES[1], "-o", "-", *FAST)
    assert result.exit_code == 1 and result.stdout_bytes == b""
    assert result.stderr.startswith("error: ") and len(result.stderr.strip().splitlines()) == 1


def test_a_shell_pipe_gets_a_binary_stl(tmp_path):
    """``fracrecon run a.png b.png -o - | wc -c``, as the issue's acceptance says."""
    command = " ".join(
        shlex.quote(str(a)) for a in [sys.executable, "-m", "fracrecon", "run", *SAMPLES, "-o", "-"]
    )
    counted = subprocess.run(
        f"{command} {' '.join(FAST)} -q | wc -c",
        shell=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    size = int(counted.stdout.strip())
    done = _fracrecon("run", *SAMPLES, "-o", "-", *FAST, capture_output=True)
    assert done.returncode == 0, done.stderr
    assert size == len(done.stdout) > 84
    assert _fracrecon("run", *SAMPLES, "-o", tmp_path / "x.stl", *FAST).returncode == 0
    assert _stl_triangles(done.stdout) == _stl_triangles((tmp_path / "x.stl").read_bytes())


def test_a_terminal_stdout_is_refused(tmp_path):
    pty = pytest.importorskip("pty")
    leader, follower = pty.openpty()
    try:
        done = _fracrecon(
            "run", *SAMPLES, "-o", "-", *FAST, stdout=follower, stderr=subprocess.PIPE
        )
    finally:
        os.close(follower)
        os.close(leader)
    assert done.returncode == 2
    assert b"which is a terminal here" in done.stderr and b"Traceback" not in done.stderr


def test_a_closed_pipe_is_one_line(tmp_path):
    child = subprocess.Popen(
        [sys.executable, "-m", "fracrecon", "run", *map(str, SAMPLES), "-o", "-", "-q", *FAST],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    child.stdout.close()  # before the mesh is made: its write finds no reader
    stderr = child.stderr.read().decode()
    assert child.wait(timeout=120) == 1
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: cannot write the mesh to stdout")


def test_python_dash_m_fracrecon():
    done = _fracrecon("--version", capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("fracrecon, version ")
    helped = _fracrecon("run", "--help", capture_output=True, text=True)
    assert helped.returncode == 0 and helped.stdout.startswith("Usage: fracrecon run ")
