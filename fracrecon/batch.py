"""Many reconstructions in one call: a job list, resumable runs and a summary.

A batch is a list of :class:`BatchJob` (one input each: a DICOM series folder, a NIfTI
file, or image files) built by :func:`jobs_from_manifest` from a CSV manifest or by
:func:`jobs_from_inputs` from paths and glob patterns. :func:`run_batch` runs them one
after the other, each with :func:`fracrecon.pipeline.reconstruct` (its gaps on a
process pool of ``jobs`` workers), and writes for each job ``NAME.stl`` (or the chosen
mesh suffix), optionally ``NAME.nii.gz``, and ``NAME.json`` (the report of
``fracrecon run --json`` plus the job's parameters) under the output folder, plus the
summaries ``batch.json`` and ``batch.csv``.

A job whose outputs exist and whose recorded parameters equal the new ones is skipped
(unless ``force``); a job that fails is recorded with its error message and the next
job runs. Each job's files are renamed into place only when the whole job succeeded;
its ``NAME.json``, written last, records each file's size and SHA-256, and a resumed
batch redoes a job whose files no longer match (cut short, or changed since).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import glob
import hashlib
import io
import json
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from .errors import FracreconError, InputError, OutputError, ParameterError
from .io import read_stack
from .io.atomic import check_writable_folder, full_suffix, output_transaction, write_text
from .io.nrrd import segment_layer
from .job import (
    Job,
    Outputs,
    Solved,
    check_job_outputs,
    check_outputs,
    finish_job,
    run_report,
    solve_job,
    symlink_loop,
    write_json,
)
from .mesh import DEFAULT_SPACE, MESH_FORMAT_NAMES, check_space
from .pipeline import DEFAULT_CROP_MARGIN, METHODS, resolve_steps
from .pool import gap_pool
from .redistance import check_mesh_field
from .reports import report_header
from .segment import Segmentation
from .solver import SolverParameters

logger = logging.getLogger(__name__)

SUMMARY_NAMES = ("batch.json", "batch.csv")
MANIFEST_COLUMNS = ("input", "output", "threshold", "label", "s", "nh", "method")
SUMMARY_COLUMNS = ("name", "input", "status", "error", "iterations", "wall_time")

#: Progress callback: ``progress(index, count, name, status)`` with ``status`` one of
#: ``'running'``, ``'ok'``, ``'failed'``, ``'skipped'``.
BatchProgress = Callable[[int, int, str, str], None]


# ---- job lists ----------------------------------------------------------------------


@dataclass(frozen=True)
class BatchJob:
    """One reconstruction of a batch.

    Attributes
    ----------
    name : str
        Output base name: ``NAME.stl``, ``NAME.json`` (and ``NAME.nii.gz``) in the folder.
    inputs : tuple of Path
        What :func:`fracrecon.io.read_stack` reads: one folder, one NIfTI file, or files.
    overrides : dict
        Manifest values (strings) replacing the batch defaults for this job: any of
        ``threshold``, ``label``, ``s``, ``nh``, ``method``.
    manifest : Path, optional
        The manifest the job was read from: an input too, never written over.
    """

    name: str
    inputs: tuple[Path, ...]
    overrides: dict = field(default_factory=dict)
    manifest: Path | None = None


def default_name(path: str | os.PathLike) -> str:
    """An output base name from an input path: the file name less its suffix."""
    p = Path(path)
    suffix = full_suffix(p) if p.suffix else ""
    stem = p.name[: len(p.name) - len(suffix)] if suffix else p.name
    return stem or "job"


def _check_names(jobs: list[BatchJob]) -> list[BatchJob]:
    seen: dict[str, BatchJob] = {}
    for job in jobs:
        if not job.name or "/" in job.name or job.name in (".", ".."):
            raise InputError(f"output name {job.name!r} is not a plain file name")
        if job.name == "batch":
            raise InputError("output name 'batch' is taken by the summary; choose another")
        if job.name in seen:
            raise InputError(
                f"two jobs write {job.name!r} ({seen[job.name].inputs[0]} and "
                f"{job.inputs[0]}); give distinct names in the manifest's output column"
            )
        seen[job.name] = job
    if not jobs:
        raise InputError("no jobs: the manifest has no rows or the patterns match nothing")
    return jobs


def jobs_from_manifest(path: str | os.PathLike) -> list[BatchJob]:
    """Read a CSV manifest: one row per job.

    Parameters
    ----------
    path : path-like
        A CSV file with a header row. Column ``input`` is required: a series folder,
        a NIfTI file or an image file; relative paths are resolved against the
        manifest's folder. Optional columns: ``output`` (the base name, default from
        the input's name) and the per-row overrides ``threshold``, ``label``, ``s``,
        ``nh``, ``method`` (an empty cell keeps the batch default).

    Returns
    -------
    list of BatchJob

    Raises
    ------
    InputError
        The file is missing, unreadable or not UTF-8, lacks the ``input`` column, has an
        unknown or repeated column, a row has more cells than the header, or two rows
        write the same name.
    """
    manifest = Path(path)
    try:
        return _check_names(_manifest_jobs(manifest))
    except csv.Error as exc:
        raise InputError(f"manifest {str(manifest)!r} is not a CSV file: {exc}") from None


def _manifest_jobs(manifest: Path) -> list[BatchJob]:
    reader = csv.reader(io.StringIO(_manifest_text(manifest)))
    columns = _manifest_columns(manifest, next(reader, []))
    jobs = []
    for cells in reader:
        if len(cells) > len(columns) and any(c.strip() for c in cells[len(columns) :]):
            raise InputError(
                f"manifest {str(manifest)!r} line {reader.line_num}: {len(cells)} cells for "
                f"{len(columns)} columns ({', '.join(columns)}); remove the extra cells, or "
                "quote a cell that holds a comma"
            )
        row = {k: (v or "").strip() for k, v in zip(columns, cells, strict=False)}
        if not any(row.values()):
            continue
        if not row.get("input"):
            raise InputError(f"manifest {str(manifest)!r} line {reader.line_num}: empty input")
        source = Path(row["input"])
        if not source.is_absolute():
            source = manifest.parent / source
        overrides = {k: row[k] for k in MANIFEST_COLUMNS[2:] if row.get(k)}
        name = row.get("output") or default_name(source)
        jobs.append(BatchJob(name, (source,), overrides, manifest))
    return jobs


def _manifest_text(manifest: Path) -> str:
    """The manifest's text: UTF-8 (with or without a byte-order mark), else an error.

    Other encodings are refused, not guessed: a Latin-1 or cp1252 file decodes to
    something under any 8-bit codec, so a guess could read another file name.
    """
    try:
        data = manifest.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read manifest {str(manifest)!r}: {exc.strerror}") from exc
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(
            f"manifest {str(manifest)!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} on "
            f"line {line}); save it as UTF-8 (in a spreadsheet: CSV UTF-8) and run again"
        ) from None


def _manifest_columns(manifest: Path, header: list[str]) -> list[str]:
    """The header's column names, checked: ``input`` present, none unknown or repeated."""
    columns = [c.strip() for c in header]
    if "input" not in columns:
        raise InputError(
            f"manifest {str(manifest)!r} has no 'input' column; the header row needs "
            f"input and may have {', '.join(MANIFEST_COLUMNS[1:])}"
        )
    unknown = [c for c in columns if c not in MANIFEST_COLUMNS]
    if unknown:
        raise InputError(
            f"manifest {str(manifest)!r}: unknown column {unknown[0]!r}; the columns are "
            f"{', '.join(MANIFEST_COLUMNS)}"
        )
    for k, column in enumerate(columns):
        if column in columns[:k]:
            raise InputError(
                f"manifest {str(manifest)!r}: column {column!r} is in the header twice "
                f"(columns {columns.index(column) + 1} and {k + 1}); keep one"
            )
    return columns


def jobs_from_inputs(inputs: Sequence[str | os.PathLike]) -> list[BatchJob]:
    """One job per series folder or NIfTI file; glob patterns are expanded (sorted).

    Raises
    ------
    InputError
        A pattern matches nothing, or two inputs give the same name.
    """
    jobs = []
    for item in inputs:
        text = str(item)
        if glob.has_magic(text):
            matches = sorted(glob.glob(text))
            if not matches:
                raise InputError(f"pattern {text!r} matches no file or folder")
        else:
            matches = [text]
        jobs.extend(BatchJob(default_name(m), (Path(m),)) for m in matches)
    return _check_names(jobs)


def load_jobs(inputs: Sequence[str | os.PathLike]) -> list[BatchJob]:
    """A manifest (one ``.csv`` argument) or inputs and patterns, as jobs."""
    if len(inputs) == 1 and str(inputs[0]).lower().endswith(".csv"):
        return jobs_from_manifest(inputs[0])
    return jobs_from_inputs(inputs)


# ---- running ------------------------------------------------------------------------


@dataclass(frozen=True)
class BatchOptions:
    """Defaults for every job of a batch (manifest columns override some per job)."""

    params: SolverParameters = field(default_factory=SolverParameters)
    threshold: float | str = "otsu"
    invert: bool = False
    label: int | str | None = None
    method: str = "fch"
    axis: int = 2
    crop_margin: float | None = DEFAULT_CROP_MARGIN
    mesh_format: str = "stl"
    volume: bool = False
    smooth: int = 0
    mesh_field: str = "phase"
    auto_nh: bool = False
    space: str = DEFAULT_SPACE
    min_volume: float = 0.0

    def __post_init__(self) -> None:
        check_space(self.space)
        check_mesh_field(self.mesh_field)
        if self.mesh_format not in MESH_FORMAT_NAMES:
            raise ParameterError(
                f"mesh_format {self.mesh_format!r}: choose one of {', '.join(MESH_FORMAT_NAMES)}"
            )
        if self.method not in METHODS:
            raise ParameterError(f"method {self.method!r}: choose one of {', '.join(METHODS)}")


@dataclass(frozen=True)
class JobResult:
    """What happened to one job: status ``'ok'``, ``'failed'`` or ``'skipped'``; in the
    summary of an interrupted batch also ``'interrupted'`` (the job that was running) and
    ``'pending'`` (jobs not started)."""

    name: str
    input: str
    status: str
    error: str = ""
    iterations: int | None = None
    wall_time: float = 0.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class BatchResult:
    """Every job's result, in job order."""

    jobs: list[JobResult]

    @property
    def failed(self) -> list[JobResult]:
        return [j for j in self.jobs if j.status == "failed"]

    def counts(self) -> dict[str, int]:
        """Jobs per status: ``ok``, ``skipped``, ``failed`` always, and ``interrupted`` and
        ``pending`` when a batch was stopped."""
        statuses = ["ok", "skipped", "failed"]
        statuses += [s for s in ("interrupted", "pending") if any(j.status == s for j in self.jobs)]
        return {s: sum(j.status == s for j in self.jobs) for s in statuses}


def _parse_override(key: str, value: str):
    try:
        if key == "s":
            return float(value)
        if key == "nh":
            return int(value)
    except ValueError:
        raise ParameterError(f"{key} {value!r} in the manifest is not a number") from None
    if key == "threshold":
        if value.lower() == "otsu":
            return "otsu"
        try:
            number = float(value)
        except ValueError:
            raise ParameterError(f"threshold {value!r} is not a number or 'otsu'") from None
        if not math.isfinite(number):
            raise ParameterError(f"threshold {value!r} is not a finite number")
        return number
    if key == "label":
        if value in ("any", "each"):  # each: refused by job_settings
            return value
        try:
            return int(value)
        except ValueError:
            return value  # a segment name, looked up in the job's .seg.nrrd
    return value  # method: checked by BatchOptions


def job_settings(job: BatchJob, options: BatchOptions) -> BatchOptions:
    """The options of one job: the batch defaults with the job's overrides applied.

    Raises
    ------
    ParameterError
        An override is not a valid value.
    """
    values = {k: _parse_override(k, v) for k, v in job.overrides.items()}
    params = options.params
    solver = {k: values.pop(k) for k in ("s", "nh") if k in values}
    if solver:
        params = dataclasses.replace(params, **solver)
    if "threshold" in values and "label" not in values:
        values["label"] = None  # a row's threshold replaces a default label
    elif "label" in values and "threshold" not in values:
        values["threshold"] = "otsu"
    if values.get("label") == "each" or options.label == "each":
        raise ParameterError("label 'each' is not supported by batch; give N or any")
    return dataclasses.replace(options, params=params, **values)


def _recorded_parameters(job: BatchJob, settings: BatchOptions) -> dict:
    """What decides a job's outputs, as plain JSON values (to compare with NAME.json)."""
    record = {
        "inputs": [os.path.abspath(p) for p in job.inputs],
        "parameters": settings.params.to_dict(),
        "threshold": settings.threshold,
        "invert": settings.invert,
        "label": settings.label,
        "method": settings.method,
        "axis": settings.axis,
        "crop_margin": settings.crop_margin,
        "format": settings.mesh_format,
        "volume": settings.volume,
        "space": settings.space,  # always: meshes of before declared no frame, redo them
    }
    if settings.smooth:  # recorded only when used: older batches' records stay equal
        record["smooth"] = settings.smooth
    if settings.mesh_field != "phase":
        record["mesh_field"] = settings.mesh_field
    if settings.min_volume:  # recorded only when used, as smooth
        record["min_volume"] = settings.min_volume
    if settings.auto_nh:
        record["nh"] = "auto"
    return json.loads(json.dumps(record))


def job_paths(name: str, outdir: Path, settings: BatchOptions) -> dict[str, Path]:
    """The files one job writes: ``mesh``, ``json`` and, with ``volume``, ``volume``."""
    paths = {"mesh": outdir / f"{name}.{settings.mesh_format}", "json": outdir / f"{name}.json"}
    if settings.volume:
        paths["volume"] = outdir / f"{name}.nii.gz"
    return paths


def _file_record(path: Path, size: int | None = None) -> dict:
    """``{'size', 'sha256'}`` of a written file (the hash only when its size is ``size``)."""
    found = path.stat().st_size
    if size is not None and found != size:
        return {"size": found, "sha256": None}
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return {"size": found, "sha256": digest.hexdigest()}


def _is_done(paths: dict[str, Path], recorded: dict) -> bool:
    """The job's report records these parameters, and its files are whole: each has the
    size and SHA-256 recorded when it was written (a truncated or replaced file is not)."""
    try:
        if not all(p.is_file() for p in paths.values()):
            return False
        report = json.loads(paths["json"].read_text())
        if not isinstance(report, dict) or report.get("batch") != recorded:
            return False
        files = report.get("files")
        if not isinstance(files, dict) or set(files) != set(paths) - {"json"}:
            return False  # written before files were recorded, or another set of files
        return all(
            isinstance(files[k], dict) and _file_record(paths[k], files[k].get("size")) == files[k]
            for k in files
        )
    except (OSError, ValueError):
        return False


def _iterations(report: dict) -> int:
    return sum(g.get("iterations", 0) for r in report["results"] for g in r["gaps"])


def _solve_job(job: BatchJob, settings: BatchOptions, paths: dict, *, memory_limit, **kw) -> Solved:
    """Check the outputs, read, segment and reconstruct one job; nothing is written."""
    outputs = Outputs(mesh=paths["mesh"], volume=paths.get("volume"))
    # the job's files are replaced when it is (re)done; none may be one of its inputs
    check_job_outputs([outputs], json_path=paths["json"], inputs=job.inputs, force=True)
    params = settings.params
    stack = read_stack(
        job.inputs,
        axis=settings.axis,
        default_slice_spacing=float(params.nh),
        memory_limit=memory_limit if isinstance(memory_limit, int) else None,  # --max-memory
        volume_index=segment_layer(job.inputs, settings.label),  # a segment name's layer
    )
    params = resolve_steps(params, stack, auto=settings.auto_nh and "nh" not in job.overrides)
    description = Job(
        stack,
        params=params,
        segmentation=Segmentation.of_label(
            settings.label, threshold=settings.threshold, invert=settings.invert
        ),
        method=settings.method,
        crop_margin=settings.crop_margin,
        memory_limit=memory_limit,
        outputs=outputs,
        smooth=settings.smooth,
        mesh_field=settings.mesh_field,
        space=settings.space,
        min_volume=settings.min_volume,
    )
    del stack  # the job holds the pixels until they are segmented, then only the masks
    return solve_job(description, **kw)


def _finish_job(job: BatchJob, paths: dict, recorded: dict, solved: Solved) -> dict:
    """Mesh one solved job and write its files (all or none), then its report.

    The report, written last, records each file's size and SHA-256, so that a resumed
    batch redoes a job whose files were cut short or changed since."""
    with output_transaction():
        result = finish_job(solved)
    report = run_report(job.inputs, solved.reconstruction.stack, solved.job.params, [result.record])
    report["batch"] = recorded
    report["files"] = {k: _file_record(p) for k, p in paths.items() if k != "json"}
    write_json(report, paths["json"])
    return report


class _InThisThread(Executor):
    """Runs each submitted call at once, in this thread (a batch without a pool)."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # kept for the caller, as a pool's future keeps it
            future.set_exception(exc)
        return future


def _since(start: float) -> float:
    return round(time.perf_counter() - start, 3)


def _error_message(exc: BaseException) -> str:
    """One line for a failed job."""
    message = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in message:
        message = f"{exc.filename}: {message}"
    elif not isinstance(exc, (FracreconError, OSError)):
        message = f"{type(exc).__name__}: {message}"
    return message


def make_output_folder(outdir: str | os.PathLike) -> Path:
    """The batch's output folder, made (one level) when missing and its parent takes it.

    Raises
    ------
    OutputError
        ``outdir`` is a file, or its parent is missing or takes no new folder.
    """
    folder = Path(outdir)
    if folder.is_dir():
        return folder
    _check_not_a_file(folder)
    check_writable_folder(folder)
    try:
        folder.mkdir(exist_ok=True)
    except FileExistsError:  # made meanwhile, as a file
        _check_not_a_file(folder)
    except OSError as exc:
        raise OutputError(f"cannot make output folder {str(folder)!r}: {exc.strerror}") from exc
    return folder


def _check_not_a_file(folder: Path) -> None:
    loop = symlink_loop(folder)
    if loop is not None:
        where = "is" if loop == folder else f"passes through {str(loop)!r}, which is"
        raise OutputError(
            f"output folder {str(folder)!r} {where} a symbolic link loop (a link that leads "
            "back to itself, never to a folder); fix or remove the link, or give -o another "
            "folder"
        )
    if os.path.lexists(folder) and not folder.is_dir():
        raise OutputError(
            f"output folder {str(folder)!r} is a file, not a folder; give -o a folder "
            "(made if missing) for the jobs' outputs"
        )


def counts_line(result: BatchResult, outdir: str | os.PathLike) -> str:
    """One line of text: jobs done, skipped and failed, and where the summary is."""
    c = result.counts()
    return (
        f"{c['ok']} done, {c['skipped']} skipped, {c['failed']} failed; summary in "
        f"{Path(outdir) / 'batch.json'}"
    )


def write_summary(result: BatchResult, outdir: Path) -> None:
    """Write ``batch.json`` and ``batch.csv`` in ``outdir`` (atomically)."""
    rows = [j.to_dict() for j in result.jobs]
    summary = {**report_header("batch"), "counts": result.counts(), "jobs": rows}
    write_json(summary, outdir / "batch.json")
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_text(outdir / "batch.csv", buffer.getvalue())


def run_batch(
    jobs: Sequence[BatchJob],
    outdir: str | os.PathLike,
    options: BatchOptions | None = None,
    *,
    force: bool = False,
    n_jobs: int = 1,
    memory_limit: int | str | None = None,
    progress: BatchProgress | None = None,
    executor=None,
) -> BatchResult:
    """Run every job, skipping finished ones, and write the summaries.

    Each job places its own files (then records their sizes and hashes), so do not call
    this inside :func:`fracrecon.io.atomic.output_transaction`.

    Parameters
    ----------
    jobs : sequence of BatchJob
    outdir : path-like
        An existing, writable folder.
    options : BatchOptions, optional
        Defaults for every job.
    force : bool
        Redo jobs whose outputs and recorded parameters already match.
    n_jobs : int
        Gaps of one job solved at once in worker processes (or in flight on ``executor``).
    executor : concurrent.futures.Executor, optional
        Where the gaps run instead of a local pool, e.g. a Dask cluster's
        ``Client.get_executor()`` (see :func:`fracrecon.pipeline.reconstruct`).
    memory_limit : int or {'available'} or None
        Passed to :func:`fracrecon.pipeline.reconstruct`.
    progress : callable, optional
        ``progress(index, count, name, status)``, called before and after each job.

    Returns
    -------
    BatchResult
        A failed job carries its one-line error message; the others still ran.

    Raises
    ------
    OutputError
        ``outdir`` is not a writable folder, a summary would replace an input (a
        manifest named ``batch.csv`` there), or the summaries cannot be written.
    """
    options = options or BatchOptions()
    folder = _check_batch_folder(Path(outdir), jobs)
    ledger = _Ledger(len(jobs), progress)
    with contextlib.ExitStack() as keep:
        if executor is None and n_jobs > 1:
            # one pool for the whole batch: workers start once, not once per job
            executor = keep.enter_context(gap_pool(n_jobs))
        # with a pool, a job's meshing and writing (in one thread) overlaps the next
        # job's gaps (in the pool), so the pool does not idle while the parent meshes;
        # without one, the same path finishes each job in this thread at once
        finisher: Executor = _InThisThread()
        if executor is not None:
            finisher = keep.enter_context(
                ThreadPoolExecutor(max_workers=1, thread_name_prefix="fracrecon-finish")
            )
        solve = {"jobs": n_jobs, "executor": executor, "memory_limit": memory_limit}
        try:
            for index, job in enumerate(jobs):
                ledger.running(index, job)
                start = time.perf_counter()
                try:
                    settings = job_settings(job, options)
                    paths = job_paths(job.name, folder, settings)
                    recorded = _recorded_parameters(job, settings)
                    skipped = None if force else _skipped(job, paths, recorded)
                    if skipped is None:
                        solved = _solve_job(job, settings, paths, **solve)
                        ledger.settle()  # the previous job's files first
                        future = finisher.submit(_finish_job, job, paths, recorded, solved)
                        ledger.finishing(index, job, start, future)
                        continue
                except Exception as exc:  # one failing job never stops the others
                    ledger.settle()
                    ledger.record(index, job, ledger.failed(job, start, exc))
                    continue
                ledger.settle()
                ledger.record(index, job, skipped)
            ledger.settle()
        except BaseException:
            # interrupted (Ctrl-C, SIGTERM): the summary says what finished, which job
            # was cut short and which did not start; then the interrupt goes on
            with contextlib.suppress(BaseException):
                ledger.settle()  # a job being written completes (its files are whole)
            ledger.stopped(jobs)
            with contextlib.suppress(Exception):
                write_summary(BatchResult(ledger.results), folder)
            raise
    batch = BatchResult(ledger.results)
    write_summary(batch, folder)
    return batch


def _check_batch_folder(folder: Path, jobs: Sequence[BatchJob]) -> Path:
    """``folder`` exists, and its summaries may be written: replaced on every run, but
    never a manifest, an input, a link or a special file."""
    _check_not_a_file(folder)
    if not folder.is_dir():
        raise OutputError(f"output folder {str(folder)!r} does not exist; create it first")
    sources = {p for job in jobs for p in (*job.inputs, job.manifest) if p is not None}
    files = sorted(p for p in sources if not os.path.isdir(p))
    check_outputs([folder / name for name in SUMMARY_NAMES], inputs=files, force=True)
    return folder


def _source(job: BatchJob) -> str:
    return ";".join(str(p) for p in job.inputs)


def _skipped(job: BatchJob, paths: dict, recorded: dict) -> JobResult | None:
    """The 'skipped' result of a job done before with the same parameters, else None."""
    if not _is_done(paths, recorded):
        return None
    report = json.loads(paths["json"].read_text())
    return JobResult(job.name, _source(job), "skipped", iterations=_iterations(report))


class _Ledger:
    """The batch's results in job order, the job being finished, and the progress calls."""

    def __init__(self, count: int, progress: BatchProgress | None) -> None:
        self.count = count
        self.progress = progress
        self.results: list[JobResult] = []
        self.pending = None  # (index, job, start, future) of the job being finished

    def running(self, index: int, job: BatchJob) -> None:
        if self.progress is not None:
            self.progress(index, self.count, job.name, "running")

    def record(self, index: int, job: BatchJob, outcome: JobResult) -> None:
        self.results.append(outcome)
        if self.progress is not None:
            self.progress(index, self.count, job.name, outcome.status)

    def failed(self, job: BatchJob, start: float, exc: Exception) -> JobResult:
        message = _error_message(exc)
        logger.info("job %s failed: %s", job.name, message)
        return JobResult(job.name, _source(job), "failed", error=message, wall_time=_since(start))

    def finishing(self, index: int, job: BatchJob, start: float, future: Future) -> None:
        self.pending = (index, job, start, future)
        if future.done():  # finished in this thread: record it now
            self.settle()

    def settle(self) -> None:
        """Wait for the job being finished and record it (results stay in job order)."""
        if self.pending is None:
            return
        index, job, start, future = self.pending
        try:
            report = future.result()
        except Exception as exc:  # one failing job never stops the others
            outcome = self.failed(job, start, exc)
        else:
            outcome = JobResult(
                job.name,
                _source(job),
                "ok",
                iterations=_iterations(report),
                wall_time=_since(start),
            )
        self.pending = None
        self.record(index, job, outcome)

    def stopped(self, jobs: Sequence[BatchJob]) -> None:
        """An interrupted batch: the next job was cut short, the rest did not start."""
        for k, job in enumerate(jobs[len(self.results) :]):
            self.results.append(
                JobResult(job.name, _source(job), "interrupted" if k == 0 else "pending")
            )
