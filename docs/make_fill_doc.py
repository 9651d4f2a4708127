"""docs/fill.md: what ``fracrecon fill`` does, and how well, measured.

Run from the repository root::

    python docs/make_fill_doc.py            # writes docs/fill.md
    python docs/make_fill_doc.py --quick    # one case, printed

Each case is a code-made label map with its full truth: every K-th slice is kept as the
annotator's drawing, the rest are zeroed, and the drawing is filled by ``fracrecon fill``
with the command's defaults and with the baselines through the same path (``--method
sdf``, ``--method nearest``; ``--method mci`` when ITK's contour interpolation is
installed). Held-out Dice is pooled over the slices that were zeroed, per label.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fracrecon.fill import fill_labels  # noqa: E402
from fracrecon.metrics import dice  # noqa: E402
from fracrecon.presets import DEFAULTS, solver_values  # noqa: E402
from fracrecon.solver import SolverParameters  # noqa: E402
from fracrecon.stack import SliceStack  # noqa: E402


def _two_organs(n: int = 64) -> np.ndarray:
    """(slices, rows, columns): an organ (1) with a lesion (2) partly inside it."""
    z, y, x = np.mgrid[:n, :n, :n]
    vol = np.zeros((n, n, n), np.uint8)
    vol[((x - 28) / 18.0) ** 2 + ((y - 32) / 14.0) ** 2 + ((z - 32) / 22.0) ** 2 <= 1] = 1
    vol[((x - 42) / 9.0) ** 2 + ((y - 30) / 8.0) ** 2 + ((z - 36) / 12.0) ** 2 <= 1] = 2
    return vol


def _tiled(n: int = 64) -> np.ndarray:
    """Three labels that tile a sphere: a shell (3) round a core split in two (1, 2)."""
    z, y, x = np.mgrid[:n, :n, :n]
    r = np.sqrt((x - 32) ** 2 + ((y - 32) * 1.2) ** 2 + (z - 32) ** 2)
    vol = np.zeros((n, n, n), np.uint8)
    vol[r <= 26] = 3
    core = r <= 17
    vol[core & (x + 0.3 * z < 42)] = 1
    vol[core & (x + 0.3 * z >= 42)] = 2
    return vol


def _oblique_vessels(n: int = 64) -> np.ndarray:
    """Two tubes crossing the slices obliquely (1, 2), each a few pixels across."""
    z, y, x = np.mgrid[:n, :n, :n]
    vol = np.zeros((n, n, n), np.uint8)
    vol[(x - 16 - 0.4 * z) ** 2 + (y - 24) ** 2 <= 16] = 1
    vol[(x - 44 + 0.3 * z) ** 2 + (y - 40 - 0.2 * z) ** 2 <= 25] = 2
    vol[:4] = 0
    vol[-4:] = 0
    return vol


def _moving_sections(n: int = 64) -> np.ndarray:
    """Two rib-like sections (1), 7-px disks moving 1.6 px a slice in opposite directions
    (8 px between drawn slices at K = 5, more than their width), beside a ball (2)."""
    z, y, x = np.mgrid[:n, :n, :n]
    vol = np.zeros((n, n, n), np.uint8)
    vol[(x - 32) ** 2 + (y - 32) ** 2 + ((z - 32) / 2.5) ** 2 <= 14**2] = 2
    for cy, x0, step in ((12, 6, 0.8), (52, 58, -0.8)):
        vol[(x - x0 - step * z) ** 2 + (y - cy) ** 2 <= 9] = 1
    return vol


_MNI: dict = {}


def mni_tissues() -> np.ndarray | None:
    """(slices, rows, columns) uint8: the MNI ICBM152 2009 tissue maps that ship in the
    nilearn wheel (1 mm), GM 1, WM 2, CSF 3 by argmax inside the brain mask (CSF as
    what GM and WM leave of the brain), cropped to the brain, axial slices first; None
    without nilearn (a docs dependency, never a runtime one)."""
    try:
        from nilearn import datasets
    except ImportError:
        return None
    gm = np.asanyarray(datasets.load_mni152_gm_template(resolution=1).dataobj, dtype=float)
    wm = np.asanyarray(datasets.load_mni152_wm_template(resolution=1).dataobj, dtype=float)
    brain = np.asanyarray(datasets.load_mni152_brain_mask(resolution=1).dataobj) > 0
    gm, wm = gm / gm.max(), wm / wm.max()
    csf = np.clip(1 - gm - wm, 0, None)
    labels = (np.argmax(np.stack([gm, wm, csf]), axis=0) + 1).astype(np.uint8)
    labels[~brain] = 0
    where = np.argwhere(labels > 0)
    lo, hi = where.min(0), where.max(0) + 1
    labels = labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    _MNI["tissues"] = np.ascontiguousarray(np.moveaxis(labels, 2, 0))
    return _MNI["tissues"]


CASES = {
    "organ and lesion": _two_organs,
    "three tiling labels": _tiled,
    "two oblique vessels": _oblique_vessels,
    "two moving sections beside a ball": _moving_sections,
}
METHODS = ("fch", "sdf", "nearest", "mci")
#: the command's defaults (``fracrecon fill`` with no solver flags); nh is chosen per label
COMMAND = SolverParameters(**solver_values(DEFAULTS, nh=10))


FIGURE = ROOT / "docs" / "figures" / "fill_views.png"


def _figure(truth: np.ndarray, k: int, path: Path) -> None:
    """The drawing and the fill (the command's defaults) of ``truth`` every ``k``-th slice,
    in three orthogonal views through its middle: axial (a drawn slice's neighbour, a
    filled one), coronal and sagittal (across the slices)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    drawn = np.zeros_like(truth)
    drawn[::k] = truth[::k]
    stack = SliceStack(drawn, positions=np.arange(len(truth), dtype=float), spacing=(1.0, 1.0))
    filled = fill_labels(stack, params=COMMAND, memory_limit=None, jobs=2).images
    colours = ListedColormap(["black", "#d9a441", "#f2f2f2", "#4a90d9"])
    z, a, b = (n // 2 for n in truth.shape)
    z -= z % k  # a drawn axial slice; the filled one next to it is shown below
    fig, axes = plt.subplots(2, 3, figsize=(10, 6.6))
    rows = (
        (f"drawn every {k} slices", drawn, z, f"axial slice {z} (drawn)"),
        ("filled", filled, z + k // 2, f"axial slice {z + k // 2} (filled)"),
    )
    for row, (name, vol, axial, first) in enumerate(rows):
        views = (vol[axial], vol[::-1, a, :], vol[::-1, :, b])
        titles = (first, "sagittal, across the slices", "coronal, across the slices")
        for ax, view, title in zip(axes[row], views, titles, strict=True):
            ax.imshow(view, cmap=colours, vmin=0, vmax=3, interpolation="nearest")
            ax.set_title(f"{name}: {title}", fontsize=9)
            ax.set_axis_off()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _score(truth: np.ndarray, k: int, method: str) -> tuple[dict, float] | None:
    drawn = np.zeros_like(truth)
    drawn[::k] = truth[::k]
    stack = SliceStack(drawn, positions=np.arange(len(truth), dtype=float), spacing=(1.0, 1.0))
    started = time.perf_counter()
    try:
        result = fill_labels(stack, params=COMMAND, method=method, memory_limit=None, jobs=2)
    except Exception as exc:  # mci without its extra: the row says so
        if method == "mci":
            return None
        raise exc
    seconds = time.perf_counter() - started
    held = np.ones(len(truth), bool)
    held[::k] = False
    first = min(int(np.flatnonzero((truth == v).any(axis=(1, 2)))[0]) for v in _labels(truth))
    held[:first] = False
    assert np.array_equal(result.images[::k], drawn[::k])  # the drawing is kept
    scores = {}
    for label in _labels(truth):
        scores[label] = dice(result.images[held] == label, truth[held] == label)
    if truth is _MNI.get("tissues"):  # the cortex of each hemisphere (left-right is axis 1)
        middle = truth.shape[1] // 2
        for side, half in (("left", np.s_[:, :middle]), ("right", np.s_[:, middle:])):
            got, true = result.images[held][half] == 1, truth[held][half] == 1
            scores[f"1, {side} hemisphere"] = dice(got, true)
    return scores, seconds


def _labels(truth: np.ndarray) -> list[int]:
    return [int(v) for v in np.unique(truth) if v]


def _behind(rows: list[str]) -> str:
    """The "Not yet" line of the rows where MCI is ahead of the default."""
    if not rows:
        return "- No row of the table above where MCI is ahead of the default."
    return f"- {len(rows)} row(s) where MCI is ahead of the default: {'; '.join(rows)}."


def main(quick: bool) -> str:
    lines = [
        "# Fill between slices: `fracrecon fill`",
        "",
        "Generated by `python docs/make_fill_doc.py` "
        f"(Python {platform.python_version()}, numpy {np.__version__}).",
        "",
        "```bash",
        "fracrecon fill drawn.nii.gz -o filled.nii.gz                # every label, every gap",
        "fracrecon fill drawn.seg.nrrd -o filled.seg.nrrd --annotated 0:120:4 --mesh organ.stl",
        "```",
        "",
        "`fill` takes a label map (NIfTI, NRRD or a 3D Slicer `.seg.nrrd` of one layer) "
        "that an annotator drew on some slices along `--axis`, and writes the same kind of "
        "file on exactly its grid (shape, affine or space directions and origin, dtype, "
        "header, label values), with the slices between filled.",
        "",
        "## What it does",
        "",
        "- **Annotated slices.** For each label, by default the slices where it is present "
        "(the rule of ITK's morphological contour interpolation and of Slicer's \"Fill "
        'between slices"); with `--annotated 0,4,8` or `0:120:4`, those slices for every '
        "label, a label absent from one ending in the gap before it by the end rule (the "
        "start's dome). Nothing is filled beyond a label's first and last annotated slice.",
        "- **The same reconstruction as `run`.** Each label's annotated slices go through "
        "`job.solve_job`, the path `run` takes, with its defaults (solver, the start "
        "`--init auto` chooses per label, through four slices, a flow of time 1, the end "
        "rule; docs/flow-study.md "
        "measures the last two on these tissue maps); `--mesh` writes each label's mesh "
        "through `run`'s mesh path.",
        "- **On the input's own slices.** The field `run --mesh-field distance` meshes (the "
        "flow's signed-distance profile, > 0 inside, the same for every label; the fill "
        "keeps the flow's side of every voxel, which scores better here than the anchored "
        "field `run` meshes by default) is taken at the input's slices. When every "
        "gap of a label spans the same number K of slices, the solve uses `nh = K x "
        "max(1, round(slice gap / pixel))` steps a gap, cubic cells rounded so that its "
        "planes fall on the input's slices, and the field is read there exactly; otherwise "
        "(uneven gaps, or `--nh` given) it is interpolated linearly between the two planes "
        "about each slice. The cost is that of `run` on the same slices: one solve per gap "
        "per label.",
        "- **One label per voxel.** A voxel that is 0 in the input takes the label whose "
        "field is largest there (a tie to the smaller label value). Where a label's own "
        "field is > 0 the voxel is that label's, as `run` alone would have it, so a thin "
        "part that moves its own way (a rib section) is not holed mid-gap by the other "
        "labels. Where every label's field is <= 0, the background counts as one more label "
        "(its own reconstruction from the background of the annotated slices; a tie is "
        "its), so labels that touch in the drawing do not come apart: between them the "
        "background's field is low too. With one label no background is solved and the "
        "fill is `run`'s inside.",
        "- **Overlapping segments.** A `.seg.nrrd` of several layers is filled layer by "
        "layer and written back as layers, each segment keeping its name, value, colour "
        "and terminology (read back with Slicer's own reader, `slicerio`, in the tests).",
        "- **The drawing is never changed.** A voxel that is not 0 in the input keeps its "
        "value, and a label never enters a slice annotated for it, so the annotated slices "
        "come out bit for bit (tested).",
        "",
        "## How well: held-out Dice, code-made label maps and real anatomy",
        "",
        "Every K-th 1 mm slice kept (1 mm pixels; the code-made maps 64³, the MNI tissue "
        "maps 145x181x155 axial, labels GM 1, WM 2, CSF 3), the others filled; Dice per label "
        "on the filled slices (for the MNI cortex also per hemisphere, split at the middle "
        "column), and the time of the whole fill (`--jobs 2`, the workers' start "
        "included) on this machine. Every column goes through the same arbitration (one "
        "label per voxel, above): they differ only in how each label's field is made.",
        "",
        "| case | K | label | fch (default) | sdf | nearest | mci |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    timing, behind = [], []
    cases = list(CASES.items())[:1] if quick else list(CASES.items())
    if not quick and mni_tissues() is not None:
        cases.append(("MNI ICBM152 GM/WM/CSF (real anatomy)", lambda: _MNI["tissues"]))
    for name, make in cases:
        truth = make()
        for k in (4,) if quick else ((4,) if name.startswith("MNI") else (3, 5)):
            results = {m: _score(truth, k, m) for m in METHODS}
            for label, score in results["fch"][0].items():
                if results["mci"] is not None and results["mci"][0][label] > score:
                    behind.append(f"{name} at K = {k}, label {label}")
                cells = []
                for m in METHODS:
                    r = results[m]
                    cells.append("not installed" if r is None else f"{r[0][label]:.4f}")
                lines.append(f"| {name} | {k} | {label} | " + " | ".join(cells) + " |")
            timing.append((name, k, {m: r[1] for m, r in results.items() if r is not None}))
    lines += [
        "",
        "| case | K | " + " | ".join(f"{m} s" for m in METHODS) + " |",
        "| --- | --- | " + " | ".join("---" for _ in METHODS) + " |",
    ]
    for name, k, seconds in timing:
        cells = [f"{seconds[m]:.2f}" if m in seconds else "—" for m in METHODS]
        lines.append(f"| {name} | {k} | " + " | ".join(cells) + " |")
    tissues = None if quick else mni_tissues()
    if tissues is not None:
        _figure(tissues, 4, FIGURE)
        lines += [
            "",
            "The MNI tissue maps (GM ochre, WM white, CSF blue) drawn on every 4th axial "
            "slice, and filled; the coronal and sagittal views cut across the slices:",
            "",
            "![drawn and filled MNI tissue maps in three views](figures/fill_views.png)",
        ]
    lines += [
        "",
        "At full size (256x256x200, 3 labels, every 5th slice drawn) `fill` against MCI, "
        "time and peak memory: [fill-benchmark.md](fill-benchmark.md) "
        "(`python benchmarks/bench_fill.py --docs docs/fill-benchmark.md`).",
        "",
        "## Not yet",
        "",
        "- A real 3D Slicer segmentation in this table (the MNI tissue maps are the real "
        "anatomy here).",
        _behind(behind),
        "",
    ]
    return "\n".join(lines)


def cli() -> None:  # the gap workers start their own interpreters: call under __main__
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory():
        text = main(args.quick)
    if args.quick:
        print(text)
    else:
        (ROOT / "docs" / "fill.md").write_text(text)
        print("wrote docs/fill.md")


if __name__ == "__main__":
    cli()
