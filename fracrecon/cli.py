"""The ``fracrecon`` command line: a thin click layer over the library.

It parses options, builds the parameter objects (so bad values stop with exit code 2
before any work), calls the library, writes outputs and reports. A FracreconError
becomes one line on stderr and exit code 1.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import signal
import sys
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import click

from . import __version__
from .batch import result_report, run_report
from .errors import FracreconError, OutputError, ParameterError
from .io import read_stack, write_volume
from .io._common import check_spacing
from .io.atomic import atomic_output, check_writable_folder, full_suffix, output_transaction
from .mesh import check_mesh_path, phase_to_mesh, summarize, write_mesh
from .pipeline import (
    DEFAULT_CROP_MARGIN,
    METHODS,
    Reconstruction,
    reconstruct,
    segment_to_mask_stack,
)
from .preview import (
    DEFAULT_AZIM,
    DEFAULT_ELEV,
    DEFAULT_SIZE,
    check_preview_path,
    is_mesh_path,
    load_mesh,
    render_mesh,
    render_reconstruction,
)
from .segment import Segmentation, label_values
from .solver import INITS, PAPER_CELL, SolverParameters

logger = logging.getLogger("fracrecon")

VOLUME_SUFFIXES = (".nii", ".nii.gz")

# solver field -> command-line option, for messages
_OPTION_OF = {
    "s": "--s",
    "eps": "--eps",
    "dt": "--dt",
    "alpha": "--alpha",
    "nh": "--nh",
    "nz": "--nz",
    "tol": "--tol",
    "max_iter": "--max-iter",
    "cell": "--cell-size",
    "dtype": "--dtype",
    "init": "--init",
    "threshold": "--threshold",
    "label": "--label",
    "invert": "--invert",
    "spacing": "--spacing",
}


class _ProgressLine:
    """A one-line progress display on stderr over gaps and iterations."""

    def __init__(self, enabled: bool, max_iter: int) -> None:
        self.enabled = enabled
        self.max_iter = max_iter
        self.label = ""

    def __call__(self, gap: int, count: int, iteration: int, update: float) -> None:
        if not self.enabled:
            return
        width = 24
        done = int(width * (gap + min(iteration / self.max_iter, 1.0)) / count)
        bar = "#" * done + "-" * (width - done)
        click.echo(
            f"\r{self.label}gap {gap + 1}/{count} [{bar}] iteration {iteration} "
            f"update {update:.2e}   ",
            err=True,
            nl=False,
        )

    def close(self) -> None:
        if self.enabled:
            click.echo("\r" + " " * 79 + "\r", err=True, nl=False)


def _parse_threshold(value: str) -> float | str:
    if value.lower() == "otsu":
        return "otsu"
    try:
        number = float(value)
    except ValueError:
        raise click.BadParameter(
            f"{value!r} is not a number or 'otsu'", param_hint="'--threshold'"
        ) from None
    if not math.isfinite(number):
        raise click.BadParameter(f"{value!r} is not a finite number", param_hint="'--threshold'")
    return number


def _parse_label(value: str | None) -> int | str | None:
    if value is None or value in ("any", "each"):
        return value
    try:
        return int(value)
    except ValueError:
        raise click.BadParameter(
            f"{value!r} is not an integer, 'any' or 'each'", param_hint="'--label'"
        ) from None


def _threshold_and_label(
    threshold: str, label: str | None, *, each_refused: str | None = None
) -> tuple[float | str, int | str | None]:
    """``--threshold`` and ``--label`` parsed; they exclude each other. ``each_refused``:
    the message for ``--label each`` where a command takes one label only."""
    threshold_value = _parse_threshold(threshold)
    label_value = _parse_label(label)
    if label_value == "each" and each_refused is not None:
        raise click.BadParameter(each_refused, param_hint="'--label'")
    if label_value is not None and threshold != "otsu":
        raise click.UsageError("--label and --threshold exclude each other; give one")
    return threshold_value, label_value


class _ByteSize(click.ParamType):
    """A memory size: ``2G``, ``500M``, ``1.5GiB``, ``64000000`` (K, M, G, T: powers of 1024)."""

    name = "size"
    _UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}

    def convert(self, value, param, ctx) -> int:
        if isinstance(value, int):
            return value
        match = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kmgt]?)(i?b)?\s*", str(value), re.I)
        if match is None:
            self.fail(
                f"{value!r} is not a size such as 2G, 500M or 1.5GiB (K, M, G, T are powers "
                "of 1024)",
                param,
                ctx,
            )
        size = int(float(match[1]) * self._UNITS[match[2].lower()])
        if size < 1:
            self.fail(f"{value!r} must be a positive size, e.g. 2G", param, ctx)
        return size


def _usage_error(exc: ParameterError) -> click.BadParameter:
    field = str(exc).split(" ", 1)[0]
    return click.BadParameter(str(exc), param_hint=f"'{_OPTION_OF.get(field, field)}'")


def _labelled(path: Path, label: int | None) -> Path:
    if label is None:
        return path
    suffix = full_suffix(path)
    stem = path.name[: len(path.name) - len(suffix)] if suffix else path.name
    return path.with_name(f"{stem}_label-{label}{suffix}")


@dataclass
class _Job:
    label: int | None
    mesh_path: Path
    volume_path: Path | None
    preview_path: Path | None = None


def _check_outputs(jobs: list[_Job], json_path: str | None, force: bool) -> None:
    """Every output writable and not in the way, before any work."""
    paths = []
    for job in jobs:
        check_mesh_path(job.mesh_path)
        paths.append(job.mesh_path)
        if job.preview_path is not None:  # a .png, and matplotlib installed
            paths.append(check_preview_path(job.preview_path))
        if job.volume_path is not None:
            if full_suffix(job.volume_path) not in VOLUME_SUFFIXES:
                raise OutputError(
                    f"--volume {str(job.volume_path)!r}: use a .nii or .nii.gz file name"
                )
            paths.append(job.volume_path)
    if json_path not in (None, "-"):
        paths.append(Path(json_path))
    checked = set()
    for path in paths:
        if path.parent not in checked:  # exists, is a folder, takes a new file
            checked.add(check_writable_folder(path))
        if path.is_dir():
            raise OutputError(f"output {str(path)!r} is a folder; give a file name")
        if path.exists() and not force:
            raise OutputError(f"{str(path)!r} exists; pass --force to replace it")


def _gap_line(record: dict) -> str:
    if record["stopped_by"] in ("direct", "constant"):
        how = "filled directly" if record["stopped_by"] == "direct" else "constant, not solved"
        return (
            f"gap {record['gap']} ({record['bottom']} -> {record['top']}): {how}, thinnest "
            f"plane {record['min_cross_section']} cells, {record['wall_time']:.2f} s"
        )
    state = "converged" if record["converged"] else "hit the iteration cap"
    return (
        f"gap {record['gap']} ({record['bottom']} -> {record['top']}): "
        f"{record['iterations']} iterations, {state} (stopped by {record['stopped_by']}), "
        f"last update {record['final_update']:.2e}, thinnest plane {record['min_cross_section']} "
        f"cells, {record['wall_time']:.2f} s"
    )


def _mesh_line(path: Path, m: dict) -> str:
    body = "body" if m["bodies"] == 1 else "bodies"
    return (
        f"mesh {path}: {m['vertices']} vertices, {m['faces']} faces, "
        f"{'watertight' if m['watertight'] else 'NOT watertight'}, volume {m['volume']:.6g} mm^3, "
        f"area {m['area']:.6g} mm^2, {m['bodies']} {body}"
    )


def _run_one(
    stack, params, seg, job: _Job, progress: _ProgressLine, *, segmented=None, **options
) -> dict:
    """Reconstruct one job; ``options`` go to :func:`fracrecon.pipeline.reconstruct`.

    ``segmented``: the masks of ``seg``, already made (the stack may hold them instead
    of the pixels).
    """
    progress.label = "" if job.label is None else f"label {job.label}: "
    try:
        rec: Reconstruction = reconstruct(
            stack, params, segmentation=segmented or seg, progress=progress, **options
        )
    finally:
        progress.close()
    mesh = phase_to_mesh(rec.window_phase, rec.plane_positions, stack, offset=rec.offset)
    write_mesh(mesh, job.mesh_path)
    if job.volume_path is not None:
        write_volume(
            job.volume_path, rec.window_phase, rec.plane_positions, stack, offset=rec.offset
        )
    if job.preview_path is not None:
        render_reconstruction(rec, job.preview_path, mesh=mesh)
    return result_report(
        rec,
        mesh,
        seg,
        label=job.label,
        mesh_path=job.mesh_path,
        volume_path=job.volume_path,
        preview_path=job.preview_path,
    )


# Options several commands share, defined once: (decorator, ...) tuples applied in order.
_AXIS = click.option(
    "--axis",
    type=click.IntRange(0, 2),
    default=2,
    show_default=True,
    help="NIfTI voxel axis the slices are taken along.",
)
_JOBS = click.option(
    "--jobs",
    "n_jobs",
    type=click.IntRange(min=1),
    default=os.cpu_count() or 1,
    show_default="the number of cores",
    help="Gaps solved at once, in worker processes (results do not depend on it).",
)
_THRESHOLD = (
    click.option(
        "--threshold",
        default="otsu",
        show_default=True,
        metavar="VALUE|otsu",
        help="Inside is pixel > VALUE, in image units (HU for CT), or Otsu's level.",
    ),
    click.option("--invert", is_flag=True, help="The object is dark: swap inside and outside."),
)
_SOLVER = (
    click.option("--dt", type=float, default=0.1, show_default=True, help="Time step."),
    click.option(
        "--alpha",
        type=float,
        default=0.5,
        show_default=True,
        help="Weight of the slice data in the slice-plane reset, in [0, 1].",
    ),
    click.option(
        "--eps",
        type=float,
        default=None,
        help="Interface parameter in box units [default: the paper's 4h/(2 sqrt2 atanh 0.9)].",
    ),
    click.option(
        "--tol",
        type=float,
        default=1e-12,
        show_default=True,
        help="Tolerance of the paper's stopping test.",
    ),
    click.option(
        "--max-iter", type=int, default=20000, show_default=True, help="Iteration cap per gap."
    ),
)
_DTYPE = click.option(
    "--dtype",
    type=click.Choice(["float64", "float32"]),
    default="float64",
    show_default=True,
    help="Floating point type of the solve.",
)


_CROP = (
    click.option(
        "--crop-margin",
        type=click.FloatRange(min=0),
        default=DEFAULT_CROP_MARGIN,
        show_default=True,
        help="Solve each gap on its foreground's bounding box grown by this many interface widths.",
    ),
    click.option("--no-crop", is_flag=True, help="Solve every gap on the whole slice."),
)


def _options(*decorators):
    """Apply option decorators (or tuples of them) in the order given, top to bottom."""
    flat = []
    for d in decorators:
        flat.extend(d if isinstance(d, tuple) else (d,))

    def apply(f):
        for d in reversed(flat):
            f = d(f)
        return f

    return apply


@contextlib.contextmanager
def _scheduler_executor(address: str | None) -> Iterator[object]:
    """A Dask cluster's executor for ``--scheduler ADDRESS``, or None (local processes)."""
    if address is None:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise FracreconError(
            "--scheduler needs Dask distributed: pip install 'fracrecon[dask]'"
        ) from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError) as exc:
        raise FracreconError(f"cannot reach the Dask scheduler {address!r}: {exc}") from exc
    try:
        yield client.get_executor()
    finally:
        client.close()


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="fracrecon")
@click.option("--debug", is_flag=True, help="Show the Python traceback of an error.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """Rebuild 3D surfaces from slice stacks with a fractional Cahn-Hilliard equation."""
    ctx.obj = {"debug": debug}


@main.command(
    epilog="""\b
Examples:
  fracrecon run sample_slices/oblique_bottom.png sample_slices/oblique_top.png --s 0.5 -o out.stl
  fracrecon run ct_series_dir/ --threshold 200 -o bone.stl --volume bone.nii.gz
  fracrecon run mask.nii.gz --label 1 -o liver.obj --json report.json
"""
)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Mesh to write: .stl (binary), .obj or .ply.",
)
@click.option(
    "--volume",
    "volume",
    type=click.Path(path_type=Path),
    default=None,
    help="Also write the phase field (float32) as NIfTI (.nii or .nii.gz).",
)
@click.option(
    "--json",
    "json_path",
    default=None,
    metavar="PATH|-",
    help="Write the report as JSON to PATH, or to stdout with '-'.",
)
@click.option(
    "--preview",
    type=click.Path(path_type=Path),
    default=None,
    help="Also render the mesh with the slice contours to this PNG (needs fracrecon[plot]).",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="fch",
    show_default=True,
    help="How to fill the gaps: the fractional Cahn-Hilliard solve, or the nearest-slice and "
    "signed-distance (shape-based) baselines.",
)
@click.option(
    "--init",
    type=click.Choice(INITS),
    default="linear",
    show_default=True,
    help="Start of the fch iteration: the paper's linear blend of the slices, or the blend of "
    "their signed distance maps.",
)
@click.option(
    "--s",
    "s",
    type=float,
    default=0.5,
    show_default=True,
    help="Fractional order, 0 < s <= 1 (1: classic Cahn-Hilliard, smoothest, but it cuts "
    "shapes a few cells across; see docs/accuracy.md).",
)
@click.option(
    "--nh",
    type=int,
    default=10,
    show_default=True,
    help="Grid steps between two slices (nh - 1 solved planes per gap).",
)
@click.option(
    "--nz",
    type=int,
    default=None,
    help="Planes in the periodic z box, slab and dummy space "
    "[default: nh + 3 rounded up to a fast FFT size; 64 is the paper's box].",
)
@_options(_SOLVER)
@click.option(
    "--cell-size",
    type=float,
    default=PAPER_CELL,
    show_default="1/64",
    help="Side of a grid cell in box units (the paper's unit square has 64).",
)
@_options(_DTYPE, _THRESHOLD)
@click.option(
    "--label",
    default=None,
    metavar="N|any|each",
    help="Label map: voxels equal to N, any non-zero label, or each label separately "
    "(one mesh per label, NAME_label-N.EXT).",
)
@_AXIS
@click.option(
    "--volume-index", type=click.IntRange(min=0), default=None, help="Volume of a 4D NIfTI to use."
)
@click.option(
    "--spacing",
    type=float,
    nargs=3,
    default=None,
    metavar="DX DY DZ",
    help="Pixel and slice spacing in mm; overrides the header. Image files default to "
    "DX = DY = 1 and DZ = nh (cubic cells, as in the paper).",
)
@_JOBS
@_options(_CROP)
@click.option(
    "--nan-as-background",
    is_flag=True,
    help="Treat NaN and infinite pixels as background (with a warning) instead of refusing them.",
)
@click.option(
    "--max-memory",
    type=_ByteSize(),
    default=None,
    metavar="SIZE",
    help="Memory the run may use, e.g. 2G or 500M (powers of 1024) [default: what the machine "
    "has available]; a run estimated to need more stops before solving.",
)
@click.option("--force", is_flag=True, help="Replace existing output files.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar, no summary, only errors.")
@click.option("-v", "--verbose", is_flag=True, help="Log what is read and skipped.")
@click.pass_context
def run(
    ctx: click.Context,
    inputs,
    output,
    volume,
    json_path,
    preview,
    method,
    init,
    s,
    nh,
    nz,
    dt,
    alpha,
    eps,
    tol,
    max_iter,
    cell_size,
    dtype,
    threshold,
    invert,
    label,
    axis,
    volume_index,
    spacing,
    n_jobs,
    crop_margin,
    no_crop,
    nan_as_background,
    max_memory,
    force,
    quiet,
    verbose,
) -> None:
    """Reconstruct a closed surface from INPUTS and write it to --output.

    INPUTS is two or more image files (PNG, TIFF, JPEG, BMP, DICOM), stacked in the order
    given (first file lowest), one DICOM series folder (ordered by slice position), or one
    NIfTI volume (.nii, .nii.gz) sliced along --axis.
    """
    threshold_value, label_value = _threshold_and_label(threshold, label)
    try:
        params = SolverParameters(
            s=s,
            eps=eps,
            dt=dt,
            alpha=alpha,
            nh=nh,
            nz=nz,
            tol=tol,
            max_iter=max_iter,
            cell=cell_size,
            dtype=dtype,
            init=init,
        )
        check_spacing(spacing)
        seg_label = None if label_value == "each" else label_value
        seg = Segmentation(
            threshold=threshold_value,
            invert=invert,
            label=seg_label,
            nan_as_background=nan_as_background,
        )
    except ParameterError as exc:
        raise _usage_error(exc) from None

    def body() -> None:
        # a missing or read-only output folder stops the run before reading the input
        _check_outputs([_Job(None, output, volume)], json_path, force or label_value == "each")
        stack = read_stack(
            inputs,
            axis=axis,
            spacing=spacing,
            default_slice_spacing=float(nh),
            volume_index=volume_index,
        )
        labels = (
            label_values(stack.images, ignore_nonfinite=nan_as_background)
            if label_value == "each"
            else [None]
        )
        jobs = [
            _Job(
                lab,
                _labelled(output, lab),
                volume and _labelled(volume, lab),
                preview and _labelled(preview, lab),
            )
            for lab in labels
        ]
        _check_outputs(jobs, json_path, force)
        segmented = None
        if len(jobs) == 1:
            # one job: segment now and keep the mask instead of the pixels (1 byte a
            # pixel instead of 4 or 8 while solving and meshing)
            stack, segmented = segment_to_mask_stack(stack, seg)
        show = not quiet and sys.stderr.isatty()
        results = []
        for job in jobs:
            job_seg = (
                seg
                if job.label is None
                else Segmentation(
                    label=job.label, invert=invert, nan_as_background=nan_as_background
                )
            )
            progress = _ProgressLine(show, max_iter)
            options = {
                "method": method,
                "crop_margin": None if no_crop else crop_margin,
                "memory_limit": "available" if max_memory is None else max_memory,
            }
            results.append(
                _run_one(
                    stack,
                    params,
                    job_seg,
                    job,
                    progress,
                    segmented=segmented,
                    jobs=n_jobs,
                    **options,
                )
            )
        report = run_report(inputs, stack, params, results)
        if not quiet:
            to_stderr = json_path == "-"
            for r in results:
                for record in r["gaps"]:
                    click.echo(_gap_line(record), err=to_stderr)
                click.echo(_mesh_line(Path(r["output"]), r["mesh"]), err=to_stderr)
        if json_path == "-":
            click.echo(json.dumps(report, indent=2))
        elif json_path is not None:
            with atomic_output(json_path) as tmp:
                tmp.write_text(json.dumps(report, indent=2) + "\n")

    _guard(ctx, body, quiet=quiet, verbose=verbose, transaction=True)


class _EchoHandler(logging.Handler):
    """Log records as ``level: message`` lines on the current stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            click.echo(f"{record.levelname.lower()}: {record.getMessage()}", err=True)
        except Exception:  # pragma: no cover - logging must never raise
            self.handleError(record)


@contextlib.contextmanager
def _log_to_stderr(quiet: bool, verbose: bool) -> Iterator[None]:
    """Route the library's log records to stderr for one command, then restore."""
    handler = _EchoHandler()
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.ERROR if quiet else logging.INFO if verbose else logging.WARNING)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that cleanup runs as for Ctrl-C."""


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """For one command, SIGTERM raises :class:`_Terminated`; the old handler is restored."""

    def handler(signum, frame) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not cut the cleanup
        raise _Terminated()

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (an embedding application): leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _guard(
    ctx: click.Context, body, *, quiet: bool, verbose: bool, transaction: bool = False
) -> None:
    """Run ``body`` so that every failure is one line on stderr and an exit code.

    A FracreconError, an OSError, a MemoryError or any other exception exits 1 (the
    last as an internal error: a bug); Ctrl-C exits 130 and SIGTERM 143. With
    ``transaction`` the outputs written by ``body`` are renamed into place only when it
    succeeds (:func:`fracrecon.io.atomic.output_transaction`), so a failed or stopped
    run leaves every output file as it was. ``--debug`` adds the traceback.
    """
    debug = bool(ctx.obj and ctx.obj.get("debug"))
    newline = "\n" if sys.stderr.isatty() else ""  # end a progress line first
    kept = (
        "no output file was written or changed"
        if transaction
        else "no output was written for the unfinished step"
    )

    def fail(message: str, code: int = 1) -> None:
        if debug:
            traceback.print_exc()
        click.echo(message, err=True)
        ctx.exit(code)

    try:
        with _log_to_stderr(quiet, verbose), _sigterm_raises():
            with output_transaction() if transaction else contextlib.nullcontext():
                body()
    except (click.exceptions.Exit, click.ClickException, click.Abort):
        raise
    except FracreconError as exc:
        fail(f"error: {_one_line(exc)}")
    except _Terminated:
        fail(f"{newline}terminated (SIGTERM): the run was stopped; {kept}", 143)
    except KeyboardInterrupt:
        fail(f"{newline}interrupted (Ctrl-C): the run was stopped; {kept}", 130)
    except MemoryError:
        fail(
            "error: out of memory; reduce the need with --dtype float32, a smaller --nz, "
            "fewer --nh or --jobs, or cropped images"
        )
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        fail(
            f"error: {where}{_one_line(exc.strerror or exc)} "
            f"({type(exc).__name__}; rerun with --debug for the traceback)"
        )
    except Exception as exc:
        fail(
            f"error: internal error: {type(exc).__name__}: {_one_line(exc)}; this is a bug, "
            "rerun with --debug and report the traceback"
        )


# ---- fracrecon evaluate / fracrecon compare (issue 3) -------------------------------


def _split_list(value: str, option: str) -> list[str]:
    items = [v.strip() for v in value.split(",")]
    if not all(items):
        raise click.BadParameter(f"{value!r} has an empty item", param_hint=f"'{option}'")
    return items


def _parse_s_list(value: str) -> tuple[float, ...]:
    values = []
    for item in _split_list(value, "--s"):
        try:
            values.append(float(item))
        except ValueError:
            raise click.BadParameter(f"{item!r} is not a number", param_hint="'--s'") from None
    return tuple(values)


def _parse_nz(value: str | None) -> int | str | None:
    if value is None or value == "min":
        return value
    try:
        return int(value)
    except ValueError:
        raise click.BadParameter(
            f"{value!r} is not an integer or 'min'", param_hint="'--nz'"
        ) from None


@main.command(
    epilog="""\b
Examples:
  fracrecon evaluate mask.nii.gz --keep-every 4
  fracrecon evaluate mask.nii.gz --keep-every 2 --method fch,fch-sdf,sdf --s 0.5,1 --json -
  fracrecon evaluate labels.nii.gz --label 3 --keep-every 3 --csv scores.csv
"""
)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--keep-every",
    "keep_every",
    required=True,
    type=click.IntRange(min=2),
    metavar="K",
    help="Keep slices 0, K, 2K, ...; reconstruct and score the others.",
)
@click.option(
    "--method",
    "methods",
    default="fch,fch-sdf,nearest,sdf",
    show_default=True,
    help="Comma-separated methods: fch, fch-sdf (fch from the signed-distance start), "
    "nearest, sdf, mci (needs itk-morphologicalcontourinterpolation).",
)
@click.option(
    "--s", "s_values", default="0.5", show_default=True, help="Comma-separated fractional orders."
)
@click.option(
    "--nh",
    type=int,
    default=10,
    show_default=True,
    help="Grid steps per gap, rounded up to a multiple of K so removed slices fall on planes.",
)
@click.option(
    "--nz",
    default=None,
    metavar="INTEGER|min",
    help="Planes of the z box [default: nh + 3 rounded up to a fast FFT size]; 'min' is nh + 3.",
)
@_options(_SOLVER, _DTYPE, _JOBS, _CROP)
@click.option(
    "--label", default=None, metavar="N|any", help="Label map: score voxels equal to N, or any."
)
@_AXIS
@click.option(
    "--spacing",
    type=float,
    nargs=3,
    default=None,
    metavar="DX DY DZ",
    help="Pixel and slice spacing in mm; overrides the header (image files: default 1 1 1).",
)
@click.option(
    "--json", "json_path", default=None, metavar="PATH|-", help="Records as JSON (- : stdout)."
)
@click.option(
    "--csv", "csv_path", default=None, metavar="PATH|-", help="Records as CSV (- : stdout)."
)
@click.option("--force", is_flag=True, help="Replace existing output files.")
@click.option("-q", "--quiet", is_flag=True, help="No table, only errors.")
@click.option("-v", "--verbose", is_flag=True, help="Log each reconstruction.")
@click.pass_context
def evaluate(
    ctx: click.Context,
    inputs,
    keep_every,
    methods,
    s_values,
    nh,
    nz,
    dt,
    alpha,
    eps,
    tol,
    max_iter,
    dtype,
    n_jobs,
    crop_margin,
    no_crop,
    label,
    axis,
    spacing,
    json_path,
    csv_path,
    force,
    quiet,
    verbose,
) -> None:
    """Score reconstructions against a full mask: keep every K-th slice, rebuild the rest.

    INPUTS is a full mask or label volume: one NIfTI file, one DICOM series folder, a
    folder of image slices (natural file-name order) or image files in order. Prints one
    row per method and s (the baselines nearest, sdf, mci do not use s: one row each).
    """
    from . import evaluate as evaluation

    label_value = _parse_label(label)
    if label_value == "each":
        raise click.BadParameter("evaluate scores one label: give N or any", param_hint="'--label'")
    if json_path == "-" and csv_path == "-":
        raise click.UsageError("--json - and --csv - both want stdout; give one a file name")
    try:
        method_names = evaluation.parse_methods(_split_list(methods, "--method"))
        s_list = _parse_s_list(s_values)
        params = SolverParameters(
            s=s_list[0],
            eps=eps,
            dt=dt,
            alpha=alpha,
            nh=nh,
            tol=tol,
            max_iter=max_iter,
            dtype=dtype,
        )
        for value in s_list:
            SolverParameters(s=value)
        box = _parse_nz(nz)
        seg = Segmentation(label=label_value) if label_value is not None else Segmentation()
    except ParameterError as exc:
        if str(exc).startswith("method") or "mci" in str(exc):
            raise click.BadParameter(str(exc), param_hint="'--method'") from None
        raise _usage_error(exc) from None

    def body() -> None:
        _check_outputs([], json_path, force)
        _check_outputs([], csv_path, force)
        stack = evaluation.read_truth(inputs, axis=axis, spacing=spacing)
        show = not quiet and sys.stderr.isatty()

        def progress(method: str, s: float | None) -> None:
            if show:
                what = method if s is None else f"{method} s={s:g}"
                click.echo(f"\revaluating {what} ...".ljust(40), err=True, nl=False)

        try:
            result = evaluation.evaluate(
                stack,
                keep_every=keep_every,
                methods=method_names,
                s=s_list,
                params=params,
                nz=box,
                segmentation=seg,
                progress=progress,
                jobs=n_jobs,
                crop_margin=None if no_crop else crop_margin,
            )
        except ParameterError as exc:
            raise _usage_error(exc) from None
        finally:
            if show:
                click.echo("\r" + " " * 40 + "\r", err=True, nl=False)
        if not quiet:
            to_stderr = "-" in (json_path, csv_path)
            click.echo(
                f"{len(stack)} slices, kept {len(result.kept)} (every {keep_every}), scored "
                f"{len(result.scored)}",
                err=to_stderr,
            )
            for line in evaluation.format_table(result.records):
                click.echo(line, err=to_stderr)
        report = {
            "fracrecon": __version__,
            "inputs": [str(p) for p in inputs],
            "keep_every": keep_every,
            "kept": list(result.kept),
            "scored": list(result.scored),
            "parameters": result.params.to_dict(),
            "records": result.to_dicts(),
        }
        if json_path == "-":
            click.echo(json.dumps(report, indent=2))
        elif json_path is not None:
            with atomic_output(json_path) as tmp:
                tmp.write_text(json.dumps(report, indent=2) + "\n")
        text = evaluation.records_csv(result.records)
        if csv_path == "-":
            click.echo(text, nl=False)
        elif csv_path is not None:
            with atomic_output(csv_path) as tmp:
                tmp.write_text(text)

    _guard(ctx, body, quiet=quiet, verbose=verbose)


@main.command(
    epilog="""\b
Examples:
  fracrecon compare new.stl reference.stl
  fracrecon compare new.stl reference.stl --max-hausdorff 0.5 --max-volume-change 1
  fracrecon compare new.nii.gz reference.nii.gz --min-dice 0.99 --json -
"""
)
@click.argument("new", type=click.Path(path_type=Path))
@click.argument("ref", type=click.Path(path_type=Path))
@click.option("--max-hausdorff", type=float, default=None, metavar="MM", help="Largest Hausdorff.")
@click.option(
    "--max-volume-change", type=float, default=None, metavar="PCT", help="Largest |volume change|."
)
@click.option(
    "--max-area-change", type=float, default=None, metavar="PCT", help="Largest |area change|."
)
@click.option("--min-dice", type=float, default=None, help="Smallest Dice of the solids.")
@click.option(
    "--sample-spacing",
    type=float,
    default=None,
    metavar="MM",
    help="Surface sampling step, the distances' error bound [default: REF's mean edge / 4].",
)
@click.option(
    "--voxels",
    type=click.IntRange(min=8),
    default=128,
    show_default=True,
    help="Voxels along the longest side of the Dice grid.",
)
@click.option(
    "--axis", type=click.IntRange(0, 2), default=2, show_default=True, help="NIfTI slice axis."
)
@click.option("--json", "json_path", default=None, metavar="PATH|-", help="Figures as JSON.")
@click.option("--force", is_flag=True, help="Replace an existing --json file.")
@click.option("-q", "--quiet", is_flag=True, help="Only the verdict line (or errors).")
@click.pass_context
def compare(
    ctx: click.Context,
    new,
    ref,
    max_hausdorff,
    max_volume_change,
    max_area_change,
    min_dice,
    sample_spacing,
    voxels,
    axis,
    json_path,
    force,
    quiet,
) -> None:
    """Compare mesh (or NIfTI volume) NEW with REF: volume, area, Dice, surface distance.

    With any --max-*/--min-dice limit it is a regression check: exit 0 when NEW is within
    every limit, 1 with a one-line reason when it is not.
    """
    from .compare import Tolerances, compare_files

    try:
        limits = Tolerances(
            max_hausdorff=max_hausdorff,
            max_volume_change=max_volume_change,
            max_area_change=max_area_change,
            min_dice=min_dice,
        )
    except ParameterError as exc:
        name = str(exc).split(" ", 1)[0]
        raise click.BadParameter(str(exc), param_hint=f"'--{name.replace('_', '-')}'") from None
    checked = any(
        v is not None for v in (max_hausdorff, max_volume_change, max_area_change, min_dice)
    )
    outside: list[str] = []

    def body() -> None:
        _check_outputs([], json_path, force)
        result = compare_files(new, ref, axis=axis, sample_spacing=sample_spacing, voxels=voxels)
        outside.extend(limits.violations(result))
        to_stderr = json_path == "-"
        if not quiet:
            click.echo(
                f"volume {result.volume_new:.6g} vs {result.volume_ref:.6g} mm^3 "
                f"({result.volume_change:+.3g}%), area {result.area_new:.6g} vs "
                f"{result.area_ref:.6g} mm^2 ({result.area_change:+.3g}%), Dice "
                f"{result.dice:.4f}, HD95 {result.hd95:.4g} mm, Hausdorff "
                f"{result.hausdorff:.4g} mm",
                err=to_stderr,
            )
        if checked:
            verdict = "outside: " + "; ".join(outside) if outside else "within every limit"
            click.echo(verdict, err=to_stderr or bool(outside))
        report = {
            "new": str(new),
            "ref": str(ref),
            **result.to_dict(),
            "limits": {k: v for k, v in vars(limits).items() if v is not None},
            "within": not outside,
            "reasons": outside,
        }
        if json_path == "-":
            click.echo(json.dumps(report, indent=2))
        elif json_path is not None:
            with atomic_output(json_path) as tmp:
                tmp.write_text(json.dumps(report, indent=2) + "\n")

    _guard(ctx, body, quiet=quiet, verbose=False)
    if outside:
        ctx.exit(1)


# ---- fracrecon preview (issue 6) ----------------------------------------------------


def _check_preview_output(path: Path, force: bool) -> None:
    """The picture path is a .png in an existing folder, not in the way; matplotlib there."""
    check_preview_path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(f"output folder {str(folder)!r} of {str(path)!r} does not exist")
    if path.is_dir():
        raise OutputError(f"output {str(path)!r} is a folder; give a file name")
    if path.exists() and not force:
        raise OutputError(f"{str(path)!r} exists; pass --force to replace it")


@main.command(
    epilog="""\b
Examples:
  fracrecon preview out.stl -o view.png
  fracrecon preview sample_slices/fig6b_bottom.png sample_slices/fig6b_top.png -o view.png
  fracrecon preview ct_series_dir/ --threshold 200 --elev 10 --azim -90 -o bone.png
"""
)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o", "--output", required=True, type=click.Path(path_type=Path), help="PNG to write."
)
@click.option(
    "--elev",
    type=float,
    default=DEFAULT_ELEV,
    show_default=True,
    help="Camera elevation in degrees above the world x-y plane.",
)
@click.option(
    "--azim",
    type=float,
    default=DEFAULT_AZIM,
    show_default=True,
    help="Camera azimuth in degrees about the world z axis.",
)
@click.option(
    "--contours/--no-contours",
    default=None,
    help="Draw the input slices' contours over the surface [default: on for slice inputs].",
)
@click.option(
    "--width",
    type=click.IntRange(32, 8192),
    default=DEFAULT_SIZE[0],
    show_default=True,
    help="Picture width in pixels.",
)
@click.option(
    "--height",
    type=click.IntRange(32, 8192),
    default=DEFAULT_SIZE[1],
    show_default=True,
    help="Picture height in pixels.",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="fch",
    show_default=True,
    help="Slice inputs: how to fill the gaps (as for run).",
)
@click.option(
    "--s", "s", type=float, default=0.5, show_default=True, help="Slice inputs: fractional order."
)
@click.option(
    "--nh", type=int, default=10, show_default=True, help="Slice inputs: grid steps per gap."
)
@click.option(
    "--nz", type=int, default=None, help="Slice inputs: planes of the z box (as for run)."
)
@_options(_THRESHOLD)
@click.option(
    "--label", default=None, metavar="N|any", help="Slice inputs: label N, or any non-zero label."
)
@_AXIS
@click.option(
    "--spacing",
    type=float,
    nargs=3,
    default=None,
    metavar="DX DY DZ",
    help="Pixel and slice spacing in mm; overrides the header (as for run).",
)
@_JOBS
@click.option("--force", is_flag=True, help="Replace an existing picture.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar, no summary, only errors.")
@click.option("-v", "--verbose", is_flag=True, help="Log what is read and skipped.")
@click.pass_context
def preview(
    ctx: click.Context,
    inputs,
    output,
    elev,
    azim,
    contours,
    width,
    height,
    method,
    s,
    nh,
    nz,
    threshold,
    invert,
    label,
    axis,
    spacing,
    n_jobs,
    force,
    quiet,
    verbose,
) -> None:
    """Render a mesh, or the reconstruction of slice INPUTS, to a PNG (no display needed).

    INPUTS is one mesh file (.stl, .obj, .ply), drawn as it is, or slice inputs as for
    `fracrecon run`, reconstructed with run's defaults and the options below, and drawn
    with their slices' contours (red) at their heights.
    """
    mesh_input = len(inputs) == 1 and is_mesh_path(inputs[0])
    if mesh_input and contours:
        raise click.UsageError("--contours needs slice inputs: a mesh file has no slices")
    threshold_value, label_value = _threshold_and_label(
        threshold,
        label,
        each_refused="a preview draws one surface: give N or any (or use run --label each "
        "--preview)",
    )
    try:
        params = SolverParameters(s=s, nh=nh, nz=nz)
        seg = Segmentation(threshold=threshold_value, invert=invert, label=label_value)
    except ParameterError as exc:
        raise _usage_error(exc) from None
    view = {"elev": elev, "azim": azim, "width": width, "height": height}

    def body() -> None:
        _check_preview_output(output, force)
        if mesh_input:
            mesh = load_mesh(inputs[0])
            render_mesh(mesh, output, **view)
        else:
            stack = read_stack(inputs, axis=axis, spacing=spacing, default_slice_spacing=float(nh))
            progress = _ProgressLine(not quiet and sys.stderr.isatty(), params.max_iter)
            try:
                rec = reconstruct(
                    stack, params, segmentation=seg, method=method, jobs=n_jobs, progress=progress
                )
            finally:
                progress.close()
            mesh = phase_to_mesh(rec.window_phase, rec.plane_positions, stack, offset=rec.offset)
            render_reconstruction(rec, output, mesh=mesh, contours=contours is not False, **view)
        if not quiet:
            m = summarize(mesh)
            body_word = "body" if m.bodies == 1 else "bodies"
            click.echo(
                f"preview {output}: {width}x{height} px of a mesh with {m.faces} faces, "
                f"{m.bodies} {body_word}, volume {m.volume:.6g} mm^3"
            )

    _guard(ctx, body, quiet=quiet, verbose=verbose)


# ---- fracrecon batch (issue 7) ------------------------------------------------------


@main.command(
    epilog="""\b
Examples:
  fracrecon batch manifest.csv -o results/
  fracrecon batch 'archive/*/' --threshold 200 --nh 6 -o results/ --volume
  fracrecon batch masks/*.nii.gz --label 1 --format obj -o results/ --force
"""
)
@click.argument("inputs", nargs=-1, required=True)
@click.option(
    "-o",
    "--output",
    "outdir",
    required=True,
    type=click.Path(path_type=Path),
    help="Folder for every job's NAME.stl and NAME.json and the batch.json/batch.csv summary "
    "(made if missing).",
)
@click.option(
    "--format",
    "mesh_format",
    type=click.Choice(["stl", "obj", "ply"]),
    default="stl",
    show_default=True,
    help="Mesh file type of every job.",
)
@click.option("--volume", is_flag=True, help="Also write each job's phase field as NAME.nii.gz.")
@click.option(
    "--method", type=click.Choice(METHODS), default="fch", show_default=True, help="As for run."
)
@click.option(
    "--init", type=click.Choice(INITS), default="linear", show_default=True, help="As for run."
)
@click.option("--s", "s", type=float, default=0.5, show_default=True, help="Fractional order.")
@click.option("--nh", type=int, default=10, show_default=True, help="Grid steps per gap.")
@click.option("--nz", type=int, default=None, help="Planes of the z box (as for run).")
@_options(_SOLVER, _DTYPE, _THRESHOLD)
@click.option("--label", default=None, metavar="N|any", help="Label maps: label N, or any.")
@_AXIS
@_JOBS
@_options(_CROP)
@click.option(
    "--max-memory", type=_ByteSize(), default=None, metavar="SIZE", help="As for run, per job."
)
@click.option(
    "--scheduler",
    default=None,
    metavar="tcp://HOST:PORT",
    help="Run the gaps on this Dask distributed scheduler instead of local processes "
    "(needs fracrecon[dask]).",
)
@click.option("--force", is_flag=True, help="Redo jobs that are already done.")
@click.option("-q", "--quiet", is_flag=True, help="No progress, only failures and errors.")
@click.option("-v", "--verbose", is_flag=True, help="Log what is read and skipped.")
@click.pass_context
def batch(
    ctx: click.Context,
    inputs,
    outdir,
    mesh_format,
    volume,
    method,
    init,
    s,
    nh,
    nz,
    dt,
    alpha,
    eps,
    tol,
    max_iter,
    dtype,
    threshold,
    invert,
    label,
    axis,
    n_jobs,
    crop_margin,
    no_crop,
    max_memory,
    scheduler,
    force,
    quiet,
    verbose,
) -> None:
    """Reconstruct many series into OUTDIR: a CSV manifest, or folders, files and patterns.

    INPUTS is one manifest (.csv; columns input, output, threshold, label, s, nh, method;
    see docs/batch.md) or any number of DICOM series folders and NIfTI files, quoted glob
    patterns included. The options are the defaults of every job. A job already done
    with the same parameters is skipped; a failed job does not stop the others, and the
    exit code is 1 when any failed.
    """
    from . import batch as batching

    threshold_value, label_value = _threshold_and_label(
        threshold, label, each_refused="batch takes one label per job: give N or any"
    )
    try:
        params = SolverParameters(
            s=s,
            eps=eps,
            dt=dt,
            alpha=alpha,
            nh=nh,
            nz=nz,
            tol=tol,
            max_iter=max_iter,
            dtype=dtype,
            init=init,
        )
        Segmentation(threshold=threshold_value, invert=invert, label=label_value)
    except ParameterError as exc:
        raise _usage_error(exc) from None
    options = batching.BatchOptions(
        params=params,
        threshold=threshold_value,
        invert=invert,
        label=label_value,
        method=method,
        axis=axis,
        crop_margin=None if no_crop else crop_margin,
        mesh_format=mesh_format,
        volume=volume,
    )
    failed: list = []

    def progress(index: int, count: int, name: str, status: str) -> None:
        if quiet:
            return
        if status == "running":
            if sys.stderr.isatty():
                click.echo(f"\rjob {index + 1}/{count} {name} ...".ljust(60), err=True, nl=False)
            return
        line = f"job {index + 1}/{count} {name}: {status}"
        click.echo(f"\r{line.ljust(60)}" if sys.stderr.isatty() else line, err=True)

    def body() -> None:
        jobs = batching.load_jobs(inputs)
        if not outdir.is_dir():
            check_writable_folder(outdir)
            outdir.mkdir()
        with _scheduler_executor(scheduler) as executor:
            result = batching.run_batch(
                jobs,
                outdir,
                options,
                force=force,
                n_jobs=n_jobs,
                memory_limit="available" if max_memory is None else max_memory,
                progress=progress,
                executor=executor,
            )
        failed.extend(result.failed)
        for job in result.failed:
            click.echo(f"failed: {job.name} ({job.input}): {job.error}", err=True)
        if not quiet:
            c = result.counts()
            click.echo(
                f"{c['ok']} done, {c['skipped']} skipped, {c['failed']} failed; summary in "
                f"{outdir / 'batch.json'}",
                err=True,
            )

    _guard(ctx, body, quiet=quiet, verbose=verbose)
    if failed:
        ctx.exit(1)


if __name__ == "__main__":  # pragma: no cover
    main()
