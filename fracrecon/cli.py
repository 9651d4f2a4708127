"""The ``fracrecon`` command line: a thin click layer over the library.

It parses options into the library's dataclasses (so bad values stop with exit code 2
before any work), hands the work to the library (:mod:`fracrecon.job` for ``run``,
``preview`` and ``batch``) and prints what it reports. A FracreconError becomes one line
on stderr and exit code 1.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import traceback
from pathlib import Path

import click

from . import __version__, io, pipe
from . import progress as progress_display
from .cli_options import (
    AXIS,
    EVALUATE,
    EVALUATE_EPILOG,
    EVALUATE_RECONSTRUCTION,
    EXECUTION,
    FILL,
    FILL_EPILOG,
    LABEL_MAP,
    MESH_MAX_MEMORY,
    READING,
    RECONSTRUCTION,
    RUN_OUTPUTS,
    SERIES,
    FiniteFloat,
    label_option,
    options,
    parse_label,
    parse_nz,
    parse_s_list,
    parse_settings,
    spacing_option,
    split_list,
    stdout_mesh,
    talk,
    usage_error,
)
from .errors import OutputError, ParameterError
from .fill import fill_file, fill_lines
from .io.atomic import write_text
from .job import (
    Outputs,
    View,
    check_job_outputs,
    check_outputs,
    gap_line,
    mesh_line,
    preview_line,
    run_job,
    run_report,
    write_json,
)
from .mesh import MESH_FORMAT_NAMES, is_mesh_path, load_mesh, summarize
from .pool import scheduler_executor, shared_pool
from .preview import DEFAULT_AZIM, DEFAULT_ELEV, DEFAULT_SIZE, render_mesh, space_title
from .runtime import guarded
from .segment import label_values


def _progress(quiet: bool, label: str = ""):
    """The gaps' progress on stderr (:mod:`fracrecon.progress`; none when quiet)."""
    return progress_display.gap_display(sys.stderr, quiet=quiet, label=label)


def _emit_json(report: dict, json_path: str | None) -> None:
    """The report to stdout (``-``) or to a file (atomically); nothing for None. A stdout
    that takes no more (a full disk, a closed pipe) fails the run, naming stdout."""
    if json_path == "-":
        try:
            click.echo(json.dumps(report, indent=2))
        except OSError as exc:
            _stdout_to_devnull()
            raise OutputError(
                f"cannot write the JSON report to stdout: {exc.strerror or exc}; make room "
                "where stdout goes, or give --json a file name"
            ) from exc
    elif json_path is not None:
        write_json(report, json_path)


def _stdout_to_devnull() -> None:
    """After a write to stdout failed: stdout onto /dev/null, so that what it still holds
    does not fail again at exit (a second error, a traceback)."""
    with contextlib.suppress(OSError, ValueError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def _send_mesh(path: Path) -> None:
    """``run -o -``: the finished mesh file's bytes to stdout (:func:`fracrecon.pipe.send`)."""
    try:
        pipe.send(path, click.get_binary_stream("stdout"))
    except OutputError:
        _stdout_to_devnull()
        raise


def _gap_workers(stack, opts: dict) -> int:
    """Worker processes for the gaps of ``stack``: ``--jobs``, or 1 for two slices (one
    gap, solved in this process with every FFT thread)."""
    return opts["n_jobs"] if len(stack) > 2 else 1


def _read(inputs, opts: dict):
    """:func:`fracrecon.io.read_stack` with a command's reading options."""
    return io.read_stack(
        inputs,
        axis=opts["axis"],
        spacing=opts["spacing"],
        # image files: slices nh pixels apart, the paper's cubic cells (10 for auto)
        default_slice_spacing=10.0 if opts["nh"] == "auto" else float(opts["nh"]),
        volume_index=io.nrrd.segment_layer(inputs, opts["label"], opts["volume_index"]),
        memory_limit=opts.get("max_memory"),
        series=opts.get("series"),
    )


# ---- errors and exit codes ---------------------------------------------------------


def _guard(
    ctx: click.Context, body, *, quiet: bool, verbose: bool, transaction: bool = False
) -> None:
    """Run ``body`` with :func:`fracrecon.runtime.guarded`: a failure is one line on stderr
    and its exit code (1, 130 for Ctrl-C, 143 for SIGTERM); ``--debug`` adds the
    traceback. With ``transaction`` a failed run leaves every output file as it was."""
    failed = guarded(
        body,
        write=lambda line: progress_display.echo(line, sys.stderr),  # above a progress bar
        quiet=quiet,
        verbose=verbose,
        transaction=transaction,
        newline="\n" if sys.stderr.isatty() else "",  # end a progress line first
        passthrough=(click.exceptions.Exit, click.ClickException, click.Abort),
        debug=bool(ctx.obj and ctx.obj.get("debug")),
    )
    if failed is not None:
        if ctx.obj and ctx.obj.get("debug"):
            traceback.print_exception(failed.exception)
        with contextlib.suppress(OSError):  # a terminal that hung up (SIGHUP) takes no line
            click.echo(failed.message, err=True)
        ctx.exit(failed.code)


# ---- commands -----------------------------------------------------------------------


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
@options(RUN_OUTPUTS)
@LABEL_MAP
@options(RECONSTRUCTION)
@label_option(
    "Label map: voxels equal to N, any non-zero label, or each label separately "
    "(one mesh per label, NAME_label-N.EXT).",
    metavar="N|any|each",
)
@options(READING, EXECUTION, talk())
@click.pass_context
def run(
    ctx: click.Context, inputs, output, mesh_format, volume, json_path, preview, label_map, **opts
) -> None:
    """Reconstruct a closed surface from INPUTS and write it to --output.

    INPUTS is two or more image files (PNG, TIFF, JPEG, BMP, DICOM), stacked in the order
    given (first file lowest), one DICOM series folder (ordered by slice position), or one
    NIfTI or NRRD volume (.nii, .nii.gz, .nrrd, .nhdr, 3D Slicer's .seg.nrrd) sliced along
    --axis.
    """
    settings = parse_settings(opts)
    each = settings.label == "each"
    terminal = sys.stdout.isatty()
    piped = stdout_mesh(
        output, mesh_format, json_path=json_path, label=settings.label, terminal=terminal
    )
    to_stderr = json_path == "-" or piped is not None  # stdout is the report's or the mesh's

    def body(mesh: Path) -> None:
        records, jobs = solve(Outputs(mesh, volume, preview, label_map=label_map))
        if piped:
            records[0]["output"] = pipe.STDOUT
        # the report before the lines: a report that cannot be written fails the run
        # before any line says what was written
        _emit_json(run_report(inputs, jobs[0].stack, jobs[0].params, records), json_path)
        if not opts["quiet"]:
            for r in records:
                for record in r["gaps"]:
                    click.echo(gap_line(record), err=to_stderr)
                click.echo(mesh_line(r["output"], r["mesh"]), err=to_stderr)

    def solve(wanted: Outputs) -> tuple[list[dict], list]:
        # a missing or read-only output folder stops the run before reading the input
        force = opts["force"]
        check_job_outputs([wanted], json_path=json_path, inputs=inputs, force=force or each)
        stack = _read(inputs, opts)
        with shared_pool(_gap_workers(stack, opts)) as pool:
            labels = [None]
            if each:
                labels = label_values(stack.images, ignore_nonfinite=opts["nan_as_background"])
            outputs = wanted.for_labels(labels)  # one label map holds every label
            check_job_outputs(outputs, json_path=json_path, inputs=inputs, force=force)
            jobs = [settings.job(stack, out, lab) for out, lab in zip(outputs, labels, strict=True)]
            del stack  # the jobs hold it; each lets the pixels go once its masks are made
            records = []
            for i, job in enumerate(jobs):
                prefix = "" if job.label is None else f"label {job.label}: "
                last = pool.shutdown if pool and i == len(jobs) - 1 else None  # before meshing
                with _progress(opts["quiet"], prefix) as progress:
                    finished = run_job(
                        job, jobs=opts["n_jobs"], progress=progress, executor=pool, after_solve=last
                    )
                records.append(finished.record)
                del finished  # one label's volume and mesh at a time
        return records, jobs

    talk = {"quiet": opts["quiet"], "verbose": opts["verbose"]}
    with pipe.stream_path(piped) if piped else contextlib.nullcontext(output) as mesh:
        _guard(ctx, lambda: body(mesh), **talk, transaction=True)
        if piped:  # the run done and its files placed: only now the mesh goes out
            _guard(ctx, lambda: _send_mesh(mesh), **talk)


# ---- fracrecon fill -----------------------------------------------------------------


@main.command(epilog=FILL_EPILOG)
@click.argument("source", metavar="INPUT", type=click.Path(path_type=Path))
@options(FILL, RECONSTRUCTION)
@label_option("Fill label N (or segment NAME) only [default: every label].", metavar="N|NAME")
@options(AXIS, EXECUTION, talk("Replace existing outputs (never the input)."))
@click.pass_context
def fill(ctx: click.Context, source, output, annotated, mesh, json_path, **opts) -> None:
    """Fill the slices between the annotated slices of the label volume INPUT.

    INPUT is a label map (NIfTI, NRRD or a 3D Slicer .seg.nrrd) drawn on some of its
    slices along --axis. Each label is reconstructed between its annotated slices as run
    reconstructs a stack, and taken on the input's own slices; a voxel two labels claim
    goes to the one deeper inside. Annotated slices, and every drawn voxel, are kept bit
    for bit (docs/fill.md).
    """
    if opts["threshold"] != "otsu" or opts["invert"]:
        raise click.UsageError("fill reads label values: --threshold and --invert do not apply")
    label = parse_label(opts.pop("label"))
    if label in ("any", "each"):
        raise click.BadParameter("fill takes one label, N or NAME", param_hint="'--label'")
    settings = parse_settings({**opts, "label": None})

    def body() -> None:
        with shared_pool(opts["n_jobs"]) as pool:
            report = fill_file(
                source, output, axis=opts["axis"], annotated=annotated, mesh=mesh,
                labels=None if label is None else [label], force=opts["force"],
                json_path=json_path, read_memory_limit=opts["max_memory"],
                jobs=opts["n_jobs"], executor=pool, **settings.fill_options(),
                progress=lambda lab: _progress(opts["quiet"], f"label {lab}: " if lab else ""),
            )  # fmt: skip
        _emit_json(report, json_path)
        if not opts["quiet"]:
            for line in fill_lines(report):
                click.echo(line, err=json_path == "-")

    _guard(ctx, body, quiet=opts["quiet"], verbose=opts["verbose"], transaction=True)


# ---- fracrecon evaluate / fracrecon compare -----------------------------------------


@main.command(epilog=EVALUATE_EPILOG)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@options(EVALUATE, EVALUATE_RECONSTRUCTION)
@label_option("Label map: score voxels equal to N, or any.")
@options(AXIS, SERIES, EXECUTION)
@spacing_option("Pixel and slice spacing in mm; overrides the header (image files: default 1 1 1).")
@options(talk(quiet_help="No table, only errors."))
@click.pass_context
def evaluate(
    ctx: click.Context, inputs, keep_every, methods, s_values, json_path, csv_path, **opts
) -> None:
    """Score reconstructions against a full mask: keep every K-th slice, rebuild the rest.

    INPUTS is a full mask or label volume: one NIfTI file, one DICOM series folder, a
    folder of image slices (natural file-name order) or image files in order. Prints one
    row per method and s (the baselines nearest, sdf, mci do not use s: one row each).
    The solver options are run's, with run's defaults (--nh auto, --preset): the row
    'default' is what run does with them on the kept slices (its --label-map).
    """
    from . import evaluate as evaluation

    if json_path == "-" and csv_path == "-":
        raise click.UsageError("--json - and --csv - both want stdout; give one a file name")
    try:
        method_names = evaluation.parse_methods(split_list(methods, "--method"))
    except ParameterError as exc:
        raise click.BadParameter(str(exc), param_hint="'--method'") from None
    s_list = parse_s_list(s_values)
    box = parse_nz(opts["nz_value"])
    refused = "evaluate scores one label: give N or any"
    settings = parse_settings({**opts, "method": "fch"}, each_refused=refused)
    try:
        for value in s_list:  # every order with the other options, before any work
            dataclasses.replace(settings.params, s=value)
    except ParameterError as exc:
        raise click.BadParameter(str(exc), param_hint="'--s'") from None
    quiet = opts["quiet"]

    def body() -> None:
        files = {"--json": json_path, "--csv": csv_path}
        files = {o: p for o, p in files.items() if p not in (None, "-")}
        check_outputs(list(files.values()), roles=list(files), inputs=inputs, force=opts["force"])
        stack = evaluation.read_truth(
            inputs, axis=opts["axis"], spacing=opts["spacing"], series=opts["series"]
        )
        show = not quiet and sys.stderr.isatty()

        def progress(method: str, s: float | None) -> None:
            if show:
                what = method if s is None else f"{method} s={s:g}"
                click.echo(f"\revaluating {what} ...".ljust(40), err=True, nl=False)

        try:
            result = evaluation.evaluate(
                stack, keep_every=keep_every, methods=method_names, s=s_list,
                params=settings.params, auto_nh=settings.auto_nh, round_nh=False, nz=box,
                segmentation=settings.segmentation, progress=progress, jobs=opts["n_jobs"],
                crop_margin=settings.crop_margin, memory_limit=settings.memory_limit,
                smooth=settings.smooth, mesh_field=settings.mesh_field, space=settings.space,
            )  # fmt: skip
        except ParameterError as exc:
            raise usage_error(exc) from None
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
        _emit_json(evaluation.evaluation_report(result, inputs), json_path)
        text = evaluation.records_csv(result.records)
        if csv_path == "-":
            click.echo(text, nl=False)
        elif csv_path is not None:
            write_text(csv_path, text)

    _guard(ctx, body, quiet=quiet, verbose=opts["verbose"])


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
    type=FiniteFloat(0, open_low=True),
    default=None,
    metavar="MM",
    help="Surface sampling step, the distances' error bound [default: REF's mean edge / 4].",
)
@click.option(
    "--voxels",
    type=click.IntRange(8, 4096),
    default=128,
    show_default=True,
    help="Voxels along the longest side of the Dice grid.",
)
@click.option(
    "--axis", type=click.IntRange(0, 2), default=2, show_default=True, help="NIfTI slice axis."
)
@click.option("--json", "json_path", default=None, metavar="PATH|-", help="Figures as JSON.")
@click.option("--force", is_flag=True, help="Replace an existing --json file.")
@click.option("--allow-open", is_flag=True, help="Compare meshes with holes (Dice unreliable).")
@MESH_MAX_MEMORY
@click.option("-q", "--quiet", is_flag=True, help="Only the verdict line (or errors).")
@click.option("-v", "--verbose", is_flag=True, help="Log the spacing and library warnings.")
@click.pass_context
def compare(ctx: click.Context, new, ref, json_path, force, quiet, verbose, **opts) -> None:
    """Compare mesh (or NIfTI volume) NEW with REF: volume, area, Dice, surface distance.

    With any --max-*/--min-dice limit it is a regression check: exit 0 when NEW is within
    every limit, 1 with a one-line reason when it is not.
    """
    from .compare import Tolerances, compare_files, comparison_report, summary_line

    names = ("max_hausdorff", "max_volume_change", "max_area_change", "min_dice")
    try:
        limits = Tolerances(**{name: opts.pop(name) for name in names})
    except ParameterError as exc:
        name = str(exc).split(" ", 1)[0]
        raise click.BadParameter(str(exc), param_hint=f"'--{name.replace('_', '-')}'") from None
    checked = any(v is not None for v in vars(limits).values())
    memory_limit = opts.pop("max_memory")
    outside: list[str] = []

    def body() -> None:
        files = [json_path] if json_path not in (None, "-") else []
        check_outputs(files, roles=["--json"] * len(files), inputs=(new, ref), force=force)
        result = compare_files(new, ref, memory_limit=memory_limit, **opts)
        report = comparison_report(new, ref, result, limits)
        outside.extend(report["reasons"])
        to_stderr = json_path == "-"
        if not quiet:
            click.echo(summary_line(result), err=to_stderr)
        if checked:
            verdict = "outside: " + "; ".join(outside) if outside else "within every limit"
            click.echo(verdict, err=to_stderr or bool(outside))
        _emit_json(report, json_path)

    _guard(ctx, body, quiet=quiet, verbose=verbose)
    if outside:
        ctx.exit(1)


# ---- fracrecon preview --------------------------------------------------------------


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
    type=FiniteFloat(),
    default=DEFAULT_ELEV,
    show_default=True,
    help="Camera elevation in degrees above the world x-y plane.",
)
@click.option(
    "--azim",
    type=FiniteFloat(),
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
@options(RECONSTRUCTION)
@label_option("Slice inputs: label N, or any non-zero label.")
@options(READING, EXECUTION, talk("Replace an existing picture."))
@click.pass_context
def preview(
    ctx: click.Context, inputs, output, elev, azim, contours, width, height, **opts
) -> None:
    """Render a mesh, or the reconstruction of slice INPUTS, to a PNG (no display needed).

    INPUTS is one mesh file (.stl, .obj, .ply, .vtk, .vtp), drawn as it is, or slice
    inputs as for `fracrecon run`, reconstructed with run's defaults and the options
    below, and drawn with their slices' contours (red) at their heights.
    """
    mesh_input = len(inputs) == 1 and is_mesh_path(inputs[0])
    if mesh_input and contours:
        raise click.UsageError("--contours needs slice inputs: a mesh file has no slices")
    settings = parse_settings(
        opts,
        each_refused="a preview draws one surface: give N or any (or use run --label each "
        "--preview)",
    )
    view = View(elev=elev, azim=azim, width=width, height=height, contours=contours is not False)
    wanted = Outputs(preview=output, view=view)

    def body() -> None:
        check_job_outputs([wanted], inputs=inputs, force=opts["force"])
        if mesh_input:
            mesh = load_mesh(inputs[0], memory_limit=opts["max_memory"])
            render_mesh(mesh, output, title=space_title(mesh), **view.render_options())
            summary = summarize(mesh)
        else:
            stack = _read(inputs, opts)
            with shared_pool(_gap_workers(stack, opts)) as pool:
                job = settings.job(stack, wanted)
                del stack
                with _progress(opts["quiet"]) as progress:
                    finished = run_job(
                        job,
                        jobs=opts["n_jobs"],
                        progress=progress,
                        executor=pool,
                        after_solve=pool.shutdown if pool else None,  # before the meshing
                    )
            summary = finished.summary
        if not opts["quiet"]:
            click.echo(preview_line(output, view, summary))

    _guard(ctx, body, quiet=opts["quiet"], verbose=opts["verbose"])


# ---- fracrecon batch ----------------------------------------------------------------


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
    type=click.Choice(MESH_FORMAT_NAMES),
    default="stl",
    show_default=True,
    help="Mesh file type of every job.",
)
@click.option("--volume", is_flag=True, help="Also write each job's phase field as NAME.nii.gz.")
@options(RECONSTRUCTION)
@label_option("Label maps: label N, or any.")
@options(AXIS, EXECUTION)
@click.option(
    "--scheduler",
    default=None,
    metavar="tcp://HOST:PORT",
    help="Run the gaps on this Dask distributed scheduler instead of local processes "
    "(needs fracrecon[dask]).",
)
@options(talk("Redo jobs that are already done.", "No progress, only failures and errors."))
@click.pass_context
def batch(ctx: click.Context, inputs, outdir, mesh_format, volume, scheduler, **opts) -> None:
    """Reconstruct many series into OUTDIR: a CSV manifest, or folders, files and patterns.

    INPUTS is one manifest (.csv; columns input, output, threshold, label, s, nh, method;
    see docs/batch.md) or any number of DICOM series folders and NIfTI files, quoted glob
    patterns included. The options are the defaults of every job. A job already done
    with the same parameters is skipped; a failed job does not stop the others, and the
    exit code is 1 when any failed.
    """
    from . import batch as batching

    settings = parse_settings(opts, each_refused="batch takes one label per job: give N or any")
    options = batching.BatchOptions(
        params=settings.params,
        threshold=settings.segmentation.threshold,
        invert=settings.segmentation.invert,
        label=settings.label,
        method=settings.method,
        axis=opts["axis"],
        crop_margin=settings.crop_margin,
        mesh_format=mesh_format,
        volume=volume,
        smooth=settings.smooth,
        min_volume=settings.min_volume,
        mesh_field=settings.mesh_field,
        auto_nh=settings.auto_nh,
        space=settings.space,
    )
    quiet = opts["quiet"]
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
        batching.make_output_folder(outdir)
        with scheduler_executor(scheduler) as executor:
            result = batching.run_batch(
                jobs,
                outdir,
                options,
                force=opts["force"],
                n_jobs=opts["n_jobs"],
                memory_limit=settings.memory_limit,
                progress=progress,
                executor=executor,
            )
        failed.extend(result.failed)
        for job in result.failed:
            click.echo(f"failed: {job.name} ({job.input}): {job.error}", err=True)
        if not quiet:
            click.echo(batching.counts_line(result, outdir), err=True)

    _guard(ctx, body, quiet=quiet, verbose=opts["verbose"])
    if failed:
        ctx.exit(1)


def _debug_here(ctx: click.Context, _param, value: bool) -> None:
    if value:  # the group's obj is shared by every subcommand's context
        ctx.find_root().obj["debug"] = True


for _command in main.commands.values():  # `fracrecon run ... --debug` as well as before
    _command.params.append(
        click.Option(["--debug"], is_flag=True, expose_value=False, callback=_debug_here,
                     help="Show the Python traceback of an error (as fracrecon --debug).")
    )  # fmt: skip

if __name__ == "__main__":  # pragma: no cover
    main()
