"""fracrecon as two 3D Slicer CLI modules: their descriptions, and their calls as commands.

3D Slicer runs any executable that describes itself in Slicer Execution Model XML (the
executable's ``--xml``) as a "CLI module", with a panel built from that description. It
writes each input node to a file, calls the executable with the flags the description
declares, and loads the output files back. fracrecon has two such modules, one
executable each (Slicer shows one module per executable; see docs/slicer.md):

- ``fracrecon-slicer-surface``, "Surface from slices (fracrecon)": a volume or label map
  in, a model out (``fracrecon run``);
- ``fracrecon-slicer-fill``, "Fill between slices (fracrecon)": a label map in, the
  filled label map out on the same grid (``fracrecon fill``).

A module is a table of :class:`Parameter` rows. :func:`description_xml` writes the table
as the description; :func:`command_args` turns the values of one call into the argument
list of the ``fracrecon`` command it stands for, so a Slicer call runs the very command a
shell would (same checks, same messages, same exit codes). A value left at its declared
default is not passed on: the command's own default, or the preset's, applies.

The description keeps to the rules of Slicer's ``ModuleDescriptionParser.cxx`` and,
where the two agree, of ``ModuleDescription.xsd`` (Slicer/SlicerExecutionModel): the
first line is the XML declaration; names and long flags are ``[A-Za-z_][A-Za-z0-9_]*``;
a parameter has a long flag or an index, never both; images and the model are indexed
(the schema allows them no flags), with name, label, description and channel; the
top-level elements come in the schema's order; constraints are minimum, maximum, step.
Where the two differ (the schema allows one ``element`` per enumeration; the parser, and
Slicer's panel, any number) the parser is followed.

No printing here: :mod:`fracrecon.cli_slicer` is the command-line layer.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass

from . import __version__
from .presets import DEFAULTS, PRESETS

#: The XML declaration Slicer's parser requires as the description's first line.
DECLARATION = '<?xml version="1.0" encoding="utf-8"?>'

#: Tags of parameters given by value (``--flag VALUE``; a boolean: the flag alone).
VALUE_TAGS = ("integer", "double", "string", "string-enumeration", "boolean")
#: Tags of parameters Slicer passes as files it writes or reads back (by index).
FILE_TAGS = ("image", "geometry")

#: ``--preset``'s widget: ``none`` (the defaults) or one of :data:`fracrecon.presets.PRESETS`.
NO_PRESET = "none"


@dataclass(frozen=True)
class Parameter:
    """One parameter of a module: its widget in Slicer, and the option it becomes.

    ``tag`` is the description's element (:data:`VALUE_TAGS`, :data:`FILE_TAGS`).
    ``option``: the ``fracrecon`` option its value is passed as (None for a file
    parameter, passed by ``index``: 0 the input, 1 the output). ``default`` is the value
    as text, as the description holds it; ``elements`` the choices of an enumeration;
    ``constraints`` (minimum, maximum, step) of a number's slider. ``kind`` and
    ``extension``: an image's or model's ``type`` and ``fileExtensions``.
    """

    tag: str
    name: str
    label: str
    description: str
    option: str | None = None
    index: int | None = None
    default: str | None = None
    elements: tuple[str, ...] = ()
    constraints: tuple[float, float, float] | None = None
    channel: str | None = None
    kind: str | None = None
    extension: str | None = None

    @property
    def longflag(self) -> str | None:
        """The long flag Slicer passes the value with: the parameter's name."""
        return None if self.index is not None else self.name


@dataclass(frozen=True)
class Group:
    """A ``<parameters>`` block: a collapsible section of the module's panel."""

    label: str
    description: str
    parameters: tuple[Parameter, ...]


@dataclass(frozen=True)
class Module:
    """One CLI module: the ``fracrecon`` command it runs and its description."""

    executable: str
    command: str
    category: str
    title: str
    description: str
    groups: tuple[Group, ...]

    @property
    def parameters(self) -> tuple[Parameter, ...]:
        return tuple(p for g in self.groups for p in g.parameters)

    def files(self) -> tuple[Parameter, ...]:
        """The file parameters, in the order of their index."""
        return tuple(sorted((p for p in self.parameters if p.index is not None),
                            key=lambda p: p.index))  # fmt: skip


# ---- the parameters ----------------------------------------------------------------


def _s() -> Parameter:
    return Parameter(
        "double", "s", "Fractional order s",
        "Order of the fractional Cahn-Hilliard equation, 0 < s <= 1 (1: the classic "
        f"equation). Default {DEFAULTS['s']:g}.",
        option="--s", default=f"{DEFAULTS['s']:g}", constraints=(0.05, 1.0, 0.05),
    )  # fmt: skip


def _preset() -> Parameter:
    return Parameter(
        "string-enumeration", "preset", "Preset",
        "paper: the seed paper's scheme (cell 1/64, nh 10, its interface, linear start, hard "
        "slice planes, no smoothing, float64) for the settings left at their defaults; "
        "none: fracrecon's defaults.",
        option="--preset", default=NO_PRESET, elements=(NO_PRESET, *PRESETS),
    )  # fmt: skip


def _axis() -> Parameter:
    return Parameter(
        "integer", "axis", "Slice axis",
        "Voxel axis (0, 1 or 2: I, J or K) the slices are taken along. Default 2.",
        option="--axis", default="2", constraints=(0, 2, 1),
    )  # fmt: skip


def _jobs() -> Parameter:
    return Parameter(
        "integer", "jobs", "Parallel jobs",
        "Gaps solved at once, in worker processes (the result does not depend on it); 0: "
        "one per core.",
        option="--jobs", default="0", constraints=(0, 256, 1),
    )  # fmt: skip


def _image(name: str, label: str, description: str, *, index: int, channel: str, kind: str):
    return Parameter(
        "image", name, label, description, index=index, channel=channel, kind=kind,
        extension=".nrrd",
    )  # fmt: skip


SURFACE = Module(
    executable="fracrecon-slicer-surface",
    command="run",
    category="Surface Models",
    title="Surface from slices (fracrecon)",
    description=(
        "Rebuilds a closed surface from a stack of slices with a fractional Cahn-Hilliard "
        "equation: the slices of a volume (inside: voxels above the threshold) or of a label "
        "map (inside: the label), taken along the slice axis, and the gaps between them "
        "filled. The same reconstruction as the command fracrecon run."
    ),
    groups=(
        Group("Input and output", "The slices, and the model made from them.", (
            _image("inputVolume", "Input volume",
                   "A scalar volume (give a threshold) or a label map (give a label).",
                   index=0, channel="input", kind="any"),
            Parameter("geometry", "outputModel", "Output model",
                      "The reconstructed closed surface (LPS millimetres).",
                      index=1, channel="output", kind="model", extension=".vtp"),
        )),
        Group("Segmentation", "What is inside in each slice.", (
            Parameter("string", "threshold", "Threshold",
                      "Inside is voxel > VALUE, in image units (HU for CT), or otsu for Otsu's "
                      "level. Used when no label is given.",
                      option="--threshold", default="otsu"),
            Parameter("string", "label", "Label",
                      "For a label map: the label value N, or any (every non-zero voxel). "
                      "Empty: use the threshold.",
                      option="--label", default=""),
            Parameter("boolean", "invert", "Dark object",
                      "The object is darker than its surroundings: swap inside and outside.",
                      option="--invert", default="false"),
            _axis(),
        )),
        Group("Reconstruction", "The equation and the mesh.", (
            _s(),
            Parameter("integer", "smooth", "Smoothing passes",
                      "Taubin smoothing passes of the mesh (volume-preserving); 0: none. "
                      f"Default {DEFAULTS['smooth']}.",
                      option="--smooth", default=str(DEFAULTS["smooth"]),
                      constraints=(0, 2000, 10)),
            _preset(),
            _jobs(),
        )),
    ),
)  # fmt: skip

FILL = Module(
    executable="fracrecon-slicer-fill",
    command="fill",
    category="Segmentation",
    title="Fill between slices (fracrecon)",
    description=(
        "Fills the slices between the annotated slices of a label map drawn on every few "
        "slices: each label is reconstructed between its slices with a fractional "
        "Cahn-Hilliard equation and taken on the label map's own grid. Annotated slices and "
        "every drawn voxel are kept as they are. The same fill as the command fracrecon fill."
    ),
    groups=(
        Group("Input and output", "The drawn label map, and the filled one.", (
            _image("inputVolume", "Drawn label map",
                   "A label map drawn on some of its slices along the slice axis.",
                   index=0, channel="input", kind="label"),
            _image("outputVolume", "Filled label map",
                   "The filled label map, on the input's grid with its label values.",
                   index=1, channel="output", kind="label"),
        )),
        Group("Slices", "Which slices hold the drawing.", (
            Parameter("string", "annotated", "Annotated slices",
                      "Slice indices along the slice axis drawn for every label: 0,4,8 or "
                      "0:120:4 (start:stop:step, stop excluded). Empty: for each label, the "
                      "slices where it is present.",
                      option="--annotated", default=""),
            Parameter("string", "label", "Label",
                      "Fill this label value only. Empty: every label.",
                      option="--label", default=""),
            _axis(),
        )),
        Group("Reconstruction", "The equation.", (_s(), _preset(), _jobs())),
    ),
)  # fmt: skip

#: The modules by their executable's name.
MODULES = {m.executable: m for m in (SURFACE, FILL)}


# ---- the description -----------------------------------------------------------------


def _number(value: float) -> str:
    return f"{value:g}"


def _parameter_element(p: Parameter) -> ET.Element:
    attrs = {}
    if p.kind is not None:
        attrs["type"] = p.kind
    if p.extension is not None:
        attrs["fileExtensions"] = p.extension
    node = ET.Element(p.tag, attrs)
    ET.SubElement(node, "name").text = p.name
    if p.longflag is not None:
        ET.SubElement(node, "longflag").text = p.longflag
    ET.SubElement(node, "label").text = p.label
    ET.SubElement(node, "description").text = p.description
    if p.channel is not None:
        ET.SubElement(node, "channel").text = p.channel
    if p.index is not None:
        ET.SubElement(node, "index").text = str(p.index)
    if p.default is not None:
        ET.SubElement(node, "default").text = p.default
    for element in p.elements:
        ET.SubElement(node, "element").text = element
    if p.constraints is not None:
        limits = ET.SubElement(node, "constraints")
        for key, value in zip(("minimum", "maximum", "step"), p.constraints, strict=True):
            ET.SubElement(limits, key).text = _number(value)
    return node


def description_xml(module: Module) -> str:
    """The Slicer Execution Model description of ``module`` (text, ending in a newline)."""
    root = ET.Element("executable")
    head = {
        "category": module.category,
        "title": module.title,
        "description": module.description,
        "version": __version__,
        "documentation-url": "",
        "license": "BSD-3-Clause",
        "contributor": "fracrecon contributors",
    }
    for key, text in head.items():
        ET.SubElement(root, key).text = text
    for group in module.groups:
        block = ET.SubElement(root, "parameters")
        ET.SubElement(block, "label").text = group.label
        ET.SubElement(block, "description").text = group.description
        block.extend(_parameter_element(p) for p in group.parameters)
    ET.indent(root)
    return DECLARATION + "\n" + ET.tostring(root, encoding="unicode") + "\n"


# ---- one call as a fracrecon command -------------------------------------------------


def _text(p: Parameter, value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value).strip()


def _is_default(p: Parameter, text: str) -> bool:
    if p.tag == "double":
        return float(text) == float(p.default or "nan")
    if p.tag == "integer":
        return int(text) == int(p.default or 0)
    return text == (p.default or "")


def command_args(module: Module, values: Mapping[str, object]) -> list[str]:
    """The ``fracrecon`` arguments of one call of ``module``: its command, the input,
    ``-o`` the output, and each value that differs from its declared default as its
    option (a boolean: the option alone). Slicer's output is a temporary file of its
    own: ``--force`` replaces it, ``--quiet`` keeps stderr for errors (Slicer logs all a
    module writes there as an error; a non-zero exit is "completed with errors")."""
    source, target = (str(values[p.name]) for p in module.files())
    args = [module.command, source, "-o", target]
    for p in module.parameters:
        if p.option is None or values.get(p.name) is None:
            continue
        text = _text(p, values[p.name])
        if _is_default(p, text):
            continue
        args.extend([p.option] if p.tag == "boolean" else [p.option, text])
    return [*args, "--force", "--quiet"]
