"""Zero level set of a stitched phase volume -> closed triangle mesh in world coordinates.

The surface is ``skimage.measure.marching_cubes`` at level 0 of the phase, computed in
index space and then placed: in-plane indices through the pixel spacing and the slice
axes, plane indices through the true (possibly uneven) stacking positions, which is
exact because marching cubes interpolates linearly along each cell edge. The volume is
padded with -1 on every side so the surface is closed: in-plane one pixel out (the
contour of a shape touching the image border closes half a pixel beyond it, like every
other contour), and along the stacking axis by a plane ``cap_offset`` of a plane
spacing beyond the first and last slice, so the caps lie on the end slices.

World frame
-----------
A mesh is in one world frame, ``'LPS'`` (DICOM's patient coordinates, and what 3D
Slicer writes model files in since version 4.11) or ``'RAS'`` (NIfTI's world), kept in
``mesh.metadata[SPACE]``. :func:`phase_to_mesh` places the surface in the frame asked
for. The two differ by ``diag(-1, -1, 1)``, a half turn about z (determinant +1), so the
faces keep their winding and the enclosed volume its sign. Every file
:func:`write_mesh` writes declares its frame as Slicer's writers do: ``SPACE=LPS`` at
the start of a binary STL's 80-byte header, a first line ``# SPACE=LPS`` in OBJ, a
header line ``comment SPACE=LPS`` in PLY, ``SPACE=LPS`` in the header line of a legacy
VTK file and a FieldData string array ``SPACE`` holding ``LPS`` in a VTK XML PolyData
file (:mod:`fracrecon.vtkfile`). :func:`load_mesh` reads a declaration as Slicer reads
it (``SPACE=RAS`` in the STL header or a comment line, else ``SPACE=LPS``) and takes a
file without one as LPS, as Slicer does.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import vtkfile
from .errors import InputError, OutputError, ParameterError, SolverError
from .io.atomic import atomic_output, full_suffix
from .stack import SliceStack

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "DEFAULT_SPACE",
    "MESH_FORMATS",
    "MESH_FORMAT_NAMES",
    "MESH_SUFFIXES",
    "SPACE",
    "SPACES",
    "SETTLED",
    "SPACE_DECLARED",
    "MeshFormat",
    "MeshSummary",
    "check_mesh_path",
    "check_space",
    "edge_topology",
    "has_world_frame",
    "in_space",
    "is_mesh_path",
    "load_mesh",
    "mesh_space",
    "phase_to_mesh",
    "read_space",
    "settle_mesh",
    "signed_volume",
    "smooth_mesh",
    "summarize",
    "to_space",
    "write_mesh",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeshSummary:
    """Figures of a mesh, in the world units (mm) of the input.

    Attributes
    ----------
    vertices, faces : int
    watertight : bool
        Every edge is shared by exactly two faces.
    volume : float
        Enclosed volume, mm^3 (positive: faces wind outward).
    area : float
        Surface area, mm^2.
    bodies : int
        Connected pieces.
    bounds : (2, 3) list of float
        World bounding box (min corner, max corner).
    dropped_bodies : int
        Bodies smaller than the minimum volume, left out (:func:`settle_mesh`).
    dropped_volume : float
        Their enclosed volume together, mm^3 (a cavity's counts as its size).
    degenerate_faces : int
        Faces of zero area removed before writing.

    The figures are of the mesh as a file stores it and a reader sees it
    (:func:`settle_mesh`): vertices at float32 and merged by position.
    """

    vertices: int
    faces: int
    watertight: bool
    volume: float
    area: float
    bodies: int
    bounds: list
    dropped_bodies: int = 0
    dropped_volume: float = 0.0
    degenerate_faces: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


#: The world frames a mesh may be in, and the one fracrecon writes by default
SPACES = ("LPS", "RAS")
DEFAULT_SPACE = "LPS"
#: ``mesh.metadata`` key of the mesh's world frame (one of :data:`SPACES`)
SPACE = "fracrecon_space"
#: ``mesh.metadata`` key: whether a loaded file declared its frame (else read as LPS)
SPACE_DECLARED = "fracrecon_space_declared"
#: LPS <-> RAS: x and y change sign (its own inverse; a rotation, determinant +1)
_MIRROR_XY = np.array([-1.0, -1.0, 1.0])


def check_space(space: str) -> str:
    """``space`` when it is one of :data:`SPACES`, else a ParameterError naming them."""
    if space not in SPACES:
        raise ParameterError(f"space must be one of {', '.join(SPACES)}, got {space!r}")
    return space


def has_world_frame(stack: SliceStack) -> bool:
    """Whether ``stack``'s geometry comes from a world frame a file declared.

    False for plain image files (PNG, TIFF, ...): they carry no world information, and
    their reader gives frame RAS with identity axes, origin 0 and nothing learned from a
    header. Every DICOM stack (LPS) and every NIfTI stack (whose header codes are kept
    in ``header_info``) has one.
    """
    return not (
        stack.frame == "RAS"
        and not stack.header_info
        and np.array_equal(stack.axes, np.eye(3))
        and not np.any(stack.origin)
    )


def in_space(stack: SliceStack, space: str) -> SliceStack:
    """``stack`` as it is placed for a mesh in ``space``: a stack without a world frame
    (:func:`has_world_frame`) is taken to be in ``space``, so its pixel coordinates are
    kept as they are (x along the columns, y along the rows) whatever the frame; any
    other stack is returned unchanged (its mesh is converted)."""
    check_space(space)
    if has_world_frame(stack) or stack.frame == space:
        return stack
    return replace(stack, frame=space)


def mesh_space(mesh: trimesh.Trimesh) -> str:
    """The world frame of ``mesh`` (``mesh.metadata[SPACE]``; LPS when it has none)."""
    space = mesh.metadata.get(SPACE, DEFAULT_SPACE)
    return space if space in SPACES else DEFAULT_SPACE


def to_space(mesh: trimesh.Trimesh, space: str) -> trimesh.Trimesh:
    """``mesh`` in the world frame ``space``: itself when it is in it already, else a
    copy with x and y mirrored (the same faces: a half turn keeps their winding)."""
    check_space(space)
    if mesh_space(mesh) == space:
        mesh.metadata[SPACE] = space
        return mesh
    import trimesh

    moved = trimesh.Trimesh(
        vertices=np.asarray(mesh.vertices) * _MIRROR_XY, faces=mesh.faces, process=False
    )
    moved.metadata.update(mesh.metadata)
    moved.metadata[SPACE] = space
    return moved


def phase_to_mesh(
    phase: np.ndarray,
    plane_positions: np.ndarray,
    geometry: SliceStack,
    *,
    level: float = 0.0,
    cap_offset: float = 1e-3,
    offset: tuple[int, int] = (0, 0),
    space: str | None = None,
) -> trimesh.Trimesh:
    """Closed surface ``phase == level`` placed in world mm through ``geometry``.

    Parameters
    ----------
    phase : (P, Y, X) ndarray
        Phase field, > level inside.
    plane_positions : (P,) ndarray
        Stacking position (mm) of every plane, strictly increasing.
    geometry : SliceStack
        Supplies pixel spacing, origin and axes (its images are not used).
    level : float
        Iso-value of the surface.
    cap_offset : float
        Distance of the closing pad planes beyond the end slices, as a fraction of the
        adjacent plane spacing; the caps sit at half of it. Must be in (0, 1].
    offset : (row, column) tuple of int
        Pixel of the slices that ``phase[:, 0, 0]`` is (when the phase covers a window).
    space : {'LPS', 'RAS'}, optional
        World frame of the mesh; ``geometry.frame`` by default. The other frame than the
        geometry's mirrors x and y (see the module docstring).

    Returns
    -------
    trimesh.Trimesh
        Outward-wound, watertight mesh in world mm, its frame in ``metadata[SPACE]``.
    """
    # marching cubes works in float32: pad in float32, so no float64 copy is made
    phase = np.asarray(phase, dtype=np.float32)
    positions = np.asarray(plane_positions, dtype=np.float64)
    if phase.ndim != 3 or phase.shape[0] < 2:
        raise SolverError(f"a phase volume of at least two planes is needed, got {phase.shape}")
    if positions.shape != (phase.shape[0],) or not np.all(np.diff(positions) > 0):
        raise SolverError("plane positions must be one strictly increasing value per plane")
    if not 0 < cap_offset <= 1:
        raise SolverError(f"cap_offset must be in (0, 1], got {cap_offset}")
    if not np.any(phase > level):
        raise SolverError("the reconstructed phase has no inside anywhere: nothing to mesh")
    space = geometry.frame if space is None else check_space(space)
    mirror = space != geometry.frame
    fill = min(-1.0, level - 1.0)
    padded = _padding_around(phase, fill)
    if padded is None:
        padded = np.pad(phase, 1, mode="constant", constant_values=fill)
    ends = cap_offset * (positions[1] - positions[0]), cap_offset * (positions[-1] - positions[-2])
    padded_positions = np.concatenate(
        [[positions[0] - ends[0]], positions, [positions[-1] + ends[1]]]
    )
    import trimesh  # imported here: gap worker processes never load it
    from skimage.measure import marching_cubes

    with _away_from_level(padded, level):
        verts, faces, _, _ = marching_cubes(padded, level=level, allow_degenerate=False)
    z = np.interp(verts[:, 0], np.arange(padded_positions.size), padded_positions)
    rows = verts[:, 1] - 1.0 + offset[0]
    cols = verts[:, 2] - 1.0 + offset[1]
    xyp = np.column_stack([cols, rows, z])
    world = geometry.to_world(xyp)
    if mirror:  # into ``space``: a half turn about z
        world *= _MIRROR_XY
    mesh = trimesh.Trimesh(vertices=world, faces=faces, process=True)
    if signed_volume(mesh.vertices, mesh.faces) < 0:
        mesh.invert()
    placed = mesh.vertices * _MIRROR_XY if mirror else mesh.vertices  # back in the stack's
    mesh.metadata[END_CAPS] = _beyond_the_slices(placed, geometry, positions)
    mesh.metadata[SPACE] = space
    return mesh


#: ``mesh.metadata`` key of the bool mask of the vertices on the closing caps beyond the
#: end slices (the caps a non-empty end slice gets): :func:`smooth_mesh` keeps them still
END_CAPS = "fracrecon_end_caps"


#: Values closer than this to the level are moved this far from it for marching cubes
#: (:func:`_away_from_level`): a value exactly at the level puts the vertices of every
#: edge of that grid node onto the node, and marching cubes then drops their triangles
#: as degenerate and leaves the surface open or pinched there (seen on the aligned start,
#: whose blend of two slices' distances is exactly 0 midway). 1e-3 of the phase's range
#: moves a vertex by at most 0.004 of a cell on the distance field.
LEVEL_CLEARANCE = 1e-3


@contextlib.contextmanager
def _away_from_level(volume: np.ndarray, level: float) -> Iterator[None]:
    """``volume`` with every value within :data:`LEVEL_CLEARANCE` of ``level`` moved to
    ``level -/+ LEVEL_CLEARANCE`` (a value at the level counts as outside, as the phase's
    inside is ``> level``), in place for the block, then given back its values.

    In place, a plane at a time: the volume may be a reconstruction's own (the padded
    base of its phase), and no second volume is made.
    """
    clearance = np.float32(LEVEL_CLEARANCE)
    lo, hi = np.float32(level) - clearance, np.float32(level) + clearance
    moved = []
    for k in range(volume.shape[0]):
        plane = volume[k]  # a view, whatever the layout
        near = np.nonzero((plane > lo) & (plane < hi))
        if near[0].size:
            kept = plane[near]
            plane[near] = np.where(kept > level, hi, lo)
            moved.append((k, near, kept))
    try:
        yield
    finally:
        for k, near, kept in moved:
            volume[k][near] = kept


def _beyond_the_slices(vertices: np.ndarray, geometry, positions: np.ndarray) -> np.ndarray:
    """Which ``vertices`` (world mm) lie beyond the first or last slice along the stack."""
    m = geometry.world_matrix()
    position = np.linalg.solve(m[:3, :3], (vertices - m[:3, 3]).T)[2]
    return (position < positions[0]) | (position > positions[-1])


def _padding_around(phase: np.ndarray, fill: float) -> np.ndarray | None:
    """The array ``phase`` is the interior of, when its border already holds ``fill``.

    :class:`fracrecon.pipeline.Reconstruction` keeps its volume inside such a border,
    so meshing it needs no padded copy (half a float32 volume less at the peak). None
    when ``phase`` is not such a view: the caller pads a copy.
    """
    base = phase.base
    if not isinstance(base, np.ndarray) or base.dtype != phase.dtype or base.ndim != 3:
        return None
    if base.shape != tuple(n + 2 for n in phase.shape) or base.strides != phase.strides:
        return None
    if phase.ctypes.data != base.ctypes.data + sum(base.strides):
        return None
    faces = (base[[0, -1]], base[1:-1, [0, -1]], base[1:-1, 1:-1, [0, -1]])
    if not all(np.all(f == fill) for f in faces):
        return None
    return base


def signed_volume(vertices: np.ndarray, faces: np.ndarray, *, chunk: int = 2**16) -> float:
    """Volume enclosed by a closed triangle mesh, > 0 when its faces wind outward.

    The divergence theorem, ``sum(v0 . (v1 x v2)) / 6`` over the faces, taken ``chunk``
    faces at a time: the same number as ``trimesh.Trimesh.volume`` without its
    per-face float64 arrays (about 480 bytes a face at the peak, the largest cost of
    meshing a long series).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    # relative to the centroid: the sum does not change for a closed mesh, and it is
    # more accurate far from the origin (patient coordinates)
    centre = vertices.mean(axis=0) if len(vertices) else np.zeros(3)
    total = 0.0
    for tri in _triangles(vertices - centre, faces, chunk):
        total += float(np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])))
    return total / 6.0


def _triangles(vertices: np.ndarray, faces: np.ndarray, chunk: int) -> Iterator[np.ndarray]:
    """``(n, 3, 3)`` float64 corner coordinates of ``chunk`` faces at a time."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    for start in range(0, len(faces), chunk):
        yield vertices[faces[start : start + chunk]]


#: Smoothing: a body whose enclosed volume has moved by more than this fraction of its
#: marching-cubes volume is smoothed no further (it keeps its shape of the last check).
#: Taubin's filter keeps the volume of a body a few cells across within a few percent
#: (a voxel sphere of radius 3 cells +6%, of 10 cells +2%, a tube of radius 1.5 cells
#: -4%), but every mode of a body only a cell or two across is above its passband, so
#: 150 passes shrink such a body to a point (a one-voxel island ends as six vertices
#: at one position: a pinched, degenerate shell for every reader that merges vertices).
BODY_VOLUME_TOLERANCE = 0.1
#: Smoothing passes between two checks of the bodies' volumes (an even number: a check
#: falls after a whole Laplacian-and-inflation pair).
VOLUME_CHECK_PASSES = 10


def smooth_mesh(mesh: trimesh.Trimesh, iterations: int) -> trimesh.Trimesh:
    """Taubin smoothing of ``mesh`` in place (``iterations`` passes), and the mesh.

    The passes alternate a Laplacian step of weight 0.5 and an inflating step of weight
    -0.52 (``1/0.5 - 1/0.52 = 0.077``, inside the band Taubin's filter needs), which keeps
    the enclosed volume to within a few percent where plain Laplacian smoothing shrinks
    it (the passes of :func:`trimesh.smoothing.filter_taubin`, equal-weight Laplacian
    over each vertex's distinct neighbours). Vertex positions move; the faces do not
    change, so a closed mesh stays closed.

    Two things stay still:

    - the vertices of the caps that close a non-empty end slice
      (``mesh.metadata[END_CAPS]``, set by :func:`phase_to_mesh`): the mesh keeps ending
      on the end slices (150 free passes moved a cap about 0.25 mm beyond them);
    - a body (a connected piece) once its enclosed volume has moved by more than
      :data:`BODY_VOLUME_TOLERANCE` of its volume before smoothing: checked every
      :data:`VOLUME_CHECK_PASSES` passes, such a body goes back to its shape at the last
      check and is not smoothed further. So a small body is never collapsed: without it,
      an island of one voxel shrinks to a point and a body two cells across loses 40% of
      its volume; a body several cells across never reaches the bound.
    """
    if not isinstance(iterations, int) or iterations < 0:
        raise SolverError(f"smoothing iterations must be an integer >= 0, got {iterations!r}")
    if not iterations or len(mesh.faces) == 0:
        return mesh
    vertices = np.array(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    operator, body = _umbrella(faces, len(vertices))
    still = np.zeros(len(vertices), bool)
    pinned = mesh.metadata.get(END_CAPS)
    if pinned is not None and len(pinned) == len(vertices):  # else another mesh's mask
        still |= np.asarray(pinned, bool)
    face_body = body[faces[:, 0]]
    bodies = int(body.max()) + 1
    centre = vertices.mean(axis=0)
    start_volume = _body_volumes(vertices - centre, faces, face_body, bodies)
    checked = vertices.copy()
    frozen = np.zeros(bodies, bool)
    for index in range(iterations):  # trimesh's filter_taubin, some vertices held still
        step = operator @ vertices - vertices
        step[still] = 0.0
        if index % 2 == 0:
            vertices += 0.5 * step
        else:
            vertices -= 0.52 * step
        if (index + 1) % VOLUME_CHECK_PASSES == 0 or index + 1 == iterations:
            volume = _body_volumes(vertices - centre, faces, face_body, bodies)
            moved = np.abs(volume - start_volume) > BODY_VOLUME_TOLERANCE * np.abs(start_volume)
            newly = moved & ~frozen
            if newly.any():
                back = newly[body]
                vertices[back] = checked[back]
                still |= back
                frozen |= newly
            checked[:] = vertices
    if frozen.any():
        logger.info(
            "smoothing held %d of %d bodies at their volume (within %g of it)",
            int(frozen.sum()),
            bodies,
            BODY_VOLUME_TOLERANCE,
        )
    mesh.vertices = vertices
    return mesh


def _umbrella(faces: np.ndarray, count: int):
    """The equal-weight umbrella operator of a mesh, and each vertex's body.

    Returns ``(operator, body)``: a CSR matrix whose row ``i`` averages the distinct
    neighbours of vertex ``i`` (an edge counted once however many faces share it, a
    degenerate face's edge from a vertex to itself not at all; a vertex with no
    neighbour keeps its place), and the connected piece (``0 .. bodies - 1``) of each
    vertex.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    keep = start != end
    rows = np.concatenate([start[keep], end[keep]])
    cols = np.concatenate([end[keep], start[keep]])
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(count, count)).tocsr()
    graph.data[:] = 1.0  # duplicates were summed: each distinct neighbour once
    degree = np.asarray(graph.sum(axis=1)).ravel()
    lonely = degree == 0
    degree[lonely] = 1.0
    operator = graph.multiply(1.0 / degree[:, None]).tocsr()
    if lonely.any():  # a vertex of no face averages itself
        from scipy.sparse import diags

        operator = (operator + diags(lonely.astype(float))).tocsr()
    body = connected_components(graph, directed=False)[1]
    return operator, body


def _body_volumes(
    vertices: np.ndarray,
    faces: np.ndarray,
    face_body: np.ndarray,
    bodies: int,
    *,
    chunk: int = 2**16,
) -> np.ndarray:
    """(bodies,) enclosed volume of each body: :func:`signed_volume`'s sum, per body."""
    total = np.zeros(bodies)
    starts = range(0, len(faces), chunk)
    for start, tri in zip(starts, _triangles(vertices, faces, chunk), strict=True):
        part = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))
        total += np.bincount(face_body[start : start + chunk], part, minlength=bodies)
    return total / 6.0


def summarize(mesh: trimesh.Trimesh) -> MeshSummary:
    """Vertices, faces, watertightness, volume, area and number of bodies of ``mesh``.

    Computed from the face array directly, not through trimesh's cached properties
    (``is_watertight`` and ``body_count`` keep about 140 bytes a face cached on the mesh
    and peak at about 330): the same answers at a fraction of the memory.
    """
    watertight, bodies = edge_topology(mesh.faces, len(mesh.vertices))
    settled = mesh.metadata.get(SETTLED, {})
    return MeshSummary(
        vertices=int(len(mesh.vertices)),
        faces=int(len(mesh.faces)),
        watertight=watertight,
        volume=signed_volume(mesh.vertices, mesh.faces),
        area=_area(mesh.vertices, mesh.faces),
        bodies=bodies,
        bounds=np.asarray(mesh.bounds, dtype=float).tolist(),
        dropped_bodies=int(settled.get("dropped_bodies", 0)),
        dropped_volume=float(settled.get("dropped_volume", 0.0)),
        degenerate_faces=int(settled.get("degenerate_faces", 0)),
    )


#: ``mesh.metadata`` key: what :func:`settle_mesh` did (bodies dropped, their volume,
#: degenerate faces removed)
SETTLED = "fracrecon_settled"


def settle_mesh(mesh: trimesh.Trimesh, *, min_volume: float = 0.0) -> trimesh.Trimesh:
    """``mesh`` as a file will store it and every reader will see it.

    1. Bodies (connected pieces) whose enclosed volume is below ``min_volume`` mm^3 (in
       size: a cavity's inner shell by its own size) are left out.
    2. The vertices are rounded to float32, the precision of a binary STL (and what the
       other formats are written from), and vertices at one position are merged, as
       trimesh's ``load``, VTK, numpy-stl and 3D Slicer merge them.
    3. Faces of zero area (two corners at one position, or three on a line) are removed,
       and vertices no face uses.

    So :func:`summarize` of the result counts edges, watertightness and bodies on the
    mesh the file holds, not on the vertex indices of the mesh before it is written.
    What was done is kept in ``metadata[SETTLED]`` (``dropped_bodies``,
    ``dropped_volume``, ``degenerate_faces``); the other metadata (the frame) is kept.

    Returns
    -------
    trimesh.Trimesh
        A new mesh (``mesh`` is not changed).
    """
    import trimesh
    from trimesh.constants import tol

    if not np.isfinite(min_volume) or min_volume < 0:
        raise ParameterError(f"min_volume must be a number of mm^3 >= 0, got {min_volume!r}")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    dropped, dropped_volume = 0, 0.0
    if min_volume > 0 and len(faces):
        _, body = _umbrella(faces, len(vertices))
        face_body = body[faces[:, 0]]
        bodies = int(body.max()) + 1
        centre = vertices.mean(axis=0)
        size = np.abs(_body_volumes(vertices - centre, faces, face_body, bodies))
        has_faces = np.bincount(face_body, minlength=bodies) > 0
        small = (size < min_volume) & has_faces
        if small.any():
            dropped, dropped_volume = int(small.sum()), float(size[small].sum())
            faces = faces[~small[face_body]]
    rounded = vertices.astype(np.float32).astype(np.float64)
    settled = trimesh.Trimesh(vertices=rounded, faces=faces, process=False)
    settled.merge_vertices()  # by position, as trimesh.load does (its tol.merge digits)
    keep = settled.nondegenerate_faces(height=tol.merge)
    degenerate = int(np.count_nonzero(~keep))
    if degenerate:
        settled.update_faces(keep)
    settled.remove_unreferenced_vertices()
    settled.metadata.update(
        {k: v for k, v in mesh.metadata.items() if k != END_CAPS}  # caps: old indices
    )
    settled.metadata[SETTLED] = {
        "dropped_bodies": dropped,
        "dropped_volume": dropped_volume,
        "degenerate_faces": degenerate,
    }
    if dropped:
        logger.info(
            "left out %d bodies under %g mm^3 (%.3g mm^3 in all)",
            dropped,
            min_volume,
            dropped_volume,
        )
    if degenerate:
        logger.info("removed %d faces of zero area", degenerate)
    return settled


def edge_topology(faces: np.ndarray, vertices: int) -> tuple[bool, int]:
    """``(watertight, bodies)`` of a triangle mesh of ``vertices`` vertices.

    Watertight: every edge is shared by exactly two faces. Bodies: connected groups of
    vertices joined by edges (an unused vertex is a group of its own). Both are
    trimesh's rules (``is_watertight``, ``body_count``).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return False, int(vertices)
    start = faces.reshape(-1)  # edge k of face f runs from vertex 3f + k ...
    end = np.roll(faces, -1, axis=1).reshape(-1)  # ... to the next vertex of the face
    graph = coo_matrix((np.ones(start.size, dtype=np.int8), (start, end)), (vertices,) * 2)
    bodies = int(connected_components(graph, directed=False)[0])
    del graph
    key = np.minimum(start, end) * vertices + np.maximum(start, end)
    del start, end
    key.sort()
    pairs = key.size % 2 == 0 and bool(np.all(key[0::2] == key[1::2]))
    watertight = pairs and bool(np.all(key[1:-1:2] != key[2::2]))
    return watertight, bodies


def _area(vertices: np.ndarray, faces: np.ndarray, *, chunk: int = 2**16) -> float:
    """Surface area of a triangle mesh, ``chunk`` faces at a time."""
    total = 0.0
    for tri in _triangles(vertices, faces, chunk):
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        total += float(np.sqrt(np.einsum("ij,ij->i", cross, cross)).sum())
    return total / 2.0


_STL_FACET = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])


def _write_binary_stl(
    vertices: np.ndarray,
    faces: np.ndarray,
    path: str | os.PathLike,
    *,
    chunk: int = 2**16,
    header: bytes = b"",
) -> None:
    """Binary STL, ``chunk`` facets at a time; the bytes of trimesh's binary export.

    An 80-byte header (``header`` padded with zero bytes), the facet count, then per
    facet the unit normal of ``(v1 - v0) x (v2 - v1)`` (zero for a degenerate facet) and
    the three vertices in float32. Written in chunks, so the export costs a chunk of
    memory instead of about 260 bytes a face.
    """
    if len(header) > 80 or header[:5].lower() == b"solid":  # "solid": ASCII STL's start
        raise ValueError(f"a binary STL header is 80 bytes not starting 'solid', got {header!r}")
    with open(path, "wb") as fh:
        fh.write(header.ljust(80, b"\0"))
        fh.write(np.uint32(len(faces)).tobytes())
        for tri in _triangles(vertices, faces, chunk):
            normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1])
            length = np.sqrt(np.einsum("ij,ij->i", normal, normal))
            valid = length > 1e-12
            normal[valid] /= length[valid, None]
            normal[~valid] = 0.0
            packed = np.zeros(len(tri), dtype=_STL_FACET)
            packed["normal"] = normal
            packed["vertices"] = tri
            fh.write(packed.tobytes())


@dataclass(frozen=True)
class MeshFormat:
    """One mesh file format of :data:`MESH_FORMATS`.

    Attributes
    ----------
    file_type : str
        The format's name: trimesh's, with which :func:`load_mesh` reads it, unless
        ``read`` is given.
    write : callable
        ``write(mesh, path)``: the whole file at ``path`` (a temporary file beside the
        target, of the same suffix).
    read : callable, optional
        ``read(path) -> (vertices, faces, space)``: fracrecon's own reader (``space`` the
        frame the file declares, or None), used instead of trimesh's.
    """

    file_type: str
    write: Callable[[trimesh.Trimesh, Path], None]
    read: Callable[[Path], tuple[np.ndarray, np.ndarray, str | None]] | None = None


def _declaration(mesh: trimesh.Trimesh) -> str:
    """``SPACE=LPS`` or ``SPACE=RAS``: the frame of ``mesh`` as Slicer writes it."""
    return f"SPACE={mesh_space(mesh)}"


def _write_stl(mesh: trimesh.Trimesh, path: Path) -> None:
    header = f"{_declaration(mesh)} fracrecon".encode("ascii")
    _write_binary_stl(mesh.vertices, mesh.faces, path, header=header)


def _export(mesh: trimesh.Trimesh, path: Path, *, file_type: str) -> None:
    """trimesh's export, with the declaration of the frame as a comment line: the first
    line of an OBJ (``# SPACE=LPS``), the line after ``format`` of a PLY header
    (``comment SPACE=LPS``); other types as trimesh writes them."""
    data = mesh.export(file_type=file_type)
    data = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    if file_type == "obj":
        data = f"# {_declaration(mesh)}\n".encode("ascii") + data
    elif file_type == "ply":  # "ply\nformat ... 1.0\n" first
        after = data.index(b"\n", data.index(b"\nformat ") + 1) + 1
        data = data[:after] + f"comment {_declaration(mesh)}\n".encode("ascii") + data[after:]
    with open(path, "wb") as fh:
        fh.write(data)


def _write_vtk(mesh: trimesh.Trimesh, path: Path, *, xml: bool) -> None:
    write = vtkfile.write_xml if xml else vtkfile.write_legacy
    write(mesh.vertices, mesh.faces, path, space=mesh_space(mesh))


#: The mesh formats by suffix (as trimesh's ``_mesh_exporters``): binary STL by
#: :func:`_write_binary_stl`, OBJ and binary PLY by trimesh's export, binary legacy VTK
#: and VTK XML PolyData by :mod:`fracrecon.vtkfile` (which reads them too); each
#: declares the mesh's frame (see the module docstring). A new format is a row here; the
#: checks, :func:`write_mesh` and :func:`load_mesh` follow the table.
MESH_FORMATS: dict[str, MeshFormat] = {
    ".stl": MeshFormat("stl", _write_stl),
    ".obj": MeshFormat("obj", functools.partial(_export, file_type="obj")),
    ".ply": MeshFormat("ply", functools.partial(_export, file_type="ply")),
    ".vtk": MeshFormat("vtk", functools.partial(_write_vtk, xml=False), vtkfile.read_legacy),
    ".vtp": MeshFormat("vtp", functools.partial(_write_vtk, xml=True), vtkfile.read_xml),
}

#: Suffix -> trimesh file type, a view of :data:`MESH_FORMATS` made at import.
MESH_SUFFIXES = {suffix: fmt.file_type for suffix, fmt in MESH_FORMATS.items()}

#: The formats' names (their suffixes without the dot), for options such as
#: ``--mesh-format``.
MESH_FORMAT_NAMES = tuple(suffix.lstrip(".") for suffix in MESH_FORMATS)


def _mesh_format(path: str | os.PathLike) -> MeshFormat:
    suffix = full_suffix(path)
    fmt = MESH_FORMATS.get(suffix)
    if fmt is None:
        raise OutputError(
            f"cannot write a mesh as {str(path)!r}: unknown suffix {suffix or '(none)'!r}; "
            f"use one of {', '.join(MESH_FORMATS)}"
        )
    return fmt


def check_mesh_path(path: str | os.PathLike) -> str:
    """The trimesh file type for ``path``, or an OutputError listing the formats."""
    return _mesh_format(path).file_type


def is_mesh_path(path: str | os.PathLike) -> bool:
    """True when ``path`` has the suffix of a format of :data:`MESH_FORMATS`."""
    return full_suffix(path) in MESH_FORMATS


def write_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike) -> None:
    """Write ``mesh`` by suffix (binary ``.stl``, ``.obj``, binary ``.ply``, binary legacy
    ``.vtk``, ``.vtp``), atomically.

    The file declares the mesh's frame (:func:`mesh_space`: LPS for a mesh that does not
    say, the frame a file without a declaration is read in)."""
    fmt = _mesh_format(path)
    with atomic_output(path) as tmp:
        try:
            fmt.write(mesh, tmp)
        except OSError as exc:
            raise OutputError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from exc
    logger.info("wrote %s (%d faces)", path, len(mesh.faces))


_STL_HEADER = 84  # 80 bytes of text, then the triangle count (uint32)
_STL_FACET_BYTES = 50
#: bytes ASCII text may hold (and anything >= 128, for UTF-8 names)
_TEXT = bytes(range(32, 127)) + b"\t\n\r\f\v" + bytes(range(128, 256))


def _stl_problem(path: Path) -> str | None:
    """Why ``path`` is neither a binary STL whose size matches its triangle count nor ASCII
    STL text (None when it may be either), read from its first bytes and its size."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(4096)
    count = int.from_bytes(head[80:_STL_HEADER], "little") if size >= _STL_HEADER else 0
    expected = _STL_HEADER + _STL_FACET_BYTES * count
    if size >= _STL_HEADER and size == expected:
        return None  # binary STL
    if head.lstrip()[:5].lower() == b"solid" and not head.translate(None, _TEXT):
        return None  # ASCII STL
    if size < _STL_HEADER:
        return f"it is {size} bytes, shorter than a binary STL header ({_STL_HEADER} bytes)"
    return (
        f"its header declares {count} triangles ({expected} bytes) but the file has "
        f"{size} bytes: it is truncated or corrupt"
    )


_HEADER_LINES = 4096  # lines of an OBJ or PLY header searched for the frame
_LINE = 4096  # bytes of a header line read at most


def _header_text(path: Path, file_type: str) -> bytes:
    """Where a mesh file declares its frame: the 80-byte header of a binary STL (the
    first line of an ASCII one), the leading comment lines of an OBJ, the comment lines
    of a PLY header; nothing for another format."""
    if file_type not in ("stl", "obj", "ply"):
        return b""
    with path.open("rb") as fh:
        if file_type == "stl":
            head = fh.read(_STL_HEADER)
            count = int.from_bytes(head[80:], "little") if len(head) == _STL_HEADER else -1
            if path.stat().st_size == _STL_HEADER + _STL_FACET_BYTES * count:
                return head[:80]  # binary
            return (head + fh.readline(_LINE)).split(b"\n", 1)[0]  # ASCII: "solid NAME"
        found = []
        for _ in range(_HEADER_LINES):
            line = fh.readline(_LINE)
            if not line:
                break
            line = line.strip()
            if file_type == "obj" and line.startswith(b"#"):
                found.append(line[1:])
            elif file_type == "ply" and line.startswith((b"comment", b"obj_info")):
                found.append(line)
            elif (file_type == "obj" and line) or line == b"end_header":
                break  # the comments before the first data line; the PLY header
        return b"\n".join(found)


def read_space(path: str | os.PathLike) -> str | None:
    """The world frame a mesh file declares (``'LPS'`` or ``'RAS'``), None when it has no
    declaration; read as 3D Slicer reads it: ``SPACE=RAS`` in the header text (see
    :func:`_header_text`) means RAS, else ``SPACE=LPS`` LPS."""
    path = Path(path)
    fmt = MESH_FORMATS.get(full_suffix(path))
    if fmt is None:
        raise InputError(f"{str(path)!r} is not a mesh file; use one of {', '.join(MESH_FORMATS)}")
    try:
        if fmt.read is not None:  # the frame is read with the mesh
            return fmt.read(path)[2]
        text = _header_text(path, fmt.file_type)
    except OSError as exc:
        raise InputError(f"cannot read the mesh {str(path)!r}: {exc.strerror or exc}") from exc
    for space in ("RAS", "LPS"):
        if f"SPACE={space}".encode("ascii") in text:
            return space
    return None


def load_mesh(
    path: str | os.PathLike,
    *,
    purpose: str = "to draw",
    space: str | None = None,
    memory_limit: int | None = None,
    bytes_per_face: int = 0,
) -> trimesh.Trimesh:
    """Read a triangle mesh file of one of :data:`MESH_FORMATS`.

    Parameters
    ----------
    path : path-like
        A ``.stl``, ``.obj`` or ``.ply`` file (read as its row's trimesh file type), or a
        ``.vtk`` or ``.vtp`` one (read by :mod:`fracrecon.vtkfile`).
    purpose : str
        What the mesh is for, ending the message about a file without triangles
        (``mesh 'x.stl' has no triangles to draw``).
    space : {'LPS', 'RAS'}, optional
        Bring the mesh into this world frame (mirror x and y when the file declares the
        other one); by default it keeps the coordinates of the file.
    memory_limit : int, optional
        Bytes the mesh may take to read and use (``--max-memory``), counting what this
        process holds; default the memory available now. Checked against the face count
        of the header before the file is read (:mod:`fracrecon.meshfile`).
    bytes_per_face : int
        What a face costs the caller's work after the read, at least
        (:data:`fracrecon.meshfile.COMPARE_BYTES_PER_FACE`).

    Returns
    -------
    trimesh.Trimesh
        ``metadata[SPACE]`` its frame (the file's declaration, LPS without one, or
        ``space``) and ``metadata[SPACE_DECLARED]`` whether the file declared one.

    Raises
    ------
    InputError
        The suffix is not a mesh format's, the file is missing, unreadable or corrupt
        (a binary STL whose size does not match its triangle count), it holds no
        triangles, a vertex coordinate is NaN or infinite, an OBJ face has index 0, a
        PLY header declares more faces than the file holds, or a VTK file's counts do
        not fit its size or its arrays (:mod:`fracrecon.vtkfile`).
    ResourceError
        Its faces need more memory than ``memory_limit`` (or than is available).
    """
    path = Path(path)
    fmt = MESH_FORMATS.get(full_suffix(path))
    if fmt is None:
        raise InputError(f"{str(path)!r} is not a mesh file; use one of {', '.join(MESH_FORMATS)}")
    if not path.is_file():
        raise InputError(f"mesh {str(path)!r} does not exist")
    kind = fmt.file_type.upper()
    problem = _stl_problem(path) if fmt.file_type == "stl" else None
    if problem is not None:
        raise InputError(f"cannot read the mesh {str(path)!r} as {kind}: {problem}")
    from .meshfile import check_loaded_faces, check_mesh_file

    size = check_mesh_file(
        path,
        fmt.file_type,
        memory_limit=memory_limit,
        purpose=purpose,
        bytes_per_face=bytes_per_face,
    )
    declared = None
    try:
        import trimesh

        if fmt.read is not None:
            vertices, faces, declared = fmt.read(path)
            mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        else:
            # unprocessed first: processing drops NaN vertices with their triangles
            with np.errstate(all="ignore"):  # a NaN vertex is refused below, not warned of
                mesh = trimesh.load(str(path), file_type=fmt.file_type, force="mesh", process=False)
    except InputError:
        raise
    except Exception as exc:  # trimesh raises many kinds on a corrupt file
        # an ImportError is trimesh falling back on a text decoder it lacks: not text
        detail = "it is corrupt or not text" if isinstance(exc, ImportError) else exc
        raise InputError(f"cannot read the mesh {str(path)!r} as {kind}: {detail}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"mesh {str(path)!r} has no triangles {purpose}")
    check_loaded_faces(path, size, len(mesh.faces))
    bad = int(np.count_nonzero(~np.isfinite(mesh.vertices).all(axis=1)))
    if bad:
        raise InputError(
            f"mesh {str(path)!r} has a NaN or infinite coordinate at {bad} of its "
            f"{len(mesh.vertices)} vertices: the file is corrupt"
        )
    mesh = mesh.process()  # what trimesh.load does by default: merge duplicate vertices
    if fmt.read is None:
        declared = read_space(path)
    mesh.metadata[SPACE] = declared or DEFAULT_SPACE
    mesh.metadata[SPACE_DECLARED] = declared is not None
    return mesh if space is None else to_space(mesh, space)
