"""Reconstruction accuracy against a full mask: keep every K-th slice, rebuild the rest.

:func:`evaluate` takes a stack whose every slice is known (a mask or label volume),
keeps slices ``0, K, 2K, ...``, reconstructs the stack of kept slices with each method
(and each fractional order ``s`` for the Cahn–Hilliard methods), and scores the
reconstruction on the removed slices only, with :func:`fracrecon.metrics.score`.
Slices past the last kept one cannot be interpolated and are not scored.

Reading the reconstruction at the removed slices
------------------------------------------------
Every gap of the kept stack is divided into ``nh`` equal steps (the stitched planes of
:func:`fracrecon.pipeline.reconstruct`). With slices evenly spaced, the removed slices
of a gap sit at the fractions ``j / K`` of it: where ``nh`` is a multiple of ``K`` every
removed slice falls on a solved plane and is read exactly. With ``round_nh`` (the
library's default) :func:`gap_steps` makes it one for the method rows (``nh = K *
ceil(params.nh / K)``, the smallest multiple at or above the requested ``nh``);
``fracrecon evaluate`` solves every row with ``run``'s own ``nh`` (``--nh auto``: cubic
cells, a multiple of ``K`` when the slices are a whole number of pixels apart). A
removed slice between two planes (another ``nh``, or unevenly spaced slices) is read as
the linear interpolation of the two neighbouring planes along the stack (the same
linear reading marching cubes gives the mesh), and the record says so
(``on_planes = False``).

The command's own settings: the ``default`` row
-----------------------------------------------
The method ``default`` is what ``fracrecon run`` does with the parameters given (the
solve of ``fracrecon fill`` too, through the same :func:`fracrecon.job.solve_job`): a
:class:`~fracrecon.job.Job` of the kept slices with ``params`` (its ``init`` among them)
and, with ``auto_nh``, the cubic steps of the kept stack
(:func:`fracrecon.pipeline.resolve_steps`, as :meth:`Settings.params_for
<fracrecon.cli_options.Settings.params_for>` resolves ``--nh auto``). Its ``nh`` is never
rounded, so its scores are those of ``run``'s ``--label-map`` (the inside of the mesh
field, ``mesh_field``) of the kept slices at the removed ones; a removed slice between
two planes is read as above. The
other rows are that same job with their method (and start) in its place; with
``round_nh`` (the library's default, not the command's) their ``nh`` is rounded up to a
multiple of ``K`` as above.

Methods
-------
``default`` (above), ``fch`` (the seed's Cahn–Hilliard solve from the linear start),
``fch-sdf`` (the same solve from the signed-distance start, ``init='sdf'``),
``fch-aligned`` (from the aligned signed-distance start, ``init='aligned'``, the start of
``fracrecon run``'s defaults), and the baselines ``nearest``, ``sdf`` and, when ITK's
module is installed, ``mci``. The baselines do not depend on ``s``: they are run once and
their records carry ``s = None``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import logging
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .baselines import BASELINES, MCI_HINT
from .errors import InputError, ParameterError
from .io import read_stack
from .io.registry import folder_reader, reader_for
from .job import Job, solve_job
from .mesh import DEFAULT_SPACE
from .metrics import score
from .pipeline import DEFAULT_CROP_MARGIN, resolve_steps
from .pool import gap_pool
from .redistance import check_mesh_field
from .reports import report_header
from .segment import Segmentation, resolve_segment, segment
from .solver import SolverParameters, box_planes
from .stack import SliceStack

__all__ = [
    "DEFAULT_METHOD",
    "EVALUATION_METHODS",
    "FCH_METHODS",
    "EvaluationRecord",
    "Evaluation",
    "evaluate",
    "gap_steps",
    "kept_and_scored",
    "phase_at",
    "parse_methods",
    "read_truth",
    "evaluation_report",
    "format_table",
    "records_csv",
]

logger = logging.getLogger(__name__)

#: The Cahn–Hilliard methods and the start each one uses.
FCH_METHODS = {"fch": "linear", "fch-sdf": "sdf", "fch-aligned": "aligned"}

#: The row of the parameters as given: what ``fracrecon run`` solves with them.
DEFAULT_METHOD = "default"

#: Every method :func:`evaluate` knows (``mci`` needs its optional package).
EVALUATION_METHODS = (DEFAULT_METHOD, *FCH_METHODS, "nearest", "sdf", "mci")

_MASKS = Segmentation(label=1)  # the kept slices are 0/1 masks already

#: progress(method, s): called before each reconstruction.
Progress = Callable[[str, "float | None"], None]

_SNAP = 1e-9  # relative distance to a plane below which a slice is read on that plane


@dataclass(frozen=True)
class EvaluationRecord:
    """The scores of one method (and ``s``) on the removed slices.

    Attributes
    ----------
    method : str
        One of :data:`EVALUATION_METHODS` (``'default'``: the parameters as given, what
        ``fracrecon run`` does with them).
    s : float or None
        Fractional order (None for the baselines, which do not use it).
    init : {'linear', 'sdf', 'aligned'} or None
        Start of the Cahn–Hilliard iteration (None for the baselines).
    keep_every : int
        ``K``.
    nh, nz : int
        Grid steps per gap and planes of the z box used (``nz`` matters to fch only).
    dice, jaccard, hd95, hausdorff, assd, rel_volume_error : float
        See :mod:`fracrecon.metrics`; distances in mm.
    wall_time : float
        Seconds of the reconstruction (segmentation of the kept slices, every gap).
    iterations : int
        Solver steps summed over the gaps (0 for the baselines).
    converged : bool
        Every gap stopped by the stopping test, not the iteration cap.
    scored_slices : int
        Removed slices scored.
    on_planes : bool
        Every scored slice fell on a solved plane (no interpolation along the stack).
    surface_rms, surface_p95, area_error : float or None
        Where the true surface is known (``truth_surface`` of :func:`evaluate`, e.g. a
        phantom's): the mesh of the whole reconstruction (smoothed by ``smooth``
        passes) against it, :func:`fracrecon.metrics.surface_error`: RMS and 95th
        percentile distance in mm, area error in % (None without a true area).
    """

    method: str
    s: float | None
    init: str | None
    keep_every: int
    nh: int
    nz: int
    dice: float
    jaccard: float
    hd95: float
    hausdorff: float
    assd: float
    rel_volume_error: float
    wall_time: float
    iterations: int
    converged: bool
    scored_slices: int
    on_planes: bool
    surface_rms: float | None = None
    surface_p95: float | None = None
    area_error: float | None = None

    def to_dict(self) -> dict:
        """Plain dict; non-finite numbers become None (JSON has no inf)."""
        d = dataclasses.asdict(self)
        for key, value in d.items():
            if isinstance(value, float) and not math.isfinite(value):
                d[key] = None
        return d


@dataclass(frozen=True)
class Evaluation:
    """Everything :func:`evaluate` measured.

    Attributes
    ----------
    records : tuple of EvaluationRecord
        One per method and ``s`` (one per baseline), in the order asked.
    keep_every : int
    kept : tuple of int
        Indices of the kept slices in the input stack.
    scored : tuple of int
        Indices of the removed slices that were scored.
    params : SolverParameters
        The base parameters of the method rows (``s`` and ``init`` vary per record,
        ``nh`` and ``nz`` as in the records).
    run_params : SolverParameters or None
        The parameters of the ``default`` rows, as ``fracrecon run`` resolves them for
        the kept slices (``s`` varies per record); None in older results.
    """

    records: tuple[EvaluationRecord, ...]
    keep_every: int
    kept: tuple[int, ...]
    scored: tuple[int, ...]
    params: SolverParameters = field(repr=False)
    run_params: SolverParameters | None = field(default=None, repr=False)

    def to_dicts(self) -> list[dict]:
        return [r.to_dict() for r in self.records]


def parse_methods(methods: str | Sequence[str]) -> tuple[str, ...]:
    """Method names from a comma-separated string or a sequence, checked, duplicates out.

    Raises
    ------
    ParameterError
        An unknown method, or ``mci`` without its package (the message says what to
        install).
    """
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",")]
    names: list[str] = []
    for name in methods:
        if name not in EVALUATION_METHODS:
            raise ParameterError(
                f"method must be one of {', '.join(EVALUATION_METHODS)}, got {name!r}"
            )
        if name == "mci" and "mci" not in BASELINES:
            raise ParameterError(MCI_HINT)
        if name not in names:
            names.append(name)
    if not names:
        raise ParameterError("method: give at least one method")
    return tuple(names)


def gap_steps(nh: int, keep_every: int) -> int:
    """``nh`` rounded up to a multiple of ``keep_every``: removed slices land on planes."""
    return keep_every * math.ceil(nh / keep_every)


def kept_and_scored(count: int, keep_every: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the kept slices (``0, K, 2K, ...``) and of the scored removed slices.

    The scored slices are those strictly between the first and the last kept slice
    that are not kept.
    """
    if not isinstance(keep_every, (int, np.integer)) or keep_every < 2:
        raise ParameterError(f"keep_every must be an integer >= 2, got {keep_every!r}")
    kept = np.arange(0, count, keep_every)
    if kept.size < 2:
        raise InputError(
            f"keeping every {keep_every}th of {count} slices leaves {kept.size}: need at "
            f"least {keep_every + 1} slices, or a smaller keep_every"
        )
    scored = np.array([k for k in range(int(kept[-1])) if k % keep_every], dtype=np.intp)
    return kept, scored


def phase_at(
    phase: np.ndarray, plane_positions: np.ndarray, positions: np.ndarray
) -> tuple[np.ndarray, bool]:
    """The phase at stacking ``positions``, linear along the stack between planes.

    Returns the ``(N, Y, X)`` planes and whether every position fell on a plane (to
    ``1e-9`` of a plane spacing), in which case the planes are read exactly.
    """
    plane_positions = np.asarray(plane_positions, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    if positions.size and (
        positions.min() < plane_positions[0] or positions.max() > plane_positions[-1]
    ):
        raise ParameterError("positions outside the reconstructed planes cannot be read")
    lower = np.clip(
        np.searchsorted(plane_positions, positions, side="right") - 1,
        0,
        plane_positions.size - 2,
    )
    t = (positions - plane_positions[lower]) / np.diff(plane_positions)[lower]
    low_snap, high_snap = t < _SNAP, t > 1 - _SNAP
    on_planes = bool(np.all(low_snap | high_snap))
    out = np.empty((positions.size, *phase.shape[1:]), dtype=np.float64)
    for n, (k, w) in enumerate(zip(lower, t, strict=True)):
        if low_snap[n]:
            out[n] = phase[k]
        elif high_snap[n]:
            out[n] = phase[k + 1]
        else:
            out[n] = (1.0 - w) * phase[k] + w * phase[k + 1]
    return out, on_planes


def _runs(methods: tuple[str, ...], s_values: tuple[float, ...], init: str = "linear"):
    """(method, s, init) per reconstruction, in the order asked (``init``: the start of
    the ``default`` rows)."""
    for method in methods:
        if method in FCH_METHODS or method == DEFAULT_METHOD:
            for s in s_values:
                yield method, s, FCH_METHODS.get(method, init)
        else:
            yield method, None, None


def evaluate(
    stack: SliceStack,
    *,
    keep_every: int,
    methods: str | Sequence[str] = ("fch",),
    s: float | Sequence[float] = (1.0,),
    params: SolverParameters | None = None,
    nz: int | str | None = None,
    segmentation: Segmentation | None = None,
    progress: Progress | None = None,
    jobs: int = 1,
    crop_margin: float | None = DEFAULT_CROP_MARGIN,
    truth_surface: Callable[[np.ndarray], np.ndarray] | None = None,
    true_area: float | None = None,
    smooth: int = 0,
    mesh_field: str = "phase",
    auto_nh: bool = False,
    round_nh: bool = True,
    memory_limit: int | str | None = None,
    space: str = DEFAULT_SPACE,
) -> Evaluation:
    """Keep every ``keep_every``-th slice of ``stack``, reconstruct, score the removed ones.

    Parameters
    ----------
    stack, keep_every : SliceStack, int
        The full truth (every slice of a mask or label volume); ``K >= 2``: slices ``0,
        K, 2K, ...`` are kept.
    methods : str or sequence of str
        Names from :data:`EVALUATION_METHODS` (a comma-separated string is accepted).
    s : float or sequence of float
        Fractional orders for ``default``, ``fch``, ``fch-sdf`` and ``fch-aligned``.
    params : SolverParameters, optional
        The other solver parameters, as ``run`` takes them (``default`` rows: all of
        them, ``init`` too); ``params.nz`` is not used (see ``nz``).
    nz : int or {'min'} or None
        Planes of the z box: None, the default box of the ``nh`` used
        (:func:`fracrecon.solver.box_planes`, as ``run`` without ``--nz``); an integer,
        that box; ``'min'``, the smallest box ``nh + 3``.
    segmentation : Segmentation, optional
        Turns the truth images into the truth mask (default: Otsu, as ``run``). The
        kept slices are reconstructed from that same mask.
    progress : callable, optional
        ``progress(method, s)`` before each reconstruction.
    jobs : int
        Gaps solved at once in worker processes (scores do not depend on it).
    crop_margin : float or None
        See :func:`fracrecon.pipeline.reconstruct` (None: the whole slice).
    truth_surface : callable, optional
        ``truth_surface(points)``: the distance (mm) of ``(N, 3)`` world points to the
        true surface (a phantom's :meth:`~fracrecon.phantoms.Phantom.truth_distance`).
        When given, every record also scores its mesh (made from ``mesh_field``,
        smoothed by ``smooth`` Taubin passes) against it, and its area (mm^2) against
        ``true_area``. The records' Dice is of ``mesh_field``'s inside, as ``run
        --label-map`` writes it.
    auto_nh : bool
        ``--nh auto``: ``nh`` from the kept stack's spacing, as ``run`` resolves it.
    round_nh : bool
        Round the ``nh`` of the rows but ``default`` up to a multiple of ``K``; False
        (``fracrecon evaluate``): every row solves with ``run``'s ``nh``.
    memory_limit, space
        As :class:`fracrecon.job.Job` takes them (None: no memory check).

    Returns
    -------
    Evaluation

    Raises
    ------
    ParameterError
        A bad method, ``s``, ``keep_every`` or ``nz``.
    InputError
        Too few slices for ``keep_every``, or kept slices without any foreground.
    """
    method_names = parse_methods(methods)
    check_mesh_field(mesh_field)
    kept, scored = kept_and_scored(len(stack), keep_every)
    # what run solves the kept slices with (--nh auto: from their spacing), checked first
    exact = resolve_steps(params or SolverParameters(), stack.take(kept), auto=auto_nh)
    base = _base_parameters(exact, keep_every, nz, rounded=round_nh)
    own = _base_parameters(exact, keep_every, nz, rounded=False)
    s_values, checked = _checked_runs(method_names, s, base, own)
    kept_stack, scored_truth = _split(stack, segmentation, kept, scored, keep_every)
    job = {"crop_margin": crop_margin, "memory_limit": memory_limit, "space": space}
    surface = {"truth_surface": truth_surface, "true_area": true_area, "smooth": smooth,
               "field": mesh_field} if truth_surface is not None else None  # fmt: skip
    runs = [(*run, checked[run[:2]]) for run in _runs(method_names, s_values, own.init)]
    solve = {"jobs": jobs, "job": job, "progress": progress, "surface": surface,
             "field": mesh_field}  # fmt: skip
    records = _score_runs(kept_stack, runs, scored_truth, keep_every, **solve)
    return Evaluation(
        records=tuple(records),
        keep_every=int(keep_every),
        kept=tuple(int(k) for k in kept),
        scored=tuple(int(k) for k in scored),
        params=base,
        run_params=own,
    )


def _score_runs(
    kept_stack, runs, scored_truth, keep_every, *, field, jobs, job, progress, surface
) -> list[EvaluationRecord]:
    """The record of every ``(method, s, init, params)`` of ``runs``, in order: one
    worker pool serves them all; ``field``: the mesh field whose inside is scored, as
    ``run --label-map`` writes it; ``surface``: the keywords of :func:`_with_surface`."""
    records = []
    with contextlib.ExitStack() as keep:
        pool = keep.enter_context(gap_pool(jobs)) if jobs > 1 else None
        for method, s_value, init, params in runs:
            if progress is not None:
                progress(method, s_value)
            run = {"method": method, "s": s_value, "init": init, "keep_every": int(keep_every)}
            solve = {"jobs": jobs, "executor": pool, "job": job, "field": field}
            record, rec, volume = _run_and_score(kept_stack, params, run, solve, scored_truth)
            if surface is not None:
                record = _with_surface(record, rec, volume=volume, **surface)
            records.append(record)
    return records


def _checked_runs(
    method_names: tuple[str, ...],
    s: float | Sequence[float],
    base: SolverParameters,
    own: SolverParameters,
) -> tuple[tuple[float, ...], dict]:
    """The orders to run, and the parameters of every (method, s) (``own``: those of the
    ``default`` rows): each is checked (a ParameterError) before any work."""
    s_values = (s,) if isinstance(s, (int, float)) else tuple(s)
    if not s_values:
        raise ParameterError("s: give at least one fractional order")
    checked = {}
    for m, v, i in _runs(method_names, s_values, own.init):
        start = own if m == DEFAULT_METHOD else base
        checked[(m, v)] = dataclasses.replace(start, s=v, init=i) if i is not None else base
    return s_values, checked


def _split(stack: SliceStack, segmentation, kept, scored, keep_every: int) -> tuple:
    """The kept slices' mask stack, and the removed ones' (masks, positions, spacing)."""
    segmentation, _ = resolve_segment(segmentation, stack)  # a segment name: its label value
    truth = segment(stack.images, segmentation).mask
    scored_truth = (truth[scored], stack.positions[scored], stack.spacing)
    return _kept_masks(stack, truth, kept, keep_every), scored_truth


def _kept_masks(
    stack: SliceStack, truth: np.ndarray, kept: np.ndarray, keep_every: int
) -> SliceStack:
    """The mask stack of the kept slices (what each method reconstructs from)."""
    if not truth[kept].any():
        raise InputError(
            f"the kept slices (every {keep_every}th) hold no foreground: every method would "
            "reconstruct nothing; use a smaller keep_every"
        )
    return stack.take(kept, images=truth[kept].astype(np.uint8))


def _base_parameters(
    params: SolverParameters, keep_every: int, nz, *, rounded: bool = True
) -> SolverParameters:
    """``params`` with ``nh`` a multiple of K (:func:`gap_steps`; as it is unless
    ``rounded``) and the z box of ``nz``."""
    nh = gap_steps(params.nh, keep_every) if rounded else params.nh
    if nz is None:
        box = box_planes(nh)
    elif nz == "min":
        box = nh + 3
    elif isinstance(nz, int) and not isinstance(nz, bool):
        box = nz
    else:
        raise ParameterError(f"nz must be an integer, 'min' or None, got {nz!r}")
    return dataclasses.replace(params, nh=nh, nz=box)


def _record(
    rec,
    truth: np.ndarray,
    positions: np.ndarray,
    spacing,
    *,
    run: dict,
    wall_time: float,
    field: str = "phase",
    volume: np.ndarray | None = None,
) -> EvaluationRecord:
    """Score one reconstruction on the removed slices: their ``truth`` masks at
    ``positions``; ``run`` holds the record's method, s, init and keep_every; the inside
    of its ``field`` is scored (:meth:`~fracrecon.pipeline.Reconstruction.full_field`;
    ``volume``: its ``mesh_volume`` when the caller has it)."""
    full = rec.full_field(field, volume=volume)
    planes, on_planes = phase_at(full, rec.plane_positions, positions)
    scores = score(planes > 0, truth, spacing=spacing, positions=positions)
    logger.info(
        "%s s=%s: dice %.4f, hd95 %.3g mm, %.2f s",
        run["method"],
        run["s"],
        scores.dice,
        scores.hd95,
        wall_time,
    )
    return EvaluationRecord(
        **run,
        nh=rec.params.nh,
        nz=int(rec.params.nz),
        dice=scores.dice,
        jaccard=scores.jaccard,
        hd95=scores.hd95,
        hausdorff=scores.hausdorff,
        assd=scores.assd,
        rel_volume_error=scores.rel_volume_error,
        wall_time=wall_time,
        iterations=int(sum(g.iterations for g in rec.gaps)),
        converged=rec.converged,
        scored_slices=int(truth.shape[0]),
        on_planes=on_planes,
    )


def _run_and_score(kept_stack, params, run: dict, solve: dict, scored_truth):
    """Reconstruct the kept slices with one method and score the removed ones: the record,
    the reconstruction and its mesh field's volume (computed once, for the record's Dice
    and :func:`_with_surface`'s mesh). The reconstruction is ``fracrecon run``'s: a
    :class:`~fracrecon.job.Job` of the kept masks through :func:`~fracrecon.job.solve_job`
    (``solve``: its jobs and executor, and the job's crop_margin, memory_limit, space)."""
    fch = run["method"] in FCH_METHODS or run["method"] == DEFAULT_METHOD
    job = Job(
        kept_stack,
        params=params,
        segmentation=_MASKS,
        method="fch" if fch else run["method"],
        mesh_field=solve["field"],  # as run's: an anchored field keeps the solve's starts
        **solve["job"],
    )
    started = time.perf_counter()
    rec = solve_job(job, jobs=solve["jobs"], executor=solve["executor"]).reconstruction
    wall_time = time.perf_counter() - started
    volume = rec.mesh_volume(solve["field"])  # once: the record's Dice and its mesh
    record = _record(
        rec, *scored_truth, run=run, wall_time=wall_time, field=solve["field"], volume=volume
    )
    return record, rec, volume


def _with_surface(
    record, rec, *, truth_surface, true_area, smooth: int, field: str, volume=None
) -> EvaluationRecord:
    """``record`` with its reconstruction's mesh scored against the true surface."""
    from .mesh import smooth_mesh
    from .metrics import surface_error

    mesh = smooth_mesh(rec.to_mesh(field=field, volume=volume), smooth)
    error = surface_error(mesh, truth_surface, true_area=true_area)
    return dataclasses.replace(
        record, surface_rms=error.rms, surface_p95=error.p95, area_error=error.area_error
    )


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def read_truth(
    inputs: Sequence[str | os.PathLike],
    *,
    axis: int = 2,
    spacing: Sequence[float] | None = None,
    series: str | None = None,
) -> SliceStack:
    """Read the full truth stack, as :func:`fracrecon.io.read_stack` does, plus one case.

    ``series`` picks one DICOM series of a folder that holds several, as ``--series``
    does for ``run``.

    A single folder that holds image files (``.png``, ``.tif``, ...) and no DICOM file
    (each file classified by :func:`fracrecon.io.registry.reader_for`: suffix, then
    magic bytes, a file without suffix counting as DICOM) is read as those images
    stacked in natural file-name order (``slice2`` before ``slice10``): image files
    carry no position, so their names are the only order there is. Any other input
    goes to :func:`~fracrecon.io.read_stack` unchanged.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    paths = [Path(p) for p in inputs]
    if len(paths) == 1 and paths[0].is_dir():
        files = [p for p in paths[0].iterdir() if p.is_file() and not p.name.startswith(".")]
        readers = {p: reader_for(p) for p in files}  # suffix, else magic bytes
        pictures = [p for p, r in readers.items() if r is not None and r.family == "image"]
        if pictures and folder_reader() not in readers.values():
            paths = sorted(pictures, key=_natural_key)
    return read_stack(paths, axis=axis, spacing=spacing, series=series)


def evaluation_report(result: Evaluation, inputs: Sequence[str | os.PathLike]) -> dict:
    """The JSON report of ``fracrecon evaluate``: what was kept and scored, the parameters
    of the method rows and of the ``default`` rows (``run_parameters``), every record."""

    return {
        **report_header("evaluate"),
        "inputs": [str(p) for p in inputs],
        "keep_every": result.keep_every,
        "kept": list(result.kept),
        "scored": list(result.scored),
        "parameters": result.params.to_dict(),
        "run_parameters": None if result.run_params is None else result.run_params.to_dict(),
        "records": result.to_dicts(),
    }


_COLUMNS = (
    ("method", "{}", "method"),
    ("s", "{}", "s"),
    ("nh", "{}", "nh"),
    ("nz", "{}", "nz"),
    ("dice", "{:.4f}", "Dice"),
    ("jaccard", "{:.4f}", "Jaccard"),
    ("hd95", "{:.3f}", "HD95 mm"),
    ("assd", "{:.3f}", "ASSD mm"),
    ("rel_volume_error", "{:+.2%}", "vol err"),
    ("surface_rms", "{:.3f}", "surf RMS mm"),
    ("wall_time", "{:.2f}", "time s"),
    ("iterations", "{}", "iter"),
    ("converged", "{}", "conv"),
    ("on_planes", "{}", "on planes"),
)


def _cell(value, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float) and not math.isfinite(value):
        return "inf" if value > 0 else "-inf"
    return fmt.format(value)


def format_table(records: Sequence[EvaluationRecord]) -> list[str]:
    """Plain-text table, one row per record (a header first), columns aligned; the
    column ``on planes`` only where some record read a removed slice between planes."""
    shown = {
        "surface_rms": any(r.surface_rms is not None for r in records),
        "on_planes": not all(r.on_planes for r in records),
    }  # the surface column only where a true surface was given; "on planes" ("NO":
    # read between two planes) only where a removed slice was not on a solved plane
    columns = [c for c in _COLUMNS if shown.get(c[0], True)]
    rows = [[title for _, _, title in columns]]
    for record in records:
        rows.append([_cell(getattr(record, key), fmt) for key, fmt, _ in columns])
    widths = [max(len(row[i]) for row in rows) for i in range(len(columns))]
    lines = []
    for n, row in enumerate(rows):
        pairs = enumerate(zip(row, widths, strict=True))
        cells = [c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in pairs]
        lines.append("  ".join(cells).rstrip())
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return lines


def records_csv(records: Sequence[EvaluationRecord]) -> str:
    """CSV text, one row per record, every field of :class:`EvaluationRecord`.

    Empty cells for None (``s`` and ``init`` of the baselines, non-finite distances).
    """
    names = [f.name for f in dataclasses.fields(EvaluationRecord)]
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=names, lineterminator="\n")
    writer.writeheader()
    for record in records:
        writer.writerow({k: ("" if v is None else v) for k, v in record.to_dict().items()})
    return out.getvalue()
