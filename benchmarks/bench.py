"""fracrecon benchmarks: step cost over the FFT floor, a CT-like series, scaling.

Not part of the test run. From the repository root, with fracrecon installed::

    python benchmarks/bench.py                  # all three tables (about 15 minutes)
    python benchmarks/bench.py --quick          # smaller series, fewer repeats
    python benchmarks/bench.py --json out.json  # also write the numbers
    python benchmarks/bench.py --only step      # one table: step, series, scaling
    python benchmarks/bench.py --only stages    # the 40-slice run split by stage

Times are medians of repeats measured in this one process (or its children), so the
ratios are comparable even on a noisy machine; absolute times are this machine's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from unittest import mock

import numpy as np
import scipy.fft

#: the checkout this file is in: measured in this process and in the child processes
#: (before the installed copy of fracrecon, which may be an older one)
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fracrecon import solver  # noqa: E402
from fracrecon.solver import SolverParameters, box_planes, solve_gap  # noqa: E402

# ----------------------------------------------------------------------------- helpers


def _duration(seconds: float) -> str:
    """``seconds`` as a reader says them: seconds below two minutes, else minutes."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return float(np.median(times))


def disk_pair(n: int, radius_cells: float, shift_cells: float) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.indices((n, n), dtype=float)
    c = (n - 1) / 2
    bottom = np.hypot(x - c + shift_cells / 2, y - c) < radius_cells
    top = np.hypot(x - c - shift_cells / 2, y - c) < radius_cells
    return np.where(bottom, 1.0, -1.0), np.where(top, 1.0, -1.0)


def table(headers: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + " --- |" * len(headers)]
    out += ["| " + " | ".join(str(v) for v in row) + " |" for row in rows]
    return "\n".join(out)


# ----------------------------------------------------------------- 1. step over floor


def bench_step(quick: bool) -> dict:
    """Solver time per step / time of the three real FFTs of the same box."""
    records = []
    cases = [
        ("paper 64^3 box", 64, 64, 10),
        ("512x512 gap", 512, box_planes(10), 10),
        ("128x128 gap, nh 4 (a cropped CT gap)", 128, box_planes(4), 4),
    ]
    for label, n, nz, nh in cases:
        for dtype in ("float64", "float32"):
            steps = 200 if n <= 128 else (10 if quick else 25)
            repeats = 3 if quick else 9
            shape = (nz, n, n)
            rng = np.random.default_rng(0)
            field = rng.uniform(-1, 1, shape).astype(dtype)
            spectrum = scipy.fft.rfftn(field)

            def floor(field=field, spectrum=spectrum, shape=shape):
                scipy.fft.rfftn(field, workers=1)
                scipy.fft.rfftn(field, workers=1)
                scipy.fft.irfftn(spectrum, s=shape, workers=1)

            floor()  # plan caches warm
            bottom, top = disk_pair(n, 0.2 * n, 0.2 * n)
            # per step: the difference of a long and a short solve, so the set-up (symbols,
            # start, allocation) cancels
            # (s = 1 evolves slowly enough that no stopping test ends either solve early)
            short = SolverParameters(s=1.0, nh=nh, nz=nz, dtype=dtype, tol=0.0, max_iter=steps)
            long = replace(short, max_iter=2 * steps)
            per_step = []
            floors = []
            for _ in range(repeats):  # interleave, so load changes hit both alike
                floors.append(median_time(floor, 3))
                # no float32 rounding floor either: every solve runs its max_iter steps
                with mock.patch.object(solver, "FLOAT32_FLOOR", 0.0):
                    r_short = solve_gap(bottom, top, short, workers=1).report
                    r_long = solve_gap(bottom, top, long, workers=1).report
                assert (r_short.iterations, r_long.iterations) == (steps, 2 * steps)
                t_short, t_long = r_short.wall_time, r_long.wall_time
                per_step.append((t_long - t_short) / steps)
            step_t, floor_t = float(np.median(per_step)), float(np.median(floors))
            records.append(
                {
                    "case": label,
                    "box": list(shape),
                    "dtype": dtype,
                    "floor_ms": 1e3 * floor_t,
                    "step_ms": 1e3 * step_t,
                    "ratio": step_t / floor_t,
                }
            )
            print(f"  step {label} {dtype}: {records[-1]['ratio']:.2f}x", file=sys.stderr)
    rows = [
        [
            r["case"],
            "x".join(map(str, r["box"])),
            r["dtype"],
            f"{r['floor_ms']:.2f}",
            f"{r['step_ms']:.2f}",
            f"{r['ratio']:.2f}",
        ]
        for r in records
    ]
    text = table(
        ["case", "box (nz x ny x nx)", "dtype", "3 FFTs ms", "solver step ms", "step / floor"],
        rows,
    )
    return {"records": records, "table": text}


def bench_fft_backends(quick: bool) -> dict:
    """scipy.fft against pyFFTW (when installed) on the boxes the solver transforms.

    FFTW_MEASURE times candidate algorithms when planning, so two runs can pick different
    plans and give results that differ in the last bits; FFTW_ESTIMATE plans are
    deterministic. Both are timed.
    """
    try:
        import pyfftw
    except ImportError:
        return {"records": [], "table": "pyFFTW is not installed here: no comparison."}
    records, rows = [], []
    for shape in ((24, 512, 512), (24, 128, 128), (64, 64, 64)):
        for dtype in ("float64", "float32"):
            field = np.random.default_rng(0).uniform(-1, 1, shape).astype(dtype)
            scipy_t = median_time(lambda field=field: scipy.fft.rfftn(field, workers=1), 7)
            record = {"box": list(shape), "dtype": dtype, "scipy_ms": 1e3 * scipy_t}
            for effort in ("FFTW_ESTIMATE", "FFTW_MEASURE"):
                plan = pyfftw.builders.rfftn(
                    pyfftw.byte_align(field.copy()), threads=1, planner_effort=effort
                )
                record[effort] = 1e3 * median_time(plan, 7)
            records.append(record)
            rows.append(
                [
                    "x".join(map(str, shape)),
                    dtype,
                    f"{record['scipy_ms']:.2f}",
                    f"{record['FFTW_ESTIMATE']:.2f}",
                    f"{record['FFTW_MEASURE']:.2f}",
                    f"{record['scipy_ms'] / record['FFTW_ESTIMATE']:.2f}",
                    f"{record['scipy_ms'] / record['FFTW_MEASURE']:.2f}",
                ]
            )
    text = table(
        [
            "box",
            "dtype",
            "scipy.fft ms",
            "FFTW ESTIMATE ms",
            "FFTW MEASURE ms",
            "speed-up ESTIMATE",
            "speed-up MEASURE",
        ],
        rows,
    )
    return {"records": records, "table": text}


# ------------------------------------------------------------------------ 2. series


def write_phantom_series(folder: Path, slices: int, n: int, *, empty_ends: int = 0) -> None:
    """A CT-like DICOM series: air, a body ellipse of soft tissue, an organ (about 15% of
    the slice width) whose section grows, moves and changes shape along the series, in
    HU with noise, written with shuffled file names. The first and last ``empty_ends``
    slices hold no organ (the shape ends inside the series); the other slices are the
    same whatever ``empty_ends``."""
    import pydicom
    from pydicom.data import get_testdata_file
    from pydicom.uid import generate_uid

    template = pydicom.dcmread(get_testdata_file("CT_small.dcm"))
    series = generate_uid()
    rng = np.random.default_rng(7)
    y, x = np.indices((n, n), dtype=float)
    spacing, gap = 0.7, 2.5
    order = rng.permutation(slices)
    for file_no, k in enumerate(order):
        t = k / max(slices - 1, 1)
        hu = np.full((n, n), -1000.0)
        body = ((x - n / 2) / (0.42 * n)) ** 2 + ((y - n / 2) / (0.33 * n)) ** 2 < 1
        hu[body] = 40.0
        radius = 0.075 * n * (0.55 + 0.45 * np.sin(np.pi * t))  # diameter up to 15% of n
        cx, cy = n * (0.45 + 0.1 * t), n * (0.5 - 0.05 * t)
        organ = ((x - cx) / radius) ** 2 + ((y - cy) / (0.8 * radius)) ** 2 < 1
        if empty_ends <= k < slices - empty_ends:
            hu[organ] = 180.0
        hu += rng.normal(0, 10, hu.shape)
        raw = np.clip(np.round(hu + 1024), 0, 4095).astype(np.uint16)
        ds = template.copy()
        ds.Rows, ds.Columns = n, n
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.PixelData = raw.tobytes()
        ds.RescaleSlope, ds.RescaleIntercept = 1, -1024
        ds.PixelSpacing = [spacing, spacing]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [-n * spacing / 2, -n * spacing / 2, k * gap]
        ds.SliceLocation = k * gap
        ds.InstanceNumber = file_no + 1
        ds.SeriesInstanceUID = series
        ds.SOPInstanceUID = generate_uid()
        ds.save_as(folder / f"im{file_no:04d}.dcm")


def _tree_pids(pid: int) -> list[int]:
    """A process and all its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    pids, todo = [], [pid]
    while todo:
        p = todo.pop()
        pids.append(p)
        todo.extend(children.get(p, []))
    return pids


def _tree_memory(pid: int) -> tuple[int, int]:
    """(RSS, PSS) bytes summed over a process tree. RSS counts pages shared between the
    processes (the libraries of the worker processes) once per process; PSS splits them."""
    rss = pss = 0
    for p in _tree_pids(pid):
        try:
            with open(f"/proc/{p}/smaps_rollup") as fh:
                for line in fh:
                    if line.startswith("Rss:"):
                        rss += int(line.split()[1]) * 1024
                    elif line.startswith("Pss:"):
                        pss += int(line.split()[1]) * 1024
        except (OSError, ValueError):
            pass
    return rss, pss


def run_measured(args: list[str]) -> dict:
    """Run a command; wall time and peak RSS and PSS of its process tree (sampled 20 Hz)."""
    started = time.perf_counter()
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak_rss = peak_pss = 0
    while proc.poll() is None:
        rss, pss = _tree_memory(proc.pid)
        peak_rss, peak_pss = max(peak_rss, rss), max(peak_pss, pss)
        time.sleep(0.05)
    out, err = proc.communicate()
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}): {err.strip()}")
    return {
        "wall_s": wall,
        "peak_rss_mib": peak_rss / 2**20,
        "peak_pss_mib": peak_pss / 2**20,
        "report": json.loads(out),
    }


def _mesh_difference(path_a: str, path_b: str) -> dict:
    """Relative volume difference and symmetric max vertex distance (mm) of two meshes."""
    import trimesh
    from scipy.spatial import cKDTree

    a, b = trimesh.load(path_a, force="mesh"), trimesh.load(path_b, force="mesh")
    distance = max(
        cKDTree(b.vertices).query(a.vertices)[0].max(),
        cKDTree(a.vertices).query(b.vertices)[0].max(),
    )
    return {"volume_rel": float(b.volume / a.volume - 1), "max_vertex_mm": float(distance)}


def bench_series(quick: bool) -> dict:
    slices, n = (10, 256) if quick else (40, 512)
    fracrecon = [sys.executable, "-m", "fracrecon.cli"]
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "series"
        folder.mkdir()
        write_phantom_series(folder, slices, n)
        options = ["--threshold", "110", "--json", "-", "-q", "--force"]
        base = [*fracrecon, "run", str(folder), *options]
        runs = [
            ("fch, cropped", ["--jobs", "1"]),
            ("fch, cropped", ["--jobs", "2"]),
            ("fch, cropped, float64", ["--jobs", "2", "--dtype", "float64"]),
            (
                "fch, cropped, with --volume",
                ["--jobs", "1", "--volume", str(Path(tmp) / "v.nii.gz")],
            ),
            ("fch, the paper's scheme", ["--jobs", "1", "--preset", "paper"]),
            ("fch, Anderson", ["--jobs", "1", "--iteration", "anderson"]),
            ("sdf baseline", ["--method", "sdf", "--jobs", "1"]),
        ]
        try:
            import itk  # noqa: F401

            runs.append(("ITK mci", ["--method", "mci", "--jobs", "1"]))
        except ImportError:
            print("  ITK not installed: no mci row", file=sys.stderr)
        meshes = []
        for number, (label, extra) in enumerate(runs):
            out = str(Path(tmp) / f"out{number}.stl")
            meshes.append(out)
            result = run_measured([*base, *extra, "-o", out])
            res = result["report"]["results"][0]
            iterations = [g["iterations"] for g in res["gaps"]]
            records.append(
                {
                    "run": label,
                    "options": extra,
                    "wall_s": result["wall_s"],
                    "peak_rss_mib": result["peak_rss_mib"],
                    "peak_pss_mib": result["peak_pss_mib"],
                    "gaps": len(iterations),
                    "iterations_median": float(np.median(iterations)),
                    "window": res["window"],
                    "bodies": res["mesh"]["bodies"],
                    "watertight": res["mesh"]["watertight"],
                    "volume_mm3": res["mesh"]["volume"],
                    "nh": result["report"]["parameters"]["nh"],
                }
            )
            print(f"  series {label} {extra}: {result['wall_s']:.1f} s", file=sys.stderr)
        has_mci = any(r[0] == "ITK mci" for r in runs)
        warm = _warm_seconds(folder, records[0]["nh"], has_mci)
        mci_warm = warm.get("mci")
        float32 = _mesh_difference(meshes[1], meshes[2])  # jobs 2: float32 (default) vs float64
        print(f"  float32 vs float64: {float32}", file=sys.stderr)
        # uncropped, jobs 1: too slow for the whole series; solve the first gaps
        sub = 1 if quick else 2
        sub_folder = Path(tmp) / "sub"
        sub_folder.mkdir()
        import pydicom

        kept = sorted(
            folder.iterdir(), key=lambda p: float(pydicom.dcmread(p).ImagePositionPatient[2])
        )
        middle = slices // 2 - sub // 2
        for p in kept[middle : middle + sub + 1]:
            (sub_folder / p.name).write_bytes(p.read_bytes())
        uncropped = {}
        for label, extra in (("cropped", []), ("uncropped", ["--no-crop"])):
            out = str(Path(tmp) / "sub.stl")
            result = run_measured(
                [*fracrecon, "run", str(sub_folder), *options, "--jobs", "1", *extra, "-o", out]
            )
            gaps = result["report"]["results"][0]["gaps"]
            uncropped[label] = {
                "gap_seconds": [g["wall_time"] for g in gaps],
                "iterations": [g["iterations"] for g in gaps],
                "box": [g["box_shape"] for g in gaps],
            }
            print(
                f"  {sub} gaps {label}: {sum(uncropped[label]['gap_seconds']):.1f} s",
                file=sys.stderr,
            )
    full = records[0]
    per_gap_uncropped = float(np.mean(uncropped["uncropped"]["gap_seconds"]))
    per_gap_cropped = float(np.mean(uncropped["cropped"]["gap_seconds"]))
    estimate_uncropped = per_gap_uncropped * full["gaps"]
    rows = [
        [
            r["run"],
            " ".join(Path(o).name if os.sep in o else o for o in r["options"]),
            f"{r['wall_s']:.1f}",
            f"{r['peak_rss_mib']:.0f}",
            f"{r['peak_pss_mib']:.0f}",
            f"{r['iterations_median']:.0f}",
            "x".join(
                str(v) for v in (r["window"][1] - r["window"][0], r["window"][3] - r["window"][2])
            ),
            r["bodies"],
            f"{full['wall_s'] / r['wall_s']:.2f}",
        ]
        for r in records
    ]
    text = table(
        [
            "run",
            "options",
            "wall s",
            "peak RSS MiB",
            "peak PSS MiB",
            "median iterations",
            "window",
            "bodies",
            "speed vs fch jobs 1",
        ],
        rows,
    )
    text += (
        f"\n\nUncropped, `--jobs 1`, on {sub} middle gaps of the same series: "
        f"{per_gap_uncropped:.1f} s per gap (box {uncropped['uncropped']['box'][0]}, "
        f"iterations {uncropped['uncropped']['iterations']}), against {per_gap_cropped:.2f} s "
        f"per gap cropped (box {uncropped['cropped']['box'][0]}, iterations "
        f"{uncropped['cropped']['iterations']}): {per_gap_uncropped / per_gap_cropped:.0f}x per "
        f"gap. The whole {full['gaps']}-gap series uncropped would take about "
        f"{_duration(estimate_uncropped)} (extrapolated from those gaps), "
        f"{estimate_uncropped / full['wall_s']:.0f}x the cropped `--jobs 1` run and "
        f"{estimate_uncropped / records[1]['wall_s']:.0f}x the cropped `--jobs 2` run."
    )
    text += (
        f"\n\nfloat32 (the default) against float64 (both `--jobs 2`): enclosed volume "
        f"{100 * float32['volume_rel']:+.3f}%, largest distance from a vertex of one mesh to "
        f"the other's vertices {float32['max_vertex_mm']:.3f} mm (pixels are 0.7 mm)."
    )
    if mci_warm is not None:
        text += (
            f"\n\nITK mci warm (its second call in one process, so the one-off import of ITK "
            f"is excluded; interpolation and stitching on the same output grid, no reading or "
            f"meshing): {mci_warm:.2f} s, against {full['wall_s']:.1f} s for the whole fch run "
            f"with `--jobs 1` and {records[1]['wall_s']:.1f} s with `--jobs 2`. The same call "
            f"for fch, warm, with the default settings: {warm['fch']:.2f} s in this process "
            f"(`jobs=1`, {warm['fch'] / mci_warm:.0f}x ITK's) and {warm['fch_jobs2']:.2f} s "
            f"with 2 worker processes ({warm['fch_jobs2'] / mci_warm:.0f}x)."
        )
    return {
        "mci_warm_s": mci_warm,
        "warm_s": warm,
        "float32_vs_float64": float32,
        "slices": slices,
        "size": n,
        "records": records,
        "uncropped_subset": uncropped,
        "uncropped_estimate_s": estimate_uncropped,
        "table": text,
    }


def _warm_seconds(folder: Path, nh: int, with_mci: bool) -> dict:
    """Seconds of the interpolation and stitching of the series alone (``reconstruct``),
    warm: the second of two calls in this process (the first loads ITK), on the grid the
    default fch run used (``nh``): ITK's contour interpolation (``mci``, when ITK is
    here), and fch with the command's default settings, in this process and with two
    worker processes (the pool started inside the call, as the command does)."""
    from fracrecon.io import read_stack
    from fracrecon.pipeline import reconstruct
    from fracrecon.presets import DEFAULTS, solver_values
    from fracrecon.segment import Segmentation, segment_to_mask_stack

    masks, _ = segment_to_mask_stack(read_stack([folder]), Segmentation(threshold=110))
    fch = SolverParameters(**solver_values(DEFAULTS, nh))
    calls = {
        "fch": lambda: reconstruct(masks, fch, jobs=1),
        "fch_jobs2": lambda: reconstruct(masks, fch, jobs=2),
    }
    if with_mci:
        calls["mci"] = lambda: reconstruct(masks, SolverParameters(nh=nh), method="mci", jobs=1)
    seconds = {}
    for name, call in calls.items():
        times = []
        for _ in range(2):
            started = time.perf_counter()
            call()
            times.append(time.perf_counter() - started)
        seconds[name] = times[-1]
    return seconds


# ------------------------------------------------ 2c. where the 40-slice run's time goes

#: The child process of :func:`bench_stages`: ``fracrecon run`` itself (the click command
#: of fracrecon.cli, as ``python -m fracrecon.cli`` runs it), with the library functions
#: that the command and :func:`fracrecon.job.run_job` call wrapped in timers. Nothing in
#: the library changes; a wrapped function that the run never calls is reported missing,
#: so the split cannot silently lose a stage when the job path changes.
STAGE_DRIVER = r"""
import json, sys, time
started = time.perf_counter()
import fracrecon.cli as cli
from fracrecon import io, job, pipeline
imported = time.perf_counter()
spans = []

def timed(owner, name, stage):
    function = getattr(owner, name)

    def wrapper(*args, **kwargs):
        begin = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            spans.append((stage, begin, time.perf_counter()))

    setattr(owner, name, wrapper)

for owner, name, stage in json.loads(sys.argv[2]):
    timed({"io": io, "job": job, "cli": cli, "Reconstruction": pipeline.Reconstruction}[owner],
          name, stage)
code = 0
try:
    cli.main(args=sys.argv[3:], prog_name="fracrecon")
except SystemExit as exc:
    code = exc.code or 0
with open(sys.argv[1], "w") as fh:
    json.dump({"started": started, "imported": imported, "finished": time.perf_counter(),
               "spans": spans}, fh)
sys.exit(code)
"""

#: (where, function, stage) of every timed call, in the order the run makes them
STAGE_CALLS = [
    ("io", "read_stack", "read"),
    ("job", "segment_to_mask_stack", "segment"),
    ("job", "reconstruct", "solve"),
    ("Reconstruction", "to_mesh", "marching cubes"),
    ("job", "smooth_mesh", "smoothing"),
    ("job", "write_mesh", "write mesh"),
    ("job", "write_volume", "write volume"),
    ("job", "summarize", "summary"),
    ("cli", "_emit_json", "report"),
]


def _timed_run(cli_args: list[str], tmp: Path, *, volume: bool) -> dict:
    """One ``fracrecon run`` in a child process, split by stage (seconds from the start).

    The clock is ``time.perf_counter`` (CLOCK_MONOTONIC on Linux, one clock for every
    process), so the child's marks are comparable with the parent's launch time.
    """
    calls = [c for c in STAGE_CALLS if volume or c[2] != "write volume"]
    marks = tmp / "marks.json"
    command = [sys.executable, "-c", STAGE_DRIVER, str(marks), json.dumps(calls), *cli_args]
    launched = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, cwd=ROOT)
    ended = time.perf_counter()
    if proc.returncode != 0:
        raise RuntimeError(f"timed run failed ({proc.returncode}): {proc.stderr.strip()}")
    got = json.loads(marks.read_text())
    stages: dict[str, float] = {}
    for stage, begin, end in got["spans"]:
        stages[stage] = stages.get(stage, 0.0) + end - begin
    missing = [c[2] for c in calls if c[2] not in stages]
    if missing:
        raise RuntimeError(f"the run made no call of the stages {missing}: update STAGE_CALLS")
    spans = sorted(got["spans"], key=lambda span: span[1])
    for (inner, begin, _), (outer, _, end) in zip(spans[1:], spans[:-1], strict=True):
        if begin < end:  # a timed call inside another: its time would count twice
            raise RuntimeError(f"the stage {inner!r} runs inside {outer!r}: update STAGE_CALLS")
    first = min(begin for _, begin, _ in got["spans"])
    stages["interpreter start"] = got["started"] - launched
    stages["import fracrecon.cli"] = got["imported"] - got["started"]
    stages["options, output checks"] = first - got["imported"]
    stages["exit"] = ended - got["finished"]
    gaps = json.loads(proc.stdout)["results"][0]["gaps"]
    seconds = [g["wall_time"] for g in gaps]
    return {
        "total": ended - launched,
        "stages": stages,
        "gap_sum": float(np.sum(seconds)),
        "gap_median": float(np.median(seconds)),
        "gaps": gaps,
    }


def _plain_run(cli_args: list[str]) -> float:
    """Seconds of ``python -m fracrecon.cli ARGS`` (no timers), launch to exit."""
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "fracrecon.cli", *cli_args], capture_output=True, text=True, cwd=ROOT
    )
    if proc.returncode != 0:
        raise RuntimeError(f"fracrecon run failed ({proc.returncode}): {proc.stderr.strip()}")
    return time.perf_counter() - started


def _import_seconds(code: str, repeats: int) -> float:
    """Median seconds of ``python -c CODE``, launch to exit."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
        times.append(time.perf_counter() - started)
    return float(np.median(times))


#: rows of the stage table: (label, stages summed into it)
STAGE_ROWS = [
    ("start-up: interpreter", ["interpreter start"]),
    ("start-up: import fracrecon.cli", ["import fracrecon.cli"]),
    ("start-up: options, output checks", ["options, output checks"]),
    ("read (DICOM folder)", ["read"]),
    ("segment", ["segment"]),
    ("solve (every gap, crop windows, stitching)", ["solve"]),
    ("mesh: marching cubes (with the first import of trimesh, skimage), end caps",
     ["marching cubes"]),
    ("mesh: Taubin smoothing (150 passes)", ["smoothing"]),
    ("write STL", ["write mesh"]),
    ("write --volume (NIfTI)", ["write volume"]),
    ("mesh summary (report figures)", ["summary"]),
    ("JSON report", ["report"]),
    ("exit (interpreter teardown)", ["exit"]),
]  # fmt: skip


def bench_stages(quick: bool) -> dict:
    """The default 40-slice run (``--jobs 1``) split by stage; float32 and the end gaps."""
    slices, n = (10, 256) if quick else (40, 512)
    repeats = 1 if quick else 3
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folder = tmp / "series"
        folder.mkdir()
        write_phantom_series(folder, slices, n)
        base = ["run", str(folder), "--threshold", "110", "--force", "-o", str(tmp / "out.stl")]
        runs = {"stl": [*base, "--jobs", "1"]}
        runs["stl and volume"] = [*runs["stl"], "--volume", str(tmp / "v.nii.gz")]
        runs["stl, jobs 2"] = [*base, "--jobs", "2"]
        timed: dict[str, list[dict]] = {key: [] for key in runs}
        plain: dict[str, list[float]] = {key: [] for key in runs}
        for _ in range(repeats):  # interleaved, so load changes hit both alike
            for key, args in runs.items():
                plain[key].append(_plain_run([*args, "-q"]))
                timed[key].append(
                    _timed_run([*args, "--json", "-", "-q"], tmp, volume="volume" in key)
                )
                print(f"  stages {key}: {timed[key][-1]['total']:.1f} s", file=sys.stderr)
        imports = {
            "python -c pass": _import_seconds("pass", 5),
            "import fracrecon.cli": _import_seconds("import fracrecon.cli", 5),
            "import fracrecon.cli, trimesh, skimage.measure": _import_seconds(
                "import fracrecon.cli, trimesh, skimage.measure", 5
            ),
        }
        dtype = _float32_against_float64(folder, tmp)
        ends = _end_gaps(tmp, slices, n)
    return _stage_report(timed, plain, imports, dtype, ends, slices, n)


def _command_in_process(args: list[str]):
    """``fracrecon ARGS`` run in this process by its click command; the
    :class:`fracrecon.job.Finished` of its one job (reconstruction, mesh, report entry),
    caught on its way from :func:`fracrecon.job.run_job` to the command."""
    import fracrecon.cli as cli

    caught = []
    real = cli.run_job

    def keep(*a, **k):
        caught.append(real(*a, **k))
        return caught[-1]

    cli.run_job = keep
    try:
        code = cli.main(args=args, prog_name="fracrecon", standalone_mode=False)
    finally:
        cli.run_job = real
    if code or len(caught) != 1:
        raise RuntimeError(f"fracrecon {' '.join(args)}: exit code {code}, {len(caught)} jobs")
    return caught[0]


def _float32_against_float64(folder: Path, tmp: Path) -> dict:
    """``fracrecon run`` with ``--dtype float64`` and ``float32`` (``--jobs 1``, in this
    process): solve seconds, inside cells that differ, and the smoothed meshes' largest
    vertex distance. The default (float32) run's STL is compared with the bytes of the
    child process's (``tmp / 'out.stl'``): the same run."""
    from scipy.spatial import cKDTree

    got = {}
    for dtype in ("float64", "float32"):
        out = tmp / f"in_process_{dtype}.stl"
        args = ["run", str(folder), "--threshold", "110", "--jobs", "1", "--force", "-q"]
        finished = _command_in_process([*args, "--dtype", dtype, "-o", str(out)])
        rec = finished.reconstruction
        got[dtype] = {
            "rec": rec,
            "mesh": finished.mesh,
            "seconds": rec.wall_time,
            "volume": finished.summary.volume,
            "iterations": float(np.median([g.iterations for g in rec.gaps])),
        }
        print(f"  stages {dtype} solve: {rec.wall_time:.1f} s", file=sys.stderr)
    same = (tmp / "in_process_float32.stl").read_bytes() == (tmp / "out.stl").read_bytes()
    a, b = got["float64"], got["float32"]
    inside_a, inside_b = a["rec"].window_phase > 0, b["rec"].window_phase > 0
    va, vb = a["mesh"].vertices, b["mesh"].vertices
    distance = max(cKDTree(vb).query(va)[0].max(), cKDTree(va).query(vb)[0].max())
    return {
        "seconds": {k: v["seconds"] for k, v in got.items()},
        "iterations_median": {k: v["iterations"] for k, v in got.items()},
        "cells": int(inside_a.size),
        "inside_cells": int(inside_a.sum()),
        "inside_differ": int(np.count_nonzero(inside_a != inside_b)),
        "max_phase_difference": float(np.abs(a["rec"].window_phase - b["rec"].window_phase).max()),
        "max_vertex_mm": float(distance),
        "volume_rel": float(b["volume"] / a["volume"] - 1),
        "default_mesh_is_the_cli_stl": same,
    }


def _end_gaps(tmp: Path, slices: int, n: int) -> dict:
    """What the gaps where the shape ends cost: the series with its first and last two
    slices empty, ``--ends start`` (the default: the aligned start kept, no steps)
    against ``--ends flow``; seconds of those gaps against a gap that is solved."""
    folder = tmp / "ends"
    folder.mkdir()
    write_phantom_series(folder, slices, n, empty_ends=2 if slices > 8 else 1)
    got = {}
    for ends in ("start", "flow"):
        args = ["run", str(folder), "--threshold", "110", "--jobs", "1", "--force", "-q"]
        args += ["--ends", ends, "--json", "-", "-o", str(tmp / f"ends_{ends}.stl")]
        started = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "fracrecon.cli", *args], capture_output=True, text=True, cwd=ROOT
        )
        if proc.returncode != 0:
            raise RuntimeError(f"--ends {ends} failed: {proc.stderr.strip()}")
        got[ends] = {
            "wall_s": time.perf_counter() - started,
            "gaps": json.loads(proc.stdout)["results"][0]["gaps"],
        }
        print(f"  stages --ends {ends}: {got[ends]['wall_s']:.1f} s", file=sys.stderr)
    start, flow = got["start"]["gaps"], got["flow"]["gaps"]
    end = [i for i, g in enumerate(start) if g["stopped_by"] == "start"]
    solved = [g for i, g in enumerate(start) if i not in end and g["iterations"] > 0]
    return {
        "end_gaps": end,
        "start_seconds": [start[i]["wall_time"] for i in end],
        "flow_seconds": [flow[i]["wall_time"] for i in end],
        "flow_iterations": [flow[i]["iterations"] for i in end],
        "boxes": [start[i]["box_shape"] for i in end],
        "solved_gap_median_s": float(np.median([g["wall_time"] for g in solved])),
        "solved_gap_iterations": float(np.median([g["iterations"] for g in solved])),
        "wall_s": {k: v["wall_s"] for k, v in got.items()},
        "gap_count": len(start),
    }


def _median_run(runs: list[dict]) -> dict:
    """The run whose end-to-end time is the median (its stages add up exactly)."""
    return sorted(runs, key=lambda r: r["total"])[(len(runs) - 1) // 2]


def _stage_report(timed, plain, imports, dtype, ends, slices, n) -> dict:
    keys = list(timed)
    chosen = {key: _median_run(timed[key]) for key in keys}
    main = chosen[keys[0]]
    rows = []
    for label, names in STAGE_ROWS:
        cells = []
        for key in keys:
            have = [chosen[key]["stages"][s] for s in names if s in chosen[key]["stages"]]
            cells.append(f"{sum(have):.2f}" if have else "")
        share = sum(main["stages"].get(s, 0.0) for s in names) / main["total"]
        rows.append([label, *cells, f"{100 * share:.1f}%" if cells[0] else ""])
        if names == ["solve"]:
            for sub, field in (("sum of the gaps' own times", "gap_sum"),
                               ("median gap", "gap_median")):  # fmt: skip
                rows.append([f"  (solve: {sub})", *(f"{chosen[k][field]:.3f}" for k in keys), ""])
    between = {k: chosen[k]["total"] - sum(chosen[k]["stages"].values()) for k in keys}
    rows.append(["between the timed calls", *(f"{between[k]:.2f}" for k in keys),
                 f"{100 * between[keys[0]] / main['total']:.1f}%"])  # fmt: skip
    rows.append(["end to end, the timed run", *(f"{chosen[k]['total']:.2f}" for k in keys),
                 "100%"])  # fmt: skip
    plain_s = {k: float(np.median(plain[k])) for k in keys}
    rows.append(["end to end, `python -m fracrecon.cli` (no timers)",
                 *(f"{plain_s[k]:.2f}" for k in keys), ""])  # fmt: skip
    headers = ["stage", "s (STL)", "s (STL and --volume)", "s (STL, --jobs 2)", "share (STL)"]
    not_solve = main["total"] - main["stages"]["solve"]
    repeats = len(timed[keys[0]])
    timed_sum = sum(main["stages"].values())
    meshing_import = (
        imports["import fracrecon.cli, trimesh, skimage.measure"] - imports["import fracrecon.cli"]
    )
    two = chosen[keys[-1]]
    text = table(headers, rows)
    text += (
        f"\n\n{slices} slices of {n}x{n}, `fracrecon run DIR --threshold 110 --jobs 1` with the "
        f"default settings, {len(main['gaps'])} gaps (and the same with `--volume v.nii.gz`, "
        f"and with `--jobs 2`, where the gaps run in two worker processes, so their own times "
        f"add up to more than the solve's); for each, the run of median end-to-end "
        f"time of {repeats}, each interleaved with a run of the command without timers. The "
        f"timed stages add up to {timed_sum:.2f} s of the timed run's "
        f"{main['total']:.2f} s and to {100 * timed_sum / plain_s[keys[0]]:.0f}% "
        f"of the command's own {plain_s[keys[0]]:.2f} s. Outside the solve: "
        f"{not_solve:.2f} s ({100 * not_solve / main['total']:.0f}%) with `--jobs 1`, "
        f"{two['total'] - two['stages']['solve']:.2f} s of {two['total']:.2f} s with `--jobs 2`."
    )
    text += (
        f"\n\nStart-up alone (launch to exit, median of 5): `python -c pass` "
        f"{imports['python -c pass']:.2f} s, `import fracrecon.cli` "
        f"{imports['import fracrecon.cli']:.2f} s, with trimesh and skimage.measure (which "
        f"meshing imports) {imports['import fracrecon.cli, trimesh, skimage.measure']:.2f} s: "
        f"about {meshing_import:.2f} s of the marching-cubes row is that import."
    )
    d = dtype
    t64, t32 = d["seconds"]["float64"], d["seconds"]["float32"]
    text += (
        f"\n\nfloat32 against float64: `fracrecon run` of this series with `--dtype float32` "
        f"and `float64` in one process (`--jobs 1`; the float32 STL, the default's, is byte "
        f"for byte the child process's: {d['default_mesh_is_the_cli_stl']}): solve {t64:.2f} s "
        f"against {t32:.2f} s ({t64 / t32:.2f}x), "
        f"median iterations {d['iterations_median']['float64']:.0f} against "
        f"{d['iterations_median']['float32']:.0f}; {d['inside_differ']} of "
        f"{d['inside_cells']} inside cells ({d['cells']} cells) change side, largest phase "
        f"difference {d['max_phase_difference']:.1e}; the smoothed meshes: largest distance "
        f"from a vertex of one to the other's vertices {d['max_vertex_mm']:.1e} mm, enclosed "
        f"volume {100 * d['volume_rel']:+.1e}%."
    )
    e = ends
    start_s = ", ".join(f"{s:.3f}" for s in e["start_seconds"])
    flow_s = ", ".join(f"{s:.3f}" for s in e["flow_seconds"])
    text += (
        f"\n\nGaps where the shape ends: the same series with its first and last slices "
        f"empty ({e['gap_count']} gaps, end gaps {e['end_gaps']}, boxes {e['boxes']}). With "
        f"`--ends start` (the default) they take {start_s} s "
        f"(no steps: crop, slice profiles, the aligned start and the box's symbols); with "
        f"`--ends flow` {flow_s} s "
        f"({e['flow_iterations']} iterations); a solved middle gap takes "
        f"{e['solved_gap_median_s']:.3f} s (median, {e['solved_gap_iterations']:.0f} iterations). "
        f"Whole run {e['wall_s']['start']:.1f} s with `--ends start`, "
        f"{e['wall_s']['flow']:.1f} s with `--ends flow`."
    )
    records = {k: {"total": chosen[k]["total"], "stages": chosen[k]["stages"],
                   "gap_sum": chosen[k]["gap_sum"], "gap_median": chosen[k]["gap_median"],
                   "plain_s": plain_s[k], "all_totals": [r["total"] for r in timed[k]],
                   "all_plain": plain[k]} for k in keys}  # fmt: skip
    return {"runs": records, "imports": imports, "float32": dtype, "ends": ends, "table": text}


# ------------------------------------------------------- 2b. memory against length


def _stage_peaks(folder: Path) -> list[list]:
    """tracemalloc peak of each stage of `fracrecon run` (as the CLI does it, jobs 1)."""
    import tracemalloc

    from fracrecon.io import read_stack
    from fracrecon.mesh import summarize, write_mesh
    from fracrecon.pipeline import reconstruct
    from fracrecon.segment import Segmentation, segment_to_mask_stack

    rows = []
    tracemalloc.start()

    def mark(stage: str) -> None:
        current, peak = tracemalloc.get_traced_memory()
        rows.append([stage, f"{peak / 2**20:.0f}", f"{current / 2**20:.0f}"])
        tracemalloc.reset_peak()

    try:
        stack = read_stack([folder])
        mark("read (float32 HU)")
        stack, _ = segment_to_mask_stack(stack, Segmentation(threshold=110))
        mark("segment (pixels dropped, mask kept)")
        rec = reconstruct(stack, jobs=1)
        mark("solve and stitch")
        mesh = rec.to_mesh()
        mark("marching cubes")
        with tempfile.TemporaryDirectory() as tmp:
            write_mesh(mesh, Path(tmp) / "a.stl")
        mark("write STL")
        summarize(mesh)
        mark("summary")
    finally:
        tracemalloc.stop()
    return rows


def bench_memory(quick: bool) -> dict:
    """Peak memory of `fracrecon run` against the number of slices, jobs 1 and 2."""
    lengths, n = ((5, 10, 20), 256) if quick else ((10, 20, 40, 80), 512)
    fracrecon = [sys.executable, "-m", "fracrecon.cli"]
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        for slices in lengths:
            folder = Path(tmp) / f"series{slices}"
            folder.mkdir()
            write_phantom_series(folder, slices, n)
            for jobs in (1, 2):
                result = run_measured(
                    [
                        *fracrecon,
                        "run",
                        str(folder),
                        "--threshold",
                        "110",
                        "--json",
                        "-",
                        "-q",
                        "--force",
                    ]
                    + ["--jobs", str(jobs), "-o", str(Path(tmp) / "out.stl")]
                )
                res = result["report"]["results"][0]
                records.append(
                    {
                        "slices": slices,
                        "jobs": jobs,
                        "wall_s": result["wall_s"],
                        "peak_rss_mib": result["peak_rss_mib"],
                        "peak_pss_mib": result["peak_pss_mib"],
                        "faces": res["mesh"]["faces"],
                    }
                )
                print(
                    f"  memory {slices} slices jobs {jobs}: {result['peak_rss_mib']:.0f} MiB",
                    file=sys.stderr,
                )
            (Path(tmp) / "out.stl").unlink()
        stages = _stage_peaks(Path(tmp) / f"series{lengths[-2]}")
    rows = [
        [
            r["slices"],
            r["jobs"],
            f"{r['wall_s']:.1f}",
            f"{r['peak_rss_mib']:.0f}",
            f"{r['peak_pss_mib']:.0f}",
            r["faces"],
        ]
        for r in records
    ]
    text = table(["slices", "jobs", "wall s", "peak RSS MiB", "peak PSS MiB", "faces"], rows)
    slopes = {}
    for jobs in (1, 2):
        a, b = (r for r in records if r["jobs"] == jobs and r["slices"] in lengths[-2:])
        slopes[jobs] = (b["peak_pss_mib"] - a["peak_pss_mib"]) / (b["slices"] - a["slices"])
    text += (
        f"\n\nGrowth from {lengths[-2]} to {lengths[-1]} slices ({n}x{n}): "
        f"{slopes[1]:.2f} MiB of PSS per slice with `--jobs 1`, {slopes[2]:.2f} with "
        "`--jobs 2`.\n\n"
        f"Where the memory goes, {lengths[-2]} slices, `--jobs 1`, in one process "
        "(tracemalloc, which sees numpy's buffers; the interpreter and libraries are not "
        "counted):\n\n"
    )
    text += table(["stage", "peak MiB", "held after MiB"], stages)
    return {"records": records, "slopes_pss_mib_per_slice": slopes, "stages": stages, "table": text}


# ----------------------------------------------------------------------- 3. scaling


def bench_scaling(quick: bool) -> dict:
    """Time per gap against grid size (fixed shape in cells) and against nh."""
    size_rows, nh_rows, records = [], [], {"size": [], "nh": []}
    sizes = (64, 128, 256) if quick else (64, 128, 256, 512)
    for n in sizes:
        bottom, top = disk_pair(n, 12.8, 12.8)  # the paper's oblique cylinder, in cells
        steps = 20 if n >= 256 else 100
        params = SolverParameters(tol=0.0, max_iter=steps)
        report = solve_gap(bottom, top, params, workers=1).report
        per_step = report.wall_time / steps
        full = solve_gap(bottom, top, SolverParameters(), workers=1).report if n <= 128 else None
        iterations = full.iterations if full else None
        records["size"].append({"n": n, "step_ms": 1e3 * per_step, "iterations": iterations})
        est = per_step * (iterations or records["size"][0]["iterations"])
        size_rows.append(
            [
                f"{n}x{n}",
                f"{1e3 * per_step:.2f}",
                iterations if iterations else "(as 64x64)",
                f"{est:.1f}",
            ]
        )
        print(f"  scaling n={n}: {1e3 * per_step:.2f} ms/step", file=sys.stderr)
    for nh in (4, 6, 10, 14, 20):
        bottom, top = disk_pair(64, 12.8, 12.8)
        started = time.perf_counter()
        report = solve_gap(bottom, top, SolverParameters(nh=nh), workers=1).report
        elapsed = time.perf_counter() - started
        records["nh"].append(
            {"nh": nh, "nz": box_planes(nh), "iterations": report.iterations, "seconds": elapsed}
        )
        nh_rows.append(
            [
                nh,
                box_planes(nh),
                report.iterations,
                f"{1e3 * elapsed / report.iterations:.2f}",
                f"{elapsed:.2f}",
            ]
        )
    text = (
        "Per grid size (one gap, the paper's oblique cylinder in cells, default box, uncropped "
        "so the grid is the whole slice):\n\n"
        + table(["slice", "ms/step", "iterations", "s per gap"], size_rows)
        + "\n\nPer nh (64x64 slices, default box nh + 3 rounded up):\n\n"
        + table(["nh", "nz", "iterations", "ms/step", "s per gap"], nh_rows)
    )
    return {"records": records, "table": text}


# ------------------------------------------------------------ 5. time per case


def bench_cases(quick: bool) -> dict:
    """Seconds per phantom case (every K-th 1 mm slice kept), defaults against the paper."""
    from fracrecon.mesh import smooth_mesh
    from fracrecon.phantoms import PHANTOMS, make_phantom
    from fracrecon.pipeline import cubic_steps, reconstruct
    from fracrecon.presets import DEFAULTS, PRESETS, solver_values

    shapes = ("sphere", "torus") if quick else tuple(PHANTOMS)
    rows, ratios = [], []
    for shape in shapes:
        phantom = make_phantom(shape, spacing=(1.0, 1.0), slice_spacing=1.0)
        stack = phantom.stack
        for k in (2, 4, 8):
            indices = np.arange(0, len(stack), k)
            kept = stack.take(indices, images=(stack.images[indices] > 0).astype(np.uint8))
            seconds, steps = {}, {}
            for name, options in (("default", DEFAULTS), ("paper", PRESETS["paper"])):
                params = SolverParameters(**solver_values(options, nh=cubic_steps(kept)))
                started = time.perf_counter()
                rec = reconstruct(kept, params, jobs=1)
                smooth_mesh(rec.to_mesh(), options.get("smooth", 0))
                seconds[name] = time.perf_counter() - started
                steps[name] = int(sum(g.iterations for g in rec.gaps))
            ratios.append(seconds["default"] / seconds["paper"])
            rows.append([shape, k, f"{seconds['default']:.2f}", steps["default"],
                         f"{seconds['paper']:.2f}", steps["paper"]])  # fmt: skip
            print(f"  case {shape} K={k}: {seconds['default']:.2f} s", file=sys.stderr)
    text = table(["shape", "K", "default s", "default steps", "paper s", "paper steps"], rows)
    text += (
        "\n\nEach case: the phantom on 1 mm pixels, every K-th 1 mm slice kept, rebuilt with "
        "`--jobs 1` (read and segmentation excluded), meshed and smoothed as `fracrecon run` "
        "does; `paper` is `--preset paper` (nh 10). Median of default / paper time: "
        f"{float(np.median(ratios)):.2f}."
    )
    return {"rows": rows, "median_ratio": float(np.median(ratios)), "table": text}


# -------------------------------------------------------------------------- main


def bench_iteration(quick: bool) -> dict:
    """Steps and time per gap, plain iteration against Anderson mixing (issue 13)."""
    from fracrecon.io import read_stack
    from fracrecon.phantoms import make_phantom
    from fracrecon.segment import segment

    samples = Path(__file__).resolve().parent.parent / "sample_slices"
    gaps = []
    names = sorted({p.name.rsplit("_", 1)[0] for p in samples.glob("*_top.png")})
    for name in names[:2] if quick else names:
        stack = read_stack([samples / f"{name}_bottom.png", samples / f"{name}_top.png"])
        mask = segment(stack.images).mask
        gaps.append((f"sample {name}", mask[0], mask[1]))
    for shape in ("sphere",) if quick else ("sphere", "torus", "bent_tube"):
        mask = make_phantom(shape, spacing=(1.0, 1.0), slice_spacing=1.0).mask
        middle = len(mask) // 2
        gaps.append((f"phantom {shape}, 4 mm gap", mask[middle - 2], mask[middle + 2]))
    rows, ratios = [], []
    for s in (0.5, 1.0):
        for label, bottom, top in gaps:
            b, t = np.where(bottom, 1.0, -1.0), np.where(top, 1.0, -1.0)
            runs = {}
            for iteration in ("plain", "anderson"):
                params = SolverParameters(s=s, nh=4 if "phantom" in label else 10,
                                          iteration=iteration)  # fmt: skip
                times = []
                for _ in range(1 if quick else 3):
                    started = time.perf_counter()
                    solution = solve_gap(b, t, params, workers=1)
                    times.append(time.perf_counter() - started)
                runs[iteration] = (solution, float(np.median(times)))
            (plain, tp), (mixed, ta) = runs["plain"], runs["anderson"]
            steps_ratio = plain.report.iterations / max(mixed.report.iterations, 1)
            if s == 1.0:
                ratios.append(steps_ratio)
            diff = float(np.abs(plain.phase - mixed.phase).max())
            rows.append([
                label, s, plain.report.iterations, mixed.report.iterations, f"{steps_ratio:.1f}",
                f"{tp:.3f}", f"{ta:.3f}", f"{diff:.1e}",
            ])  # fmt: skip
    headers = ["gap", "s", "plain steps", "Anderson steps", "steps ratio", "plain s", "Anderson s",
               "max |difference|"]  # fmt: skip
    median = float(np.median(ratios))
    at_defaults = _iteration_at_defaults(gaps)
    return {
        "rows": rows,
        "median_steps_ratio_s1": median,
        "defaults": at_defaults,
        "table": table(headers, rows)
        + f"\n\nMedian steps ratio at s = 1: {median:.1f}.\n\n"
        + table(
            [
                "settings",
                "s",
                "median steps ratio",
                "fewest",
                "most",
                "largest |difference|",
                "cells that change side",
            ],  # fmt: skip
            at_defaults,
        ),
    }


def _iteration_at_defaults(gaps: list) -> list[list]:
    """Plain against Anderson steps on the same gaps with the command's defaults (the
    calibrated interface, signed-distance slice planes, the aligned start), in float64
    and in float32 (the default dtype, which stops at its rounding floor)."""
    from fracrecon.presets import DEFAULTS, solver_values

    rows = []
    for dtype in ("float64", "float32"):
        for s in (0.5, 1.0):
            ratios, diffs, flips = [], [], 0
            for label, bottom, top in gaps:
                b, t = np.where(bottom, 1.0, -1.0), np.where(top, 1.0, -1.0)
                nh = 4 if "phantom" in label else 10
                values = {**solver_values(DEFAULTS, nh), "dtype": dtype, "s": s}
                plain = solve_gap(b, t, SolverParameters(**values), workers=1)
                values["iteration"] = "anderson"
                mixed = solve_gap(b, t, SolverParameters(**values), workers=1)
                ratios.append(plain.report.iterations / max(mixed.report.iterations, 1))
                diffs.append(float(np.abs(plain.phase - mixed.phase).max()))
                flips += int(np.count_nonzero((plain.phase > 0) != (mixed.phase > 0)))
            rows.append([f"defaults, {dtype}", s, f"{np.median(ratios):.2f}",
                         f"{min(ratios):.2f}", f"{max(ratios):.2f}", f"{max(diffs):.1e}",
                         flips])  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller, fewer repeats")
    parser.add_argument("--json", type=Path, help="write the numbers to this file")
    parser.add_argument(
        "--only",
        choices=["step", "series", "memory", "stages", "scaling", "iteration", "cases"],
        action="append",
    )
    parser.add_argument("--docs", type=Path, help="write the tables as this markdown file")
    parser.add_argument(
        "--render", type=Path, help="run nothing: write --docs from the numbers of a --json file"
    )
    args = parser.parse_args()
    every = ["step", "series", "memory", "stages", "scaling", "iteration", "cases"]
    only = set(args.only or every)
    results = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        }
    }
    titles = {
        "step": "1. Step cost over the three-FFT floor",
        "fft": "1b. FFT backends",
        "series": "2. CT-like series",
        "stages": "2c. Where the time of the 40-slice run goes",
        "memory": "2b. Memory against series length",
        "scaling": "3. Scaling",
        "iteration": "4. Plain iteration against Anderson mixing",
        "cases": "5. Time per case with the defaults",
    }
    benches = {
        "step": bench_step,
        "fft": bench_fft_backends,
        "series": bench_series,
        "stages": bench_stages,
        "memory": bench_memory,
        "scaling": bench_scaling,
        "iteration": bench_iteration,
        "cases": bench_cases,
    }
    if args.render is not None:
        if args.docs is None:
            parser.error("--render needs --docs")
        args.docs.write_text(render_docs(json.loads(args.render.read_text()), titles))
        return
    if "step" in only:
        only.add("fft")
    for key in ("step", "fft", "series", "memory", "stages", "scaling", "iteration", "cases"):
        if key in only:
            print(f"running {key}...", file=sys.stderr)
            results[key] = benches[key](args.quick)
            print(f"\n## {titles[key]}\n\n{results[key]['table']}\n", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    if args.docs:
        args.docs.write_text(render_docs(results, titles))
        print(f"wrote {args.docs}", file=sys.stderr)


def render_docs(results: dict, titles: dict) -> str:
    """docs/performance.md from the measured results."""
    m = results["machine"]
    lines = [
        "# Performance",
        "",
        "Generated by `python benchmarks/bench.py --docs docs/performance.md`; do not edit by "
        "hand. Medians of repeats measured in one run on this machine:",
        "",
        f"- {m['platform']}, {m['processor']}, {m['cores']} cores; Python {m['python']}, "
        f"numpy {m['numpy']}, scipy {m['scipy']}.",
        "- The machine is shared and noisy: compare ratios within a table, not absolute times "
        "across runs.",
        "",
    ]
    for key in ("step", "fft", "series", "memory", "stages", "scaling", "iteration", "cases"):
        if key in results:
            lines += [f"## {titles[key]}", "", results[key]["table"], ""]
            lines += EXPLAIN.get(key, [])
    return "\n".join(lines) + "\n"


EXPLAIN = {
    "stages": [
        "How the split is measured: the child process is `fracrecon run` itself (the click "
        "command of `fracrecon.cli`), with the library functions that the command and "
        "`fracrecon.job.run_job` call (`read_stack`, `segment_to_mask_stack`, `reconstruct`, "
        "`Reconstruction.to_mesh`, `smooth_mesh`, `write_mesh`, `write_volume`, `summarize`, "
        "the JSON report) wrapped in timers from `benchmarks/bench.py`; nothing in the "
        "library changes, and tests/test_stage_times.py checks that the timed run writes "
        "the plain command's STL byte for byte. Start-up is launch to the first timed call; "
        "exit is the end of the command to the end of the process. The solve is the whole "
        "`reconstruct` call: the gaps' own times (each gap's box, start, symbols and steps) "
        "plus crop windows, the memory check and stitching.",
        "",
        "What was tried outside the solve and not adopted, measured once on this machine "
        "(2 shared cores): importing trimesh and scikit-image in a thread while the gaps are "
        "solved took the import out of the meshing stage but slowed the solve by about as "
        "much (8 interleaved pairs of a 7-gap run of the series: solve median 1.08 to 1.32 "
        "s, solve plus import 1.30 to 1.32 s), since the import and the solve loop both need the "
        "interpreter lock; the Taubin passes on a CSR copy of trimesh's COO Laplacian give "
        "the same bytes in the same time (150 products 0.09-0.10 s either way, of 0.15 s); "
        "a bytecode cache for the package's own modules (the benchmark machine runs with "
        "PYTHONDONTWRITEBYTECODE=1; an installed package has one) saves about 40 ms of "
        "`import fracrecon.cli`; skipping the interpreter's teardown (`os._exit`) would save "
        "about 0.1 s and the exit handlers with it.",
        "",
    ],
    "iteration": [
        "One gap each, in one process with one FFT thread: the bundled sample pairs (64x64, "
        "nh 10, the default box) and a 4 mm gap of three phantoms (1 mm pixels, nh 4). "
        "The first table is the library's settings (the paper's eps and scheme, float64). "
        "`--iteration anderson` mixes the last 5 steps of the same fixed-point map once the "
        "plain update is below 1e-2 and its last three ratios of consecutive updates are "
        "below 1 and within 0.1 of each other (a steady contraction), and stops on the "
        "residual (1e-10); `plain` is the paper's iteration and test. The last column is "
        "the largest difference between the two results.",
        "",
        "The second table is the same gaps with the command's defaults (the 0.75-cell "
        "interface, signed-distance slice planes, the aligned start): the start is closer "
        "to the steady state and a narrow interface contracts faster, so the plain iteration "
        "needs fewer steps and mixing saves less. In float32, the default dtype, both stop "
        "at the rounding floor (32 float32 epsilons) after a few dozen steps and mixing "
        "saves next to nothing, so `plain` stays the default. Its differences there are "
        "those of two float32 stops, not of two steady states.",
        "",
    ],
    "step": [
        "The scheme as written needs two forward real FFTs per step (phi and the cubic term) "
        "and one inverse; the floor is those three transforms of the same box and dtype, "
        "timed in the same process with one thread, each returning a fresh array as "
        "scipy.fft does. The solver transforms phi only on its first step (and after an "
        "Anderson mixing step): the step ends with the spectra of its result, and the slice "
        "reset is linear, so the next iterate's spectra are those with the reset done on "
        "them (the data planes' spectra computed once). That took a third of the in-plane "
        "transforms out of every step (the 40-slice series' solve 2.58 to 2.36 s in float32 "
        "and 7.09 to 6.09 s in float64, measured once on this machine before and after, the "
        "same iterations and inside cells). The "
        "step uses the structure of the box: the dummy planes are copies of the slice planes, "
        "so only the slab's planes are transformed in-plane (their spectra are copied to the "
        "dummy planes before the z transform) and only the planes the slice reset reads are "
        "transformed back. The cubic term is formed plane by plane just before its transform. "
        "On 512x512 planes the in-plane transforms go one plane per call into spectra kept "
        "from step to step, and the z transforms run in place: no box-sized array is "
        "allocated per step. That buffering took the 512x512 step from 1.19 (float64) and "
        "1.40 (float32) times the floor to below 1.1: a fresh 15x512x512 array per transform "
        "costs page faults worth about a sixth of a step. The rest of a step is two "
        "multiplications by symbols computed once per box, the slice-plane reset and the "
        "update norm (on the slab only).",
        "",
    ],
    "fft": [
        "pyFFTW is not a dependency; scipy.fft stays the default. The table is the case for "
        "an optional `fftw` backend.",
        "",
    ],
    "series": [
        "End to end means the `fracrecon run` command on a DICOM folder: read, segment "
        "(`--threshold 110` HU), solve every gap, stitch, mesh and write the STL. Peak RSS and "
        "PSS are summed over the process and its workers, sampled at 20 Hz (RSS counts the "
        "libraries shared by the worker processes once per process, PSS splits them). Each gap "
        "is solved on the bounding box of its two slices' foreground plus 4 interface widths "
        "(a calibrated interface counting at least 8 cells: 32 cells), rounded up to fast FFT "
        "sizes, instead of the whole 512x512 slice; the "
        "stitched volume is kept on the window holding every slice's foreground. `--volume` "
        "writes the full-size NIfTI plane by plane from that window (before, a full-size "
        "float32 copy and its transpose were built first: 969 MiB RSS and 15.3 s for this "
        "series with `--jobs 1`, measured once on this machine before the change). With "
        "`--jobs N` > 1 the workers start with the first gap (after the input is read and "
        "segmented, so they never hold memory next to the pixels) and go after the last "
        "solve, before the meshing; a run with several labels (`--label each`) shares one "
        "pool instead of starting one per label (the docs' two-label NIfTI with `--jobs 2`: "
        "2.15 to 1.77 s, medians of 5 interleaved runs). Starting the workers before the "
        "read instead saved 0.15 s on this series but put them next to the read's pixels: "
        "+37 MiB RSS and +40 MiB PSS at the peak of the 80-slice run, so it was not kept.",
        "",
    ],
    "memory": [
        "What grows with the series, and what does not:",
        "",
        "- The gap solves are bounded by the gaps in flight: one box per `--jobs` worker "
        "(3 real arrays of the box, 2 half spectra and 2 slabs), whatever the series length.",
        "- The input is read one DICOM file at a time into a float32 stack (4 bytes a pixel; "
        "before: every file's pixel data decoded first, then float64 copies stacked, about 20 "
        "bytes a pixel at the peak). After segmenting, `run` and `batch` drop the pixels and "
        "keep the mask, 1 byte a pixel.",
        "- The outputs grow with the series by nature: the stitched volume (float32, "
        "`(Z - 1) nh + 1` planes of the crop window, inside a -1 border that marching cubes "
        "uses as its padding instead of a copy) and the mesh. The mesh summary (watertight, "
        "bodies, volume, area) and the STL export are computed from the face array in chunks "
        "instead of through trimesh's cached properties, about 185 bytes a face at the peak "
        "instead of 540.",
        "- `--jobs 2` adds a fork server and two worker interpreters. They import numpy, "
        "scipy.fft and the solver only: trimesh and scikit-image are imported where meshes "
        "are made, and the package's names on first use, so a worker no longer loads them "
        "(that took `--jobs 2` on the 40-slice series from 393 to about 262 MiB RSS). The "
        "PSS column counts the pages they share once.",
        "",
        "For comparison, the version before these changes (commit 8029872) peaked on the "
        "40-slice series at 384 MiB RSS with `--jobs 1` and 493 MiB with `--jobs 2`, and grew "
        "by about 6.7 MiB per slice (177, 242 and 377 MiB for 10, 20 and 40 slices).",
        "",
    ],
}


if __name__ == "__main__":
    main()
