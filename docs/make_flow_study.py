"""docs/flow-study.md: the start and the flow time, on real anatomy and on ribs.

Run from the repository root (needs nilearn, a docs dependency, for the MNI maps)::

    python docs/make_flow_study.py

The MNI ICBM152 tissue maps (GM 1, WM 2, CSF 3 by argmax, 1 mm; the nilearn wheel,
offline) are drawn on every 4th axial slice and filled by ``fracrecon fill``'s path with
the command's defaults, changing only the flow time (``--flow-time``, steps of dt 0.1:
0 is the start itself, ``steady`` the paper's steady state) and the start's slices
(``--start-slices``). Held-out Dice per tissue on the filled slices, and the cortex of
each hemisphere; ITK's morphological contour interpolation (3D Slicer's "Fill between
slices") through the same path when it is installed.

A second table fills a code-made rib cage (``tools/parts_probe.py``: 12 curved tubes
4-8 mm thick crossing 1 mm slices obliquely, each at its own angle) from every 10th
and every 20th slice, where each rib's section moves its own way, more than its width,
between the kept slices: the case of ``--init parts``, which ``--init auto`` (the
default) takes there.
"""

from __future__ import annotations

import logging
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))
sys.path.insert(0, str(ROOT / "tools"))

from make_fill_doc import COMMAND, mni_tissues  # noqa: E402
from parts_probe import rib_cage  # noqa: E402

from fracrecon.baselines import BASELINES  # noqa: E402
from fracrecon.fill import fill_labels  # noqa: E402
from fracrecon.metrics import dice  # noqa: E402
from fracrecon.stack import SliceStack  # noqa: E402

K = 4
#: (row name, start slices, flow time: 0 the start, None the steady state, method; an
#: ``init`` other than the default's after a colon)
ROWS = [
    ("the default (--init auto: the fold four-slice start here), flow time 1", 4, 1.0, "fch"),
    ("--init aligned (the default's start before issue 23's fold)", 4, 1.0, "fch:aligned"),
    ("parts start (--init parts), flow time 1", 2, 1.0, "fch:parts"),
    ("parts start alone", 2, 0, "fch:parts"),
    ("four-slice start alone (--max-iter 0)", 4, 0, "fch"),
    ("four-slice start, flow time 0.5", 4, 0.5, "fch"),
    ("four-slice start, flow time 2", 4, 2.0, "fch"),
    ("four-slice start, flow time 3", 4, 3.0, "fch"),
    ("four-slice start, steady flow", 4, None, "fch"),
    ("two-slice start alone", 2, 0, "fch"),
    ("two-slice start, flow time 1", 2, 1.0, "fch"),
    ("two-slice start, steady flow (the old default)", 2, None, "fch"),
    ("sdf (the linear blend of signed distances)", 2, None, "sdf"),
    *([("mci (3D Slicer's Fill between slices)", 2, None, "mci")] if "mci" in BASELINES else []),
]


def fill(truth: np.ndarray, k: int, slices: int, flow_time, method: str):
    """The fill of ``truth`` drawn every ``k``-th slice, the filled slices' mask, seconds."""
    drawn = np.zeros_like(truth)
    drawn[::k] = truth[::k]
    stack = SliceStack(drawn, positions=np.arange(len(truth), dtype=float), spacing=(1.0, 1.0))
    method, _, init = method.partition(":")
    params = replace(COMMAND, start_slices=slices, init=init or COMMAND.init)
    params = replace(params, max_iter=0) if flow_time == 0 else replace(params, flow_time=flow_time)
    started = time.perf_counter()
    filled = fill_labels(stack, params=params, method=method, memory_limit=None, jobs=2).images
    seconds = time.perf_counter() - started
    held = np.ones(len(truth), bool)
    held[::k] = False
    held[(len(truth) - 1) // k * k :] = False  # nothing is filled past the last drawn slice
    return filled[held], truth[held], seconds


def score(truth: np.ndarray, slices: int, flow_time, method: str) -> tuple[dict, float]:
    got, true, seconds = fill(truth, K, slices, flow_time, method)
    middle = truth.shape[1] // 2  # axis 1 runs left to right
    scores = {name: dice(got == v, true == v) for v, name in ((1, "GM"), (2, "WM"), (3, "CSF"))}
    scores["GM left"] = dice(got[:, :middle] == 1, true[:, :middle] == 1)
    scores["GM right"] = dice(got[:, middle:] == 1, true[:, middle:] == 1)
    return scores, seconds


RIB_ROWS = [
    ("the default (--init auto: it chooses parts here)", 4, 1.0, "fch"),
    ("--init aligned (the default's start before --init auto)", 4, 1.0, "fch:aligned"),
    ("--init parts", 4, 1.0, "fch:parts"),
    ("--init parts, its start alone", 4, 0, "fch:parts"),
    ("sdf", 2, None, "sdf"),
    ("nearest", 2, None, "nearest"),
    *([("mci", 2, None, "mci")] if "mci" in BASELINES else []),
]


def rib_table() -> list[str]:
    truth = rib_cage().astype(np.uint8)
    lines = [
        "",
        "## Thin parts that move their own way: a code-made rib cage",
        "",
        f"{'x'.join(map(str, truth.shape))} voxels of 1 mm, 12 ribs; held-out Dice and the "
        "volume error of the filled slices.",
        "",
        "| row | every 10th slice: Dice | volume % | every 20th: Dice | volume % |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, slices, flow_time, method in RIB_ROWS:
        cells = []
        for k in (10, 20):
            got, true, _ = fill(truth, k, slices, flow_time, method)
            cells += [
                f"{dice(got == 1, true == 1):.4f}",
                f"{100 * (got.sum() / true.sum() - 1):+.1f}",
            ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    logging.getLogger("fracrecon").setLevel(logging.ERROR)
    truth = mni_tissues()
    if truth is None:
        raise SystemExit("docs/make_flow_study.py needs nilearn (pip install nilearn)")
    columns = ("GM", "WM", "CSF", "GM left", "GM right")
    lines = [
        "# The start and the flow time: held-out Dice on real anatomy and on ribs",
        "",
        f"Generated by `python docs/make_flow_study.py` (Python {platform.python_version()}, "
        f"numpy {np.__version__}); do not edit by hand. The MNI ICBM152 tissue maps "
        f"{'x'.join(map(str, truth.shape))} (1 mm; GM, WM, CSF by argmax) drawn on every "
        f"{K}th axial slice and filled by `fracrecon fill`'s path with the command's "
        "defaults, one lever changed per row; Dice on the filled slices, the cortex also "
        "per hemisphere; the time of the whole fill with `--jobs 2` on this machine.",
        "",
        "| row | " + " | ".join(columns) + " | s |",
        "| --- | " + " | ".join("---" for _ in columns) + " | --- |",
    ]
    for name, slices, flow_time, method in ROWS:
        scores, seconds = score(truth, slices, flow_time, method)
        cells = " | ".join(f"{scores[c]:.4f}" for c in columns)
        lines.append(f"| {name} | {cells} | {seconds:.0f} |")
        print(lines[-1], flush=True)
    lines += rib_table()
    lines.append("")
    (ROOT / "docs" / "flow-study.md").write_text("\n".join(lines))
    print("wrote docs/flow-study.md")


if __name__ == "__main__":  # the gap workers start their own interpreters
    main()
