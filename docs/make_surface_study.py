"""The surface study of issue 12: every lever and method against the true surface.

Run from the repository root::

    python docs/make_surface_study.py            # writes docs/surface-study.md
    python docs/make_surface_study.py --quick    # two shapes, K = 4 only (a smoke test)

Every phantom of :mod:`fracrecon.phantoms` is sampled on 1 mm pixels and 1 mm slices;
every K-th slice is kept (K = 2, 4, 8: gaps of K mm, as a radiologist's every-few-slices
masks are) and the kept stack is rebuilt by each method. The mesh is scored against the
phantom's true surface (:func:`fracrecon.metrics.surface_error`: RMS and 95th percentile
of the distance from area-weighted mesh samples to the true surface, area error), and
the phase at the removed slices against their truth (held-out Dice, pooled).

Rows:

- ``fch ...``: the fractional Cahn-Hilliard reconstruction with the defaults
  (:data:`fracrecon.presets.DEFAULTS`), and with one lever changed per row; ``start``
  rows are the same pipeline with ``max_iter = 0``, to measure what the flow adds over
  its own start. ``meshed from the phase`` rows mesh the phase itself instead of the
  default's distance field (:mod:`fracrecon.redistance`); ``upsample 2`` solves on
  slices brought to a grid twice as fine (:func:`fracrecon.segment.upsample_masks`),
  with four times the Taubin passes (the same smoothing length in mm).
- ``nearest``, ``sdf``, ``mci``: the baselines, meshed by the same marching cubes, with
  and without the same smoothing, from the default's distance field and from the phase.
- ``slicer``: 3D Slicer's default surface of the raw label map: the kept slices as
  K-mm voxels, discrete flying edges, windowed-sinc smoothing (20 iterations, passband
  0.01, what its smoothing factor 0.5 means), run with VTK when it is installed.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fracrecon.baselines import BASELINES  # noqa: E402
from fracrecon.evaluate import phase_at  # noqa: E402
from fracrecon.mesh import smooth_mesh  # noqa: E402
from fracrecon.metrics import surface_error  # noqa: E402
from fracrecon.phantoms import PHANTOMS, make_phantom  # noqa: E402
from fracrecon.pipeline import cubic_steps, reconstruct  # noqa: E402
from fracrecon.presets import DEFAULTS, PRESETS, solver_values  # noqa: E402
from fracrecon.segment import upsample_masks  # noqa: E402
from fracrecon.solver import SolverParameters  # noqa: E402

SPACING = (1.0, 1.0)
KS = (2, 4, 8)
#: every stack is padded with empty slices to a multiple of this plus one, so at every K
#: its first and last kept slices are empty and every method closes the shape itself
PAD_TO = 8


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row: a method and its options (those of :data:`fracrecon.presets.DEFAULTS`
    unless ``paper``, then the ones the row names)."""

    name: str
    method: str = "fch"
    options: dict = dataclasses.field(default_factory=dict)
    paper: bool = False


def variants() -> list[Variant]:
    smooth = {"smooth": DEFAULTS["smooth"]}
    phase = {"mesh_field": "phase"}
    rows = [
        Variant("fch default"),
        Variant("default's start (0 steps)", options={"max_iter": 0}),
        Variant("default, unsmoothed", options={"smooth": 0}),
        Variant("default's start, unsmoothed", options={"max_iter": 0, "smooth": 0}),
        Variant("default meshed from the phase", options=phase),
        Variant("default's start meshed from the phase", options={"max_iter": 0, **phase}),
        Variant("default with upsample 2", options={"upsample": 2}),
        Variant("default with the flow at the ends", options={"ends": "flow"}),
        Variant("default with the flow to the steady state", options={"flow_time": None}),
        Variant("default with the two-slice start", options={"start_slices": 2}),
        Variant("two-slice start, steady flow (the old default)",
                options={"start_slices": 2, "flow_time": None}),
        Variant("default with the plain sdf start", options={"init": "sdf"}),
        Variant("default with the linear start", options={"init": "linear"}),
        Variant("default with hard slice planes", options={"slice_profile": "hard"}),
        Variant("default with interface 2", options={"interface": 2.0}),
        Variant("default at s = 1", options={"s": 1.0}),
        Variant("default, smoothed 400", options={"smooth": 400}),
        Variant("paper preset (the old default)", paper=True),
        Variant("paper preset, smoothed", options=smooth, paper=True),
    ]  # fmt: skip
    for method in BASELINES:
        rows.append(Variant(method, method=method, options={"smooth": 0}))
        rows.append(Variant(f"{method}, smoothed", method=method, options=smooth))
        rows.append(
            Variant(
                f"{method}, meshed from the phase", method=method, options={"smooth": 0, **phase}
            )
        )
        rows.append(Variant(f"{method}, smoothed, meshed from the phase", method=method,
                            options={**smooth, **phase}))  # fmt: skip
    return rows


def padded(stack):
    """``stack`` with empty slices added on top, up to a multiple of PAD_TO gaps."""
    extra = (-(len(stack) - 1)) % PAD_TO
    if not extra:
        return stack
    step = float(np.median(np.diff(stack.positions)))
    return dataclasses.replace(
        stack,
        images=np.concatenate([stack.images, np.zeros((extra, *stack.images.shape[1:]),
                                                       stack.images.dtype)]),
        positions=np.concatenate([stack.positions,
                                  stack.positions[-1] + step * np.arange(1, extra + 1)]),
        sources=tuple(stack.sources) + tuple(f"pad{k}" for k in range(extra)),
    )  # fmt: skip


def kept_stack(phantom, keep_every: int):
    """The kept slices' masks, and the removed slices' indices between them."""
    stack = padded(phantom.stack)
    kept = np.arange(0, len(stack), keep_every)
    removed = np.array([k for k in range(int(kept[-1])) if k % keep_every])
    return stack.take(kept, images=(stack.images[kept] > 0).astype(np.uint8)), removed


def held_out_dice(rec, phantom, removed: np.ndarray, upsample: int = 1) -> float:
    planes, _ = phase_at(rec.phase, rec.plane_positions, padded(phantom.stack).positions[removed])
    if upsample > 1:  # the fine pixels of each original pixel, averaged
        z, y, x = planes.shape
        planes = planes.reshape(z, y // upsample, upsample, x // upsample, upsample)
        planes = planes.mean(axis=(2, 4))
    truth = padded(phantom.stack).images[removed] > 0
    guess = planes > 0
    return float(2 * (guess & truth).sum() / max(guess.sum() + truth.sum(), 1))


def slicer_surface(masks):
    """3D Slicer's default closed surface of a label map (needs VTK), as a trimesh."""
    import trimesh
    import vtk
    from vtk.util import numpy_support

    data = np.pad(masks.images, 1).astype(np.uint8)  # (Z, Y, X), closed at every side
    image = vtk.vtkImageData()
    image.SetDimensions(data.shape[2], data.shape[1], data.shape[0])
    gaps = np.diff(masks.positions)
    image.SetSpacing(masks.spacing[1], masks.spacing[0], float(gaps.mean()))
    image.GetPointData().SetScalars(
        numpy_support.numpy_to_vtk(data.reshape(-1), deep=True, array_type=vtk.VTK_UNSIGNED_CHAR)
    )
    surface = vtk.vtkDiscreteFlyingEdges3D()
    surface.SetInputData(image)
    surface.SetValue(0, 1)
    smoother = vtk.vtkWindowedSincPolyDataFilter()
    smoother.SetInputConnection(surface.GetOutputPort())
    smoother.SetNumberOfIterations(20)
    smoother.SetPassBand(10.0 ** (-4.0 * 0.5))
    smoother.BoundarySmoothingOff()
    smoother.FeatureEdgeSmoothingOff()
    smoother.NonManifoldSmoothingOn()
    smoother.NormalizeCoordinatesOn()
    smoother.Update()
    poly = smoother.GetOutput()
    points = numpy_support.vtk_to_numpy(poly.GetPoints().GetData()).astype(np.float64)
    cells = numpy_support.vtk_to_numpy(poly.GetPolys().GetData()).reshape(-1, 4)[:, 1:]
    # index (x, y, z) of the padded grid -> the stack's world frame
    xyp = points - np.array([masks.spacing[1], masks.spacing[0], gaps.mean()])
    xyp[:, 0] /= masks.spacing[1]
    xyp[:, 1] /= masks.spacing[0]
    xyp[:, 2] += masks.positions[0]
    return trimesh.Trimesh(vertices=masks.to_world(xyp), faces=cells, process=True)


def _scores(mesh, phantom, *, dice: float, seconds: float, iterations: int) -> dict:
    """One row's figures: the mesh against the true surface, and what the run cost."""
    error = surface_error(mesh, phantom.truth_distance, true_area=phantom.true_area)
    return {
        "rms": error.rms,
        "p95": error.p95,
        "area": error.area_error,
        "dice": dice,
        "bodies": int(mesh.body_count),
        "volume": float(mesh.volume),
        "seconds": seconds,
        "iterations": iterations,
    }


def score_variant(variant: Variant, phantom, keep_every: int) -> dict:
    masks, removed = kept_stack(phantom, keep_every)
    started = time.perf_counter()
    options = {**(PRESETS["paper"] if variant.paper else DEFAULTS), **variant.options}
    if variant.method != "fch":
        options = {**DEFAULTS, **variant.options}  # a baseline: cubic cells, its smoothing
    upsample = options.pop("upsample", 1)
    masks = upsample_masks(masks, upsample)
    params = SolverParameters(**solver_values(options, nh=cubic_steps(masks)))
    rec = reconstruct(masks, params, method=variant.method)
    mesh = rec.to_mesh(field=options.get("mesh_field", "phase"))
    mesh = smooth_mesh(mesh, options.get("smooth", 0) * upsample**2)  # the same length in mm
    seconds = time.perf_counter() - started
    steps = int(sum(g.iterations for g in rec.gaps))
    dice = held_out_dice(rec, phantom, removed, upsample)
    return _scores(mesh, phantom, dice=dice, seconds=seconds, iterations=steps)


def cylinder_interior(keep_every: int) -> float:
    """The default's cross-section between two equal disks against the disk, in %.

    The straight cylinder's kept slices that hold its disk (every pair of them two equal
    disks), rebuilt with the defaults; the inside area of every plane between two slices
    (the phase > 0, in pixels) against the slices' own, averaged: the volume error of a
    straight piece of tube, with no cap in it.
    """
    phantom = make_phantom("straight_cylinder", spacing=SPACING, slice_spacing=1.0)
    masks, _ = kept_stack(phantom, keep_every)
    full = np.flatnonzero(masks.images.reshape(len(masks), -1).any(axis=1))
    disks = masks.take(full)
    params = SolverParameters(**solver_values(DEFAULTS, nh=cubic_steps(disks)))
    rec = reconstruct(disks, params)
    inside = (rec.phase > 0).reshape(len(rec.phase), -1).sum(axis=1)
    between = np.ones(len(inside), bool)
    between[:: params.nh] = False
    return float(100.0 * (inside[between].mean() / disks.images[0].sum() - 1.0))


def slicer_row(phantom, keep_every: int) -> dict | None:
    try:
        import vtk  # noqa: F401
    except ImportError:
        return None
    masks, _ = kept_stack(phantom, keep_every)
    started = time.perf_counter()
    mesh = slicer_surface(masks)
    seconds = time.perf_counter() - started
    return _scores(mesh, phantom, dice=math.nan, seconds=seconds, iterations=0)


def _mean(values: list) -> float:
    """Mean of the known values (None: not known for that shape, e.g. an area)."""
    known = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    return float(np.mean(known)) if known else math.nan


def table(headers: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def fmt(value: float, spec: str) -> str:
    missing = value is None or (isinstance(value, float) and math.isnan(value))
    return "-" if missing else format(value, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "surface-study.md")
    parser.add_argument(
        "--rows",
        default="",
        help="only the rows whose names hold one of "
        "these comma-separated words (a probe; the doc needs them all)",
    )
    args = parser.parse_args()
    logging.getLogger("fracrecon").setLevel(logging.ERROR)
    shapes = ("sphere", "torus") if args.quick else tuple(PHANTOMS)
    ks = (4,) if args.quick else KS
    rows = variants()
    if args.rows:
        rows = [v for v in rows if any(w in v.name for w in args.rows.split(","))]
    started = time.perf_counter()
    results: dict[tuple[str, str, int], dict] = {}
    for shape in shapes:
        phantom = make_phantom(shape, spacing=SPACING, slice_spacing=1.0)
        for k in ks:
            for variant in rows:
                results[(variant.name, shape, k)] = score_variant(variant, phantom, k)
            slicer = slicer_row(phantom, k)
            if slicer is not None:
                results[("slicer (raw label map, windowed sinc)", shape, k)] = slicer
            print(f"{shape} K={k} done ({time.perf_counter() - started:.0f} s)", flush=True)
    names = [v.name for v in rows] + sorted({n for n, _, _ in results} - {v.name for v in rows})
    out = [
        "# Surface study (issue 12)",
        "",
        f"Generated by `python docs/make_surface_study.py`{' --quick' if args.quick else ''}; "
        f"do not edit by hand. Machine: {platform.machine()}, CPython "
        f"{platform.python_version()}, numpy {np.__version__}; "
        f"{time.perf_counter() - started:.0f} s in all.",
        "",
        "Each phantom on 1 mm pixels and 1 mm slices, every K-th slice kept (K mm gaps); "
        "the mesh against the true surface (RMS and 95th percentile of the distance from "
        "area-weighted mesh samples, mm; area error %), the phase at the removed slices "
        "against their truth (held-out Dice). Means over the shapes: " + ", ".join(shapes) + ".",
        "",
    ]
    for k in ks:
        body = []
        for name in names:
            cells = [results[(name, s, k)] for s in shapes if (name, s, k) in results]
            if not cells:
                continue
            mean = {key: _mean([c[key] for c in cells]) for key in cells[0]}
            body.append([
                name, fmt(mean["rms"], ".3f"), fmt(mean["p95"], ".3f"),
                fmt(mean["area"], "+.1f"), fmt(mean["dice"], ".3f"),
                f"{mean['seconds']:.2f}",
            ])  # fmt: skip
        out += [f"## K = {k} (gaps of {k} mm)", ""]
        out += table(["method", "RMS mm", "p95 mm", "area %", "Dice", "s per case"], body)
        out += [""]
    out += ["## The acceptance checks of issue 12", ""]
    checks = []
    cylinder = make_phantom("straight_cylinder", spacing=SPACING, slice_spacing=1.0)
    cylinder_volume = cylinder.volume  # pi r^2 h
    for k in ks:
        disk = results.get(("fch default", "moving_disk", k))
        whole = results.get(("fch default", "straight_cylinder", k))
        checks.append([
            k, "-" if disk is None else disk["bodies"], f"{cylinder_interior(k):+.2f}",
            "-" if whole is None else f"{100 * (whole['volume'] / cylinder_volume - 1):+.1f}",
        ])  # fmt: skip
    out += table(
        ["K", "moving disk: bodies of the default", "straight cylinder between two disks: "
         "default's cross-section area error %", "whole straight cylinder (ends in the gaps "
         "beyond its end slices): default's volume error %"], checks,
    )  # fmt: skip
    out += [""]
    out += ["## Every case", ""]
    body = []
    for (name, shape, k), r in results.items():
        body.append([
            shape, k, name, fmt(r["rms"], ".3f"), fmt(r["p95"], ".3f"), fmt(r["area"], "+.1f"),
            fmt(r["dice"], ".3f"), r["bodies"], r["iterations"],
        ])  # fmt: skip
    headers = ["shape", "K", "method", "RMS mm", "p95 mm", "area %", "Dice", "bodies", "steps"]
    out += table(headers, body)
    args.out.write_text("\n".join(out) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
