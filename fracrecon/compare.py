"""Compare a new surface with a reference: volume, area, overlap, surface distance.

The library behind ``fracrecon compare NEW REF`` (regression checks in CI). Both inputs
are meshes (``.stl``, ``.obj``, ``.ply``) or NIfTI volumes (``.nii``, ``.nii.gz``); a
volume is turned into its closed surface first (:func:`load_surface`). Everything is in
the inputs' world units (mm), and in one world frame, LPS: a mesh file is read in the
frame it declares (``SPACE=LPS`` or ``SPACE=RAS``, LPS without a declaration, as 3D
Slicer reads it) and a NIfTI volume is in RAS by definition; each is mirrored in x and y
into LPS where needed (:func:`fracrecon.mesh.to_space`), so a run's mesh and its own
``--volume`` overlap.

How each figure is computed, and how accurate it is
---------------------------------------------------
No spatial index (rtree) is needed; the approximations are bounded as follows.

- **Volume, area**: trimesh's exact signed volume and area of the triangle meshes.
- **Surface distances**: each surface is sampled on a barycentric lattice, every
  triangle split into ``n^2`` subtriangles with ``n = ceil(longest edge / spacing)``,
  so that every point of the surface lies within ``spacing`` of a sample. For each
  sample of one surface the distance to the other is the exact point-to-triangle
  distance to the triangles of its 4 nearest samples on the other surface (a k-d
  tree), which is never below the true distance and never above the distance to the
  nearest sample, so it is within ``spacing`` of the true distance (and exact in
  practice). A point farther than ``16 spacing`` from every sample has its nearest
  sample found to 1% (a k-d tree searches almost all of its points for an exact
  nearest neighbour far away), so its distance is within ``spacing`` plus 1% of it.
  The two directed sets are pooled: ``hd95`` is their 95th percentile,
  ``hausdorff`` their maximum, ``assd`` the mean of the two directed means. Since the
  samples are within ``spacing`` of every surface point, the Hausdorff distance is
  within ``spacing`` of the exact one. The default ``spacing`` is a quarter of the
  reference's mean edge length, made coarser where that would take more than
  :data:`MAX_SAMPLES` samples of a surface (a given ``spacing`` that would is refused,
  with the finest that is not).
- **Dice of the solids**: both meshes are voxelised on one common grid (the union of
  their bounding boxes, cubic voxels of side ``pitch``) by ray parity along z: a voxel
  is inside when a ray from below its centre crosses the surface an odd number of
  times. The grid is shifted by a small irrational fraction of a voxel so rays miss
  vertices and edges. This is exact for the voxel centres; the Dice of the voxelised
  solids differs from the Dice of the true solids by the voxelisation error, of the
  order of ``pitch * area / volume`` (about 1% at the default of 128 voxels along the
  longest side for a blob tens of voxels across), and is exactly 1 for two identical
  meshes. The grid has at most :data:`MAX_CELLS` cells.

A mesh that is not watertight has no well-defined inside, so its voxelisation (and
Dice) is unreliable: it is refused unless ``allow_open`` is given, and then the
comparison says so (``watertight``). Meshes with a NaN or infinite vertex, or reaching
beyond :data:`MAX_COORDINATE` mm from the origin (not in mm, or scaled wrong), are
refused. The work is done in bounded pieces, so Ctrl-C and SIGTERM stop it at once.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError, ParameterError
from .io.atomic import full_suffix
from .io.registry import VOLUME_FORMATS
from .mesh import (
    DEFAULT_SPACE,
    MESH_FORMATS,
    SPACE,
    load_mesh,
    mesh_space,
    phase_to_mesh,
    to_space,
)
from .meshfile import COMPARE_BYTES_PER_FACE, check_mesh_memory, mesh_size
from .reports import report_header

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "MAX_CELLS",
    "MAX_COORDINATE",
    "MAX_SAMPLES",
    "Comparison",
    "Tolerances",
    "compare",
    "check_surface",
    "compare_files",
    "load_surface",
    "surface_samples",
    "voxelize",
]

logger = logging.getLogger(__name__)

#: Most surface samples of one mesh (or three per triangle, if that is more)
MAX_SAMPLES = 1_000_000
#: Most cells of the Dice grid (512^3; about 3 bytes a cell while voxelising)
MAX_CELLS = 2**27
#: Farthest a vertex may lie from the origin, mm (100 m: beyond, it is not a body in mm)
MAX_COORDINATE = 1e5

_JITTER = (math.sqrt(2) - 1) * 1e-3  # grid shift in voxels, irrational: rays miss edges
_NEIGHBOURS = 4
_NEAR = 16  # sample spacings within which the nearest samples are found exactly
_EPS = 0.01  # relative accuracy of the nearest sample beyond
_CHUNK = 2**14  # points per k-d tree query: Ctrl-C and SIGTERM act between chunks
_PAIRS = 2**20  # (triangle, grid column) pairs voxelised at a time


@dataclass(frozen=True)
class Comparison:
    """How far a new surface is from a reference (see the module docstring).

    Attributes
    ----------
    volume_new, volume_ref : float
        Enclosed volumes, mm^3.
    volume_change : float
        ``100 (volume_new - volume_ref) / volume_ref``, percent.
    area_new, area_ref : float
        Surface areas, mm^2.
    area_change : float
        ``100 (area_new - area_ref) / area_ref``, percent.
    dice : float
        Dice of the two voxelised solids.
    hd95, hausdorff, assd : float
        Symmetric surface distances, mm.
    sample_spacing : float
        Lattice spacing of the surface samples (the distances' error bound), mm.
    pitch : float
        Voxel side of the Dice grid, mm.
    watertight : bool
        Both meshes are closed (otherwise Dice is unreliable).
    space : {'LPS', 'RAS'}
        The world frame both surfaces were compared in.
    """

    volume_new: float
    volume_ref: float
    volume_change: float
    area_new: float
    area_ref: float
    area_change: float
    dice: float
    hd95: float
    hausdorff: float
    assd: float
    sample_spacing: float
    pitch: float
    watertight: bool
    space: str = DEFAULT_SPACE

    def to_dict(self) -> dict:
        d = asdict(self)
        for key, value in d.items():
            if isinstance(value, float) and not math.isfinite(value):
                d[key] = None
        return d


@dataclass(frozen=True)
class Tolerances:
    """Limits for a regression check; None leaves a figure unchecked.

    Attributes
    ----------
    max_hausdorff : float or None
        Largest allowed Hausdorff distance, mm.
    max_volume_change, max_area_change : float or None
        Largest allowed absolute change, percent.
    min_dice : float or None
        Smallest allowed Dice, in [0, 1].
    """

    max_hausdorff: float | None = None
    max_volume_change: float | None = None
    max_area_change: float | None = None
    min_dice: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_hausdorff", "max_volume_change", "max_area_change"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ParameterError(f"{name} must be a number >= 0, got {value!r}")
        if self.min_dice is not None and not (0 <= self.min_dice <= 1):
            raise ParameterError(f"min_dice must be in [0, 1], got {self.min_dice!r}")

    def violations(self, result: Comparison) -> list[str]:
        """One short reason per limit ``result`` is outside of (empty: within)."""
        reasons = []
        if self.max_hausdorff is not None and not result.hausdorff <= self.max_hausdorff:
            reasons.append(
                f"Hausdorff distance {result.hausdorff:.4g} mm > {self.max_hausdorff:g} mm"
            )
        if self.max_volume_change is not None and not (
            abs(result.volume_change) <= self.max_volume_change
        ):
            reasons.append(
                f"volume change {result.volume_change:+.4g}% exceeds {self.max_volume_change:g}%"
            )
        if self.max_area_change is not None and not (
            abs(result.area_change) <= self.max_area_change
        ):
            reasons.append(
                f"area change {result.area_change:+.4g}% exceeds {self.max_area_change:g}%"
            )
        if self.min_dice is not None and not result.dice >= self.min_dice:
            reasons.append(f"Dice {result.dice:.4f} < {self.min_dice:g}")
        return reasons


def load_surface(
    path: str | os.PathLike,
    *,
    axis: int = 2,
    space: str = DEFAULT_SPACE,
    memory_limit: int | None = None,
) -> trimesh.Trimesh:
    """A closed mesh from a mesh file, or the surface of a NIfTI volume, in ``space``.

    A volume with negative values is read as a phase field (the surface is its zero
    level set, as written by ``fracrecon run --volume``); otherwise as a mask or label
    map (the surface of its non-zero voxels, halfway between voxel centres). Either way
    it is meshed like ``fracrecon run`` meshes (:func:`fracrecon.mesh.phase_to_mesh`).
    A mesh file is read in the frame it declares (LPS without a declaration), a volume
    in its own (RAS for NIfTI); either is brought into the world frame ``space``.
    A mesh file is refused before it is read when its faces need more memory than
    ``memory_limit`` (``--max-memory``; default the memory available now) at
    :data:`~fracrecon.meshfile.COMPARE_BYTES_PER_FACE` each.

    Raises
    ------
    InputError
        The file is missing, of an unknown kind, unreadable, or holds no surface.
    ResourceError
        A mesh file has too many faces for the memory limit.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{str(path)!r} does not exist")
    suffix = full_suffix(path)
    if suffix in VOLUME_FORMATS:  # a volume fracrecon writes, read back by read_stack
        from .errors import SolverError
        from .io import read_stack

        stack = read_stack([path], axis=axis)
        data = np.asarray(stack.images, dtype=np.float64)
        phase = data if data.min() < 0 else np.where(data > 0, 1.0, -1.0)
        if len(stack) < 2:
            raise InputError(f"{str(path)!r} has one slice: no solid to compare")
        try:
            return phase_to_mesh(phase, stack.positions, stack, space=space)
        except SolverError as exc:
            raise InputError(f"{str(path)!r}: {exc}") from exc
    if suffix not in MESH_FORMATS:
        raise InputError(
            f"{str(path)!r}: cannot compare {suffix or 'a file without suffix'}; give a mesh "
            f"({', '.join(MESH_FORMATS)}) or a NIfTI volume ({', '.join(VOLUME_FORMATS)})"
        )
    return load_mesh(
        path,
        purpose="to compare",
        space=space,
        memory_limit=memory_limit,
        bytes_per_face=COMPARE_BYTES_PER_FACE,
    )


def check_surface(mesh: trimesh.Trimesh, name: str, *, allow_open: bool = False) -> None:
    """Refuse a mesh that :func:`compare` cannot measure.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    name : str
        The mesh's file (or role), named in the message.
    allow_open : bool
        Accept a mesh that is not watertight (its Dice is then unreliable).

    Raises
    ------
    InputError
        ``mesh`` has no triangles, a NaN or infinite vertex, a vertex farther than
        :data:`MAX_COORDINATE` mm from the origin, no extent, or (unless ``allow_open``)
        an edge not shared by exactly two triangles.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if len(mesh.faces) == 0:
        raise InputError(f"mesh {name!r} has no triangles to compare")
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise InputError(
            f"mesh {name!r} has a NaN or infinite coordinate at {bad} of its "
            f"{len(vertices)} vertices"
        )
    used = vertices[np.unique(np.asarray(mesh.faces))]
    reach = float(np.abs(used).max())
    if reach > MAX_COORDINATE:
        raise InputError(
            f"mesh {name!r} reaches {reach:.3g} mm from the origin, beyond the "
            f"{MAX_COORDINATE:g} mm (100 m) a scan can span: check its units and scale"
        )
    if not float(np.ptp(used, axis=0).max()) > 0:
        raise InputError(f"mesh {name!r} is a single point: no surface to compare")
    if not allow_open and not mesh.is_watertight:
        _, counts = np.unique(np.asarray(mesh.edges_sorted), axis=0, return_counts=True)
        raise InputError(
            f"mesh {name!r} is not watertight ({int(np.count_nonzero(counts != 2))} edges "
            "not shared by exactly two triangles): it has no inside for Dice; close it, "
            "or pass --allow-open to compare it anyway"
        )


def _longest_edges(mesh: trimesh.Trimesh) -> np.ndarray:
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    return np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).max(axis=1)


def _sample_count(longest: np.ndarray, spacing: float) -> float:
    """How many lattice samples :func:`surface_samples` takes (float: it may be huge)."""
    with np.errstate(over="ignore"):
        n = np.maximum(np.ceil(longest / spacing), 1.0)
        return float(((n + 1) * (n + 2) / 2).sum())


def _sample_cap(longest: np.ndarray) -> int:
    return max(MAX_SAMPLES, 3 * len(longest))  # three a triangle: its corners


def _finest_spacing(longest: np.ndarray, coarser_than: float) -> float:
    """About the smallest spacing above ``coarser_than`` within the sample cap (to 1e-6)."""
    cap = _sample_cap(longest)
    lo, hi = coarser_than, max(float(longest.max()), coarser_than)  # hi: 3 a triangle
    while hi > lo * (1 + 1e-6):
        mid = math.exp(0.5 * (math.log(lo) + math.log(hi)))  # no underflow
        lo, hi = (lo, mid) if _sample_count(longest, mid) <= cap else (mid, hi)
    return hi


def _round_up(value: float) -> float:
    """``value`` rounded up to two significant digits."""
    unit = 10.0 ** (math.floor(math.log10(value)) - 1)
    return math.ceil(value / unit * (1 - 1e-12)) * unit


def _sample_spacing(meshes: dict[str, trimesh.Trimesh], spacing: float | None) -> float:
    """The lattice spacing: ``spacing``, or the default (see the module docstring).

    ``meshes`` maps a name to a mesh, the reference last. A given spacing that would
    take more than the sample cap of a mesh is refused, with the finest that is not.
    """
    longest = {name: _longest_edges(mesh) for name, mesh in meshes.items()}
    if spacing is None:
        default = 0.25 * float(np.mean(list(meshes.values())[-1].edges_unique_length))
        spacing = default
        for edges in longest.values():
            if _sample_count(edges, spacing) > _sample_cap(edges):
                spacing = max(spacing, _finest_spacing(edges, spacing))
        if spacing > default:
            logger.info("sample spacing %.3g mm: the finest within the sample cap", spacing)
        return spacing
    if not (math.isfinite(spacing) and spacing > 0):
        raise ParameterError(f"sample_spacing must be > 0, got {spacing!r}")
    for name, edges in longest.items():
        count = _sample_count(edges, spacing)
        if count > _sample_cap(edges):
            finest = _round_up(max(_finest_spacing(e, spacing) for e in longest.values()))
            raise ParameterError(
                f"a sample spacing of {spacing:g} mm takes {count:.3g} samples of {name!r}, "
                f"more than the {_sample_cap(edges)} allowed; use --sample-spacing "
                f"{finest:g} or coarser"
            )
    return spacing


def surface_samples(mesh: trimesh.Trimesh, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on ``mesh`` within ``spacing`` of every surface point, and their triangles.

    Each triangle ``(a, b, c)`` with longest edge ``L`` gets the barycentric lattice
    ``a + (i (b - a) + j (c - a)) / n``, ``i + j <= n``, ``n = ceil(L / spacing)``.
    Deterministic: the same mesh gives the same samples. The count is not bounded here
    (:func:`compare` bounds it before calling).

    Returns
    -------
    points : (M, 3) ndarray
    triangle : (M,) ndarray of int
        Index of the face each point lies on.
    """
    if not spacing > 0:
        raise ParameterError(f"sample spacing must be > 0, got {spacing!r}")
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    edges = _longest_edges(mesh)
    levels = np.maximum(np.ceil(edges / spacing).astype(np.intp), 1)
    points, owners = [], []
    for n in np.unique(levels):
        faces = np.flatnonzero(levels == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u = (i[keep] / n)[None, :, None]
        v = (j[keep] / n)[None, :, None]
        a, b, c = tri[faces, 0, None], tri[faces, 1, None], tri[faces, 2, None]
        pts = a + u * (b - a) + v * (c - a)
        points.append(pts.reshape(-1, 3))
        owners.append(np.repeat(faces, keep.sum()))
    return np.concatenate(points), np.concatenate(owners)


def _distances(
    points: np.ndarray,
    target: trimesh.Trimesh,
    samples: np.ndarray,
    owners: np.ndarray,
    spacing: float,
) -> np.ndarray:
    """Distance from each point to ``target``: exact to the triangles of the nearest samples.

    The nearest samples are exact within ``_NEAR * spacing``; beyond, the nearest one is
    found to ``_EPS`` (a k-d tree searches almost all of its points for an exact nearest
    neighbour far away). ``_CHUNK`` points at a time, so that signals act.
    """
    from trimesh.triangles import closest_point

    # sliding midpoint splits, no shrinking of nodes: much faster on far points
    tree = cKDTree(samples, balanced_tree=False, compact_nodes=False)
    k = min(_NEIGHBOURS, len(samples))
    triangles = np.asarray(target.triangles, dtype=np.float64)
    best = np.empty(len(points))
    for start in range(0, len(points), _CHUNK):
        chunk = points[start : start + _CHUNK]
        distance, index = tree.query(chunk, k=k, distance_upper_bound=_NEAR * spacing)
        distance = np.asarray(distance).reshape(len(chunk), k)
        index = np.asarray(index).reshape(len(chunk), k)
        far = ~np.isfinite(distance[:, 0])
        if far.any():
            far_distance, far_index = tree.query(chunk[far], k=1, eps=_EPS)
            distance[far, 0] = far_distance
            index[far] = np.asarray(far_index)[:, None]
        index = np.where(index == len(samples), index[:, :1], index)  # fewer than k near
        nearest = distance[:, 0]
        for column in range(k):
            closest = closest_point(triangles[owners[index[:, column]]], chunk)
            nearest = np.minimum(nearest, np.linalg.norm(closest - chunk, axis=1))
        best[start : start + len(chunk)] = nearest
    return best


def _crossings(local: np.ndarray, shape: tuple[int, int, int]) -> tuple[np.ndarray, ...]:
    """Where the grid's z columns cross the triangles ``local`` (in voxel units).

    Returns the columns ``(cx, cy)`` and the index ``kz`` of the first voxel centre above
    each crossing.
    """
    nx, ny, nz = shape
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    x0 = np.clip(np.ceil(x.min(axis=1)).astype(np.intp), 0, nx)
    x1 = np.clip(np.floor(x.max(axis=1)).astype(np.intp) + 1, 0, nx)
    y0 = np.clip(np.ceil(y.min(axis=1)).astype(np.intp), 0, ny)
    y1 = np.clip(np.floor(y.max(axis=1)).astype(np.intp) + 1, 0, ny)
    wx, wy = np.maximum(x1 - x0, 0), np.maximum(y1 - y0, 0)
    count = wx * wy
    face = np.repeat(np.arange(len(local)), count)
    start = np.repeat(np.cumsum(count) - count, count)
    offset = np.arange(face.size) - start
    cx = x0[face] + offset % np.maximum(wx[face], 1)
    cy = y0[face] + offset // np.maximum(wx[face], 1)
    # barycentric coordinates of the column (cx, cy) in the projected triangle
    ax, ay = x[face, 0], y[face, 0]
    bx, by = x[face, 1] - ax, y[face, 1] - ay
    qx, qy = x[face, 2] - ax, y[face, 2] - ay
    px, py = cx - ax, cy - ay
    det = bx * qy - by * qx
    ok = det != 0
    safe = np.where(ok, det, 1.0)
    u = (px * qy - py * qx) / safe
    v = (bx * py - by * px) / safe
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    zc = z[face, 0] + u * (z[face, 1] - z[face, 0]) + v * (z[face, 2] - z[face, 0])
    return cx[hit], cy[hit], np.clip(np.ceil(zc[hit]).astype(np.intp), 0, nz)


def voxelize(mesh: trimesh.Trimesh, origin: np.ndarray, pitch: float, shape) -> np.ndarray:
    """Inside voxels of a closed mesh on a grid, by ray parity along z.

    Voxel ``(i, j, k)`` has its centre at ``origin + pitch * (i, j, k)`` (x, y, z); it is
    inside when the ray from below the grid up to that centre crosses the surface an
    odd number of times. The triangles are taken a bounded number of grid columns at a
    time.

    Returns
    -------
    (nx, ny, nz) bool ndarray
    """
    nx, ny, nz = (int(n) for n in shape)
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    local = (tri - np.asarray(origin, dtype=np.float64)) / pitch  # voxel units
    lo, hi = local[..., :2].min(axis=1), local[..., :2].max(axis=1)
    width = np.clip(np.floor(hi) + 1, 0, (nx, ny)) - np.clip(np.ceil(lo), 0, (nx, ny))
    ends = np.cumsum(np.maximum(width, 0).prod(axis=1))  # columns crossed, cumulated
    flips = np.zeros((nx, ny, nz + 1), dtype=np.uint8)  # crossings mod 256: parity kept
    first = 0
    while first < len(tri):
        done = ends[first - 1] if first else 0
        last = max(int(np.searchsorted(ends, done + _PAIRS, side="right")), first + 1)
        cx, cy, kz = _crossings(local[first:last], (nx, ny, nz))
        np.add.at(flips, (cx, cy, kz), 1)  # a crossing flips every voxel centre above it
        first = last
    inside = np.cumsum(flips, axis=2, dtype=np.uint8)[:, :, :nz]
    del flips
    return (inside & 1).astype(bool)


def _dice_grid(
    new: trimesh.Trimesh, ref: trimesh.Trimesh, voxels: int
) -> tuple[np.ndarray, float, np.ndarray]:
    """``(origin, pitch, shape)`` of the common Dice grid, at most :data:`MAX_CELLS` cells."""

    def grid(voxels: int) -> tuple[float, np.ndarray]:
        pitch = float((hi - lo).max()) / voxels
        return pitch, np.ceil((hi - lo) / pitch).astype(np.int64) + 2

    lo = np.minimum(new.bounds[0], ref.bounds[0])
    hi = np.maximum(new.bounds[1], ref.bounds[1])
    pitch, shape = grid(voxels)
    cells = math.prod(int(n) for n in shape)
    if cells > MAX_CELLS:
        fit = int(voxels * (MAX_CELLS / cells) ** (1 / 3))
        while fit > 8 and math.prod(int(n) for n in grid(fit)[1]) > MAX_CELLS:
            fit -= 1
        raise ParameterError(
            f"a Dice grid of {voxels} voxels along the longest side has {cells:.3g} cells, "
            f"more than the {MAX_CELLS} allowed; use --voxels {fit} or fewer"
        )
    origin = lo - pitch * (1.0 - _JITTER * np.array([1.0, 2.0, 3.0]))
    return origin, pitch, shape


def compare(
    new: trimesh.Trimesh,
    ref: trimesh.Trimesh,
    *,
    sample_spacing: float | None = None,
    voxels: int = 128,
    allow_open: bool = False,
    names: tuple[str, str] = ("NEW", "REF"),
) -> Comparison:
    """Volume, area, voxel Dice and surface distances of ``new`` against ``ref``.

    Parameters
    ----------
    new, ref : trimesh.Trimesh
    sample_spacing : float, optional
        Lattice spacing of the surface samples, mm (default: a quarter of ``ref``'s
        mean edge length, coarser where needed to stay within :data:`MAX_SAMPLES`); the
        surface distances are within it of the exact ones.
    voxels : int
        Voxels along the longest side of the common Dice grid (``pitch`` follows).
    allow_open : bool
        Compare meshes that are not watertight (Dice is then unreliable).
    names : (str, str)
        How messages name ``new`` and ``ref`` (their files).

    ``new`` is compared in the world frame of ``ref`` (``metadata[SPACE]``, which
    :func:`~fracrecon.mesh.load_mesh` and :func:`~fracrecon.mesh.phase_to_mesh` set):
    mirrored in x and y when it is in the other. A mesh without a frame (made in
    memory) is taken to be in the other's.

    Returns
    -------
    Comparison

    Raises
    ------
    InputError
        A mesh is refused by :func:`check_surface`.
    ParameterError
        ``voxels`` or ``sample_spacing`` is out of range, or would exceed
        :data:`MAX_CELLS` or :data:`MAX_SAMPLES`; the message gives a value that fits.
    """
    if not isinstance(voxels, int) or voxels < 8:
        raise ParameterError(f"voxels must be an integer >= 8, got {voxels!r}")
    space = mesh_space(ref if SPACE in ref.metadata else new)
    if SPACE in new.metadata and SPACE in ref.metadata:
        new = to_space(new, space)  # one frame for both (a copy when it moves)
    for mesh, name in zip((new, ref), names, strict=True):
        check_surface(mesh, name, allow_open=allow_open)
    origin, pitch, shape = _dice_grid(new, ref, voxels)
    spacing = _sample_spacing(dict(zip(names, (new, ref), strict=True)), sample_spacing)
    new_points, new_owner = surface_samples(new, spacing)
    ref_points, ref_owner = surface_samples(ref, spacing)
    d_nr = _distances(new_points, ref, ref_points, ref_owner, spacing)
    d_rn = _distances(ref_points, new, new_points, new_owner, spacing)
    inside_new = voxelize(new, origin, pitch, shape)
    inside_ref = voxelize(ref, origin, pitch, shape)
    total = int(inside_new.sum()) + int(inside_ref.sum())
    dice = 1.0 if total == 0 else 2.0 * int((inside_new & inside_ref).sum()) / total

    def change(a: float, b: float) -> float:
        return 100.0 * (a - b) / b if b != 0 else (0.0 if a == b else math.inf)

    watertight = bool(new.is_watertight and ref.is_watertight)
    if not watertight:
        logger.warning("a mesh is not watertight: its inside, and so Dice, is unreliable")
    pooled = np.concatenate([d_nr, d_rn])
    return Comparison(
        volume_new=float(new.volume),
        volume_ref=float(ref.volume),
        volume_change=change(float(new.volume), float(ref.volume)),
        area_new=float(new.area),
        area_ref=float(ref.area),
        area_change=change(float(new.area), float(ref.area)),
        dice=dice,
        hd95=float(np.percentile(pooled, 95)),
        hausdorff=float(pooled.max()),
        assd=0.5 * (float(d_nr.mean()) + float(d_rn.mean())),
        sample_spacing=float(spacing),
        pitch=pitch,
        watertight=watertight,
        space=space,
    )


def compare_files(
    new: str | os.PathLike,
    ref: str | os.PathLike,
    *,
    axis: int = 2,
    sample_spacing: float | None = None,
    voxels: int = 128,
    allow_open: bool = False,
    memory_limit: int | None = None,
) -> Comparison:
    """:func:`compare` of two files read by :func:`load_surface`, both in LPS.

    The two meshes are held at once: before either is read, their faces together are
    checked against ``memory_limit`` (``--max-memory``; default the memory available
    now), a :class:`~fracrecon.errors.ResourceError` when they need more.
    """
    _check_compare_memory((new, ref), memory_limit)
    return compare(
        load_surface(new, axis=axis, memory_limit=memory_limit),
        load_surface(ref, axis=axis, memory_limit=memory_limit),
        sample_spacing=sample_spacing,
        voxels=voxels,
        allow_open=allow_open,
        names=(str(new), str(ref)),
    )


def _check_compare_memory(paths, memory_limit: int | None) -> None:
    """Refuse two mesh files whose faces together need more memory than the limit, from
    their headers (:func:`fracrecon.meshfile.check_mesh_memory`); volumes, missing and
    unreadable files are left to :func:`load_surface`."""
    sizes = []
    for path in map(Path, paths):
        fmt = MESH_FORMATS.get(full_suffix(path))
        if fmt is None or not path.is_file():
            continue
        try:
            size = mesh_size(path, fmt.file_type)
        except OSError:
            continue
        if size is not None:
            sizes.append((path, size))
    if len(sizes) == 2:  # one alone is checked as it is loaded
        check_mesh_memory(
            sizes, limit=memory_limit, purpose="to compare", bytes_per_face=COMPARE_BYTES_PER_FACE
        )


def summary_line(result: Comparison) -> str:
    """The figures of ``result`` on one line of text."""
    return (
        f"volume {result.volume_new:.6g} vs {result.volume_ref:.6g} mm^3 "
        f"({result.volume_change:+.3g}%), area {result.area_new:.6g} vs "
        f"{result.area_ref:.6g} mm^2 ({result.area_change:+.3g}%), Dice "
        f"{result.dice:.4f}, HD95 {result.hd95:.4g} mm, Hausdorff "
        f"{result.hausdorff:.4g} mm"
    )


def comparison_report(
    new: str | os.PathLike, ref: str | os.PathLike, result: Comparison, limits: Tolerances
) -> dict:
    """The JSON report of ``fracrecon compare``: the figures, the limits and the verdict."""
    outside = limits.violations(result)
    return {
        **report_header("compare"),
        "new": str(new),
        "ref": str(ref),
        **result.to_dict(),
        "limits": {k: v for k, v in vars(limits).items() if v is not None},
        "within": not outside,
        "reasons": outside,
    }
