"""The path the command line composes: slices -> phase masks -> gap solves -> stitched volume.

Every consecutive pair of slices is one gap, solved independently by
:func:`fracrecon.solver.solve_gap`. The stitched volume holds the original slices (their
exact +1/-1 phases, so the surface passes through the given contours) at their positions
and the ``nh - 1`` solved planes of each gap between them, at evenly divided positions of
that gap, so uneven slice spacing is kept.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .baselines import BASELINES, interpolate_gap
from .errors import InputError, ParameterError
from .segment import Segmentation, SegmentResult, segment, to_phase
from .solver import GapReport, SolverParameters, solve_gap
from .stack import SliceStack

__all__ = ["METHODS", "Reconstruction", "reconstruct", "solve_one_gap", "stitch_positions"]

#: Ways to fill a gap: the fractional Cahn–Hilliard solve and the baselines.
METHODS = ("fch", *BASELINES)

logger = logging.getLogger(__name__)

#: progress(gap_index, gap_count, iteration, update)
Progress = Callable[[int, int, int, float], None]


@dataclass(frozen=True)
class Reconstruction:
    """A stitched reconstruction of one series.

    Attributes
    ----------
    phase : (P, Y, X) ndarray of float64
        Phase field, +1 inside; ``P = (Z - 1) * nh + 1`` planes.
    plane_positions : (P,) ndarray
        Stacking position (mm) of every plane; the original slices are at ``::nh``.
    stack : SliceStack
        The input stack (geometry for placing the mesh and volume).
    params : SolverParameters
    segmentation : SegmentResult
    gaps : tuple of GapReport
        One per consecutive slice pair, bottom to top.
    wall_time : float
        Seconds for segmentation, solves and stitching.
    method : str
        How the gaps were filled (see :data:`METHODS`).
    """

    phase: np.ndarray
    plane_positions: np.ndarray
    stack: SliceStack = field(repr=False)
    params: SolverParameters
    segmentation: SegmentResult = field(repr=False)
    gaps: tuple[GapReport, ...]
    wall_time: float
    method: str = "fch"

    @property
    def converged(self) -> bool:
        return all(g.converged for g in self.gaps)

    def gap_records(self) -> list[dict]:
        """One dict per gap: the slices it joins, their positions and the solve report."""
        records = []
        for i, report in enumerate(self.gaps):
            records.append(
                {
                    "gap": i,
                    "bottom": self.stack.sources[i],
                    "top": self.stack.sources[i + 1],
                    "bottom_position": float(self.stack.positions[i]),
                    "top_position": float(self.stack.positions[i + 1]),
                    **report.to_dict(),
                }
            )
        return records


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


def reconstruct(
    stack: SliceStack,
    params: SolverParameters | None = None,
    *,
    segmentation: Segmentation | None = None,
    method: str = "fch",
    workers: int | None = None,
    progress: Progress | None = None,
) -> Reconstruction:
    """Segment the slices of ``stack`` and reconstruct every gap between them.

    Parameters
    ----------
    stack : SliceStack
        At least two slices, sorted by position.
    params : SolverParameters, optional
    segmentation : Segmentation, optional
        How to turn images into masks (default: Otsu).
    method : {'fch', 'nearest', 'sdf'}
        ``'fch'``: the fractional Cahn–Hilliard solve (its start is ``params.init``);
        the others are the baselines of :mod:`fracrecon.baselines`.
    workers : int, optional
        Threads for scipy.fft.
    progress : callable, optional
        ``progress(gap_index, gap_count, iteration, update)`` during the solves.

    Returns
    -------
    Reconstruction
    """
    params = params or SolverParameters()
    segmentation = segmentation or Segmentation()
    if method not in METHODS:
        raise ParameterError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if len(stack) < 2:
        raise InputError(
            f"need at least two slices to reconstruct between, got {len(stack)} "
            f"({', '.join(stack.sources)})"
        )
    started = time.perf_counter()
    seg = segment(stack.images, segmentation)
    phase_slices = to_phase(seg.mask)
    nh = params.nh
    count = len(stack) - 1
    volume = np.empty(((len(stack) - 1) * nh + 1, *stack.shape[1:]), dtype=np.float64)
    reports = []
    for i in range(count):
        callback = None
        if progress is not None:
            callback = lambda n, u, i=i: progress(i, count, n, u)  # noqa: E731
        planes, report = solve_one_gap(
            phase_slices[i],
            phase_slices[i + 1],
            params,
            method=method,
            spacing=stack.spacing,
            workers=workers,
            progress=callback,
        )
        volume[i * nh + 1 : (i + 1) * nh] = planes[1:-1]
        if not report.converged:
            logger.warning(
                "gap %d (%s -> %s) stopped at the iteration cap %d before the paper's test "
                "held; raise --max-iter",
                i,
                stack.sources[i],
                stack.sources[i + 1],
                params.max_iter,
            )
        reports.append(report)
    volume[::nh] = phase_slices
    return Reconstruction(
        phase=volume,
        plane_positions=stitch_positions(stack.positions, nh),
        stack=stack,
        params=params,
        segmentation=seg,
        gaps=tuple(reports),
        wall_time=time.perf_counter() - started,
        method=method,
    )
