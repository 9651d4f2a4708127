"""The command line's shared options, declared once, and their parsing into the library's objects.

:mod:`fracrecon.cli` stacks these groups on its commands (``run``, ``preview`` and
``batch`` share the reconstruction, execution and reading groups) and turns what click
parsed into :class:`~fracrecon.solver.SolverParameters` and
:class:`~fracrecon.segment.Segmentation` with :func:`parse_settings`: a bad value is a
usage error (exit code 2) naming its option, before any work.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import click
from click.core import ParameterSource

from .errors import ParameterError
from .io._common import check_spacing
from .io.registry import reader_for
from .job import Job, Outputs
from .mesh import DEFAULT_SPACE, MESH_FORMAT_NAMES, SPACES
from .pipe import DEFAULT_FORMAT, is_stream
from .pipeline import DEFAULT_CROP_MARGIN, METHODS, resolve_steps
from .presets import DEFAULTS, PRESETS
from .redistance import MESH_FIELDS
from .segment import Segmentation
from .solver import ENDS, INITS, ITERATIONS, PAPER_CELL, SLICE_PROFILES, SolverParameters
from .stack import SliceStack

#: SolverParameters field -> click parameter name
SOLVER_OPTIONS = {
    "s": "s",
    "eps": "eps",
    "dt": "dt",
    "alpha": "alpha",
    "nh": "nh",
    "nz": "nz",
    "tol": "tol",
    "max_iter": "max_iter",
    "cell": "cell_size",
    "dtype": "dtype",
    "init": "init",
    "slice_profile": "slice_profile",
    "interface": "interface",
    "iteration": "iteration",
    "ends": "ends",
    "start_slices": "start_slices",
    "flow_time": "flow_time",
}

#: Parameter field -> command-line option, for messages: the solver's options by their
#: click names, and the segmentation's.
OPTION_OF = {
    **{field: "--" + name.replace("_", "-") for field, name in SOLVER_OPTIONS.items()},
    **{field: f"--{field}" for field in ("threshold", "label", "invert", "spacing")},
    "min_volume": "--min-volume",
}

#: Upper bounds of the integer options: past them a value is a typing slip, not a run
#: (a 20-digit --nh overflowed in scipy, a 20-digit --jobs asked for that many processes)
MAX_JOBS = 1024
MAX_NH = 10_000
MAX_NZ = 100_000
MAX_ITER = 10**9
MAX_SMOOTH = 1_000
#: --max-memory at most 1024T (1 PiB)
MAX_BYTES = 2**50


def parse_threshold(value: str) -> float | str:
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


def parse_label(value: str | None) -> int | str | None:
    """``--label``: an integer label value, ``'any'``, ``'each'``, or else a segment name
    (kept as given; :func:`fracrecon.segment.resolve_segment` finds it in the input). A
    name given for inputs that cannot hold segment names is a usage error."""
    if value is None or value in ("any", "each"):
        return value
    try:
        return int(value)
    except ValueError:
        pass
    if not value.strip():
        raise click.BadParameter(
            f"{value!r} is not an integer, 'any', 'each' or a segment name",
            param_hint="'--label'",
        )
    ctx = click.get_current_context(silent=True)
    inputs = ctx.params.get("inputs") if ctx is not None else None
    if inputs and not _may_name_segments(inputs):
        raise click.BadParameter(
            f"{value!r} is not an integer, 'any' or 'each', so it names a segment, but these "
            "inputs have no segment names (a 3D Slicer .seg.nrrd has them); give --label N "
            "(a label value) or any",
            param_hint="'--label'",
        )
    return value


def _may_name_segments(inputs) -> bool:
    """Whether ``inputs`` may hold segment names: not when each one is a folder (a DICOM
    series, image files) or a file read by a reader other than NRRD's (images, DICOM,
    NIfTI); a path that does not exist (a pattern, a missing file) may."""
    for path in inputs:
        if os.path.isdir(path):
            continue
        if not os.path.exists(path):
            return True
        reader = reader_for(path)
        if reader is None or reader.family == "nrrd":  # None: a batch manifest
            return True
    return False


def threshold_and_label(
    threshold: str, label: str | None, *, each_refused: str | None = None
) -> tuple[float | str, int | str | None]:
    """``--threshold`` and ``--label`` parsed; they exclude each other. ``each_refused``:
    the message for ``--label each`` where a command takes one label only."""
    threshold_value = parse_threshold(threshold)
    label_value = parse_label(label)
    if label_value == "each" and each_refused is not None:
        raise click.BadParameter(each_refused, param_hint="'--label'")
    if label_value is not None and threshold != "otsu":
        raise click.UsageError("--label and --threshold exclude each other; give one")
    return threshold_value, label_value


class ByteSize(click.ParamType):
    """A memory size: ``2G``, ``500M``, ``1.5GiB``, ``64000000`` (K, M, G, T: powers of 1024)."""

    name = "size"
    _UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}

    def convert(self, value, param, ctx) -> int:
        if isinstance(value, int) and not isinstance(value, bool):
            size = value
        else:
            match = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kmgt]?)(i?b)?\s*", str(value), re.I)
            if match is None:
                self.fail(
                    f"{value!r} is not a size such as 2G, 500M or 1.5GiB (K, M, G, T are powers "
                    "of 1024)",
                    param,
                    ctx,
                )
            # Decimal, not float: a 400-digit number is not infinity
            size = int(Decimal(match[1]) * self._UNITS[match[2].lower()])
        if size < 1:
            self.fail(f"{value!r} must be a positive size, e.g. 2G", param, ctx)
        if size > MAX_BYTES:
            self.fail(f"{_short(value)} is more than 1024T (1 PiB), the largest size", param, ctx)
        return size


def _short(value: object) -> str:
    """``value`` for a message, a 400-digit number shortened."""
    text = str(value)
    return repr(text) if len(text) <= 30 else repr(text[:12] + "..." + text[-6:])


class FiniteFloat(click.ParamType):
    """A finite number (not nan or inf), optionally ``> low`` or ``>= low``."""

    name = "float"

    def __init__(self, low: float | None = None, *, open_low: bool = False) -> None:
        self.low = low
        self.open_low = open_low

    def convert(self, value, param, ctx) -> float:
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{_short(value)} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{_short(value)} is not a finite number", param, ctx)
        if self.low is not None and (number <= self.low if self.open_low else number < self.low):
            rule = f"x{'>' if self.open_low else '>='}{self.low:g}"
            self.fail(f"{_short(value)} is not in the range {rule}", param, ctx)
        return number


class BoundedInt(click.ParamType):
    """An integer ``<= high`` (and ``>= low`` when given; else the library checks it)."""

    name = "integer"

    def __init__(self, low: int | None, high: int) -> None:
        self.low = low
        self.high = high

    def convert(self, value, param, ctx) -> int:
        try:
            number = int(value)
        except (TypeError, ValueError):
            self.fail(f"{_short(value)} is not a valid integer", param, ctx)
        rule = f"x<={self.high}" if self.low is None else f"x>={self.low}, x<={self.high}"
        if number > self.high or (self.low is not None and number < self.low):
            self.fail(f"{_short(value)} is not in the range {rule}", param, ctx)
        return number


def usage_error(exc: ParameterError) -> click.BadParameter:
    field = str(exc).split(" ", 1)[0]
    return click.BadParameter(str(exc), param_hint=f"'{OPTION_OF.get(field, field)}'")


@dataclass(frozen=True)
class Settings:
    """A command's options as the library's objects."""

    params: SolverParameters
    segmentation: Segmentation
    label: int | str | None
    method: str
    crop_margin: float | None
    memory_limit: int | str
    smooth: int = 0
    #: ``--min-volume``: bodies of the mesh smaller than this (mm^3) are left out
    min_volume: float = 0.0
    #: ``--mesh-field``: what marching cubes meshes
    mesh_field: str = "phase"
    #: ``--nh auto``: the grid steps come from the stack's spacing (cubic cells)
    auto_nh: bool = False
    #: ``--nz`` was given (else the z box follows nh)
    nz_given: bool = False
    #: ``--space``: the world frame of the mesh
    space: str = DEFAULT_SPACE

    def params_for(self, stack: SliceStack) -> SolverParameters:
        """The solver parameters for ``stack``: ``--nh auto`` resolved from its spacing
        (the z box follows nh unless ``--nz`` was given)."""
        return resolve_steps(self.params, stack, auto=self.auto_nh, nz_given=self.nz_given)

    def fill_options(self) -> dict:
        """The keywords of :func:`fracrecon.fill.fill_labels` these settings give."""
        return {
            "params": self.params,
            "auto_nh": self.auto_nh,
            "nz_given": self.nz_given,
            "method": self.method,
            "crop_margin": self.crop_margin,
            "memory_limit": self.memory_limit,
            "smooth": self.smooth,
            "mesh_field": self.mesh_field,
            "space": self.space,
            "min_volume": self.min_volume,
        }

    def job(self, stack: SliceStack, outputs: Outputs, label: int | None = None) -> Job:
        """The :class:`~fracrecon.job.Job` of these settings (one label of ``each``)."""
        segmentation = self.segmentation
        if label is not None:
            segmentation = Segmentation(
                label=label,
                invert=segmentation.invert,
                nan_as_background=segmentation.nan_as_background,
            )
        return Job(
            stack,
            params=self.params_for(stack),
            segmentation=segmentation,
            method=self.method,
            crop_margin=self.crop_margin,
            memory_limit=self.memory_limit,
            outputs=outputs,
            label=label,
            smooth=self.smooth,
            mesh_field=self.mesh_field,
            space=self.space,
            min_volume=self.min_volume,
        )


def solver_parameters(opts: dict, **given) -> SolverParameters:
    """SolverParameters from the solver options a command has (and ``given`` values)."""
    values = {f: opts[o] for f, o in SOLVER_OPTIONS.items() if o in opts and f not in given}
    return SolverParameters(**values, **given)


def apply_preset(opts: dict) -> dict:
    """``opts`` with the values of ``--preset`` for every option left at its default."""
    preset = opts.pop("preset", None)
    if preset is None:
        return opts
    ctx = click.get_current_context(silent=True)
    for name, value in PRESETS[preset].items():
        given = ctx is not None and ctx.get_parameter_source(name) not in (
            ParameterSource.DEFAULT,
            None,
        )
        if name in opts and not given:
            opts[name] = value
    return opts


def parse_settings(opts: dict, *, each_refused: str | None = None) -> Settings:
    """Parse the reconstruction options of ``run``, ``preview`` and ``batch`` (exit 2)."""
    apply_preset(opts)
    threshold, label = threshold_and_label(
        opts["threshold"], opts["label"], each_refused=each_refused
    )
    auto_nh = opts.get("nh") == "auto"
    if opts.get("eps") is not None and opts.get("interface") is not None:
        ctx = click.get_current_context(silent=True)
        if ctx is not None and ctx.get_parameter_source("interface") in (
            ParameterSource.DEFAULT,
            None,
        ):
            opts["interface"] = None  # --eps given: it replaces the default interface
        else:
            raise click.UsageError("--eps and --interface both set the interface; give one")
    try:
        params = solver_parameters(opts, nh=10) if auto_nh else solver_parameters(opts)
        check_spacing(opts.get("spacing"))
        segmentation = Segmentation.of_label(  # a segment name: its label value, once read
            None if label == "each" else label,
            threshold=threshold,
            invert=opts["invert"],
            nan_as_background=opts.get("nan_as_background", False),
        )
    except ParameterError as exc:
        raise usage_error(exc) from None
    max_memory = opts.get("max_memory")
    return Settings(
        params=params,
        segmentation=segmentation,
        label=label,
        method=opts["method"],
        crop_margin=None if opts["no_crop"] else opts["crop_margin"],
        memory_limit="available" if max_memory is None else max_memory,
        smooth=opts.get("smooth", 0),
        min_volume=opts.get("min_volume", 0.0),
        mesh_field=opts.get("mesh_field", "phase"),
        auto_nh=auto_nh,
        nz_given=opts.get("nz") is not None,
        space=opts.get("space", DEFAULT_SPACE),
    )


class FlowTime(click.ParamType):
    """``--flow-time``: a finite time > 0, or ``steady`` (None: the stopping test)."""

    name = "T|steady"

    def convert(self, value, param, ctx):
        if value is None or value == "steady":
            return None
        if isinstance(value, float):
            return value
        try:
            time = float(value)
        except ValueError:
            self.fail(f"{_short(value)} is not a number or 'steady'", param, ctx)
        if not (math.isfinite(time) and time > 0):
            self.fail(f"{_short(value)} is not a time > 0 (or 'steady')", param, ctx)
        return time


class GridSteps(click.ParamType):
    """``--nh``: an integer in 2..MAX_NH, or ``auto`` (cells cubic in mm, from the spacing)."""

    name = "N|auto"

    def convert(self, value, param, ctx):
        if value == "auto":
            return value
        try:
            steps = int(value)
        except ValueError:
            self.fail(f"{_short(value)} is not an integer or 'auto'", param, ctx)
        if steps > MAX_NH:  # the solver parameters check >= 2
            self.fail(f"{_short(value)} is not in the range x<={MAX_NH} (or 'auto')", param, ctx)
        return steps


def options(*decorators):
    """Apply option decorators (or tuples of them) in the order given, top to bottom."""
    flat = []
    for d in decorators:
        flat.extend(d if isinstance(d, tuple) else (d,))

    def apply(f):
        for d in reversed(flat):
            f = d(f)
        return f

    return apply


def label_option(help_text: str, metavar: str = "N|any"):
    """``--label``; one whose metavar has ``N|`` also takes a segment NAME (its metavar and
    help say so; a plain ``N`` takes label values only)."""
    if metavar.startswith("N|"):
        metavar = "N|NAME|" + metavar[2:]
        help_text += (
            " A segment name picks that segment of a 3D Slicer .seg.nrrd (exact, else any case)."
        )
    return click.option("--label", default=None, metavar=metavar, help=help_text)


def spacing_option(help_text: str):
    return click.option(
        "--spacing", type=float, nargs=3, default=None, metavar="DX DY DZ", help=help_text
    )


def nh_option(help_text: str):
    return click.option(
        "--nh", type=BoundedInt(None, MAX_NH), default=10, show_default=True, help=help_text
    )


AXIS = click.option(
    "--axis",
    type=click.IntRange(0, 2),
    default=2,
    show_default=True,
    help="NIfTI or NRRD voxel axis the slices are taken along.",
)

#: ``run``: the reconstructed label map as a file of its own (job.Outputs.label_map).
LABEL_MAP = click.option(
    "--label-map",
    type=click.Path(path_type=Path),
    default=None,
    help="Also write the label map (uint8, 1 where the phase is > 0) at the solved planes: "
    ".nii/.nii.gz (intent label), .nrrd, or .seg.nrrd (a 3D Slicer segmentation).",
)

JOBS = click.option(
    "--jobs",
    "n_jobs",
    type=BoundedInt(1, MAX_JOBS),
    default=min(os.cpu_count() or 1, MAX_JOBS),
    show_default="the number of cores",
    help="Gaps solved at once, in worker processes (results do not depend on it).",
)

THRESHOLD = (
    click.option(
        "--threshold",
        default="otsu",
        show_default=True,
        metavar="VALUE|otsu",
        help="Inside is pixel > VALUE, in image units (HU for CT), or Otsu's level.",
    ),
    click.option("--invert", is_flag=True, help="The object is dark: swap inside and outside."),
)

SOLVER = (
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
        help="Interface parameter in box units, instead of --interface [default: from --interface; "
        "--preset paper: the paper's 4h/(2 sqrt2 atanh 0.9)].",
    ),
    click.option(
        "--tol",
        type=float,
        default=1e-12,
        show_default=True,
        help="Tolerance of the paper's stopping test.",
    ),
    click.option(
        "--max-iter",
        type=BoundedInt(None, MAX_ITER),
        default=20000,
        show_default=True,
        help="Iteration cap per gap.",
    ),
)

DTYPE = click.option(
    "--dtype",
    type=click.Choice(["float64", "float32"]),
    default=DEFAULTS["dtype"],
    show_default=True,
    help="Floating point type of the solve: float32 takes half the memory and time and "
    "stops at its rounding floor (the meshes of docs/surface-study.md's shapes move by "
    "under 0.002 mm); float64 with the paper's stopping test (--preset paper).",
)

CROP = (
    click.option(
        "--crop-margin",
        type=FiniteFloat(0),
        default=DEFAULT_CROP_MARGIN,
        show_default=True,
        help="Solve each gap on its foreground's bounding box grown by this many interface widths.",
    ),
    click.option("--no-crop", is_flag=True, help="Solve every gap on the whole slice."),
)

MAX_MEMORY = click.option(
    "--max-memory",
    type=ByteSize(),
    default=None,
    metavar="SIZE",
    help="Memory a reconstruction may use, e.g. 2G or 500M (powers of 1024) [default: what the "
    "machine has available]; one estimated to need more stops before solving.",
)

#: --max-memory of compare: the meshes are refused from their headers' face counts
MESH_MAX_MEMORY = click.option(
    "--max-memory",
    type=ByteSize(),
    default=None,
    metavar="SIZE",
    help="Memory reading and comparing the inputs may use, e.g. 2G or 500M [default: what "
    "the machine has available]; meshes with too many faces for it are refused unread.",
)

#: How the gaps are filled, and the world frame of the mesh: run, preview and batch.
RECONSTRUCTION = (
    click.option(
        "--method",
        type=click.Choice(METHODS),
        default="fch",
        show_default=True,
        help="How to fill the gaps: the fractional Cahn-Hilliard solve, or the nearest-slice "
        "and signed-distance (shape-based) baselines.",
    ),
    click.option(
        "--init",
        type=click.Choice(INITS),
        default=DEFAULTS["init"],
        show_default=True,
        help="Start of the fch iteration: the paper's linear blend of the slices, the blend "
        "of their signed distance maps, that blend carried along the shift that lays one "
        "slice onto the other (oblique vessels stay joined), each connected part carried "
        "along its own shift (ribs, vessels that move their own way; parts with no partner "
        "end in the gap as domes), fold: the signed-distance blend of distances clipped "
        "to 3/4 of the gap where the slices do not slide (aligned where they do), for "
        "folded anatomy (cortex), or auto: fold, aligned or parts, whichever predicts the "
        "stack's own slices from their neighbours best (reported in --json as 'start'; "
        "docs/method.md).",
    ),
    click.option(
        "--flow-time",
        type=FlowTime(),
        default=DEFAULTS["flow_time"],
        show_default=True,
        metavar="T|steady",
        help="How long the flow runs from its start, in the paper's time (T / dt steps), "
        "before it stops; 'steady': to the steady state by the stopping test (the paper). "
        "A short flow sharpens the start and closes its waists; the steady state moves "
        "folded surfaces off the truth (docs/method.md).",
    ),
    click.option(
        "--start-slices",
        type=click.Choice(["2", "4"]),
        callback=lambda ctx, param, value: None if value is None else int(value),
        default=str(DEFAULTS["start_slices"]),
        show_default=True,
        help="Slices the signed-distance start interpolates through: the gap's two (a "
        "line), or those and the next slice beyond each (a cubic held to the two slices' "
        "range: no kink in the surface at every slice).",
    ),
    click.option(
        "--s",
        "s",
        type=float,
        default=DEFAULTS["s"],
        show_default=True,
        help="Fractional order, 0 < s <= 1 (1: classic Cahn-Hilliard). At the default "
        "interface s = 0.5 and 1 give nearly the same surface; with the paper's eps "
        "(--preset paper) s = 1 is smoothest but cuts shapes a few cells across.",
    ),
    click.option(
        "--nh",
        type=GridSteps(),
        default=DEFAULTS["nh"],
        show_default=True,
        metavar="N|auto",
        help="Grid steps between two slices (nh - 1 solved planes per gap); 'auto': the slice "
        "gap over the pixel spacing, so the cells are cubic in mm.",
    ),
    click.option(
        "--nz",
        type=BoundedInt(None, MAX_NZ),
        default=None,
        help="Planes in the periodic z box, slab and dummy space "
        "[default: nh + 3 rounded up to a fast FFT size; 64 is the paper's box].",
    ),
    *SOLVER,
    click.option(
        "--cell-size",
        type=float,
        default=PAPER_CELL,
        show_default="1/64",
        help="Side of a grid cell in box units (the paper's unit square has 64).",
    ),
    DTYPE,
    click.option(
        "--iteration",
        type=click.Choice(ITERATIONS),
        default=DEFAULTS["iteration"],
        show_default=True,
        help="The paper's fixed-point iteration and stopping test, or Anderson mixing of it "
        "(the same steady state in fewer steps; stops when ||G(phi) - phi|| < 1e-10).",
    ),
    click.option(
        "--interface",
        type=float,
        default=DEFAULTS["interface"],
        show_default=True,
        metavar="CELLS",
        help="Width of the equilibrium interface in cells at the chosen s (sets eps; "
        "calibrated for 0.2 <= s <= 1); --eps instead gives eps itself.",
    ),
    click.option(
        "--slice-profile",
        type=click.Choice(SLICE_PROFILES),
        default=DEFAULTS["slice_profile"],
        show_default=True,
        help="What the slice planes hold: the paper's hard +1/-1 masks, or each slice's signed "
        "distance mapped to the interface profile (smooth across the slices).",
    ),
    click.option(
        "--smooth",
        type=BoundedInt(0, MAX_SMOOTH),
        default=DEFAULTS["smooth"],
        show_default=True,
        metavar="N",
        help="Taubin smoothing passes of the mesh (volume-preserving; a body whose volume "
        "would move by more than 10% is smoothed no further); 0: none.",
    ),
    click.option(
        "--min-volume",
        type=FiniteFloat(0.0),
        default=DEFAULTS["min_volume"],
        show_default=True,
        metavar="MM3",
        help="Leave out the bodies of the mesh (islands, cavities) whose volume is below "
        "MM3 cubic mm; 0: keep every body.",
    ),
    click.option(
        "--mesh-field",
        type=click.Choice(MESH_FIELDS),
        default=DEFAULTS["mesh_field"],
        show_default=True,
        help="What marching cubes meshes, and --label-map holds the inside of: every "
        "plane as a signed distance (one profile "
        "across slice and solved planes, sub-pixel contours); that distance held to the "
        "start's own surface wherever the flow moved it by less than half a pixel "
        "(anchored: the flow's contour is pinned to the pixel grid there); or the phase "
        "as it is (the paper).",
    ),
    click.option(
        "--ends",
        type=click.Choice(ENDS),
        default=DEFAULTS["ends"],
        show_default=True,
        help="A gap where the shape ends (one slice empty): keep the signed-distance start "
        "(a dome closing two thirds of the way), or run the flow there too (the paper).",
    ),
    click.option(
        "--preset",
        type=click.Choice(sorted(PRESETS)),
        default=None,
        help="Named settings for the options not given: 'paper' is the seed paper's scheme "
        "(cell 1/64, nh 10, its eps, linear start, hard slice planes, the flow in every gap, "
        "the phase meshed, no smoothing, the plain iteration, float64).",
    ),
    *THRESHOLD,
    click.option(
        "--space",
        type=click.Choice(SPACES),
        default=DEFAULT_SPACE,
        show_default=True,
        help="World frame of the mesh, declared in the file (SPACE=LPS, as 3D Slicer and "
        "DICOM use it; RAS mirrors x and y). Plain images keep their pixel coordinates.",
    ),
)

#: Where the gaps are solved and with how much: run, preview and batch.
EXECUTION = (JOBS, *CROP, MAX_MEMORY)

#: How the slices are read: run and preview.
SERIES = click.option(
    "--series",
    default=None,
    metavar="UID|NUMBER|DESCRIPTION",
    help="DICOM series to read from a folder holding several: its SeriesInstanceUID, "
    "else SeriesNumber, else SeriesDescription (any case).",
)

READING = (
    AXIS,
    SERIES,
    click.option(
        "--volume-index",
        type=click.IntRange(min=0),
        default=None,
        help="Volume of a 4D NIfTI or NRRD to use (a 3D Slicer segmentation's layer).",
    ),
    spacing_option(
        "Pixel and slice spacing in mm; overrides the header. Image files default to "
        "DX = DY = 1 and DZ = nh (cubic cells, as in the paper)."
    ),
    click.option(
        "--nan-as-background",
        is_flag=True,
        help="Treat NaN and infinite pixels as background (with a warning) instead of refusing "
        "them.",
    ),
)


def talk(force_help: str = "Replace existing output files.", quiet_help: str | None = None):
    return (
        click.option("--force", is_flag=True, help=force_help),
        click.option(
            "-q",
            "--quiet",
            is_flag=True,
            help=quiet_help or "No progress bar, no summary, only errors.",
        ),
        click.option("-v", "--verbose", is_flag=True, help="Log what is read and skipped."),
    )


def split_list(value: str, option: str) -> list[str]:
    items = [v.strip() for v in value.split(",")]
    if not all(items):
        raise click.BadParameter(f"{value!r} has an empty item", param_hint=f"'{option}'")
    return items


def parse_s_list(value: str) -> tuple[float, ...]:
    values = []
    for item in split_list(value, "--s"):
        try:
            values.append(float(item))
        except ValueError:
            raise click.BadParameter(f"{item!r} is not a number", param_hint="'--s'") from None
    return tuple(values)


def parse_nz(value: str | None) -> int | str | None:
    if value is None or value == "min":
        return value
    try:
        planes = int(value)
    except ValueError:
        raise click.BadParameter(
            f"{_short(value)} is not an integer or 'min'", param_hint="'--nz'"
        ) from None
    if planes > MAX_NZ:  # the solver parameters check >= nh + 3
        raise click.BadParameter(
            f"{_short(value)} is not in the range x<={MAX_NZ} (or 'min')", param_hint="'--nz'"
        )
    return planes


#: --json of run and fill: the command's report
JSON_REPORT = click.option(
    "--json",
    "json_path",
    default=None,
    metavar="PATH|-",
    help="Write the report as JSON to PATH, or to stdout with '-'.",
)


def stdout_mesh(
    output, mesh_format: str | None, *, json_path: str | None, label, terminal: bool
) -> str | None:
    """The format ``run -o -`` sends its mesh to stdout in, or None for a file output;
    a usage error (exit 2) for a terminal stdout, ``--json -`` (stdout is the mesh's),
    ``--label each`` (one mesh a label) or ``--format`` with a file."""
    if not is_stream(output):
        if mesh_format is not None:
            raise click.UsageError(
                "--format is the mesh type of -o - (stdout); a file's suffix names its own"
            )
        return None
    if terminal:
        raise click.UsageError(
            "-o - writes a binary mesh to stdout, which is a terminal here; pipe it "
            "(fracrecon run ... -o - | ...) or give -o a file name"
        )
    if json_path == "-":
        raise click.UsageError("-o - and --json - both want stdout; give --json a file name")
    if label == "each":
        raise click.UsageError("-o - sends one mesh; --label each writes one a label to files")
    return mesh_format or DEFAULT_FORMAT


#: ``fracrecon run``'s outputs besides --label-map: -o, --volume, --json, --preview
RUN_OUTPUTS = (
    click.option(
        "-o",
        "--output",
        required=True,
        type=click.Path(path_type=Path),
        help="Mesh to write: .stl (binary), .obj, .ply, .vtk or .vtp; '-': a binary STL "
        "(or --format) to stdout, which must not be a terminal.",
    ),
    click.option(
        "--format",
        "mesh_format",
        type=click.Choice(MESH_FORMAT_NAMES),
        default=None,
        help="Mesh type sent to stdout by -o - [default: stl] (a file's suffix names its own).",
    ),
    click.option(
        "--volume",
        type=click.Path(path_type=Path),
        default=None,
        help="Also write the phase field (float32) as .nii, .nii.gz or .nrrd, or its label map "
        "as a 3D Slicer segmentation (.seg.nrrd).",
    ),
    JSON_REPORT,
    click.option(
        "--preview",
        type=click.Path(path_type=Path),
        default=None,
        help="Also render the mesh with the slice contours to this PNG (needs fracrecon[plot]).",
    ),
)


#: ``fracrecon fill``'s own options (with RECONSTRUCTION, --label, AXIS and EXECUTION)
FILL = (
    click.option(
        "-o",
        "--output",
        required=True,
        type=click.Path(path_type=Path),
        help="The filled label volume: the input's kind of file (.nii/.nii.gz, .nrrd, "
        ".seg.nrrd) on its exact grid, header and label values.",
    ),
    click.option(
        "--annotated",
        default=None,
        metavar="LIST",
        help="Slices annotated for every label, along --axis: 0,4,8 or 0:120:4 "
        "(start:stop:step, stop excluded) [default: for each label, the slices where it is "
        "present].",
    ),
    click.option(
        "--mesh",
        type=click.Path(path_type=Path),
        default=None,
        help="Also write each label's mesh, as run writes it (organ.stl -> organ_label-N.stl).",
    ),
    JSON_REPORT,
)

FILL_EPILOG = """\b
Examples:
  fracrecon fill drawn.nii.gz -o filled.nii.gz
  fracrecon fill drawn.seg.nrrd -o filled.seg.nrrd --annotated 0:120:4 --mesh organ.stl
  fracrecon fill labels.nrrd --label 3 -o label3_filled.nrrd --json report.json
"""


def without(group: tuple, *names: str) -> tuple:
    """The option decorators of ``group`` but those of the parameters ``names`` (their
    click names): a command that declares those options its own way keeps the rest of
    the group, declared once."""
    kept = []
    for decorator in group:

        def probe() -> None: ...

        decorator(probe)  # each application makes its own Option: the probe's is dropped
        if probe.__click_params__[0].name not in names:  # type: ignore[attr-defined]
            kept.append(decorator)
    return tuple(kept)


#: ``fracrecon evaluate``'s own options: the slices kept, its rows (methods and orders,
#: lists), the z box (also ``min``), the records' files. The rest of its solver options
#: are run's: :data:`EVALUATE_RECONSTRUCTION`.
EVALUATE = (
    click.option(
        "--keep-every",
        "keep_every",
        required=True,
        type=click.IntRange(min=2, max=100_000),
        metavar="K",
        help="Keep slices 0, K, 2K, ...; reconstruct and score the others.",
    ),
    click.option(
        "--method",
        "methods",
        default="default,fch,fch-sdf,nearest,sdf",
        show_default=True,
        help="Comma-separated rows: default (what run does with the options given, "
        "--init included), fch (the linear start), fch-sdf (the signed-distance start), "
        "fch-aligned (the aligned start), each with the other options as given; the "
        "baselines nearest, sdf, mci (needs itk-morphologicalcontourinterpolation).",
    ),
    click.option(
        "--s",
        "s_values",
        default=f"{DEFAULTS['s']:g}",
        show_default=True,
        help="Comma-separated fractional orders: one row of each fch method per order.",
    ),
    click.option(
        "--nz",
        "nz_value",
        default=None,
        metavar="INTEGER|min",
        help="Planes of the z box [default: nh + 3 rounded up to a fast FFT size]; 'min' "
        "is nh + 3.",
    ),
    click.option(
        "--json", "json_path", default=None, metavar="PATH|-", help="Records as JSON (- : stdout)."
    ),
    click.option(
        "--csv", "csv_path", default=None, metavar="PATH|-", help="Records as CSV (- : stdout)."
    ),
)

#: ``fracrecon evaluate``'s solver options: run's, but for --method, --s and --nz
#: (:data:`EVALUATE`); ``--nh auto`` and every other default as run's.
EVALUATE_RECONSTRUCTION = without(RECONSTRUCTION, "method", "s", "nz")

EVALUATE_EPILOG = """\b
Examples:
  fracrecon evaluate mask.nii.gz --keep-every 4
  fracrecon evaluate mask.nii.gz --keep-every 4 --preset paper --method default,sdf
  fracrecon evaluate mask.nii.gz --keep-every 2 --method default,fch-sdf,sdf --s 0.5,1 --json -
  fracrecon evaluate labels.nii.gz --label 3 --keep-every 3 --csv scores.csv
"""
