"""Time and peak memory of ``fracrecon fill`` against ITK's MCI on the same label map.

Run from the repository root::

    python benchmarks/bench_fill.py                  # 256x256x200, 3 labels, every 5th slice
    python benchmarks/bench_fill.py --size 128 --slices 80 --repeat 1   # a quick look
    python benchmarks/bench_fill.py --docs docs/fill-benchmark.md       # the doc's table

The label map is code-made: three nested, touching ellipsoids (an organ, a lesion inside
it, a vessel crossing obliquely) on 1 mm voxels, drawn on every ``--every``-th slice.
Each method fills it as ``fracrecon fill`` does (``fracrecon.fill.fill_labels`` with the
command's defaults; ``--method mci`` is ITK's morphological contour interpolation through
the same path, needing ``fracrecon[mci]``), in a fresh child process per run, so the peak
resident memory (``ru_maxrss`` of the child and its workers) is that run's alone. The
methods are interleaved run by run and the medians are reported, with the ratio to MCI.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, resource, sys, time
import numpy as np
sys.path.insert(0, {root!r})
from fracrecon.fill import fill_labels
from fracrecon.presets import DEFAULTS, solver_values
from fracrecon.solver import SolverParameters
from fracrecon.stack import SliceStack

def main():
    drawn = np.load({path!r})
    stack = SliceStack(drawn, positions=np.arange(len(drawn), dtype=float), spacing=(1.0, 1.0))
    params = SolverParameters(**solver_values(DEFAULTS, nh=10))
    started = time.perf_counter()
    fill_labels(stack, params=params, method={method!r}, memory_limit=None, jobs={jobs})
    seconds = time.perf_counter() - started
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(json.dumps({{"seconds": seconds, "peak_mib": max(own, workers) / 1024}}))

if __name__ == "__main__":
    main()
"""


def label_map(size: int, slices: int) -> np.ndarray:
    """(slices, size, size) uint8: organ 1, lesion 2 inside it, vessel 3 across it."""
    z, y, x = np.mgrid[:slices, :size, :size].astype(np.float32)
    c, h = size / 2, slices / 2
    vol = np.zeros((slices, size, size), np.uint8)
    vol[
        ((x - c) / (0.38 * size)) ** 2
        + ((y - c) / (0.3 * size)) ** 2
        + ((z - h) / (0.4 * slices)) ** 2
        <= 1
    ] = 1
    vol[
        ((x - 1.2 * c) / (0.1 * size)) ** 2
        + ((y - c) / (0.09 * size)) ** 2
        + ((z - h) / (0.15 * slices)) ** 2
        <= 1
    ] = 2
    vol[(x - 0.6 * c - 0.3 * z) ** 2 + (y - 0.8 * c) ** 2 <= (0.03 * size) ** 2] = 3
    return vol


def _run(path: Path, method: str, jobs: int) -> dict:
    code = CHILD.format(root=str(ROOT), path=str(path), method=method, jobs=jobs)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr else "failed"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--slices", type=int, default=200)
    parser.add_argument("--every", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--docs", type=Path, help="also write the table as this markdown file")
    args = parser.parse_args()
    vol = label_map(args.size, args.slices)
    drawn = np.zeros_like(vol)
    drawn[:: args.every] = vol[:: args.every]
    runs: dict[str, list] = {"fch": [], "mci": []}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "drawn.npy"
        np.save(path, drawn)
        for _ in range(args.repeat):
            for method in runs:  # interleaved: the machine's noise falls on both
                runs[method].append(_run(path, method, args.jobs))
    lines = [
        f"fill of a {args.size}x{args.size}x{args.slices} label map, 3 labels, every "
        f"{args.every}th slice drawn; --jobs {args.jobs}; {args.repeat} interleaved runs; "
        f"{platform.platform()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}",
        "",
        "| method | median time s | median peak memory MiB | time / MCI's |",
        "| --- | --- | --- | --- |",
    ]
    medians = {}
    for method, results in runs.items():
        good = [r for r in results if "seconds" in r]
        if not good:
            lines.append(f"| {method} | {results[0].get('error', 'failed')} | | |")
            continue
        medians[method] = (
            statistics.median(r["seconds"] for r in good),
            statistics.median(r["peak_mib"] for r in good),
        )
    for method, (seconds, peak) in medians.items():
        ratio = f"{seconds / medians['mci'][0]:.2f}" if "mci" in medians else "—"
        lines.append(f"| {method} | {seconds:.2f} | {peak:.0f} | {ratio} |")
    print("\n".join(lines))
    if args.docs is not None:
        head = [
            "# `fracrecon fill` against ITK's MCI: time and memory",
            "",
            "Generated by `python benchmarks/bench_fill.py --docs docs/fill-benchmark.md`; do "
            "not edit by hand. `fch` is `fracrecon fill` with the command's defaults, `mci` "
            "3D Slicer's Fill between slices (ITK's morphological contour interpolation) "
            "through the same path; each run in a fresh child process, peak resident memory "
            "of the child and its workers.",
            "",
        ]
        args.docs.write_text("\n".join(head + lines) + "\n")


if __name__ == "__main__":
    main()
