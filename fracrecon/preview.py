"""Pictures of reconstructions: a shaded mesh, optionally with the input slices' contours.

Rendering is headless: a :class:`matplotlib.figure.Figure` drawn by the Agg canvas,
never pyplot, so no display (and no ``MPLBACKEND``) is needed. The mesh is a
``Poly3DCollection`` under an orthographic camera (``elev``, ``azim`` in degrees, as in
:meth:`mpl_toolkits.mplot3d.axes3d.Axes3D.view_init`), with equal scale on the three
axes and Lambert shading from the face normals, lit from above the camera's left
shoulder. Meshes with more than ``max_faces`` faces are decimated by vertex clustering
first, so large CT meshes render in seconds.

The slice contours (the seed paper's Figure 6 style) are the ``find_contours`` level
0.5 lines of each slice mask, placed in world coordinates through the stack's geometry
exactly as the mesh is (:meth:`fracrecon.stack.SliceStack.to_world`); they lie on the
surface (the surface passes through every slice contour) and are drawn over it, hidden
parts included, so the input shapes stay readable.

matplotlib is an optional dependency (``pip install 'fracrecon[plot]'``); it is imported
only inside the functions that draw.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import FracreconError, InputError, OutputError, ParameterError
from .io.atomic import atomic_output, full_suffix
from .mesh import SPACE_DECLARED, is_mesh_path, load_mesh, mesh_space  # the loader, re-exported
from .stack import SliceStack

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "CONTOUR_COLOR",
    "DEFAULT_AZIM",
    "DEFAULT_ELEV",
    "DEFAULT_SIZE",
    "MAX_FACES",
    "check_preview_path",
    "decimate",
    "is_mesh_path",
    "load_mesh",
    "render_mesh",
    "render_reconstruction",
    "require_matplotlib",
    "slice_contours",
    "space_title",
]

logger = logging.getLogger(__name__)

#: Camera elevation and azimuth in degrees (matplotlib's convention).
DEFAULT_ELEV = 25.0
DEFAULT_AZIM = -60.0
#: Picture size in pixels (width, height).
DEFAULT_SIZE = (640, 480)
#: Faces drawn at most; larger meshes are decimated by vertex clustering.
MAX_FACES = 30000
#: Colour of the surface and of the slice contours (RGB in [0, 1]).
SURFACE_COLOR = (0.62, 0.72, 0.86)
CONTOUR_COLOR = (0.85, 0.1, 0.1)
#: Slices whose contours are drawn at most (evenly chosen, the end slices included).
MAX_CONTOUR_SLICES = 12

_DPI = 100
_SIZE_RANGE = (32, 8192)


def require_matplotlib() -> None:
    """Raise a FracreconError naming the extra to install when matplotlib is missing."""
    try:
        import matplotlib  # noqa: F401
        from mpl_toolkits.mplot3d import art3d  # noqa: F401
    except ImportError as exc:
        raise FracreconError(
            f"pictures need matplotlib ({exc}); install it with: pip install 'fracrecon[plot]'"
        ) from None


def check_preview_path(path: str | os.PathLike) -> Path:
    """Check that ``path`` names a PNG and that matplotlib is there, before any work."""
    path = Path(path)
    if full_suffix(path) != ".png":
        raise OutputError(f"preview {str(path)!r}: a preview is a PNG; use a .png file name")
    require_matplotlib()
    return path


def _check_view(elev: float, azim: float, width: int, height: int, max_faces: int) -> None:
    for name, value in (("elev", elev), ("azim", azim)):
        if not math.isfinite(value):
            raise ParameterError(f"{name} must be a finite angle in degrees, got {value}")
    lo, hi = _SIZE_RANGE
    for name, value in (("width", width), ("height", height)):
        if not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
            raise ParameterError(f"{name} must be an integer in [{lo}, {hi}] pixels, got {value}")
    if not isinstance(max_faces, (int, np.integer)) or max_faces < 100:
        raise ParameterError(f"max_faces must be an integer >= 100, got {max_faces}")


def decimate(mesh: trimesh.Trimesh, max_faces: int = MAX_FACES) -> trimesh.Trimesh:
    """A coarser copy of ``mesh`` with at most ``max_faces`` faces (vertex clustering).

    Vertices are snapped to a cubic grid, each cell's vertices merged at their mean,
    and faces that collapse are dropped. The grid is refined or coarsened until the face
    count fits. Meant for pictures, not for measurements: thin parts may close up.
    """
    if len(mesh.faces) <= max_faces:
        return mesh
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    lo = vertices.min(axis=0)
    # faces of a surface scale as 1/cell^2: start from the mean edge and grow
    cell = float(mesh.edges_unique_length.mean()) * math.sqrt(len(faces) / max_faces)
    for _ in range(30):
        keys = np.floor((vertices - lo) / cell).astype(np.int64)
        _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        cluster = cluster.reshape(-1)
        merged = np.zeros((counts.size, 3))
        np.add.at(merged, cluster, vertices)
        merged /= counts[:, None]
        new_faces = cluster[faces]
        keep = (
            (new_faces[:, 0] != new_faces[:, 1])
            & (new_faces[:, 1] != new_faces[:, 2])
            & (new_faces[:, 0] != new_faces[:, 2])
        )
        new_faces = new_faces[keep]
        _, first = np.unique(np.sort(new_faces, axis=1), axis=0, return_index=True)
        new_faces = new_faces[np.sort(first)]  # a face merged twice is drawn once
        if len(new_faces) <= max_faces:
            break
        cell *= 1.25
    logger.info("decimated the mesh from %d to %d faces to draw it", len(faces), len(new_faces))
    import trimesh

    return trimesh.Trimesh(vertices=merged, faces=new_faces, process=False)


def slice_contours(
    masks: np.ndarray,
    geometry: SliceStack,
    *,
    positions: np.ndarray | None = None,
    max_slices: int | None = MAX_CONTOUR_SLICES,
) -> list[np.ndarray]:
    """Contours of each slice mask as world polylines.

    Parameters
    ----------
    masks : (Z, Y, X) ndarray of bool
        Inside of each slice.
    geometry : SliceStack
        Pixel spacing, origin and axes that place pixel (row, column) at a position.
    positions : (Z,) ndarray, optional
        Stacking position (mm) of each mask; the stack's slice positions by default.
    max_slices : int or None
        Draw the contours of at most this many slices, evenly chosen with the first and
        last included (None: every slice).

    Returns
    -------
    list of (N, 3) ndarray
        Closed polylines (first point repeated last) in world mm, along the boundary
        between inside and outside pixels, where the mesh's surface crosses the slice.
    """
    from skimage.measure import find_contours

    masks = np.asarray(masks, dtype=bool)
    positions = geometry.positions if positions is None else np.asarray(positions, dtype=float)
    if masks.ndim != 3 or positions.shape != (masks.shape[0],):
        raise InputError(
            f"need (Z, Y, X) masks and one position per mask, got {masks.shape} and "
            f"{positions.shape}"
        )
    chosen = np.arange(masks.shape[0])
    if max_slices is not None and masks.shape[0] > max_slices:
        chosen = np.unique(np.round(np.linspace(0, masks.shape[0] - 1, max_slices)).astype(int))
    lines = []
    for k in chosen:
        padded = np.pad(masks[k], 1).astype(np.float64)  # shapes at the border close too
        for contour in find_contours(padded, 0.5):
            rows, cols = contour[:, 0] - 1.0, contour[:, 1] - 1.0
            xyp = np.column_stack([cols, rows, np.full(rows.size, positions[k])])
            lines.append(geometry.to_world(xyp))
    return lines


def _direction(elev: float, azim: float) -> np.ndarray:
    """Unit vector from the scene towards a camera at ``elev``, ``azim`` degrees."""
    e, a = math.radians(elev), math.radians(azim)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def _shade(normals: np.ndarray, elev: float, azim: float) -> np.ndarray:
    """(F, 3) RGB face colours: ambient plus Lambert diffuse from a light near the camera.

    The light sits above and left of the camera as seen on the picture, at any view.
    """
    view = _direction(elev, azim)
    up = np.array([0.0, 0.0, 1.0]) - view[2] * view
    if np.linalg.norm(up) < 1e-6:  # looking straight down or up: the picture's up is +y
        up = np.array([-math.sin(math.radians(azim)), math.cos(math.radians(azim)), 0.0])
    up /= np.linalg.norm(up)
    right = np.cross(up, view)
    light = view + 0.6 * up - 0.45 * right
    light /= np.linalg.norm(light)
    diffuse = np.clip(normals @ light, 0.0, 1.0)
    intensity = 0.35 + 0.65 * diffuse
    return np.clip(np.asarray(SURFACE_COLOR)[None, :] * intensity[:, None] * 1.12, 0.0, 1.0)


def _fit(
    ax, points: np.ndarray, aspect: tuple, *, margin: float = 0.05, title_space: float = 0.0
) -> None:
    """Zoom and shift the 3D axes (box ``aspect``) so the projected ``points`` fill the figure.

    Under the orthographic camera the picture of the scene scales linearly with the
    axes' zoom about the axes' centre, so one projection of the points gives the zoom
    and the shift that centre them with ``margin`` (a fraction of the picture) all round
    and ``title_space`` kept free at the top.
    """
    from mpl_toolkits.mplot3d import proj3d

    fig = ax.get_figure()
    fig_w, fig_h = fig.get_size_inches() * fig.dpi
    ax.apply_aspect()
    xs, ys, _ = proj3d.proj_transform(points[:, 0], points[:, 1], points[:, 2], ax.get_proj())
    pixels = ax.transData.transform(np.column_stack([xs, ys]))
    lo, hi = pixels.min(axis=0), pixels.max(axis=0)
    box = ax.get_position()
    pivot = np.array([(box.x0 + box.x1) / 2 * fig_w, (box.y0 + box.y1) / 2 * fig_h])
    room = np.array([(1 - 2 * margin) * fig_w, (1 - 2 * margin - title_space) * fig_h])
    zoom = float(np.min(room / np.maximum(hi - lo, 1e-9)))
    centre = pivot + zoom * ((lo + hi) / 2 - pivot)
    target = np.array([fig_w / 2, (1 - title_space) * fig_h / 2])
    shift = (target - centre) / np.array([fig_w, fig_h])
    ax.set_position((shift[0], shift[1], 1.0, 1.0))
    ax.set_box_aspect(aspect, zoom=zoom)


def render_mesh(
    mesh: trimesh.Trimesh,
    path: str | os.PathLike,
    *,
    contours: list[np.ndarray] | None = None,
    elev: float = DEFAULT_ELEV,
    azim: float = DEFAULT_AZIM,
    width: int = DEFAULT_SIZE[0],
    height: int = DEFAULT_SIZE[1],
    title: str | None = None,
    max_faces: int = MAX_FACES,
) -> Path:
    """Render ``mesh`` to a PNG of ``width`` x ``height`` pixels, without a display.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The surface, in world units (mm).
    path : path-like
        The ``.png`` to write (atomically: a failure leaves no partial file).
    contours : list of (N, 3) ndarray, optional
        World polylines drawn over the surface (see :func:`slice_contours`).
    elev, azim : float
        Camera elevation and azimuth in degrees.
    width, height : int
        Picture size in pixels.
    title : str, optional
        A line of text at the top left.
    max_faces : int
        Larger meshes are decimated to about this many faces first (:func:`decimate`).

    Returns
    -------
    Path
        ``path``.
    """
    path = check_preview_path(path)
    _check_view(elev, azim, width, height, max_faces)
    if len(mesh.faces) == 0:
        raise InputError("the mesh has no faces to draw")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    drawn = decimate(mesh, max_faces)
    triangles = np.asarray(drawn.vertices)[np.asarray(drawn.faces)]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    colors = _shade(normals, elev, azim)

    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI, facecolor="white")
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d", computed_zorder=False)
    ax.set_proj_type("ortho")
    ax.view_init(elev=elev, azim=azim)
    surface = Poly3DCollection(
        triangles, facecolors=colors, edgecolors=colors, linewidths=0.25, zorder=1
    )
    ax.add_collection3d(surface)
    points = [triangles.reshape(-1, 3)] + list(contours or [])
    every = np.concatenate(points)
    lo, hi = every.min(axis=0), every.max(axis=0)
    extent = np.maximum(hi - lo, 1e-6 * max(float((hi - lo).max()), 1e-12))
    centre = (lo + hi) / 2
    ax.set_xlim(centre[0] - extent[0] / 2, centre[0] + extent[0] / 2)
    ax.set_ylim(centre[1] - extent[1] / 2, centre[1] + extent[1] / 2)
    ax.set_zlim(centre[2] - extent[2] / 2, centre[2] + extent[2] / 2)
    ax.set_box_aspect(tuple(extent))  # equal scale on x, y and z
    ax.set_axis_off()
    _fit(ax, every, tuple(extent), title_space=0.08 if title else 0.0)
    surface.set_clip_on(False)  # the 3D axes is a square; the picture need not be
    width_of_line = 1.6 if len(contours or []) <= 4 else 0.9  # many slices: thinner lines
    for line in contours or []:
        ax.plot(*line.T, color=CONTOUR_COLOR, lw=width_of_line, zorder=3, clip_on=False)
    if title:
        fig.text(0.02, 0.97, title, ha="left", va="top", fontsize=10)
    with atomic_output(path) as tmp:
        try:
            fig.savefig(tmp, format="png", dpi=_DPI, facecolor="white")
        except OSError as exc:
            raise OutputError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from exc
    logger.info("wrote %s (%dx%d, %d faces)", path, width, height, len(drawn.faces))
    return path


def render_reconstruction(
    rec,
    path: str | os.PathLike,
    *,
    mesh: trimesh.Trimesh | None = None,
    contours: bool = True,
    **view,
) -> Path:
    """Render a :class:`fracrecon.pipeline.Reconstruction` with its slices' contours.

    ``mesh`` is the surface of ``rec`` if already built (otherwise it is made with
    :meth:`~fracrecon.pipeline.Reconstruction.to_mesh`); ``view`` goes to
    :func:`render_mesh`.
    """
    check_preview_path(path)
    if mesh is None:
        mesh = rec.to_mesh()
    lines = _contours_on(mesh, rec) if contours else None
    return render_mesh(mesh, path, contours=lines, **view)


def _contours_on(mesh: trimesh.Trimesh, rec) -> list[np.ndarray]:
    """The slice contours of ``rec`` in the world frame of ``mesh`` (mirrored in x and y
    when the mesh is in the other frame than the stack's)."""
    lines = slice_contours(rec.masks, rec.stack)
    if mesh_space(mesh) != rec.stack.frame:
        lines = [line * np.array([-1.0, -1.0, 1.0]) for line in lines]
    return lines


def space_title(mesh: trimesh.Trimesh) -> str:
    """The world frame of ``mesh`` as a picture's title: ``SPACE=LPS``, and for a file
    that declared none, that it was read as LPS."""
    if mesh.metadata.get(SPACE_DECLARED, True):
        return f"SPACE={mesh_space(mesh)}"
    return f"SPACE={mesh_space(mesh)} (not declared in the file: read as LPS, as Slicer does)"
