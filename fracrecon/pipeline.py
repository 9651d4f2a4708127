"""The path the command line composes: slices -> phase masks -> gap solves -> stitched volume.

Every consecutive pair of slices is one gap, solved independently by
:func:`fracrecon.solver.solve_gap`. The stitched volume holds the original slices (their
exact +1/-1 phases, so the surface passes through the given contours) at their positions
and the ``nh - 1`` solved planes of each gap between them, at evenly divided positions of
that gap, so uneven slice spacing is kept.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import math
import multiprocessing
import signal
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np
import scipy.fft

from .baselines import BASELINES, interpolate_gap
from .errors import InputError, ParameterError
from .segment import Segmentation, SegmentResult, segment
from .solver import GapReport, SolverParameters, solve_gap
from .stack import SliceStack

__all__ = [
    "DEFAULT_CROP_MARGIN",
    "METHODS",
    "Reconstruction",
    "crop_window",
    "gap_pool",
    "interface_width",
    "reconstruct",
    "segment_to_mask_stack",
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
        The input stack (geometry for placing the mesh and volume).
    params : SolverParameters
    segmentation : SegmentResult
    gaps : tuple of GapReport
        One per consecutive slice pair, bottom to top.
    gap_windows : tuple of (y0, y1, x0, x1) or None
        The in-plane box each gap was solved on (None: nothing to solve).
    wall_time : float
        Seconds for segmentation, solves and stitching.
    method : str
        How the gaps were filled (see :data:`METHODS`).
    """

    window_phase: np.ndarray
    window: tuple[int, int, int, int]
    plane_positions: np.ndarray
    stack: SliceStack = field(repr=False)
    params: SolverParameters
    segmentation: SegmentResult = field(repr=False)
    gaps: tuple[GapReport, ...]
    gap_windows: tuple[tuple[int, int, int, int] | None, ...]
    wall_time: float
    method: str = "fch"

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
    """Width in cells over which the equilibrium tanh profile goes from -0.9 to 0.9."""
    return 2.0 * math.sqrt(2.0) * float(params.eps) * math.atanh(0.9) / params.cell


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
) -> tuple[np.ndarray, GapReport]:
    """Planes ``(nh + 1, Y, X)`` and report of one gap, by ``method``.

    ``bottom`` and ``top`` are +1/-1 phases; ``spacing`` (dy, dx) in mm is used by the
    distance-based baselines.
    """
    started = time.perf_counter()
    if _is_constant_gap(bottom, top):
        planes = np.broadcast_to(bottom, (params.nh + 1, *bottom.shape))
        return planes, _direct_report(planes, "constant", time.perf_counter() - started)
    if method == "fch":
        solution = solve_gap(bottom, top, params, workers=workers, progress=progress)
        return solution.phase, solution.report
    planes = interpolate_gap(bottom > 0, top > 0, params.nh, method=method, spacing=spacing)
    return planes, _direct_report(planes, "direct", time.perf_counter() - started)


def _solve_task(
    index: int,
    bottom: np.ndarray,
    top: np.ndarray,
    params: SolverParameters,
    method: str,
    spacing: tuple[float, float],
) -> tuple[int, np.ndarray, GapReport]:
    """One gap in a worker process, one FFT thread (module level so it pickles)."""
    planes, report = solve_one_gap(bottom, top, params, method=method, spacing=spacing, workers=1)
    return index, np.ascontiguousarray(planes), report


def _pool_context():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _ignore_interrupts() -> None:
    """Worker initializer: Ctrl-C is the parent's to handle (it stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _drive(executor, tasks: Iterator[tuple], in_flight: int, on_result: Callable) -> None:
    """Submit gap tasks to ``executor``, at most ``in_flight`` at once (bounded memory)."""
    pending = {executor.submit(_solve_task, *t) for t in itertools.islice(tasks, in_flight)}
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            on_result(*future.result())
            for task in itertools.islice(tasks, 1):
                pending.add(executor.submit(_solve_task, *task))


@contextlib.contextmanager
def gap_pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """A local pool of ``jobs`` worker processes for gap solves (one FFT thread each).

    Pass it as ``executor`` to several :func:`reconstruct` calls to keep the workers
    between them. On an interrupt or an error the running solves are stopped instead of
    awaited.
    """
    with ProcessPoolExecutor(
        max_workers=jobs, mp_context=_pool_context(), initializer=_ignore_interrupts
    ) as pool:
        try:
            yield pool
        except BaseException:
            # the process list must be taken before shutdown() forgets it
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
            raise


def _run_in_pool(tasks: Iterator[tuple], jobs: int, on_result: Callable, executor=None) -> None:
    """Run gap tasks on ``jobs`` processes (or on ``executor``), ``2 jobs`` in flight."""
    if executor is not None:  # the caller's executor: not ours to stop
        _drive(executor, tasks, 2 * jobs, on_result)
        return
    with gap_pool(jobs) as pool:
        _drive(pool, tasks, 2 * jobs, on_result)


def segment_to_mask_stack(
    stack: SliceStack, segmentation: Segmentation | None = None
) -> tuple[SliceStack, SegmentResult]:
    """Segment ``stack`` and give the same geometry holding the masks instead of the pixels.

    The returned stack's images are the mask as uint8 (a view, no copy): one byte a
    pixel instead of the 4 or 8 of the pixels, which can then be let go. Pass both to
    :func:`reconstruct` (``segmentation=`` the result).
    """
    result = segment(stack.images, segmentation)
    return stack.replace_images(result.mask.view(np.uint8)), result


def reconstruct(
    stack: SliceStack,
    params: SolverParameters | None = None,
    *,
    segmentation: Segmentation | SegmentResult | None = None,
    method: str = "fch",
    crop_margin: float | None = DEFAULT_CROP_MARGIN,
    jobs: int = 1,
    workers: int | None = None,
    progress: Progress | None = None,
    memory_limit: int | str | None = None,
    executor=None,
) -> Reconstruction:
    """Segment the slices of ``stack`` and reconstruct every gap between them.

    Parameters
    ----------
    stack : SliceStack
        At least two slices, sorted by position.
    params : SolverParameters, optional
    segmentation : Segmentation or SegmentResult, optional
        How to turn images into masks (default: Otsu), or masks already made by
        :func:`fracrecon.segment.segment` from ``stack.images``; the stack's images are
        then not read, so a caller may drop the pixels first and keep one byte a pixel
        (:func:`segment_to_mask_stack` gives both).
    method : {'fch', 'nearest', 'sdf'}
        ``'fch'``: the fractional Cahn–Hilliard solve (its start is ``params.init``);
        the others are the baselines of :mod:`fracrecon.baselines`.
    crop_margin : float or None
        Solve each gap on the bounding box of its two slices' foreground grown by this
        many interface widths (:func:`interface_width`) and rounded up to fast FFT
        sizes; None solves every gap on the whole slice.
    jobs : int
        Gaps solved at once, in worker processes with one FFT thread each (1: in this
        process). Results do not depend on it.
    workers : int, optional
        FFT threads when ``jobs == 1`` (None: see :func:`fracrecon.solver.solve_gap`).
    progress : callable, optional
        ``progress(gap_index, gap_count, iteration, update)``: during the solves when
        ``jobs == 1``, once per finished gap otherwise.
    executor : concurrent.futures.Executor, optional
        Run the gaps there instead of on a local pool, ``2 jobs`` in flight: for example
        ``distributed.Client(address).get_executor()`` for a Dask cluster. The same task
        function runs, so the results are the same.
    memory_limit : int or 'available' or None
        Before solving, refuse (ResourceError) a run whose :func:`estimate_memory` for
        the crop window exceeds this many bytes, or the memory available now; None does
        not check.

    Returns
    -------
    Reconstruction
    """
    params = params or SolverParameters()
    segmentation = segmentation or Segmentation()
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
    started = time.perf_counter()
    if isinstance(segmentation, SegmentResult):
        seg = segmentation
        if seg.mask.shape != stack.shape:
            raise ParameterError(
                f"the segmentation's mask has shape {seg.mask.shape}, the stack {stack.shape}"
            )
    else:
        seg = segment(stack.images, segmentation)
    mask = seg.mask
    nh = params.nh
    count = len(stack) - 1
    margin = None if crop_margin is None else math.ceil(crop_margin * interface_width(params))
    window = crop_window(mask, margin, fast=False)
    assert window is not None  # segment() refuses an empty stack
    gy0, gy1, gx0, gx1 = window
    if memory_limit is not None:
        limit = None if memory_limit == "available" else int(memory_limit)
        check_memory(stack.shape, params, limit=limit, jobs=jobs, window=(gy1 - gy0, gx1 - gx0))
    # inside a border of -1 planes, rows and columns: meshing uses it as its padding
    padded = np.full(
        ((len(stack) - 1) * nh + 3, gy1 - gy0 + 2, gx1 - gx0 + 2), -1.0, dtype=np.float32
    )
    volume = padded[1:-1, 1:-1, 1:-1]
    gap_windows = [crop_window(mask[i : i + 2], margin) for i in range(count)]
    reports: list[GapReport | None] = [None] * count

    def paste(i: int, planes: np.ndarray, report: GapReport) -> None:
        y0, y1, x0, x1 = gap_windows[i]  # type: ignore[misc]
        ya, yb, xa, xb = max(y0, gy0), min(y1, gy1), max(x0, gx0), min(x1, gx1)
        volume[i * nh + 1 : (i + 1) * nh, ya - gy0 : yb - gy0, xa - gx0 : xb - gx0] = planes[
            1:-1, ya - y0 : yb - y0, xa - x0 : xb - x0
        ]
        reports[i] = report
        if (jobs > 1 or executor is not None) and progress is not None:
            progress(i, count, report.iterations, report.final_update)

    def tasks() -> Iterator[tuple]:
        for i in range(count):
            if gap_windows[i] is None:  # both slices empty: the gap stays -1
                reports[i] = _direct_report(-np.ones((nh + 1, 1, 1)), "constant", 0.0)
                continue
            y0, y1, x0, x1 = gap_windows[i]  # type: ignore[misc]
            bottom = np.where(mask[i, y0:y1, x0:x1], 1.0, -1.0)
            top = np.where(mask[i + 1, y0:y1, x0:x1], 1.0, -1.0)
            yield i, bottom, top, params, method, stack.spacing

    if executor is not None or (jobs > 1 and count > 1):
        _run_in_pool(tasks(), jobs, paste, executor=executor)
    else:
        for i, bottom, top, *_ in tasks():
            callback = None
            if progress is not None:
                callback = lambda n, u, i=i: progress(i, count, n, u)  # noqa: E731
            planes, report = solve_one_gap(
                bottom,
                top,
                params,
                method=method,
                spacing=stack.spacing,
                workers=workers,
                progress=callback,
            )
            paste(i, planes, report)
    for i, report in enumerate(reports):
        if report is not None and not report.converged:
            logger.warning(
                "gap %d (%s -> %s) stopped at the iteration cap %d before the stopping test "
                "held; raise --max-iter",
                i,
                stack.sources[i],
                stack.sources[i + 1],
                params.max_iter,
            )
    for k in range(len(stack)):  # slice by slice: no stack-sized temporary
        volume[k * nh] = np.where(mask[k, gy0:gy1, gx0:gx1], 1.0, -1.0)
    return Reconstruction(
        window_phase=volume,
        window=window,
        plane_positions=stitch_positions(stack.positions, nh),
        stack=stack,
        params=params,
        segmentation=seg,
        gaps=tuple(reports),  # type: ignore[arg-type]
        gap_windows=tuple(gap_windows),
        wall_time=time.perf_counter() - started,
        method=method,
    )


# ---------------------------------------------------------------- memory estimate
#
# Calibrated with tracemalloc (which sees numpy's buffers) on real runs of reconstruct()
# with crop_margin=None and jobs=1, then phase_to_mesh() and write_mesh(), for stacks of
# 2..40 slices of 96x96..512x512 pixels, nh 6..10, nz 15..128, float64 and float32 (RSS
# growth, ru_maxrss, agreed with tracemalloc within 5 % on three of them in the first
# calibration). Estimate over measured peak: 0.97-1.06 for a gap solve alone; where
# meshing dominates it depends on how good the face count guess is: 1.07-1.62 for the
# disks of the calibration, which have fewer faces than the guess (1.09 for 40 slices
# of 512x512, cropped); a surface with more faces than one smooth body (a disk whose
# radius alternates along the stack) can come out below 1.
#
# - a gap solve holds 3 real arrays of the (nz, Y, X) box and 2 complex half-spectra
#   (nz, Y, X // 2 + 1) in the solve dtype (phi and the array the step writes into; the
#   two real symbols, half a box each; hat phi and hat nonlinear term, reused every step),
#   plus 2 float64 (nh + 1, Y, X) slabs (the start and the result): solve_gap alone
#   measured 5.1-6.1 boxes plus a slab at 96x96..512x512, nz 15..128, model 0.97-1.06;
# - the stitched volume, (Z - 1) nh + 1 planes of float32 on the window, lives from the
#   first solve to the end; the masks cost 1 byte a pixel of the stack and segmenting
#   another byte for a moment; a gap's two +1/-1 slice phases are float64 on its window;
# - meshing uses the volume's own -1 border as its padding (no copy); marching cubes,
#   trimesh, the summary and the export cost about 185 bytes per triangle at the peak
#   (least squares over the runs: 0.97 volumes + 183 B per face). The face count is
#   guessed for one smooth body spanning the slices, 4 P (Y + X) + 2 Y X; a ragged,
#   many-bodied surface has more.
# - a worker process (jobs > 1) costs about 45 MiB before it solves anything: on the
#   40-slice 512x512 series --jobs 2 peaks 84 MiB RSS (34 MiB PSS) above --jobs 1, for a
#   fork server and two workers with numpy, scipy.fft and the solver imported (trimesh
#   and scikit-image are not loaded there).
_SOLVER_BOXES = 3  # real (nz, Y, X) arrays of the solve dtype
_SOLVER_HALF_SPECTRA = 2  # complex (nz, Y, X // 2 + 1) arrays of the solve dtype
_SOLVER_SLABS = 2  # float64 (nh + 1, Y, X) arrays
_MASK_BYTES = 2  # bytes per stack pixel while segmenting (the mask and a finite check)
_MESH_VOLUMES = 1.0  # the float32 volume (its border is the padding)
_MESH_BYTES_PER_FACE = 185
_WORKER_BYTES = 45 * 2**20


def estimate_memory(
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    *,
    jobs: int = 1,
    window: tuple[int, int] | None = None,
) -> int:
    """Bytes a reconstruction of a stack of ``stack_shape`` needs at its peak, roughly.

    Parameters
    ----------
    stack_shape : (Z, Y, X) tuple of int
        Slices, rows and columns of the input stack.
    params : SolverParameters
        ``nh``, ``nz`` and ``dtype`` set the size of the gap solves and the volume.
    jobs : int
        Gaps solved at once (each in its own worker process when > 1).
    window : (wy, wx) tuple of int, optional
        In-plane size of the solve and volume window when it is known (the foreground
        box after cropping); default the whole slice, an upper bound.

    Returns
    -------
    int
        The larger of the solve stage (stitched volume, slice masks and ``jobs`` gap
        solves) and the meshing stage, in bytes; the input images already in memory are
        not counted. See the calibration notes above the function.
    """
    z, y, x = (int(n) for n in stack_shape)
    wy, wx = (y, x) if window is None else (int(window[0]), int(window[1]))
    item = np.dtype(params.dtype).itemsize
    nz = int(params.nz)  # type: ignore[arg-type]
    box = nz * wy * wx * item
    half_spectrum = nz * wy * (wx // 2 + 1) * 2 * item
    slab = (params.nh + 1) * wy * wx * 8
    gap = _SOLVER_BOXES * box + _SOLVER_HALF_SPECTRA * half_spectrum + _SOLVER_SLABS * slab
    planes = max(z - 1, 1) * params.nh + 1
    volume = planes * wy * wx * 4
    slices = _MASK_BYTES * z * y * x + 2 * wy * wx * 8
    parallel = max(1, min(int(jobs), z - 1))
    workers = parallel * _WORKER_BYTES if parallel > 1 else 0
    solve = volume + slices + parallel * gap + workers
    faces = 4 * planes * (wy + wx) + 2 * wy * wx
    mesh = int(_MESH_VOLUMES * volume) + _MESH_BYTES_PER_FACE * faces + z * y * x
    return int(max(solve, mesh))


def available_memory() -> int | None:
    """Bytes this process can still allocate: MemAvailable, capped by a cgroup limit.

    ``None`` when the system does not say (no ``/proc/meminfo`` and no sysconf figure).
    """
    import os

    available = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    available = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if available is None:
        try:
            available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, ValueError, OSError):
            available = None
    for limit_file, usage_file in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            with open(limit_file) as fh:
                limit_text = fh.read().strip()
            with open(usage_file) as fh:
                usage = int(fh.read().strip())
        except (OSError, ValueError):
            continue
        if limit_text.isdigit() and int(limit_text) < 2**60:  # "max" or a huge number: none
            room = max(int(limit_text) - usage, 0)
            available = room if available is None else min(available, room)
        break
    return available


def format_bytes(n: float) -> str:
    """``1536`` -> ``'1.5 KiB'``: binary units, three significant figures."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < (1024 if unit == "B" else 1000) or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def check_memory(
    stack_shape: tuple[int, int, int],
    params: SolverParameters,
    *,
    limit: int | None = None,
    jobs: int = 1,
    window: tuple[int, int] | None = None,
) -> int:
    """Refuse a run whose :func:`estimate_memory` exceeds ``limit`` or the free memory.

    Parameters
    ----------
    stack_shape : (Z, Y, X) tuple of int
    params : SolverParameters
    window : (wy, wx) tuple of int, optional
        In-plane size of the crop window (default: the whole slice).
    limit : int, optional
        Bytes the run may use (``--max-memory``); default :func:`available_memory`
        (no check when that is unknown).
    jobs : int
        Gaps solved at once.

    Returns
    -------
    int
        The estimate, in bytes.

    Raises
    ------
    ResourceError
        The estimate exceeds the limit; the message gives both figures and the options
        that reduce the need.
    """
    from .errors import ResourceError

    need = estimate_memory(stack_shape, params, jobs=jobs, window=window)
    source = "the --max-memory limit"
    if limit is None:
        limit = available_memory()
        source = "the memory available now"
    if limit is None or need <= limit:
        shown = "unknown" if limit is None else format_bytes(limit)
        logger.info("memory estimate %s (limit %s)", format_bytes(need), shown)
        return need
    z, y, x = stack_shape
    cures = []
    if params.dtype == "float64":
        cures.append("--dtype float32 (halves the solver arrays)")
    cures.append(f"a smaller --nz (now {params.nz}, at least nh + 3 = {params.nh + 3})")
    cures.append(f"fewer --nh (now {params.nh}; the volume has (Z - 1) nh + 1 planes)")
    if min(jobs, z - 1) > 1:  # only then are gaps solved at once
        cures.append(f"fewer --jobs (now {jobs})")
    cures_text = ", ".join(cures)
    raise ResourceError(
        f"the run needs about {format_bytes(need)} for {z} slices of {y}x{x} pixels, more "
        f"than {source} ({format_bytes(limit)}); reduce it with {cures_text}"
    )
