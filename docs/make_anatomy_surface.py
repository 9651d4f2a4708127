"""docs/anatomy-surface.md: the mesh of real folded anatomy against its true surface.

Run from the repository root (needs nilearn, a docs dependency, for the MNI maps)::

    python docs/make_anatomy_surface.py            # writes docs/anatomy-surface.md
    python docs/make_anatomy_surface.py --quick    # white matter, K = 4 only (a probe)

The MNI ICBM152 2009 white-matter and grey-matter probability maps (the nilearn wheel,
offline; 1 mm), and their sum (the cerebrum: its surface is the pial surface), each
normalised to a maximum of 1:

- **Truth**: the 0.5 iso-surface of the map, brought to 0.25 mm by its cubic spline
  (``scipy.ndimage.zoom``, order 3) and meshed by skimage's marching cubes at 0.5.
- **Masks**: the map above 0.5 on its own 1 mm grid, in a crop of :data:`BLOCK` mm of
  each hemisphere's cortex (folded; :data:`CORNERS`) grown by :data:`MARGIN` mm on every
  side; every K-th axial slice is kept (K = 2, 4: 2 and 4 mm gaps). The stack has 1 mm
  pixels and its positions are z in mm, so every mesh is in the crop's index mm, the
  truth's frame.
- **Meshes**: fracrecon's own pipeline as ``fracrecon run`` goes through it with the
  defaults (:data:`fracrecon.presets.DEFAULTS`): :func:`fracrecon.pipeline.reconstruct`,
  the mesh of the default's mesh field, its Taubin passes, and
  :func:`fracrecon.mesh.settle_mesh`; one lever changed per row, as in
  docs/surface-study.md. The baselines are meshed the same way; 3D Slicer's surface of
  the raw label map (the kept slices as K mm voxels, discrete flying edges and windowed
  sinc, :func:`make_surface_study.slicer_surface`) when VTK is installed.
- **Scores**, only inside the central block (so at least :data:`MARGIN` mm from the
  crop's faces, where the meshes close the crop and the truth does not), in both
  directions: area-weighted samples of the mesh (:func:`fracrecon.compare.surface_samples`,
  0.25 mm lattice) to the truth, and the truth's vertices (weighted by a third of their
  triangles' area) to the mesh; each distance is the exact point-to-triangle distance to
  the triangles of the 4 nearest samples of the other surface (a k-d tree). RMS and
  95th percentile (area-weighted) of each direction, and their symmetric RMS (the root
  mean square of the two); the area error is the mesh's area inside the block against
  the truth's. (:func:`fracrecon.metrics.surface_error` takes a
  distance callable but scores the whole mesh and one direction only, so the crop
  exclusion and the reverse direction are done here.)
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))

from make_surface_study import Variant, fmt, slicer_surface, table  # noqa: E402

from fracrecon.baselines import BASELINES  # noqa: E402
from fracrecon.compare import surface_samples  # noqa: E402
from fracrecon.mesh import settle_mesh, smooth_mesh  # noqa: E402
from fracrecon.metrics import weighted_percentile  # noqa: E402
from fracrecon.pipeline import cubic_steps, reconstruct  # noqa: E402
from fracrecon.pool import shared_pool  # noqa: E402
from fracrecon.presets import DEFAULTS, solver_values  # noqa: E402
from fracrecon.solver import SolverParameters  # noqa: E402
from fracrecon.stack import SliceStack  # noqa: E402

#: each scored block's low corner, MNI voxel indices (x, y, z) of the 1 mm maps: a
#: hemisphere's lateral and superior cortex (x 20-84 is left of the midline at 98, x
#: 112-176 its mirror on the right)
CORNERS = {"left hemisphere": (20, 80, 90), "right hemisphere": (112, 80, 90)}
#: the scored block's side, mm
BLOCK = 64
#: mm of map round the block in the masks (the solve's FFT box would otherwise wrap the
#: anatomy cut at one face onto the opposite one); nothing within it is scored
MARGIN = 4
#: truth grid step, mm, and the extra map round the masks' crop its spline is filtered on
STEP = 0.25
SPLINE_PAD = 4
KS = (2, 4)
JOBS = 2
SLICER = "Slicer's surface of the raw label map"
PIAL = "grey + white matter (pial surface)"


def variants() -> list[Variant]:
    smooth = {"smooth": DEFAULTS["smooth"]}
    rows = [
        Variant("fch default"),
        Variant("default's start (0 steps)", options={"max_iter": 0}),
        Variant("default meshed by distance (--mesh-field distance)",
                options={"mesh_field": "distance"}),
        Variant("default with --init aligned", options={"init": "aligned"}),
        Variant("--init aligned --mesh-field distance (the default before issue 23's fold)",
                options={"init": "aligned", "mesh_field": "distance"}),
        Variant("default with the steady flow", options={"flow_time": None}),
        Variant("default with the two-slice start", options={"start_slices": 2}),
        Variant("default with --init parts", options={"init": "parts"}),
    ]  # fmt: skip
    for method in ("sdf", "mci", "nearest"):
        if method in BASELINES:
            rows.append(Variant(f"{method}, smoothed", method=method, options=smooth))
    return rows


#: The tissues scored, each a map of :func:`load_maps`: the white matter's surface, the
#: grey matter's (its pial side and its side on the white matter), and the pial surface
#: alone (the two together, the cerebrum's outer surface).
TISSUES = ("white matter", "grey matter", PIAL)


def load_maps() -> dict[str, np.ndarray]:
    """The WM and GM probability maps and their sum (:data:`PIAL`), (x, y, z) float64,
    each normalised to max 1."""
    try:
        from nilearn import datasets
    except ImportError:
        raise SystemExit(
            "docs/make_anatomy_surface.py needs nilearn (pip install nilearn)"
        ) from None
    raw = {}
    for name, load in (("white matter", datasets.load_mni152_wm_template),
                       ("grey matter", datasets.load_mni152_gm_template)):  # fmt: skip
        raw[name] = np.asanyarray(load(resolution=1).dataobj, dtype=np.float64)
    raw[PIAL] = raw["white matter"] + raw["grey matter"]
    return {name: data / data.max() for name, data in raw.items()}


def crop_origin(corner: tuple) -> np.ndarray:
    """MNI voxel (x, y, z) of the masks' crop's index 0: the frame of every mesh."""
    return np.asarray(corner) - MARGIN


def masks_of(prob: np.ndarray, corner: tuple) -> np.ndarray:
    """(z, y, x) uint8: the map above 0.5 in the masks' crop, 1 mm."""
    lo = crop_origin(corner)
    n = BLOCK + 2 * MARGIN + 1
    crop = prob[lo[0] : lo[0] + n, lo[1] : lo[1] + n, lo[2] : lo[2] + n]
    return np.ascontiguousarray((crop > 0.5).astype(np.uint8).transpose(2, 1, 0))


def truth_mesh(prob: np.ndarray, corner: tuple):
    """The 0.5 iso-surface of the map's cubic spline at STEP mm, in the crop's frame."""
    import trimesh
    from scipy import ndimage
    from skimage.measure import marching_cubes

    lo = crop_origin(corner) - SPLINE_PAD
    n = BLOCK + 2 * MARGIN + 2 * SPLINE_PAD + 1
    region = prob[lo[0] : lo[0] + n, lo[1] : lo[1] + n, lo[2] : lo[2] + n]
    fine = round((n - 1) / STEP) + 1  # output i at input i * STEP exactly
    up = ndimage.zoom(region, fine / n, order=3, mode="mirror", grid_mode=False,
                      output=np.float32)  # fmt: skip
    cut = round(SPLINE_PAD / STEP)  # the spline's boundary rows off again
    up = up[cut:-cut, cut:-cut, cut:-cut]
    vertices, faces, _, _ = marching_cubes(up, 0.5, spacing=(STEP,) * 3)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)  # (x, y, z)


class Target:
    """Distances to a surface: exact to the triangles of a point's 4 nearest samples."""

    def __init__(self, mesh, samples: np.ndarray, owners: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.triangles = np.asarray(mesh.triangles, dtype=np.float64)
        self.owners = owners
        self.tree = cKDTree(samples, balanced_tree=False, compact_nodes=False)

    def distance(self, points: np.ndarray) -> np.ndarray:
        from trimesh.triangles import closest_point

        near, index = self.tree.query(points, k=4, workers=JOBS)
        best = near[:, 0].copy()
        for column in range(4):
            closest = closest_point(self.triangles[self.owners[index[:, column]]], points)
            best = np.minimum(best, np.linalg.norm(closest - points, axis=1))
        return best


def inside(points: np.ndarray) -> np.ndarray:
    """Whether points (crop frame, mm) are in the scored block."""
    return np.all((points >= MARGIN) & (points <= MARGIN + BLOCK), axis=1)


def vertex_weights(mesh) -> np.ndarray:
    """A third of the area of every triangle at each vertex."""
    weights = np.zeros(len(mesh.vertices))
    for corner in range(3):
        np.add.at(weights, mesh.faces[:, corner], mesh.area_faces / 3)
    return weights


class Truth:
    """A tissue's true surface, ready to score meshes against."""

    def __init__(self, prob: np.ndarray, corner: tuple) -> None:
        mesh = truth_mesh(prob, corner)
        self.faces = len(mesh.faces)
        self.target = Target(mesh, mesh.triangles_center, np.arange(len(mesh.faces)))
        keep = inside(mesh.vertices)
        self.points = np.asarray(mesh.vertices)[keep]
        self.weights = vertex_weights(mesh)[keep]
        self.area = float(self.weights.sum())

    def score(self, mesh) -> dict:
        points, owners = surface_samples(mesh, STEP)
        counts = np.bincount(owners, minlength=len(mesh.faces))
        weights = np.asarray(mesh.area_faces)[owners] / counts[owners]
        keep = inside(points)
        there = self.target.distance(points[keep])
        back = Target(mesh, points, owners).distance(self.points)
        w = weights[keep]
        return {
            "rms": math.sqrt(float(np.dot(w, there**2) / w.sum())),
            "p95": weighted_percentile(there, w, 95.0),
            "back_rms": math.sqrt(float(np.dot(self.weights, back**2) / self.area)),
            "back_p95": weighted_percentile(back, self.weights, 95.0),
            "area": 100.0 * (float(w.sum()) / self.area - 1.0),
            "bodies": int(mesh.body_count),
        }


def kept(masks: np.ndarray, keep_every: int) -> SliceStack:
    """Every ``keep_every``-th axial slice, at z mm, 1 mm pixels."""
    z = np.arange(0, len(masks), keep_every)
    return SliceStack(masks[z], positions=z.astype(np.float64), spacing=(1.0, 1.0))


def run_variant(variant: Variant, stack: SliceStack, pool) -> tuple[object, float]:
    """The mesh ``fracrecon run`` makes of ``stack`` with the row's options, and seconds."""
    started = time.perf_counter()
    options = {**DEFAULTS, **variant.options}
    params = SolverParameters(**solver_values(options, nh=cubic_steps(stack)))
    keep = options["mesh_field"] == "anchored"  # as `run` asks for them
    rec = reconstruct(
        stack, params, method=variant.method, jobs=JOBS, executor=pool, keep_starts=keep
    )
    mesh = smooth_mesh(rec.to_mesh(field=options["mesh_field"]), options["smooth"])
    mesh = settle_mesh(mesh, min_volume=options["min_volume"])
    return mesh, time.perf_counter() - started


def warm_up(masks: np.ndarray, rows: list[Variant], pool) -> None:
    """One untimed run of every method on a few slices, so that no row's seconds hold the
    pool's start or a baseline's first import (ITK for mci)."""
    stack = kept(masks[: 4 * 3 + 1], 4)
    for method in dict.fromkeys(v.method for v in rows):
        run_variant(Variant(method, method=method), stack, pool)


def slicer_mesh(stack: SliceStack):
    try:
        import vtk  # noqa: F401
    except ImportError:
        return None, math.nan
    started = time.perf_counter()
    mesh = slicer_surface(stack)
    return mesh, time.perf_counter() - started


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu}, {cores} cores; CPython {platform.python_version()}, numpy {np.__version__}"


DEFAULT, START = "fch default", "default's start (0 steps)"


def symmetric(r: dict) -> float:
    """The root mean square of the two directions' RMS (a dropped fold counts as a bump)."""
    return math.sqrt((r["rms"] ** 2 + r["back_rms"] ** 2) / 2.0)


def measure(maps: dict, ks: tuple, rows: list[Variant], started: float) -> tuple[dict, dict]:
    """Every row's scores, keyed (row, region, tissue, K), and the truths' areas."""
    results: dict[tuple[str, str, str, int], dict] = {}
    areas: dict[tuple[str, str], float] = {}
    with shared_pool(JOBS) as pool:
        for region, corner in CORNERS.items():
            for tissue, prob in maps.items():
                truth = Truth(prob, corner)
                areas[(region, tissue)] = truth.area
                masks = masks_of(prob, corner)
                if not results:
                    warm_up(masks, rows, pool)
                print(f"{region}, {tissue}: truth {truth.faces} triangles, {truth.area:.0f} "
                      f"mm^2 ({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
                for k in ks:
                    stack = kept(masks, k)
                    for variant in rows:
                        mesh, seconds = run_variant(variant, stack, pool)
                        key = (variant.name, region, tissue, k)
                        results[key] = {**truth.score(mesh), "seconds": seconds}
                        print(f"  K={k} {variant.name}: sym {symmetric(results[key]):.3f} "
                              f"({time.perf_counter() - started:.0f} s)", flush=True)  # fmt: skip
                    mesh, seconds = slicer_mesh(stack)
                    if mesh is not None:
                        key = (SLICER, region, tissue, k)
                        results[key] = {**truth.score(mesh), "seconds": seconds}
    return results, areas


def summary(results: dict, ks: tuple) -> list[str]:
    """The default against its start and Slicer, symmetric RMS, every block and gap."""
    body, checks = [], []
    for region in CORNERS:
        for tissue in TISSUES:
            for k in ks:
                got = {n: results.get((n, region, tissue, k)) for n in (DEFAULT, START, SLICER)}
                if got[DEFAULT] is None:
                    continue
                d, st = symmetric(got[DEFAULT]), symmetric(got[START])
                sl = symmetric(got[SLICER]) if got[SLICER] else math.nan
                body.append([region, tissue, f"{k} mm", f"{d:.3f}", f"{st:.3f}", f"{sl:.3f}",
                             f"{d / sl:.2f}x", f"{d - st:+.3f}"])  # fmt: skip
                checks.append((d / sl, d - st))
    headers = ["block", "tissue", "gap", "default", "its start", "Slicer", "default / Slicer",
               "default - start"]  # fmt: skip
    out = ["## Summary: symmetric RMS, mm", ""]
    out += ["The root mean square of the two directions' RMS (mesh → truth and truth → "
            "mesh), as the rows below give them.", ""]  # fmt: skip
    out += table(headers, body) + [""]
    if checks:
        worst = max(c[0] for c in checks)
        out += [f"- Worst default / Slicer: {worst:.2f}x.",
                f"- Largest default − start: {max(c[1] for c in checks):+.3f} mm.", ""]  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "anatomy-surface.md")
    args = parser.parse_args()
    logging.getLogger("fracrecon").setLevel(logging.ERROR)
    started = time.perf_counter()
    maps = load_maps()
    if args.quick:
        maps = {"white matter": maps["white matter"]}
    ks = (4,) if args.quick else KS
    rows = variants()
    results, areas = measure(maps, ks, rows, started)
    total = time.perf_counter() - started
    blocks = "; ".join(
        f"{region}: x {c[0]}-{c[0] + BLOCK}, y {c[1]}-{c[1] + BLOCK}, z {c[2]}-{c[2] + BLOCK}"
        for region, c in CORNERS.items()
    )
    out = [
        "# Real folded anatomy against its true surface",
        "",
        f"Generated by `python docs/make_anatomy_surface.py`{' --quick' if args.quick else ''}; "
        f"do not edit by hand. Machine: {machine()}; {total:.0f} s in all.",
        "",
        "The MNI ICBM152 2009 tissue probability maps (nilearn, offline, 1 mm): white "
        "matter, grey matter (its surface is both its pial side and its side on the white "
        "matter) and the two summed (grey + white matter: its surface is the pial "
        "surface), each normalised to a maximum of 1. **Truth**: the map's 0.5 iso-surface, "
        "the map "
        f"brought to {STEP} mm by its cubic spline and meshed by marching cubes. **Masks**: "
        "the map above 0.5 on its own 1 mm grid, every K-th axial slice kept (K mm gaps), "
        "meshed by fracrecon's pipeline as `fracrecon run` does with the defaults (one "
        "lever changed per row), by the baselines with the default's mesh field and "
        "smoothing, and by 3D Slicer's surface of the raw label map (VTK).",
        "",
        f"**Crops**: two {BLOCK} mm blocks of MNI voxels ({blocks}), each a hemisphere's "
        "lateral and superior cortex: folded gyri and sulci; the masks hold "
        f"{MARGIN} mm more map on every side, and only the block is scored, so nothing "
        f"within {MARGIN} mm of the crop's faces (where the meshes close the crop and the "
        "truth does not) counts. True area in each block: "
        + ", ".join(f"{r}, {t} {a:.0f} mm²" for (r, t), a in areas.items())
        + ".",
        "",
        "**Scores**: mesh → truth is over area-weighted samples of the mesh (0.25 mm "
        "lattice), truth → mesh over the truth's vertices weighted by area (a dropped "
        "fold costs there). Each distance, in mm, is the point-to-triangle distance to the "
        "triangles of the 4 nearest samples of the other surface (exact in practice). "
        "RMS and p95 (area-weighted 95th percentile) of each direction, their symmetric "
        "RMS (the root mean square of the two RMS), the mesh's area in the block "
        "against the truth's, the mesh's bodies (connected pieces, over the whole crop), "
        f"and the seconds of the solve and mesh (`--jobs {JOBS}`; the pool and the baselines' "
        "imports warmed up first).",
        "",
    ]
    out += summary(results, ks)
    out += tables(results, rows, ks)
    args.out.write_text("\n".join(out) + "\n")
    print(f"wrote {args.out} ({total:.0f} s)")


def tables(results: dict, rows: list[Variant], ks: tuple) -> list[str]:
    """One table of every row per block, tissue and gap."""
    names = [v.name for v in rows] + [SLICER]
    headers = ["method", "mesh→truth RMS mm", "p95 mm", "truth→mesh RMS mm", "p95 mm",
               "symmetric RMS mm", "area %", "bodies", "s"]  # fmt: skip
    out = []
    for region in CORNERS:
        for tissue in TISSUES:
            for k in ks:
                body = []
                for name in names:
                    r = results.get((name, region, tissue, k))
                    if r is None:
                        continue
                    body.append([
                        name, fmt(r["rms"], ".3f"), fmt(r["p95"], ".3f"),
                        fmt(r["back_rms"], ".3f"), fmt(r["back_p95"], ".3f"),
                        fmt(symmetric(r), ".3f"), fmt(r["area"], "+.1f"), r["bodies"],
                        fmt(r["seconds"], ".1f"),
                    ])  # fmt: skip
                if body:
                    out += [f"## {region}, {tissue}, K = {k} (gaps of {k} mm)", ""]
                    out += table(headers, body) + [""]
    return out


if __name__ == "__main__":
    main()
