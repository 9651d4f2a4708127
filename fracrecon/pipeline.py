"""Slice masks -> gap solves -> stitched volume: the reconstruction of one series.

:func:`reconstruct` takes a stack of slice masks
(:func:`fracrecon.segment.segment_to_mask_stack` makes one from images). Every
consecutive pair of slices is one gap, solved independently by
:func:`fracrecon.solver.solve_gap` (or filled by a baseline), in this process or on a
pool (:mod:`fracrecon.pool`) through the same task function. The stitched volume holds
the original slices (their exact +1/-1 phases, so the surface passes through the given
contours) at their positions and the ``nh - 1`` solved planes of each gap between them,
at evenly divided positions of that gap, so uneven slice spacing is kept.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.fft

from .baselines import BASELINES, interpolate_gap
from .errors import InputError, ParameterError
from .memory import check_memory
from .pool import run_tasks
from .redistance import anchor_planes, check_mesh_field, distance_field, moved_across
from .solver import (
    GapReport,
    SolverParameters,
    initial_phase,
    kept_start_distance,
    slice_phase,
    solve_gap,
)
from .stack import SliceStack
from .start import StartChoice, choose_start

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "DEFAULT_CROP_MARGIN",
    "METHODS",
    "GapProgress",
    "Reconstruction",
    "crop_window",
    "cubic_steps",
    "interface_width",
    "crop_cells",
    "reconstruct",
    "resolve_steps",
    "solve_one_gap",
    "stitch_positions",
]

#: Ways to fill a gap: the fractional Cahn–Hilliard solve and the baselines.
METHODS = ("fch", *BASELINES)

logger = logging.getLogger(__name__)

#: Default crop margin around the foreground, in interface widths (16 cells with the
#: paper's eps); see docs/performance.md for the measurements behind it.
DEFAULT_CROP_MARGIN = 4.0

#: progress(gap_index, gap_count, iteration, update)
Progress = Callable[[int, int, int, float], None]


class GapProgress:
    """A progress callback that is also told when each gap is finished.

    Pass an instance of a subclass as ``progress`` to :func:`reconstruct`: it is called
    as a :data:`Progress` during the solves that run in this process, and
    :meth:`gap_done` is called once for every gap as it finishes (a gap with nothing to
    solve included), in this process and in the order the gaps finish, whatever
    ``jobs``. Counting those calls gives a count of finished gaps that never goes back.
    """

    def __call__(self, gap_index: int, gap_count: int, iteration: int, update: float) -> None:
        """A solve in this process at ``iteration`` (``jobs == 1`` only)."""

    def gap_done(self, gap_index: int, gap_count: int, report: GapReport) -> None:
        """Gap ``gap_index`` of ``gap_count`` is finished; ``report`` says how."""


@dataclass(frozen=True)
class Reconstruction:
    """A stitched reconstruction of one series.

    The phase is stored on the in-plane ``window`` that holds every slice's foreground
    plus the crop margin; outside it the phase is -1 (background). :attr:`phase` gives
    the full-size array.

    Attributes
    ----------
    window_phase : (P, wy, wx) ndarray of float32
        Phase field on the window, +1 inside; ``P = (Z - 1) * nh + 1`` planes. float32
        whatever the solve dtype: it is what marching cubes and the NIfTI output use,
        and it halves the one array that grows with the series. It is the interior of
        an array with a border of -1, which :func:`fracrecon.mesh.phase_to_mesh` uses
        as its padding instead of a copy.
    window : (y0, y1, x0, x1) tuple of int
        Rows ``y0:y1`` and columns ``x0:x1`` of the slices the window covers.
    plane_positions : (P,) ndarray
        Stacking position (mm) of every plane; the original slices are at ``::nh``.
    stack : SliceStack
        The slice masks reconstructed (their geometry places the mesh and volume).
    params : SolverParameters
    gaps : tuple of GapReport
        One per consecutive slice pair, bottom to top.
    gap_windows : tuple of (y0, y1, x0, x1) or None
        The in-plane box each gap was solved on (None: nothing to solve).
    wall_time : float
        Seconds for the solves and stitching (the job's report adds segmentation).
    method : str
        How the gaps were filled (see :data:`METHODS`).
    start_choice : StartChoice or None
        With ``init='auto'``: the start :func:`fracrecon.start.choose_start` chose for
        the stack (``params.init`` is then that start) and its scores; None otherwise.
    start_distances : tuple or None
        With ``reconstruct(keep_starts=True)``: per gap, the start's signed distance
        (float16, ``(nh - 1, gy, gx)`` on the gap's window) or None (a gap not solved
        by the flow); None: not kept (``mesh_volume('anchored')`` computes them again).
    """

    window_phase: np.ndarray
    window: tuple[int, int, int, int]
    plane_positions: np.ndarray
    stack: SliceStack = field(repr=False)
    params: SolverParameters
    gaps: tuple[GapReport, ...]
    gap_windows: tuple[tuple[int, int, int, int] | None, ...]
    wall_time: float
    method: str = "fch"
    start_choice: StartChoice | None = None
    start_distances: tuple | None = field(default=None, repr=False)

    @property
    def converged(self) -> bool:
        return all(g.converged for g in self.gaps)

    @property
    def phase(self) -> np.ndarray:
        """(P, Y, X) full-size phase field (float64; allocated on every access)."""
        return self.full_phase()

    @property
    def offset(self) -> tuple[int, int]:
        """Slice pixel (row, column) of ``window_phase[:, 0, 0]``."""
        return self.window[0], self.window[2]

    @property
    def masks(self) -> np.ndarray:
        """(Z, Y, X) bool: inside of each input slice (a view of the mask stack)."""
        return _mask_of(self.stack)

    def to_mesh(
        self,
        *,
        level: float = 0.0,
        space: str | None = None,
        field: str = "phase",
        volume: np.ndarray | None = None,
    ) -> trimesh.Trimesh:
        """The closed surface ``phase == level`` in world mm.

        :func:`fracrecon.mesh.phase_to_mesh` of the window phase, placed at the window,
        in the world frame ``space`` ('LPS' or 'RAS'; default the stack's frame).
        ``field='distance'`` meshes :func:`fracrecon.redistance.distance_field` of the
        phase instead, on the planes the flow or a baseline filled (the slice planes and
        the gaps that kept their start hold the slice profile already): the same inside
        in every plane, one profile across the planes; only for ``level`` 0. ``volume``:
        :meth:`mesh_volume` of ``field`` when the caller has it already (the label map
        is its inside, :func:`fracrecon.job.finish_job`).
        """
        from .mesh import phase_to_mesh

        check_mesh_field(field)
        if field != "phase" and level != 0:
            raise ParameterError(f"a {field} field is meshed at level 0, got {level}")
        return phase_to_mesh(
            self.mesh_volume(field) if volume is None else volume,
            self.plane_positions,
            self.stack,
            level=level,
            offset=self.offset,
            space=space,
        )

    def mesh_volume(self, field: str = "phase") -> np.ndarray:
        """(P, Y, X) of the window: what :meth:`to_mesh` meshes, > 0 inside.

        ``'phase'``: the phase itself; ``'distance'``:
        :func:`fracrecon.redistance.distance_field` of it on the planes the flow or a
        baseline filled (the others hold the slice profile already), the same profile on
        every plane and for every reconstruction, so two labels' fields compare;
        ``'anchored'``: that field held to each flowed gap's start where the flow moved
        the surface by less than :data:`fracrecon.redistance.ANCHOR` pixels
        (:func:`fracrecon.redistance.anchor_planes`; the starts the solve kept,
        :attr:`start_distances`, or else computed again here from the slices as the
        solve computed them; the flow's distance is computed only on the planes where
        it moved a voxel that far, the others are the start's). The linear start (the
        paper's) is no signed distance to hold to: with it, and for the baselines,
        ``'anchored'`` is ``'distance'``.
        """
        check_mesh_field(field)
        volume = self.window_phase
        if field == "phase":
            return volume
        filled = self._filled_planes()
        if not filled.any():  # the field is the phase itself: no copy to make
            return volume
        anchors = []
        if field == "anchored" and self.method == "fch" and self.params.init != "linear":
            anchors = list(self._anchors())
            # a plane where the flow moved no voxel far enough is the start's all over
            # the gap's window: no distance of the flow's to compute there
            needed = np.zeros_like(filled)
            for region, _, moved in anchors:
                needed[region[0]] |= moved.any(axis=(1, 2))
            filled &= needed
        volume = distance_field(volume, filled)
        for region, start, moved in anchors:
            anchor_planes(volume[region], start, moved)
        return volume

    def _anchors(self) -> Iterator[tuple]:
        """``(region, start_distance, moved)`` of every gap the flow solved: its inner
        planes in the window, the start's signed distance there (kept by the solve, or
        computed again from the slices as the solve computed and keeps it, float16) and
        where the flow moved a voxel across it from :data:`fracrecon.redistance.ANCHOR`
        pixels or more."""
        params, mask = self.params, _mask_of(self.stack)
        nh = params.nh
        for i, report in enumerate(self.gaps):
            window = self.gap_windows[i]
            if window is None or report.stopped_by in ("start", "constant"):
                continue
            into, out_of = _overlap(window, self.window)
            kept = None if self.start_distances is None else self.start_distances[i]
            if kept is None:
                bottom, top, outer, gap = _gap_inputs(mask, self.stack, i, window, params, "fch")
                profile = initial_phase(bottom, top, nh, params, outer, gap)[1:-1]
                kept = kept_start_distance(profile, params)  # as the solve keeps it
            start = kept[(slice(None), *out_of)]
            region = (slice(i * nh + 1, (i + 1) * nh), *into)
            yield region, start, moved_across(self.window_phase[region], start)

    def _filled_planes(self) -> np.ndarray:
        """(P,) bool: the planes inside a gap the flow or a baseline filled (not one that
        kept its start, or a constant one)."""
        nh = self.params.nh
        filled = np.zeros(self.window_phase.shape[0], bool)
        for i, report in enumerate(self.gaps):
            if report.stopped_by not in ("start", "constant"):
                filled[i * nh + 1 : (i + 1) * nh] = True
        return filled

    def full_field(
        self, field: str = "phase", dtype=np.float64, volume: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`mesh_volume` of ``field`` on the whole slice area, -1 outside the window:
        the field whose inside ``--label-map`` writes (``'phase'``: :meth:`full_phase`).
        ``volume``: that :meth:`mesh_volume` when the caller has it already."""
        if check_mesh_field(field) == "phase":
            return self.full_phase(dtype)
        y0, y1, x0, x1 = self.window
        full = np.full((self.window_phase.shape[0], *self.stack.shape[1:]), -1.0, dtype=dtype)
        full[:, y0:y1, x0:x1] = self.mesh_volume(field) if volume is None else volume
        return full

    def full_phase(self, dtype=np.float64) -> np.ndarray:
        """The phase on the whole slice area, -1 outside the window."""
        y0, y1, x0, x1 = self.window
        full = np.full((self.window_phase.shape[0], *self.stack.shape[1:]), -1.0, dtype=dtype)
        full[:, y0:y1, x0:x1] = self.window_phase
        return full

    def gap_records(self) -> list[dict]:
        """One dict per gap: the slices it joins, their positions and the solve report."""
        records = []
        for i, report in enumerate(self.gaps):
            window = self.gap_windows[i]
            records.append(
                {
                    "gap": i,
                    "bottom": self.stack.sources[i],
                    "top": self.stack.sources[i + 1],
                    "bottom_position": float(self.stack.positions[i]),
                    "top_position": float(self.stack.positions[i + 1]),
                    "window": None if window is None else list(window),
                    **report.to_dict(),
                }
            )
        return records


def interface_width(params: SolverParameters) -> float:
    """Width in cells over which the equilibrium tanh profile goes from -0.9 to 0.9.

    ``params.interface`` where it is set (it decides eps, calibrated at every s);
    otherwise the s = 1 profile of ``params.eps``: 4 cells at the paper's eps.
    """
    if params.interface is not None:
        return float(params.interface)
    return 2.0 * math.sqrt(2.0) * float(params.eps) * math.atanh(0.9) / params.cell


#: A calibrated interface (``params.interface``) narrower than this counts as this many
#: cells in the crop margin: at s < 1 the nonlocal operator reaches well beyond a narrow
#: interface. At the default margin (4 widths) the default 0.75-cell interface gets 32
#: cells: the volume within 0.5% of the uncropped solve on tests/test_pipeline.py's
#: scattered stack, against 2% at 16 cells and 0.06% at 44 (the paper's eps keeps its 16).
CROP_MIN_WIDTH = 8.0


def crop_cells(params: SolverParameters, crop_margin: float) -> int:
    """Cells of margin round a gap's foreground: ``crop_margin`` interface widths, a
    calibrated interface counting at least :data:`CROP_MIN_WIDTH` cells."""
    width = interface_width(params)
    if params.interface is not None:
        width = max(width, CROP_MIN_WIDTH)
    return math.ceil(crop_margin * width)


def _bounding_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) of the True pixels of a (…, Y, X) mask, None if there are none."""
    plane = mask.reshape(-1, *mask.shape[-2:]).any(axis=0)
    rows = np.flatnonzero(plane.any(axis=1))
    cols = np.flatnonzero(plane.any(axis=0))
    if rows.size == 0:
        return None
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _expand(lo: int, hi: int, margin: int, size: int, fast: bool) -> tuple[int, int]:
    """``lo:hi`` grown by ``margin`` on each side (to a fast FFT length), inside ``0:size``."""
    want = hi - lo + 2 * margin
    n = scipy.fft.next_fast_len(want, real=True) if fast else want
    if n >= size:
        return 0, size
    start = min(max(lo - margin - (n - want) // 2, 0), size - n)
    return start, start + n


def crop_window(
    mask: np.ndarray, margin: int | None, *, fast: bool = True
) -> tuple[int, int, int, int] | None:
    """In-plane box holding the foreground of ``mask`` (…, Y, X) plus ``margin`` pixels.

    ``fast`` rounds the sides up to fast FFT lengths. A side that would reach the slice
    size becomes the whole slice. ``margin=None`` gives the whole slice; an empty mask
    gives None.
    """
    size_y, size_x = mask.shape[-2:]
    if margin is None:
        return 0, size_y, 0, size_x
    box = _bounding_box(mask)
    if box is None:
        return None
    y0, y1 = _expand(box[0], box[1], margin, size_y, fast)
    x0, x1 = _expand(box[2], box[3], margin, size_x, fast)
    return y0, y1, x0, x1


def cubic_steps(stack: SliceStack) -> int:
    """Grid steps per gap that make the cells (about) cubic in mm: ``--nh auto``.

    The median slice gap over the finer pixel spacing, rounded, at least 2. Image files
    read without a spacing have 1-unit pixels and slices ``nh`` units apart, so this
    gives back that ``nh``.
    """
    gap = float(np.median(np.diff(stack.positions))) if len(stack) > 1 else 1.0
    return max(2, round(gap / min(stack.spacing)))


def resolve_steps(
    params: SolverParameters, stack: SliceStack, *, auto: bool, nz_given: bool = False
) -> SolverParameters:
    """``params`` for ``stack`` with ``nh`` from :func:`cubic_steps` when ``auto``; the z
    box then follows the new ``nh`` unless it was chosen (``nz_given``)."""
    if not auto:
        return params
    nz = params.nz if nz_given else None
    return dataclasses.replace(params, nh=cubic_steps(stack), nz=nz)


def stitch_positions(slice_positions: np.ndarray, nh: int) -> np.ndarray:
    """Positions of the stitched planes: each gap divided into ``nh`` equal steps."""
    slice_positions = np.asarray(slice_positions, dtype=np.float64)
    theta = np.arange(nh) / nh
    inner = slice_positions[:-1, None] + theta[None, :] * np.diff(slice_positions)[:, None]
    return np.concatenate([inner.reshape(-1), slice_positions[-1:]])


def _direct_report(planes: np.ndarray, stopped_by: str, wall_time: float) -> GapReport:
    """Report of a gap filled without iterating (a constant gap or a baseline method)."""
    return GapReport(
        iterations=0,
        stopped_by=stopped_by,
        final_update=0.0,
        final_update_change=0.0,
        wall_time=wall_time,
        box_shape=tuple(int(n) for n in planes.shape),  # type: ignore[arg-type]
        min_cross_section=int((planes > 0).sum(axis=(1, 2)).min()),
    )


def _is_constant_gap(bottom: np.ndarray, top: np.ndarray) -> bool:
    """Both slices the same constant phase: the solution is that constant."""
    value = bottom.flat[0]
    return bool(np.all(bottom == value) and np.all(top == value))


def solve_one_gap(
    bottom: np.ndarray,
    top: np.ndarray,
    params: SolverParameters,
    *,
    method: str = "fch",
    spacing: tuple[float, float] = (1.0, 1.0),
    workers: int | None = None,
    progress: Callable[[int, float], None] | None = None,
    outer: tuple | None = None,
    gap: float | None = None,
) -> tuple[np.ndarray, GapReport]:
    """Planes ``(nh + 1, Y, X)`` and report of one gap, by ``method``.

    ``bottom`` and ``top`` are +1/-1 phases; ``spacing`` (dy, dx) in mm is used by the
    distance-based baselines; ``outer`` (the slices beyond the gap, for the four-slice
    start) and ``gap`` (its length in pixels, for the parts start) by the fch solve only
    (:func:`fracrecon.solver.solve_gap`).
    """
    planes, report, _ = _solve_one(
        bottom,
        top,
        params,
        method=method,
        spacing=spacing,
        workers=workers,
        progress=progress,
        outer=outer,
        gap=gap,
    )
    return planes, report


def _solve_one(
    bottom, top, params: SolverParameters, *, method: str, keep_start: bool = False, **given
) -> tuple[np.ndarray, GapReport, np.ndarray | None]:
    """:func:`solve_one_gap` (``given``: its spacing, workers, progress, outer and gap),
    and with ``keep_start`` the fch solve's
    :attr:`fracrecon.solver.GapSolution.start_distance` (None for a baseline or a
    constant gap)."""
    started = time.perf_counter()
    if _is_constant_gap(bottom, top):
        planes = np.broadcast_to(bottom, (params.nh + 1, *bottom.shape))
        return planes, _direct_report(planes, "constant", time.perf_counter() - started), None
    spacing = given.pop("spacing")
    if method == "fch":
        solution = solve_gap(bottom, top, params, keep_start=keep_start, **given)
        return solution.phase, solution.report, solution.start_distance
    planes = interpolate_gap(bottom > 0, top > 0, params.nh, method=method, spacing=spacing)
    return planes, _direct_report(planes, "direct", time.perf_counter() - started), None


def _solve_task(
    index: int,
    bottom: np.ndarray,
    top: np.ndarray,
    params: SolverParameters,
    method: str,
    spacing: tuple[float, float],
    outer: tuple | None = None,
    gap: float | None = None,
    keep_start: bool = False,
    workers: int | None = 1,
    progress: Callable[[int, float], None] | None = None,
) -> tuple[int, np.ndarray, GapReport, np.ndarray | None]:
    """One gap: ``(index, planes, report, start_distance)`` (:func:`_solve_one`). Module
    level, so a worker process runs it too (with one FFT thread); the serial path calls
    it in this process."""
    planes, report, start = _solve_one(
        bottom,
        top,
        params,
        method=method,
        keep_start=keep_start,
        spacing=spacing,
        workers=workers,
        progress=progress,
        outer=outer,
        gap=gap,
    )
    return index, np.ascontiguousarray(planes), report, start


def _mask_of(masks: SliceStack) -> np.ndarray:
    """The (Z, Y, X) bool inside of a mask stack; refuses a stack of other images."""
    images = masks.images
    lo, hi = (images.min(), images.max()) if images.size else (0, 0)
    if images.dtype.kind in "ui" and lo >= 0 and hi <= 1:
        return images.view(bool) if images.dtype.itemsize == 1 else images.astype(bool)
    raise ParameterError(
        f"reconstruct takes slice masks (integers 0 and 1), got {images.dtype} images with "
        f"values {lo:g}..{hi:g}; segment them first with "
        "fracrecon.segment_to_mask_stack(stack, Segmentation(...))"
    )


def _check_options(method: str, crop_margin: float | None, jobs: int, stack: SliceStack) -> None:
    if method not in METHODS:
        raise ParameterError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if crop_margin is not None and not (math.isfinite(crop_margin) and crop_margin >= 0):
        raise ParameterError(f"crop_margin must be >= 0 interface widths, got {crop_margin}")
    if not isinstance(jobs, int) or jobs < 1:
        raise ParameterError(f"jobs must be an integer >= 1, got {jobs!r}")
    if len(stack) < 2:
        raise InputError(
            f"need at least two slices to reconstruct between, got {len(stack)} "
            f"({', '.join(stack.sources)})"
        )


def _outer_slices(
    mask: np.ndarray, positions: np.ndarray, i: int, window: tuple, params: SolverParameters
) -> tuple | None:
    """``(below, above, t_below, t_above)`` of gap ``i`` for the four-slice start: the
    masks beyond the gap in its window and their positions in gap lengths; None for the
    first and last gap, or when the start uses two slices."""
    if params.init == "linear" or params.start_slices != 4 or i == 0 or i + 2 >= len(mask):
        return None
    y0, y1, x0, x1 = window
    z = np.asarray(positions, dtype=np.float64)
    length = z[i + 1] - z[i]
    return (
        mask[i - 1, y0:y1, x0:x1],
        mask[i + 2, y0:y1, x0:x1],
        float((z[i - 1] - z[i]) / length),
        float((z[i + 2] - z[i]) / length),
    )


def _resolve_start(
    params: SolverParameters, method: str, mask: np.ndarray, stack: SliceStack
) -> tuple[SolverParameters, StartChoice | None]:
    """``params`` with ``init='auto'`` replaced by the start
    :func:`fracrecon.start.choose_start` takes for the stack, and that choice (None when
    there was nothing to choose)."""
    if method != "fch" or params.init != "auto":
        return params, None
    choice = choose_start(mask, stack.positions, stack.spacing)
    scores = ", ".join(f"{k} {v:.3f}" for k, v in choice.scores.items())
    logger.info("start: %s (each of %d slices predicted from its neighbours, Dice %s)",
                choice.chosen, choice.slices, scores or "none tried")  # fmt: skip
    return dataclasses.replace(params, init=choice.chosen), choice


def _gap_tasks(
    mask: np.ndarray,
    gap_windows: list,
    params: SolverParameters,
    method: str,
    stack: SliceStack,
    reports: list,
    done: Callable[[int, GapReport], None],
    keep_start: bool = False,
) -> Iterator[tuple]:
    """The arguments of :func:`_solve_task` for every gap with something to solve.

    A gap between two empty slices has no window: its report is filled in here (and
    given to ``done``) and its planes stay -1.
    """
    for i, window in enumerate(gap_windows):
        if window is None:
            reports[i] = _direct_report(-np.ones((params.nh + 1, 1, 1)), "constant", 0.0)
            done(i, reports[i])
            continue
        bottom, top, outer, gap = _gap_inputs(mask, stack, i, window, params, method)
        yield i, bottom, top, params, method, stack.spacing, outer, gap, keep_start


def _gap_inputs(
    mask: np.ndarray,
    stack: SliceStack,
    i: int,
    window: tuple,
    params: SolverParameters,
    method: str,
) -> tuple:
    """``(bottom, top, outer, gap)`` of gap ``i`` in its window: the two slices' +1/-1
    phases, the four-slice start's outer slices (the fch solve only) and the gap's length
    in pixels, as the solve takes them (and ``--mesh-field anchored`` again)."""
    y0, y1, x0, x1 = window
    bottom = np.where(mask[i, y0:y1, x0:x1], 1.0, -1.0)
    top = np.where(mask[i + 1, y0:y1, x0:x1], 1.0, -1.0)
    outer = _outer_slices(mask, stack.positions, i, window, params) if method == "fch" else None
    gap = float(stack.positions[i + 1] - stack.positions[i]) / min(stack.spacing)
    return bottom, top, outer, gap


def _overlap(inner: tuple, outer: tuple) -> tuple[tuple, tuple]:
    """``(into, out_of)``: the (rows, columns) slices of the box ``inner`` clipped to the
    box ``outer`` (both ``(y0, y1, x0, x1)`` in slice pixels), in ``outer``'s frame and in
    ``inner``'s."""
    y0, y1, x0, x1 = inner
    gy0, gy1, gx0, gx1 = outer
    ya, yb, xa, xb = max(y0, gy0), min(y1, gy1), max(x0, gx0), min(x1, gx1)
    into = (slice(ya - gy0, yb - gy0), slice(xa - gx0, xb - gx0))
    return into, (slice(ya - y0, yb - y0), slice(xa - x0, xb - x0))


def _run_here(tasks, on_result, *, workers, progress: Progress | None, count: int) -> None:
    """The serial path: each task in this process, with per-iteration progress."""
    for task in tasks:
        i = task[0]
        callback = None
        if progress is not None:
            callback = lambda n, u, i=i: progress(i, count, n, u)  # noqa: E731
        on_result(*_solve_task(*task, workers=workers, progress=callback))


def _gap_done(
    progress: Progress | None, count: int, pooled: bool
) -> Callable[[int, GapReport], None]:
    """What ``progress`` is told of a finished gap ``(index, report)``: a
    :class:`GapProgress` its ``gap_done``; a plain callback the gap's last step, when
    the gap ran elsewhere (it heard nothing during the solve); otherwise nothing."""
    if isinstance(progress, GapProgress):
        return lambda i, report: progress.gap_done(i, count, report)
    if pooled and progress is not None:
        return lambda i, report: progress(i, count, report.iterations, report.final_update)
    return lambda i, report: None


def _warn_unconverged(reports: list, stack: SliceStack, max_iter: int) -> None:
    for i, report in enumerate(reports):
        if report is not None and not report.converged:
            logger.warning(
                "gap %d (%s -> %s) stopped at the iteration cap %d before the stopping test "
                "held; raise --max-iter",
                i,
                stack.sources[i],
                stack.sources[i + 1],
                max_iter,
            )


def _check_memory_limit(masks, params, memory_limit, held: int, jobs: int, window) -> None:
    """:func:`~fracrecon.memory.check_memory` of ``memory_limit`` (None: no check)."""
    if memory_limit is not None:
        limit = None if memory_limit == "available" else int(memory_limit)
        check_memory(masks.shape, params, limit=limit, jobs=jobs, window=window, held=held)


def _foreground_window(mask: np.ndarray, margin: int | None) -> tuple[int, int, int, int]:
    """:func:`crop_window` of every slice; an InputError when none holds foreground."""
    window = crop_window(mask, margin, fast=False)
    if window is None:
        raise InputError("the slice masks hold no foreground: nothing to reconstruct")
    return window


def _new_volume(planes: int, window: tuple) -> np.ndarray:
    """A float32 volume of -1 over ``window``, inside a border of -1 planes, rows and
    columns (meshing uses it as its padding, so it makes no copy)."""
    y0, y1, x0, x1 = window
    padded = np.full((planes + 2, y1 - y0 + 2, x1 - x0 + 2), -1.0, dtype=np.float32)
    return padded[1:-1, 1:-1, 1:-1]


def reconstruct(
    masks: SliceStack,
    params: SolverParameters | None = None,
    *,
    method: str = "fch",
    crop_margin: float | None = DEFAULT_CROP_MARGIN,
    jobs: int = 1,
    workers: int | None = None,
    progress: Progress | None = None,
    memory_limit: int | str | None = None,
    memory_held: int = 0,
    executor=None,
    keep_starts: bool = False,
) -> Reconstruction:
    """Reconstruct every gap between the slice masks of ``masks``.

    Parameters
    ----------
    masks : SliceStack
        At least two slices, sorted by position, whose images are the slice masks: 0/1
        integers, as :func:`fracrecon.segment.segment_to_mask_stack` gives.
    params : SolverParameters, optional
        ``init='auto'``: the start is chosen for the stack first (:func:`_resolve_start`).
    method : {'fch', 'nearest', 'sdf'}
        ``'fch'``: the fractional Cahn–Hilliard solve; else a baseline (:mod:`.baselines`).
    crop_margin : float or None
        Solve each gap on the box of its two slices' foreground grown by this many
        interface widths (:func:`crop_cells`), at fast FFT sizes; None: the whole slice.
    jobs : int
        Gaps solved at once, in worker processes with one FFT thread each (1: in this
        process). Results do not depend on it.
    workers : int, optional
        FFT threads when ``jobs == 1`` (None: see :func:`fracrecon.solver.solve_gap`).
    progress : callable, optional
        ``progress(gap_index, gap_count, iteration, update)``: during the solves when
        ``jobs == 1``, once per finished gap otherwise. A :class:`GapProgress` is also
        told of every finished gap (its ``gap_done``), whatever ``jobs``.
    memory_limit : int or 'available' or None
        Before solving, refuse (ResourceError) a run whose
        :func:`fracrecon.memory.estimate_memory` for the crop window exceeds this many
        bytes, or the memory available now; None does not check.
    memory_held : int
        Bytes the process holds already, counted against an explicit ``memory_limit``.
    executor : concurrent.futures.Executor, optional
        Run the gaps there instead of on a local pool, ``2 jobs`` in flight: for example
        :func:`fracrecon.pool.gap_pool` kept over several calls, or
        ``distributed.Client(address).get_executor()`` for a Dask cluster. The same task
        function runs, so the results are the same.
    keep_starts : bool
        Keep each solved gap's start (its signed distance, float16, in the gap's window:
        :attr:`Reconstruction.start_distances`), so that ``mesh_volume('anchored')`` need
        not compute the starts again; about half the volume's memory more.

    Returns
    -------
    Reconstruction
    """
    _check_options(method, crop_margin, jobs, masks)
    started = time.perf_counter()
    mask = _mask_of(masks)
    params, choice = _resolve_start(params or SolverParameters(), method, mask, masks)
    nh, count = params.nh, len(masks) - 1
    margin = None if crop_margin is None else crop_cells(params, crop_margin)
    window = _foreground_window(mask, margin)
    gy0, gy1, gx0, gx1 = window
    _check_memory_limit(masks, params, memory_limit, memory_held, jobs, (gy1 - gy0, gx1 - gx0))
    volume = _new_volume(count * nh + 1, window)
    gap_windows = [crop_window(mask[i : i + 2], margin) for i in range(count)]
    reports: list[GapReport | None] = [None] * count
    starts: list[np.ndarray | None] = [None] * count
    pooled = executor is not None or (jobs > 1 and count > 1)

    def paste(i: int, planes: np.ndarray, report: GapReport, start=None) -> None:
        into, out_of = _overlap(gap_windows[i], window)  # type: ignore[arg-type]
        volume[(slice(i * nh + 1, (i + 1) * nh), *into)] = planes[(slice(1, -1), *out_of)]
        reports[i], starts[i] = report, start
        done(i, report)

    done = _gap_done(progress, count, pooled)
    tasks = _gap_tasks(mask, gap_windows, params, method, masks, reports, done, keep_starts)
    if pooled:
        run_tasks(_solve_task, tasks, jobs=jobs, on_result=paste, executor=executor)
    else:
        _run_here(tasks, paste, workers=workers, progress=progress, count=count)
    _warn_unconverged(reports, masks, params.max_iter)
    for k in range(len(masks)):  # slice by slice: no stack-sized temporary
        volume[k * nh] = slice_phase(mask[k, gy0:gy1, gx0:gx1], params)
    return Reconstruction(
        window_phase=volume,
        window=window,
        plane_positions=stitch_positions(masks.positions, nh),
        stack=masks,
        params=params,
        gaps=tuple(reports),  # type: ignore[arg-type]
        gap_windows=tuple(gap_windows),
        wall_time=time.perf_counter() - started,
        method=method,
        start_choice=choice,
        start_distances=tuple(starts) if keep_starts else None,
    )
