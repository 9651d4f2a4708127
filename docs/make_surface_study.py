"""The surface study of issue 12: every lever and method against the true surface.

Run from the repository root::

    python docs/make_surface_study.py            # writes docs/surface-study.md
    python docs/make_surface_study.py --quick    # two shapes, K = 4 only (a smoke test)
    python docs/make_surface_study.py --cases rib_cage,vessel_tree --ks 4 --out /tmp/s.md

Every phantom of :mod:`fracrecon.phantoms` is sampled on 1 mm pixels and 1 mm slices;
every K-th slice is kept (K = 2, 4, 8: gaps of K mm, as a radiologist's every-few-slices
masks are) and the kept stack is rebuilt by each method. The mesh is scored against the
phantom's true surface both ways, so that a dropped part costs as much as a bump:

- mesh to truth (:func:`fracrecon.metrics.surface_error`): RMS and 95th percentile of
  the distance from area-weighted mesh samples to the true surface, and the area error;
- truth to mesh (:class:`TruthSamples`): RMS and 95th percentile of the distance from
  the vertices of the phantom's reference surface (marching cubes of its level function
  at 0.2 mm, :meth:`fracrecon.phantoms.Phantom.reference_surface`; each vertex weighted
  by a third of the area of its triangles) to the mesh;
- the volume error (the mesh's enclosed volume against the phantom's analytic one) and
  the number of bodies of the mesh against the solid's (:attr:`Phantom.bodies`);
- the phase at the removed slices against their truth (held-out Dice, pooled).

The tables by K are means over the eight shapes of issue 12 (:data:`MEAN_SHAPES`), so
their figures stay comparable as phantoms are added; the others (the rib cage and the
vessel tree of issue 23) have a table each.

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
from fracrecon.compare import surface_samples  # noqa: E402
from fracrecon.evaluate import phase_at  # noqa: E402
from fracrecon.mesh import smooth_mesh  # noqa: E402
from fracrecon.metrics import surface_error, weighted_percentile  # noqa: E402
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
#: the shapes the tables by K average over: the phantoms of issue 12
MEAN_SHAPES = (
    "oblique_ellipsoid", "torus", "bent_tube", "branching_tube", "touching_blobs", "sphere",
    "straight_cylinder", "moving_disk",
)  # fmt: skip
#: nearest mesh samples whose triangles are measured to, per true-surface point
NEIGHBOURS = 4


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
        Variant("default meshed by distance (--mesh-field distance)",
                options={"mesh_field": "distance"}),  # fmt: skip
        Variant("default meshed from the phase", options=phase),
        Variant("default's start meshed from the phase", options={"max_iter": 0, **phase}),
        Variant("default with upsample 2", options={"upsample": 2}),
        Variant("default with the flow at the ends", options={"ends": "flow"}),
        Variant("default with the flow to the steady state", options={"flow_time": None}),
        Variant("default with the two-slice start", options={"start_slices": 2}),
        Variant("two-slice start, steady flow (the old default)",
                options={"start_slices": 2, "flow_time": None}),
        Variant("default with the aligned start (--init aligned)", options={"init": "aligned"}),
        Variant("aligned start meshed by distance (--init aligned --mesh-field distance)",
                options={"init": "aligned", "mesh_field": "distance"}),  # fmt: skip
        Variant("default with the per-part start (--init parts)", options={"init": "parts"}),
        Variant("default with the fold start (--init fold)", options={"init": "fold"}),
        Variant("the fold start (--init fold, 0 steps)", options={"init": "fold", "max_iter": 0}),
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


def held_out_dice(rec, phantom, removed: np.ndarray, upsample: int = 1, field="phase") -> float:
    """Dice at the removed slices of the inside of ``field``, as ``run --label-map``."""
    positions = padded(phantom.stack).positions[removed]
    planes, _ = phase_at(rec.full_field(field), rec.plane_positions, positions)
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


class TruthSamples:
    """Area-weighted points of a phantom's true surface, to measure a mesh from.

    The vertices of the phantom's reference surface (within about 0.01 mm of the true
    surface on its smooth parts, 0.12 mm at sharp rims: :mod:`fracrecon.phantoms`), each
    weighted by a third of the area of its triangles. The distance of a point to a mesh
    is the exact point-to-triangle distance to the triangles of its ``NEIGHBOURS``
    nearest samples of the mesh (:func:`fracrecon.compare.surface_samples`, a quarter
    of the mean edge apart): never below the true distance, never above the distance to
    the nearest sample, so within a quarter edge of it, and exact in practice.
    """

    def __init__(self, phantom) -> None:
        reference = phantom.reference_surface()
        self.points = np.asarray(reference.vertices, dtype=np.float64)
        self.weights = np.zeros(len(self.points))
        for corner in range(3):
            np.add.at(self.weights, reference.faces[:, corner], reference.area_faces / 3)

    def to_mesh(self, mesh) -> tuple[float, float]:
        """RMS and 95th percentile (mm, area-weighted) of the distance to ``mesh``."""
        from scipy.spatial import cKDTree
        from trimesh.triangles import closest_point

        spacing = float(np.mean(mesh.edges_unique_length)) / 4
        samples, owners = surface_samples(mesh, spacing)
        tree = cKDTree(samples, balanced_tree=False, compact_nodes=False)
        near, index = tree.query(self.points, k=NEIGHBOURS, workers=-1)
        triangles = np.asarray(mesh.triangles, dtype=np.float64)
        best = near[:, 0].copy()
        for column in range(NEIGHBOURS):
            closest = closest_point(triangles[owners[index[:, column]]], self.points)
            best = np.minimum(best, np.linalg.norm(closest - self.points, axis=1))
        rms = math.sqrt(float(np.dot(self.weights, best**2) / self.weights.sum()))
        return rms, weighted_percentile(best, self.weights, 95.0)


_TRUTH: dict[str, TruthSamples] = {}


def truth_samples(phantom) -> TruthSamples:
    """The phantom's :class:`TruthSamples`, made once per shape."""
    if phantom.name not in _TRUTH:
        _TRUTH[phantom.name] = TruthSamples(phantom)
    return _TRUTH[phantom.name]


def _scores(mesh, phantom, *, dice: float, seconds: float, iterations: int) -> dict:
    """One row's figures: the mesh against the true surface both ways, its volume and
    bodies against the solid's, and what the run cost."""
    error = surface_error(mesh, phantom.truth_distance, true_area=phantom.true_area)
    back_rms, back_p95 = truth_samples(phantom).to_mesh(mesh)
    volume = float(mesh.volume)
    return {
        "rms": error.rms,
        "p95": error.p95,
        "back_rms": back_rms,
        "back_p95": back_p95,
        "area": error.area_error,
        "dice": dice,
        "bodies": int(mesh.body_count),
        "true_bodies": int(phantom.bodies),
        "bodies_right": float(int(mesh.body_count) == int(phantom.bodies)),
        "volume": volume,
        "volume_error": 100.0 * (volume / phantom.volume - 1.0),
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
    field = options.get("mesh_field", "phase")
    mesh = rec.to_mesh(field=field)
    mesh = smooth_mesh(mesh, options.get("smooth", 0) * upsample**2)  # the same length in mm
    seconds = time.perf_counter() - started
    steps = int(sum(g.iterations for g in rec.gaps))
    dice = held_out_dice(rec, phantom, removed, upsample, field)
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


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="sphere and torus at K = 4")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "surface-study.md")
    parser.add_argument(
        "--rows",
        default="",
        help="only the rows whose names hold one of "
        "these comma-separated words (a probe; the doc needs them all)",
    )
    parser.add_argument(
        "--cases",
        default="",
        help="only these comma-separated phantoms (a probe; the doc needs them all): "
        + ", ".join(PHANTOMS),
    )
    parser.add_argument(
        "--ks", default="", help="only these comma-separated K (a probe; the doc needs 2,4,8)"
    )
    args = parser.parse_args()
    if args.cases:
        unknown = sorted(set(args.cases.split(",")) - set(PHANTOMS))
        if unknown:
            parser.error(
                f"unknown phantoms {', '.join(unknown)}; choose from {', '.join(PHANTOMS)}"
            )
    return args


_HEADERS = [
    "RMS mm", "p95 mm", "truth→mesh RMS mm", "truth→mesh p95 mm", "area %", "volume %", "Dice",
]  # fmt: skip


def _cells(r: dict) -> list[str]:
    """The figures every table shows, in the order of ``_HEADERS``."""
    return [
        fmt(r["rms"], ".3f"), fmt(r["p95"], ".3f"), fmt(r["back_rms"], ".3f"),
        fmt(r["back_p95"], ".3f"), fmt(r["area"], "+.1f"), fmt(r["volume_error"], "+.1f"),
        fmt(r["dice"], ".3f"),
    ]  # fmt: skip


def _mean_table(names: list[str], results: dict, shapes: list[str], k: int) -> list[str]:
    """Means over ``shapes`` at K, one row per method (bodies: the shapes it got right)."""
    body = []
    for name in names:
        cells = [results[(name, s, k)] for s in shapes if (name, s, k) in results]
        if not cells:
            continue
        mean = {key: _mean([c[key] for c in cells]) for key in cells[0]}
        right = sum(int(c["bodies_right"]) for c in cells)
        body.append([name, *_cells(mean), f"{right}/{len(cells)}", f"{mean['seconds']:.2f}"])
    return table(["method", *_HEADERS, "bodies right", "s per case"], body)


def _shape_table(names: list[str], results: dict, shape: str, k: int) -> list[str]:
    """One shape at K, one row per method."""
    body = []
    for name in names:
        r = results.get((name, shape, k))
        if r is not None:
            bodies = f"{r['bodies']}/{r['true_bodies']}"
            body.append([name, *_cells(r), bodies, r["iterations"], f"{r['seconds']:.2f}"])
    return table(["method", *_HEADERS, "bodies (mesh/truth)", "steps", "s"], body)


def _run(shapes: tuple[str, ...], ks: tuple[int, ...], rows: list[Variant]) -> dict:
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
    return results


def _checks(results: dict, ks: tuple[int, ...]) -> list[str]:
    """The acceptance checks of issue 12."""
    out = ["## The acceptance checks of issue 12", ""]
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
    return out + [""]


def main() -> None:
    args = _arguments()
    logging.getLogger("fracrecon").setLevel(logging.ERROR)
    shapes = ("sphere", "torus") if args.quick else tuple(PHANTOMS)
    if args.cases:
        shapes = tuple(s for s in PHANTOMS if s in args.cases.split(","))
    ks = (4,) if args.quick else KS
    if args.ks:
        ks = tuple(int(k) for k in args.ks.split(","))
    rows = variants()
    if args.rows:
        rows = [v for v in rows if any(w in v.name for w in args.rows.split(","))]
    started = time.perf_counter()
    results = _run(shapes, ks, rows)
    names = [v.name for v in rows] + sorted({n for n, _, _ in results} - {v.name for v in rows})
    averaged = [s for s in shapes if s in MEAN_SHAPES]
    others = [s for s in shapes if s not in MEAN_SHAPES]
    flags = " ".join(
        [*(["--quick"] if args.quick else [])]
        + [f"--{key} {getattr(args, key)}" for key in ("cases", "ks", "rows") if getattr(args, key)]
    )
    out = [
        "# Surface study (issue 12)",
        "",
        f"Generated by `python docs/make_surface_study.py{' ' + flags if flags else ''}`; "
        f"do not edit by hand. Machine: {platform.machine()}, CPython "
        f"{platform.python_version()}, numpy {np.__version__}; "
        f"{time.perf_counter() - started:.0f} s in all.",
        "",
        "Each phantom on 1 mm pixels and 1 mm slices, every K-th slice kept (K mm gaps). "
        "The mesh against the true surface both ways, so that a dropped part costs as much "
        "as a bump: RMS and 95th percentile (mm) of the distance from area-weighted mesh "
        "samples to the true surface (RMS, p95) and from area-weighted samples of the true "
        "surface to the mesh (truth→mesh); area and volume error %; the phase at the "
        "removed slices against their truth (held-out Dice; the inside of each row's mesh "
        "field, as `run --label-map` writes it); the mesh's bodies against the "
        "solid's. Means over the shapes: " + ", ".join(averaged or ["none run"]) + "; "
        + (", ".join(others) if others else "no other shapes") + " in tables of their own.",
        "",
        "Real folded anatomy (the MNI ICBM152 white and grey matter, a 64 mm block of "
        "each hemisphere, 2 and 4 mm gaps, scored both ways against the maps' spline "
        "surfaces, with 3D Slicer's surface of the raw slices) is in "
        "[anatomy-surface.md](anatomy-surface.md) (`python docs/make_anatomy_surface.py`).",
        "",
    ]  # fmt: skip
    for k in ks:
        out += [f"## K = {k} (gaps of {k} mm)", ""]
        if averaged:
            out += _mean_table(names, results, averaged, k) + [""]
        for shape in others:
            phantom = make_phantom(shape, spacing=SPACING, slice_spacing=1.0)
            out += [f"### {shape} at K = {k}", "", f"{phantom.description}.", ""]
            out += _shape_table(names, results, shape, k) + [""]
    out += _checks(results, ks)
    out += ["## Every case", ""]
    body = []
    for (name, shape, k), r in results.items():
        body.append([shape, k, name, *_cells(r), f"{r['bodies']}/{r['true_bodies']}",
                     r["iterations"]])  # fmt: skip
    out += table(["shape", "K", "method", *_HEADERS, "bodies (mesh/truth)", "steps"], body)
    args.out.write_text("\n".join(out) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
