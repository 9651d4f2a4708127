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

from .errors import InputError
from .segment import Segmentation, SegmentResult, segment, to_phase
from .solver import GapReport, SolverParameters, solve_gap
from .stack import SliceStack

__all__ = ["Reconstruction", "reconstruct", "stitch_positions"]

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
    """

    phase: np.ndarray
    plane_positions: np.ndarray
    stack: SliceStack = field(repr=False)
    params: SolverParameters
    segmentation: SegmentResult = field(repr=False)
    gaps: tuple[GapReport, ...]
    wall_time: float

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


def _trivial_gap(bottom: np.ndarray, top: np.ndarray, params: SolverParameters) -> GapReport | None:
    """Report for a gap whose two slices are the same constant phase (nothing to solve)."""
    if bottom[0, 0] == top[0, 0] and np.all(bottom == bottom[0, 0]) and np.all(top == top[0, 0]):
        return GapReport(
            iterations=0,
            stopped_by="tol",
            final_update=0.0,
            final_update_change=0.0,
            wall_time=0.0,
            box_shape=(int(params.nz), *bottom.shape),  # type: ignore[arg-type]
            min_cross_section=int((bottom > 0).sum()),
        )
    return None


def reconstruct(
    stack: SliceStack,
    params: SolverParameters | None = None,
    *,
    segmentation: Segmentation | None = None,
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
        bottom, top = phase_slices[i], phase_slices[i + 1]
        report = _trivial_gap(bottom, top, params)
        if report is None:
            callback = None
            if progress is not None:
                callback = lambda n, u, i=i: progress(i, count, n, u)  # noqa: E731
            solution = solve_gap(bottom, top, params, workers=workers, progress=callback)
            volume[i * nh + 1 : (i + 1) * nh] = solution.phase[1:-1]
            report = solution.report
        else:
            volume[i * nh + 1 : (i + 1) * nh] = bottom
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
    )
