"""One job, one path: slices already read -> masks -> reconstruction -> mesh -> files -> report.

A :class:`Job` is a plain description of one reconstruction: the stack as read, how to
segment it, the solver parameters and method, and the :class:`Outputs` wanted.
:func:`run_job` does the whole job; it is :func:`finish_job` of :func:`solve_job`, and
``fracrecon batch`` calls the two halves apart so that one job's meshing and writing
overlap the next job's solves. ``fracrecon run``, ``preview`` and ``batch`` all go
through here, so they segment, check memory, mesh, write and report alike.

Outputs are checked once, before any work, by :func:`check_job_outputs` (suffix, folder
exists and takes new files of that name, distinct from each other and from the inputs by
resolved path and by inode, a regular file where one exists, never a link or a special
file, and not in the way unless ``force``), and written inside one output transaction:
all of them or none.

The report builders (:func:`result_report`, :func:`run_report`) give the JSON of
``fracrecon run --json`` (and of each batch job); :func:`gap_line` and
:func:`mesh_line` are its one-line text forms.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import stat
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import OutputError, ParameterError
from .io import check_volume_path, file_kind, input_files, write_volume
from .io.atomic import (
    atomic_output,
    check_writable_folder,
    create_only,
    full_suffix,
    output_transaction,
    write_text,
)
from .io.nifti import label_dtype
from .io.nrrd import segment_identities
from .memory import resident_memory
from .mesh import (
    DEFAULT_SPACE,
    MeshSummary,
    check_mesh_path,
    in_space,
    settle_mesh,
    smooth_mesh,
    summarize,
    write_mesh,
)
from .pipeline import DEFAULT_CROP_MARGIN, Progress, Reconstruction, reconstruct
from .preview import (
    DEFAULT_AZIM,
    DEFAULT_ELEV,
    DEFAULT_SIZE,
    check_preview_path,
    render_reconstruction,
)
from .redistance import check_mesh_field
from .reports import report_header
from .segment import Segmentation, SegmentResult, segment_to_mask_stack
from .solver import SolverParameters
from .stack import SliceStack

if TYPE_CHECKING:
    import trimesh

logger = logging.getLogger(__name__)

__all__ = [
    "Job",
    "Finished",
    "LabelMaps",
    "Outputs",
    "Solved",
    "View",
    "check_job_outputs",
    "check_outputs",
    "finish_job",
    "gap_line",
    "label_value",
    "labelled",
    "mesh_line",
    "preview_line",
    "result_report",
    "run_job",
    "run_report",
    "solve_job",
    "write_json",
]


@dataclass(frozen=True)
class View:
    """Camera and size of a preview picture (see :func:`fracrecon.preview.render_mesh`)."""

    elev: float = DEFAULT_ELEV
    azim: float = DEFAULT_AZIM
    width: int = DEFAULT_SIZE[0]
    height: int = DEFAULT_SIZE[1]
    contours: bool = True

    def render_options(self) -> dict:
        return {"elev": self.elev, "azim": self.azim, "width": self.width, "height": self.height}


@dataclass(frozen=True)
class Outputs:
    """The files one job writes; None: not wanted.

    Attributes
    ----------
    mesh : Path, optional
        The surface, by suffix (:data:`fracrecon.mesh.MESH_SUFFIXES`).
    volume : Path, optional
        The phase field, by suffix (:data:`fracrecon.io.VOLUME_FORMATS`).
    preview : Path, optional
        A PNG of the surface with the slice contours.
    view : View
        How the preview is drawn.
    label_map : Path, optional
        The reconstructed label map at the solved planes, by suffix
        (:data:`fracrecon.io.VOLUME_FORMATS`; ``.seg.nrrd``: a 3D Slicer segmentation):
        the label's own value where the phase is > 0 (:func:`label_value`; 1 for
        ``--label any`` or a threshold), in the smallest integer type that holds it; a
        segment of a segmentation input keeps its name, colour and terminology.
    label_maps : LabelMaps, optional
        The one label map of every label of ``--label each`` (:meth:`for_labels`) that
        this job's label goes into, instead of a file of its own.
    """

    mesh: Path | None = None
    volume: Path | None = None
    preview: Path | None = None
    view: View = field(default_factory=View)
    label_map: Path | None = None
    label_maps: LabelMaps | None = field(default=None, compare=False, repr=False)

    def paths(self) -> list[Path]:
        return [p for _, p in self.named_paths()]

    def named_paths(self) -> list[tuple[str, Path]]:
        """``(option, path)`` of each wanted file: ``-o``, ``--preview``, ``--volume``,
        ``--label-map``."""
        named = (
            ("-o", self.mesh),
            ("--preview", self.preview),
            ("--volume", self.volume),
            ("--label-map", self.label_map),
        )
        return [(option, p) for option, p in named if p is not None]

    def check_formats(self) -> None:
        """Each path's suffix names a format this job can write (before any work)."""
        if self.mesh is not None:
            check_mesh_path(self.mesh)
        if self.preview is not None:  # a .png, and matplotlib installed
            check_preview_path(self.preview)
        if self.volume is not None:
            check_volume_path(self.volume)
        if self.label_map is not None:
            check_volume_path(self.label_map, option="--label-map")

    def for_label(self, label: int | None) -> Outputs:
        """The outputs of one label of ``--label each``: ``NAME_label-N.EXT``."""
        return replace(
            self,
            mesh=self.mesh and labelled(self.mesh, label),
            volume=self.volume and labelled(self.volume, label),
            preview=self.preview and labelled(self.preview, label),
            label_map=self.label_map and labelled(self.label_map, label),
        )

    def for_labels(self, labels: Sequence[int | None]) -> list[Outputs]:
        """The outputs of each label of ``--label each`` (:meth:`for_label`), but one
        label map, ``label_map`` itself, that holds every label (:class:`LabelMaps`);
        ``[None]`` (one job): ``[self]``."""
        values = [label for label in labels if label is not None]
        if not values:
            return [self for _ in labels]
        shared = None if self.label_map is None else LabelMaps(self.label_map, values)
        return [
            replace(self.for_label(label), label_map=self.label_map, label_maps=shared)
            for label in labels
        ]


def labelled(path: Path, label: int | None) -> Path:
    """``NAME.EXT`` -> ``NAME_label-N.EXT`` (unchanged for ``label=None``)."""
    if label is None:
        return path
    suffix = full_suffix(path)
    stem = path.name[: len(path.name) - len(suffix)] if suffix else path.name
    return path.with_name(f"{stem}_label-{label}{suffix}")


def _same_file_key(path: str | os.PathLike) -> str:
    return os.path.normcase(os.path.realpath(path))


def _identity(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(st_dev, st_ino)`` of the file ``path`` reaches, None when there is none."""
    try:
        info = os.stat(path)
    except (OSError, ValueError):
        return None
    return info.st_dev, info.st_ino


def _input_files(inputs: Sequence[str | os.PathLike]) -> list[Path]:
    """Every file a reader of ``inputs`` reads (:func:`fracrecon.io.input_files`): the
    inputs, an NRRD header's detached data files, a folder's files and those of its
    sub-folders (a DICOM study folder)."""
    return input_files(inputs)


def symlink_loop(path: str | os.PathLike) -> Path | None:
    """The symbolic link loop that ``path`` runs into (``path`` itself or a folder on
    the way to it), or None when there is none."""
    path = Path(path)
    for step in (*reversed(path.parents), path):
        try:
            os.stat(step)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                return step
            if exc.errno != errno.ENOENT:
                return None
    return None


def _check_folder_reachable(path: Path, name: str) -> None:
    """The folder of ``path`` is not a symbolic link loop (which reads as missing)."""
    loop = symlink_loop(path.parent if str(path.parent) else Path("."))
    if loop is not None:
        where = "is" if loop == path.parent else f"passes through {str(loop)!r}, which is"
        raise OutputError(
            f"output folder {str(path.parent)!r} of {name} {where} a symbolic link loop (a "
            "link that leads back to itself, never to a folder); fix or remove the link, or "
            "write elsewhere"
        )


def _check_kind(path: Path, name: str, force: bool) -> None:
    """An existing ``path`` is a regular file, and may be replaced only with ``force``."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            return  # cannot exist: _check_name_length says so
        raise OutputError(f"cannot check output {name}: {exc.strerror}") from exc
    if stat.S_ISLNK(info.st_mode):
        raise OutputError(
            f"output {name} is a symbolic link (to {os.readlink(path)!r}); fracrecon does not "
            "replace links, even with --force: give the path of the file itself, or remove "
            "the link"
        )
    if stat.S_ISDIR(info.st_mode):
        raise OutputError(f"output {name} is a folder; give a file name")
    if not stat.S_ISREG(info.st_mode):
        kind = file_kind(info.st_mode)
        raise OutputError(
            f"output {name} is {kind}, not a regular file; fracrecon replaces only regular "
            "files, even with --force: choose another file name"
        )
    if not force:
        raise OutputError(f"{name} exists; pass --force to replace it")


class _Probe(Exception):
    """Raised inside :func:`atomic_output` to try its temporary file and write nothing."""


def _check_name_length(path: Path, name: str) -> None:
    """The folder takes a file of this name and its temporary file (made and removed)."""
    try:
        with atomic_output(path):
            raise _Probe
    except _Probe:
        return
    except OutputError as exc:
        cause = exc.__cause__
        if isinstance(cause, OSError) and cause.errno == errno.ENAMETOOLONG:
            raise OutputError(
                f"output {name}: the file name ({len(os.fsencode(path.name))} bytes) is too "
                f"long for its folder (names of at most {_name_max(path)} bytes, and the "
                "temporary file written first has a longer one); choose a shorter name"
            ) from None
        raise


def _name_max(path: Path) -> int | str:
    """The longest file name the folder of ``path`` takes (``'?'`` when it cannot say)."""
    try:
        return os.pathconf(path.parent if str(path.parent) else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        return "?"


def check_outputs(
    paths: Sequence[str | os.PathLike],
    *,
    inputs: Sequence[str | os.PathLike] = (),
    force: bool = False,
    roles: Sequence[str | None] | None = None,
) -> None:
    """Every output can be written and is not in the way, before any work.

    Each path's folder exists (a symbolic link loop is called one) and takes new files
    (and a file of that name); the path is not given twice, not one of the ``inputs``
    nor a file their readers read besides (an NRRD header's data file, a file of an
    input folder or of its sub-folders), and does not exist yet unless ``force``. Two
    paths are one file when they resolve to the same path or, for existing files, have
    the same inode (a hard link). An existing path must be a regular file: a symbolic
    link, a folder, a device node, a FIFO or a socket is never replaced, even with
    ``force``. Without ``force`` the paths are marked
    :func:`~fracrecon.io.atomic.create_only`: a file that appears there while the job
    works (another run) is kept, and the job's placement fails instead.

    Parameters
    ----------
    paths : sequence of path-like
    inputs : sequence of path-like
        The inputs; an output is never one of them, ``force`` or not.
    force : bool
        Existing regular files may be replaced.
    roles : sequence of str, optional
        The option of each path (``'-o'``, ``'--json'``), for the messages.

    Raises
    ------
    OutputError
        Naming the path (and its option) and the fix.
    """
    paths = [Path(p) for p in paths]
    roles = list(roles) if roles is not None else [None] * len(paths)
    input_files = _input_files(inputs)
    inputs_by_key = {_same_file_key(p) for p in input_files}
    inputs_by_id = {i for i in map(_identity, input_files) if i is not None}
    seen: dict[str | tuple[int, int], str] = {}
    folders: set[Path] = set()
    for path, role in zip(paths, roles, strict=True):
        name = f"{role} {str(path)!r}" if role else repr(str(path))
        if path.parent not in folders:  # exists, is a folder, takes a new file
            _check_folder_reachable(path, name)
            folders.add(check_writable_folder(path))
        key, identity = _same_file_key(path), _identity(path)
        if key in inputs_by_key or identity in inputs_by_id:
            raise OutputError(
                f"output {name} is also an input; write it elsewhere (--force never replaces "
                "an input)"
            )
        other = seen.get(key) or (identity and seen.get(identity))
        if other:
            raise OutputError(
                f"{name} is given as two outputs: it is the same file as {other}; give each "
                "output its own file name"
            )
        seen[key] = name
        if identity is not None:
            seen[identity] = name
        _check_kind(path, name, force)
        _check_name_length(path, name)
    create_only(paths, only=not force)  # and still new when placed (a concurrent run)


def check_job_outputs(
    outputs: Sequence[Outputs],
    *,
    json_path: str | os.PathLike | None = None,
    inputs: Sequence[str | os.PathLike] = (),
    force: bool = False,
) -> None:
    """:meth:`Outputs.check_formats` of each, then :func:`check_outputs` of them all and
    of the JSON report (``'-'``, stdout, is not a file)."""
    named: list[tuple[str, Path]] = []
    for out in outputs:
        out.check_formats()
        for role, path in out.named_paths():  # the label map --label each labels share: once
            if not (role == "--label-map" and out.label_maps and (role, path) in named):
                named.append((role, path))
    if json_path is not None and str(json_path) != "-":
        named.append(("--json", Path(json_path)))
    check_outputs(
        [p for _, p in named], roles=[role for role, _ in named], inputs=inputs, force=force
    )


@dataclass
class Job:
    """One reconstruction, described.

    Attributes
    ----------
    stack : SliceStack
        The slices as read (pixels). :func:`solve_job` puts the mask stack in its place
        once segmented, so the pixels (4 or 8 bytes each) are let go unless the caller
        keeps them.
    params : SolverParameters
    segmentation : Segmentation
        Images -> masks (threshold, label, invert).
    method : str
        ``'fch'`` or a baseline (:data:`fracrecon.pipeline.METHODS`).
    crop_margin : float or None
        See :func:`fracrecon.pipeline.reconstruct`.
    memory_limit : int or 'available' or None
        Bytes the job may use; ``'available'``: what the machine has now; None: no check.
    outputs : Outputs
    label : int, optional
        The label of ``--label each`` this job meshes (for its report).
    smooth : int
        Taubin smoothing passes of the mesh (:func:`fracrecon.mesh.smooth_mesh`); 0: none.
    min_volume : float
        Bodies of the mesh smaller than this (mm^3) are left out
        (:func:`fracrecon.mesh.settle_mesh`); 0: none.
    mesh_field : {'phase', 'distance', 'anchored'}
        What is meshed (:meth:`fracrecon.pipeline.Reconstruction.to_mesh`): the phase,
        every plane as a signed distance, or that held to the start
        (:mod:`fracrecon.redistance`); with ``'anchored'`` the solve keeps each gap's
        start for it (``reconstruct(keep_starts=True)``).
    space : {'LPS', 'RAS'}
        World frame of the mesh (and of the preview); a stack without one (plain images)
        is taken to be in it (:func:`fracrecon.mesh.in_space`).
    """

    stack: SliceStack
    params: SolverParameters = field(default_factory=SolverParameters)
    segmentation: Segmentation = field(default_factory=Segmentation)
    method: str = "fch"
    crop_margin: float | None = DEFAULT_CROP_MARGIN
    memory_limit: int | str | None = "available"
    outputs: Outputs = field(default_factory=Outputs)
    label: int | None = None
    smooth: int = 0
    mesh_field: str = "phase"
    space: str = DEFAULT_SPACE
    min_volume: float = 0.0

    def __post_init__(self) -> None:  # before any work: to_mesh would refuse it after the solve
        check_mesh_field(self.mesh_field)
        check_min_volume(self.min_volume)


@dataclass(frozen=True)
class Solved:
    """A job whose gaps are solved, not yet meshed or written."""

    job: Job
    reconstruction: Reconstruction
    masks: SegmentResult
    wall_time: float


@dataclass(frozen=True)
class Finished:
    """A finished job: its reconstruction, mesh, the mesh's figures and its report entry."""

    reconstruction: Reconstruction
    mesh: trimesh.Trimesh
    summary: MeshSummary
    record: dict


def solve_job(
    job: Job, *, jobs: int = 1, executor=None, progress: Progress | None = None
) -> Solved:
    """Segment ``job.stack`` and reconstruct every gap; nothing is written.

    ``jobs``, ``executor`` and ``progress`` go to :func:`fracrecon.pipeline.reconstruct`.
    """
    started = time.perf_counter()
    job.stack = in_space(job.stack, job.space)  # plain images: in the frame asked for
    masks, segmented = segment_to_mask_stack(job.stack, job.segmentation)
    job.stack = masks  # the pixels are let go: one byte a pixel while solving and meshing
    _warn_of_gaps_in_the_drawing(segmented.empty_slices, len(masks))
    rec = reconstruct(
        masks,
        job.params,
        method=job.method,
        crop_margin=job.crop_margin,
        jobs=jobs,
        progress=progress,
        memory_limit=job.memory_limit,
        memory_held=(resident_memory() or 0) if isinstance(job.memory_limit, int) else 0,
        executor=executor,
        keep_starts=job.mesh_field == "anchored",  # the mesh is held to them: not again
    )
    return Solved(job, rec, segmented, time.perf_counter() - started)


def _warn_of_gaps_in_the_drawing(empty: Sequence[int], count: int) -> None:
    """A warning when many slices inside the shape are empty: a label map drawn on every
    few slices, read as empty slices between, gives slabs instead of one solid."""
    held = sorted(set(range(count)) - set(empty))
    if len(held) < 2:
        return
    inside = [k for k in empty if held[0] < k < held[-1]]
    between = held[-1] - held[0] - 1
    if len(inside) >= 2 and 3 * len(inside) >= between:
        logger.warning(
            "%d of the %d slices between the first and last that hold the shape are empty, "
            "so the mesh is slabs, not one solid; if the label map was drawn on every few "
            "slices, fill it first with 'fracrecon fill' and run on the filled map",
            len(inside),
            between,
        )


def finish_job(solved: Solved) -> Finished:
    """Mesh a solved job and write every output it asks for, all or none."""
    rec, job = solved.reconstruction, solved.job
    out = job.outputs
    # the label maps are the inside of the very field the mesh is made of: one shape
    field = rec.mesh_volume(job.mesh_field)
    mesh = rec.to_mesh(space=job.space, field=job.mesh_field, volume=field)
    mesh = smooth_mesh(mesh, job.smooth)
    mesh = settle_mesh(mesh, min_volume=job.min_volume)
    summary = summarize(mesh)
    if not summary.watertight:
        name = "the mesh" if out.mesh is None else repr(str(out.mesh))
        logger.warning(
            "%s is NOT watertight as written: some edges are not shared by exactly two "
            "faces (it has holes or pinches); tools that need a closed surface may refuse it",
            name,
        )
    with output_transaction():
        if out.mesh is not None:
            write_mesh(mesh, out.mesh)
        if out.volume is not None:
            write_volume(
                out.volume, rec.window_phase, rec.plane_positions, rec.stack, offset=rec.offset
            )
        if out.label_maps is not None:
            out.label_maps.add(solved, field)  # the last label writes the map of them all
        elif out.label_map is not None:
            value = label_value(solved.masks)
            write_volume(
                out.label_map,
                field,
                rec.plane_positions,
                rec.stack,
                offset=rec.offset,
                label_map=True,
                label_value=value,
                segments=_identities(rec.stack, solved.masks),
            )
        if out.preview is not None:
            options = out.view.render_options()
            render_reconstruction(
                rec, out.preview, mesh=mesh, contours=out.view.contours, **options
            )
    return Finished(rec, mesh, summary, result_report(solved, summary))


def run_job(
    job: Job,
    *,
    jobs: int = 1,
    executor=None,
    progress: Progress | None = None,
    after_solve: Callable[[], None] | None = None,
) -> Finished:
    """Do one whole job: :func:`finish_job` of :func:`solve_job`; ``after_solve()``, when
    given, is called between the two (the command lets its gap workers go there, before
    the meshing)."""
    solved = solve_job(job, jobs=jobs, executor=executor, progress=progress)
    if after_solve is not None:
        after_solve()
    return finish_job(solved)


# ---- label maps ---------------------------------------------------------------------


def label_value(masks: SegmentResult) -> int:
    """The value a label map holds where the phase is > 0: the label's own (``--label N``,
    a segment name's, each label of ``--label each``); 1 for ``--label any`` or a
    threshold."""
    used = masks.label_used
    return used if isinstance(used, int) and not isinstance(used, bool) else 1


def _identities(stack: SliceStack, masks: SegmentResult) -> dict[int, dict[str, str]]:
    """The segment identities a ``.seg.nrrd`` label map keeps
    (:func:`fracrecon.io.nrrd.segment_identities`): those of the input's segments, when
    the label is one of its label values (not ``any``, not a threshold)."""
    if label_value(masks) != masks.label_used:
        return {}
    return segment_identities(stack.header_info)


class LabelMaps:
    """The one label map of ``--label each``: every label's value in one file.

    Each label's reconstruction is added as its job finishes (:func:`finish_job`); a
    voxel takes the label whose field (the one its mesh is made of, ``--mesh-field``) is
    largest there, of those whose field is > 0
    (a tie: the smaller label value). The planes are those of the reconstructions (the
    same for every label of one stack), held as the largest phase (float32) and its
    label: 5 bytes a voxel (uint8 labels; 6 for uint16) of the whole slices. When the
    last label is added the file is written (in that job's output transaction), by
    suffix, as :func:`fracrecon.io.write_volume` writes a label map; a ``.seg.nrrd``
    holds one segment per label, each with its input segment's identity where the
    input is a 3D Slicer segmentation.

    Parameters
    ----------
    path : path-like
        The label map.
    labels : sequence of int
        The label values that will be added.
    """

    def __init__(self, path: str | os.PathLike, labels: Sequence[int]) -> None:
        self.path = Path(path)
        self.labels = tuple(int(v) for v in labels)
        self.dtype = label_dtype([0, *self.labels])  # before any work: values that fit
        self._added: set[int] = set()
        self._best: np.ndarray | None = None
        self._label: np.ndarray | None = None
        self._positions: np.ndarray | None = None
        self._stack: SliceStack | None = None

    def add(self, solved: Solved, field: np.ndarray | None = None) -> Path | None:
        """Add one label's reconstruction; the written file once every label is in.

        ``field``: the reconstruction's mesh field
        (:meth:`fracrecon.pipeline.Reconstruction.mesh_volume`), compared in place of its
        phase, so that each label's voxels are the inside of its mesh's field."""
        rec, value = solved.reconstruction, label_value(solved.masks)
        field = rec.window_phase if field is None else field
        if self._positions is None:
            shape = (rec.window_phase.shape[0], *rec.stack.shape[1:])
            self._best, self._label = np.zeros(shape, np.float32), np.zeros(shape, self.dtype)
            self._positions, self._stack = rec.plane_positions, rec.stack
        elif rec.plane_positions.shape != self._positions.shape or not np.allclose(
            rec.plane_positions, self._positions
        ):
            raise ParameterError(
                f"label {value} was reconstructed on other planes than label "
                f"{min(self._added)}; the labels of one label map need the same --nh"
            )
        y0, y1, x0, x1 = rec.window
        for k, phase in enumerate(field):  # a plane at a time: no full temporaries
            best, label = self._best[k, y0:y1, x0:x1], self._label[k, y0:y1, x0:x1]
            wins = (phase > best) | ((phase == best) & (phase > 0) & (value < label))
            best[wins], label[wins] = phase[wins], value
        self._added.add(value)
        return self.write() if self._added >= set(self.labels) else None

    def write(self) -> Path:
        """Write the label map of the labels added so far."""
        if self._positions is None or self._stack is None:
            raise ParameterError(f"no label was added to the label map {str(self.path)!r}")
        return write_volume(
            self.path,
            self._label,
            self._positions,
            self._stack,
            fill=0,
            label_map=True,
            label_value=None,
            segments=segment_identities(self._stack.header_info),
        )


# ---- reports ------------------------------------------------------------------------


def result_report(solved: Solved, summary: MeshSummary) -> dict:
    """One entry of the report's ``results``: method, segmentation, gaps, mesh figures."""
    rec, job, masks = solved.reconstruction, solved.job, solved.masks
    out = job.outputs
    return {
        "label": job.label,
        "method": rec.method,
        "window": list(rec.window),
        "output": None if out.mesh is None else str(out.mesh),
        "volume": None if out.volume is None else str(out.volume),
        "preview": None if out.preview is None else str(out.preview),
        "label_map": None if out.label_map is None else str(out.label_map),
        "segment_name": masks.segment_name,
        "segmentation": {
            "threshold_used": masks.threshold_used,
            "label_used": masks.label_used,
            "invert": job.segmentation.invert,
            "foreground_fraction": masks.foreground_fraction,
            "empty_slices": list(masks.empty_slices),
        },
        "smooth": job.smooth,
        "min_volume": job.min_volume,
        "mesh_field": job.mesh_field,
        "space": job.space,
        "converged": rec.converged,
        "wall_time": solved.wall_time,
        "start": None if rec.start_choice is None else rec.start_choice.to_dict(),
        "gaps": rec.gap_records(),
        "mesh": summary.to_dict(),
    }


def run_report(
    inputs: Sequence, stack: SliceStack, params: SolverParameters, results: list[dict]
) -> dict:
    """The whole report of ``fracrecon run --json``: inputs, slices, parameters, results."""
    return {
        **report_header("run"),
        "inputs": [str(p) for p in inputs],
        "slices": len(stack),
        "slice_positions": stack.positions.tolist(),
        "frame": stack.frame,
        "space": results[0]["space"] if results else DEFAULT_SPACE,
        "parameters": params.to_dict(),
        "converged": all(r["converged"] for r in results),
        "results": results,
    }


def write_json(report: dict, path: str | os.PathLike) -> None:
    """Write ``report`` as indented JSON to ``path``, atomically."""
    write_text(path, json.dumps(report, indent=2) + "\n")


def gap_line(record: dict) -> str:
    """One line of text for one gap record of :meth:`Reconstruction.gap_records`."""
    if record["stopped_by"] in ("direct", "constant"):
        how = "filled directly" if record["stopped_by"] == "direct" else "constant, not solved"
        return (
            f"gap {record['gap']} ({record['bottom']} -> {record['top']}): {how}, thinnest "
            f"plane {record['min_cross_section']} cells, {record['wall_time']:.2f} s"
        )
    state = "converged" if record["converged"] else "hit the iteration cap"
    if record["stopped_by"] == "flow_time":
        state = "ran its flow time"
    elif record["stopped_by"] == "start":
        state = "kept its start"
    return (
        f"gap {record['gap']} ({record['bottom']} -> {record['top']}): "
        f"{record['iterations']} iterations, {state} (stopped by {record['stopped_by']}), "
        f"last update {record['final_update']:.2e}, thinnest plane {record['min_cross_section']} "
        f"cells, {record['wall_time']:.2f} s"
    )


def mesh_line(path: str | os.PathLike, m: dict) -> str:
    """One line of text for a mesh's figures (:meth:`MeshSummary.to_dict`)."""
    body = "body" if m["bodies"] == 1 else "bodies"
    dropped = m.get("dropped_bodies", 0)
    left_out = (
        f" ({dropped} under the minimum volume left out, {m['dropped_volume']:.3g} mm^3)"
        if dropped
        else ""
    )
    return (
        f"mesh {path}: {m['vertices']} vertices, {m['faces']} faces, "
        f"{'watertight' if m['watertight'] else 'NOT watertight'}, volume {m['volume']:.6g} mm^3, "
        f"area {m['area']:.6g} mm^2, {m['bodies']} {body}{left_out}"
    )


def check_min_volume(value: float) -> float:
    """``value`` when it is a finite number of mm^3 >= 0, else a ParameterError."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not (math.isfinite(value) and value >= 0)
    ):
        raise ParameterError(f"min_volume must be a number of mm^3 >= 0, got {value!r}")
    return float(value)


def preview_line(path: str | os.PathLike, view: View, m: MeshSummary) -> str:
    """One line of text for a written preview picture."""
    body = "body" if m.bodies == 1 else "bodies"
    return (
        f"preview {path}: {view.width}x{view.height} px of a mesh with {m.faces} faces, "
        f"{m.bodies} {body}, volume {m.volume:.6g} mm^3"
    )
