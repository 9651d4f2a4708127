"""Fill between slices: a label volume drawn on some slices, filled on its own grid.

An annotator draws a segmentation on every few slices of a volume; :func:`fill_labels`
fills the slices between, on exactly the input's grid, with the same reconstruction
``fracrecon run`` does (:func:`fracrecon.job.solve_job`: the same segmentation, solver,
start and defaults), and keeps every drawn voxel as it is.

For each label ``L``:

1. Its **annotated slices** along the stacking axis: by default the slices where ``L`` is
   present (the rule of ITK's morphological contour interpolation and of 3D Slicer's
   "Fill between slices"); with declared slices (``--annotated``), those slices, from
   the last one before ``L`` first appears to the first one after it last does, so a
   label absent from a declared slice ends in the gap before it by the end rule (the
   start's dome). Nothing is filled beyond a label's first and last annotated slice.
2. Those slices are reconstructed as ``run`` reconstructs a stack (one solve per gap),
   and the result is taken as the field ``run`` meshes
   (:meth:`fracrecon.pipeline.Reconstruction.mesh_volume`, a signed-distance profile
   that is > 0 inside, the same profile for every label).
3. The field is taken at the input's own slices: where the solve's planes fall on them
   (every gap of a label spans the same number ``K`` of input slices, and the solve has
   ``nh = K * max(1, round(slice gap / pixel))`` steps a gap: the cubic cells of
   ``--nh auto``, rounded to land on the slices), exactly; otherwise linearly between
   the two planes about each slice.

Then every voxel that is 0 in the input and lies on a slice between a label's first and
last annotated slice, not annotated for it, takes the label whose field is largest
there (a tie to the smaller label value). Where that field is > 0 the voxel is the
label's own inside, as ``run`` has it, and the label takes it: a thin part that moves
its own way keeps its fill beside other labels. Where every label's field is <= 0, the
background is one more label (its own reconstruction, from the background of every
annotated slice; a tie is its), so two labels that touch in the drawing do not come
apart in the fill: between them the background's field is low too. With one label, no
background is solved: the label takes the voxels where its field is > 0, which is
``run``'s inside.

Voxels that are not 0 in the input are never changed, and a label never enters a slice
annotated for it (its 0 voxels there say "not this label"), so the drawing is kept bit
for bit.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import InputError, ParameterError
from .job import Job, Outputs, Solved, solve_job
from .pipeline import Progress, Reconstruction, cubic_steps
from .segment import Segmentation
from .solver import SolverParameters
from .stack import SliceStack

__all__ = [
    "FillResult",
    "LabelFill",
    "annotated_slices",
    "fill_file",
    "fill_labels",
    "fill_lines",
    "fill_report",
    "fill_steps",
    "parse_annotated",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LabelFill:
    """What :func:`fill_labels` did for one label.

    Attributes
    ----------
    label : int
    annotated : list of int
        The label's annotated slices (indices along the stacking axis).
    gaps : int
        Gaps between them that held slices to fill.
    voxels_added : int
        Voxels of the output that hold the label and were 0 in the input.
    nh : int
        Grid steps per gap of its solve.
    wall_time : float
        Seconds of its solve.
    start : str
        The start its gaps were solved from (``--init auto`` chooses per label:
        :func:`fracrecon.start.choose_start`).
    """

    label: int
    annotated: list
    gaps: int
    voxels_added: int
    nh: int
    wall_time: float
    start: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class FillResult:
    """The filled label images and what was done per label.

    Attributes
    ----------
    images : (Z, Y, X) ndarray
        The filled slices, in the input's dtype and stacking order.
    labels : list of LabelFill
    solved : list of Solved
        Each label's solved job (its reconstruction; for meshing with ``run``'s path).
    """

    images: np.ndarray
    labels: list
    solved: list = field(default_factory=list, repr=False)


def annotated_slices(images: np.ndarray, label: int) -> np.ndarray:
    """Indices of the slices of ``images`` (Z, Y, X) where ``label`` is present."""
    return np.flatnonzero((np.asarray(images) == label).reshape(len(images), -1).any(axis=1))


_RANGE = re.compile(r"^\s*(-?\d+)?\s*:\s*(-?\d+)?\s*(?::\s*(-?\d+)?\s*)?$")


def parse_annotated(text: str, count: int) -> np.ndarray:
    """Declared annotated slices: ``'0,4,8'`` or ``'0:120:4'`` (Python's start:stop:step,
    the stop excluded), or both comma-separated, for a volume of ``count`` slices.

    Raises
    ------
    ParameterError
        A part that is not an index or a range, an index outside ``0 .. count - 1``, or
        fewer than two slices.
    """
    chosen: set[int] = set()
    for part in str(text).split(","):
        if not part.strip():
            continue
        match = _RANGE.match(part)
        if match is not None:
            start, stop, step = (int(v) if v is not None else None for v in match.groups())
            if step is not None and step <= 0:
                raise ParameterError(f"annotated range {part.strip()!r} needs a step of 1 or more")
            start = 0 if start is None else start
            stop = count if stop is None else stop
            if not (0 <= start < count) or stop > count or stop < start:
                raise ParameterError(
                    f"annotated range {part.strip()!r} is outside the volume's {count} slices "
                    f"(0 to {count - 1}); give slices inside it"
                )
            chosen.update(range(start, stop, step or 1))
            continue
        try:
            index = int(part)
        except ValueError:
            raise ParameterError(
                f"annotated {part.strip()!r} is not a slice index or a start:stop:step range "
                "(e.g. 0,4,8 or 0:120:4)"
            ) from None
        if not 0 <= index < count:
            raise ParameterError(
                f"annotated slice {index} is outside the volume's {count} slices "
                f"(0 to {count - 1}); give slices inside it"
            )
        chosen.add(index)
    if len(chosen) < 2:
        raise ParameterError(
            f"annotated {str(text)!r} declares {len(chosen)} slice(s); give two or more"
        )
    return np.array(sorted(chosen), dtype=np.intp)


def fill_steps(stack: SliceStack, indices: np.ndarray) -> int:
    """``nh`` for a label annotated at ``indices`` of ``stack``: cubic cells (as ``--nh
    auto``), and when every gap spans the same number ``K`` of input slices, a multiple of
    ``K`` so the solved planes fall on the input's slices."""
    steps = np.diff(indices)
    if len(steps) and np.all(steps == steps[0]):
        dz = float(np.median(np.diff(stack.positions))) if len(stack) > 1 else 1.0
        return max(2, int(steps[0]) * max(1, round(dz / min(stack.spacing))))
    return cubic_steps(stack.take(indices))


def _label_slices(images: np.ndarray, label: int, declared: np.ndarray | None) -> np.ndarray:
    """The annotated slices of ``label``: where it is present, or the declared slices
    from the last before its first presence to the first after its last."""
    present = annotated_slices(images, label)
    if declared is None or not len(present):
        return present
    before = declared[declared < present[0]]
    after = declared[declared > present[-1]]
    first = before[-1] if len(before) else present[0]
    last = after[0] if len(after) else present[-1]
    return declared[(declared >= first) & (declared <= last)]


def _field_at(rec: Reconstruction, volume: np.ndarray, position: float, shape) -> np.ndarray:
    """The field ``volume`` (the window's planes) at stack ``position``, on the whole
    slice (``-1`` outside the window): exact on a plane, linear between two."""
    planes = rec.plane_positions
    j = int(np.searchsorted(planes, position))
    tol = 1e-6 * max(1.0, abs(position))
    if j < len(planes) and abs(planes[j] - position) <= tol:
        plane = volume[j]
    elif j > 0 and abs(planes[j - 1] - position) <= tol:
        plane = volume[j - 1]
    else:
        t = (position - planes[j - 1]) / (planes[j] - planes[j - 1])
        plane = (1.0 - t) * volume[j - 1] + t * volume[j]
    out = np.full(shape, -1.0, dtype=np.float32)
    y0, y1, x0, x1 = rec.window
    out[y0:y1, x0:x1] = plane
    return out


def fill_labels(
    stack: SliceStack,
    *,
    params: SolverParameters | None = None,
    auto_nh: bool = True,
    nz_given: bool = False,
    labels: Sequence[int] | None = None,
    annotated: np.ndarray | None = None,
    jobs: int = 1,
    executor=None,
    progress: Callable[[int | None], AbstractContextManager[Progress | None]] | None = None,
    outputs: Callable[[int], Outputs] | None = None,
    **job_options,
) -> FillResult:
    """Fill the slices of a label volume between its annotated slices.

    Parameters
    ----------
    stack : SliceStack
        The label volume's slices (integer images, 0 the background) and geometry.
    params : SolverParameters, optional
        The solve's (default the paper's; the command passes its defaults); with
        ``auto_nh``, ``nh`` per label by :func:`fill_steps` (``nz`` follows unless given).
    labels : sequence of int, optional
        The labels to fill (default every non-zero value present).
    annotated : (N,) int ndarray, optional
        Declared annotated slices for every label (:func:`parse_annotated`); default:
        each label's slices where it is present.
    jobs, executor
        Gap workers (:func:`fracrecon.pipeline.reconstruct`); the result does not
        depend on them.
    progress : callable, optional
        ``progress(label)`` gives a context manager of the progress display of one
        label's solve (``label`` None for the background's).
    outputs : callable, optional
        ``outputs(label)``: the :class:`~fracrecon.job.Outputs` of each label's job (a
        mesh to write through :func:`fracrecon.job.finish_job`).
    **job_options
        ``method``, ``crop_margin``, ``memory_limit``, ``smooth``, ``mesh_field``,
        ``space``, ``min_volume`` of every :class:`fracrecon.job.Job` (as ``run``'s).

    Returns
    -------
    FillResult

    Raises
    ------
    InputError
        The images are not integers >= 0, or no label has two annotated slices.
    """
    images = _label_images(stack)
    params = params if params is not None else SolverParameters()
    present = [int(v) for v in np.unique(images) if v != 0]
    wanted = present if labels is None else [int(v) for v in labels]
    slices = {lab: _label_slices(images, lab, annotated) for lab in wanted}
    fillable = [lab for lab in wanted if len(slices[lab]) >= 2]
    for lab in wanted:
        if fillable and lab not in fillable:  # none at all: the error below says it
            logger.warning(
                "label %d has %d annotated slice(s): nothing to fill between", lab, len(slices[lab])
            )
    if not fillable:
        raise InputError(
            "no label has two annotated slices to fill between "
            f"(labels {', '.join(map(str, wanted)) or 'none'}); draw each label on two or "
            "more slices, or declare them with --annotated"
        )

    def solve(sub: SliceStack, label: int | None, segmentation, out) -> tuple[Solved, float]:
        indices = slices[label] if label is not None else background
        nh = fill_steps(stack, indices) if auto_nh else params.nh
        job_params = replace(params, nh=nh, nz=params.nz if nz_given else None)
        own = {"segmentation": segmentation, "outputs": out, "label": label}
        job = Job(sub, params=job_params, **own, **job_options)
        display = progress(label) if progress is not None else contextlib.nullcontext()
        return _timed_solve(job, display, jobs=jobs, executor=executor)

    fields: dict[int, tuple] = {}
    solved_jobs, info = [], {}
    for lab in fillable:
        sub = stack.take(slices[lab])
        out = outputs(lab) if outputs is not None else Outputs()
        solved, seconds = solve(sub, lab, Segmentation(label=lab), out)
        rec = solved.reconstruction
        fields[lab] = (rec, rec.mesh_volume("distance"))
        solved_jobs.append(solved)
        info[lab] = (rec.params.nh, seconds, rec.params.init)
    background = np.array(sorted(set().union(*(slices[lab].tolist() for lab in fillable))))
    bg = None
    if len(fillable) > 1:
        sub = stack.take(background, images=(images[background] == 0).astype(np.uint8))
        solved, _ = solve(sub, None, Segmentation(label=1), Outputs())
        rec = solved.reconstruction
        bg = (rec, rec.mesh_volume("distance"))

    filled = _assemble(images, stack.positions, slices, fields, bg)
    records = [_record(lab, slices[lab], filled, images, *info[lab]) for lab in fillable]
    return FillResult(filled, records, solved_jobs)


def _record(label, indices, filled, images, nh, seconds, start) -> LabelFill:
    """The :class:`LabelFill` of ``label``: its gaps with slices between, voxels added."""
    gaps = int(np.count_nonzero(np.diff(indices) > 1))
    added = int(np.count_nonzero((filled == label) & (images == 0)))
    return LabelFill(label, indices.tolist(), gaps, added, int(nh), seconds, start)


def _label_images(stack: SliceStack) -> np.ndarray:
    """``stack.images``, or an InputError when they are not a label map (whole numbers
    >= 0)."""
    images = np.asarray(stack.images)
    if not np.issubdtype(images.dtype, np.integer):
        whole = np.all(np.isfinite(images)) and np.array_equal(images, np.round(images))
        if not whole:
            raise InputError(
                "a label volume holds whole numbers (0 the background), got "
                f"{images.dtype} values that are not; fill needs a label map"
            )
    if images.size and images.min() < 0:
        raise InputError(
            f"a label volume holds labels >= 0 (0 the background), got {images.min()}; "
            "fill needs a label map"
        )
    return images


def _timed_solve(job: Job, display, *, jobs: int, executor) -> tuple[Solved, float]:
    """:func:`fracrecon.job.solve_job` of ``job`` under the progress ``display``, and
    its seconds."""
    started = time.perf_counter()
    with display as shown:
        solved = solve_job(job, jobs=jobs, executor=executor, progress=shown)
    return solved, time.perf_counter() - started


def _assemble(images, positions, slices: dict, fields: dict, bg) -> np.ndarray:
    """The filled images: every free voxel of a slice between a label's first and last
    annotated slice, not annotated for it, to the label of the largest field (a tie to
    the smaller value); the background takes it only where every label's field is <= 0
    and the background's is at least the largest."""
    fillable = list(fields)
    filled = images.copy()
    annotated_for = {lab: set(slices[lab].tolist()) for lab in fillable}
    first = min(int(slices[lab][0]) for lab in fillable)
    last = max(int(slices[lab][-1]) for lab in fillable)
    shape = images.shape[1:]
    for s in range(first, last + 1):
        candidates = [
            lab
            for lab in fillable
            if slices[lab][0] < s < slices[lab][-1] and s not in annotated_for[lab]
        ]
        if not candidates:
            continue
        free = images[s] == 0
        position = float(positions[s])
        if bg is None:
            (lab,) = candidates
            rec, volume = fields[lab]
            claim = free & (_field_at(rec, volume, position, shape) > 0)
            filled[s][claim] = lab
            continue
        order = sorted(candidates)  # by value: argmax keeps the smaller of a tie
        stacked = np.stack([_field_at(*fields[lab], position, shape) for lab in order])
        winner, deepest = np.argmax(stacked, axis=0), np.max(stacked, axis=0)
        # a label's own inside is never the background's; outside every label, the
        # background is one more label (a tie is its), so touching labels keep no crack
        labelled = free & ((deepest > 0) | (deepest > _field_at(*bg, position, shape)))
        for k, lab in enumerate(order):
            filled[s][labelled & (winner == k)] = lab
    return filled


def fill_report(
    source,
    output,
    stack: SliceStack,
    params: SolverParameters,
    result: FillResult,
    *,
    declared: np.ndarray | None,
    meshes: dict | None = None,
) -> dict:
    """The report of ``fracrecon fill --json``: the input and output, the declared
    annotated slices (None: each label's own), the parameters, and per label what
    :class:`LabelFill` says (and its mesh's figures when one was written)."""
    from .reports import report_header

    meshes = meshes or {}
    labels = []
    for record in result.labels:
        entry = record.to_dict()
        if record.label in meshes:
            entry["mesh"] = meshes[record.label]
        labels.append(entry)
    return {
        **report_header("fill"),
        "input": str(source),
        "output": str(output),
        "slices": len(stack),
        "annotated": None if declared is None else [int(k) for k in declared],
        "parameters": params.to_dict(),
        "labels": labels,
    }


def fill_lines(report: dict) -> list[str]:
    """The summary lines of a :func:`fill_report`: one per label (and its mesh's), and
    the output written."""
    from .job import mesh_line

    lines = []
    for record in report["labels"]:
        count = len(record["annotated"])
        gaps = "gap" if record["gaps"] == 1 else "gaps"
        lines.append(
            f"label {record['label']}: {count} annotated slices ({record['gaps']} {gaps} "
            f"filled), {record['voxels_added']} voxels added, nh {record['nh']}, "
            f"{record['start']} start, {record['wall_time']:.2f} s"
        )
        if "mesh" in record:
            lines.append(mesh_line(record["mesh_path"], record["mesh"]))
    lines.append(f"wrote {report['output']}")
    return lines


def fill_file(
    source: str | os.PathLike,
    output: str | os.PathLike,
    *,
    axis: int = 2,
    annotated: str | None = None,
    labels: Sequence[int] | None = None,
    mesh: str | os.PathLike | None = None,
    force: bool = False,
    json_path: str | None = None,
    read_memory_limit: int | None = None,
    **options,
) -> dict:
    """``fracrecon fill``: read the label volume ``source``, fill it, write it to
    ``output`` on its grid (and each label's mesh to ``mesh``, ``NAME_label-N.EXT``,
    through ``run``'s :func:`fracrecon.job.finish_job`), and give the report.

    Every output is checked before the input is read (the input's kind, never the
    input itself, ``force`` to replace); they are written atomically, so inside an
    :func:`~fracrecon.io.atomic.output_transaction` they are all written or none.
    ``annotated``: declared slices as :func:`parse_annotated` reads them. The other
    keywords go to :func:`fill_labels`.
    """
    from .io import read_stack
    from .io.relabel import (
        check_label_input,
        check_label_output,
        segmentation_layers,
        write_like,
    )
    from .job import check_job_outputs, check_outputs, finish_job, labelled
    from .segment import label_values

    check_label_output(source, output)
    check_label_input(source)
    check_outputs([output], roles=["-o"], inputs=[source], force=force)
    check_job_outputs([], json_path=json_path, inputs=[source], force=force)
    layers, _ = segmentation_layers(source)
    if layers > 1:  # overlapping segments: each layer filled on its own
        if mesh is not None:
            raise ParameterError(
                f"{str(source)!r} holds {layers} layers of overlapping segments: --mesh is "
                "not supported for them yet; fill, then run each segment with --label"
            )
        return _fill_layers(
            source,
            output,
            layers,
            axis=axis,
            annotated=annotated,
            labels=labels,
            read_memory_limit=read_memory_limit,
            **options,
        )
    stack = read_stack([source], axis=axis, memory_limit=read_memory_limit)
    declared = None if annotated is None else parse_annotated(annotated, len(stack))
    if labels is not None:  # a segment's name: its label value (fracrecon run's rule)
        labels = [_label_value(label, stack) for label in labels]

    def mesh_of(label: int) -> Path | None:
        return None if mesh is None else labelled(Path(mesh), label)

    if mesh is not None:
        present = list(labels) if labels else label_values(stack.images)
        wanted = [Outputs(mesh=mesh_of(label)) for label in present]
        check_job_outputs(wanted, json_path=json_path, inputs=[source], force=force)
    result = fill_labels(
        stack,
        labels=labels,
        annotated=declared,
        outputs=lambda label: Outputs(mesh=mesh_of(label)),
        **options,
    )
    write_like(source, output, result.images, axis=axis, memory_limit=read_memory_limit)
    meshes = {}
    if mesh is not None:
        for solved in result.solved:
            meshes[solved.job.label] = finish_job(solved).summary.to_dict()
    report = fill_report(
        source,
        output,
        stack,
        options.get("params") or SolverParameters(),
        result,
        declared=declared,
        meshes=meshes,
    )
    for entry in report["labels"]:
        if "mesh" in entry:
            entry["mesh_path"] = str(mesh_of(entry["label"]))
    return report


def _fill_layers(
    source, output, layers: int, *, axis, annotated, labels, read_memory_limit, **options
) -> dict:
    """:func:`fill_file` of a segmentation of several layers: each layer read, filled and
    written back as a layer; the report lists every label of every layer."""
    from .io import read_stack
    from .io.relabel import write_like

    filled, records, declared, stack = [], [], None, None
    for layer in range(layers):
        stack = read_stack([source], axis=axis, volume_index=layer, memory_limit=read_memory_limit)
        if annotated is not None:
            declared = parse_annotated(annotated, len(stack))
        present = [int(v) for v in np.unique(stack.images) if v != 0]
        wanted = present if labels is None else [v for v in labels if v in present]
        if not wanted:
            filled.append(np.asarray(stack.images).copy())
            continue
        result = fill_labels(stack, labels=wanted, annotated=declared, **options)
        filled.append(result.images)
        records.extend(result.labels)
    if not records:
        raise InputError(
            f"no label of {str(source)!r} has two annotated slices to fill between; draw each "
            "label on two or more slices, or declare them with --annotated"
        )
    write_like(source, output, filled, axis=axis, memory_limit=read_memory_limit)
    params = options.get("params") or SolverParameters()
    report = fill_report(
        source, output, stack, params, FillResult(filled[0], records), declared=declared
    )
    report["layers"] = layers
    return report


def _label_value(label: int | str, stack: SliceStack) -> int:
    """``label`` as a label value: itself, or the value of the segment it names in
    ``stack``'s segment table (:func:`fracrecon.segment.resolve_segment`)."""
    from .segment import resolve_segment

    if isinstance(label, int):
        return label
    resolved, _ = resolve_segment(Segmentation.of_label(label), stack)
    return int(resolved.label)
